"""The live source: the declared telemetry topics of one vehicle or all of them, over zenoh.

Zenoh's callbacks only keep the latest payload of each (vehicle, topic) with its arrival time; the
view's loop decodes just those, at its own rate. A slow view therefore drops samples and never
holds up a publisher (telemetry topics are DROP under congestion, flightstack.msg.topics). A vehicle
whose samples stop arriving for ``STALE_S`` wall seconds is shown as stale.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import zenoh

from flightstack.bus.core import KEY_PREFIX, check_name
from flightstack.bus.zenoh_bus import zenoh_config
from flightstack.msg import messages as msg
from flightstack.msg.codec import DecodeError, decode, encode
from flightstack.msg.topics import (
    ESTIMATE,
    MISSION_DOWNLOAD,
    POSE_SETPOINT,
    TA_SETPOINTS,
    TOPICS,
    TRUTH,
    VEHICLE_ODOMETRY,
    VEHICLE_OUTPUTS,
    VEHICLE_STATUS,
    WRENCH_SETPOINT,
)
from sim.view.pose import ViewSample, psi0

__all__ = ["LiveSource", "STALE_S", "sample_from"]

log = logging.getLogger("sim.view")

#: [s] wall time without a sample after which a vehicle is drawn as stale
STALE_S = 1.0

#: what the view reads (each a declared telemetry topic)
VIEW_TOPICS = (TRUTH, ESTIMATE, POSE_SETPOINT, WRENCH_SETPOINT, TA_SETPOINTS, VEHICLE_OUTPUTS,
               VEHICLE_ODOMETRY, VEHICLE_STATUS)


def sample_from(m: dict[str, Any]) -> ViewSample | None:
    """One sample from the latest decoded message of each topic (``m``: topic -> message); None when
    there is no pose yet. The truth wins over the estimate, which wins over the bridge's odometry."""
    tr, est, out, odo = m.get(TRUTH), m.get(ESTIMATE), m.get(VEHICLE_OUTPUTS), m.get(VEHICLE_ODOMETRY)
    sp, wr, ta = m.get(POSE_SETPOINT), m.get(WRENCH_SETPOINT), m.get(TA_SETPOINTS)
    nan33 = np.full((3, 3), math.nan)
    if tr is not None:
        t, x0, R0, R_ta, true_pose = tr.t, tr.x0, tr.R0, tr.R, True
        spin, u = tr.w[:, 2], tr.u_applied
    elif est is not None or odo is not None:
        src = est if est is not None else odo
        t, x0, R0, true_pose = src.t, src.x0 if est is not None else odo.x, src.R0, False
        R_ta = (np.einsum("ab,ibc->iac", R0, est.R0i) if est is not None
                else np.broadcast_to(R0, (3, 3, 3)).copy())
        spin = est.w_rel[:, 2] if est is not None else np.full(3, math.nan)
        u = nan33
    else:
        return None
    if out is not None:  # the stack's command and spin, when the bridge's view is published
        u = out.ta_u if not true_pose else u
        if not true_pose:
            spin = out.ta_spin
    s = ViewSample(t=float(t), x0=np.array(x0, float), R0=np.array(R0, float), R_ta=np.array(R_ta, float),
                   spin=np.array(spin, float), u=np.array(u, float), true_pose=true_pose)
    if sp is not None:
        s.x_d, s.R_d = np.array(sp.x, float), np.array(sp.R_d, float)
    elif out is not None:
        s.x_d, s.R_d = np.array(out.x_d, float), np.array(out.R0_d, float)
    if est is not None:
        s.x_est = np.array(est.x0, float)
    if ta is not None:
        s.q_d = np.einsum("ab,ib->ia", s.R0, ta.q_d)
    if wr is not None:
        s.psi0 = float(wr.psi0)
    elif s.R_d is not None:
        s.psi0 = psi0(s.R0, s.R_d)
    return s


class LiveSource:
    """A zenoh session that keeps the latest payload of each topic of each vehicle (module doc).

    vehicles: names, or () for every vehicle that publishes; connect / listen: zenoh endpoints."""

    def __init__(self, vehicles: Sequence[str] = (), connect: Sequence[str] = (),
                 listen: Sequence[str] = ()) -> None:
        for v in vehicles:
            check_name(v, "vehicle")
        self.vehicles = list(vehicles)
        self._lock = threading.Lock()
        self._latest: dict[tuple[str, str], tuple[bytes, float]] = {}
        self._decoded: dict[tuple[str, str], tuple[float, Any]] = {}
        self.received = 0
        self.decode_errors = 0
        self._session = zenoh.open(zenoh_config("peer", list(listen), list(connect)))
        self._subs = []
        chunks = self.vehicles or ["*"]
        for v in chunks:
            for topic in VIEW_TOPICS:
                key = f"{KEY_PREFIX}/{v}/{topic}"
                self._subs.append(self._session.declare_subscriber(key, self._on_sample))

    def _on_sample(self, sample: Any) -> None:
        # zenoh's thread: store and return (no decode, no lock held for long)
        key = str(sample.key_expr)
        parts = key.split("/", 2)
        if len(parts) < 3:
            return
        _, vehicle, topic = parts
        payload = sample.payload.to_bytes()
        with self._lock:
            self._latest[(vehicle, topic)] = (payload, time.monotonic())
            self.received += 1

    def seen(self) -> list[str]:
        """The vehicles heard from so far (the named ones first)."""
        with self._lock:
            heard = sorted({v for v, _ in self._latest})
        return list(dict.fromkeys([*self.vehicles, *heard]))

    def latest(self, vehicle: str) -> tuple[dict[str, Any], float]:
        """(topic -> latest decoded message, wall seconds since the newest arrival; inf: never)."""
        with self._lock:
            items = [(t, p, w) for (v, t), (p, w) in self._latest.items() if v == vehicle]
        out: dict[str, Any] = {}
        newest = -math.inf
        for topic, payload, wall in items:
            newest = max(newest, wall)
            cached = self._decoded.get((vehicle, topic))
            if cached is not None and cached[0] == wall:
                out[topic] = cached[1]
                continue
            try:
                m = decode(payload, TOPICS[topic].type)
            except (DecodeError, KeyError, ValueError, TypeError) as e:
                self.decode_errors += 1
                log.warning("dropped a %s sample of %s that failed to decode: %s", topic, vehicle, e)
                continue
            self._decoded[(vehicle, topic)] = (wall, m)
            out[topic] = m
        return out, time.monotonic() - newest

    def mission(self, vehicle: str, timeout: float = 2.0) -> list[msg.MissionItemRecord] | None:
        """The stack's stored mission (query ``mission/download``), None when no stack answers."""
        req = msg.MissionRequest(op=msg.MissionOp.DOWNLOAD, items=[], has_start=False, start_x=np.zeros(3),
                                 start_R=np.eye(3), landed=True, timeout_s=timeout)
        try:
            for reply in self._session.get(f"{KEY_PREFIX}/{vehicle}/{MISSION_DOWNLOAD}", payload=encode(req),
                                           timeout=timeout):
                if reply.ok is not None:
                    rep = decode(reply.ok.payload.to_bytes(), msg.MissionReply)
                    return list(rep.items) if rep.ok else None
        except (zenoh.ZError, DecodeError) as e:
            log.warning("mission download from %s failed: %s", vehicle, e)
        return None

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs.clear()
        self._session.close()

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
