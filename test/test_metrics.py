"""estimator.metrics: settling time and steady error per segment, against closed forms, and the
definitions run and analyze used before (now one)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from wheelrail_monitor.estimator.metrics import SETTLE_TOL, segment_stats, settling_time, truth_segments

DT = 0.0625  # dyadic: instants and their differences are exact in binary


def test_exponential_approach_closed_form() -> None:
    """est = truth + c exp(-t/tau): settles at the first instant with c exp(-t/tau) <= tol."""
    t = np.arange(1, 161) * DT  # 0.0625 .. 10 s
    truth = np.full(len(t), 0.3)
    c, tau = 0.1, 0.8
    est = truth + c * np.exp(-t / tau)
    t_cross = tau * math.log(c / SETTLE_TOL)  # 1.2876 s
    k = int(np.ceil(t_cross / DT)) - 1  # first instant at or after the crossing
    assert t[k] >= t_cross > t[k - 1]
    (s,) = segment_stats(t, est, truth, [(0.0, 11.0, "C_x")])
    assert s.settling_time == t[k] == settling_time(t, est, truth)
    e = c * np.exp(-t[k:] / tau)
    # geometric series: mean of c q^j, q = exp(-DT/tau)
    q = math.exp(-DT / tau)
    n = len(t) - k
    mean_closed = c * math.exp(-t[k] / tau) * (1 - q**n) / (1 - q) / n
    assert s.steady_error == pytest.approx(mean_closed, rel=1e-12)
    assert s.steady_error == pytest.approx(float(np.mean(e)), rel=1e-12)
    assert s.max_error == pytest.approx(c * math.exp(-t[k] / tau), rel=1e-12)
    assert s.steady_mean == pytest.approx(0.3 + mean_closed, rel=1e-12)
    assert (s.samples, s.estimates, s.settled, s.truth, s.name) == (160, 160, n, 0.3, "C_x")


def test_settled_from_the_first_instant_counts_from_the_segment_start() -> None:
    t = np.arange(1, 41) * DT
    est = np.full(40, 0.21)
    truth = np.full(40, 0.2)
    (s,) = segment_stats(t, est, truth, [(0.0, 3.0, "a")])
    assert s.settling_time == DT  # max(0, t_first - start)
    assert s.settled == 40 and s.steady_error == pytest.approx(0.01) and s.max_error == pytest.approx(0.01)
    (s,) = segment_stats(t, est, truth, [(t[0], 3.0, "a")])
    assert s.settling_time == 0.0


def test_never_settled_and_empty_segments() -> None:
    t = np.arange(1, 41) * DT
    truth = np.full(40, 0.2)
    est = truth.copy()
    est[-1] = 0.3  # the last instant outside: never settled
    a, b = segment_stats(t, est, truth, [(0.0, 10.0, "a"), (10.0, 20.0, "empty")])
    assert math.isinf(a.settling_time) and a.settled == 0
    assert all(math.isnan(x) for x in (a.steady_error, a.max_error, a.steady_mean))
    assert a.samples == 40 and a.truth == 0.2
    assert b.samples == 0 and b.estimates == 0 and math.isinf(b.settling_time) and math.isnan(b.truth)
    assert segment_stats([], [], [], [(0.0, 1.0, "x")])[0].samples == 0
    assert segment_stats(t, est, truth, []) == ()
    assert math.isinf(settling_time([], [], []))


def test_nan_estimate_counts_as_outside_the_band() -> None:
    t = np.arange(1, 41) * DT
    truth = np.full(40, 0.2)
    est = truth.copy()
    est[9] = np.nan
    (s,) = segment_stats(t, est, truth, [(0.0, 10.0, "a")])
    assert s.settling_time == t[10] and s.settled == 30 and s.estimates == 39
    assert s.steady_error == 0.0 and s.steady_mean == pytest.approx(0.2)
    # a NaN truth is not scored: the instant is left out (analyze's instants next to a change of
    # the unstamped truth), not counted as outside the band
    truth_nan = truth.copy()
    truth_nan[-1] = np.nan
    (u,) = segment_stats(t, truth, truth_nan, [(0.0, 10.0, "a")])
    assert u.samples == 39 and u.settling_time == t[0] and u.steady_error == 0.0


@pytest.mark.parametrize("tol", [0.005, 0.02, 0.05])
def test_band_edge_is_inside(tol: float) -> None:
    t = np.arange(1, 9) * DT
    truth = np.full(8, 0.25)  # 0.25 and 0.25 + 2^-k are exact
    est = truth + np.array([0.5, 0.25, 0.125, 0.0625, 0.03125, 0.015625, 0.0078125, 0.00390625])
    (s,) = segment_stats(t, est, truth, [(0.0, 1.0, "a")], tol=tol)
    k = int(np.argmax(est - truth <= tol))
    assert s.settling_time == t[k]


def test_steps_of_the_truth_give_one_segment_each() -> None:
    t = np.arange(1, 321) * DT  # 20 s
    truth = np.where(t < 10.0, 0.4, 0.03)
    est = truth + 0.05 * np.exp(-(t - np.where(t < 10.0, 0.0, 10.0)))
    bounds = truth_segments(t, truth, start=0.0, end=t[-1] + 1e-9)
    assert bounds == [(0.0, 10.0, 0.4), (10.0, t[-1] + 1e-9, 0.03)]
    s1, s2 = segment_stats(t, est, truth, [(a, b, f"mu={v:.3f}") for a, b, v in bounds])
    t_cross = math.log(0.05 / SETTLE_TOL)  # 0.916 s after each step
    assert s1.settling_time == pytest.approx(np.ceil(t_cross / DT) * DT)
    assert s2.settling_time == pytest.approx(np.ceil(t_cross / DT) * DT)
    assert (s1.truth, s2.truth, s1.name, s2.name) == (0.4, 0.03, "mu=0.400", "mu=0.030")
    assert s1.samples + s2.samples == len(t)


def test_truth_segments() -> None:
    tt = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    tv = np.array([0.4, 0.4, 0.1, 0.1, 0.4])
    assert truth_segments(tt, tv, start=0.0, end=1.0) == [(0.0, 0.3, 0.4), (0.3, 0.5, 0.1), (0.5, 1.0, 0.4)]
    # the first segment starts where the caller says (e.g. the start of the data), not at the first message
    assert truth_segments(tt, tv, start=0.15, end=0.5) == [(0.15, 0.3, 0.4), (0.3, 0.5, 0.1)]
    assert truth_segments([], [], start=0.0, end=1.0) == []
    assert truth_segments([0.0], [0.2], start=0.0, end=2.0) == [(0.0, 2.0, 0.2)]


# ------------------------------------------------------------- the earlier definitions (reference)
def _run_summary_reference(t, est, truth, bounds):
    """LiveView.summary in app/run before metrics: (settling, steady error) per segment."""
    rows = []
    for a, b, _ in bounds:
        ts = settling_time(t, est, truth, start=a, end=b)
        sel = (t >= a + (ts if math.isfinite(ts) else 0.0)) & (t < b)
        err = float(np.mean(np.abs(est[sel] - truth[sel]))) if math.isfinite(ts) and sel.any() else math.nan
        rows.append((ts, err))
    return rows


def _analyze_segments_reference(t, est, truth, bounds):
    """analyze._segments before metrics: (settling, steady error, steady mean, estimates)."""
    rows = []
    for s, e, _ in bounds:
        sel = (t >= s) & (t < e)
        ts = settling_time(t, est, truth, tol=SETTLE_TOL, start=s, end=e)
        if math.isfinite(ts):
            after = sel & (t >= s + ts) & np.isfinite(est)
            err = float(np.mean(np.abs(est[after] - truth[after]))) if np.any(after) else math.nan
            mean = float(np.mean(est[after])) if np.any(after) else math.nan
        else:
            err = mean = math.nan
        rows.append((ts, err, mean, int(np.sum(sel & np.isfinite(est)))))
    return rows


@pytest.mark.parametrize("seed", [0, 1, 5, 11, 2026])
def test_run_and_analyze_definitions_are_now_one(seed: int) -> None:
    rng = np.random.default_rng(seed)
    t = np.arange(1, 801) * DT  # 50 s
    edges = np.sort(rng.choice(np.arange(16, 784), 3, replace=False)) * DT
    peaks = rng.uniform(0.03, 0.4, 4)
    seg = np.searchsorted(edges, t, side="right")
    truth = peaks[seg]
    since = t - np.r_[0.0, edges][seg]
    est = truth + rng.choice([-1, 1]) * 0.08 * np.exp(-since / rng.uniform(0.3, 2.0)) + rng.normal(0, 0.004, len(t))
    est[rng.random(len(t)) < 0.02] = np.nan  # a few invalid estimates
    bounds = [(a, b, f"s{i}") for i, (a, b) in enumerate(zip(np.r_[0.0, edges], np.r_[edges, 51.0], strict=True))]
    stats = segment_stats(t, est, truth, bounds)
    for s, (ts_run, err_run), (ts_an, err_an, mean_an, n_an) in zip(
        stats,
        _run_summary_reference(t, est, truth, bounds),
        _analyze_segments_reference(t, est, truth, bounds),
        strict=True,
    ):
        assert s.settling_time == ts_run == ts_an
        assert_allclose([s.steady_error, s.steady_error, s.steady_mean], [err_run, err_an, mean_an], rtol=1e-15)
        assert s.estimates == n_an
