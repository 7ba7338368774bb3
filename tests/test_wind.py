"""Wind profiles and the drag reference of Section 5.1.4 (sim.wind)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.geometry import exp_so3, rot_x
from flightstack.model import VehicleParams
from sim.wind import (
    AeroParams,
    ConstantWind,
    CsvWind,
    DefaultGust,
    ZeroWind,
    drag_wrench,
    gust_into,
    wind_from_spec,
)

RHO = 1.225


# --- default profile -------------------------------------------------------------------------------


def test_default_profile_still_before_ramp() -> None:
    w = DefaultGust()
    for t in (0.0, 0.3, 0.999, 1.0):
        np.testing.assert_array_equal(w.velocity(t), np.zeros(3))


def test_default_profile_hand_values() -> None:
    w = DefaultGust()
    # t = 5 s (ramp done): sin(2pi 0.1 5) = sin(pi) = 0, sin(2pi 0.37 5) = sin(3.7 pi) = -sin(0.3 pi)
    # = -0.80901699, sin(2pi 1.3 5) = sin(13 pi) = 0 -> g = -0.40450850; vertical
    # 0.15 sin(2.3 pi) = 0.15 sin(0.3 pi) = 0.12135255. Norm 1.174 < 2.5: not clipped.
    np.testing.assert_allclose(w.velocity(5.0), [1.5 - 0.40450850, -0.40450850, 0.12135255], atol=1e-8)
    # t = 10 s: sin(2 pi) = 0, sin(7.4 pi) = -sin(0.4 pi) = -0.95105652, sin(26 pi) = 0,
    # vertical 0.15 sin(4.6 pi) = 0.15 sin(0.6 pi) = 0.14265848.
    np.testing.assert_allclose(w.velocity(10.0), [1.5 - 0.47552826, -0.47552826, 0.14265848], atol=1e-8)
    # t = 2 s: ramp factor 0.5; sin(0.4 pi) = 0.95105652, sin(1.48 pi) = -sin(0.48 pi) = -0.99802673,
    # sin(5.2 pi) = -sin(0.2 pi) = -0.58778525 -> g = -0.31737773; vertical 0.15 sin(0.92 pi)
    # = 0.15 sin(0.08 pi) = 0.15 * 0.24868989.
    g = 0.5 * (0.95105652 - 0.99802673 - 0.58778525)
    np.testing.assert_allclose(
        w.velocity(2.0), 0.5 * np.array([1.5 + g, g, 0.15 * 0.24868989]), atol=1e-8
    )


def test_default_profile_clipped_value() -> None:
    # t = 3.1 s: unclipped [2.45747612, 0.95747612, -0.14596478], norm 2.64144943 > 2.5
    v_raw = np.array([2.45747612, 0.95747612, -0.14596478])
    expected = 2.5 * v_raw / 2.64144943
    np.testing.assert_allclose(DefaultGust().velocity(3.1), expected, atol=1e-7)
    np.testing.assert_allclose(DefaultGust(scale=2.0).velocity(3.1), 2.0 * expected, atol=2e-7)
    assert np.linalg.norm(DefaultGust().velocity(3.1)) == pytest.approx(2.5, abs=1e-12)


def test_default_profile_clip_holds_over_60_s_and_is_active() -> None:
    w = DefaultGust()
    t = np.arange(0.0, 60.0, 1e-3)
    v = w.velocity_array(t)
    norm = np.linalg.norm(v, axis=1)
    assert norm.max() <= 2.5 + 1e-12
    assert (norm > 2.5 - 1e-9).mean() > 0.01  # the clip is really exercised
    # the scalar and vectorised forms agree
    for k in range(0, len(t), 997):
        np.testing.assert_allclose(w.velocity(float(t[k])), v[k], atol=1e-12)
    # scale multiplies everything, the clip included
    np.testing.assert_allclose(DefaultGust(scale=0.5).velocity_array(t), 0.5 * v, atol=1e-12)
    # the mean points to +E1 once the ramp is done
    late = v[t >= 3.0]
    assert late[:, 0].mean() == pytest.approx(1.5, abs=0.15)
    assert abs(late[:, 1].mean()) < 0.15


@pytest.mark.parametrize("gust", [DefaultGust(), DefaultGust(scale=2.0), DefaultGust(scale=0.0),
                                  DefaultGust(gust_frequencies=(0.3,), max_speed=1.0),
                                  DefaultGust(gust_frequencies=())])
def test_compiled_gust_is_velocity_bit_for_bit(gust: DefaultGust) -> None:
    """The plant's kernel form gives the same bits as ``velocity`` (before, on and after the ramp,
    clipped or not)."""
    gp, out = gust.as_array(), np.empty(3)
    for n in range(0, 200_000, 13):
        t = n * 5e-4
        gust_into(gp, t, out)
        assert out.tobytes() == gust.velocity(t).tobytes(), t


def test_compiled_gust_refuses_too_many_frequencies() -> None:
    with pytest.raises(ValueError, match="at most 8"):
        DefaultGust(gust_frequencies=tuple(0.1 * k for k in range(1, 10))).as_array()


def test_constant_and_zero_wind() -> None:
    np.testing.assert_array_equal(ConstantWind([1.0, -2.0, 0.5]).velocity(3.0), [1.0, -2.0, 0.5])
    np.testing.assert_array_equal(ZeroWind().velocity(7.0), np.zeros(3))
    with pytest.raises(ValueError):
        ConstantWind([1.0, 2.0])
    with pytest.raises(ValueError):
        ConstantWind([1.0, math.nan, 0.0])


# --- CSV ---------------------------------------------------------------------------------------------


def test_csv_wind_interpolates_and_holds(tmp_path) -> None:
    path = tmp_path / "wind.csv"
    path.write_text("time,wind_e1,wind_e2,wind_e3\n0,0,0,0\n2,2,-4,1\n\n# comment\n4, 2, 0, 1\n")
    w = CsvWind(path)
    np.testing.assert_allclose(w.velocity(-1.0), [0, 0, 0])
    np.testing.assert_allclose(w.velocity(1.0), [1.0, -2.0, 0.5])
    np.testing.assert_allclose(w.velocity(2.0), [2.0, -4.0, 1.0])
    np.testing.assert_allclose(w.velocity(3.5), [2.0, -1.0, 1.0])
    np.testing.assert_allclose(w.velocity(10.0), [2.0, 0.0, 1.0])
    ts = np.array([-1.0, 1.0, 3.5, 10.0])
    np.testing.assert_allclose(w.velocity_array(ts), [w.velocity(float(x)) for x in ts])


def test_csv_single_row_is_constant(tmp_path) -> None:
    path = tmp_path / "one.csv"
    path.write_text("5,1,2,3\n")
    w = CsvWind(path)
    np.testing.assert_array_equal(w.velocity(0.0), [1, 2, 3])
    np.testing.assert_array_equal(w.velocity(9.0), [1, 2, 3])


@pytest.mark.parametrize(
    ("text", "line", "what"),
    [
        ("t,e1,e2,e3\n0,0,0,0\n1,0,0\n", 3, "4 columns"),
        ("0,0,0,0\n1,0,0,0,9\n", 2, "4 columns"),
        ("0,0,0,0\n1,0,x,0\n", 2, "not a number"),
        ("0,0,abc,0\n", 1, "not a number"),
        ("0,0,0,0\n1,nan,0,0\n", 2, "finite"),
        ("0,0,0,0\n1,0,0,inf\n", 2, "finite"),
        ("0,0,0,0\n1,0,0,0\n\n1,0,0,0\n", 4, "increase"),
        ("0,0,0,0\n2,0,0,0\n1,0,0,0\n", 3, "increase"),
        ("", 1, "no data"),
        ("time,e1,e2,e3\n", 2, "no data"),
    ],
)
def test_csv_malformed_names_file_and_line(tmp_path, text: str, line: int, what: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError) as excinfo:
        CsvWind(path)
    msg = str(excinfo.value)
    assert str(path) in msg
    assert f"line {line}:" in msg
    assert what in msg


def test_wind_from_spec(tmp_path) -> None:
    assert wind_from_spec(None) is None
    assert wind_from_spec("none") is None
    assert wind_from_spec("None") is None
    assert isinstance(wind_from_spec("default"), DefaultGust)
    assert wind_from_spec("default:2").scale == 2.0
    np.testing.assert_array_equal(wind_from_spec("constant:1,-2,0.5").velocity(0.0), [1, -2, 0.5])
    np.testing.assert_array_equal(wind_from_spec("still").velocity(4.0), [0, 0, 0])
    path = tmp_path / "w.csv"
    path.write_text("0,1,1,1\n1,3,3,3\n")
    np.testing.assert_allclose(wind_from_spec(str(path)).velocity(0.5), [2, 2, 2])
    profile = DefaultGust(scale=3.0)
    assert wind_from_spec(profile) is profile
    for bad in ("constant:1,2", "constant:1,a,2", "default:-1", str(tmp_path / "missing.csv")):
        with pytest.raises(ValueError):
            wind_from_spec(bad)


# --- drag reference ---------------------------------------------------------------------------------


def _hover_state():
    R0 = np.eye(3)
    R = np.stack([np.eye(3)] * 3)
    w = np.tile([0.0, 0.0, 744.6], (3, 1))
    return R0, np.zeros(3), R, w


def test_aero_arrays() -> None:
    cda, arm, rho = AeroParams().as_arrays()
    assert cda.shape == (4, 3) and arm.shape == (4,)
    np.testing.assert_allclose(cda[0], [0.4 * 0.1966, 0.43 * 0.1966, 0.64 * 0.83])
    for i in (1, 2, 3):
        np.testing.assert_allclose(cda[i], [0.4 * 0.092778, 0.40 * 0.092778, 0.61 * 0.19635])
    np.testing.assert_array_equal(arm, [0.03, 0.01, 0.01, 0.01])
    assert rho == 1.225


def test_drag_of_translation_in_still_air() -> None:
    aero, r = AeroParams(), VehicleParams().r
    R0, w0, R, w = _hover_state()
    f, n = drag_wrench(aero, R0, w0, np.array([1.0, 0.0, 0.0]), R, w, np.zeros(3), r)
    f0 = -0.5 * RHO * 0.4 * 0.1966
    np.testing.assert_allclose(f[0], [f0, 0.0, 0.0], atol=1e-15)
    fi = -0.5 * RHO * 0.4 * 0.092778  # the spin adds nothing: w_i x (0.01 e3) = 0
    np.testing.assert_allclose(f[1:], np.tile([fi, 0.0, 0.0], (3, 1)), atol=1e-15)
    # the moment is (arm e3) x f: 0.03 e3 x f0 e1 = 0.03 f0 e2
    np.testing.assert_allclose(n[0], [0.0, 0.03 * f0, 0.0], atol=1e-15)
    np.testing.assert_allclose(n[1:], np.tile([0.0, 0.01 * fi, 0.0], (3, 1)), atol=1e-15)


def test_drag_is_quadratic_and_uses_relative_velocity() -> None:
    aero, r = AeroParams(), VehicleParams().r
    R0, w0, R, w = _hover_state()
    # a body at rest in a 2 m/s wind towards +E1 is pushed along +E1 with 4 times the 1 m/s force
    f, _ = drag_wrench(aero, R0, w0, np.zeros(3), R, w, np.array([2.0, 0.0, 0.0]), r)
    np.testing.assert_allclose(f[0], [4 * 0.5 * RHO * 0.4 * 0.1966, 0.0, 0.0], atol=1e-14)
    # moving with the wind: no drag
    f, n = drag_wrench(aero, R0, w0, np.array([0.3, -1.0, 0.2]), R, w, np.array([0.3, -1.0, 0.2]), r)
    np.testing.assert_allclose(f, 0.0, atol=1e-15)
    np.testing.assert_allclose(n, 0.0, atol=1e-15)


def test_drag_in_body_axes() -> None:
    # body 0 pitched 90 deg about e1 moving along +E2: in body 0 it moves along -e3, the 0.64 x 0.83 face
    aero, r = AeroParams(), VehicleParams().r
    R0 = rot_x(np.pi / 2)
    R = np.stack([R0] * 3)
    f, _ = drag_wrench(aero, R0, np.zeros(3), np.array([0.0, 1.0, 0.0]), R, np.zeros((3, 3)), np.zeros(3), r)
    np.testing.assert_allclose(f[0], [0.0, -0.5 * RHO * 0.64 * 0.83, 0.0], atol=1e-14)
    np.testing.assert_allclose(f[1], [0.0, -0.5 * RHO * 0.61 * 0.19635, 0.0], atol=1e-14)


def test_drag_of_rotation_uses_leg_and_arm() -> None:
    # body 0 yawing at 1 rad/s: TA 3 at r3 = 0.387 e2 moves along -E1 at 0.387 m/s
    aero, r = AeroParams(), VehicleParams().r
    R0, _, R, _ = _hover_state()
    f, _ = drag_wrench(
        aero, R0, np.array([0.0, 0.0, 1.0]), np.zeros(3), R, np.tile([0, 0, 1.0], (3, 1)), np.zeros(3), r
    )
    v = 0.387
    np.testing.assert_allclose(f[3], [0.5 * RHO * v * v * 0.4 * 0.092778, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(f[0], 0.0, atol=1e-15)  # the application point is on the yaw axis
    # body 0 rolling at 2 rad/s about e1: its point 0.03 e3 moves at 0.06 m/s along -E2
    f, n = drag_wrench(aero, R0, np.array([2.0, 0.0, 0.0]), np.zeros(3), R, np.zeros((3, 3)), np.zeros(3), r)
    f0 = 0.5 * RHO * 0.06**2 * 0.43 * 0.1966
    np.testing.assert_allclose(f[0], [0.0, f0, 0.0], atol=1e-15)
    np.testing.assert_allclose(n[0], np.cross([0, 0, 0.03], [0.0, f0, 0.0]), atol=1e-17)


def test_drag_opposes_relative_motion_random_states() -> None:
    aero, r = AeroParams(), VehicleParams().r
    cda, arm, _ = aero.as_arrays()
    rng = np.random.default_rng(7)
    e3 = np.array([0.0, 0.0, 1.0])
    for _ in range(200):
        R0 = exp_so3(rng.normal(size=3))
        R = np.stack([exp_so3(rng.normal(size=3)) for _ in range(3)])
        w0 = rng.normal(size=3) * 3
        w = rng.normal(size=(3, 3)) * 50
        v0 = rng.normal(size=3) * 2
        wind = rng.normal(size=3) * 2
        b = float(rng.uniform(0.0, 0.05))
        f, n = drag_wrench(aero, R0, w0, v0, R, w, wind, r, b=b)
        rots = [R0, *R]
        rates = [w0, *w]
        v_cm = [v0] + [v0 + R0 @ np.cross(w0, r[i]) + b * R[i] @ np.cross(w[i], e3) for i in range(3)]
        for j in range(4):
            v_rel = v_cm[j] + rots[j] @ np.cross(rates[j], arm[j] * e3) - wind
            # negative power: drag opposes the air-relative velocity of its application point
            assert f[j] @ v_rel < 0.0
            # n = (arm e3) x f in the body's own frame
            np.testing.assert_allclose(n[j], np.cross(arm[j] * e3, rots[j].T @ f[j]), atol=1e-15)
            # |f| between the smallest and largest face: 1/2 rho |v|^2 min/max(C_D A_D)
            speed2 = v_rel @ v_rel
            fn = np.linalg.norm(f[j])
            assert 0.5 * RHO * speed2 * cda[j].min() * (1 - 1e-12) <= fn
            assert fn <= 0.5 * RHO * speed2 * cda[j].max() * (1 + 1e-12)
