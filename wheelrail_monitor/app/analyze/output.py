"""What ``analyze`` writes: ``estimate.csv``, the summary text, ``estimate.png`` (drawn in a child
process, :class:`PlotWorker`) and the progress bar; formats in ``docs/analyze.md``."""

from __future__ import annotations

import math
import pickle
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from wheelrail_monitor.app.analyze.limit_run import LIMIT_COLUMNS, LimitRun
from wheelrail_monitor.app.analyze.load import BagArrays
from wheelrail_monitor.app.analyze.stats import SETTLE_TOL, SegmentStats
from wheelrail_monitor.errors import BagError
from wheelrail_monitor.estimator.metrics import published_stats
from wheelrail_monitor.interface import ESTIMATE, TORQUE, TRUE_ADHESION

__all__ = [
    "CSV_NAME",
    "PLOT_NAME",
    "SUMMARY_NAME",
    "CSV_COLUMNS",
    "write_csv",
    "summary_text",
    "limit_summary",
    "runs_of",
    "plot",
    "PlotWorker",
    "Progress",
]

F64 = NDArray[np.float64]

CSV_NAME = "estimate.csv"
PLOT_NAME = "estimate.png"
SUMMARY_NAME = "summary.txt"
#: Every column ``estimate.csv`` may have, in order (``truth`` and ``live_estimate`` only when
#: the bag has them); ``estimate`` / ``valid`` are the paper's FIS path, the last six the at-limit
#: estimator's (``limit_estimate`` NaN where withheld, ``at_limit`` 0/1; :mod:`.limit_run`).
CSV_COLUMNS = (
    "t",
    "estimate",
    "valid",
    "truth",
    "live_estimate",
    "torque_ratio",
    "r1",
    "r2",
    "r3",
    "r4",
    *LIMIT_COLUMNS,
)
#: The plot child's program, run by path (see :mod:`.plot_process`).
PLOT_PROCESS = Path(__file__).with_name("plot_process.py")


def write_csv(path: Path, cols: dict[str, NDArray[Any]], *, force: bool) -> None:
    """``estimate.csv``: the columns in order, ``t`` to the ns, ``valid`` as 0/1.

    Raises
    ------
    BagError
        ``path`` exists (without ``force``) or cannot be written.
    """
    names = list(cols)
    data = np.column_stack([np.asarray(cols[n], float) for n in names])
    fmt = ["%.9f" if n == "t" else "%d" if n in ("valid", "at_limit") else "%.9g" for n in names]
    # What np.savetxt(delimiter=",", fmt=fmt) writes, row by row from Python floats: savetxt
    # converts every row into numpy scalars first (49 -> 36 ms for 12 000 rows; same bytes).
    row = ",".join(fmt) + "\n"
    try:
        with open(path, "w" if force else "x", newline="") as fh:
            fh.write(",".join(names) + "\n")
            fh.writelines([row % tuple(r) for r in data.tolist()])
    except FileExistsError:
        raise BagError(f"{path}: already exists (use --force to overwrite)") from None
    except OSError as exc:
        raise BagError(f"{path}: cannot write ({exc.strerror})") from None


def _fmt(x: float, spec: str = ".3f") -> str:
    if math.isnan(x):
        return "-"
    if math.isinf(x):
        return "never"
    return format(x, spec)


def _nearest_value_gap(t: F64, est: F64, lt: F64, lv: F64, window: float) -> F64:
    """Per live message: the smallest |offline - live| over valid estimates within ``window`` [s]."""
    best = np.full(len(lt), np.inf)
    i = np.searchsorted(t, lt)
    for off in range(-3, 4):
        j = np.clip(i + off, 0, len(t) - 1)
        d = np.abs(est[j] - lv)
        d[~np.isfinite(d) | (np.abs(t[j] - lt) > window)] = np.inf
        best = np.minimum(best, d)
    best[~np.isfinite(best)] = np.nan
    return best


