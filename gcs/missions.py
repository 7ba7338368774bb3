"""Missions: the MAVLink mission protocol (upload, download, clear) and flying a mission (start, then
MISSION_ITEM_REACHED in order).

Upload: MISSION_COUNT, then the vehicle asks for each item (MISSION_REQUEST_INT, or MISSION_REQUEST
for the float form) and ends with MISSION_ACK. Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then
each item by MISSION_REQUEST_INT, then our MISSION_ACK. Inside a transfer a request that is not
answered within ``item_timeout`` is repeated (up to 5 times); a failed transfer is retried up to
``retries`` times, as ground stations do. A refused mission raises :class:`MissionRejectedError`
with the vehicle's reason and is not retried: the stored mission stays as it was. Each transfer is of
one mission type (``mission_type``: 0 the mission, 1 the geofence, 2 the rally points); a QGC
``.plan`` (gcs.planfile) goes up and comes down as all three (:meth:`Missions.upload_plan`,
:meth:`Missions.download_plan`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from gcs.commands import Commands
from gcs.dialect import mavlink
from gcs.errors import GcsError, GcsTimeoutError, MissionRejectedError
from gcs.link import Link, Waiter
from gcs.progress import progress_bar

__all__ = ["MissionItem", "Missions"]

#: MAV_FRAMEs whose x, y are latitude and longitude (MISSION_ITEM_INT: degE7)
_GLOBAL = {0, 3, 5, 6}
#: MAV_FRAMEs whose x, y are local metres (MISSION_ITEM_INT: 1e-4 m)
_LOCAL = {1, 4}
#: how often an unanswered message of a transfer is repeated before the attempt fails
_REPEATS = 5


def _xy_scale(frame: int) -> float:
    """MISSION_ITEM_INT's x, y per unit of MissionItem's x, y in ``frame``."""
    return 1e7 if frame in _GLOBAL else (1e4 if frame in _LOCAL else 1.0)


@dataclass(frozen=True)
class MissionItem:
    """A mission item with physical x, y (deg in global frames, m in local ones) and z [m]."""

    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: int = 1
    current: int = 0

    def xy_int(self) -> tuple[int, int]:
        """x, y as MISSION_ITEM_INT carries them (unset, NaN: 0)."""
        s = _xy_scale(self.frame)
        x = 0 if not math.isfinite(self.x) else int(round(self.x * s))
        y = 0 if not math.isfinite(self.y) else int(round(self.y * s))
        return x, y

    @staticmethod
    def from_msg(m: object) -> MissionItem:
        """The item of a MISSION_ITEM_INT or MISSION_ITEM message."""
        if m.get_type() == "MISSION_ITEM_INT":
            s = _xy_scale(m.frame)
            x, y = m.x / s, m.y / s
        else:
            x, y = float(m.x), float(m.y)
        return MissionItem(
            int(m.frame),
            int(m.command),
            float(m.param1),
            float(m.param2),
            float(m.param3),
            float(m.param4),
            x,
            y,
            float(m.z),
            int(m.autocontinue),
            int(m.current),
        )


class _Upload:
    """One upload attempt: MISSION_COUNT, then the item each request asks for, until MISSION_ACK.

    The last message sent is kept (``_last``) and repeated when the vehicle stays silent for
    ``item_timeout`` s, up to ``_REPEATS`` times in a row."""

    def __init__(self, link: Link, items: list[MissionItem], item_timeout: float, bar: object | None,
                 mtype: int = 0) -> None:
        self.link, self.items, self.item_timeout, self.bar = link, items, item_timeout, bar
        self.mtype = mtype
        self.sent: set[int] = set()
        self.since = time.monotonic()
        self._last: tuple = ()

    def run(self) -> None:
        with self.link.expect(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], self._for_us) as w:
            self._send("mission_count", len(self.items), self.mtype)
            while not self._answer(self._next(w)):
                pass

    def _for_us(self, m: object) -> bool:
        """A message of this transfer's mission type addressed to us (or to all)."""
        ours = getattr(m, "mission_type", 0) == self.mtype
        return ours and m.target_system in (0, self.link.conn.mav.srcSystem)

    def _send(self, name: str, *args: object) -> None:
        self._last = (name, self.link.target_system, self.link.target_component, *args)
        self.link.send(*self._last)

    def _next(self, w: Waiter) -> object:
        """The vehicle's next message, repeating ours while it is silent; GcsTimeoutError at the end."""
        for _ in range(_REPEATS):
            m = w.get(self.item_timeout)
            if m is not None:
                return m
            self.link.send(*self._last)
        m = w.get(self.item_timeout)
        if m is None:
            raise GcsTimeoutError(f"mission upload: no request after item {max(self.sent, default=-1)}")
        return m

    def _answer(self, m: object) -> bool:
        """Answer a request with its item; True once the vehicle accepted the whole mission."""
        if m.get_type() == "MISSION_ACK":
            if m.type != mavlink.MAV_MISSION_ACCEPTED:
                raise MissionRejectedError(m.type, self.link._recent_reason(self.since))
            # an ACK before every item went out is a stale one, of an earlier attempt
            return not self.items or len(self.sent) == len(self.items)
        if 0 <= m.seq < len(self.items):
            self._send_item(m.seq, as_int=m.get_type() == "MISSION_REQUEST_INT")
        return False

    def _send_item(self, seq: int, as_int: bool) -> None:
        it = self.items[seq]
        x, y = it.xy_int() if as_int else (it.x, it.y)
        self._send(
            "mission_item_int" if as_int else "mission_item", seq, it.frame, it.command, it.current,
            it.autocontinue, it.param1, it.param2, it.param3, it.param4, x, y, it.z, self.mtype,
        )  # fmt: skip
        if seq not in self.sent:
            self.sent.add(seq)
            if self.bar is not None:
                self.bar.update(1)


