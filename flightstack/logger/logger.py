"""The flight logger: chosen topics at chosen rates, parameters, info and STATUSTEXT-like messages
into one ULog file per flight (PX4's format, readable by pyulog, Flight Review, PlotJuggler).

File naming (PX4's, when it knows the time): ``LOG_DIR/YYYY-MM-DD/HH_MM_SS.ulg`` in UTC at the
moment the logger opens, e.g. ``logs/2026-12-12/16_45_03.ulg``; a second flight within the same
second gets ``16_45_03_1.ulg`` (files are created exclusively, never overwritten). ``path=`` gives
an explicit file instead (``tricopter scenario --out DIR`` writes ``DIR/flight.ulg``).

Time: every ``t`` is the stack's clock [s] (simulated time in lockstep, wall time in real time);
ULog timestamps are ``round(t * 1e6)`` [us]. The header's start timestamp is ``t0``.

Frames. Topics with PX4's names are logged in PX4's frames so PX4's tools plot them right:
local NED and body FRD, quaternions (w, x, y, z) rotating FRD to NED, converted from the stack's
ENU / RFU (the paper's frames) by :mod:`flightstack.frames`: x_ned = P x_enu, R_ned_frd = P R0 P,
omega_frd = P w0, P = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]. The tricopter's own topics (``ta_state``,
``actuator_outputs``, ``task_timing``) have no PX4 counterpart and keep the paper's frames: ^0 q
vectors in body 0 (RFU), ^i u_i and ^i omega_{i/0} in TA frame i. The file's ``frames`` info says so.

Default topics (:func:`default_topics`, rates [Hz] in :data:`DEFAULT_RATES_HZ`):

=============================== ==== ============================================================
vehicle_local_position          100  x, y, z [m] NED; vx, vy, vz [m/s] NED; ax, ay, az [m/s^2] NED;
                                     heading [rad] (yaw of FRD in NED)
vehicle_local_position_setpoint 100  x, y, z [m]; vx, vy, vz [m/s]; acceleration[3] [m/s^2] (NED);
                                     yaw [rad]
vehicle_attitude                250  q[4] (w, x, y, z) FRD -> NED
vehicle_angular_velocity        250  xyz[3] [rad/s] body FRD
vehicle_attitude_setpoint       250  q_d[4] (w, x, y, z) FRD_d -> NED
vehicle_attitude_groundtruth    100  q[4] (w, x, y, z) FRD -> NED: the plant's TRUE attitude (PX4 SITL's
                                     topic), logged only when the plant sends truth (SITL, scenarios);
                                     the stack never flies on it
vehicle_rates_setpoint          250  roll, pitch, yaw [rad/s] body FRD (desired body rate)
vehicle_thrust_setpoint         100  xyz[3] [N] body FRD (force of the pose law in the body; not
                                     normalised as PX4's is)
vehicle_torque_setpoint         100  xyz[3] [N m] body FRD (torque of the pose law; not normalised)
ta_state (multi_id 0..2 = TA 1..3) 250  q_d[3], q[3] body-0 RFU unit vectors (desired / measured
                                     propeller axis); psi: Psi_i = 1 - q . q_d; u[3] [N m] command
                                     after saturation, frame i; u_raw[3] [N m] before; w_rel[3]
                                     [rad/s] ^i omega_{i/0}, frame i; saturated bool[3]; fault uint8
actuator_outputs                250  noutputs = 9; output[16]: output[3 i + j] = ^i u_{i,j+1} [N m]
task_timing (multi_id per task)  10  per window since the last record: period_us (mean measured
                                     period), exec_us_mean, exec_us_max, jitter_us_max [us], runs;
                                     overruns (cumulative); task names in INFO_MULTIPLE
                                     ``task_timing_names``
mission_item                    ev.  one record per item of an accepted mission upload, all at the upload's
                                     time: seq, count, plan_id (MISSION_ACK's opaque id), frame (MAV_FRAME),
                                     command (MAV_CMD), param[4] (param1..4), x, y (double), z,
                                     autocontinue: the item as the vehicle stored it (MAVLink's fields)
mission_waypoint                ev.  one record per knot of a planned mission run (the scenario's
                                     waypoints; the SITL's mission start), all at the planning time:
                                     index, count, seq (item reached, -1 start / hold knot), run (counts
                                     the runs from 1), t_arrival [s] stack clock, x, y, z [m] NED, yaw,
                                     pitch, roll [rad] ZYX of FRD in NED (Appendix A.6's h): the polyline
                                     a replay draws; PoseTrajectory.from_waypoints rebuilds the path
=============================== ==== ============================================================

Parameters, as PX4 logs them: every parameter of the stack's store (flightstack.params) with the
value it flies as a PARAMETER in the definitions section, its default as a PARAMETER_DEFAULT (both
bits: system and current setup), and each change in flight as a PARAMETER in the data section,
where readers (pyulog's ``changed_parameters``) time it by the last record before it, i.e. within
one logger period (4 ms) of the change. :mod:`.feed` connects a running stack to its logger.

Info: the defaults below, then what the caller adds (scenario, clock, ...) and, once the plant
tells it, the simulation's truth as ``sim_*`` info messages (never parameters: the stack does not
fly on them; see :mod:`.feed` and :func:`.feed.sim_info_entries`).

The logger never raises into the flight loop once open: a bad call or a failed write is counted
(:attr:`FlightLogger.stats`) and reported once through :mod:`logging` (logger
``flightstack.logger``) and ``on_error``; the flight goes on. Opening raises :class:`ULogOpenError`
with a clear message (unwritable folder, full disk); :func:`open_flight_logger` turns that into a
:class:`DisabledLogger` for flights that must go on without a log.
"""

