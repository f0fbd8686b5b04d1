"""The session archive: one MCAP file per ground session.

Every raw TM and TC packet, decoded parameters, command verification stages, events, alarms,
procedure steps and truth go into one MCAP file per session, written by one thread.

File layout
-----------
``<archive dir>/session-YYYYmmddTHHMMSSZ-<pid>[-<n>][-<session name>].mcap``. The stamp is the
ground (UTC) time the writer was created. ``-<n>`` separates two sessions started in the same second
by the same process. The default directory is :func:`default_archive_dir`
(``~/.local/share/groundops/archive`` on Linux).

* Chunks of at most 64 KiB (uncompressed), compressed with zstd, with CRCs and full indexes.
* Message ``log_time`` is integer nanoseconds since the Unix epoch (ground time), as the mcap writer
  docstring says. ``publish_time`` defaults to ``log_time``. Callers can put the onboard time there.
* JSON channels use schema encoding ``jsonschema`` and message encoding ``json``. Each schema name
  is registered once, and each topic gets one channel. The schema comes from the first write that
  names it. Foxglove schema names (:data:`POSE_IN_FRAME_SCHEMA`, :data:`FRAME_TRANSFORM_SCHEMA`,
  :data:`LOG_SCHEMA`) are built in, so the file opens in Foxglove.
* Raw packets sit on their own channels with message encoding ``ccsds-space-packet`` and no schema
  (schema id 0), which the MCAP spec allows for custom encodings.
* The first record after the header is a ``groundops.session`` metadata record: session name, start
  time (ns) and pid. :func:`session_files` sorts by it.

Crash safety
------------
mcap's ``Writer`` closes a chunk only when the chunk is full. The writer thread therefore calls
``Writer.flush()`` (public in mcap 1.6; wrapped in :func:`_end_chunk_and_flush`). That call closes
the open chunk and pushes the bytes to the OS at most ``max_latency_s`` (default 0.5 s) after the
oldest unflushed message reached the writer. The OS page cache survives a SIGKILL. A killed server
therefore loses only the messages it received in about its last ``max_latency_s``, plus whatever was
still queued. The writer holds an advisory ``flock`` on its file, so :func:`check` can tell a file
that is still being written from one whose writer died.

Reading and recovery
--------------------
:func:`iter_messages` reads finished files through their chunk indexes. It reads a file that is
still being written, or a truncated one, by walking the records up to the last complete chunk. Reads
are incremental and cached, so polling the live file is cheap. :func:`check` validates a file in the
spirit of ``mcap doctor``. With ``recover=True`` it writes a complete copy holding every readable
message to ``<stem>.recovered.mcap`` next to the original, and never modifies the original. To
recover in place, pass ``out=path``: the copy is written to a temporary file and then atomically
renamed over the original. :func:`session_files` lists ``X.recovered.mcap`` instead of ``X.mcap``
when both exist. :func:`recover_unfinished` recovers every dead, unfinished file in a directory, for
use at server start.

Suggested topics (the server owns the final list): ``/tm/raw`` and ``/tc/raw`` (raw packets),
``/parameters/<name>``, ``/commands``, ``/events``, ``/alarms``, ``/procedures``, ``/truth/pose``
(``foxglove.PoseInFrame``), ``/tf`` (``foxglove.FrameTransform``) and ``/log`` (``foxglove.Log``).
"""

from __future__ import annotations

import atexit
import dataclasses
import itertools
import json
import logging
import math
import os
import platform
import re
import struct
import sys
import tempfile
import threading
import time
import zlib
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from enum import IntEnum
from heapq import heappop, heappush, merge
from io import BytesIO
from pathlib import Path
from typing import IO, Any, TextIO

import lz4.frame
import platformdirs
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Channel,
    ChunkIndex,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

from ._osthread import name_this_thread

try:  # advisory file locks tell a live file from a dead one; absent on Windows
    import fcntl
except ImportError:  # pragma: no cover - exercised only on Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "ArchiveCorruptError",
    "ArchiveError",
    "ArchiveMessage",
    "ArchiveReport",
    "ArchiveStats",
    "ArchiveWriter",
    "DEFAULT_CHUNK_SIZE",
    "FOXGLOVE_SCHEMAS",
    "FRAME_TRANSFORM_SCHEMA",
    "LOG_SCHEMA",
    "LogLevel",
    "POSE_IN_FRAME_SCHEMA",
    "RAW_PACKET_ENCODING",
    "TopicSummary",
    "bench_archive",
    "bench_archive_figures",
    "check",
    "default_archive_dir",
    "foxglove_time",
    "frame_transform",
    "iter_messages",
    "log_entry",
    "pose_in_frame",
    "recover_unfinished",
    "run_check",
    "session_files",
]

_log = logging.getLogger(__name__)

DEFAULT_CHUNK_SIZE = 64 * 1024
"""Uncompressed chunk size bound [bytes]."""

RAW_PACKET_ENCODING = "ccsds-space-packet"
"""Message encoding of raw CCSDS space-packet channels (custom encoding, no schema)."""

_MAGIC = b"\x89MCAP0\r\n"
_REC_HDR = struct.Struct("<BQ")  # opcode u8, record length u64
_MSG_HDR = struct.Struct("<HIQQ")  # channel id u16, sequence u32, log time u64, publish time u64
_CHUNK_HDR = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_U64 = struct.Struct("<Q")
_MAX_TIME_NS = 2**64 - 1
_MAX_CHUNK_BYTES = 1 << 30  # refuse to inflate an implausible (damaged) chunk size
_SESSION_METADATA = "groundops.session"
_RECOVERY_METADATA = "groundops.recovery"
_RECOVERED_SUFFIX = ".recovered.mcap"
_SESSION_RE = re.compile(r"^session-(\d{8}T\d{6}Z)-")

if not callable(getattr(Writer, "flush", None)):  # pragma: no cover - guarded by pyproject pin
    raise ImportError(
        "groundops.archive needs mcap>=1.6 (Writer.flush); run: pip install 'mcap>=1.6,<2'"
    )


# --------------------------------------------------------------------------------------------
# Foxglove JSON schemas and message builders
# --------------------------------------------------------------------------------------------


def _time_schema(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "required": ["sec", "nsec"],
        "description": description,
    }


def _vector3_schema(description: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Vector3",
        "description": description,
        "type": "object",
        "properties": {
            axis: {"type": "number", "description": f"{axis} coordinate length"} for axis in "xyz"
        },
        "required": ["x", "y", "z"],
    }


def _quaternion_schema(description: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Quaternion",
        "description": description,
        "type": "object",
        "properties": {c: {"type": "number", "description": f"{c} value"} for c in "xyzw"},
        "required": ["x", "y", "z", "w"],
    }


POSE_IN_FRAME_SCHEMA: dict[str, Any] = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Timestamp of pose"),
        "frame_id": {
            "type": "string",
            "description": "Frame of reference for pose position and orientation",
        },
        "pose": {
            "title": "foxglove.Pose",
            "description": "Pose in 3D space",
            "type": "object",
            "properties": {
                "position": _vector3_schema("Point denoting position in 3D space"),
                "orientation": _quaternion_schema("Quaternion denoting orientation in 3D space"),
            },
            "required": ["position", "orientation"],
        },
    },
    "required": ["timestamp", "frame_id", "pose"],
}
"""JSON schema ``foxglove.PoseInFrame`` (fields as in foxglove-sdk ``schemas/jsonschema``)."""

FRAME_TRANSFORM_SCHEMA: dict[str, Any] = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Timestamp of transform"),
        "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
        "child_frame_id": {"type": "string", "description": "Name of the child frame"},
        "translation": _vector3_schema(
            "Translation component of the transform, representing the position of the child "
            "frame's origin in the parent frame."
        ),
        "rotation": _quaternion_schema(
            "Rotation component of the transform, representing the orientation of the child "
            "frame in the parent frame"
        ),
    },
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}
"""JSON schema ``foxglove.FrameTransform``: relates the ``frame_id`` of poses in a 3D panel."""


