"""``analyze``: offline estimation over real MCAP bags written from a lockstep run.

The bags are made the way the node graph publishes: ``run_lockstep(record=rows)`` gives the
IMU samples, speed, applied torque and truth; :func:`write_sample_bag` serialises them with
``rclpy.serialization`` into a ``BagWriter`` bag (IMU and speed stamped with the sample time,
the torque applied at sample k stamped t_{k-1}, truth at 20 Hz by log time). ``analyze`` must
then give back the lockstep estimator's numbers.

Tolerance of the reproduction: the inputs go through CDR as float64 bit for bit, so the only
difference between ``analyze`` (``estimate_batch``) and the lockstep ``Estimator`` is the order
of floating-point operations of the batch and sample-by-sample code (observed ~1e-14). We use
``atol = 1e-9`` and check that a one-sample torque misalignment changes the estimate by far
more than that, so the test can fail for the error it guards against.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from wheelrail_monitor.app.analyze import CSV_COLUMNS, DEFAULT_SPEED, analyze, default_out_dir, load_bag_arrays
from wheelrail_monitor.devtools.sample_bag import write_sample_bag
from wheelrail_monitor.errors import BagError
from wheelrail_monitor.estimator.pipeline import LockstepResult, estimate_batch, run_lockstep
from wheelrail_monitor.interface import IMU, SPEED, TORQUE, TORQUE_CMD, TRUE_ADHESION
from wheelrail_monitor.plant.imu import ImuModel
from wheelrail_monitor.plant.scenario import scenario_from_mapping
from wheelrail_monitor.plant.wheelset_params import load_params

RATE = 200.0
ATOL = 1e-9
ALL = (IMU, SPEED, TORQUE, TORQUE_CMD, TRUE_ADHESION)
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lockstep() -> tuple[LockstepResult, list[tuple[float, ...]]]:
    """14 s of C_A, then C_C from 7 s, 200 Hz IMU."""
    sc = scenario_from_mapping(
        {"duration": 14.0, "seed": 3, "segments": [{"start": 0.0, "curve": "C_A"}, {"start": 7.0, "curve": "C_C"}]}
    )
    rows: list[tuple[float, ...]] = []
    res = run_lockstep(load_params(), sc, record=rows)
    return res, rows


@pytest.fixture(scope="module")
def bag(lockstep: tuple[LockstepResult, list[tuple[float, ...]]], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The lockstep run as a bag with the live estimate (published when valid)."""
    res, rows = lockstep
    d = tmp_path_factory.mktemp("analyze") / "run1"
    return write_sample_bag(d, rows, rate=RATE, live=(res.t[res.valid], res.adhesion[res.valid]))


def _random_rows(n: int, rate: float, seed: int, t0: float = 0.0) -> list[tuple[float, ...]]:
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(1, n + 1) / rate
    return list(
        zip(
            t,
            0.01 * rng.standard_normal(n),
            0.2 * rng.standard_normal(n),
            25.0 + rng.random(n),
            2e4 * rng.random(n),
            np.where(t < t0 + n / rate / 2, 0.4, 0.1),
            strict=False,
        )
    )


def _run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", "analyze", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=120,
    )


def test_reproduces_lockstep(
    bag: Path, lockstep: tuple[LockstepResult, list[tuple[float, ...]]], tmp_path: Path
) -> None:
    res, _ = lockstep
    r = analyze(bag, tmp_path / "out", stream=open(os.devnull, "w"), plot_process=False)
    assert len(r.t) == len(res.t) == 280
    assert_allclose(r.t, res.t, rtol=0, atol=1e-12)
    assert_array_equal(r.valid, res.valid)
    assert_allclose(r.estimate, res.adhesion, rtol=0, atol=ATOL, equal_nan=True)
    assert_allclose(r.residuals, res.residuals, rtol=0, atol=ATOL)
    assert_allclose(r.torque_ratio, res.torque_ratio, rtol=0, atol=ATOL)
    assert r.truth is not None and r.live is not None
    assert_array_equal(r.truth, res.truth)
    # The live estimate was published only when valid: it matches exactly there, NaN elsewhere.
    assert_allclose(r.live[res.valid], res.adhesion[res.valid], rtol=0, atol=ATOL)
    assert np.all(np.isnan(r.live[~res.valid]))
    assert r.arrays.rate == RATE
    assert r.arrays.speed_source == SPEED and r.arrays.torque_source.startswith(TORQUE)


