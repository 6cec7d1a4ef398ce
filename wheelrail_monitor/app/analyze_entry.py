"""``wheelrail-monitor analyze``'s entry point: the plot child is started before the analyze
package is imported, so that its slow import (matplotlib, ~0.4 s) overlaps this process's
imports as well as the reading (``docs/analyze.md``, "Measured"). Imports nothing heavy itself.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

__all__ = ["PLOT_PROCESS", "spawn_plot_child", "start_plot_child", "take_plot_child", "cmd_analyze"]

#: The plot child's script (``app/analyze/plot_process.py``, :data:`.analyze.output.PLOT_PROCESS`).
PLOT_PROCESS = Path(__file__).resolve().parent / "analyze" / "plot_process.py"

_early: subprocess.Popen[bytes] | None = None


def spawn_plot_child() -> subprocess.Popen[bytes] | None:
    """A new plot child, ``python -P plot_process.py`` with pipes on its stdin, stdout and stderr
    (None if it cannot be started)."""
    try:
        return subprocess.Popen(
            [sys.executable, "-P", str(PLOT_PROCESS)],  # -P: not its directory on sys.path
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
    except OSError:
        return None


def start_plot_child() -> None:
    """Start the plot child now (once); :class:`~.analyze.output.PlotWorker` takes it over."""
    global _early
    if _early is None:
        _early = spawn_plot_child()


def take_plot_child() -> subprocess.Popen[bytes] | None:
    """The child started by :func:`start_plot_child`, if any (then no longer held here)."""
    global _early
    proc, _early = _early, None
    return proc


def _drop(proc: subprocess.Popen[bytes]) -> None:
    """An unused child: with its stdin closed it exits at once (it draws nothing on end of input)."""
    for f in (proc.stdin, proc.stdout, proc.stderr):
        try:
            if f is not None:
                f.close()
        except OSError:
            pass
    try:
        proc.wait(5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def cmd_analyze(args: argparse.Namespace) -> int:
    """``analyze BAG [--out DIR] [--force]``: :func:`wheelrail_monitor.app.analyze.cmd_analyze`
    with the plot child started first."""
    start_plot_child()
    try:
        from wheelrail_monitor.app.analyze import cmd_analyze as run

        return run(args)
    finally:
        left = take_plot_child()  # analyze stopped before it needed the plot (a bad bag or output)
        if left is not None:
            _drop(left)
