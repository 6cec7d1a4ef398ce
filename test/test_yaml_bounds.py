"""Configuration YAML is bounded and strict (issue 14, points 8 and 12): an alias bomb, a
5,000-deep nesting and a repeated key are each one line and exit 2, at once."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.yamlio import MAX_DEPTH, MAX_NODES, WITH_LIBYAML, parse_yaml

REPO = Path(__file__).resolve().parents[1]
#: Both loaders: libyaml's (what runs where PyYAML has it) and the pure-Python reference.
LOADERS = [
    pytest.param(True, id="libyaml", marks=pytest.mark.skipif(not WITH_LIBYAML, reason="PyYAML without libyaml")),
    pytest.param(False, id="python"),
]


def _block(levels: int, leaf: str = "1") -> str:
    """``levels`` nested block mappings (``k0:``, ``k1:`` ...), the innermost with ``leaf: <leaf>``."""
    lines = [f"{'  ' * i}k{i}:" for i in range(levels - 1)]
    return "\n".join([*lines, f"{'  ' * (levels - 1)}leaf: {leaf}"]) + "\n"


def _bomb(levels: int = 9, width: int = 10) -> str:
    names = [f"l{i}" for i in range(levels)]
    lines = [f"{names[0]}: &{names[0]} [{', '.join(['x'] * width)}]"]
    for prev, name in zip(names, names[1:], strict=False):
        lines.append(f"{name}: &{name} [{', '.join([f'*{prev}'] * width)}]")
    return "\n".join(lines) + "\n"


CASES = {
    "alias bomb": (_bomb(), f"aliases expand to more than {MAX_NODES} nodes"),
    "deep nesting": ("a: " + "[" * 5000 + "]" * 5000 + "\n", f"nesting deeper than {MAX_DEPTH} levels"),
    "duplicate key": ("duration: 5\nspeed: 20\nduration: 50\n", "duplicate key 'duration' (first on line 1)"),
}


@pytest.mark.parametrize("libyaml", LOADERS)
@pytest.mark.parametrize("case", list(CASES))
def test_parse_refuses(case: str, libyaml: bool) -> None:
    text, message = CASES[case]
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_yaml(text, name="s.yaml", libyaml=libyaml)


@pytest.mark.parametrize("libyaml", LOADERS)
def test_aliases_within_bounds_and_merge_keys_still_work(libyaml: bool) -> None:
    assert parse_yaml(_bomb(levels=3), libyaml=libyaml) is not None  # 10 + 100 + 1000 nodes
    got = parse_yaml("base: &b {x: 1, y: 2}\nd: {<<: *b, x: 3}\n", libyaml=libyaml)
    assert got["d"] == {"x": 3, "y": 2}
    deep = "a: " + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1) + "\n"  # the mapping and MAX_DEPTH - 1 lists
    assert parse_yaml(deep, libyaml=libyaml) is not None
    too_deep = "a: " + "[" * MAX_DEPTH + "]" * MAX_DEPTH + "\n"
    with pytest.raises(ConfigError, match="nesting deeper"):
        parse_yaml(too_deep, libyaml=libyaml)


def test_the_two_loaders_agree() -> None:
    """libyaml's loader gives the package's configuration files, YAML 1.2 floats and the
    malformed documents' places exactly as the pure-Python one."""
    assert WITH_LIBYAML  # PyYAML's wheels are built with it: the fast loader is the one that runs
    texts = [p.read_text() for p in sorted((REPO / "config").glob("*.yaml"))]
    texts += ["a: 8.0e6\nb: 1e-3\nc: .5\nd: 1_000\ne: -.inf\nf: 0x10\ng: 1.5.2\nh: yes\n", "- [1, {a: b}]\n"]
    for text in texts:
        assert parse_yaml(text, libyaml=True) == parse_yaml(text, libyaml=False)
    # the depth bound counts every node, a collection's scalars and aliases one level below it
    nested = ["a: " + "[" * n + "1" + "]" * n + "\n" for n in (MAX_DEPTH - 2, MAX_DEPTH - 1, MAX_DEPTH)]
    nested += [_block(n) for n in (MAX_DEPTH - 2, MAX_DEPTH - 1, MAX_DEPTH, 1000)]
    nested += ["x: &x 1\na: " + "[" * (MAX_DEPTH - 1) + "*x" + "]" * (MAX_DEPTH - 1) + "\n"]
    for text in nested:
        outcome = []
        for libyaml in (True, False):
            try:
                outcome.append(("ok", parse_yaml(text, name="d.yaml", libyaml=libyaml)))
            except ConfigError as exc:
                outcome.append(("refused", str(exc)))
        assert outcome[0] == outcome[1], (text[:80], outcome[0][1], outcome[1][1])
    # the mapping, 62 lists and the scalar: 64 levels, taken; one list more, refused
    assert parse_yaml(nested[0]) is not None
    with pytest.raises(ConfigError, match="nesting deeper"):
        parse_yaml(nested[1])
    for bad in ["a: [1, 2\n", "a: b: c\n", "a:\n\t- 1\n"]:
        with pytest.raises(ConfigError) as c_err:
            parse_yaml(bad, name="x.yaml", libyaml=True)
        with pytest.raises(ConfigError) as py_err:
            parse_yaml(bad, name="x.yaml", libyaml=False)
        where = str(py_err.value).split(":")[1]
        assert str(c_err.value).startswith(f"x.yaml:{where}"), (str(c_err.value), str(py_err.value))


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("option", ["--scenario", "--params"])
def test_run_exits_2_with_one_line(tmp_path: Path, case: str, option: str, ros_domain: int) -> None:
    text, message = CASES[case]
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    t = time.monotonic()
    # --params files are checked before anything starts (and --physics-only reads none)
    extra = ["--physics-only"] if option == "--scenario" else ["--duration", "0.5"]
    res = subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", "run", option, str(f), *extra],
        capture_output=True,
        text=True,
        timeout=60,
        env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"),
    )
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert message in res.stderr and str(f) in res.stderr
    assert time.monotonic() - t < 30


def test_a_file_that_is_not_a_fis_is_named_not_dumped(tmp_path: Path) -> None:
    from wheelrail_monitor.estimator.fis import load_fis

    f = tmp_path / "notes.yaml"
    f.write_text("this is a long note about something else entirely " * 50 + "\n")
    with pytest.raises(ConfigError) as info:
        load_fis(f)
    assert str(f) in str(info.value) and len(str(info.value)) < 200
