"""Unit tests of estimator.limit with closed forms: the at-limit estimate |T - I dw/dt| / (W r0),
the lower bound and the interval from the error budget, the decision rules and their timing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.estimator.limit import (
    LIMIT_PARAMETERS,
    ErrorBudget,
    LimitBatch,
    LimitConfig,
    LimitEstimator,
    LimitOutput,
    _batch_slip,
    collect,
    controller_at_limit,
    limit_batch,
    limit_config_from,
    modes_at,
    parse_mode,
)
from wheelrail_monitor.plant.wheelset_params import load_params

P = load_params()
RATE = 200.0
#: A realistic drive (traction, coasting, braking on two rails, sensor errors, a measured axle
#: load); test_analyze_limit records it as a bag.
REALISTIC_SCENARIO: dict[str, object] = {
    "duration": 9.0,
    "speed": 30.0,
    "seed": 21,
    "segments": [{"start": 0.0, "curve": "C_A"}, {"start": 4.5, "curve": "C_C"}],
    "demand": [
        {"start": 0.0, "traction": 0.6},
        {"start": 2.5, "coast": True},
        {"start": 5.0, "traction": 0.3},
        {"start": 7.0, "brake": 0.4},
    ],
    "vehicle": {"axle_load_factor": 1.12},
    "sensors": {"torque_gain": 1.02, "speed_gain": 0.99, "axle_load_topic": True},
}
W, R0, INERTIA = P.axle_load, P.r0, P.I_R + P.I_L


def feed(
    est: LimitEstimator,
    n: int,
    *,
    torque: float | list[float],
    slip: float,
    mode: str | None,
    speed: float = 30.0,
    wdot: float = 0.0,
    t0: float = 0.0,
    load: float | None = None,
    w0: float | None = None,
) -> list[LimitOutput]:
    """n samples; the wheel speed is v (1 + slip) / r0 plus wdot * t (slip seen from the start)."""
    out = []
    base = speed * (1.0 + slip) / R0 if w0 is None else w0
    for k in range(1, n + 1):
        t = t0 + k / RATE
        w = base + wdot * (t - t0)
        T = torque if isinstance(torque, float) else torque[k - 1]
        o = est.push(t, T, w, w, speed, mode, load)
        if o is not None:
            out.append(o)
    return out


def calibrated(config: LimitConfig | None = None) -> LimitEstimator:
    """An estimator whose zero-torque slip is calibrated at 0 (first sample at zero torque)."""
    est = LimitEstimator(P, RATE, config=config)
    est.push(0.0, 0.0, 30.0 / R0, 30.0 / R0, 30.0, "coast:seek", None)
    return est


def rel_sum(b: ErrorBudget, measured: bool) -> tuple[float, float]:
    lw, lg, lr, lp = b.log_bounds(measured)
    return lw + lg + lr, lp


def test_parse_mode() -> None:
    assert parse_mode("brake_limit:hold") == ("brake_limit", "hold")
    assert parse_mode("coast") == ("coast", "")
    assert parse_mode(None) is None
    assert controller_at_limit("traction_limit:hold") is True
    assert controller_at_limit("brake_limit:hold") is True
    assert controller_at_limit("traction_limit:backoff") is False
    assert controller_at_limit("traction:seek") is False
    assert controller_at_limit(None) is None


def test_estimate_at_limit_is_torque_over_load_and_radius() -> None:
    T = 0.2 * W * R0 * 1.0
    est = calibrated()
    out = feed(est, 400, torque=T, slip=0.02, mode="traction_limit:hold")
    pub = [o for o in out if math.isfinite(o.estimate)]
    assert pub, [o.reason for o in out]
    b = ErrorBudget()
    s, lp = rel_sum(b, False)
    for o in pub:
        assert o.estimate == pytest.approx(0.2, abs=1e-12)
        rel = math.sqrt(sum(x * x for x in b.log_bounds(False)) / 3.0)
        assert o.sigma == pytest.approx(math.hypot(0.2 * rel, b.noise), rel=1e-9)
        assert o.low == pytest.approx(0.2 * math.exp(-s) - 2 * b.noise, rel=1e-9)
        assert o.high == pytest.approx(0.2 * math.exp(s + lp) + 2 * b.noise, rel=1e-9)
        assert o.lower_bound == pytest.approx(o.low, rel=1e-9)
        assert o.at_limit and o.reason == ""


def test_first_estimate_after_hold_time() -> None:
    cfg = LimitConfig(hold_time=0.5)
    est = calibrated(cfg)
    out = feed(est, 400, torque=0.1 * W * R0, slip=0.03, mode="brake_limit:hold")
    # the mode counts from the first sample of the hold (t = 1/RATE); outputs every 10 samples
    first = next(o for o in out if math.isfinite(o.estimate))
    assert 0.5 + 1 / RATE <= first.t + 1e-9 < 0.5 + 1 / RATE + 1 / cfg.output_rate
    assert all(o.reason == "limit not held long enough" for o in out if o.t < first.t - 1e-9)


def test_wheel_acceleration_is_taken_off_the_torque() -> None:
    # Braking: the brake torque also decelerates the wheelset, I dw/dt < 0.
    a = -12.0  # [rad/s^2]
    T = -0.3 * W * R0
    est = calibrated()
    out = feed(est, 400, torque=T, slip=-0.03, mode="brake_limit:hold", wdot=a)
    pub = [o for o in out if math.isfinite(o.estimate)]
    want = abs(T - INERTIA * a) / (W * R0)
    assert pub
    for o in pub:
        assert o.estimate == pytest.approx(want, rel=1e-9)
        assert o.used == pytest.approx(-want, rel=1e-9)
    assert want < 0.3  # the wheel's spin-down took part of the brake torque


def test_measured_axle_load_replaces_configured_and_narrows_the_budget() -> None:
    load = 1.12 * W
    T = 0.25 * W * R0
    est = calibrated()
    out = feed(est, 400, torque=T, slip=0.02, mode="traction_limit:hold", load=load)
    o = [x for x in out if math.isfinite(x.estimate)][-1]
    b = ErrorBudget()
    s, lp = rel_sum(b, True)
    assert o.estimate == pytest.approx(T / (load * R0), rel=1e-12)
    assert o.low == pytest.approx(o.estimate * math.exp(-s) - 2 * b.noise, rel=1e-9)
    assert s < rel_sum(b, False)[0] / 3


@pytest.mark.parametrize("mode", ["traction:seek", "coast:seek", "brake:seek", "traction_limit:backoff", "x"])
def test_not_at_limit_nothing_published_but_lower_bound(mode: str) -> None:
    est = calibrated()
    T = 0.15 * W * R0
    out = feed(est, 200, torque=T, slip=0.02, mode=mode)
    assert all(math.isnan(o.estimate) and math.isnan(o.sigma) and not o.at_limit for o in out)
    s, _ = rel_sum(ErrorBudget(), False)
    for o in out[6:]:  # after the bound window (0.25 s) has forgotten the step of the wheel speed
        assert o.lower_bound == pytest.approx(0.15 * math.exp(-s) - 2 * ErrorBudget().noise, rel=1e-9)
        assert o.reason == "not at the limit"


def test_below_min_speed_nothing() -> None:
    est = LimitEstimator(P, RATE)
    out = feed(est, 100, torque=1000.0, slip=0.02, mode="traction_limit:hold", speed=2.0)
    assert all(math.isnan(o.lower_bound) and math.isnan(o.estimate) for o in out)
    assert out[-1].reason == "below min_speed"


def test_slip_corroboration() -> None:
    # the controller claims the limit but the wheel does not slip past its zero-torque slip
    est = calibrated()
    out = feed(est, 400, torque=0.2 * W * R0, slip=0.001, mode="traction_limit:hold")
    assert all(math.isnan(o.estimate) for o in out)
    assert out[-1].reason == "slip does not corroborate"
    # ... unless the corroboration is switched off
    est = calibrated(LimitConfig(use_slip=False))
    out = feed(est, 400, torque=0.2 * W * R0, slip=0.001, mode="traction_limit:hold")
    assert math.isfinite(out[-1].estimate)
    # slip in the wrong direction for a brake torque
    est = calibrated()
    out = feed(est, 400, torque=-0.2 * W * R0, slip=0.02, mode="brake_limit:hold")
    assert all(math.isnan(o.estimate) for o in out)


def test_uncalibrated_slip_offset_is_removed() -> None:
    # a 3 % speed-gain error: free rolling reads -3 % slip; calibrated at zero torque, the slip
    # at the limit is measured from there
    est = LimitEstimator(P, RATE)
    w_free = 30.0 * 0.97 / R0
    est.push(0.0, 0.0, w_free, w_free, 30.0, "coast:seek", None)
    assert est.offset == pytest.approx(-0.03, rel=1e-9)
    out = feed(est, 400, torque=0.2 * W * R0, slip=0.0, mode="traction_limit:hold", w0=w_free * 1.02)
    assert est.slip == pytest.approx(0.97 * 1.02 - 1 + 0.03, rel=1e-9)
    assert math.isfinite(out[-1].estimate)


def test_unsteady_used_adhesion_withheld() -> None:
    n = 400
    T = [0.2 * W * R0 * (1.0 + 0.2 * (1 if (k // 20) % 2 else -1)) for k in range(n)]
    est = calibrated()
    out = feed(est, n, torque=T, slip=0.02, mode="traction_limit:hold")
    assert all(math.isnan(o.estimate) for o in out)
    assert out[-1].reason == "used adhesion not steady"


def test_estimate_is_the_largest_block_mean() -> None:
    # a slow small oscillation (within the steadiness limit): the estimate is the largest 50 ms
    # block mean of the window (the rail carried it), the interval widened by the spread
    n = 400
    T = [0.3 * W * R0 * (1.0 + 0.01 * math.sin(2 * math.pi * 2.0 * k / RATE)) for k in range(n)]
    est = calibrated()
    out = feed(est, n, torque=T, slip=0.02, mode="traction_limit:hold")
    o = out[-1]
    k = round(o.t * RATE)  # T[k - 1] is the torque of the sample at o.t
    x = np.array(T[k - 100 : k]) / (W * R0)
    blocks = x.reshape(10, 10).mean(axis=1)
    assert o.estimate == pytest.approx(blocks.max(), rel=1e-12)
    assert o.estimate > x.mean()


def test_without_controller_state() -> None:
    est = calibrated()
    out = feed(est, 400, torque=0.2 * W * R0, slip=0.02, mode=None)
    assert all(math.isnan(o.estimate) for o in out)
    assert out[-1].reason == "no controller state"
    assert math.isfinite(out[-1].lower_bound)
    # secant fallback: |mu| / slip = 0.2 / 0.02 = 10 <= 25: at the limit
    est = calibrated(LimitConfig(fallback="secant"))
    out = feed(est, 400, torque=0.2 * W * R0, slip=0.02, mode=None)
    assert out[-1].estimate == pytest.approx(0.2, rel=1e-12)
    # in the linear region, 0.2 / 0.004 = 50 > 25: not
    est = calibrated(LimitConfig(fallback="secant"))
    out = feed(est, 400, torque=0.2 * W * R0, slip=0.004, mode=None)
    assert math.isnan(out[-1].estimate)


def test_batch_equals_streaming() -> None:
    rng = np.random.default_rng(3)
    n = 1200
    t = np.arange(1, n + 1) / RATE
    torque = 0.2 * W * R0 * (1 + 0.005 * rng.standard_normal(n))
    torque[:50] = 0.0
    w = np.full(n, 30.0 * 1.02 / R0)
    w[:50] = 30.0 / R0
    modes: list[str | None] = [None, *["coast:seek"] * 49, *["traction_limit:hold"] * 600]
    modes += ["traction:seek"] * (n - 650)
    loads = np.full(n, np.nan)
    loads[300:] = 1.05 * W
    b = limit_batch(P, RATE, t, torque, w, w, np.full(n, 30.0), modes, loads)
    est = LimitEstimator(P, RATE)
    rows = [
        o
        for k in range(n)
        if (o := est.push(t[k], torque[k], w[k], w[k], 30.0, modes[k], None if k < 300 else 1.05 * W)) is not None
    ]
    assert len(rows) == len(b.t) == n // 10
    np.testing.assert_array_equal(b.estimate, [o.estimate for o in rows])
    # the bound window is summed pairwise in the batch, by math.fsum in the stream: to round-off
    np.testing.assert_allclose(b.lower_bound, [o.lower_bound for o in rows], rtol=1e-12, atol=1e-15)
    assert np.isfinite(b.estimate).sum() > 0 and np.isnan(b.estimate).sum() > 0


@pytest.mark.parametrize(
    "kw",
    [
        {"window": 0.0},
        {"hold_time": -1.0},
        {"fallback": "guess"},
        {"output_rate": float("nan")},
        {"min_slip": -0.1},
    ],
)
def test_bad_config(kw: dict[str, object]) -> None:
    with pytest.raises(ConfigError, match=next(iter(kw))):
        LimitConfig(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("kw", [{"axle_load": 0.6}, {"torque_gain": -0.1}, {"noise": -1.0}])
def test_bad_budget(kw: dict[str, float]) -> None:
    with pytest.raises(ConfigError, match=next(iter(kw))):
        ErrorBudget(**kw)


def test_rate_not_multiple_of_output() -> None:
    with pytest.raises(ConfigError, match="multiple"):
        LimitEstimator(P, 155.0)


def test_modes_at_forward_fills() -> None:
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    got = modes_at(t, np.array([0.5, 1.6]), ["traction:seek", "traction_limit:hold"])
    assert got == [None, "traction:seek", "traction:seek", "traction:seek", "traction_limit:hold"]
    assert modes_at(t, np.array([0.5, 1.6]), ["a", "b"], tol=0.1)[3] == "b"
    assert modes_at(t, np.zeros(0), []) == [None] * 5


def test_config_from_node_parameters() -> None:
    # the documented defaults are the dataclasses' defaults
    assert limit_config_from({}) == LimitConfig()
    cfg = limit_config_from({"hold_time": 0.5, "budget_axle_load": 0.1, "fallback": "secant"})
    assert cfg.hold_time == 0.5 and cfg.budget.axle_load == 0.1 and cfg.fallback == "secant"
    for bad, key in (
        ({"hold_tim": 0.5}, "hold_tim"),
        ({"min_slip": 0.5}, "min_slip"),
        ({"budget_radius": True}, "budget_radius"),
        ({"fallback": "guess"}, "fallback"),
    ):
        with pytest.raises(ConfigError, match=key):
            limit_config_from(bad)
    assert all(lo <= d <= hi for d, _, lo, hi in LIMIT_PARAMETERS.values())


def test_running_mean_of_the_early_warning() -> None:
    # the mean of the samples so far, then an exponential mean of n samples (estimator.early)
    from wheelrail_monitor.estimator.early import running_mean

    x = np.array([3.0, 1.0, 2.0, 6.0, 0.0, 0.0])
    m = running_mean(x, 3)
    want = [3.0, 2.0, 2.0]
    for v in x[3:]:
        want.append(want[-1] + (v - want[-1]) / 3)
    np.testing.assert_allclose(m, want, rtol=1e-12)
    np.testing.assert_allclose(running_mean(np.full(50, 0.005), 10), 0.005, rtol=1e-12)
    assert len(running_mean(np.zeros(0), 5)) == 0


def test_started_in_traction_the_controller_state_rules_until_the_slip_is_calibrated() -> None:
    """A fis_estimator (re)started mid-traction has never seen the zero-torque slip: the slip is
    no evidence either way then, and the estimate follows the controller state alone."""
    est = LimitEstimator(P, RATE)
    out = feed(est, 400, torque=0.2 * W * R0, slip=0.02, mode="traction_limit:hold")
    assert est.offset is None
    assert out[-1].estimate == pytest.approx(0.2, rel=1e-3)
    assert out[-1].reason == ""


# -- limit_batch (vectorised) against the streaming LimitEstimator -----------------------------


def stream_reference(
    rate: float,
    t: np.ndarray,
    torque: np.ndarray,
    omega_R: np.ndarray,
    omega_L: np.ndarray,
    speed: np.ndarray,
    mode: list[str | None] | None,
    axle_load: np.ndarray | None,
    config: LimitConfig | None,
) -> LimitBatch:
    """The reference: LimitEstimator.push once per sample (what limit_batch was before it was vectorised)."""
    est = LimitEstimator(P, rate, config=config)
    rows = []
    for k in range(len(t)):
        load = None if axle_load is None or math.isnan(axle_load[k]) else float(axle_load[k])
        m = None if mode is None else mode[k]
        o = est.push(float(t[k]), float(torque[k]), float(omega_R[k]), float(omega_L[k]), float(speed[k]), m, load)
        if o is not None:
            rows.append(o)
    return collect(rows)


def assert_same_outputs(got: LimitBatch, want: LimitBatch) -> None:
    assert len(got.t) == len(want.t)
    for f in ("t", "estimate", "sigma", "low", "high", "lower_bound", "used"):
        g, w = getattr(got, f), getattr(want, f)
        assert g.dtype == np.float64 and g.shape == w.shape, f
        np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-12, equal_nan=True, err_msg=f)
    assert got.at_limit.dtype == np.bool_
    np.testing.assert_array_equal(got.at_limit, want.at_limit)
    assert got.reason == want.reason


KINDS = ("hold", "hold", "hold", "hold", "hold_bad", "ramp", "coast", "coast", "none")


def random_inputs(
    rng: np.random.Generator, n: int, rate: float, *, modes: bool = True, stamps: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str | None] | None, np.ndarray]:
    """Stretches of 0.05-2 s, each a controller state (``traction_limit:hold``, ``brake_limit:hold``,
    ``traction:ramp``, ``coast:seek``, None) with a torque, a slip and a load that fit it or do not
    (slip too small or the wrong way, a torque ripple too large to be steady), zero-torque stretches
    (calibration), NaN wheel speeds and speeds, NaN/inf/negative/zero loads, a speed crossing
    min_speed, repeated stamps (dt = 0) and an occasional step back in time."""
    t = np.arange(1, n + 1) / rate
    if stamps:
        same = np.flatnonzero(rng.random(n) < 0.02)
        same = same[same > 0]
        t[same] = np.nan
        t = np.fmax.accumulate(t)  # a repeated stamp: the previous sample's
        for k in rng.integers(1, max(n, 2), size=rng.integers(0, 3)).tolist():  # a step back
            t[k:] -= rng.uniform(0.0, 0.4)
    v_true = 30.0 + 2.0 * np.sin(2 * np.pi * np.arange(n) / rate / 7.0)
    torque, slip, load = np.zeros(n), np.zeros(n), np.full(n, np.nan)
    nan_rate = np.zeros(n)
    mode: list[str | None] = []
    k = 0
    while k < n:
        kind = KINDS[int(rng.integers(len(KINDS)))] if k or rng.random() < 0.5 else "coast"
        sign = -1.0 if rng.random() < 0.35 else 1.0
        m = int(rng.uniform(0.3, 2.0) * rate) if kind == "hold" else int(rng.uniform(0.05, 1.5) * rate)
        s = slice(k, min(n, k + m))
        ln = s.stop - s.start
        level = rng.uniform(0.05, 0.4)
        ripple = rng.choice([0.002, 0.005, 0.01, 0.2], p=[0.3, 0.3, 0.25, 0.15])
        mu_k = sign * level * (1.0 + ripple * rng.standard_normal(ln))
        if rng.random() < 0.2:  # an exactly constant torque
            mu_k = np.full(ln, sign * level)
        sl = rng.uniform(0.01, 0.05)
        if kind == "hold_bad":
            sl = rng.choice([0.001, -0.02])
        elif kind == "ramp":
            sl = 0.004
        name: str | None = {"ramp": "traction:ramp", "coast": "coast:seek", "none": None}.get(kind)
        if kind in ("hold", "hold_bad"):
            name = "traction_limit:hold" if sign > 0 else "brake_limit:hold"
        if kind == "coast" or (kind == "none" and rng.random() < 0.3):
            mu_k, sl = np.zeros(ln), 0.0
            if rng.random() < 0.5:
                mu_k = 1e-4 * rng.standard_normal(ln)  # below zero_torque
        torque[s] = mu_k * W * R0
        slip[s] = sign * sl * (1 + 0.002 * rng.standard_normal(ln))
        load[s] = rng.choice([np.nan, np.nan, np.inf, -1.0, 0.0, 1.1 * W, 0.9 * W])
        if rng.random() < 0.1:  # slow
            v_true[s] = rng.uniform(0.5, 4.0)
        if rng.random() < 0.2:
            nan_rate[s] = 0.03
        mode += [name] * ln
        k = s.stop
    offset = rng.uniform(-0.03, 0.03)
    speed = v_true + 0.05 * rng.standard_normal(n)  # measured
    base = v_true * (1.0 + offset + slip) / R0
    wr = base + 2e-4 * rng.standard_normal(n)
    wl = base + 2e-4 * rng.standard_normal(n)
    for a in (wr, wl):
        a[rng.random(n) < nan_rate] = np.nan
    speed[rng.random(n) < 0.002] = np.nan
    return t, torque, wr, wl, speed, (mode if modes else None), load


CONFIGS: dict[str, LimitConfig] = {
    "default": LimitConfig(),
    "secant": LimitConfig(fallback="secant"),
    "no_slip": LimitConfig(use_slip=False),
    "no_steadiness": LimitConfig(use_steadiness=False, fallback="secant"),
    "short": LimitConfig(hold_time=0.0, settle_time=0.0, calibration_delay=0.0, zero_torque=0.02),
    "odd_windows": LimitConfig(window=0.33, bound_window=0.123, hold_time=0.1, settle_time=0.05, output_rate=50.0),
    "long": LimitConfig(window=2.0, bound_window=1.0, calibration_tau=0.1, steadiness=0.5, min_slip=0.0),
}


@pytest.mark.parametrize("rate", [200.0, 1000.0])
@pytest.mark.parametrize("name", sorted(CONFIGS))
@pytest.mark.parametrize("seed", range(4))
def test_limit_batch_equals_the_streaming_estimator(rate: float, name: str, seed: int) -> None:
    rng = np.random.default_rng([seed, int(rate), sorted(CONFIGS).index(name)])
    cfg = CONFIGS[name]
    n = int(rng.integers(int(6 * rate), int(15 * rate)))
    args = random_inputs(rng, n, rate, modes=seed != 3, stamps=seed != 2)
    got = limit_batch(P, rate, *args, config=cfg)
    want = stream_reference(rate, *args, cfg)
    assert_same_outputs(got, want)
    assert len(got.t) == n // cfg.samples(rate)[2]
    if seed != 3:  # with the controller state, an estimate is published and withheld
        assert got.at_limit.any() and not got.at_limit.all()


def test_limit_batch_covers_every_branch() -> None:
    """The randomised inputs reach every reason of the chain (else the equivalence is weak)."""
    seen: set[str] = set()
    secant_without_modes = 0
    for name in ("default", "secant", "long"):
        for seed in range(4):
            rng = np.random.default_rng([seed, 200, sorted(CONFIGS).index(name)])
            n = int(rng.integers(int(6 * RATE), int(15 * RATE)))
            args = random_inputs(rng, n, RATE, modes=seed != 3, stamps=seed != 2)
            b = limit_batch(P, RATE, *args, config=CONFIGS[name])
            seen |= set(b.reason)
            if name == "secant" and seed == 3:
                secant_without_modes = int(b.at_limit.sum())
    assert secant_without_modes > 0  # the secant fallback publishes from the slip alone
    assert seen == {
        "",
        "below min_speed",
        "no controller state",
        "not at the limit",
        "limit not held long enough",
        "slip does not corroborate",
        "no samples",
        "used adhesion not steady",
    }


@pytest.mark.parametrize("n", [0, 1, 5, 9, 10, 11, 49, 50, 51, 120])
@pytest.mark.parametrize("name", ["default", "odd_windows", "secant"])
def test_limit_batch_short_arrays(n: int, name: str) -> None:
    """Fewer samples than a decimation, than the bound window, than the estimate window; empty."""
    cfg = CONFIGS[name]
    rng = np.random.default_rng(n)
    t, torque, wr, wl, speed, mode, load = random_inputs(rng, max(n, 1), RATE)
    args = (t[:n], torque[:n], wr[:n], wl[:n], speed[:n])
    hold: list[str | None] = ["traction_limit:hold"] * n
    cases: list[tuple[list[str | None] | None, np.ndarray | None]] = [
        (mode[:n] if mode else None, load[:n]),
        (None, None),
        (hold, None),
    ]
    for m, ld in cases:
        got = limit_batch(P, RATE, *args, m, ld, config=cfg)
        assert_same_outputs(got, stream_reference(RATE, *args, m, ld, cfg))
        assert len(got.t) == n // cfg.samples(RATE)[2] and len(got.reason) == len(got.t)


def test_limit_batch_calibration_and_stale_slip() -> None:
    """The zero-torque calibration recursion (first_order) and the slip a non-finite sample leaves
    behind: an output on a NaN wheel speed checks the slip of the sample before it."""
    n = 2000
    rng = np.random.default_rng(11)
    t = np.arange(1, n + 1) / RATE
    torque = np.where((np.arange(n) // 300) % 2 == 0, 0.0, 0.25 * W * R0)
    c = -0.02 + 0.004 * rng.standard_normal(n)  # a noisy free-rolling slip
    w = 30.0 * (1.0 + c + np.where(torque > 0, 0.03, 0.0)) / R0
    w[rng.random(n) < 0.005] = np.nan
    w[[9, 19, 29, 309, 319]] = np.nan  # on outputs
    modes: list[str | None] = ["coast:seek" if T == 0 else "traction_limit:hold" for T in torque]
    args = (t, torque, w, w.copy(), np.full(n, 30.0), modes, None)
    got = limit_batch(P, RATE, *args)
    assert_same_outputs(got, stream_reference(RATE, *args, None))
    est = LimitEstimator(P, RATE)
    for k in range(n):
        est.push(t[k], torque[k], w[k], w[k], 30.0, modes[k], None)
    assert est.offset is not None and abs(est.offset + 0.02) < 0.003  # calibrated on the noisy slip
    assert got.at_limit.any()


def test_limit_batch_equals_the_lockstep_run() -> None:
    """The realistic case: the samples of a lockstep run (controller in the loop, traction and
    braking on two rails, sensor errors, a measured axle load) give the lockstep's own outputs."""
    from wheelrail_monitor.estimator.pipeline import run_lockstep
    from wheelrail_monitor.plant.scenario import scenario_from_mapping

    samples: list = []
    res = run_lockstep(P, scenario_from_mapping(REALISTIC_SCENARIO), samples=samples)
    assert res.limit is not None
    s = [x for x, _ in samples]
    got = limit_batch(
        P,
        RATE,
        np.array([x.t for x in s]),
        np.array([x.torque for x in s]),
        np.array([x.omega_R for x in s]),
        np.array([x.omega_L for x in s]),
        np.array([x.speed for x in s]),
        [m for _, m in samples],
        np.full(len(s), 1.12 * W),
    )
    assert_same_outputs(got, res.limit)
    assert 20 < int(got.at_limit.sum()) < len(got.t) - 20


