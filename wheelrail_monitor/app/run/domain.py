"""Is ``run`` alone on its ``ROS_DOMAIN_ID``? Two graphs on one domain mix their data silently.

Before anything starts, :class:`DomainProbe` looks at the domain for about a second of
discovery and refuses when another graph of ours (or anyone publishing on the graph's topics) is
there; while the run goes on, :class:`ForeignWatch` notices a publisher that is not ours on one
of our topics (a foreign node name, or more publishers than the graph has) and the run ends
with an ERROR naming the remedy. ``docs/failure.md`` ("Two graphs on one domain").
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack

import rclpy
from rclpy.node import Node

from wheelrail_monitor.app.run.plan import REPLAY_TOPICS
from wheelrail_monitor.app.run.view import VIEW_NODE
from wheelrail_monitor.bag.cli import PLAYER_NODE
from wheelrail_monitor.errors import ConfigError, GraphError
from wheelrail_monitor.interface import (
    CLOCK,
    NODES,
    TOPICS,
)
from wheelrail_monitor.ros.context import private_context

__all__ = [
    "REMEDY",
    "DISCOVERY_WAIT",
    "DISCOVERY_WAIT_ENV",
    "discovery_wait",
    "GRAPH_NODE_NAMES",
    "PROBE_NODE",
    "UNKNOWN_NODE",
    "publisher_of",
    "graph_on_domain",
    "check_domain_free",
    "DomainProbe",
    "foreign_publishers",
    "ForeignWatch",
    "ForeignPublisher",
]

#: What the user can do about a second graph.
REMEDY = "stop it or set another ROS_DOMAIN_ID"
#: Wall seconds of discovery :class:`DomainProbe` gives the domain (from joining it; the time
#: ``run`` spends checking its nodes counts). A running graph is seen after 0.1-0.5 s in most
#: joins, but after 1.3-2.1 s in 4 of 30 measured here (Fast DDS's later announcements: a lost
#: first exchange), which the former 1.5 s missed: the second graph then started, published for
#: a moment beside the first and was ended by the mid-run watch (exit 1). 3 s covers the
#: measured tail with margin.
DISCOVERY_WAIT = 3.0
#: Environment variable overriding :data:`DISCOVERY_WAIT` [s] (0-60): a CI or a test suite whose
#: every graph has a domain of its own may shorten it; the default is what a shared domain needs.
DISCOVERY_WAIT_ENV = "WHEELRAIL_DISCOVERY_WAIT"


def discovery_wait() -> float:
    """The discovery wait [s]: ``$WHEELRAIL_DISCOVERY_WAIT`` if set, else :data:`DISCOVERY_WAIT`.

    Raises
    ------
    ConfigError
        The variable is not a number in 0..60.
    """
    text = os.environ.get(DISCOVERY_WAIT_ENV, "").strip()
    if not text:
        return DISCOVERY_WAIT
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= 60.0:
        raise ConfigError(f"{DISCOVERY_WAIT_ENV}={text!r}: want a number of seconds in 0..60")
    return value


#: Seconds :class:`DomainProbe` looks on once it has seen something (the node names of
#: endpoints come a moment after the endpoints).
_SETTLE = 0.3
#: ... and at most, waiting for the names of endpoints not yet named.
_SETTLE_MAX = 3.0
#: The node :class:`DomainProbe` looks with (no endpoints: another run's probe is harmless).
PROBE_NODE = "wheelrail_monitor_probe"
#: The supervisor's node is named ``_wheelrail_supervisor_<pid>``.
_SUPERVISOR_PREFIX = "_wheelrail_supervisor_"
#: Names of the nodes of a graph of ours: the nodes (one per process: their drained
#: subscriptions are their own, ros.node.DrainingSubscription), the live view and the bag player
#: of ``--replay`` (the supervisor's comes by prefix). Not the recorder: a ``record`` of
#: someone's graph only listens.
GRAPH_NODE_NAMES: frozenset[str] = frozenset([*NODES, VIEW_NODE, PLAYER_NODE])

#: The one node that publishes each topic of the graph (``run`` without ``--replay``).
_PUBLISHERS: dict[str, str] = {t.name: t.by for t in TOPICS.values() if t.by}
#: What the bag player publishes in ``--replay`` (instead of the simulator and the controller).
_PLAYED = (*REPLAY_TOPICS, CLOCK)


def publisher_of(*, replay: bool) -> dict[str, str]:
    """Topic -> the name of the one node of the graph that publishes it.

    Every topic of the graph but ``/diagnostics`` (anyone may publish there). In ``--replay``
    the player publishes the played topics (and no one the simulator's others).
    """
    if not replay:
        return dict(_PUBLISHERS)
    pubs = {t: n for t, n in _PUBLISHERS.items() if n not in ("wheelset_sim", "traction_pi")}
    pubs.update({t: PLAYER_NODE for t in _PLAYED})
    return pubs


#: The name rmw gives an endpoint whose node is not discovered yet (it comes a moment later).
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


def _full_name(name: str, namespace: str) -> str:
    if name == UNKNOWN_NODE:
        return UNKNOWN_NODE
    return name if namespace in ("", "/") else f"{namespace.rstrip('/')}/{name}"


_UNNAMED = "a node not yet named"


def _shown(name: str) -> str:
    return _UNNAMED if name == UNKNOWN_NODE else f"'{name}'"


def _publishers(node: Node, topics: Sequence[str]) -> dict[str, list[str]]:
    """Topic -> the (full) node names of its publishers, as ``node`` sees the graph now."""
    return {
        t: [_full_name(i.node_name, i.node_namespace) for i in node.get_publishers_info_by_topic(t)] for t in topics
    }


def graph_on_domain(node: Node) -> tuple[list[str], list[str]]:
    """What of a graph is on the domain, as ``node`` sees it now.

    Returns
    -------
    (list of str, list of str)
        The names of the nodes of a graph of ours (:data:`GRAPH_NODE_NAMES`, the supervisor);
        and ``"'node' on /topic"`` for every publisher on a topic of the graph (``node``'s own
        endpoints are not counted).
    """
    me = _full_name(node.get_name(), node.get_namespace())
    names = sorted(
        {
            _full_name(n, ns)
            for n, ns in node.get_node_names_and_namespaces()
            if ns in ("", "/") and (n in GRAPH_NODE_NAMES or n.startswith(_SUPERVISOR_PREFIX))
        }
    )
    seen = _publishers(node, list(_PUBLISHERS))
    pubs = [f"{_shown(n)} on {t}" for t, ns in seen.items() for n in sorted(ns) if n != me]
    return names, pubs


class DomainProbe:
    """A look at the domain before ``run`` starts anything on it (a context manager).

    Entering joins the domain with a node of no endpoints (:data:`PROBE_NODE`); discovery goes
    on in the background while ``run`` checks its nodes' parameters (on a context that takes no
    part in discovery, :func:`~wheelrail_monitor.app.run.single.validate_nodes`); then
    :meth:`check` looks, up to ``wait`` wall seconds after entering, for the nodes of a graph of
    ours and for publishers on the graph's topics (:func:`graph_on_domain`). Listeners (an
    ``echo``, a ``record``) are welcome.
    """

    def __init__(self, domain_id: int, *, wait: float | None = None) -> None:
        self.domain_id = domain_id
        self.wait = discovery_wait() if wait is None else wait
        self._stack = ExitStack()
        self._node: Node | None = None
        self._t0 = 0.0

    def __enter__(self) -> DomainProbe:
        # The first context of a process configures rcl logging for all that follow: WARN, as
        # the parameter check's (validate_nodes) would (its nodes' INFO lines would precede a
        # one-line error message).
        args = ["run", "--ros-args", "--log-level", "warn"]
        ctx = self._stack.enter_context(private_context(self.domain_id, args=args))
        node = rclpy.create_node(f"{PROBE_NODE}_{os.getpid()}", context=ctx, start_parameter_services=False)
        self._stack.callback(node.destroy_node)
        self._node = node
        self._t0 = time.monotonic()
        return self

    def __exit__(self, *exc: object) -> None:
        self._node = None
        self._stack.close()

    def check(self) -> None:
        """Wait out the discovery time, then refuse a domain that is not free.

        Raises
        ------
        GraphError
            One line: what is there and the remedy (:data:`REMEDY`).
        """
        assert self._node is not None, "DomainProbe.check outside its with block"
        end = self._t0 + self.wait
        seen_at: float | None = None
        while True:
            names, pubs = graph_on_domain(self._node)
            now = time.monotonic()
            if (names or pubs) and seen_at is None:
                seen_at = now  # something is there: a moment more, for the names to arrive
            if seen_at is None:
                if now >= end:
                    break
            elif now - seen_at >= _SETTLE_MAX or (
                now - seen_at >= _SETTLE and not any(p.startswith(_UNNAMED) for p in pubs)
            ):
                break
            time.sleep(0.05)
        d = self.domain_id
        if names:
            shown = ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")
            raise GraphError(f"another wheelrail graph is running on ROS_DOMAIN_ID={d} (nodes {shown}); {REMEDY}")
        if pubs:
            shown = ", ".join(pubs[:4]) + (f" and {len(pubs) - 4} more" if len(pubs) > 4 else "")
            raise GraphError(f"another graph publishes on this graph's topics on ROS_DOMAIN_ID={d} ({shown}); {REMEDY}")


def check_domain_free(domain_id: int, *, wait: float | None = None) -> None:
    """Refuse to start a graph on a domain where one is running already (:class:`DomainProbe`).

    Raises
    ------
    GraphError
        One line: what is there and the remedy (:data:`REMEDY`).
    """
    with DomainProbe(domain_id, wait=wait) as probe:
        probe.check()


def foreign_publishers(
    seen: Mapping[str, Sequence[str]], expected: Mapping[str, str], restarts: Callable[[str], int]
) -> list[str]:
    """The publishers in ``seen`` that are not the graph's own, one phrase each.

    Parameters
    ----------
    seen : mapping
        Topic -> the node names of its publishers (several may share one name).
    expected : mapping
        Topic -> the name of the graph's node that publishes it (:func:`publisher_of`).
    restarts : callable(name) -> int
        How often that node was restarted: a killed node's endpoints may stay on the graph a
        while beside those of its successor (same name), so ``1 + restarts`` publishers of
        the expected name are allowed.

    Returns
    -------
    list of str
        ``"'intruder' on /wheelset/imu"`` for a publisher of another name; ``"2 publishers
        named 'wheelset_sim' on /wheelset/imu (this graph has 1)"`` for too many of ours.
    """
    found = []
    for topic, names in seen.items():
        own = expected.get(topic)
        if own is None:
            continue
        # an endpoint not yet named is left for the next look (ours too appear so at first)
        for name in sorted(set(names) - {own, UNKNOWN_NODE}):
            found.append(f"'{name}' on {topic}")
        n_own = sum(1 for n in names if n == own)
        allowed = 1 + restarts(own)
        if n_own > allowed:
            found.append(f"{n_own} publishers named '{own}' on {topic} (this graph has {allowed})")
    return found


class ForeignPublisher(GraphError):
    """A publisher that is not the graph's own appeared on one of its topics (:class:`ForeignWatch`)."""


