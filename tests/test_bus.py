"""flightstack.bus: both transports (in process and real zenoh sessions on loopback), mailboxes,
malformed payloads, callback errors, explicit endpoints without scouting, a router process with
two clients, a subprocess peer in lockstep, clean close."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from random_messages import random_message

import flightstack.msg as fm
from flightstack.bus import (
    BusClosedError,
    InProcessBus,
    Mailbox,
    ZenohBus,
    free_endpoint,
    free_port,
    match_topic,
    topic_key,
)
from flightstack.bus.bench import ping, sample_bundle
from flightstack.msg.topics import ACTUATOR_COMMAND, QUERIES, SENSORS, TOPICS

pytestmark = pytest.mark.timeout(90)

ROOT = Path(__file__).resolve().parents[1]
WAIT = 10.0  # generous: the machine is shared


def _python_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if not isinstance(t, threading._DummyThread)}


@pytest.fixture
def zpair():
    """Two zenoh peers in this process, b connected to a's explicit endpoint, scouting off."""
    ep = free_endpoint()
    a = ZenohBus("test", listen=[ep])
    b = ZenohBus("test", connect=[ep])
    try:
        assert b.wait_connected(1, WAIT) and a.wait_connected(1, WAIT)
        yield a, b
    finally:
        b.close()
        a.close()


@pytest.fixture(params=["inprocess", "zenoh"])
def pair(request):
    """(publisher bus, subscriber bus) of one transport."""
    if request.param == "inprocess":
        bus = InProcessBus("test")
        yield bus, bus
        bus.close()
    else:
        yield request.getfixturevalue("zpair")


def _ready(pub, topic: str) -> None:
    assert pub.wait_subscribed(topic, WAIT), f"no subscriber on {topic!r}"


# --- both transports -----------------------------------------------------------------------------
def test_round_trip_of_every_message_type(pair):
    a, b = pair
    rng = np.random.default_rng(3)
    topics = {t.type: name for name, t in TOPICS.items()}
    # every message travels on a topic or in a query (tests/test_bus_query.py round-trips those)
    queried = {q.request for q in QUERIES.values()} | {q.reply for q in QUERIES.values()}
    assert set(topics) | queried == set(fm.message_types())
    boxes = {name: b.mailbox(name) for name in topics.values()}
    for cls, name in topics.items():
        _ready(a, name)
        for opt in (True, False):
            msg = random_message(cls, rng, optional=opt)
            a.publish(name, msg)
            got = boxes[name].wait_for(timeout=WAIT)
            assert got is not None, name
            assert type(got) is cls and fm.messages_equal(got, msg), name
    for name in topics.values():
        assert b.stats[name].received == 2 and b.stats[name].decode_errors == 0
        assert a.stats[name].published == 2


def test_malformed_payloads_are_counted_and_dropped_while_good_ones_flow(pair):
    a, b = pair
    got: list[fm.ActuatorCommand] = []
    done = threading.Event()

    def on_cmd(c):
        got.append(c)
        if len(got) == 3:
            done.set()

    b.subscribe(ACTUATOR_COMMAND, on_cmd)
    _ready(a, ACTUATOR_COMMAND)
    good = [fm.ActuatorCommand(t=0.1 * k, step=k, u=np.full((3, 3), k), armed=True) for k in range(3)]
    a.publish(ACTUATOR_COMMAND, good[0])
    a.publish_raw(ACTUATOR_COMMAND, b"\x00garbage that is no message")
    a.publish_raw(ACTUATOR_COMMAND, good[1].encode()[:-4])          # truncated
    a.publish_raw(ACTUATOR_COMMAND, sample_bundle(1).encode())       # a valid message of the wrong type
    a.publish(ACTUATOR_COMMAND, good[1])
    a.publish_raw(ACTUATOR_COMMAND, b"")
    a.publish(ACTUATOR_COMMAND, good[2])
    assert done.wait(WAIT)
    assert [c.step for c in got] == [0, 1, 2]
    assert np.array_equal(got[2].u, np.full((3, 3), 2.0))
    st = b.stats[ACTUATOR_COMMAND]
    assert st.decode_errors == 4 and st.received == 3 and st.callback_errors == 0


