"""An estimate you can stand behind: the adhesion at the limit, a lower bound always, and their
uncertainty from a stated error budget (issue 11; ``docs/estimator.md`` section 7).

The only moment a wheelset measures the rail's adhesion is when it uses all of it: when the
anti-slip controller (traction) or the wheel-slide protection (braking) holds the torque below
the driver's demand at the peak of the creep curve. Then the adhesion is the creep force over
the axle load, ``|T - I dw/dt| / (W r0)`` (drive torque less what spins the wheelset up or
down). At any other time the wheelset shows only that the rail carries *at least* what it uses.

:class:`LimitEstimator` decides "at the limit or not" from the controller's own state
(``/traction/mode`` = ``<status>:<phase>``; at the limit = ``traction_limit:hold`` or
``brake_limit:hold`` held ``hold_time``), corroborated by the measured slip past the zero-torque
slip and the steadiness of the used adhesion; it publishes the estimate only then, with a
1-sigma and a bounding interval, and a lower bound whenever the vehicle moves. Without the
controller state (``mode=None``: a foreign bag) it withholds the estimate (default) or, with
``fallback="secant"``, decides from the slip alone (measured, not the default).
:func:`limit_batch` is the same over whole arrays.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.estimator.recursion import first_order
from wheelrail_monitor.plant.wheelset_params import WheelsetParams

__all__ = [
    "ErrorBudget",
    "LimitConfig",
    "LimitOutput",
    "LimitBatch",
    "LimitEstimator",
    "limit_batch",
    "modes_at",
    "parse_mode",
    "controller_at_limit",
    "FALLBACKS",
    "LIMIT_PARAMETERS",
    "limit_config_from",
]

#: What to do without the controller's state: ``withhold`` (no estimate; the lower bound only),
#: ``secant`` (at the limit when the slip is past ``min_slip`` and the creep-force secant
#: ``|mu| / slip`` is below ``secant_max``; measured in docs/results.md, not the default).
FALLBACKS: tuple[str, ...] = ("withhold", "secant")


@dataclass(frozen=True, slots=True)
class ErrorBudget:
    """Bounds of what the estimator does not know exactly (relative unless stated).

    Each entry is a bound ``b`` on a factor that multiplies the estimate, taken as a uniform
    error in ``[-b', +b']`` of its logarithm, ``b' = -ln(1 - b)`` (the wider side). The 1-sigma
    is their root sum of squares, ``sqrt(sum b'^2 / 3)``; the interval is their sum (the bound
    that holds whenever every error is within its entry).

    Attributes
    ----------
    axle_load : float
        True / configured axle load, without ``/vehicle/axle_load`` [-] (tare to loaded
        passenger stock: 0.15).
    axle_load_measured : float
        Error of the load-weighing system behind ``/vehicle/axle_load`` [-].
    torque_gain : float
        Measured / true torque [-].
    radius : float
        True / configured rolling radius (wear between two re-profilings) [-].
    speed : float
        Measured / true vehicle speed [-]: does not enter ``|T| / (W r0)``; it shifts the
        measured slip, which is therefore used only after its zero-torque value is calibrated.
    peak_distance : float
        How far below the exact peak the controller holds, relative [-] (drop tolerance 0.4 %
        plus the observer delay; one-sided: the truth is above, never below).
    torque_offset : float
        Bound on the torque offset [N m] (an absolute term).
    noise : float
        1-sigma of the window mean from the controller's oscillation about the peak and the
        wheel-speed derivative [-] (absolute, in adhesion).
    """

    axle_load: float = 0.15
    axle_load_measured: float = 0.01
    torque_gain: float = 0.03
    radius: float = 0.02
    speed: float = 0.03
    peak_distance: float = 0.01
    torque_offset: float = 0.0
    noise: float = 0.002

    def __post_init__(self) -> None:
        for name in ("axle_load", "axle_load_measured", "torque_gain", "radius", "speed", "peak_distance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v < 0.5):
                raise ConfigError(f"ErrorBudget.{name} must be in [0, 0.5), got {v!r}")
        for name in ("torque_offset", "noise"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"ErrorBudget.{name} must be >= 0, got {v!r}")

    def log_bounds(self, load_measured: bool) -> tuple[float, float, float, float]:
        """``b'`` of (axle load, torque gain, radius, peak distance) [-]."""
        load = self.axle_load_measured if load_measured else self.axle_load
        return (
            -math.log1p(-load),
            -math.log1p(-self.torque_gain),
            -math.log1p(-self.radius),
            -math.log1p(-self.peak_distance),
        )


