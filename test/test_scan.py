"""One pass over a bag for every reader (``bag.columns.scan`` / ``read_all``): the same results as
each reading alone and as the generic (rclpy) path, each chunk decompressed once, a damaged
chunk named even when it is found by a read-ahead thread, no thread left behind."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from wheelrail_monitor.app.analyze.limit_inputs import LimitReading, read_limit_inputs
from wheelrail_monitor.app.analyze.load import FIELDS
from wheelrail_monitor.app.fleet.gnss import TrackReading, read_track
from wheelrail_monitor.bag import BagReader, columns
from wheelrail_monitor.bag.columns import ColumnReading, read_all, read_columns
from wheelrail_monitor.devtools.route_bag import Route, write_route_bag
from wheelrail_monitor.errors import BagError
from wheelrail_monitor.estimator.pipeline import run_lockstep
from wheelrail_monitor.plant.imu import ImuModel
from wheelrail_monitor.plant.scenario import scenario_from_mapping
from wheelrail_monitor.plant.wheelset_params import load_params

RATE = 200.0


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sc = scenario_from_mapping({"duration": 12.0, "seed": 5, "segments": [{"start": 0.0, "curve": "C_B"}]})
    rows: list[tuple[float, ...]] = []
    run_lockstep(load_params(), sc, imu=ImuModel(rate=RATE), record=rows)
    out = tmp_path_factory.mktemp("scan") / "route"
    return write_route_bag(
        out, rows, rate=RATE, route=Route(latitude=47.0, longitude=8.0, heading=10.0), extra_topics=True
    )


@pytest.fixture(scope="module")
def mode_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A realistic drive with /traction/mode, /wheelset/joint_states, /vehicle/axle_load."""
    from test_analyze_limit import write_bag

    path = tmp_path_factory.mktemp("scan") / "modes"
    write_bag(path)
    return path


def _wanted(r: BagReader) -> dict[str, tuple[str, ...]]:
    return {t: f for t, f in FIELDS.items() if t in r.topics}


def _same_columns(a: dict[str, columns.Columns], b: dict[str, columns.Columns]) -> None:
    assert a.keys() == b.keys()
    for t in a:
        assert np.array_equal(a[t].log_ns, b[t].log_ns), t
        sa, sb = a[t].stamp_ns, b[t].stamp_ns
        assert (sa is None) == (sb is None)
        if sa is not None and sb is not None:
            assert np.array_equal(sa, sb), t
        for x, y in zip(a[t].values, b[t].values, strict=True):
            assert np.array_equal(x, y, equal_nan=True), t


@pytest.mark.parametrize("threads", [0, 2])
def test_one_pass_equals_each_reading_alone_and_the_generic_path(bag: Path, threads: int) -> None:
    with BagReader(bag) as r:
        cols, lim, trk = ColumnReading(r, _wanted(r)), LimitReading(r), TrackReading(r)
        read_all(r, [cols, lim, trk], threads=threads)
        _same_columns(cols.columns(), read_columns(r, _wanted(r)))
        _same_columns(cols.columns(), read_columns(r, _wanted(r), fast=False))
        wheels, modes = lim.result()
        ref_w, ref_m = read_limit_inputs(r, fast=False)
        track, ref_t = trk.result(), read_track(r)
        slow = TrackReading(r)
        read_all(r, [slow], fast=False)
        slow_t = slow.result()
    assert wheels is not None and ref_w is not None and len(wheels.stamp_ns) == 12 * RATE
    assert np.array_equal(wheels.stamp_ns, ref_w.stamp_ns)
    assert np.array_equal(wheels.right, ref_w.right) and np.array_equal(wheels.left, ref_w.left)
    assert modes is None and ref_m is None
    assert track is not None and ref_t is not None and slow_t is not None and len(track) == 120
    for a in (ref_t, slow_t):
        assert np.array_equal(track.t, a.t) and np.array_equal(track.latitude, a.latitude)
        assert np.array_equal(track.longitude, a.longitude)


