"""``wheelrail-monitor run`` refuses what it cannot do before anything starts, and ends cleanly.

* ``--record DIR`` that the recorder could not write (a non-empty directory, a path under a
  regular file, a read-only parent): exit 2, one line, at once, no node started (issue 14.10);
* ``--physics-only`` with an option it would ignore: exit 2, one line (issue 14.12);
* Ctrl-C or SIGTERM on a real ``run``: the summary (and the plot of ``--record``) before exit
  130/143 (issue 14.12);
* a second graph on the same ``ROS_DOMAIN_ID``: refused before it starts; a foreign publisher
  that appears mid-run ends the run with an ERROR naming the remedy (issue 14.6).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ENTRY = [sys.executable, "-m", "wheelrail_monitor", "run"]


def run_cli(args: list[str], timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ENTRY, *args], capture_output=True, text=True, timeout=timeout)


def one_line_refusal(p: subprocess.CompletedProcess[str], needle: str) -> str:
    """The one stderr line of an exit-2 refusal (no traceback, nothing started)."""
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2, (p.returncode, p.stdout[-2000:], p.stderr[-2000:])
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("wheelrail-monitor run: error:"), lines[0]
    assert needle in lines[0], lines[0]
    assert "[wheelset_sim]" not in p.stdout + p.stderr  # no node process wrote anything
    return lines[0]


# ------------------------------------------------------------------------ --record output
def test_record_into_a_non_empty_directory_with_force_is_refused_at_once(tmp_path: Path, ros_domain: int) -> None:
    d = tmp_path / "notabag"
    d.mkdir()
    (d / "notes.txt").write_text("precious")
    t0 = time.monotonic()
    p = run_cli(["--curve", "C_A", "--duration", "2", "--record", str(d), "--force"])
    assert time.monotonic() - t0 < 15.0
    one_line_refusal(p, "notes.txt")
    assert [e.name for e in d.iterdir()] == ["notes.txt"] and (d / "notes.txt").read_text() == "precious"
    assert not (tmp_path / "notabag.png").exists()


def test_record_into_a_non_empty_directory_without_force_is_refused(tmp_path: Path, ros_domain: int) -> None:
    d = tmp_path / "bag"
    d.mkdir()
    (d / "bag_0.mcap").write_bytes(b"x")
    one_line_refusal(run_cli(["--curve", "C_A", "--duration", "2", "--record", str(d)]), "--force")


def test_record_under_a_regular_file_is_refused_at_once(tmp_path: Path, ros_domain: int) -> None:
    f = tmp_path / "file"
    f.write_text("")
    t0 = time.monotonic()
    line = one_line_refusal(run_cli(["--curve", "C_A", "--duration", "2", "--record", str(f / "sub" / "bag")]), "file")
    assert "not a directory" in line
    assert time.monotonic() - t0 < 15.0
    one_line_refusal(run_cli(["--curve", "C_A", "--duration", "2", "--record", str(f)]), "not a directory")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through permissions (and so would its recorder)")
def test_record_into_a_read_only_directory_is_refused_at_once(tmp_path: Path, ros_domain: int) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    t0 = time.monotonic()
    p = run_cli(["--curve", "C_A", "--duration", "2", "--record", str(ro / "bag")])
    assert time.monotonic() - t0 < 15.0
    one_line_refusal(p, "not writable")
    assert list(ro.iterdir()) == []


def test_record_where_not_even_root_can_write_is_refused_at_once(ros_domain: int) -> None:
    # /proc takes no new directories, whoever asks (os.access alone says yes to root)
    t0 = time.monotonic()
    p = run_cli(["--curve", "C_A", "--duration", "2", "--record", "/proc/wheelrail_bag"])
    assert time.monotonic() - t0 < 15.0
    one_line_refusal(p, "not writable")


def test_the_record_check_follows_os_access(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from wheelrail_monitor.app.run.plan import check_record_output
    from wheelrail_monitor.errors import ConfigError

    check_record_output(tmp_path / "a" / "bag", force=False)  # fine, and nothing made
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(os, "access", lambda path, mode: Path(path) != tmp_path)
    with pytest.raises(ConfigError, match="not writable"):
        check_record_output(tmp_path / "a" / "bag", force=False)


# -------------------------------------------------------------------------- --physics-only
@pytest.mark.parametrize(
    "extra",
    [
        ["--replay", "bags/sample_C_L"],
        ["--record", "{tmp}/bag"],
        ["--record", "{tmp}/bag", "--force"],
        ["--single-process"],
        ["--params", "config/params.yaml"],
        ["--speedup", "2"],
        ["--quiet"],
        ["--restart", "never"],
        ["--max-restarts", "1"],
    ],
    ids=lambda e: e[0].lstrip("-") + ("+force" if "--force" in e else ""),
)
def test_physics_only_refuses_the_options_it_would_ignore(tmp_path: Path, extra: list[str]) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in extra]
    p = run_cli(["--physics-only", "--duration", "1", *argv], timeout=30)
    line = one_line_refusal(p, "--physics-only")
    for opt in argv:
        if opt.startswith("--"):
            assert opt in line, line
    assert not (tmp_path / "bag").exists() and p.stdout == ""


def test_physics_only_alone_still_prints_its_table() -> None:
    p = run_cli(["--physics-only", "--curve", "C_A", "--duration", "2"], timeout=30)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines()[0].split()[:2] == ["t", "[s]"] and len(p.stdout.splitlines()) >= 3


# ------------------------------------------------------------------------- stop signals
@pytest.mark.graph
@pytest.mark.parametrize(
    ("sig", "mode"),
    [(signal.SIGINT, []), (signal.SIGTERM, []), (signal.SIGTERM, ["--single-process"])],
    ids=["SIGINT", "SIGTERM", "SIGTERM-single-process"],
)
def test_a_stop_signal_prints_the_summary_and_writes_the_plot(
    tmp_path: Path, ros_domain: int, sig: signal.Signals, mode: list[str]
) -> None:
    from wheelrail_monitor.bag import BagReader

    bag = tmp_path / "bag"
    run = Run(["--curve", "C_A", "--duration", "60", "--record", str(bag), *mode], tmp_path)
    try:
        run.wait_for_clock()
        time.sleep(2.0)  # estimates for the summary
        run.proc.send_signal(sig)
        t0 = time.monotonic()
        rc = run.wait(timeout=30)
        assert time.monotonic() - t0 < 10.0
    finally:
        run.stop()
    out, err = run.out, run.err
    assert rc == 128 + int(sig), (out[-2000:], err[-2000:])
    assert f"stopped by {sig.name} at t = " in out
    assert "summary per rail condition" in out, out[-2000:]
    rows = [ln.split() for ln in out.split("summary per rail condition")[1].splitlines() if "C_A" in ln.split()]
    assert len(rows) == 1 and 2.0 < float(rows[0][0].split("-")[1]) < 30.0, out  # the segment ends at the stop
    assert f"plot: {bag}.png" in out and (tmp_path / "bag.png").stat().st_size > 1000
    assert BagReader(bag).complete
    assert "Traceback" not in out + err


# ----------------------------------------------------------------- two graphs, one domain
BAGS = Path(__file__).resolve().parent.parent / "bags"
REMEDY = "set another ROS_DOMAIN_ID"

INTRUDER = """
import sys, time, rclpy
from sensor_msgs.msg import Imu
from wheelrail_monitor.ros.context import private_context
from wheelrail_monitor.ros.node import QOS
with private_context() as ctx:
    node = rclpy.create_node(sys.argv[1], context=ctx)
    pub = node.create_publisher(Imu, "/wheelset/imu", QOS["imu"])
    print("publishing", flush=True)
    try:
        while True:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    node.destroy_node()
