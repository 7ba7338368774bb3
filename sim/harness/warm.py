"""Compile every numba kernel once (``cache=True`` stores them in the folder flightstack.kernel_cache chose):
the plant's and the flight stack's warm-up stages (``sim.warmup``, ``flightstack.runtime.warmup``, the
lists each process runs before it says it is ready) and the in-process scenario loop. The test session
calls it before its workers start, so no test pays or races for the compilation."""

from __future__ import annotations

from flightstack.jit import Stage, compile_stages


def _scenario_loop() -> None:
    # the in-process scenario loop (tricopter scenario, campaigns): chain, shaper, the compiled periods
    from sim.harness.scenario import RunConfig, run_scenario

    run_scenario("hover", RunConfig(duration=0.01))


def warm(who: str = "") -> None:
    from flightstack.runtime.warmup import stack_stages
    from sim.warmup import plant_stages

    compile_stages([*plant_stages(), *stack_stages(), Stage("scenario loop", _scenario_loop)], who=who)


if __name__ == "__main__":
    warm("warm")
