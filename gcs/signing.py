"""MAVLink 2 signing from the ground station: a key file, SETUP_SIGNING, and the link signing with it.

A key file holds the 32-byte secret key as 64 hex digits (32 raw bytes are read as well);
:func:`new_key_file` writes a random one, readable by its owner only. ``Vehicle(key=...)`` (``tricopter-gcs
--key FILE``) signs every message with the key and takes only messages signed with it (pymavlink's
signing). :meth:`Signing.setup_signing` gives the vehicle a key with SETUP_SIGNING and confirms it by a
HEARTBEAT signed with that key; :meth:`Signing.disable_signing` sends the all-zero key (signed with the key
in force, as the vehicle requires) and confirms it by an unsigned HEARTBEAT. A refusal raises
:class:`~gcs.errors.SigningRefusedError` with the vehicle's STATUSTEXT reason.
"""

from __future__ import annotations

import os
import secrets
import time
from pathlib import Path

from gcs.dialect import mavlink
from gcs.errors import GcsTimeoutError, SigningRefusedError
from gcs.link import Link

__all__ = ["Signing", "load_key", "new_key_file", "signing_timestamp", "is_signed"]

KEY_LEN = 32
_EPOCH_2015 = 1420070400  # the signing timestamps count 10 us units from 2015-01-01 GMT


def signing_timestamp() -> int:
    return int(max(time.time() - _EPOCH_2015, 0.0) * 1e5)


def load_key(path: str | os.PathLike) -> bytes:
    """The key in ``path`` (64 hex digits, or 32 raw bytes); ValueError naming the file otherwise."""
    raw = Path(path).read_bytes()
    try:
        key = bytes.fromhex(raw.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        key = raw
    if len(key) != KEY_LEN:
        raise ValueError(f"{path}: a signing key file holds {KEY_LEN} bytes as 64 hex digits")
    return key


def new_key_file(path: str | os.PathLike) -> bytes:
    """A random key written to ``path`` (mode 0600) as hex; refuses to overwrite a file."""
    key = secrets.token_bytes(KEY_LEN)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key


def is_signed(m: object) -> bool:
    """The frame carried a signature (whether or not this end checked it)."""
    buf = m.get_msgbuf()
    return len(buf) > 2 and buf[0] == 0xFD and bool(buf[2] & 0x01)


class Signing(Link):
    """SETUP_SIGNING for the vehicle this link targets (see the module doc)."""

    def _setup_reason(self, since: float) -> str | None:
        for t, _sev, txt in list(self.texts):
            if t >= since and txt.startswith("Signing setup refused"):
                return txt
        return None

    def _await_signing(self, since: float, want_signed: bool, timeout: float) -> None:
        """A HEARTBEAT from the vehicle signed (or not) as wanted, or the vehicle's refusal."""
        sysid = self.target_system
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            why = self._setup_reason(since)
            if why is not None:
                raise SigningRefusedError(why)
            try:
                self.wait_message("HEARTBEAT", 0.25, lambda m: m.get_srcSystem() == sysid
                                  and is_signed(m) == want_signed and (not want_signed or m.get_signed()))
            except GcsTimeoutError:
                continue
            return
        what = "signed" if want_signed else "unsigned"
        raise SigningRefusedError(self._setup_reason(since) or f"no {what} HEARTBEAT from the vehicle within "
                                  f"{timeout:g} s")

    def setup_signing(self, key: bytes, timeout: float = 5.0) -> None:
        """Give the vehicle ``key`` (signed with this link's key, if it has one) and sign with it."""
        if len(key) != KEY_LEN:
            raise ValueError(f"a MAVLink signing key has {KEY_LEN} bytes, not {len(key)}")
        since = time.monotonic()
        self.send("setup_signing", self.target_system, self.target_component, list(key), signing_timestamp())
        # the vehicle's answer may be signed with the old key, or not at all: take STATUSTEXTs as they come
        self.sign_with(key, also=lambda _mav, mid: mid == mavlink.MAVLINK_MSG_ID_STATUSTEXT)
        try:
            self._await_signing(since, True, timeout)
        finally:
            self.sign_with(key)

    def disable_signing(self, timeout: float = 5.0) -> None:
        """Turn the vehicle's signing off (the link must sign with the key in force), then this link's."""
        if self.key is None:
            raise SigningRefusedError("signing off needs the key in force (tricopter-gcs --key FILE)")
        since = time.monotonic()
        self.send("setup_signing", self.target_system, self.target_component, [0] * KEY_LEN, 0)
        key = self.key
        self.sign_with(None)
        try:
            self._await_signing(since, False, timeout)
        except SigningRefusedError:
            self.sign_with(key)
            raise
