"""Butterworth2 (Section 5.1.2) and the q_d reference shaper."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from flightstack.butterworth import Butterworth2, butter2_coefficients
from flightstack.control.filters import QdShaper
from flightstack.geometry import exp_so3

E3 = np.array([0.0, 0.0, 1.0])


@pytest.mark.parametrize(("fc", "fs"), [(25.0, 2000.0), (25.0, 500.0), (100.0, 1000.0)])
def test_coefficients_match_scipy_and_have_the_butterworth_response(fc, fs):
    b, a = butter2_coefficients(fc, fs)
    bs, as_ = signal.butter(2, fc / (0.5 * fs))
    np.testing.assert_allclose(b, bs, rtol=1e-12)
    np.testing.assert_allclose(a, as_, rtol=1e-12, atol=1e-15)
    f = np.array([0.0, fc, 0.25 * fc, 0.5 * fc, 2.0 * fc, 0.45 * fs])
    _, h = signal.freqz(b, a, worN=f, fs=fs)
    _, hs = signal.freqz(bs, as_, worN=f, fs=fs)
    np.testing.assert_allclose(abs(h[0]), 1.0, rtol=1e-12)  # DC gain 1
    np.testing.assert_allclose(20 * np.log10(abs(h[1])), -3.0103, atol=1e-3)  # -3 dB at the cutoff
    np.testing.assert_allclose(h, hs, rtol=1e-10, atol=1e-14)
    # maximally flat, prewarped: |H|^2 = 1 / (1 + (tan(pi f / fs) / tan(pi fc / fs))^4)
    ratio = np.tan(np.pi * f / fs) / np.tan(np.pi * fc / fs)
    np.testing.assert_allclose(abs(h), 1.0 / np.sqrt(1.0 + ratio**4), rtol=1e-9)


def test_streaming_equals_lfilter_over_channels():
    rng = np.random.default_rng(1)
    fs = 2000.0
    x = rng.normal(size=(400, 2, 3))
    f = Butterworth2(fs, 25.0, shape=(2, 3))
    y = np.stack([f.step(xk) for xk in x])
    b, a = butter2_coefficients(25.0, fs)
    np.testing.assert_allclose(y, signal.lfilter(b, a, x, axis=0), rtol=1e-12, atol=1e-14)


def test_reset_to_value_has_no_transient():
    f = Butterworth2(500.0, 25.0, shape=3, initial=[1.0, -2.0, 3.0])
    for _ in range(50):
        y = f.step(np.array([1.0, -2.0, 3.0]))
    np.testing.assert_allclose(y, [1.0, -2.0, 3.0], rtol=1e-14)
    f.reset(7.0)
    np.testing.assert_allclose(f.step(np.full(3, 7.0)), 7.0, rtol=1e-14)
    with pytest.raises(ValueError, match="x: expected shape"):
        f.step(np.zeros(4))
    with pytest.raises(ValueError, match="fc"):
        Butterworth2(500.0, 300.0)


# --- shaper -------------------------------------------------------------------------------------------


def unit(v):
    return v / np.linalg.norm(v)


DT = 1.0 / 2000.0


def run(shaper, n, target=None, every=4):
    w0 = dw0 = np.zeros(3)
    out = []
    for k in range(n):
        if target is not None and k % every == 0:
            shaper.set_target(*target(k * DT))
        out.append(shaper.step(w0, dw0))
    return [np.array(x) for x in zip(*out, strict=True)]


def test_start_aligned_with_the_target_has_no_transient():
    spin = 744.2
    q0 = np.stack([unit(np.array([0.02, 0.03, 1.0])), unit(np.array([-0.02, 0.03, 1.0])), E3])
    sh = QdShaper(DT, q0=q0, spin0=spin)
    q, W, dW = run(sh, 400, target=lambda t: (q0, np.full(3, spin)))
    np.testing.assert_allclose(q, np.broadcast_to(q0, q.shape), atol=1e-15)
    np.testing.assert_allclose(W, np.broadcast_to(spin * q0, W.shape), rtol=1e-14)
    np.testing.assert_allclose(dW, 0.0, atol=1e-9)


def test_converges_to_a_constant_target_and_stays_on_the_sphere():
    rng = np.random.default_rng(2)
    sh = QdShaper(DT, f_n=30.0, q0=np.tile(E3, (3, 1)), spin0=744.0)
    q_t = np.stack([unit(E3 + 0.5 * rng.normal(size=3)) for _ in range(3)])
    spin_t = np.array([700.0, 760.0, 744.0])
    q, W, dW = run(sh, 1000, target=lambda t: (q_t, spin_t))  # 0.5 s, 15 time constants of the 30 Hz model
    np.testing.assert_allclose(np.linalg.norm(q, axis=2), 1.0, atol=1e-12)
    np.testing.assert_allclose(q[-1], q_t, atol=1e-6)
    np.testing.assert_allclose(np.sum(W[-1] * q_t, axis=1), spin_t, rtol=1e-6)  # relative spin, w0 = 0
    # critically damped: the angle to the target never overshoots (it decreases monotonically)
    ang = np.arctan2(np.linalg.norm(np.cross(q, q_t), axis=2), np.sum(q * q_t, axis=2))
    assert np.all(np.diff(ang, axis=0) <= 1e-15)


@pytest.mark.parametrize("every", [1, 4])
def test_rates_are_consistent_with_finite_differences(every):
    """q_dot = W_perp x q and dW_d = d/dt W_d, with body-0 rotation and a moving spin target.

    every = 1: the target moves every step and central differences apply. every = 4 (the real
    500 Hz target under 2 kHz steps): the shaper's acceleration jumps at each target update, so the
    check is one-sided over each step: (q_{k+1} - q_k) / dt = (W_perp + alpha dt / 2) x q_mid, alpha
    the perpendicular angular acceleration contained in dW_d.
    """
    rng = np.random.default_rng(3)
    sh = QdShaper(DT, f_n=30.0, q0=np.tile(E3, (3, 1)), spin0=744.0)
    w0 = np.array([0.3, -0.2, 0.5])
    dw0 = np.array([1.0, 0.5, -2.0])
    axes = rng.normal(size=(3, 3))

    def target(t):
        q_t = np.stack([exp_so3(axes[i] * math.sin(5.0 * t)) @ E3 for i in range(3)])
        return q_t, 744.0 + 30 * np.sin(8 * t)

    qs, Ws, dWs = [], [], []
    for k in range(800):
        if k % every == 0:
            sh.set_target(*target(k * DT))
        q, W, dW = sh.step(w0 + dw0 * k * DT, dw0)  # w0 varies as w0 + dw0 t
        qs.append(q)
        Ws.append(W)
        dWs.append(dW)
    q, W, dW = np.array(qs), np.array(Ws), np.array(dWs)

    def perp(x, q):
        return x - np.sum(x * q, axis=2)[..., None] * q

    if every == 1:
        q_dot = (q[2:] - q[:-2]) / (2 * DT)
        pred = np.cross(perp(W[1:-1], q[1:-1]), q[1:-1])
        W_dot = (W[2:] - W[:-2]) / (2 * DT)
        dW_ref = dW[1:-1]
    else:
        q_dot = (q[1:] - q[:-1]) / DT
        # perpendicular angular acceleration: dW_d less the turning of the spin part, rel * q_dot
        om = perp(W, q)
        rel = np.sum(W * q, axis=2)[..., None]
        alpha = perp(dW, q) - rel * np.cross(om, q)
        # over one step q turns at the midpoint rate; the chord is m x (q_k + q_k+1) / 2 to O(dt^2)
        pred = np.cross(om[:-1] + 0.5 * DT * alpha[:-1], 0.5 * (q[:-1] + q[1:]))
        W_dot = (W[1:] - W[:-1]) / DT
        # alpha is constant over a step (it jumps at target updates); the spin part is smooth: trapezoid
        smooth = dW - alpha
        dW_ref = alpha[:-1] + 0.5 * (smooth[:-1] + smooth[1:])
    scale = np.abs(pred).max()
    assert scale > 0.1  # the test moves q_d
    np.testing.assert_allclose(q_dot, pred, atol=2e-3 * scale)
    np.testing.assert_allclose(W_dot, dW_ref, atol=2e-2 * np.abs(dW).max())


def test_spin_slew_is_limited():
    sh = QdShaper(DT, spin_slew=2000.0, q0=np.tile(E3, (3, 1)), spin0=0.0)
    q, W, dW = run(sh, 200, target=lambda t: (np.tile(E3, (3, 1)), np.full(3, 744.0)))
    spin = W[:, :, 2]  # q = e3 and w0 = 0: W_d . e3 is the spin
    rate = np.diff(spin, axis=0) / DT
    assert rate.max() <= 2000.0 * (1 + 1e-9) and rate.max() > 1900.0
    assert np.all(dW[:, :, 2] <= 2000.0 * (1 + 1e-9))


def test_invalid_target_is_ignored():
    sh = QdShaper(DT, q0=np.tile(E3, (3, 1)), spin0=744.0)
    bad = np.tile(E3, (3, 1))
    bad[1] = np.nan
    assert not sh.set_target(bad, np.full(3, 744.0))
    q, W, dW = run(sh, 20)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(W)) and np.all(np.isfinite(dW))
    np.testing.assert_allclose(q[-1], np.tile(E3, (3, 1)), atol=1e-15)


def test_the_hold_moves_the_target_to_each_allocation_along_the_geodesic_in_equal_steps():
    # the chain's pose period (4 vectoring periods): the target reaches a new allocation over 4 steps,
    # so a target stepped at 500 Hz no longer puts a 500 Hz sawtooth in dW_d
    q0 = np.tile(E3, (3, 1))
    goal = np.stack([exp_so3(np.array([0.2, 0.0, 0.0])) @ E3, exp_so3(np.array([0.0, -0.1, 0.0])) @ E3, E3])
    sh = QdShaper(DT, q0=q0, spin0=744.0, hold_steps=4)
    sh.set_target(goal, np.array([748.0, 744.0, 740.0]))
    angles, spins = [], []
    for _ in range(6):
        sh.step(np.zeros(3), np.zeros(3))
        angles.append(np.arccos(np.clip(np.sum(sh.q_t * q0, axis=1), -1.0, 1.0)))
        spins.append(sh.spin_t.copy())
    angles, spins = np.array(angles), np.array(spins)
    np.testing.assert_allclose(angles[:4, 0], 0.2 * np.arange(1, 5) / 4, atol=1e-12)
    np.testing.assert_allclose(angles[:4, 1], 0.1 * np.arange(1, 5) / 4, atol=1e-12)
    np.testing.assert_array_equal(sh.q_t, goal)  # the last step lands on the allocation exactly
    np.testing.assert_allclose(spins[:4, 0], 744.0 + np.arange(1, 5), atol=1e-9)
    np.testing.assert_array_equal(spins[4], spins[5])  # held there until the next allocation
    # hold_steps=1 (the default) is the plain step: the target is the allocation from the first step on
    one = QdShaper(DT, q0=q0, spin0=744.0)
    one.set_target(goal, np.full(3, 744.0))
    one.step(np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(one.q_t, goal)
    with pytest.raises(ValueError, match="hold_steps"):
        QdShaper(DT, hold_steps=0)
