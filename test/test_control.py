"""Traction controller: finds and holds the saturation region of curves it does not know."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from wheelrail_monitor.control import IDLE_ADHESION, JOIN_MAX_WAIT, Mode, PiTuning, TractionController
from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.plant.creep import BUILTIN_PEAKS, CreepCurve, builtin_curves, curve_from_peak
from wheelrail_monitor.plant.scenario import Scenario, Segment, VehicleTruth, scenario_from_mapping
from wheelrail_monitor.plant.simulate import Sample, Simulator
from wheelrail_monitor.plant.wheelset_params import load_params


def falling_limit(c: CreepCurve) -> float:
    """Creepage beyond the peak where the curve has fallen to 95 % of its peak ("deep" beyond)."""
    s = c.peak_creep
    while c.ratio(s) > 0.95 * c.peak_adhesion:
        s *= 1.001
    return s


def closed_loop(scenario: Scenario) -> tuple[list[Sample], TractionController]:
    p = load_params()
    sim = Simulator(p, scenario)
    ctl = TractionController(p)
    out = list(sim.run(lambda s: ctl.update(s.t, s.omega_R, s.omega_L, s.speed)))
    return out, ctl


def settle_time(samples: list[Sample], c: CreepCurve, t0: float = 0.0) -> float | None:
    """First time after which the adhesion used stays >= 97 % of the peak (saturation region)."""
    ok = [s.adhesion_used >= 0.97 * c.peak_adhesion for s in samples]
    for i in range(len(ok)):
        if all(ok[i:]):
            return samples[i].t - t0
    return None


def one_curve(c: CreepCurve, speed: float, duration: float = 4.0) -> Scenario:
    curves = dict(builtin_curves())
    curves[c.name] = c
    return Scenario(duration=duration, speed=speed, seed=1, segments=(Segment(0.0, c.name),), curves=curves)


@pytest.mark.parametrize("speed", [15.0, 30.0, 50.0])
@pytest.mark.parametrize("name", list(BUILTIN_PEAKS))
def test_settles_in_saturation_within_2s_on_every_builtin_curve(name: str, speed: float) -> None:
    c = builtin_curves()[name]
    samples, ctl = closed_loop(one_curve(c, speed))
    t = settle_time(samples, c)
    assert t is not None and t <= 2.0, f"{name} at {speed} m/s: settle {t}"
    assert max(s.creep for s in samples) < falling_limit(c), "ran deep into the falling region"
    assert ctl.mode is Mode.HOLD


@pytest.mark.parametrize("peak", np.random.default_rng(21).uniform(0.02, 0.45, 10).round(4).tolist())
def test_settles_on_random_peaks(peak: float) -> None:
    c = curve_from_peak("random", peak)
    speed = float(np.random.default_rng(int(peak * 1e4)).uniform(15, 50))
    samples, _ = closed_loop(one_curve(c, speed))
    t = settle_time(samples, c)
    assert t is not None and t <= 2.0
    assert max(s.creep for s in samples) < falling_limit(c)


@pytest.mark.parametrize("name", ["C_A", "C_F", "C_C", "C_H"])
def test_steady_torque_at_saturation_is_mu_N_r0(name: str) -> None:
    p = load_params()
    c = builtin_curves()[name]
    samples, _ = closed_loop(one_curve(c, 30.0, duration=3.0))
    torque = np.mean([s.torque for s in samples[-100:]])
    assert torque == pytest.approx(c.peak_adhesion * p.axle_load * p.r0, rel=0.015)


@pytest.mark.parametrize(("first", "second"), [("C_A", "C_H"), ("C_H", "C_A"), ("C_F", "C_C"), ("C_D", "C_B")])
def test_follows_a_change_of_rail_condition(first: str, second: str) -> None:
    sc = scenario_from_mapping(
        {"duration": 6.0, "segments": [{"start": 0, "curve": first}, {"start": 3.0, "curve": second}]}
    )
    samples, _ = closed_loop(sc)
    after = [s for s in samples if s.t > 3.0]
    t = settle_time(after, sc.curves[second], t0=3.0)
    assert t is not None and t <= 2.0


def test_backward_time_keeps_torque() -> None:
    ctl = TractionController(load_params())
    ctl.update(0.0, 65.2, 65.2, 30.0)
    tq = ctl.update(0.005, 65.3, 65.3, 30.0)
    assert ctl.update(0.004, 70.0, 70.0, 30.0) == tq


@pytest.mark.parametrize(
    "bad",
    [{"crossover": 0.0}, {"ramp_rate": -1.0}, {"restart_fraction": 1.5}, {"settle_time": -0.1}, {"peak_mismatch": 1.0}],
)
def test_tuning_validation(bad: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(bad))):
        PiTuning(**bad)
    with pytest.raises(ConfigError):
        PiTuning(**bad)


def restarted(
    name: str, radius: float, hold: float, *, at_rest: bool, t_kill: float = 4.0, tuning: PiTuning | None = None
) -> tuple[list[Sample], TractionController]:
    """A controller killed at ``t_kill`` at the peak: its last torque stays on the wheelset for
    ``hold`` s, then a fresh controller (``reset(at_rest=...)``, ``tuning``) takes over for 6 s."""
    p = load_params()
    sc = replace(
        one_curve(builtin_curves()[name], 30.0, duration=t_kill + hold + 6.0),
        vehicle=VehicleTruth(wheel_radius_factor=radius),
    )
    sim = Simulator(p, sc)
    ctl = TractionController(p)
    torque, samples = 0.0, []
    for _ in range(int(round(sc.duration / sim.dt))):
        s = sim.step(torque)
        samples.append(s)
        if s.t >= t_kill + hold and s.t - sim.dt < t_kill + hold:
            ctl = TractionController(p, tuning=tuning)
            ctl.reset(at_rest=at_rest)
        if s.t < t_kill or s.t >= t_kill + hold:
            torque = ctl.update(s.t, s.omega_R, s.omega_L, s.speed)
    return samples, ctl


@pytest.mark.parametrize("hold", [0.5, 2.0])
@pytest.mark.parametrize("radius", [1.0, 0.99, 1.01])
@pytest.mark.parametrize("name", ["C_A", "C_B", "C_F", "C_H"])
def test_a_controller_joining_a_running_drive_finds_the_peak_again(name: str, radius: float, hold: float) -> None:
    """Restarted while the wheelset carries the dead controller's torque (up to the peak's
    creepage, more after ``hold`` s uncontrolled): not calibrated from that first sample but
    once the torque is off, it is in saturation again within 4 s of taking over, with or
    without a worn wheel's creepage offset."""
    c = builtin_curves()[name]
    samples, ctl = restarted(name, radius, hold, at_rest=False)
    took_over = 4.0 + hold
    # calibrated once the torque was off: the worn wheel's creepage, not the peak's (C_B: 5 %)
    assert ctl.offset == pytest.approx(1 / radius - 1, abs=5e-4)
    t = settle_time([s for s in samples if s.t >= took_over], c, t0=took_over)
    assert t is not None and t <= 4.0, f"{name}, radius x{radius}, {hold} s uncontrolled: settle {t}"
    assert ctl.mode is Mode.HOLD


