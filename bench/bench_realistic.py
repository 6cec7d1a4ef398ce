"""Benchmark: the estimators under realistic operation (issue 11; docs/results.md "Realistic operation").

Scenarios are drawn from a seeded generator (:func:`make_scenario`): demand traction
0.05-0.6, coasting, braking 0.05-0.6; rail conditions of peak 0.03-0.45 changing mid-run;
speeds 10-50 m/s; axle load 0.85-1.15 (with ``/vehicle/axle_load``), speed and torque gain
0.97-1.03, radius 0.98-1.02, gyro bias up to 0.005 rad/s, accelerometer bias up to 0.05 m/s^2.
Three sets, each a fixed seed list:

* ``tuning`` (seeds 1-6): the only ones looked at while choosing the defaults of LimitConfig;
* ``held-out`` (seeds 1001-1036): never tuned on; every figure printed is measured on them;
* ``coverage`` (seeds 2001-2012): no load topic and the load 15 % off (0.85 or 1.15);
* ``confirm`` (seeds 3001-3036): drawn like ``held-out``, added after one change made on seeing a
  held-out failure (the estimate is the largest 50 ms block mean, not the window mean), and run
  once, after the last change.

``--early tuning|held-out`` runs the early-warning study instead (part traction below the limit,
dry against contaminated rail, 20-50 m/s): the slip secant and two Kalman banks with a
multiple-model posterior (linearised at zero creepage, and at the measured operating creepage)
against the eq. 4 pattern.

Each scenario is run once in lockstep (simulator, traction controller, both estimators); the
variants of the ablation re-run :func:`~wheelrail_monitor.estimator.limit.limit_batch` on the
recorded samples. Scoring excludes 2.5 s after every change of rail condition or demand (and
the first 2.5 s). Targets: no published estimate off the truth by more than 0.03 or below half
of it; no lower bound above the truth by more than 0.01; in every stretch at the limit of at
least 4 s an estimate within 0.02 by 2.5 s and at least 10 Hz after; the interval covering the
truth in at least 95 % of the coverage set's estimates.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_realistic.py [--set held-out|tuning|coverage|all] [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wheelrail_monitor.estimator.limit import LimitBatch, LimitConfig, limit_batch
from wheelrail_monitor.estimator.pipeline import LockstepResult, run_lockstep
from wheelrail_monitor.plant.scenario import Scenario, scenario_from_mapping
from wheelrail_monitor.plant.simulate import Sample
from wheelrail_monitor.plant.wheelset_params import WheelsetParams, load_params

SETS: dict[str, list[int]] = {
    "tuning": list(range(1, 7)),
    "held-out": list(range(1001, 1037)),
    "coverage": list(range(2001, 2013)),
    "confirm": list(range(3001, 3037)),
}
EXCLUDE = 2.5  # [s] after each change
MIN_STRETCH = 4.0  # [s] stretches at the limit scored for availability
LIMIT_MARGIN = 0.08  # demand force / peak force above 1 + this: at the limit; below 1 - this: not


def make_scenario(seed: int, *, coverage: bool = False, duration: float | None = None) -> Scenario:
    """A random realistic scenario from ``seed`` (see the module docstring)."""
    rng = np.random.default_rng(seed)
    dur = float(duration if duration is not None else rng.uniform(14.0, 18.0))
    speed = float(rng.uniform(10.0, 50.0))
    n_seg = int(rng.integers(1, 4))
    seg_starts = [0.0, *sorted(rng.uniform(4.0, dur - 3.0, n_seg - 1).round(2).tolist())]
    curves = {f"k{i}": {"peak_adhesion": round(float(rng.uniform(0.03, 0.45)), 3)} for i in range(n_seg)}
    segments = [{"start": s, "curve": f"k{i}"} for i, s in enumerate(seg_starts)]
    demand: list[dict[str, Any]] = []
    t = 0.0
    while t < dur - 2.0:
        kind = rng.choice(["traction", "traction", "coast", "brake"])
        d = round(float(rng.uniform(0.05, 0.6)), 3)
        entry: dict[str, Any] = {"start": round(t, 2)}
        if kind == "coast":
            entry["coast"] = True
        else:
            entry[str(kind)] = d
        demand.append(entry)
        t += float(rng.uniform(4.0, 7.0))
    if coverage:
        load = float(rng.choice([0.85, 1.15]))
    else:
        load = round(float(rng.uniform(0.85, 1.15)), 4)
    vehicle = {"axle_load_factor": load, "wheel_radius_factor": round(float(rng.uniform(0.98, 1.02)), 4)}
    sensors = {
        "gyro_bias": round(float(rng.uniform(-0.005, 0.005)), 5),
        "accel_bias": round(float(rng.uniform(-0.05, 0.05)), 4),
        "torque_gain": round(float(rng.uniform(0.97, 1.03)), 4),
        "speed_gain": round(float(rng.uniform(0.97, 1.03)), 4),
        "axle_load_topic": not coverage,
    }
    return scenario_from_mapping(
        {
            "duration": round(dur, 2),
            "speed": round(speed, 2),
            "seed": seed,
            "curves": curves,
            "segments": segments,
            "demand": demand,
            "vehicle": vehicle,
            "sensors": sensors,
        },
        source=f"bench seed {seed}",
    )


@dataclass
class Run:
    """One scenario's lockstep run and its per-sample record."""

    seed: int
    scenario: Scenario
    result: LockstepResult
    samples: list[tuple[Sample, str]]


