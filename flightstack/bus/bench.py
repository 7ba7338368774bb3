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

__all__ = ["STOP_STEP", "sample_bundle", "codec_costs", "ping", "pong", "main"]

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
    good = np.array(rtts)
    q = np.percentile(good, [50, 90, 99, 99.9]) if len(good) else [float("nan")] * 4
    return {"n": n, "lost": lost, "mismatched": mismatched, "rtt_p50_s": float(q[0]),
            "rtt_p90_s": float(q[1]), "rtt_p99_s": float(q[2]), "rtt_p999_s": float(q[3]),
            "rtt_max_s": float(good.max()) if len(good) else float("nan"),
            "rtt_mean_s": float(good.mean()) if len(good) else float("nan")}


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
    args = p.parse_args(argv)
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