def summary_text(
    a: BagArrays,
    t: F64,
    est_raw: F64,
    valid: NDArray[np.bool_],
    truth: F64 | None,
    live: F64 | None,
    segs: Sequence[SegmentStats],
    gaps: list[tuple[float, float]],
    output_rate: float,
) -> str:
    """The printed summary (without the ``wrote:`` line); its lines are explained in ``docs/analyze.md``."""
    lines = [f"bag: {a.path}"]
    dur = float(a.t[-1] - a.t[0] + 1.0 / a.rate)
    lines.append(
        f"duration: {dur:.3f} s of IMU data (stamps {a.t[0]:.3f} .. {a.t[-1]:.3f} s), "
        f"{len(a.t)} IMU samples at {a.rate:g} Hz"
    )
    lines.append(f"estimates: {len(t)} at {output_rate:g} Hz, {int(np.sum(valid))} valid")
    lines.append(f"speed: {a.speed_source}")
    lines.append(f"torque: {a.torque_source}")
    if gaps:
        lines.append(
            f"gaps (estimator restarted): {len(gaps)}: "
            + ", ".join(f"{x:.3f}..{y:.3f} s" for x, y in gaps[:5])
            + (" ..." if len(gaps) > 5 else "")
        )
    for n in a.notes:
        if n != a.speed_source and not n.startswith(f"no {TORQUE}:"):  # said above
            lines.append(f"note: {n}")
    est = np.where(valid, est_raw, np.nan)
    lines.append(
        "FIS path (the paper's estimator, fis_estimator's estimator: fis; it assumes full traction at the "
        "adhesion peak, so outside it, in part traction, coasting or braking, its valid estimates are not "
        "the rail's; what the graph publishes by default is the at-limit block below):"
    )
    if truth is not None and segs:
        lines.append(
            f"segments (from changes of {TRUE_ADHESION}; settled: |estimate - truth| <= "
            f"{SETTLE_TOL:g} until the segment ends; valid estimates only; not scored within one "
            "truth period of a change, where the unstamped truth is placed only to about that):"
        )
        lines.append("   #  start [s]   end [s]  truth  curve      settling [s]  steady error  steady mean")
        for i, s in enumerate(segs, 1):
            lines.append(
                f"  {i:2d} {s.start:10.3f} {s.end:9.3f}  {s.truth:5.3f}  {s.curve or '-':9s} "
                f"{_fmt(s.settling_time):>13s} {_fmt(s.steady_error, '.4f'):>13s} "
                f"{_fmt(s.steady_mean):>12s}"
            )
    elif truth is None:
        lines.append(f"no {TRUE_ADHESION} in the bag: no truth, no per-segment statistics")
    ok = np.isfinite(est)
    if np.any(ok):
        lines.append(
            f"estimate (valid): mean {np.mean(est[ok]):.3f}, min {np.min(est[ok]):.3f}, max {np.max(est[ok]):.3f}"
        )
    else:
        lines.append("estimate: no valid estimate")
    if truth is not None:
        both = ok & np.isfinite(truth)
        if np.any(both):
            err = est[both] - truth[both]
            lines.append(
                f"error against truth (valid): mean |e| {np.mean(np.abs(err)):.4f}, rms "
                f"{np.sqrt(np.mean(err * err)):.4f}, within {SETTLE_TOL:g}: "
                f"{100.0 * np.mean(np.abs(err) <= SETTLE_TOL):.1f} % of {int(np.sum(both))}"
            )
    if live is not None:
        both = ok & np.isfinite(live)
        if np.any(both):
            d = np.abs(est[both] - live[both])
            lines.append(
                f"live {ESTIMATE} (unstamped, by log time): {int(np.sum(np.isfinite(live)))} "
                f"matched an instant; offline - live: max |d| {np.max(d):.3g}, mean |d| {np.mean(d):.3g}, "
                f"equal (|d| < 1e-6) {100.0 * np.mean(d < 1e-6):.1f} %"
            )
            near = _nearest_value_gap(t, est, a.live_t, a.live_v, 2.5 / output_rate)
            fin = np.isfinite(near)
            if np.any(fin):
                lines.append(
                    f"  allowing +-2 instants of log-time misalignment: max |d| {np.max(near[fin]):.3g}, "
                    f"equal {100.0 * np.mean(near[fin] < 1e-6):.1f} % of {int(np.sum(fin))}"
                )
        else:
            lines.append(f"live {ESTIMATE}: no message matched an estimate instant")
    return "\n".join(lines)


#: The summary judges the lower bound this long after a change of truth no more [s] (issue 11).
SETTLE_AFTER_CHANGE = 2.5


