"""Parameters: the MAVLink parameter protocol (read, set, list), PX4's way.

PX4 sends an INT32 parameter's bytes in PARAM_VALUE's float field (bytewise, not converted), so a
value is decoded by its type, and a set is encoded so. The type of each parameter seen is kept, so
a set needs no read first once it is known. A set the vehicle answers with the old value raises
:class:`ParamRefusedError` with the vehicle's reason.
"""

from __future__ import annotations

import math
import struct
import time

from gcs.dialect import mavlink
from gcs.errors import GcsTimeoutError, ParamRefusedError
from gcs.link import Link
from gcs.progress import progress_bar

__all__ = ["Parameters"]

#: while a list is incomplete, how long a silence lasts before the missing ones are asked for [s]
_LIST_GAP_S = 0.3


def _pid(m: object) -> str:
    """PARAM_VALUE's name, without its NUL padding."""
    pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("utf-8", "replace")
    return pid.split("\x00", 1)[0]


def _decode(m: object) -> float:
    """PARAM_VALUE's value (INT32 decoded bytewise)."""
    if m.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
    return float(m.param_value)


class Parameters(Link):
    """A link that reads and sets the vehicle's parameters (see module doc)."""

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)
        self._param_types: dict[str, int] = {}

    def param_get(self, name: str, timeout: float = 1.0) -> float:
        """A parameter's value (INT32 values decoded bytewise, as PX4 sends them)."""
        with self.expect(["PARAM_VALUE"], lambda m: _pid(m) == name) as w:
            for _ in range(self.retries + 1):
                self.send("param_request_read", self.target_system, self.target_component, name.encode(), -1)
                m = w.get(timeout)
                if m is not None:
                    self._param_types[name] = m.param_type
                    return _decode(m)
        reason = self._recent_reason(time.monotonic() - (self.retries + 1) * timeout, 0.0)
        raise GcsTimeoutError(f"parameter {name}: no PARAM_VALUE" + (f" ({reason})" if reason else ""))

    def param_set(self, name: str, value: float, timeout: float = 1.0) -> float:
        """Set a parameter; returns the value in force. ParamRefusedError (with the reason) if the vehicle
        keeps the old value."""
        ptype = self._param_types.get(name)
        if ptype is None:
            self.param_get(name, timeout)
            ptype = self._param_types[name]
        if ptype == mavlink.MAV_PARAM_TYPE_INT32:
            if float(value) != int(float(value)):
                raise ParamRefusedError(f"{name} is an integer parameter, got {value}")
            wire = struct.unpack("<f", struct.pack("<i", int(float(value))))[0]
        else:
            wire = float(value)
        since = time.monotonic()
        with self.expect(["PARAM_VALUE"], lambda m: _pid(m) == name) as w:
            for _ in range(self.retries + 1):
                self.send("param_set", self.target_system, self.target_component, name.encode(), wire, ptype)
                m = w.get(timeout)
                if m is not None:
                    break
            else:
                raise GcsTimeoutError(f"parameter {name}: no PARAM_VALUE after set")
        got = _decode(m)
        want = float(int(float(value))) if ptype == mavlink.MAV_PARAM_TYPE_INT32 else float(value)
        if not math.isclose(got, want, rel_tol=1e-6, abs_tol=1e-9):
            raise ParamRefusedError(f"{name} = {value} refused, still {got:g}: {self._recent_reason(since)}")
        return got

    def param_list(self, timeout: float = 3.0, progress: bool | None = None) -> dict[str, float]:
        """All parameters (PARAM_REQUEST_LIST, then the missing ones by index)."""
        progress = self.progress if progress is None else progress
        got: dict[int, tuple[str, float]] = {}
        count = None
        bar = None
        with self.expect(["PARAM_VALUE"]) as w:
            self.send("param_request_list", self.target_system, self.target_component)
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and (count is None or len(got) < count):
                m = w.get(_LIST_GAP_S)
                if m is None:
                    self._ask_again(count, got)
                    continue
                count = m.param_count
                if bar is None:
                    bar = progress_bar(count, "params", progress)
                if m.param_index not in got and 0 <= m.param_index < count:
                    got[m.param_index] = (_pid(m), _decode(m))
                    self._param_types[_pid(m)] = m.param_type
                    if bar is not None:
                        bar.update(1)
        if bar is not None:
            bar.close()
        if count is None or len(got) < count:
            raise GcsTimeoutError(f"parameter list incomplete: {len(got)} of {count}")
        return {name: v for _, (name, v) in sorted(got.items())}

    def _ask_again(self, count: int | None, got: dict[int, tuple[str, float]]) -> None:
        """After a silence: the whole list again if its length is unknown, else each missing index."""
        if count is None:
            self.send("param_request_list", self.target_system, self.target_component)
            return
        for i in range(count):
            if i not in got:
                self.send("param_request_read", self.target_system, self.target_component, b"", i)
