"""Read MCAP bags: a rosbag2 bag directory (with or without ``metadata.yaml``) or a bare
``.mcap`` file, written by this package, by rosbag2, by ``rosbags`` or by ``mcap_ros2``.

Every problem with a file (missing, empty, not MCAP, truncated, corrupt) is a
:class:`~wheelrail_monitor.errors.BagError` whose one-line message names the file. A file
cut short by a killed recorder is refused by default (``run wheelrail-monitor recover``);
``BagReader(path, tolerant=True)`` reads every message up to the last complete chunk.
"""

from __future__ import annotations

import heapq
import io
import os
import stat
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, NamedTuple

from wheelrail_monitor.bag.lock import refuse_live
from wheelrail_monitor.bag.metadata import METADATA_FILENAME, BagMetadata, TopicInfo, read_metadata
from wheelrail_monitor.errors import BagError, ConfigError

MAGIC = b"\x89MCAP0\r\n"


class RawMessage(NamedTuple):
    """One recorded message.

    Attributes
    ----------
    topic, type : str
        Topic name and ``pkg/msg/Type``.
    log_time : int
        Receive time [ns] (the recording graph's clock).
    publish_time : int
        Source time [ns] as the recorder saw it.
    data : bytes
        The CDR-serialised message.
    """

    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes


@dataclass(frozen=True)
class Channel:
    """An MCAP channel with its schema (what :meth:`BagReader.channels` returns)."""

    id: int
    topic: str
    type: str
    message_encoding: str
    metadata: dict[str, str]
    schema_encoding: str
    schema_data: bytes


def message_class(type_name: str) -> type:
    """The Python message class of ``"pkg/msg/Type"`` (:func:`wheelrail_monitor.ros.messages.message_class`).

    Raises
    ------
    BagError
        The type name is malformed or its package is not installed.
    """
    from wheelrail_monitor.ros.messages import message_class as _message_class

    try:
        return _message_class(type_name)
    except ConfigError as exc:
        raise BagError(str(exc)) from None


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def regular_file(path: Path) -> Path:
    """``path`` if it is a regular file (following links); a FIFO or device would block a reader."""
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        raise BagError(f"{path}: cannot read ({exc.strerror})") from None
    if not stat.S_ISREG(mode):
        raise BagError(f"{path}: not a regular file")
    return path


