"""Closed loop: the control chain flies the plant in one process (lockstep), with the paper's
noise, wind and parameter errors unless ``ideal``."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sim.harness.scenario import RunConfig, run_scenario


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_short_hover_holds_under_noise_wind_and_parameter_errors(seed: int) -> None:
    m = run_scenario("hover", RunConfig(seed=seed, duration=3.0))  # the gusts start at 1 s
    assert m["position_error_max_m"] < 0.05
    assert m["psi0_max_pct"] < 0.5
    assert m["psi_ta_max_pct"] < 0.02
    assert m["saturation_fraction"] == 0.0
    assert 700.0 < m["spin_mean_rad_s"] < 800.0


def test_short_step_converges_towards_the_30_deg_goal() -> None:
    m = run_scenario("step30", RunConfig(seed=2, duration=4.0))
    assert m["position_error_max_m"] == pytest.approx(0.9035, abs=1e-3)  # the step itself
    assert m["position_error_final_m"] < 0.15
    assert m["attitude_error_final_deg"] < 5.0
    assert m["psi_ta_max_pct"] < 0.02  # Section 5.3: every Psi_i below 0.02 % after the transient
    assert m["u_gimbal_max_nm"] <= 0.8 + 1e-12


def test_same_seed_same_flight_and_seeds_differ() -> None:
    a = run_scenario("hover", RunConfig(seed=5, duration=0.5))
    b = run_scenario("hover", RunConfig(seed=5, duration=0.5))
    c = run_scenario("hover", RunConfig(seed=6, duration=0.5))
    for key in ("position_error_final_m", "psi0_max_pct", "u_gimbal_max_nm", "spin_mean_rad_s"):
        assert a[key] == b[key]
        assert a[key] != c[key]


def test_cli_writes_metrics_timeseries_and_plots(tmp_path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "sim.harness.cli", "scenario", "step30", "--duration", "1.0", "--out",
         str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("psi0_max_pct", "psi0_final_pct", "position_error_max_m", "position_error_final_m",
                "altitude_error_max_m", "psi_ta_max_pct", "u_gimbal_max_nm", "saturation_fraction",
                "spin_mean_rad_s", "sim_seconds", "wall_seconds", "real_time_factor"):
        assert key in metrics
    ts = np.load(out / "timeseries.npz")
    n = 2000  # 1 s at the 2 kHz vectoring rate
    shapes = {"t": (n,), "x0": (n, 3), "v0": (n, 3), "R0": (n, 3, 3), "w0": (n, 3), "R": (n, 3, 3, 3),
              "w": (n, 3, 3), "u": (n, 3, 3), "x0_d": (n, 3), "R0_d": (n, 3, 3), "q_d": (n, 3, 3)}
    for name, shape in shapes.items():
        assert ts[name].shape == shape, name
    np.testing.assert_allclose(np.linalg.norm(ts["q_d"], axis=2), 1.0, atol=1e-9)
    for png in ("pose.png", "psi.png", "torque.png", "xl430.png"):
        assert (out / png).stat().st_size > 10_000


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_step30_meets_the_paper_and_beats_it_with_integral_action(seed: int) -> None:
    ours = run_scenario("step30", RunConfig(seed=seed))
    paper = run_scenario("step30", RunConfig(seed=seed, paper_laws=True))
    for m in (ours, paper):  # the paper's own results, Section 5.3
        assert m["position_error_final_m"] < 0.05
        assert m["psi_ta_max_pct"] < 0.02
    # beyond the paper: within 0.05 m and 1 deg of the goal, final Psi_0 below 0.1 %
    assert ours["attitude_error_final_deg"] < 1.0
    assert ours["psi0_final_pct"] < 0.1
    # the paper's laws alone keep a few degrees of attitude error under its b_m error
    assert paper["attitude_error_final_deg"] > 2.0 * ours["attitude_error_final_deg"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_pitch90_nutation_frequency_matches_eq_19(seed: int) -> None:
    m = run_scenario("pitch90", RunConfig(seed=seed))
    assert 120.0 <= m["nutation_peak_hz"] <= 360.0
    assert abs(m["nutation_deviation_pct"]) < 1.0
    # the line stands out: twice the band's largest PSD 5 Hz or more from it (the 500 - 2 spin line too);
    # 3.5-5.8 at seeds 0-6 (docs/measured.md)
    assert m["nutation_peak_ratio"] >= 2.0
    assert m["position_error_max_m"] < 0.1
    assert m["attitude_error_final_deg"] < 5.0
    assert m["u_gimbal_p99_after_1s_nm"] < 0.5


@pytest.mark.slow
def test_figure_r_tracks_within_the_paper_and_beats_its_altitude_error() -> None:
    m = run_scenario("figure-r", RunConfig(seed=0))
    assert m["psi0_max_pct"] < 1.5
    assert m["altitude_error_max_m"] < 0.03  # the paper: 0.0975
    assert m["psi_ta2_max_pct"] < 0.04


def test_gimbal_option_flies_the_step_with_axis_torques_held_in_the_gimbal_frame() -> None:
    m = run_scenario("step30", RunConfig(seed=4, duration=3.0, gimbal=True))
    assert m["actuators"] == "gimbal"
    assert m["position_error_final_m"] < 0.3 and m["attitude_error_final_deg"] < 5.0
    assert m["psi_ta_max_pct"] < 0.02
