"""Traction controller: a creep PI whose reference seeks and holds the peak of an unknown creep curve.

Inner loop: PI on creepage, gains scheduled with speed, torque and rate limits with
anti-windup. Outer loop: peak seeking on a drive-side adhesion observer, modes
:class:`Mode` ``SEEK`` -> ``HOLD`` -> ``BACKOFF`` -> ``SEEK``. With a driver's demand the torque
is the demand below the adhesion limit and the seeker is the anti-slip (traction) or
wheel-slide protection (braking, mirrored creepage) above it; the creepage is measured from the
zero-torque creepage (calibrated at the start and while coasting), so speed and radius errors do
not move the operating point. Design and defaults: ``docs/model.md``, sections 9 and 12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from wheelrail_monitor.errors import ConfigError
from wheelrail_monitor.plant.wheelset_params import WheelsetParams

__all__ = [
    "PiTuning",
    "TractionController",
    "Mode",
    "OFFSET_RESOLUTION",
    "OFFSET_MAX",
    "IDLE_ADHESION",
    "JOIN_MAX_WAIT",
]

#: A zero-torque creepage smaller than this (0.01 %) is taken as 0 [-]: below what speed and radius
#: are known to, and it keeps an error-free run exactly what it was (in floating point
#: ``r0 * (v / r0) - v`` is not exactly 0, and one period after the start the free wheel creeps by
#: a few 1e-6).
OFFSET_RESOLUTION: float = 1e-4
#: Largest zero-torque creepage offset believed [-] (a 5 % speed or radius error is a fault).
OFFSET_MAX: float = 0.1

#: Observed adhesion below which a wheelset without torque is taken to roll freely, its creepage
#: the zero-torque creepage (what a controller joining a running drive calibrates,
#: :meth:`TractionController.reset`) [-].
IDLE_ADHESION: float = 0.005
#: Seconds at zero torque after which a joining controller calibrates whatever adhesion it
#: observes (a wheel relaxes from a slip in well under this; noise may never get below
#: :data:`IDLE_ADHESION`) [s].
JOIN_MAX_WAIT: float = 2.0


class Mode(Enum):
    """Phase of the peak seeker."""

    SEEK = "seek"
    HOLD = "hold"
    BACKOFF = "backoff"


@dataclass(frozen=True, slots=True)
class PiTuning:
    """Tuning of :class:`TractionController` (all keyword arguments, units SI).

    Attributes
    ----------
    crossover : float
        Creep-loop crossover wc [rad/s].
    integral_corner : float
        wi = Ki / Kp [rad/s].
    rate_limit : float
        Maximum rate of rising torque [N m/s].
    cut_rate : float
        Maximum rate of falling torque [N m/s].
    ramp_rate : float
        Creepage ramp of SEEK [1/s] (0.08 = 8 % creepage per second), capped at low adhesion
        and high speed (:meth:`TractionController._rate_cap`).
    drop : float
        Relative fall of mu_hat below its maximum that ends SEEK [-].
    change : float
        Relative change of the filtered mu_hat in HOLD that ends HOLD (-> BACKOFF) [-].
    change_time : float
        How long the change must last [s].
    restart_fraction : float
        BACKOFF slews s_ref down to this fraction of the held creepage (or of the creepage at
        the change, if lower), from where SEEK restarts [-].
    slew_rate : float
        Rate at which s_ref moves to a HOLD or BACKOFF target [1/s] (capped like the ramp).
    settle_time : float
        Time after entering HOLD before the change detector may be armed [s].
    peak_mismatch : float
        A HOLD whose settled adhesion is more than this fraction below the maximum that ended
        SEEK was found on another rail (it changed during the seek): SEEK again, from there [-].
    mu_filter_tau : float
        Time constant of the low-pass on mu_hat used by the change detector [s].
    observer_tau : float
        Time constant of the wheel-acceleration filter of the observer [s].
    max_creep : float
        Creepage reference limit [-].
    track_tolerance : float
        BACKOFF ends only when the creepage is within this of s_ref [-].
    seek_blank : float
        After a restart, SEEK ignores mu_hat for this long (start-of-ramp transient) [s].
    drop_time : float
        The drop below the maximum must last this long to end SEEK [s].
    drop_creep : float
        ... and the creepage must be at least this far past the maximum's [-] (a real peak
        passage, not an observer transient).
    calibration_delay : float
        While coasting, the zero-torque creepage is calibrated only once the torque has been 0
        this long [s] (the wheel settled).
    calibration_tau : float
        Time constant of that calibration [s].
    """

    crossover: float = 40.0
    integral_corner: float = 8.0
    rate_limit: float = 150.0e3
    cut_rate: float = 1.5e6
    ramp_rate: float = 0.08
    drop: float = 0.004
    change: float = 0.04
    change_time: float = 0.05
    restart_fraction: float = 0.5
    slew_rate: float = 1.0
    settle_time: float = 0.15
    peak_mismatch: float = 0.1
    mu_filter_tau: float = 0.03
    observer_tau: float = 0.01
    max_creep: float = 0.15
    track_tolerance: float = 0.003
    seek_blank: float = 0.05
    drop_time: float = 0.015
    drop_creep: float = 0.0015
    calibration_delay: float = 0.3
    calibration_tau: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "crossover",
            "integral_corner",
            "rate_limit",
            "cut_rate",
            "ramp_rate",
            "drop",
            "change",
            "observer_tau",
            "max_creep",
            "slew_rate",
            "mu_filter_tau",
            "track_tolerance",
            "drop_creep",
            "calibration_tau",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"PiTuning.{name} must be a positive number, got {v!r}")
        for name in ("restart_fraction", "peak_mismatch"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ConfigError(f"PiTuning.{name} must be in (0, 1), got {getattr(self, name)!r}")
        for name in ("change_time", "settle_time", "seek_blank", "drop_time", "calibration_delay"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"PiTuning.{name} must be >= 0, got {getattr(self, name)!r}")


class TractionController:
    """Creep PI with a peak-seeking reference (``docs/model.md``, section 9).

    Parameters
    ----------
    params : WheelsetParams
        Wheelset parameters (inertias, radius, axle load, torque limit).
    tuning : PiTuning, keyword-only
        Controller tuning.

    Notes
    -----
    Call :meth:`update` once per sample, with the sample time, the measured speeds and the
    driver's demand; it returns the torque to apply until the next sample. Time must increase;
    a repeated or backward time returns the previous torque unchanged.

    The seeker works in its own frame: creepage ``c = sigma (s - offset)``, adhesion
    ``sigma mu``, torque ``sigma T``, with ``sigma = +1`` in traction, ``-1`` in braking and
    ``offset`` the measured creepage at zero torque (:attr:`offset`). ``s_ref``, ``mu_hat``,
    ``mu_max``, ``s_at_max``, ``mu_hold`` are in that frame; :attr:`torque` is the physical
    torque. Without a demand (``None``) the frame is the identity and the controller is the
    full-traction controller of ``docs/model.md`` section 9.
    """

    def __init__(self, params: WheelsetParams, *, tuning: PiTuning | None = None) -> None:
        self.p = params
        self.tuning = tuning or PiTuning()
        self.reset()

    def reset(self, *, at_rest: bool = True) -> None:
        """Back to the initial state (no torque, SEEK from zero creepage).

        Parameters
        ----------
        at_rest : bool, keyword-only
            Whether the next sample is taken with no torque on the wheelset (the drive's start),
            so that its creepage is the zero-torque creepage (:attr:`offset`). ``False`` for a
            controller that joins a running drive (restarted while the wheelset carries a
            torque it does not know): the creepage then is mostly the torque's. Such a
            controller first takes the torque off and calibrates the offset once the wheelset
            rolls freely (:meth:`_join`, a fraction of a second), then seeks (section 9 of
            ``docs/model.md``). Taken for the offset, the creepage at the adhesion peak would
            move the seeker's zero there and the hold below the peak (C_B: 0.168 instead of
            0.20); an offset left at 0 would put a worn wheel's operating point off the peak
            (C_C with a 2 % radius error: 88 %) or, in back-off, hold the torque at 0.
        """
        self.mode = Mode.SEEK
        self.torque = 0.0
        self.s_ref = 0.0
        self.integral = 0.0
        self.mu_hat = 0.0
        self.mu_max = -1.0
        self.s_at_max = 0.0
        self.mu_hold = 0.0
        self.mu_filt = 0.0
        self.s_target = 0.0
        self._hold_since = 0.0
        self._armed = False
        self._seek_since = 0.0
        self._drop_since: float | None = None
        self._locked = True
        self._limited = False
        self._v = 1.0
        self._t: float | None = None
        self._w: float | None = None
        self._wdot = 0.0
        self._speed: float | None = None
        self._vdot = 0.0
        self._change_since: float | None = None
        self.offset = 0.0
        self.demand: float | None = None
        self._sigma = 1.0
        self._bound = False
        self._zero_since: float | None = None
        self._idle_since: float | None = None
        self._joining = not at_rest

    @property
    def status(self) -> str:
        """What the drive does: ``traction``, ``brake`` or ``coast``, with ``_limit`` appended when
        the anti-slip controller (traction) or wheel-slide protection (braking) holds the torque
        below the demand at the adhesion limit (``HOLD`` or ``BACKOFF``). Without a demand:
        full traction."""
        d = self.demand
        if d == 0.0:
            return "coast"
        kind = "brake" if d is not None and d < 0 else "traction"
        return f"{kind}_limit" if self.mode is not Mode.SEEK else kind

    def update(self, t: float, omega_R: float, omega_L: float, speed: float, demand: float | None = None) -> float:
        """One control step.

        Parameters
        ----------
        t : float
            Sample time [s].
        omega_R, omega_L : float
            Wheel angular velocities [rad/s].
        speed : float
            Measured vehicle speed [m/s].
        demand : float or None
            The driver's demand as a fraction of the (configured) axle load: ``> 0`` traction,
            ``< 0`` braking, ``0`` coasting; ``None``: full traction (the anti-slip controller
            at the adhesion limit).

        Returns
        -------
        float
            Torque command [N m]: in ``[0, max_torque]`` in traction, ``[-max_brake_torque, 0]``
            in braking, 0 when coasting.
        """
        p, k = self.p, self.tuning
        w = 0.5 * (omega_R + omega_L)
        if self._t is None or self._w is None:
            self._t, self._w = t, w
            self._speed = speed
            v0 = max(speed, 1.0)
            c0 = (p.r0 * w - v0) / v0
            if not self._joining and self.torque == 0.0 and math.isfinite(c0):
                self.offset = min(max(c0, -OFFSET_MAX), OFFSET_MAX) if abs(c0) > OFFSET_RESOLUTION else 0.0
            self.demand = demand
            if demand is not None and demand < 0:
                self._sigma = -1.0
            return self.torque
        dt = t - self._t
        if not dt > 0.0:
            return self.torque
        v = max(speed, 1.0)
        self._v = v
        creep = (p.r0 * w - v) / v
        self.demand = demand

        # Adhesion observer from the drive side; the vehicle's acceleration through the same
        # filter (a wheelset rolling with a braking or accelerating train is not a transient).
        a = dt / (k.observer_tau + dt)
        self._wdot += a * ((w - self._w) / dt - self._wdot)
        if self._speed is not None and math.isfinite(speed):
            self._vdot += a * ((speed - self._speed) / dt - self._vdot)
        self._speed = speed
        inertia = p.I_R + p.I_L
        self._t, self._w = t, w
        if self._joining and not self._join(t, dt, creep):
            return self.torque
        if demand is not None and not self._direction(t, dt, demand, creep):
            self.mu_hat = self._sigma * (self.torque - inertia * self._wdot) / (p.axle_load * p.r0)
            self.mu_filt = self.mu_hat
            return self.torque
        sg = self._sigma
        self.mu_hat = sg * ((self.torque - inertia * self._wdot) / (p.axle_load * p.r0))
        self.mu_filt += dt / (k.mu_filter_tau + dt) * (self.mu_hat - self.mu_filt)
        c = sg * (creep - self.offset)

        self._seek_or_hold(t, dt, c)

        # Creep PI, gains scheduled with speed; torque limits in the seeker's frame.
        if demand is None:
            upper = p.max_torque
        elif demand > 0:
            upper = min(demand * p.axle_load * p.r0, p.max_torque)
        else:
            upper = min(-demand * p.axle_load * p.r0, p.max_brake_torque)
        torque = sg * self.torque
        kp = k.crossover * inertia * v / p.r0
        ki = k.integral_corner * kp
        e = self.s_ref - c
        raw = kp * e + self.integral + ki * e * dt
        limited = min(max(raw, 0.0), upper)
        limited = min(max(limited, torque - k.cut_rate * dt), torque + k.rate_limit * dt)
        self._limited = raw > limited
        if limited == raw or (raw > limited and e < 0) or (raw < limited and e > 0):
            self.integral += ki * e * dt  # conditional integration (anti-windup)
        # Below the adhesion limit the demand holds the torque: the PI is brought to give exactly
        # the demand at zero error (back-calculation), so that a slip takes it over bumplessly.
        self._bound = demand is not None and raw >= upper and limited == upper
        if self._bound:
            self.integral = upper
        self.torque = sg * limited
        return self.torque

    def _direction(self, t: float, dt: float, demand: float, creep: float) -> bool:
        """Coasting, or a demand in the other direction: the torque goes to 0 at the cut rate,
        the seeker restarts, and at rest the zero-torque creepage is calibrated. Returns whether
        the demand can be served in the current direction (``False``: this step is done)."""
        k = self.tuning
        want = 1.0 if demand > 0 else -1.0 if demand < 0 else 0.0
        if want == self._sigma:
            self._zero_since = None
            return True
        self._cut_torque(dt)
        self._restart()
        if self.torque != 0.0:
            self._zero_since = None
            return False
        if want != 0.0:
            self._sigma = want  # the torque is 0: serve the new direction from the next step
            self._zero_since = None
            return False
        if self._zero_since is None:
            self._zero_since = t
        elif t - self._zero_since >= k.calibration_delay and math.isfinite(creep):
            off = self.offset + dt / (k.calibration_tau + dt) * (creep - self.offset)
            self.offset = min(max(off, -OFFSET_MAX), OFFSET_MAX)
        return False

    def _cut_torque(self, dt: float) -> None:
        """The torque one step closer to 0 at the cut rate (coasting, a reversal, a join)."""
        step = self.tuning.cut_rate * dt
        self.torque = max(self.torque - step, 0.0) if self.torque > 0.0 else min(self.torque + step, 0.0)

    def _join(self, t: float, dt: float, creep: float) -> bool:
        """Joined to a running drive (:meth:`reset` ``at_rest=False``): the torque goes to 0 at
        the cut rate, and once the wheelset has rolled freely for ``calibration_delay`` (no
        torque, less than :data:`IDLE_ADHESION` observed: a wheel still slowing from a slip
        creeps by more) its creepage is the zero-torque creepage; after :data:`JOIN_MAX_WAIT`
        at zero torque the adhesion test is dropped (noisy wheel speeds must not keep the
        torque off for good). Returns whether that is done (the seeker starts from this step)."""
        self._cut_torque(dt)
        self.mu_hat = (self.torque - (self.p.I_R + self.p.I_L) * self._wdot) / (self.p.axle_load * self.p.r0)
        if self.torque != 0.0 or not math.isfinite(creep):
            self._idle_since = self._zero_since = None
            return False
        if self._zero_since is None:
            self._zero_since = t
        if abs(self.mu_hat) > IDLE_ADHESION and t - self._zero_since < JOIN_MAX_WAIT:
            self._idle_since = None
            return False
        if self._idle_since is None:
            self._idle_since = t
        if t - self._idle_since < self.tuning.calibration_delay:
            return False
        self._zero_since = None
        self.offset = min(max(creep, -OFFSET_MAX), OFFSET_MAX) if abs(creep) > OFFSET_RESOLUTION else 0.0
        self._joining = False
        self._restart()
        return True

    def _restart(self) -> None:
        """The seeker from the start: SEEK from zero creepage (in its frame), no torque memory."""
        self.mode = Mode.SEEK
        self.s_ref = 0.0
        self.integral = 0.0
        self.mu_max = -1.0
        self.s_at_max = 0.0
        self._locked = True
        self._limited = False
        self._bound = False
        self._drop_since = None
        self._change_since = None

    def _rate_cap(self) -> float:
        """Creepage rate the adhesion can carry [1/s].

        Changing creepage at rate ``r`` takes a torque of ``I v r / r0`` on top of the adhesion
        torque; at low adhesion and high speed that is more than the adhesion torque itself.
        The rates are capped so that it stays below half of ``mu_hat W r0``.
        """
        p = self.p
        mu = max(self.mu_hat, 0.02)
        return 0.5 * mu * p.axle_load * p.r0 * p.r0 / ((p.I_R + p.I_L) * self._v)

    def _slew(self, dt: float) -> bool:
        """Move s_ref toward s_target at the slew rate; True once there."""
        step = min(self.tuning.slew_rate, self._rate_cap()) * dt
        d = self.s_target - self.s_ref
        if abs(d) <= step:
            self.s_ref = self.s_target
            return True
        self.s_ref += step if d > 0 else -step
        return False

    def _seek_or_hold(self, t: float, dt: float, creep: float) -> None:
        k = self.tuning
        mu = self.mu_hat
        if self._bound:
            # The demand holds the torque below what the rail carries (set only with a demand):
            # no peak to seek. The reference stays just above the creepage (a slip takes the PI
            # off the demand at once), the maximum is forgotten (the rail may change meanwhile),
            # and a restart has no blanking time (no transient) but waits for the creepage to be
            # below the reference (after a slip).
            self.mode = Mode.SEEK
            self.s_ref = min(self.s_ref, creep + k.track_tolerance)
            self.mu_max, self.s_at_max = -1.0, creep
            self._drop_since = None
            self._locked = False
            self._seek_since = t - k.seek_blank
            return
        if self.mode is Mode.SEEK:
            # While the torque is held back by its rate or magnitude limit the ramp waits
            # (reference anti-windup): otherwise it would run off into the falling region.
            if not self._limited:
                self.s_ref = min(self.s_ref + min(k.ramp_rate, self._rate_cap()) * dt, k.max_creep)
            if not self._locked:
                # start-of-ramp transient, or the wheelset still above the reference (slowing
                # down after a slip): mu_hat then carries inertial errors, so neither a maximum
                # nor a drop counts
                self._locked = t - self._seek_since >= k.seek_blank and creep <= self.s_ref + k.track_tolerance
                if not self._locked:
                    return
            if mu > self.mu_max:
                self.mu_max, self.s_at_max = mu, creep
                self._drop_since = None
            elif self.mu_max > 0 and mu < self.mu_max * (1.0 - k.drop) and creep > self.s_at_max + k.drop_creep:
                if self._drop_since is None:
                    self._drop_since = t
                if t - self._drop_since < k.drop_time:
                    return
                self._drop_since = None
                self.mode = Mode.HOLD
                self.s_target = self.s_at_max
                self.mu_hold = self.mu_max
                self._hold_since = t
                self._armed = False
                self._change_since = None
            return
        if self.mode is Mode.BACKOFF:
            # Wait until the wheelset follows the reference again (after a slip excursion).
            if self._slew(dt) and creep <= self.s_ref + k.track_tolerance:
                self.mode = Mode.SEEK
                self._seek_since = t
                self._locked = False
                self.mu_max, self.s_at_max = -1.0, self.s_ref
            return
        # HOLD: reach the target, settle, take the held adhesion, then watch for a change.
        there = self._slew(dt)
        if not self._armed:
            # the wheelset's angular acceleration beyond rolling with the vehicle, as adhesion: a
            # transient that mu_hat carries (a hold in braking decelerates with the train at
            # ~1 m/s^2 without any: counting that, WSP holds were never armed, so never left)
            p = self.p
            inertial = abs((p.I_R + p.I_L) * (self._wdot - self._vdot / p.r0)) / (p.axle_load * p.r0)
            if (
                there
                and abs(creep - self.s_ref) <= k.track_tolerance
                and t - self._hold_since >= k.settle_time
                and inertial <= 0.25 * k.change * self.mu_filt
                and abs(self.mu_hat - self.mu_filt) <= 0.25 * k.change * self.mu_filt
            ):
                if self.mu_filt < (1.0 - k.peak_mismatch) * self.mu_hold:
                    # settled well below the maximum that ended the seek: that maximum was on a
                    # rail that has gone (it changed during the seek), and the held creepage is
                    # on the rising side of this one. Seek on from here (fresh draw, seed 8024:
                    # held 0.141 of 0.172 after a drop from 0.281 during the seek).
                    self.mode = Mode.SEEK
                    self._seek_since = t
                    self._locked = False
                    self.mu_max, self.s_at_max = -1.0, self.s_ref
                    return
                self._armed = True
                self.mu_hold = self.mu_filt
            return
        if abs(self.mu_filt - self.mu_hold) > k.change * self.mu_hold:
            if self._change_since is None:
                self._change_since = t
            elif t - self._change_since >= k.change_time:
                self.mode = Mode.BACKOFF
                self.s_target = k.restart_fraction * min(max(creep, 0.0), self.s_at_max)
                self._change_since = None
        else:
            self._change_since = None
