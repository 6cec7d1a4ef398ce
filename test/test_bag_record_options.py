"""``record`` with ros2 bag record's options (issue 12): positional topics, ``-e/--regex``,
``--exclude-regex``, ``--exclude-topics``, ``--include-hidden-topics``, ``-s``, the default
``-o``, splitting (``-b``, ``-d``), ``--storage-preset-profile``,
``--qos-profile-overrides-path``, ``--start-paused`` with ``~/resume``, and the time base:
system time unless ``--use-sim-time``, also when ``/clock`` is published. Real ``record``
processes recording a real publisher process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.ros.service import call_idempotent

pytestmark = pytest.mark.graph

# Publishes Float64 counters (data = i) on every topic given, at RATE Hz, reliable depth 100;
# with "sim", a /clock from 1000 s (1 ms per sample) before each sample. Runs until killed.
_PUBLISHER = """
import sys, time, rclpy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("test_publisher")
rate, sim, topics = float(sys.argv[1]), sys.argv[2] == "sim", sys.argv[3:]
pubs = [node.create_publisher(Float64, t, 100) for t in topics]
clk = node.create_publisher(Clock, "/clock", 10) if sim else None
t0 = time.monotonic(); i = 0
while True:
    if clk:
        c = Clock(); c.clock.sec, c.clock.nanosec = divmod(1_000_000_000_000 + i * 1_000_000, 10**9)
        clk.publish(c)
    for p in pubs:
        p.publish(Float64(data=float(i)))
    i += 1
    time.sleep(max(0.0, t0 + i / rate - time.monotonic()))
