"""Reading a flight log back: per-topic time series as NumPy arrays, for plots and replay.

:func:`read_log` walks the file's records itself rather than through its index, so a log whose
writer was killed (no summary, a chunk cut short) still gives every whole chunk before the cut;
a chunk whose checksum fails is skipped and counted. Times are loop-clock seconds (the
recorder's :class:`~uavdrop.log.recorder.ClockMap` undone).
"""

from __future__ import annotations

import dataclasses
import io
import json
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import get_chunk_data_stream
from numpy.typing import NDArray

from uavdrop.config import Config, ConfigError, from_dict, load_config, merge
from uavdrop.log.recorder import CLOCK_METADATA, CONFIG_METADATA, ClockMap

MAGIC = b"\x89MCAP0\r\n"
"""the 8 bytes every MCAP file starts (and, when complete, ends) with"""
_RECORD_HEAD = 9  # opcode (1 byte) + length (8 bytes, little endian)
_HEAD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")
_OPCODES = {int(op): op.name for op in Opcode}
_PARSE_ERRORS = (McapError, struct.error, ValueError, zlib.error, RuntimeError, zstandard.ZstdError)


class LogError(ValueError):
    """A flight log that cannot be read; the message names the file and what is wrong."""


_MISSING = object()


def _dig(message: dict[str, Any], name: str) -> Any:
    value: Any = message
    for key in name.split("."):
        if not isinstance(value, dict) or key not in value:
            return _MISSING
        value = value[key]
    return value


@dataclass
class Series:
    """The messages of one topic, in log-time order."""

    topic: str
    log_t: NDArray[np.float64]
    """loop time at which each message was recorded [s]"""
    messages: list[dict[str, Any]]
    """the decoded JSON objects"""
    seq: NDArray[np.int64]
    """the recorder's message sequence numbers: the order of recording across all topics"""
    _cache: dict[str, NDArray[Any]] = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.messages)

    @property
    def t(self) -> NDArray[np.float64]:
        """Each datum's own time ``t`` [s] (its log time where it has none)."""
        if self.messages and "t" in self.messages[0]:
            return self.field("t")
        return self.log_t

    def has(self, name: str) -> bool:
        """Whether the messages have a field ``name`` (dots reach into objects: "check.miss_m")."""
        return bool(self.messages) and _dig(self.messages[0], name) is not _MISSING

    def field(self, name: str) -> NDArray[Any]:
        """Field ``name`` (dots reach into objects) of every message stacked: a float array (null
        as NaN) of shape (len, ...) when the values are numbers of one shape, else an object array
        of the values (None where a message lacks it)."""
        cached = self._cache.get(name)
        if cached is not None:
            return cached
        if self.messages and not self.has(name):
            known = ", ".join(self.messages[0])
            raise KeyError(f"topic {self.topic} has no field {name!r}; its fields are {known}")
        values = [_dig(m, name) for m in self.messages]
        values = [None if v is _MISSING else v for v in values]
        try:
            out: NDArray[Any] = np.array(values, dtype=np.float64)
        except (TypeError, ValueError):
            out = np.empty(len(values), dtype=object)
            out[:] = values
        self._cache[name] = out
        return out

    def __getitem__(self, name: str) -> NDArray[Any]:
        return self.field(name)

    def latest(self, t: float) -> dict[str, Any] | None:
        """The newest message recorded at or before loop time ``t`` [s], None before the first."""
        i = int(np.searchsorted(self.log_t, t, side="right"))
        return self.messages[i - 1] if i > 0 else None


