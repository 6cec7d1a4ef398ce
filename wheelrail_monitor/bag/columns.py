"""Column reader: float64 fields and header stamps of CDR messages in a bag, as numpy arrays.

For an indexed MCAP file the chunks holding the wanted channels are decompressed and the fields
gathered straight from the bytes, at offsets named from the MCAP record layout
(https://mcap.dev/spec) and the messages' CDR layout, through the chunks' message indexes; any
other file goes through :class:`~wheelrail_monitor.bag.BagReader` and rclpy deserialisation
(the reference path, same numbers). How and why: ``docs/analyze.md`` ("How it reads fast").
"""

from __future__ import annotations

import operator
import os
import threading
import zlib
from collections import deque
from collections.abc import Callable, Collection, Generator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any, Protocol

import lz4.frame  # type: ignore[import-untyped]  # lz4 ships no type information
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk
from numpy.typing import NDArray

from wheelrail_monitor.bag.reader import BagReader, message_class
from wheelrail_monitor.errors import BagError

__all__ = [
    "RECORD_PREFIX",
    "MESSAGE",
    "MESSAGE_INDEX",
    "MESSAGE_INDEX_ENTRY",
    "ENCAPSULATION",
    "CDR_LE",
    "HEADER",
    "CdrLayout",
    "LAYOUTS",
    "field_offset",
    "Columns",
    "read_columns",
    "NotColumnar",
    "chunk_records",
    "Slots",
    "Batch",
    "Consumer",
    "Reading",
    "scan",
    "read_all",
    "ColumnReading",
    "KEY_CHUNK_SHIFT",
    "KEY_FILE_SHIFT",
]

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]
Progress = Callable[[float], None]

# ------------------------------------------------------------------------- MCAP record layout
#: Every record: opcode, then the length of its content [bytes].
RECORD_PREFIX = np.dtype([("opcode", "u1"), ("length", "<u8")])
#: A Message record's content up to ``data`` (the rest of the record).
MESSAGE = np.dtype([("channel_id", "<u2"), ("sequence", "<u4"), ("log_time", "<u8"), ("publish_time", "<u8")])
#: A MessageIndex record's content up to its entries (``records_length`` bytes of them).
MESSAGE_INDEX = np.dtype([("channel_id", "<u2"), ("records_length", "<u4")])
#: One MessageIndex entry: a message's log time and its offset in the decompressed chunk records.
MESSAGE_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])
#: Opcodes as plain ints (comparing a numpy array with an IntEnum member is several times slower).
_CHUNK, _MESSAGE, _MESSAGE_INDEX = int(Opcode.CHUNK), int(Opcode.MESSAGE), int(Opcode.MESSAGE_INDEX)

# -------------------------------------------------------------------------- CDR message layout
#: The CDR encapsulation header before every message body: representation identifier, options.
ENCAPSULATION = np.dtype([("representation", ">u2"), ("options", "<u2")])
#: Representation identifier of little-endian plain CDR (XCDR1), what ROS 2 writes.
CDR_LE = 0x0001
#: ``std_msgs/Header`` up to the characters of ``frame_id`` (whose length counts its NUL).
HEADER = np.dtype([("sec", "<i4"), ("nanosec", "<u4"), ("frame_id_length", "<u4")])
_F8 = np.dtype("<f8")
_VECTOR3 = np.dtype([("x", _F8), ("y", _F8), ("z", _F8)])
_QUATERNION = np.dtype([("x", _F8), ("y", _F8), ("z", _F8), ("w", _F8)])
_COVARIANCE = (_F8, (9,))


@dataclass(frozen=True)
class CdrLayout:
    """Fixed CDR layout of a message type whose body (after an optional header) is all float64.

    Attributes
    ----------
    stamped : bool
        The message starts with a ``std_msgs/Header``; the body then starts at the next 8-byte
        boundary after ``frame_id`` (CDR aligns a double to 8 bytes from the body's start).
    body : numpy.dtype
        The float64 fields after the header, packed (no padding is needed between doubles).
    """

    stamped: bool
    body: np.dtype[Any]


