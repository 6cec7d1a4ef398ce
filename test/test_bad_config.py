"""Bad configuration given to ``wheelrail-monitor run``: exit 2, one line, nothing started.

Table-driven: every case is a command line plus the files it refers to (params files, scenario
files, FIS or wheelset files, written to a temporary directory), and a needle the one error
line must contain (the offending key, value or file). Every case is also given ``--record DIR``
(unless it is about ``--record``/``--replay`` itself), and for every case the test checks

* exit status 2 and exactly one line on stderr, naming the key/value/file, no traceback;
* no child process of the entry script ever appeared (``/proc`` is watched while it runs: a
  node process lives for a second at least, importing rclpy, so a spawned one is seen);
* no process carrying the case's environment marker is left (a marker rather than the
  ``ROS_DOMAIN_ID``: another test session on this host may use the same domain id);
* the bag directory of ``--record`` does not exist afterwards (no partial bag).

The cases run two at a time (each on its own ``ROS_DOMAIN_ID``) in a module fixture; the
parametrised tests then check one case each.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml
from conftest import next_domain_id

from wheelrail_monitor.ros.proctree import children as child_pids
from wheelrail_monitor.ros.proctree import with_env as marked_processes

pytestmark = pytest.mark.graph


def params(node: str, **values: object) -> str:
    """A ROS 2 params file with one node section (YAML flow style, values as given)."""
    return yaml.safe_dump({node: {"ros__parameters": values}})


GOOD_SCENARIO = "duration: 5.0\nsegments:\n  - {start: 0.0, curve: C_A}\n  - {start: 2.0, curve: C_C}\n"


@dataclass(frozen=True)
class Case:
    """One bad configuration: argv (``{d}`` = the case's directory), files to write, needle."""

    id: str
    argv: tuple[str, ...]
    needle: str
    files: dict[str, str] = field(default_factory=dict)
    record: bool = True
    env: dict[str, str] = field(default_factory=dict)


P = ("--params", "{d}/p.yaml")
S = ("--scenario", "{d}/s.yaml")

CASES: list[Case] = [
    # -- params files: names
    Case(
        "unknown-node",
        P,
        "unknown node 'kalman_bnak' (did you mean 'kalman_bank'?)",
        {"p.yaml": params("kalman_bnak", gap_reset=0.2)},
    ),
    Case(
        "unknown-parameter",
        P,
        "unknown parameter 'kalman_bank.gap_rest' (did you mean 'gap_reset'?)",
        {"p.yaml": params("kalman_bank", gap_rest=0.2)},
    ),
    Case(
        "unknown-global-parameter",
        P,
        "unknown parameter '/**.rat' (did you mean 'rate'?)",
        {"p.yaml": params("/**", rat=200.0)},
    ),
    Case(
        "no-ros-parameters",
        P,
        "'kalman_bank' must hold exactly one key 'ros__parameters'",
        {"p.yaml": "kalman_bank:\n  gap_reset: 0.2\n"},
    ),
    Case(
        "params-not-a-mapping",
        P,
        "p.yaml: a params file maps node names",
        {"p.yaml": "- kalman_bank\n- fis_estimator\n"},
    ),
    Case("params-malformed-yaml", P, "p.yaml", {"p.yaml": "kalman_bank: {ros__parameters: {gap_reset: [0.2\n"}),
    Case("params-missing-file", ("--params", "{d}/nowhere.yaml"), "nowhere.yaml: params file not found"),
    # -- params files: types and ranges
    Case(
        "wrong-type-string-for-float",
        P,
        "'kalman_bank.gap_reset' = 'soon' has the wrong type",
        {"p.yaml": params("kalman_bank", gap_reset="soon")},
    ),
    Case(
        "wrong-type-int-for-float",
        P,
        "'kalman_bank.gap_reset' = 1 has the wrong type",
        {"p.yaml": params("kalman_bank", gap_reset=1)},
    ),
    Case(
        "wrong-type-list-for-string",
        P,
        "'fis_estimator.fis_file'",
        {"p.yaml": params("fis_estimator", fis_file=["a", "b"])},
    ),
    Case(
        "wrong-type-float-for-int",
        P,
        "'kalman_bank.decimation' = 2.5 has the wrong type",
        {"p.yaml": params("kalman_bank", decimation=2.5)},
    ),
    Case(
        "wrong-type-string-for-bool",
        P,
        "'wheelset_sim.wait_for_controller' = 'maybe' has the wrong type",
        {"p.yaml": params("wheelset_sim", wait_for_controller="maybe")},
    ),
    Case("out-of-range-yaw-limit", P, "'max_yaw_rate'", {"p.yaml": params("kalman_bank", max_yaw_rate=1000.0)}),
    Case("negative-rate", P, "'rate'", {"p.yaml": params("/**", rate=-200.0)}),
    Case("negative-duration-param", P, "'duration'", {"p.yaml": params("wheelset_sim", duration=-5.0)}),
    Case("zero-window", P, "'window'", {"p.yaml": params("residual_rms", window=0.0)}),
    Case("negative-stale-timeout", P, "'stale_timeout'", {"p.yaml": params("fis_estimator", stale_timeout=-1.0)}),
    Case("zero-crossover", P, "'crossover'", {"p.yaml": params("traction_pi", crossover=0.0)}),
    Case(
        "control-rate-not-dividing",
        P,
        "'control_rate' = 150 Hz must divide",
        {"p.yaml": params("/**", control_rate=150.0)},
    ),
    Case("unknown-curve-param", P, "unknown curve 'C_Q'", {"p.yaml": params("wheelset_sim", curve="C_Q")}),
    Case(
        "unknown-design-curve",
        P,
        "parameter 'design_curves': unknown design curve 'C_Z'",
        {"p.yaml": params("kalman_bank", design_curves=["C_A", "C_Z"])},
    ),
    Case(
        "missing-wheelset-file",
        P,
        "no_wheelset.yaml",
        {"p.yaml": params("/**", wheelset_file="/nonexistent/no_wheelset.yaml")},
    ),
    Case(
        "missing-fis-file", P, "no_fis.yaml", {"p.yaml": params("fis_estimator", fis_file="/nonexistent/no_fis.yaml")}
    ),
    Case(
        "malformed-fis-file",
        P,
        "bad_fis.yaml",
        {"p.yaml": params("fis_estimator", fis_file="{d}/bad_fis.yaml"), "bad_fis.yaml": "inputs: {r1: [\n"},
    ),
    # -- scenario files
    Case("scenario-unknown-key", S, "'duraton'", {"s.yaml": "duraton: 5.0\n"}),
    Case("scenario-unknown-key-did-you-mean", S, "did you mean 'duration'", {"s.yaml": "duraton: 5.0\n"}),
    Case(
        "scenario-unsorted-segments",
        S,
        "'segments[2].start' = 1 must be after",
        {"s.yaml": "duration: 5\nsegments: [{start: 0, curve: C_A}, {start: 2, curve: C_C}, {start: 1, curve: C_B}]\n"},
    ),
    Case(
        "scenario-overlapping-segments",
        S,
        "'segments[1].start' = 0 must be after",
        {"s.yaml": "duration: 5\nsegments: [{start: 0, curve: C_A}, {start: 0, curve: C_C}]\n"},
    ),
    Case("scenario-unknown-curve", S, "unknown curve 'C_Y'", {"s.yaml": "segments: [{start: 0, curve: C_Y}]\n"}),
    Case("scenario-negative-duration", S, "'duration'", {"s.yaml": "duration: -3.0\n"}),
    Case("scenario-wrong-type-duration", S, "'duration'", {"s.yaml": "duration: long\n"}),
    Case("scenario-speed-out-of-range", S, "'speed'", {"s.yaml": "speed: 500.0\n"}),
    Case(
        "scenario-segment-key",
        S,
        "unknown key 'segments[0].strat' (did you mean 'start'?)",
        {"s.yaml": "segments: [{strat: 0, curve: C_A}]\n"},
    ),
    Case(
        "scenario-first-segment-late",
        S,
        "the first segment must start at 0",
        {"s.yaml": "duration: 5\nsegments: [{start: 1, curve: C_A}]\n"},
    ),
    Case(
        "scenario-bad-curve-peak",
        S,
        "peak_adhesion",
        {"s.yaml": "curves: {oily: {peak_adhesion: 2.0}}\nsegments: [{start: 0, curve: oily}]\n"},
    ),
    Case("scenario-malformed-yaml", S, "s.yaml", {"s.yaml": "segments: [{start: 0, curve: C_A}\n"}),
    Case("scenario-missing-file", ("--scenario", "{d}/none.yaml"), "none.yaml"),
    # -- command line
    Case("curve-did-you-mean", ("--curve", "C_Q"), "unknown curve 'C_Q' (did you mean"),
    Case("curve-case", ("--curve", "c_a"), "--curve: unknown curve 'c_a' (did you mean 'C_A'?)"),
    Case(
        "scenario-and-curve",
        (*S, "--curve", "C_A"),
        "--scenario and --curve exclude each other",
        {"s.yaml": GOOD_SCENARIO},
    ),
    Case("negative-duration-cli", ("--duration", "-5"), "--duration"),
    Case("zero-speedup", ("--speedup", "0"), "--speedup"),
    Case("nan-duration", ("--duration", "nan"), "--duration"),
    Case("negative-max-restarts", ("--max-restarts", "-1"), "--max-restarts"),
    Case("unknown-restart-mode", ("--restart", "sometimes"), "--restart"),
    Case("replay-missing-bag", ("--replay", "{d}/no_bag"), "no_bag", record=False),
    Case(
        "record-existing",
        ("--curve", "C_A", "--record", "{d}/existing"),
        "existing: already exists; use --force",
        {"existing/keep.txt": "precious"},
        record=False,
    ),
    Case("domain-id-not-integer", ("--curve", "C_A"), "ROS_DOMAIN_ID='abc'", env={"ROS_DOMAIN_ID": "abc"}),
    Case("domain-id-out-of-range", ("--curve", "C_A"), "ROS_DOMAIN_ID=999", env={"ROS_DOMAIN_ID": "999"}),
]


@dataclass
class Outcome:
    """What one case did."""

    returncode: int
    stdout: str
    stderr: str
    children: set[int]
    domain: int
    leftover: list[int]
    bag: Path | None


def run_case(case: Case, base: Path) -> Outcome:
    d = base / case.id
    d.mkdir(parents=True)
    for name, text in case.files.items():
        f = d / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text.replace("{d}", str(d)), encoding="utf-8")
    argv = [a.replace("{d}", str(d)) for a in case.argv]
    bag = d / "bag" if case.record else None
    if bag is not None:
        argv += ["--record", str(bag)]
    dom = next_domain_id()
    marker = f"{os.getpid()}-{case.id}"
    env = dict(
        os.environ, ROS_DOMAIN_ID=str(dom), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", WHEELRAIL_TEST_CASE=marker
    )
    env.update(case.env)
    proc = subprocess.Popen(
        [sys.executable, "-m", "wheelrail_monitor", "run", "--quiet", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    seen: set[int] = set()
    deadline = time.monotonic() + 20.0  # a bad case that starts the graph
    while proc.poll() is None and time.monotonic() < deadline:
        seen |= set(child_pids(proc.pid))
        time.sleep(0.01)
    if proc.poll() is None:
        proc.kill()
    out, err = proc.communicate(timeout=30)
    return Outcome(proc.returncode, out, err, seen, dom, marked_processes("WHEELRAIL_TEST_CASE", marker), bag)


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Outcome]]:
    base = tmp_path_factory.mktemp("bad_config")
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {c.id: pool.submit(run_case, c, base) for c in CASES}
        yield {k: f.result() for k, f in futures.items()}


