"""Random messages for round-trip and fuzz tests (every field filled from its schema)."""

from __future__ import annotations

import enum
from typing import Any

import numpy as np

from flightstack.msg.schema import FieldSpec, Message

__all__ = ["random_message"]

_ALPHABET = list("abcxyz ÄéΩ→✓_-0123456789")


def random_message(cls: type[Message], rng: np.random.Generator, *, optional: bool | None = None) -> Any:
    """An instance of ``cls`` with random contents: floats standard normal, integers over their
    dtype's whole range, enums a random member, text random Unicode, lists of 0-4 records.
    Optional fields are present when ``optional`` is True, absent when False, random when None."""
    kw = {}
    for f in cls.SPEC.fields:
        if f.optional and (optional is False or (optional is None and rng.random() < 0.5)):
            kw[f.name] = None
            continue
        kw[f.name] = _value(f, rng, optional)
    return cls(**kw)


def _value(f: FieldSpec, rng: np.random.Generator, optional: bool | None) -> Any:
    if f.kind == "message":
        return random_message(f.type, rng, optional=optional)
    if f.kind == "records":
        return [random_message(f.type, rng, optional=optional) for _ in range(int(rng.integers(0, 5)))]
    if f.kind == "text":
        return "".join(rng.choice(_ALPHABET, size=int(rng.integers(0, 40))))
    if f.kind == "scalar" and f.enum is not None:
        members = list(f.enum)
        if issubclass(f.enum, enum.IntFlag):
            value = 0
            for m in members:
                if rng.random() < 0.5:
                    value |= int(m)
            return f.enum(value)
        return members[int(rng.integers(0, len(members)))]
    return _numbers(f, rng)


def _numbers(f: FieldSpec, rng: np.random.Generator) -> Any:
    dt = f.dtype
    shape = f.shape
    if dt.kind == "f":
        a = rng.standard_normal(shape).astype(dt)
    elif dt.kind == "b":
        a = rng.random(shape) < 0.5
    else:
        info = np.iinfo(dt)
        a = rng.integers(info.min, info.max, size=shape, dtype=dt, endpoint=True)
    if f.kind == "scalar":
        return a.item()
    return a
