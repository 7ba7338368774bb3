"""How a message is declared: field by field, with dtype, shape, unit and frame (PX4's ``msg/*.msg``).

A message is a slotted dataclass decorated with :func:`message` (a top-level message with an id
and a schema version) or :func:`record` (an element type of a list field). Every field is declared
with one of the helpers below, which carry the schema into the dataclass field's metadata::

    @message(id=30, version=1)
    class ActuatorCommand(Message):
        t: float = scalar("f8", "s", "-", "stack time of the command")
        u: np.ndarray = array("f8", (3, 3), "N m", "TA_i", "row i: ^i u_i")

The declaration is the single source of truth: the binary layout (``flightstack.msg.codec``), the
schema fingerprint checked at decode and the documentation table (:func:`schema_table`) are all
derived from it. Units come from :data:`UNITS`, frames from :data:`FRAMES`.
"""

from __future__ import annotations

import dataclasses
import enum
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

__all__ = [
    "FRAMES",
    "UNITS",
    "FieldSpec",
    "MessageSpec",
    "Message",
    "message",
    "record",
    "scalar",
    "array",
    "sub",
    "text",
    "records",
    "registry",
    "message_types",
    "schema_table",
    "schema_markdown",
    "messages_equal",
]

#: Frame vocabulary of the schema ("A<-B" is a rotation matrix mapping B coordinates to A).
FRAMES: dict[str, str] = {
    "ENU": "inertial frame I of the paper: E1 east, E2 north, E3 up (gravity -g E3)",
    "body0": "body-0 frame 0: e1 right, e2 forward (along leg 3), e3 up (RFU)",
    "body0_d": "desired body-0 frame 0_d of a pose setpoint",
    "TA_i": "frame of thrusting assembly i (row i), e3 along the propeller axis",
    "gimbal_i": "the two gimbal angles and the spin angle of TA i (flightstack.model.gimbal_angles)",
    "ENU<-body0": "rotation ^I R_0: body-0 coordinates to inertial",
    "ENU<-body0_d": "rotation ^I R_{0_d}: desired body-0 coordinates to inertial",
    "body0<-TA_i": "rotation ^0 R_i of row i: TA-i coordinates to body 0",
    "ENU<-TA_i": "rotation ^I R_i of row i: TA-i coordinates to inertial",
    "NED<-FRD_d": "A.6's ZYX Euler angles [yaw, pitch, roll] of the desired body FRD in local NED",
    "-": "not a spatial quantity (time, index, counter, flag, text)",
}

#: Unit vocabulary of the schema (SI; "1" is dimensionless).
UNITS: frozenset[str] = frozenset({
    "s", "m", "m/s", "m/s^2", "m/s^3", "rad", "rad/s", "rad/s^2", "deg", "deg/s", "deg/s^2", "N", "N m",
    "1", "count", "bool", "enum", "bitfield", "text",
})

_DTYPES: dict[str, str] = {  # schema dtype -> struct code
    "f8": "d", "f4": "f", "u8": "Q", "i8": "q", "u4": "I", "i4": "i", "u2": "H", "i2": "h",
    "u1": "B", "i1": "b", "?": "?",
}

_KINDS = ("scalar", "array", "message", "text", "records")


@dataclass(frozen=True)
class FieldSpec:
    """One field of a message.

    name: attribute name; kind: "scalar" | "array" | "message" | "text" | "records";
    dtype: numpy dtype of a scalar or array (None otherwise); shape: array shape (() for scalars);
    unit: one of UNITS; frame: one of FRAMES; doc: meaning; optional: may be None (its bytes are
    then absent); truth: simulator truth, for logging and metrics only, never for flying;
    type: message/record class of a "message" or "records" field; enum: IntEnum/IntFlag of an
    integer scalar (decoded into it).
    """

    name: str
    kind: str
    dtype: np.dtype | None
    shape: tuple[int, ...]
    unit: str
    frame: str
    doc: str
    optional: bool = False
    truth: bool = False
    type: Any = None
    enum: type[enum.IntEnum] | type[enum.IntFlag] | None = None

    def canonical(self) -> str:
        """The part of the field that determines the wire format and its meaning (for the hash)."""
        parts = [self.name, self.kind, self.dtype.str if self.dtype is not None else "",
                 "x".join(map(str, self.shape)), self.unit, self.frame, str(int(self.optional))]
        if self.enum is not None:
            parts.append(self.enum.__name__ + "{" + ",".join(f"{m.name}={int(m.value)}"
                                                             for m in self.enum) + "}")
        if self.type is not None:
            parts.append("(" + self.type.SPEC.canonical() + ")")
        return ":".join(parts)


