"""The flight-log recorder: every datum the application sees, written as it flies, as MCAP.

One channel per topic (``uavdrop.log.topics``), JSON messages with a JSON schema per channel, so
Foxglove and PlotJuggler open the file. Each message's ``log_time`` is the loop-clock time [s] at
which it was recorded, mapped to nanoseconds by :class:`ClockMap` (stored in the file's
``uavdrop.clock`` metadata); its ``publish_time`` is the datum's own time ``t`` mapped the same
way. Non-finite numbers are written as ``null``.

Cost and durability. :meth:`FlightRecorder.record` runs on the caller's task: it converts the
datum with a per-type field list (a few µs for a snapshot) and appends it to the chunk in
progress. When the newest log time is ``flush_period_s`` past the last flush, the chunk is
compressed and written to the file, which is flushed to the kernel: a process killed with SIGKILL
then loses at most the messages of the last ``flush_period_s`` (the kernel keeps what was
written). A background thread ``os.fsync``-s the file every ``fsync_period_s`` wall seconds so a
power cut loses little more; it never touches the event loop. Writes go to the page cache and
do not wait for the disk. :meth:`FlightRecorder.close` writes the summary and the index.

:func:`record` is the one-line way to log from anywhere: it writes to the recorder that was
:meth:`~FlightRecorder.activate`-d, and does nothing when none is.
"""

from __future__ import annotations

import ast
import base64
import dataclasses
import enum
import inspect
import itertools
import json
import math
import os
import re
import textwrap
import threading
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import NoneType, UnionType
from typing import IO, Any, Literal

import numpy as np
import structlog
from mcap.writer import CompressionType, Writer

from uavdrop.log.topics import FRAMES

log = structlog.get_logger("uavdrop.log")

PROFILE = ""
"""MCAP profile: none (JSON messages carry no ROS semantics)"""
CLOCK_METADATA = "uavdrop.clock"
"""metadata record holding the :class:`ClockMap`"""
CONFIG_METADATA = "uavdrop.config"
"""metadata record holding the flight's configuration as JSON (key ``json``)"""
INFO_METADATA = "uavdrop.info"
"""metadata record with free-form facts about the flight (scenario, seed, ...)"""
_CHUNK_SIZE = 4 * 1024 * 1024
# Chunks are cut by the flush period, not by size; this bound only caps a burst (frames).

Compression = Literal["zstd", "lz4", "none"]
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


@dataclass(frozen=True)
class ClockMap:
    """Maps loop-clock seconds to MCAP nanoseconds: ``epoch_ns + (t - t_origin_s) * 1e9``.

    The default keeps the loop clock itself (nanoseconds of ``loop.time()``); a real flight may
    pass the wall-clock epoch of ``t_origin_s`` so that viewers show dates. Times before the
    epoch are clamped to 0 (MCAP times are unsigned).
    """

    t_origin_s: float = 0.0
    """loop time mapped to ``epoch_ns`` [s]"""
    epoch_ns: int = 0
    """MCAP time of ``t_origin_s`` [ns]"""

    def to_ns(self, t: float) -> int:
        """MCAP time [ns] of loop time ``t`` [s]; non-finite or early times give 0."""
        if not math.isfinite(t):
            return 0
        return max(0, self.epoch_ns + round((t - self.t_origin_s) * 1e9))

    def to_s(self, ns: int | np.ndarray[Any, Any]) -> Any:
        """Loop time [s] of MCAP time ``ns`` (an int or an integer array)."""
        return (np.asarray(ns, dtype=np.int64) - self.epoch_ns) / 1e9 + self.t_origin_s

    def as_metadata(self) -> dict[str, str]:
        """The ``uavdrop.clock`` metadata record."""
        return {"t_origin_s": repr(self.t_origin_s), "epoch_ns": str(self.epoch_ns)}

    @classmethod
    def from_metadata(cls, data: Mapping[str, str]) -> ClockMap:
        """Inverse of :meth:`as_metadata`; raises ValueError on a malformed record."""
        return cls(t_origin_s=float(data["t_origin_s"]), epoch_ns=int(data["epoch_ns"]))


# -- JSON conversion -------------------------------------------------------------------------


def _array(a: np.ndarray[Any, Any]) -> Any:
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        out = a.astype(object)
        out[~np.isfinite(a)] = None
        return out.tolist()
    return a.tolist()


