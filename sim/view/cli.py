"""``tricopter view``: the live 3D view of running vehicles (over zenoh), and ``tricopter log view FILE``.

Prints the address to open; serves on loopback unless told ``--host``. Runs until Ctrl-C, SIGTERM or
``--duration`` wall seconds.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from flightstack.msg.topics import VEHICLE_STATUS

__all__ = ["add_parser", "main", "run_live"]

DEFAULT_PORT = 8080


def add_view_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default loopback)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"HTTP port (default {DEFAULT_PORT})")
    p.add_argument("--rate", type=float, default=30.0, help="frames drawn per second (default 30)")


def add_parser(sub) -> None:
    p = sub.add_parser("view", help="the live 3D view of a running SITL or stack in the browser (over zenoh)")
    p.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="zenoh endpoint of the SITL or stack, repeatable (e.g. tcp/127.0.0.1:7447)")
    p.add_argument("--listen", action="append", default=[], metavar="EP", help="zenoh endpoint to listen on")
    p.add_argument("--vehicle", action="append", default=[], metavar="V",
                   help="a vehicle to show, repeatable (default: every vehicle that publishes)")
    add_view_args(p)
    p.add_argument("--duration", type=float, default=None, help="stop after this many wall seconds")
    p.add_argument("--report", default=None, help="write what the view drew and dropped here (JSON)")


def _stop_event() -> threading.Event:
    stop = threading.Event()

    def handler(signum, frame) -> None:  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def run_live(args, stop: threading.Event) -> dict:
    """The live view's loop: draw the latest sample of each vehicle ``args.rate`` times a second."""
    from sim.view.live import STALE_S, LiveSource, sample_from
    from sim.view.mission import mission_path
    from sim.view.pose import ViewHistory
    from sim.view.scene import ViewServer

    source = LiveSource(args.vehicle, connect=args.connect, listen=args.listen)
    view = ViewServer(args.host, args.port)
    print(f"tricopter view: {view.url}  (vehicles: {', '.join(args.vehicle) or 'all'}; Ctrl-C to stop)",
          flush=True)
    hists: dict[str, ViewHistory] = {}
    generation: dict[str, int] = {}
    pending: dict[str, tuple] = {}
    draw_s: list[float] = []
    frames = 0
    period = 1.0 / args.rate
    t_end = math.inf if args.duration is None else time.monotonic() + args.duration

    def fetch(v: str, status) -> None:  # a worker: the query may take up to its timeout
        items = source.mission(v)
        if items:
            pending[v] = mission_path(items, status.geo_origin, status.home_enu, status.ground_z)

    try:
        next_t = time.monotonic()
        while not stop.is_set() and time.monotonic() < t_end:
            t0 = time.perf_counter()
            lines = []
            for k, v in enumerate(source.seen()):
                msgs, age = source.latest(v)
                s = sample_from(msgs)
                if s is None:
                    lines.append(f"- **{v}**: no pose yet")
                    continue
                stale = age > STALE_S
                scene = view.vehicle(v)
                h = hists.setdefault(v, ViewHistory())
                if not stale:
                    h.add(s)
                scene.draw(s, age, stale)
                if frames % 3 == 0:  # the trail at a third of the frame rate, the plots at a sixth
                    t, x, vals = h.ordered()
                    scene.draw_trail(x)
                    if k == 0:
                        view.follow_vehicle(s.x0)
                        if frames % 6 == 0:
                            view.draw_plots(t, vals)
                st = msgs.get(VEHICLE_STATUS)
                if st is not None and st.mission_count > 0 and generation.get(v) != st.mission_generation:
                    generation[v] = st.mission_generation
                    threading.Thread(target=fetch, args=(v, st), daemon=True).start()
                if v in pending:
                    scene.draw_mission(*pending.pop(v))
                src = "truth" if s.true_pose else "estimate"
                state = f"STALE (nothing for {age:.1f} s)" if stale else "live"
                lines.append(f"- **{v}**: {state}, t = {s.t:.2f} s, pose from the {src}, "
                             f"Psi_0 = {50.0 * s.psi0:.2f} %, |x_d - x| = {s.position_error:.3f} m")
            view.status.content = "\n".join(lines) if lines else "waiting for a vehicle ..."
            frames += 1
            draw_s.append(time.perf_counter() - t0)
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            else:
                next_t = time.monotonic()  # behind: skip the frames it could not draw
    finally:
        view.close()
        source.close()
    d = np.array(draw_s) if draw_s else np.zeros(1)
    return {"frames": frames, "received": source.received, "decode_errors": source.decode_errors,
            "vehicles": list(hists), "draw_p50_s": float(np.percentile(d, 50)),
            "draw_max_s": float(d.max())}


def main(args) -> int:
    stop = _stop_event()
    try:
        report = run_live(args, stop)
    except OSError as e:  # the port taken, an endpoint refused
        print(f"tricopter view: {e}", file=sys.stderr)
        return 1
    if args.report:
        Path(args.report).write_text(json.dumps(report, indent=2) + "\n")
    return 0


def log_view(path: str, host: str = "127.0.0.1", port: int = DEFAULT_PORT, rate: float = 30.0,
             duration: float | None = None, stop: threading.Event | None = None) -> int:
    """``tricopter log view FILE``: the log's flight in the view, with a time slider, play and speed."""
    from sim.view.pose import ViewHistory
    from sim.view.replay import LogReplay
    from sim.view.scene import ViewServer

    stop = stop or _stop_event()
    rep = LogReplay(path, rate_hz=rate)
    view = ViewServer(host, port, title=f"tricopter log view: {Path(path).name}")
    g = view.server.gui
    t0, t1 = float(rep.t[0]), float(rep.t[-1])
    slider = g.add_slider("t [s]", min=t0, max=t1, step=1.0 / rate, initial_value=t0)
    playing = g.add_checkbox("play", initial_value=True)
    speed = g.add_dropdown("speed", options=("0.25", "0.5", "1", "2", "4"), initial_value="1")
    scene = view.vehicle("log")
    scene.draw_mission(rep.waypoints, rep.path_enu)
    print(f"tricopter log view: {view.url}  ({path}, {t1 - t0:.1f} s; Ctrl-C to stop)", flush=True)
    period = 1.0 / rate
    window = ViewHistory().n  # the live view's window, in frames
    t_end = math.inf if duration is None else time.monotonic() + duration
    try:
        from sim.view.pose import row

        rows = np.stack([row(s) for s in rep.samples])
        xs = np.stack([s.x0 for s in rep.samples])
        last_k = -1
        while not stop.is_set() and time.monotonic() < t_end:
            if playing.value:
                t = slider.value + period * float(speed.value)
                if t > t1:
                    t, playing.value = t1, False
                slider.value = t
            k = int(np.clip(round((slider.value - t0) * rate), 0, len(rep.samples) - 1))
            if k != last_k:
                lo = max(0, k - window)
                scene.draw(rep.samples[k], 0.0, False)
                scene.draw_trail(xs[lo:k + 1])
                view.follow_vehicle(xs[k])
                view.draw_plots(rep.t[lo:k + 1], rows[lo:k + 1])
                view.status.content = (f"- **{Path(path).name}**: t = {rep.t[k]:.2f} s of {t1:.1f} s, pose "
                                       f"from the estimate (the log), "
                                       f"Psi_0 = {50.0 * rep.samples[k].psi0:.2f} %")
                last_k = k
            stop.wait(period)
    finally:
        view.close()
    return 0
