"""First-order linear recursions over whole arrays, in compiled code.

``y_k = a y_{k-1} + w_k`` (k = 0..N-1, from ``y_{-1} = y0``) is the solution of a unit lower
bidiagonal system ``L y = w'`` (ones on the diagonal, ``-a`` below it, ``w'_0 = w_0 + a y0``).
It is solved by LAPACK's triangular band solver (``dtbtrs`` / ``ztbtrs``, through
``scipy.linalg.lapack``), which runs exactly this forward substitution. The Kalman bank's modal
recursion (:meth:`~wheelrail_monitor.estimator.kalman.KalmanBank.run_batch`), the early
warning's running mean and the at-limit estimator's slip calibration use it.

Why not ``scipy.signal.lfilter``, which computes the same: importing ``scipy.signal`` takes
0.3-1 s (it loads ``scipy.stats``, ``scipy.interpolate``, ...), which was half of ``analyze``'s
start-up on a 10-minute bag (``docs/analyze.md``); ``scipy.linalg`` is loaded anyway for the
filter design. Measured on 120 000 complex samples: the same time per call as ``lfilter``
(1.4-1.5 ms) and the same values to 1e-14 relative (``test/test_recursion.py`` checks it against
``lfilter`` and a plain loop).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

__all__ = ["first_order"]


def first_order(a: complex, w: NDArray[Any], y0: complex = 0.0) -> NDArray[Any]:
    """``y_k = a y_{k-1} + w_k`` for ``k = 0..N-1`` with ``y_{-1} = y0``.

    Parameters
    ----------
    a : float or complex
        The pole (any value; ``|a| < 1`` for a stable filter).
    w : ndarray, shape (N,)
        The inputs, real or complex.
    y0 : float or complex
        The state before the first sample.

    Returns
    -------
    ndarray, shape (N,)
        ``y``; complex if ``a``, ``w`` or ``y0`` is, else float64.
    """
    x = np.asarray(w)
    if x.ndim != 1:
        raise ValueError(f"first_order: w must be one-dimensional, got shape {x.shape}")
    cplx = np.iscomplexobj(x) or isinstance(a, complex) or isinstance(y0, complex)
    dtype = np.complex128 if cplx else np.float64
    n = len(x)
    if n == 0:
        return np.zeros(0, dtype)
    ab = np.empty((2, n), dtype, order="F")
    ab[0] = 1.0  # the diagonal (unit: not read with diag="U")
    ab[1, :-1] = -a
    ab[1, -1] = 0.0
    b = np.array(x, dtype=dtype, order="F").reshape(n, 1)
    b[0, 0] += a * y0
    solve = lapack.ztbtrs if cplx else lapack.dtbtrs
    y, info = solve(ab, b, uplo="L", diag="U", overwrite_b=1)
    if info != 0:
        raise RuntimeError(
            f"first_order: LAPACK ?tbtrs rejected its arguments (info={info})"
        )  # a unit diagonal is never singular
    out: NDArray[Any] = y[:, 0]
    return out
