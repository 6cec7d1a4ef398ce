"""What every node of the graph shares: ``main()`` (:func:`run_node`), typed parameters, QoS,
draining subscriptions, diagnostics.

``docs/ros_interface.md`` ("Nodes", "Executor") explains the draining and the signal handling.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.type_support import check_is_valid_msg_type
from rosgraph_msgs.msg import Clock as ClockMsg

from wheelrail_monitor.errors import ConfigError, WheelrailError
from wheelrail_monitor.interface import CLOCK, DIAGNOSTICS, diagnostic_name
from wheelrail_monitor.ros.context import confine_dds_env
from wheelrail_monitor.ros.qos import qos_by_role
from wheelrail_monitor.ros.signals import StopSignals

__all__ = [
    "QOS",
    "NEWEST_ONLY",
    "stamp_to_float",
    "float_to_stamp",
    "Params",
    "set_timer_period",
    "DrainingSubscription",
    "diagnostic_status",
    "steady_clock",
    "GraphNode",
    "run_node",
    "OK",
    "WARN",
    "ERROR",
    "STALE",
    "LEVEL_NAMES",
]

#: diagnostic_msgs/DiagnosticStatus levels as ints (the message field is a byte).
OK, WARN, ERROR, STALE = (
    int.from_bytes(b, "little")
    for b in (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE)
)
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


#: QoS per role of the graph's topics: the one table of :mod:`wheelrail_monitor.ros.qos` (docs/ros_interface.md).
QOS: dict[str, QoSProfile] = qos_by_role()
#: The newest message only, best effort: for a :class:`DrainingSubscription` read when its
#: value is wanted (``/clock`` behind ``now()``, the live view's torque), not per message.
NEWEST_ONLY = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


def stamp_to_float(stamp: TimeMsg) -> float:
    """``builtin_interfaces/Time`` to seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def float_to_stamp(t: float, out: TimeMsg | None = None) -> TimeMsg:
    """Seconds to ``builtin_interfaces/Time`` (rounded to the nanosecond)."""
    ns = int(round(t * 1e9))
    msg = out if out is not None else TimeMsg()
    msg.sec, msg.nanosec = divmod(ns, 1_000_000_000)
    return msg


T = TypeVar("T")


