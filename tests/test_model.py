"""The vehicle model both sides share: Table 1, TOML loading and validation, Eq. (46), XL430."""

from __future__ import annotations

import numpy as np
import pytest

from flightstack.model import PAPER_ERRORS, XL430, ActuatorLimits, ParamError, VehicleParams, saturate


def test_defaults_are_table_1() -> None:
    p = VehicleParams()
    assert (p.m0, p.m, p.b, p.b_T, p.b_m, p.g) == (1.5679, 0.049, 0.0, 1.0122e-5, 0.0154, 9.8)
    np.testing.assert_allclose(p.r[2], [0.0, 0.387, 0.0])
    assert p.J[0, 1] == pytest.approx(-0.762e-5)
    # e3 is the intermediate principal axis of the TA (docs/measured.md)
    eig = np.linalg.eigvalsh(p.J)
    assert eig[0] < p.J[2, 2] < eig[2]
    np.testing.assert_allclose(eig, [2.64e-5, 5.77e-5, 7.96e-5], rtol=2e-3)


def test_toml_with_overrides(tmp_path) -> None:
    f = tmp_path / "v.toml"
    f.write_text("[vehicle]\nm0 = 1.6\nb = 0.02\nJ0 = [[0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.1]]\n")
    p = VehicleParams.from_toml(f, b_T=1.1e-5)
    assert p.m0 == 1.6 and p.b == 0.02 and p.b_T == 1.1e-5
    np.testing.assert_allclose(p.p, [0.0, 0.0, -0.02])
    assert p.m == 0.049  # the rest from Table 1


@pytest.mark.parametrize(("text", "field", "reason"), [
    ("m0 = -1.0", "m0", "positive"),
    ("m = 0", "m", "positive"),
    ("J0 = [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]", "J0", "symmetric"),
    ("J = [[1, 0, 0], [0, -1, 0], [0, 0, 1]]", "J", "positive definite"),
    ("r = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]", "r", "non-zero"),
    ("b_T = nan", "b_T", "finite"),
    ("J = [[1, 0], [0, 1]]", "J", "shape"),
    ("m0 = 'heavy'", "m0", "number"),
    ("mass = 3", "mass", "unknown"),
])
def test_a_bad_file_names_the_field_and_the_reason(tmp_path, text: str, field: str, reason: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text + "\n")
    with pytest.raises(ParamError, match=field) as e:
        VehicleParams.from_toml(f)
    assert reason in str(e.value)


def test_malformed_toml_is_refused(tmp_path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("m0 = = 1\n")
    with pytest.raises(ParamError, match="not valid TOML"):
        VehicleParams.from_toml(f)


def test_section_5_1_5_errors() -> None:
    p = VehicleParams()
    h = p.with_errors(PAPER_ERRORS)
    assert h.b_T == pytest.approx(0.9 * p.b_T) and h.b_m == pytest.approx(0.68 * p.b_m)
    assert h.m0 == pytest.approx(0.9 * p.m0) and h.m == pytest.approx(1.034 * p.m)
    np.testing.assert_allclose(h.J, 1.33 * p.J)
    with pytest.raises(ParamError, match="not a vehicle parameter"):
        p.with_errors({"wingspan": 0.1})


def test_eq_46_saturation() -> None:
    lim = ActuatorLimits().as_array()
    u = np.array([[1.0, -0.5, 0.5], [-0.9, 0.9, -0.1], [0.0, 0.0, 0.2]])
    out, sat = saturate(u, lim)
    np.testing.assert_allclose(out, [[0.8, -0.5, 0.3], [-0.8, 0.8, 0.0], [0.0, 0.0, 0.2]])
    assert sat.sum() == 5
    np.testing.assert_array_equal(saturate.py_func(u, lim)[0], out)


def test_xl430_envelope_from_the_datasheet() -> None:
    s = XL430()
    assert s.stall_torque == 1.4 and s.no_load_speed == pytest.approx(57 * 2 * np.pi / 60)
    assert s.max_torque(0.0) == 1.4 and s.max_torque(s.no_load_speed) == 0.0
    assert s.max_torque(0.5 * s.no_load_speed) == pytest.approx(0.7)
    assert s.within(0.8, 2.5) and not s.within(0.8, 3.0)
    assert XL430(12.0).stall_torque == 1.5
    with pytest.raises(ParamError, match="supply_voltage"):
        XL430(14.8).stall_torque  # noqa: B018