@dataclass(frozen=True, slots=True)
class LimitConfig:
    """Tuning of :class:`LimitEstimator` (keyword arguments; ``fis_estimator`` parameters in
    ``config/params.yaml``).

    Attributes
    ----------
    output_rate : float
        Output rate [Hz]; the sample rate must be a multiple of it.
    hold_time : float
        The controller's at-limit state must have lasted this long before an estimate [s].
    settle_time : float
        The first part of a hold not averaged (the reference slews to the peak) [s].
    window : float
        Longest averaging window of the estimate [s].
    bound_window : float
        Averaging window of the lower bound [s].
    min_speed : float
        Nothing is published below this measured speed [m/s].
    min_slip : float
        Corroboration: at the limit the slip past its zero-torque value, in the direction of the
        torque, is at least this [-] (every curve of peak 0.02-0.45 peaks at 1.4-5.1 %).
    steadiness : float
        The spread (max - min) of 50 ms means of the used adhesion in the window must stay below
        ``steadiness * mean + 0.005``: a hold on a changing rail is not averaged [-].
    zero_torque : float
        ``|T| / (W r0)`` below this counts as zero torque (slip calibration) [-].
    calibration_delay, calibration_tau : float
        Zero torque this long before the zero-torque slip is calibrated, and the time constant
        of that calibration [s] (the controller's, ``docs/model.md`` section 9).
    use_slip : bool
        Require the slip corroboration (ablation).
    use_steadiness : bool
        Require the steadiness (ablation).
    fallback : str
        Without the controller state: one of :data:`FALLBACKS`.
    secant_max : float
        The ``secant`` fallback's limit on ``|mu| / slip`` [-] (below every curve's initial
        slope, 35.9-125.7; at the peak 1.4-21.5).
    budget : ErrorBudget
        Error budget of the uncertainty and the lower bound.
    """

    output_rate: float = 20.0
    hold_time: float = 0.3
    settle_time: float = 0.2
    window: float = 0.5
    bound_window: float = 0.25
    min_speed: float = 3.0
    min_slip: float = 0.003
    steadiness: float = 0.05
    zero_torque: float = 0.005
    calibration_delay: float = 0.3
    calibration_tau: float = 1.0
    use_slip: bool = True
    use_steadiness: bool = True
    fallback: str = "withhold"
    secant_max: float = 25.0
    budget: ErrorBudget = field(default_factory=ErrorBudget)

    def __post_init__(self) -> None:
        for name in ("output_rate", "window", "bound_window", "calibration_tau", "secant_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"LimitConfig.{name} must be a positive number, got {v!r}")
        for name in ("hold_time", "settle_time", "min_speed", "min_slip", "steadiness", "zero_torque"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"LimitConfig.{name} must be >= 0, got {v!r}")
        if not self.calibration_delay >= 0:
            raise ConfigError(f"LimitConfig.calibration_delay must be >= 0, got {self.calibration_delay!r}")
        if self.fallback not in FALLBACKS:
            raise ConfigError(f"LimitConfig.fallback must be one of {', '.join(FALLBACKS)}, got {self.fallback!r}")

    def samples(self, rate: float) -> tuple[int, int, int]:
        """(estimate window, bound window, decimation) in samples at ``rate`` [Hz]."""
        dec = rate / self.output_rate
        if abs(dec - round(dec)) > 1e-9 or round(dec) < 1:
            raise ConfigError(f"sample rate {rate:g} Hz is not a multiple of the output rate {self.output_rate:g} Hz")
        return max(1, round(self.window * rate)), max(1, round(self.bound_window * rate)), int(round(dec))


#: The ``fis_estimator`` node's parameters of the at-limit estimator (one home for names, defaults,
#: descriptions and ranges; ``docs/estimator.md`` section 7): name -> (default, description, lo, hi).
#: ``fallback`` (a string, :data:`FALLBACKS`) is the one more.
LIMIT_PARAMETERS: dict[str, tuple[float, str, float, float]] = {
    "hold_time": (0.3, "controller at the limit this long before an estimate [s]", 0.0, 10.0),
    "settle_time": (0.2, "start of a hold not averaged [s]", 0.0, 10.0),
    "limit_window": (0.5, "longest averaging window of the at-limit estimate [s]", 0.05, 10.0),
    "bound_window": (0.25, "averaging window of the lower bound [s]", 0.005, 10.0),
    "min_speed": (3.0, "no estimate or bound below this measured speed [m/s]", 0.0, 150.0),
    "min_slip": (0.003, "at the limit the slip is past its zero-torque value by at least this", 0.0, 0.2),
    "steadiness": (0.05, "relative spread of the 50 ms means of the used adhesion allowed", 0.0, 1.0),
    "secant_max": (25.0, "fallback secant: |mu| / slip below this is the limit", 0.1, 1000.0),
    "budget_axle_load": (0.15, "error budget: axle load without /vehicle/axle_load (relative)", 0.0, 0.49),
    "budget_axle_load_measured": (0.01, "error budget: /vehicle/axle_load (relative)", 0.0, 0.49),
    "budget_torque_gain": (0.03, "error budget: torque gain (relative)", 0.0, 0.49),
    "budget_radius": (0.02, "error budget: rolling radius (relative)", 0.0, 0.49),
    "budget_speed": (0.03, "error budget: speed gain (relative; the slip only)", 0.0, 0.49),
    "budget_peak_distance": (0.01, "error budget: controller below the exact peak (relative)", 0.0, 0.49),
    "budget_torque_offset": (0.0, "error budget: torque offset [N m]", 0.0, 1.0e5),
    "budget_noise": (0.002, "error budget: 1-sigma noise of the estimate (absolute)", 0.0, 0.1),
}


def limit_config_from(values: Mapping[str, Any], *, output_rate: float = 20.0) -> LimitConfig:
    """A :class:`LimitConfig` from node parameters named as :data:`LIMIT_PARAMETERS` (and
    ``fallback``); missing ones take their defaults. Raises :class:`ConfigError` naming the key."""
    known = {*LIMIT_PARAMETERS, "fallback"}
    for key in values:
        if key not in known:
            raise ConfigError(f"unknown at-limit estimator parameter '{key}'")

    def num(key: str) -> float:
        default, _, lo, hi = LIMIT_PARAMETERS[key]
        v = values.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= float(v) <= hi):
            raise ConfigError(f"'{key}' = {v!r} must be a number in [{lo:g}, {hi:g}]")
        return float(v)

    fb = values.get("fallback", "withhold")
    if fb not in FALLBACKS:
        raise ConfigError(f"'fallback' = {fb!r} must be one of {', '.join(FALLBACKS)}")
    budget = ErrorBudget(
        axle_load=num("budget_axle_load"),
        axle_load_measured=num("budget_axle_load_measured"),
        torque_gain=num("budget_torque_gain"),
        radius=num("budget_radius"),
        speed=num("budget_speed"),
        peak_distance=num("budget_peak_distance"),
        torque_offset=num("budget_torque_offset"),
        noise=num("budget_noise"),
    )
    return LimitConfig(
        output_rate=output_rate,
        hold_time=num("hold_time"),
        settle_time=num("settle_time"),
        window=num("limit_window"),
        bound_window=num("bound_window"),
        min_speed=num("min_speed"),
        min_slip=num("min_slip"),
        steadiness=num("steadiness"),
        secant_max=num("secant_max"),
        fallback=str(fb),
        budget=budget,
    )


