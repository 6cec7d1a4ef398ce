"""The at-limit estimator (``fis_estimator``'s default ``estimator: limit``) through the whole graph.

On a scenario with traction at the limit, part traction, braking at the limit, a true vehicle off
the configured one, sensor errors and the axle-load topic, the graph of processes and
``--single-process`` publish what :func:`~wheelrail_monitor.estimator.pipeline.run_lockstep`'s
:class:`~wheelrail_monitor.estimator.limit.LimitEstimator` gives, to round-off: the estimate (with
its stamp, only where the lockstep has one), its interval, the lower bound and the at-limit state.
The approach is test_graph_realistic's (real processes, real DDS, real bags).

The lower bound and the at-limit state are unstamped: their recorded values are compared as
sequences. The first outputs may differ: the axle-load topic comes at the truth rate (20 Hz), so
the node uses the configured load for the samples before its first message, where the lockstep
knows the true load from the start (the bound window, 0.25 s, forgets that by 0.3 s).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Vector3Stamped
from graphrun import REALISTIC_DRIVE, run_both_ways, scenario_files, values
from rclpy.serialization import deserialize_message
from std_msgs.msg import Bool, Float64

from wheelrail_monitor.app.analyze import analyze
from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.estimator.pipeline import run_lockstep
from wheelrail_monitor.interface import AT_LIMIT, ESTIMATE, ESTIMATE_INTERVAL, ESTIMATE_STAMPED, LOWER_BOUND, VALID
from wheelrail_monitor.plant.scenario import load_scenario
from wheelrail_monitor.plant.wheelset_params import load_params

pytestmark = pytest.mark.graph

SCENARIO = {**REALISTIC_DRIVE, "seed": 13}
#: Outputs at the start that may differ (the load topic's first message comes at 0.05 s).
START_OUTPUTS = 6


def stamped(bag: Path, topic: str) -> dict[int, tuple[float, float, float]]:
    out = {}
    for m in BagReader(bag).messages([topic]):
        v = deserialize_message(m.data, Vector3Stamped)
        out[round((v.header.stamp.sec + 1e-9 * v.header.stamp.nanosec) * 20.0)] = (v.vector.x, v.vector.y, v.vector.z)
    return out


def check_bag(bag: Path, sc_file: Path) -> None:
    r = run_lockstep(load_params(), load_scenario(sc_file))
    lim = r.limit
    assert lim is not None
    has = np.isfinite(lim.estimate)
    ref = {round(t * 20.0): k for k, t in enumerate(lim.t) if has[k]}
    assert len(ref) > 30 and np.any(lim.t[has] < 2.5) and np.any(lim.t[has] > 6.0)  # traction and braking
    est, iv = stamped(bag, ESTIMATE_STAMPED), stamped(bag, ESTIMATE_INTERVAL)
    # never an estimate the lockstep does not have; the recorder may miss a few under load
    assert set(est) <= set(ref) and len(est) >= 0.95 * len(ref)
    assert set(iv) <= set(ref) and len(iv) >= 0.95 * len(ref)
    assert max(abs(est[k][0] - lim.estimate[ref[k]]) for k in est) < 1e-9
    assert max(abs(np.array(iv[k]) - (lim.sigma[ref[k]], lim.low[ref[k]], lim.high[ref[k]])).max() for k in iv) < 1e-9
    plain = values(bag, ESTIMATE, Float64)
    assert len(plain) == len(est) or len(plain) >= 0.95 * len(ref)
    assert all(np.isfinite(plain))
    # lower bound and at-limit: sequences, the recorded ones found in order in the lockstep's
    lb = lim.lower_bound[np.isfinite(lim.lower_bound)]
    got = np.array(values(bag, LOWER_BOUND, Float64))
    assert len(got) >= 0.95 * len(lb) and np.all(np.isfinite(got))
    j, missed = 0, 0
    for x in got:
        k = j
        while k < len(lb) and abs(lb[k] - x) > 1e-9:
            k += 1
        if k == len(lb):
            missed += 1
            continue
        j = k + 1
    assert missed <= START_OUTPUTS, f"{missed} recorded lower bounds are not the lockstep's"
    at = values(bag, AT_LIMIT, Bool)
    assert len(at) >= 0.95 * len(lim.t) and sum(at) <= int(lim.at_limit.sum()) + START_OUTPUTS
    assert sum(at) >= 0.95 * int(lim.at_limit.sum())
    valid = values(bag, VALID, Bool)
    assert abs(sum(valid) - len(ref)) <= 0.05 * len(ref)
    # analyze on the recorded bag: the same at-limit estimates as the node published live
    res = analyze(bag, bag.parent / f"{bag.name}_analysis", plot_process=False, stream=io.StringIO())
    assert res.limit is not None and res.limit.batch is not None
    b = res.limit.batch
    offline = {round(t * 20.0): e for t, e in zip(b.t, b.estimate, strict=True) if e == e}
    assert set(est) <= set(offline) and len(set(offline) ^ set(ref)) <= 2
    assert max(abs(est[k][0] - offline[k]) for k in est) < 1e-9
    assert f"estimates published: {len(offline)}" in res.summary


def test_graph_single_process_and_lockstep_agree_on_the_limit_estimator(tmp_path: Path, ros_domain: int) -> None:
    sc, params = scenario_files(tmp_path, SCENARIO, "limit")
    run_both_ways(tmp_path, sc, params, ros_domain, check_bag)