#: The types the fast path reads, by ``pkg/msg/Name``.
LAYOUTS: dict[str, CdrLayout] = {
    "sensor_msgs/msg/Imu": CdrLayout(
        True,
        np.dtype(
            [
                ("orientation", _QUATERNION),
                ("orientation_covariance", *_COVARIANCE),
                ("angular_velocity", _VECTOR3),
                ("angular_velocity_covariance", *_COVARIANCE),
                ("linear_acceleration", _VECTOR3),
                ("linear_acceleration_covariance", *_COVARIANCE),
            ]
        ),
    ),
    "geometry_msgs/msg/TwistStamped": CdrLayout(
        True, np.dtype([("twist", [("linear", _VECTOR3), ("angular", _VECTOR3)])])
    ),
    "geometry_msgs/msg/WrenchStamped": CdrLayout(
        True, np.dtype([("wrench", [("force", _VECTOR3), ("torque", _VECTOR3)])])
    ),
    "std_msgs/msg/Float64": CdrLayout(False, np.dtype([("data", _F8)])),
}


def field_offset(layout: np.dtype[Any], name: str) -> int:
    """Byte offset of the float64 field ``name`` (dotted: ``"angular_velocity.z"``) in ``layout``.

    Raises
    ------
    ValueError
        No such field, or it is not a float64 scalar.
    """
    off, dt = 0, layout
    for part in name.split("."):
        if dt.fields is None or part not in dt.fields:
            raise ValueError(f"no field {name!r} in {layout}")
        sub, at = dt.fields[part][:2]
        off, dt = off + at, sub
    if dt != _F8:
        raise ValueError(f"field {name!r} is {dt}, not float64")
    return off


@dataclass(frozen=True)
class Columns:
    """What was read of one topic, in the order :meth:`BagReader.messages` yields it.

    Attributes
    ----------
    log_ns : ndarray of int64, shape (n,)
        Log times [ns].
    stamp_ns : ndarray of int64, shape (n,), or None
        ``header.stamp`` [ns] (None for a type without header).
    values : tuple of ndarray of float64, shape (n,) each
        The requested fields, one column each, in the order requested.
    """

    log_ns: I64
    stamp_ns: I64 | None
    values: tuple[F64, ...]


class NotColumnar(Exception):
    """The fast path cannot read this file (no chunk or message indexes, not plain CDR, ...)."""


# One piece of a topic: log times, stamps, values, and a key of its position in the bag.
_Part = tuple[I64, I64 | None, list[F64], I64]


def _gather(buf: NDArray[np.uint8], pos: I64, dtype: np.dtype[Any]) -> NDArray[Any]:
    """Values of ``dtype`` at byte positions ``pos`` of ``buf``.

    Taken from a view of ``buf`` with a value starting at every byte (a stride of one byte,
    unaligned), so that one fancy index copies them all.
    """
    at_every_byte = np.ndarray(shape=(len(buf) - dtype.itemsize + 1,), dtype=dtype, buffer=buf, strides=(1,))
    return at_every_byte[pos]


#: A Message record up to its data (record prefix, then the Message fields), and a stamped CDR
#: message up to ``frame_id``'s characters (encapsulation, then the header): each gathered with one
#: fancy index per message instead of one per field (a gather costs ~15-20 ns per element).
_MESSAGE_RECORD = np.dtype(RECORD_PREFIX.descr + MESSAGE.descr)
_CDR_HEAD = np.dtype(ENCAPSULATION.descr + HEADER.descr)


def _gather_doubles(buf: NDArray[np.uint8], pos: I64, offsets: Sequence[int]) -> list[F64]:
    """float64 values at ``pos + offset`` for each of ``offsets``: one gather of the span."""
    lo = min(offsets)
    span = np.dtype(
        {
            "names": [f"f{i}" for i in range(len(offsets))],
            "formats": [_F8] * len(offsets),
            "offsets": [o - lo for o in offsets],
            "itemsize": max(offsets) - lo + _F8.itemsize,
        }
    )
    got = _gather(buf, pos + lo, span)
    return [np.ascontiguousarray(got[f"f{i}"], np.float64) for i in range(len(offsets))]


