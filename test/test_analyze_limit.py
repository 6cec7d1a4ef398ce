"""``analyze`` runs the at-limit estimator beside the FIS path, on real MCAP bags.

The bag is written the way the graph records it (the torque answering sample k-1, then the
controller state on a change, then sample k's IMU, wheel speeds and speed; the axle load; the
truth) from a lockstep run, so the at-limit columns must be the lockstep's LimitEstimator outputs
to round-off, through the fast CDR walk and through rclpy alike. A bag without ``/traction/mode``
gives no estimate and says why; ``published_stats`` scores published estimates only.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import TwistStamped, WrenchStamped
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64, String
from test_limit import REALISTIC_SCENARIO

from wheelrail_monitor.app.analyze import analyze
from wheelrail_monitor.app.analyze.limit_inputs import read_limit_inputs
from wheelrail_monitor.bag import BagReader, BagWriter
from wheelrail_monitor.estimator.metrics import published_stats
from wheelrail_monitor.estimator.pipeline import LockstepResult, run_lockstep
from wheelrail_monitor.interface import (
    AXLE_LOAD,
    IMU,
    JOINT_STATES,
    SPEED,
    TORQUE,
    TRACTION_MODE,
    TRUE_ADHESION,
    topic_type,
)
from wheelrail_monitor.plant.scenario import scenario_from_mapping
from wheelrail_monitor.plant.wheelset_params import load_params


def ns(t: float) -> int:
    return int(round(t * 1e9))


def write_bag(path: Path, *, modes: bool = True) -> LockstepResult:
    """The lockstep run of REALISTIC_SCENARIO as the graph would record it; returns the run."""
    samples: list = []
    res = run_lockstep(load_params(), scenario_from_mapping(REALISTIC_SCENARIO), samples=samples)
    load = load_params().axle_load * REALISTIC_SCENARIO["vehicle"]["axle_load_factor"]  # type: ignore[index]
    imu, js, tw, wr = Imu(), JointState(), TwistStamped(), WrenchStamped()
    imu.header.frame_id = "wheelset_imu"
    js.name = ["wheel_right", "wheel_left"]
    topics = [IMU, JOINT_STATES, SPEED, TORQUE, TRUE_ADHESION, AXLE_LOAD] + ([TRACTION_MODE] if modes else [])
    with BagWriter(path) as w:
        for name in topics:
            w.add_topic(name, topic_type(name))
        w.write(AXLE_LOAD, serialize_message(Float64(data=load)), 0, 0)
        last_mode = None
        dt = 1.0 / 200.0
        for k, (s, mode) in enumerate(samples):
            t_prev = round(s.t / dt - 1) * dt
            lp = ns(t_prev)
            wr.header.stamp.sec, wr.header.stamp.nanosec = divmod(lp, 1_000_000_000)
            wr.wrench.torque.y = s.torque
            w.write(TORQUE, serialize_message(wr), lp, lp)
            if modes and mode != last_mode:
                last_mode = mode
                w.write(TRACTION_MODE, serialize_message(String(data=mode)), lp, lp)
            ln = ns(s.t)
            sec, nsec = divmod(ln, 1_000_000_000)
            imu.header.stamp.sec, imu.header.stamp.nanosec = sec, nsec
            imu.angular_velocity.z, imu.linear_acceleration.y = s.yaw_rate, s.lat_acc
            w.write(IMU, serialize_message(imu), ln, ln)
            js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
            js.velocity = [s.omega_R, s.omega_L]
            w.write(JOINT_STATES, serialize_message(js), ln, ln)
            tw.header.stamp.sec, tw.header.stamp.nanosec = sec, nsec
            tw.twist.linear.x = s.speed
            w.write(SPEED, serialize_message(tw), ln, ln)
            if (k + 1) % 10 == 0:
                w.write(TRUE_ADHESION, serialize_message(Float64(data=s.true_adhesion)), ln, ln)
    return res


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, LockstepResult]:
    p = tmp_path_factory.mktemp("limit") / "bag"
    return p, write_bag(p)


@pytest.mark.parametrize("fast", [True, False])
def test_analyze_gives_the_lockstep_at_limit_outputs(
    bag: tuple[Path, LockstepResult], tmp_path: Path, fast: bool
) -> None:
    path, res = bag
    lim = res.limit
    assert lim is not None
    r = analyze(path, tmp_path / "out", fast=fast, plot_process=False, stream=open("/dev/null", "w"))
    assert r.limit is not None and r.limit.batch is not None
    b = r.limit.batch
    assert len(b.t) == len(lim.t) and np.allclose(b.t, lim.t, rtol=0, atol=1e-9)
    has = np.isfinite(lim.estimate)
    assert 20 < int(has.sum()) < len(has) - 20  # published at the limit only
    assert np.array_equal(np.isfinite(b.estimate), has)
    for f in ("estimate", "sigma", "low", "high", "lower_bound"):
        assert np.allclose(getattr(b, f), getattr(lim, f), rtol=0, atol=1e-9, equal_nan=True), f
    assert np.array_equal(b.at_limit, lim.at_limit)
    # traction and braking both estimated, within 0.02 of the truth where published
    assert np.any(b.t[has] < 2.5) and np.any(b.t[has] > 7.5)
    assert np.max(np.abs(b.estimate[has] - res.limit_truth[has])) < 0.02  # type: ignore[index]
    # estimate.csv: the at-limit columns at the FIS instants
    with open(r.csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for c in ("limit_estimate", "sigma", "low", "high", "lower_bound", "at_limit"):
        assert c in rows[0]
    assert {row["at_limit"] for row in rows} == {"0", "1"}
    est_csv = np.array([float(row["limit_estimate"]) for row in rows])
    assert int(np.sum(np.isfinite(est_csv))) == int(has.sum())
    assert all(math.isfinite(float(row["lower_bound"])) for row in rows[5:])
    # the summary scores published estimates only
    assert "estimates published: " + str(int(has.sum())) in r.summary
    assert "error against truth (published only)" in r.summary
    assert r.plot_path.read_bytes()[:4] == b"\x89PNG"


def test_fast_walk_equals_rclpy_and_reads_other_layouts(tmp_path: Path) -> None:
    """JointState with a frame id, other names first, positions, a message without the wheels."""
    path = tmp_path / "js"
    with BagWriter(path) as w:
        w.add_topic(JOINT_STATES, topic_type(JOINT_STATES))
        w.add_topic(TRACTION_MODE, topic_type(TRACTION_MODE))
        for k in range(50):
            js = JointState()
            js.header.stamp.sec, js.header.stamp.nanosec = divmod(ns(0.005 * k), 1_000_000_000)
            js.header.frame_id = "x" * (k % 5)
            names = ["axle", "wheel_left", "wheel_right"][k % 2 :]
            js.name = names if k != 7 else ["other"]
            js.position = [0.1 * k] * (k % 3 if k % 3 <= len(js.name) else 0)
            js.velocity = [float(k + i) for i in range(len(js.name))]
            w.write(JOINT_STATES, serialize_message(js), ns(0.005 * k), ns(0.005 * k))
            if k % 10 == 0:
                w.write(
                    TRACTION_MODE, serialize_message(String(data=f"traction:seek{k}")), ns(0.005 * k), ns(0.005 * k)
                )
    with BagReader(path) as reader:
        fw, fm = read_limit_inputs(reader, fast=True)
        gw, gm = read_limit_inputs(reader, fast=False)
    assert fw is not None and gw is not None and fm is not None and gm is not None
    assert np.array_equal(fw.stamp_ns, gw.stamp_ns)
    assert np.allclose(fw.right, gw.right, equal_nan=True) and np.allclose(fw.left, gw.left, equal_nan=True)
    assert np.isnan(fw.right[7]) and not np.isnan(fw.right[8])
    assert fm.text == gm.text == [f"traction:seek{k}" for k in range(0, 50, 10)]


def test_a_bag_without_controller_state_withholds_and_says_so(tmp_path: Path) -> None:
    path = tmp_path / "nomode"
    write_bag(path, modes=False)
    r = analyze(path, tmp_path / "out", plot_process=False, stream=open("/dev/null", "w"))
    assert r.limit is not None and r.limit.batch is not None
    assert not np.any(np.isfinite(r.limit.batch.estimate))
    assert np.sum(np.isfinite(r.limit.batch.lower_bound)) > 100
    assert f"no {TRACTION_MODE} in the bag" in r.summary and "estimates published: 0" in r.summary


def test_published_stats_scores_published_estimates_only() -> None:
    t = np.arange(1, 41) * 0.05  # 2 s at 20 Hz
    est = np.full(40, np.nan)
    est[10:20] = 0.41  # 10 published in the first second
    est[25] = 0.12
    truth = np.where(t < 1.0 + 1e-9, 0.40, 0.10)
    rows = published_stats(t, est, truth, [(0.0, 1.0 + 1e-9, "a"), (1.0 + 1e-9, 2.1, "b")])
    assert [r.outputs for r in rows] == [20, 20] and [r.published for r in rows] == [10, 1]
    assert rows[0].coverage == pytest.approx(0.5) and rows[1].coverage == pytest.approx(0.05)
    assert rows[0].max_error == pytest.approx(0.01) and rows[1].max_error == pytest.approx(0.02)
    rate = published_stats(
        t[np.isfinite(est)], est[np.isfinite(est)], truth[np.isfinite(est)], [(0.0, 1.0 + 1e-9, "a")], output_rate=20.0
    )
    assert rate[0].outputs == 20 and rate[0].published == 10
    empty = published_stats(t, np.full(40, np.nan), truth, [(0.0, 2.1, "x")])[0]
    assert empty.published == 0 and math.isnan(empty.max_error) and empty.coverage == 0.0


def test_fleet_events_are_of_the_published_at_limit_estimate(bag: tuple[Path, LockstepResult], tmp_path: Path) -> None:
    """A bag with wheel speeds: fleet's events are stretches of the at-limit estimate (what the
    graph's /adhesion/estimate carries by default, CONTRACT section 8), so each is at the
    limit; never of the FIS path's estimate, which runs on outside full traction (a coasting
    stretch of dry rail read as 0.02 in a new user's demo bag). Without the controller state
    the at-limit estimator withholds, as live: no estimates, no events."""
    from wheelrail_monitor.app.fleet.output import event_row
    from wheelrail_monitor.app.fleet.work import analyse_bag

    path, res = bag
    out = analyse_bag(str(path), 0.15)  # C_C (0.10) from 4.5 s: low
    assert out.ok and out.events, out.status
    assert out.estimator == "limit"
    lim = res.limit
    assert lim is not None
    assert out.estimates == pytest.approx(int(np.count_nonzero(np.isfinite(lim.estimate))), abs=2)
    for e in out.events:
        sel = (lim.t > e.start_s - 0.05) & (lim.t <= e.end_s)
        published = lim.estimate[sel][np.isfinite(lim.estimate[sel])]
        assert e.at_limit is True and e.start_s >= 4.5  # the oil stretch, at the limit
        assert e.min_adhesion == pytest.approx(published.min(), abs=1e-9)
        assert published.max() < 0.15
    assert {event_row("b", e)["at_limit"] for e in out.events} == {"1"}
    nomode = tmp_path / "nomode"
    write_bag(nomode, modes=False)
    out2 = analyse_bag(str(nomode), 0.15)
    assert out2.ok and out2.estimator == "limit" and out2.estimates == 0 and out2.events == ()


def test_a_change_of_the_unstamped_truth_is_not_scored_within_a_truth_period(tmp_path: Path) -> None:
    """The truth topic is placed by log time, ~35 ms early on a run --record bag: the estimates
    made from the last samples before a change are not scored against the new rail (before:
    sample_change's dry segment 'never' settled and the at-limit estimate erred by 0.33)."""
    from wheelrail_monitor.app.analyze import analyze
    from wheelrail_monitor.estimator.metrics import published_stats

    bag = Path(__file__).resolve().parent.parent / "bags" / "sample_change"
    r = analyze(bag, tmp_path / "out", plot_process=False)
    assert r.truth is not None and len(r.segments) == 4
    assert all(np.isfinite(s.settling_time) and s.settling_time < 1.5 for s in r.segments)
    assert r.limit is not None and r.limit.batch is not None
    b = r.limit.batch
    scored = r.arrays.scored_truth_at(b.t)
    rows = published_stats(b.t, b.estimate, scored, [(s.start, s.end, "") for s in r.segments])
    assert max(p.max_error for p in rows) < 0.02
    left_out = np.isnan(scored) & np.isfinite(r.arrays.truth_at(b.t))
    assert 3 * 2 <= left_out.sum() <= 3 * 5  # about two truth periods at each of the 3 changes
    # the plain nearest truth does score them, and there the at-limit estimate is off by the step
    plain = published_stats(b.t, b.estimate, r.arrays.truth_at(b.t), [(s.start, s.end, "") for s in r.segments])
    assert max(p.max_error for p in plain) > 0.3


def test_lockstep_rows_make_a_bag_as_the_graph_records_it(tmp_path: Path) -> None:
    """devtools' ``lockstep_rows`` + ``write_sample_bag(modes=True)`` (the benchmarks' bags): the
    wheel speeds and controller states of the run, repeated on one time base, and the at-limit
    estimate analyze publishes from them is the curve's peak."""
    from wheelrail_monitor.devtools.sample_bag import lockstep_rows, write_sample_bag

    scenario = {"duration": 6.0, "seed": 3, "segments": [{"start": 0.0, "curve": "C_B"}]}
    rows = lockstep_rows(scenario, duration=12.0)
    assert len(rows) == 2400 and rows[1199][0] == pytest.approx(6.0) and rows[1200][1:] == rows[0][1:]
    bag = write_sample_bag(tmp_path / "bag", rows, rate=200.0, extra_topics=True, modes=True)
    with BagReader(bag) as r:
        speeds, modes = read_limit_inputs(r)
    assert speeds is not None and modes is not None
    np.testing.assert_array_equal(speeds.right, [row[6] for row in rows])
    np.testing.assert_array_equal(speeds.left, [row[7] for row in rows])
    changes = [str(row[8]) for k, row in enumerate(rows) if k == 0 or row[8] != rows[k - 1][8]]
    assert modes.text == changes and len(changes) >= 3  # a change at the repetition too
    r2 = analyze(bag, tmp_path / "out", plot_process=False, stream=open("/dev/null", "w"))
    assert r2.limit is not None and r2.limit.batch is not None
    est = r2.limit.batch.estimate
    got = est[np.isfinite(est)]
    assert len(got) > 50 and np.max(np.abs(got - 0.20)) < 0.02