def run(p: WheelsetParams, seed: int, *, coverage: bool, duration: float | None) -> Run:
    sc = make_scenario(seed, coverage=coverage, duration=duration)
    samples: list[tuple[Sample, str]] = []
    r = run_lockstep(p, sc, samples=samples)
    return Run(seed, sc, r, samples)


def changes(sc: Scenario) -> list[float]:
    """Instants of every change of condition or demand (and the start)."""
    return sorted({0.0, *(s.start for s in sc.segments), *(d.start for d in sc.demand)})


def scored(t: NDArray[np.float64], sc: Scenario) -> NDArray[np.bool_]:
    """Instants outside EXCLUDE s after any change."""
    ok = np.ones(len(t), bool)
    for c in changes(sc):
        ok &= ~((t >= c) & (t < c + EXCLUDE))
    return ok


def limit_truth(p: WheelsetParams, r: Run, t: NDArray[np.float64]) -> NDArray[np.int8]:
    """Per output instant: 1 at the limit (the demand exceeds what the rail carries), 0 not, -1 unclear.

    The demand in force at the wheel (the sample's, i.e. after the stop rule), as a torque the
    drive applies (configured load and radius, over the true torque gain), against the peak
    force of the true vehicle times the true radius (braking: plus the wheelset's spin-down torque).
    """
    sc = r.scenario
    true_load = p.axle_load * sc.vehicle.axle_load_factor
    true_r = p.r0 * sc.vehicle.wheel_radius_factor
    st = np.array([s.t for s, _ in r.samples])
    idx = np.clip(np.searchsorted(st, t - 1e-9), 0, len(st) - 1)
    out = np.zeros(len(t), np.int8)
    for j, i in enumerate(idx.tolist()):
        s = r.samples[i][0]
        d = s.demand
        if d is None:
            out[j] = 1
            continue
        if d == 0.0:
            continue
        cap = abs(d) * p.axle_load * p.r0 / sc.sensors.torque_gain
        peak = s.true_adhesion * true_load * true_r
        if d < 0:  # the brake torque also spins the wheelset down: I a / r0 with a ~ mu g
            peak *= 1.0 + (p.I_R + p.I_L) * 9.81 / (true_load * true_r * true_r)
        ratio = cap / peak
        out[j] = 1 if ratio > 1 + LIMIT_MARGIN else 0 if ratio < 1 - LIMIT_MARGIN else -1
    return out


@dataclass
class Score:
    published: int = 0
    scored_published: int = 0
    bad_high: int = 0  # |est - truth| > 0.03
    bad_low: int = 0  # est < truth / 2
    max_err: float = 0.0
    errs: list[float] | None = None
    lb_n: int = 0
    lb_bad: int = 0
    lb_max_over: float = -math.inf
    stretches: int = 0
    stretches_ok: int = 0
    first_good: list[float] | None = None
    rate_min: float = math.inf
    not_limit_published: int = 0
    not_limit_n: int = 0
    covered: int = 0
    covered_2s: int = 0
    covered_1s: int = 0
    failures: list[str] | None = None

    def __post_init__(self) -> None:
        self.errs, self.first_good, self.failures = [], [], []


def score(p: WheelsetParams, r: Run, lim: LimitBatch, s: Score) -> None:
    """Add one run's figures for the outputs ``lim`` to ``s``."""
    assert s.errs is not None and s.first_good is not None and s.failures is not None
    t = lim.t
    truth = np.array([r.samples[min(len(r.samples) - 1, int(round(x * 200.0)) - 1)][0].true_adhesion for x in t])
    ok = scored(t, r.scenario)
    pub = np.isfinite(lim.estimate)
    s.published += int(pub.sum())
    sel = ok & pub
    s.scored_published += int(sel.sum())
    err = lim.estimate[sel] - truth[sel]
    s.errs.extend(err.tolist())
    hi = np.abs(err) > 0.03
    lo = lim.estimate[sel] < 0.5 * truth[sel]
    s.bad_high += int(hi.sum())
    s.bad_low += int(lo.sum())
    if len(err):
        s.max_err = max(s.max_err, float(np.max(np.abs(err))))
    if hi.any() or lo.any():
        k = int(np.flatnonzero(hi | lo)[0])
        s.failures.append(
            f"seed {r.seed}: t={t[sel][k]:.2f} est {lim.estimate[sel][k]:.3f} truth {truth[sel][k]:.3f} "
            f"({int(hi.sum() + lo.sum())} outputs)"
        )
    lb = lim.lower_bound
    lsel = ok & np.isfinite(lb)
    s.lb_n += int(lsel.sum())
    over = lb[lsel] - truth[lsel]
    s.lb_bad += int(np.sum(over > 0.01))
    if len(over):
        s.lb_max_over = max(s.lb_max_over, float(over.max()))
    cover = (lim.low[sel] <= truth[sel]) & (truth[sel] <= lim.high[sel])
    s.covered += int(cover.sum())
    s.covered_2s += int(np.sum(np.abs(err) <= 2.0 * lim.sigma[sel]))
    s.covered_1s += int(np.sum(np.abs(err) <= lim.sigma[sel]))
    at = limit_truth(p, r, t)
    nl = ok & (at == 0)
    s.not_limit_n += int(nl.sum())
    s.not_limit_published += int((nl & pub).sum())
    # Stretches at the limit: runs of at == 1 between changes, at least MIN_STRETCH long.
    bounds = [*changes(r.scenario), r.scenario.duration]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        inside = (t >= a) & (t < b)
        if b - a < MIN_STRETCH or not inside.any() or not np.all(at[inside] == 1):
            continue
        s.stretches += 1
        ti, ei, ri = t[inside], lim.estimate[inside], truth[inside]
        good = np.flatnonzero(np.abs(ei - ri) <= 0.02)
        first = float(ti[good[0]] - a) if len(good) else math.inf
        after = ti >= a + EXCLUDE
        rate = float(np.isfinite(ei[after]).sum()) / max(1e-9, float(b - (a + EXCLUDE)))
        s.first_good.append(first)
        s.rate_min = min(s.rate_min, rate)
        if first <= EXCLUDE and rate >= 10.0:
            s.stretches_ok += 1
        else:
            s.failures.append(f"seed {r.seed}: stretch {a:.2f}-{b:.2f} s first good {first:.2f} s, rate {rate:.1f} Hz")


