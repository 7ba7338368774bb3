"""A streaming ULog (version 1) writer: PX4's flight-log format, read by pyulog, Flight Review,
PlotJuggler and QGroundControl.

Written from PX4's "ULog File Format" specification (docs.px4.io, dev_log/ulog_file_format).
pyulog (1.3) has ``ULog.write_ulog``, but it re-serialises a log already held in memory by a
``ULog`` object (all data at once, at the end): it cannot stream a flight, survive a crash, write
SYNC markers or dropouts, so this module is the writer and pyulog is the reader that checks it.

File layout, all little-endian, every message after the header as ``uint16 msg_size`` (payload
bytes), ``uint8 msg_type``, payload:

- header (16 bytes): magic ``ULog\\x01\\x12\\x35``, version 1, ``uint64`` start timestamp [us];
- definitions: FLAG_BITS 'B' (first, at offset 16), FORMAT 'F', INFO 'I', INFO_MULTIPLE 'M',
  PARAMETER 'P' (``int32_t`` or ``float``), PARAMETER_DEFAULT 'Q';
- data (from the first 'A', 'L' or 'C'): ADD_LOGGED_MSG 'A' (``multi_id``, ``msg_id``, name),
  DATA 'D' (``msg_id`` + the packed record), LOGGING 'L' / LOGGING_TAGGED 'C' (kernel log levels
  '0'..'7'), SYNC 'S' (8 magic bytes, periodic, for readers to resynchronise after corruption),
  DROPOUT 'O' (``uint16`` duration [ms] of records lost), and 'I' / 'M' / 'P' again.

Formats: every logged format starts with ``uint64_t timestamp`` [us] (added here; the spec needs a
timestamp field, monotonic per ``msg_id``). Records are packed without alignment (readers unpack
them packed, as pyulog does), so no padding is needed; fields named ``_padding*`` are honoured as
the spec says: written as zeros inside a record and left out of the record when trailing.

Robustness: the definitions are written synchronously when the data section starts and any
failure raises :class:`ULogOpenError`. From then on no I/O error is raised: records go to an
in-memory buffer handed, in chunks, to a writer thread (or written inline with ``threaded=False``).
A failed write (full disk, dead device) is counted, reported once through :mod:`logging` and the
optional ``on_error`` callback, and retried; while the backlog exceeds ``max_backlog_bytes`` data
records are dropped and a DROPOUT record marks the gap once writing catches up.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import re
import shutil
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

__all__ = [
    "ULOG_MAGIC",
    "SYNC_MAGIC",
    "ULOG_TYPES",
    "LOG_LEVELS",
    "DEFAULT_SYSTEM",
    "DEFAULT_CURRENT_SETUP",
    "ULogError",
    "ULogOpenError",
    "Field",
    "MessageFormat",
    "Subscription",
    "WriterStats",
    "ULogWriter",
    "log_level",
]

_log = logging.getLogger("flightstack.logger")

#: file magic (7 bytes) and format version (1 byte)
ULOG_MAGIC = b"ULog\x01\x12\x35"
ULOG_VERSION = 1
#: payload of a SYNC message
SYNC_MAGIC = bytes([0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12])

#: ULog basic type -> (struct code, size in bytes)
ULOG_TYPES: dict[str, tuple[str, int]] = {
    "int8_t": ("b", 1),
    "uint8_t": ("B", 1),
    "int16_t": ("h", 2),
    "uint16_t": ("H", 2),
    "int32_t": ("i", 4),
    "uint32_t": ("I", 4),
    "int64_t": ("q", 8),
    "uint64_t": ("Q", 8),
    "float": ("f", 4),
    "double": ("d", 8),
    "bool": ("?", 1),
    "char": ("s", 1),
}

#: kernel log levels of LOGGING messages (also MAVLink's MAV_SEVERITY numbers)
LOG_LEVELS: dict[str, int] = {
    "emerg": 0, "emergency": 0, "alert": 1, "crit": 2, "critical": 2, "err": 3, "error": 3,
    "warning": 4, "warn": 4, "notice": 5, "info": 6, "debug": 7,
}

#: PARAMETER_DEFAULT bits: system-wide default, default of the current configuration
DEFAULT_SYSTEM = 1 << 0
DEFAULT_CURRENT_SETUP = 1 << 1
_COMPAT_FLAG0_DEFAULT_PARAMETERS = 1 << 0

_MSG_MAX = 0xFFFF  # msg_size is a uint16
_TEXT_MAX = 1024  # bytes of a LOGGING text kept (PX4 keeps 128)
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_HDR = struct.Struct("<HB")
_INT32 = (-(1 << 31), (1 << 31) - 1)
_IOV_MAX = 512  # buffers per writev


class ULogError(ValueError):
    """A definition or call the ULog format cannot express (raised at set-up, never by I/O)."""


class ULogOpenError(OSError):
    """The log file cannot be created or its definitions written (unwritable folder, full disk)."""


def log_level(level: int | str) -> int:
    """A log level 0 (emergency) .. 7 (debug) from a number or a name ('err', 'warning', 'info'...)."""
    if isinstance(level, str):
        try:
            return LOG_LEVELS[level.lower()]
        except KeyError:
            raise ULogError(f"unknown log level {level!r}; one of {sorted(set(LOG_LEVELS))}") from None
    lv = int(level)
    if not 0 <= lv <= 7:
        raise ULogError(f"log level must be 0..7, got {level}")
    return lv


@dataclass(frozen=True)
class Field:
    """One field of a format: ULog basic ``type``, ``name``, ``count`` (0 scalar, n >= 1 array type[n])."""

    type: str
    name: str
    count: int = 0

    @property
    def is_padding(self) -> bool:
        return self.name.startswith("_padding")

    @property
    def size(self) -> int:
        return ULOG_TYPES[self.type][1] * max(1, self.count)

    def declaration(self) -> str:
        """``type name`` or ``type[count] name``, as in a FORMAT message."""
        return f"{self.type}[{self.count}] {self.name}" if self.count else f"{self.type} {self.name}"


def _as_field(f: Field | Sequence) -> Field:
    if isinstance(f, Field):
        fld = f
    elif len(f) == 2:
        fld = Field(str(f[0]), str(f[1]), 0)
    elif len(f) == 3:
        fld = Field(str(f[0]), str(f[1]), int(f[2]))
    else:
        raise ULogError(f"a field is (type, name) or (type, name, array_length), got {f!r}")
    if fld.type not in ULOG_TYPES:
        raise ULogError(f"field {fld.name!r}: unknown type {fld.type!r}; one of {list(ULOG_TYPES)}")
    if not _NAME_RE.match(fld.name):
        raise ULogError(f"invalid field name {fld.name!r}")
    if fld.count < 0:
        raise ULogError(f"field {fld.name!r}: negative array length")
    return fld


class MessageFormat:
    """A FORMAT definition and the packer of its DATA records.

    ``fields`` excludes the leading ``uint64_t timestamp`` [us], which every format gets. ``n_values``
    is how many values a record takes after the timestamp: one per scalar, ``count`` per array
    (char arrays take one ``str``/``bytes``), none for padding fields.
    """

    def __init__(self, name: str, fields: Iterable[Field | Sequence]) -> None:
        if not _NAME_RE.match(name):
            raise ULogError(f"invalid message name {name!r}")
        flds = [_as_field(f) for f in fields]
        if flds and flds[0].name == "timestamp":
            if flds[0] != Field("uint64_t", "timestamp", 0):
                raise ULogError(f"{name}: timestamp must be 'uint64_t timestamp' [us]")
            flds = flds[1:]
        names = [f.name for f in flds]
        if "timestamp" in names:
            raise ULogError(f"{name}: 'timestamp' must be the first field (it is added if absent)")
        if len(set(names)) != len(names):
            raise ULogError(f"{name}: duplicate field names")
        if not flds:
            raise ULogError(f"{name}: a format needs at least one field besides the timestamp")
        self.name = name
        self.fields: tuple[Field, ...] = tuple(flds)
        # trailing padding is declared but not written (spec: the record is shorter by its size)
        n_written = len(flds)
        while n_written and flds[n_written - 1].is_padding:
            n_written -= 1
        codes, n_values = ["Q"], 0
        for f in flds[:n_written]:
            code, _ = ULOG_TYPES[f.type]
            if f.is_padding:
                codes.append(f"{f.size}x")
            elif f.type == "char":
                codes.append(f"{max(1, f.count)}s")
                n_values += 1
            else:
                codes.append(f"{f.count}{code}" if f.count else code)
                n_values += max(1, f.count)
        self.n_values = n_values
        self.record = struct.Struct("<" + "".join(codes))
        self.record_size = self.record.size  # bytes of a DATA payload after msg_id (timestamp included)
        if 2 + self.record_size > _MSG_MAX:
            raise ULogError(f"{name}: record of {self.record_size} bytes exceeds a ULog message")

    def format_string(self) -> str:
        """``name:uint64_t timestamp;type field;...;`` (the FORMAT payload)."""
        return self.name + ":" + "".join(f.declaration() + ";" for f in
                                         (Field("uint64_t", "timestamp"), *self.fields))


class Subscription:
    """An ADD_LOGGED_MSG: ``msg_id`` for the DATA records of one instance (``multi_id``) of a format.

    ``pack(timestamp_us, *values)`` gives the whole DATA message (header included).
    """

    __slots__ = ("fmt", "msg_id", "multi_id", "pack")

    def __init__(self, fmt: MessageFormat, msg_id: int, multi_id: int) -> None:
        self.fmt = fmt
        self.msg_id = msg_id
        self.multi_id = multi_id
        full = struct.Struct("<HBH" + fmt.record.format[1:])
        self.pack = partial(full.pack, 2 + fmt.record_size, ord("D"), msg_id)


@dataclass
class WriterStats:
    """Counters of a writer. Bytes [B]; ``backlog_bytes`` is what waits to be written."""

    path: str
    bytes_written: int = 0
    bytes_discarded: int = 0
    records_written: int = 0
    records_dropped: int = 0
    dropouts: int = 0
    write_errors: int = 0
    last_error: str | None = None
    backlog_bytes: int = 0
    closed: bool = False
    close_timed_out: bool = False

    @property
    def ok(self) -> bool:
        """No write failed and nothing was dropped or discarded."""
        return not (self.write_errors or self.records_dropped or self.bytes_discarded)


def _typed_value(key: str, value: object, type_: str | None) -> tuple[str, bytes]:
    """(ULog type string, encoded value) of an INFO / PARAMETER value."""
    if type_ is None:
        if isinstance(value, str):
            type_ = "char"
        elif isinstance(value, bytes | bytearray):
            type_ = "uint8_t"
        elif isinstance(value, bool):
            type_ = "bool"
        elif isinstance(value, int) or hasattr(value, "__index__"):
            v = int(value)  # type: ignore[call-overload]
            type_ = "int32_t" if _INT32[0] <= v <= _INT32[1] else ("int64_t" if v < 0 else "uint64_t")
        elif isinstance(value, float) or hasattr(value, "__float__"):
            type_ = "double"
        else:
            raise ULogError(f"{key}: cannot log a value of type {type(value).__name__}")
    if type_ == "char":
        raw = str(value).encode("utf-8")
        return f"char[{len(raw)}]", raw
    if type_ == "uint8_t" and isinstance(value, bytes | bytearray):
        return f"uint8_t[{len(value)}]", bytes(value)
    if type_ not in ULOG_TYPES:
        raise ULogError(f"{key}: unknown type {type_!r}")
    code = ULOG_TYPES[type_][0]
    try:
        return type_, struct.pack("<" + code, value)
    except (struct.error, OverflowError) as e:
        raise ULogError(f"{key}: value {value!r} does not fit {type_}: {e}") from None


def _key_payload(type_str: str, key: str, raw: bytes) -> bytes:
    k = f"{type_str} {key}".encode()
    if len(k) > 255:
        raise ULogError(f"key {key!r} too long")
    return bytes([len(k)]) + k + raw


def _msg(msg_type: str, payload: bytes) -> bytes:
    if len(payload) > _MSG_MAX:
        raise ULogError(f"'{msg_type}' message of {len(payload)} bytes exceeds a ULog message")
    return _HDR.pack(len(payload), ord(msg_type)) + payload


def _parse_key(key: str) -> tuple[str | None, str]:
    """'uint32_t ver_sw_release' -> ('uint32_t', 'ver_sw_release'); 'sys_name' -> (None, 'sys_name')."""
    parts = key.split()
    if len(parts) == 2:
        t = parts[0].split("[")[0]
        return t, parts[1]
    return None, key


class ULogWriter:
    """Write one ULog file, streaming.

    Set-up (raises :class:`ULogError` / :class:`ULogOpenError`): construct (creates the file and
    checks free space), :meth:`add_format`, :meth:`add_info`, :meth:`add_info_multiple`,
    :meth:`add_parameter`, :meth:`add_parameter_default`, then :meth:`add_logged` for each topic
    instance (the first one writes the definitions). Formats must all be added before the data
    section starts; info and parameters may also come later.

    Running (never raises for I/O): :meth:`write_data`, :meth:`write_message`,
    :meth:`write_dropout`, :meth:`add_info` / :meth:`add_parameter` (changed values),
    :meth:`flush`, :meth:`close`.

    path: file to create (its folder must exist); exclusive: fail if it exists;
    start_timestamp_us: the header timestamp, start of logging [us] on the logging clock;
    threaded: hand full chunks to a writer thread (the caller never waits on the disk) or write
    them inline; chunk_bytes: buffer size handed on at a time [B]; max_backlog_bytes: buffered data
    beyond which data records are dropped [B]; sync_interval_us: SYNC spacing in log time [us]
    (each SYNC also hands the buffer on, bounding what a crash loses); retry_interval_s: wait
    between retries of a failed write [s]; min_free_bytes: free space required at open [B];
    on_error: called with a text when writing starts failing or recovers (from the writer
    thread when threaded).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        start_timestamp_us: int = 0,
        *,
        exclusive: bool = False,
        threaded: bool = False,
        chunk_bytes: int = 64 * 1024,
        max_backlog_bytes: int = 8 * 1024 * 1024,
        sync_interval_us: int = 1_000_000,
        retry_interval_s: float = 0.5,
        min_free_bytes: int = 0,
        on_error: Callable[[str], None] | None = None,
    ) -> None:
        self.path = Path(path)
        self.start_timestamp_us = int(start_timestamp_us)
        if not 0 <= self.start_timestamp_us < 1 << 64:
            raise ULogError("start timestamp must be a uint64 [us]")
        self._chunk_bytes = int(chunk_bytes)
        self._max_backlog = int(max_backlog_bytes)
        self._sync_interval = int(sync_interval_us)
        self._retry_s = float(retry_interval_s)
        self._on_error = on_error
        self._threaded = bool(threaded)
        self._fd = self._open(exclusive, int(min_free_bytes))
        self.stats = WriterStats(str(self.path))
        # set-up state
        self._formats: dict[str, MessageFormat] = {}
        self._defs: list[bytes] = []
        self._compat0 = 0
        self._info_keys: set[str] = set()
        self._subs: list[Subscription] = []
        self._data_started = False
        # running state (producer side)
        self._lock = threading.Lock()
        self._buf = bytearray()
        self._chunks: deque[bytes | memoryview] = deque()
        self._produced = 0  # bytes handed to _chunks (producer only)
        self._consumed = 0  # bytes written or discarded from _chunks (consumer only)
        self._next_sync = (self.start_timestamp_us + self._sync_interval) if self._sync_interval > 0 \
            else 1 << 64
        self._last_ts = self.start_timestamp_us
        self._dropping = False
        self._drop_start_ts = 0
        self._notes: list[str] = []  # LOGGING texts for the producer to add (from the consumer)
        # consumer side
        self._failing = False
        self._errors_in_streak = 0
        self._retry_at = 0.0
        self._closing = False
        self._closed = False
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------------------------ set-up
    def _open(self, exclusive: bool, min_free: int) -> int:
        folder = self.path.parent
        if not folder.is_dir():
            raise ULogOpenError(errno.ENOENT, f"cannot create flight log: folder {folder} does not exist",
                                str(self.path))
        if min_free > 0:
            try:
                free = shutil.disk_usage(folder).free
            except OSError as e:
                raise ULogOpenError(e.errno, f"cannot create flight log in {folder}: {e.strerror}",
                                    str(self.path)) from e
            if free < min_free:
                raise ULogOpenError(errno.ENOSPC, f"cannot create flight log in {folder}: only {free} bytes "
                                    f"free, {min_free} required (disk full?)", str(self.path))
        flags = os.O_WRONLY | os.O_CREAT | (os.O_EXCL if exclusive else os.O_TRUNC)
        flags |= getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(self.path, flags, 0o644)
        except OSError as e:
            raise ULogOpenError(e.errno, f"cannot create flight log {self.path}: {e.strerror}",
                                str(self.path)) from e
        header = ULOG_MAGIC + bytes([ULOG_VERSION]) + struct.pack("<Q", self.start_timestamp_us)
        try:
            self._write_all(fd, header)
        except OSError as e:
            with contextlib.suppress(OSError):
                os.close(fd)
            raise ULogOpenError(e.errno, f"cannot write flight log {self.path}: {e.strerror}",
                                str(self.path)) from e
        return fd

    @staticmethod
    def _write_all(fd: int, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            if n <= 0:
                raise OSError(errno.EIO, "short write")
            view = view[n:]

    def fileno(self) -> int:
        """The file descriptor being written."""
        return self._fd

    def _require_definitions(self, what: str) -> None:
        if self._data_started:
            raise ULogError(f"{what} must come before the data section (before the first add_logged)")

    def add_format(self, name: str, fields: Iterable[Field | Sequence]) -> MessageFormat:
        """Define a message: ``fields`` as (type, name) or (type, name, array_length) [0 = scalar];
        ``uint64_t timestamp`` [us] is put first. Returns the format (its ``n_values``)."""
        self._require_definitions("formats")
        if name in self._formats:
            raise ULogError(f"format {name!r} already defined")
        fmt = MessageFormat(name, fields)
        self._defs.append(_msg("F", fmt.format_string().encode("ascii")))
        self._formats[name] = fmt
        return fmt

    def _info_message(self, key: str, value: object, type_: str | None, multiple: bool,
                      continued: bool) -> bytes:
        kt, key = _parse_key(key)
        type_ = type_ or kt
        if type_ is None and key in ("ver_sw_release", "ver_os_release"):
            type_ = "uint32_t"
        if not _NAME_RE.match(key):
            raise ULogError(f"invalid info key {key!r}")
        tstr, raw = _typed_value(key, value, type_)
        payload = _key_payload(tstr, key, raw)
        return _msg("M", bytes([int(continued)]) + payload) if multiple else _msg("I", payload)

    def _emit_definition_or_data(self, message: bytes) -> None:
        if self._data_started:
            with self._lock:
                self._append(message)
        else:
            self._defs.append(message)

    def add_info(self, key: str, value: object, type_: str | None = None) -> None:
        """INFO 'I': ``key`` (or 'type key', e.g. 'uint32_t ver_sw_release') -> value, at most once.

        str -> char[n], int -> int32_t (int64_t / uint64_t when it does not fit), float -> double,
        bool -> bool, bytes -> uint8_t[n]; ver_sw_release / ver_os_release are uint32_t.
        """
        _, bare = _parse_key(key)
        if bare in self._info_keys:
            raise ULogError(f"info {bare!r} already written (an info key occurs at most once)")
        self._emit_definition_or_data(self._info_message(key, value, type_, False, False))
        self._info_keys.add(bare)

    def add_info_multiple(self, key: str, value: object, continued: bool = False,
                          type_: str | None = None) -> None:
        """INFO_MULTIPLE 'M': one more value of a list-valued key (``continued``: part of the previous)."""
        self._emit_definition_or_data(self._info_message(key, value, type_, True, continued))

    @staticmethod
    def _param_payload(name: str, value: object) -> bytes:
        if not _NAME_RE.match(name):
            raise ULogError(f"invalid parameter name {name!r}")
        if isinstance(value, bool) or (not isinstance(value, float) and hasattr(value, "__index__")):
            v = int(value)  # type: ignore[call-overload]
            if not _INT32[0] <= v <= _INT32[1]:
                raise ULogError(f"parameter {name}: {v} does not fit int32_t")
            return _key_payload("int32_t", name, struct.pack("<i", v))
        if isinstance(value, float) or hasattr(value, "__float__"):
            try:
                return _key_payload("float", name, struct.pack("<f", float(value)))  # type: ignore[arg-type]
            except OverflowError:
                raise ULogError(f"parameter {name}: {value} does not fit float") from None
        raise ULogError(f"parameter {name}: only int32 and float parameters exist, "
                        f"got {type(value).__name__}")

    def add_parameter(self, name: str, value: int | float) -> None:
        """PARAMETER 'P': int (bool) -> int32_t, float -> float (float32). In the data section it
        records a changed value at the current log time."""
        self._emit_definition_or_data(_msg("P", self._param_payload(name, value)))

    def add_parameter_default(self, name: str, value: int | float,
                              default_types: int = DEFAULT_SYSTEM) -> None:
        """PARAMETER_DEFAULT 'Q': default value(s) of a parameter; ``default_types`` a bitfield of
        DEFAULT_SYSTEM and DEFAULT_CURRENT_SETUP. Sets the compat flag DEFAULT_PARAMETERS."""
        if not 0 < default_types < 256:
            raise ULogError("default_types must be a non-zero uint8 bitfield")
        self._require_definitions("default parameters")
        self._defs.append(_msg("Q", bytes([default_types]) + self._param_payload(name, value)))
        self._compat0 |= _COMPAT_FLAG0_DEFAULT_PARAMETERS

    def _start_data(self) -> None:
        """Write the flag bits and the definitions, synchronously (raises ULogOpenError)."""
        flags = bytes([self._compat0]) + bytes(7) + bytes(8) + struct.pack("<3Q", 0, 0, 0)
        blob = _msg("B", flags) + b"".join(self._defs)
        try:
            self._write_all(self._fd, blob)
        except OSError as e:
            raise ULogOpenError(e.errno, f"cannot write flight log {self.path}: {e.strerror}",
                                str(self.path)) from e
        self.stats.bytes_written += 16 + len(blob)
        self._defs.clear()
        self._data_started = True
        if self._threaded:
            self._thread = threading.Thread(target=self._run, name=f"ulog-writer {self.path.name}",
                                            daemon=True)
            self._thread.start()

    def add_logged(self, name: str, multi_id: int = 0) -> Subscription:
        """ADD_LOGGED_MSG 'A': subscribe instance ``multi_id`` (0..255) of format ``name``; msg_ids
        count from 0. The first call writes the definitions (raises ULogOpenError if it cannot)."""
        if name not in self._formats:
            raise ULogError(f"no format {name!r}")
        if not 0 <= multi_id <= 255:
            raise ULogError("multi_id must be 0..255")
        if any(s.fmt.name == name and s.multi_id == multi_id for s in self._subs):
            raise ULogError(f"{name} instance {multi_id} already subscribed")
        if len(self._subs) > 0xFFFF:
            raise ULogError("too many subscriptions")
        if not self._data_started:
            self._start_data()
        sub = Subscription(self._formats[name], len(self._subs), multi_id)
        msg = _msg("A", struct.pack("<BH", multi_id, sub.msg_id) + name.encode("ascii"))
        with self._lock:
            self._append(msg)
        self._subs.append(sub)
        return sub

    # ---------------------------------------------------------------------------------- running
    def _append(self, message: bytes) -> None:
        """Add bytes to the buffer (lock held); hand it on when full."""
        self._buf += message
        if len(self._buf) >= self._chunk_bytes:
            self._rotate()

    def _rotate(self) -> None:
        """Queue the buffer for writing (lock held); start dropping when the backlog is too big."""
        if self._buf:
            buf, self._buf = self._buf, bytearray()
            self._chunks.append(buf)
            self._produced += len(buf)
            if self._produced - self._consumed > self._max_backlog and not self._dropping:
                self._dropping = True
                self._drop_start_ts = self._last_ts
        if self._threaded:
            self._wake.set()
        elif not self._closing:
            self._drain(final=False)

    def _resume(self, ts: int) -> bool:
        """While dropping: True (and a DROPOUT written) once the backlog is down to half its limit."""
        if not self._threaded:
            self._drain(final=False)  # inline mode: nothing else retries while records are dropped
        if self._produced - self._consumed > self._max_backlog // 2:
            return False
        self._dropping = False
        self._write_dropout_locked((ts - self._drop_start_ts) // 1000)
        return True

    def _write_dropout_locked(self, duration_ms: int) -> None:
        duration_ms = max(1, int(duration_ms))
        while duration_ms > 0:
            d = min(duration_ms, 0xFFFF)
            self._append(_HDR.pack(2, ord("O")) + struct.pack("<H", d))
            duration_ms -= d
        self.stats.dropouts += 1

    def _sync_locked(self, ts: int) -> None:
        self._append(_HDR.pack(8, ord("S")) + SYNC_MAGIC)
        if self._sync_interval > 0:
            self._next_sync = ts - ts % self._sync_interval + self._sync_interval
        self._rotate()

    def write_data(self, sub: Subscription, timestamp_us: int, values: Sequence) -> bool:
        """DATA 'D' of ``sub`` at ``timestamp_us`` [us] with ``sub.fmt.n_values`` values in field
        order (arrays flattened). False if the record was dropped (backlog) or the log is closed.

        Raises struct.error for values that do not fit the format (a caller error); the caller
        keeps timestamps monotonic per subscription.
        """
        if self._closing:
            return False
        rec = sub.pack(timestamp_us, *values)
        with self._lock:
            if self._dropping and not self._resume(timestamp_us):
                self.stats.records_dropped += 1
                return False
            if self._notes:
                self._flush_notes_locked()
            if timestamp_us > self._last_ts:
                self._last_ts = timestamp_us
            self._buf += rec
            self.stats.records_written += 1
            if timestamp_us >= self._next_sync:
                self._sync_locked(timestamp_us)
            elif len(self._buf) >= self._chunk_bytes:
                self._rotate()
        return True

    def _logging_message(self, level: int, text: str, ts: int, tag: int | None) -> bytes:
        raw = text.encode("utf-8")
        if len(raw) > _TEXT_MAX:
            raw = raw[:_TEXT_MAX].decode("utf-8", "ignore").encode("utf-8")
        lv = ord("0") + level
        if tag is None:
            return _msg("L", struct.pack("<BQ", lv, ts) + raw)
        return _msg("C", struct.pack("<BHQ", lv, int(tag), ts) + raw)

    def write_message(self, level: int | str, text: str, timestamp_us: int | None = None,
                      tag: int | None = None) -> bool:
        """LOGGING 'L' (or LOGGING_TAGGED 'C' with a uint16 ``tag``): ``level`` 0..7 or a name,
        at ``timestamp_us`` [us] (default: the latest log time). Text beyond 1024 bytes is cut.
        Never dropped by the backlog limit. Starts the data section if it has not started."""
        if self._closing:
            return False
        lv = log_level(level)
        if not self._data_started:
            self._start_data()
        with self._lock:
            ts = self._last_ts if timestamp_us is None else int(timestamp_us)
            self._append(self._logging_message(lv, text, ts, tag))
        return True

    def _flush_notes_locked(self) -> None:
        notes, self._notes = self._notes, []
        for n in notes:
            self._append(self._logging_message(3, n, self._last_ts, None))

    def write_dropout(self, duration_ms: int) -> None:
        """DROPOUT 'O': ``duration_ms`` [ms] of records lost (longer gaps as several messages)."""
        with self._lock:
            self._write_dropout_locked(duration_ms)

    def write_sync(self) -> None:
        """SYNC 'S' now (they are also written every ``sync_interval_us`` of log time)."""
        with self._lock:
            self._sync_locked(self._last_ts)

    # --------------------------------------------------------------------------------- consumer
    def _report(self, text: str, level: int = logging.ERROR) -> None:
        _log.log(level, "%s", text)
        if self._on_error is not None:
            try:
                self._on_error(text)
            except Exception:  # noqa: BLE001 - a callback must not stop the writer
                _log.exception("flight log on_error callback failed")

    def _drain(self, final: bool) -> None:
        """Write queued chunks (consumer side). On an error: keep the unwritten rest for a retry,
        or discard everything when ``final``."""
        if self._failing and not final and time.monotonic() < self._retry_at:
            return
        chunks = self._chunks
        while chunks:
            batch = [chunks[k] for k in range(min(len(chunks), _IOV_MAX))]
            try:
                n = os.writev(self._fd, batch) if len(batch) > 1 else os.write(self._fd, batch[0])
            except OSError as e:
                self.stats.write_errors += 1
                self.stats.last_error = f"[Errno {e.errno}] {e.strerror}"
                self._errors_in_streak += 1
                if not self._failing:
                    self._failing = True
                    self._report(f"flight log {self.path}: write failed ({self.stats.last_error}); "
                                 f"buffering up to {self._max_backlog} bytes, then dropping records; "
                                 "the flight goes on")
                self._retry_at = time.monotonic() + self._retry_s
                if final:
                    while chunks:
                        self.stats.bytes_discarded += len(chunks[0])
                        self._consumed += len(chunks.popleft())
                return
            self.stats.bytes_written += n
            self._consumed += n
            while n > 0:  # advance over what was written; keep the rest of a partly written chunk
                size = len(chunks[0])
                if n >= size:
                    chunks.popleft()
                    n -= size
                else:
                    chunks[0] = memoryview(chunks[0])[n:]
                    n = 0
            if self._failing:
                self._failing = False
                msg = (f"flight log {self.path}: writing resumed after {self._errors_in_streak} failed "
                       f"attempts ({self.stats.last_error}); "
                       f"{self.stats.records_dropped} records dropped so far")
                self._errors_in_streak = 0
                self._notes.append(msg)
                self._report(msg, logging.WARNING)

    def _run(self) -> None:
        while True:
            self._wake.wait(timeout=self._retry_s)
            self._wake.clear()
            closing = self._closing
            self._drain(final=closing)
            if closing and not self._chunks:
                return

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Hand the buffer on and wait until the backlog is written (at most ``timeout_s`` [s] when
        threaded). True if nothing is left to write."""
        with self._lock:
            if self._notes:
                self._flush_notes_locked()
            self._rotate()
        if self._threaded and self._thread is not None:
            deadline = time.monotonic() + timeout_s
            while self._chunks and time.monotonic() < deadline and not self._failing:
                self._wake.set()
                time.sleep(0.001)
        return not self._chunks and not self._buf

    def close(self, timeout_s: float = 5.0) -> WriterStats:
        """Write what is buffered (one attempt per chunk), fsync and close the file; never raises.
        Returns the stats; data that could not be written counts in ``bytes_discarded``."""
        if self._closed:
            return self.stats
        if not self._data_started:
            try:
                self._start_data()
            except ULogOpenError as e:
                self.stats.write_errors += 1
                self.stats.last_error = str(e)
        with self._lock:
            if self._notes:
                self._flush_notes_locked()
            self._closing = True
            if self._buf:
                buf, self._buf = self._buf, bytearray()
                self._chunks.append(buf)
                self._produced += len(buf)
        if self._thread is not None:
            self._wake.set()
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                self.stats.close_timed_out = True
                self._report(f"flight log {self.path}: writer did not finish within {timeout_s} s")
        else:
            self._drain(final=True)
        if not self.stats.close_timed_out:
            with contextlib.suppress(OSError):
                os.fsync(self._fd)
            with contextlib.suppress(OSError):
                os.close(self._fd)
        self._closed = True
        self.stats.closed = True
        self.stats.backlog_bytes = self._produced - self._consumed
        return self.stats

    @property
    def backlog_bytes(self) -> int:
        """Bytes buffered and not yet written [B]."""
        return self._produced - self._consumed + len(self._buf)

    @property
    def last_timestamp_us(self) -> int:
        """The latest timestamp written [us]."""
        return self._last_ts

    @property
    def subscriptions(self) -> tuple[Subscription, ...]:
        return tuple(self._subs)

    def __enter__(self) -> ULogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
