"""Creep curves: adhesion coefficient against creepage for any rail condition (Polach 2005, eq. 9-10).

Polach's model (O. Polach, Wear 258 (2005) 992-1000) evaluated at a fixed slip velocity
``w = s * V_REF``, so a curve depends on creepage only; any peak from one number by blending
Polach's wet and dry parameter sets and solving ``mu0``; combined slip ``s = hypot(sx, sy)``.
The equations, the choices and the solved built-in curves: ``docs/model.md``, section 2.

The curves the default configuration builds are not solved at run time: :func:`curve_from_peak`
and :meth:`CreepCurve.creep_at_fraction` look their exact inputs up in :mod:`.creep_table`
(the solver's own results, bit for bit, so that ``analyze`` need not import scipy.optimize);
any other input is solved. Regenerate the table with
``python -m wheelrail_monitor.devtools.creep_table > wheelrail_monitor/plant/creep_table.py``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.plant import creep_table
from wheelrail_monitor.yamlio import check_keys, get_float, require_mapping

__all__ = [
    "V_REF",
    "PEAK_MIN",
    "PEAK_MAX",
    "PolachParams",
    "DRY",
    "WET",
    "CreepCurve",
    "curve_from_peak",
    "builtin_curves",
    "BUILTIN_PEAKS",
    "curves_from_mapping",
    "describe",
]

#: Reference speed [m/s] at which Polach's slip-velocity decay is evaluated (w = s * V_REF).
V_REF: float = 30.0
#: Range of peak adhesion coefficients a curve may be built for.
PEAK_MIN: float = 0.02
PEAK_MAX: float = 0.45
#: Default contact stiffness per unit creepage, Polach's c_s = (2/3) C pi a^2 b / Q [-], valued
#: from Kalker's linear theory for config/wheelset.yaml (docs/model.md, section 2).
C_S_DEFAULT: float = 141.0


@dataclass(frozen=True, slots=True)
class PolachParams:
    """Shape parameters of Polach's model.

    Attributes
    ----------
    mu0 : float
        Maximum friction coefficient at zero slip velocity [-].
    kA, kS : float
        Reduction factors in the area of adhesion and of slip [-].
    A : float
        Ratio of limit friction at infinite slip velocity to mu0 [-].
    B : float
        Exponential friction decrease rate [s/m].
    """

    mu0: float
    kA: float
    kS: float
    A: float
    B: float


#: Polach (2005), Table 2 / Fig. 6: dry rail.
DRY = PolachParams(mu0=0.55, kA=1.00, kS=0.40, A=0.40, B=0.60)
#: Polach (2005), Table 2 / Fig. 6: wet rail.
WET = PolachParams(mu0=0.30, kA=0.30, kS=0.10, A=0.40, B=0.20)

#: The paper's curves and their peak adhesion (CONTRACT section 4).
BUILTIN_PEAKS: dict[str, float] = {
    "C_A": 0.40,
    "C_E": 0.35,
    "C_F": 0.25,
    "C_B": 0.20,
    "C_G": 0.15,
    "C_C": 0.10,
    "C_D": 0.05,
    "C_H": 0.03,
    "C_L": 0.03,
}


def _force_ratio(s: float, p: PolachParams, c_s: float) -> float:
    """F/Q for total creepage ``s >= 0`` (Polach eq. 9-10, creep-only decay)."""
    mu = p.mu0 * ((1.0 - p.A) * math.exp(-p.B * s * V_REF) + p.A)
    eps = c_s * s / mu
    ka = p.kA * eps
    return (2.0 * mu / math.pi) * (ka / (1.0 + ka * ka) + math.atan(p.kS * eps))


def _peak(p: PolachParams, c_s: float) -> tuple[float, float]:
    """(peak creepage, peak F/Q) of a parameter set, by a log grid then bounded refinement."""
    # scipy.optimize is imported lazily here and below: 0.14-0.4 s of start-up that the processes
    # building only tabled curves (analyze, the estimator nodes, the CLI) do not pay.
    from scipy.optimize import minimize_scalar

    grid = np.logspace(-5, -0.7, 400)
    vals = [_force_ratio(float(s), p, c_s) for s in grid]
    i = int(np.argmax(vals))
    lo = float(grid[max(i - 1, 0)])
    hi = float(grid[min(i + 1, len(grid) - 1)])
    res = minimize_scalar(
        lambda s: -_force_ratio(s, p, c_s), bounds=(lo, hi), method="bounded", options={"xatol": 1e-10}
    )
    return float(res.x), -float(res.fun)


@dataclass(frozen=True)
class CreepCurve:
    """One rail condition: adhesion coefficient versus creepage.

    Build with :func:`curve_from_peak`; the constructor takes already-solved parameters.

    Attributes
    ----------
    name : str
        Curve name (e.g. ``"C_A"``).
    peak_adhesion : float
        Requested peak of ``F/Q`` over creepage [-]; the curve attains it within 1e-6.
    params : PolachParams
        Solved Polach parameters.
    c_s : float
        Contact stiffness per unit creepage [-].
    peak_creep : float
        Creepage at the peak [-].
    """

    name: str
    peak_adhesion: float
    params: PolachParams
    c_s: float = C_S_DEFAULT
    peak_creep: float = field(default=0.0)

    # -- scalar fast paths used by the simulator (pure float arithmetic) --------------
    def ratio(self, s: float) -> float:
        """Adhesion coefficient ``F/Q`` at total creepage ``s >= 0`` [-]."""
        return _force_ratio(s, self.params, self.c_s)

    def ratio_over_creep(self, s: float) -> float:
        """``F / (Q s)`` at total creepage ``s >= 0``, finite at ``s = 0`` (the initial slope).

        Written without the division so that combined-slip forces ``Fx = Q sx * this`` are
        smooth through zero creepage.
        """
        p = self.params
        mu = p.mu0 * ((1.0 - p.A) * math.exp(-p.B * s * V_REF) + p.A)
        eps = self.c_s * s / mu
        ka = p.kA * eps
        ks = p.kS * eps
        atanc = math.atan(ks) / ks if ks > 1e-8 else 1.0 - ks * ks / 3.0
        return (2.0 * self.c_s / math.pi) * (p.kA / (1.0 + ka * ka) + p.kS * atanc)

    @property
    def initial_slope(self) -> float:
        """d(F/Q)/ds at s = 0 [-]: ``(2/pi) c_s (kA + kS)``."""
        return 2.0 * self.c_s * (self.params.kA + self.params.kS) / math.pi

    # -- vectorised access --------------------------------------------------------------
    def adhesion(self, creep: ArrayLike) -> NDArray[np.float64]:
        """Adhesion coefficient for an array of creepages (sign-symmetric) [-]."""
        s = np.abs(np.asarray(creep, dtype=np.float64))
        p = self.params
        mu = p.mu0 * ((1.0 - p.A) * np.exp(-p.B * s * V_REF) + p.A)
        eps = self.c_s * s / mu
        ka = p.kA * eps
        out = (2.0 * mu / np.pi) * (ka / (1.0 + ka * ka) + np.arctan(p.kS * eps))
        return np.sign(np.asarray(creep, dtype=np.float64)) * out

    def slope(self, s: float, *, h: float = 1e-7) -> float:
        """Tangent d(F/Q)/ds at creepage ``s`` (central difference) [-]."""
        if s < h:
            return self.initial_slope if s <= 0 else (self.ratio(s + h) - self.ratio(s)) / h
        return (self.ratio(s + h) - self.ratio(s - h)) / (2.0 * h)

    def creep_at_fraction(self, fraction: float) -> float:
        """Creepage on the rising side where ``F/Q = fraction * peak`` (0 < fraction <= 1)."""
        if not 0.0 < fraction <= 1.0:
            raise ConfigError(f"fraction must be in (0, 1], got {fraction}")
        if fraction == 1.0:
            return self.peak_creep
        tabled = _tabled_fraction(self, fraction)
        return _solve_fraction(self, fraction) if tabled is None else tabled


def _solve_fraction(curve: CreepCurve, fraction: float) -> float:
    """:meth:`CreepCurve.creep_at_fraction` by solving (Brent); ``0 < fraction < 1``."""
    target = fraction * curve.peak_adhesion
    from scipy.optimize import brentq  # lazy: start-up time (see _peak)

    return float(brentq(lambda s: curve.ratio(s) - target, 0.0, curve.peak_creep, xtol=1e-12))


def _blend(peak: float) -> PolachParams:
    """Shape for a requested peak: linear blend of WET and DRY between their own peaks."""
    p_wet = _peak(WET, C_S_DEFAULT)[1]
    p_dry = _peak(DRY, C_S_DEFAULT)[1]
    t = min(max((peak - p_wet) / (p_dry - p_wet), 0.0), 1.0)

    def lerp(a: float, b: float) -> float:
        return a + t * (b - a)

    return PolachParams(
        mu0=lerp(WET.mu0, DRY.mu0),
        kA=lerp(WET.kA, DRY.kA),
        kS=lerp(WET.kS, DRY.kS),
        A=lerp(WET.A, DRY.A),
        B=lerp(WET.B, DRY.B),
    )


def curve_from_peak(name: str, peak_adhesion: float, *, c_s: float = C_S_DEFAULT) -> CreepCurve:
    """Build the creep curve of a rail condition from its peak adhesion alone.

    Parameters
    ----------
    name : str
        Curve name.
    peak_adhesion : float
        Peak adhesion coefficient, in [PEAK_MIN, PEAK_MAX] = [0.02, 0.45].
    c_s : float, keyword-only
        Contact stiffness per unit creepage [-].

    Raises
    ------
    ConfigError
        If the peak is out of range or not a finite number.

    Notes
    -----
    A (peak, c_s) of :mod:`.creep_table` (the default configuration's curves) is looked up, with
    the solver's own bits; any other is solved (scipy.optimize, imported then).
    """
    if (
        not isinstance(peak_adhesion, (int, float))
        or isinstance(peak_adhesion, bool)
        or not math.isfinite(peak_adhesion)
    ):
        raise ConfigError(f"curve '{name}': peak_adhesion must be a number, got {peak_adhesion!r}")
    if not PEAK_MIN <= peak_adhesion <= PEAK_MAX:
        raise ConfigError(f"curve '{name}': peak_adhesion = {peak_adhesion!r} is out of range [{PEAK_MIN}, {PEAK_MAX}]")
    peak = float(peak_adhesion)
    solved = _tabled(peak, c_s)
    params, s_peak = _solve(peak, c_s) if solved is None else solved
    return CreepCurve(name=name, peak_adhesion=peak, params=params, c_s=c_s, peak_creep=s_peak)


def _solve(peak_adhesion: float, c_s: float) -> tuple[PolachParams, float]:
    """(Polach parameters, peak creepage) of the curve of a peak by solving: blend, then Brent for mu0."""
    shape = _blend(peak_adhesion)
    from scipy.optimize import brentq  # lazy: start-up time (see _peak)

    def peak_error(mu0: float) -> float:
        return _peak(PolachParams(mu0, shape.kA, shape.kS, shape.A, shape.B), c_s)[1] - peak_adhesion

    mu0 = float(brentq(peak_error, 0.2 * peak_adhesion, 5.0 * peak_adhesion, xtol=1e-12))
    params = PolachParams(mu0, shape.kA, shape.kS, shape.A, shape.B)
    s_peak, _ = _peak(params, c_s)
    return params, s_peak


def _table_applies() -> bool:
    """Whether :mod:`.creep_table` was solved with this module's model inputs (exact equality)."""
    t = creep_table
    return (
        (V_REF, C_S_DEFAULT) == (t.V_REF, t.C_S_DEFAULT) and DRY == PolachParams(*t.DRY) and WET == PolachParams(*t.WET)
    )


def _tabled(peak_adhesion: float, c_s: float) -> tuple[PolachParams, float] | None:
    """What :func:`_solve` returns for these exact inputs, from the table; None if not tabled."""
    row = creep_table.CURVES.get((peak_adhesion, c_s))
    if row is None or not _table_applies():
        return None
    mu0, kA, kS, A, B, s_peak = row
    return PolachParams(mu0, kA, kS, A, B), s_peak


def _tabled_fraction(curve: CreepCurve, fraction: float) -> float | None:
    """What :func:`_solve_fraction` returns, from the table, if ``curve`` is a tabled curve; else None."""
    key = (curve.peak_adhesion, curve.c_s)
    s = creep_table.FRACTIONS.get((*key, fraction))
    solved = _tabled(*key) if s is not None else None
    if solved is None or solved != (curve.params, curve.peak_creep):
        return None
    return s


_BUILTIN_CACHE: dict[str, CreepCurve] = {}


def builtin_curves() -> dict[str, CreepCurve]:
    """The paper's curves C_A ... C_H, C_L (peaks in :data:`BUILTIN_PEAKS`), built once."""
    if not _BUILTIN_CACHE:
        for name, peak in BUILTIN_PEAKS.items():
            _BUILTIN_CACHE[name] = curve_from_peak(name, peak)
    return dict(_BUILTIN_CACHE)


_CURVE_KEYS = ("peak_adhesion", "c_s")


def curves_from_mapping(mapping: Any, *, where: str = "curves") -> dict[str, CreepCurve]:
    """Parse the ``curves:`` section of a scenario (name -> {peak_adhesion, [c_s]}).

    A curve needs only ``peak_adhesion``; ``c_s`` (contact stiffness per unit creepage) is the
    one optional shape key. Names must not shadow a built-in curve.
    """
    m = require_mapping(mapping, where)
    out: dict[str, CreepCurve] = {}
    for name, spec in m.items():
        key = f"{where}.{name}"
        if name in BUILTIN_PEAKS:
            raise ConfigError(f"'{key}': a built-in curve of that name exists; choose another name")
        spec_m = require_mapping(spec, key)
        check_keys(spec_m, _CURVE_KEYS, key)
        peak = get_float(spec_m, "peak_adhesion", None, key, lo=PEAK_MIN, hi=PEAK_MAX)
        c_s = get_float(spec_m, "c_s", C_S_DEFAULT, key, lo=1.0, hi=1e4)
        out[name] = curve_from_peak(name, peak, c_s=c_s)
    return out


def describe(curves: Mapping[str, CreepCurve]) -> str:
    """A small text table of curves (name, peak, peak creepage, initial slope)."""
    lines = [f"{'curve':<10} {'peak':>6} {'s_peak %':>9} {'slope0':>8}"]
    for c in curves.values():
        lines.append(f"{c.name:<10} {c.peak_adhesion:>6.3f} {100 * c.peak_creep:>9.3f} {c.initial_slope:>8.1f}")
    return "\n".join(lines)
