"""``play`` with ros2 bag play's options (issue 12): several bags merged by time, ``-x``,
``--playback-duration``, ``--playback-until-sec``, ``-m/--remap``, ``--clock [HZ]`` with
ClockQoS, ``-p/--start-paused`` and the ``~/pause``, ``~/resume``, ``~/toggle_paused``,
``~/is_paused``, ``~/play_next`` services, ``--qos-profile-overrides-path``, ``--delay`` 0.
Real ``play`` processes and real subscribers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64

from wheelrail_monitor.bag import BagWriter
from wheelrail_monitor.cli import build_parser
from wheelrail_monitor.ros.service import call_idempotent

pytestmark = pytest.mark.graph

T0 = 1_700_000_000_000_000_000
STEP = 10_000_000  # 10 ms between messages

# Subscriber: TOPIC... (Float64, reliable depth 1000); prints {topic: [values]} 0.5 s after N
# messages arrived in total (so extra ones would be seen too), or after TIMEOUT s.
SUBSCRIBER = r"""
import json, sys, time, rclpy
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64
n, timeout = int(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = rclpy.create_node("test_subscriber")
got = {t: [] for t in sys.argv[3:]}
for t in got:
    node.create_subscription(Float64, t, lambda m, t=t: got[t].append(m.data), QoSProfile(depth=1000))
print("ready", flush=True)
end = time.monotonic() + timeout
while time.monotonic() < end and sum(map(len, got.values())) < n:
    rclpy.spin_once(node, timeout_sec=0.05)
end = time.monotonic() + 0.5
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps(got), flush=True)
"""


def _env() -> dict[str, str]:
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")


def _start(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env()
    )


def _bag(path: Path, topics: dict[str, list[tuple[int, float]]]) -> Path:
    """A bag with Float64 messages (log time [ns], value) per topic."""
    with BagWriter(path) as w:
        for t in topics:
            w.add_topic(t, "std_msgs/msg/Float64")
        rows = sorted((ts, t, v) for t, items in topics.items() for ts, v in items)
        for ts, t, v in rows:
            w.write(t, serialize_message(Float64(data=v)), ts)
    return path


def _play_to(n: int, topics: list[str], *play_args: str, timeout: float = 40) -> tuple[dict[str, list[float]], str]:
    sub = _start("-c", SUBSCRIBER, str(n), str(timeout), *topics)
    player = None
    try:
        assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
        player = _start("-m", "wheelrail_monitor", "play", *play_args, "--wait-for-subscribers", "30")
        got = json.loads(sub.stdout.readline())
        _, err = player.communicate(timeout=60)
        assert player.returncode == 0, err
    finally:
        for p in (sub, player):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    return got, err


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", *args], capture_output=True, text=True, env=_env(), timeout=60
    )


# ------------------------------------------------------------------------------ options
def test_option_defaults_as_rosbag2() -> None:
    a = build_parser().parse_args(["play", "b1", "b2"])
    assert a.bags == ["b1", "b2"] and a.delay == 0.0 and a.clock == 0.0 and a.rate == 1.0
    assert a.playback_duration == -1.0 and not a.start_paused and not a.loop
    assert build_parser().parse_args(["play", "b", "--clock"]).clock == 40.0
    assert build_parser().parse_args(["play", "b", "--clock", "100", "-r", "2", "-l", "-p"]).clock == 100.0


@pytest.mark.parametrize(
    "args, words",
    [
        (["--clock", "0"], "--clock: must be a positive"),
        (["-m", "/a=/b"], "invalid --remap '/a=/b'"),
        (["--playback-until-sec", "1", "--playback-until-nsec", "5"], "not both"),
        (["-s", "sqlite3"], "invalid choice: 'sqlite3'"),
        (["--playback-duration", "nan"], "--playback-duration: must be a finite number"),
        (["--topics", "/nothing"], "none of the topics is in the bag"),
    ],
)
def test_usage_errors_exit_2_with_one_line(tmp_path: Path, ros_domain: int, args: list[str], words: str) -> None:
    bag = _bag(tmp_path / "b", {"/x": [(T0, 1.0)]})
    res = _cli("play", str(bag), *args)
    assert res.returncode == 2 and words in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


# ------------------------------------------------------------------------------ live
def test_several_bags_are_played_merged_by_time(tmp_path: Path, ros_domain: int) -> None:
    even = _bag(tmp_path / "even", {"/x": [(T0 + 2 * i * STEP, float(2 * i)) for i in range(20)]})
    odd = _bag(tmp_path / "odd", {"/x": [(T0 + (2 * i + 1) * STEP, float(2 * i + 1)) for i in range(20)]})
    (odd / "odd_0.mcap").rename(tmp_path / "odd_file.mcap")  # a bare file too
    got, err = _play_to(40, ["/x"], str(even), str(tmp_path / "odd_file.mcap"), "-r", "4")
    assert got["/x"] == [float(i) for i in range(40)]
    assert "Played 40 messages" in err


def test_exclude_remap_and_playback_bounds(tmp_path: Path, ros_domain: int) -> None:
    bag = _bag(
        tmp_path / "b",
        {"/x": [(T0 + i * STEP, float(i)) for i in range(50)], "/y": [(T0 + i * STEP + 1, -1.0) for i in range(50)]},
    )
    # -x drops /y; -m publishes /x as /z; 0.2 s of bag time from the start: t <= T0 + 0.2 s
    got, _ = _play_to(21, ["/x", "/y", "/z"], str(bag), "-x", "^/y$", "-m", "/x:=/z", "--playback-duration", "0.2")
    assert got == {"/x": [], "/y": [], "/z": [float(i) for i in range(21)]}
    until = (T0 + 5 * STEP) / 1e9 + 1e-4  # float seconds: a hair past the 6th message
    got, _ = _play_to(6, ["/x"], str(bag), "--topics", "/x", "--playback-until-sec", repr(until), "-r", "2")
    assert got["/x"] == [float(i) for i in range(6)]


@pytest.mark.ros
def test_start_paused_services_clock_and_qos_override(tmp_path: Path, ros_context: Any) -> None:
    """-p: nothing until asked; ~/play_next publishes one message at a time; ~/resume plays the
    rest; ~/toggle_paused and ~/is_paused; /clock repeats the frozen time while paused, with
    ClockQoS (best effort) at the --clock rate; the override file sets the publisher's QoS."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Empty, Trigger

    bag = _bag(tmp_path / "p", {"/x": [(T0 + i * STEP, float(i)) for i in range(30)]})
    overrides = tmp_path / "qos.yaml"
    overrides.write_text("/x: {reliability: best_effort, durability: volatile, history: keep_last, depth: 50}\n")
    node = rclpy.create_node("test_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    got: list[float] = []
    clocks: list[int] = []

    def on_x(m: Any) -> None:
        got.append(m.data)

    def on_clock(m: Any) -> None:
        clocks.append(m.clock.sec * 10**9 + m.clock.nanosec)

    node.create_subscription(Float64, "/x", on_x, QoSProfile(depth=100, reliability=2))
    node.create_subscription(Clock, "/clock", on_clock, QoSProfile(depth=1, reliability=2))
    player = _start(
        "-m",
        "wheelrail_monitor",
        "play",
        str(bag),
        "-p",
        "--clock",
        "100",
        "--qos-profile-overrides-path",
        str(overrides),
    )

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)

    kinds = {"is_paused": Trigger, "play_next": Trigger, "toggle_paused": Empty, "pause": Empty, "resume": Empty}
    clients = {name: node.create_client(kind, f"/wheelrail_player/{name}") for name, kind in kinds.items()}

    def call(name: str, kind: Any) -> Any:
        assert clients[name].wait_for_service(timeout_sec=30), name
        fut = clients[name].call_async(kind.Request())
        executor.spin_until_future_complete(fut, timeout_sec=10)
        return fut.result()

    try:
        # the first round trip may wait for discovery to match the endpoints: a query may be
        # sent again (ros.service), the calls that act once may not
        first = call_idempotent(executor, clients["is_paused"], Trigger.Request(), timeout=30)
        assert first is not None and first.success is True
        pubs = node.get_publishers_info_by_topic("/x")
        assert pubs and pubs[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        clock_pubs = node.get_publishers_info_by_topic("/clock")
        assert clock_pubs and clock_pubs[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        assert set(clocks) <= {T0}
        clocks.clear()  # count over one second of spinning, not over however long discovery took
        spin(1.0)
        assert got == []  # paused
        n_clock = len(clocks)
        assert 40 <= n_clock <= 130 and set(clocks) == {T0}  # ~100 Hz, frozen at the start
        assert call("play_next", Trigger).success is True
        assert call("play_next", Trigger).success is True
        spin(0.5)
        assert got == [0.0, 1.0]
        assert call("toggle_paused", Empty) is not None  # -> playing
        assert call("is_paused", Trigger).success is False
        assert call("play_next", Trigger).success is False  # only while paused, as rosbag2
        call("pause", Empty)
        call("resume", Empty)
        spin(1.5)
        assert got == [float(i) for i in range(30)]
        assert clocks == sorted(clocks) and clocks[-1] <= T0 + 29 * STEP
        assert player.wait(timeout=30) == 0
    finally:
        executor.shutdown()
        node.destroy_node()
        if player.poll() is None:
            player.send_signal(signal.SIGINT)
            player.wait(timeout=30)
