"""Bank of Kalman filters on the linearised lateral model, eq. (2)-(3).

Each filter assumes one *design* rail condition (its creep coefficients at the operating point the
traction controller holds); the filter that matches the real condition leaves the smallest
innovations, the residuals ``E_i`` of the method. Steady-state gains, scheduled on speed and
cached; :meth:`KalmanBank.update` per sample, :meth:`KalmanBank.run_batch` over arrays (modal
form). Design curves, operating point, noise, schedule and residuals: ``docs/estimator.md`` section 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_discrete_are

from wheelrail_monitor.estimator.recursion import first_order
from wheelrail_monitor.plant.creep import CreepCurve, builtin_curves
from wheelrail_monitor.plant.imu import ImuModel
from wheelrail_monitor.plant.track import LOW_INTERFERENCE, TrackSpectrum, discretise
from wheelrail_monitor.plant.wheelset import creep_coefficients, linearised
from wheelrail_monitor.plant.wheelset_params import WheelsetParams

__all__ = ["DESIGN_CURVES", "BankConfig", "FilterDesign", "Gains", "KalmanBank", "design_filters"]

#: Design curves of filters 1..4 (see module docstring).
DESIGN_CURVES: tuple[str, ...] = ("C_A", "C_C", "C_H", "C_F")
N_X = 5
N_Z = 2
#: Gain schedules by design (parameters, IMU, bank config, track, design points): shared by all
#: banks of the same design in a process, so that batch runs do not redesign per call.
_GAIN_CACHES: dict[tuple[object, ...], dict[int, Gains]] = {}
#: Eigenvalues, eigenvectors and their inverse of a gain cell's ``M`` (modal run_batch).
_Modes = tuple[NDArray[np.complex128], NDArray[np.complex128], NDArray[np.complex128]]


@dataclass(frozen=True, slots=True)
class BankConfig:
    """Tuning of the filter bank.

    Attributes
    ----------
    design_curves : tuple of str
        Names of the design curves of filters 1..n (built-in or given to :func:`design_filters`).
    operating_fraction : float
        Operating point on each design curve, as a fraction of its peak on the rising side.
    model_noise : float
        Intensity of white model error on the lateral and yaw accelerations [(m/s^2)^2 s].
    track_noise_scale : float
        Multiplier on the physical track-input intensity ``pi A_a v`` the filters assume [-].
    speed_step : float
        Grid of the gain schedule [m/s].
    speed_min : float
        Below this speed [m/s] the filters hold (creep theory does not apply at standstill).
    """

    design_curves: tuple[str, ...] = DESIGN_CURVES
    operating_fraction: float = 0.99
    model_noise: float = 1e-6
    track_noise_scale: float = 0.01
    speed_step: float = 0.25
    speed_min: float = 3.0

    def __post_init__(self) -> None:
        if len(self.design_curves) < 2:
            raise ValueError("a filter bank needs at least two design curves")
        if not 0.5 <= self.operating_fraction <= 1.0:
            raise ValueError(f"operating_fraction must be in [0.5, 1], got {self.operating_fraction}")
        if (
            not self.track_noise_scale > 0
            or not self.model_noise >= 0
            or not self.speed_step > 0
            or not self.speed_min > 0
        ):
            raise ValueError("model_noise must be >= 0, speed_step and speed_min > 0")


@dataclass(frozen=True, slots=True)
class FilterDesign:
    """One filter's design point: curve, operating creepage and creep coefficients [N]."""

    curve: str
    creep: float
    g11: float
    g22: float


@dataclass(frozen=True)
class Gains:
    """Discrete steady-state filter of the whole bank at one speed.

    Attributes
    ----------
    Phi : ndarray, shape (n, 5, 5)
        State transition per sample.
    C : ndarray, shape (n, 2, 5)
        Measurement matrices.
    K : ndarray, shape (n, 5, 2)
        Steady-state Kalman gains (a-priori to a-posteriori).
    inv_sd : ndarray, shape (n, 2)
        1 / sqrt of the steady-state innovation variances.
    M : ndarray, shape (5n, 5n)
        Block-diagonal ``(I - K C) Phi``: a-posteriori state recursion (batch mode).
    L : ndarray, shape (5n, 2)
        Stacked ``K`` (batch mode).
    CPhi : ndarray, shape (2n, 5n)
        Block-diagonal ``C Phi``: innovation ``e_k = z_k - CPhi x_{k-1}`` (batch mode).
    speed : float
        Grid speed [m/s].
    """

    Phi: NDArray[np.float64]
    C: NDArray[np.float64]
    K: NDArray[np.float64]
    inv_sd: NDArray[np.float64]
    M: NDArray[np.float64]
    L: NDArray[np.float64]
    CPhi: NDArray[np.float64]
    speed: float


