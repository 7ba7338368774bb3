"""``tricopter bench plant`` and its breakdown (sim.harness.bench): the figures are there and consistent."""

from __future__ import annotations

import math

import numpy as np

from sim.harness.bench import _bench_setup, bench_plant, breakdown


def test_bench_plant_reports_its_figures() -> None:
    r = bench_plant(seconds=0.05)
    assert r["sim_seconds"] == 0.05 and r["steps_per_call"] == 5 and r["sensors"] and r["wind"] == "default"
    assert r["real_time_factor"] > 0.0 and r["cpu_real_time_factor"] > 0.0
    # 100 calls of 5 steps: the rate and the time per call are the same figure
    assert abs(r["steps_per_second"] * r["us_per_call"] * 1e-6 / 5 - 1.0) < 1e-3


def test_bench_commands_are_the_seeded_hover_commands() -> None:
    a, us_a = _bench_setup(1e-4, 0.0, 3, 10)
    _, us_b = _bench_setup(1e-4, 0.0, 3, 10)
    np.testing.assert_array_equal(us_a, us_b)
    assert np.all(us_a[:, :, 2] > 0.0) and np.all(np.abs(us_a[:, :, :2]) < 1e-3)
    assert a.sensors is a._suite  # the suite is sampled inside the kernel, as in the lockstep


def test_breakdown_parts_add_up() -> None:
    r = breakdown(calls=200, repeats=1)
    for name in ("step", "kernel+sample", "kernel", "fixed", "gust_python"):
        assert math.isfinite(r[name]) and r[name] > 0.0, name
    assert r["python_wrapper"] == round(r["step"] - r["kernel+sample"], 2)
    assert r["sample+finish"] == round(r["kernel+sample"] - r["kernel"], 2)
    assert r["5_steps"] == round(r["kernel"] - r["fixed"], 2)
