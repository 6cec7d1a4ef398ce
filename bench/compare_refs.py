"""Benchmarks of two commits side by side in one run (issue 9: no figure worse by more than 5 %).

Exports ``--base`` (default: the tree before the restructure) into a temporary directory and runs
each benchmark once for it and once for the working tree, alternately, on the same interpreter
and virtual environment (``PYTHONPATH`` puts the exported package first; node processes inherit
it). Prints the figure lines of each run next to each other.

    .venv/bin/python bench/compare_refs.py [--base 16b9d9e] [--only pipeline fis analyze fleet graph]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name -> (script, arguments, regular expression of the lines that carry the figures)
BENCHES: dict[str, tuple[str, list[str], str]] = {
    "pipeline": ("bench/bench_pipeline.py", ["--duration", "120", "--repeat", "3"], r"x\)|batch / lockstep|real time"),
    "fis": ("bench/bench_fis.py", ["--batch", "100000", "--single", "300"], r"evaluations|us\b|ratio"),
    "analyze": (
        "bench/bench_analyze.py",
        ["--duration", "600", "--repeat", "3"],
        r"simulated seconds per wall second|best .* s|cpu",
    ),
    "fleet": (
        "bench/bench_fleet.py",
        ["--bags", "16", "--duration", "600", "--repeat", "2"],
        r"speed-up|worker CPU per bag|^\s+[12]\s+\d|control",
    ),
    "graph": (
        "bench/bench_graph.py",
        ["--rates", "1000", "--duration", "30", "--no-probes"],
        r"p99|lost|% of one core|cpu|CPU",
    ),
}


def export(ref: str, into: Path) -> Path:
    """``git archive ref`` unpacked into ``into``; returns the tree's root."""
    tar = into / "tree.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(tar), ref], check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(into / "tree", filter="data")
    return into / "tree"


def run(tree: Path, script: str, args: list[str], cache: Path) -> tuple[str, float]:
    """One benchmark of ``tree``; its processes keep their bytecode under ``cache`` (as an
    installed package has it; this container sets ``PYTHONDONTWRITEBYTECODE``)."""
    env = dict(os.environ, PYTHONPATH=str(tree), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPYCACHEPREFIX"] = str(cache)
    env.setdefault("ROS_DOMAIN_ID", "97")
    t = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(tree / script), *args], cwd=tree, env=env, capture_output=True, text=True, check=False
    )
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        return f"FAILED ({proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}", wall
    return proc.stdout, wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="16b9d9e", help="commit to compare against")
    ap.add_argument("--only", nargs="+", choices=list(BENCHES), default=list(BENCHES))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="compare_refs_") as tmp:
        base = export(args.base, Path(tmp))
        trees = {f"base {args.base}": base, "working tree": ROOT}
        for name in args.only:
            script, bargs, pattern = BENCHES[name]
            print(f"=== {name}: {script} {' '.join(bargs)}")
            for label, tree in trees.items():
                if not (tree / script).is_file():
                    print(f"--- {label}: {script} missing")
                    continue
                out, wall = run(tree, script, bargs, Path(tmp) / f"pycache-{label.split()[0]}")
                print(f"--- {label} ({wall:.0f} s)")
                for line in out.splitlines():
                    if re.search(pattern, line):
                        print("   ", line.strip())
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