class Params:
    """Declare parameters with descriptors and read them back typed.

    Every ``float_`` / ``int_`` / ``bool_`` / ``str_`` call declares a parameter with its
    description and range; a value out of range at start is reported as a
    :class:`~wheelrail_monitor.errors.ConfigError` naming the node and the parameter.

    A parameter declared with ``on_set`` can be changed at run time (``ros2 param set``, a
    ``rcl_interfaces/srv/SetParameters`` call): the new value is checked by the same rules as
    at start (type, finite, range, choices) in an ``add_on_set_parameters_callback`` that
    rejects a wrong one with the reason, and then handed to ``on_set``. Every other
    parameter is read-only (its value shapes the node: rates, files, filter design).
    docs/ros_interface.md ("Parameters").
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self._checks: dict[str, Callable[[Any], Any]] = {}
        self._appliers: dict[str, Callable[[Any], None]] = {}
        self._hooked = False

    def _declare(
        self,
        name: str,
        default: Any,
        descriptor: ParameterDescriptor,
        check: Callable[[Any], Any],
        on_set: Callable[[Any], None] | None,
    ) -> Any:
        descriptor.read_only = on_set is None
        try:
            p = self.node.declare_parameter(name, default, descriptor)
        except InvalidParameterValueException as exc:
            raise ConfigError(f"node '{self.node.get_name()}': parameter '{name}': {exc}") from None
        except InvalidParameterTypeException as exc:
            raise ConfigError(f"node '{self.node.get_name()}': parameter '{name}' has the wrong type: {exc}") from None
        value = check(p.value)
        if on_set is not None:
            self._checks[name] = check
            self._appliers[name] = on_set
            if not self._hooked:
                self._hooked = True
                self.node.add_on_set_parameters_callback(self._validate)
                self.node.add_post_set_parameters_callback(self._apply)
        return value

    def _validate(self, params: list[Any]) -> SetParametersResult:
        for prm in params:
            check = self._checks.get(prm.name)
            if check is None:
                continue  # not ours to judge (use_sim_time, ...); read-only ones rclpy refuses itself
            try:
                check(prm.value)
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Any]) -> None:
        for prm in params:
            apply = self._appliers.get(prm.name)
            if apply is not None:
                apply(self._checks[prm.name](prm.value))

    @property
    def settable(self) -> list[str]:
        """Names of the parameters that can be set at run time."""
        return sorted(self._checks)

    def _bad(self, name: str, value: Any, what: str) -> ConfigError:
        return ConfigError(f"node '{self.node.get_name()}': parameter '{name}' = {value!r} must be {what}")

    def float_(
        self,
        name: str,
        default: float,
        description: str,
        lo: float,
        hi: float,
        on_set: Callable[[float], None] | None = None,
    ) -> float:
        """A floating-point parameter in ``[lo, hi]`` (settable at run time if ``on_set`` is given)."""
        d = ParameterDescriptor(
            description=description,
            floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)],
        )

        def check(v: Any) -> float:
            if isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if not isinstance(v, float) or not math.isfinite(v) or not lo <= v <= hi:
                raise self._bad(name, v, f"a number in [{lo:g}, {hi:g}]")
            return v

        return float(self._declare(name, float(default), d, check, on_set))

    def int_(
        self,
        name: str,
        default: int,
        description: str,
        lo: int,
        hi: int,
        on_set: Callable[[int], None] | None = None,
    ) -> int:
        """An integer parameter in ``[lo, hi]`` (settable at run time if ``on_set`` is given)."""
        d = ParameterDescriptor(
            description=description, integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)]
        )

        def check(v: Any) -> int:
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise self._bad(name, v, f"an integer in [{lo}, {hi}]")
            return v

        return int(self._declare(name, int(default), d, check, on_set))

    def bool_(self, name: str, default: bool, description: str, on_set: Callable[[bool], None] | None = None) -> bool:
        """A boolean parameter (settable at run time if ``on_set`` is given)."""

        def check(v: Any) -> bool:
            if not isinstance(v, bool):
                raise self._bad(name, v, "true or false")
            return v

        return bool(self._declare(name, bool(default), ParameterDescriptor(description=description), check, on_set))

    def str_(
        self,
        name: str,
        default: str,
        description: str,
        choices: Sequence[str] | None = None,
        on_set: Callable[[str], None] | None = None,
    ) -> str:
        """A string parameter, optionally one of ``choices`` (settable at run time if ``on_set`` is given)."""
        extra = f" (one of: {', '.join(choices)})" if choices else ""

        def check(v: Any) -> str:
            if not isinstance(v, str) or (choices is not None and v not in choices):
                raise self._bad(name, v, f"a string{extra}")
            return v

        d = ParameterDescriptor(description=description + extra)
        return str(self._declare(name, str(default), d, check, on_set))

    def str_list(self, name: str, default: Sequence[str], description: str) -> list[str]:
        """A (read-only) string-array parameter."""

        def check(v: Any) -> list[str]:
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise self._bad(name, v, "a list of strings")
            return list(v)

        return list(self._declare(name, list(default), ParameterDescriptor(description=description), check, None))


def set_timer_period(timer: Any, period: float) -> None:
    """Change a timer's period [s] (a settable ``*_period`` parameter); the next call is one new period away."""
    timer.timer_period_ns = int(round(period * 1e9))
    timer.reset()


