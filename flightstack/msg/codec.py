"""Compact binary serialisation of messages, generated from their schema.

Wire format (little endian)::

    header (16 bytes): magic b"TC" | message id u16 | schema version u16 | presence u16
                       | payload length u32 | schema fingerprint u32 (CRC-32 of the schema)
    payload: required fixed fields | each present optional field (bit k of presence) | variable fields

Inside a fixed block the scalars come first (one ``struct``), then the arrays in C order, both
sorted by item size (largest first) so that every float64 lands 8-byte aligned; a block is padded
to a multiple of 8 bytes. Nested messages are flattened into their parent's block. Variable
fields (text, lists of records) follow in declaration order: text as u32 length + UTF-8, lists
as u32 count + each record's own fixed block and variable fields.

The encoder and decoder of each message type are generated Python functions (as PX4 generates
C headers from ``msg/*.msg``), so the cost is a few hundred ns per array. Decoded arrays are
writable views into one private copy of the payload. Decode checks magic, id, version,
fingerprint, length, the presence bits and every bound; it raises :class:`DecodeError` with a
clear message on anything malformed. It does not check finiteness: NaN passes through.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightstack.msg.schema import FieldSpec, Message, MessageSpec, install_codec

__all__ = ["DecodeError", "EncodeError", "encode", "decode", "peek_header", "Header", "HEADER_SIZE", "MAGIC"]

MAGIC = b"TC"
_HDR = struct.Struct("<2sHHHII")
HEADER_SIZE = _HDR.size  # 16
_U32 = struct.Struct("<I")
_CODES = {"f8": "d", "f4": "f", "u8": "Q", "i8": "q", "u4": "I", "i4": "i", "u2": "H", "i2": "h",
          "u1": "B", "i1": "b", "b1": "?"}


class DecodeError(ValueError):
    """A payload is not a valid encoding of a known message (the message says what is wrong)."""


class EncodeError(ValueError):
    """A message cannot be encoded (wrong shape, a value out of its dtype's range, ...)."""


@dataclass(frozen=True)
class Header:
    """The decoded 16-byte header."""

    magic: bytes
    msg_id: int
    version: int
    presence: int
    length: int
    fingerprint: int


def peek_header(data: bytes | bytearray | memoryview) -> Header:
    """The header of an encoded message, checked only for size and magic."""
    if len(data) < HEADER_SIZE:
        raise DecodeError(f"{len(data)} bytes is shorter than the {HEADER_SIZE}-byte header")
    h = Header(*_HDR.unpack_from(data, 0))
    if h.magic != MAGIC:
        raise DecodeError(f"bad magic {h.magic!r} (expected {MAGIC!r}): not a flightstack message")
    return h


# --- code generation -------------------------------------------------------------------------
@dataclass
class _Slot:
    path: str          # attribute path relative to the group's root object, e.g. "imu.gyro"
    spec: FieldSpec


class _Codec:
    """Generated encoder/decoder of one message or record type."""

    def __init__(self, cls: type[Message]) -> None:
        self.cls = cls
        spec: MessageSpec = cls.SPEC
        self.spec = spec
        self.id = spec.id
        self.version = spec.version
        self.fingerprint = spec.fingerprint
        self.name = spec.name
        self.groups: list[tuple[FieldSpec | None, list[_Slot]]] = []  # (optional field or None, slots)
        required: list[_Slot] = []
        self.var_fields: list[FieldSpec] = []
        optional: list[FieldSpec] = []
        for f in spec.fields:
            if f.kind in ("text", "records"):
                self.var_fields.append(f)
            elif f.optional:
                optional.append(f)
            else:
                required.extend(_flatten(f, f.name))
        if len(optional) > 16:
            raise TypeError(f"{self.name}: at most 16 optional fields")
        self.groups.append((None, required))
        for f in optional:
            self.groups.append((f, _flatten(f, "") if f.kind == "message" else [_Slot("", f)]))
        self.variable = bool(self.var_fields)
        self.presence_mask = (1 << (len(self.groups) - 1)) - 1
        self._gen()
        self.group_len = [_group_layout(slots)[2] for _, slots in self.groups]
        self._fixed_len: dict[int, int] = {}

    def fixed_len(self, presence: int) -> int:
        n = self._fixed_len.get(presence)
        if n is None:
            n = self.group_len[0] + sum(self.group_len[k + 1] for k in range(len(self.groups) - 1)
                                        if presence >> k & 1)
            self._fixed_len[presence] = n
        return n

    def _gen(self) -> None:
        env: dict[str, Any] = {"ND": np.ndarray, "_coerce": _coerce, "_enc_text": _enc_text,
                               "_dec_text": _dec_text, "_enc_records": _enc_records,
                               "_dec_records": _dec_records, "Struct": struct.Struct}
        consts: dict[str, str] = {}

        def const(value: Any, hint: str) -> str:
            key = repr(value) if not isinstance(value, type | _Codec) else f"{hint}{id(value)}"
            if isinstance(value, np.dtype):
                key = "dtype" + value.str
            name = consts.get(key)
            if name is None:
                name = f"{hint}{len(consts)}"
                consts[key] = name
                env[name] = value
            return name

        enc = ["def enc(msg, parts):", "    presence = 0"]
        dec = ["def dec(buf, o, presence):"]
        values: dict[str, str] = {}  # full attribute path -> local variable in dec
        for gi, (opt, slots) in enumerate(self.groups):
            scal, arrs, glen = _group_layout(slots)
            ind = "    "
            root = "msg"
            if opt is not None:
                bit = 1 << (gi - 1)
                enc += [f"    g = msg.{opt.name}", "    if g is not None:", f"        presence |= {bit}"]
                dec += [f"    if presence & {bit}:"]
                ind = "        "
                root = "g"
            if scal:
                fmt = "<" + "".join(_CODES[_dcode(s.spec)] for s in scal) + "x" * _pad(_ssize(scal))
                S = const(struct.Struct(fmt), "S")
                args = ", ".join(_attr(root, s.path) for s in scal)
                enc.append(f"{ind}parts.append({S}.pack({args}))")
                names = [_var(opt, s.path) for s in scal]
                lhs = ", ".join(names) + ("," if len(names) == 1 else "")
                dec.append(f"{ind}{lhs} = {S}.unpack_from(buf, o)")
                for s, n in zip(scal, names, strict=True):
                    if s.spec.enum is not None:
                        dec.append(f"{ind}{n} = {const(s.spec.enum, 'E')}({n})")
                    values[_full(opt, s.path)] = n
            off = _ssize(scal) + _pad(_ssize(scal))
            for s in arrs:
                dt = const(s.spec.dtype, "D")
                sh = const(s.spec.shape, "SH")
                label = f"{self.name}.{_full(opt, s.path)}"
                enc += [f"{ind}a = {_attr(root, s.path)}",
                        f"{ind}if a.__class__ is not ND or a.dtype is not {dt} or a.shape != {sh}:",
                        f"{ind}    a = _coerce(a, {dt}, {sh}, {label!r})",
                        f"{ind}parts.append(a.tobytes())"]
                n = _var(opt, s.path)
                dec.append(f"{ind}{n} = ND({sh}, {dt}, buf, o + {off})")
                values[_full(opt, s.path)] = n
                off += s.spec.dtype.itemsize * int(np.prod(s.spec.shape, dtype=np.int64))
            tail = glen - off
            if tail:
                enc.append(f"{ind}parts.append({const(bytes(tail), 'PAD')})")
            if glen:
                dec.append(f"{ind}o += {glen}")
            # build nested objects of this group (deepest first)
            if opt is not None and opt.kind == "message":
                dec.append(f"{ind}{_var(opt, '')} = {self._ctor(opt.type, opt.name, values, const)}")
                dec.append(f"    else:\n        {_var(opt, '')} = None")
            elif opt is not None:
                dec.append(f"    else:\n        {_var(opt, '')} = None")
            values_opt = _var(opt, "") if opt is not None else None
            if opt is not None:
                values[opt.name] = values_opt
        for f in self.var_fields:
            if f.kind == "text":
                enc.append(f"    _enc_text(msg.{f.name}, parts, {self.name + '.' + f.name!r})")
                dec.append(f"    v_{f.name}, o = _dec_text(buf, o, {self.name + '.' + f.name!r})")
            else:
                c = const(_codec_of(f.type), "C")
                enc.append(f"    _enc_records({c}, msg.{f.name}, parts, {self.name + '.' + f.name!r})")
                dec.append(f"    v_{f.name}, o = _dec_records({c}, buf, o, {self.name + '.' + f.name!r})")
            values[f.name] = f"v_{f.name}"
        enc.append("    return presence")
        dec.append(f"    return {self._ctor(self.cls, '', values, const)}, o")
        src = "\n".join(enc) + "\n\n" + "\n".join(dec) + "\n"
        self.source = src
        exec(compile(src, f"<flightstack.msg codec {self.name}>", "exec"), env)  # noqa: S102
        self.enc = env["enc"]
        self.dec = env["dec"]

    def _ctor(self, cls: type[Message], prefix: str, values: dict[str, str], const: Any) -> str:
        """Constructor expression of ``cls`` at attribute path ``prefix`` from decoded locals."""
        args = []
        for f in cls.SPEC.fields:
            path = f"{prefix}.{f.name}" if prefix else f.name
            if f.kind == "message" and not (prefix == "" and f.optional):
                if path in values:  # optional sub-message already built
                    args.append(values[path])
                else:
                    args.append(self._ctor(f.type, path, values, const))
            else:
                args.append(values[path])
        return f"{const(cls, 'K')}({', '.join(args)})"


def _dcode(f: FieldSpec) -> str:
    return "b1" if f.dtype.kind == "b" else f.dtype.str[1:]


def _flatten(f: FieldSpec, path: str) -> list[_Slot]:
    if f.kind != "message":
        return [_Slot(path, f)]
    out: list[_Slot] = []
    for g in f.type.SPEC.fields:
        out.extend(_flatten(g, f"{path}.{g.name}" if path else g.name))
    return out


def _group_layout(slots: list[_Slot]) -> tuple[list[_Slot], list[_Slot], int]:
    """(scalars, arrays, length) of a fixed block, each list sorted by item size, largest first."""
    scal = sorted((s for s in slots if s.spec.kind == "scalar"), key=lambda s: -s.spec.dtype.itemsize)
    arrs = sorted((s for s in slots if s.spec.kind == "array"), key=lambda s: -s.spec.dtype.itemsize)
    n = _ssize(scal)
    n += _pad(n)
    n += sum(s.spec.dtype.itemsize * int(np.prod(s.spec.shape, dtype=np.int64)) for s in arrs)
    return scal, arrs, n + _pad(n)


def _ssize(scal: list[_Slot]) -> int:
    return sum(s.spec.dtype.itemsize for s in scal)


def _pad(n: int) -> int:
    return -n % 8


def _attr(root: str, path: str) -> str:
    return f"{root}.{path}" if path else root


def _full(opt: FieldSpec | None, path: str) -> str:
    if opt is None:
        return path
    return f"{opt.name}.{path}" if path else opt.name


def _var(opt: FieldSpec | None, path: str) -> str:
    return "v_" + _full(opt, path).replace(".", "__")


def _coerce(a: Any, dtype: np.dtype, shape: tuple[int, ...], label: str) -> np.ndarray:
    """Slow path of the encoder: convert to ``dtype`` and check the shape and the value range."""
    try:
        arr = np.asarray(a)
    except Exception as e:  # noqa: BLE001
        raise EncodeError(f"{label}: not an array ({e})") from None
    if arr.shape != shape:
        raise EncodeError(f"{label}: expected shape {shape}, got {arr.shape}")
    if arr.dtype == dtype:
        return arr
    if dtype.kind in "iub":
        if arr.dtype.kind not in "iub":
            raise EncodeError(f"{label}: expected {dtype} values, got {arr.dtype}")
        out = arr.astype(dtype)
        if dtype.kind != "b" and not np.array_equal(out, arr):
            raise EncodeError(f"{label}: values out of the range of {dtype}")
        return out
    if arr.dtype.kind not in "biuf":
        raise EncodeError(f"{label}: expected numbers, got {arr.dtype}")
    return arr.astype(dtype)


def _enc_text(s: Any, parts: list, label: str) -> None:
    if not isinstance(s, str):
        raise EncodeError(f"{label}: expected str, got {type(s).__name__}")
    b = s.encode("utf-8")
    parts.append(_U32.pack(len(b)))
    parts.append(b)


def _dec_text(buf: bytearray, o: int, label: str) -> tuple[str, int]:
    if o + 4 > len(buf):
        raise DecodeError(f"{label}: payload ends inside the text length")
    (n,) = _U32.unpack_from(buf, o)
    o += 4
    if o + n > len(buf):
        raise DecodeError(f"{label}: text of {n} bytes runs past the payload end")
    try:
        return bytes(buf[o:o + n]).decode("utf-8"), o + n
    except UnicodeDecodeError as e:
        raise DecodeError(f"{label}: text is not UTF-8 ({e})") from None


def _enc_records(codec: _Codec, items: Any, parts: list, label: str) -> None:
    try:
        items = list(items)
    except TypeError:
        raise EncodeError(f"{label}: expected a list of {codec.name}") from None
    parts.append(_U32.pack(len(items)))
    for r in items:
        if type(r) is not codec.cls:
            raise EncodeError(f"{label}: expected {codec.name} items, got {type(r).__name__}")
        codec.enc(r, parts)


def _dec_records(codec: _Codec, buf: bytearray, o: int, label: str) -> tuple[list, int]:
    if o + 4 > len(buf):
        raise DecodeError(f"{label}: payload ends inside the list count")
    (n,) = _U32.unpack_from(buf, o)
    o += 4
    least = codec.group_len[0] + 4 * len(codec.var_fields)
    if n * least > len(buf) - o:
        raise DecodeError(f"{label}: {n} items cannot fit in the {len(buf) - o} bytes left")
    out = []
    for _ in range(n):
        if o + codec.group_len[0] > len(buf):
            raise DecodeError(f"{label}: payload ends inside an item")
        r, o = codec.dec(buf, o, 0)
        out.append(r)
    return out, o


_CODECS: dict[type, _Codec] = {}
_BY_ID: dict[int, _Codec] = {}


def _codec_of(cls: type) -> _Codec:
    c = _CODECS.get(cls)
    if c is None:
        raise TypeError(f"{cls.__name__} is not a declared message type")
    return c


def _register_codec(cls: type[Message]) -> None:
    c = _Codec(cls)
    _CODECS[cls] = c
    if c.id is not None:
        _BY_ID[c.id] = c


# --- public API --------------------------------------------------------------------------------
def encode(msg: Message) -> bytes:
    """Header + payload of ``msg`` (a declared top-level message). Raises EncodeError naming the
    field on a wrong shape, a non-number or an integer out of range."""
    c = _CODECS.get(msg.__class__)
    if c is None or c.id is None:
        raise EncodeError(f"{type(msg).__name__} is not a declared top-level message")
    parts: list = [b""]
    try:
        presence = c.enc(msg, parts)
    except EncodeError:
        raise
    except (struct.error, TypeError, ValueError, AttributeError, OverflowError) as e:
        raise EncodeError(f"{c.name}: {_diagnose(c, msg) or e}") from None
    n = c.fixed_len(presence) if not c.variable else sum(map(len, parts))
    parts[0] = _HDR.pack(MAGIC, c.id, c.version, presence, n, c.fingerprint)
    return b"".join(parts)


def _diagnose(c: _Codec, msg: Any) -> str | None:
    """Name the first scalar field that its struct code refuses (error path only)."""
    for _, slots in c.groups:
        for s in slots:
            if s.spec.kind != "scalar":
                continue
            obj = msg
            try:
                for p in s.path.split("."):
                    obj = getattr(obj, p)
                struct.pack("<" + _CODES[_dcode(s.spec)], obj)
            except AttributeError:
                return None
            except (struct.error, TypeError, OverflowError) as e:
                return f"field {s.path}={obj!r}: {e}"
    return None


def decode(data: bytes | bytearray | memoryview, expected: type[Message] | None = None) -> Any:
    """The message encoded in ``data``; ``expected`` (a message class) also checks the type.

    Raises DecodeError on a short buffer, bad magic, unknown id, version or fingerprint mismatch,
    a length that disagrees with the header or the layout, unknown presence bits, a bad enum
    value or malformed text/list. NaN and inf pass through."""
    n = len(data)
    if n < HEADER_SIZE:
        raise DecodeError(f"{n} bytes is shorter than the {HEADER_SIZE}-byte header")
    magic, mid, ver, presence, plen, fp = _HDR.unpack_from(data, 0)
    if magic != MAGIC:
        raise DecodeError(f"bad magic {magic!r} (expected {MAGIC!r}): not a flightstack message")
    c = _BY_ID.get(mid)
    if c is None:
        raise DecodeError(f"unknown message id {mid}")
    if expected is not None and c.cls is not expected:
        raise DecodeError(f"expected {expected.__name__}, got {c.name} (id {mid})")
    if ver != c.version:
        raise DecodeError(f"{c.name}: schema version {ver}, this build has version {c.version}")
    if fp != c.fingerprint:
        raise DecodeError(f"{c.name}: schema fingerprint {fp:08x} != {c.fingerprint:08x} at the same "
                          f"version {ver} (the schema changed without a version bump)")
    if plen != n - HEADER_SIZE:
        raise DecodeError(f"{c.name}: header says {plen} payload bytes, got {n - HEADER_SIZE}")
    if presence & ~c.presence_mask:
        raise DecodeError(f"{c.name}: unknown optional-field bits {presence & ~c.presence_mask:#x}")
    need = c.fixed_len(presence)
    if c.variable:
        if plen < need:
            raise DecodeError(f"{c.name}: payload of {plen} bytes is shorter than its fixed part ({need})")
    elif plen != need:
        raise DecodeError(f"{c.name}: payload of {plen} bytes, the layout needs {need}")
    buf = bytearray(data)
    try:
        msg, o = c.dec(buf, HEADER_SIZE, presence)
    except DecodeError:
        raise
    except (struct.error, TypeError, ValueError, IndexError) as e:
        raise DecodeError(f"{c.name}: malformed payload ({e})") from None
    if o != n:
        raise DecodeError(f"{c.name}: {n - o} trailing bytes after the last field")
    return msg


install_codec(encode, decode, _register_codec)
