"""Arguments that ROS 2 cannot take are one line and exit 2, never a traceback (issue 14, point 9)."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

BAD = b"\xff"  # not UTF-8: Python hands it on as a lone surrogate, rclpy cannot encode it


@pytest.mark.parametrize(
    "args",
    [
        [b"echo", b"/a" + BAD, b"--timeout", b"1"],
        [b"record", b"-o", b"d" + BAD, b"--topics", b"/x", b"--duration", b"1"],
        [b"record", b"-o", b"d", b"--topics", b"/x" + BAD, b"--duration", b"1"],
        [b"play", b"x" + BAD],
        [b"run", b"--record", b"r" + BAD, b"--duration", b"1"],
    ],
)
def test_non_utf8_arguments_to_ros_commands(tmp_path: Path, args: list[bytes], ros_domain: int) -> None:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    res = subprocess.run(
        [sys.executable.encode(), b"-m", b"wheelrail_monitor", *args],
        capture_output=True,
        timeout=60,
        env=env,
        cwd=tmp_path,
    )
    err = res.stderr.decode("utf-8", "replace")
    assert res.returncode == 2, err
    assert "not valid UTF-8" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []  # nothing was created


def test_a_non_utf8_bag_path_is_still_a_path_for_info(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable.encode(), b"-m", b"wheelrail_monitor", b"info", os.fsencode(tmp_path) + b"/x" + BAD],
        capture_output=True,
        timeout=60,
    )
    assert res.returncode == 2 and b"no such bag" in res.stderr


def test_replay_of_a_bag_whose_imu_payload_is_not_an_imu(tmp_path: Path, ros_domain: int) -> None:
    """run --replay used to die with an RMWError traceback (issue 14, point 9)."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    from wheelrail_monitor.bag import BagWriter

    with BagWriter(tmp_path / "bad") as w:
        w.add_topic("/wheelset/imu", "sensor_msgs/msg/Imu")
        for k in range(50):
            w.write("/wheelset/imu", serialize_message(Float64(data=float(k))), 1_000_000_000 + k * 5_000_000)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    res = subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", "run", "--replay", str(tmp_path / "bad")],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert res.returncode == 2, res.stderr
    assert "is not a sensor_msgs/msg/Imu" in res.stderr and "Traceback" not in res.stderr


def _subparsers() -> dict[str, Any]:
    from wheelrail_monitor.cli import build_parser

    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


@pytest.mark.parametrize("command", sorted(_subparsers()))
def test_every_argument_says_what_it_is_in_help(command: str) -> None:
    """As ``ros2 topic echo --help`` does: no bare ``--out DIR`` without a word on what it is."""
    parser = _subparsers()[command]
    bare = [a.dest for a in parser._actions if a.dest != "help" and not a.help]
    assert bare == [], f"{command}: arguments without help text: {bare}"
