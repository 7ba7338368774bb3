"""The MAVLink bridge over the bus (flightstack.mavlink.busvehicle, .node) against the stack's vehicle
service (flightstack.runtime.vehicle_service), here in one process on an in-process bus with the kinematic
stand-in as the vehicle served: commands, parameters and missions as queries; a stack that stops
serving (the queries time out) and one that is gone (no telemetry): a clear failure, never a hang; a
mission upload that times out leaves the stored mission intact."""

from __future__ import annotations

import math
import threading
import time

import pytest

import gcs
from flightstack.bus import InProcessBus
from flightstack.mavlink.bridge import BridgeConfig
from flightstack.mavlink.busvehicle import (
    COMMAND_TIMEOUT_S,
    GCS_MISSION_ACK_TIMEOUT_S,
    MISSION_UPLOAD_TIMEOUT_S,
)
from flightstack.mavlink.node import BridgeNode
from flightstack.runtime.vehicle_service import VehicleService
from sim.harness.mavlink_testing import free_udp_port
from sim.harness.standin import KinematicStandIn

MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM = 176, 400
MAV_RESULT_ACCEPTED, MAV_RESULT_FAILED = 0, 4


class Served:
    """The stand-in served on a bus at 50 Hz (its "commander rate"), with a switch that stops serving
    the requests (``serving = False``: telemetry still flows) and one that stops everything."""

    def __init__(self) -> None:
        self.bus = InProcessBus()
        self.vehicle = KinematicStandIn()
        self.service = VehicleService(self.bus, self.vehicle)
        self.serving = True
        self.alive = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self.gcs_port = free_udp_port()
        self.node = BridgeNode(self.bus, BridgeConfig(gcs_port=self.gcs_port, api_port=None, gcs_listen=0,
                                                      bind="127.0.0.1"))
        self._node_thread = threading.Thread(target=self.node.run, daemon=True)
        self._node_thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            if not self.alive:
                continue
            self.vehicle.step()
            if self.serving:
                self.service.serve(self.vehicle.now())
            else:
                self.service._publish(self.vehicle.now())  # telemetry only: the requests wait

    def close(self) -> None:
        self.node.stop_event.set()
        self._node_thread.join(5.0)
        self._stop.set()
        self._thread.join(5.0)
        self.service.close()
        self.bus.close()


@pytest.fixture
def served():
    s = Served()
    v = gcs.Vehicle(f"udpin:127.0.0.1:{s.gcs_port}")
    v.wait_heartbeat(10.0)
    yield s, v
    v.close()
    s.close()


def _items(n: int, z: float = -2.0) -> list[gcs.MissionItem]:
    out = [gcs.MissionItem(6, 22, 0, 0, 0, math.nan, 0.0, 0.0, -z)]
    out += [gcs.MissionItem(1, 16, 0, 0, 0, math.nan, 2.0 * k, 1.0, z) for k in range(1, n)]
    return out


def test_commands_parameters_and_missions_travel_as_queries(served) -> None:
    s, v = served
    v.arm()
    assert s.vehicle.commander.armed
    assert v.param_get("MIS_TAKEOFF_ALT") == pytest.approx(s.vehicle.params["MIS_TAKEOFF_ALT"])
    v.param_set("MIS_TAKEOFF_ALT", 3.5)
    assert s.vehicle.params["MIS_TAKEOFF_ALT"] == pytest.approx(3.5)
    params = v.param_list()
    assert len(params) == len(s.vehicle.params) and params["MIS_TAKEOFF_ALT"] == pytest.approx(3.5)
    v.disarm()
    v.upload_mission(_items(3))
    assert s.vehicle.mission_store.count == 3
    got = v.download_mission()
    assert [it.command for it in got] == [22, 16, 16] and got[2].x == pytest.approx(4.0)
    assert s.service.counters["served"] >= 6 and s.service.counters["heartbeats"] >= 1


