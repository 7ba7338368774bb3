"""The parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET and PARAM_VALUE.

INT32 values travel bytewise in PARAM_VALUE's float (PX4's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE);
a PARAM_SET typed REAL32 for an INT32 parameter is read as a plain number. Reads are served on the
receive thread; PARAM_SET is queued by the bridge and runs on the stack's thread (:meth:`Parameters.set`).
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.mavlink.link import Link, Links
from flightstack.mavlink.vehicle import Severity, VehicleApi

MAV = mavlink2

__all__ = ["Parameters", "param_id"]

_INT_TYPES = {
    MAV.MAV_PARAM_TYPE_INT8,
    MAV.MAV_PARAM_TYPE_INT16,
    MAV.MAV_PARAM_TYPE_INT32,
    MAV.MAV_PARAM_TYPE_UINT8,
    MAV.MAV_PARAM_TYPE_UINT16,
    MAV.MAV_PARAM_TYPE_UINT32,
}


def param_id(m: object) -> str:
    pid = m.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("utf-8", "replace")
    return pid.split("\x00", 1)[0]


class Parameters:
    """The vehicle's parameter store over MAVLink (see module doc)."""

    def __init__(self, vehicle: VehicleApi, links: Links) -> None:
        self.vehicle = vehicle
        self.links = links

    def _value_msg(self, link: Link, name: str, value: float, index: int) -> object:
        store = self.vehicle.params
        d = store.definition(name)
        if d.ptype == "INT32":
            ptype = MAV.MAV_PARAM_TYPE_INT32
            fval = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            ptype = MAV.MAV_PARAM_TYPE_REAL32
            fval = float(value)
        return link.mav.param_value_encode(name.encode(), fval, ptype, len(store), index)

    def request_list(self, link: Link, addr: tuple[str, int], m: object = None) -> None:
        """PARAM_REQUEST_LIST: every parameter, one PARAM_VALUE each, to the peer that asked."""
        store = self.vehicle.params
        for i, (name, value) in enumerate(store.items()):
            self.links.send(link, self._value_msg(link, name, value, i), addr)

    def request_read(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """PARAM_REQUEST_READ by index, or by name when the index is negative."""
        store = self.vehicle.params
        try:
            if m.param_index >= 0:
                name, value = store.by_index(m.param_index)
            else:
                name = param_id(m)
                value = store.get(name)
        except (KeyError, IndexError):
            what = m.param_index if m.param_index >= 0 else repr(param_id(m))
            self.links.statustext(f"Parameter {what} unknown", Severity.WARNING, link, addr)
            return
        self.links.send(link, self._value_msg(link, name, value, store.index(name)), addr)

    def set(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """PARAM_SET (on the stack's thread): the value in force is echoed to the setter, and to every
        link when it changed."""
        store = self.vehicle.params
        name = param_id(m)
        if name not in store:
            self.links.statustext(f"Param set refused: {name!r} unknown", Severity.WARNING, link, addr)
            return
        raw = float(m.param_value)
        if m.param_type in _INT_TYPES:
            value: float = struct.unpack("<i", struct.pack("<f", raw))[0]
        else:
            value = raw
        ok, reason = store.set(name, value)
        if not ok:
            self.links.statustext(f"Param set refused: {reason}", Severity.WARNING, link, addr)
        # echo the value now in force (the old one when refused) to the setter, and to all on change
        msg = self._value_msg(link, name, store.get(name), store.index(name))
        if ok:
            for lk in self.links:
                self.links.send(lk, self._value_msg(lk, name, store.get(name), store.index(name)))
        else:
            self.links.send(link, msg, addr)
