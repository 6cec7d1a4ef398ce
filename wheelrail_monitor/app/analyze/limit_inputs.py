"""The at-limit estimator's bag inputs of variable size: the wheel speeds of
``/wheelset/joint_states`` and the controller state of ``/traction/mode``.

:mod:`wheelrail_monitor.bag.columns` reads fixed layouts; a ``sensor_msgs/JointState`` has
strings and sequences before its velocities, so the fast path here walks its CDR layout per
message with numpy (header, ``name`` strings, ``position``, then ``velocity``; a sequence of
doubles is 8-aligned only when not empty) over the batches of chunk records that
:func:`wheelrail_monitor.bag.columns.scan` reads (:class:`LimitReading`, in the same pass as the
other inputs); the few ``/traction/mode`` strings are sliced out one by one. A file the fast
path cannot read goes through :class:`~wheelrail_monitor.bag.BagReader` and rclpy (same
numbers). ``docs/analyze.md`` ("The at-limit estimator").
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.bag.columns import CDR_LE, ENCAPSULATION, Batch, NotColumnar, read_all
from wheelrail_monitor.errors import BagError
from wheelrail_monitor.interface import JOINT_STATES, TORQUE, TRACTION_MODE

__all__ = ["WheelSpeeds", "Modes", "LimitReading", "read_limit_inputs"]

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]
_RIGHT, _LEFT = b"wheel_right\x00", b"wheel_left\x00"


@dataclass(frozen=True)
class WheelSpeeds:
    """``/wheelset/joint_states`` as columns, in the order recorded.

    Attributes
    ----------
    log_ns, stamp_ns : ndarray of int64 (n,)
        Log times and ``header.stamp`` [ns].
    key : ndarray of int64 (n,)
        Position in the bag (file, then byte; the order the recorder wrote them in), comparable
        with :attr:`Modes.key`.
    right, left : ndarray (n,)
        ``wheel_right`` / ``wheel_left`` velocities [rad/s]; NaN where a message lacks the name.
    """

    log_ns: I64
    stamp_ns: I64
    right: F64
    left: F64
    key: I64


@dataclass(frozen=True)
class Modes:
    """``/traction/mode`` messages: log times [ns], texts and positions in the bag (as
    :attr:`WheelSpeeds.key`), in the order recorded; with the publish times (the DDS send
    times the recorder stores) of the modes and of the ``/traction/torque`` messages, and the
    torques' stamps, to tell which torque each state followed."""

    log_ns: I64
    text: list[str]
    key: I64
    pub_ns: I64 = field(default_factory=lambda: np.zeros(0, np.int64))
    torque_pub_ns: I64 = field(default_factory=lambda: np.zeros(0, np.int64))
    torque_stamp_ns: I64 = field(default_factory=lambda: np.zeros(0, np.int64))
    torque_key: I64 = field(default_factory=lambda: np.zeros(0, np.int64))


def _u32(buf: NDArray[np.uint8], pos: I64) -> I64:
    at = np.ndarray(shape=(len(buf) - 3,), dtype="<u4", buffer=buf, strides=(1,))
    return at[pos].astype(np.int64)


def _f64(buf: NDArray[np.uint8], pos: I64) -> F64:
    at = np.ndarray(shape=(len(buf) - 7,), dtype="<f8", buffer=buf, strides=(1,))
    return np.asarray(at[pos], np.float64)


def _name_is(buf: NDArray[np.uint8], pos: I64, length: I64, name: bytes) -> NDArray[np.bool_]:
    """Whether the CDR string (length incl. NUL ``length``, characters at ``pos``) is ``name``."""
    ok = length == len(name)
    if not np.any(ok):
        return ok
    n = len(name)  # the characters as one void value each: one gather, one comparison
    at = np.ndarray(shape=(len(buf) - n + 1,), dtype=f"V{n}", buffer=buf, strides=(1,))
    got = at[np.where(ok, np.minimum(pos, len(buf) - n), 0)]
    return ok & (got == np.void(name))


