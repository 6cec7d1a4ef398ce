"""``run``'s own node: the live view (one line per simulated second), the summary, the plot,
and the one way ``run`` waits for the graph (:func:`spin_until`). ``README.md`` ("Two commands").
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.context import Context
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool, Float64, String

from wheelrail_monitor.app.run.plan import RunPlan
from wheelrail_monitor.errors import GraphError
from wheelrail_monitor.estimator.align import value_at
from wheelrail_monitor.estimator.limit import LimitConfig
from wheelrail_monitor.estimator.metrics import (
    SETTLE_TOL,
    PublishedStats,
    SegmentStats,
    published_stats,
    segment_stats,
    truth_segments,
)
from wheelrail_monitor.interface import (
    AT_LIMIT,
    CLOCK,
    DIAGNOSTICS,
    ESTIMATE,
    ESTIMATE_STAMPED,
    LOWER_BOUND,
    TORQUE,
    TRACTION_MODE,
    TRUE_ADHESION,
    VALID,
    diagnostic_name,
)
from wheelrail_monitor.ros.cdr import stamped_doubles
from wheelrail_monitor.ros.context import private_context
from wheelrail_monitor.ros.node import LEVEL_NAMES, NEWEST_ONLY, QOS, DrainingSubscription

#: Scoring puts an estimate this much before its stamp [s]: at a change of condition, on the
#: side of the samples it was made from (:meth:`LiveView.summary`).
STAMP_BEFORE = 1e-6

__all__ = ["VIEW_NODE", "view_node", "spin_until", "LiveView", "print_summary", "write_plot"]

#: The live view's node in ``run``'s own process.
VIEW_NODE = "wheelrail_monitor_view"
#: Seconds one spin of a wait may block.
SPIN_STEP = 0.05


# ----------------------------------------------------------------------------- view node
@contextmanager
def view_node(plan: RunPlan) -> Iterator[tuple[Context, Node]]:
    """An rclpy context and the live view's node (:data:`VIEW_NODE`) in this process."""
    with private_context(plan.domain_id) as ctx:
        node = rclpy.create_node(VIEW_NODE, context=ctx, start_parameter_services=False)
        try:
            yield ctx, node
        finally:
            node.destroy_node()


# ---------------------------------------------------------------------------------- wait
def spin_until(
    executor: Any,
    missing: Callable[[], Sequence[str]],
    *,
    timeout: float,
    error: str | None,
) -> list[str]:
    """Spin ``executor`` until ``missing()`` is empty, at most ``timeout`` wall seconds.

    Parameters
    ----------
    executor : rclpy executor
        Spun :data:`SPIN_STEP` s at a time (callbacks run: the view's diagnostics, a future).
    missing : callable
        What the graph still lacks, one short phrase each (empty: all there).
    timeout : float
        Wall seconds.
    error : str or None
        The GraphError message on timeout, formatted with ``timeout`` and ``missing`` (the
        phrases joined by ``"; "``); None: no error, the caller goes on.

    Returns
    -------
    list of str
        What was still missing at the end (empty unless timed out with ``error=None``).

    Raises
    ------
    GraphError
        On timeout, with ``error`` given.
    """
    end = time.monotonic() + timeout
    while lack := list(missing()):
        if time.monotonic() >= end:
            if error is None:
                return lack
            raise GraphError(error.format(timeout=timeout, missing="; ".join(lack)))
        executor.spin_once(timeout_sec=SPIN_STEP)
    return []


