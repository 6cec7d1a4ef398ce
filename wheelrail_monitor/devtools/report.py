"""Regenerate ``docs/results.md`` and its figures from the ROS-free pipeline: the paper's Table 1
(residual patterns) and Figs. 8-11, settling times and steady errors, the noise-tuning sweep.

    python -m wheelrail_monitor.report [--out docs] [--quick]
    python -m wheelrail_monitor.report --patterns     # print fis.yaml reference_patterns

Every number comes from one run of :func:`~wheelrail_monitor.estimator.pipeline.run_lockstep`
(and :func:`~wheelrail_monitor.estimator.pipeline.estimate_batch` for the sweep); settling per
:func:`~wheelrail_monitor.estimator.metrics.segment_stats`. ``docs/results.md`` says what each
section shows; ``--quick`` (fewer seeds, shorter runs) is what the tests run.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import functools
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from wheelrail_monitor.errors import WheelrailError
from wheelrail_monitor.estimator.fis import FisDefinition, load_fis
from wheelrail_monitor.estimator.kalman import DESIGN_CURVES, BankConfig
from wheelrail_monitor.estimator.metrics import SETTLE_TOL, segment_stats, settling_time
from wheelrail_monitor.estimator.pipeline import (
    Estimator,
    EstimatorConfig,
    LockstepResult,
    estimate_batch,
    run_lockstep,
)
from wheelrail_monitor.paths import config_path
from wheelrail_monitor.plant.creep import BUILTIN_PEAKS
from wheelrail_monitor.plant.imu import ImuModel
from wheelrail_monitor.plant.scenario import Scenario, load_scenario, scenario_from_mapping
from wheelrail_monitor.plant.simulate import Simulator
from wheelrail_monitor.plant.wheelset_params import WheelsetParams, load_params

__all__ = [
    "TABLE1_CURVES",
    "PAPER_TABLE1",
    "ReportSettings",
    "valid_estimate",
    "saturation_pattern",
    "generate",
    "main",
]

#: Curves of the paper's Table 1, in its row order.
TABLE1_CURVES: tuple[str, ...] = ("C_A", "C_E", "C_F", "C_B", "C_G", "C_C", "C_D", "C_H")
#: The paper's Table 1 as printed (filter 4 is given as ranges).
PAPER_TABLE1: dict[str, tuple[str, str, str, str]] = {
    "C_A": ("0.08", "0.2", "0.95", "0.2-0.3"),
    "C_E": ("0.09", "0.2", "0.95", "0.25-0.35"),
    "C_F": ("0.12", "0.25", "0.9", "0.15-0.25"),
    "C_B": ("0.08", "0.2", "0.9", "0.2-0.4"),
    "C_G": ("0.22", "0.15", "0.8", "0.25-0.55"),
    "C_C": ("0.25", "0.1", "0.8", "0.2-0.6"),
    "C_D": ("0.32", "0.12", "0.8", "0.6-0.65"),
    "C_H": ("0.5", "0.4", "0.12", "0.72"),
}
#: Curves of the paper's Figs. 8-11.
FIGURE_CURVES: tuple[tuple[str, str], ...] = (("C_A", "fig08"), ("C_C", "fig09"), ("C_F", "fig10"), ("C_L", "fig11"))
SPEEDS: tuple[float, ...] = (15.0, 30.0, 50.0)
TOL = SETTLE_TOL
DEFAULT_SEED = 7
#: Residual patterns are averaged from this time on [s]: the controller holds the peak by
#: about 1.5 s and the 1 s residual window then holds saturated data only.
SETTLED_FROM = 3.0
PNG_DPI = 100

#: Per curve, one saturation pattern per seed, shape (n_seeds, 4).
Patterns = dict[str, NDArray[np.float64]]


@dataclass(frozen=True, slots=True)
class ReportSettings:
    """How much to simulate (full report or ``--quick``).

    Attributes
    ----------
    seeds : tuple of int
        Seeds of track irregularity and sensor noise for the Table 1 and settling runs.
    pattern_duration : float
        Length of each Table 1 run [s].
    settle_duration : float
        Length of each settling-table run [s].
    sweep_scales, sweep_model_noise : tuple of float
        Grid of the noise-tuning sweep.
    """

    seeds: tuple[int, ...]
    pattern_duration: float
    settle_duration: float
    sweep_scales: tuple[float, ...]
    sweep_model_noise: tuple[float, ...]

    @classmethod
    def full(cls) -> ReportSettings:
        """Settings of the committed report."""
        return cls(
            seeds=(7, 11, 23, 42, 101),
            pattern_duration=10.0,
            settle_duration=6.0,
            sweep_scales=(1.0, 0.1, 0.01, 0.001),
            sweep_model_noise=(1e-4, 1e-6, 1e-8),
        )

    @classmethod
    def quick(cls) -> ReportSettings:
        """Fewer seeds and shorter runs (tests)."""
        return cls(
            seeds=(7, 11),
            pattern_duration=6.0,
            settle_duration=5.0,
            sweep_scales=(1.0, 0.01),
            sweep_model_noise=(1e-6,),
        )


# ---------------------------------------------------------------------------------------------
# Computation
# ---------------------------------------------------------------------------------------------
def valid_estimate(r: LockstepResult) -> NDArray[np.float64]:
    """The estimate with invalid outputs (window not full, no rule fired) set to NaN."""
    return np.where(r.valid, r.adhesion, np.nan)


def saturation_pattern(
    residuals: NDArray[np.float64], t: NDArray[np.float64], *, start: float = SETTLED_FROM
) -> NDArray[np.float64]:
    """Mean normalised residuals r1..r4 over ``t >= start`` (shape (4,))."""
    sel = t >= start
    if not np.any(sel):
        raise ValueError(f"no estimate at t >= {start} s")
    return np.asarray(residuals[sel].mean(axis=0), dtype=float)


def _single(curve: str, speed: float, seed: int, duration: float) -> Scenario:
    return scenario_from_mapping({"duration": duration, "speed": speed, "seed": seed}, curve=curve)


def _patterns(
    p: WheelsetParams, fis: FisDefinition, curves: Sequence[str], speed: float, seeds: Sequence[int], duration: float
) -> dict[str, NDArray[np.float64]]:
    """Per curve, the saturation pattern of every seed, shape (n_seeds, 4)."""
    out = {}
    for c in curves:
        rows = [
            saturation_pattern(r.residuals, r.t)
            for r in (run_lockstep(p, _single(c, speed, s, duration), fis=fis) for s in seeds)
        ]
        out[c] = np.array(rows)
    return out


def _unsaturated_pattern(
    p: WheelsetParams,
    fis: FisDefinition,
    curve: str,
    speed: float,
    seeds: Sequence[int],
    duration: float,
    fraction: float = 0.3,
) -> NDArray[np.float64]:
    """Patterns under constant torque ``fraction`` of the curve's peak (linear creep region)."""
    rows = []
    for s in seeds:
        sc = _single(curve, speed, s, duration)
        sim = Simulator(p, sc)
        est = Estimator(p, sim.imu, fis=fis)
        torque = fraction * sc.curves[curve].peak_adhesion * p.axle_load * p.r0
        samples = sim.run(functools.partial(_constant, torque))
        outs = [o for o in (est.push(x.t, x.yaw_rate, x.lat_acc, x.speed, x.torque) for x in samples) if o is not None]
        rows.append(saturation_pattern(np.array([o.residuals for o in outs]), np.array([o.t for o in outs])))
    return np.array(rows)