class Missions(Commands):
    """A link that transfers and flies missions (see module doc)."""

    def upload_mission(
        self,
        items: Sequence[MissionItem],
        retries: int | None = None,
        item_timeout: float = 0.5,
        progress: bool | None = None,
        mission_type: int = 0,
    ) -> float:
        """Upload ``items`` of ``mission_type`` (MISSION_ITEM_INT; MISSION_ITEM when asked with
        MISSION_REQUEST).

        Each request is awaited ``item_timeout`` s, then the last message is repeated (5 times); a failed
        transfer is retried up to ``retries`` times. Raises MissionRejectedError when the vehicle refuses the
        mission (not retried: the stored mission stays as it was). Returns the transfer time [s].
        """
        retries = self.retries if retries is None else retries
        progress = self.progress if progress is None else progress
        last_err: Exception | None = None
        t0 = time.monotonic()
        for _attempt in range(retries + 1):
            try:
                self._upload_once(list(items), item_timeout, progress, mission_type)
                return time.monotonic() - t0
            except MissionRejectedError as exc:
                if exc.result != mavlink.MAV_MISSION_OPERATION_CANCELLED:
                    raise
                last_err = exc
            except GcsTimeoutError as exc:
                last_err = exc
        raise GcsTimeoutError(f"mission upload failed after {retries + 1} attempts: {last_err}")

    def _upload_once(self, items: list[MissionItem], item_timeout: float, progress: bool,
                     mtype: int = 0) -> None:
        bar = progress_bar(len(items), ("upload", "fence upload", "rally upload")[mtype], progress)
        try:
            _Upload(self, items, item_timeout, bar, mtype).run()
        finally:
            if bar is not None:
                bar.close()

    def download_mission(
        self, retries: int | None = None, item_timeout: float = 0.3, progress: bool | None = None,
        mission_type: int = 0,
    ) -> list[MissionItem]:
        """The vehicle's items of ``mission_type`` (MISSION_REQUEST_LIST, then each item by
        MISSION_REQUEST_INT)."""
        retries = self.retries if retries is None else retries
        progress = self.progress if progress is None else progress
        last_err: Exception | None = None
        for _attempt in range(retries + 1):
            try:
                return self._download_once(item_timeout, progress, mission_type)
            except GcsTimeoutError as exc:
                last_err = exc
        raise GcsTimeoutError(f"mission download failed after {retries + 1} attempts: {last_err}")

    def _request(self, w: Waiter, timeout: float, what: str, name: str, *args: object) -> object:
        """Send a request and return its answer, asking up to ``_REPEATS + 1`` times."""
        for _ in range(_REPEATS + 1):
            self.send(name, self.target_system, self.target_component, *args)
            m = w.get(timeout)
            if m is not None:
                return m
        raise GcsTimeoutError(f"mission download: no {what}")

    def _download_once(self, item_timeout: float, progress: bool, mtype: int = 0) -> list[MissionItem]:
        def ours(m: object) -> bool:
            return getattr(m, "mission_type", 0) == mtype

        with self.expect(["MISSION_COUNT"], ours) as w:
            n = self._request(w, max(item_timeout, 0.5), "MISSION_COUNT", "mission_request_list", mtype).count
        items: list[MissionItem] = []
        bar = progress_bar(n, ("download", "fence download", "rally download")[mtype], progress)
        try:
            for seq in range(n):
                with self.expect(["MISSION_ITEM_INT"], lambda m, s=seq: m.seq == s and ours(m)) as w:
                    m = self._request(w, item_timeout, f"item {seq}", "mission_request_int", seq, mtype)
                items.append(MissionItem.from_msg(m))
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
        self.send("mission_ack", self.target_system, self.target_component, mavlink.MAV_MISSION_ACCEPTED,
                  mtype)
        return items

    def upload_plan(self, plan: object, progress: bool | None = None) -> float:
        """Upload a gcs.planfile.Plan's three parts: the mission, the geofence, the rally points (each
        as its own transfer; a refused part raises MissionRejectedError, the vehicle's stored plan of
        that type intact). Returns the transfer time [s]."""
        t0 = time.monotonic()
        for mtype, items in enumerate((plan.mission, plan.fence, plan.rally)):
            self.upload_mission(items, progress=progress, mission_type=mtype)
        return time.monotonic() - t0

    def download_plan(self, progress: bool | None = None) -> object:
        """The vehicle's mission, geofence and rally points as a gcs.planfile.Plan, with its home
        (HOME_POSITION) as the planned home position."""
        from gcs.planfile import Plan

        parts = [self.download_mission(progress=progress, mission_type=t) for t in range(3)]
        home = None
        try:
            h = self.home()
            home = (h.latitude * 1e-7, h.longitude * 1e-7, h.altitude * 1e-3)
        except GcsError:
            pass  # no home known: the file's plannedHomePosition is null
        return Plan(parts[0], parts[1], parts[2], home)

    def clear_mission(self, timeout: float = 1.0, mission_type: int = 0) -> None:
        """MISSION_CLEAR_ALL of ``mission_type`` (255: all three)."""
        with self.expect(["MISSION_ACK"], lambda m: getattr(m, "mission_type", 0) == mission_type) as w:
            for _ in range(self.retries + 1):
                self.send("mission_clear_all", self.target_system, self.target_component, mission_type)
                ack = w.get(timeout)
                if ack is not None:
                    break
            else:
                raise GcsTimeoutError("mission clear: no MISSION_ACK")
        if ack.type != mavlink.MAV_MISSION_ACCEPTED:
            raise MissionRejectedError(ack.type, "clear refused")

    def start_mission(self, first: int = 0) -> None:
        """MAV_CMD_MISSION_START from item ``first``."""
        self.command(mavlink.MAV_CMD_MISSION_START, [first, 0])

    def fly_mission(
        self,
        count: int,
        timeout: float,
        first: int = 0,
        progress: bool | None = None,
        on_reached: Callable[[int], None] | None = None,
    ) -> list[int]:
        """Start the mission and wait until item ``count - 1`` is reached (MISSION_ITEM_REACHED), with a
        progress bar; returns the items reached in order. GcsTimeoutError after ``timeout`` s, with the
        vehicle's last messages."""
        progress = self.progress if progress is None else progress
        reached: list[int] = []
        bar = progress_bar(count - first, "mission", progress)
        try:
            with self.expect(["MISSION_ITEM_REACHED"]) as w:
                self.start_mission(first)
                end = time.monotonic() + timeout
                while not reached or reached[-1] < count - 1:
                    left = end - time.monotonic()
                    if left <= 0:
                        last = "; ".join(txt for _, _, txt in list(self.texts)[-3:])
                        raise GcsTimeoutError(
                            f"mission: reached {reached} of {count} items in {timeout:g} s"
                            + (f" ({last})" if last else "")
                        )
                    m = w.get(min(left, 0.5))
                    if m is None or m.seq in reached:
                        continue
                    reached.append(int(m.seq))
                    if bar is not None:
                        bar.update(1)
                    if on_reached is not None:
                        on_reached(int(m.seq))
        finally:
            if bar is not None:
                bar.close()
        return reached