from __future__ import annotations

import datetime as _dt
import functools
import logging
import math
import os
import platform
import subprocess
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np

from flightstack import __version__
from flightstack.frames import R_ned_frd, quat_ned_frd, to_ned, yaw_ned

from .ulog import (
    DEFAULT_CURRENT_SETUP,
    DEFAULT_SYSTEM,
    Field,
    MessageFormat,
    Subscription,
    ULogError,
    ULogOpenError,
    ULogWriter,
    log_level,
)

__all__ = [
    "FieldSpec",
    "TopicSpec",
    "DEFAULT_RATES_HZ",
    "DEFAULT_TASKS",
    "LIMIT_PARAMS",
    "MISSION_TOPICS",
    "FlightLogger",
    "DisabledLogger",
    "open_flight_logger",
    "default_topics",
    "actuator_limit_params",
    "flight_log_path",
    "ulog_fields",
    "quat_ned_frd",
    "R_ned_frd",
    "to_ned",
    "yaw_ned",
]

_log = logging.getLogger("flightstack.logger")

#: a field: "name" (float scalar), (name, shape) or (name, shape, dtype); shape () / n / (3, 3);
#: dtype a ULog type ('float', 'double', 'uint32_t', 'bool', 'char', ...) or a numpy dtype
FieldSpec: TypeAlias = str | tuple
#: (fields, rate_hz) or (fields, rate_hz, instances); instances an int or a sequence of names
TopicSpec: TypeAlias = tuple

#: default logging rates [Hz] of the default topics
DEFAULT_RATES_HZ: dict[str, float] = {
    "vehicle_local_position": 100.0,
    "vehicle_local_position_setpoint": 100.0,
    "vehicle_attitude": 250.0,
    "vehicle_angular_velocity": 250.0,
    "vehicle_attitude_setpoint": 250.0,
    "vehicle_attitude_groundtruth": 100.0,
    "vehicle_rates_setpoint": 250.0,
    "vehicle_thrust_setpoint": 100.0,
    "vehicle_torque_setpoint": 100.0,
    "ta_state": 250.0,
    "actuator_outputs": 250.0,
    "task_timing": 10.0,
}

#: default instances of task_timing (rate groups of the stack)
DEFAULT_TASKS: tuple[str, ...] = ("vectoring", "pose", "estimator", "navigator", "commander", "output")

#: event topics (no rate: every call logs), in :func:`default_topics`
MISSION_TOPICS: tuple[str, ...] = ("mission_item", "mission_waypoint")

#: parameter names of the TA command limits (Eq. (46)) that ``tricopter log plot`` draws
LIMIT_PARAMS: dict[str, str] = {"u_gimbal_max": "TA_UG_MAX", "u_spin_min": "TA_US_MIN",
                                "u_spin_max": "TA_US_MAX"}

_FRAMES_INFO = ("PX4 topics: local NED [m], body FRD, q (w,x,y,z) FRD->NED; ta_state, "
                "actuator_outputs: paper frames (q vectors body-0 RFU, u and w_rel TA frame i); "
                "timestamps [us] on the stack clock")

_NUMPY_TO_ULOG = {
    ("f", 4): "float", ("f", 8): "double",
    ("i", 1): "int8_t", ("i", 2): "int16_t", ("i", 4): "int32_t", ("i", 8): "int64_t",
    ("u", 1): "uint8_t", ("u", 2): "uint16_t", ("u", 4): "uint32_t", ("u", 8): "uint64_t",
    ("b", 1): "bool",
}
_ULOG_NAMES = {"int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t", "int64_t",
               "uint64_t", "float", "double", "bool", "char"}
_NAN3 = (math.nan, math.nan, math.nan)
_NAN33 = (_NAN3, _NAN3, _NAN3)
_FALSE33 = ((False, False, False),) * 3
_ZERO7 = (0.0,) * 7


def _ulog_type(dtype: Any) -> str:
    if isinstance(dtype, str) and dtype in _ULOG_NAMES:
        return dtype  # 'float' is ULog's float32 here, not numpy's float64
    dt = np.dtype(dtype)
    try:
        return _NUMPY_TO_ULOG[(dt.kind, dt.itemsize)]
    except KeyError:
        raise ULogError(f"no ULog type for numpy dtype {dt}") from None


def ulog_fields(spec: Sequence[FieldSpec]) -> list[Field]:
    """ULog fields of a field spec: ``"x"`` -> float x; ``("q", 4)`` -> float[4] q; ``("R", (3, 3))``
    -> float[9] R (row-major); ``("n", (), "uint32_t")`` -> uint32_t n; ``("y", 3, np.float64)`` ->
    double[3] y. Shapes are numpy shapes; () is a scalar."""
    out = []
    for s in spec:
        if isinstance(s, str):
            name, shape, dtype = s, (), "float"
        else:
            name = s[0]
            shape = s[1] if len(s) > 1 else ()
            dtype = s[2] if len(s) > 2 else "float"
        shp = (shape,) if isinstance(shape, int) else tuple(shape)
        count = int(np.prod(shp)) if shp else 0
        if shp and count == 0:
            raise ULogError(f"field {name!r}: empty shape {shp}")
        out.append(Field(_ulog_type(dtype), str(name), count))
    return out


