"""``tricopter log info FILE`` and ``tricopter log plot FILE [--out DIR]``: look into a flight's
ULog file with pyulog (PX4's reader), as ``ulog_info`` does, and plot it.

The plots take the flight logger's default topics (flightstack.logger.default_topics): PX4-named
topics in local NED / body FRD, ``ta_state`` and ``actuator_outputs`` in the paper's frames. A plot
whose topics are not in the file is skipped.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["log_info", "log_plot", "mission_waypoints", "main"]

_TA_LABELS = ("TA 1", "TA 2", "TA 3")


def _open(path: str | Path):
    from pyulog import ULog

    return ULog(str(path))


def _fields_summary(d) -> str:
    """'x float, q[4] float, ...' from pyulog's flattened field list (arrays regrouped)."""
    out: list[tuple[str, int, str]] = []
    for f in d.field_data:
        name = f.field_name
        if name == "timestamp":
            continue
        base, _, idx = name.partition("[")
        if idx and out and out[-1][0] == base and "." not in base:
            out[-1] = (base, out[-1][1] + 1, f.type_str)
        else:
            out.append((base, 1 if idx else 0, f.type_str))
    return ", ".join(f"{n}[{c}] {t}" if c else f"{n} {t}" for n, c, t in out)


def _pval(v: object) -> str:
    """A parameter value: float32 ones with the 7 digits they hold (0.8, not 0.800000011920929)."""
    return f"{v:.7g}" if isinstance(v, float) else str(v)


def log_info(path: str | Path) -> str:
    """What pyulog's ``ulog_info`` prints (start, duration, dropouts, info, topics with counts),
    then per topic instance its rate [Hz] and fields, the parameters, and the logged messages."""
    from pyulog.info import show_info

    ulog = _open(path)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        show_info(ulog, verbose=False)
    lines = [f"File: {path} ({Path(path).stat().st_size} bytes)", buf.getvalue().rstrip(), ""]
    t0 = ulog.start_timestamp
    lines.append("Topics: name (multi id): records, rate [Hz], time span [s]; fields")
    for d in sorted(ulog.data_list, key=lambda d: (d.name, d.multi_id)):
        ts = d.data["timestamp"].astype(np.int64)
        n = len(ts)
        rate = (n - 1) / ((ts[-1] - ts[0]) * 1e-6) if n > 1 and ts[-1] > ts[0] else float("nan")
        lines.append(f" {d.name} ({d.multi_id}): {n} records, {rate:.1f} Hz, "
                     f"{(ts[0] - t0) * 1e-6:.3f}..{(ts[-1] - t0) * 1e-6:.3f} s")
        lines.append(f"   {_fields_summary(d)}")
    lines.append("")
    params = ulog.initial_parameters
    lines.append(f"Parameters ({len(params)}):")
    lines += [f" {k} = {_pval(params[k])}" for k in sorted(params)]
    if ulog.changed_parameters:
        lines.append("Changed parameters:")
        lines += [f" {(t - t0) * 1e-6:10.3f} s  {k} = {_pval(v)}" for t, k, v in ulog.changed_parameters]
    for bit, name in ((0, "system"), (1, "current setup")):
        defaults = ulog.get_default_parameters(bit)
        if defaults:
            differ = [k for k in sorted(defaults) if k in params and params[k] != defaults[k]]
            lines.append(f"Default parameters ({name}): {len(defaults)}; the start differs in {len(differ)}"
                         + (": " + ", ".join(f"{k} = {_pval(params[k])} (default {_pval(defaults[k])})"
                                             for k in differ) if differ else ""))
    lines.append("")
    lines += _mission_lines(ulog, t0)
    msgs = [(m.timestamp, m.log_level_str(), None, m.message) for m in ulog.logged_messages]
    for tag, tagged in ulog.logged_messages_tagged.items():
        msgs += [(m.timestamp, m.log_level_str(), tag, m.message) for m in tagged]
    msgs.sort(key=lambda m: m[0])
    lines.append(f"Logged messages ({len(msgs)}):")
    for ts, level, tag, text in msgs:
        tag_s = f" [tag {tag}]" if tag is not None else ""
        lines.append(f" {(ts - t0) * 1e-6:10.3f} s  {level:<9}{tag_s} {text}")
    return "\n".join(lines) + "\n"


