"""A second process for tests/test_shm.py: the far side of a shared-memory mailbox.

    python tests/shm_peer.py echo NAME NONCE [SPIN_US]  # the stack's side: answers each bundle, u = 2 w_rel
    python tests/shm_peer.py hammer NAME NONCE    # writes commands as fast as it can, each self-consistent
    python tests/shm_peer.py create [FP_SENSORS FP_COMMAND]  # creates a mailbox, prints NAME NONCE, waits

It prints ``ready`` (or the mailbox) on stdout once attached and runs until killed.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from flightstack.bus.shm import ShmMailbox, schema_fingerprints
from flightstack.msg import ActuatorCommand, decode, encode


def echo(name: str, nonce: str, spin_us: str | None = None) -> None:
    mb = ShmMailbox.attach(name, nonce, **({} if spin_us is None else {"spin_s": float(spin_us) * 1e-6}))
    print("ready", flush=True)
    ring_in, ring_out = mb.in_ring, mb.out_ring
    while True:
        if not ring_in.wait(1.0):
            continue
        while (p := ring_in.pop()) is not None:
            b = decode(p)
            ring_out.write(encode(ActuatorCommand(b.t, b.step, 2.0 * b.w_rel, True)))


def hammer(name: str, nonce: str) -> None:
    mb = ShmMailbox.attach(name, nonce)
    print("ready", flush=True)
    out = mb.out_ring
    k = 0
    while True:  # each record: 400 copies of its index, so a torn one shows mixed values
        out.write(np.full(400, k, dtype=np.uint64).tobytes())
        k += 1


def create(fps: list[str]) -> None:
    fp = schema_fingerprints()
    if fps:
        fp = {"SensorBundle": int(fps[0], 16), "ActuatorCommand": int(fps[1], 16)}
    mb = ShmMailbox.create(fingerprints=fp)
    print(mb.name, mb.nonce, flush=True)
    while True:
        time.sleep(1.0)


if __name__ == "__main__":
    mode, *rest = sys.argv[1:]
    {"echo": lambda: echo(*rest), "hammer": lambda: hammer(*rest), "create": lambda: create(rest)}[mode]()