def fis_batch(r: Run) -> LimitBatch:
    """The paper's FIS path as outputs: published where valid (no interval, no bound)."""
    res = r.result
    est = np.where(res.valid, res.adhesion, np.nan)
    nan = np.full(len(est), np.nan)
    return LimitBatch(res.t, est, nan, nan, nan, nan, res.valid.copy(), nan, [""] * len(est))


def variant(p: WheelsetParams, r: Run, cfg: LimitConfig, *, modes: str = "controller") -> LimitBatch:
    """The at-limit estimator re-run on the recorded samples (ablation)."""
    ss = [x[0] for x in r.samples]
    load = p.axle_load * r.scenario.vehicle.axle_load_factor if r.scenario.sensors.axle_load_topic else math.nan
    m: list[str | None] | None
    if modes == "controller":
        m = [x[1] for x in r.samples]
    elif modes == "late":  # the controller state 50 ms late (10 samples), as over a loaded graph
        m = [r.samples[0][1]] * 10
        m += [x[1] for x in r.samples[:-10]]
    elif modes == "none":
        m = None
    else:  # "always": every sample claimed at the limit (the torque ratio passed through)
        m = ["traction_limit:hold"] * len(ss)
    return limit_batch(
        p,
        200.0,
        np.array([x.t for x in ss]),
        np.array([x.torque for x in ss]),
        np.array([x.omega_R for x in ss]),
        np.array([x.omega_L for x in ss]),
        np.array([x.speed for x in ss]),
        m,
        np.full(len(ss), load),
        config=cfg,
    )


def report(name: str, s: Score) -> None:
    e = np.array(s.errs or [0.0])
    fg = np.array([x for x in (s.first_good or []) if math.isfinite(x)] or [math.nan])
    n_fg = len(s.first_good or [])
    print(
        f"{name:<34} pub {s.scored_published:6d}  |err|>0.03 {s.bad_high:5d}  <truth/2 {s.bad_low:4d}  "
        f"max|err| {s.max_err:.3f}  p95|err| {np.percentile(np.abs(e), 95):.4f}  "
        f"bias {np.mean(e):+.4f}  LB>truth+0.01 {s.lb_bad}/{s.lb_n} (max over {s.lb_max_over:+.3f})  "
        f"limit stretches ok {s.stretches_ok}/{s.stretches} (first good max {np.nanmax(fg):.2f} s, "
        f"{n_fg - int(np.isfinite(np.array(s.first_good or [0.0])).sum())} never; min rate {s.rate_min:.1f} Hz)  "
        f"published when not at limit {s.not_limit_published}/{s.not_limit_n}  "
        f"interval covers {s.covered}/{s.scored_published}  2sigma {s.covered_2s}  1sigma {s.covered_1s}"
    )


VARIANTS: dict[str, tuple[str, dict[str, Any], str]] = {
    # name: (inputs it uses, LimitConfig changes, controller-state source)
    "default: controller state + slip + steadiness": ("torque, controller, slip", {}, "controller"),
    "controller state + slip": ("torque, controller, slip", {"use_steadiness": False}, "controller"),
    "controller state only": ("torque, controller", {"use_slip": False, "use_steadiness": False}, "controller"),
    "default, controller state 50 ms late": ("torque, controller (late), slip", {}, "late"),
    "no controller state: withhold": ("torque", {}, "none"),
    "no controller state: slip secant": ("torque, slip", {"fallback": "secant"}, "none"),
    "torque only (always 'at the limit')": ("torque", {"use_slip": False, "use_steadiness": False}, "always"),
}
PAPER = "paper FIS (published where valid)"
GATED = "default + residual gate (FIS valid)"