def test_a_first_sample_under_torque_taken_as_at_rest_moves_the_hold_below_the_peak() -> None:
    """Why ``at_rest=False`` exists: the old restart took C_B's peak creepage for the offset and,
    without the re-seek of a hold settled below the seek's maximum (``peak_mismatch``, here made
    all but inert), held below the peak; that re-seek now also rescues such a hold."""
    c = builtin_curves()["C_B"]
    samples, ctl = restarted("C_B", 1.0, 0.5, at_rest=True, tuning=PiTuning(peak_mismatch=0.99))
    assert ctl.offset == pytest.approx(c.peak_creep, rel=0.1)
    assert np.mean([s.adhesion_used for s in samples[-200:]]) < 0.9 * c.peak_adhesion
    samples, ctl = restarted("C_B", 1.0, 0.5, at_rest=True)
    assert ctl.offset == pytest.approx(c.peak_creep, rel=0.1)  # still wrong ...
    assert np.mean([s.adhesion_used for s in samples[-200:]]) > 0.97 * c.peak_adhesion  # ... but left


def test_a_joining_controller_with_noisy_wheel_speeds_does_not_keep_the_torque_off() -> None:
    """Wheel-speed noise that keeps the observed adhesion above ``IDLE_ADHESION``: the join
    calibrates after ``JOIN_MAX_WAIT`` at zero torque anyway, and the seeker finds the peak."""
    p = load_params()
    c = builtin_curves()["C_B"]
    sim = Simulator(p, one_curve(c, 30.0, duration=8.0))
    ctl = TractionController(p)
    ctl.reset(at_rest=False)
    rng = np.random.default_rng(5)
    torque, samples, joined_at, loud = 0.0, [], None, 0
    for _ in range(int(round(8.0 / sim.dt))):
        s = sim.step(torque)
        samples.append(s)
        wR, wL = s.omega_R + rng.normal(0, 0.05), s.omega_L + rng.normal(0, 0.05)
        torque = ctl.update(s.t, wR, wL, s.speed)
        loud += abs(ctl.mu_hat) > IDLE_ADHESION
        if joined_at is None and not ctl._joining:
            joined_at = s.t
    assert loud > 0.5 * len(samples)  # the noise is loud enough to need the fallback
    assert joined_at is not None and JOIN_MAX_WAIT <= joined_at <= JOIN_MAX_WAIT + 0.5
    # this much noise costs the seeker itself: 94 % of the peak here, 82 % from a start at rest
    assert np.mean([s.adhesion_used for s in samples[-200:]]) >= 0.9 * c.peak_adhesion