def default_topics(rates: Mapping[str, float] | None = None,
                   tasks: Sequence[str] = DEFAULT_TASKS) -> dict[str, TopicSpec]:
    """The default topic set of this vehicle (see the module docstring), rates [Hz] from
    :data:`DEFAULT_RATES_HZ` overridden by ``rates``; ``tasks`` names the task_timing instances."""
    r = dict(DEFAULT_RATES_HZ)
    if rates:
        unknown = set(rates) - set(r)
        if unknown:
            raise ULogError(f"unknown default topics {sorted(unknown)}")
        r.update(rates)
    v3 = ("x", "y", "z")
    return {
        "vehicle_local_position": (
            [*v3, "vx", "vy", "vz", "ax", "ay", "az", "heading"], r["vehicle_local_position"]),
        "vehicle_local_position_setpoint": (
            [*v3, "vx", "vy", "vz", ("acceleration", 3), "yaw"], r["vehicle_local_position_setpoint"]),
        "vehicle_attitude": ([("q", 4)], r["vehicle_attitude"]),
        "vehicle_angular_velocity": ([("xyz", 3)], r["vehicle_angular_velocity"]),
        "vehicle_attitude_setpoint": ([("q_d", 4)], r["vehicle_attitude_setpoint"]),
        "vehicle_attitude_groundtruth": ([("q", 4)], r["vehicle_attitude_groundtruth"]),
        "vehicle_rates_setpoint": (["roll", "pitch", "yaw"], r["vehicle_rates_setpoint"]),
        "vehicle_thrust_setpoint": ([("xyz", 3)], r["vehicle_thrust_setpoint"]),
        "vehicle_torque_setpoint": ([("xyz", 3)], r["vehicle_torque_setpoint"]),
        "ta_state": ([("q_d", 3), ("q", 3), "psi", ("u", 3), ("u_raw", 3), ("w_rel", 3),
                      ("saturated", 3, "bool"), ("fault", (), "uint8_t")], r["ta_state"],
                     ("TA1", "TA2", "TA3")),
        "actuator_outputs": ([("noutputs", (), "uint32_t"), ("output", 16)], r["actuator_outputs"]),
        "task_timing": (["period_us", "exec_us_mean", "exec_us_max", "jitter_us_max",
                         ("runs", (), "uint32_t"), ("overruns", (), "uint32_t")], r["task_timing"],
                        tuple(tasks)),
        "mission_item": ([("seq", (), "uint16_t"), ("count", (), "uint16_t"), ("plan_id", (), "uint32_t"),
                          ("frame", (), "uint8_t"), ("command", (), "uint16_t"), ("param", 4),
                          ("x", (), "double"), ("y", (), "double"), "z", ("autocontinue", (), "uint8_t")],
                         None),
        "mission_waypoint": ([("index", (), "uint16_t"), ("count", (), "uint16_t"), ("seq", (), "int32_t"),
                              ("run", (), "uint16_t"), ("t_arrival", (), "double"), *v3, "yaw", "pitch",
                              "roll"], None),
    }


def actuator_limit_params(u_gimbal_max: float = 0.8, u_spin_min: float = 0.0,
                          u_spin_max: float = 0.3) -> dict[str, float]:
    """Parameters of the TA command limits [N m] (Eq. (46)), named as :data:`LIMIT_PARAMS`;
    pass ``**dataclasses.asdict(ActuatorLimits())`` to log the stack's own."""
    return {LIMIT_PARAMS["u_gimbal_max"]: float(u_gimbal_max), LIMIT_PARAMS["u_spin_min"]: float(u_spin_min),
            LIMIT_PARAMS["u_spin_max"]: float(u_spin_max)}


def flight_log_path(log_dir: str | os.PathLike, utc: _dt.datetime, suffix: int = 0) -> Path:
    """``log_dir/YYYY-MM-DD/HH_MM_SS.ulg`` (UTC), ``..._N.ulg`` for ``suffix`` N > 0."""
    utc = utc.astimezone(_dt.UTC) if utc.tzinfo else utc
    stem = utc.strftime("%H_%M_%S") + (f"_{suffix}" if suffix else "")
    return Path(log_dir) / utc.strftime("%Y-%m-%d") / f"{stem}.ulg"


@functools.cache
def _git_version() -> str | None:
    """Short git hash of the source tree, or None (no git, not a checkout)."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=2.0, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _release_word(version: str) -> int:
    """PX4's ver_sw_release 0xAABBCCTT of 'A.B.C' (TT = 0: development)."""
    parts = [int(p) if p.isdigit() else 0 for p in version.split(".")[:3]] + [0, 0, 0]
    return ((parts[0] & 0xFF) << 24) | ((parts[1] & 0xFF) << 16) | ((parts[2] & 0xFF) << 8)


def _default_info(utc: _dt.datetime) -> dict[str, Any]:
    return {
        "sys_name": "holonomic-tricopter",
        "ver_sw": _git_version() or __version__,
        "ver_sw_release": _release_word(__version__),
        "ver_hw": "SITL",
        "sys_os_name": platform.system(),
        "sys_os_ver": platform.release(),
        "sys_toolchain": platform.python_implementation(),
        "sys_toolchain_ver": platform.python_version(),
        "sys_mcu": platform.machine() or "unknown",
        "time_ref_utc": 0,
        "start_time_utc": utc.strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
        "frames": _FRAMES_INFO,
    }


