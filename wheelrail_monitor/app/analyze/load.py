"""A bag's estimator inputs as arrays: IMU samples on the stamp time base, the speed and the
torque applied at each, the truth and the live estimate; the alignment rules are in
``docs/analyze.md`` ("Alignment rules")."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import cast

import numpy as np
from numpy.typing import NDArray

from wheelrail_monitor.bag import BagReader, TopicInfo
from wheelrail_monitor.bag.columns import READ_THREADS, ColumnReading, Columns, Reading, read_all
from wheelrail_monitor.errors import BagError
from wheelrail_monitor.estimator.align import nearest_value, value_at
from wheelrail_monitor.interface import (
    AXLE_LOAD,
    ESTIMATE,
    IMU,
    MAX_LAT_ACC,  # IMU samples beyond these magnitudes are dropped (kalman_bank's defaults)
    MAX_YAW_RATE,
    SPEED,
    SPEED_MAX,
    SPEED_MIN,
    TORQUE,
    TORQUE_CMD,
    TRUE_ADHESION,
    topic_type,
    torque_limit,
)
from wheelrail_monitor.plant.wheelset_params import load_params

__all__ = [
    "FIELDS",
    "DEFAULT_SPEED",
    "MAX_YAW_RATE",
    "MAX_LAT_ACC",
    "BagArrays",
    "load_bag_arrays",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


def speed_ok(v: F64) -> NDArray[np.bool_]:
    """Accepted speeds, elementwise: :func:`wheelrail_monitor.interface.speed_ok` on arrays."""
    return np.isfinite(v) & (v >= SPEED_MIN) & (v <= SPEED_MAX)


def torque_ok(torque: F64, limit: float) -> NDArray[np.bool_]:
    """Accepted torques, elementwise: :func:`wheelrail_monitor.interface.torque_ok` on arrays."""
    return np.isfinite(torque) & (np.abs(torque) <= limit)


#: What is read of each topic (float64 fields, in order); the types are the interface's.
FIELDS: dict[str, tuple[str, ...]] = {
    IMU: ("angular_velocity.z", "linear_acceleration.y"),
    SPEED: ("twist.linear.x",),
    TORQUE: ("wrench.torque.y",),
    TORQUE_CMD: ("data",),
    TRUE_ADHESION: ("data",),
    ESTIMATE: ("data",),
    AXLE_LOAD: ("data",),
}
#: Speed used when the bag has no ``/vehicle/speed`` [m/s] (the scenario default).
DEFAULT_SPEED: float = 30.0
#: The IMU rates accepted [Hz].
RATE_RANGE = (10.0, 2000.0)
#: One command per IMU sample is assumed when each one's log time is within this of its sample [ns].
ONE_EACH_TOL_NS = 500_000_000


@dataclass(frozen=True)
class BagArrays:
    """The estimator's inputs from a bag, one entry per accepted IMU sample.

    Attributes
    ----------
    path : Path
        The bag.
    t : ndarray (N,)
        IMU sample times (``header.stamp``) [s].
    yaw_rate, lat_acc : ndarray (N,)
        Gyro [rad/s] and accelerometer [m/s^2].
    speed : ndarray (N,)
        Vehicle speed at each sample [m/s].
    torque : ndarray (N,)
        Torque applied at each sample [N m].
    rate : float
        IMU rate [Hz] (median stamp step, rounded to a multiple of the output rate).
    log_offset : float
        Median of ``log_time - stamp`` over the IMU samples [s] (0 on simulated time, the
        epoch on system time); used for messages logged before the first IMU sample.
    truth_t, truth_v : ndarray
        ``/wheelset/true_adhesion`` messages: time on the stamp base [s] and value (empty if none).
    live_t, live_v : ndarray
        ``/adhesion/estimate`` messages, the same way (empty if none).
    load_t, load_v : ndarray
        ``/vehicle/axle_load`` messages [N], the same way (empty if none).
    torque_t0 : float
        Stamp of the first ``/traction/torque`` [s] (the first IMU stamp without it): no torque is
        applied before a sample stamped at or before it.
    speed_source, torque_source : str
        Where speed and torque came from (for the summary).
    dropped : dict
        IMU samples dropped, by reason (``non-finite``, ``out of range``, ``duplicate stamp``).
    notes : tuple of str
        Warnings for the summary.
    counts : dict
        Messages read per topic.
    """

    path: Path
    t: F64
    yaw_rate: F64
    lat_acc: F64
    speed: F64
    torque: F64
    rate: float
    log_offset: float
    truth_t: F64
    truth_v: F64
    live_t: F64
    live_v: F64
    speed_source: str
    torque_source: str
    dropped: dict[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    counts: dict[str, int] = field(default_factory=dict)
    load_t: F64 = field(default_factory=lambda: np.zeros(0))
    load_v: F64 = field(default_factory=lambda: np.zeros(0))
    torque_t0: float = -np.inf

    @property
    def has_truth(self) -> bool:
        """Whether the bag has ground truth."""
        return len(self.truth_v) > 0

    @property
    def has_live(self) -> bool:
        """Whether the bag has the live estimate."""
        return len(self.live_v) > 0

    def truth_at(self, t: F64) -> F64:
        """Ground truth at times ``t`` [s]: the nearest truth message (NaN without truth)."""
        return nearest_value(self.truth_t, self.truth_v, t)

    def scored_truth_at(self, t: F64) -> F64:
        """:meth:`truth_at`, NaN within one truth period of a change of truth: the instants the
        scores leave out.

        The truth topic is unstamped, so its messages are placed by log time (:class:`_LogClock`),
        which on a ``run --record`` bag puts them about 35 ms before the samples they go with: the
        estimates made from the last samples before a change were scored against the new rail
        (``sample_change``: a dry segment "never" settled, a published error of 0.33). Where a
        change is known only to about a period, nothing is scored.
        """
        truth = self.truth_at(t)
        if len(self.truth_t) < 2:
            return truth
        period = float(np.median(np.diff(self.truth_t)))
        changes = self.truth_t[1:][np.diff(self.truth_v) != 0]
        if len(changes) == 0 or not period > 0:
            return truth
        i = np.searchsorted(changes, t)
        before = np.abs(t - changes[np.maximum(i - 1, 0)])
        after = np.abs(changes[np.minimum(i, len(changes) - 1)] - t)
        return np.where(np.minimum(before, after) <= period, np.nan, truth)

    def live_at(self, t: F64, tol: float) -> F64:
        """Live estimate at ``t`` [s]: the nearest message within ``tol`` [s], else NaN."""
        return nearest_value(self.live_t, self.live_v, t, tol=tol)


def check_types(path: Path, topics: dict[str, TopicInfo]) -> tuple[list[str], list[str]]:
    """The topics of :data:`FIELDS` that can be read; notes on those ignored for their type.

    Raises
    ------
    BagError
        No ``/wheelset/imu``, or not a CDR ``sensor_msgs/msg/Imu``.
    """
    if IMU not in topics:
        names = ", ".join(sorted(topics)) or "none"
        raise BagError(f"{path}: no {IMU} topic in the bag (topics: {names})")
    if topics[IMU].type != topic_type(IMU):
        raise BagError(f"{path}: {IMU} has type {topics[IMU].type}, expected {topic_type(IMU)}")
    wanted: list[str] = []
    notes: list[str] = []
    for name in FIELDS:
        if name not in topics:
            continue
        ty = topic_type(name)
        if topics[name].type != ty:
            notes.append(f"{name} ignored: type {topics[name].type}, expected {ty}")
            continue
        if topics[name].serialization_format not in ("cdr", ""):
            notes.append(f"{name} ignored: serialization {topics[name].serialization_format!r}")
            continue
        wanted.append(name)
    if IMU not in wanted:
        raise BagError(f"{path}: {IMU} is not CDR-serialised")
    return wanted, notes


def _read(
    reader: BagReader, progress: Callable[[float], None], fast: bool, also: Sequence[Reading], threads: int
) -> tuple[dict[str, Columns], list[str]]:
    wanted, notes = check_types(reader.path, reader.topics)
    reading = ColumnReading(reader, {t: FIELDS[t] for t in wanted})
    read_all(reader, [reading, *also], progress, fast=fast, threads=threads)
    return reading.columns(), notes


def _infer_rate(path: Path, stamp_ns: I64, output_rate: float) -> float:
    """The IMU rate [Hz]: 1 / median stamp step, rounded to a multiple of ``output_rate``."""
    step = float(np.median(np.diff(stamp_ns))) * 1e-9
    rate = 1.0 / step
    dec = rate / output_rate
    lo, hi = RATE_RANGE
    if not lo * 0.999 <= rate <= hi * 1.001:
        raise BagError(
            f"{path}: IMU rate {rate:.6g} Hz (median stamp step {step * 1e3:.6g} ms) is outside {lo:g}..{hi:g} Hz"
        )
    if round(dec) < 1 or abs(dec - round(dec)) > 0.01 * dec:
        raise BagError(
            f"{path}: IMU rate {rate:.6g} Hz (median stamp step {step * 1e3:.6g} ms) "
            f"is not a multiple of the {output_rate:g} Hz output rate"
        )
    return float(round(dec) * output_rate)


@dataclass(frozen=True)
class _LogClock:
    """Log time -> stamp base: the latest IMU stamp the recorder had taken by that log time.

    Attributes
    ----------
    imu_log : ndarray (n,)
        Log times of the in-range IMU samples, in the order recorded [ns].
    run_max : ndarray (n,)
        Running maximum of their stamps [ns].
    offset_ns : int
        Median ``log_time - stamp`` (for log times before the first IMU sample) [ns].
    rate : float
        IMU rate [Hz].
    """

    imu_log: I64
    run_max: I64
    offset_ns: int
    rate: float

    def to_stamp(self, log_ns: I64, period_ns: int | None) -> I64:
        """Stamp-base times [ns] of messages logged at ``log_ns`` (sorted).

        Messages landing on the same time (a recorder takes bursts) are spread back from it at
        ``period_ns`` (None: the topic's mean period, on the IMU sample grid).
        """
        tau = value_at(self.imu_log, self.run_max, log_ns, fill=log_ns - self.offset_ns)
        n = len(tau)
        if n < 2:
            return tau.astype(np.int64)
        if period_ns is None:  # a steady topic: its mean period, on the IMU sample grid
            step = 1e9 / self.rate
            period_ns = int(round(max(1.0, round((tau[-1] - tau[0]) / (n - 1) / step)) * step))
        starts = np.r_[0, np.flatnonzero(np.diff(tau) != 0) + 1]
        ends = np.r_[starts[1:], n]
        from_end = np.repeat(ends, ends - starts) - 1 - np.arange(n)
        return (tau - from_end * period_ns).astype(np.int64)


@dataclass(frozen=True)
class _ImuSamples:
    """The accepted IMU samples, in stamp order, and what was learnt on the way."""

    t_ns: I64
    yaw_rate: F64
    lat_acc: F64
    rate: float
    clock: _LogClock
    dropped: dict[str, int]
    reordered: int

    def subset(self, keep: NDArray[np.bool_]) -> _ImuSamples:
        """The samples where ``keep`` is True (the ones left out counted as ``rejected speed``)."""
        dropped = dict(self.dropped, **{"rejected speed": int(np.sum(~keep))})
        return replace(
            self, t_ns=self.t_ns[keep], yaw_rate=self.yaw_rate[keep], lat_acc=self.lat_acc[keep], dropped=dropped
        )


def _imu_samples(bag: Path, imu: Columns, output_rate: float) -> _ImuSamples:
    """Drop non-finite, out-of-range and repeated-stamp samples; use the rest in stamp order."""
    if len(imu.log_ns) == 0:
        raise BagError(f"{bag}: no messages on {IMU}")
    yaw, acc = imu.values
    finite = np.isfinite(yaw) & np.isfinite(acc)
    in_range = finite & (np.abs(yaw) <= MAX_YAW_RATE) & (np.abs(acc) <= MAX_LAT_ACC)
    # Offline every sample can be used in stamp order: sort by stamp (stable), drop repeated stamps.
    st = cast(I64, imu.stamp_ns)
    cand = np.flatnonzero(in_range)
    run_max = np.maximum.accumulate(st[cand]) if len(cand) else st[cand]
    reordered = int(np.sum(st[cand][1:] < run_max[:-1])) if len(cand) > 1 else 0
    order = cand[np.argsort(st[cand], kind="stable")]
    first = np.ones(len(order), bool)
    first[1:] = st[order][1:] != st[order][:-1]
    keep = order[first]
    dropped = {
        "non-finite": int(np.sum(~finite)),
        "out of range": int(np.sum(finite & ~in_range)),
        "duplicate stamp": int(np.sum(~first)),
    }
    t_ns = st[keep]
    if len(t_ns) < 2:
        raise BagError(f"{bag}: only {len(t_ns)} usable {IMU} sample(s)")
    rate = _infer_rate(bag, t_ns, output_rate)
    offset_ns = int(np.median(imu.log_ns[keep] - t_ns))
    clock = _LogClock(imu.log_ns[cand], run_max, offset_ns, rate)
    return _ImuSamples(t_ns, yaw[keep], acc[keep], rate, clock, dropped, reordered)


def _speed_at(col: Columns | None, t_ns: I64, notes: list[str]) -> tuple[F64, str]:
    """Speed at each sample: the last ``/vehicle/speed`` stamped at or before it (before the
    first one: the first one); without the topic :data:`DEFAULT_SPEED`. Notes appended."""
    if col is None or len(col.log_ns) == 0:
        source = f"default {DEFAULT_SPEED:g} m/s (no {SPEED} in the bag)"
        notes.append(source)
        return np.full(len(t_ns), DEFAULT_SPEED), source
    (v,) = col.values
    ok = speed_ok(v)
    if not np.any(ok):
        source = f"default {DEFAULT_SPEED:g} m/s ({SPEED} has no value in {SPEED_MIN:g}..{SPEED_MAX:g} m/s)"
        notes.append(source)
        return np.full(len(t_ns), DEFAULT_SPEED), source
    if not np.all(ok):
        notes.append(
            f"{int(np.sum(~ok))} {SPEED} message(s) rejected (not finite or outside {SPEED_MIN:g}..{SPEED_MAX:g} m/s):"
            " the IMU samples they apply to are not used"
        )
    # a rejected speed stays in force as NaN, as in kalman_bank: no estimate from it
    s_ns, s_v = cast(I64, col.stamp_ns), np.where(ok, v, np.nan)
    o = np.argsort(s_ns, kind="stable")
    s_ns, s_v = s_ns[o], s_v[o]
    before = int(np.sum(t_ns < s_ns[0]))
    if before:
        notes.append(f"{before} IMU sample(s) before the first {SPEED}: its value used")
    return value_at(s_ns, s_v, t_ns, fill=s_v[0]), SPEED


def _applied(c_ns: I64, c_v: F64, side_ns: I64, limit: float) -> F64:
    """The last value stamped strictly before each ``side_ns`` (0 before the first); a rejected
    torque (not finite or beyond ``limit``) is in force as NaN, as in fis_estimator."""
    c_v = np.where(torque_ok(c_v, limit), c_v, np.nan)
    o = np.argsort(c_ns, kind="stable")
    return value_at(c_ns[o], c_v[o], side_ns, inclusive=False, fill=0.0)


def _torque_at(
    cols: dict[str, Columns], t_ns: I64, clock: _LogClock, notes: list[str], limit: float
) -> tuple[F64, str]:
    """Torque applied at each sample: the last ``/traction/torque`` stamped before it; without
    it ``/traction/torque_cmd`` (in order when one per sample, else by log time); else 0.
    A rejected torque (not finite, ``|T| > limit``) is NaN where it is in force."""
    half_dt_ns = int(round(0.5e9 / clock.rate))
    tq, cmd = cols.get(TORQUE), cols.get(TORQUE_CMD)
    for col, name in ((tq, TORQUE), (cmd, TORQUE_CMD)):
        if col is not None and len(col.log_ns):
            bad = int(np.sum(~torque_ok(col.values[0], limit)))
            if bad:
                notes.append(
                    f"{bad} {name} message(s) rejected (not finite or |T| > {limit:.0f} N m): "
                    "no estimate from a window that holds one"
                )
    if tq is not None and len(tq.log_ns):
        torque = _applied(cast(I64, tq.stamp_ns), tq.values[0], t_ns, limit)
        return torque, f"{TORQUE} (stamped; torque answering sample k applied from k+1)"
    if cmd is not None and len(cmd.log_ns):
        (c_v,) = cmd.values
        mapped = clock.to_stamp(cmd.log_ns, None)
        n_cmd = len(c_v)
        # One reply per sample (the graph's handshake: the i-th command answers sample i-1, the
        # first one t = 0): take them in order when the log times agree with that.
        prev_t = np.r_[t_ns[0] - 2 * half_dt_ns, t_ns[:-1]]
        one_each = n_cmd in (len(t_ns), len(t_ns) + 1) and bool(
            np.all(np.abs(mapped[: len(t_ns)] - prev_t[:n_cmd]) < ONE_EACH_TOL_NS)
        )
        notes.append(f"no {TORQUE}: torque from {TORQUE_CMD}")
        if one_each:
            head = c_v[: len(t_ns)]
            source = f"{TORQUE_CMD} (unstamped, one per IMU sample: taken in order)"
            return np.where(torque_ok(head, limit), head, np.nan), source
        return _applied(mapped, c_v, t_ns - half_dt_ns + 1, limit), f"{TORQUE_CMD} (unstamped, by log time)"
    notes.append(f"WARNING: no {TORQUE} or {TORQUE_CMD} in the bag: torque taken as 0 N m")
    return np.zeros(len(t_ns)), "none: 0 N m"


def _unstamped(col: Columns | None, clock: _LogClock, period_ns: int | None) -> tuple[F64, F64]:
    """Times on the stamp base [s] and values of an unstamped topic's finite messages, sorted."""
    if col is None:
        return np.zeros(0), np.zeros(0)
    (v,) = col.values
    ok = np.isfinite(v)
    tt = clock.to_stamp(col.log_ns[ok], period_ns).astype(np.float64) * 1e-9
    o = np.argsort(tt, kind="stable")
    return tt[o], v[ok][o]


def load_bag_arrays(
    path: str | os.PathLike[str] | BagReader,
    *,
    output_rate: float = 20.0,
    progress: Callable[[float], None] | None = None,
    fast: bool = True,
    also: Sequence[Reading] = (),
    read_threads: int = READ_THREADS,
) -> BagArrays:
    """Read a bag's sensor, speed, torque, truth and live-estimate topics into arrays.

    Parameters
    ----------
    path : path or BagReader
        Bag directory or bare ``.mcap`` file (or an open reader of one, left open).
    output_rate : float, keyword-only
        Estimator output rate [Hz]; the IMU rate must be a multiple of it.
    progress : callable, keyword-only
        Called with the fraction read (0..1) now and then.
    fast : bool, keyword-only
        Gather fields straight from the CDR bytes (False: BagReader + ``deserialize_message``,
        the reference path; both give the same arrays), see :mod:`wheelrail_monitor.bag.columns`.
    also : sequence of Reading, keyword-only
        More readings filled in the same pass over the bag (the at-limit estimator's inputs,
        the fleet's positions: :func:`wheelrail_monitor.bag.columns.read_all`).
    read_threads : int, keyword-only
        Threads decompressing ahead (0: none; a fleet worker, one of several processes).

    Returns
    -------
    BagArrays
        See its attributes; alignment rules in ``docs/analyze.md``.

    Raises
    ------
    BagError
        Missing/empty/corrupt file, no ``/wheelset/imu`` or too few usable samples, IMU rate
        outside 10..2000 Hz or not a multiple of ``output_rate``. The message names the file.
    """
    prog = progress or (lambda _x: None)
    if isinstance(path, BagReader):
        bag = path.path
        cols, notes = _read(path, prog, fast, also, read_threads)
    else:
        with BagReader(path) as reader:
            bag = reader.path
            cols, notes = _read(reader, prog, fast, also, read_threads)
    counts = {t: len(c.log_ns) for t, c in cols.items()}
    imu = _imu_samples(bag, cols[IMU], output_rate)
    if imu.reordered:
        notes.append(f"{imu.reordered} IMU sample(s) recorded out of stamp order: used in stamp order")
    speed, speed_source = _speed_at(cols.get(SPEED), imu.t_ns, notes)
    params = load_params()
    torque, torque_source = _torque_at(
        cols, imu.t_ns, imu.clock, notes, torque_limit(params.axle_load, params.r0, params.max_torque)
    )
    usable = np.isfinite(speed)  # samples under a rejected speed are not used (kalman_bank skips them)
    if not np.all(usable):
        imu = imu.subset(usable)
        speed, torque = speed[usable], torque[usable]
    truth_t, truth_v = _unstamped(cols.get(TRUE_ADHESION), imu.clock, None)
    live_t, live_v = _unstamped(cols.get(ESTIMATE), imu.clock, int(round(1e9 / output_rate)))
    load_t, load_v = _unstamped(cols.get(AXLE_LOAD), imu.clock, None)
    tq_col = cols.get(TORQUE)
    torque_t0 = (
        float(np.min(cast(I64, tq_col.stamp_ns))) * 1e-9
        if tq_col is not None and len(tq_col.log_ns)
        else float(imu.t_ns[0]) * 1e-9
    )
    if sum(imu.dropped.values()):
        notes.append("dropped IMU samples: " + ", ".join(f"{v} {k}" for k, v in imu.dropped.items() if v))
    return BagArrays(
        path=bag,
        t=imu.t_ns.astype(np.float64) * 1e-9,
        yaw_rate=imu.yaw_rate,
        lat_acc=imu.lat_acc,
        speed=np.asarray(speed, float),
        torque=np.asarray(torque, float),
        rate=imu.rate,
        log_offset=imu.clock.offset_ns * 1e-9,
        truth_t=truth_t,
        truth_v=truth_v,
        live_t=live_t,
        live_v=live_v,
        speed_source=speed_source,
        torque_source=torque_source,
        dropped=imu.dropped,
        notes=tuple(notes),
        counts=counts,
        load_t=load_t,
        load_v=load_v,
        torque_t0=torque_t0,
    )
