"""MAVLink 2 message signing against the real SITL: ``tricopter sim``, ``tricopter stack`` and
``tricopter mavlink`` (the bridge, with ``--state-dir``) as three processes on free ports, and pymavlink's
own signing (``mavutil.setup_signing``) as the clients. The steps share one SITL and run in order:

- SETUP_SIGNING is refused while armed, accepted unsigned while no key is set (the key file appears,
  40 bytes), and refused unsigned once a key is set;
- a signed arm is accepted; an unsigned arm, a replayed signed arm and an arm signed with a wrong key are
  refused, each counted, with a STATUSTEXT; unsigned GCS heartbeats do not reach the commander's
  link-loss timer (no ``mavlink/gcs_heartbeat``), signed ones do;
- MAV_SIGN_CFG 0 lets everything through, 2 enforces again; the key and the timestamp survive a
  restart of the bridge; ``tricopter status`` shows the refusals; a signed all-zero key turns signing off;
- ``tricopter-gcs signing setup | --key | signing disable``, and MAVProxy's signing module (setup, a
  signed arm, remove).
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from flightstack.bus import ZenohBus
from flightstack.mavlink.signing import key_path, now_timestamp
from flightstack.msg.topics import GCS_HEARTBEAT, MAVLINK_STATUS
from sim.harness.mavlink_testing import SitlProcesses
from tests.procs import stop

# one SITL for the module, and its tests build on each other (the key the first one sets): one worker
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mavlink_signing")]
ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "sim.harness.cli"]
MAV = mavutil.mavlink
KEY = bytes(range(1, 33))
WRONG = bytes(range(101, 133))
ARM = MAV.MAV_CMD_COMPONENT_ARM_DISARM


class Sitl(SitlProcesses):
    """The three processes with a state dir; the test's own zenoh session connects where the stack
    listens for the bridge, as ``tricopter status`` does (zenoh's gossip brings it to the bridge)."""

    def __init__(self, folder: Path) -> None:
        self.state = folder / "state"
        super().__init__(folder, bridge_args=("--state-dir", str(self.state)))
        self.bus = ZenohBus(connect=[self.ep_bridge])
        self.status_box = self.bus.mailbox(MAVLINK_STATUS, depth=4)

    def close(self) -> None:
        super().close()
        self.bus.close()


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    s = Sitl(tmp_path_factory.mktemp("signing"))
    yield s
    s.close()


_link_ids = iter(range(10, 250))


def client(s: Sitl, key: bytes | None = None, heartbeat: bool = True, wait: bool = True):
    """A pymavlink client writing to the bridge's GCS port (its own link id), after one heartbeat of ours
    and one of the vehicle's (``wait``; a client with the wrong key takes none)."""
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{s.gcs_listen}", source_system=255,
                                   source_component=190)
    c.texts = []  # every STATUSTEXT, whoever's recv_match took it
    c.message_hooks.append(lambda conn, m: m.get_type() == "STATUSTEXT" and conn.texts.append(m.text))
    if key is not None:
        c.setup_signing(key, sign_outgoing=True, link_id=next(_link_ids))
    if not wait:
        return c
    end = time.monotonic() + 180.0
    while time.monotonic() < end:
        if heartbeat:
            c.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)
        else:
            c.mav.param_request_read_send(1, 1, b"MAV_SIGN_CFG", -1)  # any message: the bridge learns us
        m = c.recv_match(blocking=True, timeout=1.0)
        if m is not None and m.get_type() != "BAD_DATA":
            return c
    pytest.fail(f"no vehicle heartbeat; logs:\n{s.log_tail()}")


def signed_frame(m) -> bool:
    buf = m.get_msgbuf()
    return buf[0] == 0xFD and bool(buf[2] & 1)


def heartbeat(c, timeout: float = 5.0):
    """The next vehicle HEARTBEAT."""
    m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout)
    assert m is not None, "no HEARTBEAT"
    return m