def _joint_columns(buf: NDArray[np.uint8], data: I64, size: I64) -> tuple[I64, F64, F64]:
    """Stamps and wheel speeds of JointState CDR messages of ``size`` bytes at ``data``."""
    end = data + size
    if np.any(size < ENCAPSULATION.itemsize + 16):
        raise NotColumnar("JointState shorter than its header")
    rep = buf[data].astype(np.int64) << 8 | buf[data + 1]
    if np.any(rep != CDR_LE):
        raise NotColumnar("not little-endian CDR")
    o = data + ENCAPSULATION.itemsize  # alignment origin

    def align(p: I64, a: int) -> I64:
        return o + ((p - o + a - 1) & -a)

    stamp = _u32(buf, o) * 1_000_000_000 + _u32(buf, o + 4)
    p = align(o + 12 + _u32(buf, o + 8), 4)
    if np.any(p + 4 > end):
        raise NotColumnar("JointState shorter than its names")
    count = _u32(buf, p)
    p = p + 4
    i_right = np.full(len(data), -1, np.int64)
    i_left = np.full(len(data), -1, np.int64)
    for i in range(int(count.max()) if len(count) else 0):
        act = i < count
        length = np.where(act, _u32(buf, np.minimum(p, len(buf) - 4)), 0)
        i_right = np.where(act & (i_right < 0) & _name_is(buf, p + 4, length, _RIGHT), i, i_right)
        i_left = np.where(act & (i_left < 0) & _name_is(buf, p + 4, length, _LEFT), i, i_left)
        p = np.where(act, align(p + 4 + length, 4), p)
        if np.any(p > end):
            raise NotColumnar("JointState names beyond the message")
    n_pos = _u32(buf, p)
    p = p + 4
    p = np.where(n_pos > 0, align(p, 8) + 8 * n_pos, p)
    if np.any(p + 4 > end):
        raise NotColumnar("JointState shorter than its positions")
    n_vel = _u32(buf, p)
    p = np.where(n_vel > 0, align(p + 4, 8), p + 4)

    def vel(i: I64) -> F64:
        ok = (i >= 0) & (i < n_vel) & (p + 8 * i + 8 <= end)
        return np.where(ok, _f64(buf, np.where(ok, p + 8 * i, 0)), np.nan)

    return stamp, vel(i_right), vel(i_left)


_Part = tuple[I64, I64, F64, F64, I64]


class LimitReading:
    """The wheel speeds and controller states of a bag: a :class:`~wheelrail_monitor.bag.columns.Reading`
    for :func:`~wheelrail_monitor.bag.columns.read_all` (one pass with the other inputs).

    Parameters
    ----------
    reader : BagReader
        The bag (which of the topics it has, of the right types).
    """

    def __init__(self, reader: BagReader) -> None:
        topics = reader.topics
        self.have_js = JOINT_STATES in topics and topics[JOINT_STATES].type == "sensor_msgs/msg/JointState"
        self.have_mode = TRACTION_MODE in topics and topics[TRACTION_MODE].type == "std_msgs/msg/String"
        want = [JOINT_STATES] if self.have_js else []
        if self.have_mode:
            want += [TRACTION_MODE] + ([TORQUE] if TORQUE in topics else [])
        self._topics = tuple(want)
        self._clear()

    def _clear(self) -> None:
        self.joints: list[_Part] = []
        self.mode_log: list[int] = []
        self.mode_text: list[str] = []
        self.mode_key: list[int] = []
        self.mode_pub: list[int] = []
        self.tq: list[tuple[I64, I64, I64]] = []  # (publish time, stamp, key) of the torques

    @property
    def topics(self) -> Collection[str]:
        return self._topics

    def consume(self, batch: Batch) -> None:
        buf = batch.buf
        for topic in self._topics:
            sl = batch.topics.get(topic)
            if sl is None:
                continue
            if topic == TORQUE:
                if np.any(sl.size < ENCAPSULATION.itemsize + 8):
                    raise NotColumnar("WrenchStamped shorter than its stamp")
                o = sl.data + ENCAPSULATION.itemsize
                sec = np.ndarray(shape=(len(buf) - 3,), dtype="<i4", buffer=buf, strides=(1,))[o].astype(np.int64)
                self.tq.append((sl.publish_ns, sec * 1_000_000_000 + _u32(buf, o + 4), sl.key))
            elif topic == JOINT_STATES:
                stamp, right, left = _joint_columns(buf, sl.data, sl.size)
                self.joints.append((sl.log_ns, stamp, right, left, sl.key))
            else:
                for d, n in zip(sl.data.tolist(), sl.size.tolist(), strict=True):
                    self.mode_text.append(_cdr_string(buf[d : d + n].tobytes()))
                self.mode_log.extend(sl.log_ns.tolist())
                self.mode_key.extend(sl.key.tolist())
                self.mode_pub.extend(sl.publish_ns.tolist())

    def read_generic(self, reader: BagReader, progress: Callable[[float], None]) -> None:
        self._clear()
        if self._topics:
            self.joints, modes = _read_generic(reader)
            self.mode_log, self.mode_text = modes.log_ns.tolist(), list(modes.text)
            self.mode_key, self.mode_pub = modes.key.tolist(), modes.pub_ns.tolist()
            self.tq = [(modes.torque_pub_ns, modes.torque_stamp_ns, modes.torque_key)]
        progress(1.0)

    def result(self) -> tuple[WheelSpeeds | None, Modes | None]:
        """(wheel speeds, controller states), None for a topic the bag does not have."""
        wheels = None
        if self.have_js and self.joints:
            cols = [np.concatenate([p[k] for p in self.joints]) for k in range(5)]
            o = np.argsort(cols[4], kind="stable")
            wheels = WheelSpeeds(cols[0][o], cols[1][o], cols[2][o], cols[3][o], cols[4][o])
        modes = None
        if self.have_mode:
            mk = np.array(self.mode_key, np.int64)
            o = np.argsort(mk, kind="stable")
            cat = [np.concatenate([x[i] for x in self.tq]) if self.tq else np.zeros(0, np.int64) for i in range(3)]
            modes = Modes(
                np.array(self.mode_log, np.int64)[o],
                [self.mode_text[k] for k in o.tolist()],
                mk[o],
                np.array(self.mode_pub, np.int64)[o],
                *cat,
            )
        return wheels, modes


