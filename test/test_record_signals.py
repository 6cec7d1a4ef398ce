"""A standalone recorder under signals, kills and a full disk (issue 14, points 1, 2, 9, 10):
real ``wheelrail-monitor record`` processes recording a real publisher process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.bag.recover import recover_bag

pytestmark = pytest.mark.graph

RATE = 200.0
_PUBLISHER = """
import sys, time, rclpy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("test_publisher")
pub = node.create_publisher(Float64, "/x", 100)
period = 1.0 / float(sys.argv[1])
t0 = time.monotonic(); i = 0
while True:
    pub.publish(Float64(data=float(i)))
    i += 1
    time.sleep(max(0.0, t0 + i * period - time.monotonic()))
"""


def _env() -> dict[str, str]:
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONFAULTHANDLER="1")


@pytest.fixture
def publisher(ros_domain: int) -> Iterator[subprocess.Popen[bytes]]:
    proc = subprocess.Popen([sys.executable, "-c", _PUBLISHER, str(RATE)], env=_env())
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()


def _record(out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "wheelrail_monitor", "record", "-o", str(out), "--topics", "/x", *extra],
        env=_env(),
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _wait_for_messages(out: Path, seconds: float) -> None:
    """Until the recorder has been receiving for about ``seconds`` (its file grows)."""
    deadline = time.monotonic() + 30
    f = out / f"{out.name}_0.mcap"
    while time.monotonic() < deadline and not (f.exists() and f.stat().st_size > 2000):
        time.sleep(0.05)
    time.sleep(seconds)


@pytest.mark.parametrize(("sig", "gap"), [(signal.SIGINT, 0.05), (signal.SIGTERM, 0.02), (signal.SIGTERM, 0.0)])
def test_a_second_signal_does_not_break_the_closing(
    tmp_path: Path, publisher: subprocess.Popen[bytes], sig: int, gap: float
) -> None:
    out = tmp_path / "bag"
    rec = _record(out)
    _wait_for_messages(out, 2.0)
    rec.send_signal(sig)
    time.sleep(gap)
    rec.send_signal(sig)
    time.sleep(0.01)
    rec.send_signal(sig)
    try:
        _, err = rec.communicate(timeout=60)
    except subprocess.TimeoutExpired:  # say where it hangs: faulthandler dumps every thread on SIGABRT
        rec.send_signal(signal.SIGABRT)
        _, err = rec.communicate(timeout=30)
        raise AssertionError(f"the recorder did not end after the signals:\n{err}") from None
    assert rec.returncode == 0, err
    assert "Traceback" not in err
    assert (out / "metadata.yaml").is_file()
    with BagReader(out) as r:  # complete: footer, summary, no recover needed
        assert r.complete
        assert r.message_count >= RATE  # two seconds of /x, at least one
        assert r.message_count == r.metadata.message_count if r.metadata else True


def test_sigkill_loses_about_one_second_at_most(tmp_path: Path, publisher: subprocess.Popen[bytes]) -> None:
    out = tmp_path / "bag"
    rec = _record(out)
    _wait_for_messages(out, 4.0)
    # how far the publisher has got: its counter is the message value
    rec.kill()
    rec.wait()
    killed_at = time.monotonic()
    res = recover_bag(out)
    with BagReader(out) as r:
        values = [m.log_time for m in r.messages()]
    assert res.messages == len(values) > 0
    span = (values[-1] - values[0]) * 1e-9
    del killed_at
    # ~4 s were recorded; with a 1 s chunk interval at most about 1 s (plus a batch) is lost
    assert span >= 4.0 - 1.0 - 0.5, f"only {span:.2f} s of the ~4 s recorded survived"


def test_an_invalid_topic_leaves_no_directory(tmp_path: Path, ros_domain: int) -> None:
    out = tmp_path / "bag"
    res = subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", "record", "-o", str(out), "--topics", "/bad topic"],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert "invalid topic name '/bad topic'" in res.stderr and res.stderr.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize("bad", ["0", "-5", "x"])
def test_chunk_size_must_be_positive(tmp_path: Path, bad: str) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", "record", "-o", str(tmp_path / "b"), "--all", "--chunk-size", bad],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "--chunk-size" in res.stderr
    assert not (tmp_path / "b").exists()


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("this machine does not allow mounting a tmpfs")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_is_one_line_and_the_bag_recovers(small_disk: Path, publisher: subprocess.Popen[bytes]) -> None:
    out = small_disk / "bag"
    rec = _record(out, "--chunk-interval", "0.2")
    _, err = rec.communicate(timeout=120)  # Float64 at 200 Hz fills 64 kB in well under a minute
    assert rec.returncode == 2, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert "No space left on device" in last
    res = recover_bag(out, output=small_disk.parent / "recovered")
    assert res.messages > 0