@dataclass(frozen=True)
class MessageSpec:
    """A message's schema: name, id (None for a record), version, fields, doc."""

    name: str
    id: int | None
    version: int
    fields: tuple[FieldSpec, ...]
    doc: str
    truth: bool = False

    def canonical(self) -> str:
        return f"{self.name}/{self.version}[" + ";".join(f.canonical() for f in self.fields) + "]"

    @property
    def fingerprint(self) -> int:
        """CRC-32 of the canonical schema; a sender and a receiver must agree on it."""
        return zlib.crc32(self.canonical().encode())

    def field(self, name: str) -> FieldSpec:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"{self.name} has no field {name!r}")


class Message:
    """Base of all messages (slotted dataclasses made by :func:`message` or :func:`record`)."""

    __slots__ = ()
    SPEC: ClassVar[MessageSpec]

    def encode(self) -> bytes:
        """Header + payload (``flightstack.msg.codec.encode``)."""
        return _CODEC.encode(self)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview) -> Any:
        """Decode ``data`` and check that it holds this message type (else DecodeError)."""
        return _CODEC.decode(data, cls)


# --- the codec's place -----------------------------------------------------------------------
# The codec (flightstack.msg.codec) is generated from the schema, so it sits above this module and
# plugs itself in when it is imported (the package flightstack.msg imports it first): its encode and
# decode serve Message.encode / Message.decode, and its register builds the codec of every type
# declared, before and after.
def _no_codec(*_args: Any) -> Any:
    raise RuntimeError("flightstack.msg.codec is not imported (import flightstack.msg)")


class _CodecHooks:
    encode: Callable[..., bytes] = staticmethod(_no_codec)
    decode: Callable[..., Any] = staticmethod(_no_codec)
    register: Callable[[type], None] | None = None


_CODEC = _CodecHooks()
_DECLARED: list[type] = []  # every message and record type, in declaration order


def install_codec(encode: Callable[..., bytes], decode: Callable[..., Any],
                  register: Callable[[type], None]) -> None:
    """Called once by ``flightstack.msg.codec``: ``encode(msg)``, ``decode(data, cls)`` and
    ``register(cls)``, the last applied at once to every type declared so far."""
    _CODEC.encode, _CODEC.decode, _CODEC.register = encode, decode, register
    for cls in _DECLARED:
        register(cls)


# --- field helpers ---------------------------------------------------------------------------
def _check_unit_frame(unit: str, frame: str) -> None:
    if unit not in UNITS:
        raise ValueError(f"unit {unit!r} is not in flightstack.msg.schema.UNITS")
    if frame not in FRAMES:
        raise ValueError(f"frame {frame!r} is not in flightstack.msg.schema.FRAMES")


def _meta(**kw: Any) -> dict[str, Any]:
    return {"flightstack.msg": kw}


def scalar(dtype: str, unit: str, frame: str, doc: str, *,
           enum: type[enum.IntEnum] | type[enum.IntFlag] | None = None) -> Any:
    """A scalar field (dtype one of f8 f4 u8 i8 u4 i4 u2 i2 u1 i1 ?); default 0 / False."""
    if dtype not in _DTYPES:
        raise ValueError(f"dtype {dtype!r} is not one of {sorted(_DTYPES)}")
    _check_unit_frame(unit, frame)
    if enum is not None:
        default: Any = enum(0)
    else:
        default = False if dtype == "?" else (0.0 if dtype[0] == "f" else 0)
    return dataclasses.field(default=default, metadata=_meta(
        kind="scalar", dtype=dtype, shape=(), unit=unit, frame=frame, doc=doc, enum=enum))