def test_a_stack_that_stops_serving_answers_failed_after_the_query_timeout(served) -> None:
    s, v = served
    s.serving = False
    t0 = time.monotonic()
    result = v.command(MAV_CMD_COMPONENT_ARM_DISARM, [1.0], timeout=3.0, retries=0, check=False)
    waited = time.monotonic() - t0
    assert result == MAV_RESULT_FAILED and COMMAND_TIMEOUT_S <= waited < COMMAND_TIMEOUT_S + 1.5
    s.serving = True
    time.sleep(0.2)  # the expired request is dropped, never executed
    assert not s.vehicle.commander.armed and s.service.counters["expired"] >= 1


def test_a_gone_stack_answers_failed_at_once_with_a_reason(served) -> None:
    s, v = served
    s.alive = False
    time.sleep(1.3)  # past the bridge's STALE_S without telemetry
    t0 = time.monotonic()
    with pytest.raises(gcs.CommandDeniedError) as e:
        v.command(MAV_CMD_COMPONENT_ARM_DISARM, [1.0], timeout=3.0, retries=0)
    assert time.monotonic() - t0 < 0.5
    assert e.value.result == MAV_RESULT_FAILED and "silent" in str(e.value)


def test_a_mission_upload_that_times_out_leaves_the_stored_mission_intact(served) -> None:
    s, v = served
    assert MISSION_UPLOAD_TIMEOUT_S < GCS_MISSION_ACK_TIMEOUT_S  # answered inside the ground station's wait
    v.upload_mission(_items(2))
    before = s.vehicle.mission_store.items
    s.serving = False
    t0 = time.monotonic()
    with pytest.raises(gcs.MissionRejectedError) as e:
        v.upload_mission(_items(4))
    assert "kept the old mission" in str(e.value)
    assert time.monotonic() - t0 < GCS_MISSION_ACK_TIMEOUT_S + 1.0
    s.serving = True
    time.sleep(0.3)  # the stack now takes the expired upload from its queue: dropped, not stored
    assert s.service.counters["expired"] >= 1
    assert s.vehicle.mission_store.items == before and len(v.download_mission()) == 2


def test_a_check_that_outlasts_its_deadline_stores_nothing(served) -> None:
    """The stack takes the upload in time, but its feasibility check ends after the deadline: the
    checked mission is not stored."""
    s, v = served
    v.upload_mission(_items(2))
    before = s.vehicle.mission_store.items
    store = s.vehicle.mission_store
    slow = store.validate

    def validate(*a, **kw):
        time.sleep(MISSION_UPLOAD_TIMEOUT_S + 0.3)
        return slow(*a, **kw)

    store.validate = validate
    with pytest.raises(gcs.MissionRejectedError):
        v.upload_mission(_items(4))
    time.sleep(0.6)
    assert s.service.counters["expired"] >= 1 and store.items == before
    store.validate = slow
    v.upload_mission(_items(3))  # and the next one is stored
    assert store.count == 3


def test_a_parameter_set_after_a_single_read_knows_every_name(served) -> None:
    """The bridge learns the parameters' names from a list: a read of one parameter by name before it
    (MAVSDK reads some, the signing reads MAV_SIGN_CFG each second) must not leave it knowing that
    name only, refusing a set of any other as unknown."""
    from flightstack.mavlink.busvehicle import BusVehicle

    s, v = served
    from flightstack.mavlink.vehicle import VehicleUnavailableError

    params = BusVehicle(s.bus).params  # a bridge's view that has listed nothing yet
    end = time.monotonic() + 10.0
    while True:  # (until it has heard the stack's telemetry)
        try:
            value = params.get("MAV_SIGN_CFG")
            break
        except VehicleUnavailableError:
            assert time.monotonic() < end
            time.sleep(0.05)
    assert value == pytest.approx(s.vehicle.params["MAV_SIGN_CFG"])
    assert "MIS_TAKEOFF_ALT" in params and len(params) == len(s.vehicle.params)
    v.param_set("MIS_TAKEOFF_ALT", 2.5)  # and through the bridge process' own view
    assert s.vehicle.params["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)