def drain(c) -> None:
    while c.recv_match(blocking=False) is not None:
        pass
    time.sleep(0.05)
    while c.recv_match(blocking=False) is not None:
        pass


def fresh_heartbeat(c):
    """A HEARTBEAT sent after now (the socket drained first)."""
    drain(c)
    return heartbeat(c)


def fresh(c):
    """A telemetry message sent after now (the socket drained first)."""
    drain(c)
    m = c.recv_match(type="ATTITUDE", blocking=True, timeout=5.0)
    assert m is not None, "no ATTITUDE"
    return m


def arm(c, on: bool = True, timeout: float = 3.0):
    """COMMAND_LONG arm (disarm) once; its COMMAND_ACK's result, None when none came."""
    c.mav.command_long_send(1, 1, ARM, 0, 1.0 if on else 0.0, 0, 0, 0, 0, 0, 0)
    return ack(c, timeout)


def ack(c, timeout: float):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if m is not None and m.command == ARM:
            return m.result
    return None


def armed_seen(c, armed: bool, timeout: float = 5.0) -> None:
    """A HEARTBEAT that says armed (disarmed): the bridge's telemetry has it too."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None and bool(m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED) == armed:
            return
    pytest.fail(f"no {'armed' if armed else 'disarmed'} HEARTBEAT")


def arm_when_ready(c, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if arm(c, True) == MAV.MAV_RESULT_ACCEPTED:
            return
        time.sleep(1.0)
    pytest.fail("never armed")


def statustext(c, start: str, timeout: float = 3.0):
    """The first STATUSTEXT starting with ``start`` the client has received, waiting up to ``timeout``;
    the texts up to it are used up."""
    end = time.monotonic() + timeout
    while True:
        while c.texts:
            text = c.texts.pop(0)
            if text.startswith(start):
                return text
        if time.monotonic() >= end:
            return None
        c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)


def status(s: Sitl):
    """The bridge's MavlinkStatus published after now."""
    while s.status_box.poll() is not None:
        pass
    st = s.status_box.wait_for(None, timeout=10.0)
    assert st is not None, "no mavlink/status"
    return st


def setup_signing(c, key: bytes, ts: int | None = None) -> None:
    c.mav.setup_signing_send(1, 1, list(key), now_timestamp() if ts is None else ts)


FIRST_TEXT: list[float] = []  # when the first refusal was announced


def test_setup_signing_refused_while_armed_and_accepted_unsigned_without_a_key(sitl) -> None:
    c = client(sitl)
    assert not signed_frame(heartbeat(c))
    arm_when_ready(c)
    armed_seen(c, True)
    setup_signing(c, KEY)
    assert statustext(c, "Signing setup refused: vehicle armed") is not None
    assert not key_path(sitl.state, 1).exists() and not signed_frame(fresh(c))
    assert arm(c, False) == MAV.MAV_RESULT_ACCEPTED
    armed_seen(c, False)
    setup_signing(c, KEY)  # unsigned, no key set yet: accepted
    assert statustext(c, "MAVLink signing on") is not None
    assert signed_frame(fresh(c))
    assert key_path(sitl.state, 1).read_bytes()[:32] == KEY and key_path(sitl.state, 1).stat().st_size == 40
    setup_signing(c, WRONG)  # unsigned, a key set: refused by the parser, the key stays
    assert statustext(c, "MAVLink signing: refused 1 message (last: unsigned") is not None  # 1st chunk
    FIRST_TEXT.append(time.monotonic())
    assert key_path(sitl.state, 1).read_bytes()[:32] == KEY
    c.close()


