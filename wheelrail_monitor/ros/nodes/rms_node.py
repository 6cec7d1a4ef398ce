"""``residual_rms``: residuals to windowed, normalised RMS (eq. 4), a thin node over
:mod:`~wheelrail_monitor.estimator.window`.

Topics and diagnostics: :class:`ResidualRmsNode`; the window in ``docs/estimator.md``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from wheelrail_monitor.estimator.window import SlidingRms, normalise
from wheelrail_monitor.interface import DIAGNOSTIC_TASKS, RESIDUAL_RMS, RESIDUALS
from wheelrail_monitor.ros.node import OK, QOS, WARN, GraphNode, diagnostic_status, run_node, steady_clock

__all__ = ["ResidualRmsNode", "main"]

NAME = "residual_rms"
#: The task of the node's diagnostic status (``"residual_rms: window"``).
TASK = DIAGNOSTIC_TASKS[NAME]


class ResidualRmsNode(GraphNode):
    """The residual-window node.

    Subscribes ``/estimator/residuals`` (``std_msgs/Float64MultiArray`` rows ``[t, E_1..E_n]``,
    reliable). Publishes ``/estimator/residual_rms`` (``std_msgs/Float64MultiArray``, reliable)
    every ``decimation`` residual samples: ``[t, r_1, ..., r_n, full]`` with ``t`` the stamp of the
    last IMU sample in the window [s], ``r_i = RMS_i / sqrt(sum_j RMS_j^2)`` and ``full`` 1.0 once a
    whole window has been seen since the start or the last reset, else 0.0.

    A row whose stamp is more than ``gap_reset`` seconds after the previous one empties the
    window first (the filters have been reset by ``kalman_bank`` for the same reason).

    ``/diagnostics`` (status ``residual_rms: window``, ``hardware_id`` ``wheelset``) every ``diagnostics_period``
    and when a link count changes: OK, or WARN after malformed residual messages; values
    ``published``, ``bad_messages``, ``window_full`` and the matched endpoints
    (:meth:`GraphNode.watch_links`). ``gap_reset`` and ``diagnostics_period`` are settable at
    run time (``ros2 param set``); the others are read-only.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NAME, **kwargs)
        P = self.params
        rate = P.float_("rate", 200.0, "IMU sampling rate [Hz]", 10.0, 2000.0)
        window = P.float_("window", 1.0, "RMS window dT [s] (eq. 4)", 0.01, 60.0)
        self.decimation = P.int_("decimation", 10, "residual samples per output (rate / decimation Hz)", 1, 10000)
        self.n = P.int_("filters", 4, "number of filters in the bank", 2, 16)
        self.gap_reset = P.float_(
            "gap_reset",
            0.1,
            "a gap longer than this empties the window [s]",
            0.0,
            60.0,
            on_set=self.setter("gap_reset"),
        )
        self.rms = SlidingRms(self.n, max(1, round(window * rate)))
        self.pub = self.create_publisher(Float64MultiArray, RESIDUAL_RMS, QOS["internal"])
        self.sub = self.create_subscription(Float64MultiArray, RESIDUALS, self._on_rows, QOS["internal"])
        self._k = 0
        self._t_last = -math.inf
        self._row = np.zeros(self.n)
        self._out = Float64MultiArray()
        self._out.layout.dim = [
            MultiArrayDimension(
                label="t," + ",".join(f"r{i + 1}" for i in range(self.n)) + ",full", size=self.n + 2, stride=self.n + 2
            )
        ]
        self.bad_messages = 0
        self._bad_reported = 0
        self.published = 0
        self.diag_period = self.declare_diagnostics_period()
        self._diag_timer = self.create_timer(self.diag_period, self.report, clock=steady_clock())
        self.watch_links(inputs=[self.sub], outputs=[self.pub])

    def _on_rows(self, msg: Float64MultiArray) -> None:
        data = np.asarray(msg.data, dtype=float)
        w = self.n + 1
        if data.size % w or not np.all(np.isfinite(data)):
            self.bad_messages += 1
            self.get_logger().warning(
                f"ignoring a residual message of {data.size} values (expected rows of {w}, finite)",
                throttle_duration_sec=5.0,
            )
            return
        for row in data.reshape(-1, w):
            t = float(row[0])
            if self.gap_reset > 0 and self._t_last > -math.inf and t - self._t_last > self.gap_reset:
                self.rms.reset()
            self._t_last = t
            self._row[:] = row[1:]
            rms = self.rms.push(self._row)
            self._k += 1
            if self._k % self.decimation == 0:
                r = normalise(rms)
                self._out.data = [t, *r.tolist(), 1.0 if self.rms.full else 0.0]
                self.pub.publish(self._out)
                self.published += 1

    def report(self) -> None:
        """``/diagnostics``: OK, or WARN after malformed residual messages; counts and links."""
        values: dict[str, Any] = {
            "published": self.published,
            "bad_messages": self.bad_messages,
            "window_full": self.rms.full,
        }
        values.update(self.link_values())
        if self.bad_messages > self._bad_reported:
            level, text = WARN, f"ignored {self.bad_messages - self._bad_reported} malformed residual message(s)"
        else:
            level, text = OK, "windowing"
        self._bad_reported = self.bad_messages
        self.publish_diagnostics(
            [diagnostic_status(self.status_name(TASK), level, text, values, hardware_id="wheelset")]
        )


def main(args: list[str] | None = None) -> int:
    """Console script ``residual_rms``."""
    return run_node(ResidualRmsNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