class LimitOutput(NamedTuple):
    """One output of :class:`LimitEstimator`.

    Attributes
    ----------
    t : float
        Time of the last sample used [s].
    estimate : float
        Adhesion at the limit [-]; NaN when withheld (not at the limit, or not sure).
    sigma : float
        1-sigma of the estimate [-]; NaN when withheld.
    low, high : float
        Interval that holds the truth whenever every error is within the budget [-]; NaN when
        withheld.
    lower_bound : float
        The rail carries at least this [-]; NaN below ``min_speed``.
    at_limit : bool
        Whether the estimator stands at the adhesion limit behind this output: True exactly
        when ``estimate`` is published; False while it is withheld, also when the controller
        says limit but the hold is too short, unsteady or not corroborated (``reason``).
    used : float
        Mean used adhesion over the bound window, signed (``< 0`` braking) [-].
    reason : str
        Why the estimate is withheld (``""`` when published).
    """

    t: float
    estimate: float
    sigma: float
    low: float
    high: float
    lower_bound: float
    at_limit: bool
    used: float
    reason: str


def parse_mode(text: str | None) -> tuple[str, str] | None:
    """``"<status>:<phase>"`` (``/traction/mode``) as (status, phase); ``None`` for ``None``.

    A text without ``:`` is a status without phase (``""``).
    """
    if text is None:
        return None
    status, _, phase = text.partition(":")
    return status.strip(), phase.strip()


def controller_at_limit(text: str | None) -> bool | None:
    """Whether the controller says it holds the peak (``*_limit:hold``); ``None`` if unknown."""
    m = parse_mode(text)
    if m is None:
        return None
    return m[0].endswith("_limit") and m[1] == "hold"


def modes_at(
    t: NDArray[np.float64], mode_t: NDArray[np.float64], mode_text: Sequence[str], *, tol: float = 0.0
) -> list[str | None]:
    """The controller state in force at each of ``t``: ``/traction/mode`` is published on change, so
    the last ``mode_text`` whose time ``mode_t`` (ascending) is ``<= t + tol``; ``None`` before the first.

    For :func:`limit_batch` from a bag (``tol`` covers the delay between a sample's stamp and the
    mode's receipt, e.g. one control period).
    """
    idx = np.searchsorted(np.asarray(mode_t, float), np.asarray(t, float) + tol, side="right") - 1
    texts = list(mode_text)
    return [texts[i] if i >= 0 else None for i in idx.tolist()]


