"""The shared-memory exchange (flightstack.bus.shm) and its negotiation (flightstack.bus.startup): a round
trip between two processes, no torn record under a hammering writer, a mailbox of another schema
refused, a crashed creator's mailbox cleaned, the agreement's outcomes, and (slow) a dead peer detected
over the mailbox and the lockstep SITL flying bit for bit the same over shm and forced zenoh.

Every second process is a real process, stopped by its own pid."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from flightstack.bus import InProcessBus, free_endpoint
from flightstack.bus import shm as shm_mod
from flightstack.bus.bench import sample_bundle
from flightstack.bus.shm import (
    SHM_DIR,
    ExchangeBus,
    SchemaMismatchError,
    ShmMailbox,
    clean_stale,
    shm_supported,
)
from flightstack.bus.startup import (
    ANSWER,
    OFFER,
    ExchangeAnswer,
    ExchangeError,
    ExchangeOffer,
    ExchangeSchemaError,
)
from flightstack.msg import ActuatorCommand, decode, encode
from flightstack.msg.topics import ACTUATOR_COMMAND, SENSORS

pytestmark = [pytest.mark.skipif(shm_supported() is not None, reason=str(shm_supported())),
              pytest.mark.xdist_group("wall_clock")]

PEER = [sys.executable, str(Path(__file__).with_name("shm_peer.py"))]
CLI = [sys.executable, "-m", "sim.harness.cli"]


def _files(name: str) -> list[str]:
    return [f for f in (name, f"sem.{name}-s", f"sem.{name}-c") if os.path.exists(os.path.join(SHM_DIR, f))]


def _peer(*args: str) -> subprocess.Popen:
    return subprocess.Popen([*PEER, *args], stdout=subprocess.PIPE, text=True)


def _stop(p: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if p.poll() is None:
        os.kill(p.pid, sig)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


@pytest.mark.parametrize("spin_us", [None, 0.0])
def test_a_round_trip_between_two_processes(spin_us) -> None:
    """Spinning first (the default), and blocking at once on the semaphore every time (spin 0)."""
    kw = {} if spin_us is None else {"spin_s": spin_us * 1e-6}
    mb = ShmMailbox.create(**kw)
    peer = _peer("echo", mb.name, mb.nonce, *([] if spin_us is None else [str(spin_us)]))
    try:
        assert peer.stdout.readline().strip() == "ready"
        rng = np.random.default_rng(3)
        for k in range(2000):
            b = sample_bundle(k, rng, mocap=k % 2 == 0, truth=k % 3 == 0)
            mb.out_ring.write(encode(b))
            assert mb.in_ring.wait(5.0), f"no answer to exchange {k}"
            cmd = decode(mb.in_ring.pop())
            assert isinstance(cmd, ActuatorCommand) and cmd.step == k and cmd.armed
            np.testing.assert_array_equal(cmd.u, 2.0 * b.w_rel)
        assert mb.in_ring.overruns == 0 and mb.in_ring.pop() is None
        if spin_us == 0.0:
            # answers that were not there at once woke this process from the semaphore (the others
            # came while the wake-up of the peer had pre-empted it)
            assert mb.in_ring.wakeups > 0
    finally:
        _stop(peer)
        mb.close()
    assert _files(mb.name) == []  # the creator removes its segment and semaphores


def test_an_idle_reader_costs_no_cpu() -> None:
    import psutil

    mb = ShmMailbox.create()
    peer = _peer("echo", mb.name, mb.nonce)
    try:
        assert peer.stdout.readline().strip() == "ready"
        proc = psutil.Process(peer.pid)
        time.sleep(0.5)
        c0 = sum(proc.cpu_times()[:2])
        time.sleep(3.0)  # nothing written: the peer spins 0.5 ms, then sleeps on the semaphore
        used = sum(proc.cpu_times()[:2]) - c0
        assert used < 0.03, f"an idle reader used {used:.3f} s of CPU in 3 s"
        mb.out_ring.write(encode(sample_bundle(1)))  # and it still wakes
        assert mb.in_ring.wait(5.0) and decode(mb.in_ring.pop()).step == 1
    finally:
        _stop(peer)
        mb.close()


def test_the_bus_facade_carries_the_two_topics_and_delegates_the_rest() -> None:
    """The plant's side of ExchangeBus against a peer process: publish, poller and subscription."""
    inner = InProcessBus()
    bus = ExchangeBus(inner)
    mb = ShmMailbox.create()
    peer = _peer("echo", mb.name, mb.nonce)
    try:
        assert peer.stdout.readline().strip() == "ready"
        bus.use(mb)
        got = []
        inner.subscribe("estimate", got.append)  # noqa: F841 - other topics stay on the inner bus
        with bus.poller(ACTUATOR_COMMAND) as poller:
            with pytest.raises(RuntimeError, match="already has a reader"):
                bus.subscribe(ACTUATOR_COMMAND, print)
            for k in range(50):
                bus.publish(SENSORS, sample_bundle(k))
                cmd = poller.spin_for(lambda c, k=k: c.step == k, 5.0)
                assert cmd is not None and cmd.step == k
            assert poller.spin_for(None, 0.05) is None  # times out (blocked, not spinning)
        seen: list[int] = []
        answered = threading.Semaphore(0)

        def on_cmd(c) -> None:
            seen.append(c.step)
            answered.release()

        sub = bus.subscribe(ACTUATOR_COMMAND, on_cmd)  # a delivery thread, as zenoh's callbacks
        for k in range(50, 70):
            bus.publish(SENSORS, sample_bundle(k))
            assert answered.acquire(timeout=5.0), f"no answer to {k}"
        sub.close()
        assert seen == list(range(50, 70))
        assert inner.stats[SENSORS].published == 70 and inner.stats[ACTUATOR_COMMAND].received == 70
        with pytest.raises(TypeError, match="carries SensorBundle"):
            bus.publish(SENSORS, ActuatorCommand())
        # the incoming topic over the inner bus meanwhile: counted and dropped, never delivered
        with bus.poller(ACTUATOR_COMMAND) as poller:
            inner.publish(ACTUATOR_COMMAND, ActuatorCommand(step=7))
            inner.publish_raw(ACTUATOR_COMMAND, b"garbage")
            assert poller.poll() is None
        assert bus.stray == 1 and inner.stats[ACTUATOR_COMMAND].decode_errors == 1
    finally:
        _stop(peer)
        bus.close()