def test_tolerance_catches_a_one_sample_torque_shift(lockstep: tuple[LockstepResult, list[tuple[float, ...]]]) -> None:
    res, rows = lockstep
    a = np.array([r[:5] for r in rows]).T
    shifted = np.concatenate([[0.0], a[4][:-1]])  # torque answering sample k applied at k
    b = estimate_batch(load_params(), ImuModel(rate=RATE), a[0], a[1], a[2], a[3], shifted)
    d = np.abs(b.adhesion - res.adhesion)
    assert np.nanmax(d) > 1e3 * ATOL


def test_alignment_rules(bag: Path, lockstep: tuple[LockstepResult, list[tuple[float, ...]]]) -> None:
    _, rows = lockstep
    a = load_bag_arrays(bag)
    exp = np.array([r[:5] for r in rows]).T
    assert_array_equal(a.yaw_rate, exp[1])
    assert_array_equal(a.lat_acc, exp[2])
    assert_array_equal(a.speed, exp[3])
    assert_array_equal(a.torque, exp[4])
    assert a.log_offset == 0.0
    assert len(a.truth_v) == len(rows) // 10


def test_outputs_exist_and_parse(
    bag: Path, lockstep: tuple[LockstepResult, list[tuple[float, ...]]], tmp_path: Path
) -> None:
    import matplotlib.image

    res, _ = lockstep
    out = tmp_path / "o"
    r = analyze(bag, out, stream=open(os.devnull, "w"))  # the PNG drawn by the child process
    with open(out / "estimate.csv", newline="") as fh:
        table = list(csv.reader(fh))
    assert tuple(table[0]) == CSV_COLUMNS
    assert len(table) == 1 + len(res.t)
    data = np.array(table[1:], float)
    assert_allclose(data[:, 0], res.t, atol=1e-9)
    assert_allclose(data[:, 1], res.adhesion, atol=1e-8, equal_nan=True)  # %.9g
    assert_array_equal(data[:, 2].astype(bool), res.valid)
    assert_array_equal(data[:, 3], res.truth)
    img = matplotlib.image.imread(out / "estimate.png")
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert (out / "summary.txt").read_text().strip() == r.summary


def test_plot_envelope_keeps_every_extreme() -> None:
    from wheelrail_monitor.app.plots import envelope as _envelope

    rng = np.random.default_rng(12)
    t = np.arange(10_000) / 20.0
    y = rng.random(10_000)
    y[:700] = np.nan  # not valid yet
    y[5_000] = 5.0  # a spike must survive
    tt, yy = _envelope(t, y, 1000)
    assert len(tt) == len(yy) == 2000
    assert np.nanmax(yy) == 5.0 and np.nanmin(yy) == np.nanmin(y)
    b = y[1000:1010]  # bucket 100
    assert_array_equal(yy[200:202], [b.min(), b.max()])
    assert np.all(np.isnan(yy[:140]))  # the all-NaN buckets stay NaN


def _png_pixels(path: Path) -> Any:
    import matplotlib.image

    return matplotlib.image.imread(path)


