"""Faults during ``wheelrail-monitor run``: real node processes killed with SIGKILL.

* An estimation node or the traction controller killed during a recorded run is reported and
  restarted by the entry script; the estimate flows again; the run exits 0; the recorder keeps
  recording, so the bag is complete and holds the messages from before and after each crash.
* ``--restart never``: the death is reported, the monitor runs to the end, exit status 1.
* The simulator (the graph's clock and scenario) is not restarted: its death ends the run with
  status 1 and leaves no process behind.

SIGINT/SIGTERM of the entry script (every process stopped, bag finalised, no orphan) is
covered by ``test_graph.py::test_ctrl_c_stops_every_process``.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Vector3Stamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu

from wheelrail_monitor.app.run.graph import node_of_command
from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.interface import CLOCK, ESTIMATE_STAMPED, IMU, NODES
from wheelrail_monitor.paths import config_path
from wheelrail_monitor.ros import proctree
from wheelrail_monitor.ros.node import QOS, stamp_to_float

pytestmark = pytest.mark.graph

MARK = "WHEELRAIL_TEST_FAULT"


def node_pid(parent: int, module: str) -> int:
    """PID of the child of ``parent`` running the node of ``module`` (its console script or ``python -m``)."""
    for pid in proctree.children(parent):
        name = node_of_command(proctree.cmdline(pid))
        if name is not None and NODES[name].module == module:
            return pid
    raise AssertionError(f"no process of {module} under {parent}")


def start_run(args: list[str], marker: str) -> subprocess.Popen[str]:
    env = dict(os.environ, **{MARK: marker})
    return subprocess.Popen(
        [sys.executable, "-m", "wheelrail_monitor", "run", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )


def run_and_kill(args: list[str], marker: str, at_line: str, module: str) -> tuple[int, list[str], int]:
    """``run`` with ``args``; SIGKILL the process of ``module`` when the live view prints ``at_line``.

    Returns the exit status, the output lines and the pid killed.
    """
    proc = start_run(args, marker)
    assert proc.stdout is not None
    lines: list[str] = []
    pid = -1
    for line in proc.stdout:
        lines.append(line.rstrip("\n"))
        if pid < 0 and line.strip().startswith(at_line):
            pid = node_pid(proc.pid, module)
            os.kill(pid, signal.SIGKILL)
    return proc.wait(timeout=60), lines, pid


def stamps_and_values(bag: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    t, v = [], []
    for m in BagReader(bag).messages([topic]):
        msg: Any = deserialize_message(m.data, Vector3Stamped)
        t.append(stamp_to_float(msg.header.stamp))
        v.append(msg.vector.x)
    return np.array(t), np.array(v)


def imu_stamps(bag: Path) -> np.ndarray:
    out = []
    for m in BagReader(bag).messages([IMU]):
        msg: Any = deserialize_message(m.data, Imu)
        out.append(stamp_to_float(msg.header.stamp))
    return np.array(out)


ORDER = ("fis_estimator", "kalman_bank", "residual_rms", "traction_pi")
MODULES = {name: NODES[name].module for name in ORDER}
DURATION = 30.0


def test_killed_nodes_are_restarted_and_the_bag_keeps_everything(
    tmp_path: Path, ros_domain: int, ros_context: Context
) -> None:
    """Kill each node in turn (the next once the estimate is back): restarted, run exits 0, bag whole."""
    bag = tmp_path / "bag"
    marker = f"kill-{ros_domain}"
    # this process watches the estimate (stamp = IMU time it used) and the simulated clock
    ctx = ros_context
    watcher = rclpy.create_node("fault_watcher", context=ctx)
    est_stamps: list[float] = []
    clock = [0.0]

    def on_estimate(m: Any) -> None:
        est_stamps.append(stamp_to_float(m.header.stamp))

    def on_clock(m: Any) -> None:
        clock[0] = stamp_to_float(m.clock)

    watcher.create_subscription(Vector3Stamped, ESTIMATE_STAMPED, on_estimate, QOS["output"])
    watcher.create_subscription(Clock, CLOCK, on_clock, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(watcher)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    proc = start_run(["--curve", "C_B", "--duration", str(DURATION), "--record", str(bag)], marker)
    assert proc.stdout is not None
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(ln.rstrip("\n") for ln in proc.stdout or ()), daemon=True)
    reader.start()
    killed: dict[str, tuple[int, float]] = {}  # name -> (pid, stamp of the last estimate before the kill)
    todo = list(ORDER)
    back_from = 3.0  # kill the next node once estimates cover 1 s of data after this time
    try:
        while proc.poll() is None:
            time.sleep(0.05)
            if not todo:
                continue
            if killed and not any(f"restarted node '{list(killed)[-1]}'" in ln for ln in list(lines)):
                continue
            if est_stamps and est_stamps[-1] > back_from + 1.0:
                name = todo.pop(0)
                pid = node_pid(proc.pid, MODULES[name])
                os.kill(pid, signal.SIGKILL)
                # the estimate may lag the clock on a loaded machine: what counts is the IMU
                # time of the last estimate out before the kill
                killed[name] = (pid, est_stamps[-1])
                back_from = est_stamps[-1] + 0.5
        reader.join(timeout=10)
    finally:
        ex.shutdown(timeout_sec=2.0)
        watcher.destroy_node()
    assert proc.wait(timeout=60) == 0, "\n".join(lines[-40:])
    out = "\n".join(lines)
    assert list(killed) == list(ORDER), f"not every node could be killed in {DURATION} s: {out[-3000:]}"
    for name, (pid, _) in killed.items():
        # detected and reported (name, pid, signal, what next), then restarted
        assert f"[launch] node '{name}' (pid {pid}) killed by SIGKILL; restarting in" in out
        assert re.search(rf"\[launch\] restarted node '{name}' \(pid \d+\)", out), out
    assert proctree.with_env(MARK, marker) == []
    # the recorder kept recording through every crash: a complete bag with all IMU samples
    assert BagReader(bag).complete
    recorded = imu_stamps(bag)
    imu = np.unique(recorded)
    assert len(imu) == len(recorded)  # no message recorded twice
    assert len(imu) >= 0.99 * DURATION * 200
    # IMU samples of every simulated second were recorded, through all the crashes (the IMU is
    # best effort: a loaded machine may drop single samples, never a crash's worth)
    per_second = np.bincount(np.floor(imu - 1e-9).astype(int), minlength=int(DURATION))[: int(DURATION)]
    assert np.all(per_second > 100), (per_second, killed)
    t, est = stamps_and_values(bag, ESTIMATE_STAMPED)
    assert np.all(np.isfinite(est))
    outages = {}
    for name, (_, at) in killed.items():
        assert np.any((t > at - 3.0) & (t <= at)), f"no estimate in the bag in the 3 s before {name} was killed"
        after = t[t > at - 0.5]
        assert len(after) > 1, f"no estimate in the bag after {name} was killed"
        outages[name] = round(float(np.max(np.diff(after[after < at + 10.0]))), 2)
    print("longest pause of the estimate after each kill [s, simulated time at speedup 1]:", outages)
    kills = {n: round(at, 2) for n, (_, at) in killed.items()}
    each_second = [round(float(v), 3) for v in est[np.searchsorted(t, np.arange(1.0, t[-1], 1.0))]]
    # the estimate is right again at the end: the restarted nodes work as before
    tail = est[t > DURATION - 1.5]
    assert len(tail) > 10 and np.all(np.abs(tail - 0.20) < 0.02), (
        f"killed at {kills}; estimate each second {each_second}"
    )


def test_restart_never_reports_the_death_and_exits_1(tmp_path: Path, ros_domain: int) -> None:
    marker = f"never-{ros_domain}"
    rc, lines, pid = run_and_kill(
        ["--curve", "C_B", "--duration", "6", "--restart", "never"], marker, "3.0", MODULES["residual_rms"]
    )
    out = "\n".join(lines)
    assert rc == 1, out[-3000:]
    assert f"node 'residual_rms' (pid {pid}) killed by SIGKILL; not restarted" in out
    assert "error: node(s) residual_rms died and were not restarted" in out
    assert "restarted node" not in out
    # the fis reports the missing input (the live view shows the level of its diagnostics): WARN,
    # degraded input, with the at-limit estimator (it runs on without the residuals), STALE with fis
    assert any(
        {"STALE", "WARN"} & set(ln.split()) for ln in lines if re.match(r"\s+[45]\.0 ", ln)
    )  # the diagnostics column
    assert proctree.with_env(MARK, marker) == []


def test_a_killed_simulator_ends_the_run_with_status_1(tmp_path: Path, ros_domain: int) -> None:
    marker = f"sim-{ros_domain}"
    bag = tmp_path / "bag"
    rc, lines, pid = run_and_kill(
        ["--curve", "C_B", "--duration", "30", "--record", str(bag)],
        marker,
        "2.0",
        NODES["wheelset_sim"].module,
    )
    out = "\n".join(lines)
    assert rc == 1, out[-3000:]
    assert f"node 'wheelset_sim' (pid {pid}) killed by SIGKILL; not restarted" in out
    assert "error: wheelset_sim ended with status -9" in out
    assert "Traceback" not in out
    assert proctree.with_env(MARK, marker) == []
    assert BagReader(bag).complete  # the recorder was stopped cleanly
    assert len(imu_stamps(bag)) > 300  # what was recorded before the crash is kept


@pytest.mark.parametrize("executor", ["events", "single"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_each_node_process_ends_on_a_signal(ros_domain: int, executor: str, sig: signal.Signals) -> None:
    """Every node process, signalled directly (not through ``run``), ends within 5 s with
    status 0, on either executor (ros.node.make_executor): the issue's caution that the
    EventsExecutor's spin once ignored SIGTERM. The nodes are mid-spin: waiting for the
    graph (the simulator) or for input (the others)."""
    env = dict(os.environ, WHEELRAIL_EXECUTOR=executor)
    procs = {
        n: subprocess.Popen(
            [sys.executable, "-m", m, "--ros-args", "--params-file", str(config_path("params.yaml"))],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for n, m in ((n, info.module) for n, info in NODES.items())
    }
    try:
        time.sleep(4.0)  # imports, node construction, first spins
        assert {n: p.poll() for n, p in procs.items()} == {n: None for n in procs}
        for p in procs.values():
            p.send_signal(sig)
        t0 = time.monotonic()
        codes = {n: p.wait(timeout=10) for n, p in procs.items()}
        took = time.monotonic() - t0
        errors = {n: p.stderr.read()[-1500:] for n, p in procs.items() if p.stderr is not None}
        assert codes == {n: 0 for n in procs}, errors
        # within the 5 s the supervisor gives SIGINT before it escalates (supervisor.Graph.stop)
        assert took < 5.0, (took, errors)
        assert not any("Traceback" in e for e in errors.values()), errors
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
