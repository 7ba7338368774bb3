"""The link to one vehicle: the MAVLink connection, its reader and heartbeat threads, and the
waiting for answers that every request of the other gcs modules builds on.

A reader thread receives every message, keeps the latest of each type (``latest``) and the recent
STATUSTEXTs (``texts``, chunked texts reassembled), and hands each message to the waiters that
registered for its type (``expect``): a request registers before it sends, so no answer is lost. A
heartbeat thread sends HEARTBEAT (MAV_TYPE_GCS) at 1 Hz, so the vehicle sees a ground station
(COM_DL_LOSS_T). ``wait_heartbeat`` finds the vehicle and targets its system and component.

Several vehicles on one port (PX4's multi-vehicle SITL sends every instance's telemetry to 14550):
``sysid`` picks one. The link then takes only that system's messages (the others' heartbeats,
acknowledgements and mission requests never reach a waiter) and addresses its requests to it; the
other vehicles hear them too on a shared port and drop them, as they target another system.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from contextlib import contextmanager

from gcs.dialect import mavlink, mavutil
from gcs.errors import GcsTimeoutError

__all__ = ["Link", "Waiter"]

#: STATUSTEXT's text field [chars]: a chunk this long is continued in the next one with the same id
_STATUSTEXT_CHUNK = 50
#: STATUSTEXTs kept for the reasons of refusals and for ``watch``
_TEXTS_KEPT = 200
#: severity up to which a STATUSTEXT explains a refusal (MAV_SEVERITY_WARNING)
_REASON_SEVERITY = 4


class Waiter:
    """The messages of ``types`` (matching ``pred``) that arrive while it is registered."""

    def __init__(self, types: set[str], pred: Callable[[object], bool] | None) -> None:
        self.types, self.pred, self.q = types, pred, queue.Queue()

    def get(self, timeout: float) -> object | None:
        """The next message, or None after ``timeout`` s."""
        try:
            return self.q.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None


class Link:
    """A MAVLink connection to one vehicle (see module doc).

    connect: a pymavlink URL: "udpin:0.0.0.0:14550" (listen where PX4 SITL sends; default) or
    "udpout:127.0.0.1:18570" (send to the vehicle's port). system_id / component_id: ours (255, 190).
    progress: progress bars for transfers; retries: how often a failed request or transfer is repeated.
    key: a 32-byte MAVLink 2 signing key: every message sent is signed with it (pymavlink's signing),
    and only messages signed with it are taken (:mod:`gcs.signing`). sysid: the vehicle's system id
    (None: the first vehicle heard; see the module doc).
    """

    def __init__(
        self,
        connect: str = "udpin:0.0.0.0:14550",
        system_id: int = 255,
        component_id: int = 190,
        heartbeat: bool = True,
        progress: bool = False,
        retries: int = 3,
        key: bytes | None = None,
        sysid: int | None = None,
    ) -> None:
        if sysid is not None and not 1 <= int(sysid) <= 255:
            raise ValueError(f"system id {sysid}: a vehicle's is 1..255")
        self.sysid = None if sysid is None else int(sysid)
        self.url = connect
        self.conn = mavutil.mavlink_connection(
            connect,
            source_system=system_id,
            source_component=component_id,
            dialect="common",
            autoreconnect=True,
        )
        self.progress = progress
        self.retries = int(retries)
        self.target_system = 0
        self.target_component = 0
        self._send_lock = threading.Lock()
        self.key: bytes | None = None
        if key is not None:
            self.sign_with(key)  # before the threads start: the first heartbeat is signed
        self._lock = threading.Lock()
        self._waiters: list[Waiter] = []
        self.latest: dict[str, object] = {}
        self.texts: deque[tuple[float, int, str]] = deque(maxlen=_TEXTS_KEPT)
        self._chunks: dict[int, list[str]] = {}
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name="gcs-rx", daemon=True)
        self._reader.start()
        self._hb = None
        if heartbeat:
            self._hb = threading.Thread(target=self._heartbeats, name="gcs-hb", daemon=True)
            self._hb.start()

    def sign_with(self, key: bytes | None, also: Callable[[object, int], bool] | None = None) -> None:
        """Sign with ``key`` from now on and take only messages signed with it (None: neither); ``also``
        (pymavlink's allow_unsigned_callback) may let other messages through."""
        with self._send_lock:
            if key is None:
                self.conn.disable_signing()
            else:
                if len(key) != 32:
                    raise ValueError(f"a MAVLink signing key has 32 bytes, not {len(key)}")
                self.conn.setup_signing(bytes(key), sign_outgoing=True, allow_unsigned_callback=also)
            self.key = None if key is None else bytes(key)

    def close(self) -> None:
        self._stop.set()
        self._reader.join(timeout=1.0)
        if self._hb is not None:
            self._hb.join(timeout=1.5)
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def send(self, name: str, *args: object, **kw: object) -> None:
        """Send a message by its pymavlink name, e.g. ``send("command_long", ...)`` (thread-safe)."""
        with self._send_lock:
            getattr(self.conn.mav, f"{name}_send")(*args, **kw)

    # --- the two threads ---------------------------------------------------------------------------
    def _heartbeats(self) -> None:
        while not self._stop.wait(1.0):
            try:
                self.send(
                    "heartbeat",
                    mavlink.MAV_TYPE_GCS,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            except OSError:
                pass

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.05)
            except Exception:
                time.sleep(0.01)
                continue
            if m is None:
                continue
            t = m.get_type()
            if t == "BAD_DATA":
                continue
            if self.sysid is not None and m.get_srcSystem() != self.sysid:
                continue  # another vehicle on the same port
            if t == "STATUSTEXT" and self._statustext(m) is None:
                continue  # a chunk of a longer text: dispatched once complete
            with self._lock:
                self.latest[t] = m
                waiters = [w for w in self._waiters if t in w.types]
            for w in waiters:
                if w.pred is None or w.pred(m):
                    w.q.put(m)

    def _statustext(self, m: object) -> str | None:
        """The text of a STATUSTEXT, reassembled from its chunks (None until the last chunk)."""
        txt = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
        txt = txt.split("\x00", 1)[0]
        mid = getattr(m, "id", 0)
        if mid:
            parts = self._chunks.setdefault(mid, [])
            parts.append(txt)
            if len(txt) == _STATUSTEXT_CHUNK:
                return None
            txt = "".join(self._chunks.pop(mid))
        m._full_text = txt
        self.texts.append((time.monotonic(), int(m.severity), txt))
        return txt

    # --- waiting for answers -----------------------------------------------------------------------
    @contextmanager
    def expect(self, types: Iterable[str], pred: Callable[[object], bool] | None = None):
        """Register interest in messages before sending a request: ``with v.expect(["X"]) as w: ...``."""
        w = Waiter(set(types), pred)
        with self._lock:
            self._waiters.append(w)
        try:
            yield w
        finally:
            with self._lock:
                self._waiters.remove(w)

    def wait_message(
        self, types: str | Iterable[str], timeout: float = 3.0, pred: Callable[[object], bool] | None = None
    ) -> object:
        """The next message of one of ``types`` (matching ``pred``); GcsTimeoutError otherwise."""
        types = [types] if isinstance(types, str) else list(types)
        with self.expect(types, pred) as w:
            m = w.get(timeout)
        if m is None:
            raise GcsTimeoutError(f"no {'/'.join(types)} within {timeout:g} s")
        return m

    def _recent_reason(self, since: float, wait: float = 0.3) -> str:
        """The warnings and errors the vehicle sent since ``since`` (waiting up to ``wait`` s for one):
        the reason of a refusal, which PX4 sends as a STATUSTEXT beside the ACK."""
        deadline = time.monotonic() + wait
        while True:
            texts = [txt for (t, sev, txt) in list(self.texts) if t >= since and sev <= _REASON_SEVERITY]
            if texts or time.monotonic() >= deadline:
                return "; ".join(texts)
            time.sleep(0.02)

    # --- the vehicle's heartbeat -------------------------------------------------------------------
    def wait_heartbeat(self, timeout: float = 10.0) -> object:
        """Wait for an autopilot's HEARTBEAT and target it; GcsTimeoutError with a hint otherwise."""

        def is_vehicle(m: object) -> bool:
            return m.autopilot != mavlink.MAV_AUTOPILOT_INVALID and m.type != mavlink.MAV_TYPE_GCS

        with self._lock:
            hb = self.latest.get("HEARTBEAT")
        if hb is None or not is_vehicle(hb):
            try:
                hb = self.wait_message("HEARTBEAT", timeout, is_vehicle)
            except GcsTimeoutError:
                which = "vehicle" if self.sysid is None else f"heartbeat from system {self.sysid}"
                raise GcsTimeoutError(
                    f"no {which} heartbeat on {self.url} within {timeout:g} s (is the vehicle "
                    f"running and sending to this port?)"
                ) from None
        self.target_system = hb.get_srcSystem()
        self.target_component = hb.get_srcComponent()
        return hb

    @property
    def mode(self) -> str:
        """The PX4 mode name of the latest HEARTBEAT ("UNKNOWN" before the first)."""
        hb = self.latest.get("HEARTBEAT")
        return mavutil.mode_string_v10(hb) if hb is not None else "UNKNOWN"

    @property
    def armed(self) -> bool:
        hb = self.latest.get("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
