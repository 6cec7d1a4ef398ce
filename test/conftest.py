"""Shared test fixtures.

Every process the tests start keeps DDS on this host: the variable is forced here, before any
test module imports rclpy, and each test that touches ROS gets its own ``ROS_DOMAIN_ID``
(:func:`ros_domain`), so concurrent graphs never see each other; :func:`ros_context` gives it a
private rclpy context on that domain.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from contextlib import ExitStack
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from rclpy.context import Context

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)

# Domain ids 100..199 are kept for the tests (0 is the default a user's own graph is on);
# the base is offset by the pytest process id so two test runs on one host do not collide.
_BASE = 100 + (os.getpid() % 10) * 10
_ids = itertools.count()


def next_domain_id() -> int:
    """A domain id not used before by this test session."""
    return 100 + (_BASE - 100 + next(_ids)) % 100


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """Set a test-specific ``ROS_DOMAIN_ID`` (and LOCALHOST discovery) for this test.

    Every test has a domain of its own, so a ``run`` it starts gives discovery 0.5 s instead of
    the 3 s a shared domain needs (``WHEELRAIL_DISCOVERY_WAIT``); the tests of the refusal of a
    second graph delete the variable and use the default.
    """
    dom = next_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(dom))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("WHEELRAIL_DISCOVERY_WAIT", "0.5")
    yield dom


@pytest.fixture
def ros_context(ros_domain: int) -> Iterator[Context]:
    """A private, initialised rclpy context on this test's domain (shut down after the test)."""
    # imported here: the ROS-free tests never load rclpy
    from wheelrail_monitor.ros.context import private_context

    with private_context(ros_domain) as ctx:
        yield ctx


@pytest.fixture
def rig(ros_domain: int) -> Iterator[Any]:
    """``rig(params=None)`` makes a :class:`noderig.Rig` on this test's domain; all are closed after."""
    from noderig import Rig  # rclpy only for the tests that use it

    with ExitStack() as stack:
        yield lambda params=None: Rig(stack, ros_domain, params)