def runs_of(t: F64, flag: NDArray[np.bool_], period: float) -> list[tuple[float, float]]:
    """The stretches ``(start, end)`` [s] where ``flag`` holds at the instants ``t`` (each instant
    stands for the ``period`` [s] ending at it)."""
    f = np.asarray(flag, bool)
    if not np.any(f):
        return []
    edges = np.diff(np.r_[0, f.astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t[a] - period), float(t[b])) for a, b in zip(starts, ends, strict=True)]


def limit_summary(a: BagArrays, lim: LimitRun, segs: Sequence[SegmentStats], output_rate: float) -> str:
    """The at-limit estimator's part of the summary: published estimates scored where published
    (count, coverage, largest error) per segment, the lower bound, the at-limit share, notes."""
    lines = ["at-limit estimator (fis_estimator's default; an estimate only at the adhesion limit):"]
    b = lim.batch
    if b is None or len(b.t) == 0:
        lines += [f"  note: {n}" for n in lim.notes] or ["  no output"]
        return "\n".join(lines)
    pub = np.isfinite(b.estimate)
    lb = b.lower_bound[np.isfinite(b.lower_bound)]
    lines.append(
        f"  outputs: {len(b.t)} at {output_rate:g} Hz ({lim.rate:g} Hz wheel speeds); estimates published: "
        f"{int(pub.sum())} ({100.0 * pub.mean():.1f} %); at the limit: {100.0 * b.at_limit.mean():.1f} %"
    )
    if len(lb):
        lines.append(f"  lower bound: {len(lb)} outputs, mean {lb.mean():.3f}, max {lb.max():.3f}")
    if np.any(pub):
        e = b.estimate[pub]
        lines.append(
            f"  estimate (published): mean {e.mean():.3f}, min {e.min():.3f}, max {e.max():.3f}; "
            f"1-sigma mean {np.mean(b.sigma[pub]):.4f}"
        )
    if a.has_truth:
        truth = a.scored_truth_at(b.t)
        bounds = [(s.start, s.end, f"{s.truth:.3f}") for s in segs] or [(float(b.t[0]), float(b.t[-1]) + 1e-9, "all")]
        rows = published_stats(b.t, b.estimate, truth, bounds)
        lines.append("  scored where published (per segment):")
        lines.append("     #  start [s]   end [s]  truth  published  coverage  max error  mean error")
        for i, r in enumerate(rows, 1):
            lines.append(
                f"    {i:2d} {r.start:10.3f} {r.end:9.3f}  {r.truth:5.3f} {r.published:10d} "
                f"{_fmt(100.0 * r.coverage, '.1f'):>8s}% {_fmt(r.max_error, '.4f'):>10s} "
                f"{_fmt(r.mean_error, '.4f'):>11s}"
            )
        both = pub & np.isfinite(truth)
        if np.any(both):
            err = np.abs(b.estimate[both] - truth[both])
            lines.append(
                f"  error against truth (published only): max {err.max():.4f}, mean {err.mean():.4f}, "
                f"within {SETTLE_TOL:g}: {100.0 * np.mean(err <= SETTLE_TOL):.1f} % of {int(both.sum())}"
            )
        # the issue-11 target: outside SETTLE_AFTER_CHANGE s after a change of the truth
        settled = np.ones(len(b.t), bool)
        for seg in list(segs)[1:]:
            settled &= ~((b.t >= seg.start - 1.0 / output_rate) & (b.t < seg.start + SETTLE_AFTER_CHANGE))
        below = np.isfinite(b.lower_bound) & np.isfinite(truth) & settled
        if np.any(below):
            over = b.lower_bound[below] - truth[below]
            lines.append(
                f"  lower bound - truth (outside {SETTLE_AFTER_CHANGE:g} s after a change of truth): "
                f"max {over.max():+.4f} over {int(below.sum())} outputs"
            )
    if a.has_live and np.any(pub):
        live = a.live_at(b.t, 0.5 / output_rate)
        both = pub & np.isfinite(live)
        if np.any(both):
            d = np.abs(b.estimate[both] - live[both])
            lines.append(
                f"  live {ESTIMATE} (a bag of estimator: limit) against these: {int(both.sum())} matched, "
                f"max |d| {d.max():.3g}, equal (|d| < 1e-6) {100.0 * np.mean(d < 1e-6):.1f} %"
            )
    lines += [f"  note: {n}" for n in lim.notes]
    return "\n".join(lines)


