"""What every MAVSDK client of the flows does: connect as a ground station, wait for telemetry, arm
(retrying while the pre-arm checks settle), upload plain global waypoints, and time on the vehicle."""

from __future__ import annotations

import json
import math
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.telemetry import Telemetry

ACC_RAD, ACC_DEG, HOLD = 0.25, 2.0, 1.0  # "reached": NAV_ACC_RAD and 2 deg, held 1 s
M_PER_DEG = 111320.0


class Client:
    def __init__(self, port: int) -> None:
        self.m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self.m.add_any_connection(f"udpin://127.0.0.1:{port}")
        s = self.m.first_autopilot(180.0)
        if s is None:
            raise SystemExit("no autopilot")
        self.system = s
        self.tel, self.act, self.mis = Telemetry(s), Action(s), Mission(s)
        self.wait(lambda: abs(self.tel.position().latitude_deg) > 1.0, 120)  # telemetry flowing
        self.sleep_vehicle(2.0)  # the estimator's convergence after start-up

    @staticmethod
    def wait(pred, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            time.sleep(0.05)
        return False

    def vt(self) -> float:
        """The vehicle's clock [s] (ODOMETRY time_usec)."""
        return self.tel.odometry().time_usec / 1e6

    def sleep_vehicle(self, seconds: float) -> None:
        t0 = self.vt()
        self.wait(lambda: self.vt() - t0 >= seconds, 30.0 * seconds + 10.0)

    def arm(self) -> None:
        end = time.monotonic() + 90
        while True:
            try:
                self.act.arm()
                return
            except ActionError:
                if time.monotonic() > end:
                    raise
                time.sleep(1.0)

    def home(self) -> tuple[float, float, float]:
        h = self.tel.home()
        return h.latitude_deg, h.longitude_deg, h.absolute_altitude_m

    def upload_plain(self, wps: list) -> None:
        """Plain global waypoints (north, east [m] from home, relative altitude [m]) as MAVSDK's
        defaults make them: 0.5 m/s, fly-through, yaw NaN, no takeoff item."""
        lat0, lon0, _ = self.home()
        nan, none = math.nan, MissionItem.CameraAction.NONE
        items = []
        for n, e, alt in wps:
            lat, lon = self.offset(lat0, lon0, n, e)
            items.append(MissionItem(lat, lon, alt, 0.5, True, nan, nan, none, nan, nan, nan, nan, nan,
                                     MissionItem.VehicleAction.NONE))
        self.mis.upload_mission(MissionPlan(items))

    @staticmethod
    def offset(lat0: float, lon0: float, n: float, e: float) -> tuple[float, float]:
        return lat0 + n / M_PER_DEG, lon0 + e / (M_PER_DEG * math.cos(math.radians(lat0)))

    @staticmethod
    def ned(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
        return (lat - lat0) * M_PER_DEG, (lon - lon0) * M_PER_DEG * math.cos(math.radians(lat0))

    def held(self, err, seconds: float, step=None) -> float | None:
        """Vehicle seconds until err() -> (dp [m], da [deg]) is within ACC_RAD and ACC_DEG, held HOLD s
        (None after ``seconds`` of vehicle time); step() runs each pass (a setpoint stream)."""
        t0, since = self.vt(), None
        wall_end = time.monotonic() + 20.0 * seconds + 60.0
        while self.vt() - t0 < seconds and time.monotonic() < wall_end:
            if step is not None:
                step()
            dp, da = err()
            now = self.vt()
            if dp < ACC_RAD and da < ACC_DEG:
                since = now if since is None else since
                if now - since >= HOLD:
                    return since - t0
            else:
                since = None
            time.sleep(0.05)
        return None


def result(out: dict) -> None:
    print("RESULT" + json.dumps(out), flush=True)