class LimitEstimator:
    """Streaming at-limit estimate, lower bound and uncertainty; push one sample at a time.

    Parameters
    ----------
    params : WheelsetParams
        The configured (believed) wheelset: axle load, radius, spin inertias.
    rate : float
        Sample rate [Hz] (the IMU / control rate).
    config : LimitConfig, keyword-only
        Tuning and error budget.
    """

    _BLOCK = 0.05  # [s] steadiness blocks

    def __init__(self, params: WheelsetParams, rate: float, *, config: LimitConfig | None = None) -> None:
        if not (math.isfinite(rate) and rate > 0):
            raise ConfigError(f"LimitEstimator: rate must be positive, got {rate!r}")
        self.params = params
        self.rate = rate
        self.config = cfg = config or LimitConfig()
        self.n_est, self.n_bound, self.decimation = cfg.samples(rate)
        self._inertia = params.I_R + params.I_L
        self._block = max(1, round(self._BLOCK * rate))
        self.reset()

    def reset(self) -> None:
        """Forget everything (after a gap in the data)."""
        self._k = 0
        self._t: float | None = None
        self._w = 0.0
        self._hold: deque[float] = deque(maxlen=self.n_est)
        self._bound: deque[float] = deque(maxlen=self.n_bound)
        self._limit_since: float | None = None
        self._measured_load = False
        self.offset: float | None = None
        self._zero_since: float | None = None
        self.slip = math.nan

    def push(
        self,
        t: float,
        torque: float,
        omega_R: float,
        omega_L: float,
        speed: float,
        mode: str | None,
        axle_load: float | None = None,
    ) -> LimitOutput | None:
        """Process one sample; an output every ``decimation`` samples.

        Parameters
        ----------
        t : float
            Sample time [s].
        torque : float
            Measured torque applied over the period ending at ``t`` [N m] (``< 0`` braking).
        omega_R, omega_L : float
            Wheel speeds at ``t`` [rad/s].
        speed : float
            Measured vehicle speed at ``t`` [m/s].
        mode : str or None
            The controller's state in force for that torque (``/traction/mode``); ``None``
            when there is none (see :data:`FALLBACKS`).
        axle_load : float or None
            Measured axle load [N] (``/vehicle/axle_load``); ``None``: the configured one.
        """
        p = self.params
        w = 0.5 * (omega_R + omega_L)
        load_ok = axle_load is not None and math.isfinite(axle_load) and axle_load > 0
        W = float(axle_load) if load_ok and axle_load is not None else p.axle_load
        norm = 1.0 / (W * p.r0)
        if self._t is None:
            mu = torque * norm
            self._t, self._w = t, w
        else:
            dt = t - self._t
            wdot = (w - self._w) / dt if dt > 0 else 0.0
            mu = (torque - self._inertia * wdot) * norm
            self._t, self._w = t, w
        self._measured_load = load_ok
        self._bound.append(mu)
        slip = self._slip(t, w, speed, torque * norm)
        at = self._decide(t, mode, slip, mu)
        if at:
            self._hold.append(mu)
        self._k += 1
        if self._k % self.decimation:
            return None
        return self._output(t, speed, at, mode)

    # -- pieces ---------------------------------------------------------------------------
    def _slip(self, t: float, w: float, speed: float, ratio: float) -> float:
        """Measured slip past its zero-torque value [-] (NaN until calibrated)."""
        cfg = self.config
        v = max(speed, 1.0)
        c = (self.params.r0 * w - v) / v
        if not math.isfinite(c):
            return math.nan
        if abs(ratio) < cfg.zero_torque:
            if self.offset is None and self._k == 0:
                self.offset = c  # at rest on the first sample: the free-rolling slip
            if self._zero_since is None:
                self._zero_since = t
            elif t - self._zero_since >= cfg.calibration_delay:
                dt = 1.0 / self.rate
                off = c if self.offset is None else self.offset
                self.offset = off + dt / (cfg.calibration_tau + dt) * (c - off)
        else:
            self._zero_since = None
        self.slip = c - self.offset if self.offset is not None else math.nan
        return self.slip

    def _decide(self, t: float, mode: str | None, slip: float, mu: float) -> bool:
        """At the limit now (before the hold-time and corroboration checks of the output)."""
        cfg = self.config
        says = controller_at_limit(mode)
        if says is None:
            if cfg.fallback == "withhold":
                says = False
            else:
                s = slip * math.copysign(1.0, mu)
                says = s >= cfg.min_slip and abs(mu) <= cfg.secant_max * s
        if not says:
            self._limit_since = None
            self._hold.clear()
            return False
        if self._limit_since is None:
            self._limit_since = t
        return t - self._limit_since >= cfg.settle_time

    def _blocks(self) -> NDArray[np.float64]:
        """Means of the used adhesion over consecutive 50 ms blocks of the hold window, newest last."""
        x = np.fromiter(self._hold, float)
        n = len(x) // self._block
        if n < 1:
            return np.array([x.mean()]) if len(x) else np.zeros(0)
        means: NDArray[np.float64] = x[len(x) - n * self._block :].reshape(n, self._block).mean(axis=1)
        return means

    def _output(self, t: float, speed: float, at: bool, mode: str | None) -> LimitOutput:
        cfg, b = self.config, self.config.budget
        nan = math.nan
        moving = math.isfinite(speed) and speed >= cfg.min_speed
        used = math.fsum(self._bound) / len(self._bound)
        lw, lg, lr, lp = b.log_bounds(self._measured_load)
        offset_term = b.torque_offset / (self.params.axle_load * self.params.r0)
        lower = max(0.0, abs(used) * math.exp(-(lw + lg + lr)) - 2.0 * b.noise - offset_term) if moving else nan
        reason = ""
        if not moving:
            reason = "below min_speed"
        elif mode is None and cfg.fallback == "withhold":
            reason = "no controller state"
        elif self._limit_since is None:
            reason = "not at the limit"
        elif not at or t - self._limit_since < cfg.hold_time:
            reason = "limit not held long enough"
        elif cfg.use_slip and self.offset is not None and not (self.slip * math.copysign(1.0, used) >= cfg.min_slip):
            # Only a calibrated slip can contradict the controller: an estimator started (or
            # restarted) in traction has not seen the zero-torque slip yet, and the slip is no
            # evidence either way until it has (the ablation in docs/results.md: the guard
            # withholds nothing where it is calibrated).
            reason = "slip does not corroborate"
        else:
            blocks = np.abs(self._blocks())
            spread = float(blocks.max() - blocks.min()) if len(blocks) else nan
            if not math.isfinite(spread):
                reason = "no samples"
            elif cfg.use_steadiness and spread > cfg.steadiness * float(blocks.mean()) + 0.005:
                reason = "used adhesion not steady"
            else:
                # The rail carried every block's mean: the largest is the estimate (in a steady
                # hold the mean to within the noise; about the peak it is the closest to it).
                est = float(blocks.max())
                rel = math.sqrt((lw * lw + lg * lg + lr * lr + lp * lp) / 3.0)
                sigma = math.sqrt((est * rel) ** 2 + b.noise**2 + offset_term**2 + (spread / 2.0) ** 2)
                low = max(0.0, est * math.exp(-(lw + lg + lr)) - 2.0 * b.noise - offset_term)
                high = est * math.exp(lw + lg + lr + lp) + 2.0 * b.noise + offset_term + spread
                return LimitOutput(t, est, sigma, low, high, lower, True, used, "")
        return LimitOutput(t, nan, nan, nan, nan, lower, False, used, reason)