def mission_waypoints(ulog) -> list[dict[str, np.ndarray]]:
    """The planned runs of a log's ``mission_waypoint`` topic, one dict per run: t_log [s] (when it
    was planned), t_arrival [s], x, y, z [m] NED, yaw, pitch, roll [rad], seq (item reached)."""
    d = _dataset(ulog, "mission_waypoint")
    if d is None:
        return []
    runs = []
    for r in np.unique(d.data["run"]):
        sel = d.data["run"] == r
        keys = ("t_arrival", "x", "y", "z", "yaw", "pitch", "roll", "seq")
        runs.append({"t_log": d.data["timestamp"][sel] * 1e-6, **{k: d.data[k][sel] for k in keys}})
    return runs


def _mission_lines(ulog, t0: int) -> list[str]:
    lines = []
    items = _dataset(ulog, "mission_item")
    if items is not None:
        D = items.data
        lines.append(f"Mission uploads ({len(np.unique(D['plan_id']))}): "
                     "t [s], seq/count, frame, command, param1..4, x, y, z")
        for k in range(len(D["seq"])):
            lines.append(f" {(int(D['timestamp'][k]) - t0) * 1e-6:8.3f}  {D['seq'][k]}/{D['count'][k]}  "
                         f"frame {D['frame'][k]}  cmd {D['command'][k]}  "
                         + " ".join(f"{D[f'param[{j}]'][k]:.6g}" for j in range(4))
                         + f"  {D['x'][k]:.7g} {D['y'][k]:.7g} {D['z'][k]:.6g}")
    runs = mission_waypoints(ulog)
    if runs:
        lines.append(f"Mission runs ({len(runs)}): waypoints t_arrival [s], x y z [m] NED, "
                     "yaw pitch roll [deg], item")
        for r in runs:
            lines.append(f" planned at {r['t_log'][0] - t0 * 1e-6:.3f} s, {len(r['x'])} waypoints")
            for k in range(len(r["x"])):
                lines.append(f"  {r['t_arrival'][k]:8.3f}  "
                             f"{r['x'][k]:8.3f} {r['y'][k]:8.3f} {r['z'][k]:8.3f}  "
                             f"{np.degrees(r['yaw'][k]):7.2f} {np.degrees(r['pitch'][k]):7.2f} "
                             f"{np.degrees(r['roll'][k]):7.2f}  {r['seq'][k]}")
    if lines:
        lines.append("")
    return lines


# ----------------------------------------------------------------------------------------- plots
def _dataset(ulog, name: str, multi_id: int = 0):
    try:
        return ulog.get_dataset(name, multi_id)
    except (IndexError, KeyError):
        return None


def _t(d, t0: int) -> np.ndarray:
    return (d.data["timestamp"].astype(np.int64) - t0) * 1e-6


def _vec(d, name: str, n: int) -> np.ndarray:
    return np.stack([d.data[f"{name}[{k}]"].astype(float) for k in range(n)], axis=-1)


def _R_from_q(q: np.ndarray) -> np.ndarray:
    from flightstack.frames import R_from_quat

    return R_from_quat(q)


def _ypr_deg(R: np.ndarray) -> np.ndarray:
    """ZYX yaw, pitch, roll [deg] of R_ned_frd (N, 3, 3) as flightstack.frames.euler_zyx_from_R,
    vectorised; yaw unwrapped."""
    yaw = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    pitch = np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    return np.degrees(np.stack([yaw, pitch, roll], axis=-1))


