"""The compiled Protocol 2.0 packets (``flightstack.hal.protocol2``) against dynamixel_sdk, the
oracle, bit for bit, for random inputs over several seeds: the CRC, byte stuffing both ways, the
SYNC WRITE and (FAST) SYNC READ requests the SDK's GroupSyncWrite/GroupSyncRead put on a pty, and
the status packets the SDK's rxPacket/fastSyncReadRxPacket take from one (payloads with FF FF FD
included)."""

from __future__ import annotations

import select
import time

import numpy as np
import pytest
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PortHandler,
    Protocol2PacketHandler,
)

from flightstack.hal import protocol2 as p2
from sim.devices.pty import PtyEndpoint

PH = Protocol2PacketHandler()
SEEDS = (1, 2, 3, 4, 5)


@pytest.fixture(scope="module")
def link():
    """A pty: the SDK's PortHandler on the driver's end, the test on the device's end."""
    ep = PtyEndpoint()
    port = PortHandler(ep.path)
    assert port.setBaudRate(1_000_000)
    yield port, ep
    port.closePort()
    ep.close()


def _drain(ep: PtyEndpoint, timeout: float = 2.0) -> bytes:
    """The one packet the SDK wrote (its LEN says how long)."""
    out = b""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and (len(out) < 7 or len(out) < (out[5] | out[6] << 8) + 7):
        select.select([ep.fileno()], [], [], 0.05)
        out += ep.read()
    return out


def _has_header(seq: list[int] | bytes) -> bool:
    b = bytes(seq)
    return b.find(b"\xff\xff\xfd") >= 0


def _sdk_stuffed(pkt: list[int]) -> bytes:
    """The SDK's own transforms: addStuffing, then the CRC over the result (what txPacket means)."""
    out = PH.addStuffing(list(pkt))
    n = (out[5] | out[6] << 8) + 7
    out = list(out[:n])
    crc = PH.updateCRC(0, out, n - 2)
    out[-2], out[-1] = crc & 0xFF, crc >> 8
    return bytes(out)


def _u8(x) -> np.ndarray:
    return np.asarray(x, dtype=np.uint8)


def _plant_header(rng: np.random.Generator, body: np.ndarray) -> None:
    """Write FF FF FD at a few random places in ``body`` (so stuffing is exercised)."""
    for _ in range(int(rng.integers(1, 4))):
        if body.size >= 3:
            o = int(rng.integers(0, body.size - 2))
            body[o:o + 3] = (0xFF, 0xFF, 0xFD)


