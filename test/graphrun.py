"""What the whole-graph tests share (test_graph, test_graph_realistic, test_graph_limit): a
scenario file with its parameter file, the entry script run as a process, a bag's values, and
the run both ways (a graph of processes, then ``--single-process``) checked bag by bag."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64

from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.ros.proctree import with_env as marked_processes

#: A drive of CONTRACT section 7 (demand in traction, part traction and braking, a true vehicle,
#: sensor errors, the axle-load topic) on two rails; each test adds its seed (and a route).
REALISTIC_DRIVE: dict[str, Any] = {
    "duration": 8.0,
    "speed": 30.0,
    "segments": [{"start": 0.0, "curve": "C_A"}, {"start": 4.0, "curve": "C_C"}],
    "demand": [
        {"start": 0.0, "traction": 0.6},  # above dry rail: anti-slip at the limit
        {"start": 2.5, "traction": 0.22},  # part traction; on C_C from 4 s: at the limit again
        {"start": 5.5, "brake": 0.5},  # wheel-slide protection on C_C
    ],
    "vehicle": {"axle_load_factor": 1.08, "wheel_radius_factor": 0.99},
    "sensors": {
        "gyro_bias": 0.002,
        "accel_bias": 0.03,
        "torque_gain": 1.02,
        "torque_offset": 30.0,
        "speed_gain": 1.01,
        "axle_load_topic": True,
    },
}


def scenario_files(
    tmp_path: Path, scenario: Mapping[str, Any], name: str, *, estimator: str | None = None
) -> tuple[Path, Path]:
    """``tmp_path/<name>.yaml`` holding ``scenario``, and a parameter file: a generous
    torque-reply timeout (on a loaded CI machine a late reply must not change the run) and, if
    given, ``fis_estimator``'s ``estimator``."""
    sc = tmp_path / f"{name}.yaml"
    sc.write_text(yaml.safe_dump(dict(scenario)))
    params: dict[str, Any] = {"wheelset_sim": {"ros__parameters": {"torque_timeout": 5.0}}}
    if estimator is not None:
        params["fis_estimator"] = {"ros__parameters": {"estimator": estimator}}
    path = tmp_path / "test_params.yaml"
    path.write_text(yaml.safe_dump(params))
    return sc, path


def run(args: list[str], timeout: float = 180.0) -> subprocess.CompletedProcess[str]:
    """``wheelrail-monitor run ARGS`` as a process (output captured)."""
    return subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", "run", *args], capture_output=True, text=True, timeout=timeout
    )


def values(bag: Path, topic: str, kind: type = Float64) -> list[Any]:
    """The ``data`` of every message on ``topic``, in the bag's order."""
    return [deserialize_message(m.data, kind).data for m in BagReader(bag).messages([topic])]


def floats(bag: Path, topic: str) -> np.ndarray:
    """:func:`values` of a ``std_msgs/Float64`` topic as an array."""
    return np.array(values(bag, topic))


def run_both_ways(tmp_path: Path, sc: Path, params: Path, domain: int, check: Callable[[Path, Path], None]) -> None:
    """The scenario at 4x as a graph of processes, then ``--single-process``, each recorded and
    its bag given to ``check(bag, sc)``; afterwards no process of the test's domain is left."""
    for mode, extra in (("graph", []), ("single", ["--single-process"])):
        bag = tmp_path / mode
        p = run(
            ["--scenario", str(sc), "--params", str(params), "--speedup", "4", "--quiet", "--record", str(bag), *extra]
        )
        assert p.returncode == 0, p.stderr[-3000:]
        check(bag, sc)
    assert marked_processes("ROS_DOMAIN_ID", str(domain)) == []