class DrainingSubscription:
    """A subscription whose queue is emptied by a timer instead of one wake-up per message.

    The subscription belongs to the owner node itself (``ros2 node info`` lists it there, the
    owner's remapping rules resolve its topic, ``-r __node:=x`` renames nothing else) but is not
    registered with the node's executor: it is made at the rcl level and never handed to a
    callback group, so no message wakes the process; :meth:`drain` takes what is queued.
    (It replaces the hidden ``<node>_io`` companion nodes of before, which gave a process two
    nodes of the same name.)

    Parameters
    ----------
    owner : Node
        The node that holds the subscription and whose timer drains the queue.
    msg_type : type
        Message class.
    topic : str
        Topic name (remapping rules of the process apply as for any subscription).
    qos : QoSProfile
        Subscription QoS; its depth must cover a poll period plus stalls.
    callback : callable(msg)
        Called for every message, in arrival order.
    poll_period : float or None
        Seconds between two drains; ``None``: no timer, the owner calls :meth:`drain` (to drain
        several queues in a fixed order).
    on_bad : callable(data, error), optional
        Called, instead of ``callback``, for a message whose payload is not a ``msg_type`` (a
        replayed bag with a wrong payload): ``data`` its bytes, ``error`` the deserialisation
        error. Given, messages are taken serialised and deserialised here (about 10 us more per
        message); without it the middleware drops such a message unseen.
    parse : callable(data) -> object, optional
        With ``on_bad``: turns the serialised bytes into what ``callback`` gets, instead of a
        deserialised message (e.g. :func:`wheelrail_monitor.ros.cdr.imu_fields`: no Python
        message per sample); raises ``ValueError`` for a payload it cannot read (``on_bad``).
    with_info : bool, keyword-only
        Call ``callback(msg, info)`` with the rmw message info (a dict: ``source_timestamp``, the
        publisher's send time [ns], ...), as rclpy does for a subscription callback of two arguments.
    """

    def __init__(
        self,
        owner: Node,
        msg_type: type,
        topic: str,
        qos: QoSProfile,
        callback: Callable[..., None],
        poll_period: float | None,
        on_bad: Callable[[bytes, Exception], None] | None = None,
        parse: Callable[[bytes], Any] | None = None,
        *,
        with_info: bool = False,
    ) -> None:
        check_is_valid_msg_type(msg_type)
        try:
            with owner.handle:
                self._sub = _rclpy.Subscription(owner.handle, msg_type, topic, qos.get_c_qos_profile())
        except ValueError as exc:  # an invalid topic name, as Node.create_subscription reports it
            raise ConfigError(f"node '{owner.get_name()}': topic {topic!r}: {exc}") from None
        self._type = msg_type
        self._callback = callback
        self._with_info = with_info
        self._on_bad = on_bad
        self._parse = parse
        self.taken = 0
        self.topic_name = str(self._sub.get_topic_name())
        self._timer = (
            owner.create_timer(poll_period, self.drain, clock=steady_clock()) if poll_period is not None else None
        )

    def drain(self) -> int:
        """Take and handle every queued message; returns how many."""
        n = 0
        take = self._sub.take_message
        on_bad = self._on_bad
        parse = self._parse
        while True:
            r = take(self._type, on_bad is not None)  # serialised when bad payloads are to be seen
            if r is None:
                break
            n += 1
            if on_bad is None:
                if self._with_info:
                    self._callback(r[0], r[1])
                else:
                    self._callback(r[0])
                continue
            try:
                msg = parse(r[0]) if parse is not None else deserialize_message(r[0], self._type)
            except (RuntimeError, ValueError) as exc:  # rclpy's RMWError "failed to deserialize"; parse's
                on_bad(r[0], exc)
                continue
            if self._with_info:
                self._callback(msg, r[1])
            else:
                self._callback(msg)
        self.taken += n
        return n

    def get_publisher_count(self) -> int:
        """Publishers matched with this subscription (as ``Subscription.get_publisher_count``)."""
        return int(self._sub.get_publisher_count())

    def destroy(self) -> None:
        """Destroy the subscription (before its node)."""
        if self._timer is not None:
            self._timer.cancel()
        self._sub.destroy_when_not_in_use()