def test_a_raising_callback_is_counted_and_does_not_stop_delivery(pair):
    a, b = pair
    seen: list[int] = []
    done = threading.Event()

    def bad(c):
        raise RuntimeError(f"subscriber bug at step {c.step}")

    def good(c):
        seen.append(c.step)
        if len(seen) == 5:
            done.set()

    b.subscribe(ACTUATOR_COMMAND, bad)
    b.subscribe(ACTUATOR_COMMAND, good)
    _ready(a, ACTUATOR_COMMAND)
    for k in range(5):
        a.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=k))
    assert done.wait(WAIT)
    assert seen == [0, 1, 2, 3, 4]
    assert b.stats[ACTUATOR_COMMAND].callback_errors == 5
    assert b.stats[ACTUATOR_COMMAND].received == 5  # decoded once per message, shared by both callbacks


def test_subscription_close_stops_delivery(pair):
    a, b = pair
    seen: list[int] = []
    sub = b.subscribe(ACTUATOR_COMMAND, lambda c: seen.append(c.step))
    mb = b.mailbox(ACTUATOR_COMMAND)
    _ready(a, ACTUATOR_COMMAND)
    a.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=1))
    assert mb.wait_for(timeout=WAIT).step == 1
    sub.close()
    sub.close()  # idempotent
    a.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=2))
    assert mb.wait_for(timeout=WAIT).step == 2  # the mailbox's own subscription still delivers
    assert seen == [1]


def test_a_callback_may_publish_and_unsubscribe_itself(pair):
    a, b = pair
    echoes = b.mailbox(SENSORS) if a is b else a.mailbox(SENSORS)
    seen: list[int] = []
    holder = {}

    def once(c):
        seen.append(c.step)
        b.publish(SENSORS, sample_bundle(c.step))  # publish from inside the delivery thread
        holder["sub"].close()                       # and unsubscribe from it

    holder["sub"] = b.subscribe(ACTUATOR_COMMAND, once)
    _ready(a, ACTUATOR_COMMAND)
    _ready(b, SENSORS)
    a.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=1))
    assert echoes.wait_for(timeout=WAIT).step == 1
    a.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=2))
    assert echoes.wait_for(timeout=0.3) is None
    assert seen == [1]


def test_raw_subscription_with_wildcards(pair):
    a, b = pair
    got: list[tuple[str, bytes]] = []
    done = threading.Event()

    def on_raw(topic, payload):
        got.append((topic, payload))
        if len(got) == 3:
            done.set()

    b.subscribe_raw("**", on_raw)
    for name in (SENSORS, "debug/x"):
        _ready(a, name)
    a.publish(SENSORS, sample_bundle(4))
    a.publish_raw("debug/x", b"anything")
    a.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=9))
    assert done.wait(WAIT)
    by_topic = dict(got)
    assert set(by_topic) == {SENSORS, "debug/x", ACTUATOR_COMMAND}
    assert fm.decode(by_topic[SENSORS]).step == 4 and by_topic["debug/x"] == b"anything"
    assert fm.ActuatorCommand.decode(by_topic[ACTUATOR_COMMAND]).step == 9


def test_publishing_the_wrong_type_on_a_declared_topic_raises(pair):
    a, _ = pair
    with pytest.raises(TypeError, match="carries ActuatorCommand, got SensorBundle"):
        a.publish(ACTUATOR_COMMAND, sample_bundle(0))
    with pytest.raises(ValueError, match="reserved"):
        a.publish_raw("bad*topic", b"")


def test_lockstep_exchange_between_two_threads(pair):
    """The plant's pattern: publish the bundle of step k, wait for the command of step k; the stack
    waits for bundles on a mailbox and answers each."""
    a, b = pair
    stack_in = b.mailbox(SENSORS)
    plant_in = a.mailbox(ACTUATOR_COMMAND)
    n = 200

    def stack():
        for _ in range(n):
            bnd = stack_in.wait_for(timeout=WAIT)
            b.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(bnd.t, bnd.step, 2.0 * bnd.w_rel, True))

    th = threading.Thread(target=stack)
    th.start()
    _ready(a, SENSORS)
    _ready(b, ACTUATOR_COMMAND)
    for k in range(n):
        bnd = sample_bundle(k)
        a.publish(SENSORS, bnd)
        cmd = plant_in.wait_for(lambda c, k=k: c.step == k, timeout=WAIT)
        assert cmd is not None, k
        assert np.array_equal(cmd.u, 2.0 * bnd.w_rel)
    th.join(WAIT)
    assert not th.is_alive()


