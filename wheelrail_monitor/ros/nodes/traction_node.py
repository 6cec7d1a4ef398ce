"""``traction_pi``: the peak-seeking PI traction controller, a thin node over ``control``.

One controller step per (wheel speeds, vehicle speed) pair of the same stamp — and, once a
publisher of the driver's demand (``/vehicle/demand``) exists, the demand of that stamp too —
answered with the torque on ``/traction/torque_cmd`` and, stamped, on ``/traction/torque``;
``/traction/mode`` says ``<status>:<phase>`` (``traction_limit:hold``, ``coast:seek``, ...) at
the first answer, on each change and again every second of stamps (a reader started late, or
restarted, learns the state). A controller whose first request is not the drive's start
(t = 0: restarted by ``run``) does not take that sample's creepage for the zero-torque creepage
(:data:`DRIVE_START`). Topics and rules: ``docs/ros_interface.md`` ("Nodes").
"""

from __future__ import annotations

import math
import time
from typing import Any

from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from wheelrail_monitor.control import PiTuning, TractionController
from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.interface import DEMAND, JOINT_STATES, SPEED, TORQUE, TORQUE_CMD, TRACTION_MODE
from wheelrail_monitor.plant.scenario import DEMAND_MAX
from wheelrail_monitor.plant.wheelset_params import load_params
from wheelrail_monitor.ros.cdr import joint_state, stamped_doubles
from wheelrail_monitor.ros.node import QOS, GraphNode, run_node, steady_clock

__all__ = ["TractionPiNode", "main"]

_TUNING_DOC = {
    "crossover": ("creep-loop crossover [rad/s]", 1.0, 500.0),
    "integral_corner": ("Ki / Kp [rad/s]", 0.01, 100.0),
    "rate_limit": ("maximum rate of rising torque [N m/s]", 1.0, 1e8),
    "cut_rate": ("maximum rate of falling torque [N m/s]", 1.0, 1e9),
    "ramp_rate": ("creepage ramp while seeking [1/s]", 1e-4, 10.0),
    "drop": ("relative fall below the maximum that ends seeking", 1e-4, 0.5),
    "change": ("relative change in hold that restarts seeking", 1e-3, 1.0),
    "change_time": ("how long a change must last [s]", 0.0, 10.0),
    "restart_fraction": ("seeking restarts from this fraction of the creepage", 0.01, 0.99),
    "slew_rate": ("rate of reference moves [1/s]", 1e-4, 100.0),
    "settle_time": ("time before the change detector is armed [s]", 0.0, 10.0),
    "peak_mismatch": ("a hold settled this fraction below the seek's maximum seeks again", 0.01, 0.99),
    "mu_filter_tau": ("low-pass of the observed adhesion [s]", 1e-4, 10.0),
    "observer_tau": ("wheel-acceleration filter of the observer [s]", 1e-4, 10.0),
    "max_creep": ("creepage reference limit", 1e-3, 1.0),
    "track_tolerance": ("creepage tracking tolerance", 1e-5, 0.1),
    "seek_blank": ("ignore time after a restart [s]", 0.0, 10.0),
    "drop_time": ("how long the drop must last to end seeking [s]", 0.0, 10.0),
    "drop_creep": ("creepage past the maximum needed to end seeking", 1e-5, 0.1),
    "calibration_delay": ("zero torque this long before the creepage offset is calibrated [s]", 0.0, 10.0),
    "calibration_tau": ("time constant of the creepage-offset calibration [s]", 1e-3, 100.0),
}


#: A first control request stamped later than this [s] is a running drive joined (the node was
#: restarted): the simulator starts every scenario at t = 0 with no torque, and only then is the
#: first sample's creepage the zero-torque creepage (``TractionController.reset(at_rest=...)``).
DRIVE_START = 1e-6

#: ``/traction/mode`` is published again after this many seconds of stamps without a change [s].
MODE_REPEAT = 1.0