def test_there_are_enough_distinct_cases() -> None:
    assert len(CASES) >= 25
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_configuration_exits_2_with_one_line_and_starts_nothing(case: Case, outcomes: dict[str, Outcome]) -> None:
    o = outcomes[case.id]
    lines = [ln for ln in o.stderr.splitlines() if ln.strip()]
    assert o.returncode == 2, (o.returncode, o.stderr[-2000:])
    assert len(lines) == 1, o.stderr
    assert "Traceback" not in o.stderr and "Traceback" not in o.stdout
    assert lines[0].startswith("wheelrail-monitor"), lines[0]
    assert case.needle in lines[0], lines[0]
    assert o.children == set(), f"processes were started: {o.children}"
    assert o.leftover == []
    if o.bag is not None:
        assert not o.bag.exists()


def test_an_existing_bag_is_left_untouched(
    outcomes: dict[str, Outcome], tmp_path_factory: pytest.TempPathFactory
) -> None:
    o = outcomes["record-existing"]
    assert o.returncode == 2
    kept = [p for p in (tmp_path_factory.getbasetemp()).rglob("record-existing/existing/keep.txt")]
    assert len(kept) == 1 and kept[0].read_text() == "precious"
    assert [p.name for p in kept[0].parent.iterdir()] == ["keep.txt"]