def test_poller_spins_for_lockstep_answers_and_drops_malformed_payloads(pair):
    """The busy-waiting side of lockstep: a Poller returns decoded messages without blocking,
    skips those its predicate refuses, counts and drops malformed payloads, times out, keeps only
    ``depth`` payloads, and raises once closed."""
    a, b = pair
    poller = b.poller(SENSORS, depth=4)
    assert poller.poll() is None
    assert poller.spin_for(None, timeout=0.01) is None  # nothing published: a timeout, not a hang
    _ready(a, SENSORS)
    a.publish_raw(SENSORS, b"\x00not a bundle")
    for k in range(3):
        a.publish(SENSORS, sample_bundle(k))
    got = poller.spin_for(lambda m: m.step == 2, timeout=WAIT)
    assert got is not None and got.step == 2 and poller.skipped == 2
    assert b.stats[SENSORS].decode_errors == 1
    for k in range(10, 20):  # more than depth before anyone polls: the oldest are dropped
        a.publish(SENSORS, sample_bundle(k))
    time.sleep(0.5)  # all delivered (zenoh delivers in its own thread)
    seen = []
    while (m := poller.poll()) is not None:
        seen.append(m.step)
    assert seen == [16, 17, 18, 19]
    for k in range(30, 33):  # a real-time consumer that fell behind takes the freshest
        a.publish(SENSORS, sample_bundle(k))
    time.sleep(0.5)
    skipped = poller.skipped
    assert poller.latest().step == 32 and poller.skipped == skipped + 2 and poller.latest() is None
    poller.close()
    with pytest.raises(BusClosedError):
        poller.poll()


# --- in-process specifics ---------------------------------------------------------------------
def test_in_process_delivery_is_synchronous_and_copies_by_default():
    bus = InProcessBus()
    got = []
    bus.subscribe(ACTUATOR_COMMAND, got.append)
    u = np.zeros((3, 3))
    cmd = fm.ActuatorCommand(step=1, u=u)
    bus.publish(ACTUATOR_COMMAND, cmd)
    assert len(got) == 1 and got[0] is not cmd  # delivered before publish returned
    u[0, 0] = 5.0
    assert got[0].u[0, 0] == 0.0
    fast = InProcessBus(serialize=False)
    fast.subscribe(ACTUATOR_COMMAND, got.append)
    fast.publish(ACTUATOR_COMMAND, cmd)
    assert got[-1] is cmd


def test_mailbox_predicate_timeout_depth_latest():
    bus = InProcessBus()
    mb = bus.mailbox(ACTUATOR_COMMAND, depth=4)
    for k in range(6):
        bus.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=k))
    assert mb.dropped == 2 and len(mb) == 4
    assert mb.wait_for(lambda c: c.step == 4, timeout=0.0).step == 4
    assert mb.skipped == 2 and len(mb) == 1
    assert mb.poll().step == 5 and mb.poll() is None
    t0 = time.monotonic()
    assert mb.wait_for(timeout=0.05) is None
    assert 0.04 < time.monotonic() - t0 < 2.0
    for k in range(3):
        bus.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=10 + k))
    assert mb.latest(timeout=0).step == 12 and len(mb) == 0
    with pytest.raises(ValueError):
        Mailbox("x", depth=0)


def test_mailbox_wakes_a_waiting_thread_without_spinning():
    bus = InProcessBus()
    mb = bus.mailbox(SENSORS)
    out = {}

    def waiter():
        t0 = time.thread_time()
        out["msg"] = mb.wait_for(lambda b: b.step == 3, timeout=WAIT)
        out["cpu"] = time.thread_time() - t0

    th = threading.Thread(target=waiter)
    th.start()
    time.sleep(0.3)
    for k in range(4):
        bus.publish(SENSORS, sample_bundle(k))
    th.join(WAIT)
    assert out["msg"].step == 3
    assert out["cpu"] < 0.1  # it slept for 0.3 s instead of polling