def _gather_field(buf: NDArray[np.uint8], rec: I64, layout: np.dtype[Any], name: str) -> NDArray[Any]:
    """Field ``name`` of ``layout`` for structures starting at byte positions ``rec`` of ``buf``."""
    dt, at = layout.fields[name][:2]  # type: ignore[index]  # every layout here is structured
    return _gather(buf, rec + at, dt)


def _cdr_columns(
    buf: NDArray[np.uint8], data: I64, size: I64, layout: CdrLayout, offsets: Sequence[int]
) -> tuple[I64 | None, list[F64]]:
    """Stamps [ns] and fields (at body ``offsets``) of CDR messages of ``size`` bytes at ``data``."""
    if len(data) == 0:
        return (np.zeros(0, np.int64) if layout.stamped else None), [np.zeros(0) for _ in offsets]
    if np.any(size < ENCAPSULATION.itemsize + _F8.itemsize):
        raise NotColumnar("message shorter than a double")
    body = data + ENCAPSULATION.itemsize
    stamp = None
    if layout.stamped:
        if np.any(size < _CDR_HEAD.itemsize):
            raise NotColumnar("message shorter than its header")
        head = _gather(buf, data, _CDR_HEAD)
        rep = head["representation"]
        sec, nsec = head["sec"].astype(np.int64), head["nanosec"].astype(np.int64)
        strlen = head["frame_id_length"].astype(np.int64)
        body = body + ((HEADER.itemsize + strlen + _F8.alignment - 1) & -_F8.alignment)  # the next double
        stamp = sec * 1_000_000_000 + nsec
    else:
        rep = _gather_field(buf, data, ENCAPSULATION, "representation")
    if np.any(rep != CDR_LE):
        raise NotColumnar("not little-endian CDR")
    if np.any(body + layout.body.itemsize > data + size):
        raise NotColumnar("message shorter than its type")
    return stamp, _gather_doubles(buf, body, offsets)


#: One zstd decompression context per thread (mcap makes one per chunk; a context must not be
#: used by two threads at once).
_LOCAL = threading.local()


def _zstd() -> zstandard.ZstdDecompressor:
    d: zstandard.ZstdDecompressor | None = getattr(_LOCAL, "zstd", None)
    if d is None:
        d = _LOCAL.zstd = zstandard.ZstdDecompressor()
    return d


#: Decompressed chunk records gathered at once by the fast path [bytes].
BATCH_BYTES = 4 << 20


def chunk_records(raw: bytes) -> bytes:
    """The decompressed records of the Chunk record at the start of ``raw`` (mcap's own reading)."""
    stream = ReadDataStream(BytesIO(raw))
    if stream.read1() != _CHUNK:
        raise NotColumnar("chunk index does not point at a chunk")
    stream.read8()  # the record's length
    chunk = Chunk.read(stream)
    try:
        if chunk.compression == "zstd":
            data = _zstd().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == "lz4":
            data = bytes(lz4.frame.decompress(chunk.data))
        elif chunk.compression in ("", "none"):
            data = chunk.data
        else:
            raise NotColumnar(f"chunk compression {chunk.compression!r}")
    except (zstandard.ZstdError, RuntimeError) as exc:
        raise BagError(f"undecodable ({type(exc).__name__})") from None
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:  # the CRC our writer stores
        raise BagError("CRC mismatch")
    return data


def _index_offsets(raw: bytes, at: int) -> I64:
    """Offsets (in the chunk's records) of the messages of the MessageIndex record at ``at``, in
    the index's order (log time)."""
    prefix = np.frombuffer(raw, RECORD_PREFIX, count=1, offset=at)[0]
    if prefix["opcode"] != _MESSAGE_INDEX:
        raise NotColumnar("message index not found")
    head = at + RECORD_PREFIX.itemsize
    n = (
        int(np.frombuffer(raw, MESSAGE_INDEX, count=1, offset=head)[0]["records_length"])
        // MESSAGE_INDEX_ENTRY.itemsize
    )
    entries = np.frombuffer(raw, MESSAGE_INDEX_ENTRY, count=n, offset=head + MESSAGE_INDEX.itemsize)
    return entries["offset"].astype(np.int64)


