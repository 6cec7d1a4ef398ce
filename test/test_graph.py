"""Whole-graph tests: real processes started through the entry script, real DDS, real bags."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from graphrun import floats, run, scenario_files
from rclpy.serialization import deserialize_message

from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.estimator.pipeline import run_lockstep
from wheelrail_monitor.interface import DIAGNOSTICS, ESTIMATE, ESTIMATION_NODES, diagnostic_name
from wheelrail_monitor.plant.scenario import load_scenario
from wheelrail_monitor.plant.wheelset_params import load_params
from wheelrail_monitor.ros.node import stamp_to_float
from wheelrail_monitor.ros.proctree import with_env as marked_processes

pytestmark = pytest.mark.graph

SCENARIO = {
    "duration": 8.0,
    "speed": 30.0,
    "seed": 11,
    "segments": [{"start": 0.0, "curve": "C_A"}, {"start": 4.0, "curve": "C_H"}],
}


def domain_processes(domain: int) -> list[int]:
    """PIDs of live processes whose environment has this ROS_DOMAIN_ID (our graph's children)."""
    return marked_processes("ROS_DOMAIN_ID", str(domain))


def files(tmp_path: Path) -> tuple[Path, Path]:
    # estimator: fis: this test is of the paper's FIS path (the at-limit one: test_graph_limit.py)
    return scenario_files(tmp_path, SCENARIO, "two_curves", estimator="fis")


def estimates(bag: Path) -> np.ndarray:
    return floats(bag, ESTIMATE)


def lockstep_estimates(scenario: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times, values) of the valid estimates of the ROS-free lockstep run of the scenario."""
    r = run_lockstep(load_params(), load_scenario(scenario))
    return r.t[r.valid], r.adhesion[r.valid]


def test_graph_of_processes_reaches_the_truth_on_two_curves_and_equals_lockstep(
    tmp_path: Path, ros_domain: int
) -> None:
    sc, params = files(tmp_path)
    bag = tmp_path / "run"
    p = run(["--scenario", str(sc), "--params", str(params), "--speedup", "4", "--record", str(bag)])
    assert p.returncode == 0, p.stderr[-3000:]
    # live view: one line per simulated second, then the summary per segment
    lines = [ln for ln in p.stdout.splitlines() if ln.strip()[:1].isdigit()]
    assert any(ln.split()[0] == "8.0" for ln in lines)
    summary = p.stdout.split("summary per rail condition")[1]
    rows = [ln.split() for ln in summary.splitlines() if "C_" in ln]
    assert [r[1] for r in rows] == ["C_A", "C_H"]
    assert all(float(r[3]) <= 2.5 for r in rows)
    # the estimate reaches the truth on both curves
    est = estimates(bag)
    t, ref = lockstep_estimates(sc)
    assert len(est) == len(ref)
    assert np.all(np.abs(est[(t > 2.5) & (t < 4.0)] - 0.40) < 0.02)
    assert np.all(np.abs(est[t > 6.5] - 0.03) < 0.02)
    # the same numbers as the ROS-free lockstep pipeline: same equations on the same inputs, the
    # torque sequence is the same because the simulator waits for every reply (torque_timeout),
    # and the nodes work from stamps only; what is left is floating-point round-off.
    assert np.max(np.abs(est - ref)) < 1e-9
    assert (tmp_path / "run.png").stat().st_size > 1000
    assert domain_processes(ros_domain) == []
    check_one_time_base(bag)


def check_one_time_base(bag: Path) -> None:
    """Every node of a simulated graph stamps its /diagnostics in simulated time, the recorder's
    log time: never wall time (kalman_bank's were 2026 beside fis_estimator's 1970 s)."""
    reader = BagReader(bag)
    t_end = reader.duration / 1e9 + 1.0
    by_status: dict[str, list[tuple[float, float]]] = {}
    for m in reader.messages([DIAGNOSTICS]):
        arr = deserialize_message(m.data, DiagnosticArray)
        for st in arr.status:
            by_status.setdefault(st.name, []).append((stamp_to_float(arr.header.stamp), m.log_time / 1e9))
    assert {diagnostic_name(n) for n in ESTIMATION_NODES} <= set(by_status), sorted(by_status)
    for name, pairs in by_status.items():
        stamps = np.array(pairs)
        assert np.all(stamps[:, 0] <= t_end), (name, stamps[:, 0].max())  # not wall time
        assert np.all(np.abs(stamps[:, 0] - stamps[:, 1]) < 1.5), name  # the log time's base


def test_single_process_run_is_deterministic(tmp_path: Path, ros_domain: int) -> None:
    sc, params = files(tmp_path)
    out = []
    for i in range(2):
        p = run(
            [
                "--scenario",
                str(sc),
                "--params",
                str(params),
                "--speedup",
                "8",
                "--single-process",
                "--quiet",
                "--record",
                str(tmp_path / f"sp{i}"),
            ]
        )
        assert p.returncode == 0, p.stderr[-3000:]
        out.append(estimates(tmp_path / f"sp{i}"))
    assert len(out[0]) > 100 and np.array_equal(out[0], out[1])
    assert np.max(np.abs(out[0] - lockstep_estimates(sc)[1])) < 1e-9


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_stops_every_process(tmp_path: Path, ros_domain: int, sig: signal.Signals) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wheelrail_monitor",
            "run",
            "--curve",
            "C_B",
            "--duration",
            "60",
            "--record",
            str(tmp_path / "bag"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    t0 = time.monotonic()
    for line in proc.stdout:  # wait until the scenario clock runs
        if line.strip().startswith("1.0"):
            break
        assert time.monotonic() - t0 < 60, "the graph did not start"
    assert len(domain_processes(ros_domain)) >= 6  # five nodes and the recorder
    proc.send_signal(sig)
    t1 = time.monotonic()
    proc.communicate(timeout=15)
    assert time.monotonic() - t1 < 5.0
    assert domain_processes(ros_domain) == []
    # the recorder was stopped cleanly: a complete, indexed bag
    assert BagReader(tmp_path / "bag").complete


def test_run_puts_every_node_but_the_clock_source_on_simulated_time(tmp_path: Path) -> None:
    """The simulator's /clock (or, in --replay, the player's --clock) is the graph's time: run
    passes use_sim_time to every other node; the simulator is the clock and keeps its own."""
    from wheelrail_monitor.app.run.graph import player_spec
    from wheelrail_monitor.app.run.plan import plan_run, write_overrides
    from wheelrail_monitor.cli import build_parser
    from wheelrail_monitor.devtools.sample_bag import write_sample_bag

    plan = plan_run(build_parser().parse_args(["run", "--curve", "C_A", "--duration", "1"]))
    plan.tmpdir = tmp_path
    write_overrides(plan)
    written = yaml.safe_load(plan.override_file.read_text())
    assert {n: written.get(n, {}).get("ros__parameters", {}).get("use_sim_time") for n in plan.nodes} == {
        "wheelset_sim": None,
        "kalman_bank": True,
        "residual_rms": True,
        "fis_estimator": True,
        "traction_pi": True,
    }
    rows = [(k / 200.0, 0.0, 0.0, 30.0, 0.0, 0.3) for k in range(1, 201)]
    bag = write_sample_bag(tmp_path / "b", rows, rate=200.0)
    plan = plan_run(build_parser().parse_args(["run", "--replay", str(bag)]))
    assert all(plan.overrides[n]["use_sim_time"] is True for n in plan.nodes)
    plan.tmpdir = tmp_path
    assert "--clock" in player_spec(plan).command  # the clock the nodes follow