def test_match_topic():
    assert match_topic("**", "sensors") and match_topic("**", "a/b/c")
    assert match_topic("a/*", "a/b") and not match_topic("a/*", "a/b/c")
    assert match_topic("a/**/c", "a/c") and match_topic("a/**/c", "a/x/y/c")
    assert not match_topic("sensors", "sensors2")
    assert topic_key("v1", SENSORS) == "tricopter/v1/sensors"


# --- zenoh specifics -----------------------------------------------------------------------------
def test_zenoh_key_space_is_tricopter_vehicle_topic():
    ep = free_endpoint()
    bus = ZenohBus("veh7", listen=[ep])
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("connect/endpoints", json.dumps([ep]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    raw = zenoh.open(cfg)
    got = []
    ev = threading.Event()

    def on(sample):
        got.append((str(sample.key_expr), sample.payload.to_bytes()))
        ev.set()

    sub = raw.declare_subscriber("tricopter/**", on)
    try:
        _ready(bus, SENSORS)
        bus.publish(SENSORS, sample_bundle(11))
        assert ev.wait(WAIT)
        key, payload = got[0]
        assert key == "tricopter/veh7/sensors"
        assert fm.SensorBundle.decode(payload).step == 11
    finally:
        sub.undeclare()
        raw.close()
        bus.close()


def test_two_peers_by_explicit_endpoints_and_no_scouting():
    ep_a, ep_c = free_endpoint(), free_endpoint()
    a = ZenohBus("test", listen=[ep_a])
    b = ZenohBus("test", connect=[ep_a])
    c = ZenohBus("test", listen=[ep_c])  # reachable only by its endpoint, which nobody was given
    try:
        assert a.wait_connected(1, WAIT) and b.wait_connected(1, WAIT)
        assert b.peers() == [a.zid] and a.peers() == [b.zid]
        at_b, at_a, at_c = b.mailbox(SENSORS), a.mailbox(ACTUATOR_COMMAND), c.mailbox(SENSORS)
        _ready(a, SENSORS)
        _ready(b, ACTUATOR_COMMAND)
        a.publish(SENSORS, sample_bundle(1))
        b.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=1))
        assert at_b.wait_for(timeout=WAIT).step == 1
        assert at_a.wait_for(timeout=WAIT).step == 1
        assert at_c.wait_for(timeout=0.5) is None
        assert c.peers() == [] and c.stats[SENSORS].received == 0
    finally:
        for bus in (c, b, a):
            bus.close()


def test_wait_subscribed_sees_only_real_subscribers(zpair):
    a, b = zpair
    t0 = time.monotonic()
    assert not a.wait_subscribed("nobody/listens", timeout=0.2)
    assert time.monotonic() - t0 >= 0.2
    assert not a.wait_subscribed(SENSORS, timeout=0.2)
    sub = b.subscribe(SENSORS, lambda m: None)
    assert a.wait_subscribed(SENSORS, timeout=WAIT)
    sub.close()
    deadline = time.monotonic() + WAIT
    while a.wait_subscribed(SENSORS, timeout=0) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not a.wait_subscribed(SENSORS, timeout=0)  # the undeclaration reached a


@pytest.mark.parametrize("other_low_latency", [True, False], ids=["both", "mixed"])
def test_low_latency_transport(other_low_latency):
    ep = free_endpoint()
    a = ZenohBus("test", listen=[ep], low_latency=True)
    b = ZenohBus("test", connect=[ep], low_latency=other_low_latency)
    try:
        assert b.wait_connected(1, WAIT)
        at_b = b.mailbox(SENSORS)
        _ready(a, SENSORS)
        for k in range(50):
            bnd = sample_bundle(k, truth=True)
            a.publish(SENSORS, bnd)
            got = at_b.wait_for(timeout=WAIT)
            assert got is not None and fm.messages_equal(got, bnd)
    finally:
        b.close()
        a.close()


def test_vehicles_are_isolated(zpair):
    a, b = zpair
    other = ZenohBus("other", connect=[a.listen[0]])
    try:
        assert other.wait_connected(1, WAIT)
        mine, theirs = b.mailbox(SENSORS), other.mailbox(SENSORS)
        _ready(a, SENSORS)
        a.publish(SENSORS, sample_bundle(2))
        assert mine.wait_for(timeout=WAIT).step == 2
        assert theirs.wait_for(timeout=0.5) is None
    finally:
        other.close()