@pytest.mark.parametrize("seed", range(3))
def test_batch_slip_is_the_streaming_slip(seed: int) -> None:
    """The calibration recursion sample by sample: the slip ``_slip`` returns, ``self.slip`` (stale
    over a non-finite sample) and whether the offset is calibrated, to round-off."""
    rng = np.random.default_rng([seed, 7])
    cfg = LimitConfig(calibration_tau=rng.uniform(0.05, 2.0), calibration_delay=rng.uniform(0.0, 0.5))
    n = 3000
    t, torque, wr, wl, speed, _, load = random_inputs(rng, n, RATE)
    est = LimitEstimator(P, RATE, config=cfg)
    now, state, calibrated = [], [], []
    for k in range(n):
        ld = None if math.isnan(load[k]) else float(load[k])
        w = 0.5 * (wr[k] + wl[k])
        v = max(speed[k], 1.0)
        est.push(t[k], torque[k], wr[k], wl[k], speed[k], "coast:seek", ld)
        now.append(est.slip if math.isfinite((R0 * w - v) / v) else math.nan)
        state.append(est.slip)
        calibrated.append(est.offset is not None)
    ok = np.isfinite(load) & (load > 0)
    ratio = torque / (np.where(ok, load, W) * R0)
    ref = LimitEstimator(P, RATE, config=cfg)
    got = _batch_slip(ref, t, 0.5 * (wr + wl), speed, ratio, np.arange(n), True)
    np.testing.assert_allclose(got[0], now, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got[1], state, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(got[2], calibrated)
    assert np.isnan(now).any() and np.isfinite(now).sum() > n // 2 and any(calibrated)
    assert np.ptp(np.asarray(state)[np.isfinite(state)]) > 0.01  # holds and coasts


@pytest.mark.parametrize("fallback", ["withhold", "secant"])
def test_limit_batch_signed_zeros(fallback: str) -> None:
    """An exactly zero torque at an exactly constant wheel speed: the used adhesion is -0.0 for a
    torque of -0.0, which math.fsum sums to +0.0 (its sign picks the slip's direction; a sum
    that kept -0.0 would not corroborate), and ``copysign(1, 0.0)`` (not ``sign``) is the secant
    fallback's direction (``|mu| <= secant_max * slip`` holds for mu = 0: "at the limit")."""
    n = 400
    t = np.arange(1, n + 1) / RATE
    torque = np.full(n, -0.0 if fallback == "withhold" else 0.0)
    torque[0] = 0.0
    w = np.full(n, 30.0 * 1.02 / R0)
    w[0] = 30.0 / R0  # calibrated at 0 on the first sample, then 2 % slip
    modes: list[str | None] | None = ["coast:seek", *["traction_limit:hold"] * (n - 1)]
    if fallback == "secant":
        modes = None
    cfg = LimitConfig(calibration_tau=1000.0, fallback=fallback)
    args = (t, torque, w, w, np.full(n, 30.0), modes, None)
    got = limit_batch(P, RATE, *args, config=cfg)
    want = stream_reference(RATE, *args, cfg)
    assert_same_outputs(got, want)
    assert want.at_limit[-1] and want.estimate[-1] == 0.0
