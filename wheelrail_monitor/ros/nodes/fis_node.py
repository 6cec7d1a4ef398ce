"""``fis_estimator``: the adhesion estimate, a thin node over the ROS-free estimators: by default
(``estimator: limit``) :class:`~wheelrail_monitor.estimator.limit.LimitEstimator` (an estimate only
at the adhesion limit, a lower bound always; CONTRACT section 7), with ``estimator: fis`` the
paper's :class:`~wheelrail_monitor.estimator.fis.FuzzyEngine` over the windowed residuals (section 3).

Topics, the inputs' alignment and diagnostics: :class:`FisEstimatorNode`; the FIS in ``docs/fis.md``,
both estimators in ``docs/estimator.md`` (sections 3 and 7), the topics in ``docs/ros_interface.md``,
failure behaviour in ``docs/failure.md``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any

from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, Float64MultiArray, String

from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.estimator.align import StampedSeries
from wheelrail_monitor.estimator.fis import FuzzyEngine, load_fis
from wheelrail_monitor.estimator.limit import (
    FALLBACKS,
    LIMIT_PARAMETERS,
    LimitEstimator,
    LimitOutput,
    limit_config_from,
)
from wheelrail_monitor.interface import (
    AT_LIMIT,
    AXLE_LOAD,
    DIAGNOSTIC_TASKS,
    ESTIMATE,
    ESTIMATE_INTERVAL,
    ESTIMATE_STAMPED,
    JOINT_STATES,
    LEVEL,
    LOWER_BOUND,
    RESIDUAL_RMS,
    SPEED,
    TORQUE,
    TORQUE_CMD,
    TRACTION_MODE,
    VALID,
    speed_ok,
    torque_limit,
    torque_ok,
)
from wheelrail_monitor.plant.wheelset_params import load_params
from wheelrail_monitor.ros.node import (
    ERROR,
    OK,
    QOS,
    STALE,
    WARN,
    GraphNode,
    diagnostic_status,
    float_to_stamp,
    run_node,
    stamp_to_float,
    steady_clock,
)

__all__ = ["ESTIMATORS", "FisEstimatorNode", "main"]

NAME = "fis_estimator"
#: The task of the node's diagnostic status (``"fis_estimator: adhesion"``).
TASK = DIAGNOSTIC_TASKS[NAME]
_MAX_TORQUES = 200_000
#: ``hardware_id`` of the node's diagnostics: the estimate is of the wheelset's contact.
HARDWARE_ID = "wheelset"
#: Values of the ``estimator`` parameter: what ``/adhesion/estimate`` carries.
ESTIMATORS = ("limit", "fis")
#: A step in the wheel-speed stamps longer than this restarts the at-limit estimator [s]
#: (``analyze``'s ``GAP_RESET``).
LIMIT_GAP = 0.1


class FisEstimatorNode(GraphNode):
    """The adhesion-estimator node.

    **Which estimate** (parameter ``estimator``, read-only). ``limit`` (default): the at-limit
    estimator (:class:`~wheelrail_monitor.estimator.limit.LimitEstimator`, parameters
    :data:`~wheelrail_monitor.estimator.limit.LIMIT_PARAMETERS` and ``fallback``) carries
    ``/adhesion/estimate``; the FIS path still runs and publishes ``/adhesion/level`` only.
    ``fis``: the paper's FIS path as below, and none of the at-limit inputs or outputs.

    At-limit path (``estimator: limit``). Subscribes, besides the torque below,

    * ``/wheelset/joint_states`` (``sensor_msgs/JointState``, ``wheel_right`` / ``wheel_left``
      velocities [rad/s]) and ``/vehicle/speed`` (``geometry_msgs/TwistStamped``, ``linear.x``
      [m/s]), QoS ``control_stream``, drained: one estimator sample per wheel-speed stamp;
    * ``/traction/mode`` (``std_msgs/String`` ``<status>:<phase>``, on change and every second),
      drained with the publisher's send times: in force for the torque the controller sent just
      before it (its answer to a request; matched by send time, so that neither the order of
      arrival on two topics nor the executor's order of callbacks matters) and the later ones;
    * ``/vehicle/axle_load`` (``std_msgs/Float64`` [N], optional): stamped on receipt with the newest
      wheel-speed stamp; the value in force replaces the configured axle load.

    Sample ``t`` (a wheel-speed stamp) is pushed with the torque applied over the period ending at
    ``t`` (the last stamped torque before ``t``), the speed in force at ``t``, the controller state in
    force for that torque and the load in force at ``t``; it waits (at most ``torque_wait`` wall s)
    for its speed and for the torque answering ``t`` (by then the controller has published the state
    of the torque before). A sample with no torque before it is skipped; a step of more than
    :data:`LIMIT_GAP` in the stamps restarts the estimator. Publishes, every output (20 Hz):

    * ``/adhesion/estimate`` (``std_msgs/Float64``) only when the estimator stands behind a number
      (at the limit, in traction or braking), never a guess;
    * ``/adhesion/lower_bound`` (``std_msgs/Float64``) whenever finite (the vehicle moves);
    * ``/adhesion/at_limit`` (``std_msgs/Bool``), and ``/adhesion/valid`` true exactly with an estimate;
    * with an estimate: ``/adhesion/estimate_stamped`` (``vector.x`` estimate, ``vector.y`` the FIS
      level in force at its stamp, NaN if none, ``vector.z`` the torque ratio ``T / (W r0)`` of its
      last sample) and ``/adhesion/estimate_interval`` (``geometry_msgs/Vector3Stamped``: ``x``
      1-sigma, ``y`` low, ``z`` high of the interval; stamp of the last sample used);
    * ``/diagnostics``: OK with the estimate, WARN below ``low_adhesion_threshold``; without an
      estimate OK with the reason it is withheld and the lower bound; STALE when no wheel speeds
      come for ``stale_timeout`` s.

    FIS path. Subscribes

    * ``/estimator/residual_rms`` (``std_msgs/Float64MultiArray`` ``[t, r_1..r_N, full]``, reliable;
      ``N`` the residual inputs of the FIS definition, in its order; a row of another length or
      with a non-finite value is ignored, counted (``bad_messages``) and reported WARN);
    * ``/traction/torque`` (``geometry_msgs/WrenchStamped``, ``wrench.torque.y`` [N m], QoS role
      ``control_stream``: reliable, a deep queue; drained when a residual message arrives and every
      50 ms): the torque, stamped with the sample it answers; windowed by stamp;
    * ``/traction/torque_cmd`` (``std_msgs/Float64``): used only if no stamped torque ever arrives
      (e.g. a bag from another controller); such values are stamped on receipt with the last
      residual time.

    Publishes

    * ``/adhesion/estimate`` (``std_msgs/Float64``, reliable): the adhesion level as a fraction
      (CONTRACT), once per residual message with a full window and a rule that fired; never a
      non-finite value;
    * ``/adhesion/level`` (``std_msgs/Float64``): the raw FIS output (0-100);
    * ``/adhesion/estimate_stamped`` (``geometry_msgs/Vector3Stamped``): the same estimate with the
      stamp of the last IMU sample it used: ``vector.x`` adhesion (fraction), ``vector.y`` FIS
      level, ``vector.z`` torque ratio (for time alignment, latency measurement and plots);
    * ``/adhesion/valid`` (``std_msgs/Bool``): true with every estimate, false while the estimate
      is withheld (warming up, inputs inconsistent, inputs stale);
    * ``/diagnostics`` (status ``fis_estimator: adhesion``, ``hardware_id`` ``wheelset``) every
      ``diagnostics_period`` and at once on a change of level:
      OK (estimate at or above ``low_adhesion_threshold``), WARN (low adhesion, or degraded
      input), ERROR (no rule fires for the inputs for more than ``error_after`` s), STALE (no
      residual input for ``stale_timeout`` s of wall time: the IMU or a node upstream stopped).

    The torque input is the mean torque ratio ``T / (W r0)`` of the torques applied during the
    last ``torque_window`` seconds, i.e. of the stamped torques in ``(t - torque_window - dt/2,
    t - dt/2]`` (the torque answering sample k acts from sample k+1 on; ``dt = 1/rate``; if there is
    none, the last one before: :meth:`~wheelrail_monitor.estimator.align.StampedSeries.window_mean`). A residual
    message waits (at most ``torque_wait`` s of wall time) until the torque answering its last
    sample has arrived, so the estimate does not depend on message timing.

    A torque (either topic) is *rejected* unless finite and ``|T| <=``
    :func:`~wheelrail_monitor.interface.torque_limit` of the configured wheelset
    (``max(TORQUE_RATIO_MAX W r0, max_torque)``, 101 kN m for ``config/wheelset.yaml``): it is
    counted (``rejected_torque``), reported WARN on ``/diagnostics`` (``rejected input: torque``)
    and never averaged: while the torque window of an estimate holds a rejected torque the
    estimate is withheld (``/adhesion/valid`` false, WARN ``estimate withheld``).

    Settable at run time (``ros2 param set``, checked against the same ranges):
    ``low_adhesion_threshold``, ``stale_timeout``, ``error_after``, ``torque_wait``,
    ``diagnostics_period``; the others are read-only.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NAME, **kwargs)
        P = self.params
        fis_file = P.str_("fis_file", "", "FIS definition YAML (empty: config/fis.yaml)")
        wheelset_file = P.str_("wheelset_file", "", "wheelset parameter YAML (empty: config/wheelset.yaml)")
        self.rate = P.float_("rate", 200.0, "IMU sampling rate [Hz]", 10.0, 2000.0)
        self.control_rate = P.float_("control_rate", 200.0, "traction control rate [Hz]", 1.0, 2000.0)
        self.torque_window = P.float_("torque_window", 0.25, "averaging window of the torque input [s]", 0.0, 10.0)
        # settable at run time (ros2 param set): thresholds, waits, the diagnostics period
        self.torque_wait = P.float_(
            "torque_wait",
            1.0,
            "wall seconds a residual message waits for its torque",
            0.0,
            10.0,
            on_set=self.setter("torque_wait"),
        )
        self.low = P.float_(
            "low_adhesion_threshold",
            0.08,
            "estimates below this are WARN (low adhesion)",
            0.0,
            1.0,
            on_set=self.setter("low"),
        )
        self.stale_timeout = P.float_(
            "stale_timeout",
            0.5,
            "no input for this long (wall s) is STALE",
            0.05,
            60.0,
            on_set=self.setter("stale_timeout"),
        )
        self.error_after = P.float_(
            "error_after",
            1.0,
            "no rule firing for this long (s of data) is ERROR",
            0.0,
            60.0,
            on_set=self.setter("error_after"),
        )
        self.diag_period = self.declare_diagnostics_period()
        self.estimator = P.str_(
            "estimator", "limit", "what /adhesion/estimate carries: limit (at the adhesion limit) or fis", ESTIMATORS
        )
        limit_values: dict[str, Any] = {
            k: P.float_(k, d, doc, lo, hi) for k, (d, doc, lo, hi) in LIMIT_PARAMETERS.items()
        }
        limit_values["fallback"] = P.str_("fallback", "withhold", "at-limit decision without /traction/mode", FALLBACKS)
        try:
            limit_config = limit_config_from(limit_values)
        except ConfigError as exc:
            raise ConfigError(f"node '{NAME}': {exc}") from None
        self._limit = self.estimator == "limit"
        fis = load_fis(fis_file or None)
        self.engine = FuzzyEngine(fis)
        # The residual inputs, in definition order, take r_1..r_N of a row [t, r_1..r_N, full].
        self._torque_input = fis.torque_input
        self._residual_inputs = tuple(n for n in fis.input_names if n != fis.torque_input)
        self._row_len = len(self._residual_inputs) + 2
        self._inputs: dict[str, float] = {}
        p = load_params(wheelset_file or None)
        self._norm = 1.0 / (p.axle_load * p.r0)
        self.torque_limit = torque_limit(p.axle_load, p.r0, p.max_torque)
        self.pub_est = self.create_publisher(Float64, ESTIMATE, QOS["output"])
        self.pub_level = self.create_publisher(Float64, LEVEL, QOS["output"])
        self.pub_valid = self.create_publisher(Bool, VALID, QOS["output"])
        self.pub_stamped = self.create_publisher(Vector3Stamped, ESTIMATE_STAMPED, QOS["output"])
        self._stamped_msg = Vector3Stamped()
        self._interval_msg = Vector3Stamped()
        self._sub_rms = self.create_subscription(Float64MultiArray, RESIDUAL_RMS, self._on_rms, QOS["internal"])
        # The torques (control rate, 200 Hz) are drained, not woken up for: when a residual
        # message arrives (it needs them) and every 50 ms; 20 wake-ups per second instead of 400.
        self._sub_torque = self.draining(
            WrenchStamped, TORQUE, QOS["control_stream"], self._on_torque, None, with_info=True
        )
        self._stamped_topic = self._sub_torque.topic_name
        self._sub_torque_cmd = self.draining(Float64, TORQUE_CMD, QOS["control_stream"], self._on_torque_cmd, None)
        self.create_timer(0.02 if self._limit else 0.05, self._drain_torques, clock=steady_clock())
        # Torque ratios by stamp, pruned by residual time; bounded should no residual come for long.
        self._torques = StampedSeries(maxlen=_MAX_TORQUES)
        self._stamped_checked = -math.inf
        self._stamped_ever = False
        self._stamped_present = False
        self._stamped_seen = 0.0  # wall time of the last stamped torque
        self._pending: deque[tuple[float, list[float], bool, float]] = deque()
        self._levels = StampedSeries(maxlen=64)  # FIS levels by stamp (estimate_stamped.y of the at-limit path)
        self._t_rms = -math.inf
        self._last_input_wall = time.monotonic()
        self._rms_wall = self._last_input_wall
        self._rms_stale_reported = False
        self._no_rule_since: float | None = None
        self.estimate: float | None = None
        self.level_now = STALE
        self.message = "waiting for input"
        self.published = 0
        self.withheld = 0
        self.bad_messages = 0
        self._bad_reported = 0
        self.rejected_torque = 0
        self._rejected_torque_reported = 0
        inputs: list[Any] = [self._sub_rms, self._sub_torque]
        if self._limit:
            inputs += self._limit_init(p, limit_config)
        self._diag_timer = self.create_timer(self.diag_period, self.report, clock=steady_clock())
        self.create_timer(0.1, self._watchdog, clock=steady_clock())
        self.watch_links(inputs=inputs, outputs=[self.pub_est, self.pub_stamped])

    def _limit_init(self, p: Any, config: Any) -> list[Any]:
        """The at-limit path's estimator, series, subscriptions and publishers; its inputs."""
        self.limit = LimitEstimator(p, self.control_rate, config=config)
        self._p_load = p.axle_load
        self.pub_lower = self.create_publisher(Float64, LOWER_BOUND, QOS["output"])
        self.pub_at_limit = self.create_publisher(Bool, AT_LIMIT, QOS["output"])
        self.pub_interval = self.create_publisher(Vector3Stamped, ESTIMATE_INTERVAL, QOS["output"])
        # wheel speeds (t, wR, wL, wall time of arrival) waiting for their speed and torque
        self._joints: deque[tuple[float, float, float, float]] = deque(maxlen=_MAX_TORQUES)
        self._joint_last = -math.inf
        self._speeds = StampedSeries(maxlen=_MAX_TORQUES)
        self._lim_torques = StampedSeries(maxlen=_MAX_TORQUES)  # [N m], NaN: rejected
        self._modes = StampedSeries(maxlen=_MAX_TORQUES)  # index into _mode_texts
        self._mode_texts: list[str] = []  # the distinct states seen, by index
        self._mode_index: dict[str, int] = {}
        self._loads = StampedSeries(maxlen=_MAX_TORQUES)
        self._lim_t = -math.inf  # newest sample pushed
        self.limit_out: LimitOutput | None = None
        self.bad_joint = 0
        self.rejected_speed = 0
        self._sub_joint = self.draining(JointState, JOINT_STATES, QOS["control_stream"], self._on_joint, None)
        self._sub_speed = self.draining(TwistStamped, SPEED, QOS["control_stream"], self._on_speed, None)
        # drained (with the publisher's send times) just before the samples are processed
        self._sub_mode = self.draining(String, TRACTION_MODE, QOS["output"], self._on_mode, None, with_info=True)
        self._pending_modes: deque[tuple[int, str]] = deque()  # (source timestamp [ns], text)
        self._torque_sent: deque[tuple[int, float]] = deque(maxlen=4096)  # (source timestamp, stamp)
        self._sub_load = self.create_subscription(Float64, AXLE_LOAD, self._on_load, QOS["control"])
        return [self._sub_joint, self._sub_speed, self._sub_mode]

    # -- inputs ---------------------------------------------------------------------------
    def _drain_torques(self) -> None:
        n = self._sub_torque.drain() + self._sub_torque_cmd.drain()
        if n:
            self._process()
        if self._limit:
            self._process_limit()

    def _on_torque(self, msg: WrenchStamped, info: dict[str, Any] | None = None) -> None:
        x = msg.wrench.torque.y
        if self._limit and info is not None:
            self._torque_sent.append((int(info.get("source_timestamp", 0)), stamp_to_float(msg.header.stamp)))
        if not self._stamped_ever:
            # From the first stamped torque on only stamped torques count: forget any value
            # the unstamped fallback may have taken while the stamped publisher was not yet
            # discovered (it would carry a made-up stamp).
            self._stamped_ever = True
            self._torques.clear()
        self._stamped_seen = time.monotonic()
        self._add_torque(stamp_to_float(msg.header.stamp), self._checked_ratio(x))

    def _stamped_source(self) -> bool:
        """Whether a stamped torque publisher exists (graph looked up at most once a second)."""
        now = time.monotonic()
        if now - self._stamped_checked > 1.0:
            self._stamped_checked = now
            self._stamped_present = self.count_publishers(self._stamped_topic) > 0
        return self._stamped_present

    def _on_torque_cmd(self, msg: Float64) -> None:
        if self._stamped_ever or self._stamped_source():
            return
        t = self._t_rms if self._t_rms > -math.inf else 0.0
        ratio = self._checked_ratio(msg.data)
        last = self._torques.last_stamp
        if math.isnan(ratio) and t <= last:
            t = math.nextafter(last, math.inf)  # a rejected value is never dropped as a repeat
        self._add_torque(max(t, last), ratio)

    def _checked_ratio(self, torque: float) -> float:
        """The torque ratio ``T / (W r0)`` of an accepted torque [N m]; NaN (the mark of a rejected
        one, which withholds every estimate whose window holds it) for a rejected one, counted."""
        if torque_ok(torque, self.torque_limit):
            return torque * self._norm
        self.rejected_torque += 1
        return math.nan

    def _add_torque(self, t: float, ratio: float) -> None:
        self._torques.push(t, ratio)  # out of order, or a repeated answer to the same sample: ignored
        if self._limit:
            self._lim_torques.push(t, ratio / self._norm)

    # -- at-limit inputs --------------------------------------------------------------------
    def _on_joint(self, msg: JointState) -> None:
        try:
            wR = float(msg.velocity[msg.name.index("wheel_right")])
            wL = float(msg.velocity[msg.name.index("wheel_left")])
        except (ValueError, IndexError):
            self.bad_joint += 1
            self.get_logger().warning(
                "joint_states without wheel_right/wheel_left velocities", throttle_duration_sec=5.0
            )
            return
        t = stamp_to_float(msg.header.stamp)
        if not (t > self._joint_last and math.isfinite(wR) and math.isfinite(wL)):
            self.bad_joint += 1
            return
        self._joint_last = t
        self._last_input_wall = time.monotonic()
        self._joints.append((t, wR, wL, self._last_input_wall))

    def _on_speed(self, msg: TwistStamped) -> None:
        v = float(msg.twist.linear.x)
        if not speed_ok(v):
            self.rejected_speed += 1
            v = math.nan  # in force until the next speed: no lower bound, no estimate
        self._speeds.push(stamp_to_float(msg.header.stamp), v)

    def _on_mode(self, msg: String, info: dict[str, Any] | None = None) -> None:
        self._pending_modes.append((int(info.get("source_timestamp", 0)) if info else 0, msg.data))

    def _resolve_modes(self) -> None:
        """Stamp the controller states received: each is in force for the torque the controller
        sent just before it (by the publisher's send times, both from traction_pi's clock) and
        the later ones. One sent after every torque received so far waits: its torque may still
        be on the way, and it is in force only for samples after that one. Without send times
        (another publisher, a bag player that sets none): the newest request stamp seen."""
        sent = self._torque_sent
        while self._pending_modes:
            src, text = self._pending_modes[0]
            if src > 0 and sent and sent[-1][0] > 0:
                if sent[-1][0] <= src:
                    return  # its torque may still be on the way
                t = -1e300
                for s_src, s_t in reversed(sent):
                    if s_src < src:
                        t = s_t
                        break
            else:
                t = max(self._lim_torques.last_stamp, self._joint_last)
                t = -1e300 if t == -math.inf else t
            self._pending_modes.popleft()
            if t <= self._modes.last_stamp:
                t = math.nextafter(self._modes.last_stamp, math.inf)
            k = self._mode_index.setdefault(text, len(self._mode_texts))
            if k == len(self._mode_texts):
                self._mode_texts.append(text)
            self._modes.push(t, float(k))

    def _on_load(self, msg: Float64) -> None:
        x = float(msg.data)
        if not (math.isfinite(x) and x > 0.0):
            return
        self._sub_joint.drain()
        t = self._joint_last if self._joint_last > -math.inf else -1e300
        if t <= self._loads.last_stamp:
            t = math.nextafter(self._loads.last_stamp, math.inf)
        self._loads.push(t, x)

    def _process_limit(self) -> None:
        self._sub_torque.drain()
        self._sub_joint.drain()
        self._sub_speed.drain()
        self._sub_mode.drain()
        self._resolve_modes()
        now = time.monotonic()
        joints = self._joints
        while joints:
            t, wR, wL, arrived = joints[0]
            ready = self._speeds.last_stamp >= t and self._lim_torques.last_stamp >= t
            if not ready and now - arrived < self.torque_wait:
                return
            joints.popleft()
            torque = self._lim_torques.value_at(t, math.inf, inclusive=False)
            if torque == math.inf:
                continue  # no torque before it (the first request, or the controller not heard yet)
            if t - self._lim_t > LIMIT_GAP and self._lim_t > -math.inf:
                self.limit.reset()
            self._lim_t = t
            v = self._speeds.value_at(t, math.nan)
            k = self._modes.value_at(t, math.nan, inclusive=False)
            mode = self._mode_texts[int(k)] if k == k else None
            load = self._loads.value_at(t, math.nan)
            out = self.limit.push(t, torque, wR, wL, v, mode, load if load == load else None)
            if out is not None:
                self._publish_limit(out, torque)
            self._speeds.forget_before(t)
            self._lim_torques.forget_before(t, inclusive=False)
            self._modes.forget_before(t, inclusive=False)
            self._loads.forget_before(t)

    def _publish_limit(self, o: LimitOutput, torque: float) -> None:
        self.limit_out = o
        if math.isfinite(o.lower_bound):
            self.pub_lower.publish(Float64(data=o.lower_bound))
        self.pub_at_limit.publish(Bool(data=bool(o.at_limit)))
        if not math.isfinite(o.estimate):
            self.pub_valid.publish(Bool(data=False))
            self.withheld += 1
            lb = f"; lower bound {100 * o.lower_bound:.1f} %" if math.isfinite(o.lower_bound) else ""
            self._set(OK, f"estimate withheld: {o.reason}{lb}")
            return
        mu = o.estimate
        self.estimate = mu
        stamp = float_to_stamp(o.t)
        self.pub_est.publish(Float64(data=mu))
        self.pub_valid.publish(Bool(data=True))
        m = self._stamped_msg
        m.header.stamp = stamp
        m.vector.x, m.vector.y, m.vector.z = mu, self._levels.value_at(o.t, math.nan), torque * self._norm
        self.pub_stamped.publish(m)
        iv = self._interval_msg
        iv.header.stamp = stamp
        iv.vector.x, iv.vector.y, iv.vector.z = o.sigma, o.low, o.high
        self.pub_interval.publish(iv)
        self.published += 1
        if mu < self.low:
            self._set(WARN, f"low adhesion: {100 * mu:.1f} % (below {100 * self.low:.0f} %) at the limit")
        else:
            self._set(OK, f"adhesion {100 * mu:.1f} % at the limit (1-sigma {100 * o.sigma:.1f} %)")

    def _on_rms(self, msg: Float64MultiArray) -> None:
        d = list(msg.data)
        if len(d) != self._row_len or not all(math.isfinite(x) for x in d):
            self.bad_messages += 1
            self.get_logger().warning(
                f"ignoring a residual-RMS message {d!r} ({self._expected_row()})", throttle_duration_sec=5.0
            )
            return
        self._rms_wall = time.monotonic()
        if not self._limit:
            self._last_input_wall = self._rms_wall
        self._t_rms = d[0]
        self._pending.append((d[0], d[1:-1], d[-1] > 0.5, time.monotonic()))
        self._sub_torque.drain()
        self._sub_torque_cmd.drain()
        self._process()
        if self._limit:
            self._process_limit()

    def _expected_row(self) -> str:
        n = len(self._residual_inputs)
        return f"expected {self._row_len} finite values [t, r1..r{n}, full] for the FIS inputs " + ", ".join(
            self._residual_inputs
        )

    # -- estimate -------------------------------------------------------------------------
    def _torque_for(self, t: float) -> float:
        """Mean torque ratio of the torques stamped in ``(t - torque_window - dt/2, t - dt/2]``; if
        none, the last one before; 0 before any."""
        half = 0.5 / self.rate
        return self._torques.window_mean(t - self.torque_window - half, t - half, 0.0)

    def _needed_torque_stamp(self, t: float) -> float:
        """Stamp of the last torque that acts on the window ending at ``t`` (a control instant)."""
        return math.floor((t - 0.5 / self.rate) * self.control_rate + 1e-6) / self.control_rate

    def _process(self) -> None:
        now = time.monotonic()
        while self._pending:
            t, r, full, arrived = self._pending[0]
            have_torque = self._torques.last_stamp >= self._needed_torque_stamp(t) - 1e-9 or not self._torques
            if not have_torque and now - arrived < self.torque_wait:
                return
            self._pending.popleft()
            self._estimate(t, r, full, self._torque_for(t))
            # Forget torques older than any window still to come (the torque stream may run
            # well ahead of the residuals: prune by residual time, never by torque time).
            horizon = t - self.torque_window - 2.0 / self.rate
            self._torques.forget_before(horizon, inclusive=False)

    def _fis_level(self, t: float, r: list[float], full: bool, torque: float) -> None:
        """The FIS path beside the at-limit estimate: ``/adhesion/level`` only."""
        if not full or (self._torque_input and math.isnan(torque)):
            return
        inputs = self._inputs
        for name, x in zip(self._residual_inputs, r, strict=True):
            inputs[name] = x
        if self._torque_input:
            inputs[self._torque_input] = torque
        level = self.engine.evaluate(**inputs)
        if math.isfinite(level):
            self.pub_level.publish(Float64(data=level))
            self._levels.push(t, float(level))
            self._r, self._torque = r, torque

    def _estimate(self, t: float, r: list[float], full: bool, torque: float) -> None:
        if self._limit:
            self._fis_level(t, r, full, torque)
            return
        if not full:
            self._set(OK if self.estimate is None else self.level_now, "warming up (residual window not full)")
            self.pub_valid.publish(Bool(data=False))
            return
        inputs = self._inputs
        for name, x in zip(self._residual_inputs, r, strict=True):
            inputs[name] = x
        if self._torque_input:
            if math.isnan(torque):
                self.withheld += 1
                self._set(
                    WARN,
                    "estimate withheld: the torque window holds a rejected torque "
                    f"(non-finite or |T| > {self.torque_limit:.6g} N m)",
                )
                self.pub_valid.publish(Bool(data=False))
                return
            inputs[self._torque_input] = torque
        level = self.engine.evaluate(**inputs)
        if not math.isfinite(level):
            self.withheld += 1
            if self._no_rule_since is None:
                self._no_rule_since = t
            if t - self._no_rule_since >= self.error_after:
                self._set(
                    ERROR,
                    "no fuzzy rule fires for the residual pattern and torque "
                    f"(r = {', '.join(f'{x:.2f}' for x in r)}, torque ratio {torque:.3f}): "
                    "the wheelset may not be in the saturation region",
                )
            self.pub_valid.publish(Bool(data=False))
            return
        self._no_rule_since = None
        mu = float(self.engine.to_adhesion(level))
        self.estimate = mu
        self.pub_est.publish(Float64(data=mu))
        self.pub_level.publish(Float64(data=level))
        self.pub_valid.publish(Bool(data=True))
        m = self._stamped_msg
        m.header.stamp = float_to_stamp(t)
        m.vector.x, m.vector.y, m.vector.z = mu, float(level), float(torque)
        self.pub_stamped.publish(m)
        self.published += 1
        if mu < self.low:
            self._set(WARN, f"low adhesion: {100 * mu:.1f} % (below {100 * self.low:.0f} %)")
        else:
            self._set(OK, f"adhesion {100 * mu:.1f} %")
        self._r, self._torque = r, torque

    # -- diagnostics ----------------------------------------------------------------------
    def _set(self, level: int, message: str) -> None:
        changed = level != self.level_now
        self.level_now, self.message = level, message
        if changed:
            self.report()

    def _rms_stale(self) -> bool:
        """At-limit path: the residuals (the FIS path's input) stopped while the node runs on."""
        return self._limit and time.monotonic() - self._rms_wall > self.stale_timeout

    def _watchdog(self) -> None:
        if self._limit and self._rms_stale() != self._rms_stale_reported:
            self._rms_stale_reported = not self._rms_stale_reported
            self.report()  # WARN at once: degraded input
        if time.monotonic() - self._last_input_wall > self.stale_timeout and self.level_now != STALE:
            self.level_now = STALE
            what = "wheel-speed" if self._limit else "residual"
            self.message = (
                f"no {what} input for {self.stale_timeout:g} s: the sensors or an upstream node "
                "stopped; estimate withheld"
            )
            self.pub_valid.publish(Bool(data=False))
            self.report()

    def report(self) -> None:
        values: dict[str, Any] = {
            "estimate": self.estimate if self.estimate is not None else "none",
            "published": self.published,
            "withheld": self.withheld,
            "bad_messages": self.bad_messages,
            "rejected_torque": self.rejected_torque,
            "torque_limit": self.torque_limit,
            "low_adhesion_threshold": self.low,
        }
        if hasattr(self, "_r"):
            values.update({f"r{i + 1}": x for i, x in enumerate(self._r)})
            values["torque_ratio"] = self._torque
        values["estimator"] = self.estimator
        if self._limit:
            o = self.limit_out
            if o is not None:
                values.update(
                    {
                        "lower_bound": o.lower_bound if math.isfinite(o.lower_bound) else "none",
                        "at_limit": o.at_limit,
                        "sigma": o.sigma if math.isfinite(o.sigma) else "none",
                        "withheld_because": o.reason or "-",
                    }
                )
            values.update({"bad_joint_states": self.bad_joint, "rejected_speed": self.rejected_speed})
        values.update(self.link_values())
        level, text = self.level_now, self.message
        if self.bad_messages > self._bad_reported:  # at least WARN once for the messages ignored since the last report
            level = max(level, WARN)
            text += (
                f"; ignored {self.bad_messages - self._bad_reported} malformed residual-RMS message(s) "
                f"({self._expected_row()})"
            )
            self._bad_reported = self.bad_messages
        if self._rms_stale() and level != STALE:
            level = max(level, WARN)
            text += (
                f"; degraded input: no residual input for {self.stale_timeout:g} s "
                "(the Kalman bank or residual_rms stopped): /adhesion/level not updated"
            )
        if self.rejected_torque > self._rejected_torque_reported:
            level = max(level, WARN)
            text += (
                f"; rejected input: torque: non-finite or |T| > {self.torque_limit:.6g} N m "
                f"x{self.rejected_torque - self._rejected_torque_reported}"
            )
            self._rejected_torque_reported = self.rejected_torque
        stamp = float_to_stamp(self._t_rms) if self._t_rms > -math.inf else None
        self.publish_diagnostics(
            [diagnostic_status(self.status_name(TASK), level, text, values, hardware_id=HARDWARE_ID)], stamp=stamp
        )


def main(args: list[str] | None = None) -> int:
    """Console script ``fis_estimator``."""
    return run_node(FisEstimatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
