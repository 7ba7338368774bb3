"""The plant in real time: the lazy integration (each plant step with the latest command seen before it
started) and the end-to-end deadline count (sim.node)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightstack.bus import InProcessBus
from flightstack.bus.shm import ExchangeBus, ShmMailbox, shm_supported
from flightstack.msg import messages as msg
from flightstack.msg.topics import ACTUATOR_COMMAND, SENSORS
from sim.node import PlantNode, PlantNodeConfig, RealtimeDeadlines


def _cmd(k: int, scale: float) -> msg.ActuatorCommand:
    u = np.zeros((3, 3))
    u[:, 2] = scale  # spin-motor torque only: well inside the Eq. (46) limits
    return msg.ActuatorCommand(t=0.0, step=k, u=u, armed=True)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_each_step_flies_the_latest_command_seen_before_it(seed):
    node = PlantNode(InProcessBus(), PlantNodeConfig(seed=seed, realtime=True))
    ref = PlantNode(InProcessBus(), PlantNodeConfig(seed=seed, realtime=True))
    c1, c2, c3, c4 = _cmd(0, 0.01), _cmd(0, 0.02), _cmd(1, 0.03), _cmd(1, 0.04)
    assert node.arrived(c1, 1) == 1
    assert node.arrived(c2, 3) == 3  # seen before step 3 started ...
    assert node.arrived(c3, 3) == 3  # ... and a later one before it too: step 3 flies c3
    node._advance_to(6)
    assert node.arrived(c4, 4) == 6  # steps 4, 5 are integrated already: c4 acts from step 6 on
    node._advance_to(8)
    assert node.plant.n == 8 and node.commands == 4
    for u, n in ((np.zeros((3, 3)), 1), (c1.u, 2), (c3.u, 3), (c4.u, 2)):  # c2 never flies a step
        ref.plant.step(u, steps=n)
    np.testing.assert_array_equal(node.plant.y, ref.plant.y)
    assert not np.array_equal(node._u, c3.u) and np.array_equal(node._u, c4.u)


def test_deadlines_end_to_end():
    d = RealtimeDeadlines(steps=5, dt=1e-4)
    for _ in range(5):
        d.sample()
    d.sample(published=False)
    d.answered(0, 3)  # 0.3 ms after its sample: met
    d.answered(1, 10)  # one period exactly: met
    d.answered(1, 7)  # a repeated answer counts once
    d.answered(2, 16)  # 0.6 ms: late
    d.answered(4, 22)  # 0.2 ms: met; sample 3 never answered, sample 5 not published
    r = d.report()
    assert (r["samples"], r["met"], r["late"], r["unanswered"], r["not_published"]) == (6, 3, 1, 2, 1)
    assert r["misses"] == 3 and r["miss_pct"] == pytest.approx(50.0)
    assert r["sample_to_applied_max_s"] == pytest.approx(6e-4)


def test_short_realtime_run_accounts_every_sample():
    """A stack stand-in answering every sample in the publisher's thread: every command is applied once
    and each sample is met, late, unanswered or unpublished (no timing is asserted)."""
    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=1, realtime=True, duration=0.05, publish_truth=False))
    sub = bus.subscribe(SENSORS, lambda b: bus.publish(ACTUATOR_COMMAND, _cmd(b.step, 0.0)))
    try:
        rep = node.run()
    finally:
        sub.close()
    d = rep["deadlines"]
    assert d["samples"] == d["met"] + d["late"] + d["unanswered"]
    assert d["samples"] - d["not_published"] == rep["commands"] == len(node.deadlines.applied_steps)
    assert node.plant.n == round(0.05 / 1e-4) and rep["cpu_share_pct"] is not None


@pytest.mark.skipif(shm_supported() is not None, reason=str(shm_supported()))
def test_the_realtime_loop_over_the_mailbox_applies_each_answer_once():
    """The same over a shared-memory mailbox, a peer process answering (it blocks on the mailbox's
    semaphore, as the plant's wait for the answer does)."""
    mb = ShmMailbox.create()
    peer = subprocess.Popen([sys.executable, str(Path(__file__).with_name("shm_peer.py")), "echo", mb.name,
                             mb.nonce, "0"], stdout=subprocess.PIPE, text=True)
    bus = ExchangeBus(InProcessBus())
    try:
        assert peer.stdout.readline().strip() == "ready"
        bus.use(mb)
        node = PlantNode(bus, PlantNodeConfig(seed=2, realtime=True, duration=0.1, publish_truth=False))
        rep = node.run()
    finally:
        if peer.poll() is None:
            os.kill(peer.pid, signal.SIGTERM)
        peer.wait(10)
        bus.close()
    d = rep["deadlines"]
    assert d["samples"] == round(0.1 * 2000) and d["samples"] == d["met"] + d["late"] + d["unanswered"]
    published = d["samples"] - d["not_published"]
    assert rep["commands"] == len(node.deadlines.applied_steps)
    assert 0 < rep["commands"] <= published  # the last answers may still be on their way