def design_filters(
    params: WheelsetParams, config: BankConfig, curves: dict[str, CreepCurve] | None = None
) -> tuple[FilterDesign, ...]:
    """(g11, g22) of each filter from its design curve (see module docstring)."""
    known = dict(builtin_curves())
    if curves:
        known.update(curves)
    out = []
    for name in config.design_curves:
        if name not in known:
            raise ValueError(f"unknown design curve {name!r}")
        c = known[name]
        s0 = c.creep_at_fraction(config.operating_fraction)
        g11, g22 = creep_coefficients(params, c, s0)
        out.append(FilterDesign(curve=name, creep=s0, g11=g11, g22=g22))
    return tuple(out)


class KalmanBank:
    """The filter bank: measurements in, normalised residuals out.

    Parameters
    ----------
    params : WheelsetParams
        Wheelset parameters (eq. 2-3).
    imu : ImuModel
        Sampling rate and measurement noise.
    config : BankConfig, keyword-only
        Tuning.
    track : TrackSpectrum, keyword-only
        Track spectrum for the process noise.
    curves : dict, keyword-only
        Extra curves the design may name.
    """

    def __init__(
        self,
        params: WheelsetParams,
        imu: ImuModel,
        *,
        config: BankConfig | None = None,
        track: TrackSpectrum = LOW_INTERFERENCE,
        curves: dict[str, CreepCurve] | None = None,
    ) -> None:
        self.params = params
        self.imu = imu
        self.config = config or BankConfig()
        self.track = track
        self.designs = design_filters(params, self.config, curves)
        self.n = len(self.designs)
        self.dt = 1.0 / imu.rate
        self.R = np.diag([imu.gyro_sigma**2, imu.accel_sigma**2])
        # Gains depend only on the design inputs: banks of the same design share one cache.
        key = (params, imu, self.config, track, self.designs)
        self._cache: dict[int, Gains] = _GAIN_CACHES.setdefault(key, {})
        self._mode_cache: dict[int, _Modes | None] = {}
        # Preallocated per-sample buffers.
        self._x = np.zeros((self.n, N_X))
        self._xp = np.zeros((self.n, N_X))
        self._zp = np.zeros((self.n, N_Z))
        self._e = np.zeros((self.n, N_Z))
        self._z = np.zeros(N_Z)
        self.residuals = np.zeros(self.n)

    # -- design ---------------------------------------------------------------------------
    def _grid_index(self, speed: float) -> int:
        return int(round(max(speed, self.config.speed_min) / self.config.speed_step))

    def gains(self, speed: float) -> Gains:
        """The discrete steady-state filters at the grid speed nearest ``speed`` (cached)."""
        i = self._grid_index(speed)
        g = self._cache.get(i)
        if g is None:
            g = self._design(i * self.config.speed_step)
            self._cache[i] = g
        return g

    def _design(self, v: float) -> Gains:
        p = self.params
        N = -v * self.track.omega_r
        q_track = self.config.track_noise_scale * math.pi * self.track.A_a * v
        Phis, Cs, Ks, sds = [], [], [], []
        for d in self.designs:
            lin = linearised(p, v, d.g11, d.g22, track_pole=N)
            Qc = q_track * (lin.G @ lin.G.T)
            Qc[1, 1] += self.config.model_noise
            Qc[2, 2] += self.config.model_noise / (p.L_g**2)
            Phi, Qd = discretise(lin.A, Qc, self.dt)
            C = lin.C
            P = solve_discrete_are(Phi.T, C.T, Qd + 1e-18 * np.eye(N_X), self.R)
            S = C @ P @ C.T + self.R
            K = P @ C.T @ np.linalg.inv(S)
            Phis.append(Phi)
            Cs.append(C)
            Ks.append(K)
            sds.append(1.0 / np.sqrt(np.diag(S)))
        Phi_a, C_a, K_a = np.array(Phis), np.array(Cs), np.array(Ks)
        n = self.n
        M = np.zeros((N_X * n, N_X * n))
        CPhi = np.zeros((N_Z * n, N_X * n))
        for i in range(n):
            sl = slice(N_X * i, N_X * (i + 1))
            M[sl, sl] = (np.eye(N_X) - K_a[i] @ C_a[i]) @ Phi_a[i]
            CPhi[N_Z * i : N_Z * (i + 1), sl] = C_a[i] @ Phi_a[i]
        return Gains(
            Phi=Phi_a, C=C_a, K=K_a, inv_sd=np.array(sds), M=M, L=K_a.reshape(N_X * n, N_Z), CPhi=CPhi, speed=v
        )

    # -- online (one sample at a time) -----------------------------------------------------
    def reset(self) -> None:
        """Zero the state estimates (e.g. after a gap in the data)."""
        self._x[:] = 0.0

    def update(self, yaw_rate: float, lat_acc: float, speed: float) -> NDArray[np.float64]:
        """Process one sample; returns the residuals ``E_i`` of the n filters (a view, shape (n,)).

        Below ``speed_min`` the filters do not run and the residuals are 0.
        """
        if speed < self.config.speed_min:
            self.residuals[:] = 0.0
            return self.residuals
        g = self.gains(speed)
        z = self._z
        z[0] = yaw_rate
        z[1] = lat_acc
        np.matmul(g.Phi, self._x[:, :, None], out=self._xp[:, :, None])  # predict
        np.matmul(g.C, self._xp[:, :, None], out=self._zp[:, :, None])
        np.subtract(z, self._zp, out=self._e)  # innovation
        np.matmul(g.K, self._e[:, :, None], out=self._x[:, :, None])
        self._x += self._xp  # correct
        self._e *= g.inv_sd
        np.square(self._e, out=self._e)
        np.sum(self._e, axis=1, out=self.residuals)
        np.sqrt(self.residuals, out=self.residuals)
        return self.residuals

    # -- batch -----------------------------------------------------------------------------
    def run_batch(
        self, yaw_rate: NDArray[np.float64], lat_acc: NDArray[np.float64], speed: NDArray[np.float64] | float
    ) -> NDArray[np.float64]:
        """Residuals for whole arrays of samples, shape (N, n), from a zero initial state.

        Same equations as :meth:`update`: the a-posteriori recursion ``x_k = M x_{k-1} + L z_k``
        with ``M = (I - K C) Phi``. Within a run of samples in one gain-schedule cell it is
        linear time-invariant, so it is run in modal form: with ``M = V diag(lam) V^-1`` each
        mode obeys the scalar recursion ``y_k = lam y_{k-1} + w_k``, run by
        :func:`~wheelrail_monitor.estimator.recursion.first_order` in compiled code (LAPACK's
        banded triangular solve, what ``scipy.signal.lfilter`` computes without its 0.3-1 s
        import); the predicted measurements are
        ``C Phi x_{k-1} = (C Phi V) y_{k-1}``. Agrees with the per-sample :meth:`update` to
        round-off (relative 1e-14 measured); a cell whose eigenvectors are ill-conditioned
        (never seen) falls back to the plain loop.
        """
        z = np.column_stack([np.asarray(yaw_rate, float), np.asarray(lat_acc, float)])
        n_s = len(z)
        v = np.broadcast_to(np.asarray(speed, float), (n_s,))
        idx = np.round(np.maximum(v, self.config.speed_min) / self.config.speed_step).astype(np.int64)
        running = v >= self.config.speed_min
        out = np.zeros((n_s, self.n))
        x = np.zeros(N_X * self.n)
        cuts = np.flatnonzero(np.diff(idx) != 0) + 1
        starts = np.concatenate([[0], cuts])
        ends = np.concatenate([cuts, [n_s]])
        for a, b in zip(starts.tolist(), ends.tolist(), strict=False):
            if not running[a]:
                continue
            g = self.gains(float(v[a]))
            modes = self._modes(g)
            if modes is None:
                x = self._run_loop(g, z[a:b], x, out[a:b])
                continue
            lam, V, Vi = modes
            W = z[a:b] @ (Vi @ g.L).T
            Y = np.empty((b - a + 1, len(lam)), complex)
            Y[0] = Vi @ x
            for i in range(len(lam)):
                Y[1:, i] = first_order(complex(lam[i]), W[:, i], complex(Y[0, i]))
            x = (V @ Y[-1]).real
            zp = (Y[:-1] @ (g.CPhi @ V).T).real.reshape(b - a, self.n, N_Z)
            E = (z[a:b, None, :] - zp) * g.inv_sd
            out[a:b] = np.sqrt(np.sum(E * E, axis=2))
        self._x[:] = x.reshape(self.n, N_X)
        return out

    def _modes(self, g: Gains) -> _Modes | None:
        """Eigen-decomposition of a cell's ``M`` (cached), or None if it is ill-conditioned."""
        key = id(g)
        if key not in self._mode_cache:
            lam, V = np.linalg.eig(g.M)
            cond = np.linalg.cond(V)
            self._mode_cache[key] = (lam, V, np.linalg.inv(V)) if cond < 1e8 else None
        return self._mode_cache[key]

    def _run_loop(
        self, g: Gains, z: NDArray[np.float64], x: NDArray[np.float64], out: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The plain per-sample recursion over one cell (fallback of :meth:`run_batch`)."""
        Lz = z @ g.L.T
        Xprev = np.empty((len(z), N_X * self.n))
        for k in range(len(z)):
            Xprev[k] = x
            x = g.M @ x + Lz[k]
        E = z[:, None, :] - (Xprev @ g.CPhi.T).reshape(len(z), self.n, N_Z)
        E *= g.inv_sd
        out[:] = np.sqrt(np.sum(E * E, axis=2))
        return x