def array(dtype: str, shape: tuple[int, ...], unit: str, frame: str, doc: str, *,
          optional: bool = False, truth: bool = False) -> Any:
    """A fixed-shape array field; default zeros (None when optional)."""
    if dtype not in _DTYPES:
        raise ValueError(f"dtype {dtype!r} is not one of {sorted(_DTYPES)}")
    _check_unit_frame(unit, frame)
    shape = tuple(int(n) for n in shape)
    dt = np.dtype("<" + dtype if dtype != "?" else "?")
    meta = _meta(kind="array", dtype=dtype, shape=shape, unit=unit, frame=frame, doc=doc,
                 optional=optional, truth=truth)
    if optional:
        return dataclasses.field(default=None, metadata=meta)
    return dataclasses.field(default_factory=lambda: np.zeros(shape, dt), metadata=meta)


def sub(msg_type: type[Message], doc: str, *, optional: bool = False, truth: bool = False) -> Any:
    """A nested message (fixed layout, no optional or variable fields of its own); default a
    default-constructed one (None when optional). Units and frames are its fields'."""
    meta = _meta(kind="message", type=msg_type, unit="-", frame="-", doc=doc, optional=optional,
                 truth=truth)
    if optional:
        return dataclasses.field(default=None, metadata=meta)
    return dataclasses.field(default_factory=msg_type, metadata=meta)


def text(doc: str) -> Any:
    """A UTF-8 string field (variable length); default ""."""
    return dataclasses.field(default="", metadata=_meta(kind="text", unit="text", frame="-", doc=doc))


def records(rec_type: type[Message], doc: str) -> Any:
    """A list of records of one :func:`record` type (variable length); default []."""
    return dataclasses.field(default_factory=list, metadata=_meta(
        kind="records", type=rec_type, unit="-", frame="-", doc=doc))


# --- decorators ------------------------------------------------------------------------------
_REGISTRY: dict[int, type[Message]] = {}
_NAMES: dict[str, type[Message]] = {}


def _build_spec(cls: type, mid: int | None, version: int, truth: bool) -> MessageSpec:
    specs = []
    for f in dataclasses.fields(cls):
        m = f.metadata.get("flightstack.msg")
        if m is None:
            raise TypeError(f"{cls.__name__}.{f.name}: declare it with scalar/array/sub/text/records")
        kind = m["kind"]
        dtype = None
        if kind in ("scalar", "array"):
            dtype = np.dtype("<" + m["dtype"] if m["dtype"] != "?" else "?")
        mtype = m.get("type")
        if kind == "message":
            s = mtype.SPEC
            if s.id is None:
                raise TypeError(f"{cls.__name__}.{f.name}: a nested message must be a @message type")
            if any(g.optional or g.kind in ("text", "records") for g in _leaves(s)):
                raise TypeError(f"{cls.__name__}.{f.name}: {s.name} has optional or variable fields")
        if kind == "records" and mtype.SPEC.id is not None:
            raise TypeError(f"{cls.__name__}.{f.name}: list elements must be a @record type")
        specs.append(FieldSpec(
            name=f.name, kind=kind, dtype=dtype, shape=tuple(m.get("shape", ())), unit=m["unit"],
            frame=m["frame"], doc=m["doc"], optional=bool(m.get("optional", False)),
            truth=bool(m.get("truth", False)), type=mtype, enum=m.get("enum")))
    return MessageSpec(cls.__name__, mid, int(version), tuple(specs), (cls.__doc__ or "").strip(), truth)


def _leaves(spec: MessageSpec) -> Iterator[FieldSpec]:
    for f in spec.fields:
        if f.kind == "message":
            yield f
            yield from _leaves(f.type.SPEC)
        else:
            yield f


def _finish(cls: type, mid: int | None, version: int, truth: bool) -> type:
    if not issubclass(cls, Message):
        raise TypeError(f"{cls.__name__} must derive from flightstack.msg.Message")
    cls = dataclass(slots=True, eq=False)(cls)
    cls.SPEC = _build_spec(cls, mid, version, truth)
    _DECLARED.append(cls)
    if _CODEC.register is not None:
        _CODEC.register(cls)
    return cls


def message(id: int, version: int, *, truth: bool = False) -> Callable[[type], type]:  # noqa: A002
    """Declare a top-level message type: wire id (1..65535, unique) and schema version (bump it
    whenever the layout or a unit/frame changes; the fingerprint check catches a forgotten bump)."""
    if not 0 < id < 65536:
        raise ValueError(f"message id {id} out of 1..65535")

    def wrap(cls: type) -> type:
        if id in _REGISTRY:
            raise ValueError(f"message id {id} of {cls.__name__} already used by {_REGISTRY[id].__name__}")
        if cls.__name__ in _NAMES:
            raise ValueError(f"message name {cls.__name__} already declared")
        out = _finish(cls, id, version, truth)
        _REGISTRY[id] = out
        _NAMES[out.__name__] = out
        return out

    return wrap