class LimitBatch(NamedTuple):
    """:class:`LimitEstimator` outputs as arrays of shape (M,)."""

    t: NDArray[np.float64]
    estimate: NDArray[np.float64]
    sigma: NDArray[np.float64]
    low: NDArray[np.float64]
    high: NDArray[np.float64]
    lower_bound: NDArray[np.float64]
    at_limit: NDArray[np.bool_]
    used: NDArray[np.float64]
    reason: list[str]


def collect(rows: Sequence[LimitOutput]) -> LimitBatch:
    """Outputs as a :class:`LimitBatch`."""

    def col(i: int) -> NDArray[np.float64]:
        return np.array([r[i] for r in rows], float)

    return LimitBatch(
        t=col(0),
        estimate=col(1),
        sigma=col(2),
        low=col(3),
        high=col(4),
        lower_bound=col(5),
        at_limit=np.array([r.at_limit for r in rows], bool),
        used=col(7),
        reason=[r.reason for r in rows],
    )


def limit_batch(
    params: WheelsetParams,
    rate: float,
    t: NDArray[np.float64],
    torque: NDArray[np.float64],
    omega_R: NDArray[np.float64],
    omega_L: NDArray[np.float64],
    speed: NDArray[np.float64],
    mode: Sequence[str | None] | None,
    axle_load: NDArray[np.float64] | None = None,
    *,
    config: LimitConfig | None = None,
) -> LimitBatch:
    """:class:`LimitEstimator` over whole arrays (the same outputs; ``analyze``).

    Vectorised with numpy, without a Python loop over the samples: the used adhesion and the slip
    per sample from shifted arrays; the zero-torque slip calibration as the runs of zero torque
    (the samples whose slip is not finite left out, as the streaming estimator ignores them)
    and its first-order recursion over the calibrating samples in compiled code
    (:func:`~wheelrail_monitor.estimator.recursion.first_order`); the controller's state mapped
    once per distinct string; the at-limit runs, their start times and the hold contents from
    cumulative counts; the bound window and the 50 ms blocks of each output gathered as rows of a
    matrix (one vectorised step per number of blocks); the reason chain of
    :meth:`LimitEstimator._output` as masks in its order. :class:`LimitEstimator` is the
    reference: the outputs are its outputs, to round-off (the bound window is summed pairwise, not
    by :func:`math.fsum`; ``test/test_limit.py`` compares both over randomised inputs).

    Parameters
    ----------
    params, rate, config
        As for :class:`LimitEstimator`.
    t, torque, omega_R, omega_L, speed : ndarray (N,)
        Per sample, as :meth:`LimitEstimator.push` takes them.
    mode : sequence of str or None, or None
        The controller state in force at each sample (forward-filled from ``/traction/mode``);
        ``None``: none at all.
    axle_load : ndarray (N,) or None
        Measured axle load per sample (NaN where none) [N].

    Returns
    -------
    LimitBatch
        One row per ``decimation`` samples, as :class:`LimitEstimator` outputs them.
    """
    ref = LimitEstimator(params, rate, config=config)  # validates; window lengths in samples
    cfg, b = ref.config, ref.config.budget
    n_est, n_bound, dec, block = ref.n_est, ref.n_bound, ref.decimation, ref._block
    tt, tq, wr, wl, v = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (t, torque, omega_R, omega_L, speed))
    n = len(tt)
    for name, a in (("torque", tq), ("omega_R", wr), ("omega_L", wl), ("speed", v)):
        if len(a) != n:
            raise ConfigError(f"limit_batch: {name} has {len(a)} samples, t has {n}")
    if mode is not None and len(mode) != n:
        raise ConfigError(f"limit_batch: mode has {len(mode)} entries, t has {n}")
    loads = np.full(n, np.nan) if axle_load is None else np.asarray(axle_load, dtype=np.float64).reshape(-1)
    if len(loads) != n:
        raise ConfigError(f"limit_batch: axle_load has {len(loads)} samples, t has {n}")

    # -- used adhesion per sample (push) ---------------------------------------------------
    w = 0.5 * (wr + wl)
    load_ok = np.isfinite(loads) & (loads > 0)
    norm = 1.0 / (np.where(load_ok, loads, params.axle_load) * params.r0)
    wdot = np.zeros(n)
    if n > 1:
        dt = tt[1:] - tt[:-1]
        with np.errstate(all="ignore"):
            np.divide(w[1:] - w[:-1], dt, out=wdot[1:], where=dt > 0)  # 0 where dt <= 0 (or NaN)
    mu = (tq - ref._inertia * wdot) * norm  # the first sample: (T - 0) * norm = T * norm

    # -- slip past its zero-torque value (_slip) -------------------------------------------
    ko = np.arange(dec - 1, n, dec)  # the samples with an output
    says, no_mode = _batch_says(mode, n)
    secant = cfg.fallback == "secant" and bool(no_mode.any())
    slip_now, slip_state, calibrated = _batch_slip(ref, tt, w, v, tq * norm, ko, secant)

    # -- at the limit (_decide) ------------------------------------------------------------
    if secant:
        with np.errstate(invalid="ignore"):
            s = slip_now * np.copysign(1.0, mu)
            says |= no_mode & (s >= cfg.min_slip) & (np.abs(mu) <= cfg.secant_max * s)
    idx = np.arange(n)
    start = says.copy()
    start[1:] &= ~says[:-1]
    run0 = np.maximum.accumulate(np.where(start, idx, 0)) if n else idx  # start of the says-run
    since = tt[run0]  # limit_since (meaningful where says)
    with np.errstate(invalid="ignore"):
        at = says & (tt - since >= cfg.settle_time)
    n_at = np.cumsum(at, dtype=np.intp)  # at-samples up to and including k
    held = np.minimum(n_at - (n_at[run0] - at[run0]), n_est)  # len(_hold) where says
    at_idx = np.flatnonzero(at)

    # -- outputs (_output) -----------------------------------------------------------------
    m = len(ko)
    to, vo, lm = tt[ko], v[ko], load_ok[ko]
    with np.errstate(invalid="ignore"):
        moving = np.isfinite(vo) & (vo >= cfg.min_speed)
    used = _bound_means(mu, ko, n_bound, dec) + 0.0  # + 0.0: fsum gives +0.0 for -0.0 (its sign is read)
    (lw0, lg0, lr0, lp0), (lw1, lg1, lr1, lp1) = b.log_bounds(False), b.log_bounds(True)
    down = np.where(lm, math.exp(-(lw1 + lg1 + lr1)), math.exp(-(lw0 + lg0 + lr0)))
    up = np.where(lm, math.exp(lw1 + lg1 + lr1 + lp1), math.exp(lw0 + lg0 + lr0 + lp0))
    rel = np.where(
        lm,
        math.sqrt((lw1 * lw1 + lg1 * lg1 + lr1 * lr1 + lp1 * lp1) / 3.0),
        math.sqrt((lw0 * lw0 + lg0 * lg0 + lr0 * lr0 + lp0 * lp0) / 3.0),
    )
    offset_term = b.torque_offset / (params.axle_load * params.r0)
    x = np.abs(used) * down - 2.0 * b.noise - offset_term
    with np.errstate(invalid="ignore"):
        lower = np.where(moving, np.where(x > 0.0, x, 0.0), np.nan)  # max(0.0, x): 0 for NaN
        slip_ok = slip_state * np.copysign(1.0, used) >= cfg.min_slip
    code = np.select(
        [
            ~moving,
            no_mode[ko] & (cfg.fallback == "withhold"),
            ~says[ko],
            ~at[ko] | ~(to - since[ko] >= cfg.hold_time),
            cfg.use_slip & calibrated & ~slip_ok,
        ],
        [1, 2, 3, 4, 5],
        default=-1,
    )
    est, spread, mean = _block_stats(mu, at_idx, n_at[ko], held[ko], code == -1, block)
    with np.errstate(invalid="ignore"):
        unsteady = cfg.use_steadiness & (spread > cfg.steadiness * mean + 0.005)
        code = np.where(code != -1, code, np.where(~np.isfinite(spread), 6, np.where(unsteady, 7, 0)))
    pub = code == 0
    nan = np.full(m, np.nan)
    e = np.where(pub, est, np.nan)
    with np.errstate(invalid="ignore", over="ignore"):
        sigma = np.sqrt((e * rel) ** 2 + b.noise**2 + offset_term**2 + (spread / 2.0) ** 2)
        y = e * down - 2.0 * b.noise - offset_term
        low = np.where(pub, np.where(y > 0.0, y, 0.0), np.nan)
        high = e * up + 2.0 * b.noise + offset_term + spread
    return LimitBatch(
        t=to.copy(),
        estimate=e,
        sigma=np.where(pub, sigma, nan),
        low=low,
        high=np.where(pub, high, nan),
        lower_bound=lower,
        at_limit=pub,
        used=used,
        reason=np.asarray(_REASONS, dtype=object)[code].tolist(),
    )