# ----------------------------------------------------------------------------- live view
class LiveView:
    """The watching side: collects estimate, truth, torque, diagnostics; prints once per second.

    Runs on the rclpy node :data:`VIEW_NODE` in ``run``'s own process.
    """

    def __init__(self, node: Node, plan: RunPlan, out: TextIO) -> None:
        self.node = node
        self.plan = plan
        self.out = out
        self.t = 0.0
        self.estimate: float | None = None
        self.truth: float | None = None
        self.torque: float | None = None
        self.level = "-"
        #: what the drive does (traction_pi's status): traction, brake, coast, with _limit at the adhesion limit
        self.drive = "-"
        self.valid = False
        #: the newest lower bound (/adhesion/lower_bound) and at-limit state (/adhesion/at_limit)
        self.lower_bound: float | None = None
        self.at_limit: bool | None = None
        #: the newest key/value pairs of each diagnostic status, by status name
        self.diag_values: dict[str, dict[str, str]] = {}
        #: (IMU stamp [s], estimate) of each stamped estimate
        self.series: list[tuple[float, float]] = []
        #: (simulated time [s], true adhesion) of each truth message
        self.truth_series: list[tuple[float, float]] = []
        #: (simulated time [s], value) of each lower bound and at-limit message (unstamped topics)
        self.lower_series: list[tuple[float, float]] = []
        self.at_limit_series: list[tuple[float, bool]] = []
        self._next_print = 1.0
        self.messages = 0
        self._adhesion_status = diagnostic_name("fis_estimator")
        node.create_subscription(Clock, CLOCK, self._on_clock, QOS["clock"])  # matches ClockQoS (play)
        node.create_subscription(Float64, ESTIMATE, self._on_estimate, QOS["output"])
        node.create_subscription(Bool, VALID, self._on_valid, QOS["output"])
        node.create_subscription(Float64, LOWER_BOUND, self._on_lower, QOS["output"])
        node.create_subscription(Bool, AT_LIMIT, self._on_at_limit, QOS["output"])
        node.create_subscription(Float64, TRUE_ADHESION, self._on_truth, QOS["output"])
        node.create_subscription(Vector3Stamped, ESTIMATE_STAMPED, self._on_stamped, QOS["output"])
        # The torque shown is the drive's newest (/traction/torque, 200 Hz): a draining
        # subscription of depth 1, best effort, taken once per printed line, so no callback per
        # control step. (It was the torque behind the newest estimate, which stood still while
        # the at-limit estimator withheld: 21 kN m shown through part traction and coasting.)
        self._torque_sub = DrainingSubscription(
            node,
            WrenchStamped,
            TORQUE,
            NEWEST_ONLY,
            self._on_torque,
            None,
            on_bad=lambda _data, _exc: None,
            parse=lambda data: stamped_doubles(data, 6, "geometry_msgs/WrenchStamped")[2][4],  # torque.y
        )
        node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diag, QOS["diagnostics"])
        node.create_subscription(String, TRACTION_MODE, self._on_mode, QOS["output"])
        if not plan.quiet:
            out.write(
                f"{'t [s]':>7} {'condition':>10} {'true':>6} {'estimate':>8} {'lower':>6} {'at limit':>8} "
                f"{'torque [kN m]':>13} {'diagnostics':>11} {'drive':>14}\n"
            )
            out.flush()

    def _on_clock(self, msg: Clock) -> None:
        self.t = msg.clock.sec + 1e-9 * msg.clock.nanosec
        while self.t + 1e-9 >= self._next_print:
            self._line(self._next_print)
            self._next_print += 1.0

    def _on_estimate(self, msg: Float64) -> None:
        self.estimate = msg.data
        self.messages += 1

    def _on_valid(self, msg: Bool) -> None:
        self.valid = bool(msg.data)

    def _on_lower(self, msg: Float64) -> None:
        self.lower_bound = msg.data
        self.lower_series.append((self.t, msg.data))

    def _on_at_limit(self, msg: Bool) -> None:
        self.at_limit = bool(msg.data)
        self.at_limit_series.append((self.t, self.at_limit))

    def _on_truth(self, msg: Float64) -> None:
        self.truth = msg.data
        self.truth_series.append((self.t, msg.data))

    def _on_torque(self, torque: float) -> None:
        self.torque = torque

    def _on_stamped(self, msg: Vector3Stamped) -> None:
        # The summary and the plot use the IMU stamp of each estimate, not the time it arrived
        # here: on a loaded machine an estimate can arrive after the next segment has begun.
        self.series.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, msg.vector.x))

    def _on_mode(self, msg: String) -> None:
        # "<status>:<phase>", e.g. "brake_limit:hold" (docs/model.md section 12)
        self.drive = msg.data.split(":", 1)[0]

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            self.diag_values[st.name] = {kv.key: kv.value for kv in st.values}
            if st.name == self._adhesion_status:
                self.level = LEVEL_NAMES.get(int.from_bytes(st.level, "little"), "?")

    def condition(self, t: float) -> str:
        """Name of the rail condition at simulated time ``t`` [s] (``(bag)`` in ``--replay``)."""
        if self.plan.scenario is None:
            return "(bag)"
        return self.plan.scenario.curve_at(t).name

    def truth_at(self, t: float) -> float | None:
        """True adhesion at ``t`` [s]: the scenario's, or the newest truth message of the bag."""
        if self.plan.scenario is not None:
            return self.plan.scenario.curve_at(t).peak_adhesion
        return self.truth

    def _line(self, t: float) -> None:
        if self.plan.quiet:
            return
        self._torque_sub.drain()
        tr = self.truth_at(t)
        est = f"{self.estimate:8.3f}" if self.estimate is not None and self.valid else f"{'-':>8}"
        tq = f"{self.torque / 1e3:13.2f}" if self.torque is not None else f"{'-':>13}"
        tr_s = f"{tr:6.3f}" if tr is not None else f"{'-':>6}"
        lb = f"{self.lower_bound:6.3f}" if self.lower_bound is not None else f"{'-':>6}"
        at = f"{'-' if self.at_limit is None else ('yes' if self.at_limit else 'no'):>8}"
        self.out.write(
            f"{t:7.1f} {self.condition(t):>10} {tr_s} {est} {lb} {at} {tq} {self.level:>11} {self.drive:>14}\n"
        )
        self.out.flush()

    def _scored(self, until: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[float, float, str]]]:
        """(stamps, estimates, truth at them, segments) of the live estimates; empty without."""
        if not self.series:
            return np.zeros(0), np.zeros(0), np.zeros(0), []
        # An estimate stamped t was made from the samples up to t, which the rail in force before
        # t shaped: one stamped exactly at a change of condition is scored against the condition
        # before it (else the summary's max error showed the whole step, 0.33 on sample_change).
        t = np.array([x[0] for x in self.series]) - STAMP_BEFORE
        est = np.array([x[1] for x in self.series])
        if self.plan.scenario is not None:
            bounds = self.plan.scenario.segment_bounds()
            truth = np.array([self.plan.scenario.curve_at(x).peak_adhesion for x in t])
        else:
            if not self.truth_series:
                return np.zeros(0), np.zeros(0), np.zeros(0), []
            tt = np.array([x[0] for x in self.truth_series])
            tv = np.array([x[1] for x in self.truth_series])
            truth = value_at(tt, tv, t, fill=tv[0])  # before the first truth message: its value
            end = float(max(tt[-1], t[-1]) + 1e-9)
            bounds = [(a, b, f"mu={v:.3f}") for a, b, v in truth_segments(tt, tv, start=float(tt[0]), end=end)]
        if until is not None:
            bounds = [(a, min(b, until), n) for a, b, n in bounds if a < until]
        return t, est, truth, bounds

    def published(self, until: float | None = None) -> tuple[PublishedStats, ...]:
        """Per segment (as :meth:`summary`): the published estimates scored where published, and
        their coverage of the estimator's output instants (20 Hz;
        :func:`~wheelrail_monitor.estimator.metrics.published_stats`)."""
        t, est, truth, bounds = self._scored(until)
        if not bounds:
            return ()
        return published_stats(t, est, truth, bounds, output_rate=LimitConfig().output_rate)

    def summary(self, until: float | None = None) -> tuple[SegmentStats, ...]:
        """Per segment: truth, settling time, steady error of the live estimates (by IMU stamp).

        The segments are the scenario's, or in ``--replay`` the runs of constant truth of the
        bag's truth messages (named ``mu=0.200``); :func:`~wheelrail_monitor.estimator.metrics.segment_stats`.
        ``until`` [s]: a run stopped early; the segments end there (the later ones are left out).
        """
        t, est, truth, bounds = self._scored(until)
        if not bounds:
            return ()
        rows = segment_stats(t, est, truth, bounds)
        # a segment without estimates (coasting on a condition) still has its truth
        return tuple(r if math.isfinite(r.truth) else replace(r, truth=self._truth_at(r.start)) for r in rows)

    def _truth_at(self, x: float) -> float:
        """The true adhesion at ``x`` [s]: the scenario's, or the bag's truth messages' (NaN without)."""
        if self.plan.scenario is not None or not self.truth_series:
            v = self.truth_at(x)
            return math.nan if v is None else float(v)
        tt = np.array([p[0] for p in self.truth_series])
        tv = np.array([p[1] for p in self.truth_series])
        return float(value_at(tt, tv, np.array([x]), fill=tv[0])[0])


