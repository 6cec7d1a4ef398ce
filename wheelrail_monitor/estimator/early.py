"""Early warning "contaminated rail" before the wheel slips: a Kalman bank linearised at zero
creepage and a multiple-model posterior from its innovations (issue 11, item 5;
``docs/estimator.md`` section 8).

Below the adhesion limit the torque says nothing about the rail, but the creep-curve slope
does: in the Polach family the initial slope is 125.7 on dry rail, 80.0 at a peak of 0.30,
53.5 at 0.25 and 35.9 at 0.20 and below, and the slope sets the creep damping of the wheelset's
lateral and yaw motion. Each filter of the bank assumes one slope (eq. 2-3 linearised at zero
creepage); the innovations' likelihood over a window, ``sum_k -1/2 e_k^T S^-1 e_k - 1/2 ln det S``,
gives a posterior per design (flat prior). The eq. (4) normalised RMS leaves out the
``ln det S`` term: a filter that expects larger innovations looks better by it, which is why
the matched filter is not the one with the lowest eq. (4) residual.

:class:`EarlyWarning` sample by sample, :func:`early_batch` over arrays.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.estimator.kalman import N_X, BankConfig, FilterDesign, KalmanBank
from wheelrail_monitor.estimator.recursion import first_order
from wheelrail_monitor.plant.creep import curve_from_peak
from wheelrail_monitor.plant.imu import ImuModel
from wheelrail_monitor.plant.wheelset import creep_coefficients
from wheelrail_monitor.plant.wheelset_params import WheelsetParams

__all__ = ["EarlyConfig", "EarlyOutput", "EarlyBatch", "EarlyWarning", "early_batch", "running_mean", "zero_creep_bank"]


@dataclass(frozen=True, slots=True)
class EarlyConfig:
    """Tuning of :class:`EarlyWarning` (keyword arguments).

    Attributes
    ----------
    designs : tuple of (str, float)
        Name and peak adhesion of the curve of each filter (linearised at zero creepage: the
        curve's initial slope).
    contaminated_from : int
        Designs from this index on count as contaminated rail.
    window : float
        Likelihood window [s].
    threshold : float
        Flag when the posterior of the contaminated designs exceeds this [-].
    min_speed : float
        No flag below this measured speed [m/s] (measured at 20-50 m/s).
    output_rate : float
        Output rate [Hz].
    bias_tau : float
        The gyro's and accelerometer's means are removed before the bank: their running mean over
        the samples so far, then an exponential mean of this time constant [s] (on tangent track the
        true means are zero; a bias left in the innovations favours the filters that expect larger
        ones). 0: not removed.
    bank : BankConfig
        Noise model and gain schedule of the filters (its curves and operating point unused).
    """

    designs: tuple[tuple[str, float], ...] = (("dry", 0.40), ("p30", 0.30), ("damp", 0.25), ("wet", 0.10))
    contaminated_from: int = 2
    window: float = 1.0
    threshold: float = 0.5
    min_speed: float = 20.0
    output_rate: float = 20.0
    bias_tau: float = 5.0
    bank: BankConfig = field(default_factory=BankConfig)

    def __post_init__(self) -> None:
        if len(self.designs) < 2:
            raise ConfigError("EarlyConfig.designs needs at least two curves")
        if not 0 < self.contaminated_from < len(self.designs):
            raise ConfigError(f"EarlyConfig.contaminated_from must be in 1..{len(self.designs) - 1}")
        for name in ("window", "output_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"EarlyConfig.{name} must be a positive number, got {v!r}")
        if not 0.0 < self.threshold < 1.0:
            raise ConfigError(f"EarlyConfig.threshold must be in (0, 1), got {self.threshold!r}")
        if not (math.isfinite(self.min_speed) and self.min_speed >= 0):
            raise ConfigError(f"EarlyConfig.min_speed must be >= 0, got {self.min_speed!r}")
        if not (math.isfinite(self.bias_tau) and self.bias_tau >= 0):
            raise ConfigError(f"EarlyConfig.bias_tau must be >= 0, got {self.bias_tau!r}")


def zero_creep_bank(params: WheelsetParams, imu: ImuModel, config: EarlyConfig) -> KalmanBank:
    """A :class:`KalmanBank` whose filters are the designs of ``config`` at zero creepage.

    The bank takes its designs from curves at an operating fraction of their peak (>= 0.5);
    here they are replaced before any gain is designed (the gain cache is keyed by the designs).
    """
    designs = tuple(
        FilterDesign(n, 0.0, *creep_coefficients(params, curve_from_peak(n, pk), 0.0)) for n, pk in config.designs
    )
    bank = KalmanBank(params, imu, config=config.bank)
    # TODO(lead): a ``designs=`` keyword of KalmanBank would make these five lines one argument.
    from wheelrail_monitor.estimator import kalman

    bank.designs = designs
    bank.n = len(designs)
    bank._cache = kalman._GAIN_CACHES.setdefault((params, imu, bank.config, bank.track, designs), {})
    bank._mode_cache = {}
    for name in ("_x", "_xp"):
        setattr(bank, name, np.zeros((bank.n, N_X)))
    for name in ("_zp", "_e"):
        setattr(bank, name, np.zeros((bank.n, 2)))
    bank.residuals = np.zeros(bank.n)
    return bank


class EarlyOutput(NamedTuple):
    """One output of :class:`EarlyWarning`.

    Attributes
    ----------
    t : float
        Time of the last sample used [s].
    posterior : tuple of float
        Posterior probability of each design over the window [-].
    contaminated : float
        Sum of the posterior of the contaminated designs [-]; NaN until the window is full or
        below ``min_speed``.
    flag : bool
        ``contaminated > threshold`` and not at the adhesion limit.
    """

    t: float
    posterior: tuple[float, ...]
    contaminated: float
    flag: bool


class EarlyWarning:
    """Streaming early warning; push one IMU sample at a time.

    Parameters
    ----------
    params : WheelsetParams
        Configured wheelset.
    imu : ImuModel
        IMU rate and noise.
    config : EarlyConfig, keyword-only
        Tuning.
    """

    def __init__(self, params: WheelsetParams, imu: ImuModel, *, config: EarlyConfig | None = None) -> None:
        self.config = cfg = config or EarlyConfig()
        self.bank = zero_creep_bank(params, imu, cfg)
        self.n_w = max(1, round(cfg.window * imu.rate))
        dec = imu.rate / cfg.output_rate
        if abs(dec - round(dec)) > 1e-9 or round(dec) < 1:
            raise ConfigError(f"IMU rate {imu.rate:g} Hz is not a multiple of the output rate {cfg.output_rate:g} Hz")
        self.decimation = int(round(dec))
        self.n_tau = round(cfg.bias_tau * imu.rate)
        self.reset()

    def reset(self) -> None:
        """Forget the filter states and the window."""
        self.bank.reset()
        self._ll: deque[NDArray[np.float64]] = deque()
        self._sum = np.zeros(self.bank.n)
        self._k = 0
        self._mean = [0.0, 0.0]

    def push(
        self, t: float, yaw_rate: float, lat_acc: float, speed: float, at_limit: bool = False
    ) -> EarlyOutput | None:
        """Process one sample; an output every ``decimation`` samples.

        ``at_limit``: the wheelset is at the adhesion limit now (the zero-creepage designs do not
        hold there; the at-limit estimate speaks instead): no flag.
        """
        cfg = self.config
        if self.n_tau > 0:
            a = 1.0 / min(self._k + 1, self.n_tau)
            m = self._mean
            m[0] += a * (yaw_rate - m[0])
            m[1] += a * (lat_acc - m[1])
            yaw_rate, lat_acc = yaw_rate - m[0], lat_acc - m[1]
        E = self.bank.update(yaw_rate, lat_acc, speed)
        if speed >= self.bank.config.speed_min:
            ll = -0.5 * E * E + np.log(self.bank.gains(speed).inv_sd).sum(axis=1)
        else:
            ll = np.zeros(self.bank.n)
        self._ll.append(ll)
        self._sum += ll
        if len(self._ll) > self.n_w:
            self._sum -= self._ll.popleft()
        self._k += 1
        if self._k % self.decimation:
            return None
        if self._k % (self.n_w * 10) == 0:
            self._sum = np.sum(np.array(self._ll), axis=0)  # against round-off drift
        post = np.exp(self._sum - self._sum.max())
        post /= post.sum()
        ok = len(self._ll) >= self.n_w and speed >= cfg.min_speed
        pc = float(post[cfg.contaminated_from :].sum()) if ok else math.nan
        return EarlyOutput(t, tuple(post.tolist()), pc, bool(ok and pc > cfg.threshold and not at_limit))


def running_mean(x: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """``m_k = m_{k-1} + (x_k - m_{k-1}) / min(k, n)`` (k from 1): the mean of the samples so far,
    then an exponential mean of ``n`` samples; what :class:`EarlyWarning` subtracts."""
    out = np.empty(len(x))
    k = min(n, len(x))
    out[:k] = np.cumsum(x[:k]) / np.arange(1, k + 1)
    if len(x) > k:
        c = 1.0 / n
        out[k:] = first_order(1.0 - c, c * x[k:], float(out[k - 1]))
    return out


class EarlyBatch(NamedTuple):
    """:class:`EarlyWarning` outputs as arrays of shape (M,) (posterior (M, n))."""

    t: NDArray[np.float64]
    posterior: NDArray[np.float64]
    contaminated: NDArray[np.float64]
    flag: NDArray[np.bool_]


def early_batch(
    params: WheelsetParams,
    imu: ImuModel,
    t: NDArray[np.float64],
    yaw_rate: NDArray[np.float64],
    lat_acc: NDArray[np.float64],
    speed: NDArray[np.float64],
    at_limit: NDArray[np.bool_] | None = None,
    *,
    config: EarlyConfig | None = None,
) -> EarlyBatch:
    """:class:`EarlyWarning` over whole arrays (the same numbers to round-off)."""
    cfg = config or EarlyConfig()
    bank = zero_creep_bank(params, imu, cfg)
    n_w = max(1, round(cfg.window * imu.rate))
    dec = int(round(imu.rate / cfg.output_rate))
    v = np.asarray(speed, float)
    y, a = np.asarray(yaw_rate, float), np.asarray(lat_acc, float)
    n_tau = round(cfg.bias_tau * imu.rate)
    if n_tau > 0:
        y, a = y - running_mean(y, n_tau), a - running_mean(a, n_tau)
    E = bank.run_batch(y, a, v)
    cells = np.round(np.maximum(v, bank.config.speed_min) / bank.config.speed_step).astype(np.int64)
    logdet = np.zeros((len(v), bank.n))
    for c in np.unique(cells).tolist():
        sel = cells == c
        logdet[sel] = np.log(bank.gains(float(v[sel][0])).inv_sd).sum(axis=1)
    ll = np.where((v >= bank.config.speed_min)[:, None], -0.5 * E * E + logdet, 0.0)
    cl = np.vstack([np.zeros((1, bank.n)), np.cumsum(ll, axis=0)])
    idx = np.arange(dec - 1, len(v), dec)
    lo = np.maximum(idx + 1 - n_w, 0)
    win = cl[idx + 1] - cl[lo]
    post = np.exp(win - win.max(axis=1, keepdims=True))
    post /= post.sum(axis=1, keepdims=True)
    ok = (idx + 1 >= n_w) & (v[idx] >= cfg.min_speed)
    pc = np.where(ok, post[:, cfg.contaminated_from :].sum(axis=1), np.nan)
    lim = np.zeros(len(idx), bool) if at_limit is None else np.asarray(at_limit, bool)[idx]
    flag = ok & (np.nan_to_num(pc) > cfg.threshold) & ~lim
    return EarlyBatch(np.asarray(t, float)[idx], post, pc, flag)
