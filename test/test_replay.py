"""run --replay: the estimation nodes fed by a recorded bag reproduce the live estimates."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from wheelrail_monitor.bag import BagReader

pytestmark = pytest.mark.graph
BAGS = Path(__file__).resolve().parent.parent / "bags"


def stamped_estimates(bag: Path) -> dict[int, float]:
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.serialization import deserialize_message

    out = {}
    for m in BagReader(bag).messages(["/adhesion/estimate_stamped"]):
        v = deserialize_message(m.data, Vector3Stamped)
        out[v.header.stamp.sec * 1_000_000_000 + v.header.stamp.nanosec] = v.vector.x
    return out


@pytest.mark.parametrize("name", ["sample_C_L"])
def test_replayed_bag_gives_the_live_estimates(tmp_path: Path, ros_domain: int, name: str) -> None:
    live = stamped_estimates(BAGS / name)
    out = tmp_path / "replay"
    # the sample bags' live estimates are the default estimator's (at the limit), which reads
    # the bag's wheel speeds, torques and controller state
    # replayed in real time, as recorded (see README, "Known limitations", on faster replays)
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "wheelrail_monitor",
            "run",
            "--replay",
            str(BAGS / name),
            "--record",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    again = stamped_estimates(out)
    # Same inputs (IMU, wheel speeds, speed, stamped torque, controller state from the bag): the
    # replay gives every estimate the live run gave. The controller state is a String without a
    # stamp, so where a hold starts depends on when it arrives among the wheel speeds (live at
    # 4x, replayed at 1x): the first outputs of a hold may differ, and the largest 50 ms block
    # of the hold window by round-off of the window's start (measured: 3 extra outputs in the
    # first 0.6 s, 1.4e-5 at most).
    assert len(live) > 100 and set(live) <= set(again)
    assert all(k < 1_000_000_000 for k in set(again) - set(live)), sorted(set(again) - set(live))
    assert max(abs(live[k] - again[k]) for k in live) < 1e-4
    assert "summary per rail condition" in p.stdout


def test_replay_of_a_bag_without_imu_is_a_usage_error(tmp_path: Path, ros_domain: int) -> None:
    from wheelrail_monitor.bag import BagWriter

    with BagWriter(tmp_path / "empty") as w:
        w.add_topic("/chatter", "std_msgs/msg/String")
    p = subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", "run", "--replay", str(tmp_path / "empty")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "has no /wheelset/imu topic" in p.stderr