def print_summary(
    rows: Sequence[SegmentStats],
    out: TextIO,
    *,
    estimates: int = 0,
    published: Sequence[PublishedStats] = (),
) -> None:
    """The per-segment summary table; without rows, why (``estimates``: how many were received:
    with estimates but no rows, the bag of ``--replay`` had no truth, as ``analyze`` says it).
    ``published`` (:meth:`LiveView.published`, one per row): the estimates scored only where
    published (count, largest error there, coverage of the output instants) beside the old columns."""
    if not rows:
        if estimates:
            out.write(
                f"{estimates} estimates received; no {TRUE_ADHESION} in the bag: no truth, no per-segment statistics\n"
            )
        else:
            out.write("no estimates received\n")
        return
    out.write(f"\nsummary per rail condition (settling: estimate stays within {SETTLE_TOL:g} of the truth)\n")
    pub = list(published) if len(published) == len(rows) else []
    extra = f" {'published':>9} {'max error':>9} {'coverage':>8}" if pub else ""
    out.write(f"{'segment [s]':>13} {'condition':>10} {'true':>6} {'settling [s]':>12} {'steady error':>12}{extra}\n")
    for i, r in enumerate(rows):
        ts = f"{r.settling_time:12.2f}" if math.isfinite(r.settling_time) else f"{'not settled':>12}"
        err = f"{r.steady_error:12.4f}" if math.isfinite(r.steady_error) else f"{'-':>12}"
        more = ""
        if pub:
            p = pub[i]
            worst = f"{p.max_error:9.4f}" if math.isfinite(p.max_error) else f"{'-':>9}"
            cov = f"{100 * p.coverage:7.1f}%" if math.isfinite(p.coverage) else f"{'-':>8}"
            more = f" {p.published:9d} {worst} {cov}"
        out.write(f"{r.start:6.1f}-{r.end:<6.1f} {r.name:>10} {r.truth:6.3f} {ts} {err}{more}\n")
    out.flush()


