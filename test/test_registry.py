"""One registry: setup.py's console scripts are ``interface.NODES``; ``config/params.yaml``, the
defaults each node declares and the constants of ``analyze`` and the batch estimator agree.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import math
import runpy
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import setuptools  # type: ignore[import-untyped]  # no types-setuptools in requirements.txt
from conftest import next_domain_id
from rclpy.context import Context

from wheelrail_monitor.app import analyze
from wheelrail_monitor.app.analyze import load as analyze_load
from wheelrail_monitor.estimator.kalman import BankConfig
from wheelrail_monitor.estimator.pipeline import EstimatorConfig
from wheelrail_monitor.interface import NODES, PACKAGE
from wheelrail_monitor.paths import config_path
from wheelrail_monitor.ros.context import private_context
from wheelrail_monitor.yamlio import load_yaml

ROOT = Path(__file__).resolve().parent.parent
CLI_SCRIPT = "wheelrail-monitor = wheelrail_monitor.cli:console"


def _setup_kwargs(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """The keyword arguments ``setup.py`` passes to ``setuptools.setup`` (nothing is built)."""
    seen: dict[str, Any] = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: seen.update(kw))
    monkeypatch.chdir(ROOT)
    runpy.run_path(str(ROOT / "setup.py"), run_name="__main__")
    return seen


def test_setup_console_scripts_are_the_node_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    kw = _setup_kwargs(monkeypatch)
    assert kw["name"] == PACKAGE
    scripts = kw["entry_points"]["console_scripts"]
    assert scripts == [CLI_SCRIPT, *(f"{n.name} = {n.module}:main" for n in NODES.values())]


def test_the_installed_console_scripts_are_the_registry() -> None:
    """What ``pip install -e .`` (``make``) installed: reinstall after changing the registry."""
    eps = importlib.metadata.distribution(PACKAGE).entry_points
    installed = {e.name: e.value for e in eps if e.group == "console_scripts"}
    assert installed == {"wheelrail-monitor": "wheelrail_monitor.cli:console"} | {
        n.name: f"{n.module}:main" for n in NODES.values()
    }


@pytest.mark.parametrize("name", list(NODES))
def test_each_registered_node_module_has_main_and_its_class(name: str) -> None:
    info = NODES[name]
    module = importlib.import_module(info.module)
    assert callable(module.main)
    assert isinstance(getattr(module, info.cls), type)


# ---------------------------------------------------------------------------------- parameters
WILDCARD = "/**"
#: What rclpy declares on every node (not ours to document).
RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")


def _params_yaml() -> dict[str, dict[str, Any]]:
    data = load_yaml(config_path("params.yaml"))
    return {str(n): dict(sec["ros__parameters"]) for n, sec in data.items()}


@pytest.fixture(scope="module")
def ros_context_module() -> Iterator[Context]:
    """One private context for the module's node constructions (a domain of the test range)."""
    with private_context(next_domain_id()) as ctx:
        yield ctx


@pytest.fixture(scope="module")
def declared(ros_context_module: Context) -> dict[str, dict[str, Any]]:
    """Node -> parameter -> the default it declares (each node built once, no params file)."""
    out: dict[str, dict[str, Any]] = {}
    for name, info in NODES.items():
        node = getattr(importlib.import_module(info.module), info.cls)(context=ros_context_module)
        try:
            names = [n for n in node.list_parameters([], 0).names if n not in RCLPY_PARAMETERS]
            out[name] = {n: p.value for n, p in zip(names, node.get_parameters(names), strict=True)}
            if "rate" in names:
                r = node.describe_parameter("rate").floating_point_range[0]
                RATE_RANGES[name] = (r.from_value, r.to_value)
        finally:
            node.destroy_node()
    return out


#: Node -> (lo, hi) of its ``rate`` parameter (filled by :func:`declared`).
RATE_RANGES: dict[str, tuple[float, float]] = {}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and math.isclose(a, b, rel_tol=1e-12)
    return bool(a == b) and type(a) is type(b)


@pytest.mark.ros
def test_params_yaml_states_every_declared_default(declared: dict[str, dict[str, Any]]) -> None:
    doc = _params_yaml()
    assert set(doc) == {WILDCARD, *NODES}
    problems = []
    for node, params in declared.items():
        for name, value in params.items():
            documented = doc[node].get(name, doc[WILDCARD].get(name, "<missing>"))
            if not _same(documented, value):
                problems.append(f"{node}.{name}: node declares {value!r}, params.yaml says {documented!r}")
        for name in doc[node]:
            if name not in params:
                problems.append(f"{node}.{name}: in params.yaml, not declared by the node")
    for name in doc[WILDCARD]:
        takers = [n for n, p in declared.items() if name in p]
        if not takers:
            problems.append(f"/**.{name}: in params.yaml, declared by no node")
    assert problems == []


@pytest.mark.ros
def test_analyze_and_the_batch_estimator_use_the_nodes_defaults(declared: dict[str, dict[str, Any]]) -> None:
    kb, rms, fis = declared["kalman_bank"], declared["residual_rms"], declared["fis_estimator"]
    assert analyze.GAP_RESET == kb["gap_reset"] == rms["gap_reset"]
    assert analyze.MAX_YAW_RATE == kb["max_yaw_rate"]
    assert analyze.MAX_LAT_ACC == kb["max_lat_acc"]
    assert analyze.DEFAULT_SPEED == kb["initial_speed"]
    assert RATE_RANGES and set(RATE_RANGES.values()) == {analyze_load.RATE_RANGE}
    est = EstimatorConfig()  # what analyze runs
    assert est.window == rms["window"]
    assert est.torque_window == fis["torque_window"]
    assert kb["rate"] / kb["decimation"] == rms["rate"] / rms["decimation"] == est.output_rate
    bank = BankConfig()
    assert list(bank.design_curves) == kb["design_curves"]
    for name in ("operating_fraction", "model_noise", "track_noise_scale", "speed_min"):
        assert getattr(bank, name) == kb[name], name
    assert rms["filters"] == len(bank.design_curves)