class _Topic:
    """One declared topic: its format, rate and, per instance, the next due time [us]."""

    __slots__ = ("name", "fmt", "rate_hz", "interval_us", "kinds", "n_fields", "simple", "subs",
                 "next_us", "instance_names")

    def __init__(self, name: str, fmt: MessageFormat, rate_hz: float | None,
                 instance_names: tuple[str, ...]) -> None:
        self.name = name
        self.fmt = fmt
        self.rate_hz = rate_hz
        if rate_hz is None or rate_hz <= 0:
            self.interval_us = 1  # every call with a later timestamp
        else:
            self.interval_us = max(1, int(round(1e6 / rate_hz)))
        # 0 scalar, 1 array (flattened row-major), 2 char string
        self.kinds = tuple(2 if f.type == "char" else (1 if f.count else 0) for f in fmt.fields)
        self.n_fields = len(fmt.fields)
        self.simple = not any(self.kinds)
        self.subs: list[Subscription] = []
        self.next_us: list[int] = []
        self.instance_names = instance_names


def _parse_topic(name: str, spec: TopicSpec) -> tuple[list[Field], float | None, tuple[str, ...]]:
    if not isinstance(spec, tuple | list) or len(spec) not in (2, 3):
        raise ULogError(f"topic {name!r}: spec is (fields, rate_hz) or (fields, rate_hz, instances)")
    fields = ulog_fields(spec[0])
    if any(f.name.startswith("_padding") for f in fields):
        raise ULogError(f"topic {name!r}: padding fields are not needed (records are packed)")
    rate = None if spec[1] is None else float(spec[1])
    inst = spec[2] if len(spec) == 3 else 1
    names = tuple(f"{name}_{k}" for k in range(int(inst))) if isinstance(inst, int) else tuple(map(str, inst))
    if not 1 <= len(names) <= 256:
        raise ULogError(f"topic {name!r}: 1..256 instances")
    return fields, rate, names