@pytest.mark.parametrize("direct", [True, False], ids=["direct", "indirect"])
def test_close_is_clean(direct):
    before = _python_threads()
    ep = free_endpoint()
    a = ZenohBus("test", listen=[ep], direct_callbacks=direct)
    b = ZenohBus("test", connect=[ep], direct_callbacks=direct)
    assert b.wait_connected(1, WAIT)
    mb = b.mailbox(SENSORS)
    b.subscribe(ACTUATOR_COMMAND, lambda c: None)
    _ready(a, SENSORS)
    a.publish(SENSORS, sample_bundle(0))
    assert mb.wait_for(timeout=WAIT) is not None
    out = {}

    def waiter():
        try:
            mb.wait_for(timeout=30.0)
        except BusClosedError as e:
            out["err"] = e
            out["t"] = time.monotonic()

    th = threading.Thread(target=waiter)
    th.start()
    time.sleep(0.1)
    t0 = time.monotonic()
    b.close()
    th.join(5.0)
    assert "err" in out and out["t"] - t0 < 2.0  # the waiter woke at once
    b.close()  # idempotent
    a.close()
    with pytest.raises(BusClosedError):
        a.publish(SENSORS, sample_bundle(1))
    with pytest.raises(BusClosedError):
        b.subscribe(SENSORS, lambda m: None)
    deadline = time.monotonic() + 5.0
    while _python_threads() - before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not (_python_threads() - before), _python_threads() - before


def test_config_errors():
    with pytest.raises(ValueError, match="needs a router"):
        ZenohBus(mode="client")
    with pytest.raises(ValueError, match="endpoint"):
        ZenohBus(listen=["127.0.0.1:7447"])
    with pytest.raises(ValueError, match="mode"):
        ZenohBus(mode="router")
    with pytest.raises(ValueError, match="vehicle"):
        ZenohBus("a*b")


# --- processes ---------------------------------------------------------------------------------
def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _wait_port(port: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


@pytest.mark.timeout(120)
def test_router_process_with_two_clients():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", "sim.harness.cli", "router", "--listen", ep],
                            stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
    try:
        assert _wait_port(port, 60), "router did not listen"
        c1 = ZenohBus("test", mode="client", router=ep)
        c2 = ZenohBus("test", mode="client", router=ep)
        try:
            assert c1.routers() and c2.routers() and c1.routers() == c2.routers()
            assert c1.peers() == [] and c2.peers() == []
            at2, at1 = c2.mailbox(SENSORS), c1.mailbox(ACTUATOR_COMMAND)
            _ready(c1, SENSORS)
            _ready(c2, ACTUATOR_COMMAND)
            bnd = sample_bundle(5, truth=True, mocap=True)
            c1.publish(SENSORS, bnd)
            got = at2.wait_for(timeout=WAIT)
            assert got is not None and fm.messages_equal(got, bnd)
            c2.publish(ACTUATOR_COMMAND, fm.ActuatorCommand(step=5, u=np.eye(3)))
            assert at1.wait_for(timeout=WAIT).step == 5
        finally:
            c2.close()
            c1.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        err = proc.stderr.read()
        assert f"listening on {ep}" in err and "SIGTERM" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("mode", ["mailbox", "spin"])
def test_subprocess_peer_answers_every_bundle(mode):
    """The exchange benchmark's two sides in two processes: every bundle answered with its content
    (u = 2 w_rel), blocking on a Mailbox or both sides busy-waiting on Pollers."""
    ep = free_endpoint()
    with ZenohBus("proc", listen=[ep]) as bus:
        proc = subprocess.Popen([sys.executable, "-m", "flightstack.bus.bench", "pong", "--connect", ep,
                                 "--vehicle", "proc", "--idle-timeout", "30", "--mode", mode],
                                stdout=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
        try:
            res = ping(bus, n=300, warmup=20, timeout=WAIT, spin=mode == "spin")
            out, _ = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0
        assert res["lost"] == 0 and res["mismatched"] == 0
        assert res["rtt_p50_s"] < 0.05  # loose: a shared machine; the benchmark reports the real figure
        pong = json.loads(out.strip().splitlines()[-1])
        assert pong["answered"] == 320
        assert pong["stats"][SENSORS]["decode_errors"] == 0
        assert bus.stats[ACTUATOR_COMMAND].received == 320
