"""Timestamps of one lockstep exchange on the stack's side, for the exchange's timeline
(sim.harness.timeline joins them with the plant's by exchange index).

Per answered sample: its exchange index, when the bundle reached the stack's handler (after the
transport and the decode), when the estimator's and the vectoring group's stages of the compiled
call ended, and when the output began (the command's message, its encode and the mailbox's write)
and returned. The plant may wake on the command before the output call has returned to the stack
(the stack's thread preempted after the write): the timeline's chain runs through the output's
beginning, and the call's own length is a column of its own. All on CLOCK_MONOTONIC
(``time.perf_counter``), which every process of a host shares. Off unless asked for: it costs an
append per sample.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["StackStamps", "STACK_COLUMNS"]

#: the columns of ``StackStamps.save``'s array
STACK_COLUMNS = ("step", "handler", "estimator_done", "vectoring_done", "output_begun", "output_returned")


class StackStamps:
    """The stack's side of the timeline (see module doc)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.rows: list[tuple[float, float, float, float, float, float]] = []
        self.handler = math.nan  # set by the run loop as each bundle reaches it

    def add(self, step: int, t_call: float, est_s: float, vec_s: float, out0: float, out1: float) -> None:
        """One sample: the compiled call began at ``t_call`` and its estimator and vectoring stages
        took ``est_s`` and ``vec_s`` [s] (NaN when the sample ran through Python); the output ran from
        ``out0`` to ``out1``."""
        self.rows.append((float(step), self.handler, t_call + est_s, t_call + est_s + vec_s, out0, out1))

    def save(self) -> None:
        np.save(self.path, np.array(self.rows, dtype=float).reshape(-1, len(STACK_COLUMNS)))
