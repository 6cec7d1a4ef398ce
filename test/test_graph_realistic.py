"""Realistic operation through the whole graph: real processes, real DDS, real bags.

On a scenario that uses every key of CONTRACT sections 7 and 8 (demand in traction, part
traction and braking; a true vehicle; sensor errors; the axle-load topic; a route), the graph of
processes, ``--single-process`` and the ROS-free lockstep pipeline give the same torques and the
same estimates to round-off, and nothing non-finite is published.

Coasting is left out on purpose: its torque is exactly 0, the lower edge of the FIS torque
input, where the two torque averages (``estimator.align.SlidingMean`` and ``fis_estimator``'s
window) may differ by round-off on which side of 0 they land, and a rule fires or not.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from graphrun import REALISTIC_DRIVE, floats, run_both_ways, scenario_files
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import NavSatFix

from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.estimator.pipeline import run_lockstep
from wheelrail_monitor.interface import AXLE_LOAD, DEMAND, ESTIMATE, ESTIMATE_STAMPED, GNSS_FIX, TORQUE, TRUE_ADHESION
from wheelrail_monitor.plant.scenario import load_scenario
from wheelrail_monitor.plant.wheelset_params import load_params

pytestmark = pytest.mark.graph

SCENARIO = {**REALISTIC_DRIVE, "seed": 11, "route": {"latitude": 52.2, "longitude": 0.12, "heading": 45.0}}


def stamp_index(msg: Any, rate: float) -> int:
    return round((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec) * rate)


def check_bag(bag: Path, sc_file: Path) -> None:
    """The bag against the lockstep run of the scenario, message by message (by stamp).

    Torques and estimates must equal the lockstep's at their stamps; the recorder may miss a few
    messages under load (it is not what this test is about), so at least 95 % of them must be
    there, never one the lockstep does not have.
    """
    rec: list[tuple[float, ...]] = []
    r = run_lockstep(load_params(), load_scenario(sc_file), record=rec)
    msgs = [deserialize_message(m.data, WrenchStamped) for m in BagReader(bag).messages([TORQUE])]
    torques = {stamp_index(m, 200.0): m.wrench.torque.y for m in msgs}
    # the reply to the request at sample k is the torque of step k + 1 (rec[k])
    assert len(torques) == len(msgs) and set(torques) <= set(range(len(rec) + 1))
    assert len(torques) >= 0.95 * (len(rec) + 1)
    assert max(abs(torques[k] - rec[k][4]) for k in torques if k < len(rec)) < 1e-6
    assert min(torques.values()) < -1000.0 < 1000.0 < max(torques.values())  # traction and braking
    est = {
        stamp_index(m, 20.0): m.vector.x
        for m in (deserialize_message(x.data, Vector3Stamped) for x in BagReader(bag).messages([ESTIMATE_STAMPED]))
    }
    ref = {round(t * 20.0): a for t, a, v in zip(r.t, r.adhesion, r.valid, strict=True) if v}
    assert len(ref) > 50 and set(est) <= set(ref) and len(est) >= 0.95 * len(ref)
    assert max(abs(est[k] - ref[k]) for k in est) < 1e-9  # the same numbers, to round-off
    for topic in (ESTIMATE, TRUE_ADHESION, AXLE_LOAD):
        x = floats(bag, topic)
        assert len(x) > 0 and np.all(np.isfinite(x)), topic
    assert set(floats(bag, AXLE_LOAD)) == {1.08 * load_params().axle_load}
    fixes = [deserialize_message(m.data, NavSatFix) for m in BagReader(bag).messages([GNSS_FIX])]
    assert len(fixes) >= 76 and all(math.isfinite(f.latitude) and math.isfinite(f.longitude) for f in fixes)
    assert fixes[-1].latitude > fixes[0].latitude and fixes[-1].longitude > fixes[0].longitude  # north-east
    demands = [deserialize_message(m.data, Vector3Stamped) for m in BagReader(bag).messages([DEMAND])]
    assert len(demands) >= 0.95 * (len(rec) + 1)
    assert all(d.vector.x == load_scenario(sc_file).demand_at(stamp_index(d, 200.0) / 200.0) for d in demands)


def test_graph_single_process_and_lockstep_agree_on_a_realistic_scenario(tmp_path: Path, ros_domain: int) -> None:
    # estimator: fis: this test is of the paper's FIS path (the at-limit one: test_graph_limit.py)
    sc, params = scenario_files(tmp_path, SCENARIO, "realistic", estimator="fis")
    run_both_ways(tmp_path, sc, params, ros_domain, check_bag)