def _nearest(t_src: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """Index into t_src of the latest sample at or before each t_dst (the first one before it)."""
    return np.clip(np.searchsorted(t_src, t_dst, side="right") - 1, 0, len(t_src) - 1)


def _limits(ulog) -> tuple[float, float, float, str]:
    from flightstack.logger import LIMIT_PARAMS
    from flightstack.model import ActuatorLimits

    p = ulog.initial_parameters
    names = LIMIT_PARAMS
    if all(n in p for n in names.values()):
        return (float(p[names["u_gimbal_max"]]), float(p[names["u_spin_min"]]),
                float(p[names["u_spin_max"]]), "limits from the log's parameters")
    lim = ActuatorLimits()
    return lim.u_gimbal_max, lim.u_spin_min, lim.u_spin_max, "limits: flightstack.model defaults"


def _plot_pose(ulog, t0: int, plt, out: Path) -> Path | None:
    pos = _dataset(ulog, "vehicle_local_position")
    att = _dataset(ulog, "vehicle_attitude")
    if pos is None and att is None:
        return None
    pos_sp = _dataset(ulog, "vehicle_local_position_setpoint")
    att_sp = _dataset(ulog, "vehicle_attitude_setpoint")
    fig, ax = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    if pos is not None:
        tp = _t(pos, t0)
        x = np.stack([pos.data[k].astype(float) for k in "xyz"], axis=-1)
        for j, lab in enumerate("xyz"):
            ax[0].plot(tp, x[:, j], label=lab)
        if pos_sp is not None:
            ts = _t(pos_sp, t0)
            xs = np.stack([pos_sp.data[k].astype(float) for k in "xyz"], axis=-1)
            for j in range(3):
                ax[0].plot(ts, xs[:, j], "k--", lw=0.8)
            e = np.linalg.norm(x - xs[_nearest(ts, tp)], axis=1)
            ax[2].plot(tp, e)
        ax[0].legend(loc="best")
    ax[0].set_ylabel("position [m] (local NED)")
    ax[2].set_ylabel("|e_x| [m]")
    if att is not None:
        ta = _t(att, t0)
        R = _R_from_q(_vec(att, "q", 4))
        ypr = _ypr_deg(R)
        for j, lab in enumerate(("yaw", "pitch", "roll")):
            ax[1].plot(ta, ypr[:, j], label=lab)
        if att_sp is not None:
            tsa = _t(att_sp, t0)
            Rd = _R_from_q(_vec(att_sp, "q_d", 4))
            ypr_d = _ypr_deg(Rd)
            for j in range(3):
                ax[1].plot(tsa, ypr_d[:, j], "k--", lw=0.8)
            Rdn = Rd[_nearest(tsa, ta)]
            tr = np.einsum("nji,nji->n", Rdn, R)  # tr(R_d^T R)
            ax[3].plot(ta, np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))))
        ax[1].legend(loc="best")
    ax[1].set_ylabel("attitude [deg] (ZYX, FRD in NED)")
    ax[3].set_ylabel("attitude error [deg]\n(total angle)")
    ax[3].set_xlabel("t [s]")
    fig.suptitle("pose (solid) and setpoint (dashed)")
    fig.tight_layout()
    path = out / "pose.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _ta_sets(ulog, name: str = "ta_state") -> list:
    return [d for d in (_dataset(ulog, name, i) for i in range(3)) if d is not None]


