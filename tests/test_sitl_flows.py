"""What PX4 users send, against the REAL two-process SITL, over seeds 1-3 with every default on (noise,
wind, parameter errors): MAVSDK takeoff, offboard position steps and land; a GCS link loss mid-mission;
one MAVSDK flight of a plain mission started on the ground, goto_location and RTL; one pymavlink flight
of SET_POSITION_TARGET_LOCAL_NED steps, DO_REPOSITION and an offboard loss.

The flights and their targets live in sim.harness.flows.flights (``tricopter flows`` flies them over
seeds and repetitions): each starts ``tricopter sitl`` on free ports, flies its client, stops the SITL
by its own pid and checks the stack's report (no failsafe announced unless the flow is one), the
plant's (``envelope_exceeded`` 0) and the flight's ULog (the TRUE attitude within 8 deg of the shaped
desired one, under 2 % of the TA axes saturated, the XL430 line kept, each target reached: NAV_ACC_RAD
and 2 deg held 1 s, on the vehicle's clock). The flights share one xdist group: never two side by side.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim.harness.flows.cli import table
from sim.harness.flows.flights import FLIGHTS

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("sitl_flows")]


def _has_mavsdk() -> bool:
    try:
        import mavsdk  # noqa: F401
    except Exception:
        return False
    return True


def _fly(name: str, tmp_path: Path, seed: int) -> None:
    fl = FLIGHTS[name](tmp_path, seed)
    (tmp_path / "flight.json").write_text(json.dumps(fl.summary(), indent=1) + "\n")  # for a later table
    print(f"\n[{fl.name}, seed {seed}; real-time factor {fl.report.get('real_time_factor')}]\n" + table([fl]))
    assert fl.flows, fl.failures
    assert not fl.failures, "\n".join(fl.failures)


@pytest.mark.timeout(900)
@pytest.mark.skipif(not _has_mavsdk(), reason="mavsdk not installed")
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mavsdk_takeoff_offboard_position_steps_and_land(tmp_path: Path, seed: int) -> None:
    _fly("offboard", tmp_path, seed)


@pytest.mark.timeout(900)
@pytest.mark.skipif(not _has_mavsdk(), reason="mavsdk not installed")
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_gcs_link_loss_mid_mission_holds_without_a_second_failsafe(tmp_path: Path, seed: int) -> None:
    _fly("link-loss", tmp_path, seed)


@pytest.mark.timeout(900)
@pytest.mark.skipif(not _has_mavsdk(), reason="mavsdk not installed")
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mavsdk_mission_from_the_ground_goto_location_and_rtl(tmp_path: Path, seed: int) -> None:
    _fly("mission", tmp_path, seed)


@pytest.mark.timeout(900)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_pymavlink_offboard_steps_reposition_and_offboard_loss(tmp_path: Path, seed: int) -> None:
    _fly("pymavlink", tmp_path, seed)


@pytest.mark.timeout(900)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_tricopter_gcs_full_pose_goto(tmp_path: Path, seed: int) -> None:
    _fly("gcs", tmp_path, seed)
