"""The stack's 2 kHz path, compiled against its Python route, on the same state in one process.

``python -m sim.harness.fastpath_bench [--seconds S] [--calls N] [--repeat R]`` flies the in-process
pair (plant and stack on the in-process bus) to a hover, then times, on copies of the estimator's
and the chain's packed state at that instant:
- ``fast_step``: the estimator's IMU and encoder step, the measurement, the vectoring group and the
  command in one compiled call (flightstack.runtime.fastpath);
- the Python route over the same kernels: ``Estimator.on_imu``, ``on_encoders``, ``state``, the
  measurement, ``ControlChain.vectoring_group``, ``Estimator.on_command``.
It prints the median and the spread of the per-call time over the repeats, and, run with
``NUMBA_NRT_STATS=1``, the compiled call's allocations per call (numba's runtime; no Python object is
made in it).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import numpy as np


def _hover(seconds: float):
    from flightstack.bus import InProcessBus
    from flightstack.runtime import FlightStack, StackConfig
    from sim.node import PlantNode, PlantNodeConfig

    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=1))
    stack = FlightStack(bus, StackConfig(hover=1.0, log_dir=None))
    for _ in range(round(seconds * 2000)):
        node.period(stack.on_bundle(node.bundle()))
    return stack, node.bundle()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.harness.fastpath_bench",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds flown before timing")
    ap.add_argument("--calls", type=int, default=4000, help="calls per repeat")
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args(argv)

    from numba.core.runtime import rtsys

    from flightstack.runtime.fastpath import FLY, fast_step, measure

    stack, b = _hover(a.seconds)
    if not (stack.commander.armed and stack.chain.pose_started and not stack.chain.aligning):
        raise SystemExit("the stack is not flying after the hover: nothing to time")
    imu, enc = b.imu, b.encoders
    dt = 1.0 / stack.gains.rates.vectoring_hz

    def compiled(k0: int, n: int) -> float:
        E, ch = stack.estimator, stack.chain
        o = ch.output
        args = (E.workspace.copy(), ch.workspace()[0].copy(), ch.predictor.history.copy(), o.saturated.copy(),
                o.vectoring_fault.copy(), stack.estimation.workspace.copy())
        u, ring = np.zeros((3, 3)), stack.sample.stage_ring.rows.copy()
        t0 = time.perf_counter()
        for k in range(n):
            fast_step(*args, b.t + (k0 + k) * dt, imu.gyro, imu.accel, enc.R0i, enc.angles, b.w_rel, FLY, u,
                      ring)
        return (time.perf_counter() - t0) / n

    def python(k0: int, n: int) -> float:
        E, ch = copy.deepcopy((stack.estimator, stack.chain))
        mws = stack.estimation.workspace.copy()
        from flightstack.control.chain import Measurement
        from flightstack.runtime.fastpath import MEASUREMENT_LAYOUT

        m = Measurement(**MEASUREMENT_LAYOUT.views(mws))
        t0 = time.perf_counter()
        for k in range(n):
            t = b.t + (k0 + k) * dt
            E.on_imu(t, imu.gyro, imu.accel)
            E.on_encoders(t, enc.R0i, enc.angles)
            E.state(t)
            measure(E.workspace, mws, imu.gyro, imu.accel, b.w_rel, False)
            ch.vectoring_group(m)
            E.on_command(t, ch.u_acting)
        return (time.perf_counter() - t0) / n

    compiled(1, 10)
    python(1, 10)
    fast, slow = [], []
    for r in range(a.repeat):
        fast.append(compiled(100 + r * a.calls, a.calls))
        slow.append(python(100 + r * a.calls, a.calls))

    def fmt(xs: list[float]) -> str:
        med, lo, hi = statistics.median(xs) * 1e6, min(xs) * 1e6, max(xs) * 1e6
        return f"median {med:.1f} us (min {lo:.1f}, max {hi:.1f})"

    print(f"fast_step (one compiled call)       {fmt(fast)}")
    print(f"Python route over the same kernels  {fmt(slow)}")
    print(f"ratio Python / compiled, median of the repeats: "
          f"{statistics.median(s / f for s, f in zip(slow, fast, strict=True)):.2f}")
    try:
        s0 = rtsys.get_allocation_stats()
        compiled(10_000_000, 1000)
        s1 = rtsys.get_allocation_stats()
        print(f"numba runtime allocations per compiled call: {(s1.alloc - s0.alloc) / 1000:.1f}")
    except RuntimeError:
        print("numba runtime allocations: run with NUMBA_NRT_STATS=1 to count them")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