@dataclass(frozen=True)
class Slots:
    """One topic's messages in a :class:`Batch`: their Message record fields and where their
    CDR bytes are.

    Attributes
    ----------
    log_ns, publish_ns : ndarray of int64 (n,)
        Log and publish times [ns].
    data, size : ndarray of int64 (n,)
        Byte position of each message's serialised data in :attr:`Batch.buf`, and its length.
    key : ndarray of int64 (n,)
        Position in the bag: ``file << 56 | chunk << 30 | byte in the chunk's records`` (the
        order the recorder wrote them in; unique, comparable across topics).
    """

    log_ns: I64
    publish_ns: I64
    data: I64
    size: I64
    key: I64


@dataclass(frozen=True)
class Batch:
    """Decompressed records of consecutive chunks (about :data:`BATCH_BYTES`), and where the
    scanned topics' messages are in them.

    Attributes
    ----------
    buf : ndarray of uint8
        The records, as bytes.
    topics : dict of str to Slots
        Per scanned topic with messages in the batch.
    """

    buf: NDArray[np.uint8]
    topics: dict[str, Slots]


class Consumer(Protocol):
    """What :func:`scan` feeds: the topics it wants and a method taking each :class:`Batch`."""

    @property
    def topics(self) -> Collection[str]: ...

    def consume(self, batch: Batch) -> None: ...


#: Bits of a position key above the byte (chunk index) and above the chunk (file index).
KEY_CHUNK_SHIFT, KEY_FILE_SHIFT = 30, 56
#: Chunks read and decompressed ahead of the gathering, by this many threads (zstd, zlib's CRC
#: and file reads release the GIL: on 2 cores the decompression overlaps the gathers): at most
#: READ_AHEAD chunks and, beyond the first, READ_AHEAD_BYTES of their records (32 of this
#: package's ~160 kB chunks: ~5 MB; 8 were too few, the gathers of a 4 MiB batch waited for
#: them: docs/analyze.md, "Third round").
READ_AHEAD, READ_THREADS = 32, 2
READ_AHEAD_BYTES = 16 << 20


def _load_chunk(fd: int, cidx: Any, path: Path) -> tuple[bytes, bytes]:
    """(chunk and message indexes as stored, decompressed records) of one chunk index entry."""
    raw = os.pread(fd, cidx.chunk_length + cidx.message_index_length, cidx.chunk_start_offset)
    try:
        return raw, chunk_records(raw)
    except BagError as exc:
        raise BagError(
            f"{path}: damaged chunk at byte {cidx.chunk_start_offset} ({exc}); "
            "'wheelrail-monitor recover' rebuilds the bag from the good chunks"
        ) from None


def _loaded(fd: int, chunks: Sequence[Any], path: Path, threads: int) -> Generator[tuple[bytes, bytes], None, None]:
    """:func:`_load_chunk` of each of ``chunks``, in order: read ahead by ``threads`` threads
    (:data:`READ_AHEAD` chunks, :data:`READ_AHEAD_BYTES`, in flight), or in the calling thread
    for 0. Closing the iterator early (an error of the caller) cancels what has not started and
    waits for what has."""
    if not threads:
        for cidx in chunks:
            yield _load_chunk(fd, cidx, path)
        return
    with ThreadPoolExecutor(threads) as pool:
        ahead: deque[Future[tuple[bytes, bytes]]] = deque()
        inflight = 0  # records' bytes of the chunks in ``ahead``
        try:
            for i in range(len(chunks)):
                while len(ahead) < READ_AHEAD and i + len(ahead) < len(chunks):
                    nxt = chunks[i + len(ahead)]
                    if ahead and inflight + nxt.uncompressed_size > READ_AHEAD_BYTES:
                        break
                    ahead.append(pool.submit(_load_chunk, fd, nxt, path))
                    inflight += nxt.uncompressed_size
                inflight -= chunks[i].uncompressed_size
                yield ahead.popleft().result()
        finally:
            for f in ahead:
                f.cancel()


