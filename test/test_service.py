"""``ros.service.call_idempotent``: a request that gets no answer is sent again, real rclpy on a
private context (the server leaves its first request unanswered, as a lost request would be)."""

from __future__ import annotations

import threading
from typing import Any

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_srvs.srv import Trigger

from wheelrail_monitor.ros.service import call_idempotent

pytestmark = pytest.mark.ros


class Unanswered(Exception):
    """Raised by the server's callback for the requests it leaves without an answer."""


def _server(ctx: Any, drop: int) -> tuple[Any, list[int], threading.Event, threading.Thread]:
    """A Trigger server that answers from its ``drop + 1``-th request on, spun by a thread."""
    node = rclpy.create_node("service_under_test", context=ctx)
    seen: list[int] = []

    def on_call(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        seen.append(len(seen) + 1)
        if len(seen) <= drop:
            raise Unanswered
        response.success, response.message = True, f"request {len(seen)}"
        return response

    node.create_service(Trigger, "~/query", on_call)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            try:
                ex.spin_once(timeout_sec=0.02)
            except Unanswered:
                pass

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    return node, seen, stop, thread


@pytest.mark.parametrize("drop", [0, 1, 2])
def test_the_request_is_sent_again_until_one_is_answered(ros_context: Any, drop: int) -> None:
    server, seen, stop, thread = _server(ros_context, drop)
    node = rclpy.create_node("caller", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        client = node.create_client(Trigger, "/service_under_test/query")
        answer = call_idempotent(ex, client, Trigger.Request(), timeout=20, resend_after=0.3)
        assert answer is not None and answer.success
        assert answer.message == f"request {drop + 1}"
        assert seen == list(range(1, drop + 2))  # one request per 0.3 s until the answer, no more
    finally:
        stop.set()
        thread.join(timeout=5)
        node.destroy_node()
        server.destroy_node()


def test_no_service_is_none_after_the_timeout(ros_context: Any) -> None:
    node = rclpy.create_node("caller", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        client = node.create_client(Trigger, "/nobody/query")
        assert call_idempotent(ex, client, Trigger.Request(), timeout=0.5) is None
    finally:
        node.destroy_node()
