"""What command latency is enough: the in-process stack hovering against a plant-side command delay.

Each case flies the flight stack (``flightstack.runtime.FlightStack``) and the plant
(``sim.node.PlantNode``) in one process, in lockstep, unpaced: the stack arms, takes off to 1 m by
itself (``StackConfig.hover``) and holds, while every command reaches the actuators after the delay
drawn from ``sim.delay.CommandDelay`` (constant, or lognormal with p50 / p99 and a probability that a
command never arrives). ``--comp`` sets the vectoring loop's delay compensation (TRI_VEC_DLY,
``flightstack.control.prediction``); "auto" compensates the delay model's p50. The plant applies a
command from its first 1e-4 s step at or after the arrival, so a drawn delay counts as the next 0.1 ms up
(0.65 ms flies as 0.7 ms).

One line per case:

- ``hold_s``: when the commander reached HOLD (simulated seconds; "-" never);
- ``pos_max``: max |x0 - x_sp| [m] over the hover window (the last ``--window`` s, truth against the
  navigator's setpoint), ``att_max``: max angle of R0_sp^T R0 [deg] there, ``psi0_max``: max Psi_0
  (Eq. 35) there;
- ``sat``: share of vectoring periods with a saturated actuator axis (Eq. 46) since arming, ``sat_w``
  in the window;
- ``env``: vectoring periods in which a gimbal left the XL430 torque-speed envelope (whole flight: the
  arming transient included), ``env_w`` in the window;
- ``miss``: commands that never arrived;
- ``held``: HOLD reached and kept to the end, armed, and in the window pos_max < 0.05 m, att_max <
  2 deg, sat_w < 1 % and env_w in fewer than 1 % of the window's periods (a missed command can
  push a gimbal past the envelope for a few periods while the vehicle holds; those are counted, the
  failures below leave it in most periods).

    python -m sim.harness.latency_budget                       # the target distribution, 5 seeds, +- comp
    python -m sim.harness.latency_budget --sweep               # + constant and lognormal sweeps (seed 1)
    python -m sim.harness.latency_budget --delays 0.6ms 0.8ms --comp 0 auto --seeds 1 2
    python -m sim.harness.latency_budget --delays "lognormal:p50=0.3ms,p99=0.6ms,skip=0.001" --ideal

``--ideal`` (no noise, wind or parameter errors), ``--paper-laws`` (no integral action), ``--gain
SECTION.KEY=VALUE`` (gain overrides) and ``--w-rel bundle`` (the plant's TA rates instead of the
estimator's model-aided observer) are there to find what the delay tolerance depends on.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, dataclass, replace

import numpy as np

from flightstack.bus import InProcessBus
from flightstack.control.gains import gains_from_dict, load_gains
from flightstack.geometry import rotation_angle
from flightstack.msg import messages as msg
from flightstack.runtime import FlightStack, StackConfig
from sim.delay import CommandDelay
from sim.harness.metrics import psi0_many
from sim.node import PlantNode, PlantNodeConfig

__all__ = ["TARGET", "Criteria", "fly_hover", "main"]

# the real-time design's aim: sample-to-applied p50 0.15 ms, p99 0.3 ms, 0.1 % never applied
TARGET = "lognormal:p50=0.15ms,p99=0.3ms,skip=0.001"
SWEEP_CONSTANT = ("0ms", "0.2ms", "0.3ms", "0.4ms", "0.5ms", "0.6ms", "0.7ms", "0.8ms", "1ms", "1.5ms", "2ms")
SWEEP_LOGNORMAL = ("lognormal:p50=0.15ms,p99=0.3ms,skip=0.01", "lognormal:p50=0.15ms,p99=0.3ms,skip=0.05",
                   "lognormal:p50=0.3ms,p99=0.6ms,skip=0.001", "lognormal:p50=0.4ms,p99=0.8ms,skip=0.001",
                   "lognormal:p50=0.5ms,p99=1ms,skip=0.001", "lognormal:p50=0.5ms,p99=1.8ms,skip=0.1")


@dataclass(frozen=True)
class Criteria:
    """What "held" means over the hover window."""

    pos_max: float = 0.05  # [m]
    att_max: float = 2.0  # [deg]
    sat_w: float = 0.01  # share of periods
    env_w: float = 0.01  # share of periods with a gimbal outside the XL430 envelope


def _gains(comp: float, overrides: dict[str, dict[str, float]]):
    g = gains_from_dict(overrides) if overrides else load_gains()
    return replace(g, vectoring=replace(g.vectoring, delay_comp=comp))


def fly_hover(delay: CommandDelay | None, comp: float, seed: int = 1, duration: float = 6.0,
              window: float = 2.0, ideal: bool = False, paper_laws: bool = False,
              gains: dict[str, dict[str, float]] | None = None, w_rel: str = "estimator",
              criteria: Criteria = Criteria()) -> dict:
    """One hover flight (module doc); the figures of one table line."""
    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=seed, ideal=ideal, command_delay=delay))
    stack = FlightStack(bus, StackConfig(hover=1.0, ideal=ideal, paper_laws=paper_laws, log_dir=None,
                                         arm_delay=0.3, w_rel_source=w_rel), gains=_gains(comp, gains or {}))
    chain, plant = stack.chain, node.plant
    n = round(duration * 2000)
    w0 = n - round(window * 2000)
    pos = np.full(n, np.nan)
    R0 = np.full((n, 3, 3), np.nan)
    R0_d = np.full((n, 3, 3), np.nan)
    sat = np.zeros(n, dtype=bool)
    env = np.zeros(n, dtype=bool)
    armed = np.zeros(n, dtype=bool)
    hold_at = None
    wall = time.perf_counter()
    for k in range(n):
        e0, s0 = plant.envelope_exceeded, chain.saturation_count
        cmd = stack.on_bundle(node.bundle())
        node.period(cmd)
        env[k] = plant.envelope_exceeded > e0
        sat[k] = chain.saturation_count > s0
        armed[k] = stack.commander.armed
        if hold_at is None and armed[k] and stack.commander.nav == msg.NavState.HOLD:
            hold_at = plant.t
        sp = stack.navigator.last
        if sp is not None and k >= w0:
            y = plant.y
            pos[k] = np.linalg.norm(y[0:3] - sp.x)
            R0[k] = y[6:15].reshape(3, 3)
            R0_d[k] = sp.R_d
    wall = time.perf_counter() - wall
    win = slice(w0, n)
    have = np.isfinite(pos[win])
    if have.any():
        Rw, Rdw = R0[win][have], R0_d[win][have]
        pos_max = float(np.max(pos[win][have]))
        att_max = math.degrees(max(rotation_angle(Rd.T @ R) for R, Rd in zip(Rw, Rdw, strict=True)))
        psi0_max = float(np.max(psi0_many(Rw, Rdw)))
    else:
        pos_max = att_max = psi0_max = math.inf
    n_armed = int(armed.sum())
    r = {
        "delay": "none" if delay is None else _spec(delay), "comp_ms": 1e3 * comp, "seed": seed,
        "hold_s": hold_at, "pos_max": pos_max, "att_max": att_max, "psi0_max": psi0_max,
        "sat": float(sat[armed].mean()) if n_armed else 0.0, "sat_w": float(sat[win].mean()),
        "env": int(env.sum()), "env_w": int(env[win].sum()), "miss": node.unanswered,
        "armed_end": bool(armed[-1]), "nav_end": stack.commander.nav.name, "wall_s": wall,
    }
    c = criteria
    r["held"] = bool(hold_at is not None and hold_at <= plant.t - window and r["armed_end"]
                     and r["nav_end"] == "HOLD" and pos_max < c.pos_max and att_max < c.att_max
                     and r["sat_w"] < c.sat_w and r["env_w"] < c.env_w * (n - w0))
    return r


def _spec(d: CommandDelay) -> str:
    def ms(x: float) -> str:
        return f"{1e3 * x:g}ms"

    if d.p99 is None and d.skip == 0.0:
        return ms(d.p50)
    if d.p99 is None:
        return f"{ms(d.p50)},skip={d.skip:g}"
    return f"lognormal:p50={ms(d.p50)},p99={ms(d.p99)},skip={d.skip:g}"


HEADER = (f"{'delay':<40} {'comp':>5} {'seed':>4} {'hold_s':>6} {'pos_max':>8} {'att_max':>8} "
          f"{'psi0_max':>9} {'sat':>7} {'sat_w':>7} {'env':>5} {'env_w':>5} {'miss':>4} {'held':>4}")


def format_row(r: dict) -> str:
    hold = "-" if r["hold_s"] is None else f"{r['hold_s']:.2f}"
    return (f"{r['delay']:<40} {r['comp_ms']:>5.2f} {r['seed']:>4} {hold:>6} {r['pos_max']:>8.4f} "
            f"{r['att_max']:>8.3f} {r['psi0_max']:>9.2e} {100 * r['sat']:>6.2f}% {100 * r['sat_w']:>6.2f}% "
            f"{r['env']:>5} {r['env_w']:>5} {r['miss']:>4} {'yes' if r['held'] else 'NO':>4}")


def _comp_value(text: str, delay: CommandDelay | None) -> float:
    if text == "auto":
        return 0.0 if delay is None else delay.p50
    return CommandDelay.from_spec(text).p50 if text not in ("0", "off") else 0.0


def _parse_gain(items: list[str]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for item in items:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        if not (section and name and value):
            raise SystemExit(f"--gain {item!r}: expected SECTION.KEY=VALUE")
        out.setdefault(section, {})[name] = float(value)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.harness.latency_budget", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--delays", nargs="+", default=[TARGET],
                    help=f"CommandDelay specs (sim.delay), 'none' for no delay model (default {TARGET})")
    ap.add_argument("--comp", nargs="+", default=["0", "auto"],
                    help="TRI_VEC_DLY per case: 0, auto (the delay's p50) or a delay like 0.3ms "
                         "(default: 0 auto)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    ap.add_argument("--sweep", action="store_true",
                    help="then the constant and lognormal sweeps, uncompensated and auto, on --sweep-seeds")
    ap.add_argument("--sweep-seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--duration", type=float, default=6.0, help="simulated seconds per flight (default 6)")
    ap.add_argument("--window", type=float, default=2.0, help="hover window at the end [s] (default 2)")
    ap.add_argument("--ideal", action="store_true", help="no noise, wind or parameter errors")
    ap.add_argument("--paper-laws", action="store_true", help="no integral action")
    ap.add_argument("--gain", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="gain override (control.gains.Gains), e.g. vectoring.gamma=300 (repeatable)")
    ap.add_argument("--w-rel", choices=("estimator", "bundle"), default="estimator",
                    help="TA rates from the estimator's observer (default) or the plant's feedback")
    args = ap.parse_args(argv)
    gains = _parse_gain(args.gain)
    kw = dict(duration=args.duration, window=args.window, ideal=args.ideal, paper_laws=args.paper_laws,
              gains=gains, w_rel=args.w_rel)

    def delay_of(spec: str) -> CommandDelay | None:
        return None if spec == "none" else CommandDelay.from_spec(spec)

    cases = [(delay_of(d), c, s) for d in args.delays for c in args.comp for s in args.seeds]
    if args.sweep:
        cases += [(delay_of(d), c, s) for d in (*SWEEP_CONSTANT, *SWEEP_LOGNORMAL) for c in ("0", "auto")
                  for s in args.sweep_seeds]
    seen: set = set()
    unique = []
    for delay, c, seed in cases:
        key = (delay, _comp_value(c, delay), seed)
        if key not in seen:
            seen.add(key)
            unique.append(key)
    print(f"# in-process hover to 1 m, {args.duration:g} s, window {args.window:g} s; ideal={args.ideal} "
          f"paper_laws={args.paper_laws} w_rel={args.w_rel} gains={gains or 'default'}; "
          f"held: {asdict(Criteria())}")
    print(HEADER)
    wall = time.perf_counter()
    for delay, comp, seed in unique:
        r = fly_hover(delay, comp, seed, **kw)
        print(format_row(r), flush=True)
    print(f"# {len(unique)} flights in {time.perf_counter() - wall:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
