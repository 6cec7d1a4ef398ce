"""``analyze BAG [--out DIR] [--force]``: the estimator offline over a recorded bag.

Reads the sensor, speed and torque topics (:mod:`.load`, through :mod:`wheelrail_monitor.bag.columns`),
runs :func:`wheelrail_monitor.estimator.pipeline.estimate_batch` over every gap-free run of samples
and, beside it, the at-limit estimator (:mod:`.limit_run`, from the wheel speeds, ``/traction/mode``
and ``/vehicle/axle_load``), and writes ``estimate.csv``, ``estimate.png`` and ``summary.txt``
(:mod:`.output`). Alignment rules, outputs and figures: ``docs/analyze.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from wheelrail_monitor.app.analyze.limit_inputs import LimitReading
from wheelrail_monitor.app.analyze.limit_run import LimitRun, run_limit
from wheelrail_monitor.app.analyze.load import (
    DEFAULT_SPEED,
    MAX_LAT_ACC,
    MAX_YAW_RATE,
    BagArrays,
    check_types,
    load_bag_arrays,
)
from wheelrail_monitor.app.analyze.output import (
    CSV_COLUMNS,
    CSV_NAME,
    PLOT_NAME,
    SUMMARY_NAME,
    PlotWorker,
    Progress,
    limit_summary,
    plot,
    runs_of,
    summary_text,
    write_csv,
)
from wheelrail_monitor.app.analyze.stats import SETTLE_TOL, SegmentStats, segments
from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.errors import BagError
from wheelrail_monitor.estimator.align import window_mean
from wheelrail_monitor.estimator.pipeline import BatchResult, EstimatorConfig, estimate_batch
from wheelrail_monitor.plant.imu import ImuModel
from wheelrail_monitor.plant.wheelset_params import load_params

__all__ = [
    "DEFAULT_SPEED",
    "GAP_RESET",
    "MAX_YAW_RATE",
    "MAX_LAT_ACC",
    "SETTLE_TOL",
    "CSV_COLUMNS",
    "BagArrays",
    "estimate_runs",
    "SegmentStats",
    "AnalyzeResult",
    "load_bag_arrays",
    "analyze",
    "default_out_dir",
    "cmd_analyze",
]

F64 = NDArray[np.float64]

#: A stamp step longer than this restarts the estimator [s] (``kalman_bank`` ``gap_reset``).
GAP_RESET: float = 0.1
#: A progress bar is shown for bags longer than this [s] (when stderr is a terminal).
PROGRESS_MIN_DURATION: float = 30.0


@dataclass(frozen=True)
class AnalyzeResult:
    """What :func:`analyze` produced.

    Attributes
    ----------
    out_dir, csv_path, plot_path, summary_path : Path
        Output directory and files.
    summary : str
        The printed summary.
    arrays : BagArrays
        The inputs read from the bag.
    t, estimate, valid, torque_ratio, residuals : ndarray
        Estimates at the output instants (``residuals`` shape (M, 4)); ``estimate`` is NaN
        where no rule fired.
    truth, live : ndarray or None
        Truth and live estimate at the same instants (None if the bag has none).
    segments : tuple of SegmentStats
        Per segment (empty without truth).
    timings : dict
        Wall time per phase [s]: ``read``, ``estimate``, ``limit``, ``csv``, ``plot``.
    limit : LimitRun
        The at-limit estimator's outputs (its own instants) and notes.
    limit_columns : dict
        Its columns of ``estimate.csv`` at ``t`` (:data:`.limit_run.LIMIT_COLUMNS`).
    """

    out_dir: Path
    csv_path: Path
    plot_path: Path
    summary_path: Path
    summary: str
    arrays: BagArrays
    t: F64
    estimate: F64
    valid: NDArray[np.bool_]
    torque_ratio: F64
    residuals: F64
    truth: F64 | None
    live: F64 | None
    segments: tuple[SegmentStats, ...]
    timings: dict[str, float]
    limit: LimitRun | None = None
    limit_columns: dict[str, F64] | None = None


def default_out_dir(bag: str | os.PathLike[str]) -> Path:
    """``<bag>_analysis`` next to the bag (for ``x.mcap``: ``x_analysis``)."""
    p = Path(bag)
    if p.name in ("", ".", ".."):
        p = p.resolve()
    if p.is_file() or p.suffix == ".mcap":
        if p.name == "metadata.yaml":
            p = p.parent
        else:
            return p.with_name(p.stem + "_analysis")
    return p.with_name(p.name + "_analysis")


def estimate_runs(
    a: BagArrays, *, config: EstimatorConfig | None = None
) -> tuple[BatchResult, list[tuple[float, float]]]:
    """:func:`estimate_batch` over every gap-free run of a bag's samples (``analyze`` and ``fleet``).

    Returns the concatenated result and the gaps ``(t_before, t_after)`` [s] it was cut at. A
    rejected torque in force withholds every estimate whose torque window holds it.
    """
    cfg = config or EstimatorConfig()
    params = load_params()
    imu = ImuModel(rate=a.rate)
    _, _, dec = cfg.samples(a.rate)
    step = np.diff(a.t)
    cut = np.flatnonzero(step > max(GAP_RESET, 1.5 / a.rate)) + 1
    bounds = list(zip([0, *cut.tolist()], [*cut.tolist(), len(a.t)], strict=False))
    gaps = [(float(a.t[c - 1]), float(a.t[c])) for c in cut.tolist()]
    rejected = ~np.isfinite(a.torque)  # a rejected torque in force (load.torque_ok)
    torque = np.where(rejected, 0.0, a.torque)
    parts = []
    for lo, hi in bounds:
        if hi - lo < dec:
            continue
        parts.append(
            estimate_batch(
                params,
                imu,
                a.t[lo:hi],
                a.yaw_rate[lo:hi],
                a.lat_acc[lo:hi],
                a.speed[lo:hi],
                torque[lo:hi],
                config=cfg,
            )
        )
    if not parts:
        raise BagError(f"{a.path}: too short: no run of {dec} IMU samples (one output period) without a gap")
    res = (
        parts[0]
        if len(parts) == 1
        else BatchResult(*(np.concatenate([getattr(p, f) for p in parts]) for f in BatchResult._fields))
    )
    if np.any(rejected):  # as fis_estimator: no estimate from a torque window that holds a rejected torque
        held = window_mean(a.t, rejected.astype(np.float64), res.t - cfg.torque_window, res.t) > 0
        res = res._replace(adhesion=np.where(held, np.nan, res.adhesion), valid=res.valid & ~held)
    return res, gaps


def analyze(
    path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str] | None = None,
    *,
    force: bool = False,
    progress: bool = True,
    fast: bool = True,
    plot_process: bool = True,
    stream: IO[str] | None = None,
    progress_stream: IO[str] | None = None,
) -> AnalyzeResult:
    """Run the estimator over a bag; write ``estimate.csv``, ``estimate.png``, ``summary.txt``.

    Parameters
    ----------
    path : path
        Bag directory or bare ``.mcap`` file.
    out_dir : path, optional
        Output directory (created); default :func:`default_out_dir` (``<bag>_analysis``).
    force : bool, keyword-only
        Overwrite an existing ``estimate.csv`` (and the other outputs).
    progress : bool, keyword-only
        Allow a progress bar on ``progress_stream`` (default stderr); it is shown only when that
        stream is a terminal and the bag lasts more than 30 s.
    fast : bool, keyword-only
        Use the CDR fast path to read (see :func:`load_bag_arrays`).
    plot_process : bool, keyword-only
        Draw the PNG in a child process started at once, so that importing matplotlib overlaps
        the reading and estimation (False: in this process).
    stream : text file, keyword-only
        Where the summary is printed (default stdout; ``None`` for stdout).

    Returns
    -------
    AnalyzeResult

    Raises
    ------
    BagError
        Unreadable bag, unusable IMU data, existing ``estimate.csv`` without ``force``, or an
        output that cannot be written; one line naming the file.
    """
    bag = Path(path)
    out = Path(out_dir) if out_dir is not None else default_out_dir(bag)
    csv_path, plot_path, summary_path = out / CSV_NAME, out / PLOT_NAME, out / SUMMARY_NAME
    if out.exists() and not out.is_dir():
        raise BagError(f"{out}: exists and is not a directory")
    if not force:
        for f in (csv_path, plot_path, summary_path):
            if f.exists():
                raise BagError(f"{f}: already exists (use --force to overwrite)")
    pstream = progress_stream or sys.stderr
    cfg = EstimatorConfig()
    timings: dict[str, float] = {}
    c0 = time.perf_counter()
    reader = BagReader(bag)  # unreadable bags and bags without IMU fail here, before the plot process
    worker = None
    try:
        check_types(reader.path, reader.topics)
        show = bool(
            progress and getattr(pstream, "isatty", lambda: False)() and reader.duration * 1e-9 > PROGRESS_MIN_DURATION
        )
        bar = Progress(show, pstream)
        worker = PlotWorker() if plot_process else None
        try:
            limit_reading = LimitReading(reader)
            a = load_bag_arrays(reader, output_rate=cfg.output_rate, progress=bar, fast=fast, also=[limit_reading])
            wheels, modes = limit_reading.result()
            c1 = time.perf_counter()
            timings["read"] = c1 - c0
            bar(0.0, "estimating")
            res, gaps = estimate_runs(a, config=cfg)
            c1b = time.perf_counter()
            lim = run_limit(a, wheels, modes, gap_reset=GAP_RESET, output_rate=cfg.output_rate)
            bar(1.0, "estimating")
        finally:
            bar.done()
        c2 = time.perf_counter()
        timings["estimate"] = c1b - c1
        timings["limit"] = c2 - c1b
        t = res.t
        truth = a.truth_at(t) if a.has_truth else None
        live = a.live_at(t, 0.5 / cfg.output_rate) if a.has_live else None
        est_valid = np.where(res.valid, res.adhesion, np.nan)
        # scored against the truth except within one truth period of its changes (scored_truth_at)
        scored = a.scored_truth_at(t) if a.has_truth else None
        segs = segments(a, t, est_valid, scored) if scored is not None else ()
        lcols = lim.at(t, cfg.output_rate)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"{out}: cannot create ({exc.strerror})") from None
        cols: dict[str, NDArray[Any]] = {"t": t, "estimate": res.adhesion, "valid": res.valid.astype(int)}
        if truth is not None:
            cols["truth"] = truth
        if live is not None:
            cols["live_estimate"] = live
        cols["torque_ratio"] = res.torque_ratio
        for i in range(res.residuals.shape[1]):
            cols[f"r{i + 1}"] = res.residuals[:, i]
        cols.update(lcols)
        plot_args: dict[str, Any] = dict(
            path=plot_path,
            t=t,
            est=res.adhesion,
            valid=res.valid,
            truth=truth,
            live=live,
            limit_estimate=lcols["limit_estimate"],
            lower_bound=lcols["lower_bound"],
            at_limit=runs_of(t, lcols["at_limit"] > 0.5, 1.0 / cfg.output_rate),
            segments=[(s.start, s.end, f"{s.truth:.2f} {s.curve}".rstrip()) for s in segs],
            title=f"{a.path.name}: adhesion estimate ({a.rate:g} Hz IMU, {len(t)} estimates)",
            force=force,
        )
        if worker is not None:
            worker.send(**plot_args)  # the child draws while this process writes the summary and the CSV
        text = summary_text(a, t, res.adhesion, res.valid, scored, live, segs, gaps, cfg.output_rate)
        text += "\n" + limit_summary(a, lim, segs, cfg.output_rate)
        write_csv(csv_path, cols, force=force)
        c3 = time.perf_counter()
        timings["csv"] = c3 - c2
        if worker is not None:
            worker.finish()
        else:
            plot(**plot_args)
        c4 = time.perf_counter()
        timings["plot"] = c4 - c3
    finally:
        reader.close()
        if worker is not None:
            worker.close()
    text += f"\nwrote: {csv_path}, {plot_path}, {summary_path}"
    try:
        with open(summary_path, "w" if force else "x") as fh:
            fh.write(text + "\n")
    except FileExistsError:
        raise BagError(f"{summary_path}: already exists (use --force to overwrite)") from None
    except OSError as exc:
        raise BagError(f"{summary_path}: cannot write ({exc.strerror})") from None
    print(text, file=stream or sys.stdout, flush=True)
    return AnalyzeResult(
        out_dir=out,
        csv_path=csv_path,
        plot_path=plot_path,
        summary_path=summary_path,
        summary=text,
        arrays=a,
        t=t,
        estimate=res.adhesion,
        valid=res.valid,
        torque_ratio=res.torque_ratio,
        residuals=res.residuals,
        truth=truth,
        live=live,
        segments=segs,
        timings=timings,
        limit=lim,
        limit_columns=lcols,
    )


def cmd_analyze(args: argparse.Namespace) -> int:
    """``wheelrail-monitor analyze BAG [--out DIR] [--force]``; returns the exit status."""
    analyze(args.bag, args.out, force=bool(getattr(args, "force", False)))
    return 0