@pytest.mark.parametrize("seed", SEEDS)
def test_crc_and_stuffing_match_the_sdk(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(200):
        n = int(rng.integers(0, 300))
        data = rng.integers(0, 256, n, dtype=np.uint8)
        c0 = int(rng.integers(0, 0x10000))
        assert p2.crc16(c0, data, 0, n) == PH.updateCRC(c0, data.tolist(), n)
    stuffed = 0
    for _ in range(300):
        body = rng.integers(0, 256, int(rng.integers(1, 120)), dtype=np.uint8)
        if rng.random() < 0.7:
            _plant_header(rng, body)
        length = body.size + 2
        pkt = [0xFF, 0xFF, 0xFD, 0x00, int(rng.integers(0, 256)), length & 0xFF, length >> 8,
               *body.tolist(), int(rng.integers(0, 256)), int(rng.integers(0, 256))]
        want = PH.addStuffing(list(pkt))
        want = want[:(want[5] | want[6] << 8) + 7]
        dst = np.zeros(2 * len(pkt) + 8, dtype=np.uint8)
        n = p2.add_stuffing(_u8(pkt), dst)
        assert dst[:n].tolist() == want
        stuffed += len(want) > len(pkt)
        # and back: the SDK's removeStuffing (in place, the list keeps its length)
        back = PH.removeStuffing(list(want))
        buf = np.zeros(len(want) + 16, dtype=np.uint8)
        o = int(rng.integers(0, 8))
        buf[o:o + len(want)] = want
        m = p2.remove_stuffing(buf, o)
        assert buf[o:o + m].tolist() == back[:m] and m == (back[5] | back[6] << 8) + 7
    assert stuffed > 50  # the FF FF FD cases were exercised


@pytest.mark.parametrize("seed", SEEDS)
def test_sync_write_matches_group_sync_write(link, seed: int) -> None:
    port, ep = link
    rng = np.random.default_rng(seed)
    buf = np.zeros(p2.max_packet_len(12, 4), dtype=np.uint8)
    tmp = np.zeros_like(buf)
    needed = 0
    for trial in range(40):
        n = int(rng.integers(1, 13))
        L = int(rng.choice([1, 2, 4]))
        ids = rng.choice(253, n, replace=False).astype(np.uint8)
        address = int(rng.integers(0, 0x10000)) if trial % 4 else 100
        data = rng.integers(0, 256, (n, L), dtype=np.uint8)
        if trial % 2:
            _plant_header(rng, data.reshape(-1))
        g = GroupSyncWrite(port, PH, address, L)
        for k in range(n):
            assert g.addParam(int(ids[k]), data[k].tolist())
        assert g.txPacket() == COMM_SUCCESS
        wire = _drain(ep)
        m = p2.build_sync_write(buf, tmp, address, ids, data)
        mine = bytes(buf[:m])
        if _has_header(wire[7:-2]):
            # the SDK's txPacket drops addStuffing's result when it lengthens the packet, so its
            # wire bytes are unstuffed; its own addStuffing + updateCRC are the reference
            needed += 1
            assert mine == _sdk_stuffed(list(wire))
        else:
            assert mine == wire
    assert needed > 0


@pytest.mark.parametrize("seed", SEEDS)
def test_sync_read_requests_match_group_sync_read(link, seed: int) -> None:
    port, ep = link
    rng = np.random.default_rng(seed)
    buf = np.zeros(p2.max_packet_len(12, 0), dtype=np.uint8)
    tmp = np.zeros_like(buf)
    for _ in range(20):
        n = int(rng.integers(1, 13))
        ids = rng.choice(253, n, replace=False).astype(np.uint8)
        address, length = int(rng.integers(0, 0x10000)), int(rng.integers(1, 0x10000))
        g = GroupSyncRead(port, PH, address, length)
        for sid in ids:
            g.addParam(int(sid))
        for fast in (False, True):
            assert (g.fastSyncReadTxPacket() if fast else g.txPacket()) == COMM_SUCCESS
            port.is_using = False  # no status will come: the SDK holds the port for its reception
            wire = _drain(ep)
            m = p2.build_sync_read(buf, tmp, address, length, ids, fast)
            want = _sdk_stuffed(list(wire)) if _has_header(wire[7:-2]) else wire
            assert bytes(buf[:m]) == want


def _status(sid: int, err: int, params: list[int]) -> bytes:
    """A servo's status packet as the simulated bus (and a servo) sends it: stuffed, then the CRC."""
    length = len(params) + 4
    return _sdk_stuffed([0xFF, 0xFF, 0xFD, 0x00, sid, length & 0xFF, length >> 8, 0x55, err, *params,
                         0, 0])


def _fast_status(ids, errs, data: np.ndarray, expected: int) -> bytes:
    """A FAST SYNC READ status as the simulated bus builds it (cumulative CRC per slot, not stuffed)."""
    L = data.shape[1]
    total = 1 + expected * (L + 4)
    pkt = [0xFF, 0xFF, 0xFD, 0x00, 0xFE, total & 0xFF, total >> 8, 0x55]
    crc = PH.updateCRC(0, pkt, 8)
    for k, sid in enumerate(ids):
        slot = [int(errs[k]), int(sid), *data[k].tolist()]
        crc = PH.updateCRC(crc, slot, len(slot))
        pkt += slot + [crc & 0xFF, crc >> 8]
        crc = PH.updateCRC(crc, pkt[-2:], 2)
    return bytes(pkt)


def _frame_all(stream: bytes, max_id: int) -> list[tuple[int, bytes]]:
    """Every packet ``frame_status`` finds in ``stream``: (result, unstuffed packet or raw bytes)."""
    buf = np.zeros(len(stream) + 64, dtype=np.uint8)
    buf[:len(stream)] = np.frombuffer(stream, dtype=np.uint8)
    out, i = [], 0
    while True:
        res, start, total = p2.frame_status(buf, i, len(stream), max_id)
        if res == p2.FRAME_NEED_MORE:
            return out
        if res == p2.FRAME_OK:
            m = p2.remove_stuffing(buf, start)
            out.append((res, bytes(buf[start:start + m])))
        else:
            out.append((res, b""))
        i = start + total


@pytest.mark.parametrize("seed", SEEDS)
def test_status_packets_match_the_sdks_reception(link, seed: int) -> None:
    port, ep = link
    rng = np.random.default_rng(seed)
    stuffed = 0
    for _ in range(30):
        params = rng.integers(0, 256, int(rng.integers(0, 40)), dtype=np.uint8)
        if rng.random() < 0.6:
            _plant_header(rng, params)
        sid = int(rng.integers(0, 253))
        pkt = _status(sid, int(rng.integers(0, 256)), params.tolist())
        stuffed += len(pkt) > len(params) + 11
        noise = rng.integers(0, 256, int(rng.integers(0, 6)), dtype=np.uint8).tobytes().replace(b"\xff", b"")
        corrupt = rng.random() < 0.2
        wire = bytearray(noise + pkt)
        if corrupt:
            wire[len(noise) + 8 + int(rng.integers(0, len(pkt) - 10))] ^= 0x10
        port.setPacketTimeout(len(wire) + 20)
        port.clearPort()
        ep.write(bytes(wire))
        rx, res = PH.rxPacket(port, False)
        got = _frame_all(bytes(wire), 0xFC)
        assert len(got) == 1
        if res == COMM_SUCCESS:
            m = (rx[5] | rx[6] << 8) + 7
            assert got[0] == (p2.FRAME_OK, bytes(rx[:m]))
            assert list(got[0][1][8:-2]) == [rx[8], *params.tolist()] or corrupt
        else:
            assert res == COMM_RX_CORRUPT and got[0][0] == p2.FRAME_CORRUPT
    assert stuffed > 5


@pytest.mark.parametrize("seed", SEEDS)
def test_fast_sync_read_status_matches_the_sdk(link, seed: int) -> None:
    port, ep = link
    rng = np.random.default_rng(seed)
    L = 18
    for _ in range(20):
        n = int(rng.integers(1, 9))
        ids = rng.choice(253, n, replace=False).astype(np.uint8)
        errs = rng.integers(0, 256, n, dtype=np.uint8)
        data = rng.integers(0, 256, (n, L), dtype=np.uint8)
        _plant_header(rng, data.reshape(-1))  # a fast status is not stuffed: FF FF FD stays data
        wire = _fast_status(ids, errs, data, n)
        g = GroupSyncRead(port, PH, 224, L)
        for sid in ids:
            g.addParam(int(sid))
        assert g.fastSyncReadTxPacket() == COMM_SUCCESS
        _drain(ep)
        ep.write(wire)
        assert g.fastSyncReadRxPacket() == COMM_SUCCESS
        buf = np.zeros(len(wire) + 8, dtype=np.uint8)
        buf[:len(wire)] = np.frombuffer(wire, dtype=np.uint8)
        res, start, total = p2.frame_status(buf, 0, len(wire), 0xFE)
        assert (res, start, total) == (p2.FRAME_OK, 0, len(wire))
        out, err, got = np.zeros((n, L), np.uint8), np.zeros(n, np.uint8), np.zeros(n, np.bool_)
        assert p2.parse_fast_status(buf, 0, total, ids, L, out, err, got) == n
        for k, sid in enumerate(ids):
            assert bytes(out[k]) == bytes(g.data_dict[int(sid)])
        assert (err == errs).all()
        # a silent servo: the packet ends after the slots before it; those still check
        miss = int(rng.integers(0, n))
        short = _fast_status(np.delete(ids, miss), np.delete(errs, miss), np.delete(data, miss, 0), n)
        buf[:len(short)] = np.frombuffer(short, dtype=np.uint8)
        got[:] = False
        taken = p2.parse_fast_status(buf, 0, len(short), ids, L, out, err, got)
        assert taken == n - 1 and not got[miss] and got.sum() == n - 1
        # a flipped bit in slot j: slots before it are taken, none after
        j = int(rng.integers(0, n))
        bad = bytearray(wire)
        bad[8 + j * (L + 4) + 2 + int(rng.integers(0, L))] ^= 0x04
        buf[:len(bad)] = np.frombuffer(bytes(bad), dtype=np.uint8)
        got[:] = False
        assert p2.parse_fast_status(buf, 0, len(bad), ids, L, out, err, got) == j
        assert p2.frame_status(buf, 0, len(bad), 0xFE)[0] == p2.FRAME_CORRUPT


def test_goal_pwm_bytes() -> None:
    data = np.zeros((4, 2), np.uint8)
    p2.pack_goal_pwm(np.array([885, -885, -1, 0]), np.array([1.0, 1.0, -1.0, -1.0]), data)
    assert data.tolist() == [[0x75, 0x03], [0x8B, 0xFC], [0x01, 0x00], [0, 0]]