def test_each_chunk_is_decompressed_once(bag: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    real = columns.chunk_records

    def counting(raw: bytes) -> bytes:
        calls.append(len(raw))
        return real(raw)

    monkeypatch.setattr(columns, "chunk_records", counting)
    with BagReader(bag) as r:
        n_chunks = len(r.summary(0).chunk_indexes)
        read_all(r, [ColumnReading(r, _wanted(r)), LimitReading(r), TrackReading(r)])
    assert n_chunks > 5 and len(calls) == n_chunks


@pytest.mark.parametrize("threads", [0, 1, 2])
def test_damaged_chunk_is_named_and_no_thread_is_left(bag: Path, tmp_path: Path, threads: int) -> None:
    f = next(bag.glob("*.mcap"))
    data = bytearray(f.read_bytes())
    with BagReader(bag) as r:
        chunks = sorted(r.summary(0).chunk_indexes, key=lambda c: c.chunk_start_offset)
    bad = chunks[len(chunks) // 2]  # inside the data of a chunk in the middle
    at = bad.chunk_start_offset + bad.chunk_length // 2
    data[at : at + 32] = bytes(b ^ 0xFF for b in data[at : at + 32])
    d = tmp_path / "bad"
    d.mkdir()
    (d / "bad_0.mcap").write_bytes(bytes(data))
    before = threading.active_count()
    with BagReader(d) as r, pytest.raises(BagError, match=f"damaged chunk at byte {bad.chunk_start_offset}"):
        read_all(r, [ColumnReading(r, _wanted(r))], threads=threads)
    assert threading.active_count() == before


def test_one_pass_with_modes_equals_the_generic_path(mode_bag: Path) -> None:
    with BagReader(mode_bag) as r:
        cols, lim = ColumnReading(r, _wanted(r)), LimitReading(r)
        read_all(r, [cols, lim])
        _same_columns(cols.columns(), read_columns(r, _wanted(r), fast=False))
        (wheels, modes), (ref_w, ref_m) = lim.result(), read_limit_inputs(r, fast=False)
    assert wheels is not None and ref_w is not None and modes is not None and ref_m is not None
    assert len(modes.text) > 3 and modes.text == ref_m.text
    for name in ("log_ns", "pub_ns", "torque_pub_ns", "torque_stamp_ns"):
        assert np.array_equal(getattr(modes, name), getattr(ref_m, name)), name
    assert np.array_equal(wheels.right, ref_w.right, equal_nan=True)
    # the position keys order the two topics as the recorder wrote them, like the generic path's
    merged = np.argsort(np.concatenate([wheels.key, modes.key]), kind="stable")
    ref = np.argsort(np.concatenate([ref_w.key, ref_m.key]), kind="stable")
    assert np.array_equal(merged, ref)


@pytest.mark.parametrize("cap", [1, 1 << 30])
def test_read_ahead_is_bounded_in_bytes(bag: Path, monkeypatch: pytest.MonkeyPatch, cap: int) -> None:
    """Chunks larger than READ_AHEAD_BYTES are read one at a time (a bag of big chunks does not
    fill memory with 32 of them); with room, both threads decompress at once. Same columns."""
    real = columns._load_chunk
    busy, most = [0], [0]
    lock = threading.Lock()

    def watched(*args: Any) -> Any:
        with lock:
            busy[0] += 1
            most[0] = max(most[0], busy[0])
        try:
            time.sleep(0.002)  # long enough for the other thread to start one too, if allowed
            return real(*args)
        finally:
            with lock:
                busy[0] -= 1

    monkeypatch.setattr(columns, "READ_AHEAD_BYTES", cap)
    monkeypatch.setattr(columns, "_load_chunk", watched)
    with BagReader(bag) as r:
        got = read_columns(r, _wanted(r))
        _same_columns(got, read_columns(r, _wanted(r), fast=False))
    assert most[0] == (1 if cap == 1 else 2)
