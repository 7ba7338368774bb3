"""Command delay: the plant-side delay model (sim.delay, PlantNode.period) and the vectoring loop's
delay compensation (flightstack.control.prediction, gains vectoring.delay_comp / TRI_VEC_DLY)."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np
import pytest

from flightstack.bus import InProcessBus
from flightstack.control.gains import GainsError, gains_from_dict, load_gains
from flightstack.control.prediction import DelayPredictor
from flightstack.model import VehicleParams
from flightstack.paramtable import build_param_store
from flightstack.runtime import FlightStack, StackConfig
from sim.delay import CommandDelay
from sim.dynamics import w_rel_from_state
from sim.node import PlantNode, PlantNodeConfig
from sim.plant import Plant, initial_state

SPIN = 743.94  # hover spin [rad/s] (docs/measured.md)


def fly(delay: CommandDelay | None, comp: float, seconds: float, seed: int = 1) -> dict:
    """The stack against the plant in one process, commands reaching the plant after ``delay``."""
    g = load_gains()
    g = replace(g, vectoring=replace(g.vectoring, delay_comp=comp))
    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=seed, command_delay=delay))
    stack = FlightStack(bus, StackConfig(hover=1.0, log_dir=None, arm_delay=0.3), gains=g)
    n = round(seconds * 2000)
    err = np.full(n, np.nan)
    env = np.zeros(n, dtype=bool)
    h = hashlib.sha256()
    for k in range(n):
        e0 = node.plant.envelope_exceeded
        cmd = stack.on_bundle(node.bundle())
        h.update(cmd.u.tobytes())
        node.period(cmd)
        env[k] = node.plant.envelope_exceeded > e0
        sp = stack.navigator.last
        if sp is not None:
            err[k] = np.linalg.norm(node.plant.y[0:3] - sp.x)
    return {"err_last": float(np.nanmax(err[-1000:])), "env": float(env.mean()),
            "sat": stack.chain.saturation_count / max(1, stack.chain.samples),
            "hold": stack.commander.nav.name == "HOLD", "digest": h.hexdigest()}


# --- the delay model --------------------------------------------------------------------------------


def test_delay_spec_and_quantiles():
    assert CommandDelay.from_spec("0.5ms") == CommandDelay(0.5e-3)
    d = CommandDelay.from_spec("lognormal:p50=0.5ms,p99=1.8ms,skip=0.1")
    assert (d.p50, d.p99, d.skip) == pytest.approx((0.5e-3, 1.8e-3, 0.1), rel=1e-12)
    draw = d.sampler(seed=0, dt=1e-5)
    x = [draw() for _ in range(40000)]
    assert abs(sum(v is None for v in x) / len(x) - 0.1) < 0.01
    steps = np.array([v for v in x if v is not None]) * 1e-5
    assert np.percentile(steps, 50) == pytest.approx(0.5e-3, rel=0.03)
    assert np.percentile(steps, 99) == pytest.approx(1.8e-3, rel=0.1)
    with pytest.raises(ValueError):
        CommandDelay.from_spec("uniform:p50=1ms")


def test_zero_delay_equals_no_delay_model():
    a = fly(None, 0.0, 0.6)
    b = fly(CommandDelay(0.0), 0.0, 0.6)
    assert a["digest"] == b["digest"]


def test_delayed_command_splits_the_period():
    """A 0.2 ms delay: the period's first two 1e-4 s steps hold the previous command."""
    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=0, ideal=True, ground=False, spin0=SPIN,
                                          command_delay=CommandDelay(0.2e-3)))
    ref = Plant(node.params, initial_state(spin=SPIN), dt=1e-4, ground=False, wind=None)
    from flightstack.msg import messages as msg

    u = np.full((3, 3), 0.05)
    node.period(msg.ActuatorCommand(t=0.0, step=0, u=u, armed=True))
    ref.step(np.zeros((3, 3)), 2)
    ref.step(u, 3)
    np.testing.assert_array_equal(node.plant.y, ref.y)


# --- the predictor ------------------------------------------------------------------------------------


