"""``estimator.recursion.first_order`` against a plain loop and ``scipy.signal.lfilter``."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from wheelrail_monitor.estimator.recursion import first_order


def loop(a: complex, w: np.ndarray, y0: complex) -> np.ndarray:
    out = np.empty(len(w), np.result_type(w, a, y0))
    y = y0
    for k, x in enumerate(w):
        y = a * y + x
        out[k] = y
    return out


@pytest.mark.parametrize("n", [0, 1, 2, 7, 1000])
@pytest.mark.parametrize(
    ("a", "y0", "cplx"),
    [(0.9, 0.0, False), (-0.5, 2.5, False), (0.97 + 0.1j, 0.3 - 0.2j, True), (0.2j, 1.0, True), (0.0, 4.0, False)],
)
def test_matches_loop(n: int, a: complex, y0: complex, cplx: bool) -> None:
    rng = np.random.default_rng(n + 17)
    w = rng.normal(size=n) + (1j * rng.normal(size=n) if cplx else 0.0)
    y = first_order(a, w, y0)
    assert y.shape == (n,)
    assert y.dtype == (np.complex128 if cplx else np.float64)
    assert_allclose(y, loop(a, w, y0), rtol=1e-12, atol=1e-12)


def test_real_input_complex_pole_is_complex() -> None:
    w = np.ones(5)
    y = first_order(0.5j, w)
    assert np.iscomplexobj(y)
    assert_allclose(y, loop(0.5j, w, 0.0))


def test_input_not_modified() -> None:
    w = np.arange(10.0)
    keep = w.copy()
    first_order(0.5, w, 3.0)
    assert np.array_equal(w, keep)


def test_same_as_lfilter() -> None:
    signal = pytest.importorskip("scipy.signal")
    rng = np.random.default_rng(3)
    w = rng.normal(size=50_000) + 1j * rng.normal(size=50_000)
    lam, y0 = 0.995 - 0.05j, 1.0 + 2.0j
    ref = signal.lfilter([1.0], [1.0, -lam], w, zi=[lam * y0])[0]
    assert_allclose(first_order(lam, w, y0), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_rejects_2d() -> None:
    with pytest.raises(ValueError, match="one-dimensional"):
        first_order(0.5, np.zeros((3, 2)))
