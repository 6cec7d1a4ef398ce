"""What makes ``analyze`` fast must not change its numbers (docs/analyze.md, "Measured"): the
scipy.optimize transcriptions give the same bits, the block recursion and the numpy filter
design the same values to round-off, and the ``analyze`` process imports no scipy at all."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from wheelrail_monitor.devtools.sample_bag import write_sample_bag


def test_analyze_process_imports_no_plotting_or_ros(tmp_path: Path) -> None:
    """SciPy designs and runs the filters (eq. 2-3); matplotlib (the plot child draws) and rclpy stay
    out of the analyze process."""
    rows = [((k + 1) / 200.0, 0.001 * math.sin(k / 7), 0.01 * math.cos(k / 5), 30.0, 100.0, 0.3) for k in range(800)]
    bag = write_sample_bag(tmp_path / "bag", rows, rate=200.0)
    code = (
        "import sys, io\n"
        "from wheelrail_monitor.app.analyze import analyze\n"
        f"analyze({str(bag)!r}, {str(tmp_path / 'out')!r}, stream=io.StringIO())\n"
        "bad = ('matplotlib', 'rclpy')\n"
        "print(sorted(m for m in sys.modules if m in bad or m.startswith(tuple(b + '.' for b in bad))))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "[]"  # the plot is drawn by a child process


def test_cli_plot_child_is_used_or_dropped_never_left(tmp_path: Path) -> None:
    import psutil  # type: ignore[import-untyped]  # no type information shipped

    from wheelrail_monitor import cli
    from wheelrail_monitor.app import analyze_entry

    me = psutil.Process()
    before = {c.pid for c in me.children(recursive=True)}
    assert cli.main(["analyze", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2  # fails early
    assert analyze_entry.take_plot_child() is None
    assert {c.pid for c in me.children(recursive=True)} - before == set()
    rows = [((k + 1) / 200.0, 0.001 * math.sin(k / 7), 0.01 * math.cos(k / 5), 30.0, 100.0, 0.3) for k in range(800)]
    bag = write_sample_bag(tmp_path / "bag", rows, rate=200.0)
    assert cli.main(["analyze", str(bag), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "estimate.png").read_bytes()[:4] == b"\x89PNG"
    assert {c.pid for c in me.children(recursive=True)} - before == set()


def test_plot_worker_hands_the_plot_over_without_waiting(tmp_path: Path) -> None:
    """``PlotWorker.send`` returns while its child cannot read (stopped, as a child still importing
    matplotlib would not read), so that analyze writes its CSV meanwhile; the child then draws.
    1.6 MB of plot data: far more than a pipe holds."""
    from wheelrail_monitor.app.analyze.output import PlotWorker

    n = 100_000
    t = np.arange(n) / 200.0
    kw = {
        "path": tmp_path / "estimate.png",
        "t": t,
        "est": 0.3 + 0.01 * np.sin(t),
        "valid": t > 1.0,
        "truth": np.full(n, 0.3),
        "live": None,
        "segments": [(0.0, t[-1], "0.30 C_A")],
        "title": "stopped child",
        "force": False,
    }
    w = PlotWorker()
    try:
        assert w.proc is not None
        os.kill(w.proc.pid, signal.SIGSTOP)
        try:
            sent = threading.Thread(target=lambda: w.send(**kw), daemon=True)
            sent.start()
            sent.join(20.0)
            waited = sent.is_alive()
        finally:
            os.kill(w.proc.pid, signal.SIGCONT)
        assert not waited, "send() waited for the child to read the plot"
        w.finish()
    finally:
        w.close()
    assert (tmp_path / "estimate.png").read_bytes()[:4] == b"\x89PNG"


def test_process_entry_ends_fast_after_its_exit_functions(tmp_path: Path) -> None:
    """``analyze`` run by the process entry (``cli.console``) ends with ``os._exit``
    (cli.FAST_EXIT): after its outputs are written, its summary flushed into a pipe and the exit
    functions run; never returning into the caller. The exit status is the command's."""
    rows = [((k + 1) / 200.0, 0.001 * math.sin(k / 7), 0.01 * math.cos(k / 5), 30.0, 100.0, 0.3) for k in range(800)]
    bag = write_sample_bag(tmp_path / "bag", rows, rate=200.0)
    code = (
        "import atexit, sys\n"
        "atexit.register(lambda: print('exit function ran'))\n"
        "from wheelrail_monitor.cli import console\n"
        "sys.argv = ['wheelrail-monitor', 'analyze', *sys.argv[1:]]\n"
        "console()\n"
        "print('returned into the caller')\n"
    )
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    out = tmp_path / "out"
    p = subprocess.run(
        [sys.executable, "-c", code, str(bag), "--out", str(out)], capture_output=True, text=True, env=env
    )
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert lines[0].startswith("bag: ") and any(line.startswith("wrote: ") for line in lines)
    assert lines[-1] == "exit function ran" and "returned into the caller" not in p.stdout
    assert (out / "estimate.csv").read_text().count("\n") > 1 and (out / "estimate.png").stat().st_size > 0
    again = subprocess.run(
        [sys.executable, "-c", code, str(bag), "--out", str(out)], capture_output=True, text=True, env=env
    )
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "already exists" in again.stderr
    assert again.stdout.splitlines() == ["exit function ran"]


def test_process_entry_under_a_profiler_ends_normally(tmp_path: Path) -> None:
    """``python -m cProfile -m wheelrail_monitor analyze``: no fast exit under a profiler, so
    the profile is printed after the command's output."""
    rows = [((k + 1) / 200.0, 0.001 * math.sin(k / 7), 0.01 * math.cos(k / 5), 30.0, 100.0, 0.3) for k in range(400)]
    bag = write_sample_bag(tmp_path / "bag", rows, rate=200.0)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-m", "cProfile", "-s", "tottime", "-m", "wheelrail_monitor", "analyze", str(bag)]
    p = subprocess.run([*cmd, "--out", str(tmp_path / "out")], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "wrote: " in p.stdout and "function calls" in p.stdout.split("wrote: ")[1]