def write_plot(view: LiveView, path: Path) -> None:
    """PNG of the live estimate against the truth, rail-condition segments shaded; the lower
    bound (dashed) and the at-limit stretches (a strip along the bottom) by simulated time."""
    # Start-up time: matplotlib (about 0.4 s) is loaded only when a plot is written (--record).
    from wheelrail_monitor.app.plots import GREY_BANDS, Curve, plot_adhesion

    t: list[float] = []
    est: list[float] = []
    for ts, e in view.series:  # a gap between published estimates is drawn as one
        if t and ts - t[-1] > 0.15:
            t.append(0.5 * (ts + t[-1]))
            est.append(math.nan)
        t.append(ts)
        est.append(e)
    extra = []
    if view.lower_series:
        extra.append(
            Curve(
                [x[1] for x in view.lower_series],
                t=[x[0] for x in view.lower_series],
                style={"color": "C4", "lw": 0.8, "ls": ":", "label": "lower bound"},
            )
        )
    marks: list[tuple[float, float]] = []
    for ts, at in view.at_limit_series:
        if at and marks and ts - marks[-1][1] <= 0.15:
            marks[-1] = (marks[-1][0], ts)
        elif at:
            marks.append((ts - 0.05, ts))
    sc = view.plan.scenario
    segments: list[tuple[float, float, str]] = []
    if sc is not None:
        segments = sc.segment_bounds()
        truth_t = [a for a, _b, _n in segments] + [segments[-1][1]] if segments else []
        truth = [sc.curves[n].peak_adhesion for _a, _b, n in segments]
        truth += truth[-1:]
    else:
        truth_t = [x[0] for x in view.truth_series]
        truth = [x[1] for x in view.truth_series]
    plot_adhesion(
        path,
        t,
        est if est else None,
        truth=truth if truth else None,
        truth_t=truth_t,
        segments=segments,
        band_colors=GREY_BANDS,
        percent=True,
        ylim=(0.0, 50.0),
        xlabel="simulated time [s]",
        ylabel="adhesion level [%]",
        truth_style={"ls": "--", "lw": 1.0},
        estimate_style={"lw": 1.4},
        extra=extra,
        marks=marks,
    )
