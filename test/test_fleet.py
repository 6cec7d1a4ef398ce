"""``fleet`` (CONTRACT section 8): events, distances and positions of recorded bags, the bags
table with an unreadable bag, on a local Dask cluster of 2 workers and on a scheduler and a
worker started as separate processes; bad input. Real MCAP bags, real worker processes."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import psutil  # type: ignore[import-untyped]  # no type information shipped
import pytest
from numpy.typing import NDArray

from wheelrail_monitor import cli
from wheelrail_monitor.app.analyze import load_bag_arrays
from wheelrail_monitor.app.fleet import FleetResult, _client, fleet, low_adhesion_threshold
from wheelrail_monitor.app.fleet.discover import find_bags
from wheelrail_monitor.app.fleet.events import Track, distance_along, find_events
from wheelrail_monitor.app.fleet.gnss import parse_navsatfix
from wheelrail_monitor.app.fleet.output import BAG_COLUMNS, EVENT_COLUMNS
from wheelrail_monitor.app.fleet.work import analyse_bag
from wheelrail_monitor.devtools.route_bag import Route, write_route_bag
from wheelrail_monitor.devtools.sample_bag import write_sample_bag
from wheelrail_monitor.estimator.pipeline import run_lockstep
from wheelrail_monitor.plant.imu import ImuModel
from wheelrail_monitor.plant.scenario import scenario_from_mapping
from wheelrail_monitor.plant.wheelset_params import load_params

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
RATE = 200.0
ROUTE = Route(latitude=52.20, longitude=0.12, heading=60.0)
#: Oil (C_H, peak 0.03) from 6 to 12 s between dry rail (C_A, 0.40): one low-adhesion stretch.
SEGMENTS = [{"start": 0.0, "curve": "C_A"}, {"start": 6.0, "curve": "C_H"}, {"start": 12.0, "curve": "C_A"}]
CONTRACT_EVENTS = (
    "bag",
    "start_s",
    "end_s",
    "duration_s",
    "min_adhesion",
    "mean_adhesion",
    "distance_m",
    "latitude",
    "longitude",
)


def _f64(x: object) -> NDArray[np.float64]:
    return np.asarray(x, dtype=np.float64)


def _read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as fh:
        r = csv.DictReader(fh)
        return list(r.fieldnames or []), list(r)


@pytest.fixture(scope="module")
def rows() -> list[tuple[float, ...]]:
    sc = scenario_from_mapping({"duration": 20.0, "seed": 3, "segments": SEGMENTS})
    out: list[tuple[float, ...]] = []
    run_lockstep(load_params(), sc, imu=ImuModel(rate=RATE), record=out)
    return out


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory: pytest.TempPathFactory, rows: list[tuple[float, ...]]) -> Path:
    """vehicle1/day1/run1 (rosbag2 directory with /gnss/fix), vehicle2/plain.mcap (bare, no
    positions), vehicle2/killed/ (a recorder-killed directory: no metadata.yaml), broken/cut.mcap
    (truncated), notes/ (no bag)."""
    top = tmp_path_factory.mktemp("fleet") / "in"
    (top / "vehicle1" / "day1").mkdir(parents=True)
    (top / "vehicle2").mkdir()
    (top / "broken").mkdir()
    (top / "notes").mkdir()
    (top / "notes" / "readme.txt").write_text("not a bag\n")
    write_route_bag(top / "vehicle1" / "day1" / "run1", rows, rate=RATE, route=ROUTE)
    plain = write_sample_bag(top / "plain_tmp", rows, rate=RATE)
    shutil.copy(plain / "plain_tmp_0.mcap", top / "vehicle2" / "plain.mcap")
    (top / "vehicle2" / "killed").mkdir()
    shutil.copy(plain / "plain_tmp_0.mcap", top / "vehicle2" / "killed" / "killed_0.mcap")
    data = (plain / "plain_tmp_0.mcap").read_bytes()
    (top / "broken" / "cut.mcap").write_bytes(data[: len(data) // 2])
    shutil.rmtree(plain)
    return top


def _expected_events(bag: Path, threshold: float) -> list[tuple[float, float, float, float]]:
    """(start, end, min, mean) from analyze's own estimates, by a plain loop over the instants."""
    from wheelrail_monitor.app.analyze import estimate_runs

    a = load_bag_arrays(bag)
    res, _ = estimate_runs(a)
    stretches: list[list[int]] = []
    prev = -2
    for i, (v, x) in enumerate(zip(res.valid, res.adhesion, strict=True)):
        if v and x < threshold:
            if i == prev + 1:
                stretches[-1].append(i)
            else:
                stretches.append([i])
            prev = i
    merged: list[list[int]] = []
    for s in stretches:
        if merged and res.t[s[0]] - (res.t[merged[-1][-1]] + 0.05) < 1.0:
            merged[-1].extend(s)
        else:
            merged.append(list(s))
    out = []
    for m in merged:
        t0, t1 = float(res.t[m[0]]), float(res.t[m[-1]]) + 0.05
        if t1 - t0 < 0.5:
            continue
        inside = [x for t, v, x in zip(res.t, res.valid, res.adhesion, strict=True) if v and t0 <= t < t1]
        out.append((t0, t1, min(inside), sum(inside) / len(inside)))
    return out


