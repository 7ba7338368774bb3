"""PNG plots of a scenario, to compare with the paper's Figs. 3, 6 and 7."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _ypr_deg(R0: np.ndarray) -> np.ndarray:
    from flightstack.frames import R0_to_ned_frd, euler_zyx_from_R

    out = np.degrees(np.array([euler_zyx_from_R(R0_to_ned_frd(R)) for R in R0]))
    out[:, 0] = np.degrees(np.unwrap(np.radians(out[:, 0])))
    return out


def plot_scenario(name: str, a: dict[str, np.ndarray], metrics: dict, out: Path) -> list[Path]:
    """Write pose.png, psi.png, torque.png, xl430.png (and nutation.png for pitch90) to out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from flightstack.model import XL430, ActuatorLimits
    from sim.harness.metrics import nutation_rate, nutation_spectrum, psi0_many, psi_true

    t = a["t"]
    paths = []
    # pose and its desired (Figs. 3a, 6b-c, 7a)
    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for j, lab in enumerate("xyz"):
        ax[0].plot(t, a["x0"][:, j], label=f"{lab}")
        ax[0].plot(t, a["x0_d"][:, j], "k--", lw=0.8)
    ax[0].set_ylabel("position [m] (ENU)")
    ax[0].legend(loc="best")
    ypr, ypr_d = _ypr_deg(a["R0"]), _ypr_deg(a["R0_d"])
    for j, lab in enumerate(("yaw", "pitch", "roll")):
        ax[1].plot(t, ypr[:, j], label=lab)
        ax[1].plot(t, ypr_d[:, j], "k--", lw=0.8)
    ax[1].set_ylabel("attitude [deg] (ZYX, FRD in NED)")
    ax[1].legend(loc="best")
    ax[2].plot(t, np.linalg.norm(a["x0"] - a["x0_d"], axis=1))
    ax[2].set_ylabel("|e_x| [m]")
    ax[2].set_xlabel("t [s]")
    fig.suptitle(f"{name}: pose (solid) and desired (dashed)")
    paths.append(out / "pose.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    # Psi_0 % and Psi_i % (Figs. 6c, 7b)
    psi0 = psi0_many(a["R0"], a["R0_d"])
    psi = psi_true(a["R0"], a["R"], a["q_d"])
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax[0].plot(t, 50 * psi0)
    ax[0].set_ylabel("Psi_0 [%]")
    for i in range(3):
        ax[1].semilogy(t, np.maximum(50 * psi[:, i], 1e-8), label=f"TA {i + 1}")
    ax[1].set_ylabel("Psi_i [%]")
    ax[1].set_xlabel("t [s]")
    ax[1].legend()
    paths.append(out / "psi.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    # u_i with the saturation bounds (Figs. 3d, 6d, 7c)
    lim = ActuatorLimits()
    fig, ax = plt.subplots(3, 3, figsize=(12, 8), sharex=True)
    for i in range(3):
        for j in range(3):
            ax[j, i].plot(t, a["u"][:, i, j], lw=0.6)
            lo, hi = (-lim.u_gimbal_max, lim.u_gimbal_max) if j < 2 else (lim.u_spin_min, lim.u_spin_max)
            ax[j, i].axhline(lo, color="r", ls="--", lw=0.8)
            ax[j, i].axhline(hi, color="r", ls="--", lw=0.8)
            ax[j, i].set_ylabel(f"u_{i + 1}{j + 1} [N m]")
        ax[0, i].set_title(f"TA {i + 1}")
    paths.append(out / "torque.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    # XL430 torque-speed plot of TA 1's pointing actuators (Fig. 7d)
    servo = XL430()
    R0, R, w = a["R0"], a["R"], a["w"]
    w_rel = w - np.einsum("nkji,nj->nki", np.einsum("nji,nkjl->nkil", R0, R), a["w0"])
    fig, ax = plt.subplots(figsize=(6, 5))
    for j in range(2):
        ax.plot(np.abs(w_rel[:, 0, j]), np.abs(a["u"][:, 0, j]), ".", ms=1, label=f"axis {j + 1}")
    s, tq = servo.envelope_line()
    ax.plot(s, tq, "k-", label=f"XL430-W250T at {servo.supply_voltage} V")
    ax.set_xlabel("|omega_1/0,j| [rad/s]")
    ax.set_ylabel("|u_1j| [N m]")
    ax.set_xlim(0, max(servo.no_load_speed * 1.1, float(np.percentile(np.abs(w_rel[:, 0, :2]), 99.9))))
    ax.legend()
    paths.append(out / "xl430.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    if name == "pitch90":
        rate = nutation_rate(a["R"][:, 1], a["w"][:, 1])
        f, pxx = nutation_spectrum(t, rate, 5.0)
        fig, ax = plt.subplots(2, 1, figsize=(9, 6))
        ax[0].plot(t, rate, lw=0.4)
        ax[0].set_ylabel("theta_2 dot [rad/s]")
        ax[0].set_xlabel("t [s]")
        ax[1].semilogy(f, pxx)
        ax[1].axvline(metrics["nutation_estimate_hz"], color="r", ls="--", label="Eq. (19)")
        ax[1].set_xlabel("f [Hz]")
        ax[1].set_ylabel("PSD")
        ax[1].legend()
        paths.append(out / "nutation.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths
