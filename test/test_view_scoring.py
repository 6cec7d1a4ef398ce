"""``run``'s summary scores each live estimate against the rail it was made on: an estimate
stamped exactly at a change of condition belongs to the condition before (in-process, a real
view node on a private context; no graph)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import pytest
import rclpy

from wheelrail_monitor.app.run.plan import plan_run
from wheelrail_monitor.app.run.view import LiveView
from wheelrail_monitor.cli import build_parser

pytestmark = pytest.mark.ros

SCENARIO = Path(__file__).resolve().parent.parent / "bags" / "sample_change.yaml"  # 0.40 until 5 s, then 0.07


def test_an_estimate_stamped_at_a_change_is_scored_against_the_rail_before(ros_context: Any) -> None:
    args = build_parser().parse_args(["run", "--scenario", str(SCENARIO), "--quiet", "--duration", "10"])
    plan = plan_run(args)
    node = rclpy.create_node("view_under_test", context=ros_context)
    try:
        view = LiveView(node, plan, io.StringIO())
        # 20 Hz: the old rail's estimates up to and with the one stamped 5.0 s, then the new one's
        view.series = [(k / 20, 0.40 if k <= 100 else 0.07) for k in range(20, 200)]
        rows, pub = view.summary(), view.published()
        assert [r.truth for r in rows] == [0.40, 0.07]
        assert [r.max_error for r in rows] == pytest.approx([0.0, 0.0], abs=1e-12)
        assert [p.max_error for p in pub] == pytest.approx([0.0, 0.0], abs=1e-12)
        assert [p.published for p in pub] == [81, 99]  # 1.0 .. 5.0 s, then 5.05 .. 9.95 s
    finally:
        node.destroy_node()
