"""Calling a service whose request may be lost while discovery still matches its endpoints.

``Client.wait_for_service`` returns once the server is *seen* on the ROS graph, which is not
the same as the client's request writer and the server's response writer being *matched*
with their readers: a request sent before the match is lost to the server, a response sent
before it is dropped by the server after a short wait (rmw_fastrtps), and the future never
completes. A missed Fast DDS discovery message delays a match by about 3 s (seen in CI on a
loaded machine: a ``~/is_paused`` call that waited 10 s for nothing; ``docs/ros_interface.md``,
"Seen is not matched").
For a service that may be called twice (a query, a "start" that is already started), sending
the request again until one answer comes is the cure.
"""

from __future__ import annotations

import time
from typing import Any

__all__ = ["RESEND_AFTER", "call_idempotent"]

#: Seconds without an answer after which the request is sent again (a matched service answers in
#: milliseconds; a delayed match takes about 3 s).
RESEND_AFTER = 1.0


def call_idempotent(
    executor: Any, client: Any, request: Any, *, timeout: float, resend_after: float = RESEND_AFTER
) -> Any | None:
    """Call a service that may safely be called more than once; re-send until answered.

    Parameters
    ----------
    executor : rclpy executor
        Spun here (``spin_once``) until an answer comes; it must hold the client's node and not
        be spun by another thread.
    client : rclpy.client.Client
        The service's client. The request goes out once the service is seen on the graph.
    request : service request
        Sent as is, every ``resend_after`` seconds without an answer.
    timeout : float, keyword-only
        Wall seconds in all [s].
    resend_after : float, keyword-only
        Wall seconds to wait for an answer before the request is sent again [s].

    Returns
    -------
    service response or None
        The first answer to any of the requests; ``None`` if none came within ``timeout``
        (the service never appeared, or never answered).
    """
    end = time.monotonic() + timeout
    pending: list[Any] = []
    sent_at = -float("inf")
    try:
        while time.monotonic() < end:
            for fut in pending:
                if fut.done():
                    return fut.result()
            now = time.monotonic()
            if now - sent_at >= resend_after and client.service_is_ready():
                pending.append(client.call_async(request))
                sent_at = now
            executor.spin_once(timeout_sec=0.02)
        return None
    finally:
        for fut in pending:
            if not fut.done():
                client.remove_pending_request(fut)