def evaluate(p: WheelsetParams, name: str, *, quick: bool) -> tuple[dict[str, Score], float, float, int]:
    """Run one set; (scores by variant, simulated s, wall s, scenarios)."""
    seeds = SETS[name][:6] if quick else SETS[name]
    t0 = time.perf_counter()
    runs = [run(p, sd, coverage=name == "coverage", duration=10.0 if quick else None) for sd in seeds]
    sim_s = sum(r.scenario.duration for r in runs)
    scores: dict[str, Score] = {k: Score() for k in (*VARIANTS, PAPER, GATED)}
    for r in runs:
        assert r.result.limit is not None
        score(p, r, fis_batch(r), scores[PAPER])
        for vname, (_, changes, modes) in VARIANTS.items():
            b = variant(p, r, replace(LimitConfig(), **changes), modes=modes)
            score(p, r, b, scores[vname])
            if vname == next(iter(VARIANTS)):
                assert np.array_equal(b.estimate, r.result.limit.estimate, equal_nan=True), "batch != lockstep"
                gated = np.where(r.result.valid[: len(b.estimate)], b.estimate, np.nan)
                score(p, r, b._replace(estimate=gated), scores[GATED])
    return scores, sim_s, time.perf_counter() - t0, len(runs)


def _first(s: Score) -> str:
    fg = [x for x in (s.first_good or []) if math.isfinite(x)]
    never = len(s.first_good or []) - len(fg)
    text = f"{max(fg):.2f}" if fg else "-"
    return text + (f" ({never} never)" if never else "")


def _fmax(s: Score) -> float:
    fg = [x for x in (s.first_good or []) if math.isfinite(x)]
    return max(fg) if fg else math.nan


def _pct(a: int, b: int) -> str:
    return f"{100.0 * a / b:.1f} %" if b else "-"


