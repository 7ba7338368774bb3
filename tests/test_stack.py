"""The flight-stack process' modules together, driven in one process through the in-process bus
(the plant answers each exchange synchronously): take-off, hold, parameters, geofence failsafe."""

from __future__ import annotations

import numpy as np
import pytest

from flightstack.bus import InProcessBus
from flightstack.msg.messages import Failsafe, NavState
from flightstack.runtime import FlightStack, StackConfig
from sim.node import PlantNode, PlantNodeConfig


def _fly(stack: FlightStack, node: PlantNode, seconds: float, each=None) -> None:
    for _ in range(round(seconds * 2000)):
        node.period(stack.on_bundle(node.bundle()))
        if each is not None:
            each()


def _pair(seed: int = 1) -> tuple[FlightStack, PlantNode]:
    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=seed))
    return FlightStack(bus, StackConfig(hover=1.0, log_dir=None)), node


def test_takes_off_from_the_ground_and_holds_on_its_own_estimates() -> None:
    stack, node = _pair()
    _fly(stack, node, 8.0)
    c = stack.commander
    assert c.armed and c.nav == NavState.HOLD
    assert abs(node.plant.y[2] - 1.0) < 0.05 and np.linalg.norm(node.plant.y[0:2]) < 0.05
    rep = stack.report(1.0)
    assert rep["attitude_estimate_error_rms_deg"] < 0.1582 and rep["position_error_max_m"] < 0.05
    assert rep["task_errors"] == {}
    # the shaper's limits and peaks in the report: the climb's peak rate within the effective limit
    sh = rep["shaping"]
    assert 0.0 < sh["peaks"]["v_z"] <= sh["effective"]["v_up"] + 1e-9, sh


def test_a_parameter_set_takes_effect_and_an_out_of_range_one_is_refused() -> None:
    stack, _ = _pair()
    ok, _ = stack.param_store.set("TRI_KR", 45.0)
    assert ok and stack.chain.pose.gains.pose.K_R == 45.0
    ok, why = stack.param_store.set("TRI_KR", -1.0)
    assert not ok and why and stack.chain.pose.gains.pose.K_R == 45.0
    ok, _ = stack.param_store.set("TRI_GAMMA", 800.0)
    assert ok and stack.chain._vec_gains[2] == 800.0


def test_geofence_breach_returns_lands_and_disarms() -> None:
    stack, node = _pair()
    assert stack.param_store.set("GF_MAX_VER_DIST", 1.5)[0]
    _fly(stack, node, 6.0)
    stack.navigator.fly_to(np.array([0.0, 0.0, 2.5]), 0.5, "hold")  # climb through the fence
    _fly(stack, node, 16.0)
    c = stack.commander
    assert c.failsafe & Failsafe.GEOFENCE
    assert any(t.startswith("Failsafe: geofence breached, returning (") and "GF_MAX_VER_DIST 1.5 m" in t
               for t in c.text) and "Landing detected" in c.text
    assert not c.armed and node.plant.y[2] < 0.1


def _tilt_deg(node: PlantNode) -> np.ndarray:
    """The true angle [deg] of each TA's propeller axis from body 0's up axis."""
    y = node.plant.y
    R0, R = y[6:15].reshape(3, 3), y[18:45].reshape(3, 3, 3)
    return np.degrees(np.arccos(np.clip([(R0.T @ R[i])[2, 2] for i in range(3)], -1.0, 1.0)))


def test_arming_with_the_gimbals_tipped_by_the_wind_stays_inside_the_xl430_envelope() -> None:
    """Disarmed, the gimbals are unpowered and the wind tips the TAs over; arming leads them back to the
    allocation's pointing inside the XL430 envelope (GimbalAlignment) before the spin-up, and a takeoff
    asked for at once starts when they are there. Before the alignment this arming had 300-400 commands
    outside the envelope (the q_d shaper's 30 Hz step from 90 deg) and saturated every gimbal axis."""
    for seed in (1, 2):
        bus = InProcessBus()
        node = PlantNode(bus, PlantNodeConfig(seed=seed))
        stack = FlightStack(bus, StackConfig(hover=None, log_dir=None))
        _fly(stack, node, 5.0)
        tilt = _tilt_deg(node)
        assert np.all(tilt > 20.0), tilt  # the case this test is about: the wind has tipped them
        assert stack.supervision.arm(False)[0] and stack.supervision.takeoff(1.5)[0]
        assert not stack.navigator.actuators_ready
        sat = [0]

        def count(stack: FlightStack = stack, sat: list[int] = sat) -> None:
            sat[0] += int(np.count_nonzero(stack.chain._out.saturated))

        _fly(stack, node, 1.5, each=count)
        assert stack.navigator.actuators_ready and not stack.chain.aligning
        assert np.all(_tilt_deg(node) < 10.0)
        _fly(stack, node, 4.0, each=count)
        assert node.plant.envelope_exceeded == 0
        assert sat[0] == 0
        assert abs(node.plant.y[2] - 1.5) < 0.1 and "Takeoff detected" in stack.commander.text


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_estimate_and_setpoint_stages_are_published_at_50_hz_while_flying(seed: int) -> None:
    """The live view's and the logs' topics: the estimate, the pose setpoint, the pose law's wrench and
    the TA setpoints, each at 50 Hz of simulated time once armed (and the estimate from the start)."""
    from flightstack.msg.topics import ESTIMATE, POSE_SETPOINT, TA_SETPOINTS, WRENCH_SETPOINT

    stack, node = _pair(seed=seed)
    got: dict[str, list] = {n: [] for n in (ESTIMATE, POSE_SETPOINT, WRENCH_SETPOINT, TA_SETPOINTS)}
    subs = [stack.bus.subscribe(n, got[n].append) for n in got]
    _fly(stack, node, 4.0)
    for s in subs:
        s.close()
    assert stack.commander.armed
    for name, msgs in got.items():
        t = np.array([m.t for m in msgs])
        assert len(t) > 20 and np.all(np.diff(t) > 0), name
        last = t[t >= 2.5]  # flying by then
        rate = (len(last) - 1) / (last[-1] - last[0])
        assert 49.0 <= rate <= 51.0, (name, rate)
    ta = got[TA_SETPOINTS][-1]
    assert np.allclose(np.linalg.norm(ta.q_d, axis=1), 1.0) and np.all(ta.spin_d > 100.0)
    w = got[WRENCH_SETPOINT][-1]
    # hovering: the wrench carries the weight (mass_total g, up to the stack's parameter errors)
    assert 0.8 < w.f0[2] / (stack.vehicle_params.mass_total * 9.81) < 1.2


def test_the_rate_groups_declared_data_flow_is_complete_and_documented() -> None:
    """Each input of a rate group is written by one task or arrives from outside them, and
    docs/architecture.md's table is the one the declarations give."""
    from pathlib import Path

    from flightstack.runtime.stack import dataflow_table

    stack = FlightStack(InProcessBus(), StackConfig(log_dir=None))
    writers = stack.dataflow
    for task in stack.scheduler_tasks:
        for name in task.inputs:
            assert name in writers or name in FlightStack.EXTERNAL, (task.name, name)
    assert writers["actuator_command"] == ["vectoring"] and writers["pose_setpoint"] == ["commander"]
    doc = (Path(__file__).resolve().parents[1] / "docs" / "architecture.md").read_text()
    block = doc.split("<!-- dataflow:begin -->\n")[1].split("\n<!-- dataflow:end -->")[0]
    assert block == dataflow_table()