"""


def _env() -> dict[str, str]:
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")


def _cli(*args: str, cwd: Path | None = None, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", *args],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=timeout,
        cwd=cwd,
    )


def _start(*args: str, cwd: Path | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, *args], env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd
    )


@pytest.fixture
def publish(ros_domain: int) -> Iterator[Any]:
    procs: list[subprocess.Popen[str]] = []

    def start(rate: float, mode: str, *topics: str) -> subprocess.Popen[str]:
        p = _start("-c", _PUBLISHER, str(rate), mode, *topics)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.kill()
        p.wait()


def _record(*args: str, cwd: Path | None = None) -> subprocess.Popen[str]:
    return _start("-m", "wheelrail_monitor", "record", *args, cwd=cwd)


def _finish(proc: subprocess.Popen[str], timeout: float = 60) -> str:
    """Wait for a ``--duration`` recorder; its stderr (exit status 0 asserted)."""
    try:
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    return err


def _values(bag: Path, topic: str) -> list[float]:
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64

    with BagReader(bag) as r:
        return [deserialize_message(m.data, Float64).data for m in r.messages([topic])]


# ----------------------------------------------------------------------- usage errors (no ROS)
@pytest.mark.parametrize(
    "args, words",
    [
        (["-s", "sqlite3", "/x"], "invalid choice: 'sqlite3'"),
        ([], "--all or --regex"),
        (["/x", "--exclude-regex", "y"], "--exclude-regex needs --all or --regex"),
        (["/x", "--exclude-topics", "/y"], "--exclude-topics needs --all or --regex"),
        (["-e", "(", "-o", "z"], "invalid --regex regular expression"),
        (["-a", "-x", "[", "-o", "z"], "invalid --exclude-regex regular expression"),
        (["-a", "-b", "-5"], "-b/--max-bag-size"),
        (["-a", "-d", "x"], "-d/--max-bag-duration"),
        (["-a", "--storage-preset-profile", "tiny"], "invalid choice: 'tiny'"),
    ],
)
def test_usage_errors_exit_2_with_one_line(tmp_path: Path, args: list[str], words: str) -> None:
    res = _cli("record", *args, cwd=tmp_path)
    assert res.returncode == 2
    assert words in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert list(tmp_path.iterdir()) == []  # nothing created


@pytest.mark.parametrize(
    "text, words",
    [
        ("/x: {reliability: sometimes}", "/x.reliability: invalid value 'sometimes'"),
        ("/x: {depth: -1}", "/x.depth"),
        ("/x: {deadline: {sec: 1}}", "/x.deadline: a duration needs both sec and nsec"),
        ("/x: {colour: red}", "unknown QoS key 'colour'"),
        ("- /x", "must map topic names"),
    ],
)
def test_bad_qos_overrides_exit_2_naming_the_key(tmp_path: Path, text: str, words: str) -> None:
    f = tmp_path / "qos.yaml"
    f.write_text(text)
    res = _cli("record", "/x", "-o", str(tmp_path / "b"), "--qos-profile-overrides-path", str(f))
    assert res.returncode == 2 and words in res.stderr and str(f) in res.stderr, res.stderr
    assert not (tmp_path / "b").exists()


# ------------------------------------------------------------------------------ live
def test_topic_selection_as_rosbag2(tmp_path: Path, publish: Any) -> None:
    """Positional topics, --regex, --exclude-topics, --exclude-regex and hidden topics."""
    publish(100.0, "wall", "/wheelset/a", "/wheelset/b", "/wheelset/_hidden", "/other", "/more")
    a = _record("-e", "^/wheelset/", "--exclude-topics", "/wheelset/b", "-o", str(tmp_path / "a"), "--duration", "6")
    b = _record("/other", "/wheelset/_hidden", "-o", str(tmp_path / "b"), "--duration", "6")
    c = _record(
        "/wheelset/_hidden",
        "--include-hidden-topics",
        "--topics",
        "/other",
        "-o",
        str(tmp_path / "c"),
        "--duration",
        "6",
    )
    d = _record("-a", "-x", "^/(rosout|parameter_events|wheelset/.*)$", "-o", str(tmp_path / "d"), "--duration", "6")
    for p in (a, b, c, d):
        _finish(p)

    def topics(name: str) -> set[str]:
        with BagReader(tmp_path / name) as r:
            return {t for t, i in r.topics.items() if i.message_count > 0}

    assert topics("a") == {"/wheelset/a"}
    assert topics("b") == {"/other"}  # a hidden topic needs --include-hidden-topics, even by name
    assert topics("c") == {"/other", "/wheelset/_hidden"}
    assert topics("d") == {"/other", "/more"}


def test_default_output_name_and_system_time_despite_clock(tmp_path: Path, publish: Any) -> None:
    """No -o: rosbag2_YYYY_MM_DD-HH_MM_SS in the working directory. A /clock publisher does not
    move a standalone recorder to simulated time; --use-sim-time does."""
    publish(200.0, "sim", "/x")
    wall0 = time.time_ns()
    plain = _record("/x", "--duration", "6", cwd=tmp_path)
    sim = _record("/x", "--use-sim-time", "-o", str(tmp_path / "sim"), "--duration", "6")
    _finish(plain)
    _finish(sim)
    made = [p for p in tmp_path.iterdir() if p.name != "sim"]
    assert len(made) == 1 and made[0].is_dir()
    name = made[0].name
    assert name.startswith("rosbag2_") and time.strptime(name, "rosbag2_%Y_%m_%d-%H_%M_%S")
    assert (made[0] / f"{name}_0.mcap").is_file()
    with BagReader(made[0]) as r:
        times = [m.log_time for m in r.messages(["/x"])]
    assert times and all(wall0 - 10**9 <= t <= time.time_ns() for t in times)  # system time
    with BagReader(tmp_path / "sim") as r:
        sim_times = [m.log_time for m in r.messages(["/x"])]
    assert sim_times and all(1000 * 10**9 <= t < 2000 * 10**9 for t in sim_times)  # /clock


def test_split_record_read_by_rosbags(tmp_path: Path, publish: Any) -> None:
    """-b BYTES and -d S make DIR_0.mcap, DIR_1.mcap, ...; metadata.yaml lists them; rosbags'
    AnyReader reads the whole bag; --storage-preset-profile fastwrite writes uncompressed chunks."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    publish(500.0, "wall", "/x")
    size = _record("/x", "-b", "30000", "--chunk-size", "4096", "-o", str(tmp_path / "size"), "--duration", "6")
    dur = _record(
        "/x", "-d", "1", "--storage-preset-profile", "fastwrite", "-o", str(tmp_path / "dur"), "--duration", "6"
    )
    err = _finish(size)
    _finish(dur)
    assert "files)" in err
    for name in ("size", "dur"):
        bag = tmp_path / name
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        files = meta["relative_file_paths"]
        assert len(files) >= 3 and files == [f"{name}_{i}.mcap" for i in range(len(files))]
        assert [f["path"] for f in meta["files"]] == files
        assert sum(f["message_count"] for f in meta["files"]) == meta["message_count"]
        values = _values(bag, "/x")
        with AnyReader([bag]) as reader:
            got = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()]  # type: ignore[attr-defined]
        assert got == values and values == sorted(values) and len(values) == meta["message_count"]
    for f in meta["files"][:-1]:  # -d 1: no file spans more than 1 s
        assert f["duration"]["nanoseconds"] <= 10**9
    with open(tmp_path / "dur" / "dur_0.mcap", "rb") as fh:
        chunks = make_reader(fh).get_summary()
    assert chunks is not None and {c.compression for c in chunks.chunk_indexes} == {""}
    with open(tmp_path / "size" / "size_0.mcap", "rb") as fh:
        chunks = make_reader(fh).get_summary()
    assert chunks is not None and {c.compression for c in chunks.chunk_indexes} == {"zstd"}


