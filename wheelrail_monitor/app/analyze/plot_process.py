"""``estimate.png`` (:func:`draw`) and the child process of ``analyze`` that draws it.

The child is started as ``python -P <this file>``, not with ``-m``: that would import the
``analyze`` package first, and the child must be quick to reach its one slow import, matplotlib,
which overlaps the parent's reading. So this module imports only numpy, :mod:`wheelrail_monitor.app.plots`
and the package's errors and interface, and is given plain data (arrays, tuples). It says it has
started with one line on its stdout, builds the figure without its data (:func:`new_figure`) while
its parent (:class:`~wheelrail_monitor.app.analyze.output.PlotWorker`) still reads and estimates,
then draws what that parent pickles into its stdin and ends with ``os._exit`` (no teardown of
matplotlib's modules). Timings: ``docs/analyze.md``, "Speed work (issue 13)".
"""

from __future__ import annotations

import atexit
import os
import pickle
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from wheelrail_monitor.app.plots import AdhesionPlot, Curve
from wheelrail_monitor.errors import BagError
from wheelrail_monitor.interface import ESTIMATE

__all__ = ["draw", "main"]

F64 = NDArray[np.float64]

#: Line styles of ``estimate.png`` (the truth is :func:`~wheelrail_monitor.app.plots.plot_adhesion`'s).
_LIVE_STYLE = {"color": "C1", "lw": 2.5, "alpha": 0.5, "label": f"live {ESTIMATE}", "zorder": 3}
_ESTIMATE_STYLE = {"color": "C0", "lw": 1.0, "label": "estimate (offline, valid)", "zorder": 4}
_LIMIT_STYLE = {"color": "C2", "lw": 2.0, "label": "at-limit estimate (published)", "zorder": 6}
_BOUND_STYLE = {"color": "C4", "lw": 0.8, "ls": "--", "label": "lower bound", "zorder": 3}
#: The figure's layout (:class:`~wheelrail_monitor.app.plots.AdhesionPlot`), known before the data.
_LAYOUT: dict[str, Any] = {"figsize": (11.0, 4.5), "margins": (0.07, 0.98, 0.12, 0.92)}
#: zlib level of the PNG: 1 writes it in ~2/3 of Pillow's default time (6), ~20 % larger.
_COMPRESS_LEVEL = 1


def new_figure() -> AdhesionPlot:
    """The figure of :func:`draw`, without data, its tick artists made (:meth:`.AdhesionPlot.warm`)."""
    fig = AdhesionPlot(**_LAYOUT)
    fig.warm()
    return fig


def draw(
    path: Path,
    *,
    t: F64,
    est: F64,
    valid: NDArray[np.bool_],
    truth: F64 | None,
    live: F64 | None,
    segments: Sequence[tuple[float, float, str]],
    title: str,
    force: bool,
    limit_estimate: F64 | None = None,
    lower_bound: F64 | None = None,
    at_limit: Sequence[tuple[float, float]] = (),
    figure: AdhesionPlot | None = None,
) -> None:
    """``estimate.png``: truth, live estimate and the valid estimates over time, the segments
    ``(start, end, label)`` shaded and labelled (:func:`~wheelrail_monitor.app.plots.plot_adhesion`);
    the at-limit estimator's published estimates (points), its lower bound (dashed) and the
    at-limit stretches ``(start, end)`` (a strip along the bottom). ``figure``: one of
    :func:`new_figure`, built while waiting for the data (default: a new one).

    Raises
    ------
    BagError
        ``path`` exists (without ``force``) or cannot be written.
    """
    extra = [] if live is None else [Curve(live, style=_LIVE_STYLE)]
    if lower_bound is not None and np.any(np.isfinite(lower_bound)):
        extra.append(Curve(lower_bound, style=_BOUND_STYLE))
    extra.append(Curve(np.where(valid, est, np.nan), style=_ESTIMATE_STYLE))
    if limit_estimate is not None and np.any(np.isfinite(limit_estimate)):
        extra.append(Curve(limit_estimate, style=_LIMIT_STYLE))  # drawn (and listed) last
    try:
        (figure or new_figure()).draw(
            path,
            t,
            None,
            truth=truth,
            extra=extra,
            segments=segments,
            marks=at_limit,
            title=title,
            overwrite=force,
            compress_level=_COMPRESS_LEVEL,
        )
    except FileExistsError:
        raise BagError(f"{path}: already exists (use --force to overwrite)") from None
    except OSError as exc:
        raise BagError(f"{path}: cannot write ({exc.strerror})") from None


def main(stdin: IO[bytes], stdout: IO[bytes], stderr: IO[str]) -> int:
    """Draw the keywords of :func:`draw` read (pickled) from ``stdin``.

    Returns 0, or 2 (a BagError) / 1 (anything else) after one line on ``stderr``.
    """
    stdout.write(b"started\n")
    stdout.flush()
    try:
        figure: AdhesionPlot | None = new_figure()  # while the parent still reads and estimates
    except Exception:  # noqa: BLE001 - draw() makes its own and reports what fails
        figure = None
    try:
        kwargs = pickle.load(stdin)  # only what our own parent process wrote into the pipe
    except EOFError:  # the parent gave up (bag error, Ctrl-C)
        return 0
    try:
        draw(**kwargs, figure=figure)
    except BagError as exc:
        stderr.write(f"{exc}\n")
        return 2
    except Exception as exc:  # noqa: BLE001 - reported by the parent as one line
        text = (str(exc).strip().splitlines() or [""])[0]
        stderr.write(f"{kwargs['path']}: cannot plot ({type(exc).__name__}: {text})\n")
        return 1
    return 0


if __name__ == "__main__":
    rc = main(sys.stdin.buffer, sys.stdout.buffer, sys.stderr)
    atexit._run_exitfuncs()  # the registered clean-ups (matplotlib's temporary config directory)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)  # the PNG is closed: skip the interpreter's teardown (~80 ms with matplotlib loaded)
