"""Benchmark of ``wheelrail-monitor fleet``: 16 bags of 10 minutes on 1 and 2 local workers.

Writes one bag of ``--duration`` simulated seconds of ``--rate`` Hz data as the node graph
records it (``/wheelset/imu``, ``/vehicle/speed``, ``/traction/torque``,
``/traction/torque_cmd``, ``/traction/mode``, ``/wheelset/true_adhesion``, ``/clock``,
``/wheelset/joint_states``) plus ``/gnss/fix`` at 10 Hz along a straight route, from a lockstep
run of ``--sim`` seconds (dry rail, oil, wet, dry; the anti-slip controller at the peak, its wheel
speeds and states as recorded: fleet's at-limit scoring finds the oil stretch of each repetition)
repeated to the duration (``devtools.sample_bag.lockstep_rows``), and
copies it ``--bags`` times; then runs :func:`wheelrail_monitor.app.fleet.fleet` over them on
1 and on 2 worker processes, alternately (and which one first), ``--repeat`` times each, and prints side by side the
whole wall time (cluster start-up and outputs included) and the compute part (first bag
submitted to last result back), the speed-up (target: 2 workers >= 1.7x faster) and the hours
of data per second per worker.

Usage: ``.venv/bin/python bench/bench_fleet.py [--bags 16] [--duration 600] [--repeat 2] [--dir DIR --reuse]``
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from wheelrail_monitor.app.fleet import FleetResult, fleet  # noqa: E402
from wheelrail_monitor.devtools.route_bag import Route, write_route_bag  # noqa: E402
from wheelrail_monitor.devtools.sample_bag import lockstep_rows  # noqa: E402


def _rows(sim: float, duration: float, rate: float) -> list[tuple[float | str, ...]]:
    """A lockstep run of ``sim`` s (dry, C_H, C_F, dry rail; the anti-slip controller at the
    peak) repeated to ``duration``, with the wheel speeds and controller states the graph records."""
    segs = [
        {"start": 0.0, "curve": "C_A"},
        {"start": sim / 4, "curve": "C_H"},
        {"start": sim / 2, "curve": "C_F"},
        {"start": 3 * sim / 4, "curve": "C_A"},
    ]
    return lockstep_rows({"duration": sim, "seed": 11, "segments": segs}, duration=duration, rate=rate)


def _busy(n: int) -> float:
    """A pure-Python CPU-bound task [s]: the control of how much parallelism the machine gives now."""
    t = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - t


def _control() -> str:
    """Wall time of 8 busy tasks on 1 and on 2 workers of the same kind of cluster."""
    from wheelrail_monitor.app.fleet import _client

    walls = {}
    for w in (1, 2):
        with _client(w, None, 5.0) as c:
            c.submit(_busy, 10, pure=False).result()
            t = time.perf_counter()
            for f in [c.submit(_busy, 4_000_000, pure=False) for _ in range(8)]:
                f.result()
            walls[w] = time.perf_counter() - t
    return (
        f"control, 8 CPU-bound pure-Python tasks: 1 worker {walls[1]:.2f} s, 2 workers {walls[2]:.2f} s "
        f"-> {walls[1] / walls[2]:.2f}x (what the machine's free cores allow now)"
    )


def _load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--bags", type=int, default=16, help="bags in the fleet")
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds per bag")
    ap.add_argument("--rate", type=float, default=200.0, help="IMU rate [Hz]")
    ap.add_argument("--sim", type=float, default=40.0, help="seconds of lockstep simulation, repeated")
    ap.add_argument("--repeat", type=int, default=2, help="runs per worker count (best and median kept)")
    ap.add_argument("--dir", help="work directory (default: a temporary one)")
    ap.add_argument("--reuse", action="store_true", help="keep the bags already in --dir (same options)")
    args = ap.parse_args()

    work = Path(args.dir or tempfile.mkdtemp(prefix="bench_fleet_"))
    bags = work / "bags"
    first = bags / "vehicle_00"
    t0 = time.perf_counter()
    if not (args.reuse and first.is_dir() and len(list(bags.iterdir())) == args.bags):
        shutil.rmtree(bags, ignore_errors=True)
        bags.mkdir(parents=True)
        rows = _rows(args.sim, args.duration, args.rate)
        write_route_bag(first, rows, rate=args.rate, route=Route(52.20, 0.12, 90.0), extra_topics=True, modes=True)
        del rows
        for i in range(1, args.bags):
            dst = bags / f"vehicle_{i:02d}"
            dst.mkdir()
            for f in first.iterdir():  # rosbag2 names the file after its directory
                name = f.name.replace(first.name, dst.name) if f.suffix == ".mcap" else f.name
                shutil.copyfile(f, dst / name)
            meta = dst / "metadata.yaml"
            meta.write_text(meta.read_text().replace(first.name, dst.name))
    size = sum(f.stat().st_size for f in bags.rglob("*.mcap"))
    print(
        f"fleet: {args.bags} bags of {args.duration:g} s at {args.rate:g} Hz with /gnss/fix, "
        f"{size / 2**20:.0f} MiB in all, ready in {time.perf_counter() - t0:.1f} s; cores {os.cpu_count()}",
        flush=True,
    )
    runs: dict[int, list[FleetResult]] = {1: [], 2: []}
    for r in range(args.repeat):
        for w in (1, 2) if r % 2 == 0 else (2, 1):  # alternately first
            before = _load()
            res = fleet(
                [bags], work / f"out_{w}", workers=w, force=True, stream=io.StringIO(), progress_stream=io.StringIO()
            )
            runs[w].append(res)
            assert all(o.ok for o in res.bags), [o.status for o in res.bags if not o.ok]
            print(
                f"  run {r + 1}, {w} worker(s): whole {res.seconds:6.2f} s, compute {res.compute_seconds:6.2f} s, "
                f"{len(res.events)} events (load {before} -> {_load()})",
                flush=True,
            )
    hours = runs[1][0].hours
    best = {w: min(runs[w], key=lambda x: x.seconds) for w in runs}
    bestc = {w: min(x.compute_seconds for x in runs[w]) for w in runs}
    print(f"\n{hours:.2f} h of data ({args.bags} x {args.duration:g} s), best of {args.repeat}:")
    print(
        f"{'workers':>8} {'whole [s]':>10} {'compute [s]':>12} {'h data/s':>9} {'h/s/worker':>11} "
        f"{'x real time/worker':>19}"
    )
    for w in (1, 2):
        rate = hours / bestc[w]
        print(
            f"{w:>8} {best[w].seconds:>10.2f} {bestc[w]:>12.2f} {rate:>9.3f} {rate / w:>11.3f} {rate * 3600 / w:>19.0f}"
        )
    print(
        f"speed-up 2 vs 1 worker: whole {best[1].seconds / best[2].seconds:.2f}x, "
        f"compute {bestc[1] / bestc[2]:.2f}x (target >= 1.7x)"
    )
    print(_control())
    cpu = sorted(o.cpu_seconds for r in runs[1] + runs[2] for o in r.bags)
    cpu_med = cpu[len(cpu) // 2]
    per_bag_h = args.duration / 3600.0
    print(
        f"worker CPU per bag (user+sys, median of {len(cpu)}): {cpu_med:.3f} s "
        f"= {per_bag_h / cpu_med:.3f} h of data per CPU second ({args.duration / cpu_med:.0f}x real time per busy core)"
    )
    per_worker = per_bag_h / cpu_med
    fleet_day = 500 * 10.0
    print(
        f"a 500-vehicle day (10 h each, {fleet_day:g} h of data) at {per_worker:.3f} h per CPU second per worker: "
        f"{fleet_day / per_worker / 3600:.1f} worker-hours; {size / hours / 2**30 * fleet_day:.0f} GiB of bags to read"
    )


if __name__ == "__main__":
    main()