def _slots(buf: NDArray[np.uint8], offs: I64, key: I64) -> Slots:
    """The Message records at ``offs`` of ``buf``."""
    rec = _gather(buf, offs, _MESSAGE_RECORD)
    if np.any(rec["opcode"] != _MESSAGE):
        raise NotColumnar("message index does not point at messages")
    return Slots(
        log_ns=rec["log_time"].astype(np.int64),
        publish_ns=rec["publish_time"].astype(np.int64),
        data=offs + _MESSAGE_RECORD.itemsize,
        size=rec["length"].astype(np.int64) - MESSAGE.itemsize,
        key=key,
    )


def _scan_file(
    path: Path, summary: Any, file_index: int, consumers: Sequence[Consumer], progress: Progress, threads: int
) -> None:
    """:func:`scan` over one MCAP file."""
    if summary is None or not summary.chunk_indexes:
        raise NotColumnar("no chunk index")
    wanted = {t for c in consumers for t in c.topics}
    chan = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in wanted}
    if any(summary.channels[c].message_encoding != "cdr" for c in chan):
        raise NotColumnar("not cdr")
    chunks = []
    for cidx in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if cidx.uncompressed_size and not cidx.message_index_offsets:
            raise NotColumnar("chunk without message indexes")
        if any(c in chan for c in cidx.message_index_offsets):
            chunks.append(cidx)
    bufs: list[bytes] = []
    base = 0
    found: dict[str, list[tuple[I64, I64]]] = {t: [] for t in wanted}  # (offset in batch, key)
    file_key = file_index << KEY_FILE_SHIFT

    def flush() -> None:
        nonlocal bufs, base
        if not bufs:
            return
        buf = np.frombuffer(bufs[0] if len(bufs) == 1 else b"".join(bufs), np.uint8)
        topics = {}
        for topic, got in found.items():
            if got:
                offs, keys = np.concatenate([g[0] for g in got]), np.concatenate([g[1] for g in got])
                order = np.argsort(offs, kind="stable")  # file order (an index is in log-time order)
                topics[topic] = _slots(buf, offs[order], keys[order])
                got.clear()
        batch = Batch(buf, topics)
        for c in consumers:
            if any(t in topics for t in c.topics):
                c.consume(batch)
        bufs, base = [], 0

    fd = os.open(path, os.O_RDONLY)
    loaded = _loaded(fd, chunks, path, threads)
    try:
        for ci, (cidx, (raw, records)) in enumerate(zip(chunks, loaded, strict=True)):
            if ci % 16 == 0:
                progress(ci / len(chunks))
            for cid in cidx.message_index_offsets:
                if cid not in chan:
                    continue
                offs = _index_offsets(raw, cidx.message_index_offsets[cid] - cidx.chunk_start_offset)
                if len(offs) == 0:
                    continue
                if offs.max() + RECORD_PREFIX.itemsize + MESSAGE.itemsize > len(records):
                    raise NotColumnar("message index points beyond the chunk")
                found[chan[cid]].append((base + offs, file_key + (ci << KEY_CHUNK_SHIFT) + offs))
            bufs.append(records)
            base += len(records)
            if base >= BATCH_BYTES:
                flush()
        flush()
    finally:
        loaded.close()  # the read-ahead threads are done with fd before it is closed
        os.close(fd)
    progress(1.0)


def scan(
    reader: BagReader, consumers: Sequence[Consumer], progress: Progress | None = None, *, threads: int = READ_THREADS
) -> None:
    """One pass over the chunks of every file of a bag, feeding each consumer the batches that
    hold its topics (in file and chunk order).

    Only the chunks holding a wanted topic are read; they are read and decompressed ahead in
    ``threads`` threads (:data:`READ_AHEAD` chunks ahead; 0: in this thread, for a process that
    is one of several workers) and their records gathered in batches of about
    :data:`BATCH_BYTES` (one set of numpy operations per batch, not per chunk).

    Raises
    ------
    NotColumnar
        A file without chunk or message indexes, a truncated one, or a wanted topic not CDR:
        the consumers may have been fed part of the bag; the caller starts again another way.
    BagError
        A damaged chunk (the message names the file and the byte).
    """
    prog = progress or (lambda _x: None)
    if not reader.complete:
        raise NotColumnar("truncated file")
    n = len(reader.files)
    for i, f in enumerate(reader.files):
        _scan_file(f, reader.summary(i), i, consumers, _file_progress(prog, i, n), threads)


