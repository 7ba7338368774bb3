"""``tricopter bench plant``: speed of the plant alone, as the flight stack drives it.

One ``step(u, steps=5)`` call per 2 kHz control period at dt = 1e-4 with a new u each call, on
the general path (the kernel has no b = 0 shortcut, so b != 0 costs the same), with the default
wind and all sensors on. Prints one JSON line.

``python -m sim.harness.bench --breakdown`` prints where a call's time goes instead (CPU time per
call, each part timed alone on the bench's plant; docs/measured.md).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from flightstack.model import VehicleParams
from sim.plant import Plant, _advance, initial_state, plant_steps
from sim.sensors import SensorSuite
from sim.wind import DefaultGust


def _bench_setup(dt: float, b: float, seed: int, n_calls: int) -> tuple[Plant, np.ndarray]:
    """The bench's plant and its commands (n_calls, 3, 3)."""
    params = VehicleParams(b=b)
    plant = Plant(params, initial_state(params.hover_spin(), z0=1.0), dt=dt, ground=False,
                  wind=DefaultGust(), sensors=SensorSuite(seed=seed))
    rng = np.random.default_rng(seed)
    hover = np.zeros((3, 3))
    hover[:, 2] = params.b_m * params.b_T * params.hover_spin() ** 2
    # a fresh command each period (small random gimbal torques around hover)
    us = hover + rng.normal(scale=1e-4, size=(n_calls, 3, 3)) * np.array([1.0, 1.0, 0.0])
    return plant, us


def bench_plant(seconds: float = 5.0, dt: float = 1e-4, steps: int = 5, b: float = 0.0,
                seed: int = 0) -> dict:
    """Run the plant for ``seconds`` simulated seconds and return the figures."""
    n_calls = max(1, round(seconds / (steps * dt)))
    plant, us = _bench_setup(dt, b, seed, n_calls)
    plant.step(us[0], steps=steps)  # compile / load numba's cache outside the timing
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(n_calls):
        plant.step(us[k], steps=steps)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    sim_s = n_calls * steps * dt
    return {
        "bench": "plant",
        "steps_per_second": round(n_calls * steps / wall),
        "real_time_factor": round(sim_s / wall, 2),
        # on a shared machine the CPU time this process got is the fairer clock
        "cpu_real_time_factor": round(sim_s / cpu, 2) if cpu > 0 else None,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "dt": dt,
        "steps_per_call": steps,
        "us_per_call": round(wall / n_calls * 1e6, 2),
        "sim_seconds": round(sim_s, 4),
        "b": b,
        "wind": "default",
        "sensors": True,
        "cpu_count": os.cpu_count(),
    }


def breakdown(calls: int = 20000, steps: int = 5, repeats: int = 5, seed: int = 0) -> dict:
    """CPU microseconds per bench call and its parts, each the best of ``repeats`` loops of ``calls``.

    step: ``Plant.step`` as the bench calls it; kernel+sample: the compiled call alone (with the
    suite's ``finish``); kernel: the compiled call without the sensor sample; fixed: the compiled
    call with no step (dispatch, command hold, wind, final accelerations); gust_python: what
    ``DefaultGust.velocity`` costs from Python (what the kernel does instead). The differences are
    the Python wrapper, the sample and the steps.
    """
    plant, us = _bench_setup(1e-4, 0.0, seed, calls)
    suite = plant.sensors
    assert isinstance(suite, SensorSuite)
    ws, m33, m43 = plant.workspace()
    y = plant.y
    gust = DefaultGust()
    start = plant.n + 30000  # past the wind's ramp: the full gust

    def step() -> None:
        for k in range(calls):
            plant.step(us[k], steps=steps)

    def fused(n: int) -> None:
        for k in range(calls):
            n0 = start + steps * k
            flags, row = _advance(ws, m33, m43, y, us[k], n0, n, True, True, *suite.sampler_args)
            suite.finish(0.0, flags, row)

    def bare(n: int) -> None:
        for k in range(calls):
            plant_steps(ws, m33, m43, y, us[k], start + steps * k, n, True)

    def gust_python() -> None:
        for k in range(calls):
            gust.velocity(3.0 + k * 5e-4)

    y0 = y.copy()
    parts = {"step": step, "kernel+sample": lambda: fused(steps), "kernel": lambda: bare(steps),
             "fixed": lambda: bare(0), "gust_python": gust_python}
    out: dict = {}
    for name, fn in parts.items():
        best = float("inf")
        for _ in range(repeats):
            y[:] = y0
            c0 = time.process_time()
            fn()
            best = min(best, time.process_time() - c0)
        out[name] = round(best / calls * 1e6, 2)
    out["python_wrapper"] = round(out["step"] - out["kernel+sample"], 2)
    out["sample+finish"] = round(out["kernel+sample"] - out["kernel"], 2)
    out[f"{steps}_steps"] = round(out["kernel"] - out["fixed"], 2)
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    return out


def main(args) -> int:
    print(json.dumps(bench_plant(seconds=args.seconds, b=args.b, seed=args.seed)))
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--breakdown", action="store_true", help="where a call's time goes (CPU us per call)")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--b", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ns = ap.parse_args()
    if ns.breakdown:
        print(json.dumps(breakdown(seed=ns.seed)))
    else:
        raise SystemExit(main(ns))