"""


class Run:
    """A ``run`` process of the entry script, its stdout and stderr going to files."""

    def __init__(self, args: list[str], tmp_path: Path, tag: str = "run") -> None:
        self.out_path, self.err_path = tmp_path / f"{tag}.out", tmp_path / f"{tag}.err"
        with open(self.out_path, "w") as out, open(self.err_path, "w") as err:
            self.proc = subprocess.Popen([*ENTRY, *args], stdout=out, stderr=err, text=True)

    @property
    def out(self) -> str:
        return self.out_path.read_text()

    @property
    def err(self) -> str:
        return self.err_path.read_text()

    def wait_for_clock(self, timeout: float = 60.0) -> None:
        """Until the live view's line of simulated second 1.0 (the scenario clock runs)."""
        t0 = time.monotonic()
        while not any(ln.strip().startswith("1.0") for ln in self.out.splitlines()):
            assert self.proc.poll() is None, f"run ended before its clock started: {self.out}{self.err}"
            assert time.monotonic() - t0 < timeout, "the graph did not start"
            time.sleep(0.1)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def test_foreign_publishers_are_told_apart_from_the_graphs_own() -> None:
    from wheelrail_monitor.app.run.domain import UNKNOWN_NODE, foreign_publishers, publisher_of

    live = publisher_of(replay=False)
    assert foreign_publishers({"/wheelset/imu": ["wheelset_sim"]}, live, lambda n: 0) == []
    assert foreign_publishers({"/wheelset/imu": ["wheelset_sim", UNKNOWN_NODE]}, live, lambda n: 0) == []
    assert foreign_publishers({"/wheelset/imu": ["wheelset_sim", "intruder"]}, live, lambda n: 0) == [
        "'intruder' on /wheelset/imu"
    ]
    two = {"/wheelset/imu": ["wheelset_sim", "wheelset_sim"]}
    assert "2 publishers named 'wheelset_sim'" in foreign_publishers(two, live, lambda n: 0)[0]
    # a killed and restarted node's endpoints may linger beside its successor's
    est = {"/adhesion/estimate": ["fis_estimator", "fis_estimator"]}
    assert foreign_publishers(est, live, lambda n: 0) != []
    assert foreign_publishers(est, live, lambda n: 1 if n == "fis_estimator" else 0) == []
    # in --replay the player publishes the sensor topics
    replay = publisher_of(replay=True)
    assert foreign_publishers({"/wheelset/imu": ["wheelrail_player"]}, replay, lambda n: 0) == []
    assert foreign_publishers({"/wheelset/imu": ["wheelset_sim"]}, replay, lambda n: 0) != []


