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
from pathlib import Path

import numpy as np
import pytest

from wheelrail_monitor.bag import BagReader

pytestmark = pytest.mark.graph

MARK = "WHEELRAIL_TEST_FAULT"


def marked_processes(var: str, value: str) -> list[int]:
    """PIDs of live processes whose environment has ``var=value`` (ours, not another session's)."""
    needle = f"{var}={value}".encode() + b"\0"
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            env = (d / "environ").read_bytes()
            state = (d / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if needle in env and state != "Z":
            out.append(int(d.name))
    return out


def node_pid(parent: int, module: str) -> int:
    """PID of the child of ``parent`` running ``python -m <module>``."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            status = (d / "status").read_text()
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(re.search(r"^PPid:\s+(\d+)", status, re.M).group(1))  # type: ignore[union-attr]
        if ppid == parent and module.encode() in cmd:
            return int(d.name)
    raise AssertionError(f"no process of {module} under {parent}")


def start_run(args: list[str], marker: str) -> subprocess.Popen[str]:
    env = dict(os.environ, **{MARK: marker})
    return subprocess.Popen([sys.executable, "-m", "wheelrail_monitor", "run", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)


def stamps_and_values(bag: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.serialization import deserialize_message

    t, v = [], []
    for m in BagReader(bag).messages([topic]):
        msg = deserialize_message(m.data, Vector3Stamped)
        t.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
        v.append(msg.vector.x)
    return np.array(t), np.array(v)


def imu_stamps(bag: Path) -> np.ndarray:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu

    out = []
    for m in BagReader(bag).messages(["/wheelset/imu"]):
        s = deserialize_message(m.data, Imu).header.stamp
        out.append(s.sec + 1e-9 * s.nanosec)
    return np.array(out)


# node to kill -> simulated second (live-view line) at which it is killed
KILLS = {"fis_estimator": 3.0, "kalman_bank": 7.0, "traction_pi": 11.0, "residual_rms": 14.0}
MODULES = {"fis_estimator": "wheelrail_monitor.nodes.fis_node", "kalman_bank": "wheelrail_monitor.nodes.kalman_node",
           "traction_pi": "wheelrail_monitor.nodes.traction_node", "residual_rms": "wheelrail_monitor.nodes.rms_node"}
DURATION = 18.0


def test_killed_nodes_are_restarted_and_the_bag_keeps_everything(tmp_path: Path, ros_domain: int) -> None:
    bag = tmp_path / "bag"
    marker = f"kill-{ros_domain}"
    proc = start_run(["--curve", "C_B", "--duration", str(DURATION), "--record", str(bag)], marker)
    assert proc.stdout is not None
    lines: list[str] = []
    killed: dict[str, int] = {}
    for line in proc.stdout:
        lines.append(line.rstrip("\n"))
        parts = line.split()
        if parts and re.fullmatch(r"\d+\.\d", parts[0]):
            for name, at in KILLS.items():
                if float(parts[0]) == at and name not in killed:
                    pid = node_pid(proc.pid, MODULES[name])
                    os.kill(pid, signal.SIGKILL)
                    killed[name] = pid
    assert proc.wait(timeout=60) == 0, "\n".join(lines[-40:])
    out = "\n".join(lines)
    assert set(killed) == set(KILLS)
    for name, pid in killed.items():
        # detected and reported (name, pid, signal, what next), then restarted
        assert f"[launch] node '{name}' (pid {pid}) killed by SIGKILL; restarting in" in out
        assert re.search(rf"\[launch\] restarted node '{name}' \(pid \d+\)", out), out
    assert marked_processes(MARK, marker) == []
    # the recorder kept recording through every crash: a complete bag with all IMU samples
    reader = BagReader(bag)
    assert reader.complete
    imu = imu_stamps(bag)
    n = int(DURATION * 200)
    assert len(imu) >= 0.99 * n and np.all(np.diff(imu) > 0)
    t, est = stamps_and_values(bag, "/adhesion/estimate_stamped")
    assert np.all(np.isfinite(est))
    gaps = []
    for name, at in sorted(KILLS.items(), key=lambda kv: kv[1]):
        before = t[(t > at - 1.0) & (t <= at)]
        after = t[t > at]
        assert len(before) > 0, f"no estimate in the second before {name} was killed"
        assert len(after) > 0, f"the estimate never came back after {name} was killed"
        # first estimate after the outage of this kill (data time, paced by the wall clock)
        k = np.argmax(np.diff(t[t > at - 1.0])) if len(t[t > at - 1.0]) > 1 else 0
        gaps.append((name, float(np.diff(t[t > at - 1.0])[k])))
    print("estimate outage per kill [s of simulated time at speedup 1]:", gaps)
    # the estimate is right again at the end: the restarted nodes work as before
    tail = est[t > DURATION - 1.5]
    assert len(tail) > 10 and np.all(np.abs(tail - 0.20) < 0.02)


def test_restart_never_reports_the_death_and_exits_1(tmp_path: Path, ros_domain: int) -> None:
    marker = f"never-{ros_domain}"
    proc = start_run(["--curve", "C_B", "--duration", "5", "--restart", "never", "--quiet"], marker)
    assert proc.stdout is not None
    lines: list[str] = []
    pid = None
    for line in proc.stdout:
        lines.append(line.rstrip("\n"))
        if pid is None and "[wheelset_sim]" in line and "scenario" in line:
            pid = node_pid(proc.pid, MODULES["residual_rms"])
            os.kill(pid, signal.SIGKILL)
    assert proc.wait(timeout=60) == 1, "\n".join(lines[-30:])
    out = "\n".join(lines)
    assert f"node 'residual_rms' (pid {pid}) killed by SIGKILL; not restarted" in out
    assert "error: node(s) residual_rms died and were not restarted" in out
    assert "restarted node" not in out
    assert marked_processes(MARK, marker) == []


def test_a_killed_simulator_ends_the_run_with_status_1(tmp_path: Path, ros_domain: int) -> None:
    marker = f"sim-{ros_domain}"
    bag = tmp_path / "bag"
    proc = start_run(["--curve", "C_B", "--duration", "30", "--record", str(bag)], marker)
    assert proc.stdout is not None
    lines: list[str] = []
    pid = None
    for line in proc.stdout:
        lines.append(line.rstrip("\n"))
        if pid is None and line.strip().startswith("2.0"):
            pid = node_pid(proc.pid, "wheelrail_monitor.nodes.sim_node")
            os.kill(pid, signal.SIGKILL)
    assert proc.wait(timeout=60) == 1, "\n".join(lines[-30:])
    out = "\n".join(lines)
    assert f"node 'wheelset_sim' (pid {pid}) killed by SIGKILL; not restarted" in out
    assert "error: wheelset_sim ended with status -9" in out
    assert "Traceback" not in out
    assert marked_processes(MARK, marker) == []
    assert BagReader(bag).complete  # the recorder was stopped cleanly
    assert len(imu_stamps(bag)) > 300  # what was recorded before the crash is kept