def test_no_torn_record_under_a_hammering_writer() -> None:
    mb = ShmMailbox.create()
    peer = _peer("hammer", mb.name, mb.nonce)
    try:
        assert peer.stdout.readline().strip() == "ready"
        ring = mb.in_ring
        last, reads = -1, 0
        end = time.monotonic() + 30.0  # a loaded machine: until the writer has lapped us, at most 30 s
        while time.monotonic() < end and (reads < 5000 or ring.overruns == 0):
            p = ring.pop()
            if p is None:
                continue
            v = np.frombuffer(p, np.uint64)
            assert v.size == 400 and np.all(v == v[0]), f"torn record: {np.unique(v)}"
            assert int(v[0]) > last  # in order, never one already read
            last = int(v[0])
            reads += 1
    finally:
        _stop(peer)
        mb.close()
    assert reads >= 5000  # a reader without the seqlock met torn records at about 2 per 1000 here
    assert ring.overruns > 0  # the writer lapped the reader: overwritten slots were met and skipped


def test_a_mailbox_of_another_schema_is_refused() -> None:
    peer = _peer("create", "deadbeef", "12345678")
    try:
        name, nonce = peer.stdout.readline().split()
        with pytest.raises(SchemaMismatchError, match="another message schema: SensorBundle deadbeef") as e:
            ShmMailbox.attach(name, nonce)
        assert "ActuatorCommand 12345678" in str(e.value)
        with pytest.raises(shm_mod.MailboxError, match="nonce"):  # not the offer's segment
            ShmMailbox.attach(name, "00" * 8)
    finally:
        _stop(peer)
    clean_stale()


def test_a_crashed_creators_mailbox_is_cleaned_at_the_next_start() -> None:
    dead = _peer("create")
    alive = _peer("create")
    try:
        name, _ = dead.stdout.readline().split()
        live_name, _ = alive.stdout.readline().split()
        _stop(dead, signal.SIGKILL)  # no clean-up of its own
        assert len(_files(name)) == 3
        mb = ShmMailbox.create()  # the next start: removes what exited processes left
        try:
            assert _files(name) == []
            assert len(_files(live_name)) == 3  # a living creator's mailbox stays
        finally:
            mb.close()
    finally:
        _stop(alive)
    assert sorted(clean_stale()) == sorted([live_name, f"sem.{live_name}-s", f"sem.{live_name}-c"])