class LogLevel(IntEnum):
    """Foxglove ``foxglove.LogLevel`` values."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Timestamp of log message"),
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {
                    "title": lvl.name,
                    "const": int(lvl),
                    "description": f"{lvl.name.title()} log level",
                }
                for lvl in LogLevel
            ],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}
"""JSON schema ``foxglove.Log``; levels 1 debug, 2 info, 3 warning, 4 error, 5 fatal."""

FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    s["title"]: s for s in (POSE_IN_FRAME_SCHEMA, FRAME_TRANSFORM_SCHEMA, LOG_SCHEMA)
}
"""Built-in schemas by name; used when a write names one of them without passing a schema."""


def foxglove_time(t_ns: int) -> dict[str, int]:
    """Split an integer time into Foxglove's ``{"sec", "nsec"}``.

    Args:
        t_ns: time [ns since the Unix epoch], >= 0.

    Returns:
        ``{"sec": t_ns // 10**9, "nsec": t_ns % 10**9}``.
    """
    t_ns = int(t_ns)
    if t_ns < 0:
        raise ValueError(f"time {t_ns} ns is before the Unix epoch; Foxglove times are unsigned")
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _xyz(r_xyz: Sequence[float]) -> dict[str, float]:
    if len(r_xyz) != 3:
        raise ValueError(f"expected a 3-vector (x, y, z), got {len(r_xyz)} values")
    return {"x": float(r_xyz[0]), "y": float(r_xyz[1]), "z": float(r_xyz[2])}


def _quat_xyzw(q_wxyz: Sequence[float]) -> dict[str, float]:
    # Internally quaternions are w-first (viser wxyz); Foxglove names the fields x, y, z, w.
    if len(q_wxyz) != 4:
        raise ValueError(f"expected a w-first quaternion (w, x, y, z), got {len(q_wxyz)} values")
    w, x, y, z = (float(c) for c in q_wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def pose_in_frame(
    q_wxyz: Sequence[float], r_xyz: Sequence[float], t_ns: int, frame_id: str
) -> dict[str, Any]:
    """Build a ``foxglove.PoseInFrame`` message.

    Args:
        q_wxyz: shape (4,), w first. The attitude of the body in ``frame_id``: it rotates body-axis
            vectors into ``frame_id`` axes (viser's ``wxyz`` meaning). Used as given, not
            normalised.
        r_xyz: shape (3,), position of the body origin in ``frame_id`` [m].
        t_ns: time of the pose [ns since the Unix epoch].
        frame_id: name of the reference frame, e.g. ``"moon_me"``.

    Returns:
        A dict matching :data:`POSE_IN_FRAME_SCHEMA`, with the quaternion as x, y, z, w.
    """
    return {
        "timestamp": foxglove_time(t_ns),
        "frame_id": str(frame_id),
        "pose": {"position": _xyz(r_xyz), "orientation": _quat_xyzw(q_wxyz)},
    }


def frame_transform(
    q_wxyz: Sequence[float],
    r_xyz: Sequence[float],
    t_ns: int,
    parent_frame_id: str,
    child_frame_id: str,
) -> dict[str, Any]:
    """Build a ``foxglove.FrameTransform`` message (child frame placed in the parent frame).

    Args:
        q_wxyz: shape (4,), w first, rotating child-axis vectors into parent axes.
        r_xyz: shape (3,), position of the child origin in the parent frame [m].
        t_ns: time [ns since the Unix epoch].
        parent_frame_id: e.g. ``"moon_me"``.
        child_frame_id: e.g. ``"lander_body"``.

    Returns:
        A dict matching :data:`FRAME_TRANSFORM_SCHEMA`.
    """
    return {
        "timestamp": foxglove_time(t_ns),
        "parent_frame_id": str(parent_frame_id),
        "child_frame_id": str(child_frame_id),
        "translation": _xyz(r_xyz),
        "rotation": _quat_xyzw(q_wxyz),
    }


def log_entry(
    t_ns: int, level: int, message: str, name: str, *, file: str = "", line: int = 0
) -> dict[str, Any]:
    """Build a ``foxglove.Log`` message.

    Args:
        t_ns: time [ns since the Unix epoch].
        level: :class:`LogLevel` value, 1 debug, 2 info, 3 warning, 4 error, 5 fatal (0 unknown).
        message: the text.
        name: process or node name, e.g. ``"groundops.alarms"``.
        file: source file name, if any.
        line: line number in ``file`` (>= 0).

    Returns:
        A dict matching :data:`LOG_SCHEMA`.
    """
    lvl = int(level)
    if lvl not in LogLevel._value2member_map_:
        raise ValueError(
            f"log level {level!r} is not a foxglove.LogLevel; use 0..5 (1 debug .. 5 fatal)"
        )
    if int(line) < 0:
        raise ValueError(f"line {line} must be >= 0")
    return {
        "timestamp": foxglove_time(t_ns),
        "level": lvl,
        "message": str(message),
        "name": str(name),
        "file": str(file),
        "line": int(line),
    }


# --------------------------------------------------------------------------------------------
# Public data types
# --------------------------------------------------------------------------------------------


class ArchiveError(Exception):
    """An archive file or directory cannot be used; the message says what to do."""


class ArchiveCorruptError(ArchiveError):
    """A chunk of an archive file cannot be read (CRC mismatch, bad compression, bad framing)."""


@dataclass(frozen=True, slots=True)
class ArchiveMessage:
    """One archived message.

    Attributes:
        topic: channel topic, e.g. ``"/tm/raw"``.
        log_time_ns: ground receive time [ns since the Unix epoch].
        publish_time_ns: time given by the producer [ns] (defaults to ``log_time_ns``).
        schema_name: schema name, e.g. ``"foxglove.PoseInFrame"``; ``""`` for raw packets.
        encoding: message encoding, ``"json"`` or ``"ccsds-space-packet"``.
        data: the message bytes as stored.
        sequence: per-channel counter assigned by the writer.
    """

    topic: str
    log_time_ns: int
    publish_time_ns: int
    schema_name: str
    encoding: str
    data: bytes
    sequence: int = 0

    def json(self) -> Any:
        """Decode a JSON message.

        Returns:
            The decoded object (a dict for every groundops channel).
        """
        if self.encoding != MessageEncoding.JSON:
            raise ValueError(
                f"message on {self.topic} has encoding {self.encoding!r}, not JSON; "
                "read .data instead"
            )
        return json.loads(self.data)


@dataclass(frozen=True, slots=True)
class ArchiveStats:
    """A snapshot of an :class:`ArchiveWriter`.

    Attributes:
        path: the file being written.
        enqueued: messages accepted by ``write_*``.
        written: messages handed to the MCAP writer.
        flushed: messages known to be in the OS file (survive a SIGKILL).
        dropped: messages refused after ``stop()`` or after a write error.
        queue_depth: messages waiting for the writer thread (approximate).
        flushes: time- or request-driven chunk flushes so far.
        bytes_written: file size after the last flush [bytes].
        running: the writer thread is alive.
        error: the write error that stopped archiving, or None.
    """

    path: Path
    enqueued: int
    written: int
    flushed: int
    dropped: int
    queue_depth: int
    flushes: int
    bytes_written: int
    running: bool
    error: str | None


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------


def default_archive_dir() -> Path:
    """The default archive directory: the platform user data dir / ``groundops`` / ``archive``.

    Returns:
        e.g. ``~/.local/share/groundops/archive`` on Linux (not created here).
    """
    return Path(platformdirs.user_data_dir("groundops", appauthor=False)) / "archive"


def _end_chunk_and_flush(writer: Writer, stream: IO[bytes]) -> None:
    """Close the open chunk (if it holds messages) and push every written byte to the OS.

    The one place that relies on the mcap library for this. ``Writer.flush()`` is public in
    mcap 1.6: it finalises the chunk in progress, writes buffered records and flushes the stream.
    We flush the stream again in case a future version stops doing so.
    """
    writer.flush()
    stream.flush()


_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, times


class _FastMessageWriter(Writer):
    """mcap's :class:`~mcap.writer.Writer` with a cheaper ``add_message`` (the writer thread's
    per-message cost: two messages per housekeeping packet, 4,000 a second under load).

    mcap builds a ``Message`` object and writes its fields one ``struct.pack`` and one buffer
    write at a time; this writes the same record with one ``pack``, and keeps the same
    statistics, chunk message index and chunk-size check, so the file is byte-identical (a test
    compares whole files). It reaches into the writer's private state (name-mangled attributes,
    mcap 1.6); when that is not there it is mcap's own ``add_message``.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        cb = getattr(self, "_Writer__chunk_builder", None)
        self._fast = (cb is not None and hasattr(self, "_Writer__statistics")
                      and hasattr(self, "_Writer__chunk_size")
                      and callable(getattr(self, "_Writer__finalize_chunk", None))
                      and hasattr(cb, "message_indices") and hasattr(cb, "record_writer")
                      and isinstance(getattr(cb.record_writer, "_buffer", None), BytesIO))

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """As ``Writer.add_message`` (same bytes, same summary)."""
        if not self._fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        st = self._Writer__statistics  # type: ignore[attr-defined]
        if st.message_count == 0:
            st.message_start_time = log_time
        else:
            st.message_start_time = min(log_time, st.message_start_time)
        st.message_end_time = max(log_time, st.message_end_time)
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if cb.num_messages == 0:
            cb.message_start_time = log_time
        else:
            cb.message_start_time = min(cb.message_start_time, log_time)
        cb.message_end_time = max(cb.message_end_time, log_time)
        index = cb.message_indices.get(channel_id)
        if not index:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id,
                                                                  records=[])
        buf = cb.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(_MESSAGE_RECORD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence,
                                       log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._Writer__chunk_size:  # type: ignore[attr-defined]
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]


def _json_default(obj: Any) -> Any:
    # numpy scalars and arrays (and anything else with .tolist()) become plain JSON values.
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable; convert it to "
                    "a number, string, list or dict before archiving")


# One encoder for every message (archived objects are trees: no circular check, which is a
# third of the encoding time of a housekeeping packet's parameters).
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_json_default,
                         check_circular=False)


def _dumps_json(obj: Any) -> bytes:
    try:
        return _JSON.encode(obj).encode()
    except ValueError:
        # Strict JSON has no NaN/Infinity (Foxglove would reject the message): store null instead.
        return _JSON.encode(_finite(obj)).encode()


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    tolist = getattr(obj, "tolist", None)
    if callable(tolist) and not isinstance(obj, (str, bytes)):
        return _finite(tolist())
    return obj


def _safe_name(name: str) -> str:
    cleaned = re.sub(r"[^A-Za-z0-9_.-]+", "_", name.strip()).strip("._-")[:64]
    if not cleaned:
        raise ValueError(
            f"session name {name!r} has no usable characters; use letters, digits, '_', '-'"
        )
    return cleaned


def _check_time(t_ns: int, what: str) -> int:
    t = int(t_ns)
    if not 0 <= t <= _MAX_TIME_NS:
        raise ValueError(f"{what} {t_ns!r} ns is outside 0..2**64-1; pass ns since the Unix epoch")
    return t


_STOP = object()


#: While messages flow, the writer thread collects them this often [s] instead of waking for
#: each one: a wake-up per message costs the producing thread (often the TM ingest thread) a
#: futex call and a GIL hand-over, several times the cost of queueing the message.
_BATCH_PERIOD_S = 0.02