@dataclass(frozen=True, slots=True)
class SettleRow:
    """Settling figures of one curve at one speed, worst case over the seeds."""

    curve: str
    speed: float
    truth: float
    settling: float  # max over seeds [s]
    mean_error: float  # mean over seeds of the mean |error| after settling
    max_error: float  # max over seeds of the max |error| after settling
    invalid_after: float  # fraction of invalid estimates after settling (all seeds)


def _settle(
    p: WheelsetParams, fis: FisDefinition, curve: str, speed: float, seeds: Sequence[int], duration: float
) -> SettleRow:
    ts_all, mean_e, max_e, bad, n = [], [], [], 0, 0
    truth = BUILTIN_PEAKS[curve]
    for s in seeds:
        r = run_lockstep(p, _single(curve, speed, s, duration), fis=fis)
        est = valid_estimate(r)
        (st,) = segment_stats(r.t, est, r.truth, [(0.0, math.inf, curve)], tol=TOL)
        ts_all.append(st.settling_time)
        if st.settled:
            bad += int(np.sum(np.isnan(est[len(est) - st.settled :])))  # the settled instants: the last ones
            n += st.settled
            mean_e.append(st.steady_error)
            max_e.append(st.max_error)
    return SettleRow(
        curve,
        speed,
        truth,
        max(ts_all),
        float(np.mean(mean_e)) if mean_e else math.nan,
        float(np.max(max_e)) if max_e else math.nan,
        bad / n if n else math.nan,
    )


def _constant(torque: float, _sample: object) -> float:
    """A controller holding ``torque`` [N m]."""
    return torque


