"""``tricopter demo``: the main job in one command.

Starts the SITL (the plant and the flight stack in two processes over zenoh, lockstep paced at
speed 1, the MAVLink bridge on free ports), then flies the figure-R pose mission of Appendix A.6
through the ground-station library over MAVLink exactly as a user's ground station would: wait for
the heartbeat, upload the mission, arm, start it, follow MISSION_ITEM_REACHED, land, wait for the
disarm. It leaves the flight's ULog, its plots, the SITL report and a summary in a folder it names.
"""

from __future__ import annotations

import datetime as _dt
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["run_demo", "main"]

MISSION = Path(__import__("gcs").__file__).resolve().parent / "missions" / "figure_r.yaml"


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def warm_up(who: str = ""):
    """Compile (or load from numba's cache) the kernels of both SITL processes in this process."""
    from flightstack.jit import compile_stages
    from flightstack.runtime.warmup import stack_stages
    from sim.warmup import plant_stages

    return compile_stages([*plant_stages(), *stack_stages()], who=who)


def _sitl_error(out: Path) -> str:
    """The SITL's own account of its failure: the errors in its report, else the end of its log."""
    try:
        errors = json.loads((out / "sitl_report.json").read_text()).get("errors") or {}
        if errors:
            return "; ".join(f"{k}: {v}" for k, v in errors.items())
    except (OSError, ValueError):
        pass
    try:
        lines = (out / "sitl.log").read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(lines[-15:])


def run_demo(out: Path | None = None, speed: float | None = 1.0, seed: int = 0, mission: Path = MISSION,
             progress: bool = True, timeout: float = 600.0, view_port: int | None = None) -> dict:
    """Fly the demo; return its summary (also written to ``out/summary.json``)."""
    from tqdm import tqdm

    from gcs.missionfile import load_mission
    from gcs.vehicle import GcsTimeoutError, Vehicle

    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    out = Path(out or f"demo-{stamp}")
    out.mkdir(parents=True, exist_ok=True)
    gcs_port, api_port, gl, al = (_free_udp() for _ in range(4))
    items = load_mission(mission)
    cmd = [sys.executable, "-m", "sim.harness.cli", "sitl", "--seed", str(seed),
           "--speed", "max" if speed is None else str(speed), "--log-dir", str(out / "logs"),
           "--report", str(out / "sitl_report.json"), "--gcs-port", str(gcs_port),
           "--api-port", str(api_port), "--gcs-listen", str(gl), "--api-listen", str(al)]
    if view_port is not None:  # the 3D view, a fourth process of the SITL
        cmd += ["--view", "--view-port", str(view_port)]
    summary: dict = {"folder": str(out), "mission": str(mission), "items": len(items)}
    t0 = time.monotonic()
    # the kernels of both SITL processes, compiled here where the user sees the progress (a cold cache:
    # the first run on a machine); the SITL's processes then load them from numba's cache
    summary["warm_up"] = warm_up(who="demo").as_dict()
    log = open(out / "sitl.log", "w")  # noqa: SIM115 - closed below
    sitl = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    try:
        with Vehicle(f"udpin:127.0.0.1:{gcs_port}", progress=progress) as v:
            say = (lambda s: tqdm.write(s)) if progress else (lambda s: None)
            say(f"demo: starting the SITL (log {out / 'sitl.log'}) ...")
            if view_port is not None:
                say(f"demo: the 3D view: open http://127.0.0.1:{view_port}/ in a browser")
            # the SITL's two processes load numba's cache and zenoh first: wait while it runs
            while True:
                try:
                    v.wait_heartbeat(timeout=10)
                    break
                except GcsTimeoutError:
                    if sitl.poll() is not None:
                        raise RuntimeError(f"the SITL exited with code {sitl.returncode} before the vehicle "
                                           f"came up: {_sitl_error(out)}") from None
                    if time.monotonic() - t0 > timeout:
                        raise
            say(f"demo: vehicle up, mode {v.mode}; uploading {len(items)} pose waypoints")
            v.upload_mission(items)
            time.sleep(1.0)
            v.arm()
            say("demo: armed; starting the mission (figure R, 60 s)")
            v.start_mission(0)
            reached: list[int] = []
            bar = tqdm(total=len(items), desc="figure-R waypoints", unit="wp", disable=not progress)
            while len(reached) < len(items) and time.monotonic() - t0 < timeout:
                try:
                    m = v.wait_message(["MISSION_ITEM_REACHED"], timeout=5.0)
                except GcsTimeoutError:
                    m = None
                if m is not None and m.seq not in reached:
                    reached.append(int(m.seq))
                    bar.update(1)
                if sitl.poll() is not None:
                    raise RuntimeError(f"the SITL stopped during the mission: {_sitl_error(out)}")
            bar.close()
            summary["reached"] = reached
            say("demo: mission complete; landing")
            v.land()
            while v.armed and time.monotonic() - t0 < timeout:
                time.sleep(0.5)
            summary["status_after_landing"] = v.status()
            summary["wall_seconds"] = time.monotonic() - t0
    finally:
        sitl.terminate()
        try:
            sitl.wait(30)
        except subprocess.TimeoutExpired:
            sitl.kill()
        log.close()
    logs = sorted((out / "logs").rglob("*.ulg"))
    if logs:
        from sim.harness.logtools import log_plot

        summary["log"] = str(logs[-1])
        summary["plots"] = [str(p) for p in log_plot(logs[-1], out / "plots")]
    try:
        rep = json.loads((out / "sitl_report.json").read_text())
        summary["real_time_factor"] = rep.get("real_time_factor")
        summary["compiled_after_ready"] = {k: ((v or {}).get("jit") or {}).get("compiled_after_ready")
                                           for k, v in (rep.get("startup") or {}).items()}
    except (OSError, ValueError):
        pass
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    if progress:
        print(f"demo: done; flight log, plots and summary in {out}/")
    return summary


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="SITL + the figure-R mission flown over MAVLink by the gcs library")
    p.add_argument("--out", default=None, help="output folder (default demo-<UTC time>)")
    p.add_argument("--speed", default="1", help="lockstep pacing (sim s per wall s) or max")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--view", action="store_true", help="watch the flight in the 3D view in the browser")
    p.add_argument("--view-port", type=int, default=8080, help="the view's HTTP port (default 8080)")


def main(args) -> int:
    speed = None if args.speed == "max" else float(args.speed)
    s = run_demo(Path(args.out) if args.out else None, speed=speed, seed=args.seed,
                 view_port=args.view_port if args.view else None)
    return 0 if len(s.get("reached", [])) == s["items"] else 1