def plot(**kwargs: Any) -> None:
    """Draw ``estimate.png`` in this process (:func:`.plot_process.draw`, the same keywords)."""
    # matplotlib stays out of analyze's main process (its start-up is measured): the plot child
    # imports it at once, this process only when it draws the plot itself (the fallback).
    from wheelrail_monitor.app.analyze.plot_process import draw

    draw(**kwargs)


class PlotWorker:
    """The plot in a child process (:data:`PLOT_PROCESS`), started first, so that importing
    matplotlib (about 0.3 s) overlaps reading and estimating on another core.

    Falls back to plotting in this process when the child cannot be started or never got going
    (it writes a line on its stdout once it has imported matplotlib and the package).
    """

    def __init__(self) -> None:
        self._path = ""
        self._kwargs: dict[str, Any] = {}
        self._writer: threading.Thread | None = None
        from wheelrail_monitor.app.analyze_entry import spawn_plot_child, take_plot_child

        # started by the CLI before its imports, or now
        self.proc: subprocess.Popen[bytes] | None = take_plot_child() or spawn_plot_child()

    def send(self, **kwargs: Any) -> None:
        """Hand the plot (the keywords of :func:`.plot_process.draw`) to the child without waiting
        for it (a thread writes its stdin: a child still importing matplotlib reads it only then);
        in this process without a child."""
        self._path = str(kwargs["path"])
        self._kwargs = kwargs
        if self.proc is None:
            plot(**kwargs)
            return
        assert self.proc.stdin is not None
        data = pickle.dumps(kwargs, protocol=pickle.HIGHEST_PROTOCOL)
        self._writer = threading.Thread(target=_feed, args=(self.proc.stdin, data), name="plot-stdin", daemon=True)
        self._writer.start()

    def finish(self) -> None:
        """Wait for the child; raises BagError with its one-line message if it failed."""
        if self.proc is None:
            return
        assert self.proc.stdout is not None and self.proc.stderr is not None
        err = self.proc.stderr.read()  # to its end: the child has exited (or closed it)
        self.proc.stderr.close()
        started = bool(self.proc.stdout.read())
        self.proc.stdout.close()
        rc = self.proc.wait()
        self._join()
        if rc != 0 and not started:  # the child never got going (the package not importable there)
            try:
                plot(**self._kwargs)
            except ImportError as exc:
                raise BagError(f"{self._path}: cannot plot ({type(exc).__name__}: {exc})") from None
            return
        if rc != 0:
            lines = err.decode(errors="replace").strip().splitlines()
            line = lines[-1] if lines else f"plot process exited with status {rc}"
            raise BagError(line if line.startswith(self._path) else f"{self._path}: cannot plot ({line})")

    def close(self) -> None:
        """End the child if it is still running (after an error)."""
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._join()  # its write ends with the child (a broken pipe)
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            try:
                if f is not None:
                    f.close()
            except OSError:  # a broken pipe to a dead child
                pass

    def _join(self) -> None:
        if self._writer is not None:
            self._writer.join()
            self._writer = None


def _feed(pipe: IO[bytes], data: bytes) -> None:
    """Write ``data`` into the child's stdin and close it; a child that died (a broken pipe) is
    reported by :meth:`PlotWorker.finish`."""
    try:
        pipe.write(data)
    except (BrokenPipeError, ValueError):  # ValueError: closed by PlotWorker.close
        pass
    finally:
        try:
            pipe.close()
        except OSError:
            pass


class Progress:
    """A one-line text progress bar on stderr (only when enabled)."""

    def __init__(self, enabled: bool, stream: IO[str] | None = None) -> None:
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self._last = -1.0
        self._phase = ""

    def __call__(self, frac: float, phase: str = "reading") -> None:
        if not self.enabled:
            return
        frac = min(max(frac, 0.0), 1.0)
        if phase == self._phase and frac - self._last < 0.02 and frac < 1.0:
            return
        self._phase, self._last = phase, frac
        n = int(round(30 * frac))
        self.stream.write(f"\ranalyze: {phase:10s} [{'#' * n}{'.' * (30 - n)}] {100 * frac:3.0f} %")
        self.stream.flush()

    def done(self) -> None:
        """End the bar's line."""
        if self.enabled and self._phase:
            self.stream.write("\n")
            self.stream.flush()