@dataclass
class FlightLog:
    """A flight log read back. ``complete`` is False for a log whose writer did not close it
    (``problem`` says where reading stopped); what could be read is there all the same."""

    path: Path
    topics: dict[str, Series]
    metadata: dict[str, dict[str, str]]
    clock: ClockMap
    complete: bool
    problem: str = ""
    """why reading stopped before a footer, "" for a complete log"""
    bad_chunks: int = 0
    """chunks skipped because their checksum or compression failed"""
    bad_messages: int = 0
    """messages skipped: not JSON objects, or on an unknown channel"""

    def __contains__(self, topic: object) -> bool:
        return isinstance(topic, str) and topic in self.topics and len(self.topics[topic]) > 0

    def __getitem__(self, topic: str) -> Series:
        series = self.topics.get(topic)
        if series is None:
            known = ", ".join(sorted(self.topics)) or "none"
            raise KeyError(f"{self.path}: no topic {topic}; the log has {known}")
        return series

    def get(self, topic: str) -> Series | None:
        """The topic's series, None when the log has no message on it."""
        series = self.topics.get(topic)
        return series if series is not None and len(series) else None

    @property
    def message_count(self) -> int:
        """Messages read, all topics."""
        return sum(len(s) for s in self.topics.values())

    @property
    def time_span(self) -> tuple[float, float]:
        """First and last log time [s]; (nan, nan) for a log without messages."""
        firsts = [float(s.log_t[0]) for s in self.topics.values() if len(s)]
        lasts = [float(s.log_t[-1]) for s in self.topics.values() if len(s)]
        if not firsts:
            return float("nan"), float("nan")
        return min(firsts), max(lasts)

    def config_data(self) -> dict[str, Any] | None:
        """The recorded configuration as nested tables, None when none was recorded."""
        record = self.metadata.get(CONFIG_METADATA)
        if record is None or "json" not in record:
            return None
        data = json.loads(record["json"])
        return data if isinstance(data, dict) else None

    def config(self, base: Config | None = None) -> Config:
        """The recorded configuration laid over ``base`` (default: ``load_config()``), so that a
        log made before a setting existed takes that setting from ``base`` and a setting that no
        longer exists is dropped. Raises LogError without a recorded configuration or when the
        result does not validate."""
        data = self.config_data()
        if data is None:
            raise LogError(f"{self.path}: the log holds no configuration; pass one with --config")
        defaults = dataclasses.asdict(base or load_config())
        try:
            return from_dict(
                Config,
                merge(defaults, _known(data, defaults)),
                source=f"{self.path} (recorded configuration)",
            )
        except ConfigError as exc:
            raise LogError(f"{exc}\n  pass the configuration to use with --config") from exc


def _known(data: dict[str, Any], like: dict[str, Any]) -> dict[str, Any]:
    """The keys of ``data`` that ``like`` has, tables filtered alike."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key not in like:
            continue
        if isinstance(value, dict) and isinstance(like[key], dict):
            out[key] = _known(value, like[key])
        else:
            out[key] = value
    return out


def read_log(path: Path | str) -> FlightLog:
    """Read the MCAP flight log at ``path``; raises LogError for a missing, empty, non-MCAP or
    unreadable (truncated inside its header) file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise LogError(f"{path}: no such flight log") from None
    except IsADirectoryError:
        raise LogError(f"{path}: is a folder, not a flight log (.mcap file)") from None
    if not data:
        raise LogError(f"{path}: empty file (0 bytes): nothing was recorded")
    if not data.startswith(MAGIC):
        if MAGIC.startswith(data):
            raise LogError(f"{path}: truncated beyond repair: {len(data)} bytes, inside the magic")
        raise LogError(f"{path}: not an MCAP flight log (starts with {data[:8]!r})")
    return _Parser(path, data).parse()