def _record(p: WheelsetParams, sc: Scenario, fis: FisDefinition) -> NDArray[np.float64]:
    rec: list[tuple[float, ...]] = []
    run_lockstep(p, sc, fis=fis, record=rec)
    return np.array(rec)


def _sweep(p: WheelsetParams, fis: FisDefinition, st: ReportSettings) -> list[tuple[float, float, float, float, float]]:
    """(scale, model_noise, sep C_A-C_C, sep C_A-C_H, sep C_A-C_F) of the noise-tuning sweep.

    Sensor data are recorded once per curve and seed (the controller does not depend on the
    estimator); each bank tuning is then run over them with :func:`estimate_batch`. Separation
    = distance between the mean patterns of two curves / pooled seed spread, the spread being
    the RMS length of a seed's deviation from its curve's mean pattern.
    """
    imu = ImuModel()
    data = {
        c: [_record(p, _single(c, 30.0, s, st.pattern_duration), fis) for s in st.seeds]
        for c in ("C_A", "C_F", "C_C", "C_H")
    }
    out = []
    for scale in st.sweep_scales:
        for mn in st.sweep_model_noise:
            cfg = EstimatorConfig(bank=BankConfig(track_noise_scale=scale, model_noise=mn))
            pats = {}
            for c, runs in data.items():
                rows = []
                for a in runs:
                    b = estimate_batch(p, imu, a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], fis=fis, config=cfg)
                    rows.append(saturation_pattern(b.residuals, b.t))
                pats[c] = np.array(rows)
            s_cc, s_ch, s_cf = (_separation(pats["C_A"], pats[c]) for c in ("C_C", "C_H", "C_F"))
            out.append((scale, mn, s_cc, s_ch, s_cf))
    return out


def _separation(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """||mean(a) - mean(b)|| / pooled RMS deviation of a seed's pattern from its mean."""
    d = float(np.linalg.norm(a.mean(0) - b.mean(0)))
    dev = np.concatenate([a - a.mean(0), b - b.mean(0)])
    dof = max(len(dev) - 2, 1)
    spread = math.sqrt(float(np.sum(dev * dev)) / dof)
    return d / spread if spread > 0 else math.inf


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------
def _figure(path: Path, r: LockstepResult, title: str, bounds: Sequence[tuple[float, float, str]] = ()) -> None:
    fig = Figure(figsize=(7.0, 3.2))
    ax = fig.add_subplot(1, 1, 1)
    est = valid_estimate(r)
    ax.plot(r.t, 100 * r.truth, color="k", lw=1.5, label="actual adhesion")
    ax.plot(r.t, 100 * est, color="tab:red", lw=1.2, label="estimate (valid only)")
    ax.plot(r.t, 100 * r.torque_ratio, color="tab:blue", lw=0.8, ls="--", label="torque ratio T/(W r0)")
    for a, _b, name in bounds:
        ax.axvline(a, color="0.7", lw=0.6)
        ax.text(a + 0.1, 0.02, name, fontsize=7, color="0.3", transform=ax.get_xaxis_transform())
    ax.set_xlabel("time [s]")
    ax.set_ylabel("adhesion [%]")
    top = 100 * max(float(np.max(r.truth)), float(np.nanmax(r.torque_ratio)))
    ax.set_ylim(0, min(50.0, max(5.0, 1.3 * top)))
    ax.set_xlim(0, float(r.t[-1]))
    ax.set_title(title, fontsize=9)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=PNG_DPI)


def _table1_figure(path: Path, ours: dict[str, NDArray[np.float64]]) -> None:
    fig = Figure(figsize=(7.0, 3.4))
    axes = [fig.add_subplot(1, 4, i + 1) for i in range(4)]
    x = np.arange(len(TABLE1_CURVES))
    for i, ax in enumerate(axes):
        paper = [_paper_mid(PAPER_TABLE1[c][i]) for c in TABLE1_CURVES]
        m = [ours[c][:, i].mean() for c in TABLE1_CURVES]
        s = [ours[c][:, i].std(ddof=1) if len(ours[c]) > 1 else 0.0 for c in TABLE1_CURVES]
        ax.bar(x - 0.2, paper, 0.4, color="0.7", label="paper")
        ax.bar(x + 0.2, m, 0.4, yerr=s, color="tab:red", label="ours", error_kw={"lw": 0.8})
        ax.set_xticks(x, [c.replace("C_", "") for c in TABLE1_CURVES], fontsize=7)
        ax.set_ylim(0, 1)
        ax.set_title(f"r{i + 1} (filter {i + 1}, {DESIGN_CURVES[i]})", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=PNG_DPI)


