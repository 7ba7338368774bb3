"""MAVLink 2 message signing, as the MAVLink signing spec describes it, with pymavlink's own signing
(``MAVLink.signing``: the SHA-256 signature, the per-stream timestamps, the unsigned-message callback).

The vehicle has at most one 32-byte secret key. With none, every message is accepted and nothing is
signed. With one, and MAV_SIGN_CFG (PX4's parameter and meanings) not 0:

- every outgoing message is signed (each link its own link id and timestamp, 10 us since 2015);
- an incoming message must carry a valid signature with a timestamp newer than the last one of its
  stream (link id, system, component), or, for a stream not seen before, no older than one minute
  behind the vehicle's own timestamp (pymavlink's check): unsigned, wrongly signed and replayed
  messages are refused on every link, RADIO_STATUS alone excepted (a radio modem signs nothing);
- a refused message never reaches a protocol: a refused HEARTBEAT does not refresh the GCS link-loss
  timer. Refusals are counted (unsigned; bad signature: a wrong key or a replayed timestamp) and
  announced by a STATUSTEXT at most once per :data:`TEXT_INTERVAL_S`.

SETUP_SIGNING sets the key (:meth:`Signing.setup`): refused while armed; accepted unsigned only while no
key is set, otherwise it must be signed with the key in force; an all-zero key turns signing off. The key
and the last timestamp persist across restarts in ``<state dir>/mavlink-signing-key-<system id>.bin``
(PX4's layout: the 32-byte key, then the timestamp as a little-endian uint64), saved when the key
changes, every :data:`SAVE_INTERVAL_S` and at the bridge's stop; at start the timestamp is the larger of
the saved one and the clock. Without a state dir the key lives in memory only.
"""

from __future__ import annotations

import logging
import os
import struct
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.params import INT32, ParamDef

MAV = mavlink2

__all__ = ["Signing", "PARAMS", "SIGN_CFG", "key_path", "now_timestamp", "UNSIGNED_ALLOWED",
           "TEXT_INTERVAL_S", "SAVE_INTERVAL_S", "KEY_LEN"]

log = logging.getLogger("flightstack.mavlink")
# pymavlink logs each signature it refuses at INFO: counted and announced here instead
logging.getLogger(MAV.__name__).setLevel(logging.WARNING)

SIGN_CFG = "MAV_SIGN_CFG"
#: the signing parameter, PX4's name and values (PX4's default is 0; here a key alone turns signing on,
#: as in PX4 since the parameter was retired, so the default is 2; the vehicle has no USB link)
PARAMS: list[ParamDef] = [
    ParamDef(SIGN_CFG, INT32, 2, 0, 2, "",
             "MAVLink 2 signing once a key is set: 0 off (nothing signed, everything accepted), 1 on every "
             "link but USB, 2 on every link (the links here are UDP: 1 and 2 alike)", group="mavlink"),
]

KEY_LEN = 32
#: messages accepted unsigned while signing is on (the spec leaves it to the system; a radio's own)
UNSIGNED_ALLOWED = frozenset({MAV.MAVLINK_MSG_ID_RADIO_STATUS})
#: [s] wall time between two STATUSTEXTs about refused messages, at least
TEXT_INTERVAL_S = 10.0
#: [s] wall time between two saves of the timestamp (the spec asks for at least once a minute)
SAVE_INTERVAL_S = 30.0
#: seconds from 1970 to 2015-01-01, the signing timestamps' epoch
_EPOCH_2015 = 1420070400
_FILE = struct.Struct("<32sQ")


def now_timestamp() -> int:
    """The clock as a signing timestamp: 10 us units since 2015-01-01 GMT."""
    return int(max(time.time() - _EPOCH_2015, 0.0) * 1e5)


def key_path(state_dir: str | os.PathLike, system_id: int) -> Path:
    """Where the key of system ``system_id`` lives under ``state_dir``."""
    return Path(state_dir) / f"mavlink-signing-key-{int(system_id)}.bin"


