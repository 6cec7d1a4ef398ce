"""``/gnss/fix`` (``sensor_msgs/msg/NavSatFix``) of a bag as a :class:`~.events.Track`.

The fixes are few (10 Hz), so each message's CDR bytes are decoded with :mod:`struct` (no
rclpy): header (stamp, ``frame_id``), ``status.status`` (int8), ``status.service`` (uint16),
then ``latitude``, ``longitude`` at the next 8-byte boundaries. In an indexed MCAP file the
fixes are sliced out of the chunk records that :func:`wheelrail_monitor.bag.columns.scan` reads
(:class:`TrackReading`, in the same pass as the other inputs); other files go through
:meth:`BagReader.messages`. See ``docs/analyze.md`` ("Fleet").
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Collection

import numpy as np

from wheelrail_monitor.app.fleet.events import Track
from wheelrail_monitor.bag import BagReader
from wheelrail_monitor.bag.columns import Batch, read_all
from wheelrail_monitor.errors import BagError
from wheelrail_monitor.interface import GNSS_FIX, topic_type

__all__ = ["GNSS_FIX", "GNSS_TYPE", "NO_FIX", "parse_navsatfix", "TrackReading", "read_track"]

#: The position topic's type (CONTRACT section 8).
GNSS_TYPE = topic_type(GNSS_FIX)
#: ``NavSatStatus.STATUS_NO_FIX``: such a fix carries no position.
NO_FIX = -1

_ENCAPSULATION = 4
_CDR_LE = b"\x00\x01"


def _align(pos: int, n: int) -> int:
    return (pos + n - 1) & -n


def parse_navsatfix(data: bytes) -> tuple[int, int, float, float]:
    """(stamp [ns], status, latitude [deg], longitude [deg]) of one CDR ``NavSatFix``.

    Raises
    ------
    ValueError
        Not little-endian CDR, or too short.
    """
    if data[:2] != _CDR_LE:
        raise ValueError("not little-endian CDR")
    body = memoryview(data)[_ENCAPSULATION:]
    sec, nsec, strlen = struct.unpack_from("<iII", body, 0)
    pos = 12 + strlen  # frame_id's characters and its NUL
    (status,) = struct.unpack_from("<b", body, pos)
    pos = _align(pos + 1, 2) + 2  # status.service (uint16)
    lat, lon = struct.unpack_from("<dd", body, _align(pos, 8))
    return sec * 1_000_000_000 + nsec, status, lat, lon


class TrackReading:
    """The fixes of a bag: a :class:`~wheelrail_monitor.bag.columns.Reading` for
    :func:`~wheelrail_monitor.bag.columns.read_all` (in the same pass as ``analyze``'s inputs).

    Parameters
    ----------
    reader : BagReader
        The bag.

    Raises
    ------
    BagError
        ``/gnss/fix`` has another type.
    """

    def __init__(self, reader: BagReader) -> None:
        self.path = reader.path
        info = reader.topics.get(GNSS_FIX)
        if info is not None and info.type != GNSS_TYPE:
            raise BagError(f"{reader.path}: {GNSS_FIX} has type {info.type}, expected {GNSS_TYPE}")
        self.present = info is not None
        self._topics = (GNSS_FIX,) if self.present else ()
        self.data: list[bytes] = []

    @property
    def topics(self) -> Collection[str]:
        return self._topics

    def consume(self, batch: Batch) -> None:
        sl = batch.topics.get(GNSS_FIX)
        if sl is not None:
            buf = batch.buf
            self.data.extend(buf[d : d + n].tobytes() for d, n in zip(sl.data.tolist(), sl.size.tolist(), strict=True))

    def read_generic(self, reader: BagReader, progress: Callable[[float], None]) -> None:
        self.data = [m.data for m in reader.messages([GNSS_FIX])] if self.present else []
        progress(1.0)

    def result(self) -> Track | None:
        """The valid fixes in stamp order (None if the bag has no ``/gnss/fix``).

        Raises
        ------
        BagError
            A message cannot be decoded.
        """
        if not self.present:
            return None
        rows: list[tuple[int, float, float]] = []
        for data in self.data:
            try:
                stamp, status, lat, lon = parse_navsatfix(data)
            except (ValueError, struct.error) as exc:
                raise BagError(f"{self.path}: cannot decode a {GNSS_TYPE} message on {GNSS_FIX} ({exc})") from None
            if status != NO_FIX and abs(lat) <= 90.0 and abs(lon) <= 180.0:  # NaN fails both
                rows.append((stamp, lat, lon))
        if not rows:
            return Track(np.zeros(0), np.zeros(0), np.zeros(0))
        arr = np.array(rows, dtype=np.float64)
        stamp_ns = np.array([r[0] for r in rows], dtype=np.int64)
        order = np.argsort(stamp_ns, kind="stable")
        stamp_ns, arr = stamp_ns[order], arr[order]
        keep = np.r_[True, np.diff(stamp_ns) != 0]
        return Track(stamp_ns[keep].astype(np.float64) * 1e-9, arr[keep, 1], arr[keep, 2])


def read_track(reader: BagReader) -> Track | None:
    """The bag's valid fixes in stamp order (None if the bag has no ``/gnss/fix``).

    A fix with ``STATUS_NO_FIX``, a non-finite or out-of-range coordinate, or a repeated stamp
    is skipped.

    Raises
    ------
    BagError
        The topic has another type, or a message cannot be decoded.
    """
    reading = TrackReading(reader)
    if reading.present:
        read_all(reader, [reading])
    return reading.result()