class TractionPiNode(GraphNode):
    """See module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("traction_pi", **kwargs)
        P = self.params
        wheelset_file = P.str_("wheelset_file", "", "wheelset parameter YAML (empty: config/wheelset.yaml)")
        defaults = PiTuning()
        values = {k: P.float_(k, getattr(defaults, k), doc, lo, hi) for k, (doc, lo, hi) in _TUNING_DOC.items()}
        try:
            tuning = PiTuning(**values)
        except ValueError as exc:
            raise ConfigError(f"node 'traction_pi': {exc}") from None
        self.ctl = TractionController(load_params(wheelset_file or None), tuning=tuning)
        self.pub_cmd = self.create_publisher(Float64, TORQUE_CMD, QOS["control"])
        self.pub_stamped = self.create_publisher(WrenchStamped, TORQUE, QOS["control"])
        self.pub_mode = self.create_publisher(String, TRACTION_MODE, QOS["output"])
        # One wake-up per control step: the speed message wakes the node, the wheel speeds of the
        # same stamp (published just before it) are drained then; a 20 ms drain besides takes
        # wheel speeds that arrive after their speed.
        # Both taken serialised and read in place (ros.cdr): no Python message per control step.
        self._sub_joint = self.draining(
            JointState,
            JOINT_STATES,
            QOS["control_stream"],
            self._on_joint,
            None,
            on_bad=self._bad_input,
            parse=joint_state,
        )
        self.create_subscription(TwistStamped, SPEED, self._on_speed, QOS["control"], raw=True)
        self._sub_demand = self.create_subscription(Vector3Stamped, DEMAND, self._on_demand, QOS["control"])
        self.create_timer(0.02, self._sub_joint.drain, clock=steady_clock())
        self._joint: dict[int, tuple[float, float]] = {}
        self._speed: dict[int, float] = {}
        self._demand: dict[int, float] = {}
        self._demand_expected = False
        self._demand_checked = -math.inf
        self._t_last = -math.inf
        self._mode: str | None = None  # the first answer publishes the mode
        self._mode_t = -math.inf  # stamp of its last publication [s]
        self._wrench = WrenchStamped()
        self._wrench.header.frame_id = "base_link"
        self.steps = 0
        self.skipped = 0

    @staticmethod
    def _key(stamp: Any) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    def _bad_input(self, data: bytes, exc: Exception) -> None:
        self.skipped += 1
        self.get_logger().warning(f"ignoring a {len(data)}-byte input: {exc}", throttle_duration_sec=5.0)

    def _on_joint(self, msg: tuple[int, int, list[str], tuple[float, ...]]) -> None:
        sec, nsec, names, velocity = msg
        try:
            iR = names.index("wheel_right")
            iL = names.index("wheel_left")
            wR, wL = float(velocity[iR]), float(velocity[iL])
        except (ValueError, IndexError):
            self.skipped += 1
            self.get_logger().warning(
                "joint_states without wheel_right/wheel_left velocities", throttle_duration_sec=5.0
            )
            return
        k = sec * 1_000_000_000 + nsec
        self._joint[k] = (wR, wL)
        self._try(k)

    def _on_demand(self, msg: Vector3Stamped) -> None:
        x = float(msg.vector.x)
        if not math.isfinite(x) or abs(x) > DEMAND_MAX:
            self.get_logger().warning(f"demand {x!r} is not a fraction in [-{DEMAND_MAX:g}, {DEMAND_MAX:g}]: coasting")
            x = 0.0
        self._demand_expected = True
        k = self._key(msg.header.stamp)
        self._demand[k] = x
        self._try(k)

    def _demand_publisher(self) -> bool:
        """Whether the driver's demand comes (once seen, always: the graph is looked up at most every 0.2 s)."""
        if not self._demand_expected:
            now = time.monotonic()
            if now - self._demand_checked > 0.2:
                self._demand_checked = now
                self._demand_expected = self.count_publishers(self._sub_demand.topic_name) > 0
        return self._demand_expected

    def _mode_text(self) -> str:
        return f"{self.ctl.status}:{self.ctl.mode.value}"

    def _on_speed(self, msg: bytes) -> None:
        try:
            sec, nsec, (v, *_rest) = stamped_doubles(msg, 1, "geometry_msgs/TwistStamped")
        except ValueError as exc:
            self._bad_input(msg, exc)
            return
        k = sec * 1_000_000_000 + nsec
        self._speed[k] = float(v)
        self._sub_joint.drain()
        self._try(k)

    def _try(self, k: int) -> None:
        want_demand = self._demand_publisher()
        if k not in self._joint or k not in self._speed or (want_demand and k not in self._demand):
            if len(self._joint) > 100 or len(self._speed) > 100 or len(self._demand) > 100:  # unpaired leftovers
                self._joint = {j: v for j, v in self._joint.items() if j >= k}
                self._speed = {j: v for j, v in self._speed.items() if j >= k}
                self._demand = {j: v for j, v in self._demand.items() if j >= k}
            return
        wR, wL = self._joint.pop(k)
        v = self._speed.pop(k)
        demand = self._demand.pop(k) if want_demand else None
        sec, nsec = divmod(k, 1_000_000_000)
        t = sec + 1e-9 * nsec
        if not (math.isfinite(wR) and math.isfinite(wL) and math.isfinite(v)) or v < 0 or t <= self._t_last:
            self.skipped += 1
            torque = self.ctl.torque
        else:
            if self.steps == 0 and t > DRIVE_START:
                # restarted (or started late): the wheelset carries a torque this controller
                # does not know, so its creepage is not the zero-torque creepage
                self.ctl.reset(at_rest=False)
                self.get_logger().info(
                    f"joined a running drive at t = {t:.3f} s: the torque goes off until the zero-torque "
                    "creepage is calibrated, then the peak is sought again"
                )
            self._t_last = t
            torque = self.ctl.update(t, wR, wL, v, demand)
            self.steps += 1
        self.pub_cmd.publish(Float64(data=torque))
        self._wrench.header.stamp.sec, self._wrench.header.stamp.nanosec = sec, nsec
        self._wrench.wrench.torque.y = torque
        self.pub_stamped.publish(self._wrench)
        mode = self._mode_text()
        if mode != self._mode or t - self._mode_t >= MODE_REPEAT:
            self._mode, self._mode_t = mode, t
            self.pub_mode.publish(String(data=mode))


def main(args: list[str] | None = None) -> int:
    """Console script ``traction_pi``."""
    return run_node(TractionPiNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
