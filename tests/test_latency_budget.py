"""What command latency is enough: the in-process stack hovers against the real-time
design's latency distribution (sample-to-applied p50 0.15 ms, p99 0.3 ms, 0.1 % of commands never applied)
on every seed, with and without the vectoring loop's delay compensation (TRI_VEC_DLY), and a delay beyond
the measured limit does not fly. Figures and the sweep: ``python -m sim.harness.latency_budget --sweep``
(docs/measured.md, "What latency is enough")."""

from __future__ import annotations

import pytest

from sim.delay import CommandDelay
from sim.harness.latency_budget import TARGET, fly_hover

pytestmark = pytest.mark.slow

SEEDS = (1, 2, 3, 4, 5)
TARGET_DELAY = CommandDelay.from_spec(TARGET)


@pytest.mark.parametrize("comp", [0.0, TARGET_DELAY.p50], ids=["uncompensated", "compensated"])
@pytest.mark.parametrize("seed", SEEDS)
def test_target_latency_hovers(seed, comp):
    r = fly_hover(TARGET_DELAY, comp, seed)
    assert r["miss"] > 0  # the model did leave commands unapplied (0.1 % of 12000 exchanges)
    assert r["hold_s"] is not None and r["hold_s"] < 4.0
    assert r["armed_end"] and r["nav_end"] == "HOLD"
    assert r["pos_max"] < 0.02  # [m] the last 2 s (1.1-1.3 cm measured, as with no delay)
    assert r["att_max"] < 1.0  # [deg]
    assert r["psi0_max"] < 1e-4
    assert r["sat"] < 0.001 and r["sat_w"] == 0.0
    assert r["env_w"] < 10  # periods out of 4000: a missed command's transient, 0-4 measured
    assert r["held"]


def test_beyond_the_limit_does_not_fly():
    """0.7 ms constant, uncompensated (0.6 ms flies): the gimbals saturate and it never takes off."""
    r = fly_hover(CommandDelay(0.7e-3), 0.0, 1)
    assert not r["held"]
    assert r["hold_s"] is None
    assert r["sat_w"] > 0.5
