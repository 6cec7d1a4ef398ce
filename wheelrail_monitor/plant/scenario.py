"""Scenario files (CONTRACT sections 4, 7, 8): duration, speed, seed, rail-condition segments,
curves; the driver's demand, the true vehicle, the sensor errors and the route.

Every key is optional; missing ones take the defaults passed in (normally from the
parameters). Without ``demand``, ``vehicle``, ``sensors`` and ``route`` a scenario is what it was
before them (full traction, every parameter exact). Validation names the offending key: unknown
keys (with "did you mean"), wrong types, out-of-range values, unknown curve names, unsorted or
duplicate segment starts, a first segment that does not start at 0, a segment starting after the
end of the run. ``docs/model.md`` sections 10-13 describe the new keys.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from wheelrail_monitor.errors import ConfigError, ScenarioError
from wheelrail_monitor.plant.creep import BUILTIN_PEAKS, CreepCurve, builtin_curves, curves_from_mapping
from wheelrail_monitor.yamlio import (
    check_keys,
    did_you_mean,
    get_bool,
    get_float,
    get_int,
    get_str,
    load_yaml,
    require_mapping,
    shown,
)

__all__ = [
    "Segment",
    "Demand",
    "VehicleTruth",
    "SensorErrors",
    "Route",
    "Scenario",
    "scenario_from_mapping",
    "load_scenario",
    "single_curve",
    "rescenario",
    "DEMAND_MAX",
    "VEHICLE_RANGES",
    "SENSOR_RANGES",
]

_KEYS = ("duration", "speed", "seed", "segments", "curves", "demand", "vehicle", "sensors", "route")
#: Largest traction or braking demand, as a fraction of the axle load [-] (beyond any adhesion).
DEMAND_MAX = 1.0
#: ``vehicle:`` keys and their ranges (true / configured).
VEHICLE_RANGES: dict[str, tuple[float, float]] = {
    "axle_load_factor": (0.5, 1.5),
    "wheel_radius_factor": (0.9, 1.1),
}
#: ``sensors:`` numeric keys and their ranges (units in :class:`SensorErrors`).
SENSOR_RANGES: dict[str, tuple[float, float]] = {
    "gyro_bias": (-0.1, 0.1),
    "accel_bias": (-1.0, 1.0),
    "torque_gain": (0.5, 1.5),
    "torque_offset": (-1.0e4, 1.0e4),
    "speed_gain": (0.8, 1.2),
}
_ROUTE_RANGES: dict[str, tuple[float, float]] = {
    "latitude": (-85.0, 85.0),
    "longitude": (-180.0, 180.0),
    "heading": (0.0, 360.0),
    "altitude": (-500.0, 9000.0),
}
SPEED_RANGE = (1.0, 120.0)
DURATION_MAX = 24 * 3600.0


@dataclass(frozen=True, slots=True)
class Segment:
    """A rail condition from ``start`` [s] until the next segment starts."""

    start: float
    curve: str


@dataclass(frozen=True, slots=True)
class Demand:
    """The driver's demand from ``start`` [s] until the next entry starts.

    Attributes
    ----------
    start : float
        Start time [s].
    value : float
        Longitudinal force demanded at the wheelset as a fraction of the axle load [-]:
        ``> 0`` traction, ``< 0`` braking, ``0`` coasting.
    """

    start: float
    value: float

    @property
    def kind(self) -> str:
        """``"traction"``, ``"brake"`` or ``"coast"``."""
        return "traction" if self.value > 0 else "brake" if self.value < 0 else "coast"


@dataclass(frozen=True, slots=True)
class VehicleTruth:
    """The real vehicle where it differs from ``config/wheelset.yaml`` (the simulator's only).

    Attributes
    ----------
    axle_load_factor : float
        True axle load / configured; the masses carried (``M_v``, ``M_b``) scale with it [-].
    wheel_radius_factor : float
        True rolling radius / configured (wheel wear) [-].
    speed_mode : str or None
        ``"train"`` or ``"hold"`` instead of the parameters' ``vehicle.speed_mode``; ``None``: theirs.
    """

    axle_load_factor: float = 1.0
    wheel_radius_factor: float = 1.0
    speed_mode: str | None = None


@dataclass(frozen=True, slots=True)
class SensorErrors:
    """Errors of the signals the controller and the estimator read.

    Attributes
    ----------
    gyro_bias : float
        Added to ``angular_velocity.z`` [rad/s].
    accel_bias : float
        Added to ``linear_acceleration.y`` [m/s^2].
    torque_gain : float
        Measured / true torque [-].
    torque_offset : float
        Added to the measured torque [N m]: measured = gain * true + offset.
    speed_gain : float
        Measured / true vehicle speed [-].
    axle_load_topic : bool
        Publish the true axle load on ``/vehicle/axle_load``.
    """

    gyro_bias: float = 0.0
    accel_bias: float = 0.0
    torque_gain: float = 1.0
    torque_offset: float = 0.0
    speed_gain: float = 1.0
    axle_load_topic: bool = False


@dataclass(frozen=True, slots=True)
class Route:
    """A straight route (CONTRACT section 8).

    Attributes
    ----------
    latitude, longitude : float
        Start point, WGS 84 [deg].
    heading : float
        Direction of travel, clockwise from north [deg].
    altitude : float
        Height above the WGS 84 ellipsoid [m].
    """

    latitude: float
    longitude: float
    heading: float
    altitude: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.

    Attributes
    ----------
    duration : float
        Simulated seconds.
    speed : float
        Vehicle speed at the start [m/s].
    seed : int
        Seed of sensor noise and track irregularity.
    segments : tuple of Segment
        Sorted by start; the first starts at 0.
    curves : dict
        Every curve the scenario may use (built-in and scenario-defined), by name.
    demand : tuple of Demand
        The driver's demand, sorted, the first at 0; empty: full traction with the anti-slip
        controller at the limit (the behaviour before ``demand`` existed).
    vehicle : VehicleTruth
        The true vehicle.
    sensors : SensorErrors
        Sensor errors.
    route : Route or None
        Start point and heading; ``None``: no ``/gnss/fix``.
    """

    duration: float
    speed: float
    seed: int
    segments: tuple[Segment, ...]
    curves: dict[str, CreepCurve] = field(repr=False)
    demand: tuple[Demand, ...] = ()
    vehicle: VehicleTruth = VehicleTruth()
    sensors: SensorErrors = SensorErrors()
    route: Route | None = None

    def demand_at(self, t: float) -> float | None:
        """The demand in force at ``t`` [s] (fraction of the axle load), ``None`` without ``demand``."""
        d = self.demand
        if not d:
            return None
        i = bisect_right([x.start for x in d], t) - 1
        return d[max(i, 0)].value

    def curve_at(self, t: float) -> CreepCurve:
        """The creep curve in force at time ``t`` [s]."""
        segs = self.segments
        if len(segs) == 1:
            return self.curves[segs[0].curve]
        i = bisect_right([s.start for s in segs], t) - 1
        return self.curves[segs[max(i, 0)].curve]

    def segment_bounds(self) -> list[tuple[float, float, str]]:
        """``(start, end, curve name)`` of every segment, clipped to the duration."""
        out = []
        for i, s in enumerate(self.segments):
            end = self.segments[i + 1].start if i + 1 < len(self.segments) else self.duration
            out.append((s.start, min(end, self.duration), s.curve))
        return out


def scenario_from_mapping(
    data: Any,
    *,
    source: str = "scenario",
    duration: float = 20.0,
    speed: float = 30.0,
    seed: int = 7,
    curve: str = "C_A",
) -> Scenario:
    """Validate a scenario mapping (keyword arguments are the defaults for missing keys)."""
    try:
        m = require_mapping(data, "", error=ScenarioError)
        check_keys(m, _KEYS, "", error=ScenarioError)
        dur = get_float(m, "duration", duration, "", lo=0.0, lo_open=True, hi=DURATION_MAX, error=ScenarioError)
        spd = get_float(m, "speed", speed, "", lo=SPEED_RANGE[0], hi=SPEED_RANGE[1], error=ScenarioError)
        sd = get_int(m, "seed", seed, "", lo=0, hi=2**63 - 1, error=ScenarioError)
        curves = builtin_curves()
        try:
            curves.update(curves_from_mapping(m.get("curves"), where="curves"))
        except ScenarioError:
            raise
        except ConfigError as exc:
            raise ScenarioError(str(exc)) from None
        segs = _segments(m.get("segments"), curves, default_curve=curve, duration=dur)
        demand = _demand(m.get("demand"), duration=dur)
        vehicle = _vehicle(m.get("vehicle"))
        sensors = _sensors(m.get("sensors"))
        route = _route(m.get("route"))
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return Scenario(
        duration=dur,
        speed=spd,
        seed=sd,
        segments=segs,
        curves=curves,
        demand=demand,
        vehicle=vehicle,
        sensors=sensors,
        route=route,
    )


def _demand(raw: Any, *, duration: float) -> tuple[Demand, ...]:
    if raw is None:
        return ()
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(
            f"'demand' must be a non-empty list of {{start, traction | brake | coast}}, got {shown(raw)}"
        )
    out: list[Demand] = []
    for i, item in enumerate(raw):
        where = f"demand[{i}]"
        mm = require_mapping(item, where, error=ScenarioError)
        check_keys(mm, ("start", "traction", "brake", "coast"), where, error=ScenarioError)
        start = get_float(mm, "start", None, where, lo=0.0, error=ScenarioError)
        given = [k for k in ("traction", "brake", "coast") if k in mm]
        if len(given) != 1:
            raise ScenarioError(f"'{where}' must give exactly one of traction, brake, coast; got {given or 'none'}")
        kind = given[0]
        if kind == "coast":
            if get_bool(mm, "coast", None, where, error=ScenarioError) is not True:
                raise ScenarioError(f"'{where}.coast' must be true (omit the entry otherwise)")
            value = 0.0
        else:
            x = get_float(mm, kind, None, where, lo=0.0, hi=DEMAND_MAX, error=ScenarioError)
            value = x if kind == "traction" else -x
        if out and start <= out[-1].start:
            raise ScenarioError(
                f"'{where}.start' = {start:g} must be after the previous entry's start {out[-1].start:g} (sorted)"
            )
        if start >= duration and i > 0:
            raise ScenarioError(f"'{where}.start' = {start:g} is not before the end of the run ({duration:g} s)")
        out.append(Demand(start, value))
    if out[0].start != 0.0:
        raise ScenarioError(f"'demand[0].start' = {out[0].start:g}: the first entry must start at 0")
    return tuple(out)


def _vehicle(raw: Any) -> VehicleTruth:
    m = require_mapping(raw, "vehicle", error=ScenarioError)
    check_keys(m, (*VEHICLE_RANGES, "speed_mode"), "vehicle", error=ScenarioError)
    v = {
        k: get_float(m, k, 1.0, "vehicle", lo=lo, hi=hi, error=ScenarioError) for k, (lo, hi) in VEHICLE_RANGES.items()
    }
    mode = m.get("speed_mode")
    if mode is not None:
        mode = get_str(m, "speed_mode", None, "vehicle", choices=("train", "hold"), error=ScenarioError)
    return VehicleTruth(speed_mode=mode, **v)


def _sensors(raw: Any) -> SensorErrors:
    m = require_mapping(raw, "sensors", error=ScenarioError)
    check_keys(m, (*SENSOR_RANGES, "axle_load_topic"), "sensors", error=ScenarioError)
    d = SensorErrors()
    v = {
        k: get_float(m, k, getattr(d, k), "sensors", lo=lo, hi=hi, error=ScenarioError)
        for k, (lo, hi) in SENSOR_RANGES.items()
    }
    topic = get_bool(m, "axle_load_topic", False, "sensors", error=ScenarioError)
    return SensorErrors(axle_load_topic=topic, **v)


def _route(raw: Any) -> Route | None:
    if raw is None:
        return None
    m = require_mapping(raw, "route", error=ScenarioError)
    check_keys(m, _ROUTE_RANGES, "route", error=ScenarioError)
    v = {}
    for k, (lo, hi) in _ROUTE_RANGES.items():
        v[k] = get_float(m, k, 0.0 if k == "altitude" else None, "route", lo=lo, hi=hi, error=ScenarioError)
    if v["heading"] == 360.0:
        raise ScenarioError("'route.heading' = 360 is out of range: must be < 360 (north is 0)")
    return Route(**v)


def _segments(raw: Any, curves: dict[str, CreepCurve], *, default_curve: str, duration: float) -> tuple[Segment, ...]:
    if raw is None:
        _check_curve(default_curve, curves, "curve")
        return (Segment(0.0, default_curve),)
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(f"'segments' must be a non-empty list of {{start, curve}}, got {raw!r}")
    out: list[Segment] = []
    for i, item in enumerate(raw):
        where = f"segments[{i}]"
        mm = require_mapping(item, where, error=ScenarioError)
        check_keys(mm, ("start", "curve"), where, error=ScenarioError)
        start = get_float(mm, "start", None, where, lo=0.0, error=ScenarioError)
        name = mm.get("curve")
        if not isinstance(name, str):
            raise ScenarioError(f"'{where}.curve' must be a curve name, got {name!r}")
        _check_curve(name, curves, f"{where}.curve")
        if out and start <= out[-1].start:
            raise ScenarioError(
                f"'{where}.start' = {start:g} must be after the previous segment's "
                f"start {out[-1].start:g} (segments sorted, no overlaps)"
            )
        if start >= duration and i > 0:
            raise ScenarioError(f"'{where}.start' = {start:g} is not before the end of the run ({duration:g} s)")
        out.append(Segment(start, name))
    if out[0].start != 0.0:
        raise ScenarioError(f"'segments[0].start' = {out[0].start:g}: the first segment must start at 0")
    return tuple(out)


def _check_curve(name: str, curves: dict[str, CreepCurve], key: str) -> None:
    if name not in curves:
        raise ScenarioError(f"'{key}': unknown curve '{name}'{did_you_mean(name, curves)}; known: {', '.join(curves)}")


def load_scenario(path: str | Path, **defaults: Any) -> Scenario:
    """Read and validate a scenario YAML file (see :func:`scenario_from_mapping`)."""
    p = Path(path)
    return scenario_from_mapping(load_yaml(p, error=ScenarioError), source=str(p), **defaults)


def single_curve(curve: str, *, duration: float = 20.0, speed: float = 30.0, seed: int = 7) -> Scenario:
    """``--curve NAME``: one segment of that curve for the whole run."""
    if curve not in BUILTIN_PEAKS:
        known = ", ".join(BUILTIN_PEAKS)
        raise ScenarioError(f"--curve: unknown curve '{curve}'{did_you_mean(curve, BUILTIN_PEAKS)}; known: {known}")
    return scenario_from_mapping({}, source="--curve", duration=duration, speed=speed, seed=seed, curve=curve)


def rescenario(sc: Scenario, *, duration: float, seed: int) -> Scenario:
    """The same scenario with another duration (segments and demands starting after it dropped) and seed."""
    custom = {
        n: {"peak_adhesion": c.peak_adhesion, "c_s": c.c_s} for n, c in sc.curves.items() if n not in BUILTIN_PEAKS
    }
    segs = [{"start": s.start, "curve": s.curve} for s in sc.segments if s.start < duration or s.start == 0.0]
    base = scenario_from_mapping(
        {"duration": duration, "speed": sc.speed, "seed": seed, "segments": segs, "curves": custom}, source="scenario"
    )
    demand = tuple(d for d in sc.demand if d.start < duration or d.start == 0.0)
    return replace(base, demand=demand, vehicle=sc.vehicle, sensors=sc.sensors, route=sc.route)