def record(version: int = 1) -> Callable[[type], type]:
    """Declare an element type of a ``records`` (list) field: no id, no optional fields."""

    def wrap(cls: type) -> type:
        out = _finish(cls, None, version, False)
        if any(f.optional or f.kind == "message" for f in out.SPEC.fields):
            raise TypeError(f"record {cls.__name__}: only scalar, array and text fields")
        return out

    return wrap


def registry() -> dict[int, type[Message]]:
    """Message id -> message class, for every declared top-level message."""
    return dict(_REGISTRY)


def message_types() -> list[type[Message]]:
    """All declared top-level message classes, in id order."""
    return [_REGISTRY[k] for k in sorted(_REGISTRY)]


# --- documentation ---------------------------------------------------------------------------
def schema_table(msg_type: type[Message] | None = None) -> list[dict[str, Any]]:
    """One row per leaf field (nested messages flattened with dotted names): message, field,
    kind, dtype, shape, unit, frame, optional, truth, doc, and the enum's member names."""
    types = [msg_type] if msg_type is not None else message_types()
    rows: list[dict[str, Any]] = []

    def walk(spec: MessageSpec, prefix: str, top: str, optional: bool, truth: bool) -> None:
        for f in spec.fields:
            path = prefix + f.name
            if f.kind in ("message", "records"):
                walk(f.type.SPEC, path + ("." if f.kind == "message" else "[]."), top,
                     optional or f.optional, truth or f.truth or f.type.SPEC.truth)
                continue
            rows.append({
                "message": top, "field": path, "kind": f.kind,
                "dtype": f.dtype.str if f.dtype is not None else "utf-8",
                "shape": f.shape, "unit": f.unit, "frame": f.frame,
                "optional": optional or f.optional, "truth": truth or f.truth, "doc": f.doc,
                "enum": [m.name for m in f.enum] if f.enum is not None else None,
            })

    for t in types:
        walk(t.SPEC, "", t.SPEC.name, False, t.SPEC.truth)
    return rows


def schema_markdown() -> str:
    """The message reference as Markdown (``python -m flightstack.msg`` prints it)."""
    out = ["# Messages", "", "Frames: " + "; ".join(f"`{k}` {v}" for k, v in FRAMES.items()), ""]
    for t in message_types():
        s = t.SPEC
        out += [f"## {s.name} (id {s.id}, version {s.version}, fingerprint {s.fingerprint:08x})", "",
                s.doc, "", "| field | dtype | shape | unit | frame | meaning |", "|---|---|---|---|---|---|"]
        for r in schema_table(t):
            flags = "".join([" (optional)" if r["optional"] else "", " (truth)" if r["truth"] else ""])
            doc = r["doc"] + flags + (f" [{', '.join(r['enum'])}]" if r["enum"] else "")
            shape = "x".join(map(str, r["shape"])) or "1"
            out.append(f"| {r['field']} | {r['dtype']} | {shape} | {r['unit']} | `{r['frame']}` | {doc} |")
        out.append("")
    return "\n".join(out)


def messages_equal(a: Any, b: Any) -> bool:
    """Field-by-field equality of two messages; NaN equals NaN (dataclass ``==`` is off)."""
    if type(a) is not type(b):
        return False
    if a is None:
        return True
    for f in a.SPEC.fields:
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.kind == "array":
            if (x is None) != (y is None):
                return False
            if x is None:
                continue
            x, y = np.asarray(x), np.asarray(y)
            if x.shape != y.shape:
                return False
            if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f" and y.dtype.kind == "f"):
                return False
        elif f.kind == "message":
            if not messages_equal(x, y):
                return False
        elif f.kind == "records":
            if len(x) != len(y) or not all(messages_equal(p, q) for p, q in zip(x, y, strict=True)):
                return False
        elif f.kind == "scalar" and isinstance(x, float) and isinstance(y, float):
            if not (x == y or (x != x and y != y)):
                return False
        elif x != y:
            return False
    return True