@pytest.mark.ros
def test_start_paused_then_resume_and_qos_override(tmp_path: Path, publish: Any, ros_context: Any) -> None:
    """--start-paused records nothing until ~/resume (std_srvs/Empty); ~/is_paused (Trigger)
    answers; ~/split_bagfile starts the next file; the QoS override file decides the
    recorder's subscription QoS."""
    import rclpy
    from rclpy.qos import ReliabilityPolicy
    from std_srvs.srv import Empty, Trigger

    overrides = tmp_path / "qos.yaml"
    overrides.write_text("/x:\n  history: keep_last\n  depth: 7\n  reliability: best_effort\n  durability: volatile\n")
    publish(100.0, "wall", "/x")
    rec = _record("/x", "--start-paused", "-o", str(tmp_path / "p"), "--qos-profile-overrides-path", str(overrides))
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("test_client", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        is_paused = node.create_client(Trigger, "/wheelrail_recorder/is_paused")
        resume = node.create_client(Empty, "/wheelrail_recorder/resume")
        assert is_paused.wait_for_service(timeout_sec=30) and resume.wait_for_service(timeout_sec=30)

        def call(client: Any, req: Any) -> Any:
            fut = client.call_async(req)
            executor.spin_until_future_complete(fut, timeout_sec=10)
            return fut.result()

        end = time.monotonic() + 30
        subs: list[Any] = []
        while time.monotonic() < end and not subs:
            subs = [i for i in node.get_subscriptions_info_by_topic("/x") if i.node_name == "wheelrail_recorder"]
            time.sleep(0.1)
        assert subs and subs[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        first = call_idempotent(executor, is_paused, Trigger.Request(), timeout=30)  # discovery may be slow
        assert first is not None and first.success is True
        time.sleep(1.5)  # paused: these 150 messages are dropped
        assert call(resume, Empty.Request()) is not None
        assert call(is_paused, Trigger.Request()).success is False
        time.sleep(1.5)
        split = node.create_client(Empty, "/wheelrail_recorder/split_bagfile")
        assert split.wait_for_service(timeout_sec=10) and call(split, Empty.Request()) is not None
        time.sleep(1.0)
    finally:
        executor.shutdown()
        node.destroy_node()
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=60)
    assert rec.returncode == 0, err
    assert "paused" in err.splitlines()[0]
    values = _values(tmp_path / "p", "/x")
    meta = yaml.safe_load((tmp_path / "p" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == ["p_0.mcap", "p_1.mcap"]  # ~/split_bagfile
    assert all(f["message_count"] > 0 for f in meta["files"])
    assert values == sorted(values) and len(set(values)) == len(values)
    assert len(values) >= 50  # recorded after the resume
    assert values[0] >= 100  # nothing of the paused 1.5 s (and more) before it


def test_run_record_stays_on_sim_time_and_replay_passes_its_delay(tmp_path: Path) -> None:
    """The standalone default is system time, so ``run --record`` must ask for simulated time;
    ``play``'s --delay default is 0, so ``run --replay`` passes its 0.5 s itself."""
    from wheelrail_monitor.app.run.graph import node_specs, player_spec
    from wheelrail_monitor.app.run.plan import plan_run
    from wheelrail_monitor.cli import build_parser
    from wheelrail_monitor.devtools.sample_bag import write_sample_bag

    def parsed(cmd: list[str]) -> Any:
        assert cmd[1:3] == ["-m", "wheelrail_monitor"]
        return build_parser().parse_args(cmd[3:])

    parser = build_parser()
    plan = plan_run(parser.parse_args(["run", "--curve", "C_A", "--duration", "1", "--record", str(tmp_path / "r")]))
    plan.tmpdir = tmp_path  # as run does, for the overrides file
    rec = [s for s in node_specs(plan) if s.name == "recorder"]
    assert len(rec) == 1
    args = parsed(list(rec[0].command))
    assert args.command == "record" and args.use_sim_time is True
    assert build_parser().parse_args(["record", "/x"]).use_sim_time is False  # standalone default
    bag = tmp_path / "src"
    write_sample_bag(bag, [[i / 100, 0.0, 0.0, 30.0, 100.0, 0.1] for i in range(200)], rate=100.0)
    plan = plan_run(parser.parse_args(["run", "--replay", str(bag)]))
    args = parsed(list(player_spec(plan).command))
    assert args.command == "play" and args.delay == 0.5 and args.clock == 40.0
