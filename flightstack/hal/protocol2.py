"""Dynamixel Protocol 2.0 packets of the servo cycle, compiled (numba nopython, ``nogil``), built and
parsed in preallocated uint8 buffers: SYNC WRITE, (FAST) SYNC READ requests, status packets.

Why hand-written: the servo cycle runs at 2 kHz, and dynamixel_sdk builds every packet as Python
lists (its CRC a Python loop over a 256-entry list), so one cycle holds the interpreter for a good
part of the 0.5 ms period (docs/measured.md). The SDK stays the oracle (tests/test_protocol2.py
checks these packets bit for bit against GroupSyncWrite's and GroupSyncRead's, and against its
updateCRC, addStuffing and removeStuffing) and does everything else: ping, configuration, the
control table and the fallback read.

Framing (e-manual "Protocol 2.0"): ``FF FF FD 00 | ID | LEN_L LEN_H | INST | params | CRC_L CRC_H``,
LEN counting INST, params and CRC. The CRC is CRC-16/BUYPASS (polynomial 0x8005, initial 0, no
reflection) over everything before it, on the wire bytes (after stuffing). Byte stuffing: in
INST..params, each ``FF FF FD`` gets one more ``FD``, and LEN counts it. The transforms follow the
SDK's addStuffing/removeStuffing exactly (their edge cases included: addStuffing also looks at the
LEN bytes before INST, removeStuffing works in place).

Two SDK behaviours this module does not copy: its txPacket discards addStuffing's result when
stuffing lengthens a packet (so GroupSyncWrite sends such a packet unstuffed); here it is stuffed.
A FAST SYNC READ status is not stuffed (the SDK reads it with removeStuffing skipped, as the
servos send it): each slot is ``ERR, ID, data, CRC`` where the CRC covers the packet from its first
header byte to the slot's end, so the slots received before a silent servo can still be checked
one by one (``parse_fast_status``); the SDK checks only the packet's last CRC.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = [
    "BROADCAST_ID", "INST_STATUS", "INST_SYNC_READ", "INST_FAST_SYNC_READ", "INST_SYNC_WRITE",
    "CRC_TABLE", "crc16", "add_stuffing", "remove_stuffing", "build_sync_write", "build_sync_read",
    "pack_goal_pwm", "frame_status", "parse_fast_status", "FRAME_NEED_MORE", "FRAME_OK",
    "FRAME_CORRUPT", "max_packet_len",
]

BROADCAST_ID = 0xFE
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
_MAX_ID = 0xFC  # the SDK's MAX_ID: status packets from IDs above are not for a plain read
_RX_MAX = 1024  # the SDK's RXPACKET_MAX_LEN

#: ``frame_status`` results.
FRAME_NEED_MORE = 0  # no complete packet yet (keep the bytes, read more)
FRAME_OK = 1  # a packet with a valid CRC at [start, start + length)
FRAME_CORRUPT = 2  # a complete packet whose CRC does not match at [start, start + length)


def _crc_table() -> np.ndarray:
    t = np.zeros(256, dtype=np.uint16)
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x8005) if c & 0x8000 else (c << 1)
        t[i] = c & 0xFFFF
    return t


#: CRC-16 (polynomial 0x8005) lookup, byte-wise MSB first: the SDK's ``crc_table``.
CRC_TABLE = _crc_table()


@nb.njit(cache=True, nogil=True)
def crc16(crc: int, buf: np.ndarray, start: int, n: int) -> int:
    """The CRC ``crc`` continued over ``buf[start:start + n]`` (SDK ``updateCRC``)."""
    t = CRC_TABLE
    c = np.int64(crc) & 0xFFFF
    for j in range(start, start + n):
        c = ((c << 8) ^ np.int64(t[((c >> 8) ^ np.int64(buf[j])) & 0xFF])) & 0xFFFF
    return c


@nb.njit(cache=True, nogil=True)
def add_stuffing(src: np.ndarray, dst: np.ndarray) -> int:
    """Stuff the packet ``src`` (LEN in src[5:7], CRC bytes last) into ``dst``; returns its length
    (LEN + 7, LEN updated in ``dst``); the CRC bytes are copied, not recomputed (SDK
    ``addStuffing``)."""
    len_in = np.int64(src[5]) | (np.int64(src[6]) << 8)
    len_out = len_in
    for k in range(7):
        dst[k] = src[k]
    idx = 7
    for i in range(len_in - 2):
        b = src[i + 7]
        dst[idx] = b
        idx += 1
        if b == 0xFD and src[i + 6] == 0xFF and src[i + 5] == 0xFF:
            dst[idx] = 0xFD
            idx += 1
            len_out += 1
    dst[idx] = src[7 + len_in - 2]
    dst[idx + 1] = src[7 + len_in - 1]
    dst[5] = len_out & 0xFF
    dst[6] = (len_out >> 8) & 0xFF
    return len_out + 7


@nb.njit(cache=True, nogil=True)
def remove_stuffing(p: np.ndarray, start: int) -> int:
    """Unstuff the packet at ``p[start:]`` in place (SDK ``removeStuffing``, same in-place reads);
    returns its new total length (LEN + 7, LEN updated)."""
    len_in = np.int64(p[start + 5]) | (np.int64(p[start + 6]) << 8)
    len_out = len_in
    idx = start + 7
    for i in range(start, start + len_in - 2):
        if p[i + 7] == 0xFD and p[i + 8] == 0xFD and p[i + 6] == 0xFF and p[i + 5] == 0xFF:
            len_out -= 1
        else:
            p[idx] = p[i + 7]
            idx += 1
    p[idx] = p[start + 7 + len_in - 2]
    p[idx + 1] = p[start + 7 + len_in - 1]
    p[start + 5] = len_out & 0xFF
    p[start + 6] = (len_out >> 8) & 0xFF
    return len_out + 7


def max_packet_len(n_servos: int, data_len: int) -> int:
    """A buffer size that holds any SYNC WRITE or SYNC READ request of ``n_servos`` x ``data_len``
    bytes, stuffed (at worst one more byte per three) [bytes]."""
    body = 14 + n_servos * (1 + data_len)
    return 2 * body + 16


@nb.njit(cache=True, nogil=True)
def _finish(tmp: np.ndarray, out: np.ndarray) -> int:
    n = add_stuffing(tmp, out)
    out[0] = 0xFF
    out[1] = 0xFF
    out[2] = 0xFD
    out[3] = 0x00
    c = crc16(0, out, 0, n - 2)
    out[n - 2] = c & 0xFF
    out[n - 1] = (c >> 8) & 0xFF
    return n


@nb.njit(cache=True, nogil=True)
def build_sync_write(out: np.ndarray, tmp: np.ndarray, address: int, ids: np.ndarray,
                     data: np.ndarray) -> int:
    """SYNC WRITE of ``data`` (uint8 (n, L): row k to servo ``ids[k]``) at ``address`` into ``out``
    (``tmp``: scratch of the same size); returns the packet's length [bytes]."""
    n, L = data.shape
    param_len = n * (1 + L)
    tmp[4] = BROADCAST_ID
    tmp[5] = (param_len + 7) & 0xFF
    tmp[6] = ((param_len + 7) >> 8) & 0xFF
    tmp[7] = INST_SYNC_WRITE
    tmp[8] = address & 0xFF
    tmp[9] = (address >> 8) & 0xFF
    tmp[10] = L & 0xFF
    tmp[11] = (L >> 8) & 0xFF
    o = 12
    for k in range(n):
        tmp[o] = ids[k]
        o += 1
        for j in range(L):
            tmp[o] = data[k, j]
            o += 1
    tmp[o] = 0
    tmp[o + 1] = 0
    return _finish(tmp, out)