@pytest.mark.parametrize("change", [0.3, 0.42])
def test_wsp_hold_on_a_rail_that_changed_during_the_seek_is_left(change: float) -> None:
    """Braking 0.52 from 12.7 m/s; the rail drops from 0.258 to 0.141 while wheel-slide
    protection seeks (held-out draw, seed 7038). The seeker takes the drop for the peak and holds
    its creepage; the hold must be armed although the wheelset decelerates with the train (its
    angular acceleration is rolling, not a transient), so that the change detector sees the
    adhesion is not the held one and the seek starts again, to the new rail's peak. Before:
    holds at 0.067 and 0.097 (48 / 69 % of the peak), the second published as the limit."""
    from wheelrail_monitor.estimator.pipeline import run_lockstep

    sc = scenario_from_mapping(
        {
            "duration": 6.0,
            "speed": 12.7,
            "seed": 3,
            "curves": {"dry": {"peak_adhesion": 0.258}, "wet": {"peak_adhesion": 0.141}},
            "segments": [{"start": 0.0, "curve": "dry"}, {"start": change, "curve": "wet"}],
            "demand": [{"start": 0.0, "brake": 0.52}],
        }
    )
    samples: list[tuple[Sample, str]] = []
    r = run_lockstep(load_params(), sc, samples=samples)
    late = [(s, m) for s, m in samples if s.t > 3.0]
    assert all(m == "brake_limit:hold" for _, m in late)
    used = np.array([-s.adhesion_used for s, _ in late])
    assert used.min() > 0.95 * 0.141 and late[-1][0].speed < 9.0  # held at the peak while slowing
    assert r.limit is not None
    est = r.limit.estimate[(r.limit.t > 3.0) & np.isfinite(r.limit.estimate)]
    assert len(est) > 40 and np.max(np.abs(est - 0.141)) < 0.01


@pytest.mark.parametrize("kind", ["traction", "brake"])
def test_a_hold_settled_below_the_seeks_maximum_seeks_again(kind: str) -> None:
    """At 29.8 m/s, 0.5 of the load in traction or braking; the rail drops from 0.281 to 0.172
    0.35 s in, while the seek climbs (held-out draw, seed 8024). The drop ends the seek; the hold
    settles steadily, 19 % below the maximum the seek saw: that maximum was the old rail's, and
    the held creepage is on the rising side of the new curve (PiTuning.peak_mismatch). The
    controller seeks on and holds the new peak. Before: holds at 0.139 (traction, published as
    the limit) or re-seeks only by chance (braking)."""
    from wheelrail_monitor.estimator.pipeline import run_lockstep

    sc = scenario_from_mapping(
        {
            "duration": 4.0,
            "speed": 29.8,
            "seed": 3,
            "curves": {"dry": {"peak_adhesion": 0.281}, "wet": {"peak_adhesion": 0.172}},
            "segments": [{"start": 0.0, "curve": "dry"}, {"start": 0.35, "curve": "wet"}],
            "demand": [{"start": 0.0, kind: 0.5}],
        }
    )
    samples: list[tuple[Sample, str]] = []
    r = run_lockstep(load_params(), sc, samples=samples)
    late = [(s, m) for s, m in samples if s.t > 2.0]
    assert {m for _, m in late} == {f"{kind}_limit:hold"}
    assert min(abs(s.adhesion_used) for s, _ in late) > 0.95 * 0.172
    assert r.limit is not None
    est = r.limit.estimate[(r.limit.t > 2.0) & np.isfinite(r.limit.estimate)]
    assert len(est) > 30 and np.max(np.abs(est - 0.172)) < 0.01