def _agree(plant_mode: str, stack_mode: str, **kw):
    bus = InProcessBus()
    offer = ExchangeOffer(bus, plant_mode, zenoh_only=kw.get("plant_zenoh_only"))
    answer = ExchangeAnswer(bus, stack_mode, zenoh_only=kw.get("stack_zenoh_only"))
    out: dict = {}

    def stack_side() -> None:
        try:
            out["stack"] = answer.negotiate(timeout=kw.get("timeout", 5.0))
        except ExchangeError as exc:
            out["stack"] = exc

    t = threading.Thread(target=stack_side)
    t.start()
    try:
        out["plant"] = offer.negotiate(timeout=kw.get("timeout", 5.0))
    except ExchangeError as exc:
        out["plant"] = exc
    t.join(10)
    return out, offer, answer


def _close(*mbs) -> None:
    for m in mbs:
        if isinstance(m, ShmMailbox):
            m.close()


def test_the_agreement_on_one_host_and_when_zenoh_is_asked_for() -> None:
    out, offer, answer = _agree("auto", "auto")
    p, s = out["plant"], out["stack"]
    assert isinstance(p, ShmMailbox) and isinstance(s, ShmMailbox) and p.name == s.name
    assert offer.why is None and answer.why is None
    _close(s, p)
    for pm, sm in (("zenoh", "auto"), ("auto", "zenoh"), ("zenoh", "zenoh")):
        out, offer, answer = _agree(pm, sm)
        assert out["plant"] is None and out["stack"] is None, (pm, sm)
        assert "--exchange zenoh" in (offer.why or answer.why)
    out, offer, answer = _agree("auto", "auto", stack_zenoh_only="the commands go to hardware")
    assert out["plant"] is None and out["stack"] is None and offer.why == "the commands go to hardware"
    out, _, _ = _agree("shm", "zenoh")  # forced shared memory that cannot be: the plant's error
    assert isinstance(out["plant"], ExchangeError) and "the stack answered zenoh" in str(out["plant"])
    assert out["stack"] is None
    out, _, _ = _agree("zenoh", "shm")
    assert isinstance(out["stack"], ExchangeError) and "the plant offers zenoh" in str(out["stack"])
    assert isinstance(out["plant"], ExchangeError) and "refused" in str(out["plant"])
    assert [f for f in os.listdir(SHM_DIR) if f.startswith(f"tcx-{os.getpid()}-")] == []


def test_another_host_keeps_zenoh(monkeypatch) -> None:
    # the plant negotiates in this thread, the stack in another: each reads its own host's boot id
    monkeypatch.setattr(shm_mod, "boot_id", lambda: "plant-host" if threading.current_thread()
                        is threading.main_thread() else "stack-host")
    out, offer, answer = _agree("auto", "auto")
    assert out["plant"] is None and out["stack"] is None
    assert "different hosts" in offer.why and "different hosts" in answer.why
    out, _, _ = _agree("auto", "shm")
    assert isinstance(out["stack"], ExchangeError) and "different hosts" in str(out["stack"])
    assert isinstance(out["plant"], ExchangeError) and "refused" in str(out["plant"])
    assert [f for f in os.listdir(SHM_DIR) if f.startswith(f"tcx-{os.getpid()}-")] == []


def test_an_offer_of_another_schema_is_refused_on_both_sides() -> None:
    bus = InProcessBus()
    answer = ExchangeAnswer(bus, "auto")
    answers = []
    bus.subscribe_raw(ANSWER, lambda _t, p: answers.append(json.loads(p)))
    bad = {"v": 1, "mode": "shm", "nonce": "ab" * 8, "boot_id": shm_mod.boot_id(), "segment": "tcx-1-x",
           "schema": {"SensorBundle": 1, "ActuatorCommand": 2}}
    bus.publish_raw(OFFER, json.dumps(bad).encode())
    with pytest.raises(ExchangeSchemaError, match="SensorBundle 00000001"):
        answer.negotiate(timeout=1.0)
    assert answers[-1]["mode"] == "refused" and "another message schema" in answers[-1]["why"]
    # the plant's side of a refusal
    bus2 = InProcessBus()
    offer = ExchangeOffer(bus2, "auto")
    bus2.subscribe_raw(OFFER, lambda _t, p: bus2.publish_raw(ANSWER, json.dumps(
        {"nonce": json.loads(p)["nonce"], "mode": "refused", "why": "schema differs"}).encode()))
    with pytest.raises(ExchangeError, match="refused the exchange: schema differs"):
        offer.negotiate(timeout=2.0)
    assert [f for f in os.listdir(SHM_DIR) if f.startswith(f"tcx-{os.getpid()}-")] == []