def to_json_value(value: Any) -> Any:
    """``value`` as plain JSON types: arrays as nested lists, enums as their values, dataclasses
    as objects, non-finite numbers as None. Raises TypeError for anything else."""
    kind = type(value)
    if kind is float:
        return value if math.isfinite(value) else None
    if kind is np.ndarray:
        return _array(value)
    if value is None or kind is bool or kind is int or kind is str:
        return value
    if kind is tuple or kind is list:
        return [to_json_value(v) for v in value]
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.integer | np.bool_):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_json_object(value)
    if isinstance(value, Mapping):
        return {str(k): to_json_value(v) for k, v in value.items()}
    raise TypeError(f"cannot write a {kind.__name__} to the flight log: {value!r:.80}")


_FIELDS: dict[type, tuple[str, ...]] = {}


def _field_names(datum: object) -> tuple[str, ...]:
    kind = type(datum)
    names = _FIELDS.get(kind)
    if names is None:
        if not dataclasses.is_dataclass(datum):
            raise TypeError(f"cannot write a {kind.__name__} to the flight log: not a dataclass")
        names = tuple(f.name for f in dataclasses.fields(datum))
        _FIELDS[kind] = names
    return names


def to_json_object(datum: object) -> dict[str, Any]:
    """A dataclass instance (or a mapping) as a JSON object, its fields converted."""
    if isinstance(datum, Mapping):
        return {str(k): to_json_value(v) for k, v in datum.items()}
    return {name: to_json_value(getattr(datum, name)) for name in _field_names(datum)}


def _finite_or_none(value: Any) -> Any:
    return None if type(value) is float and not math.isfinite(value) else value


def _shallow(datum: object) -> Any:
    """The fields of a dataclass as a dict of their raw values, non-finite float fields as None
    (json's ``default`` converts the rest); mappings pass through."""
    if isinstance(datum, Mapping):
        return datum
    return {name: _finite_or_none(getattr(datum, name)) for name in _field_names(datum)}


def _default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, enum.Enum):
        return value.value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _shallow(value)
    raise TypeError(f"cannot write a {type(value).__name__} to the flight log: {value!r:.80}")


_ENCODER = json.JSONEncoder(separators=(",", ":"), default=_default)
# A JSON string literal, or one of the non-JSON tokens Python writes for non-finite floats.
_NON_FINITE = re.compile(r'"(?:[^"\\]|\\.)*"|-?Infinity|NaN')


def _null(match: re.Match[str]) -> str:
    token = match.group()
    return token if token[0] == '"' else "null"


def encode(datum: object) -> bytes:
    """The JSON message of ``datum`` (a dataclass or a mapping; UTF-8, compact).

    The C encoder converts the fields (arrays through ``tolist``); the NaN and Infinity it
    writes for non-finite numbers, which JSON lacks, are then replaced by null outside strings.
    """
    text = _ENCODER.encode(_shallow(datum))
    if "NaN" in text or "Infinity" in text:
        text = _NON_FINITE.sub(_null, text)
    return text.encode()


# -- JSON schemas ----------------------------------------------------------------------------

_NUMBER = {"type": ["number", "null"]}


def _attribute_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings (a string right under a field) of a class, by field name."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for node, after in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _type_schema(tp: Any) -> dict[str, Any]:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (UnionType, typing.Union):
        options = [_type_schema(a) for a in args if a is not NoneType]
        schema: dict[str, Any] = options[0] if len(options) == 1 else {"anyOf": options}
        return {"anyOf": [schema, {"type": "null"}]}
    if tp is float:
        return dict(_NUMBER)
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer"}
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return {"type": "string", "enum": [m.value for m in tp]}
    if tp is str:
        return {"type": "string"}
    if origin is tuple:
        items = [_type_schema(a) for a in args if a is not Ellipsis]
        if Ellipsis in args:
            return {"type": "array", "items": items[0]}
        return {"type": "array", "prefixItems": items, "minItems": len(items)}
    if tp is np.ndarray or origin is np.ndarray:
        return {"type": "array", "description": "numbers, nested by the array's shape"}
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return json_schema(tp)
    return {}


def json_schema(cls: type) -> dict[str, Any]:
    """The JSON schema of a dataclass's messages, with each field's doc as its description."""
    hints = typing.get_type_hints(cls)
    docs = _attribute_docs(cls)
    properties: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        prop = _type_schema(hints.get(f.name, Any))
        if f.name in docs:
            prop["description"] = docs[f.name]
        properties[f.name] = prop
    schema: dict[str, Any] = {"title": cls.__name__, "type": "object", "properties": properties}
    if cls.__doc__:
        schema["description"] = " ".join(cls.__doc__.split())
    return schema