def _classify(path: Path) -> str:
    """'ok', or why the file is not a complete MCAP file ('empty', 'magic', 'truncated')."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(8)
            if size >= 16:
                fh.seek(-8, os.SEEK_END)
                tail = fh.read(8)
            else:
                tail = b""
    except OSError as exc:
        raise BagError(f"{path}: cannot read ({exc.strerror})") from None
    if size == 0:
        return "empty"
    if head != MAGIC[: len(head)] or len(head) < 8:
        return "magic" if head != MAGIC[: len(head)] else "truncated"
    if tail != MAGIC:
        return "truncated"
    return "ok"


def file_order(path: Path) -> tuple[str, int, str]:
    """Sort key putting ``DIR_2.mcap`` before ``DIR_10.mcap`` (the split files' order)."""
    stem, sep, index = path.stem.rpartition("_")
    if sep and index.isdigit():
        return (stem, int(index), path.name)
    return (path.stem, -1, path.name)


def _resolve(path: Path) -> tuple[Path, list[Path], BagMetadata | None]:
    """(bag path, mcap files, metadata) of a directory or file."""
    if not path.exists():
        raise BagError(f"{path}: no such bag (file or directory)")
    if not path.is_dir():
        if path.name == METADATA_FILENAME:
            return _resolve(path.parent)
        return path, [regular_file(path)], None
    meta: BagMetadata | None = None
    files: list[Path]
    if (path / METADATA_FILENAME).is_file():
        meta = read_metadata(path / METADATA_FILENAME)
        if meta.storage_identifier != "mcap":
            raise BagError(
                f"{path / METADATA_FILENAME}: storage {meta.storage_identifier!r} is not supported (only mcap)"
            )
        files = []
        for rel in meta.relative_file_paths:
            f = path / rel
            if not f.is_file() and (path / Path(rel).name).is_file():
                f = path / Path(rel).name
            if not f.exists():
                raise BagError(f"{f}: listed in {path / METADATA_FILENAME} but missing")
            files.append(regular_file(f))
    else:
        files = [regular_file(f) for f in sorted(path.glob("*.mcap"), key=file_order)]
    if not files:
        raise BagError(f"{path}: no .mcap file in the bag directory")
    return path, files, meta


class _File:
    """One MCAP file: channels, schemas, statistics; message iteration."""

    def __init__(self, path: Path, *, tolerant: bool, bag: Path) -> None:
        from mcap.reader import SeekingReader

        self.path = path
        kind = _classify(path)
        if kind == "empty":
            raise BagError(f"{path}: empty file, not an MCAP bag")
        if kind == "magic":
            raise BagError(f"{path}: not an MCAP file (bad magic bytes)")
        self.complete = kind == "ok"
        if not self.complete and not tolerant:
            refuse_live(path.parent, "reading it (it has no footer yet)")
            raise BagError(
                f"{path}: truncated MCAP file (no footer; recorder killed?) - "
                + (
                    f"run 'wheelrail-monitor recover {bag}'"
                    if bag.is_dir()
                    else f"run 'wheelrail-monitor recover {bag} -o DIR'"
                )
            )
        self.channels: dict[int, Channel] = {}
        self.counts: dict[int, int] | None = None
        self.start: int | None = None
        self.end: int | None = None
        self.profile = ""
        self.summary: Any = None  # mcap's Summary of a complete file (None: none, or truncated)
        self._fh: IO[bytes] = open(path, "rb")
        try:
            if self.complete:
                self._reader = SeekingReader(self._fh, validate_crcs=True)
                self.profile = self._reader.get_header().profile
                summary = self.summary = self._reader.get_summary()
                if summary is not None:
                    for cid, ch in summary.channels.items():
                        sc = summary.schemas.get(ch.schema_id)
                        self.channels[cid] = Channel(
                            cid,
                            ch.topic,
                            sc.name if sc else "",
                            ch.message_encoding,
                            dict(ch.metadata),
                            sc.encoding if sc else "",
                            bytes(sc.data) if sc else b"",
                        )
                    st = summary.statistics
                    if st is not None:
                        self.counts = dict(st.channel_message_counts)
                        if st.message_count:
                            self.start, self.end = st.message_start_time, st.message_end_time
            if self.counts is None or not self.channels:
                self._scan()
        except BagError:
            self.close()
            raise
        except Exception as exc:  # mcap, struct, zstd errors on corrupt input
            self.close()
            raise BagError(f"{path}: corrupt MCAP file ({_reason(exc)})") from None

    def _linear(self, topics: Iterable[str] | None = None) -> Iterator[tuple[Any, Any, Any]]:
        """Messages in file order, stopping quietly at a cut-off end when tolerant."""
        from mcap.reader import NonSeekingReader

        self._fh.seek(0)
        reader = NonSeekingReader(io.BufferedReader(_NoClose(self._fh)))
        it = reader.iter_messages(topics=list(topics) if topics is not None else None, log_time_order=False)
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except Exception as exc:
                if self.complete:
                    raise BagError(f"{self.path}: corrupt MCAP file ({_reason(exc)})") from None
                return  # truncated: everything up to the last whole record was yielded
            yield item

    def _scan(self) -> None:
        counts: dict[int, int] = {}
        start = end = None
        for schema, ch, msg in self._linear():
            if ch.id not in self.channels:
                self.channels[ch.id] = Channel(
                    ch.id,
                    ch.topic,
                    schema.name if schema else "",
                    ch.message_encoding,
                    dict(ch.metadata),
                    schema.encoding if schema else "",
                    bytes(schema.data) if schema else b"",
                )
            counts[ch.id] = counts.get(ch.id, 0) + 1
            start = msg.log_time if start is None else min(start, msg.log_time)
            end = msg.log_time if end is None else max(end, msg.log_time)
        self.counts, self.start, self.end = counts, start, end
        if self.complete and not self.profile:
            try:
                from mcap.reader import SeekingReader

                self.profile = SeekingReader(self._fh).get_header().profile
            except Exception:  # noqa: BLE001 - profile is informative only
                self.profile = ""

    def messages(self, topics: set[str] | None, start: int | None, end: int | None) -> Iterator[RawMessage]:
        if self.complete:
            try:
                it = self._reader.iter_messages(
                    topics=list(topics) if topics is not None else None,
                    start_time=start,
                    end_time=end,
                    log_time_order=True,
                )
                for schema, ch, msg in it:
                    yield RawMessage(ch.topic, schema.name if schema else "", msg.log_time, msg.publish_time, msg.data)
            except BagError:
                raise
            except Exception as exc:
                raise BagError(f"{self.path}: corrupt MCAP file ({_reason(exc)})") from None
            return
        for schema, ch, msg in self._linear(topics):
            if start is not None and msg.log_time < start:
                continue
            if end is not None and msg.log_time >= end:
                continue
            yield RawMessage(ch.topic, schema.name if schema else "", msg.log_time, msg.publish_time, msg.data)

    def metadata_record(self, name: str) -> dict[str, str]:
        """Key/values of the first MCAP metadata record called ``name`` ({} if none)."""
        if not self.complete:
            return {}
        try:
            for rec in self._reader.iter_metadata():
                if rec.name == name:
                    return dict(rec.metadata)
        except Exception:  # noqa: BLE001 - informative only
            return {}
        return {}

    def close(self) -> None:
        self._fh.close()


class _NoClose(io.RawIOBase):
    """Raw view of an open binary file that the buffered wrapper may not close."""

    def __init__(self, fh: IO[bytes]) -> None:
        self._fh = fh

    def readable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        data = self._fh.read(len(b))
        b[: len(data)] = data
        return len(data)

    def close(self) -> None:  # keep the underlying file open
        pass


def _log_time(m: RawMessage) -> int:
    return m.log_time


class BagReader:
    """Read a bag directory or a bare ``.mcap`` file.

    Parameters
    ----------
    path : path
        Bag directory (``metadata.yaml`` optional) or ``.mcap`` file.
    tolerant : bool
        Accept files without a footer (killed recorder) and read them up to the last
        complete chunk, instead of raising BagError.

    Attributes
    ----------
    path : Path
        The bag as given.
    files : list of Path
        Its MCAP files.
    metadata : BagMetadata or None
        ``metadata.yaml`` when the bag has one.
    """

    def __init__(self, path: str | os.PathLike[str], *, tolerant: bool = False) -> None:
        self.path, files, self.metadata = _resolve(Path(path))
        self.files = files
        self._files: list[_File] = []
        self._topics: dict[str, TopicInfo] | None = None
        try:
            for f in files:
                self._files.append(_File(f, tolerant=tolerant, bag=self.path))
        except BagError:
            self.close()
            raise
        self.complete = all(f.complete for f in self._files)

    # -- summary --------------------------------------------------------------------------
    def summary(self, i: int) -> Any:
        """The ``i``-th file's summary section (``mcap.records`` Summary: channels, chunk
        indexes, statistics) as read when the bag was opened; None if the file has none or is
        truncated. For readers of the records themselves (:func:`wheelrail_monitor.bag.columns.scan`)."""
        return self._files[i].summary

    def channels(self) -> list[Channel]:
        """MCAP channels of all files (first occurrence of each topic)."""
        seen: dict[str, Channel] = {}
        for f in self._files:
            for ch in f.channels.values():
                seen.setdefault(ch.topic, ch)
        return list(seen.values())

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> :class:`TopicInfo` (type, count, QoS, type hash); read once (the QoS
        profiles are YAML), a new dict each time."""
        if self._topics is None:
            self._topics = self._read_topics()
        return dict(self._topics)

    def _read_topics(self) -> dict[str, TopicInfo]:
        from wheelrail_monitor.bag import qos as _qos

        counts: dict[str, int] = {}
        for f in self._files:
            for cid, ch in f.channels.items():
                counts[ch.topic] = counts.get(ch.topic, 0) + (f.counts or {}).get(cid, 0)
        out = {}
        for ch in self.channels():
            out[ch.topic] = TopicInfo(
                name=ch.topic,
                type=ch.type,
                serialization_format=ch.message_encoding,
                message_count=counts.get(ch.topic, 0),
                offered_qos_profiles=tuple(_qos.parse(ch.metadata.get("offered_qos_profiles"))),
                type_description_hash=ch.metadata.get("topic_type_hash", ""),
            )
        if self.metadata is not None:  # QoS/hash from metadata.yaml where channels lack them
            for t in self.metadata.topics:
                if t.name in out and not out[t.name].offered_qos_profiles and t.offered_qos_profiles:
                    o = out[t.name]
                    out[t.name] = TopicInfo(
                        o.name,
                        o.type,
                        o.serialization_format,
                        o.message_count,
                        t.offered_qos_profiles,
                        o.type_description_hash or t.type_description_hash,
                    )
        return out

    @property
    def message_count(self) -> int:
        """Messages in the bag."""
        return sum(sum((f.counts or {}).values()) for f in self._files)

    @property
    def start_time(self) -> int:
        """Earliest log time [ns] (0 for an empty bag)."""
        starts = [f.start for f in self._files if f.start is not None]
        return min(starts) if starts else 0

    @property
    def end_time(self) -> int:
        """Latest log time [ns] (0 for an empty bag)."""
        ends = [f.end for f in self._files if f.end is not None]
        return max(ends) if ends else 0

    @property
    def duration(self) -> int:
        """End minus start [ns]."""
        return self.end_time - self.start_time

    @property
    def size(self) -> int:
        """Size of the bag [bytes] as ``ros2 bag info`` counts it: for a directory every regular
        file directly in it (``rcpputils::calculate_directory_size``: the MCAP files and
        ``metadata.yaml``), for a bare file its size."""
        if not self.path.is_dir():
            return sum(f.stat().st_size for f in self.files)
        total = 0
        for entry in os.scandir(self.path):
            if entry.is_file(follow_symlinks=True):
                total += entry.stat().st_size
        return total

    @property
    def profile(self) -> str:
        """The MCAP header profile of the first file (``ros2`` for ROS 2 bags)."""
        return self._files[0].profile if self._files else ""

    @property
    def ros_distro(self) -> str:
        """ROS distribution that wrote the bag (metadata.yaml or the MCAP ``rosbag2`` record)."""
        import yaml

        if self.metadata is not None and self.metadata.ros_distro:
            return self.metadata.ros_distro
        for f in self._files:
            rec = f.metadata_record("rosbag2")
            if rec.get("ROS_DISTRO"):
                return rec["ROS_DISTRO"]
            try:
                data = yaml.safe_load(rec.get("serialized_metadata", "") or "")
            except yaml.YAMLError:
                data = None
            if isinstance(data, dict) and data.get("ros_distro"):
                return str(data["ros_distro"])
        return ""

    # -- messages -------------------------------------------------------------------------
    def messages(
        self, topics: Iterable[str] | None = None, *, start_time: int | None = None, end_time: int | None = None
    ) -> Iterator[RawMessage]:
        """Raw messages in log-time order (the files of a split bag merged by log time).

        Parameters
        ----------
        topics : iterable of str, optional
            Only these topics (all if None).
        start_time, end_time : int, optional
            Half-open log-time window ``[start_time, end_time)`` [ns].
        """
        wanted = set(topics) if topics is not None else None
        if len(self._files) == 1:
            yield from self._files[0].messages(wanted, start_time, end_time)
            return
        yield from heapq.merge(*(f.messages(wanted, start_time, end_time) for f in self._files), key=_log_time)

    def deserialized(self, topics: Iterable[str] | None = None, **kwargs: Any) -> Iterator[tuple[RawMessage, Any]]:
        """``(raw, message object)`` pairs, deserialised with ``rclpy.serialization``."""
        from rclpy.serialization import deserialize_message

        for raw in self.messages(topics, **kwargs):
            try:
                obj = deserialize_message(raw.data, message_class(raw.type))
            except BagError:
                raise
            except Exception as exc:
                raise BagError(
                    f"{self.path}: cannot deserialise a {raw.type} message on {raw.topic} ({_reason(exc)})"
                ) from None
            yield raw, obj

    def close(self) -> None:
        """Close the files."""
        for f in self._files:
            f.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def open_bag(path: str | os.PathLike[str], *, tolerant: bool = False) -> BagReader:
    """Open a bag directory or ``.mcap`` file (see :class:`BagReader`)."""
    return BagReader(path, tolerant=tolerant)
