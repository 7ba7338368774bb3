"""``tricopter-gcs``: a command-line ground station over MAVLink (PX4 dialect).

    tricopter-gcs [--connect URL] [--timeout S] status | arm [--force] | disarm [--force] | takeoff [ALT]
        | land | rtl | mode NAME | goto X Y Z [--yaw D --pitch D --roll D --enu]
        | mission upload FILE | mission download [FILE] | mission start [--first N] | mission clear [--all]
        | params get NAME | params set NAME VALUE | params list [--filter TEXT] | watch [--duration S]
        | signing setup FILE | signing disable | logs list | logs download ID --out FILE | logs erase

--connect defaults to udpin:0.0.0.0:14550 (where PX4 SITL and ``tricopter sitl`` send). ``--sysid K``
addresses vehicle K where several send to the same port (``tricopter sitl --vehicles N``: instance i is
system i + 1); without it, the first vehicle heard. goto takes
NED metres (x north, y east, z down) unless --enu; angles in degrees (ZYX of FRD in NED). A ``.plan``
file (QGroundControl's) uploads and downloads the mission, the geofence and the rally points. Exit status
0 on success, 1 on a refused or timed-out operation (the reason on stderr), 2 on a usage error.

MAVLink 2 signing: ``--key FILE`` signs every message with the key in FILE (64 hex digits) and takes
only messages signed with it. ``signing setup FILE`` gives the vehicle the key in FILE (a new random
one, written there, when FILE does not exist; sent signed with --key when the vehicle already has one)
and ``--key FILE signing disable`` turns the vehicle's signing off.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from gcs.missionfile import MissionFileError, load_mission, save_mission
from gcs.planfile import load_plan, save_plan
from gcs.signing import load_key, new_key_file
from gcs.vehicle import GcsError, Vehicle

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="tricopter-gcs",
        description="MAVLink ground station for the tricopter (works with any PX4-dialect vehicle).",
    )
    ap.add_argument("--connect", default="udpin:0.0.0.0:14550", help="pymavlink URL (default %(default)s)")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the vehicle's heartbeat")
    ap.add_argument("--sysid", type=int, default=None, metavar="K",
                    help="the vehicle's MAVLink system id, where several send to one port (default: the "
                         "first vehicle heard)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    ap.add_argument("--key", default=None, metavar="FILE",
                    help="MAVLink 2 signing key file (64 hex digits): sign with it, take only what is signed")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("status", help="one status summary")
    for name in ("arm", "disarm"):
        p = sub.add_parser(name)
        p.add_argument("--force", action="store_true", help="skip the checks (MAVLink's 21196)")
    p = sub.add_parser("takeoff", help="take off to ALT m above home (default: MIS_TAKEOFF_ALT)")
    p.add_argument("alt", type=float, nargs="?")
    sub.add_parser("land")
    sub.add_parser("rtl")
    p = sub.add_parser("mode", help="PX4 mode: POSCTL, HOLD, OFFBOARD, MISSION, LAND, RTL, TAKEOFF")
    p.add_argument("name")
    p = sub.add_parser("goto", help="full pose through offboard (NED m; --enu for ENU)")
    for a in ("x", "y", "z"):
        p.add_argument(a, type=float)
    p.add_argument("--yaw", type=float, default=0.0)
    p.add_argument("--pitch", type=float, default=0.0)
    p.add_argument("--roll", type=float, default=0.0)
    p.add_argument("--enu", action="store_true", help="x east, y north, z up")
    p.add_argument("--tolerance", type=float, default=0.1, help="m")
    p.add_argument("--max-time", type=float, default=60.0, help="s")
    m = sub.add_parser("mission").add_subparsers(dest="mcmd", required=True)
    p = m.add_parser("upload", help="QGC .plan (mission, geofence, rally points), QGC WPL 110 or "
                     "pose-mission YAML/JSON")
    p.add_argument("file")
    p.add_argument(
        "--global",
        dest="as_global",
        action="store_true",
        help="send local items as GLOBAL_RELATIVE_ALT_INT about the vehicle's origin (for QGC maps)",
    )
    p = m.add_parser("download", help="to FILE (.plan: the three parts; else QGC WPL 110), or stdout")
    p.add_argument("file", nargs="?")
    p = m.add_parser("start")
    p.add_argument("--first", type=int, default=0)
    p = m.add_parser("clear")
    p.add_argument("--all", action="store_true", help="the geofence and the rally points too")
    pr = sub.add_parser("params").add_subparsers(dest="pcmd", required=True)
    p = pr.add_parser("get")
    p.add_argument("name")
    p = pr.add_parser("set")
    p.add_argument("name")
    p.add_argument("value", type=float)
    p = pr.add_parser("list")
    p.add_argument("--filter", default="")
    sg = sub.add_parser("signing", help="MAVLink 2 signing on the vehicle").add_subparsers(dest="scmd",
                                                                                            required=True)
    p = sg.add_parser("setup", help="give the vehicle the key in FILE (created, random, if missing)")
    p.add_argument("file")
    sg.add_parser("disable", help="turn the vehicle's signing off (needs --key with the key in force)")
    lg = sub.add_parser("logs", help="the vehicle's flight logs (PX4's log transfer)").add_subparsers(
        dest="lcmd", required=True)
    lg.add_parser("list", help="id, start (UTC) and size of each log, oldest first")
    p = lg.add_parser("download", help="one log into a file, with a progress bar")
    p.add_argument("id", type=int)
    p.add_argument("--out", required=True, metavar="FILE")
    lg.add_parser("erase", help="erase every log (the vehicle keeps the one it is writing)")
    p = sub.add_parser("watch", help="live telemetry")
    p.add_argument("--duration", type=float, default=0.0, help="s (0: until Ctrl-C)")
    p.add_argument("--rate", type=float, default=2.0, help="lines per second")
    return ap


def _is_plan(path: str) -> bool:
    return path.lower().endswith(".plan")


def _run(a: argparse.Namespace, v: Vehicle) -> int:
    if a.cmd == "status":
        time.sleep(1.2)  # collect a second of telemetry
        for k, val in v.status().items():
            print(f"{k:>20}: {val}")
    elif a.cmd == "arm":
        v.arm(a.force)
        print("armed")
    elif a.cmd == "disarm":
        v.disarm(a.force)
        print("disarmed")
    elif a.cmd == "takeoff":
        v.takeoff(a.alt)
        print("taking off")
    elif a.cmd == "land":
        v.land()
        print("landing")
    elif a.cmd == "rtl":
        v.rtl()
        print("returning")
    elif a.cmd == "mode":
        v.set_mode(a.name)
        print(f"mode {v.mode}")
    elif a.cmd == "goto":
        pos = v.goto(
            a.x,
            a.y,
            a.z,
            a.yaw,
            a.pitch,
            a.roll,
            frame="ENU" if a.enu else "NED",
            tolerance=a.tolerance,
            timeout=a.max_time,
        )
        print(f"reached NED [{pos[0]:.3f} {pos[1]:.3f} {pos[2]:.3f}] m; holding (POSCTL)")
    elif a.cmd == "mission":
        if a.mcmd == "upload" and _is_plan(a.file):
            plan = load_plan(a.file)
            if a.as_global:
                from gcs.missionfile import to_global

                plan.mission = to_global(plan.mission, v.global_origin(), v.home().altitude / 1000.0)
            dt = v.upload_plan(plan)
            print(f"uploaded {len(plan.mission)} mission items, {len(plan.fence)} geofence items and "
                  f"{len(plan.rally)} rally points in {dt:.2f} s")
        elif a.mcmd == "upload":
            items = load_mission(a.file)
            if a.as_global:
                from gcs.missionfile import to_global

                items = to_global(items, v.global_origin(), v.home().altitude / 1000.0)
            dt = v.upload_mission(items)
            print(f"uploaded {len(items)} items in {dt:.2f} s")
        elif a.mcmd == "download" and a.file and _is_plan(a.file):
            plan = v.download_plan()
            save_plan(a.file, plan)
            print(f"downloaded {len(plan.mission)} mission items, {len(plan.fence)} geofence items and "
                  f"{len(plan.rally)} rally points to {a.file}")
        elif a.mcmd == "download":
            items = v.download_mission()
            if a.file:
                save_mission(a.file, items)
                print(f"downloaded {len(items)} items to {a.file}")
            else:
                from gcs.missionfile import format_wpl

                sys.stdout.write(format_wpl(items))
        elif a.mcmd == "start":
            v.start_mission(a.first)
            print("mission started")
        elif a.mcmd == "clear":
            v.clear_mission(mission_type=255 if a.all else 0)
            print("mission, geofence and rally points cleared" if a.all else "mission cleared")
    elif a.cmd == "params":
        if a.pcmd == "get":
            print(f"{a.name} = {v.param_get(a.name):g}")
        elif a.pcmd == "set":
            print(f"{a.name} = {v.param_set(a.name, a.value):g}")
        else:
            for name, val in v.param_list().items():
                if a.filter.upper() in name:
                    print(f"{name:<16} {val:g}")
    elif a.cmd == "signing":
        if a.scmd == "setup":
            try:
                key = load_key(a.file)
                made = False
            except FileNotFoundError:
                key, made = new_key_file(a.file), True
            v.setup_signing(key)
            print(f"signing on with the key in {a.file}" + (" (new)" if made else ""))
        else:
            v.disable_signing()
            print("signing off")
    elif a.cmd == "logs":
        if a.lcmd == "list":
            for e in v.log_list():
                when = "unknown"
                if e.time_utc:
                    when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(e.time_utc))
                print(f"{e.id:>4}  {when:>19}  {e.size:>10} B")
        elif a.lcmd == "download":
            dt = v.log_download(a.id, a.out)
            size = os.path.getsize(a.out)
            print(f"log {a.id}: {size} B in {dt:.1f} s ({size / max(dt, 1e-9) / 1e3:.1f} kB/s) -> {a.out}")
        else:
            left = v.log_erase()
            print(f"logs erased ({len(left)} left: the one being written)" if left else "logs erased")
    elif a.cmd == "watch":
        try:
            v.watch(a.duration, a.rate)
        except KeyboardInterrupt:
            pass
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        key = load_key(a.key) if a.key else None
    except (OSError, ValueError) as exc:
        print(f"tricopter-gcs: --key: {exc}", file=sys.stderr)
        return 2
    try:
        v = Vehicle(a.connect, progress=not a.no_progress, key=key, sysid=a.sysid)
    except (OSError, ValueError) as exc:
        print(f"tricopter-gcs: cannot open {a.connect}: {exc}", file=sys.stderr)
        return 1
    try:
        v.wait_heartbeat(a.timeout)
        return _run(a, v)
    except (GcsError, MissionFileError, ValueError, OSError) as exc:
        print(f"tricopter-gcs: {exc}", file=sys.stderr)
        return 1
    finally:
        v.close()


if __name__ == "__main__":
    raise SystemExit(main())