COMPRESSED_IMAGE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}
"""Foxglove's CompressedImage schema (JSON encoding), which its Image panel displays"""


# -- the recorder ----------------------------------------------------------------------------


@dataclass
class RecorderStats:
    """What a recorder has done so far."""

    messages: int = 0
    """messages recorded"""
    flushes: int = 0
    """chunks written to the file"""
    fsyncs: int = 0
    """os.fsync calls made by the background thread"""
    dropped: int = 0
    """messages refused because the recorder was closed or had failed"""


class _Channel(typing.NamedTuple):
    id: int
    kind: type | None


class FlightRecorder:
    """Writes one flight's MCAP log at ``path``; call :meth:`record`, then :meth:`close`.

    ``flush_period_s``: longest log-time span kept in memory (what a SIGKILL can lose) [s];
    ``fsync_period_s``: wall-clock period of ``os.fsync`` by a background thread, 0 for never
    [s]; ``metadata``: extra records ``{name: {key: value}}``; ``config``: the flight's
    configuration, stored as JSON for replay. A failure to write (a full disk) is logged once,
    after which the recorder drops messages (counted) and the flight goes on.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        flush_period_s: float = 0.05,
        fsync_period_s: float = 1.0,
        compression: Compression = "zstd",
        clock: ClockMap | None = None,
        config: object | None = None,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
    ) -> None:
        if not (math.isfinite(flush_period_s) and flush_period_s > 0):
            raise ValueError(f"flush_period_s = {flush_period_s!r}: must be a positive time [s]")
        if not (math.isfinite(fsync_period_s) and fsync_period_s >= 0):
            raise ValueError(f"fsync_period_s = {fsync_period_s!r}: must be >= 0 [s] (0: never)")
        if compression not in _COMPRESSION:
            raise ValueError(f"compression = {compression!r}: use one of {', '.join(_COMPRESSION)}")
        self.path = Path(path)
        self.clock = clock or ClockMap()
        self.stats = RecorderStats()
        self._period_ns = round(flush_period_s * 1e9)
        self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self._writer = Writer(
            self._stream, chunk_size=_CHUNK_SIZE, compression=_COMPRESSION[compression]
        )
        self._channels: dict[str, _Channel] = {}
        self._sequence = 0
        self._pending = 0
        self._last_flush_ns: int | None = None
        self._newest_ns = 0
        self._closed = False
        self._failed = False
        self._lock = threading.Lock()
        self._writer.start(profile=PROFILE, library="uavdrop")
        self._writer.add_metadata(CLOCK_METADATA, self.clock.as_metadata())
        if config is not None:
            self._writer.add_metadata(
                CONFIG_METADATA, {"json": json.dumps(to_json_value(config), allow_nan=False)}
            )
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._stream.flush()
        self._stop = threading.Event()
        self._fsync_thread: threading.Thread | None = None
        if fsync_period_s > 0:
            self._fsync_thread = threading.Thread(
                target=self._fsync_loop, args=(fsync_period_s,), name="log-fsync", daemon=True
            )
            self._fsync_thread.start()

    # -- recording -------------------------------------------------------------------------

    def record(self, topic: str, t: float, datum: object) -> None:
        """Log ``datum`` (a dataclass snapshot or a mapping) on ``topic`` at loop time ``t`` [s].

        The datum's own ``t`` attribute (or key), when it has one, becomes the publish time.
        The first message on a topic creates its channel, with the schema of the datum's type.
        """
        if self._closed or self._failed:
            self.stats.dropped += 1
            return
        data = encode(datum)
        own_t = datum.get("t") if isinstance(datum, Mapping) else getattr(datum, "t", None)
        kind = None if isinstance(datum, Mapping) else type(datum)
        self._write(topic, t, own_t, data, kind=kind)

    def record_frame(
        self, t: float, t_capture: float, jpeg: bytes, frame_id: str = "camera"
    ) -> None:
        """Log a JPEG camera frame captured at ``t_capture`` [s] on /frames (CompressedImage)."""
        if self._closed or self._failed:
            self.stats.dropped += 1
            return
        ns = self.clock.to_ns(t_capture)
        message = {
            "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
            "frame_id": frame_id,
            "format": "jpeg",
            "data": base64.b64encode(jpeg).decode("ascii"),
        }
        data = json.dumps(message).encode()
        self._write(FRAMES, t, t_capture, data, schema=COMPRESSED_IMAGE_SCHEMA)

    def _write(
        self,
        topic: str,
        t: float,
        own_t: object,
        data: bytes,
        *,
        kind: type | None = None,
        schema: dict[str, Any] | None = None,
    ) -> None:
        log_ns = self.clock.to_ns(t)
        publish_ns = self.clock.to_ns(own_t) if isinstance(own_t, float | int) else log_ns
        with self._lock:
            channel = self._channels.get(topic) or self._open_channel(topic, kind, schema)
            self._sequence = (self._sequence + 1) & 0xFFFFFFFF  # MCAP sequences are u32
            self._writer.add_message(
                channel_id=channel.id,
                log_time=log_ns,
                data=data,
                publish_time=publish_ns,
                sequence=self._sequence,
            )
            self.stats.messages += 1
            self._pending += 1
            self._newest_ns = max(self._newest_ns, log_ns)
            if self._last_flush_ns is None:
                self._last_flush_ns = log_ns
            elif log_ns - self._last_flush_ns >= self._period_ns:
                self._flush_locked()

    def _open_channel(
        self, topic: str, kind: type | None, schema: dict[str, Any] | None
    ) -> _Channel:
        if schema is None:
            schema = json_schema(kind) if kind is not None else {"type": "object"}
        name = str(schema.get("title", topic.strip("/").replace("/", ".")))
        schema_id = self._writer.register_schema(
            name=name, encoding="jsonschema", data=json.dumps(schema).encode()
        )
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=schema_id
        )
        channel = _Channel(channel_id, kind)
        self._channels[topic] = channel
        return channel

    def tick(self, t: float) -> None:
        """Flush if messages have waited ``flush_period_s`` by loop time ``t`` [s] (for quiet
        spells: a caller that records regularly needs no ticks)."""
        with self._lock:
            if (
                self._pending
                and self._last_flush_ns is not None
                and self.clock.to_ns(t) - self._last_flush_ns >= self._period_ns
            ):
                self._flush_locked()

    def flush(self) -> None:
        """Write the chunk in progress to the file now."""
        with self._lock:
            if self._pending:
                self._flush_locked()

    def _flush_locked(self) -> None:
        if self._closed or self._failed:
            return
        try:
            self._writer.flush()  # type: ignore[no-untyped-call]
        except OSError as exc:
            self._fail(exc)
            return
        self._pending = 0
        self._last_flush_ns = self._newest_ns
        self.stats.flushes += 1

    def _fail(self, exc: OSError) -> None:
        self._failed = True
        log.error("flight log write failed; recording stops", path=str(self.path), error=str(exc))

    def _fsync_loop(self, period_s: float) -> None:
        fd = self._stream.fileno()
        synced = -1
        while not self._stop.wait(period_s):
            flushes = self.stats.flushes
            if flushes != synced:
                try:
                    os.fsync(fd)
                except OSError as exc:
                    log.warning("flight log fsync failed", path=str(self.path), error=str(exc))
                    return
                synced = flushes
                self.stats.fsyncs += 1

    # -- life cycle ------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._closed

    def activate(self) -> FlightRecorder:
        """Make this the recorder :func:`record` writes to (until it closes); returns self."""
        global _active
        _active = self
        return self

    def close(self) -> None:
        """Write the last chunk, the summary and the index, fsync and close the file."""
        global _active
        if _active is self:
            _active = None
        if self._closed:
            return
        self._stop.set()
        if self._fsync_thread is not None:
            self._fsync_thread.join()
        with self._lock:
            try:
                if not self._failed:
                    self._writer.finish()  # type: ignore[no-untyped-call]
                    self._stream.flush()
                    os.fsync(self._stream.fileno())
            except OSError as exc:
                self._fail(exc)
            finally:
                self._closed = True
                self._stream.close()

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


_active: FlightRecorder | None = None


def active_recorder() -> FlightRecorder | None:
    """The activated recorder, None when nothing is being recorded."""
    return _active


def record(topic: str, t: float, datum: object) -> None:
    """Log ``datum`` on ``topic`` at loop time ``t`` [s] to the active recorder, if any."""
    if _active is not None:
        _active.record(topic, t, datum)