def _check_outputs(res_dir: Path, top: Path, rows: list[tuple[float, ...]]) -> None:
    threshold = low_adhesion_threshold()
    assert threshold == pytest.approx(0.08)
    cols, bags = _read_csv(res_dir / "bags.csv")
    assert tuple(cols) == BAG_COLUMNS
    by_bag = {Path(r["bag"]).relative_to(top).as_posix(): r for r in bags}
    assert sorted(by_bag) == ["broken/cut.mcap", "vehicle1/day1/run1", "vehicle2/killed", "vehicle2/plain.mcap"]
    cut = by_bag["broken/cut.mcap"]
    assert "truncated" in cut["status"] and "\n" not in cut["status"]
    assert cut["duration_s"] == cut["distance_m"] == cut["estimates"] == cut["events"] == cut["estimator"] == ""
    t = np.array([r[0] for r in rows])
    speed = np.array([r[3] for r in rows])
    travelled = float(np.sum(np.diff(t) * 0.5 * (speed[1:] + speed[:-1])))
    for name in ("vehicle1/day1/run1", "vehicle2/killed", "vehicle2/plain.mcap"):
        row = by_bag[name]
        assert row["status"] == "ok"
        assert row["estimator"] == "fis"  # no wheel speeds in these bags: the paper's FIS path
        assert float(row["duration_s"]) == pytest.approx(t[-1] - t[0], abs=1e-3)
        assert float(row["distance_m"]) == pytest.approx(travelled, abs=0.1)
        assert 300 < int(row["estimates"]) <= 400  # 20 Hz over 20 s, less the first window and the changes
        assert row["events"] == "1"

    cols, events = _read_csv(res_dir / "events.csv")
    assert tuple(cols[: len(CONTRACT_EVENTS)]) == CONTRACT_EVENTS and tuple(cols) == EVENT_COLUMNS
    assert len(events) == 3
    run1 = top / "vehicle1" / "day1" / "run1"
    ((t0, t1, lo, mean),) = _expected_events(run1, threshold)
    assert 6.0 < t0 < 7.5 and 12.0 <= t1 < 12.6  # the oil stretch, once the estimator has seen it
    for ev in events:
        assert float(ev["start_s"]) == pytest.approx(t0, abs=1e-3)
        assert float(ev["end_s"]) == pytest.approx(t1, abs=1e-3)
        assert float(ev["duration_s"]) == pytest.approx(t1 - t0, abs=2e-3)
        assert float(ev["min_adhesion"]) == pytest.approx(lo, rel=1e-5)
        assert float(ev["mean_adhesion"]) == pytest.approx(mean, rel=1e-5)
        assert lo < 0.05 and float(ev["min_adhesion"]) < threshold
        d_expected = float(np.interp(t0, t, np.r_[0.0, np.cumsum(np.diff(t) * 0.5 * (speed[1:] + speed[:-1]))]))
        assert float(ev["distance_m"]) == pytest.approx(d_expected, abs=0.1)
        assert ev["at_limit"] == ""  # the estimator does not say yet
    with_pos = [e for e in events if e["latitude"]]
    assert [Path(e["bag"]).relative_to(top).as_posix() for e in with_pos] == ["vehicle1/day1/run1"]
    assert all(e["longitude"] == "" for e in events if not e["latitude"])
    # The fixes were written at 10 Hz at the route position of their sample: interpolate them.
    fix_t = t[::20]
    lat, lon = ROUTE.at(np.r_[0.0, np.cumsum(np.diff(t) * 0.5 * (speed[1:] + speed[:-1]))][::20])
    ev = with_pos[0]
    assert float(ev["latitude"]) == pytest.approx(float(np.interp(t0, fix_t, lat)), abs=2e-7)
    assert float(ev["longitude"]) == pytest.approx(float(np.interp(t0, fix_t, lon)), abs=2e-7)
    assert float(ev["latitude"]) > ROUTE.latitude and float(ev["longitude"]) > ROUTE.longitude  # heading 60 deg

    gj = json.loads((res_dir / "events.geojson").read_text())
    assert gj["type"] == "FeatureCollection" and len(gj["features"]) == 1
    feat = gj["features"][0]
    assert feat["geometry"]["type"] == "LineString"
    coords = feat["geometry"]["coordinates"]
    assert coords[0] == pytest.approx([float(ev["longitude"]), float(ev["latitude"])], abs=1e-7)
    assert len(coords) >= 10 * (t1 - t0) - 1  # every fix of the event's 10 Hz
    assert coords[-1][0] > coords[0][0] and coords[-1][1] > coords[0][1]
    assert feat["properties"]["bag"] == ev["bag"] and feat["properties"]["at_limit"] is None
    png = (res_dir / "events.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_find_bags(fleet_dir: Path) -> None:
    found = [p.relative_to(fleet_dir).as_posix() for p in find_bags([fleet_dir])]
    assert found == ["broken/cut.mcap", "vehicle1/day1/run1", "vehicle2/killed", "vehicle2/plain.mcap"]
    run1 = fleet_dir / "vehicle1" / "day1" / "run1"
    again = find_bags([run1 / "metadata.yaml", run1, fleet_dir / "vehicle1", fleet_dir / "vehicle2" / "plain.mcap"])
    assert again == [run1, fleet_dir / "vehicle2" / "plain.mcap"]
    assert find_bags([fleet_dir / "notes"]) == []


def test_find_events_rules() -> None:
    period = 0.05
    t = _f64(np.arange(200) * period)  # 10 s of 20 Hz estimates
    est = np.full(200, 0.3)
    valid = np.ones(200, bool)
    est[20:30] = 0.05  # 1.0 .. 1.5 s: 0.5 s, kept
    est[60:69] = 0.04  # 3.0 .. 3.45 s: too short alone ...
    est[80:90] = 0.06  # ... but 0.55 s later 4.0 .. 4.5 s: merged 3.0 .. 4.5 s
    est[120:125] = 0.02  # 6.0 .. 6.25 s: short, dropped
    est[150:170] = 0.07  # 7.5 .. 8.5 s with one instant not published: two stretches 0.05 s apart, merged
    valid[160] = False
    d = (t, _f64(20.0 * t))
    track = Track(t[::2], _f64(52.0 + 1e-5 * t[::2]), _f64(0.1 + 2e-5 * t[::2]))
    ev = find_events(t, est, valid, 0.08, period=period, distance=d, track=track)
    assert [(round(e.start_s, 6), round(e.end_s, 6)) for e in ev] == [(1.0, 1.5), (3.0, 4.5), (7.5, 8.5)]
    assert ev[0].min_adhesion == pytest.approx(0.05) and ev[0].estimates == 10
    assert ev[1].min_adhesion == pytest.approx(0.04)
    assert ev[1].mean_adhesion == pytest.approx((9 * 0.04 + 10 * 0.06 + 11 * 0.3) / 30)
    assert ev[2].estimates == 19 and ev[2].mean_adhesion == pytest.approx(0.07)
    assert ev[1].distance_m == pytest.approx(60.0) and ev[1].end_distance_m == pytest.approx(90.0)
    assert ev[1].latitude == pytest.approx(52.0 + 3e-5) and ev[1].longitude == pytest.approx(0.1 + 6e-5)
    assert ev[1].path[0] == pytest.approx((0.1 + 6e-5, 52.0 + 3e-5)) and len(ev[1].path) == 1 + 14 + 1
    assert all(e.at_limit is None for e in ev)
    lim = np.zeros(200, bool)
    lim[85] = True
    assert [e.at_limit for e in find_events(t, est, valid, 0.08, period=period, at_limit=lim)] == [False, True, False]
    # A stretch at the end of the data; nothing below the threshold; positions far from any fix.
    assert find_events(t, np.full(200, 0.3), valid, 0.08, period=period) == []
    far = Track(np.array([100.0, 101.0]), np.array([1.0, 1.0]), np.array([2.0, 2.0]))
    tail = find_events(t[:30], est[:30], valid[:30], 0.08, period=period, track=far)
    assert len(tail) == 1 and tail[0].latitude is None and tail[0].path == ()
    assert np.all(np.isnan([tail[0].distance_m]))


def test_distance_and_navsatfix_decoding() -> None:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import NavSatFix

    t = np.array([0.0, 1.0, 2.0, 4.0])
    assert distance_along(t, np.array([10.0, 10.0, 20.0, 20.0])).tolist() == [0.0, 10.0, 25.0, 65.0]
    for frame in ("", "g", "gn", "gps", "gnss", "gnss_0", "antenna_1", "a" * 13):  # every alignment case
        m = NavSatFix()
        m.header.frame_id = frame
        m.header.stamp.sec, m.header.stamp.nanosec = 12, 345
        m.status.status, m.status.service = -1, 15
        m.latitude, m.longitude = 52.123456789, -0.987654321
        assert parse_navsatfix(bytes(serialize_message(m))) == (12_000_000_345, -1, 52.123456789, -0.987654321)


def test_fleet_local_cluster(fleet_dir: Path, rows: list[tuple[float, ...]], tmp_path: Path) -> None:
    err: list[str] = []

    class _Err:
        def write(self, s: str) -> None:
            err.append(s)

        def flush(self) -> None:
            pass

    out = tmp_path / "out"
    res = fleet([fleet_dir], out, workers=2, progress_stream=_Err(), stream=open(os.devnull, "w"))  # type: ignore[arg-type]
    assert isinstance(res, FleetResult) and res.workers == 2
    assert res.hours == pytest.approx(3 * 19.995 / 3600, rel=1e-3)
    assert len({o.worker for o in res.bags if o.ok}) >= 1
    lines = "".join(err).splitlines()
    assert len(lines) == 4 and lines[-1].startswith("fleet: 4/4 bags, 0.02 h of data, 3 events, 1 unreadable")
    _check_outputs(out, fleet_dir, rows)
    # An existing non-empty output needs --force; with it the same files again.
    before = (out / "events.csv").read_text()
    assert cli.main(["fleet", str(fleet_dir), "--out", str(out), "--workers", "1", "--force"]) == 0
    assert (out / "events.csv").read_text() == before


def _profiler_enabled() -> bool:
    import dask

    return bool(dask.config.get("distributed.worker.profile.enabled"))


def test_workers_are_confined(fleet_dir: Path) -> None:
    """Every socket the cluster listens on is on 127.0.0.1; the workers have DDS on LOCALHOST
    and never load rclpy for a bag that the fast path reads."""
    with _client(2, None, 5.0) as client:
        bag = str(fleet_dir / "vehicle1" / "day1" / "run1")
        o = client.submit(analyse_bag, bag, 0.08, pure=False).result()
        assert o.ok and len(o.events) == 1 and o.has_position
        assert set(client.run(lambda: os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")).values()) == {"LOCALHOST"}
        assert set(client.run(lambda: "rclpy" in sys.modules).values()) == {False}
        # the local workers run without Dask's statistical profiler (LOCAL_DASK_CONFIG)
        assert set(client.run(_profiler_enabled).values()) == {False}
        pids = [os.getpid(), *client.run(os.getpid).values()]
        nanny = {p.pid for pid in pids[1:] for p in [psutil.Process(pid).parent()] if p is not None}
        listening = [
            c.laddr
            for pid in {*pids, *nanny}
            for c in psutil.Process(pid).net_connections("inet")
            if c.status == "LISTEN"
        ]
        assert len(listening) >= 3  # scheduler, and each worker
        assert {a.ip for a in listening} == {"127.0.0.1"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """``dask scheduler`` and ``dask worker`` on 127.0.0.1, as separate processes."""
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    log = tmp_path / "dask.log"
    with open(log, "wb") as fh:
        sched = subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=tmp_path,
        )
        worker = None
        try:
            worker = subprocess.Popen(
                [str(BIN / "dask"), "worker", addr, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1"]
                + ["--no-dashboard", "--death-timeout", "60"],
                stdout=fh,
                stderr=subprocess.STDOUT,
                env=env,
                cwd=tmp_path,
            )
            yield addr
        finally:
            if worker is not None:
                _stop(worker)
            _stop(sched)
    assert sched.returncode is not None and (worker is None or worker.returncode is not None)


def test_fleet_through_scheduler(
    fleet_dir: Path, rows: list[tuple[float, ...]], tmp_path: Path, dask_cluster: str
) -> None:
    out = tmp_path / "out"
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    p = subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", "fleet", str(fleet_dir), "--out", str(out)]
        + ["--scheduler", dask_cluster],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr
    assert "on 1 workers" in p.stdout and "4/4 bags" in p.stderr
    _check_outputs(out, fleet_dir, rows)


def _one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str], words: str) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err


def test_bad_input(fleet_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "out")
    _one_line_exit_2(capsys, ["fleet", str(fleet_dir / "notes"), "--out", out], "no bags found")
    _one_line_exit_2(capsys, ["fleet", str(tmp_path / "nowhere"), "--out", out], "no such file or directory")
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("x")
    c0 = time.monotonic()
    _one_line_exit_2(capsys, ["fleet", str(fleet_dir), "--out", str(full)], "not empty (use --force")
    assert time.monotonic() - c0 < 2.0  # before any cluster starts
    _one_line_exit_2(capsys, ["fleet", str(fleet_dir), "--out", str(full / "x")], "not a directory")
    port = _free_port()  # nobody listens there
    c0 = time.monotonic()
    _one_line_exit_2(capsys, ["fleet", str(fleet_dir), "--out", out, "--scheduler", f"127.0.0.1:{port}"], "no answer")
    assert time.monotonic() - c0 < 15.0
    _one_line_exit_2(capsys, ["fleet", str(fleet_dir), "--out", out, "--scheduler", "nonsense"], "want tcp://HOST:PORT")
    _one_line_exit_2(
        capsys,
        ["fleet", str(fleet_dir), "--out", out, "--scheduler", f"127.0.0.1:{port}", "--workers", "2"],
        "give one",
    )
    with pytest.raises(SystemExit) as exc:
        cli.main(["fleet", str(fleet_dir), "--out", out, "--workers", "0"])
    assert exc.value.code == 2 and "--workers" in capsys.readouterr().err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_track_fast_path_matches_bag_reader(fleet_dir: Path) -> None:
    from wheelrail_monitor.app.fleet.gnss import GNSS_FIX, TrackReading, read_track
    from wheelrail_monitor.bag import BagReader
    from wheelrail_monitor.bag.columns import scan

    with BagReader(fleet_dir / "vehicle1" / "day1" / "run1") as r:
        reading = TrackReading(r)
        scan(r, [reading])  # the indexed path only (read_all would fall back quietly)
        fast = reading.data
        slow = [m.data for m in r.messages([GNSS_FIX])]
        track = read_track(r)
    assert len(fast) == 200 and fast == slow  # 10 Hz over 20 s
    assert track is not None and len(track) == 200 and np.all(np.diff(track.t) > 0)
    with BagReader(fleet_dir / "vehicle2" / "plain.mcap") as r:
        assert read_track(r) is None
