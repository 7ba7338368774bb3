"""The mission protocol: upload and download state machines, MISSION_* messages, item conversion.

Upload (MISSION_COUNT, then MISSION_REQUEST_INT / MISSION_ITEM_INT item by item): one transfer at a time;
an item not received within MIS_ITEM_TIMEOUT is re-requested, up to MIS_RETRIES times (from the third retry
alternating with the float MISSION_REQUEST); each item is checked as it comes, the whole mission is
validated into the store's staging copy and swapped in only when accepted, else the old mission stays. A
lost final ACK is repeated when the ground station repeats the last item. Download (MISSION_REQUEST_LIST,
then MISSION_REQUEST(_INT)) serves a snapshot of the items taken at the list request. MISSION_CLEAR_ALL,
MISSION_SET_CURRENT (queued by the bridge, run on the stack's thread) and MISSION_ITEM_REACHED (repeated
with the next REACHED_REPEATS MISSION_CURRENTs, as PX4) complete it. The three mission types go through
the same state machines, one transfer at a time: MISSION (checked item by item by
flightstack.mission.plan.check_item, then planned and checked for feasibility), FENCE and RALLY (checked
by flightstack.mission.zones: polygon vertices and circles, rally points), each into its own store.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flightstack.mavlink.link import REACHED_REPEATS, Link, Links
from flightstack.mavlink.vehicle import Severity, Telemetry, VehicleApi, VehicleUnavailableError
from flightstack.mission.items import MissionItem, MissionResult, MissionType, xy_from_int, xy_to_int
from flightstack.mission.plan import MissionError, StartPose, check_item
from flightstack.mission.zones import check_zone_item

__all__ = ["Missions", "item_from_msg", "MIS_ITEM_TIMEOUT", "MIS_RETRIES", "MIS_TIMEOUT"]

MIS_ITEM_TIMEOUT = 0.25  # [s] re-request a mission item after this long (MAVLink mission protocol)
MIS_RETRIES = 5
MIS_TIMEOUT = 1.5  # [s] default timeout of a transfer waiting for the other side
#: the announcement's name of each mission type
_NAMES = {MissionType.MISSION: "Mission", MissionType.FENCE: "Geofence", MissionType.RALLY: "Rally points"}


@dataclass
class _Upload:
    link: Link
    addr: tuple[str, int]
    sysid: int
    compid: int
    count: int
    items: list
    next: int = 0
    last: float = 0.0
    retries: int = 0
    mtype: int = MissionType.MISSION


def item_from_msg(m: object) -> MissionItem:
    """A MISSION_ITEM_INT (x, y scaled by the frame) or MISSION_ITEM as a MissionItem."""
    if m.get_type() == "MISSION_ITEM_INT":
        x, y = xy_from_int(m.frame, m.x), xy_from_int(m.frame, m.y)
    else:
        x, y = float(m.x), float(m.y)
    return MissionItem(
        seq=int(m.seq),
        frame=int(m.frame),
        command=int(m.command),
        param1=float(m.param1),
        param2=float(m.param2),
        param3=float(m.param3),
        param4=float(m.param4),
        x=x,
        y=y,
        z=float(m.z),
        autocontinue=int(m.autocontinue),
        current=int(m.current),
        mission_type=int(getattr(m, "mission_type", 0)),
    )


def item_to_msg(link: Link, it: MissionItem, src: tuple[int, int], current: int, as_int: bool) -> object:
    """A MissionItem as MISSION_ITEM_INT (``as_int``) or MISSION_ITEM addressed to ``src``."""
    if as_int:
        return link.mav.mission_item_int_encode(
            *src,
            it.seq,
            it.frame,
            it.command,
            current,
            it.autocontinue,
            it.param1,
            it.param2,
            it.param3,
            it.param4,
            xy_to_int(it.frame, it.x),
            xy_to_int(it.frame, it.y),
            it.z,
            it.mission_type,
        )
    return link.mav.mission_item_encode(
        *src,
        it.seq,
        it.frame,
        it.command,
        current,
        it.autocontinue,
        it.param1,
        it.param2,
        it.param3,
        it.param4,
        it.x,
        it.y,
        it.z,
        it.mission_type,
    )


class Missions:
    """The mission protocol against the vehicle's mission store (see module doc). Its state is guarded
    by the links' lock; ``telemetry()`` is the bridge's latest snapshot (the start pose of a mission
    uploaded in flight)."""

    def __init__(self, vehicle: VehicleApi, links: Links, telemetry: Callable[[], Telemetry | None]) -> None:
        self.vehicle = vehicle
        self.links = links
        self._lock = links.lock
        self._telemetry = telemetry
        self._generation = vehicle.mission_store.generation
        self._upload: _Upload | None = None
        # addr, count, result, t, mission type
        self._last_upload_ack: tuple[tuple[str, int], int, int, float, int] | None = None
        # addr -> (the items' snapshot, when last asked, their mission type)
        self._downloads: dict[tuple[str, int], tuple[tuple[MissionItem, ...], float, int]] = {}

    def _ack(
        self, link: Link, addr: tuple[str, int], sysid: int, compid: int, result: int, mtype: int = 0
    ) -> None:
        self.links.send(link, link.mav.mission_ack_encode(sysid, compid, int(result), mtype), addr)

    def _request_item(self, up: _Upload) -> None:
        # MISSION_REQUEST_INT as the spec recommends; from the 3rd retry alternate with the float form
        if up.retries >= 3 and up.retries % 2 == 1:
            msg = up.link.mav.mission_request_encode(up.sysid, up.compid, up.next, up.mtype)
        else:
            msg = up.link.mav.mission_request_int_encode(up.sysid, up.compid, up.next, up.mtype)
        self.links.send(up.link, msg, up.addr)

    # ------------------------------------------------------------------------------------ upload
    def count(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """MISSION_COUNT: start an upload (or ask again on a repeated count)."""
        now = self.vehicle.now()
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mtype not in _NAMES:
            self._ack(link, addr, *src, MissionResult.UNSUPPORTED, mtype)
            self.links.statustext(
                f"Mission type {mtype} not supported (mission, fence and rally)", Severity.WARNING, link, addr
            )
            return
        with self._lock:
            up = self._upload
            if up is not None and up.addr != addr and now - up.last < MIS_TIMEOUT:
                busy = True
            else:
                busy = False
                if (up is not None and up.addr == addr and up.count == m.count and up.next == 0
                        and up.mtype == mtype):
                    self._upload.last = now  # a repeated MISSION_COUNT: just ask again
                    self._request_item(up)
                    return
                self._upload = None
        if busy:
            self._ack(link, addr, *src, MissionResult.DENIED, mtype)
            self.links.statustext(
                "Mission upload denied: another transfer in progress", Severity.WARNING, link, addr
            )
            return
        store = self.vehicle.mission_store.of_type(mtype)
        if m.count == 0:
            try:
                store.clear()
            except VehicleUnavailableError as exc:
                self._ack(link, addr, *src, MissionResult.ERROR, mtype)
                self.links.statustext(f"{_NAMES[mtype]} clear failed: {exc}", Severity.ERROR, link, addr)
                return
            self._ack(link, addr, *src, MissionResult.ACCEPTED, mtype)
            return
        if m.count > store.max_items:
            self._ack(link, addr, *src, MissionResult.NO_SPACE, mtype)
            self.links.statustext(
                f"{_NAMES[mtype]} rejected: {m.count} items > {store.max_items}", Severity.WARNING, link, addr
            )
            return
        up = _Upload(link, addr, src[0], src[1], int(m.count), [None] * int(m.count), 0, now, 0, int(mtype))
        with self._lock:
            self._upload = up
            self._downloads.pop(addr, None)
        self._request_item(up)

    def item(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """MISSION_ITEM_INT / MISSION_ITEM of an upload."""
        now = self.vehicle.now()
        with self._lock:
            up = self._upload
            if up is None or up.addr != addr:
                last = self._last_upload_ack
                if last is not None and last[0] == addr and m.seq == last[1] - 1 and now - last[3] < 3.0:
                    resend = last[2]
                else:
                    resend = None
                up = None
        if up is None:
            if resend is not None:  # our ACK was lost and the GCS repeats the last item
                self._ack(link, addr, m.get_srcSystem(), m.get_srcComponent(), resend, last[4])
            return
        if getattr(m, "mission_type", 0) != up.mtype:
            return
        if m.seq != up.next:
            if m.seq >= up.count or m.seq < up.next - 1:
                return  # stale
            # the previous item again (our request was lost and the GCS repeated itself), or one out of
            # sequence: ask again for the expected item at once
            up.last = now
            self._request_item(up)
            return
        item = item_from_msg(m)
        name = _NAMES[up.mtype]
        try:
            if up.mtype == MissionType.MISSION:
                check_item(item)
            else:
                check_zone_item(item, up.mtype)
        except MissionError as exc:
            self._finish_upload(up, exc.result, f"{name} rejected: {exc.text}")
            return
        up.items[up.next] = item
        up.next += 1
        up.retries = 0
        up.last = now
        if up.next < up.count:
            self._request_item(up)
            return
        # complete: validate into the staging copy and swap only if accepted
        store = self.vehicle.mission_store.of_type(up.mtype)
        tel = self._telemetry()
        fallback = StartPose(np.array(tel.x), np.array(tel.R0)) if tel is not None else None
        # MIS_TKO_LAND_REQ 5 asks a landing item of a mission uploaded in the air
        landed = tel is None or tel.landed is not False
        try:
            chk = store.replace(up.items, fallback_start=fallback, landed=landed)
        except VehicleUnavailableError as exc:  # no answer within the reply deadline: nothing stored
            self._finish_upload(up, MissionResult.ERROR,
                                f"{name} upload failed: {exc}; kept the old {name.lower()}")
            return
        if chk.ok:
            self._finish_upload(up, MissionResult.ACCEPTED, "")
        else:
            self._finish_upload(up, chk.result, f"{name} rejected: {chk.text}")

    def _finish_upload(self, up: _Upload, result: int, text: str) -> None:
        with self._lock:
            if self._upload is up:
                self._upload = None
            self._last_upload_ack = (up.addr, up.count, int(result), self.vehicle.now(), up.mtype)
        self._ack(up.link, up.addr, up.sysid, up.compid, result, up.mtype)
        if text:
            self.links.statustext(text, Severity.WARNING, up.link, up.addr)
        elif result == MissionResult.ACCEPTED:
            self.links.statustext(f"{_NAMES[up.mtype]} accepted: {up.count} items", Severity.INFO, up.link,
                                  up.addr)

    def tick(self, now: float) -> None:
        """The transfers' timers (receive thread, vehicle clock): re-request items, expire downloads."""
        with self._lock:
            up = self._upload
            for a, (_, t0, _) in list(self._downloads.items()):
                if now - t0 > MIS_TIMEOUT:
                    del self._downloads[a]
        if up is None or now - up.last < MIS_ITEM_TIMEOUT:
            return
        if up.retries >= MIS_RETRIES:
            name = _NAMES[up.mtype]
            self._finish_upload(
                up,
                MissionResult.OPERATION_CANCELLED,
                f"{name} upload timed out waiting for item {up.next}; kept the old {name.lower()}",
            )
            return
        up.retries += 1
        up.last = now
        with self._lock:
            self.links.counters["mission_rerequests"] += 1
        self._request_item(up)

    # ---------------------------------------------------------------------------------- download
    def request_list(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """MISSION_REQUEST_LIST: the count, and a snapshot of the items for the requests to follow."""
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mtype not in _NAMES:
            self._ack(link, addr, *src, MissionResult.UNSUPPORTED, mtype)
            return
        items = self.vehicle.mission_store.of_type(mtype).items
        with self._lock:
            self._downloads[addr] = (items, self.vehicle.now(), int(mtype))
        self.links.send(link, link.mav.mission_count_encode(*src, len(items), mtype), addr)

    def request(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """MISSION_REQUEST_INT / MISSION_REQUEST: one item, in the form asked for."""
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mtype not in _NAMES:
            self._ack(link, addr, *src, MissionResult.UNSUPPORTED, mtype)
            return
        with self._lock:
            dl = self._downloads.get(addr)
            if dl is not None and dl[2] == mtype:
                self._downloads[addr] = (dl[0], self.vehicle.now(), dl[2])
            else:
                dl = None
        store = self.vehicle.mission_store.of_type(mtype)
        items = dl[0] if dl is not None else store.items
        if not 0 <= m.seq < len(items):
            self._ack(link, addr, *src, MissionResult.INVALID_SEQUENCE, mtype)
            return
        it = items[m.seq]
        current = 1 if mtype == MissionType.MISSION and it.seq == store.current else 0
        msg = item_to_msg(link, it, src, current, m.get_type() == "MISSION_REQUEST_INT")
        self.links.send(link, msg, addr)

    def ack_in(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """MISSION_ACK from the ground station: ends its download; cancels its upload."""
        with self._lock:
            self._downloads.pop(addr, None)
            up = self._upload
            if up is not None and up.addr == addr:
                self._upload = None  # the GCS cancelled its upload: the stored mission stays
                cancelled = True
            else:
                cancelled = False
        if cancelled:
            self.links.statustext(
                f"{_NAMES[up.mtype]} upload cancelled by the ground station; kept the old "
                f"{_NAMES[up.mtype].lower()}",
                Severity.WARNING,
                link,
                addr,
            )

    # ------------------------------------------------------------------------------ the rest
    def clear(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """MISSION_CLEAR_ALL of one mission type, or of all three (MAV_MISSION_TYPE_ALL)."""
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        types = list(_NAMES) if mtype == MissionType.ALL else [mtype] if mtype in _NAMES else []
        if not types:
            self._ack(link, addr, *src, MissionResult.UNSUPPORTED, mtype)
            return
        try:
            for t in types:
                self.vehicle.mission_store.of_type(t).clear()
        except VehicleUnavailableError as exc:
            self._ack(link, addr, *src, MissionResult.ERROR, mtype)
            self.links.statustext(f"Clear failed: {exc}", Severity.ERROR, link, addr)
            return
        self._ack(link, addr, *src, MissionResult.ACCEPTED, mtype)

    def set_current(self, link: Link, addr: tuple[str, int], m: object) -> None:
        """MISSION_SET_CURRENT (on the stack's thread), answered with MISSION_CURRENT."""
        ok, why = self.vehicle.set_mission_current(int(m.seq))
        if not ok:
            self.links.statustext(f"Set current refused: {why}", Severity.WARNING, link, addr)
        seq = self.vehicle.mission_store.current
        self.links.send(link, link.mav.mission_current_encode(seq, self.vehicle.mission_store.count), addr)

    def reached(self, tel: Telemetry) -> None:
        """On each poll: MISSION_ITEM_REACHED for the items reached since the last one (a new mission
        forgets the last one reached)."""
        gen = self.vehicle.mission_store.generation
        if gen != self._generation:  # a new mission: nothing of it reached yet
            self._generation = gen
            for lk in self.links:
                lk.reached_seq, lk.reached_repeats = -1, REACHED_REPEATS
        for seq in tel.mission_reached:
            self.links.send_all(lambda lk, s=seq: lk.mav.mission_item_reached_encode(int(s)))
            for lk in self.links:
                lk.reached_seq, lk.reached_repeats = int(seq), 0

    def mission_current_sent(self, lk: Link) -> None:
        """After each streamed MISSION_CURRENT: repeat the last MISSION_ITEM_REACHED (REACHED_REPEATS
        times)."""
        if lk.reached_seq >= 0 and lk.reached_repeats < REACHED_REPEATS:
            lk.reached_repeats += 1
            self.links.send(lk, lk.mav.mission_item_reached_encode(lk.reached_seq))