class FlightLogger:
    """One flight's ULog file.

    log_dir: folder of the flight logs (created); the file is ``log_dir/YYYY-MM-DD/HH_MM_SS.ulg``
    (UTC) unless ``path`` names it. topics: name -> (fields, rate_hz[, instances]) (default
    :func:`default_topics`); fields as :func:`ulog_fields` takes them; rate_hz None logs every call.
    params: name -> int (int32) or float (float32). param_defaults: name -> default, written as
    PARAMETER_DEFAULT (system and current setup). info: key -> value, over the defaults
    (sys_name, ver_sw, ver_sw_release, ver_hw, sys_os_*, sys_toolchain*, sys_mcu, time_ref_utc,
    start_time_utc, frames). t0: stack time at open [s] (header timestamp). utc: wall time naming
    the file (default now). threaded: write from a background thread (default) or inline.
    min_free_bytes: free space required at open [B]. on_error: called with a text when writing
    fails or recovers. Other keywords go to :class:`ULogWriter` (chunk_bytes,
    max_backlog_bytes, sync_interval_us, retry_interval_s).

    Raises :class:`ULogOpenError` (folder or file cannot be created, disk full) or
    :class:`ULogError` (a spec the format cannot express). Once open nothing raises.
    """

    def __init__(
        self,
        log_dir: str | os.PathLike = "logs",
        topics: Mapping[str, TopicSpec] | None = None,
        params: Mapping[str, int | float] | None = None,
        info: Mapping[str, Any] | None = None,
        *,
        path: str | os.PathLike | None = None,
        t0: float = 0.0,
        utc: _dt.datetime | None = None,
        threaded: bool = True,
        min_free_bytes: int = 1 << 20,
        on_error: Callable[[str], None] | None = None,
        param_defaults: Mapping[str, int | float] | None = None,
        **writer_options: Any,
    ) -> None:
        utc = utc or _dt.datetime.now(_dt.UTC)
        topics = default_topics() if topics is None else topics
        parsed = {name: _parse_topic(name, spec) for name, spec in topics.items()}
        self.errors = 0
        self._error_topics: set[str] = set()
        self._closed = False
        self._writer = self._create(log_dir, path, utc, t0, threaded, min_free_bytes, on_error,
                                    writer_options)
        self.path: Path = self._writer.path
        try:
            self._topics = self._define(parsed, params or {}, {**_default_info(utc), **(info or {})},
                                        param_defaults or {})
        except BaseException:
            self._writer.close()
            try:
                self.path.unlink()
            except OSError:
                pass
            raise
        self._timing: dict[int, list[float]] = {}
        self._task_index = {n: k for k, n in enumerate(self._topics["task_timing"].instance_names)} \
            if "task_timing" in self._topics else {}

    @staticmethod
    def _create(log_dir, path, utc, t0, threaded, min_free, on_error, options) -> ULogWriter:
        start_us = int(round(t0 * 1e6))
        kw = dict(threaded=threaded, min_free_bytes=min_free, on_error=on_error, **options)
        if path is not None:
            p = Path(path)
            try:
                p.parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise ULogOpenError(e.errno, f"cannot create log folder {p.parent}: {e.strerror}",
                                    str(p.parent)) from e
            return ULogWriter(p, start_us, **kw)
        for suffix in range(1000):
            p = flight_log_path(log_dir, utc, suffix)
            try:
                p.parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise ULogOpenError(e.errno, f"cannot create log folder {p.parent}: {e.strerror}",
                                    str(p.parent)) from e
            try:
                return ULogWriter(p, start_us, exclusive=True, **kw)
            except ULogOpenError as e:
                if isinstance(e.__cause__, FileExistsError):
                    continue
                raise
        raise ULogOpenError(17, f"cannot find a free log file name in {p.parent}", str(p.parent))

    def _define(self, parsed, params, info, defaults) -> dict[str, _Topic]:
        w = self._writer
        topics: dict[str, _Topic] = {}
        for name, (fields, rate, inst) in parsed.items():
            topics[name] = _Topic(name, w.add_format(name, fields), rate, inst)
        for key, value in info.items():
            w.add_info(key, value)
        for name, tp in topics.items():
            if len(tp.instance_names) > 1 or name == "task_timing":
                for n in tp.instance_names:
                    w.add_info_multiple(f"{name}_names", n)
        for key, value in params.items():
            w.add_parameter(key, value)
        for key, value in defaults.items():
            w.add_parameter_default(key, value, DEFAULT_SYSTEM | DEFAULT_CURRENT_SETUP)
        for tp in topics.values():
            for k in range(len(tp.instance_names)):
                tp.subs.append(w.add_logged(tp.name, k))  # the first writes the definitions
                tp.next_us.append(-1)
        return topics

    # ------------------------------------------------------------------------------ generic API
    def _fail(self, topic: str, e: BaseException) -> bool:
        self.errors += 1
        if topic not in self._error_topics:
            self._error_topics.add(topic)
            _log.error("flight log: cannot log %s (%s: %s); counted, the flight goes on", topic,
                       type(e).__name__, e)
        return False

    def due(self, topic: str, t: float, instance: int = 0) -> bool:
        """True if a record of ``topic`` at stack time ``t`` [s] would be logged now (lets a caller
        skip computing values that would be dropped by the rate limit)."""
        tp = self._topics.get(topic)
        return tp is not None and not self._closed and int(t * 1e6 + 0.5) >= tp.next_us[instance]

    def log(self, topic: str, t: float, *values: Any, instance: int = 0) -> bool:
        """Log one record of ``topic`` (instance ``instance``) at stack time ``t`` [s], rate-limited.

        ``values`` are the topic's fields in declared order, without the timestamp: scalars, numpy
        arrays (any shape with the field's element count, flattened row-major) or sequences, str
        for char fields. Returns True if written; False if not due (rate limit: at most one record
        per 1/rate_hz, on a fixed grid, so a caller at an integer multiple of the rate gets exactly
        the rate), dropped, or the call was bad (counted in ``errors``). Never raises.
        """
        try:
            tp = self._topics[topic]
            ts = int(t * 1e6 + 0.5)
            nxt = tp.next_us[instance]
            if ts < nxt or self._closed:
                return False
            if len(values) != tp.n_fields:
                raise ULogError(f"{topic} takes {tp.n_fields} values, got {len(values)}")
            if tp.simple:
                flat: Sequence = values
            else:
                flat = []
                for v, kind in zip(values, tp.kinds):  # noqa: B905 - lengths checked above
                    if kind == 0:
                        flat.append(v)
                    elif kind == 1:
                        flat += (v if type(v) is np.ndarray else np.asarray(v)).ravel().tolist()
                    else:
                        flat.append(v.encode() if isinstance(v, str) else bytes(v))
            nxt += tp.interval_us
            tp.next_us[instance] = nxt if nxt > ts else ts + tp.interval_us
            return self._writer.write_data(tp.subs[instance], ts, flat)
        except Exception as e:  # noqa: BLE001 - never into the flight loop
            return self._fail(topic, e)

    def message(self, level: int | str, text: str, t: float | None = None, tag: int | None = None) -> bool:
        """A STATUSTEXT-like log message: ``level`` 0 (emergency) .. 7 (debug) or a name ('err',
        'warning', 'info', ...); MAVLink's MAV_SEVERITY uses the same numbers. ``t`` [s] stack time
        (default: the latest logged time); ``tag`` (uint16) writes a LOGGING_TAGGED message."""
        try:
            ts = None if t is None else int(t * 1e6 + 0.5)
            return self._writer.write_message(log_level(level), str(text), ts, tag)
        except Exception as e:  # noqa: BLE001
            return self._fail("message", e)

    def param(self, name: str, value: int | float) -> bool:
        """Record a changed parameter value (int -> int32, float -> float32) at the latest log time."""
        try:
            self._writer.add_parameter(name, value)
            return True
        except Exception as e:  # noqa: BLE001
            return self._fail("param", e)

    def info(self, key: str, value: Any) -> bool:
        """An INFO message now (``key`` or 'type key', e.g. 'uint64_t sim_seed'); False if the key
        was written before (an info key occurs once in a ULog) or the log is closed."""
        try:
            if self._closed or key.split()[-1] in self._writer._info_keys:
                return False
            self._writer.add_info(key, value)
            return True
        except Exception as e:  # noqa: BLE001
            return self._fail("info", e)

    def _event(self, topic: str, t: float, rows: Sequence[Sequence]) -> bool:
        """Records of an event topic, all at stack time ``t`` [s] (not rate-limited)."""
        tp = self._topics.get(topic)
        if tp is None or self._closed:
            return False
        ts = max(int(t * 1e6 + 0.5), tp.next_us[0], self._writer.start_timestamp_us)
        tp.next_us[0] = ts
        ok = True
        for row in rows:
            ok = self._writer.write_data(tp.subs[0], ts, row) and ok
        return ok

    def log_mission_items(self, t: float, items: Sequence[Any], plan_id: int = 0) -> bool:
        """mission_item: the items of an accepted upload (MissionItem-like: seq, frame, command,
        param1..4, x, y, z, autocontinue), at stack time ``t`` [s]."""
        try:
            n = len(items)
            return self._event("mission_item", t, [
                (int(it.seq), n, int(plan_id) & 0xFFFFFFFF, int(it.frame), int(it.command),
                 float(it.param1), float(it.param2), float(it.param3), float(it.param4),
                 float(it.x), float(it.y), float(it.z), int(bool(it.autocontinue))) for it in items])
        except Exception as e:  # noqa: BLE001
            return self._fail("mission_item", e)

    def log_mission_waypoints(self, t: float, waypoints: Sequence[Any], seqs: Sequence[int] | None = None,
                              run: int = 1) -> bool:
        """mission_waypoint: the knots of a planned run (PoseWaypoint-like: t [s], x (3,) ENU [m],
        h (3,) [yaw, pitch, roll] deg, ZYX of FRD in NED), logged NED and in radians at stack time
        ``t`` [s]; ``seqs`` the item each knot reaches (-1: none)."""
        try:
            n = len(waypoints)
            rows = []
            for k, wp in enumerate(waypoints):
                h = np.radians(np.asarray(wp.h, dtype=float)).tolist()
                rows.append((k, n, -1 if seqs is None else int(seqs[k]), int(run), float(wp.t),
                             *to_ned(np.asarray(wp.x, dtype=float)), *h))
            return self._event("mission_waypoint", t, rows)
        except Exception as e:  # noqa: BLE001
            return self._fail("mission_waypoint", e)

    def flush(self) -> bool:
        """Hand everything buffered to the file now (waits a little when threaded)."""
        try:
            return self._writer.flush()
        except Exception as e:  # noqa: BLE001
            return self._fail("flush", e)

    def close(self) -> dict[str, Any]:
        """Flush and close the file; returns :attr:`stats`. Idempotent, never raises."""
        if not self._closed:
            self._closed = True
            try:
                self._writer.close()
            except Exception as e:  # noqa: BLE001
                self._fail("close", e)
        return self.stats

    @property
    def stats(self) -> dict[str, Any]:
        """Writer counters (bytes_written, records_written, records_dropped, dropouts, write_errors,
        last_error, bytes_discarded, backlog_bytes, ...) and ``log_errors`` (bad calls)."""
        s = dict(vars(self._writer.stats))
        s["backlog_bytes"] = self._writer.backlog_bytes
        s["log_errors"] = self.errors
        s["ok"] = self._writer.stats.ok and not self.errors
        return s

    @property
    def topics(self) -> dict[str, tuple[str, ...]]:
        """Declared topics -> their field names (without the timestamp), in value order."""
        return {n: tuple(f.name for f in tp.fmt.fields) for n, tp in self._topics.items()}

    @property
    def writer(self) -> ULogWriter:
        return self._writer

    def __enter__(self) -> FlightLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------- the vehicle's default topics
    def _due(self, name: str, t: float, instance: int = 0) -> tuple[_Topic | None, int]:
        """(topic, timestamp [us]) if ``name`` is declared and due at ``t`` [s], else (None, 0)."""
        tp = self._topics.get(name)
        if tp is None or self._closed:
            return None, 0
        ts = int(t * 1e6 + 0.5)
        return (tp, ts) if ts >= tp.next_us[instance] else (None, 0)

    def _put(self, tp: _Topic, ts: int, flat: Sequence, instance: int = 0) -> bool:
        """Write already flattened values of a due topic and advance its rate grid."""
        nxt = tp.next_us[instance] + tp.interval_us
        tp.next_us[instance] = nxt if nxt > ts else ts + tp.interval_us
        return self._writer.write_data(tp.subs[instance], ts, flat)

    def log_local_position(self, t: float, x0: np.ndarray, v0: np.ndarray, a0: np.ndarray | None = None,
                           R0: np.ndarray | None = None) -> bool:
        """vehicle_local_position from the stack's x0 [m], v0 [m/s], a0 [m/s^2] (inertial ENU) and
        R0 = ^I R_0 (for the heading); logged NED, heading = yaw of FRD in NED [rad]; NaN for what
        is not given."""
        try:
            tp, ts = self._due("vehicle_local_position", t)
            if tp is None:
                return False
            a = _NAN3 if a0 is None else to_ned(a0)
            yaw = math.nan if R0 is None else yaw_ned(R0)
            return self._put(tp, ts, (*to_ned(x0), *to_ned(v0), *a, yaw))
        except Exception as e:  # noqa: BLE001 - never into the flight loop
            return self._fail("vehicle_local_position", e)

    def log_attitude(self, t: float, R0: np.ndarray, w0: np.ndarray | None = None) -> bool:
        """vehicle_attitude q (w, x, y, z; FRD -> NED) from R0 = ^I R_0, and vehicle_angular_velocity
        [rad/s] (FRD) from w0 = ^0 omega_0 (RFU) when given."""
        try:
            ok = False
            tp, ts = self._due("vehicle_attitude", t)
            if tp is not None:
                ok = self._put(tp, ts, quat_ned_frd(R0))
            if w0 is not None:
                tp, ts = self._due("vehicle_angular_velocity", t)
                if tp is not None:
                    ok = self._put(tp, ts, to_ned(w0)) or ok
            return ok
        except Exception as e:  # noqa: BLE001
            return self._fail("vehicle_attitude", e)

    def log_groundtruth(self, t: float, R0: np.ndarray) -> bool:
        """vehicle_attitude_groundtruth q (w, x, y, z; FRD -> NED) from the plant's true R0 = ^I R_0
        (the flight's true attitude error against vehicle_attitude_setpoint, for tests and reviews)."""
        try:
            tp, ts = self._due("vehicle_attitude_groundtruth", t)
            return False if tp is None else self._put(tp, ts, quat_ned_frd(R0))
        except Exception as e:  # noqa: BLE001
            return self._fail("vehicle_attitude_groundtruth", e)

    def log_setpoint(self, t: float, x: np.ndarray, v: np.ndarray | None = None, a: np.ndarray | None = None,
                     R_d: np.ndarray | None = None, w_d: np.ndarray | None = None) -> bool:
        """A full-pose setpoint (the stack's Setpoint: x [m], v [m/s], a [m/s^2] inertial ENU;
        R_d = ^I R_0d; w_d [rad/s] body-0-desired RFU) as vehicle_local_position_setpoint (NED, yaw
        of R_d), vehicle_attitude_setpoint (q_d, FRD_d -> NED) and vehicle_rates_setpoint (FRD)."""
        try:
            ok = False
            tp, ts = self._due("vehicle_local_position_setpoint", t)
            if tp is not None:
                vs = _NAN3 if v is None else to_ned(v)
                acc = _NAN3 if a is None else to_ned(a)
                yaw = math.nan if R_d is None else yaw_ned(R_d)
                ok = self._put(tp, ts, (*to_ned(x), *vs, *acc, yaw))
            if R_d is not None:
                tp, ts = self._due("vehicle_attitude_setpoint", t)
                if tp is not None:
                    ok = self._put(tp, ts, quat_ned_frd(R_d)) or ok
            if w_d is not None:
                tp, ts = self._due("vehicle_rates_setpoint", t)
                if tp is not None:
                    ok = self._put(tp, ts, to_ned(w_d)) or ok
            return ok
        except Exception as e:  # noqa: BLE001
            return self._fail("setpoint", e)

    def log_wrench(self, t: float, f0: np.ndarray, n0: np.ndarray, R0: np.ndarray) -> bool:
        """vehicle_thrust_setpoint [N] and vehicle_torque_setpoint [N m] (body FRD) from the pose
        law's output as flightstack.msg's WrenchSetpoint has it: force f0 inertial (ENU), torque n0
        in body 0 (RFU); R0 = ^I R_0 turns the force into body 0 (R0^T f0) first."""
        try:
            ok = False
            tp, ts = self._due("vehicle_thrust_setpoint", t)
            if tp is not None:
                m, f = R0.tolist(), f0.tolist()
                fb = [m[0][j] * f[0] + m[1][j] * f[1] + m[2][j] * f[2] for j in range(3)]
                ok = self._put(tp, ts, to_ned(fb))
            tp, ts = self._due("vehicle_torque_setpoint", t)
            if tp is not None:
                ok = self._put(tp, ts, to_ned(n0)) or ok
            return ok
        except Exception as e:  # noqa: BLE001
            return self._fail("wrench", e)

    def log_ta_states(self, t: float, q_d: np.ndarray, psi: np.ndarray, u: np.ndarray, *,
                      q: np.ndarray | None = None, u_raw: np.ndarray | None = None,
                      w_rel: np.ndarray | None = None, saturated: np.ndarray | None = None,
                      faults: np.ndarray | None = None) -> bool:
        """ta_state of the three TAs (multi_id i = TA i+1), paper frames: q_d, q (3, 3) rows ^0 q_i
        (body 0 RFU); psi (3,) Psi_i; u, u_raw (3, 3) rows ^i u_i [N m] (frame i); w_rel (3, 3)
        rows ^i omega_{i/0} [rad/s]; saturated (3, 3) bool; faults (3,) int. Missing -> NaN / 0."""
        try:
            tp, ts = self._due("ta_state", t)
            if tp is None:
                return False
            qd_l, psi_l, u_l = q_d.tolist(), psi.tolist(), u.tolist()
            q_l = _NAN33 if q is None else q.tolist()
            ur_l = _NAN33 if u_raw is None else u_raw.tolist()
            wr_l = _NAN33 if w_rel is None else w_rel.tolist()
            s_l = _FALSE33 if saturated is None else saturated.tolist()
            f_l = (0, 0, 0) if faults is None else faults.tolist()
            ok = True
            for i in range(3):
                if ts >= tp.next_us[i]:
                    ok = self._put(tp, ts, (*qd_l[i], *q_l[i], psi_l[i], *u_l[i], *ur_l[i], *wr_l[i],
                                            *s_l[i], f_l[i]), i) and ok
            return ok
        except Exception as e:  # noqa: BLE001
            return self._fail("ta_state", e)

    def log_actuator_outputs(self, t: float, u: np.ndarray) -> bool:
        """actuator_outputs: noutputs = 9, output[3 i + j] = ^i u_{i,j+1} [N m] (u (3, 3), frame i),
        output[9:16] = 0."""
        try:
            tp, ts = self._due("actuator_outputs", t)
            if tp is None:
                return False
            return self._put(tp, ts, (9, *u.ravel().tolist(), *_ZERO7))
        except Exception as e:  # noqa: BLE001
            return self._fail("actuator_outputs", e)

    def log_task_timing(self, t: float, task: int | str, exec_s: float, jitter_s: float = 0.0,
                        overrun: bool = False) -> bool:
        """Account one run of ``task`` (index or name) at stack time ``t`` [s] that took ``exec_s``
        [s] and started ``jitter_s`` [s] off its schedule; call it every run. A task_timing record
        of the window since the last one (mean period, mean / max execution time, max |jitter|
        [us], run count, cumulative overruns) is written at the topic's rate."""
        try:
            k = task if isinstance(task, int) else self._task_index[task]
            acc = self._timing.get(k)
            if acc is None:
                # [t_ref, intervals, runs, exec_sum, exec_max, jitter_max, overruns]: the window
                # starts at the run t_ref (the first run, or the last run of the previous window)
                acc = self._timing[k] = [t, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            acc[1] += 1
            acc[2] += 1
            acc[3] += exec_s
            if exec_s > acc[4]:
                acc[4] = exec_s
            j = abs(jitter_s)
            if j > acc[5]:
                acc[5] = j
            if overrun:
                acc[6] += 1
            tp, ts = self._due("task_timing", t, k)
            if tp is None:
                return False
            period = (t - acc[0]) / acc[1] * 1e6 if acc[1] > 0 else math.nan
            ok = self._put(tp, ts, (period, acc[3] / acc[2] * 1e6, acc[4] * 1e6, acc[5] * 1e6,
                                    int(acc[2]), int(acc[6])), k)
            acc[0], acc[1], acc[2], acc[3], acc[4], acc[5] = t, 0.0, 0.0, 0.0, 0.0, 0.0
            return ok
        except Exception as e:  # noqa: BLE001
            return self._fail("task_timing", e)


    def log_task_timing_many(self, t: np.ndarray, task: int | str, exec_s: np.ndarray) -> bool:
        """``log_task_timing`` for n runs of ``task`` at times t (n,) [s] that took exec_s (n,) [s],
        with no jitter and no overrun (the 2 kHz call's stages, drained in a batch): the same records
        as n calls, in one pass over the arrays between two due records. True if a record was
        written."""
        try:
            k = task if isinstance(task, int) else self._task_index[task]
            n = len(t)
            if n == 0:
                return False
            acc = self._timing.get(k)
            if acc is None:
                acc = self._timing[k] = [float(t[0]), -1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            tp = self._topics.get("task_timing")
            ts_all = (np.asarray(t, dtype=float) * 1e6 + 0.5).astype(np.int64)  # as int(t * 1e6 + 0.5)
            ex = np.asarray(exec_s, dtype=float)
            wrote, i = False, 0
            while i < n:
                due = np.flatnonzero(ts_all[i:] >= tp.next_us[k]) if tp is not None and not self._closed \
                    else np.empty(0, dtype=np.int64)
                j = n if due.size == 0 else i + int(due[0]) + 1  # runs i..j-1; the last one is due
                seg = ex[i:j].tolist()
                acc[1] += j - i
                acc[2] += j - i
                s = acc[3]
                for x in seg:  # summed in order, as one call a run does
                    s += x
                acc[3] = s
                m = max(seg)
                if m > acc[4]:
                    acc[4] = m
                if due.size:
                    tj, ts = float(t[j - 1]), int(ts_all[j - 1])
                    period = (tj - acc[0]) / acc[1] * 1e6 if acc[1] > 0 else math.nan
                    wrote = self._put(tp, ts, (period, acc[3] / acc[2] * 1e6, acc[4] * 1e6, acc[5] * 1e6,
                                               int(acc[2]), int(acc[6])), k) or wrote
                    acc[0], acc[1], acc[2], acc[3], acc[4], acc[5] = tj, 0.0, 0.0, 0.0, 0.0, 0.0
                i = j
            return wrote
        except Exception as e:  # noqa: BLE001
            return self._fail("task_timing", e)


class DisabledLogger:
    """Stands in for a FlightLogger that could not open: every call is a no-op returning False;
    ``error`` says why, ``path`` is None."""

    path = None
    writer = None

    def __init__(self, error: str) -> None:
        self.error = error
        self.errors = 0

    def _noop(self, *args: Any, **kwargs: Any) -> bool:
        return False

    @property
    def topics(self) -> dict[str, tuple[str, ...]]:
        return {}

    due = log = message = param = info = flush = log_mission_items = log_mission_waypoints = _noop
    log_local_position = log_attitude = log_setpoint = log_wrench = _noop
    log_ta_states = log_actuator_outputs = log_task_timing = log_task_timing_many = _noop

    def close(self) -> dict[str, Any]:
        return {"ok": False, "disabled": True, "error": self.error}

    @property
    def stats(self) -> dict[str, Any]:
        return self.close()

    def __enter__(self) -> DisabledLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def open_flight_logger(log_dir: str | os.PathLike = "logs", topics: Mapping[str, TopicSpec] | None = None,
                       params: Mapping[str, int | float] | None = None, info: Mapping[str, Any] | None = None,
                       **kwargs: Any) -> FlightLogger | DisabledLogger:
    """A FlightLogger, or, when the log cannot be opened (unwritable folder, full disk), a
    DisabledLogger after reporting the reason through :mod:`logging`: the flight goes on unlogged.
    Spec errors (:class:`ULogError`) still raise: they are bugs, not conditions of the day."""
    try:
        return FlightLogger(log_dir, topics, params, info, **kwargs)
    except ULogOpenError as e:
        text = f"flight log disabled: {e.strerror or e}"
        _log.error("%s", text)
        return DisabledLogger(text)
