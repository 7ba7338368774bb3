"""The hardware HAL's servo bus in real time against the simulated devices on ptys (their own
process, as real servos and ESCs would be): ``python -m sim.harness.hal_bench``.

Part 1, the three ways to run the XL430 cycle (2 kHz Goal PWM writes, a FAST SYNC READ every 2nd),
each alone and beside a thread that runs Python without pause (a stand-in for the stack's threads,
which want the GIL too):

* ``sdk thread``: a Python thread cycles the driver with dynamixel_sdk's packets (``codec="sdk"``);
* ``compiled thread``: the same thread, the packets built and parsed by ``protocol2``
  (``codec="compiled"``: per cycle one compiled call, os.write, poll, os.readv, one compiled call);
* ``nogil loop``: ``XL430Loop``, the whole cycle in one compiled call that never returns to Python.

Each prints writes/s, reads/s, missed write slots (a slot of the 0.5 ms grid with no write), servo
reads without a valid status, and for the busy thread how much of the GIL it got and the longest it
waited for it (the GIL the I/O held or made it wait for).

Part 2, the HAL as the stack runs it in real time (``HardwareActuators`` in periodic mode: the
nogil servo loop, the ESCs on the HAL thread), fed one armed command per 0.5 ms by a thread: the
servo write and read rates, missed slots, ESC current commands and telemetry per second, then a
servo that goes silent: the reads until ``no_response`` is latched.

Part 3, the four processes on this machine's cores: ``run_hil`` in real time (devices, plant,
stack on its hardware HAL, and the stack's MAVLink bridge), hovering, a servo going silent near
the end: the HAL's rates and missed slots, the plant's end-to-end deadline figures, and the fault.

Figures, not a test: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import threading
import time

import numpy as np

__all__ = ["main"]


def _serve(conn) -> None:
    """The devices' process: serve, answer commands on ``conn`` until "stop"."""
    from sim.devices import serve_devices

    h = serve_devices(6, 3, realtime=True, esc_kw={"timeout_s": 1.0})
    conn.send({"servo_port": h.servo_port, "esc_ports": h.esc_ports})
    try:
        while True:
            cmd = conn.recv()
            if cmd[0] == "stop":
                break
            if cmd[0] == "silent":
                h.bus.servo(cmd[1]).silent = bool(cmd[2])
                conn.send(True)
            elif cmd[0] == "stats":
                conn.send({"bus": dict(h.bus.stats), "esc": [dict(lk.stats) for lk in h.esc_links]})
    finally:
        h.close()


class _Devices:
    def __init__(self) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child,), daemon=True)
        self.proc.start()
        self.paths = self.conn.recv()

    def call(self, *cmd):
        self.conn.send(cmd)
        return self.conn.recv()

    def close(self) -> None:
        try:
            self.conn.send(("stop",))
        except OSError:
            pass
        self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5.0)


class _Busy:
    """A thread that runs Python without pause: its iterations per second say how much GIL it
    got, the gaps between its iterations how long it waited for it."""

    def __init__(self) -> None:
        self.stop = threading.Event()
        self.iters = 0
        self.gaps: list[float] = []
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        pc = time.perf_counter
        last = pc()
        gaps = self.gaps
        n = 0
        while not self.stop.is_set():
            t = pc()
            if t - last > 50e-6:
                gaps.append(t - last)
            last = t
            n += 1
        self.iters = n

    def __enter__(self) -> _Busy:
        self.t0 = time.perf_counter()
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join()
        self.span = time.perf_counter() - self.t0

    def summary(self, alone_rate: float | None) -> dict:
        g = np.asarray(self.gaps) if self.gaps else np.zeros(1)
        rate = self.iters / self.span
        return {"iter_per_s": rate, "gil_share": None if not alone_rate else rate / alone_rate,
                "waited_pct": 100.0 * float(np.sum(self.gaps)) / self.span,
                "wait_p99_ms": 1e3 * float(np.percentile(g, 99)), "wait_max_ms": 1e3 * float(g.max()),
                "waits_over_0p5ms": int(np.count_nonzero(g > 0.5e-3))}


def _busy_alone(duration: float) -> float:
    with _Busy() as b:
        time.sleep(duration)
    return b.iters / b.span


def _driver(paths: dict, codec: str):
    from flightstack.hal.dynamixel import XL430Driver

    d = XL430Driver(paths["servo_port"], codec=codec, read_every=2, latency_ms=200.0).open()
    d.identify()
    d.configure()
    d.enable()
    d.port.latency_ms = 5.0
    return d


