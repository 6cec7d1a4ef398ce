"""Bags of simulated data written the way the node graph publishes them (tests, benchmarks, examples)."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from geometry_msgs.msg import TwistStamped, WrenchStamped
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64, String

from wheelrail_monitor.bag import BagWriter
from wheelrail_monitor.interface import (
    CLOCK,
    ESTIMATE,
    IMU,
    JOINT_STATES,
    SPEED,
    TORQUE,
    TORQUE_CMD,
    TRACTION_MODE,
    TRUE_ADHESION,
    topic_type,
)
from wheelrail_monitor.plant.imu import ImuModel

__all__ = ["STANDARD_TOPICS", "lockstep_rows", "write_sample_bag"]

#: The topics ``write_sample_bag`` can write (``/adhesion/estimate`` only with ``live``), in order.
STANDARD_TOPICS = (IMU, SPEED, TORQUE, TORQUE_CMD, TRUE_ADHESION, ESTIMATE)


def _quantise(ns: int, q: int, ceil: bool) -> int:
    if not q:
        return ns
    return -(-ns // q) * q if ceil else ns - ns % q


def write_sample_bag(
    directory: str | os.PathLike[str],
    rows: Iterable[Sequence[float | str]],
    *,
    rate: float,
    truth_rate: float = 20.0,
    live: tuple[Iterable[float], Iterable[float]] | None = None,
    topics: Iterable[str] = (IMU, SPEED, TORQUE, TORQUE_CMD, TRUE_ADHESION),
    frame_id: str = "wheelset",
    extra_topics: bool = False,
    force: bool = False,
    chunk_size: int = 1 << 20,
    compression: str = "zstd",
    log_offset_ns: int = 0,
    log_quantum_ns: int = 0,
    log_ceil: bool = False,
    modes: bool = False,
) -> Path:
    """Write IMU/speed/torque/truth rows as a bag, the way the node graph publishes them.

    Parameters
    ----------
    directory : path
        The bag directory (``BagWriter``).
    rows : iterable of (t, yaw_rate, lat_acc, speed, torque, truth[, omega_R, omega_L, mode])
        One per IMU sample, ``torque`` the torque applied over that sample
        (``run_lockstep(..., record=rows)``, or the longer rows of :func:`lockstep_rows` with
        the wheel speeds [rad/s] and the controller state); ``t`` [s] is the stamp (rounded to the ns).
    rate : float, keyword-only
        IMU rate [Hz] (for the truth decimation and the covariances).
    truth_rate : float, keyword-only
        ``/wheelset/true_adhesion`` rate [Hz], logged at the sample time.
    live : (t, value), optional
        ``/adhesion/estimate`` messages to log at times ``t`` [s].
    topics : iterable of str, keyword-only
        Which of the standard topics to write.
    extra_topics : bool, keyword-only
        Also write ``/clock`` and ``/wheelset/joint_states`` (every sample): the rows' wheel
        speeds, or ``speed / 0.46`` for rows without them.
    modes : bool, keyword-only
        Also write ``/traction/mode`` (the rows' ninth field) where it changes, stamped and logged
        with the torque it came with, as ``traction_pi`` publishes it.
    chunk_size, compression : keyword-only
        As for ``BagWriter``.
    log_offset_ns : int, keyword-only
        Added to every log time (0: simulated time; an epoch offset imitates a bag recorded
        on system time).
    log_quantum_ns : int, keyword-only
        Round log times down to multiples of this (a recorder on simulated time stamps with
        the last ``/clock`` value, so several samples share a log time); 0: exact.
    log_ceil : bool, keyword-only
        Round up instead (the recorder takes a burst of messages after they were published).

    Notes
    -----
    Log time = publish time = the sample time (+ ``log_offset_ns``). The speed of sample k is stamped ``t_k``; the
    torque applied at sample k is the one answering sample k-1, so ``/traction/torque`` is
    stamped and ``/traction/torque_cmd`` logged at ``t_{k-1}`` (``t_0 = 0``).
    """
    want = set(topics)
    every_truth = max(1, int(round(rate / truth_rate)))
    imu = Imu()
    imu.header.frame_id = frame_id
    imu.orientation_covariance[0] = -1.0
    if 10.0 <= rate <= 2000.0:  # else (rate tests) the covariances stay 0, "unknown"
        noise = ImuModel(rate=rate)
        imu.angular_velocity_covariance[8] = noise.gyro_sigma**2
        imu.linear_acceleration_covariance[4] = noise.accel_sigma**2
    spd = TwistStamped()
    spd.header.frame_id = "base_link"
    wr = WrenchStamped()
    wr.header.frame_id = "base_link"
    js = JointState()
    js.name = ["wheel_right", "wheel_left"]
    clock = Clock()
    with BagWriter(directory, force=force, chunk_size=chunk_size, compression=compression) as w:
        for name in STANDARD_TOPICS:
            if (name in want and name != ESTIMATE) or (name == ESTIMATE and live is not None):
                w.add_topic(name, topic_type(name))
        if extra_topics:
            w.add_topic(CLOCK, topic_type(CLOCK))
            w.add_topic(JOINT_STATES, topic_type(JOINT_STATES))
        if modes:
            w.add_topic(TRACTION_MODE, topic_type(TRACTION_MODE))
        mode = None
        pending = (
            sorted((int(round(float(tl) * 1e9)), float(v)) for tl, v in zip(*live, strict=False))
            if live is not None
            else []
        )
        off = int(log_offset_ns)
        q = int(log_quantum_ns)
        li = 0
        prev_ns = 0
        for k, row in enumerate(rows, 1):
            t, yaw, acc, v, tq, truth = (float(x) for x in row[:6])  # mode: row[8]
            ns = int(round(t * 1e9))
            sec, nsec = divmod(ns, 1_000_000_000)
            psec, pnsec = divmod(prev_ns, 1_000_000_000)
            ln = off + _quantise(ns, q, log_ceil)
            lp = off + _quantise(prev_ns, q, log_ceil)
            if TORQUE in want:
                wr.header.stamp.sec, wr.header.stamp.nanosec = psec, pnsec
                wr.wrench.torque.y = tq
                w.write(TORQUE, serialize_message(wr), lp, lp)
            if TORQUE_CMD in want:
                w.write(TORQUE_CMD, serialize_message(Float64(data=tq)), lp, lp)
            if modes and len(row) < 9:
                raise ValueError(
                    f"write_sample_bag(modes=True): row {k} has {len(row)} fields, not the 9 of lockstep_rows"
                )
            if modes and row[8] != mode:
                mode = str(row[8])
                w.write(TRACTION_MODE, serialize_message(String(data=mode)), lp, lp)
            if extra_topics:
                clock.clock.sec, clock.clock.nanosec = sec, nsec
                w.write(CLOCK, serialize_message(clock), ln, ln)
            if IMU in want:
                imu.header.stamp.sec, imu.header.stamp.nanosec = sec, nsec
                imu.angular_velocity.z = yaw
                imu.linear_acceleration.y = acc
                w.write(IMU, serialize_message(imu), ln, ln)
            if TRUE_ADHESION in want and k % every_truth == 0:
                w.write(TRUE_ADHESION, serialize_message(Float64(data=truth)), ln, ln)
            if SPEED in want:
                spd.header.stamp.sec, spd.header.stamp.nanosec = sec, nsec
                spd.twist.linear.x = v
                w.write(SPEED, serialize_message(spd), ln, ln)
            if extra_topics:
                js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
                js.velocity = [float(row[6]), float(row[7])] if len(row) >= 8 else [v / 0.46, v / 0.46]
                w.write(JOINT_STATES, serialize_message(js), ln, ln)
            while li < len(pending) and pending[li][0] <= ns:
                w.write(ESTIMATE, serialize_message(Float64(data=pending[li][1])), ln, ln)
                li += 1
            prev_ns = ns
    return Path(directory)


def lockstep_rows(
    scenario: Mapping[str, Any], *, duration: float, rate: float = 200.0
) -> list[tuple[float | str, ...]]:
    """Rows for :func:`write_sample_bag` (with ``extra_topics`` and ``modes``) of a lockstep run
    of ``scenario`` (a scenario file's mapping; its ``duration`` simulated), repeated to
    ``duration`` [s] on one time base: ``(t, yaw_rate, lat_acc, speed, torque, truth, omega_R,
    omega_L, mode)``, the sensors, wheel speeds and controller state the graph would record.
    Benchmarks: long bags from a short simulation."""
    from wheelrail_monitor.estimator.pipeline import run_lockstep
    from wheelrail_monitor.plant.scenario import scenario_from_mapping
    from wheelrail_monitor.plant.wheelset_params import load_params

    samples: list[Any] = []
    run_lockstep(load_params(), scenario_from_mapping(scenario), imu=ImuModel(rate=rate), samples=samples)
    base = [
        (s.yaw_rate, s.lat_acc, s.speed, s.torque, s.true_adhesion, s.omega_R, s.omega_L, mode) for s, mode in samples
    ]
    n = int(round(duration * rate))
    return [((k + 1) / rate, *base[k % len(base)]) for k in range(n)]