def _read_generic(
    reader: BagReader, wanted: Mapping[str, tuple[str, Sequence[str]]], progress: Progress
) -> dict[str, list[_Part]]:
    """The same as :func:`_read_fast`, through :meth:`BagReader.messages` and rclpy deserialisation."""
    # rclpy only on this path: it costs start-up time the fast path does not need.
    from rclpy.serialization import deserialize_message

    classes = {t: message_class(ty) for t, (ty, _) in wanted.items()}
    getters = {t: operator.attrgetter(*fields) for t, (_, fields) in wanted.items()}
    stamped = {t: LAYOUTS[ty].stamped for t, (ty, _) in wanted.items()}
    logs: dict[str, list[int]] = {t: [] for t in wanted}
    stamps: dict[str, list[int]] = {t: [] for t in wanted}
    vals: dict[str, list[Any]] = {t: [] for t in wanted}
    start, span = reader.start_time, max(reader.duration, 1)
    for i, m in enumerate(reader.messages(list(wanted))):
        if i % 4096 == 0:
            progress((m.log_time - start) / span)
        try:
            msg = deserialize_message(m.data, classes[m.topic])
        except Exception as exc:  # noqa: BLE001 - any decoding problem is a bag problem
            raise BagError(
                f"{reader.path}: cannot deserialise a {wanted[m.topic][0]} message on {m.topic} ({type(exc).__name__})"
            ) from None
        logs[m.topic].append(m.log_time)
        if stamped[m.topic]:
            stamps[m.topic].append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        vals[m.topic].append(getters[m.topic](msg))
    progress(1.0)
    out: dict[str, list[_Part]] = {}
    for t, (_, fields) in wanted.items():
        n = len(logs[t])
        v = np.array(vals[t], float).reshape(n, len(fields))
        cols = [np.ascontiguousarray(v[:, k]) for k in range(len(fields))]
        st = np.array(stamps[t], np.int64) if stamped[t] else None
        out[t] = [(np.array(logs[t], np.int64), st, cols, np.arange(n, dtype=np.int64))]
    return out


def _concat(parts: list[_Part], stamped: bool, width: int) -> Columns:
    """Join the pieces, ordered by (log time, position in the bag) as BagReader yields them."""
    if not parts:
        empty = tuple(np.zeros(0) for _ in range(width))
        return Columns(np.zeros(0, np.int64), np.zeros(0, np.int64) if stamped else None, empty)
    log = np.concatenate([p[0] for p in parts])
    order = np.concatenate([p[3] for p in parts])
    st = np.concatenate([p[1] for p in parts if p[1] is not None]) if stamped else None
    idx = np.lexsort((order, log))
    vals = tuple(np.concatenate([p[2][k] for p in parts])[idx] for k in range(width))
    return Columns(log[idx], st[idx] if st is not None else None, vals)


def _file_progress(progress: Progress, i: int, n: int) -> Progress:
    """Progress over the whole bag from the fraction read of its ``i``-th of ``n`` files."""
    return lambda x: progress((i + x) / n)


class Reading(Consumer, Protocol):
    """A :class:`Consumer` that can also read its topics without the indexes (:func:`read_all`)."""

    def read_generic(self, reader: BagReader, progress: Progress) -> None:
        """Forget what was consumed and read the topics through :meth:`BagReader.messages`."""
        ...