def steady_clock() -> Any:
    """A steady (monotonic wall) clock for timers that must run whatever the ROS time does."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def diagnostic_status(
    name: str, level: int, message: str, values: dict[str, Any], hardware_id: str = ""
) -> DiagnosticStatus:
    """A ``diagnostic_msgs/DiagnosticStatus`` with key/value pairs (values formatted as text)."""
    st = DiagnosticStatus()
    st.level = bytes([level])
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else str(v))) for k, v in values.items()]
    return st


class GraphNode(Node):
    """Base class of the graph's nodes: typed parameters, diagnostics publisher, ``finished`` flag."""

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.params = Params(self)
        self.finished = False
        self.exit_code = 0
        self._diag_pub: Any = None
        self._drains: list[DrainingSubscription] = []
        self._clock_drain: DrainingSubscription | None = None
        self._lazy_sim_time()
        self._links: list[tuple[str, Any]] = []
        self._link_counts: dict[str, int] | None = None

    def watch_links(self, *, inputs: Sequence[Any], outputs: Sequence[Any], period: float = 0.1) -> None:
        """Report the matched endpoints of the node's pipeline topics on ``/diagnostics``.

        A subscriber seen on the ROS graph is not yet matched with a publisher: until the DDS
        endpoints of both are matched, every message between them is lost (with Fast DDS a
        missed discovery message delays the match by seconds). So each estimation node states
        its matches: the values ``matched publishers <topic>`` (per input subscription) and
        ``matched subscriptions <topic>`` (per output publisher) of :meth:`link_values` join its
        diagnostics, and a ``period`` timer (steady clock) publishes the diagnostics at once
        when a count changes. ``run`` starts the scenario, or the replay, only when every
        link is matched (``run_cmd.link_expectations``).

        Parameters
        ----------
        inputs : sequence of Subscription or DrainingSubscription
        outputs : sequence of Publisher
        period : float
            Seconds between two looks at the counts.
        """
        self._links = [(f"matched publishers {e.topic_name}", e) for e in inputs] + [
            (f"matched subscriptions {e.topic_name}", e) for e in outputs
        ]
        self.create_timer(period, self._look_at_links, clock=steady_clock())

    def link_values(self) -> dict[str, int]:
        """The matched-endpoint counts of :meth:`watch_links`, by diagnostic key."""
        return {
            key: int(e.get_publisher_count() if key.startswith("matched publishers") else e.get_subscription_count())
            for key, e in self._links
        }

    def _look_at_links(self) -> None:
        counts = self.link_values()
        if counts != self._link_counts:
            self._link_counts = counts
            self.report()

    def report(self) -> None:
        """Publish this node's diagnostics now (the estimation nodes override it)."""

    def setter(self, attr: str) -> Callable[[Any], None]:
        """An ``on_set`` of :class:`Params` that stores a new value in attribute ``attr``."""
        return lambda v: setattr(self, attr, v)

    def period_setter(self, attr: str, timer_attr: str) -> Callable[[float], None]:
        """An ``on_set`` that stores a new period [s] in ``attr`` and applies it to the timer in
        attribute ``timer_attr`` (:func:`set_timer_period`)."""

        def apply(v: float) -> None:
            setattr(self, attr, v)
            timer = getattr(self, timer_attr, None)
            if timer is not None:
                set_timer_period(timer, v)

        return apply

    def declare_diagnostics_period(self) -> float:
        """Declare ``diagnostics_period`` (seconds between the node's ``/diagnostics``, 0.1-60,
        default 1, settable at run time: applied to the timer in ``_diag_timer``); returns it."""
        period: float = self.params.float_(
            "diagnostics_period",
            1.0,
            "seconds between diagnostics",
            0.1,
            60.0,
            on_set=self.period_setter("diag_period", "_diag_timer"),
        )
        return period

    def status_name(self, task: str) -> str:
        """The diagnostic status name of one of this node's tasks, ``"<node name>: <task>"``
        (the node's name as it runs: a ``-r __node:=x`` rename shows)."""
        return diagnostic_name(self.get_name(), task)

    def draining(
        self,
        msg_type: type,
        topic: str,
        qos: QoSProfile,
        callback: Callable[..., None],
        poll_period: float | None,
        on_bad: Callable[[bytes, Exception], None] | None = None,
        parse: Callable[[bytes], Any] | None = None,
        *,
        with_info: bool = False,
    ) -> DrainingSubscription:
        """Create a :class:`DrainingSubscription` owned by this node."""
        d = DrainingSubscription(self, msg_type, topic, qos, callback, poll_period, on_bad, parse, with_info=with_info)
        self._drains.append(d)
        return d

    def _lazy_sim_time(self) -> None:
        """With ``use_sim_time``, read ``/clock`` when the time is asked for, not per message.

        rclpy's TimeSource subscribes to ``/clock`` (100 Hz from the simulator) with a callback:
        one executor wake-up per clock message in every node, about 1.5 % of a core each, for a
        time the nodes only read to stamp their diagnostics (their timers run on the steady
        clock, their estimates on data stamps). So that subscription is replaced by a drained
        one (depth 1) that :meth:`now` empties first, handing the newest ``/clock`` to the same
        TimeSource callback: the same time, no wake-ups. If rclpy's internals are not as
        expected, its own subscription stays (correct, only dearer). A later ``ros2 param set
        use_sim_time`` is rclpy's again.
        """
        ts = getattr(self, "_time_source", None)
        sub = getattr(ts, "_clock_sub", None)
        if ts is None or sub is None or not ts.ros_time_is_active:
            return
        self._clock_drain = DrainingSubscription(
            self,
            ClockMsg,
            CLOCK,
            NEWEST_ONLY,
            ts.clock_callback,
            None,
        )
        self.destroy_subscription(sub)
        ts._clock_sub = None

    def now(self) -> Any:
        """The node's ROS time now (simulated time with ``use_sim_time``, the newest ``/clock``)."""
        if self._clock_drain is not None:
            self._clock_drain.drain()
        return self.get_clock().now()

    def publish_diagnostics(self, statuses: list[DiagnosticStatus], stamp: TimeMsg | None = None) -> None:
        """Publish on ``/diagnostics`` (created on first use), stamped ``stamp`` or :meth:`now`."""
        if self._diag_pub is None:
            self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, QOS["diagnostics"])
        arr = DiagnosticArray()
        arr.header.stamp = stamp if stamp is not None else self.now().to_msg()
        arr.status = statuses
        self._diag_pub.publish(arr)

    def destroy_node(self) -> None:
        for d in self._drains:
            d.destroy()
        self._drains.clear()
        if self._clock_drain is not None:
            self._clock_drain.destroy()
            self._clock_drain = None
        super().destroy_node()


