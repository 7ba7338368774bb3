"""``tricopter bench plant``: speed of the plant alone, as the flight stack drives it.

One ``step(u, steps=5)`` call per 2 kHz control period at dt = 1e-4 with a new u each call, on
the general path (the kernel has no b = 0 shortcut, so b != 0 costs the same), with the default
wind and all sensors on. Prints one JSON line.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from flightstack.model import VehicleParams
from sim.plant import Plant, initial_state
from sim.sensors import SensorSuite
from sim.wind import DefaultGust


def bench_plant(seconds: float = 5.0, dt: float = 1e-4, steps: int = 5, b: float = 0.0,
                seed: int = 0) -> dict:
    """Run the plant for ``seconds`` simulated seconds and return the figures."""
    params = VehicleParams(b=b)
    plant = Plant(params, initial_state(params.hover_spin(), z0=1.0), dt=dt, ground=False,
                  wind=DefaultGust(), sensors=SensorSuite(seed=seed))
    rng = np.random.default_rng(seed)
    hover = np.zeros((3, 3))
    hover[:, 2] = params.b_m * params.b_T * params.hover_spin() ** 2
    n_calls = max(1, round(seconds / (steps * dt)))
    # a fresh command each period (small random gimbal torques around hover)
    us = hover + rng.normal(scale=1e-4, size=(n_calls, 3, 3)) * np.array([1.0, 1.0, 0.0])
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


def main(args) -> int:
    print(json.dumps(bench_plant(seconds=args.seconds, b=args.b, seed=args.seed)))
    return 0
