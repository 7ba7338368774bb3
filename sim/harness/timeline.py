"""The timeline of one lockstep exchange, from the plant's and the stack's timestamps
(``tricopter sitl --timeline DIR``; sim.node and flightstack.runtime.timeline record them on the
host's CLOCK_MONOTONIC), joined by exchange index:

1. plant publish: the plant hands the SensorBundle to the bus;
2. stack handler: the bundle reaches the stack's handler (the transport, the wake-up and the decode
   lie between 1 and 2);
3. estimator done; 4. vectoring done: the compiled call's stages;
5. output begun: the ActuatorCommand goes to the HAL (its message, encode and the mailbox's write lie
   between 5 and 6, with the transport and the plant's wake-up);
6. plant wake: the command reaches the plant's handler;
7. command applied: the plant holds it and integrates the period.

``gaps`` gives p50, p99, min and max of each step, of 1 -> 7 (sample to applied), and of the output
call itself (begun -> returned: the stack's thread may return from it after the plant woke), over
the samples the compiled call answered.
"""

from __future__ import annotations

import numpy as np

from flightstack.runtime.timeline import STACK_COLUMNS

__all__ = ["GAPS", "gaps", "table"]

#: (name, from column, to column) of the joined timeline
GAPS = (("publish -> stack handler", "publish", "handler"),
        ("handler -> estimator done", "handler", "estimator_done"),
        ("estimator -> vectoring done", "estimator_done", "vectoring_done"),
        ("vectoring -> output begun", "vectoring_done", "output_begun"),
        ("output begun -> plant wake", "output_begun", "plant_wake"),
        ("plant wake -> applied", "plant_wake", "applied"),
        ("sample -> applied", "publish", "applied"),
        ("output call (begun -> returned)", "output_begun", "output_returned"))
_PLANT_COLUMNS = ("step", "publish", "plant_wake", "applied")


def gaps(plant_file: str, stack_file: str) -> dict:
    """{gap name: {"p50_us", "p99_us", "min_us", "max_us"}, "samples": n} over the exchanges both sides
    recorded (a repeated exchange counts once, the stack's first answer)."""
    p, s = np.load(plant_file), np.load(stack_file)
    cols = {n: p[:, k] for k, n in enumerate(_PLANT_COLUMNS)}
    steps, first = np.unique(s[:, 0], return_index=True)
    s = s[first]
    keep = np.isin(p[:, 0], steps) & np.all(np.isfinite(p), axis=1)
    idx = np.searchsorted(steps, p[keep, 0])
    joined = {n: v[keep] for n, v in cols.items()}
    joined.update({n: s[idx, k] for k, n in enumerate(STACK_COLUMNS) if n != "step"})
    ok = np.all(np.isfinite(np.column_stack(list(joined.values()))), axis=1)  # compiled samples only
    out: dict = {"samples": int(ok.sum())}
    for name, a, b in GAPS:
        d = (joined[b] - joined[a])[ok] * 1e6
        out[name] = ({"p50_us": float(np.percentile(d, 50)), "p99_us": float(np.percentile(d, 99)),
                      "min_us": float(d.min()), "max_us": float(d.max())} if d.size else None)
    return out


def table(tl: dict) -> str:
    """The timeline as a Markdown table."""
    rows = ["| step | p50 [us] | p99 [us] | max [us] |", "| --- | --- | --- | --- |"]
    for name, _, _ in GAPS:
        g = tl.get(name)
        if g is not None:
            rows.append(f"| {name} | {g['p50_us']:.1f} | {g['p99_us']:.1f} | {g['max_us']:.1f} |")
    rows.append(f"\n{tl['samples']} exchanges")
    return "\n".join(rows)