def _paper_mid(cell: str) -> float:
    parts = [float(v) for v in cell.split("-")]
    return sum(parts) / len(parts)


# ---------------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------------
def _f(x: float, nd: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{nd}f}"


def _pm(a: NDArray[np.float64], nd: int = 2) -> str:
    sd = float(a.std(ddof=1)) if len(a) > 1 else 0.0
    return f"{float(a.mean()):.{nd}f} ± {sd:.{nd}f}"


def _argext(d: dict[str, NDArray[np.float64]], i: int) -> tuple[str, str]:
    means = {c: float(v[:, i].mean()) for c, v in d.items()}
    return min(means, key=lambda c: means[c]), max(means, key=lambda c: means[c])


def _table1_md(
    ours: Patterns, by_speed: dict[float, Patterns], unsat: dict[float, Patterns], st: ReportSettings
) -> list[str]:
    L = [
        "## Table 1: residual pattern at saturation",
        "",
        f"Normalised windowed residuals r1..r4 (eq. 4, dT = 1 s) of filters 1..4, designed on "
        f"{', '.join(f'{c} (filter {i + 1})' for i, c in enumerate(DESIGN_CURVES))}, with the traction "
        f"controller holding the peak of the curve. 30 m/s, {st.pattern_duration:g} s runs, mean over "
        f"t >= {SETTLED_FROM:g} s of each run; mean ± standard deviation over seeds {list(st.seeds)}. "
        "Paper: Table 1 as printed.",
        "",
        "| curve | peak | r1 ours | r1 paper | r2 ours | r2 paper | r3 ours | r3 paper | r4 ours | r4 paper |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in TABLE1_CURVES:
        cells = []
        for i in range(4):
            cells += [_pm(ours[c][:, i]), PAPER_TABLE1[c][i]]
        L.append(f"| {c} | {BUILTIN_PEAKS[c]:.2f} | " + " | ".join(cells) + " |")
    L += [
        "",
        "![Table 1, ours beside the paper's](figures/table1.png)",
        "",
        "### Speed dependence and the unsaturated signature",
        "",
        "r1 and r3 (mean ± seed spread) at the three speeds; last rows: the wheelset *not* saturated "
        "(constant torque of 30 % of the curve's peak adhesion, linear creep region).",
        "",
        "| curve | " + " | ".join(f"r1 @ {v:g} m/s | r3 @ {v:g} m/s" for v in SPEEDS) + " |",
        "| --- | " + " | ".join("--- | ---" for _ in SPEEDS) + " |",
    ]
    for c in TABLE1_CURVES:
        L.append(
            f"| {c} | "
            + " | ".join(f"{_pm(by_speed[v][c][:, 0])} | {_pm(by_speed[v][c][:, 2])}" for v in SPEEDS)
            + " |"
        )
    for c in unsat[SPEEDS[0]]:
        L.append(
            f"| {c} not saturated | "
            + " | ".join(f"{_pm(unsat[v][c][:, 0])} | {_pm(unsat[v][c][:, 2])}" for v in SPEEDS)
            + " |"
        )
    L += ["", *_table1_discussion(ours, by_speed, unsat), ""]
    return L


def _table1_discussion(ours: Patterns, by_speed: dict[float, Patterns], unsat: dict[float, Patterns]) -> list[str]:
    r1lo, r1hi = _argext(ours, 0)
    r3lo, r3hi = _argext(ours, 2)
    m = {c: v.mean(0) for c, v in ours.items()}
    mid = [c for c in ("C_F", "C_B", "C_G", "C_C")]
    mid_r1 = [float(m[c][0]) for c in mid]
    mid_spread = float(np.mean([ours[c][:, 0].std(ddof=1) if len(ours[c]) > 1 else 0.0 for c in mid]))
    u = {v: {c: a.mean(0) for c, a in d.items()} for v, d in unsat.items()}
    v15, v50 = by_speed[15.0], by_speed[50.0]
    noise_like = [c for c in TABLE1_CURVES if float(np.max(np.abs(m[c] - 0.5))) < 0.06]
    if m["C_D"][0] > m["C_H"][0]:
        order = (
            f"(3) r1 is not monotone at the oily end: r1(C_D) = {m['C_D'][0]:.2f} > r1(C_H) = "
            f"{m['C_H'][0]:.2f} (paper: 0.32 < 0.5), and r3(C_H) = {m['C_H'][2]:.2f} is far from the "
            "paper's 0.12 - filter 3's model (C_H linearised at 99 % of its peak) does not fit the "
            "held C_H operating point much better than the others do."
        )
    else:
        order = (
            f"(3) At the oily end r1(C_D) = {m['C_D'][0]:.2f} <= r1(C_H) = {m['C_H'][0]:.2f} as in the "
            f"paper, but r3(C_H) = {m['C_H'][2]:.2f} is far from the paper's 0.12."
        )
    lines = [
        "**Where the pattern matches.** "
        + f"Filter 1 (designed on dry C_A) has its lowest residual on {r1lo} (r1 = {m[r1lo][0]:.2f}) and "
        f"its highest on {r1hi} ({m[r1hi][0]:.2f}); filter 3 (designed on oil, C_H) the opposite: highest on "
        f"{r3hi} ({m[r3hi][2]:.2f}) and lowest on {r3lo} ({m[r3lo][2]:.2f}). That is the paper's qualitative "
        "pattern (r1 rising and r3 falling as the adhesion falls), and it is what the FIS uses: the residuals "
        'gate the low torque levels (a low torque is read as low adhesion only with the "saturated on a '
        'low-adhesion curve" pattern, r1 Moderate/High and r3 Low/Moderate), while the torque itself '
        "resolves the level.",
        "",
        "**Where it does not.** (1) Our absolute values differ: r2 (filter 2, C_C) and r4 (filter 4, C_F) "
        f"stay near 0.5 on every curve (paper: r2 0.1-0.25), and r3 on dry rail is {m['C_A'][2]:.2f} rather "
        "than 0.95. (2) The mid-range conditions look alike: "
        f"C_F, C_B, C_G, C_C give r1 = {', '.join(f'{x:.2f}' for x in mid_r1)} (mean seed spread "
        f"{mid_spread:.2f}), where the paper has a gradual 0.08 -> 0.25 rise; "
        f"{', '.join(noise_like) if noise_like else 'no curve'} "
        "lie within 0.06 of (0.5, 0.5, 0.5, 0.5) in every component, which is exactly the pattern of four "
        "filters that all see nothing but white measurement noise (each E_i^2 averages 2, eq. 4 then gives "
        "1/2 each). The reason: at saturation the creep-curve tangent dmu/ds (g11: the yaw creep damping and the "
        "conicity coupling of row 3 of eq. 2) nearly vanishes on *every* curve, and the secant "
        "g22 = Q mu(s0)/s0 falls with the adhesion; the track (4 mm rms alignment, entering only through "
        "the small g11 term) then excites the lateral dynamics weakly, and on the lower curves the "
        "wheelset's yaw-rate and lateral-acceleration response to it is below the gyro and accelerometer "
        "noise. What is left separates two families - dry (C_A, C_E: model mismatch visible) against "
        "wet/leaves/oil (response drowned in sensor noise) - not eight levels. " + order,
        "",
        "**Speed.** The pattern depends on speed because eq. (2) does (every creep term is divided by v): "
        f"at 15 m/s the dry pattern is r1 = {v15['C_A'][:, 0].mean():.2f}, r3 = {v15['C_A'][:, 2].mean():.2f} "
        f"and C_H gives r1 = {v15['C_H'][:, 0].mean():.2f}, r3 = {v15['C_H'][:, 2].mean():.2f}; at 50 m/s "
        f"{v50['C_A'][:, 0].mean():.2f}/{v50['C_A'][:, 2].mean():.2f} and "
        f"{v50['C_H'][:, 0].mean():.2f}/{v50['C_H'][:, 2].mean():.2f}. The low-adhesion signature grows "
        "with speed. The paper gives one speed only.",
        "",
        "**Not saturated.** In the linear creep region every curve has the same (Kalker) creep "
        "coefficients, so the pattern does not depend on the rail condition: at 30 m/s "
        + ", ".join(f"{c}: r1 = {a[0]:.2f}, r3 = {a[2]:.2f}" for c, a in u[30.0].items())
        + ', close to the dry signature. The FIS therefore cannot tell "not saturated" from "saturated '
        'on dry rail" by the residuals and relies on the traction controller being at the peak; at the '
        'low torque levels the residual gate turns a non-saturated wheelset into "no estimate" instead '
        "of a false low-adhesion alarm. At 15 m/s the unsaturated pattern "
        f"(C_A: r1 = {u[15.0]['C_A'][0]:.2f}, r3 = {u[15.0]['C_A'][2]:.2f}) comes close to the saturated "
        f"mid-range one (C_C: {v15['C_C'][:, 0].mean():.2f}/{v15['C_C'][:, 2].mean():.2f}), so the gate is "
        "weakest at low speed.",
    ]
    return lines


def _settle_md(rows: list[SettleRow], st: ReportSettings) -> list[str]:
    L = [
        "## Settling time and steady error",
        "",
        f"Every built-in curve at {', '.join(f'{v:g}' for v in SPEEDS)} m/s from standstill of the "
        f"traction (torque 0 at t = 0), {st.settle_duration:g} s runs, seeds {list(st.seeds)}. Settling time: "
        f"from t = 0 until the estimate stays within {TOL} of the truth to the end of the run, invalid "
        "estimates (window not full, no rule fired) counted as NaN, i.e. outside; worst case over the seeds. "
        "Steady error: |estimate - truth| after settling, mean (averaged over seeds) and max (over seeds). "
        "'invalid after' is the fraction of outputs after settling that were invalid (must be 0).",
        "",
        "| curve | peak | "
        + " | ".join(f"t_s @ {v:g} [s] | mean/max err @ {v:g}" for v in SPEEDS)
        + " | invalid after |",
        "| --- | --- | " + " | ".join("--- | ---" for _ in SPEEDS) + " | --- |",
    ]
    by = {(r.curve, r.speed): r for r in rows}
    for c in BUILTIN_PEAKS:
        cells = []
        inv = 0.0
        for v in SPEEDS:
            r = by[(c, v)]
            cells += [_f(r.settling), f"{_f(r.mean_error, 4)} / {_f(r.max_error, 4)}"]
            inv = max(inv, r.invalid_after) if math.isfinite(r.invalid_after) else inv
        L.append(f"| {c} | {BUILTIN_PEAKS[c]:.2f} | " + " | ".join(cells) + f" | {inv:.2f} |")
    ts = {v: [by[(c, v)].settling for c in BUILTIN_PEAKS] for v in SPEEDS}
    fa, fl = by[("C_A", 30.0)].settling, by[("C_L", 30.0)].settling
    worst = max(max(x) for x in ts.values())
    L += [
        "",
        f"Worst settling time: {', '.join(f'{max(ts[v]):.2f} s at {v:g} m/s' for v in SPEEDS)}; worst steady "
        f"error {max(r.max_error for r in rows):.4f}. The paper reports about 2 s (C_A, C_C, C_F; Figs. 8-10) "
        f"and 5 s for the 3 % curve C_L (Fig. 11), of which about 1 s is the residual window and the rest "
        f"the PI controller finding the peak. Ours: C_A {fa:.2f} s and C_L {fl:.2f} s at 30 m/s; the residual "
        "window (1 s) is the floor, and the peak-seeking controller (creep ramp capped by what the adhesion "
        "can carry, see docs/model.md) needs no low integral gain on low adhesion, so C_L is not slower than "
        f"the dry curves. Everything settles within {worst:.2f} s.",
        "",
    ]
    return L


def _sweep_md(rows: list[tuple[float, float, float, float, float]], st: ReportSettings) -> list[str]:
    L = [
        "## Filter noise tuning sweep",
        "",
        "Separation of the mean residual patterns of C_A (dry) and a lower-adhesion curve, divided by the "
        f"pooled seed spread (RMS length of one seed's deviation from its curve's mean pattern), 30 m/s, seeds "
        f"{list(st.seeds)}, against the filters' `track_noise_scale` (multiplier on the physical track "
        "intensity pi A_a v) and `model_noise` [(m/s^2)^2 s]. Same recorded sensor data for every tuning "
        "(`estimate_batch`). Defaults: track_noise_scale = 0.01, model_noise = 1e-6.",
        "",
        "| track_noise_scale | model_noise | C_A vs C_C | C_A vs C_H | C_A vs C_F |",
        "| --- | --- | --- | --- | --- |",
    ]
    for scale, mn, s_c, s_h, s_f in rows:
        L.append(f"| {scale:g} | {mn:g} | {s_c:.1f} | {s_h:.1f} | {s_f:.1f} |")
    return L + [""]


def _splice(doc: Path, name: str, table: list[str], stamp: str) -> bool:
    """Replace the lines between ``<!-- name:begin -->`` and ``<!-- name:end -->`` in ``doc``.

    Keeps a copy of a generated table in a hand-written document in step with the report.
    Returns False (and leaves the file alone) if the markers are missing.
    """
    text = doc.read_text(encoding="utf-8")
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        return False
    body = "\n".join(
        [begin, f"<!-- generated by wheelrail_monitor.devtools.report on {stamp}; do not edit -->", *table]
    )
    doc.write_text(text[:i] + body + "\n" + text[j:], encoding="utf-8")
    return True


def _patterns_yaml(pats: dict[str, NDArray[np.float64]]) -> str:
    lines = []
    for c in TABLE1_CURVES:
        v = pats[c].mean(0)
        lines.append(
            f"  - {{name: {c}, adhesion: {BUILTIN_PEAKS[c]:.2f}, residuals: [{', '.join(f'{x:.3f}' for x in v)}]}}"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------
def generate(
    out: Path, *, quick: bool = False, command: str = "python -m wheelrail_monitor.report", log: bool = True
) -> Path:
    """Compute everything and write ``out/results.md`` and ``out/figures/*.png``.

    Parameters
    ----------
    out : Path
        Output directory (created if missing).
    quick : bool, keyword-only
        Fewer seeds, shorter runs.
    command : str, keyword-only
        The command line recorded in the report.
    log : bool, keyword-only
        Print progress to stderr.

    Returns
    -------
    Path
        The written ``results.md``.
    """
    t_start = time.perf_counter()
    st = ReportSettings.quick() if quick else ReportSettings.full()
    p = load_params()
    fis = load_fis()
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)

    def say(msg: str) -> None:
        if log:
            print(f"[report {time.perf_counter() - t_start:5.1f} s] {msg}", file=sys.stderr)

    say("Table 1 patterns")
    by_speed = {v: _patterns(p, fis, TABLE1_CURVES, v, st.seeds, st.pattern_duration) for v in SPEEDS}
    ours = by_speed[30.0]
    unsat = {
        v: {c: _unsaturated_pattern(p, fis, c, v, st.seeds, st.pattern_duration) for c in ("C_A", "C_H")}
        for v in SPEEDS
    }
    _table1_figure(figdir / "table1.png", ours)

    say("figures")
    figs: list[tuple[str, str]] = []
    for curve, stem in FIGURE_CURVES:
        r = run_lockstep(p, _single(curve, 30.0, DEFAULT_SEED, 10.0), fis=fis)
        ts = settling_time(r.t, valid_estimate(r), r.truth, tol=TOL)
        title = (
            f"{stem.replace('fig', 'Fig. ').replace(' 0', ' ')}: curve {curve} "
            f"({100 * BUILTIN_PEAKS[curve]:g} %), 30 m/s, seed {DEFAULT_SEED}; settles in {ts:.2f} s"
        )
        _figure(figdir / f"{stem}_{curve}.png", r, title)
        figs.append((f"figures/{stem}_{curve}.png", title))
    demo = load_scenario(config_path("scenario_rail_conditions.yaml"))
    r = run_lockstep(p, demo, fis=fis)
    _figure(
        figdir / "demo_default.png",
        r,
        f"rail-condition demo (config/scenario_rail_conditions.yaml), {demo.speed:g} m/s, seed {demo.seed}",
        demo.segment_bounds(),
    )
    demo_rows = [
        (s.name, demo.curves[s.name].peak_adhesion, s.start, s.end, s.settling_time, s.steady_error)
        for s in segment_stats(r.t, valid_estimate(r), r.truth, demo.segment_bounds(), tol=TOL)
    ]
    step = scenario_from_mapping(
        {
            "duration": 10.0,
            "speed": 30.0,
            "seed": DEFAULT_SEED,
            "segments": [{"start": 0.0, "curve": "C_A"}, {"start": 5.0, "curve": "C_H"}],
        }
    )
    rs = run_lockstep(p, step, fis=fis)
    ts_step = settling_time(rs.t, valid_estimate(rs), rs.truth, tol=TOL, start=5.0)
    _figure(
        figdir / "step_CA_CH.png",
        rs,
        f"step change C_A (40 %) -> C_H (3 %) at 5 s, 30 m/s; back within {TOL} after {ts_step:.2f} s",
        step.segment_bounds(),
    )

    say("settling table")
    settle = [_settle(p, fis, c, v, st.seeds, st.settle_duration) for v in SPEEDS for c in BUILTIN_PEAKS]

    say("noise sweep")
    sweep = _sweep(p, fis, st)

    elapsed = time.perf_counter() - t_start
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    md = [
        "# Results: the estimator against the paper",
        "",
        f"Generated by `{command}` on {now} ({elapsed:.0f} s{', --quick settings' if quick else ''}). "
        "Every number and figure below comes from this run of the ROS-free pipeline (simulator, "
        "traction controller, Kalman bank, eq. (4) window, FIS; `wheelrail_monitor/devtools/report.py`). Models: "
        "[model.md](model.md); estimator: [estimator.md](estimator.md). Default parameters "
        "(`config/wheelset.yaml`, `config/fis.yaml`), IMU at 200 Hz, estimate at 20 Hz.",
        "",
        "Contents: Table 1 (residual pattern), Figs. 8-11 (estimate vs truth), settling table, noise-tuning sweep.",
        "",
    ]
    md += _table1_md(ours, by_speed, unsat, st)
    md += [
        "## Figs. 8-11: estimate against the actual adhesion",
        "",
        "10 s at 30 m/s, seed 7, traction from zero at t = 0 (as in the paper's runs). Red: the published "
        "estimate where valid (gaps: window not yet full or no rule fired); blue dashed: the FIS torque "
        "input T/(W r0), which the controller drives up to the peak adhesion.",
        "",
    ]
    for fig, title in figs:
        md += [f"![{title}]({fig})", ""]
    md += [
        "### Rail-condition demo (scenario_rail_conditions.yaml) and a step change",
        "",
        "![default demo scenario](figures/demo_default.png)",
        "",
        "| segment | curve | peak | settling [s] | mean abs error after settling |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, peak, a, b, ts, err in demo_rows:
        md.append(f"| {a:g}-{b:g} s | {name} | {peak:.2f} | {_f(ts)} | {_f(err, 4)} |")
    md += [
        "",
        "![step change](figures/step_CA_CH.png)",
        "",
        f"After the step from C_A to C_H at 5 s the controller detects the loss of adhesion, backs off and "
        f"seeks the new peak; the estimate is back within {TOL} after {ts_step:.2f} s. That can be shorter "
        "than the 1 s residual window: the torque input averages only 0.25 s, and the residual pattern only "
        "has to cross the gate of the low-torque rules (r1 Moderate/High, r3 Low/Moderate), not settle.",
        "",
    ]
    md += _settle_md(settle, st)
    md += _sweep_md(sweep, st)
    md += [
        "## Reproduce",
        "",
        "```",
        f"{command}",
        "```",
        "",
        "`--quick` (2 seeds, shorter runs) is what `test/test_report.py` runs. "
        "`python -m wheelrail_monitor.report --patterns` prints the 30 m/s patterns (seed 7) in the form of "
        "`reference_patterns` of config/fis.yaml.",
        "",
    ]
    path = out / "results.md"
    path.write_text(carry_over(path, "\n".join(md)), encoding="utf-8")
    est_doc = out / "estimator.md"
    if est_doc.is_file() and _splice(est_doc, "sweep", _sweep_md(sweep, st)[4:-1], now):
        say(f"updated the sweep table in {est_doc}")
    say(f"wrote {path}")
    return path


#: Blocks of an existing results.md that a regeneration carries over, in this order: the
#: realistic-operation block bench/bench_realistic.py writes, and the hand-written findings beside
#: it (measurements of other runs, with their causes).
KEPT_BLOCKS = ("realistic", "findings")


def carry_over(doc: Path, text: str) -> str:
    """``text`` (a new results.md) with the :data:`KEPT_BLOCKS` of the existing ``doc`` put
    before its "## Reproduce" section."""
    kept = "\n\n".join(b for b in (_kept_block(doc, name) for name in KEPT_BLOCKS) if b)
    if not kept:
        return text
    k = text.find("## Reproduce")
    return text[:k] + kept + "\n\n" + text[k:]


def _kept_block(doc: Path, name: str) -> str:
    """The ``<!-- name:begin -->`` ... ``<!-- name:end -->`` block of an existing ``doc`` ("" if none)."""
    if not doc.is_file():
        return ""
    text = doc.read_text(encoding="utf-8")
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    i, j = text.find(begin), text.find(end)
    return text[i : j + len(end)] if 0 <= i < j else ""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m wheelrail_monitor.report``."""
    ap = argparse.ArgumentParser(
        prog="python -m wheelrail_monitor.report", description="Regenerate docs/results.md and docs/figures/*.png."
    )
    ap.add_argument("--out", default="docs", help="output directory (default: docs)")
    ap.add_argument("--quick", action="store_true", help="fewer seeds and shorter runs (tests)")
    ap.add_argument(
        "--patterns",
        action="store_true",
        help="only print the 30 m/s saturation patterns (seed 7, mean over 3-10 s) as fis.yaml lines",
    )
    a = ap.parse_args(argv)
    try:
        if a.patterns:
            p, fis = load_params(), load_fis()
            print(_patterns_yaml(_patterns(p, fis, TABLE1_CURVES, 30.0, (DEFAULT_SEED,), 10.0)))
            return 0
        args = " ".join(sys.argv[1:]) if argv is None else " ".join(argv)
        generate(Path(a.out), quick=a.quick, command=f"python -m wheelrail_monitor.report {args}".strip())
    except WheelrailError as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"report: cannot write to '{a.out}': {exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