def test_plot_built_ahead_draws_the_same_png(tmp_path: Path) -> None:
    """The plot child's figure, built and warmed before its data and written with zlib level 1,
    has the pixels of ``plot_adhesion``'s in one go: analyze's layout (12 000 estimates drawn as
    envelopes, 60 unlabelled segments or 3 labelled ones, at-limit strips, a curve NaN at first)
    and ``run``'s (per cent, grey bands, tight layout, the truth's own times)."""
    from wheelrail_monitor.app.plots import GREY_BANDS, AdhesionPlot, Curve, plot_adhesion

    rng = np.random.default_rng(5)
    t = np.arange(12_000) / 20.0
    est = 0.25 + 0.02 * rng.standard_normal(len(t))
    truth = np.where((t // 10) % 2 == 0, 0.4, 0.1)
    many = [(10.0 * i, 10.0 * i + 10.0, f"{truth[200 * i]:.2f} C_A") for i in range(60)]
    analyze_layout: dict[str, Any] = {"figsize": (11.0, 4.5), "margins": (0.07, 0.98, 0.12, 0.92)}
    curves = [
        Curve(np.where(t > 30.0, est - 0.05, np.nan), style={"color": "C4", "ls": "--", "label": "lower bound"}),
        Curve(est, style={"color": "C0", "lw": 1.0, "label": "estimate", "zorder": 4}),
    ]
    cases: list[tuple[dict[str, Any], dict[str, Any]]] = [
        (analyze_layout, {"t": t, "estimate": None, "truth": truth, "extra": curves, "segments": many,
                          "marks": [(100.0, 130.0), (400.0, 401.0)], "title": "bag: adhesion estimate"}),
        (analyze_layout, {"t": t[:600], "estimate": est[:600], "truth": truth[:600], "segments": many[:3],
                          "title": "short"}),
        ({"percent": True, "xlabel": "simulated time [s]", "ylabel": "adhesion level [%]"},
         {"t": t[:800], "estimate": est[:800], "truth": [0.4, 0.1, 0.4, 0.1, 0.1], "truth_t": [0, 10, 20, 30, 40],
          "segments": many[:4], "band_colors": GREY_BANDS, "ylim": (0.0, 50.0), "truth_style": {"ls": "--"},
          "extra": [Curve(est[:400] - 0.1, t=t[:800:2], style={"ls": ":", "label": "lower bound"})]}),
    ]  # fmt: skip
    for i, (layout, data) in enumerate(cases):
        plot_adhesion(tmp_path / f"ref{i}.png", **layout, **data)
        fig = AdhesionPlot(**layout)
        fig.warm()
        fig.draw(tmp_path / f"ahead{i}.png", **data, compress_level=1)
        assert_array_equal(_png_pixels(tmp_path / f"ahead{i}.png"), _png_pixels(tmp_path / f"ref{i}.png"))
        with pytest.raises(RuntimeError, match="draws once"):
            fig.draw(tmp_path / "again.png", **data)


@pytest.mark.parametrize(
    ("scale", "offset", "ylim", "title", "stays", "moved"),
    [
        (1.0, 0.0, (0.0, None), "bag: adhesion estimate (200 Hz IMU, 12000 estimates)", True, False),
        (100.0, 0.0, (0.0, 50.0), "a long title " * 12, True, False),
        (1e-6, 0.0, (None, None), "a long title " * 12, False, True),  # the offset text "1e-7" pushes it up
        (1e-4, 5.0, (None, None), "short", False, False),  # an offset text, but not under the title
    ],
)
def test_title_is_placed_where_matplotlib_places_it(
    scale: float, offset: float, ylim: tuple[float | None, float | None], title: str, stays: bool, moved: bool
) -> None:
    """``plot_adhesion`` places the title at y = 1 without matplotlib's layout check
    (``_title_stays``) only where that check, run here on the same axes, leaves it at y = 1."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from wheelrail_monitor.app.plots import _title_stays

    t = np.arange(800) / 20.0
    fig = Figure(figsize=(9.0, 3.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.plot(t, offset + scale * (0.3 + 0.05 * np.sin(t)))
    ax.set_ylim(*ylim)
    assert _title_stays(ax) == stays
    ax.set_title(title, fontsize=9)  # placed automatically
    fig.canvas.draw()
    assert (ax.title.get_position()[1] > 1.0) == moved


def test_plot_child_starts_light() -> None:
    """The plot child reaches matplotlib without importing the analyze package (pipeline, mcap)
    or rclpy, and says so on stdout before it waits for the plot."""
    from wheelrail_monitor.app.analyze.output import PLOT_PROCESS

    p = subprocess.run(
        [sys.executable, "-X", "importtime", "-P", str(PLOT_PROCESS)],
        input=b"",
        capture_output=True,
        timeout=60,
    )
    assert p.returncode == 0 and p.stdout == b"started\n", p.stderr[-2000:]
    loaded = {ln.rsplit("|", 1)[-1].strip() for ln in p.stderr.decode().splitlines() if ln.startswith("import time:")}
    assert "matplotlib.figure" in loaded and "wheelrail_monitor.app.plots" in loaded
    assert not {m for m in loaded if m.split(".")[0] in ("rclpy", "mcap", "scipy")}
    assert not {m for m in loaded if m.startswith(("wheelrail_monitor.app.analyze", "wheelrail_monitor.estimator"))}


def test_plot_child_runs_the_clean_ups_it_registered(tmp_path: Path) -> None:
    """Without a writable config directory matplotlib makes a temporary one and removes it at
    exit; the child, which ends without the interpreter's teardown, still removes it."""
    from wheelrail_monitor.app.analyze.output import PLOT_PROCESS

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    (tmp_path / "file").write_text("")
    env = dict(os.environ, MPLCONFIGDIR=str(tmp_path / "file" / "mpl"), TMPDIR=str(tmp))
    p = subprocess.run([sys.executable, "-P", str(PLOT_PROCESS)], input=b"", capture_output=True, env=env, timeout=60)
    assert p.returncode == 0 and p.stdout == b"started\n", p.stderr[-2000:]
    assert b"temporary cache directory" in p.stderr  # matplotlib did make one
    assert list(tmp.iterdir()) == []


def test_summary_names_segments(bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    r = analyze(bag, tmp_path / "o", plot_process=False)
    printed = capsys.readouterr().out
    assert printed.strip() == r.summary
    assert [s.curve for s in r.segments] == ["C_A", "C_C"]
    assert [s.truth for s in r.segments] == [0.4, 0.1]
    assert_allclose([s.start for s in r.segments], [0.0, 7.0], atol=1e-9)
    for s in r.segments:
        assert np.isfinite(s.settling_time) and s.settling_time < 3.0
        assert s.steady_error < 0.02
    lines = r.summary.splitlines()
    assert any("C_A" in ln and "0.400" in ln for ln in lines)
    assert any("C_C" in ln and "0.100" in ln for ln in lines)
    assert "200 Hz" in r.summary and "2800 IMU samples" in r.summary and "14.000 s" in r.summary


def test_refuses_to_overwrite_without_force(bag: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    analyze(bag, out, stream=open(os.devnull, "w"), plot_process=False)
    (out / "estimate.csv").write_text("mine\n")
    with pytest.raises(BagError, match="estimate.csv: already exists"):
        analyze(bag, out, stream=open(os.devnull, "w"), plot_process=False)
    assert (out / "estimate.csv").read_text() == "mine\n"
    p = _run_cli(str(bag), "--out", str(out))
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and str(out / "estimate.csv") in p.stderr and "--force" in p.stderr
    assert (out / "estimate.csv").read_text() == "mine\n"
    p = _run_cli(str(bag), "--out", str(out), "--force")
    assert p.returncode == 0, p.stderr
    assert (out / "estimate.csv").read_text().startswith("t,estimate,valid")
    other = tmp_path / "other"
    other.mkdir()
    (other / "estimate.png").write_bytes(b"not mine to replace")
    with pytest.raises(BagError, match="estimate.png: already exists"):
        analyze(bag, other, stream=open(os.devnull, "w"), plot_process=False)
    assert sorted(x.name for x in other.iterdir()) == ["estimate.png"]


@pytest.mark.parametrize("plot_process", [True, False])
def test_plot_error_is_one_line_naming_the_file(bag: Path, tmp_path: Path, plot_process: bool) -> None:
    out = tmp_path / "o"
    (out / "estimate.png").mkdir(parents=True)  # with --force: replaced, but a directory cannot be
    with pytest.raises(BagError) as ei:
        analyze(bag, out, force=True, stream=open(os.devnull, "w"), plot_process=plot_process)
    msg = str(ei.value)
    assert msg.startswith(str(out / "estimate.png")) and "\n" not in msg and "cannot write" in msg


def test_bare_mcap_and_default_out_dir(
    bag: Path, lockstep: tuple[LockstepResult, list[tuple[float, ...]]], tmp_path: Path
) -> None:
    res, _ = lockstep
    mcap = tmp_path / "copy.mcap"
    mcap.write_bytes((bag / "run1_0.mcap").read_bytes())
    assert default_out_dir(mcap) == tmp_path / "copy_analysis"
    assert default_out_dir(bag) == bag.parent / "run1_analysis"
    r = analyze(mcap, stream=open(os.devnull, "w"), plot_process=False)
    assert r.out_dir == tmp_path / "copy_analysis" and r.csv_path.is_file()
    assert_allclose(r.estimate, res.adhesion, rtol=0, atol=ATOL, equal_nan=True)


def test_without_speed_uses_30_m_s(lockstep: tuple[LockstepResult, list[tuple[float, ...]]], tmp_path: Path) -> None:
    _, rows = lockstep
    d = write_sample_bag(tmp_path / "nospeed", rows, rate=RATE, topics=[t for t in ALL if t != SPEED])
    r = analyze(d, tmp_path / "o", stream=open(os.devnull, "w"), plot_process=False)
    assert_array_equal(r.arrays.speed, np.full(len(rows), DEFAULT_SPEED))
    assert "speed: default 30 m/s (no /vehicle/speed in the bag)" in r.summary
    a = np.array([x[:5] for x in rows]).T
    b = estimate_batch(load_params(), ImuModel(rate=RATE), a[0], a[1], a[2], np.full(len(rows), 30.0), a[4])
    assert_allclose(r.estimate, b.adhesion, rtol=0, atol=ATOL, equal_nan=True)


@pytest.mark.parametrize("ceil,tol", [(True, 0.0), (False, 0.05)])
def test_truth_by_log_time_in_bursts(
    lockstep: tuple[LockstepResult, list[tuple[float, ...]]], tmp_path: Path, ceil: bool, tol: float
) -> None:
    """Log times on a 100 ms grid, as a recorder on simulated time takes bursts: each truth message is
    put at the latest IMU stamp recorded by its log time, bursts spread back at the truth period.
    Taken after publication (ceil) that is exact; stamped with a lagging clock (floor) within 50 ms."""
    res, rows = lockstep
    d = write_sample_bag(tmp_path / "burst", rows, rate=RATE, log_quantum_ns=100_000_000, log_ceil=ceil)
    r = analyze(d, tmp_path / "o", stream=open(os.devnull, "w"), plot_process=False)
    assert_allclose(r.estimate, res.adhesion, rtol=0, atol=ATOL, equal_nan=True)  # stamped inputs unaffected
    assert [s.curve for s in r.segments] == ["C_A", "C_C"]
    assert abs(r.segments[1].start - 7.0) <= tol + 1e-9
    assert r.truth is not None
    wrong = r.t[r.truth != res.truth]
    assert np.all(np.abs(wrong - 7.0) <= tol + 1e-9)
    if ceil:
        assert len(wrong) == 0


@pytest.mark.parametrize("offset_ns,quantum", [(0, 0), (1_765_000_000_123_456_789, 0), (0, 100_000_000)])
def test_torque_cmd_one_per_sample_in_order(
    lockstep: tuple[LockstepResult, list[tuple[float, ...]]], tmp_path: Path, offset_ns: int, quantum: int
) -> None:
    """Without /traction/torque, one command per sample (the graph's handshake) is taken in order,
    also on system-time log times and on log times in 100 ms bursts."""
    _, rows = lockstep
    d = write_sample_bag(
        tmp_path / "cmd",
        rows[:600],
        rate=RATE,
        log_offset_ns=offset_ns,
        log_quantum_ns=quantum,
        topics=[t for t in ALL if t != TORQUE],
    )
    a = load_bag_arrays(d)
    assert_array_equal(a.torque, [r[4] for r in rows[:600]])
    assert "one per IMU sample" in a.torque_source
    if quantum == 0:
        assert_array_equal(a.truth_at(a.t[9::10]), [r[5] for r in rows[9:600:10]])
    assert abs(a.log_offset - offset_ns * 1e-9) < 0.2


def test_torque_cmd_by_log_time(lockstep: tuple[LockstepResult, list[tuple[float, ...]]], tmp_path: Path) -> None:
    """Commands not one per sample (every 7th lost): the last one logged before t_k - dt/2 applies."""
    from wheelrail_monitor.bag import BagReader, BagWriter

    _, rows = lockstep
    full = write_sample_bag(tmp_path / "full", rows[:600], rate=RATE, topics=[t for t in ALL if t != TORQUE])
    d = tmp_path / "lossy"
    kept = []
    with BagReader(full) as r, BagWriter(d) as w:
        for name, info in r.topics.items():
            w.add_topic(name, info.type)
        i = 0
        for m in r.messages():
            if m.topic == TORQUE_CMD:
                i += 1
                if i % 7 == 0:
                    continue
                kept.append(i - 1)  # answers sample i - 1, applied at sample i
            w.write(m.topic, m.data, m.log_time, m.publish_time)
    a = load_bag_arrays(d)
    assert "by log time" in a.torque_source
    applied = np.array([r[4] for r in rows[:600]])
    expect = np.zeros(600)
    for k in range(1, 601):  # sample k (1-based) gets the latest kept command answering a sample < k
        j = [x for x in kept if x <= k - 1]
        expect[k - 1] = applied[j[-1]] if j else 0.0
    assert_array_equal(a.torque, expect)


def test_without_any_torque_warns(lockstep: tuple[LockstepResult, list[tuple[float, ...]]], tmp_path: Path) -> None:
    _, rows = lockstep
    d = write_sample_bag(tmp_path / "notq", rows[:400], rate=RATE, topics=(IMU, SPEED))
    r = analyze(d, tmp_path / "o", stream=open(os.devnull, "w"), plot_process=False)
    assert_array_equal(r.arrays.torque, np.zeros(400))
    assert "WARNING: no /traction/torque or /traction/torque_cmd" in r.summary
    assert r.truth is None and "truth" not in r.csv_path.read_text().splitlines()[0]


@pytest.mark.parametrize(
    "frame_id,compression,chunk_size,quantum",
    [
        ("", "zstd", 1 << 20, 0),
        ("w", "lz4", 3000, 0),
        ("wheelset_imu_link", "none", 5000, 0),
        ("abcdefg", "zstd", 777, 20_000_000),
    ],
)
def test_fast_reader_equals_deserialised(
    tmp_path: Path, frame_id: str, compression: str, chunk_size: int, quantum: int
) -> None:
    """Fields gathered from the CDR bytes == rclpy deserialize_message, over many chunks, frame_id
    lengths, compressions, and log times shared by several samples (as on simulated time)."""
    rows = _random_rows(500, RATE, seed=len(frame_id))
    d = write_sample_bag(
        tmp_path / "b",
        rows,
        rate=RATE,
        frame_id=frame_id,
        compression=compression,
        chunk_size=chunk_size,
        extra_topics=True,
        log_quantum_ns=quantum,
        live=([r[0] for r in rows[::10]], [r[5] for r in rows[::10]]),
    )
    fast, ref = load_bag_arrays(d), load_bag_arrays(d, fast=False)
    for f in ("t", "yaw_rate", "lat_acc", "speed", "torque", "truth_t", "truth_v", "live_t", "live_v"):
        assert_array_equal(getattr(fast, f), getattr(ref, f), err_msg=f)
    assert fast.counts == ref.counts
    assert_array_equal(fast.yaw_rate, [r[1] for r in rows])
    assert_array_equal(fast.speed, [r[3] for r in rows])


def test_record_layouts_are_mcaps() -> None:
    """The column reader's MCAP record layouts read back what mcap's own record writer wrote."""
    from mcap.data_stream import RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import Message, MessageIndex

    from wheelrail_monitor.bag.columns import MESSAGE, MESSAGE_INDEX, MESSAGE_INDEX_ENTRY, RECORD_PREFIX

    b = RecordBuilder()
    Message(channel_id=7, sequence=8, log_time=9, publish_time=10, data=b"xyz").write(b)
    MessageIndex(channel_id=7, records=[(9, 0), (11, 42)]).write(b)
    raw = b.end()
    p = np.frombuffer(raw, RECORD_PREFIX, 1)[0]
    assert p["opcode"] == Opcode.MESSAGE and p["length"] == MESSAGE.itemsize + 3
    m = np.frombuffer(raw, MESSAGE, 1, RECORD_PREFIX.itemsize)[0]
    assert (m["channel_id"], m["sequence"], m["log_time"], m["publish_time"]) == (7, 8, 9, 10)
    at = RECORD_PREFIX.itemsize + int(p["length"])
    assert raw[at - 3 : at] == b"xyz"
    assert np.frombuffer(raw, RECORD_PREFIX, 1, at)[0]["opcode"] == Opcode.MESSAGE_INDEX
    head = np.frombuffer(raw, MESSAGE_INDEX, 1, at + RECORD_PREFIX.itemsize)[0]
    assert head["channel_id"] == 7 and head["records_length"] == 2 * MESSAGE_INDEX_ENTRY.itemsize
    e = np.frombuffer(raw, MESSAGE_INDEX_ENTRY, 2, at + RECORD_PREFIX.itemsize + MESSAGE_INDEX.itemsize)
    assert e["log_time"].tolist() == [9, 11] and e["offset"].tolist() == [0, 42]


@pytest.mark.parametrize(
    "type_name", ["sensor_msgs/msg/Imu", "geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/WrenchStamped"]
)
def test_cdr_layouts_are_rclpys(type_name: str) -> None:
    """Every float64 field of a layout sits where rclpy serialises it (distinct values, frame_id "ab")."""
    from rclpy.serialization import serialize_message

    from wheelrail_monitor.bag import message_class
    from wheelrail_monitor.bag.columns import ENCAPSULATION, LAYOUTS, field_offset

    layout = LAYOUTS[type_name].body
    names: list[str] = []

    def leaves(dt: np.dtype[Any], prefix: str) -> None:
        assert dt.fields is not None
        for n, (sub, *_) in dt.fields.items():
            if sub.fields:
                leaves(sub, f"{prefix}{n}.")
            elif sub.shape == ():
                names.append(prefix + n)

    leaves(layout, "")
    msg = message_class(type_name)()
    msg.header.frame_id = "ab"
    for i, name in enumerate(names):
        *path, last = name.split(".")
        obj = msg
        for part in path:
            obj = getattr(obj, part)
        setattr(obj, last, 1.5 + i)
    data = serialize_message(msg)
    body = ENCAPSULATION.itemsize + 16  # stamp 8, frame_id length 4, "ab\0", padded to 8
    for i, name in enumerate(names):
        at = body + field_offset(layout, name)
        assert np.frombuffer(data, "<f8", 1, at)[0] == 1.5 + i, name


def test_bad_imu_samples_dropped_and_gap_restarts(tmp_path: Path) -> None:
    rows = _random_rows(1000, RATE, seed=5)
    rows[100] = (rows[100][0], float("nan"), *rows[100][2:])
    rows[200] = (rows[199][0], *rows[200][1:])  # duplicate stamp: dropped
    rows[300] = (rows[250][0], *rows[300][1:])  # duplicate of an earlier stamp: dropped
    rows[400] = (rows[400][0], 5.0, *rows[400][2:])  # beyond MAX_YAW_RATE: dropped
    rows[500], rows[501] = rows[501], rows[500]  # recorded out of order: both used, in stamp order
    gap = [(r[0] + 0.5, *r[1:]) for r in rows[600:]]  # 0.5 s gap
    rows = rows[:600] + gap
    # Log times on a 20 ms grid (as on simulated time): the swapped pair keeps its recorded order.
    d = write_sample_bag(tmp_path / "bad", rows, rate=RATE, log_quantum_ns=20_000_000)
    a = load_bag_arrays(d)
    assert a.dropped == {"non-finite": 1, "out of range": 1, "duplicate stamp": 2}
    assert np.all(np.diff(a.t) > 0) and len(a.t) == 996
    assert "1 IMU sample(s) recorded out of stamp order: used in stamp order" in a.notes
    k = int(np.searchsorted(a.t, rows[501][0]))
    assert a.yaw_rate[k] == rows[501][1] and a.yaw_rate[k + 1] == rows[500][1]
    r = analyze(d, tmp_path / "o", stream=open(os.devnull, "w"), plot_process=False)
    assert "gaps (estimator restarted): 1" in r.summary and "dropped IMU samples" in r.summary
    cut = int(np.searchsorted(a.t, rows[600][0] - 1e-9))
    p, imu = load_params(), ImuModel(rate=RATE)
    second = estimate_batch(p, imu, a.t[cut:], a.yaw_rate[cut:], a.lat_acc[cut:], a.speed[cut:], a.torque[cut:])
    tail = r.t >= a.t[cut]
    assert_allclose(r.estimate[tail], second.adhesion, rtol=0, atol=ATOL, equal_nan=True)
    assert not np.any(r.valid[tail][:19])  # a whole 1 s window is needed again after the gap


@pytest.mark.parametrize(
    "rate,match", [(30.0, "not a multiple of the 20 Hz output rate"), (5000.0, "outside 10..2000 Hz")]
)
def test_bad_rate(tmp_path: Path, rate: float, match: str) -> None:
    d = write_sample_bag(tmp_path / "r", _random_rows(60, rate, seed=1), rate=rate)
    with pytest.raises(BagError, match=match) as ei:
        load_bag_arrays(d)
    assert str(d) in str(ei.value)


def _no_imu_bag(tmp_path: Path) -> Path:
    return write_sample_bag(tmp_path / "noimu", _random_rows(50, RATE, seed=2), rate=RATE, topics=(SPEED,))


@pytest.mark.parametrize(
    "kind,process",
    [
        ("missing", True),
        ("empty", True),
        ("random", True),
        ("no_imu", True),
        ("corrupt", False),
        ("truncated", False),
        ("directory", False),
    ],
)
def test_bad_inputs_exit_2_with_one_line(
    tmp_path: Path, kind: str, process: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    """Through the CLI: a real ``python -m wheelrail_monitor`` process for the main cases,
    ``cli.main`` in this process for the others (same code path, cheaper)."""
    if kind == "missing":
        target, name = tmp_path / "nothing_here", "nothing_here"
    elif kind == "empty":
        target = tmp_path / "empty.mcap"
        target.write_bytes(b"")
        name = "empty.mcap"
    elif kind == "random":
        target = tmp_path / "noise.mcap"
        target.write_bytes(np.random.default_rng(9).bytes(4096))
        name = "noise.mcap"
    elif kind == "corrupt":  # MCAP magic at both ends, garbage between
        target = tmp_path / "garbage.mcap"
        magic = b"\x89MCAP0\r\n"
        target.write_bytes(magic + np.random.default_rng(8).bytes(4096) + magic)
        name = "garbage.mcap"
    elif kind == "truncated":  # a recorder killed before the summary: refused, recover suggested
        full = write_sample_bag(tmp_path / "cut", _random_rows(400, RATE, seed=3), rate=RATE, chunk_size=4000)
        data = (full / "cut_0.mcap").read_bytes()
        target = tmp_path / "cut.mcap"
        target.write_bytes(data[: len(data) // 2])
        name = "cut.mcap"
    elif kind == "no_imu":
        target, name = _no_imu_bag(tmp_path), "noimu"
    else:
        target = tmp_path / "plain_dir"
        target.mkdir()
        name = "plain_dir"
    args = [str(target), "--out", str(tmp_path / "out")]
    if process:
        p = _run_cli(*args)
        rc, out, err = p.returncode, p.stdout, p.stderr
    else:
        from wheelrail_monitor.cli import main

        rc = main(["analyze", *args])
        out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("wheelrail-monitor analyze: error: ")
    assert name in err and "Traceback" not in err
    assert not (tmp_path / "out" / "estimate.csv").exists()
    if kind == "truncated":
        assert "truncated MCAP file" in err and "recover" in err


def test_progress_bar_only_on_a_terminal_for_long_bags(tmp_path: Path) -> None:
    import io
    import pty

    long_bag = write_sample_bag(tmp_path / "long", _random_rows(31 * 20, 20.0, seed=4), rate=20.0)
    short_bag = write_sample_bag(tmp_path / "short", _random_rows(20 * 20, 20.0, seed=4), rate=20.0)
    master, slave = pty.openpty()
    try:
        with open(slave, "w", closefd=False) as tty:
            quiet: dict[str, Any] = {"stream": open(os.devnull, "w"), "plot_process": False}
            analyze(long_bag, tmp_path / "o1", progress_stream=tty, **quiet)
            os.set_blocking(master, False)
            shown = os.read(master, 65536).decode()
            analyze(short_bag, tmp_path / "o2", progress_stream=tty, **quiet)
            analyze(long_bag, tmp_path / "o3", progress_stream=tty, progress=False, **quiet)
            try:
                more = os.read(master, 65536).decode()
            except BlockingIOError:
                more = ""
    finally:
        os.close(master)
        os.close(slave)
    assert "analyze: reading" in shown and "100 %" in shown and "estimating" in shown
    assert more == ""
    pipe = io.StringIO()
    analyze(long_bag, tmp_path / "o4", progress_stream=pipe, stream=open(os.devnull, "w"), plot_process=False)
    assert pipe.getvalue() == ""