class _Mailbox:
    """Producers -> writer thread hand-over (FIFO) that wakes the writer only when it is idle.

    A busy writer polls every :data:`_BATCH_PERIOD_S`; an idle one (nothing to write, nothing
    unflushed) sleeps until the next :meth:`put`. ``urgent`` puts (flush, stop) always wake it.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list[Any] = []
        self._wake = threading.Event()
        self._idle = False

    def put(self, item: Any, *, urgent: bool = False) -> None:
        with self._lock:
            self._items.append(item)
            wake = urgent or self._idle
            self._idle = False
        if wake:
            self._wake.set()

    def put_back(self, items: list[Any]) -> None:
        """Return ``items`` to the front (they were taken but not handled)."""
        if items:
            with self._lock:
                self._items[:0] = items

    def take(self) -> list[Any]:
        """Everything queued, oldest first (may be empty)."""
        with self._lock:
            items, self._items = self._items, []
        return items

    def wait(self, timeout: float | None) -> None:
        """Writer: wait up to ``timeout`` [s]; None waits until the next put (idle)."""
        if timeout is None:
            with self._lock:
                if self._items:
                    return
                self._idle = True
        self._wake.wait(timeout)
        self._wake.clear()

    def qsize(self) -> int:
        return len(self._items)


@dataclass(slots=True)
class _FlushRequest:
    done: threading.Event = field(default_factory=threading.Event)


class ArchiveWriter:
    """Writes one session's MCAP file from a single background thread.

    ``write_json`` and ``write_raw`` may be called from any thread (zenoh callbacks, the asyncio
    loop). They serialise, put the message on an unbounded queue and return: they never block on
    disk and never drop a message while the writer runs. Only the writer thread touches the mcap
    ``Writer``. Chunks close when they reach ``chunk_size`` or ``max_latency_s`` after their oldest
    unflushed message, whichever comes first, so a SIGKILL loses at most about ``max_latency_s`` of
    data.

    Example::

        with ArchiveWriter(default_archive_dir()) as archive:
            archive.write_raw("/tm/raw", packet_bytes, time.time_ns())
            archive.write_json("/truth/pose", pose_in_frame(q_BM, r_BM_M, t_ns, "moon_me"),
                               time.time_ns(), schema_name="foxglove.PoseInFrame")

    Args:
        directory: archive directory; created if missing.
        session_name: optional label appended to the file name and stored in the file.
        chunk_size: uncompressed chunk size bound [bytes].
        max_latency_s: longest time a received message stays only in memory [s].
        library: MCAP header ``library`` string.
        fsync_interval_s: also ``os.fsync`` the file at most this often [s] (power-loss safety);
            None never fsyncs before ``stop()``.

    Attributes:
        path: the session file.
    """

    def __init__(
        self,
        directory: Path,
        *,
        session_name: str | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        max_latency_s: float = 0.5,
        library: str = "groundops",
        fsync_interval_s: float | None = 5.0,
    ) -> None:
        if chunk_size <= 0:
            raise ValueError(f"chunk_size {chunk_size} must be > 0 bytes (64 KiB is the default)")
        if not max_latency_s > 0:
            raise ValueError(f"max_latency_s {max_latency_s} must be > 0 s (0.5 s is the default)")
        directory = Path(directory).expanduser()
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ArchiveError(
                f"cannot create archive directory {directory}: {exc.strerror}. "
                "Pass a writable directory with --archive DIR."
            ) from exc
        self._chunk_size = int(chunk_size)
        self._max_latency_s = float(max_latency_s)
        self._fsync_interval_s = fsync_interval_s
        started = datetime.now(timezone.utc)
        self._start_ns = time.time_ns()
        self.path, self._file = self._create_file(directory, started, session_name)
        self._lock_file()
        self._mcap = _FastMessageWriter(
            self._file,
            chunk_size=self._chunk_size,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
        )
        self._mcap.start(profile="", library=library)
        self._mcap.add_metadata(
            _SESSION_METADATA,
            {
                "session_name": session_name or "",
                "start_ns": str(self._start_ns),
                "start_utc": started.isoformat(timespec="milliseconds").replace("+00:00", "Z"),
                "pid": str(os.getpid()),
                "library": library,
            },
        )
        # Header and session metadata reach the OS at once, so even an empty session is a valid
        # (recoverable) MCAP prefix.
        _end_chunk_and_flush(self._mcap, self._file)
        self._queue = _Mailbox()
        self._count_lock = threading.Lock()  # producers on many threads: += is not atomic
        self._n_enqueued = 0
        self._n_dropped = 0
        self._written = 0
        self._flushed = 0
        self._flushes = 0
        self._bytes = self._file.tell()
        self._error: str | None = None
        self._closed = False
        self._finished = False
        self._warned_closed = False
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[tuple[str, str, str], int] = {}
        self._topic_schema: dict[str, str] = {}
        self._sequence: dict[int, int] = {}
        self._last_fsync = time.monotonic()
        self._thread: threading.Thread | None = None
        self._stop_lock = threading.Lock()

    # -- file creation -----------------------------------------------------------------------

    @staticmethod
    def _create_file(
        directory: Path, started: datetime, session_name: str | None
    ) -> tuple[Path, IO[bytes]]:
        stamp = started.strftime("%Y%m%dT%H%M%SZ")
        label = "" if session_name is None else "-" + _safe_name(session_name)
        pid = os.getpid()
        for n in range(1, 1000):
            serial = "" if n == 1 else f"-{n}"
            path = directory / f"session-{stamp}-{pid}{serial}{label}.mcap"
            try:
                return path, open(path, "xb")  # exclusive create: never append to another session
            except FileExistsError:
                continue
            except OSError as exc:
                raise ArchiveError(
                    f"cannot create archive file {path}: {exc.strerror}. "
                    "Check permissions and free space, or pass another --archive DIR."
                ) from exc
        raise ArchiveError(f"999 session files named session-{stamp}-{pid}* exist in {directory}; "
                           "clean up the directory or pass another --archive DIR")

    def _lock_file(self) -> None:
        if fcntl is None:  # pragma: no cover
            return
        for _ in range(100):  # a reader probing the lock holds it for microseconds only
            try:
                fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except BlockingIOError:
                time.sleep(0.01)
            except OSError:  # e.g. a file system without locks; liveness becomes unknown
                return
        _log.warning("could not lock %s; `archive check` may report it as truncated while it runs",
                     self.path)

    # -- producer side -----------------------------------------------------------------------

    def start(self) -> ArchiveWriter:
        """Start the writer thread.

        Returns:
            self, so ``archive = ArchiveWriter(d).start()`` works.
        """
        with self._stop_lock:
            if self._thread is not None:
                raise RuntimeError(f"archive writer for {self.path} is already started")
            if self._closed:
                raise RuntimeError(f"archive writer for {self.path} is stopped; create a new one")
            self._thread = threading.Thread(target=self._run, name="groundops-archive-writer",
                                            daemon=True)
            self._thread.start()
            # Daemon thread + atexit: a forgotten stop() still finishes the file at exit,
            # but a hung disk cannot keep the process alive forever.
            atexit.register(self._stop_at_exit)
        return self

    def write_json(
        self,
        topic: str,
        obj: dict[str, Any],
        log_time_ns: int,
        *,
        schema_name: str,
        schema: dict[str, Any] | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """Queue one JSON message. Thread-safe and non-blocking.

        The object is serialised now (so later changes to it are not archived). Non-finite floats
        are stored as null, since strict JSON has no NaN.

        Args:
            topic: channel topic, e.g. ``"/parameters/GNC_ALT"``.
            obj: the message.
            log_time_ns: ground time [ns since the Unix epoch].
            schema_name: JSON schema name, e.g. ``"groundops.Parameter"`` or ``"foxglove.Log"``.
            schema: JSON schema (dict). It is used when the name is first seen. Built-in Foxglove
                names need none. Without one, a permissive ``{"title": name, "type": "object"}`` is
                stored.
            publish_time_ns: producer time [ns]; defaults to ``log_time_ns``.
        """
        if not schema_name:
            raise ValueError("schema_name is required for JSON channels (e.g. 'groundops.Event')")
        lt = _check_time(log_time_ns, "log_time_ns")
        pt = lt if publish_time_ns is None else _check_time(publish_time_ns, "publish_time_ns")
        data = _dumps_json(obj)
        self._enqueue((str(topic), MessageEncoding.JSON, schema_name, schema, data, lt, pt))

    def write_json_encoded(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        *,
        schema_name: str,
        schema: dict[str, Any] | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """Queue one JSON message that the caller has already encoded. Thread-safe, non-blocking.

        For a hot path that builds the text anyway (the ingest thread's housekeeping records);
        otherwise use :meth:`write_json`.

        Args:
            topic, log_time_ns, schema_name, schema, publish_time_ns: As :meth:`write_json`.
            data: UTF-8 bytes of one strict-JSON object (no NaN), stored unchanged.
        """
        if not schema_name:
            raise ValueError("schema_name is required for JSON channels (e.g. 'groundops.Event')")
        lt = _check_time(log_time_ns, "log_time_ns")
        pt = lt if publish_time_ns is None else _check_time(publish_time_ns, "publish_time_ns")
        self._enqueue((str(topic), MessageEncoding.JSON, schema_name, schema, bytes(data), lt, pt))

    def write_raw(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        *,
        encoding: str = RAW_PACKET_ENCODING,
        publish_time_ns: int | None = None,
    ) -> None:
        """Queue one raw message (a TM or TC space packet). Thread-safe and non-blocking.

        Args:
            topic: channel topic, e.g. ``"/tm/raw"``.
            data: the packet bytes, stored unchanged.
            log_time_ns: ground time [ns since the Unix epoch].
            encoding: message encoding of the channel.
            publish_time_ns: producer time [ns]; defaults to ``log_time_ns``.
        """
        lt = _check_time(log_time_ns, "log_time_ns")
        pt = lt if publish_time_ns is None else _check_time(publish_time_ns, "publish_time_ns")
        self._enqueue((str(topic), str(encoding), "", None, bytes(data), lt, pt))

    def _enqueue(self, item: tuple[Any, ...]) -> None:
        if self._closed or self._error is not None:
            self._count_dropped(1)
            if not self._warned_closed:
                self._warned_closed = True
                why = self._error or "the writer was stopped"
                _log.warning(
                    "archive %s is not accepting messages (%s); later messages are dropped. "
                    "Stop producers before stopping the archive.", self.path, why
                )
            return
        with self._count_lock:
            self._n_enqueued += 1
            self._queue.put(item)   # no wake-up: the writer collects every _BATCH_PERIOD_S

    def _count_dropped(self, n: int) -> None:
        with self._count_lock:
            self._n_dropped += n

    def flush(self, timeout: float = 5.0) -> bool:
        """Close the open chunk now and wait until everything queued so far is in the OS file.

        The time bound works without this call. Use it before a planned read-back or a rotation.

        Args:
            timeout: longest wait [s].

        Returns:
            True if the flush completed within ``timeout``.
        """
        if self._thread is None:
            with self._stop_lock:  # not started: no writer thread, flush here
                if not self._closed:
                    self._flush_to_os()
                return self._error is None
        if not self._thread.is_alive():
            return self._finished and self._error is None
        request = _FlushRequest()
        self._queue.put(request, urgent=True)
        return request.done.wait(timeout)

    @property
    def stats(self) -> ArchiveStats:
        """Counters and queue depth (a consistent-enough snapshot for health displays)."""
        return ArchiveStats(
            path=self.path,
            enqueued=self._n_enqueued,
            written=self._written,
            flushed=self._flushed,
            dropped=self._n_dropped,
            queue_depth=self._queue.qsize(),
            flushes=self._flushes,
            bytes_written=self._bytes,
            running=self._thread is not None and self._thread.is_alive(),
            error=self._error,
        )

    def stop(self, timeout: float = 5.0) -> None:
        """Drain the queue, write the summary and footer, and close the file. Idempotent.

        Args:
            timeout: longest wait for the writer thread [s]. If it is exceeded, a warning is logged
                and the thread keeps draining in the background.
        """
        with self._stop_lock:
            if self._closed:
                thread = self._thread
            else:
                self._closed = True
                thread = self._thread
                if thread is None:  # never started: no other thread can touch the writer
                    self._finish()
                else:
                    self._queue.put(_STOP, urgent=True)
        atexit.unregister(self._stop_at_exit)
        if thread is not None:
            thread.join(timeout)
            if thread.is_alive():
                _log.warning(
                    "archive writer for %s is still draining %d queued messages after %.1f s; "
                    "the file will be finished when the queue empties",
                    self.path, self._queue.qsize(), timeout,
                )

    def _stop_at_exit(self) -> None:
        self.stop(timeout=10.0)

    def __enter__(self) -> ArchiveWriter:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f"ArchiveWriter({str(self.path)!r}, written={self._written}, closed={self._closed})"

    # -- writer thread ------------------------------------------------------------------------

    def _run(self) -> None:
        name_this_thread("archive-writer")
        try:
            self._loop()
        except BaseException as exc:  # a bug here must not leave producers queueing forever
            self._fail(exc)
        self._finish()
        # Anything that slipped in behind the stop marker was not archived: say so.
        late = 0
        for extra in self._queue.take():
            if isinstance(extra, _FlushRequest):
                extra.done.set()
            elif extra is not _STOP:
                late += 1
        if late:
            self._count_dropped(late)
            _log.warning("%d messages arrived while archive %s was stopping and were not written",
                         late, self.path)

    def _loop(self) -> None:
        latency = self._max_latency_s
        period = min(_BATCH_PERIOD_S, latency)
        box = self._queue
        pending_since: float | None = None  # monotonic time the oldest unflushed message came
        taken = time.monotonic()            # every message taken next came after this
        while True:
            items = box.take()
            now = time.monotonic()
            for i, item in enumerate(items):
                if item is _STOP:
                    box.put_back(items[i + 1:])   # for _run to count as not archived
                    return
                if isinstance(item, _FlushRequest):
                    self._flush_to_os()
                    pending_since = None
                    item.done.set()
                    continue
                self._write(item)
                if pending_since is None:
                    pending_since = taken
            taken = now
            now = time.monotonic()
            if pending_since is not None and now - pending_since >= latency:
                self._flush_to_os()
                pending_since = None
            if pending_since is None and not items:
                box.wait(None)          # idle: the next message wakes the writer at once
                taken = time.monotonic()
            else:
                # Busy: collect what arrives for a period (one wake-up per batch, not per
                # message), never past the flush deadline.
                timeout = period if pending_since is None else min(
                    period, pending_since + latency - now)
                box.wait(max(0.0, timeout))

    def _write(self, item: tuple[Any, ...]) -> None:
        if self._error is not None:
            self._count_dropped(1)
            return
        topic, encoding, schema_name, schema, data, log_time, publish_time = item
        try:
            cid = self._channel_ids.get((topic, encoding, schema_name))
            if cid is None:
                cid = self._register_channel(topic, encoding, schema_name, schema)
            seq = self._sequence[cid]
            self._sequence[cid] = (seq + 1) & 0xFFFFFFFF
            self._mcap.add_message(cid, log_time=log_time, data=data, publish_time=publish_time,
                                   sequence=seq)
            self._written += 1
        except Exception as exc:  # disk full, I/O error: stop archiving, never kill the server
            self._count_dropped(1)
            self._fail(exc)

    def _register_channel(self, topic: str, encoding: str, schema_name: str,
                          schema: dict[str, Any] | None) -> int:
        if schema_name:
            sid = self._schema_ids.get(schema_name)
            if sid is None:
                body = schema or FOXGLOVE_SCHEMAS.get(schema_name) or {"title": schema_name,
                                                                        "type": "object"}
                sid = self._mcap.register_schema(
                    name=schema_name,
                    encoding=SchemaEncoding.JSONSchema,
                    data=json.dumps(body, separators=(",", ":")).encode(),
                )
                self._schema_ids[schema_name] = sid
        else:
            sid = 0
        previous = self._topic_schema.setdefault(topic, schema_name)
        if previous != schema_name:
            _log.warning("topic %s is archived with schemas %r and %r; use one schema per topic so "
                         "readers see one channel", topic, previous, schema_name)
        cid = self._mcap.register_channel(topic=topic, message_encoding=encoding, schema_id=sid)
        self._channel_ids[(topic, encoding, schema_name)] = cid
        self._sequence[cid] = 0
        return cid

    def _flush_to_os(self) -> None:
        if self._error is not None:
            return
        try:
            _end_chunk_and_flush(self._mcap, self._file)
            self._flushed = self._written
            self._flushes += 1
            self._bytes = self._file.tell()
            now = time.monotonic()
            interval = self._fsync_interval_s
            if interval is not None and now - self._last_fsync >= interval:
                os.fsync(self._file.fileno())
                self._last_fsync = now
        except Exception as exc:
            self._fail(exc)

    def _fail(self, exc: BaseException) -> None:
        self._error = f"{type(exc).__name__}: {exc}"
        _log.error("archiving to %s stopped: %s. Messages from now on are not archived. Free disk "
                   "space or fix the directory, then restart the server (it opens a new file); "
                   "recover this one with `groundops archive check %s --recover`.",
                   self.path, self._error, self.path)

    def _finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        try:
            if self._error is None:
                self._mcap.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
                self._flushed = self._written
                self._bytes = self._file.tell()
        except Exception as exc:
            self._fail(exc)
        finally:
            try:
                self._file.close()  # also releases the flock
            except OSError as exc:
                _log.error("closing archive %s failed: %s", self.path, exc)


# --------------------------------------------------------------------------------------------
# Reading: one file, finished or not
# --------------------------------------------------------------------------------------------


class _Corrupt(Exception):
    pass


# (channel id, sequence, log time, publish time, data)
_RawMessage = tuple[int, int, int, int, bytes]


@dataclass(slots=True)
class _Entry:
    """A chunk (or a top-level message record) found in a file."""

    offset: int  # file offset of the record's opcode byte
    length: int  # record length including its 9-byte header
    start_ns: int
    end_ns: int
    channel_ids: frozenset[int] | None  # None: unknown (no message index)
    stats: dict[int, list[int]] | None = None  # channel id -> [count, first ns, last ns] (scanned)
    inline: bool = False
    corrupt: str | None = None


def _rds(body: bytes) -> ReadDataStream:
    return ReadDataStream(BytesIO(body))


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if size > _MAX_CHUNK_BYTES:
        raise _Corrupt(f"implausible uncompressed size {size} bytes")
    try:
        if compression == "zstd":
            raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        elif compression == "lz4":
            raw = lz4.frame.decompress(data)
        elif compression == "":
            raw = bytes(data)
        else:
            raise _Corrupt(f"unknown compression {compression!r}")
    except _Corrupt:
        raise
    except Exception as exc:
        raise _Corrupt(f"{compression} decompression failed ({type(exc).__name__}: {exc})") from exc
    if len(raw) != size:
        raise _Corrupt(f"decompressed to {len(raw)} bytes, header says {size}")
    return raw


def _decode_chunk(body: bytes) -> tuple[int, int, list[Schema], list[Channel], list[_RawMessage]]:
    """Decode a Chunk record body. Raises _Corrupt on any damage."""
    try:
        start, end, size, crc, comp_len = _CHUNK_HDR.unpack_from(body, 0)
        pos = _CHUNK_HDR.size
        compression = body[pos:pos + comp_len].decode()
        pos += comp_len
        (data_len,) = _U64.unpack_from(body, pos)
        pos += 8
    except (struct.error, UnicodeDecodeError) as exc:
        raise _Corrupt(f"damaged chunk header ({exc})") from exc
    if pos + data_len > len(body):
        raise _Corrupt("chunk data runs past the end of its record")
    raw = _decompress(compression, body[pos:pos + data_len], size)
    if crc != 0:
        actual = zlib.crc32(raw)
        if actual != crc:
            raise _Corrupt(f"CRC mismatch (stored 0x{crc:08x}, computed 0x{actual:08x})")
    schemas: list[Schema] = []
    channels: list[Channel] = []
    messages: list[_RawMessage] = []
    p, n = 0, len(raw)
    try:
        while p < n:
            op, length = _REC_HDR.unpack_from(raw, p)
            b = p + 9
            e = b + length
            if e > n:
                raise _Corrupt(f"record at byte {p} of the chunk runs past its end")
            if op == Opcode.MESSAGE:
                cid, seq, lt, pt = _MSG_HDR.unpack_from(raw, b)
                messages.append((cid, seq, lt, pt, raw[b + _MSG_HDR.size:e]))
            elif op == Opcode.SCHEMA:
                schemas.append(Schema.read(_rds(raw[b:e])))
            elif op == Opcode.CHANNEL:
                channels.append(Channel.read(_rds(raw[b:e])))
            p = e
    except _Corrupt:
        raise
    except Exception as exc:
        raise _Corrupt(f"damaged record inside the chunk ({type(exc).__name__}: {exc})") from exc
    return start, end, schemas, channels, messages


class _ArchiveFile:
    """Incremental reader state for one MCAP file (thread-safe through ``lock``)."""

    _LRU_SIZE = 16

    def __init__(self, path: Path, *, force_scan: bool = False) -> None:
        self.path = path
        self.force_scan = force_scan
        self.lock = threading.RLock()
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.entries: list[_Entry] = []
        self.header: Header | None = None
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.statistics: Statistics | None = None
        self.chunk_indexes: list[ChunkIndex] = []
        self.problems: list[str] = []
        self.fatal: str | None = None
        self.offset = 0
        self.records = 0
        self.data_end = False
        self.footer: Footer | None = None
        self.complete = False
        self.indexed = False
        self.size = 0
        self.ino: int | None = None
        self.mtime_ns = 0
        self._opened = False
        self._lru: OrderedDict[int, list[_RawMessage]] = OrderedDict()

    # -- opening and scanning --------------------------------------------------------------

    def refresh(self) -> None:
        """Read whatever was appended since the last call (no-op for a complete file)."""
        with self.lock:
            st = os.stat(self.path)
            if self.complete and st.st_size == self.size and st.st_mtime_ns == self.mtime_ns:
                return
            with open(self.path, "rb") as f:
                if not self._opened:
                    self._opened = True
                    self.ino = st.st_ino
                    if not self.force_scan and self._open_indexed(f, st.st_size):
                        self.size, self.mtime_ns = st.st_size, st.st_mtime_ns
                        return
                if not self.complete:
                    self._scan(f, st.st_size)
            self.size, self.mtime_ns = st.st_size, st.st_mtime_ns

    def _open_indexed(self, f: IO[bytes], size: int) -> bool:
        """Use the summary section of a finished file; False means fall back to scanning."""
        if size < 2 * len(_MAGIC):
            return False
        f.seek(size - len(_MAGIC))
        if f.read(len(_MAGIC)) != _MAGIC:
            return False
        f.seek(0)
        try:
            reader = SeekingReader(f)
            summary = reader.get_summary()
            header = reader.get_header()
        except Exception:  # damaged summary: the linear scan will say what is wrong
            return False
        if summary is None or not summary.chunk_indexes:
            return False
        self.header = header
        self.schemas = dict(summary.schemas)
        self.channels = dict(summary.channels)
        self.statistics = summary.statistics
        self.chunk_indexes = list(summary.chunk_indexes)
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            ids = frozenset(ci.message_index_offsets) if ci.message_index_offsets else None
            self.entries.append(_Entry(ci.chunk_start_offset, ci.chunk_length,
                                       ci.message_start_time, ci.message_end_time, ids))
        self.indexed = True
        self.complete = True
        return True

    def _problem(self, text: str) -> None:
        self.problems.append(text)

    def _scan(self, f: IO[bytes], size: int) -> None:
        pos = self.offset
        f.seek(pos)
        if pos == 0:
            if size < len(_MAGIC):
                return
            magic = f.read(len(_MAGIC))
            if magic != _MAGIC:
                self.fatal = (f"{self.path} is not an MCAP file (it does not start with the MCAP "
                              "magic bytes). Check the path: archive files are session-*.mcap.")
                self.complete = True
                return
            pos = self.offset = len(_MAGIC)
        while True:
            if self.footer is not None:
                if size - pos < len(_MAGIC):
                    break  # the writer is appending the closing magic right now
                if f.read(len(_MAGIC)) != _MAGIC:
                    self._problem(f"the footer at byte {pos - 29} is not followed by the MCAP end "
                                  "magic; the end of the file is damaged")
                pos += len(_MAGIC)
                if size > pos:
                    self._problem(f"{size - pos} unexpected bytes after the end of the MCAP data")
                self.offset = pos
                self.complete = True
                break
            if size - pos < 9:
                break
            op, length = _REC_HDR.unpack(f.read(9))
            if length > size - pos - 9:
                break  # incomplete record: being written, truncated, or a damaged length field
            body = f.read(length)
            self._handle(op, body, pos)
            pos += 9 + length
            self.offset = pos
            self.records += 1

    def _handle(self, op: int, body: bytes, pos: int) -> None:
        if self.records == 0 and op != Opcode.HEADER:
            self._problem(f"the first record (byte {pos}) is opcode 0x{op:02x}, not a Header")
        try:
            if op == Opcode.CHUNK:
                self._add_chunk(body, pos)
            elif op == Opcode.MESSAGE:
                cid, _seq, lt, _pt = _MSG_HDR.unpack_from(body, 0)
                self.entries.append(_Entry(pos, 9 + len(body), lt, lt, frozenset((cid,)),
                                           {cid: [1, lt, lt]}, inline=True))
            elif op == Opcode.SCHEMA:
                self._add_schema(Schema.read(_rds(body)), pos)
            elif op == Opcode.CHANNEL:
                self._add_channel(Channel.read(_rds(body)), pos)
            elif op == Opcode.HEADER:
                self.header = Header.read(_rds(body))
            elif op == Opcode.METADATA:
                md = Metadata.read(_rds(body))
                self.metadata.append((md.name, dict(md.metadata)))
            elif op == Opcode.STATISTICS:
                self.statistics = Statistics.read(_rds(body))
            elif op == Opcode.CHUNK_INDEX:
                self.chunk_indexes.append(ChunkIndex.read(_rds(body)))
            elif op == Opcode.DATA_END:
                self.data_end = True
            elif op == Opcode.FOOTER:
                self.footer = Footer.read(_rds(body))
            elif op in (Opcode.MESSAGE_INDEX, Opcode.ATTACHMENT, Opcode.ATTACHMENT_INDEX,
                        Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET):
                pass
            else:
                self._problem(f"unexpected record opcode 0x{op:02x} at byte {pos} (skipped)")
        except Exception as exc:
            name = Opcode(op).name if op in Opcode._value2member_map_ else f"0x{op:02x}"
            self._problem(f"damaged {name} record at byte {pos} ({type(exc).__name__}: {exc})")

    def _add_schema(self, schema: Schema, pos: int) -> None:
        if schema.id == 0:
            self._problem(f"schema record at byte {pos} uses the reserved id 0")
            return
        old = self.schemas.get(schema.id)
        if old is not None and (old.name, old.data) != (schema.name, schema.data):
            self._problem(f"schema id {schema.id} is defined twice differently ({old.name!r}, "
                          f"{schema.name!r})")
        self.schemas[schema.id] = schema

    def _add_channel(self, channel: Channel, pos: int) -> None:
        if channel.schema_id != 0 and channel.schema_id not in self.schemas:
            self._problem(f"channel {channel.topic!r} (byte {pos}) refers to unknown schema id "
                          f"{channel.schema_id}")
        old = self.channels.get(channel.id)
        if old is not None and (old.topic, old.schema_id) != (channel.topic, channel.schema_id):
            self._problem(f"channel id {channel.id} is defined twice differently ({old.topic!r}, "
                          f"{channel.topic!r})")
        self.channels[channel.id] = channel

    def _add_chunk(self, body: bytes, pos: int) -> None:
        length = 9 + len(body)
        try:
            start, end, schemas, channels, messages = _decode_chunk(body)
        except _Corrupt as exc:
            try:
                start, end = struct.unpack_from("<QQ", body, 0)
            except struct.error:
                start = end = 0
            self.entries.append(_Entry(pos, length, start, end, frozenset(), {}, corrupt=str(exc)))
            self._problem(f"chunk at byte {pos} ({length} bytes, log time {_iso(start)} .. "
                          f"{_iso(end)}) is unreadable: {exc}")
            return
        for s in schemas:
            self._add_schema(s, pos)
        for c in channels:
            self._add_channel(c, pos)
        stats: dict[int, list[int]] = {}
        for cid, _seq, lt, _pt, _data in messages:
            s3 = stats.get(cid)
            if s3 is None:
                stats[cid] = [1, lt, lt]
            else:
                s3[0] += 1
                if lt < s3[1]:
                    s3[1] = lt
                if lt > s3[2]:
                    s3[2] = lt
        if messages:
            lo = min(v[1] for v in stats.values())
            hi = max(v[2] for v in stats.values())
            if (lo, hi) != (start, end):
                self._problem(f"chunk at byte {pos}: header time range {start}..{end} does not "
                              f"match its messages {lo}..{hi}")
        self.entries.append(_Entry(pos, length, start, end, frozenset(stats), stats))
        self._remember(pos, messages)

    # -- reading messages ------------------------------------------------------------------

    def _remember(self, offset: int, messages: list[_RawMessage]) -> None:
        self._lru[offset] = messages
        self._lru.move_to_end(offset)
        while len(self._lru) > self._LRU_SIZE:
            self._lru.popitem(last=False)

    def entry_messages(self, entry: _Entry) -> list[_RawMessage]:
        """Messages of one chunk in file order. Raises _Corrupt if it cannot be read."""
        with self.lock:
            hit = self._lru.get(entry.offset)
            if hit is not None:
                self._lru.move_to_end(entry.offset)
                return hit
        with open(self.path, "rb") as f:
            f.seek(entry.offset)
            record = f.read(entry.length)
        if len(record) != entry.length:
            raise _Corrupt("the file is shorter than its index says")
        op = record[0]
        body = record[9:]
        if entry.inline:
            cid, seq, lt, pt = _MSG_HDR.unpack_from(body, 0)
            messages = [(cid, seq, lt, pt, body[_MSG_HDR.size:])]
        elif op != Opcode.CHUNK:
            raise _Corrupt(f"no chunk record at byte {entry.offset} (found opcode 0x{op:02x})")
        else:
            messages = _decode_chunk(body)[4]
        with self.lock:
            self._remember(entry.offset, messages)
        return messages

    def snapshot(self) -> tuple[list[_Entry], dict[int, tuple[str, str, str]]]:
        """Entries and channel id -> (topic, schema name, encoding), consistent under the lock."""
        with self.lock:
            info: dict[int, tuple[str, str, str]] = {}
            for cid, ch in self.channels.items():
                schema = self.schemas.get(ch.schema_id) if ch.schema_id else None
                info[cid] = (ch.topic, schema.name if schema else "", ch.message_encoding)
            return list(self.entries), info

    def iter_sorted(
        self,
        topics: Sequence[str] | None,
        start_ns: int | None,
        end_ns: int | None,
        strict: bool,
    ) -> Iterator[ArchiveMessage]:
        """Messages of this file in log-time order (ties in file order)."""
        entries, info = self.snapshot()
        wanted: set[int] | None = None
        if topics is not None:
            names = set(topics)
            wanted = {cid for cid, (topic, _s, _e) in info.items() if topic in names}
            if not wanted:
                return
        chosen: list[_Entry] = []
        for e in entries:
            if e.corrupt is not None:
                if strict:
                    raise ArchiveCorruptError(
                        f"{self.path}: chunk at byte {e.offset} is unreadable ({e.corrupt}). "
                        f"Run `groundops archive check {self.path}` for details."
                    )
                continue
            if start_ns is not None and e.end_ns < start_ns:
                continue
            if end_ns is not None and e.start_ns >= end_ns:
                continue
            if wanted is not None and e.channel_ids is not None and not (e.channel_ids & wanted):
                continue
            chosen.append(e)
        chosen.sort(key=lambda e: (e.start_ns, e.offset))
        # Merge chunks lazily (like mcap's reader): a buffered message is released only once no
        # unread chunk can start before it, so memory stays near one chunk's worth.
        heap: list[tuple[int, int, ArchiveMessage]] = []
        order = itertools.count()
        i = 0
        while i < len(chosen) or heap:
            if i < len(chosen) and (not heap or chosen[i].start_ns <= heap[0][0]):
                entry = chosen[i]
                i += 1
                try:
                    raw = self.entry_messages(entry)
                except _Corrupt as exc:
                    if strict:
                        raise ArchiveCorruptError(
                            f"{self.path}: chunk at byte {entry.offset} is unreadable ({exc}). Run "
                            f"`groundops archive check {self.path} --recover`.") from exc
                    _log.warning("skipping unreadable chunk at byte %d of %s: %s. Run `groundops "
                                 "archive check %s` for details.", entry.offset, self.path, exc,
                                 self.path)
                    continue
                for cid, seq, lt, pt, data in raw:
                    if wanted is not None and cid not in wanted:
                        continue
                    if start_ns is not None and lt < start_ns:
                        continue
                    if end_ns is not None and lt >= end_ns:
                        continue
                    meta = info.get(cid)
                    if meta is None:  # channel defined in a lost chunk: cannot name the topic
                        continue
                    msg = ArchiveMessage(meta[0], lt, pt, meta[1], meta[2], data, seq)
                    heappush(heap, (lt, next(order), msg))
            else:
                yield heappop(heap)[2]


_CACHE_LOCK = threading.Lock()
_CACHE: OrderedDict[str, _ArchiveFile] = OrderedDict()
_CACHE_MAX = 32


def _open_archive(path: Path) -> _ArchiveFile:
    """A cached, refreshed reader for ``path`` (rebuilt if the file was replaced or shrank)."""
    key = os.path.abspath(path)
    st = os.stat(key)
    with _CACHE_LOCK:
        af = _CACHE.get(key)
        if af is not None and (af.ino != st.st_ino or st.st_size < af.size
                               or (af.complete and st.st_mtime_ns != af.mtime_ns)):
            af = None
        if af is None:
            af = _ArchiveFile(Path(key))
            _CACHE[key] = af
        _CACHE.move_to_end(key)
        while len(_CACHE) > _CACHE_MAX:
            _CACHE.popitem(last=False)
    af.refresh()
    return af


def iter_messages(
    paths: Iterable[Path] | Path,
    *,
    topics: Sequence[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    strict: bool = False,
) -> Iterator[ArchiveMessage]:
    """Messages from one or more archive files, in log-time order across files.

    Finished files are read through their chunk indexes, and only chunks that can hold matching
    messages are decompressed. A file that is still being written, or a truncated one, is read up
    to its last complete chunk: a live file yields messages about ``max_latency_s`` after they were
    written. Readers are cached and refreshed incrementally, so polling the live file is cheap.

    Args:
        paths: archive files (e.g. :func:`session_files`) or a single path.
        topics: only these topics; None for all.
        start_ns: inclusive lower bound on log time [ns since the Unix epoch].
        end_ns: exclusive upper bound on log time [ns].
        strict: raise :class:`ArchiveCorruptError` on an unreadable chunk or a missing file instead
            of logging a warning and skipping it.

    Yields:
        :class:`ArchiveMessage` in non-decreasing ``log_time_ns``. Ties keep file order.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [Path(paths)]
    if start_ns is not None and end_ns is not None and end_ns < start_ns:
        raise ValueError(f"end_ns {end_ns} is before start_ns {start_ns}")
    topic_list = None if topics is None else ([topics] if isinstance(topics, str) else list(topics))
    streams: list[Iterator[ArchiveMessage]] = []
    for p in paths:
        p = Path(p)
        try:
            af = _open_archive(p)
        except FileNotFoundError as exc:
            if strict:
                raise ArchiveError(f"{p}: no such archive file. Check the path or list the "
                                   "directory with session_files().") from exc
            _log.warning("archive file %s disappeared; skipping it", p)
            continue
        if af.fatal is not None:
            if strict:
                raise ArchiveCorruptError(af.fatal)
            _log.warning("%s", af.fatal)
            continue
        streams.append(af.iter_sorted(topic_list, start_ns, end_ns, strict))
    if len(streams) == 1:
        yield from streams[0]
    else:
        yield from merge(*streams, key=lambda m: m.log_time_ns)


def _session_start_ns(path: Path) -> int | None:
    """Start time from the ``groundops.session`` metadata right after the header, if present."""
    try:
        with open(path, "rb") as f:
            if f.read(len(_MAGIC)) != _MAGIC:
                return None
            for _ in range(8):
                hdr = f.read(9)
                if len(hdr) < 9:
                    return None
                op, length = _REC_HDR.unpack(hdr)
                if op == Opcode.CHUNK or length > 1 << 20:
                    return None
                body = f.read(length)
                if op == Opcode.METADATA:
                    md = Metadata.read(_rds(body))
                    if md.name == _SESSION_METADATA and "start_ns" in md.metadata:
                        return int(md.metadata["start_ns"])
    except (OSError, ValueError, struct.error):
        return None
    return None


def _name_start_ns(path: Path) -> int | None:
    m = _SESSION_RE.match(path.name)
    if not m:
        return None
    when = datetime.strptime(m.group(1), "%Y%m%dT%H%M%SZ").replace(tzinfo=timezone.utc)
    return int(when.timestamp()) * 1_000_000_000


def session_files(directory: Path) -> list[Path]:
    """Archive session files in a directory, oldest first.

    Only ``session-*.mcap`` files are listed. When ``X.recovered.mcap`` exists, it is listed instead
    of ``X.mcap``. The order comes from the start time stored in each file, then the time in the
    file name, then the name.

    Args:
        directory: an archive directory; a missing directory gives an empty list.

    Returns:
        Paths, oldest session first.
    """
    directory = Path(directory).expanduser()
    if not directory.exists():
        return []
    if not directory.is_dir():
        raise ArchiveError(
            f"{directory} is not a directory; pass the archive directory (--archive DIR)"
        )
    files = {p.name: p for p in directory.glob("session-*.mcap") if p.is_file()}
    chosen: list[Path] = []
    for name, p in files.items():
        if name.endswith(_RECOVERED_SUFFIX):
            chosen.append(p)
        elif name[: -len(".mcap")] + _RECOVERED_SUFFIX not in files:
            chosen.append(p)

    def key(p: Path) -> tuple[int, str]:
        start = _session_start_ns(p) or _name_start_ns(p) or p.stat().st_mtime_ns
        return start, p.name

    return sorted(chosen, key=key)


# --------------------------------------------------------------------------------------------
# Checking and recovery
# --------------------------------------------------------------------------------------------


def _iso(t_ns: int | None) -> str:
    if t_ns is None:
        return "-"
    try:
        dt = datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc)
    except (OverflowError, OSError, ValueError):
        return f"{t_ns} ns"
    return dt.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _is_live(path: Path) -> bool | None:
    """True if a process holds the writer's lock on ``path``; None if that cannot be known."""
    if fcntl is None:  # pragma: no cover
        return None
    try:
        with open(path, "rb") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            except OSError:
                return None
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
            return False
    except OSError:
        return None