def _cdr_string(payload: bytes) -> str:
    """The ``data`` of a CDR ``std_msgs/String`` payload."""
    if len(payload) < 8 or payload[:2] != b"\x00\x01":
        raise NotColumnar("String not little-endian CDR")
    n = int.from_bytes(payload[4:8], "little")
    return payload[8 : 8 + max(0, n - 1)].decode("utf-8", "replace")


def _read_generic(reader: BagReader) -> tuple[list[_Part], Modes]:
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    log: list[int] = []
    stamp: list[int] = []
    right: list[float] = []
    left: list[float] = []
    mode_log: list[int] = []
    mode_text: list[str] = []
    key: list[int] = []
    mode_key: list[int] = []
    mode_pub: list[int] = []
    tq: list[tuple[int, int, int]] = []
    topics = [JOINT_STATES, TRACTION_MODE] + ([TORQUE] if TORQUE in reader.topics else [])
    for i, m in enumerate(reader.messages(topics)):
        if m.topic == TORQUE:
            try:
                w = deserialize_message(m.data, WrenchStamped)
            except Exception as exc:  # noqa: BLE001 - any decoding problem is a bag problem
                raise BagError(
                    f"{reader.path}: cannot deserialise a message on {m.topic} ({type(exc).__name__})"
                ) from None
            tq.append((m.publish_time, w.header.stamp.sec * 1_000_000_000 + w.header.stamp.nanosec, i))
            continue
        try:
            msg: Any = deserialize_message(m.data, JointState if m.topic == JOINT_STATES else String)
        except Exception as exc:  # noqa: BLE001 - any decoding problem is a bag problem
            raise BagError(f"{reader.path}: cannot deserialise a message on {m.topic} ({type(exc).__name__})") from None
        if m.topic == TRACTION_MODE:
            mode_log.append(m.log_time)
            mode_text.append(msg.data)
            mode_key.append(i)
            mode_pub.append(m.publish_time)
            continue
        names = list(msg.name)
        vel = list(msg.velocity)

        def v(name: str, names: list[str] = names, vel: list[float] = vel) -> float:
            i = names.index(name) if name in names else -1
            return float(vel[i]) if 0 <= i < len(vel) else float("nan")

        log.append(m.log_time)
        key.append(i)
        stamp.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        right.append(v("wheel_right"))
        left.append(v("wheel_left"))
    part = (
        np.array(log, np.int64),
        np.array(stamp, np.int64),
        np.array(right, float),
        np.array(left, float),
        np.array(key, np.int64),
    )
    t_arr = np.array(tq, np.int64).reshape(-1, 3)
    modes = Modes(
        np.array(mode_log, np.int64),
        mode_text,
        np.array(mode_key, np.int64),
        np.array(mode_pub, np.int64),
        t_arr[:, 0].copy(),
        t_arr[:, 1].copy(),
        t_arr[:, 2].copy(),
    )
    return [part], modes


def read_limit_inputs(
    reader: BagReader, progress: Callable[[float], None] | None = None, *, fast: bool = True
) -> tuple[WheelSpeeds | None, Modes | None]:
    """The wheel speeds and controller states of a bag (None for a topic it does not have).

    Parameters
    ----------
    reader : BagReader
        The open bag (left open).
    progress : callable, optional
        Called with the fraction read (0..1) now and then.
    fast : bool, keyword-only
        Walk the CDR bytes where the file allows it (False: rclpy deserialisation; same numbers).
    """
    reading = LimitReading(reader)
    if reading.topics:
        read_all(reader, [reading], progress, fast=fast)
    return reading.result()
