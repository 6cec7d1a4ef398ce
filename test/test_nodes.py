"""In-process node tests: each node on a private rclpy Context, fed and read by a test node."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import TwistStamped, WrenchStamped  # noqa: E402
from noderig import Rig, imu_msg, speed_msg  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import Float64, Float64MultiArray  # noqa: E402

from wheelrail_monitor.control import TractionController  # noqa: E402
from wheelrail_monitor.errors import ConfigError  # noqa: E402
from wheelrail_monitor.estimator.fis import FuzzyEngine, load_fis  # noqa: E402
from wheelrail_monitor.estimator.kalman import KalmanBank  # noqa: E402
from wheelrail_monitor.paths import config_path  # noqa: E402
from wheelrail_monitor.plant.imu import ImuModel  # noqa: E402
from wheelrail_monitor.plant.wheelset_params import load_params  # noqa: E402
from wheelrail_monitor.ros.node import QOS, STALE, WARN, float_to_stamp  # noqa: E402
from wheelrail_monitor.ros.nodes.fis_node import FisEstimatorNode  # noqa: E402
from wheelrail_monitor.ros.nodes.kalman_node import KalmanBankNode  # noqa: E402
from wheelrail_monitor.ros.nodes.sim_node import UNMEASURED_VARIANCE, WheelsetSimNode  # noqa: E402
from wheelrail_monitor.ros.nodes.traction_node import TractionPiNode  # noqa: E402

pytestmark = pytest.mark.ros


def test_kalman_node_matches_the_core_and_rejects_bad_samples(rig: Callable[..., Rig]) -> None:
    r = rig(["decimation:=5"])
    node = r.add(KalmanBankNode(context=r.ctx))
    rows: list[float] = []
    r.tester.create_subscription(
        Float64MultiArray, "/estimator/residuals", lambda m: rows.extend(m.data), QOS["internal"]
    )
    pub_imu = r.tester.create_publisher(Imu, "/wheelset/imu", QOS["imu"])
    pub_v = r.tester.create_publisher(TwistStamped, "/vehicle/speed", QOS["control"])
    assert r.spin_until(lambda: pub_imu.get_subscription_count() > 0 and pub_v.get_subscription_count() > 0)
    rng = np.random.default_rng(3)
    n = 60
    yaw, acc = rng.normal(0, 3e-3, n), rng.normal(0, 2e-2, n)
    bad = {10: (math.nan, 0.0), 20: (0.0, math.inf), 30: (5.0, 0.0)}  # NaN, Inf, absurd yaw rate
    for k in range(n):
        t = (k + 1) * 0.005
        pub_v.publish(speed_msg(t, 30.0))
        y, a = bad.get(k, (yaw[k], acc[k]))
        pub_imu.publish(imu_msg(t, y, a))
        if k == 40:
            pub_imu.publish(imu_msg(t, yaw[k], acc[k]))  # duplicate stamp
        time.sleep(0.001)
    n_good = n - len(bad)
    full = n_good // 5 * 5  # only whole batches of `decimation` samples are published
    assert r.spin_until(lambda: len(rows) >= 5 * full)
    # the last sample came after its speed: the poll_period drain takes it
    assert r.spin_until(lambda: node.accepted >= n_good) and node.accepted == n_good
    got = np.array(rows).reshape(-1, 5)
    bank = KalmanBank(load_params(), ImuModel(rate=200.0))
    good = [k for k in range(n) if k not in bad][:full]
    expect = np.array([bank.update(yaw[k], acc[k], 30.0).copy() for k in good])
    assert_allclose(got[:, 0], [(k + 1) * 0.005 for k in good])
    assert_allclose(got[:, 1:], expect, rtol=1e-12)
    assert sum(node.rejected.values()) == 4
    assert node.rejected["imu: stamp not increasing (duplicate or out of order)"] == 1


@pytest.mark.parametrize(("t0", "creep"), [(0.0, 0.001), (12.0, 0.05)])
def test_traction_node_is_the_core_controller(rig: Callable[..., Rig], t0: float, creep: float) -> None:
    """From the drive's start (t = 0) the first sample's creepage is the zero-torque offset; a
    first request later than that (a restarted node joining a running drive, here at C_B's
    peak creepage) is ``reset(at_rest=False)``: the offset is not taken from it."""
    r = rig()
    node = r.add(TractionPiNode(context=r.ctx))
    torques: list[tuple[float, float]] = []
    r.tester.create_subscription(
        WrenchStamped,
        "/traction/torque",
        lambda m: torques.append((m.header.stamp.nanosec, m.wrench.torque.y)),
        QOS["control"],
    )
    pj = r.tester.create_publisher(JointState, "/wheelset/joint_states", QOS["control"])
    pv = r.tester.create_publisher(TwistStamped, "/vehicle/speed", QOS["control"])
    assert r.spin_until(lambda: pj.get_subscription_count() > 0 and pv.get_subscription_count() > 0)
    ctl = TractionController(load_params())
    ctl.reset(at_rest=t0 == 0.0)
    expect = []
    for k in range(20):
        t = t0 + 0.005 * k
        w = 30.0 / 0.46 * (1.0 + creep + 0.001 * k)
        js = JointState()
        js.header.stamp = float_to_stamp(t)
        js.name = ["wheel_left", "wheel_right"]  # order does not matter, names do
        js.velocity = [w, w]
        pv.publish(speed_msg(t, 30.0))
        pj.publish(js)
        expect.append(ctl.update(t, w, w, 30.0))
        r.spin_until(functools.partial(lambda n: len(torques) > n, k), timeout=2.0)
    assert [x[1] for x in torques] == pytest.approx(expect, rel=1e-12, abs=1e-9)
    assert node.ctl.offset == (pytest.approx(creep, rel=1e-9) if t0 == 0.0 else 0.0)


def test_fis_node_estimates_and_reports_stale(rig: Callable[..., Rig]) -> None:
    r = rig(["stale_timeout:=0.3", "estimator:=fis"])  # the paper's FIS path
    r.add(FisEstimatorNode(context=r.ctx))
    est: list[float] = []
    levels: list[int] = []
    r.tester.create_subscription(Float64, "/adhesion/estimate", lambda m: est.append(m.data), QOS["output"])
    r.tester.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: levels.extend(int.from_bytes(s.level, "little") for s in m.status),
        QOS["diagnostics"],
    )
    prms = r.tester.create_publisher(Float64MultiArray, "/estimator/residual_rms", QOS["internal"])
    ptq = r.tester.create_publisher(WrenchStamped, "/traction/torque", QOS["control"])
    assert r.spin_until(lambda: prms.get_subscription_count() > 0 and ptq.get_subscription_count() > 0)
    p = load_params()
    mu = 0.10
    for k in range(200):  # one second of torque answers at 200 Hz
        w = WrenchStamped()
        w.header.stamp = float_to_stamp(0.005 * k)
        w.wrench.torque.y = mu * p.axle_load * p.r0
        ptq.publish(w)
    res = [0.72, 0.30, 0.25, 0.56]
    time.sleep(0.1)
    r.spin_until(lambda: False, timeout=0.3)
    prms.publish(Float64MultiArray(data=[1.0, *res, 1.0]))
    assert r.spin_until(lambda: len(est) == 1)
    engine = FuzzyEngine(load_fis())
    assert est[0] == pytest.approx(engine.estimate(r1=res[0], r2=res[1], r3=res[2], r4=res[3], torque=mu), abs=1e-12)
    # nothing more arrives: STALE within the timeout (plus the 0.1 s watchdog)
    assert r.spin_until(lambda: STALE in levels, timeout=2.0)


@pytest.mark.parametrize("n_res", [4, 5])
def test_fis_node_takes_rows_of_the_length_its_fis_inputs_need(
    rig: Callable[..., Rig], tmp_path: Path, n_res: int
) -> None:
    """Rows are [t, r1..rN, full] for the N residual inputs of the FIS definition
    (``residual_rms.filters``); rows of another length are ignored, counted and reported (WARN)."""
    params = []
    if n_res != 4:
        d = yaml.safe_load(config_path("fis.yaml").read_text())
        for i in range(5, n_res + 1):
            d["inputs"][f"r{i}"] = dict(d["inputs"]["r4"], description=f"filter {i}")
        d.pop("reference_patterns")
        fis_file = tmp_path / "fis.yaml"
        fis_file.write_text(yaml.safe_dump(d))
        params.append(f"fis_file:={fis_file}")
    r = rig([*params, "estimator:=fis"])
    node = r.add(FisEstimatorNode(context=r.ctx))
    est: list[float] = []
    diags: list[tuple[int, str, dict[str, str]]] = []
    r.tester.create_subscription(Float64, "/adhesion/estimate", lambda m: est.append(m.data), QOS["output"])
    r.tester.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diags.extend(
            (int.from_bytes(s.level, "little"), s.message, {kv.key: kv.value for kv in s.values}) for s in m.status
        ),
        QOS["diagnostics"],
    )
    prms = r.tester.create_publisher(Float64MultiArray, "/estimator/residual_rms", QOS["internal"])
    ptq = r.tester.create_publisher(WrenchStamped, "/traction/torque", QOS["control"])
    assert r.spin_until(lambda: prms.get_subscription_count() > 0 and ptq.get_subscription_count() > 0)
    p = load_params()
    mu = 0.10
    for k in range(200):
        w = WrenchStamped()
        w.header.stamp = float_to_stamp(0.005 * k)
        w.wrench.torque.y = mu * p.axle_load * p.r0
        ptq.publish(w)
    time.sleep(0.1)
    r.spin_until(lambda: False, timeout=0.3)
    res = [0.72, 0.30, 0.25, 0.56, 0.1, 0.2][:n_res]
    prms.publish(Float64MultiArray(data=[1.0, *res[:-1], 1.0]))  # one residual short
    prms.publish(Float64MultiArray(data=[1.0, *res, 0.5, 1.0]))  # one too many
    assert r.spin_until(lambda: node.bad_messages == 2)
    assert not est
    prms.publish(Float64MultiArray(data=[1.0, *res, 1.0]))
    assert r.spin_until(lambda: len(est) == 1)
    engine = FuzzyEngine(node.engine.definition)
    assert engine.input_names[:4] == ("r1", "r2", "r3", "r4") and len(engine.input_names) == n_res + 1
    expect = engine.estimate(**{f"r{i + 1}": x for i, x in enumerate(res)}, torque=mu)
    assert est[0] == pytest.approx(expect, abs=1e-12)
    assert r.spin_until(lambda: any("malformed" in m for _, m, _ in diags), timeout=3.0)
    level, message, values = next(x for x in diags if "malformed" in x[1])
    assert level == WARN
    assert f"ignored 2 malformed residual-RMS message(s) (expected {n_res + 2} finite values" in message
    assert values["bad_messages"] == "2"


def test_sim_node_publishes_rep145_imu_and_clock(rig: Callable[..., Rig]) -> None:
    r = rig(["curve:=C_C", "duration:=0.5", "speedup:=5.0"])
    sim = r.add(WheelsetSimNode(context=r.ctx))
    imus: list[Imu] = []
    clocks: list[float] = []
    r.tester.create_subscription(Imu, "/wheelset/imu", imus.append, QOS["imu"])
    r.tester.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec + 1e-9 * m.clock.nanosec), 10)
    assert r.spin_until(lambda: sim.finished, timeout=20.0)
    r.spin_until(lambda: len(imus) >= 100 and max(clocks, default=0.0) >= 0.5 - 1e-9, timeout=2.0)
    assert len(imus) == 100  # 0.5 s at 200 Hz, none lost
    m = imus[0]
    assert m.header.frame_id == "wheelset_imu" and m.orientation_covariance[0] == -1.0
    imu = ImuModel(rate=200.0)
    # REP 145: a z-up IMU at rest reads +g; the measured axes carry their sensor variance, the
    # unsimulated ones a variance too large to fuse (never 0 = "perfect"), no orientation
    assert m.linear_acceleration.z == pytest.approx(9.80665) and m.linear_acceleration.x == 0.0
    assert np.diag(np.reshape(m.angular_velocity_covariance, (3, 3))) == pytest.approx(
        [UNMEASURED_VARIANCE, UNMEASURED_VARIANCE, imu.gyro_sigma**2]
    )
    assert np.diag(np.reshape(m.linear_acceleration_covariance, (3, 3))) == pytest.approx(
        [UNMEASURED_VARIANCE, imu.accel_sigma**2, UNMEASURED_VARIANCE]
    )
    assert UNMEASURED_VARIANCE >= 1e3
    assert all(x == 0.0 for x in m.orientation_covariance[1:])
    # the measured values still vary per sample (the serialised template is updated in place)
    assert len({x.angular_velocity.z for x in imus}) > 90 and len({x.linear_acceleration.y for x in imus}) > 90
    assert all(x.linear_acceleration.z == m.linear_acceleration.z for x in imus)
    stamps = [x.header.stamp.sec + 1e-9 * x.header.stamp.nanosec for x in imus]
    assert_allclose(np.diff(stamps), 0.005, atol=1e-9)
    assert clocks and max(clocks) == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("params", "needle"),
    [
        (["rate:=5000.0"], "parameter 'rate'"),
        (["curve:=C_Q"], "unknown curve 'C_Q'"),
        (["control_rate:=150.0"], "'control_rate' = 150 Hz must divide"),
    ],
)
def test_sim_node_bad_parameters_name_the_parameter(rig: Callable[..., Rig], params: list[str], needle: str) -> None:
    r = rig(params)
    with pytest.raises(ConfigError) as exc:
        WheelsetSimNode(context=r.ctx)
    assert needle in str(exc.value)
