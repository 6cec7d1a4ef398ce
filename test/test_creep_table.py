"""The solved-curve table (plant/creep_table.py): bit-identical to solving, and what it spares.

Every entry is re-solved with scipy.optimize and compared with ``==`` (exact bits), so a change
of the solver, the model or its inputs breaks a test here instead of silently changing numbers;
the checked-in file must be what the generator prints now. Inputs outside the table are still
solved, by the old code path; ``analyze`` and the estimator's default curves no longer import
scipy.optimize (issue 13: start-up time).
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest
from scipy.optimize import brentq

from wheelrail_monitor.devtools import creep_table as gen
from wheelrail_monitor.estimator.early import EarlyConfig
from wheelrail_monitor.estimator.kalman import BankConfig
from wheelrail_monitor.plant import creep, creep_table
from wheelrail_monitor.plant.creep import BUILTIN_PEAKS, C_S_DEFAULT, CreepCurve, PolachParams, curve_from_peak

REPO = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")


def _old_curve_from_peak(name: str, peak: float, c_s: float = C_S_DEFAULT) -> CreepCurve:
    """``curve_from_peak`` as it was before the table (blend, Brent for mu0, peak search)."""
    shape = creep._blend(peak)

    def peak_error(mu0: float) -> float:
        return creep._peak(PolachParams(mu0, shape.kA, shape.kS, shape.A, shape.B), c_s)[1] - peak

    mu0 = float(brentq(peak_error, 0.2 * peak, 5.0 * peak, xtol=1e-12))
    params = PolachParams(mu0, shape.kA, shape.kS, shape.A, shape.B)
    s_peak, _ = creep._peak(params, c_s)
    return CreepCurve(name=name, peak_adhesion=peak, params=params, c_s=c_s, peak_creep=s_peak)


def _old_creep_at_fraction(curve: CreepCurve, fraction: float) -> float:
    target = fraction * curve.peak_adhesion
    return float(brentq(lambda s: curve.ratio(s) - target, 0.0, curve.peak_creep, xtol=1e-12))


def test_table_was_solved_with_this_model() -> None:
    assert creep._table_applies()
    assert (creep_table.V_REF, creep_table.C_S_DEFAULT) == (creep.V_REF, creep.C_S_DEFAULT)
    assert PolachParams(*creep_table.DRY) == creep.DRY and PolachParams(*creep_table.WET) == creep.WET


@pytest.mark.parametrize("key", list(creep_table.CURVES))
def test_every_curve_entry_equals_the_solver_exactly(key: tuple[float, float]) -> None:
    assert creep_table.CURVES[key] == gen.solve_curve(*key)
    old = _old_curve_from_peak("x", *key)
    assert curve_from_peak("x", key[0], c_s=key[1]) == old


@pytest.mark.parametrize("key", list(creep_table.FRACTIONS))
def test_every_fraction_entry_equals_the_solver_exactly(key: tuple[float, float, float]) -> None:
    peak, c_s, fraction = key
    assert creep_table.FRACTIONS[key] == gen.solve_fraction(peak, c_s, fraction)
    curve = curve_from_peak("x", peak, c_s=c_s)
    assert curve.creep_at_fraction(fraction) == _old_creep_at_fraction(curve, fraction) == creep_table.FRACTIONS[key]


def test_table_covers_the_default_configuration() -> None:
    keys = {(pk, C_S_DEFAULT) for pk in BUILTIN_PEAKS.values()} | {(pk, C_S_DEFAULT) for _, pk in EarlyConfig().designs}
    assert keys <= set(creep_table.CURVES)
    assert {(*k, BankConfig().operating_fraction) for k in keys} <= set(creep_table.FRACTIONS)


def test_checked_in_table_is_the_generators_output() -> None:
    assert Path(creep_table.__file__).read_text(encoding="utf-8") == gen.table_source(), (
        "plant/creep_table.py is stale: python -m wheelrail_monitor.devtools.creep_table > "
        "wheelrail_monitor/plant/creep_table.py"
    )


@pytest.mark.parametrize(("peak", "c_s"), [(0.33, C_S_DEFAULT), (0.4, 200.0), (0.02, C_S_DEFAULT), (0.45, 90.0)])
def test_input_outside_the_table_is_solved_as_before(peak: float, c_s: float) -> None:
    assert (peak, c_s) not in creep_table.CURVES
    c = curve_from_peak("x", peak, c_s=c_s)
    assert c == _old_curve_from_peak("x", peak, c_s)
    assert abs(c.ratio(c.peak_creep) - peak) < 1e-6
    for f in (0.99, 0.7):
        assert c.creep_at_fraction(f) == _old_creep_at_fraction(c, f)


def test_fraction_outside_the_table_is_solved() -> None:
    c = curve_from_peak("C_A", 0.4)
    assert (0.4, C_S_DEFAULT, 0.8) not in creep_table.FRACTIONS
    assert c.creep_at_fraction(0.8) == _old_creep_at_fraction(c, 0.8)
    assert c.creep_at_fraction(0.8) < c.creep_at_fraction(0.99) < c.peak_creep


def test_tabled_key_with_other_parameters_is_solved() -> None:
    """A hand-built curve with a tabled (peak, c_s) but its own shape does not get the table's creepage."""
    c = curve_from_peak("C_A", 0.4)
    other = dataclasses.replace(c, params=dataclasses.replace(c.params, mu0=c.params.mu0 * 1.01))
    assert other.creep_at_fraction(0.99) == _old_creep_at_fraction(other, 0.99) != c.creep_at_fraction(0.99)


def test_table_unused_when_the_model_inputs_change(monkeypatch: pytest.MonkeyPatch) -> None:
    tabled = curve_from_peak("x", 0.25)
    monkeypatch.setattr(creep, "DRY", dataclasses.replace(creep.DRY, kS=0.41))
    assert not creep._table_applies()
    c = curve_from_peak("x", 0.25)
    assert c == _old_curve_from_peak("x", 0.25) and c != tabled


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys; print(' '.join(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=ENV,
        timeout=120,
        check=True,
    )
    return set(out.stdout.splitlines()[-1].split())


def test_default_curves_do_not_import_scipy_optimize() -> None:
    mods = _modules_after(
        "from wheelrail_monitor.plant.creep import builtin_curves, curve_from_peak\n"
        "from wheelrail_monitor.estimator.early import EarlyConfig\n"
        "from wheelrail_monitor.estimator.kalman import BankConfig\n"
        "cs = builtin_curves()\n"
        "[cs[n].creep_at_fraction(BankConfig().operating_fraction) for n in cs]\n"
        "[curve_from_peak(n, p) for n, p in EarlyConfig().designs]"
    )
    assert "wheelrail_monitor.plant.creep" in mods and "scipy.optimize" not in mods
    assert "scipy.optimize" in _modules_after(
        "from wheelrail_monitor.plant.creep import curve_from_peak\ncurve_from_peak('x', 0.33)"
    )


def test_analyze_does_not_import_scipy_optimize(tmp_path: Path) -> None:
    """The whole ``analyze`` of a shipped sample bag, default configuration (the CLI's main,
    which returns: the process entry would end the process before the modules are listed)."""
    mods = _modules_after(
        "from wheelrail_monitor.cli import main\n"
        f"assert main(['analyze', {str(REPO / 'bags' / 'sample_C_A')!r}, '--out', {str(tmp_path / 'out')!r}]) == 0"
    )
    assert (tmp_path / "out" / "estimate.csv").is_file()
    assert "wheelrail_monitor.estimator.kalman" in mods and "scipy.optimize" not in mods