@nb.njit(cache=True, nogil=True)
def build_sync_read(out: np.ndarray, tmp: np.ndarray, address: int, length: int, ids: np.ndarray,
                    fast: bool) -> int:
    """SYNC READ (``fast``: FAST SYNC READ) request of ``length`` bytes at ``address`` from ``ids``
    into ``out``; returns the packet's length [bytes]."""
    n = ids.shape[0]
    tmp[4] = BROADCAST_ID
    tmp[5] = (n + 7) & 0xFF
    tmp[6] = ((n + 7) >> 8) & 0xFF
    tmp[7] = INST_FAST_SYNC_READ if fast else INST_SYNC_READ
    tmp[8] = address & 0xFF
    tmp[9] = (address >> 8) & 0xFF
    tmp[10] = length & 0xFF
    tmp[11] = (length >> 8) & 0xFF
    for k in range(n):
        tmp[12 + k] = ids[k]
    tmp[12 + n] = 0
    tmp[13 + n] = 0
    return _finish(tmp, out)


@nb.njit(cache=True, nogil=True)
def pack_goal_pwm(pwm: np.ndarray, signs: np.ndarray, data: np.ndarray) -> None:
    """Goal PWM(100) bytes (int16 little-endian) of gimbal-axis PWM ``pwm`` times the servo
    ``signs`` into ``data`` (uint8 (n, 2))."""
    for k in range(pwm.shape[0]):
        v = (np.int64(pwm[k]) * np.int64(signs[k])) & 0xFFFF
        data[k, 0] = v & 0xFF
        data[k, 1] = (v >> 8) & 0xFF


