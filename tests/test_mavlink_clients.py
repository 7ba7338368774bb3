"""Real ground-station clients against the bridge: MAVProxy (piped stdin) and MAVSDK 4.x (native binding).

The vehicle is the KINEMATIC STAND-IN (sim.harness.standin); the SITL end-to-end versions come
with the runtime. Each client runs in a subprocess (a crash of native code cannot take pytest down).

Notes found here (MAVProxy 1.8.75, pymavlink 2.4.50, mavsdk 4.1.0):
- MAVProxy reads piped stdin only without ``--non-interactive`` (with it, stdin is never read); its
  ``--cmd`` runs before the link is up. Commands are therefore piped after the link is up.
- MAVProxy's ``mode MISSION`` fails for every PX4 vehicle: its mode module passes pymavlink's px4_map
  tuple (29, 4, 4) as DO_SET_MODE's param1 ("required argument is not a float"). ``long DO_SET_MODE 29 4
  4`` (MAV_CMD_DO_SET_MODE, base 29, PX4 AUTO.MISSION) is the working spelling.
- mavsdk 4.x is the native binding (no mavsdk_server, no ``System().connect``): ``Mavsdk(Configuration)``,
  ``add_any_connection("udpin://...")``, ``first_autopilot()``, plugins on the system.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flightstack.msg.messages import NavState
from sim.harness.mavlink_testing import StandInHarness

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def _mavproxy() -> str | None:
    exe = BIN / "mavproxy.py"
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy not installed")
def test_mavproxy_loads_a_qgc_wpl_file_arms_and_flies_the_mission(tmp_path: Path) -> None:
    with StandInHarness() as h:
        p = subprocess.Popen(
            [
                sys.executable,
                _mavproxy(),
                f"--master=udpin:127.0.0.1:{h.gcs_port}",
                "--default-modules=wp,mode,arm,param,cmdlong,misc,log,link",
                "--nowait",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=tmp_path,
        )
        out = ""
        try:

            def say(cmd: str, until, timeout: float = 15.0) -> bool:
                p.stdin.write(cmd + "\n")
                p.stdin.flush()
                end = time.monotonic() + timeout
                while time.monotonic() < end:
                    if until():
                        return True
                    time.sleep(0.1)
                return False

            # link up: MAVProxy has fetched the parameters (the vehicle saw its requests)
            end = time.monotonic() + 20
            while h.bridge.stats()["rx"] < 5 and time.monotonic() < end:
                time.sleep(0.2)
            time.sleep(1.0)
            store = h.vehicle.mission_store
            assert say(f"wp load {ROOT / 'gcs' / 'missions' / 'square.waypoints'}", lambda: store.count == 6)
            assert [it.command for it in store.items] == [22, 16, 16, 16, 16, 21]
            assert say("arm throttle", lambda: h.vehicle.commander.armed)
            assert say("long DO_SET_MODE 29 4 4", lambda: h.vehicle.commander.nav == NavState.MISSION)
            assert say("", lambda: h.vehicle.x[2] > 1.5, timeout=15)  # the takeoff item flies
            p.stdin.write("exit\n")
            p.stdin.flush()
            out, _ = p.communicate(timeout=10)
        finally:
            if p.poll() is None:
                p.kill()
                out += p.communicate()[0]
        assert "Sent all 6 waypoints" in out and "ACCEPTED" in out, out[-2000:]


MAVSDK_CLIENT = r"""
import json, sys, time
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw
from mavsdk.plugins.telemetry import Telemetry

out = {}
m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
out["connection"] = int(m.add_any_connection(f"udpin://127.0.0.1:{int(sys.argv[1])}"))
s = m.first_autopilot(10.0)
tel = Telemetry(s)
time.sleep(2.0)
p = tel.position()
out["position"] = [p.latitude_deg, p.longitude_deg, p.relative_altitude_m, p.absolute_altitude_m]
out["mode"] = int(tel.flight_mode())
mr = MissionRaw(s)
rows = [(0, 0, 0.0, 0.0965, 0.0), (1, 4, 0.0, 1.0, 0.0), (2, 8, 1.0, 1.0, -90.0)]  # seq, t, north, up, yaw
items = [MissionItem(seq=k, frame=1, command=31000, current=int(k == 0), autocontinue=1, param1=float(t),
                     param2=0.0, param3=0.0, param4=yaw, x=int(round(n * 1e4)), y=0, z=-up)
         for k, t, n, up, yaw in rows]
t0 = time.monotonic()
mr.upload_mission(items)
out["upload_s"] = time.monotonic() - t0
out["download"] = [[i.seq, i.command, i.x, i.z, i.param4] for i in mr.download_mission()]
Action(s).arm()
mr.start_mission()
time.sleep(1.0)
out["mode_after_start"] = int(tel.flight_mode())
time.sleep(9.0)
p = tel.position()
out["position_after"] = [p.latitude_deg, p.longitude_deg, p.relative_altitude_m]
print("RESULT" + json.dumps(out), flush=True)
"""


def _has_mavsdk() -> bool:
    try:
        import mavsdk  # noqa: F401
    except Exception:
        return False
    return True


@pytest.mark.skipif(not _has_mavsdk(), reason="mavsdk not installed")
def test_mavsdk_reads_telemetry_and_uploads_with_mission_raw(tmp_path: Path) -> None:
    script = tmp_path / "mavsdk_client.py"
    script.write_text(MAVSDK_CLIENT)
    with StandInHarness(api=True) as h:
        r = subprocess.run(
            [sys.executable, str(script), str(h.api_port)],
            capture_output=True,
            text=True,
            timeout=120,
            stdin=subprocess.DEVNULL,
        )
        assert r.returncode == 0, r.stderr[-3000:]
        res = json.loads(r.stdout.split("RESULT", 1)[1])
        assert res["position"][:2] == pytest.approx([47.397742, 8.545594], abs=1e-6)
        assert res["position"][2] == pytest.approx(
            0.0965, abs=0.01
        )  # relative altitude of the CM on its gear
        assert res["mode"] == 11  # MAVSDK FlightMode.POSCTL
        assert [d[1] for d in res["download"]] == [31000] * 3 and res["download"][2][2] == 10000
        assert res["mode_after_start"] == 4  # FlightMode.MISSION (MAVSDK starts missions with DO_SET_MODE)
        assert res["position_after"][2] == pytest.approx(1.0, abs=0.05)
        assert h.vehicle.x == pytest.approx([0.0, 1.0, 1.0], abs=0.05)
        print(f"\nMAVSDK mission_raw upload of 3 items: {res['upload_s']:.2f} s")