# --- real plant and stack processes -------------------------------------------------------------------
def _flight(tmp_path: Path, tag: str) -> tuple[subprocess.Popen, subprocess.Popen, Path, Path]:
    ep = free_endpoint()
    common = ["--seed", "1", "--exchange", "shm", "--low-latency"]
    rs, rk = tmp_path / f"{tag}_sim.json", tmp_path / f"{tag}_stack.json"
    sim = subprocess.Popen([*CLI, "sim", *common, "--listen", ep, "--speed", "1", "--report", str(rs)],
                           stderr=subprocess.PIPE, text=True)
    stack = subprocess.Popen([*CLI, "stack", *common, "--connect", ep, "--no-mavlink", "--log-dir", "",
                              "--hover", "1", "--report", str(rk)], stderr=subprocess.PIPE, text=True)
    return sim, stack, rs, rk


def _wait_line(p: subprocess.Popen, text: str, timeout: float) -> str:
    lines = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = p.stderr.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            threading.Thread(target=lambda: [None for _ in p.stderr], daemon=True).start()  # keep draining
            return line
    raise AssertionError(f"{text!r} not seen:\n{''.join(lines[-30:])}")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_dead_peer_is_detected_over_the_mailbox_and_its_segment_cleaned(tmp_path) -> None:
    # the stack dies: the plant reports it lost (its peer timeout) and removes its mailbox
    sim, stack, rs, _ = _flight(tmp_path, "a")
    try:
        line = _wait_line(sim, "exchange over shared memory: mailbox", 240)
        name = line.split("mailbox ")[1].split()[0]
        time.sleep(2.0)
        t0 = time.monotonic()
        _stop(stack, signal.SIGKILL)
        assert sim.wait(30) == 1
        assert time.monotonic() - t0 < 2.0 + 5.0
        rep = json.loads(rs.read_text())
        assert rep["stack_lost"] and rep["exchange"]["mode"] == "shm" and rep["exchanges"] > 100
        assert _files(name) == []
    finally:
        _stop(sim)
        _stop(stack)
    # the plant falls silent: the stack reports it lost and leaves the creator's segment; once the
    # creator is gone, the next start's cleanup removes it. (The plant is stopped, not killed, until
    # the stack has exited: its pid stays alive, so no other test's start, on another worker, cleans its
    # segment up meanwhile.)
    sim, stack, _, rk = _flight(tmp_path, "b")
    try:
        line = _wait_line(stack, "exchange over shared memory: mailbox", 240)
        name = line.split("mailbox ")[1].split()[0]
        time.sleep(2.0)
        os.kill(sim.pid, signal.SIGSTOP)
        assert stack.wait(30) == 1
        rep = json.loads(rk.read_text())
        assert rep["plant_lost"] and rep["exchange"]["mode"] == "shm" and rep["exchanges"] > 100
        assert len(_files(name)) == 3  # the stack (not the creator) removed nothing
        sim.kill()
        sim.wait(10)
        clean_stale()  # (or another worker's start just before it)
        assert _files(name) == []
    finally:
        _stop(sim)
        _stop(stack)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_lockstep_flight_is_bit_for_bit_the_same_over_shm_and_zenoh(tmp_path) -> None:
    from sim.harness.sitl import SitlConfig, run_sitl

    prints = {}
    for mode in ("shm", "zenoh"):
        rep = run_sitl(SitlConfig(speed=None, seed=1, hover=1.0, duration=10.0, exchange=mode,
                                  report=str(tmp_path / f"{mode}.json"),
                                  extra_stack_args=["--no-mavlink", "--log-dir", ""]))
        assert rep["exit_codes"] == {"plant": 0, "stack": 0}, rep["errors"]
        assert rep["exchange"]["mode"] == mode and rep["stack"]["exchange"]["mode"] == mode
        assert rep["plant"]["resent"] == 0
        prints[mode] = (rep["plant"]["commands_sha256"], rep["plant"]["final_state_sha256"])
    assert prints["shm"] == prints["zenoh"]