@pytest.mark.graph
def test_a_second_graph_on_the_domain_is_refused_and_the_first_goes_on(
    tmp_path: Path, ros_domain: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("WHEELRAIL_DISCOVERY_WAIT")  # the default wait, which a shared domain has
    first = Run(["--curve", "C_A", "--duration", "40"], tmp_path)
    try:
        first.wait_for_clock()
        replay = ["--replay", str(BAGS / "sample_C_L")]
        for mode in (["--curve", "C_D", "--duration", "5"], ["--curve", "C_D", "--single-process"], replay):
            t0 = time.monotonic()
            p = run_cli(mode)
            assert time.monotonic() - t0 < 20.0
            line = one_line_refusal(p, f"another wheelrail graph is running on ROS_DOMAIN_ID={ros_domain}")
            assert REMEDY in line, line
        assert first.proc.poll() is None  # the first graph was not disturbed
        first.proc.send_signal(signal.SIGINT)
        first.wait(timeout=30)
    finally:
        first.stop()
    assert "ERROR" not in first.out + first.err, first.err[-2000:]


@pytest.mark.graph
@pytest.mark.parametrize(
    ("name", "mode"),
    [("wheelset_sim", []), ("intruder", []), ("wheelset_sim", ["--single-process"])],
    ids=["our-name", "foreign-name", "our-name-single-process"],
)
def test_a_foreign_publisher_appearing_mid_run_ends_the_run_with_an_error(
    tmp_path: Path, ros_domain: int, name: str, mode: list[str]
) -> None:
    script = tmp_path / "intruder.py"
    script.write_text(INTRUDER)
    run = Run(["--curve", "C_A", "--duration", "40", *mode], tmp_path)
    intruder = None
    try:
        run.wait_for_clock()
        intruder = subprocess.Popen([sys.executable, str(script), name], stdout=subprocess.PIPE, text=True)
        assert intruder.stdout is not None and intruder.stdout.readline().strip() == "publishing"
        t0 = time.monotonic()
        rc = run.wait(timeout=30)
        assert time.monotonic() - t0 < 15.0
    finally:
        run.stop()
        if intruder is not None:
            intruder.send_signal(signal.SIGINT)
            intruder.wait(timeout=10)
    err = run.err
    assert rc == 1, (run.out[-2000:], err[-2000:])
    errors = [ln for ln in err.splitlines() if ln.startswith("wheelrail-monitor run: ERROR:")]
    assert len(errors) == 1, err[-3000:]
    assert f"ROS_DOMAIN_ID={ros_domain}" in errors[0] and REMEDY in errors[0], errors[0]
    assert (f"'{name}' on /wheelset/imu" if name != "wheelset_sim" else "2 publishers named") in errors[0], errors[0]
    assert "Traceback" not in err


@pytest.mark.parametrize(("text", "expected"), [(None, 3.0), ("", 3.0), ("1.25", 1.25), ("0", 0.0), ("60", 60.0)])
def test_discovery_wait_from_the_environment(
    monkeypatch: pytest.MonkeyPatch, text: str | None, expected: float
) -> None:
    from wheelrail_monitor.app.run.domain import DISCOVERY_WAIT_ENV, discovery_wait

    if text is None:
        monkeypatch.delenv(DISCOVERY_WAIT_ENV, raising=False)
    else:
        monkeypatch.setenv(DISCOVERY_WAIT_ENV, text)
    assert discovery_wait() == expected


@pytest.mark.parametrize("text", ["abc", "-1", "61", "nan", "inf"])
def test_a_bad_discovery_wait_is_one_line(ros_domain: int, monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    from wheelrail_monitor.app.run.domain import discovery_wait
    from wheelrail_monitor.errors import ConfigError

    monkeypatch.setenv("WHEELRAIL_DISCOVERY_WAIT", text)
    with pytest.raises(ConfigError, match="WHEELRAIL_DISCOVERY_WAIT"):
        discovery_wait()
    if text == "abc":  # the command line: exit 2, one line, nothing started
        p = run_cli(["--curve", "C_A", "--duration", "2"])
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert p.returncode == 2 and len(lines) == 1, p.stderr
        assert "WHEELRAIL_DISCOVERY_WAIT='abc'" in lines[0], lines[0]
