"""Benchmarks of the message codec and of the lockstep exchange over zenoh; each prints one JSON line.

    python -m flightstack.bus.bench codec
    python -m flightstack.bus.bench pong --connect tcp/127.0.0.1:PORT        # the stack's side
    python -m flightstack.bus.bench ping --listen tcp/127.0.0.1:PORT -n 5000 # the plant's side
    python -m flightstack.bus.bench pingpong -n 5000                        # both, two processes

``ping`` publishes a SensorBundle on ``sensors`` and waits (Mailbox, no spinning) for the
ActuatorCommand with the same ``step`` on ``actuator_command``; ``pong`` answers each bundle with
u = 2 w_rel (so the content is checked end to end). A bundle with step ``STOP_STEP`` stops pong.
``--mode spin``: both sides busy-wait on a Poller (as ``tricopter sitl --spin``): with
``--low-latency`` this is the floor of the SITL's exchange over zenoh, no plant or stack work in it.

    python -m flightstack.bus.bench shm -n 20000 [--mode spin|callback|mailbox] [--wake semaphore|fifo]
    python -m flightstack.bus.bench shm --raw -n 20000   # 96 doubles, no codec: the mailbox's floor

``shm``: the same ping and pong over a shared-memory mailbox (``flightstack.bus.shm``) between two
processes; ``spin`` answers from a Poller, ``callback`` from the mailbox's delivery thread (as the
stack's default path), ``mailbox`` through a Mailbox (one thread hand-off more). ``--spin-us``: the
readers' busy-wait before they block (0: block at once, the wake-up primitive's own round trip).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import timeit
from typing import Any

import numpy as np

from flightstack.msg import (
    ActuatorCommand,
    EncoderSample,
    ImuSample,
    PoseMeasurement,
    SensorBundle,
    TruthState,
    decode,
    encode,
    message_types,
)
from flightstack.msg.topics import ACTUATOR_COMMAND, SENSORS

__all__ = ["STOP_STEP", "sample_bundle", "codec_costs", "ping", "pong", "shm_pingpong", "raw_ping",
           "raw_pong", "main"]

STOP_STEP = 2**64 - 1


def sample_bundle(step: int = 0, rng: np.random.Generator | None = None, *, mocap: bool = False,
                  truth: bool = False) -> SensorBundle:
    """A SensorBundle with random contents (R0_est present; mocap and truth when asked)."""
    rng = rng or np.random.default_rng(step)
    t = step * 5e-4
    return SensorBundle(
        t=t, step=step, imu=ImuSample(t, rng.standard_normal(3), rng.standard_normal(3)),
        encoders=EncoderSample(t, rng.standard_normal((3, 3, 3)), rng.standard_normal((3, 3))),
        w_rel=rng.standard_normal((3, 3)),
        mocap=PoseMeasurement(t, rng.standard_normal(3), rng.standard_normal((3, 3))) if mocap else None,
        R0_est=rng.standard_normal((3, 3)),
        truth=TruthState(t, *(rng.standard_normal(s) for s in ((3,), (3,), (3, 3), (3,), (3, 3, 3),
                                                                (3, 3), (3, 3)))) if truth else None)


def _time(fn: Any, n: int) -> float:
    return min(timeit.repeat(fn, number=n, repeat=5)) / n


def codec_costs(n: int = 20000) -> dict[str, dict[str, float]]:
    """Encode and decode cost [us] and size [bytes] of each message type (default contents) and
    of the lockstep pair (a SensorBundle with R0_est, with and without mocap and truth)."""
    cases: dict[str, Any] = {t.__name__: t() for t in message_types()}
    cases["SensorBundle+R0_est"] = sample_bundle(1)
    cases["SensorBundle+R0_est+mocap+truth"] = sample_bundle(1, mocap=True, truth=True)
    cases["ActuatorCommand"] = ActuatorCommand(0.1, 1, np.ones((3, 3)), True)
    out = {}
    for name, msg in cases.items():
        data = encode(msg)
        out[name] = {"bytes": len(data), "encode_us": _time(lambda m=msg: encode(m), n) * 1e6,
                     "decode_us": _time(lambda d=data: decode(d), n) * 1e6}
    return out


def pong(bus: Any, idle_timeout: float = 10.0, mode: str = "mailbox") -> dict[str, Any]:
    """Answer every SensorBundle with an ActuatorCommand (u = 2 w_rel) until STOP_STEP or
    ``idle_timeout`` s without a bundle. mode "mailbox": the answering thread waits on a Mailbox
    (as the stack's scheduler would); "callback": answer inside the subscriber callback; "spin":
    busy-wait on a Poller (as the stack with ``--spin``)."""
    answered = 0
    bus.wait_subscribed(ACTUATOR_COMMAND, timeout=idle_timeout)  # else the first answer may be lost
    if mode == "callback":
        import threading

        done = threading.Event()

        def on_bundle(b: SensorBundle) -> None:
            nonlocal answered
            if b.step == STOP_STEP:
                done.set()
                return
            bus.publish(ACTUATOR_COMMAND, ActuatorCommand(b.t, b.step, 2.0 * b.w_rel, True))
            answered += 1

        sub = bus.subscribe(SENSORS, on_bundle)
        last = -1
        while not done.wait(idle_timeout):
            if answered == last:
                break
            last = answered
        sub.close()
    else:
        mb = bus.poller(SENSORS, depth=16) if mode == "spin" else bus.mailbox(SENSORS, depth=16)
        wait = mb.spin_for if mode == "spin" else mb.wait_for
        while True:
            b = wait(timeout=idle_timeout)
            if b is None or b.step == STOP_STEP:
                break
            bus.publish(ACTUATOR_COMMAND, ActuatorCommand(b.t, b.step, 2.0 * b.w_rel, True))
            answered += 1
        mb.close()
    return {"answered": answered, "stats": bus.stats.snapshot()}


def ping(bus: Any, n: int = 5000, warmup: int = 200, timeout: float = 1.0,
         check: bool = True, spin: bool = False) -> dict[str, Any]:
    """``n`` timed SensorBundle -> ActuatorCommand round trips (after ``warmup`` untimed ones);
    returns the latency percentiles [s], the lost exchanges and the content mismatches. ``spin``:
    busy-wait for each answer on a Poller instead of blocking on a Mailbox."""
    mb = bus.poller(ACTUATOR_COMMAND, depth=16) if spin else bus.mailbox(ACTUATOR_COMMAND, depth=16)
    wait = mb.spin_for if spin else mb.wait_for
    if not bus.wait_subscribed(SENSORS, timeout=10.0):
        raise RuntimeError("no subscriber on 'sensors' (is pong running?)")
    rng = np.random.default_rng(0)
    rtts: list[float] = []
    lost = mismatched = 0
    k = 0
    for i in range(warmup + n):
        k += 1
        b = sample_bundle(k, rng)
        t0 = time.perf_counter()
        bus.publish(SENSORS, b)
        cmd = wait(lambda c, k=k: c.step == k, timeout)
        t1 = time.perf_counter()
        if cmd is None:
            lost += 1
            continue
        if check and not np.array_equal(cmd.u, 2.0 * b.w_rel):
            mismatched += 1
        if i >= warmup:
            rtts.append(t1 - t0)
    bus.publish(SENSORS, SensorBundle(step=STOP_STEP))
    mb.close()
    return _percentiles(n, lost, mismatched, rtts)


RAW_STOP = b"stop"
HELLO = b"hello"


def raw_ping(ring_out: Any, ring_in: Any, n: int, warmup: int = 200, doubles: int = 96) -> dict[str, Any]:
    """Round trips of a ``doubles``-double record, no codec, ring to ring (the mailbox's floor)."""
    rec = np.zeros(doubles)
    rtts = []
    lost = 0
    for i in range(warmup + n):
        rec[0] = i
        payload = rec.tobytes()
        t0 = time.perf_counter()
        ring_out.write(payload)
        got = None
        if ring_in.wait(1.0):
            got = ring_in.pop()
        t1 = time.perf_counter()
        if got is None or np.frombuffer(got)[0] != i:
            lost += 1
            continue
        if i >= warmup:
            rtts.append(t1 - t0)
    ring_out.write(RAW_STOP)
    return _percentiles(n, lost, 0, rtts)


def raw_pong(ring_in: Any, ring_out: Any, idle_timeout: float = 10.0) -> int:
    answered = 0
    while ring_in.wait(idle_timeout):
        while (p := ring_in.pop()) is not None:
            if p == RAW_STOP:
                return answered
            ring_out.write(p)
            answered += 1
    return answered


def _percentiles(n: int, lost: int, mismatched: int, rtts: list[float]) -> dict[str, Any]:
    good = np.array(rtts)
    q = np.percentile(good, [50, 90, 99, 99.9]) if len(good) else [float("nan")] * 4
    return {"n": n, "lost": lost, "mismatched": mismatched, "rtt_p50_s": float(q[0]),
            "rtt_p90_s": float(q[1]), "rtt_p99_s": float(q[2]), "rtt_p999_s": float(q[3]),
            "rtt_max_s": float(good.max()) if len(good) else float("nan"),
            "rtt_mean_s": float(good.mean()) if len(good) else float("nan")}


def shm_pingpong(n: int = 20000, warmup: int = 200, mode: str = "spin", wake: str = "semaphore",
                 spin_us: float | None = None, raw: bool = False) -> dict[str, Any]:
    """``n`` round trips over a shared-memory mailbox between this process (the plant's side) and a
    second one (the stack's), the pong stopped by its own pid if it does not end."""
    from flightstack.bus import InProcessBus
    from flightstack.bus.shm import SPIN_S, ExchangeBus, ShmMailbox

    spin_s = SPIN_S if spin_us is None else spin_us * 1e-6
    mb = ShmMailbox.create(wake=wake, spin_s=spin_s)
    cmd = [sys.executable, "-m", "flightstack.bus.bench", "shm-pong", mb.name, mb.nonce, "--mode", mode,
           "--wake", wake, "--spin-us", str(spin_s * 1e6), *(["--raw"] if raw else [])]
    proc = subprocess.Popen(cmd)
    try:
        if not (mb.in_ring.wait(30.0) and mb.in_ring.pop() == HELLO):
            raise RuntimeError("the pong process did not attach the mailbox within 30 s")
        if raw:
            res = raw_ping(mb.out_ring, mb.in_ring, n, warmup)
        else:
            with ExchangeBus(InProcessBus()) as bus:
                bus.use(mb)
                res = ping(bus, n, warmup, spin=mode == "spin")
    finally:
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        mb.close()
    res.update(transport="shm", mode="raw" if raw else mode, wake=wake, spin_us=spin_s * 1e6)
    return res


def _shm_pong(args: argparse.Namespace) -> dict[str, Any]:
    from flightstack.bus import InProcessBus
    from flightstack.bus.shm import ExchangeBus, ShmMailbox

    mb = ShmMailbox.attach(args.name, args.nonce, wake=args.wake, spin_s=args.spin_us * 1e-6)
    mb.out_ring.write(HELLO)  # attached: ping may start (a reader takes what is written after it attached)
    if args.raw:
        try:
            return {"answered": raw_pong(mb.in_ring, mb.out_ring, args.idle_timeout)}
        finally:
            mb.close()
    with ExchangeBus(InProcessBus()) as bus:
        bus.use(mb)
        return pong(bus, args.idle_timeout, args.mode)


def _zbus(args: argparse.Namespace) -> Any:
    from flightstack.bus.zenoh_bus import ZenohBus

    return ZenohBus(args.vehicle, listen=args.listen or (), connect=args.connect or (),
                    direct_callbacks=not args.indirect, low_latency=args.low_latency)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m flightstack.bus.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("codec", help="encode/decode cost of every message")
    for name in ("ping", "pong", "pingpong"):
        s = sub.add_parser(name)
        s.add_argument("--vehicle", default="bench")
        s.add_argument("--listen", action="append", help="zenoh endpoint to listen on (repeatable)")
        s.add_argument("--connect", action="append", help="zenoh endpoint to connect to (repeatable)")
        s.add_argument("--indirect", action="store_true", help="zenoh callbacks in a separate thread")
        s.add_argument("--low-latency", action="store_true", help="zenoh's low-latency transport")
        s.add_argument("-n", type=int, default=5000)
        s.add_argument("--warmup", type=int, default=200)
        s.add_argument("--mode", choices=("mailbox", "callback", "spin"), default="mailbox",
                       help="pong's answering (spin: ping spins for the answer too)")
        s.add_argument("--idle-timeout", type=float, default=10.0)
    for name in ("shm", "shm-pong"):
        s = sub.add_parser(name, help="the exchange over a shared-memory mailbox" if name == "shm" else None)
        if name == "shm-pong":
            s.add_argument("name")
            s.add_argument("nonce")
        s.add_argument("-n", type=int, default=20000)
        s.add_argument("--warmup", type=int, default=200)
        s.add_argument("--mode", choices=("mailbox", "callback", "spin"), default="spin")
        s.add_argument("--wake", choices=("semaphore", "fifo"), default="semaphore")
        s.add_argument("--spin-us", type=float, default=None, help="the readers' busy-wait before blocking")
        s.add_argument("--raw", action="store_true", help="96 doubles, no codec")
        s.add_argument("--idle-timeout", type=float, default=10.0)
    args = p.parse_args(argv)
    if args.cmd == "shm":
        res = shm_pingpong(args.n, args.warmup, args.mode, args.wake, args.spin_us, args.raw)
        print(json.dumps(res))
        return 0 if res["lost"] == 0 and res["mismatched"] == 0 else 1
    if args.cmd == "shm-pong":
        if args.spin_us is None:
            from flightstack.bus.shm import SPIN_S

            args.spin_us = SPIN_S * 1e6
        print(json.dumps(_shm_pong(args)), file=sys.stderr)
        return 0
    if args.cmd == "codec":
        print(json.dumps(codec_costs()))
        return 0
    if args.cmd == "pingpong":
        from flightstack.bus.net import free_endpoint

        ep = free_endpoint()
        cmd = [sys.executable, "-m", "flightstack.bus.bench", "pong", "--connect", ep,
               "--vehicle", args.vehicle, "--mode", args.mode, *(["--indirect"] if args.indirect else []),
               *(["--low-latency"] if args.low_latency else [])]
        proc = subprocess.Popen(cmd)
        args.listen, args.connect = [ep], []
        try:
            with _zbus(args) as bus:
                res = ping(bus, args.n, args.warmup, spin=args.mode == "spin")
        finally:
            proc.wait(timeout=20)
        res.update(mode=args.mode, direct_callbacks=not args.indirect, low_latency=args.low_latency)
        print(json.dumps(res))
        return 0 if res["lost"] == 0 and res["mismatched"] == 0 else 1
    with _zbus(args) as bus:
        if args.cmd == "ping":
            res = ping(bus, args.n, args.warmup, spin=args.mode == "spin")
        else:
            res = pong(bus, args.idle_timeout, args.mode)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