def read_all(
    reader: BagReader,
    readings: Sequence[Reading],
    progress: Progress | None = None,
    *,
    fast: bool = True,
    threads: int = READ_THREADS,
) -> None:
    """Fill every reading from one pass over the bag (:func:`scan` with ``threads``), or, where
    the files do not allow it (``fast=False`` too), each through its generic path.

    Raises
    ------
    BagError
        A corrupt file, or a message that cannot be deserialised; the message names the bag.
    """
    prog = progress or (lambda _x: None)
    if fast:
        try:
            scan(reader, readings, prog, threads=threads)
            return
        except NotColumnar:
            pass
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - struct, zstd, lz4, index errors on a corrupt file
            text = (str(exc).strip().splitlines() or [""])[0]
            raise BagError(f"{reader.path}: corrupt MCAP file ({type(exc).__name__}: {text})") from None
    for i, r in enumerate(readings):
        r.read_generic(reader, _file_progress(prog, i, len(readings)))


class ColumnReading:
    """Float64 fields (and header stamps) of some topics: a :class:`Reading` for
    :func:`read_all`; :func:`read_columns` alone.

    Parameters
    ----------
    reader : BagReader
        The bag (for the topics' types).
    wanted : mapping of str to sequence of str
        Topic -> dotted names of float64 fields (``{"/wheelset/imu": ["angular_velocity.z"]}``).
        Every topic must be in the bag, of a type in :data:`LAYOUTS`.

    Raises
    ------
    ValueError
        A topic of a type without a layout, or a field not in it.
    """

    def __init__(self, reader: BagReader, wanted: Mapping[str, Sequence[str]]) -> None:
        self.wanted = {t: list(f) for t, f in wanted.items()}
        self.types = {t: reader.topics[t].type for t in wanted}
        for t, ty in self.types.items():
            if ty not in LAYOUTS:
                raise ValueError(f"{t}: no CDR layout for {ty}")
        self.plan = {
            t: (LAYOUTS[ty], [field_offset(LAYOUTS[ty].body, f) for f in self.wanted[t]])
            for t, ty in self.types.items()
        }
        self.parts: dict[str, list[_Part]] = {t: [] for t in wanted}

    @property
    def topics(self) -> Collection[str]:
        return self.plan.keys()

    def consume(self, batch: Batch) -> None:
        for topic, (layout, offsets) in self.plan.items():
            sl = batch.topics.get(topic)
            if sl is not None:
                stamp, vals = _cdr_columns(batch.buf, sl.data, sl.size, layout, offsets)
                self.parts[topic].append((sl.log_ns, stamp, vals, sl.key))

    def read_generic(self, reader: BagReader, progress: Progress) -> None:
        self.parts = _read_generic(reader, {t: (self.types[t], self.wanted[t]) for t in self.wanted}, progress)

    def columns(self) -> dict[str, Columns]:
        """Per wanted topic, its messages in the order :meth:`BagReader.messages` yields them."""
        return {t: _concat(self.parts[t], LAYOUTS[self.types[t]].stamped, len(self.wanted[t])) for t in self.wanted}


def read_columns(
    reader: BagReader,
    wanted: Mapping[str, Sequence[str]],
    progress: Progress | None = None,
    *,
    fast: bool = True,
) -> dict[str, Columns]:
    """Read float64 fields (and header stamps) of some topics of every file of a bag.

    Parameters
    ----------
    reader : BagReader
        The open bag (left open).
    wanted : mapping of str to sequence of str
        Topic -> dotted names of float64 fields (``{"/wheelset/imu": ["angular_velocity.z"]}``).
        Every topic must be in the bag, of a type in :data:`LAYOUTS`.
    progress : callable, optional
        Called with the fraction read (0..1) now and then.
    fast : bool, keyword-only
        Gather the fields from the bytes where the file allows it (False: deserialise every
        message with rclpy, the reference path; both give the same columns).

    Returns
    -------
    dict of str to Columns
        Per wanted topic, its messages in the order :meth:`BagReader.messages` yields them.

    Raises
    ------
    BagError
        A corrupt file, or a message that cannot be deserialised; the message names the bag.
    ValueError
        A topic of a type without a layout, or a field not in it.
    """
    reading = ColumnReading(reader, wanted)
    read_all(reader, [reading], progress, fast=fast)
    return reading.columns()