@nb.njit(cache=True, nogil=True)
def frame_status(buf: np.ndarray, begin: int, end: int, max_id: int) -> tuple[int, int, int]:
    """Find the next status packet in ``buf[begin:end]`` (bytes received so far), as the SDK's
    rxPacket does: a header FF FF FD not followed by FD, reserved 0, ID <= ``max_id`` (0xFC for
    per-servo packets, 0xFE for a FAST SYNC READ's), LEN <= 1024, INST 0x55; anything else drops
    one byte. Returns (FRAME_*, start, length): NEED_MORE keeps ``start`` (bytes before it are
    noise), OK/CORRUPT a complete packet at [start, start + length) by its CRC (stuffed bytes;
    ``remove_stuffing`` next for a per-servo packet)."""
    i = begin
    while True:
        # header search (the SDK's, which needs 4 bytes to rule out a stuffed FF FF FD FD)
        while i + 3 < end and not (buf[i] == 0xFF and buf[i + 1] == 0xFF and buf[i + 2] == 0xFD
                                   and buf[i + 3] != 0xFD):
            i += 1
        if end - i < 11:  # the minimum status packet
            return FRAME_NEED_MORE, i, 0
        length = np.int64(buf[i + 5]) | (np.int64(buf[i + 6]) << 8)
        if buf[i + 3] != 0x00 or buf[i + 4] > max_id or length > _RX_MAX or buf[i + 7] != INST_STATUS:
            i += 1
            continue
        total = length + 7
        if end - i < total:
            return FRAME_NEED_MORE, i, total
        crc = np.int64(buf[i + total - 2]) | (np.int64(buf[i + total - 1]) << 8)
        if crc16(0, buf, i, total - 2) == crc:
            return FRAME_OK, i, total
        return FRAME_CORRUPT, i, total


@nb.njit(cache=True, nogil=True)
def parse_fast_status(buf: np.ndarray, start: int, avail: int, ids: np.ndarray, length: int,
                      data: np.ndarray, err: np.ndarray, got: np.ndarray) -> int:
    """Slots of a FAST SYNC READ status at ``buf[start:start + avail]`` (``avail`` bytes received,
    the whole packet or its first part). Each complete slot whose cumulative CRC matches and whose
    ID is one of ``ids`` (not seen before in this packet) stores its data in ``data[k]`` (uint8
    (n, length)), its error byte in ``err[k]`` and sets ``got[k]``, k the ID's index in ``ids``.
    Stops at the first bad slot. Returns the number of slots taken (len(ids) when complete)."""
    n = ids.shape[0]
    slot = length + 4
    o = start + 8  # header 7 + INST
    taken = 0
    if avail < 8:
        return 0
    crc = crc16(0, buf, start, 8)
    while taken < n and o + slot <= start + avail:
        crc = crc16(crc, buf, o, slot - 2)
        want = np.int64(buf[o + slot - 2]) | (np.int64(buf[o + slot - 1]) << 8)
        if crc != want:
            return taken
        sid = buf[o + 1]
        k = -1
        for j in range(n):
            if ids[j] == sid:
                k = j
                break
        if k < 0 or got[k]:
            return taken
        err[k] = buf[o]
        for j in range(length):
            data[k, j] = buf[o + 2 + j]
        got[k] = True
        crc = crc16(crc, buf, o + slot - 2, 2)
        o += slot
        taken += 1
    return taken