#: The reasons of :meth:`LimitEstimator._output`, indexed by :func:`limit_batch`'s codes.
_REASONS = (
    "",
    "below min_speed",
    "no controller state",
    "not at the limit",
    "limit not held long enough",
    "slip does not corroborate",
    "no samples",
    "used adhesion not steady",
)


class _ModeCodes(dict[str | None, int]):
    """``controller_at_limit`` of each distinct mode once: 1 (says), 0 (does not), -1 (None)."""

    def __missing__(self, key: str | None) -> int:
        says = controller_at_limit(key)
        code = -1 if says is None else int(says)
        self[key] = code
        return code


def _batch_says(mode: Sequence[str | None] | None, n: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Per sample: whether the controller says it holds the peak, and whether there is no mode."""
    if mode is None:
        return np.zeros(n, bool), np.ones(n, bool)
    codes = np.fromiter(map(_ModeCodes().__getitem__, mode), np.int8, n)
    return codes == 1, codes == -1


def _batch_slip(
    ref: LimitEstimator,
    t: NDArray[np.float64],
    w: NDArray[np.float64],
    speed: NDArray[np.float64],
    ratio: NDArray[np.float64],
    ko: NDArray[np.intp],
    per_sample: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """:meth:`LimitEstimator._slip`: (its return value per sample, only with ``per_sample``, else
    empty; ``self.slip`` and ``self.offset is not None`` after each sample of ``ko``).

    A sample whose slip ``c`` is not finite changes nothing; among the others, a run of zero
    torque starts the clock (``_zero_since``) on its first sample and calibrates on the later
    ones ``calibration_delay`` after it. With ``a = 1 - g``, ``g = dt / (tau + dt)``, the offset
    ``y_j = y_{j-1} + g (c_j - y_{j-1})`` of the j-th calibrating sample is ``c_j + e_j`` with
    ``e_j = a e_{j-1} + a (c_{j-1} - c_j)`` (``e_0 = a (y_init - c_0)``): a first-order recursion
    that keeps a constant ``c`` exact, as the streaming form does.
    """
    cfg = ref.config
    n = len(t)
    vv = np.maximum(speed, 1.0)  # NaN stays NaN, as max(NaN, 1.0)
    with np.errstate(all="ignore"):
        c = (ref.params.r0 * w - vv) / vv
        finite = np.isfinite(c)
        zero = finite & (np.abs(ratio) < cfg.zero_torque)
    f = np.flatnonzero(finite)
    zf = zero[f]
    first = zf.copy()
    first[1:] &= ~zf[:-1]
    if zf.any():
        pos = np.arange(len(f))
        tf = t[f]
        with np.errstate(invalid="ignore"):
            late = tf - tf[np.maximum.accumulate(np.where(first, pos, 0))] >= cfg.calibration_delay
        upd = f[zf & ~first & late]
    else:
        upd = f[:0]
    init = n > 0 and bool(zero[0])  # the k == 0 offset: at rest on the first sample
    c_init = float(c[0]) if init else math.nan
    off_u = np.zeros(0)
    if len(upd):
        g = (1.0 / ref.rate) / (cfg.calibration_tau + 1.0 / ref.rate)
        a = 1.0 - g
        cu = c[upd]
        drive = np.empty(len(upd))
        drive[0] = a * ((c_init if init else cu[0]) - cu[0])
        drive[1:] = a * (cu[:-1] - cu[1:])
        off_u = cu + first_order(a, drive, 0.0)

    def offset_at(k: NDArray[np.intp]) -> NDArray[np.float64]:
        j = np.searchsorted(upd, k, side="right") - 1  # the last calibrating sample up to k
        return np.where(j >= 0, off_u[np.maximum(j, 0)] if len(upd) else c_init, c_init)

    now = np.zeros(0)
    if per_sample:
        now = np.where(finite, c - offset_at(np.arange(n)), np.nan)
    last = f[np.maximum(np.searchsorted(f, ko, side="right") - 1, 0)] if len(f) else ko
    state = np.where(ko >= (f[0] if len(f) else n), c[last] - offset_at(last), np.nan)
    calibrated = ~np.isnan(offset_at(ko))
    return now, state, calibrated


def _bound_means(mu: NDArray[np.float64], ko: NDArray[np.intp], n_bound: int, dec: int) -> NDArray[np.float64]:
    """Mean of the last ``n_bound`` (fewer at the start) ``mu`` up to each of ``ko``, the outputs
    every ``dec`` samples."""
    m = len(ko)
    out = np.empty(m)
    q = n_bound // dec
    if n_bound % dec == 0 and m >= q:  # sums of q consecutive chunks of dec samples
        chunks = mu[: m * dec].reshape(m, dec).sum(axis=1)
        out[q - 1 :] = np.lib.stride_tricks.sliding_window_view(chunks, q).sum(axis=1) / n_bound
        full = np.arange(m) >= q - 1
    else:
        full = ko + 1 >= n_bound
        if full.any():
            out[full] = mu[ko[full, None] + np.arange(1 - n_bound, 1)].sum(axis=1) / n_bound
    for i in np.flatnonzero(~full).tolist():  # the first bound_window * output_rate outputs at most
        k = int(ko[i])
        out[i] = math.fsum(mu[: k + 1].tolist()) / (k + 1)
    return out


def _block_stats(
    mu: NDArray[np.float64],
    at_idx: NDArray[np.intp],
    n_at: NDArray[np.intp],
    held: NDArray[np.intp],
    sel: NDArray[np.bool_],
    block: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:meth:`LimitEstimator._blocks` at the outputs ``sel``: (largest |block mean|, spread, mean
    |block mean|); NaN elsewhere.

    The hold of an output is the last ``held`` at-samples of its run, ending with the
    ``n_at``-th at-sample; its blocks are aligned to the newest. One step per number of blocks
    (and per hold length shorter than a block).
    """
    m = len(sel)
    est, spread, mean = np.full(m, np.nan), np.full(m, np.nan), np.full(m, np.nan)
    cand = np.flatnonzero(sel)
    if not len(cand):
        return est, spread, mean
    h, end = held[cand], n_at[cand]
    nb = h // block
    length = np.where(nb >= 1, nb * block, h)
    for L in np.unique(length).tolist():
        g = cand[length == L]
        ends = end[length == L]
        x = mu[at_idx[ends[:, None] + np.arange(-L, 0)]]
        k = L // block if L >= block else 1
        blocks = np.abs(x.reshape(len(g), k, L // k).mean(axis=2))
        hi = blocks.max(axis=1)
        est[g] = hi
        spread[g] = hi - blocks.min(axis=1)
        mean[g] = blocks.mean(axis=1)
    return est, spread, mean