def _plot_pointing(ulog, t0: int, plt, out: Path) -> Path | None:
    sets = _ta_sets(ulog)
    if not sets:
        return None
    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for d in sets:
        t = _t(d, t0)
        psi = d.data["psi"].astype(float)
        ang = np.degrees(np.arccos(np.clip(1.0 - psi, -1.0, 1.0)))
        lab = _TA_LABELS[d.multi_id] if d.multi_id < 3 else f"TA {d.multi_id + 1}"
        ax[0].semilogy(t, np.maximum(ang, 1e-6), label=lab)
        ax[1].semilogy(t, np.maximum(50.0 * psi, 1e-8), label=lab)
    ax[0].set_ylabel("pointing error [deg]\nangle(q_i, q_i,d)")
    ax[1].set_ylabel("Psi_i [%] (50 Psi)")
    ax[1].set_xlabel("t [s]")
    ax[0].legend(loc="best")
    fig.suptitle("pointing errors per TA (ta_state.psi)")
    fig.tight_layout()
    path = out / "pointing.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_torques(ulog, t0: int, plt, out: Path) -> Path | None:
    sets = _ta_sets(ulog)
    series = []
    if sets:
        series = [(d.multi_id, _t(d, t0), _vec(d, "u", 3)) for d in sets]
    else:
        ao = _dataset(ulog, "actuator_outputs")
        if ao is None:
            return None
        t = _t(ao, t0)
        series = [(i, t, np.stack([ao.data[f"output[{3 * i + j}]"].astype(float) for j in range(3)], -1))
                  for i in range(3)]
    ug, us_min, us_max, src = _limits(ulog)
    fig, ax = plt.subplots(len(series), 3, figsize=(13, 3 * len(series) + 1), sharex=True, squeeze=False)
    for row, (i, t, u) in enumerate(series):
        tol = 1e-6
        sat = np.mean((np.abs(u[:, 0]) >= ug - tol) | (np.abs(u[:, 1]) >= ug - tol)
                      | (u[:, 2] <= us_min + tol) | (u[:, 2] >= us_max - tol)) * 100.0
        for j in range(3):
            a = ax[row, j]
            a.plot(t, u[:, j], lw=0.8)
            if j < 2:
                a.axhline(ug, color="r", ls="--", lw=0.8)
                a.axhline(-ug, color="r", ls="--", lw=0.8)
            else:
                a.axhline(us_min, color="r", ls="--", lw=0.8)
                a.axhline(us_max, color="r", ls="--", lw=0.8)
            a.set_ylabel(f"u_{i + 1}{j + 1} [N m]")
        ax[row, 0].set_title(f"TA {i + 1}: at a limit {sat:.1f} % of samples", loc="left", fontsize=9)
    for j in range(3):
        ax[-1, j].set_xlabel("t [s]")
    fig.suptitle(f"TA torques ^i u_i (frame i) with Eq. (46) limits |u_i1|, |u_i2| <= {ug:g}, "
                 f"{us_min:g} <= u_i3 <= {us_max:g} N m ({src})", fontsize=10)
    fig.tight_layout()
    path = out / "torques.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_timing(ulog, t0: int, plt, out: Path) -> Path | None:
    sets = [d for d in ulog.data_list if d.name == "task_timing"]
    if not sets:
        return None
    sets.sort(key=lambda d: d.multi_id)
    names = [v[0] for v in ulog.msg_info_multiple_dict.get("task_timing_names", [])]
    fig, ax = plt.subplots(len(sets), 1, figsize=(10, 2.6 * len(sets) + 1), sharex=True, squeeze=False)
    for a, d in zip(ax[:, 0], sets, strict=True):
        t = _t(d, t0)
        a.plot(t, d.data["exec_us_max"], label="exec max")
        a.plot(t, d.data["exec_us_mean"], label="exec mean")
        a.plot(t, d.data["jitter_us_max"], label="|jitter| max")
        a.plot(t, d.data["period_us"], "k--", lw=0.8, label="period")
        over = int(d.data["overruns"][-1]) if len(t) else 0
        name = names[d.multi_id] if d.multi_id < len(names) else f"task {d.multi_id}"
        a.set_ylabel("[us]")
        a.set_title(f"{name}: {over} overruns", loc="left", fontsize=9)
        a.legend(loc="upper right", fontsize=8)
    ax[-1, 0].set_xlabel("t [s]")
    fig.suptitle("loop timing per task (window max / mean since the previous record)")
    fig.tight_layout()
    path = out / "timing.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def log_plot(path: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Write pose.png (position and attitude vs setpoint, their errors), pointing.png (pointing
    error per TA), torques.png (^i u_i with Eq. (46)'s limits) and timing.png (task execution
    time and jitter) to ``out_dir`` (default: ``<file stem>_plots`` beside the file); returns the
    paths written (plots without data in the file are skipped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    out = Path(out_dir) if out_dir is not None else path.with_name(path.stem + "_plots")
    out.mkdir(parents=True, exist_ok=True)
    ulog = _open(path)
    t0 = ulog.start_timestamp
    written = []
    for fn in (_plot_pose, _plot_pointing, _plot_torques, _plot_timing):
        p = fn(ulog, t0, plt, out)
        if p is not None:
            written.append(p)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """``info FILE`` prints :func:`log_info`; ``plot FILE [--out DIR]`` writes :func:`log_plot`'s
    PNGs and prints their paths. Returns the exit status (1 if the file cannot be read)."""
    parser = argparse.ArgumentParser(prog="tricopter log", description="look into a flight log (ULog)")
    sub = parser.add_subparsers(dest="action", required=True)
    pi = sub.add_parser("info", help="what ulog_info prints, with rates, fields, parameters, messages")
    pi.add_argument("file")
    pp = sub.add_parser("plot", help="PNG plots: pose tracking, pointing errors, TA torques, loop timing")
    pp.add_argument("file")
    pp.add_argument("--out", default=None, help="output folder (default: <file stem>_plots beside it)")
    pv = sub.add_parser("view", help="the flight in the 3D view in the browser, with a time slider")
    pv.add_argument("file")
    from sim.view.cli import add_view_args

    add_view_args(pv)
    args = parser.parse_args(list(argv) if argv is not None else None)
    if not Path(args.file).is_file():
        print(f"tricopter log: no such file: {args.file}", file=sys.stderr)
        return 1
    try:
        if args.action == "view":
            from sim.view.cli import log_view

            return log_view(args.file, args.host, args.port, args.rate)
        if args.action == "info":
            sys.stdout.write(log_info(args.file))
        else:
            for p in log_plot(args.file, args.out):
                print(p)
    except Exception as e:  # noqa: BLE001 - a CLI reports unreadable files, it does not trace back
        print(f"tricopter log: cannot read {args.file}: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