def _thread_cycle(d, rate_hz: float, duration: float) -> dict:
    """A Python I/O thread cycling ``d`` on the slot grid for ``duration`` [s]."""
    period = 1.0 / rate_hz
    tau = np.full(6, 0.02)
    out = {"missed_slots": 0, "cycles": 0}

    def run() -> None:
        t_next = time.monotonic()
        t_end = t_next + duration
        c0 = time.thread_time()
        while True:
            now = time.monotonic()
            if now >= t_end:
                out["cpu_s"] = time.thread_time() - c0
                return
            if now < t_next:
                time.sleep(t_next - now)
                now = time.monotonic()
            if now - t_next >= period:
                k = int((now - t_next) // period)
                out["missed_slots"] += k
                t_next += k * period
            t_next += period
            d.cycle(tau)
            out["cycles"] += 1

    s0 = dict(d.stats)
    t = threading.Thread(target=run, name="hal-io-bench")
    t.start()
    t.join()
    return {"writes_per_s": out["cycles"] / duration,
            "reads_per_s": (d.stats["reads"] - s0["reads"]) / duration,
            "missed_slot_pct": 100.0 * out["missed_slots"] / (duration * rate_hz),
            "servo_misses": d.stats["missed"] - s0["missed"],
            # the I/O thread's CPU per cycle (its own clock: the load barely inflates it)
            "cpu_us_per_cycle": 1e6 * out["cpu_s"] / max(out["cycles"], 1)}


def _loop_cycle(d, rate_hz: float, duration: float) -> dict:
    from flightstack.hal.xl430_loop import XL430Loop

    loop = XL430Loop(d, rate_hz).start()
    loop.command(np.full(6, 0.02))
    time.sleep(duration)
    loop.stop()
    st = d.stats
    return {"writes_per_s": st["loop_writes"] / duration, "reads_per_s": st["loop_reads"] / duration,
            "missed_slot_pct": 100.0 * st["loop_missed_slots"] / (duration * rate_hz),
            "servo_misses": st["loop_missed"], "late_max_ms": st["loop_late_max_ns"] * 1e-6,
            "read_max_ms": st["loop_read_ns_max"] * 1e-6}


def part1(dev: _Devices, duration: float, rate_hz: float) -> dict:
    alone = _busy_alone(min(duration, 2.0))
    res: dict = {"busy_thread_alone_iter_per_s": alone}
    variants = (("sdk thread", "sdk", _thread_cycle), ("compiled thread", "compiled", _thread_cycle),
                ("nogil loop", "compiled", _loop_cycle))
    for name, codec, fn in variants:
        for busy in (False, True):
            d = _driver(dev.paths, codec)
            try:
                if busy:
                    with _Busy() as b:
                        r = fn(d, rate_hz, duration)
                    r["busy"] = b.summary(alone)
                else:
                    r = fn(d, rate_hz, duration)
            finally:
                d.close()
                time.sleep(0.5)  # the devices answer what is still queued before the next set-up
            res[f"{name}{', busy thread' if busy else ''}"] = r
    return res


def part2(dev: _Devices, duration: float, rate_hz: float) -> dict:
    from flightstack.hal.hardware import HardwareActuators
    from flightstack.msg import messages as msg

    hal = HardwareActuators(dev.paths["servo_port"], dev.paths["esc_ports"], mode="periodic",
                            rate_hz=rate_hz, read_every=2, latency_ms=5.0, rt_priority=None,
                            esc_kw={"link_timeout_s": 0.5, "command_timeout_s": 0.2}).start()
    u = np.zeros((3, 3))
    u[:, 2] = 0.05  # spin torque: the ESCs get current commands
    stop = threading.Event()

    def feed() -> None:
        step = 0
        t_next = time.monotonic()
        while not stop.is_set():
            t_next += 1.0 / rate_hz
            hal.actuate(msg.ActuatorCommand(t=step / rate_hz, step=step, u=u, armed=True))
            step += 1
            dt = t_next - time.monotonic()
            if dt > 0:
                time.sleep(dt)

    feeder = threading.Thread(target=feed, daemon=True)
    try:
        e0 = dev.call("stats")
        feeder.start()
        time.sleep(0.5)  # armed
        s0, c0, esc0 = dict(hal.servo.stats), dict(hal.counts), hal.esc.stats.get("cycles", 0)
        t0 = time.monotonic()
        time.sleep(duration)
        span = time.monotonic() - t0
        s1, c1, esc1 = dict(hal.servo.stats), dict(hal.counts), hal.esc.stats.get("cycles", 0)
        e1 = dev.call("stats")
        out = {
            "servo_writes_per_s": (s1["loop_writes"] - s0["loop_writes"]) / span,
            "servo_reads_per_s": (s1["loop_reads"] - s0["loop_reads"]) / span,
            "servo_missed_slot_pct": 100.0 * (s1["loop_missed_slots"] - s0["loop_missed_slots"])
            / (span * rate_hz),
            "servo_misses": s1["loop_missed"] - s0["loop_missed"],
            "hal_thread_cycles_per_s": (c1["cycles"] - c0["cycles"]) / span,
            "hal_thread_missed_slots": c1["missed_slots"] - c0["missed_slots"],
            "commands_overwritten": c1["overwritten"] - c0["overwritten"],
            "esc_cycles_per_s": (esc1 - esc0) / span,
            "esc_frames_received_per_s": [(b["frames"] - a["frames"]) / span
                                          for a, b in zip(e0["esc"], e1["esc"], strict=True)],
            "esc_replies_per_s": [(b["replies"] - a["replies"]) / span
                                  for a, b in zip(e0["esc"], e1["esc"], strict=True)],
            "faults_before_injection": hal.faults()[1],
        }
        if hal._loop is not None:
            hal._loop.clear_faults()  # a fault latched under load above is not this one
        reads0 = int(hal._loop.counters[2]) if hal._loop is not None else 0
        dev.call("silent", 22, True)
        reads1 = int(hal._loop.counters[2]) if hal._loop is not None else reads0
        t_inj = time.monotonic()
        f = None
        while time.monotonic() - t_inj < 2.0 and f is None:
            time.sleep(0.001)
            f = next((x for x in hal.servo.faults() if x.servo_id == 22 and x.kind == "no_response"), None)
        out["silent_servo"] = None if f is None else {
            "reads_after_injection": [f.cycle - reads1, f.cycle - reads0],
            "latched_after_ms": 1e3 * (f.time - t_inj), "hal_fault_text": hal.faults()[1]}
        dev.call("silent", 22, False)
    finally:
        stop.set()
        feeder.join(2.0)
        hal.close()
    return out


def part3(duration: float, loaded: bool = False) -> dict:
    from sim.harness.hil import HilConfig, run_hil

    t_fault = max(1.0, duration - 2.0)
    # ``loaded``: the lockstep bench test's allowances for a loaded machine (100 ms servo receive
    # timeout, 2 s ESC link timeout), so that a stalled devices process is not a fault
    extra = ["--servo-latency-ms", "100", "--esc-link-timeout", "2", "--esc-command-timeout", "1"]
    # plant and stack block between samples, as ``tricopter sitl`` runs them by default (a spinning
    # SCHED_FIFO stack would hold one of the two cores)
    rep = run_hil(HilConfig(hover=0.25, duration=duration, seed=1, realtime=True, mavlink=True,
                            injections=[f"silent:12@{t_fault}"], sim_args=["--no-spin"],
                            stack_args=["--no-spin", *(extra if loaded else [])],
                            timeout_s=120.0 + 4 * duration))
    out: dict = {"exit_codes": rep["exit_codes"], "wall_s": rep["wall_seconds"], "cpu_s": rep["cpu_seconds"],
                 "t_fault": t_fault}
    st = rep.get("stack") or {}
    hal = st.get("hal") or {}
    if hal:
        ss = hal.get("servo_stats", {})
        span = hal.get("wall_span_s") or float("nan")
        c = hal["counts"]
        out["hal"] = {
            "servo_write_hz": ss.get("loop_writes", 0) / span,
            "servo_read_hz": ss.get("loop_reads", 0) / span,
            "servo_missed_slots": ss.get("loop_missed_slots"), "servo_slots": span * 2000.0,
            "servo_read_misses": ss.get("loop_missed"), "late_max_ms": ss.get("loop_late_max_ns", 0) * 1e-6,
            "io_cycle_hz": hal.get("io_cycle_hz"), "esc_cycles": c.get("esc_cycles"),
            "commands": c.get("commands"), "overwritten": c.get("overwritten"),
            "hal_thread_missed_slots": c.get("missed_slots"),
            "faults": [(f.get("id"), f.get("kind"), f.get("t_sim"), f.get("read")) for f in hal["faults"]],
            "latency_ms": hal.get("latency_ms")}
    out["stack_messages"] = st.get("messages")
    out["hold_seconds"] = st.get("hold_seconds")
    out["position_error_max_m"] = st.get("position_error_max_m")
    pl = rep.get("plant") or {}
    out["plant"] = {k: pl.get(k) for k in ("exchanges", "real_time_factor", "deadline", "deadlines",
                                           "sample_to_applied_ms", "latency_ms", "misses") if k in pl}
    out["plant_keys"] = sorted(pl)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.harness.hal_bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=4.0, help="seconds per run")
    ap.add_argument("--rate", type=float, default=2000.0, help="servo write rate [Hz]")
    ap.add_argument("--part", choices=("1", "2", "3", "all"), default="all")
    ap.add_argument("--json", default=None, help="write the figures here too")
    ap.add_argument("--loaded", action="store_true",
                    help="part 3: the loaded-machine allowances of tests/test_hil.py's bench")
    a = ap.parse_args(argv)
    from flightstack.hal.dynamixel import warm_kernels
    from flightstack.hal.xl430_loop import warm_loop
    from flightstack.runtime.warmup import _hal

    warm_kernels()
    warm_loop()
    _hal()
    sys.setswitchinterval(0.0005)  # as the HAL sets it
    res: dict = {"rate_hz": a.rate, "duration_s": a.duration, "loadavg_before": os.getloadavg()}
    if a.part in ("1", "2", "all"):
        dev = _Devices()
        try:
            if a.part in ("1", "all"):
                res["part1"] = part1(dev, a.duration, a.rate)
            if a.part in ("2", "all"):
                res["part2"] = part2(dev, a.duration, a.rate)
        finally:
            dev.close()
    if a.part in ("3", "all"):
        res["part3"] = part3(max(a.duration, 6.0), a.loaded)
    res["loadavg_after"] = os.getloadavg()
    text = json.dumps(res, indent=1, default=float)
    print(text)
    if a.json:
        with open(a.json, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