@pytest.mark.parametrize("tau", [0.5e-3, 0.7e-3, 1.0e-3])
def test_prediction_matches_the_plant(tau):
    """^0R_i and ^i omega_{i/0} predicted over tau with the commands sent match the plant's."""
    P = VehicleParams()
    T = 0.5e-3
    plant = Plant(P, initial_state(spin=SPIN), dt=1e-4, ground=False, wind=None)
    hold = P.b_m * P.b_T * SPIN**2
    plant.step(np.array([[0.0, 0.0, hold]] * 3), 20)

    def ta_state():
        y = plant.y
        w = np.empty((3, 3))
        w_rel_from_state(y, w)
        return np.einsum("ji,njk->nik", y[6:15].reshape(3, 3), y[18:45].reshape(3, 3, 3)), w, y[15:18].copy()

    R0i, w_rel, w0 = ta_state()
    rng = np.random.default_rng(0)
    pr = DelayPredictor(P, tau, T)
    us = [np.column_stack([rng.uniform(-0.5, 0.5, (3, 2)), np.full(3, hold)]) for _ in range(3)]
    for u in us:
        pr.push(u)
    R_p, w_p = pr.predict(R0i, w_rel, w0, np.ones(3))
    # the plant: u_{k-j} acts from tau - j T (module doc of flightstack.control.prediction)
    n = int(np.ceil(tau / T - 1e-9))
    for j in range(n, 0, -1):
        steps = round((tau - (j - 1) * T - max(0.0, tau - j * T)) / 1e-4)
        plant.step(us[-j], steps)
    R1, w1, _ = ta_state()
    angle = [np.arccos(np.clip((np.trace(R_p[i].T @ R1[i]) - 1.0) / 2.0, -1.0, 1.0)) for i in range(3)]
    held = [np.arccos(np.clip((np.trace(R0i[i].T @ R1[i]) - 1.0) / 2.0, -1.0, 1.0)) for i in range(3)]
    assert max(angle) < 1e-3 * min(held)  # the spin turned the TA 0.37 rad per 0.5 ms
    assert np.abs(w_p - w1).max() < 0.05  # [rad/s]; the torques change the rates by ~10 rad/s


def test_acting_command_mean():
    P = VehicleParams()
    pr = DelayPredictor(P, 0.7e-3, 0.5e-3)
    a, b = np.full((3, 3), 1.0), np.full((3, 3), 3.0)
    pr.push(a)
    pr.push(b)  # u_k = b, u_{k-1} = a, u_{k-2} = 0
    # tau = 1.4 T: over [t_k, t_k + T] u_{k-2} acts for 0.4 T, then u_{k-1} for 0.6 T
    np.testing.assert_allclose(pr.acting(), 0.6 * a)
    pr.set_delay(0.5e-3)
    pr.push(b)
    np.testing.assert_array_equal(pr.acting(), np.zeros((3, 3)))  # u_{k-1} = 0 acts the whole period


# --- the parameter ---------------------------------------------------------------------------------------


def test_delay_parameter():
    assert load_gains().vectoring.delay_comp == 0.0
    assert gains_from_dict({"vectoring": {"delay_comp": 0.0}}).vectoring.delay_comp == 0.0
    with pytest.raises(GainsError):
        gains_from_dict({"vectoring": {"delay_comp": -1e-4}})
    with pytest.raises(GainsError):
        gains_from_dict({"vectoring": {"k_q": 0.0}})
    store = build_param_store()
    assert store.get("TRI_VEC_DLY") == 0.0
    assert store.set("TRI_VEC_DLY", 0.5e-3) == (True, "")
    assert not store.set("TRI_VEC_DLY", 0.1)[0]


def test_parameter_change_reaches_the_predictor():
    stack = FlightStack(InProcessBus(), StackConfig(log_dir=None))
    assert stack.chain.predictor.tau == 0.0
    assert stack.param_store.set("TRI_VEC_DLY", 1e-3)[0]
    assert stack.chain.predictor.tau == 1e-3


# --- flights -------------------------------------------------------------------------------------------


def test_compensation_zero_is_the_uncompensated_law(monkeypatch):
    """delay_comp = 0: the predictor never runs and the observer gets the command itself."""
    ref = fly(CommandDelay(0.5e-3), 0.0, 0.8)

    def boom(*args, **kwargs):
        raise AssertionError("predictor used with delay_comp = 0")

    monkeypatch.setattr(DelayPredictor, "predict", boom)
    monkeypatch.setattr(DelayPredictor, "acting", boom)
    assert fly(CommandDelay(0.5e-3), 0.0, 0.8)["digest"] == ref["digest"]


def test_one_ms_delay_saturates_without_compensation():
    r = fly(CommandDelay(1e-3), 0.0, 1.2)
    assert r["sat"] > 0.3 and r["env"] > 0.3


@pytest.mark.parametrize("delay", [0.5e-3, 1e-3])
def test_compensated_delay_hovers(delay):
    r = fly(CommandDelay(delay), delay, 4.5)
    assert r["hold"]
    assert r["err_last"] < 0.05
    assert r["env"] < 0.01 and r["sat"] < 0.01