#: Environment variable choosing the executor of the graph's processes (:func:`make_executor`).
EXECUTOR_ENV = "WHEELRAIL_EXECUTOR"
EXECUTORS = ("events", "single")


def executor_kind() -> str:
    """``events`` (the default) or ``single``, from ``$WHEELRAIL_EXECUTOR``."""
    kind = os.environ.get(EXECUTOR_ENV, "").strip().lower() or "events"
    if kind not in EXECUTORS:
        raise ConfigError(f"{EXECUTOR_ENV}={kind!r}: want one of {', '.join(EXECUTORS)}")
    return kind


def make_executor(context: Any) -> Any:
    """The executor every process of the graph spins its nodes on.

    ``rclpy.experimental.EventsExecutor`` (Jazzy; C++, driven by the middleware's
    new-message, timer and event callbacks) unless ``WHEELRAIL_EXECUTOR=single`` asks for
    rclpy's ``SingleThreadedExecutor``, which rebuilds a wait set at every wake-up. Measured
    side by side (``bench/bench_graph.py --executor events|single``, docs/bench_graph.md): the
    events executor costs about 40 % less CPU per message in every node and is what brings the
    200 Hz IMU-to-estimate latency p99 under 10 ms. Both give the same estimates (the nodes work
    from stamps); only ``spin_once(timeout_sec=...)``, ``spin_until_future_complete``,
    ``add_node``/``remove_node`` and ``shutdown`` are used, which both provide.
    """
    if executor_kind() == "events":
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def spin_nodes(nodes: Sequence[Node], *, stop_when: Callable[[], bool] | None = None) -> int:
    """Spin nodes on one executor (:func:`make_executor`) until shutdown or ``stop_when()``."""
    ex = make_executor(nodes[0].context)
    for n in nodes:
        ex.add_node(n)
    try:
        while rclpy.ok(context=nodes[0].context):
            # Spin for 0.1 s at a time, not one callback per call: the events executor then
            # dispatches in its C++ loop, about 30 us per callback instead of 90 us with a
            # spin_once per callback (docs/bench_graph.md); stop_when is looked at every 0.1 s.
            # A new future each time: a spin adds a done-callback to the one it waits for.
            ex.spin_until_future_complete(Future(), timeout_sec=0.1)
            if stop_when is not None and stop_when():
                break
    finally:
        for n in nodes:
            ex.remove_node(n)
        ex.shutdown(timeout_sec=1.0)
    return max((getattr(n, "exit_code", 0) for n in nodes), default=0)


def run_node(factory: Callable[[], GraphNode], args: Sequence[str] | None = None) -> int:
    """The Jazzy ``main()`` shape for one node: init, spin, clean shutdown, exit status.

    Configuration errors become one logged line and exit status 2 (no traceback). The node
    ends when it sets ``finished`` (the simulator at the end of its scenario), on Ctrl-C or
    SIGTERM, or on an external shutdown.
    """
    confine_dds_env()
    # Our own SIGINT/SIGTERM handling, not rclpy's: rclpy's handler shuts the context down at
    # once, from the signal, so a callback that is running (or that the executor dispatches
    # before it notices) publishes on an invalid context and the node dies with an RCLError
    # traceback, exit 1 (seen on both executors). Ours sets a flag; the spin loop (0.1 s
    # timeout) sees it and ends; then the node is destroyed and the context shut down in order.
    # A second signal interrupts the spinning at once; once the node is being destroyed, further
    # signals are only noted (StopSignals.closing) and ignored at exit, so that teardown never ends
    # in a KeyboardInterrupt traceback (a double Ctrl-C, the supervisor's SIGTERM after SIGINT).
    rclpy.init(args=list(sys.argv if args is None else args), signal_handler_options=SignalHandlerOptions.NO)
    node: GraphNode | None = None
    code = 0
    with StopSignals(ignore_after=True) as stop:
        try:
            node = factory()
            code = spin_nodes([node], stop_when=lambda: stop.requested or (node is not None and node.finished))
        except (KeyboardInterrupt, ExternalShutdownException):
            code = 0
        except WheelrailError as exc:
            sys.stderr.write(f"error: {exc}\n")
            code = 2
        finally:
            stop.closing()
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    return code