def test_signed_arm_accepted_and_unsigned_replayed_wrong_key_refused(sitl) -> None:
    before = status(sitl)
    assert before.signing_enforced and before.signing_key
    good = client(sitl, KEY)
    assert good.recv_match(type="HEARTBEAT", blocking=True, timeout=5).get_signed()  # checked with KEY
    # signed: accepted; the armed frame kept for its replay
    sent: list[bytes] = []
    good.mav.set_send_callback(lambda m, *_: sent.append(bytes(m.get_msgbuf())))
    assert arm(good, True) == MAV.MAV_RESULT_ACCEPTED
    arm_frame = next(b for b in sent if b[7:10] == bytes([76, 0, 0]))  # COMMAND_LONG
    good.mav.set_send_callback(None)
    assert arm(good, False) == MAV.MAV_RESULT_ACCEPTED

    bare = client(sitl, None, heartbeat=False)
    assert arm(bare, True, timeout=2.0) is None  # unsigned: no answer at all
    good.write(arm_frame)  # the same signed bytes again: an old timestamp
    assert ack(good, 2.0) is None
    wrong = client(sitl, WRONG, wait=False)
    assert arm(wrong, True, timeout=2.0) is None
    assert not (fresh_heartbeat(good).base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
    if FIRST_TEXT and time.monotonic() - FIRST_TEXT[0] < 9.0:  # within 10 s of the first text: none more
        assert statustext(good, "MAVLink signing: refused", timeout=0.2) is None
    time.sleep(1.2)
    after = status(sitl)
    assert after.refused_unsigned >= before.refused_unsigned + 1
    assert after.refused_bad_signature >= before.refused_bad_signature + 2  # the replay and the wrong key
    for c in (good, bare, wrong):
        c.close()


def test_a_refused_heartbeat_does_not_reach_the_link_loss_timer(sitl) -> None:
    arrivals = sitl.bus.mailbox(GCS_HEARTBEAT)
    bare = client(sitl, None, heartbeat=False)
    time.sleep(0.5)
    while arrivals.poll() is not None:
        pass
    for _ in range(4):
        bare.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)
        time.sleep(0.25)
    assert arrivals.wait_for(None, timeout=1.0) is None
    good = client(sitl, KEY, heartbeat=False)
    good.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)
    assert arrivals.wait_for(None, timeout=3.0) is not None
    bare.close()
    good.close()


def test_mav_sign_cfg_0_lets_everything_through(sitl) -> None:
    good = client(sitl, KEY)
    good.mav.param_set_send(1, 1, b"MAV_SIGN_CFG", 0.0, MAV.MAV_PARAM_TYPE_REAL32)
    end = time.monotonic() + 10.0
    while status(sitl).signing_enforced and time.monotonic() < end:
        time.sleep(0.2)
    bare = client(sitl, None)
    assert not signed_frame(fresh(bare))
    bare.mav.param_request_read_send(1, 1, b"MAV_SIGN_CFG", -1)  # unsigned, answered
    assert bare.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0) is not None
    good.mav.param_set_send(1, 1, b"MAV_SIGN_CFG", 2.0, MAV.MAV_PARAM_TYPE_REAL32)
    end = time.monotonic() + 10.0
    while not status(sitl).signing_enforced and time.monotonic() < end:
        time.sleep(0.2)
    assert signed_frame(fresh(bare))
    good.close()
    bare.close()


def test_the_key_survives_a_restart_and_signing_turns_off(sitl) -> None:
    last = status(sitl)
    print(f"\n[signing] refusals before the restart: {last.refused_unsigned} unsigned, "
          f"{last.refused_bad_signature} bad signature; accepted {last.accepted_signed} signed, "
          f"{last.accepted_unsigned} unsigned let through")
    ts0 = int.from_bytes(key_path(sitl.state, 1).read_bytes()[32:], "little")
    sitl.stop("bridge")
    ts1 = int.from_bytes(key_path(sitl.state, 1).read_bytes()[32:], "little")
    assert ts1 >= ts0 > 0
    sitl.start_bridge()
    good = client(sitl, KEY)
    assert fresh(good).get_signed()
    st = subprocess.run([*CLI, "status", "--connect", sitl.ep_bridge, "--timeout", "10"], capture_output=True,
                        text=True, timeout=60, cwd=ROOT)
    assert st.returncode == 0, st.stderr
    print("\n[signing] tricopter status after the restart:\n" + "\n".join(
        line for line in st.stdout.splitlines() if "MAVLink" in line or "signing" in line))
    assert "signing on (MAV_SIGN_CFG 2" in st.stdout and "refused" in st.stdout, st.stdout
    bare = client(sitl, None)
    setup_signing(bare, bytes(32), 0)  # unsigned: refused
    time.sleep(0.5)
    assert key_path(sitl.state, 1).exists()
    setup_signing(good, bytes(32), 0)  # signed with the key: signing off
    assert statustext(bare, "MAVLink signing off") is not None
    assert not key_path(sitl.state, 1).exists()
    assert not signed_frame(fresh(bare))
    assert arm(bare, True) == MAV.MAV_RESULT_ACCEPTED
    assert arm(bare, False) == MAV.MAV_RESULT_ACCEPTED
    good.close()
    bare.close()