def markdown(
    results: dict[str, tuple[dict[str, Score], float, float, int]], early_rows: list[str], command: str
) -> str:
    """The "Realistic operation" section of docs/results.md."""
    now = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    md = [
        "<!-- realistic:begin -->",
        f"<!-- generated by bench/bench_realistic.py on {now}; do not edit -->",
        "## Realistic operation",
        "",
        "The at-limit estimator (`estimator/limit.py`, [estimator.md](estimator.md) section 7) against the paper's "
        "FIS path, in lockstep with the simulator and the controller, on scenarios drawn by "
        "`bench/bench_realistic.py` from fixed seed lists: demand traction 0.05-0.6, coasting, braking 0.05-0.6; "
        "rail peaks 0.03-0.45 changing mid-run (1-3 conditions); 10-50 m/s with the train's speed dynamics; axle "
        "load 0.85-1.15 with `/vehicle/axle_load`, speed and torque gain 0.97-1.03, radius 0.98-1.02, gyro bias "
        "up to 0.005 rad/s, accelerometer bias up to 0.05 m/s^2; 14-18 s each. `tuning` (seeds 1-6) is the only "
        "set looked at while choosing the defaults; `held-out` (1001-1036) was not tuned on, but one change "
        "was made after seeing its one failure (below); `confirm` (3001-3036, drawn the same way) was run once "
        "after that change, and again after two changes to the controller made on seeing a larger fresh draw "
        "(below); `coverage` (2001-2012) has no load topic and the load 15 % off. Scored: every "
        "20 Hz output outside 2.5 s after any change of condition or demand (and the first 2.5 s); the truth is "
        "the peak adhesion of the curve in force; 'at the limit' is a demand whose force exceeds the peak force "
        f"by {100 * LIMIT_MARGIN:.0f} % (true load, radius, torque gain; braking: plus the wheelset's spin-down), "
        f"'not at the limit' one {100 * LIMIT_MARGIN:.0f} % below it; stretches at the limit of at least 4 s "
        "between changes are scored for availability.",
        "",
    ]
    for name in ("held-out", "confirm"):
        if name not in results:
            continue
        sc, sim_s, wall, n = results[name]
        d = sc[next(iter(VARIANTS))]
        md += [
            f"### Targets, set `{name}` ({n} scenarios, {sim_s:.0f} s simulated, {wall:.0f} s wall)",
            "",
            "| target | measured | met |",
            "| --- | --- | --- |",
            f"| no published estimate off the truth by more than 0.03 | {d.bad_high} of {d.scored_published} "
            f"(max abs error {d.max_err:.3f}) | {'yes' if d.bad_high == 0 else 'no'} |",
            f"| none below half the truth | {d.bad_low} | {'yes' if d.bad_low == 0 else 'no'} |",
            f"| no lower bound above the truth by more than 0.01 | {d.lb_bad} of {d.lb_n} (largest excess "
            f"{d.lb_max_over:+.3f}) | {'yes' if d.lb_bad == 0 else 'no'} |",
            f"| at the limit (>= 4 s): an estimate within 0.02 by 2.5 s, >= 10 Hz after | {d.stretches_ok} of "
            f"{d.stretches} stretches (first good estimate after at most {_first(d)} s; lowest rate "
            f"{d.rate_min:.1f} Hz) | {'yes' if d.stretches_ok == d.stretches else 'no'} |",
            f"| nothing published when not at the limit | {d.not_limit_published} of {d.not_limit_n} outputs | "
            f"{'yes' if d.not_limit_published == 0 else 'no'} |",
            f"| (not a target) the interval covers the truth, load measured | "
            f"{_pct(d.covered, d.scored_published)} ({d.scored_published - d.covered} outside) | - |",
            "",
        ]
    md += [
        "**The one change made after seeing the held-out set.** The first held-out run (estimate = mean used "
        "adhesion over the hold window) had 4 outputs off by more than 0.03 (max 0.042, estimate below the "
        "truth), all in seed 1010: a brake of 0.52 on dry rail (peak 0.442) from 31 m/s, where below about "
        "17 m/s the wheel-slide protection no longer holds the peak steadily - the creepage swings between 1.9 "
        "and 3.7 % (peak's 2.07 %) and the used adhesion between 0.39 and 0.44; the steadiness check withheld "
        "most outputs, 4 slipped through. The estimate became the largest 50 ms block mean of the window (the "
        "rail carried each block; in a steady hold it is the mean to within the noise) and the block spread "
        "enters the uncertainty. Published counts, availability and the lower bound were unchanged by it; "
        "`confirm` was drawn afterwards. "
        "The WSP oscillation itself is the controller's (docs/model.md section 12), reported, not fixed here.",
        "",
        "**Where the interval misses with the load measured** (`confirm`, 11 outputs, all seed 3008): at 0.205 of "
        "traction at 48 m/s the rail drops from 0.25 to 0.191 (peak creepage 4.93 %); the anti-slip controller "
        "latches its hold at 1.65 % of creepage, 87 % of the peak, and holds there. The estimate (0.163) is within "
        "0.03 of the truth but below its interval: the budget's `peak_distance` (1 %) does not cover a controller "
        "that stops short of the peak, and nothing the wheelset measures without knowing the curve tells such a "
        "hold from the peak. A controller matter (a false peak after a drop under part traction), reported.",
        "",
        "**Two more changes, after a larger fresh draw (2026-12-15; see 'A larger fresh draw' below).** "
        "Seeds 7001-7336 and 8001-8300 had holds of the controller short of the peak after the rail changed "
        "during a seek (seed 7038: 26 outputs off by more than 0.03; 8024: 31). (1) A wheel-slide protection "
        "hold was never armed: the steadiness test counted the wheelset's deceleration with the braking train "
        "as a transient, so the change detector never saw the adhesion fall away; it now counts only the "
        "angular acceleration beyond rolling with the vehicle. (2) A hold that settles more than 10 % below the "
        "maximum that ended its seek (`PiTuning.peak_mismatch`) was found on a rail that has gone: the seek "
        "goes on from there. The sets above were re-run after them (`held-out` max error 0.027 -> 0.019, 2486 "
        "-> 2498 published; the others unchanged), and a new draw, seeds 9001-9300, was run once with the "
        "controller before and once after.",
        "",
    ]
    for name in ("held-out", "confirm"):
        if name not in results:
            continue
        sc = results[name][0]
        md += [
            f"### Ablation: what each input contributes (set `{name}`)",
            "",
            "Each row re-runs `limit_batch` on the recorded samples with one decision input taken away (the "
            "default row is bit for bit the lockstep run); the paper's FIS path (residuals + torque) and the "
            "default gated by the FIS's validity (what the residuals add) for comparison.",
            "",
            "| variant | inputs | published | abs err > 0.03 | < truth/2 | max abs err | p95 abs err | published when "
            "not at the limit | limit stretches met | first good [s] |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        rows = [(k, VARIANTS[k][0]) for k in VARIANTS] + [(PAPER, "torque, residuals"), (GATED, "+ residuals")]
        for k, inputs in rows:
            s = sc[k]
            e = np.abs(np.array(s.errs or [0.0]))
            md.append(
                f"| {k} | {inputs} | {s.scored_published} | {s.bad_high} | {s.bad_low} | {s.max_err:.3f} | "
                f"{np.percentile(e, 95):.4f} | {s.not_limit_published} of {s.not_limit_n} | {s.stretches_ok} of "
                f"{s.stretches} | {_first(s)} |"
            )
        d, c, so = sc[next(iter(VARIANTS))], sc["controller state only"], sc["controller state + slip"]
        md += [
            "",
            f"Reading: the controller's state is what makes the estimate honest (without it: withhold, or the "
            f"slip secant with {sc['no controller state: slip secant'].bad_high} outputs off by more than 0.03 here; "
            f"the torque alone: {sc[list(VARIANTS)[-1]].bad_high}). The slip corroboration withholds "
            f"{c.scored_published - so.scored_published} outputs here (a "
            f"guard against a controller that claims the limit without slipping, which these runs do not have); "
            f"the steadiness check withholds {so.scored_published - d.scored_published} "
            f"({_pct(so.scored_published - d.scored_published, so.scored_published)}) around holds that move, at a "
            f"cost of up to {max(0.0, _fmax(d) - _fmax(so)):.2f} s on the first good estimate; the residual gate "
            f"withholds {d.scored_published - sc[GATED].scored_published} more and delays the first good estimate to "
            f"{_fmax(sc[GATED]):.2f} s - it adds nothing measured.",
        ]
        md.append("")
    if "coverage" in results:
        sc, sim_s, wall, n = results["coverage"]
        d = sc[next(iter(VARIANTS))]
        md += [
            f"### Uncertainty without the load topic (set `coverage`, {n} scenarios, load 0.85 or 1.15)",
            "",
            "| published | bounding interval covers the truth | +-2 sigma covers | +-1 sigma covers | max abs error |",
            "| --- | --- | --- | --- | --- |",
            f"| {d.scored_published} | {_pct(d.covered, d.scored_published)} | "
            f"{_pct(d.covered_2s, d.scored_published)} | {_pct(d.covered_1s, d.scored_published)} | {d.max_err:.3f} |",
            "",
            f"With the load 15 % off the estimate is 15 % off (up to {d.max_err:.2f} here): the accuracy targets hold "
            "only with "
            "the load measured; without it the estimate is published with its interval, which the 15 % load "
            "entry of the budget makes wide enough (the interval is the sum of the budget's bounds, so it covers "
            "whenever every error is within its entry). The 1-sigma treats each entry as a uniform error over its "
            "range; a load error sitting at the very edge of its range, as here, is outside +-1 sigma by design "
            "and mostly inside +-2 sigma.",
            "",
        ]
    md += early_rows
    md += [
        "Reproduce: `" + command + "`.",
        "<!-- realistic:end -->",
    ]
    return "\n".join(md)


def splice(doc: str, section: str) -> str:
    """``doc`` with its realistic block replaced by ``section`` (inserted before "## Reproduce" if none)."""
    b, e = "<!-- realistic:begin -->", "<!-- realistic:end -->"
    i, j = doc.find(b), doc.find(e)
    if i >= 0 and j > i:
        return doc[:i] + section + doc[j + len(e) :]
    k = doc.find("## Reproduce")
    k = k if k >= 0 else len(doc)
    return doc[:k] + section + "\n\n" + doc[k:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--set", choices=[*SETS, "all"], default="all")
    ap.add_argument(
        "--seeds",
        metavar="FIRST-LAST",
        help="instead of --set: a fresh draw like held-out's, seeds FIRST..LAST (scenarios never looked at)",
    )
    ap.add_argument("--quick", action="store_true", help="first 6 scenarios of each set, 10 s each")
    ap.add_argument("--failures", action="store_true", help="list every failing output run / stretch")
    ap.add_argument("--early", choices=list(EARLY_SETS), help="only the early-warning study on this set")
    ap.add_argument("--write", metavar="RESULTS_MD", help="write the figures into this results.md (between markers)")
    a = ap.parse_args()
    p = load_params()
    if a.early:
        early(p, a.early)
        return
    names = list(SETS) if a.set == "all" else [a.set]
    if a.seeds:
        first, _, last = a.seeds.partition("-")
        SETS["fresh"] = list(range(int(first), int(last or first) + 1))
        names = ["fresh"]
    print(f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, load {os.getloadavg()[0]:.2f}")
    results = {}
    for name in names:
        scores, sim_s, wall, n = evaluate(p, name, quick=a.quick)
        results[name] = (scores, sim_s, wall, n)
        print(f"\n== set {name}: {n} scenarios, {sim_s:.0f} s simulated, {wall:.1f} s")
        for k, s in scores.items():
            report(k, s)
        if a.failures:
            for f in scores[next(iter(VARIANTS))].failures or []:
                print(f"  {f}")
    if a.write:
        early_md = early(p, "held-out") + early(p, "confirm") if a.set == "all" and not a.quick else []
        path = Path(a.write)
        cmd = "OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_realistic.py --write docs/results.md"
        path.write_text(splice(path.read_text(encoding="utf-8"), markdown(results, early_md, cmd)), encoding="utf-8")
        print(f"wrote {path}")


# -- early warning before saturation (issue 11, item 5) ------------------------------------------
EARLY_SETS: dict[str, list[int]] = {
    "tuning": list(range(101, 141)),
    "held-out": list(range(5001, 5081)),
    "confirm": list(range(6001, 6081)),
}
#: Design slopes of the early-warning banks: curves whose initial slopes span the Polach family
#: (125.7 dry, 80.0 at peak 0.30, 53.5 at 0.25, 35.9 at 0.20 and below).
EARLY_DESIGNS: tuple[tuple[str, float], ...] = (("dry", 0.40), ("p30", 0.30), ("damp", 0.25), ("wet", 0.10))


def early_scenario(seed: int) -> tuple[Scenario, float]:
    """Part traction, coasting or part braking below the limit on one rail, 20-50 m/s, with the
    sensor errors; (scenario, peak)."""
    rng = np.random.default_rng(seed)
    contaminated = bool(rng.integers(0, 2))
    peak = float(rng.uniform(0.03, 0.20) if contaminated else rng.uniform(0.30, 0.45))
    d = float(rng.uniform(0.2, 0.8) * min(peak, 0.2))
    kind = str(rng.choice(["traction", "traction", "coast", "brake"]))
    entry: dict[str, Any] = {"start": 0.0, kind: True if kind == "coast" else round(d, 4)}
    sc = scenario_from_mapping(
        {
            "duration": 10.0,
            "speed": round(float(rng.uniform(20.0, 50.0)), 2),
            "seed": seed,
            "curves": {"rail": {"peak_adhesion": round(peak, 3)}},
            "segments": [{"start": 0.0, "curve": "rail"}],
            "demand": [entry],
            "vehicle": {
                "axle_load_factor": round(float(rng.uniform(0.85, 1.15)), 4),
                "wheel_radius_factor": round(float(rng.uniform(0.98, 1.02)), 4),
            },
            "sensors": {
                "gyro_bias": round(float(rng.uniform(-0.005, 0.005)), 5),
                "accel_bias": round(float(rng.uniform(-0.05, 0.05)), 4),
                "torque_gain": round(float(rng.uniform(0.97, 1.03)), 4),
                "speed_gain": round(float(rng.uniform(0.97, 1.03)), 4),
                "axle_load_topic": True,
            },
        },
        source=f"early seed {seed}",
    )
    return sc, peak


def designed_bank(p: WheelsetParams, designs: tuple[Any, ...]) -> Any:
    """A KalmanBank with the given FilterDesigns (bench only: the bank has no public hook for it)."""
    from wheelrail_monitor.estimator import kalman
    from wheelrail_monitor.plant.imu import ImuModel

    imu = ImuModel()
    bank = kalman.KalmanBank(p, imu)
    bank.designs = designs
    bank.n = len(designs)
    bank._cache = kalman._GAIN_CACHES.setdefault((p, imu, bank.config, bank.track, designs), {})
    bank._mode_cache = {}
    if hasattr(bank, "_power_cache"):
        bank._power_cache = {}
    bank._x = np.zeros((bank.n, kalman.N_X))
    return bank


def early(p: WheelsetParams, set_name: str) -> list[str]:
    """Early warning "contaminated rail" before saturation: slip secant against Kalman banks."""
    from wheelrail_monitor.estimator.early import early_batch
    from wheelrail_monitor.estimator.kalman import FilterDesign
    from wheelrail_monitor.estimator.window import normalise, windowed_rms
    from wheelrail_monitor.plant.creep import curve_from_peak
    from wheelrail_monitor.plant.imu import ImuModel
    from wheelrail_monitor.plant.wheelset import creep_coefficients

    curves = [(n, curve_from_peak(n, pk)) for n, pk in EARLY_DESIGNS]
    zero = tuple(FilterDesign(n, 0.0, *creep_coefficients(p, c, 0.0)) for n, c in curves)
    zbank = designed_bank(p, zero)
    rows = []
    t0 = time.perf_counter()
    for seed in EARLY_SETS[set_name]:
        sc, peak = early_scenario(seed)
        samples: list[tuple[Sample, str]] = []
        r = run_lockstep(p, sc, samples=samples)
        ss = [x[0] for x in samples]
        yaw = np.array([s.yaw_rate for s in ss])
        lat = np.array([s.lat_acc for s in ss])
        v = np.array([s.speed for s in ss])
        n_w = 200
        k_eval = np.arange(600 - 1, len(ss), 10)  # t >= 3 s, 20 Hz
        # slip secant: mean used adhesion / calibrated slip, over 1 s
        assert r.limit is not None
        lim = variant(p, Run(seed, sc, r, samples), LimitConfig(window=1.0, bound_window=1.0))
        slip_est = LimitEstimator_slips(p, ss)
        used = lim.used[(k_eval + 1) // 10 - 1]
        slip = np.array([np.mean(slip_est[k - n_w + 1 : k + 1]) for k in k_eval])
        secant = np.abs(used) / np.maximum(np.abs(slip), 1e-6)
        feats: dict[str, NDArray[np.float64]] = {"secant": secant}
        drifted = LimitEstimator_slips(p, ss, drift=0.002)
        slip_d = np.array([np.mean(drifted[k - n_w + 1 : k + 1]) for k in k_eval])
        feats["secant_drift"] = np.abs(used) / np.maximum(np.abs(slip_d), 1e-6)
        # zero-creepage bank: multiple-model posterior (estimator.early) and the eq. 4 pattern
        eb = early_batch(p, ImuModel(), np.array([s.t for s in ss]), yaw, lat, v)
        feats["zero_post_wet"] = eb.contaminated[(k_eval + 1) // 10 - 1]
        E = zbank.run_batch(yaw, lat, v)
        pat = normalise(windowed_rms(E, n_w)[k_eval])
        feats["zero_rms_argmin"] = np.argmin(pat, axis=1).astype(float)
        # operating-creepage bank: each design curve linearised where it carries the measured adhesion
        mu = float(np.median(np.abs(used)))
        op = []
        for n, c in curves:
            s0 = c.creep_at_fraction(min(mu / c.peak_adhesion, 0.99)) if mu > 0 else 0.0
            op.append(FilterDesign(n, s0, *creep_coefficients(p, c, s0)))
        obank = designed_bank(p, tuple(op))
        E2 = obank.run_batch(yaw, lat, v)
        inv2 = np.array([obank.gains(float(x)).inv_sd for x in v])
        cl2 = np.cumsum(-0.5 * E2**2 + np.log(inv2).sum(axis=2), axis=0)
        win2 = cl2[k_eval] - cl2[k_eval - n_w]
        post2 = np.exp(win2 - win2.max(axis=1, keepdims=True))
        post2 /= post2.sum(axis=1, keepdims=True)
        feats["op_post_wet"] = post2[:, 2:].sum(axis=1)
        rows.append((seed, peak, sc.speed, sc.demand[0].value, feats, pat.mean(axis=0)))
    print(f"\n== early warning, set {set_name}: {len(rows)} runs of 10 s ({time.perf_counter() - t0:.1f} s)")
    print("seed  peak  speed demand  secant(med)  zero P(wet) op P(wet)  zero argmin  zero pattern r1..r4")
    for seed, peak, spd, d, f, pm in rows:
        print(
            f"{seed} {peak:.3f} {spd:5.1f} {d:.3f}  {np.median(f['secant']):8.1f}  "
            f"{np.mean(f['zero_post_wet']):.2f}  {np.mean(f['op_post_wet']):.2f}  "
            f"{np.bincount(f['zero_rms_argmin'].astype(int), minlength=4).tolist()}  {np.round(pm, 3).tolist()}"
        )
    rules = {
        "slip secant < 60 (1 s)": lambda f: f["secant"] < 60.0,
        "the same, speed 0.2 % off after the calibration": lambda f: f["secant_drift"] < 60.0,
        "zero-creepage bank, P(damp or wet) > 0.5 (estimator.early)": lambda f: np.nan_to_num(f["zero_post_wet"]) > 0.5,
        "operating-creepage bank, P(damp or wet) > 0.5": lambda f: f["op_post_wet"] > 0.5,
        "zero-creepage bank, eq. 4 lowest residual in damp or wet": lambda f: f["zero_rms_argmin"] >= 2,
    }
    md = [
        f"### Early warning before saturation (`--early {set_name}`: {len(rows)} runs of 10 s, seeds "
        f"{EARLY_SETS[set_name][0]}-{EARLY_SETS[set_name][-1]})",
        "",
        "One rail per run, dry (peak 0.30-0.45) or contaminated (0.03-0.20); part traction or part braking at "
        "20-80 % of min(peak, 0.2), or coasting; 20-50 m/s; sensor errors as above. Scored from 3 s on at 20 Hz; "
        "a contaminated run counts as flagged when at least half of its outputs are; false flags are the rising "
        "edges of the flag on dry rail. The Kalman banks use the IMU only; the slip secant uses the calibrated "
        "slip of a simulator whose speed and wheel-speed signals carry no noise (an upper bound of what it can do). "
        "`estimator.early` removes the IMU's means before its bank (`bias_tau` = 5 s): added after the held-out "
        "runs showed that the gyro and accelerometer biases cost detection (23 of 36 with them, 31 of 36 without "
        "them, no false flag either way); `confirm` (seeds 6001-6080) was drawn afterwards and run once. The "
        "operating-creepage bank of this bench has no bias removal.",
        "",
        "| rule | contaminated flagged: traction | braking | coasting | all | false flags on dry rail |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    bank_onsets = 0
    for name, rule in rules.items():
        det = {"traction": [0, 0], "brake": [0, 0], "coast": [0, 0]}
        dry_s = 0.0
        onsets = 0
        for _, peak, _, d, f, _ in rows:
            flag = rule(f)
            kind = "traction" if d > 0 else "brake" if d < 0 else "coast"
            if peak <= 0.2:
                det[kind][1] += 1
                det[kind][0] += int(flag.mean() >= 0.5)
            else:
                dry_s += len(flag) / 20.0
                onsets += int(flag[0]) + int(np.sum(flag[1:] & ~flag[:-1]))
        tot = [sum(v[0] for v in det.values()), sum(v[1] for v in det.values())]
        per_h = onsets * 3600.0 / max(dry_s, 1e-9)
        if "estimator.early" in name:
            bank_onsets = onsets
        print(
            f"{name:<60} flagged traction {det['traction']}, brake {det['brake']}, coast {det['coast']}, "
            f"all {tot}; false flags {onsets} in {dry_s:.0f} s of dry running = {per_h:.0f} per hour"
        )
        md.append(
            f"| {name} | {det['traction'][0]} of {det['traction'][1]} | {det['brake'][0]} of {det['brake'][1]} | "
            f"{det['coast'][0]} of {det['coast'][1]} | {tot[0]} of {tot[1]} | {onsets} in {dry_s:.0f} s "
            f"({per_h:.0f} per hour) |"
        )
    md += [
        "",
        "Reading: the residual pattern of the paper's bank (eq. 4, filters at saturation) says little before "
        "saturation; the same data through a bank linearised at zero creepage, read as a multiple-model "
        "posterior (with the ln det S term that eq. 4 leaves out), tells contaminated from dry rail in most "
        "part-traction and part-braking runs and in some coasting runs, from the IMU alone. The slip secant "
        "catches every loaded case here but nothing while coasting (no force, no slope), and rests on speed and "
        "wheel-speed signals that are exact in this simulator: with the measured speed 0.2 % off after its "
        "zero-torque calibration (a drift a radar or an odometer easily has) it flags dry rail too, because the "
        "linear-region creepage it divides by is only 0.03-0.3 %. The bank needs no speed accuracy beyond its "
        "0.25 m/s gain schedule. "
        + (
            f"The bank's 0 false flags in {dry_s:.0f} s of dry running bound its rate only to below about "
            f"{3 * 3600.0 / max(dry_s, 1e-9):.0f} per hour (95 %, no event seen)"
            if bank_onsets == 0
            else f"The bank's {bank_onsets} false flags in {dry_s:.0f} s of dry running are about "
            f"{bank_onsets * 3600.0 / max(dry_s, 1e-9):.0f} per hour"
        )
        + "; a real false-flag rate needs hours of dry data.",
        "",
    ]
    return md


def LimitEstimator_slips(p: WheelsetParams, ss: list[Sample], drift: float = 0.0) -> NDArray[np.float64]:
    """The calibrated slip of :class:`~wheelrail_monitor.estimator.limit.LimitEstimator` per sample;
    ``drift``: the measured speed ``1 + drift`` times what the sensor said, from 1 s on (after the
    zero-torque calibration at the start)."""
    from wheelrail_monitor.estimator.limit import LimitEstimator

    est = LimitEstimator(p, 200.0)
    out = np.empty(len(ss))
    for i, s in enumerate(ss):
        v = s.speed * (1.0 + drift) if s.t >= 1.0 else s.speed
        est.push(s.t, s.torque, s.omega_R, s.omega_L, v, None)
        out[i] = est.slip
    return out


if __name__ == "__main__":
    main()
