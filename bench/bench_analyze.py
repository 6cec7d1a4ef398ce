"""Benchmark of ``wheelrail-monitor analyze``: whole process and where the time goes.

Writes a bag of ``--duration`` simulated seconds of ``--rate`` Hz data the way the node graph
records it (``/wheelset/imu``, ``/vehicle/speed``, ``/traction/torque``,
``/traction/torque_cmd``, ``/wheelset/true_adhesion`` at 20 Hz, ``/clock`` that ``analyze``
skips, ``/wheelset/joint_states`` and ``/traction/mode`` that its at-limit estimator reads), from
a lockstep run of ``--sim`` seconds repeated to the duration
(``devtools.sample_bag.lockstep_rows``); then

1. times the whole ``python -m wheelrail_monitor analyze BAG --force`` process (wall clock,
   ``--repeat`` runs) and prints simulated seconds per wall second (target >= 1000);
2. splits the time: interpreter start-up and imports, reading (MCAP chunks + CDR fields),
   estimation (Kalman bank recursion, RMS windows, FIS), CSV, plot; and compares the
   reading path with the mcap library iterator and ``rclpy`` deserialisation.

Usage: ``.venv/bin/python bench/bench_analyze.py [--duration 600] [--rate 200] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wheelrail_monitor.app.analyze import analyze  # noqa: E402
from wheelrail_monitor.devtools.sample_bag import lockstep_rows, write_sample_bag  # noqa: E402
from wheelrail_monitor.estimator.pipeline import EstimatorConfig  # noqa: E402
from wheelrail_monitor.interface import IMU as TOPIC_IMU  # noqa: E402
from wheelrail_monitor.plant.imu import ImuModel  # noqa: E402
from wheelrail_monitor.plant.wheelset_params import load_params  # noqa: E402


def _rows(sim: float, duration: float, rate: float) -> list[tuple[float | str, ...]]:
    """A lockstep run of ``sim`` s (dry, C_C, C_F, dry rail; the anti-slip controller at the
    peak) repeated to ``duration``, with the wheel speeds and controller states the graph records."""
    segs = [
        {"start": 0.0, "curve": "C_A"},
        {"start": sim / 4, "curve": "C_C"},
        {"start": sim / 2, "curve": "C_F"},
        {"start": 3 * sim / 4, "curve": "C_B"},
    ]
    return lockstep_rows({"duration": sim, "seed": 11, "segments": segs}, duration=duration, rate=rate)


def _best(f: Callable[[], object], n: int) -> float:
    """Best wall time of ``n`` calls [s]."""
    out = []
    for _ in range(max(1, n)):
        t0 = time.perf_counter()
        f()
        out.append(time.perf_counter() - t0)
    return min(out)


_CPU_CODE = """
import resource, sys
from wheelrail_monitor.app.analyze import analyze
analyze(sys.argv[1], sys.argv[2], force=True, plot_process=sys.argv[3] == "1", stream=open("/dev/null", "w"))
me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
print(me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime)
"""


#: The timed processes' environment. ``PYTHONDONTWRITEBYTECODE`` (this container's shell, the
#: Makefile) leaves an editable install without ``.pyc`` files, so every run would compile the
#: package (~0.1 s); an installed package has them (pip and colcon compile at install). The
#: processes therefore keep their bytecode under a cache directory of this run
#: (``PYTHONPYCACHEPREFIX``), written by the first run; ``--no-bytecode`` times the compiling case.
_ENV = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")


def _use_bytecode_cache(directory: Path) -> None:
    _ENV.pop("PYTHONDONTWRITEBYTECODE", None)
    _ENV["PYTHONPYCACHEPREFIX"] = str(directory)


def _cpu(py: str, bag: Path, out: Path, *, plot_process: bool) -> tuple[float, float]:
    """(CPU s of the analyzing process from its start, CPU s of its plot process)."""
    env = _ENV
    p = subprocess.run(
        [py, "-c", _CPU_CODE, str(bag), str(out), "1" if plot_process else "0"],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        check=True,
    )
    a, b = p.stdout.split()
    return float(a), float(b)


def _wall(cmd: list[str]) -> float:
    env = _ENV
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr.strip()}")
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds in the bag")
    ap.add_argument("--rate", type=float, default=200.0, help="IMU rate [Hz]")
    ap.add_argument("--sim", type=float, default=40.0, help="seconds of lockstep simulation, repeated")
    ap.add_argument("--repeat", type=int, default=3, help="whole-process runs")
    ap.add_argument("--dir", help="work directory (default: a temporary one)")
    ap.add_argument("--reuse", action="store_true", help="keep the bags already in --dir (same options)")
    ap.add_argument("--no-bytecode", action="store_true", help="time processes that compile the package at every start")
    args = ap.parse_args()

    work = Path(args.dir or tempfile.mkdtemp(prefix="bench_analyze_"))
    if not args.no_bytecode:
        _use_bytecode_cache(work / "pycache")
    bag = work / "bench_bag"
    out = work / "bench_bag_analysis"
    t0 = time.perf_counter()
    short = work / "bench_bag_short"  # a fifth of the duration, for the fixed + per-second fit
    short_duration = args.duration / 5
    if not (args.reuse and bag.is_dir() and short.is_dir()):
        rows = _rows(args.sim, args.duration, args.rate)
        write_sample_bag(bag, rows, rate=args.rate, extra_topics=True, modes=True, force=True)
        short_rows = rows[: int(round(short_duration * args.rate))]
        write_sample_bag(short, short_rows, rate=args.rate, extra_topics=True, modes=True, force=True)
        del rows
    size = sum(f.stat().st_size for f in bag.glob("*.mcap"))
    from wheelrail_monitor.bag import BagReader

    with BagReader(bag) as reader:
        n_msgs = reader.message_count
    print(
        f"bag: {bag} ({args.duration:g} s at {args.rate:g} Hz, {n_msgs} messages, {size / 2**20:.1f} MiB), "
        f"written in {time.perf_counter() - t0:.1f} s"
    )

    # 1. whole process
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} CPUs)")
    py = sys.executable
    cmd = [py, "-m", "wheelrail_monitor", "analyze", str(bag), "--out", str(out), "--force"]
    _wall(cmd)  # first run: the page cache and (unless --no-bytecode) the bytecode cache
    walls = [_wall(cmd) for _ in range(args.repeat)]
    best, med = min(walls), statistics.median(walls)
    bytecode = "compiled at every start" if args.no_bytecode else "cached, as installed"
    print(f"\nwhole process: {' '.join(cmd[1:])} (after one untimed run; bytecode {bytecode})")
    print(f"  wall {', '.join(f'{w:.3f}' for w in walls)} s -> best {best:.3f} s, median {med:.3f} s")
    print(
        f"  simulated seconds per wall second: {args.duration / best:.0f}x (best), "
        f"{args.duration / med:.0f}x (median); target >= 1000x"
    )
    inproc = [
        py,
        "-c",
        "import sys; from wheelrail_monitor.app.analyze import analyze; "
        f"analyze({str(bag)!r}, {str(out)!r}, force=True, plot_process=False, stream=open('/dev/null', 'w'))",
    ]
    walls_ip = [_wall(inproc) for _ in range(args.repeat)]
    print(
        f"  the same with the plot drawn in-process (analyze(plot_process=False)): best {min(walls_ip):.3f} s "
        f"({args.duration / min(walls_ip):.0f}x), median {statistics.median(walls_ip):.3f} s"
    )
    cpu = [_cpu(py, bag, out, plot_process=pp) for pp in (True, False) for _ in range(args.repeat)]
    main_pp = min(c[0] for c in cpu[: args.repeat])
    child_pp = min(c[1] for c in cpu[: args.repeat])
    main_ip = min(c[0] for c in cpu[args.repeat :])
    print(
        f"  CPU time (user+sys, best of {args.repeat}; robust against other load): CLI main process "
        f"{main_pp:.3f} s + plot process {child_pp:.3f} s; plot in-process {main_ip:.3f} s"
    )
    print(
        f"  -> on an idle machine with a free second core, wall ~ main-process CPU: {main_pp:.3f} s = "
        f"{args.duration / main_pp:.0f}x (CLI), {main_ip:.3f} s = {args.duration / main_ip:.0f}x (plot in-process)"
    )
    short_cpu = min(_cpu(py, short, work / "short_out", plot_process=True)[0] for _ in range(args.repeat))
    slope = (main_pp - short_cpu) / (args.duration - short_duration)
    fixed = main_pp - slope * args.duration
    print(
        f"  main-process CPU for {short_duration:g} s of the same data: {short_cpu:.3f} s; fit: "
        f"{fixed:.3f} s + {slope * 1e3:.3f} ms per simulated second -> "
        + (
            f"1000x from bags of {fixed / (1e-3 - slope):.0f} s on (idle machine)"
            if slope < 1e-3
            else "never 1000x (more than 1 ms per simulated second)"
        )
    )

    # 2. where the time goes
    start_py = min(_wall([py, "-c", "pass"]) for _ in range(3))
    imports = min(_wall([py, "-c", "import wheelrail_monitor.app.analyze"]) for _ in range(3))
    child_imports = min(
        _wall([py, "-c", "import numpy, matplotlib.figure, matplotlib.backends.backend_agg"]) for _ in range(3)
    )
    runs = [
        analyze(bag, out, force=True, stream=open(os.devnull, "w"), plot_process=False) for _ in range(args.repeat + 1)
    ][1:]
    res = runs[0]
    tm = {k: min(r.timings[k] for r in runs) for k in res.timings}  # best of the warm runs
    a = res.arrays
    n = len(a.t)

    from wheelrail_monitor.estimator.fis import FuzzyEngine, load_fis
    from wheelrail_monitor.estimator.kalman import KalmanBank
    from wheelrail_monitor.estimator.pipeline import RESIDUAL_INPUTS
    from wheelrail_monitor.estimator.window import normalise, windowed_rms

    cfg = EstimatorConfig()
    params = load_params()
    imu = ImuModel(rate=a.rate)
    n_w, _, dec = cfg.samples(a.rate)
    t_design = _best(
        lambda: KalmanBank(params, imu, config=cfg.bank).run_batch(a.yaw_rate[:1], a.lat_acc[:1], a.speed[:1]),
        args.repeat,
    )
    bank = KalmanBank(params, imu, config=cfg.bank)
    bank.run_batch(a.yaw_rate, a.lat_acc, a.speed)  # designs every speed cell once (cached)
    t_kalman = _best(lambda: bank.run_batch(a.yaw_rate, a.lat_acc, a.speed), args.repeat)
    E = bank.run_batch(a.yaw_rate, a.lat_acc, a.speed)
    t_rms = _best(lambda: windowed_rms(E, n_w), args.repeat)
    r = normalise(windowed_rms(E, n_w)[dec - 1 :: dec])
    inputs = {k: r[:, i] for i, k in enumerate(RESIDUAL_INPUTS)}
    inputs["torque"] = res.torque_ratio
    t_loadfis = _best(load_fis, args.repeat)
    engine = FuzzyEngine(load_fis())
    t_fis = _best(lambda: engine.evaluate_batch(inputs), args.repeat)

    # reading: the library iterator + rclpy deserialisation, for comparison (first 60 s of the bag)
    wanted = ["/wheelset/imu", "/vehicle/speed", "/traction/torque", "/traction/torque_cmd", "/wheelset/true_adhesion"]
    with BagReader(bag) as rd:
        c5 = time.perf_counter()
        raw = [m for m in rd.messages(wanted, end_time=rd.start_time + 60_000_000_000)]
        c6 = time.perf_counter()
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu

    imu_raw = [m.data for m in raw if m.topic == TOPIC_IMU][:20000]
    c7 = time.perf_counter()
    for d in imu_raw:
        deserialize_message(d, Imu)
    c8 = time.perf_counter()
    n_raw = len(raw)
    del raw
    n_msgs_wanted = sum(a.counts.values()) - a.counts.get("/adhesion/estimate", 0)

    def line(name: str, sec: float, note: str = "") -> None:
        print(f"  {name:44s} {sec * 1e3:9.1f} ms  {args.duration / sec if sec > 0 else float('inf'):9.0f}x  {note}")

    print(f"\nwhere the time goes ({n} IMU samples, {len(res.t)} estimates; x = simulated s per wall s):")
    line("python start-up (python -c pass)", start_py)
    line("start-up + imports of the main process", imports, "(wheelrail_monitor.app.analyze)")
    line("start-up + imports of the plot child", child_imports, "(numpy, matplotlib; beside the main process)")
    line("read: load_bag_arrays (fast path)", tm["read"], f"{tm['read'] / n_msgs * 1e9:.0f} ns/message in bag")
    line("estimate: estimate_batch (all runs)", tm["estimate"], f"{tm['estimate'] / n * 1e6:.2f} us/IMU sample")
    line("  of which filter design (new KalmanBank)", t_design, "per speed cell met")
    line("  of which KalmanBank.run_batch (cached)", t_kalman, f"{t_kalman / n * 1e6:.2f} us/IMU sample")
    line("  of which windowed_rms", t_rms)
    line("  of which load_fis (YAML)", t_loadfis)
    line("  of which FuzzyEngine.evaluate_batch", t_fis, f"{t_fis / len(r) * 1e6:.1f} us/estimate")
    line("at-limit estimator (limit_batch)", tm["limit"])
    line("summary and csv (plot data handed over)", tm["csv"])
    line("plot (matplotlib Agg, PNG; in-process, warm)", tm["plot"])
    print("reading alternatives, for comparison:")
    scale = n_msgs_wanted / n_raw
    line(
        "mcap iterator, wanted topics (BagReader)",
        (c6 - c5) * scale,
        f"extrapolated from the first 60 s: {(c6 - c5) / n_raw * 1e6:.1f} us/message",
    )
    line(
        "deserialize_message(Imu), every sample",
        (c8 - c7) / len(imu_raw) * n,
        f"extrapolated: {(c8 - c7) / len(imu_raw) * 1e6:.1f} us each",
    )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    in_proc = sum(tm.values())
    print(
        f"in-process total {in_proc:.3f} s; whole process best {best:.3f} s "
        f"(the rest, {best - in_proc:.3f} s, is start-up, imports and exit)"
    )


if __name__ == "__main__":
    main()