def test_tricopter_gcs_sets_up_signs_with_and_disables_a_key(sitl, tmp_path, capsys) -> None:
    from gcs import cli

    url = ["--connect", f"udpout:127.0.0.1:{sitl.gcs_listen}", "--timeout", "30", "--no-progress"]
    keyfile = tmp_path / "vehicle.key"
    assert cli.main([*url, "signing", "setup", str(keyfile)]) == 0  # a new random key, given unsigned
    assert keyfile.stat().st_mode & 0o077 == 0
    key = bytes.fromhex(keyfile.read_text())
    assert key_path(sitl.state, 1).read_bytes()[:32] == key
    assert cli.main([*url, "--key", str(keyfile), "params", "get", "MAV_SIGN_CFG"]) == 0
    assert "MAV_SIGN_CFG = 2" in capsys.readouterr().out
    assert cli.main([*url, "disarm"]) == 1  # unsigned: never answered
    assert cli.main([*url, "signing", "disable"]) == 1  # needs the key in force
    assert cli.main([*url, "--key", str(keyfile), "signing", "disable"]) == 0
    assert not key_path(sitl.state, 1).exists()


def _mavproxy() -> str | None:
    exe = Path(sys.executable).parent / "mavproxy.py"
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy not installed")
def test_mavproxy_signing_setup_arms_signed_and_removes_the_key(sitl, tmp_path) -> None:
    key = hashlib.sha256(b"tricoptertest").digest()  # MAVProxy's key from its passphrase
    out: list[str] = []
    mp = subprocess.Popen([sys.executable, _mavproxy(), f"--master=udpout:127.0.0.1:{sitl.gcs_listen}",
                           "--default-modules=signing,arm,cmdlong,link", "--nowait"], stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                          cwd=tmp_path)
    threading.Thread(target=lambda: out.extend(mp.stdout), daemon=True).start()

    def say(cmd: str, until, timeout: float = 30.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            mp.stdin.write(cmd + "\n")
            mp.stdin.flush()
            t_again = time.monotonic() + 3.0
            while time.monotonic() < min(t_again, end):
                if until():
                    return True
                time.sleep(0.1)
        return until()

    watch = client(sitl, None, heartbeat=False)
    try:
        assert say("", lambda: any("Detected vehicle" in line for line in out), 60), "".join(out)[-2000:]
        assert say("signing setup tricoptertest", lambda: key_path(sitl.state, 1).exists()), "".join(out)
        assert key_path(sitl.state, 1).read_bytes()[:32] == key
        assert say("arm throttle", lambda: bool(fresh_heartbeat(watch).base_mode
                                                & MAV.MAV_MODE_FLAG_SAFETY_ARMED), 60), "".join(out)[-2000:]
        assert say("disarm", lambda: not fresh_heartbeat(watch).base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
        assert say("signing remove", lambda: not key_path(sitl.state, 1).exists()), "".join(out)[-2000:]
    finally:
        watch.close()
        mp.stdin.close()
        stop(mp, 10.0)
