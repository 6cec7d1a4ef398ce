"""``kalman_bank``: IMU samples to filter residuals (eq. 2-3), a thin node over
:class:`~wheelrail_monitor.estimator.kalman.KalmanBank`.

Topics, timing and input checks: :class:`KalmanBankNode`; QoS and wake-ups in
``docs/ros_interface.md``, bad sensor data in ``docs/failure.md``.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from typing import Any

from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.estimator.align import StampedSeries
from wheelrail_monitor.estimator.kalman import DESIGN_CURVES, BankConfig, KalmanBank
from wheelrail_monitor.interface import (
    DIAGNOSTIC_TASKS,
    IMU,
    MAX_LAT_ACC,
    MAX_YAW_RATE,
    RESIDUALS,
    SPEED,
    speed_ok,
)
from wheelrail_monitor.plant.imu import ImuModel
from wheelrail_monitor.plant.wheelset_params import load_params
from wheelrail_monitor.ros.cdr import stamped_doubles
from wheelrail_monitor.ros.imu_cdr import ImuFields, imu_fields
from wheelrail_monitor.ros.node import (
    OK,
    QOS,
    WARN,
    GraphNode,
    diagnostic_status,
    run_node,
    steady_clock,
)

__all__ = ["KalmanBankNode", "main"]

NAME = "kalman_bank"
#: The task of the node's diagnostic status (``"kalman_bank: input"``).
TASK = DIAGNOSTIC_TASKS[NAME]

#: A speed stamped up to this much after an IMU sample is in force at it [s] (stamp round-off).
SPEED_TOL = 1e-9


class KalmanBankNode(GraphNode):
    """The filter-bank node.

    Subscribes ``/wheelset/imu`` (``sensor_msgs/Imu``, QoS role ``imu``: best effort, a deep queue;
    never one wake-up per sample: the queue is drained) and ``/vehicle/speed``
    (``geometry_msgs/TwistStamped``, role ``control_stream``, reliable; the speed schedules the
    gains). Each IMU sample is filtered with the speed in force at its stamp (the last one stamped
    at most :data:`SPEED_TOL` after it; :meth:`~wheelrail_monitor.estimator.align.StampedSeries.value_at`),
    waiting up to ``speed_wait`` s of wall time for it, so the result does not depend on message timing.

    When the IMU queue is drained: on every speed message (the simulator publishes the speed of a
    control instant right after the IMU sample of the same stamp, so the samples up to it are ready
    the moment their speed is; at 200 Hz control this costs the wake-ups a 5 ms drain timer would,
    without its 0-5 ms wait), and every ``poll_period`` besides (IMU without any speed publisher,
    such as a bag of IMU only, or a sample that arrives after its speed). Publishes
    ``/estimator/residuals`` (``std_msgs/Float64MultiArray``, role ``internal``, reliable): every
    ``decimation`` IMU samples one message with a ``samples x (1 + n)`` matrix, rows
    ``[t, E_1, ..., E_n]`` (``t`` the IMU stamp [s]), the layout dims labelled ``sample`` and
    ``t,E1..En``.

    Input checks (an IMU sample is *rejected*, not used, when): a value is NaN or infinite, a
    magnitude is beyond ``max_yaw_rate`` / ``max_lat_acc``, its stamp is not after the previous one
    (duplicate or out of order), its payload is not an Imu at all (a bag with a wrong payload:
    it cannot be deserialised), its ``frame_id`` differs from ``frame_id`` (when set), or the
    speed in force at its stamp was rejected. A speed is rejected unless finite and in
    ``[SPEED_MIN, SPEED_MAX]`` (:func:`wheelrail_monitor.interface.speed_ok`, 0-150 m/s): it is
    not used and not replaced by an older speed, so the IMU samples it would schedule are not
    filtered (no residual, hence no estimate, from a rejected speed) until a good speed. A gap
    longer than ``gap_reset`` seconds resets the filters (their states no longer describe the
    wheelset). Every rejection and every reset is counted and reported on ``/diagnostics`` (WARN,
    naming the input and the reason, e.g. ``rejected input: imu: non-finite value x3``) once per
    ``diagnostics_period``; values ``accepted``, ``resets`` and one ``rejected (<reason>)`` count
    per reason, ``rejected_speed`` (speeds rejected, in all). The status is named
    ``kalman_bank: input`` (diagnostic_updater's ``<node>: <task>``), its ``hardware_id`` the IMU's
    ``frame_id``.

    The IMU is taken serialised and its stamp, frame, ``angular_velocity.z`` and
    ``linear_acceleration.y`` read in place (:func:`~wheelrail_monitor.ros.imu_cdr.imu_fields`):
    no Python message per sample. Settable at run time (``ros2 param set``, checked against the
    same ranges): ``max_yaw_rate``, ``max_lat_acc``, ``frame_id``, ``gap_reset``, ``speed_wait``,
    ``poll_period``, ``diagnostics_period``; the others (rate, decimation, filter design) are
    read-only.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NAME, **kwargs)
        P = self.params
        rate = P.float_("rate", 200.0, "IMU sampling rate the filters are discretised for [Hz]", 10.0, 2000.0)
        self.decimation = P.int_("decimation", 10, "IMU samples per residual message", 1, 10000)
        self.poll_period = P.float_(
            "poll_period",
            0.02,
            "seconds between two drains of the IMU queue besides the drain on each speed message",
            0.0005,
            0.1,
            on_set=self.period_setter("poll_period", "_poll_timer"),
        )
        self.default_speed = P.float_("initial_speed", 30.0, "speed until the first speed message [m/s]", 0.0, 120.0)
        # settable at run time (ros2 param set): the input checks, waits and periods
        self.max_yaw = P.float_(
            "max_yaw_rate",
            MAX_YAW_RATE,
            "yaw rates beyond this are rejected [rad/s]",
            0.01,
            100.0,
            on_set=self.setter("max_yaw"),
        )
        self.max_acc = P.float_(
            "max_lat_acc",
            MAX_LAT_ACC,
            "lateral accelerations beyond this are rejected [m/s^2]",
            0.1,
            1000.0,
            on_set=self.setter("max_acc"),
        )
        self.frame_id = P.str_(
            "frame_id", "", "expected frame_id of the IMU (empty: any)", on_set=self.setter("frame_id")
        )
        self.gap_reset = P.float_(
            "gap_reset",
            0.1,
            "a gap longer than this resets the filters [s]",
            0.0,
            60.0,
            on_set=self.setter("gap_reset"),
        )
        self.diag_period = self.declare_diagnostics_period()
        try:
            self.bank = self._bank(P, rate)
        except ValueError as exc:  # an unknown design curve, fewer than two filters, ...
            raise ConfigError(f"node '{NAME}': parameter 'design_curves': {exc}") from None
        self.bank.gains(self.default_speed)  # design the schedule cell of the start speed now

        self.pub = self.create_publisher(Float64MultiArray, RESIDUALS, QOS["internal"])
        # Taken serialised and read in place (imu_cdr: no Python Imu per sample); a payload that
        # is not an Imu goes to _bad_imu.
        self.sub_imu = self.draining(
            Imu, IMU, QOS["imu"], self._queue_imu, None, on_bad=self._bad_imu, parse=imu_fields
        )
        # The speed wakes the node (see module docstring); the IMU samples are drained then.
        # taken raw and read in place (ros.cdr): no Python TwistStamped per control step
        self.sub_speed = self.create_subscription(
            TwistStamped, SPEED, self._on_speed_msg, QOS["control_stream"], raw=True
        )
        self.speed_wait = P.float_(
            "speed_wait",
            1.0,
            "wall seconds an IMU sample waits for its speed",
            0.0,
            10.0,
            on_set=self.setter("speed_wait"),
        )
        self._poll_timer = self.create_timer(self.poll_period, self._drain, clock=steady_clock())
        self.speed = self.default_speed
        self._speeds = StampedSeries()
        self._imu_wait: deque[tuple[ImuFields, float]] = deque()
        self.hardware_id = self.frame_id  # the IMU's frame, once one is seen
        self._rows: list[float] = []
        self._t_last = -math.inf
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self._rejected_reported: Counter[str] = Counter()
        self.rejected_speed = 0
        self.resets = 0
        self._gaps: list[float] = []
        n = self.bank.n
        self._msg = Float64MultiArray()
        self._msg.layout.dim = [
            MultiArrayDimension(label="sample", size=self.decimation, stride=self.decimation * (n + 1)),
            MultiArrayDimension(label="t," + ",".join(f"E{i + 1}" for i in range(n)), size=n + 1, stride=n + 1),
        ]
        self._diag_timer = self.create_timer(self.diag_period, self.report, clock=steady_clock())
        self.watch_links(inputs=[self.sub_imu, self.sub_speed], outputs=[self.pub])

    @staticmethod
    def _bank(P: Any, rate: float) -> KalmanBank:
        """The filter bank of the parameters (raises ValueError on an inconsistent design)."""
        cfg = BankConfig(
            design_curves=tuple(P.str_list("design_curves", list(DESIGN_CURVES), "design curves of filters 1..n")),
            operating_fraction=P.float_(
                "operating_fraction", 0.99, "operating point on each design curve, fraction of its peak", 0.5, 1.0
            ),
            model_noise=P.float_("model_noise", 1e-6, "model-error intensity [(m/s^2)^2 s]", 0.0, 1.0),
            track_noise_scale=P.float_("track_noise_scale", 0.01, "multiplier on the track-input intensity", 1e-9, 1e3),
            speed_min=P.float_("speed_min", 3.0, "below this speed the filters hold [m/s]", 0.1, 50.0),
        )
        wheelset_file = P.str_("wheelset_file", "", "wheelset parameter YAML (empty: config/wheelset.yaml)")
        return KalmanBank(load_params(wheelset_file or None), ImuModel(rate=rate), config=cfg)

    def _on_speed_msg(self, msg: bytes) -> None:
        self._on_speed(msg)
        self._drain()

    def _drain(self) -> None:
        """Take the queued IMU samples and filter those whose speed is known (a sample is
        filtered with the speed in force at its own stamp, :data:`SPEED_TOL`)."""
        self.sub_imu.drain()
        now = time.monotonic()
        no_speed = not self._speeds and self.count_publishers(self.sub_speed.topic_name) == 0
        while self._imu_wait:
            msg, arrived = self._imu_wait[0]
            t = msg.t
            if t > self._speeds.last_stamp + SPEED_TOL and not no_speed and now - arrived < self.speed_wait:
                break
            self._imu_wait.popleft()
            self._speeds.forget_before(t, tol=SPEED_TOL)
            v = self._speeds.value_at(t, self.speed, tol=SPEED_TOL)
            if math.isnan(v):  # the speed in force at t was rejected: no filtering without a speed
                self._reject("imu: the speed at its stamp was rejected")
                continue
            self.speed = v
            self._on_imu(msg)

    def _queue_imu(self, msg: ImuFields) -> None:
        self._imu_wait.append((msg, time.monotonic()))

    def _bad_imu(self, data: bytes, exc: Exception) -> None:
        """A message on the IMU topic that is not an Imu (a bag with a wrong payload): rejected."""
        self._reject("imu: payload is not a sensor_msgs/Imu")
        self.get_logger().warning(
            f"rejecting a {len(data)}-byte message on {self.sub_imu.topic_name} that is not a sensor_msgs/Imu "
            f"({str(exc).splitlines()[0][:120]})",
            throttle_duration_sec=5.0,
        )

    def _on_speed(self, msg: bytes) -> None:
        try:
            sec, nsec, (v, *_rest) = stamped_doubles(msg, 1, "geometry_msgs/TwistStamped")
        except ValueError:
            self._reject("speed: payload is not a geometry_msgs/TwistStamped")
            return
        t = sec + 1e-9 * nsec
        if not speed_ok(v):
            self.rejected["speed: out of range or not finite"] += 1
            self.rejected_speed += 1
            v = math.nan  # in force from t on: the samples it would schedule are not filtered
        self._speeds.push(t, v)  # a stamp not after the newest is ignored

    def _reject(self, why: str) -> None:
        self.rejected[why] += 1

    def _on_imu(self, msg: ImuFields) -> None:
        t, w, a = msg.t, msg.yaw_rate, msg.lat_acc
        if not (math.isfinite(w) and math.isfinite(a)):
            return self._reject("imu: non-finite value")
        if abs(w) > self.max_yaw or abs(a) > self.max_acc:
            return self._reject("imu: magnitude out of range")
        if t <= self._t_last:
            return self._reject("imu: stamp not increasing (duplicate or out of order)")
        if self.frame_id and msg.frame_id != self.frame_id:
            return self._reject(f"imu: frame_id '{msg.frame_id}' is not '{self.frame_id}'")
        self.hardware_id = msg.frame_id
        if self.gap_reset > 0 and self._t_last > -math.inf and t - self._t_last > self.gap_reset:
            self.bank.reset()
            self.resets += 1
            self._gaps.append(t - self._t_last)
            self._flush()
        self._t_last = t
        e = self.bank.update(w, a, self.speed)
        self._rows.append(t)
        self._rows.extend(e.tolist())
        self.accepted += 1
        if len(self._rows) >= self.decimation * (self.bank.n + 1):
            self._flush()

    def _flush(self) -> None:
        if not self._rows:
            return
        n = self.bank.n
        self._msg.layout.dim[0].size = len(self._rows) // (n + 1)
        self._msg.layout.dim[0].stride = len(self._rows)
        self._msg.data = self._rows
        self.pub.publish(self._msg)
        self._rows = []

    def report(self) -> None:
        new = {k: v - self._rejected_reported[k] for k, v in self.rejected.items() if v > self._rejected_reported[k]}
        self._rejected_reported.update(new)
        values: dict[str, Any] = {
            "accepted": self.accepted,
            "resets": self.resets,
            "speed": self.speed,
            "rejected_speed": self.rejected_speed,
            "imu_publishers": self.sub_imu.get_publisher_count(),
        }
        values.update({f"rejected ({k})": v for k, v in self.rejected.items()})
        values.update(self.link_values())
        parts = []
        if new:
            parts.append("rejected input: " + "; ".join(f"{k} x{v}" for k, v in new.items()))
        if self._gaps:
            parts.append(
                f"imu: {len(self._gaps)} gap(s) in the stamps (longest {max(self._gaps):.3g} s > "
                f"gap_reset {self.gap_reset:g} s): filters reset"
            )
            self._gaps = []
        if parts:
            level, text = WARN, "; ".join(parts)
        else:
            level, text = OK, "filtering"
        self.publish_diagnostics(
            [diagnostic_status(self.status_name(TASK), level, text, values, hardware_id=self.hardware_id)]
        )


def main(args: list[str] | None = None) -> int:
    """Console script ``kalman_bank``."""
    return run_node(KalmanBankNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