@dataclass
class _Parser:
    path: Path
    data: bytes
    channels: dict[int, str] = field(default_factory=dict)
    rows: dict[str, list[tuple[int, int, dict[str, Any]]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    bad_chunks: int = 0
    bad_messages: int = 0

    def parse(self) -> FlightLog:
        complete, problem = self._walk()
        clock = ClockMap()
        if CLOCK_METADATA in self.metadata:
            try:
                clock = ClockMap.from_metadata(self.metadata[CLOCK_METADATA])
            except (KeyError, ValueError) as exc:
                raise LogError(f"{self.path}: malformed {CLOCK_METADATA} record: {exc}") from exc
        topics: dict[str, Series] = {}
        for topic, rows in self.rows.items():
            rows.sort(key=lambda r: (r[0], r[1]))
            ns = np.array([r[0] for r in rows], dtype=np.int64)
            seq = np.array([r[1] for r in rows], dtype=np.int64)
            topics[topic] = Series(topic, clock.to_s(ns), [r[2] for r in rows], seq)
        return FlightLog(
            path=self.path,
            topics=topics,
            metadata=self.metadata,
            clock=clock,
            complete=complete,
            problem=problem,
            bad_chunks=self.bad_chunks,
            bad_messages=self.bad_messages,
        )

    def _records(self) -> Iterator[tuple[int, int, bytes] | str]:
        """(offset, opcode, body) of each whole record, then a string saying why it stopped."""
        data, n, pos = self.data, len(self.data), len(MAGIC)
        while True:
            if pos == n:
                yield f"ends at byte {n} without a footer (the recorder did not close the log)"
                return
            if pos + _RECORD_HEAD > n:
                yield f"truncated at byte {n}, inside the record header at byte {pos}"
                return
            opcode = data[pos]
            length = int.from_bytes(data[pos + 1 : pos + _RECORD_HEAD], "little")
            end = pos + _RECORD_HEAD + length
            if opcode not in _OPCODES:
                yield f"corrupt at byte {pos}: unknown record type 0x{opcode:02x}"
                return
            if end > n:
                yield (
                    f"truncated at byte {n}, inside a {_OPCODES[opcode]} record "
                    f"of {length} bytes at byte {pos}"
                )
                return
            yield pos, opcode, data[pos + _RECORD_HEAD : end]
            pos = end

    def _walk(self) -> tuple[bool, str]:
        """Read every whole record; (whether a footer was reached, why not)."""
        first = True
        for item in self._records():
            if isinstance(item, str):
                if first:
                    raise LogError(f"{self.path}: truncated beyond repair: {item}")
                return False, item
            offset, opcode, body = item
            if first and opcode != Opcode.HEADER:
                raise LogError(
                    f"{self.path}: not an MCAP flight log: its first record is "
                    f"{_OPCODES[opcode]}, not HEADER"
                )
            first = False
            if opcode == Opcode.FOOTER:
                return True, ""
            try:
                self._record(opcode, body)
            except _PARSE_ERRORS as exc:
                if opcode != Opcode.CHUNK:
                    return False, f"corrupt {_OPCODES[opcode]} record at byte {offset}: {exc}"
                self.bad_chunks += 1
        return False, "unreachable"  # pragma: no cover - _records always ends with a reason

    def _record(self, opcode: int, body: bytes) -> None:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.CHUNK:
            self._chunk(Chunk.read(stream))
        elif opcode == Opcode.CHANNEL:
            self._inner(Channel.read(stream))
        elif opcode == Opcode.MESSAGE:
            self._inner(Message.read(stream, len(body)))
        elif opcode == Opcode.METADATA:
            meta = Metadata.read(stream)
            self.metadata[meta.name] = dict(meta.metadata)

    def _chunk(self, chunk: Chunk) -> None:
        """The schemas, channels and messages of a chunk; raises on a bad checksum."""
        stream, size = get_chunk_data_stream(chunk, validate_crc=True)
        data = stream.read(size)
        records: list[Channel | tuple[int, int, int, bytes]] = []
        pos = 0
        while pos < size:
            opcode, length = _HEAD.unpack_from(data, pos)
            start, pos = pos + _RECORD_HEAD, pos + _RECORD_HEAD + length
            if pos > size:
                raise ValueError(f"a record overruns its chunk by {pos - size} bytes")
            if opcode == Opcode.MESSAGE:  # channel u16, sequence u32, log time u64, publish u64
                channel_id, sequence, log_time, _ = _MESSAGE.unpack_from(data, start)
                body = data[start + _MESSAGE.size : pos]
                records.append((channel_id, sequence, log_time, body))
            elif opcode == Opcode.CHANNEL:
                records.append(Channel.read(ReadDataStream(io.BytesIO(data[start:pos]))))
        for record in records:  # all or nothing: a chunk that fails to parse adds no message
            if isinstance(record, Channel):
                self._inner(record)
            else:
                self._message(*record)

    def _inner(self, record: object) -> None:
        if isinstance(record, Channel):
            self.channels[record.id] = record.topic
            self.rows.setdefault(record.topic, [])
        elif isinstance(record, Message):
            self._message(record.channel_id, record.sequence, record.log_time, record.data)

    def _message(self, channel_id: int, sequence: int, log_time: int, data: bytes) -> None:
        topic = self.channels.get(channel_id)
        try:
            obj = json.loads(data)
        except (UnicodeDecodeError, json.JSONDecodeError):
            obj = None
        if topic is None or not isinstance(obj, dict):
            self.bad_messages += 1
            return
        self.rows[topic].append((log_time, sequence, obj))