@dataclass(frozen=True, slots=True)
class TopicSummary:
    """Per-topic content of an archive file.

    Attributes:
        topic: channel topic.
        message_count: messages found in readable chunks.
        schema_name: schema name (``""`` for raw packets).
        message_encoding: e.g. ``"json"``.
        start_ns: first log time [ns], None if no message.
        end_ns: last log time [ns], None if no message.
    """

    topic: str
    message_count: int
    schema_name: str
    message_encoding: str
    start_ns: int | None
    end_ns: int | None


@dataclass
class ArchiveReport:
    """What :func:`check` found in an archive file.

    Attributes:
        path: the file checked.
        status: ``"ok"`` (complete and valid), ``"truncated"`` (no footer: the writer died),
            ``"corrupt"`` (unreadable chunks or damaged records) or ``"writing"`` (a live process
            holds the file; it is not finished yet).
        size_bytes: file size [bytes].
        library: MCAP header library string.
        profile: MCAP header profile.
        message_count: messages in readable chunks.
        topics: per-topic summaries, by topic.
        start_ns: earliest log time [ns], None if empty.
        end_ns: latest log time [ns], None if empty.
        schema_names: distinct schema names, sorted.
        chunk_count: chunks found (readable or not).
        corrupt_chunk_count: chunks that could not be read.
        has_footer: the file ends with a footer and the end magic.
        live: a running writer holds the file (None if unknown on this platform).
        unread_tail_bytes: bytes after the last complete record (lost at a crash).
        orphaned_message_count: messages whose channel definition was lost.
        problems: everything wrong, one sentence each.
        advice: what to do next.
        recovered_path: where ``recover=True`` wrote the complete copy.
        recovered_message_count: messages kept in that copy.
        recovered_status: status of the copy (``"ok"`` expected).
    """

    path: Path
    status: str
    size_bytes: int
    library: str
    profile: str
    message_count: int
    topics: dict[str, TopicSummary]
    start_ns: int | None
    end_ns: int | None
    schema_names: list[str]
    chunk_count: int
    corrupt_chunk_count: int
    has_footer: bool
    live: bool | None
    unread_tail_bytes: int
    orphaned_message_count: int
    problems: list[str]
    advice: str
    recovered_path: Path | None = None
    recovered_message_count: int | None = None
    recovered_status: str | None = None

    @property
    def ok(self) -> bool:
        """True when the file is complete and every record is readable."""
        return self.status == "ok"

    @property
    def topic_counts(self) -> dict[str, int]:
        """Messages per topic."""
        return {t: s.message_count for t, s in self.topics.items()}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (paths as strings, times in ns and ISO 8601 UTC)."""
        d = dataclasses.asdict(self)
        d["path"] = str(self.path)
        d["recovered_path"] = None if self.recovered_path is None else str(self.recovered_path)
        d["start_utc"], d["end_utc"] = _iso(self.start_ns), _iso(self.end_ns)
        return d

    def text(self) -> str:
        """Human-readable report, as printed by ``groundops archive check``."""
        headline = {
            "ok": "OK (complete, every chunk readable)",
            "truncated": "TRUNCATED (no footer: the writer stopped without finishing the file)",
            "corrupt": "CORRUPT (some records cannot be read)",
            "writing": "BEING WRITTEN (a running process holds this file)",
        }[self.status]
        span = ""
        if self.start_ns is not None and self.end_ns is not None:
            dt_s = (self.end_ns - self.start_ns) / 1e9
            span = f", {_iso(self.start_ns)} .. {_iso(self.end_ns)} ({dt_s:.3f} s)"
        lines = [
            f"{self.path}: {headline}",
            f"  {self.size_bytes} bytes, {self.chunk_count} chunks "
            f"({self.corrupt_chunk_count} unreadable), {self.message_count} messages{span}",
            f"  written by {self.library or '?'!s}; schemas: {', '.join(self.schema_names) or '-'}",
        ]
        if self.topics:
            width = max(len(t) for t in self.topics)
            lines.append(f"  {'topic'.ljust(width)}  {'messages':>9}  schema / encoding")
            for t in sorted(self.topics):
                s = self.topics[t]
                lines.append(f"  {t.ljust(width)}  {s.message_count:>9}  "
                             f"{s.schema_name or '-'} / {s.message_encoding}")
        if self.unread_tail_bytes:
            lines.append(f"  {self.unread_tail_bytes} bytes at the end are an incomplete record")
        for p in self.problems:
            lines.append(f"  problem: {p}")
        if self.recovered_path is not None:
            lines.append(f"  recovered {self.recovered_message_count} messages into "
                         f"{self.recovered_path} (status {self.recovered_status})")
        if self.advice:
            lines.append(f"  {self.advice}")
        return "\n".join(lines)


def _default_recovered_path(path: Path) -> Path:
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(stem + _RECOVERED_SUFFIX)


def _build_report(af: _ArchiveFile, live: bool | None) -> ArchiveReport:
    path = af.path
    counts: dict[int, list[int]] = {}
    chunk_count = corrupt = 0
    for e in af.entries:
        if not e.inline:
            chunk_count += 1
        if e.corrupt is not None:
            corrupt += 1
            continue
        for cid, (n, lo, hi) in (e.stats or {}).items():
            c = counts.get(cid)
            if c is None:
                counts[cid] = [n, lo, hi]
            else:
                c[0] += n
                c[1] = min(c[1], lo)
                c[2] = max(c[2], hi)
    problems = list(af.problems)
    if af.fatal:
        problems.insert(0, af.fatal)
    topics: dict[str, TopicSummary] = {}
    orphaned = 0
    for cid, (n, lo, hi) in counts.items():
        ch = af.channels.get(cid)
        if ch is None:
            orphaned += n
            continue
        schema = af.schemas.get(ch.schema_id) if ch.schema_id else None
        prev = topics.get(ch.topic)
        if prev is not None:  # several channels on one topic: merge counts
            n = n + prev.message_count
            lo, hi = min(lo, prev.start_ns or lo), max(hi, prev.end_ns or hi)
        topics[ch.topic] = TopicSummary(ch.topic, n, schema.name if schema else "",
                                        ch.message_encoding, lo, hi)
    for ch in af.channels.values():
        if ch.topic not in topics:
            schema = af.schemas.get(ch.schema_id) if ch.schema_id else None
            topics[ch.topic] = TopicSummary(ch.topic, 0, schema.name if schema else "",
                                            ch.message_encoding, None, None)
    if orphaned:
        problems.append(f"{orphaned} messages refer to channels whose definition was in an "
                        "unreadable chunk; they cannot be attributed to a topic")
    message_count = sum(s.message_count for s in topics.values())
    has_footer = af.complete and af.fatal is None
    unread_tail = max(0, af.size - af.offset) if not af.complete else 0
    # Cross-check the summary of a finished file against what the scan found.
    if has_footer and af.statistics is not None and corrupt == 0:
        st = af.statistics
        if st.message_count != message_count + orphaned:
            problems.append(f"summary statistics say {st.message_count} messages, the chunks hold "
                            f"{message_count + orphaned}")
        for cid, n in st.channel_message_counts.items():
            found = counts.get(cid, [0])[0]
            if n != found:
                problems.append(f"summary statistics say channel {cid} has {n} messages, "
                                f"found {found}")
        if st.chunk_count != chunk_count:
            problems.append(f"summary statistics say {st.chunk_count} chunks, found {chunk_count}")
    if has_footer and af.chunk_indexes:
        offsets = {e.offset for e in af.entries if not e.inline}
        missing = [ci.chunk_start_offset for ci in af.chunk_indexes
                   if ci.chunk_start_offset not in offsets]
        if missing:
            problems.append(f"{len(missing)} chunk index entries point where there is no chunk "
                            f"(first at byte {missing[0]})")
    if has_footer and not af.data_end:
        problems.append("the file has a footer but no DataEnd record")
    # A framing break mid-file looks like a truncated tail; the end magic tells them apart.
    if not af.complete and af.fatal is None and af.size >= 2 * len(_MAGIC):
        with open(path, "rb") as f:
            f.seek(af.size - len(_MAGIC))
            if f.read(len(_MAGIC)) == _MAGIC and not live:
                problems.append(f"the records stop making sense at byte {af.offset} although the "
                                "file ends with the MCAP end magic: a record length is damaged")
    if af.fatal or problems:
        status = "corrupt"
    elif not af.complete:
        status = "writing" if live else "truncated"
    else:
        status = "ok"
    cmd = f"groundops archive check {path} --recover"
    if status == "ok":
        advice = ""
    elif status == "writing":
        advice = ("A running groundops process is writing this file; it is readable up to its "
                  "last flushed chunk and will be finished when that process stops. Do not "
                  "recover it now.")
    elif af.fatal:
        advice = "Nothing can be read from this file; check that the path is an archive file."
    elif status == "truncated":
        advice = (f"The writer died before finishing the file (crash, SIGKILL or power loss). "
                  f"Run `{cmd}` to write a complete copy to {_default_recovered_path(path)}; the "
                  "original is kept.")
    else:
        advice = (f"Run `{cmd}` to write a copy with every readable message to "
                  f"{_default_recovered_path(path)}; keep the original for investigation, and "
                  "check the disk (dmesg, SMART) if this happens again.")
    header = af.header
    return ArchiveReport(
        path=path,
        status=status,
        size_bytes=af.size,
        library=header.library if header else "",
        profile=header.profile if header else "",
        message_count=message_count,
        topics=dict(sorted(topics.items())),
        start_ns=min((s.start_ns for s in topics.values() if s.start_ns is not None), default=None),
        end_ns=max((s.end_ns for s in topics.values() if s.end_ns is not None), default=None),
        schema_names=sorted({s.name for s in af.schemas.values()}),
        chunk_count=chunk_count,
        corrupt_chunk_count=corrupt,
        has_footer=has_footer,
        live=live,
        unread_tail_bytes=unread_tail,
        orphaned_message_count=orphaned,
        problems=problems,
        advice=advice,
    )


def _rewrite(af: _ArchiveFile, dest: Path, source: Path) -> int:
    """Write every readable message of ``af`` into a complete MCAP at ``dest`` (atomic rename)."""
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
    kept = 0
    try:
        with open(tmp, "wb") as f:
            w = Writer(f, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.ZSTD)
            header = af.header
            w.start(profile=header.profile if header else "",
                    library=(header.library if header and header.library else "groundops"))
            for name, meta in af.metadata:
                if name != _RECOVERY_METADATA:
                    w.add_metadata(name, meta)
            w.add_metadata(_RECOVERY_METADATA, {
                "source": source.name,
                "recovered_utc": _iso(time.time_ns()),
                "by": "groundops archive check --recover",
            })
            schema_map: dict[int, int] = {}
            channel_map: dict[int, int] = {}
            for e in af.entries:
                if e.corrupt is not None:
                    continue
                try:
                    raw = af.entry_messages(e)
                except _Corrupt:
                    continue
                for cid, seq, lt, pt, data in raw:
                    new = channel_map.get(cid)
                    if new is None:
                        ch = af.channels.get(cid)
                        if ch is None:
                            continue  # orphaned: topic unknown
                        sid = 0
                        if ch.schema_id:
                            sid = schema_map.get(ch.schema_id, 0)
                            schema = af.schemas.get(ch.schema_id)
                            if not sid and schema is not None:
                                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                                schema_map[ch.schema_id] = sid
                        new = w.register_channel(ch.topic, ch.message_encoding, sid,
                                                 dict(ch.metadata))
                        channel_map[cid] = new
                    w.add_message(new, log_time=lt, data=data, publish_time=pt, sequence=seq)
                    kept += 1
            w.finish()
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return kept


def check(path: Path, *, recover: bool = False, out: Path | None = None) -> ArchiveReport:
    """Validate an archive file and, if asked, recover a truncated or damaged one.

    The whole file is read. The check verifies the magic and the header, the framing of every
    record, each chunk's compression and CRC, that channels refer to known schemas and messages to
    known channels, the chunk time ranges, the footer and end magic, and the summary statistics and
    chunk index against the data. It is the core of ``mcap doctor``.

    Recovery writes every readable message, in file order and with the original schemas, channels,
    metadata and times, to a new complete file. The default is ``<stem>.recovered.mcap`` next to the
    original, and the original is never modified. ``out=path`` replaces the original atomically,
    through a temporary file. Any other existing ``out`` is refused. A file still held by a running
    writer is refused.

    Args:
        path: the MCAP file.
        recover: write a complete copy if the file is truncated or corrupt.
        out: destination of the copy (default ``<stem>.recovered.mcap``).

    Returns:
        An :class:`ArchiveReport`. After recovery, ``recovered_*`` describe the copy.

    Raises:
        ArchiveError: the file is missing, is a directory, or cannot be recovered.
    """
    path = Path(path).expanduser()
    if not path.exists():
        raise ArchiveError(f"{path}: no such file. Session archives are in "
                           f"{default_archive_dir()} unless the server was started with "
                           "--archive DIR.")
    if path.is_dir():
        raise ArchiveError(
            f"{path} is a directory; pass one .mcap file (list them with `ls {path}`)"
        )
    af = _ArchiveFile(path, force_scan=True)
    try:
        af.refresh()
    except OSError as exc:
        raise ArchiveError(f"cannot read {path}: {exc.strerror}; check the permissions") from exc
    report = _build_report(af, _is_live(path))
    if not recover:
        return report
    if report.status == "writing":
        raise ArchiveError(f"{path} is being written by a running groundops process; stop it first "
                           "(it finishes the file itself), or run the check without --recover.")
    if af.fatal:
        raise ArchiveError(f"cannot recover {path}: {af.fatal}")
    if report.status == "ok":
        report.advice = "The file is complete; nothing to recover."
        return report
    dest = _default_recovered_path(path) if out is None else Path(out).expanduser()
    allowed = (path.resolve(), _default_recovered_path(path).resolve())
    if dest.exists() and dest.resolve() not in allowed:
        raise ArchiveError(f"{dest} already exists; choose another --out or delete it first")
    try:
        kept = _rewrite(af, dest, path)
    except OSError as exc:
        raise ArchiveError(f"cannot write the recovered file {dest}: {exc.strerror}. Free disk "
                           "space or pass --out on another disk.") from exc
    copy = check(dest)
    report.recovered_path = dest
    report.recovered_message_count = kept
    report.recovered_status = copy.status
    lost_tail = (f"{report.unread_tail_bytes} bytes of incomplete tail"
                 if report.unread_tail_bytes else "")
    lost_chunks = (f"{report.corrupt_chunk_count} unreadable chunks"
                   if report.corrupt_chunk_count else "")
    lost = " and ".join(x for x in (lost_tail, lost_chunks) if x) or "nothing"
    tail = "; the original was replaced." if dest == path else "; the original is unchanged."
    report.advice = (f"Recovered {kept} readable messages into {dest} (lost: {lost}). Use "
                     "the recovered file from now on" + tail)
    return report


def recover_unfinished(directory: Path) -> list[ArchiveReport]:
    """Recover every session file in ``directory`` whose writer died before finishing it.

    Meant for server start-up. Files held by a running writer, finished files and files that
    already have a ``.recovered.mcap`` copy are left alone.

    Args:
        directory: an archive directory.

    Returns:
        One report per file recovered.
    """
    directory = Path(directory).expanduser()
    if not directory.is_dir():
        return []
    reports = []
    for p in sorted(directory.glob("session-*.mcap")):
        if p.name.endswith(_RECOVERED_SUFFIX) or _default_recovered_path(p).exists():
            continue
        try:
            size = p.stat().st_size
            with open(p, "rb") as f:
                if size >= 2 * len(_MAGIC):
                    f.seek(size - len(_MAGIC))
                    if f.read(len(_MAGIC)) == _MAGIC:
                        continue
        except OSError:
            continue
        if _is_live(p):
            continue
        try:
            reports.append(check(p, recover=True))
        except ArchiveError as exc:
            _log.warning("could not recover %s: %s", p, exc)
    return reports


def run_check(
    path: Path,
    *,
    recover: bool = False,
    out: Path | None = None,
    as_json: bool = False,
    stdout: TextIO | None = None,
    stderr: TextIO | None = None,
) -> int:
    """The body of ``groundops archive check FILE [--recover] [--out FILE] [--json]``.

    Args:
        path: the file to check.
        recover: recover a truncated or corrupt file.
        out: destination of the recovered copy.
        as_json: print the report as one JSON object instead of text.
        stdout: where the report goes (default ``sys.stdout``).
        stderr: where errors go (default ``sys.stderr``).

    Returns:
        Exit code: 0 if the file is ok, still being written, or was recovered into an ok copy; 1 if
        it is truncated or corrupt (and not recovered); 2 if it could not be checked.
    """
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    try:
        report = check(path, recover=recover, out=out)
    except ArchiveError as exc:
        print(f"error: {exc}", file=stderr)
        return 2
    print(json.dumps(report.to_dict()) if as_json else report.text(), file=stdout)
    if report.status in ("ok", "writing") or report.recovered_status == "ok":
        return 0
    return 1


# --------------------------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------------------------


def bench_archive(n: int = 100_000, *, directory: Path | None = None) -> dict[str, Any]:
    """Measure archive write (and read-back) throughput.

    The load is ``n`` messages: 4 of every 5 are JSON parameter samples on 20 topics (about 150 B
    each), and 1 of every 5 is a 64-byte raw TM packet. All are queued as fast as one thread can.
    The run then stops the writer, which drains the queue and finishes the file, and reads
    everything back with :func:`iter_messages`. The payload is deterministic, with no randomness.

    Args:
        n: number of messages (>= 1).
        directory: where to write (default: a temporary directory, removed afterwards).

    Returns:
        ``{"bench": "archive", "figure": "write_rate", "value": messages/s, "unit": "msg/s", ...}``
        plus ``enqueue_rate_msg_per_s``, ``read_rate_msg_per_s``, ``bytes_per_message``,
        ``file_bytes``, ``chunks``, ``seconds``, ``messages`` and ``machine``.
    """
    if n < 1:
        raise ValueError("n must be >= 1")
    with tempfile.TemporaryDirectory(prefix="groundops-bench-") as tmp:
        target = Path(directory) if directory is not None else Path(tmp)
        writer = ArchiveWriter(target, session_name="bench", fsync_interval_s=None)
        writer.start()
        t0_ns = 1_700_000_000_000_000_000
        packet = bytes(range(64))
        t_start = time.perf_counter()
        for i in range(n):
            t = t0_ns + i * 1_000_000
            if i % 5 == 4:
                writer.write_raw("/tm/raw", packet[:4] + i.to_bytes(4, "big") + packet[8:], t)
            else:
                k = i % 20
                writer.write_json(
                    f"/parameters/P{k:02d}",
                    {"name": f"P{k:02d}", "value": 1000.0 + 0.25 * i, "raw": i & 0xFFFF,
                     "unit": "m", "onboard_time_ns": t - 1_250_000, "monitoring": "nominal"},
                    t,
                    schema_name="groundops.Parameter",
                )
        t_enqueued = time.perf_counter()
        writer.stop(timeout=600.0)
        t_done = time.perf_counter()
        read = sum(1 for _ in iter_messages([writer.path]))
        t_read = time.perf_counter()
        report = check(writer.path)
        if read != n or report.message_count != n:
            raise RuntimeError(f"benchmark lost messages: wrote {n}, read back {read}")
        size = writer.path.stat().st_size
    total = t_done - t_start
    return {
        "bench": "archive",
        "figure": "write_rate",
        "value": n / total,
        "unit": "msg/s",
        "messages": n,
        "seconds": total,
        "enqueue_rate_msg_per_s": n / (t_enqueued - t_start),
        "read_rate_msg_per_s": n / (t_read - t_done),
        "file_bytes": size,
        "bytes_per_message": size / n,
        "chunks": report.chunk_count,
        "machine": f"{platform.machine()} {platform.python_implementation()} "
                   f"{platform.python_version()}",
    }


def bench_archive_figures(n: int = 100_000) -> list[dict[str, Any]]:
    """:func:`bench_archive` split into one object per figure (for ``groundops bench archive``).

    Args:
        n: number of messages.

    Returns:
        Objects with ``bench``, ``figure``, ``value`` and ``unit``, plus ``messages`` and
        ``machine``.
    """
    r = bench_archive(n)
    ctx = {"messages": r["messages"], "machine": r["machine"]}
    return [
        {"bench": "archive", "figure": "write_rate", "value": r["value"], "unit": "msg/s", **ctx},
        {"bench": "archive", "figure": "enqueue_rate", "value": r["enqueue_rate_msg_per_s"],
         "unit": "msg/s", **ctx},
        {"bench": "archive", "figure": "read_rate", "value": r["read_rate_msg_per_s"],
         "unit": "msg/s", **ctx},
        {"bench": "archive", "figure": "bytes_per_message", "value": r["bytes_per_message"],
         "unit": "B/msg", **ctx},
    ]