class ForeignWatch:
    """Looks (at most every ``every`` s) for a publisher on the graph's topics that is not ours.

    Parameters
    ----------
    node : rclpy.node.Node
        The live view's node (it only reads the graph: no callbacks, nothing to spin).
    domain_id : int
        For the message.
    replay : bool
        ``--replay`` (the player publishes the played topics).
    restarts : callable(name) -> int, optional
        Restarts done of each node (the supervisor's); none by default.
    every : float
        Wall seconds between two looks.
    """

    def __init__(
        self,
        node: Node,
        domain_id: int,
        *,
        replay: bool,
        restarts: Callable[[str], int] | None = None,
        every: float = 0.5,
    ) -> None:
        self.node = node
        self.domain_id = domain_id
        self.expected = publisher_of(replay=replay)
        self.restarts = restarts or (lambda _name: 0)
        self.every = every
        self._next = 0.0
        #: The message of what was found, once found.
        self.found: str | None = None

    def check(self) -> str | None:
        """The one-line ERROR message once a foreign publisher is seen (then always), else None."""
        if self.found is not None:
            return self.found
        now = time.monotonic()
        if now < self._next:
            return None
        self._next = now + self.every
        phrases = foreign_publishers(_publishers(self.node, list(self.expected)), self.expected, self.restarts)
        if phrases:
            shown = ", ".join(phrases[:3]) + (f" and {len(phrases) - 3} more" if len(phrases) > 3 else "")
            self.found = (
                f"a foreign publisher appeared on this graph's topics on ROS_DOMAIN_ID={self.domain_id} "
                f"({shown}); the estimates would mix two graphs' data: {REMEDY}"
            )
        return self.found

    def ensure_alone(self) -> None:
        """Raise :class:`ForeignPublisher` (the message of :meth:`check`) once one is seen."""
        if self.check() is not None:
            raise ForeignPublisher(self.found)

    def guard(self, missing: Callable[[], Sequence[str]]) -> Callable[[], Sequence[str]]:
        """``missing`` for :func:`~wheelrail_monitor.app.run.view.spin_until` that also looks
        for a foreign publisher while the graph is being waited for (:meth:`ensure_alone`)."""

        def guarded() -> Sequence[str]:
            self.ensure_alone()
            return missing()

        return guarded