class Signing:
    """The bridge's signing state (see the module doc).

    ``rx`` is the one pymavlink signing state of every parser (so a packet replayed to another link or
    from another address is still old); ``tx(i)`` is link i's (its link id i). ``counters`` and ``lock``
    are the bridge's; ``announce(text)`` sends a STATUSTEXT to every link.
    """

    def __init__(self, system_id: int, state_dir: str | os.PathLike | None, counters: dict[str, int],
                 lock: threading.RLock, announce=None) -> None:
        self.path = key_path(state_dir, system_id) if state_dir else None
        self.counters = counters
        self.lock = lock
        self.announce = announce
        self.cfg = int(PARAMS[0].default)
        self.key: bytes | None = None
        self.rx = MAV.MAVLinkSigning()
        self._tx: list[MAV.MAVLinkSigning] = []
        self._badsig_seen = 0
        self._text_wall: float | None = None
        self._since_text = 0
        self._saved_wall = time.monotonic()
        for k in ("signing_refused_unsigned", "signing_refused_bad_signature", "signing_accepted_unsigned",
                  "signing_setup_refused"):
            counters.setdefault(k, 0)
        self._load()

    # ------------------------------------------------------------------------------- the state
    def tx(self, link_id: int) -> MAV.MAVLinkSigning:
        """Link ``link_id``'s outgoing signing state (created on first use)."""
        while len(self._tx) <= link_id:
            s = MAV.MAVLinkSigning()
            s.link_id = len(self._tx)
            s.timestamp = self.rx.timestamp
            self._tx.append(s)
        self._apply()
        return self._tx[link_id]

    @property
    def enforced(self) -> bool:
        """A key is set and MAV_SIGN_CFG is not 0: outgoing signed, incoming checked."""
        return self.key is not None and self.cfg != 0

    def timestamp(self) -> int:
        """The newest timestamp sent or accepted."""
        return max([self.rx.timestamp, *(s.timestamp for s in self._tx)])

    def _apply(self) -> None:
        """Push the key and the policy into pymavlink's signing states."""
        on = self.enforced
        ts = max(self.timestamp(), now_timestamp()) if self.key is not None else 0
        self.rx.secret_key = self.key
        self.rx.allow_unsigned_callback = self._accept_unsigned if self.key is not None else None
        self.rx.timestamp = ts
        for s in self._tx:
            s.secret_key = self.key if on else None
            s.sign_outgoing = on
            s.timestamp = max(s.timestamp, ts)

    def set_cfg(self, value: int) -> None:
        """MAV_SIGN_CFG as the stack has it now."""
        v = int(value)
        if v != self.cfg:
            with self.lock:
                self.cfg = v
                self._apply()
            log.info("MAV_SIGN_CFG %d: signing %s", v, "enforced" if self.enforced else "not enforced")

    def set_key(self, key: bytes | None, timestamp: int = 0) -> None:
        """A new key (None: signing off), its timestamp at least ``timestamp``; saved at once."""
        with self.lock:
            self.key = bytes(key) if key is not None else None
            self.rx.stream_timestamps.clear()
            if key is not None:
                self.rx.timestamp = max(self.timestamp(), int(timestamp))
            self._apply()
        self.save()

    # ------------------------------------------------------------------------------- receiving
    def attach(self, parser: MAV.MAVLink) -> None:
        parser.signing = self.rx

    def _accept_unsigned(self, mav: object, msg_id: int) -> bool:
        """pymavlink's callback for each message without a valid signature while a key is set."""
        bad = self.rx.badsig_count != self._badsig_seen
        self._badsig_seen = self.rx.badsig_count
        if self.cfg == 0 or (msg_id in UNSIGNED_ALLOWED and not bad):
            with self.lock:
                self.counters["signing_accepted_unsigned"] += 1
            return True
        with self.lock:
            self.counters["signing_refused_bad_signature" if bad else "signing_refused_unsigned"] += 1
            self._since_text += 1
            now = time.monotonic()
            due = self._text_wall is None or now - self._text_wall >= TEXT_INTERVAL_S
            if due:
                n, self._since_text, self._text_wall = self._since_text, 0, now
        if due and self.announce is not None:
            name = getattr(MAV.mavlink_map.get(msg_id), "msgname", str(msg_id))
            self.announce(f"MAVLink signing: refused {n} message{'s' if n > 1 else ''} (last: "
                          f"{'bad signature' if bad else 'unsigned'} {name})")
        return False

    def _flush_text(self) -> None:
        """The refusals held back by the text interval, announced once it has passed."""
        with self.lock:
            now = time.monotonic()
            recent = self._text_wall is not None and now - self._text_wall < TEXT_INTERVAL_S
            if not self._since_text or recent:
                return
            n, self._since_text, self._text_wall = self._since_text, 0, now
        if self.announce is not None:
            self.announce(f"MAVLink signing: refused {n} more message{'s' if n > 1 else ''}")

    def parse(self, parser: MAV.MAVLink, data: bytes) -> list:
        """The messages of one datagram. A wrongly signed message leaves its stream's timestamp as it
        was (pymavlink moves it before it checks the signature: a forged packet with a late timestamp
        would otherwise lock the key holder's stream out)."""
        out = []
        chunk: bytes = data
        while True:
            snap = dict(self.rx.stream_timestamps) if self.rx.secret_key is not None else None
            bad0 = self.rx.badsig_count
            m = parser.parse_char(chunk)
            chunk = b""
            if m is None:
                return out
            if snap is not None and self.rx.badsig_count != bad0:
                self.rx.stream_timestamps.clear()
                self.rx.stream_timestamps.update(snap)
            out.append(m)

    @staticmethod
    def refused(m: object) -> bool:
        """A BAD_DATA that is a message refused here (counted by the callback), not a broken frame."""
        return m.get_type() == "BAD_DATA" and getattr(m, "reason", "") == "Invalid signature"

    # ------------------------------------------------------------------------------- SETUP_SIGNING
    def setup(self, m: object, armed: bool | None) -> tuple[bool, str]:
        """SETUP_SIGNING: (done, what to announce)."""
        key = bytes(bytearray(m.secret_key))
        zero = not any(key)
        why = None
        if armed is None:
            why = "the vehicle's state is unknown (no telemetry)"
        elif armed:
            why = "vehicle armed"
        elif len(key) != KEY_LEN:
            why = f"the key has {len(key)} bytes, not {KEY_LEN}"
        elif self.key is not None and not m.get_signed():
            why = "a key is set: sign it with that key"
        elif zero and self.key is None:
            why = "no key is set"
        if why is not None:
            with self.lock:
                self.counters["signing_setup_refused"] += 1
            return False, f"Signing setup refused: {why}"
        if zero:
            self.set_key(None)
            self._forget()
            return True, "MAVLink signing off: key removed"
        self.set_key(key, int(m.initial_timestamp))
        return True, "MAVLink signing on: key set" + ("" if self.path else " (not saved: no state dir)")

    # ------------------------------------------------------------------------------- persistence
    def _load(self) -> None:
        if self.path is None or not self.path.exists():
            return
        try:
            key, ts = _FILE.unpack(self.path.read_bytes())
        except (OSError, struct.error) as exc:
            raise ValueError(f"{self.path}: not a signing key file ({KEY_LEN}-byte key + uint64 "
                             f"timestamp): {exc}") from None
        if any(key):
            self.key = key
            self.rx.timestamp = max(int(ts), now_timestamp())
            self._apply()
            log.info("MAVLink signing key loaded from %s", self.path)

    def save(self) -> None:
        """Write the key and the timestamp (nothing without a state dir or a key)."""
        self._saved_wall = time.monotonic()
        if self.path is None or self.key is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(_FILE.pack(self.key, self.timestamp()))
        os.replace(tmp, self.path)

    def tick(self) -> None:
        """Keep the timestamps up with the clock (a ground station takes a new stream only within a
        minute of its own clock) and save when SAVE_INTERVAL_S has passed since the last save."""
        self._flush_text()
        if self.key is None:
            return
        now = now_timestamp()
        self.rx.timestamp = max(self.rx.timestamp, now)
        for s in self._tx:
            s.timestamp = max(s.timestamp, now)  # a sign racing this only loses the jump, never repeats
        if time.monotonic() - self._saved_wall >= SAVE_INTERVAL_S:
            self.save()

    def _forget(self) -> None:
        if self.path is not None:
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass

    def status(self) -> dict:
        with self.lock:
            return {"key": self.key is not None, "cfg": self.cfg, "enforced": self.enforced,
                    "refused_unsigned": self.counters["signing_refused_unsigned"],
                    "refused_bad_signature": self.counters["signing_refused_bad_signature"],
                    "accepted_signed": self.rx.goodsig_count,
                    "accepted_unsigned": self.counters["signing_accepted_unsigned"],
                    "setup_refused": self.counters["signing_setup_refused"],
                    "key_file": str(self.path) if self.path else ""}
