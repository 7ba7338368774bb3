"""What every flight log carries besides the topics: every parameter of the
stack's store with its default (changes in flight as PX4 logs them), the mission flown, and the
simulation's seed, true parameters and wind as ``sim_*`` info messages; for a scenario log, an
in-process stack + plant log and a two-process SITL log, read with pyulog and its CLI tools."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from flightstack.bus import InProcessBus
from flightstack.commander import CommanderParams
from flightstack.logger.feed import store_params
from flightstack.mission.items import MavCmd, MavFrame, MissionItem
from flightstack.model import PAPER_ERRORS, VehicleParams
from flightstack.paramtable import build_param_store
from flightstack.runtime import FlightStack, StackConfig
from sim.harness.logtools import log_info, mission_waypoints
from sim.harness.scenario import RunConfig, gains_with_overrides, make_scenario, run_scenario
from sim.node import PlantNode, PlantNodeConfig

BIG_SEED = 5_000_000_123  # above int32 and uint32: a campaign's seeds are this large
_BIN = Path(sys.executable).parent


def _f32(x: float) -> float:
    return float(np.float32(x))


def _cli(tool: str, *args: str) -> str:
    r = subprocess.run([str(_BIN / tool), *args], capture_output=True, text=True, timeout=60, check=True)
    return r.stdout


def _check_store_params(ulog: ULog, expected_values: dict, expected_defaults: dict) -> None:
    """Every parameter the store declares, with the value flown and its default (both bits)."""
    params = ulog.initial_parameters
    names = build_param_store().names()  # the store's declarations, not a list written here
    assert set(names) <= set(params), sorted(set(names) - set(params))
    for n in names:
        assert params[n] == pytest.approx(_f32(expected_values[n]), rel=1e-7), n
        assert type(params[n]) is (int if build_param_store().definition(n).ptype == "INT32" else float), n
    for bit in (0, 1):
        d = ulog.get_default_parameters(bit)
        for n in names:
            assert d[n] == pytest.approx(_f32(expected_defaults[n]), rel=1e-7), (bit, n)


def _check_cli(path: Path, seed: int) -> None:
    lines = _cli("ulog_params", str(path)).splitlines()
    listed = {ln.split(",")[0]: ln.split(",")[1] for ln in lines if ln}
    assert set(build_param_store().names()) <= set(listed)
    info = _cli("ulog_info", str(path))
    assert f" sim_seed: {seed}\n" in info
    for key in ("sim_true_m0", "sim_true_J", "sim_err_b_T", "sim_wind"):
        assert f" {key}: " in info, key


def _check_truth(ulog: ULog, seed: int, errors: dict, wind_prefix: str) -> None:
    info = ulog.msg_info_dict
    assert info["sim_seed"] == seed  # a uint64_t info: no int32 parameter holds it
    truth = VehicleParams()
    assert info["sim_true_m0"] == truth.m0 and info["sim_true_b_T"] == truth.b_T
    assert np.allclose(np.array(eval(info["sim_true_J"])), truth.J)  # noqa: S307 - a JSON list
    for name in ("m0", "m", "J0", "J", "r", "b_T", "b_m", "g"):
        assert info[f"sim_err_{name}"] == pytest.approx(errors.get(name, 0.0), abs=1e-12), name
    assert info["sim_wind"].startswith(wind_prefix), info["sim_wind"]


def test_scenario_log_carries_every_parameter_the_mission_and_the_truth(tmp_path: Path) -> None:
    out = tmp_path / "figure-r"
    cfg = RunConfig(seed=BIG_SEED, duration=0.1, gains_overrides={"pose.K_R": 45.0})
    run_scenario("figure-r", cfg, out_dir=out)
    path = out / "flight.ulg"
    ulog = ULog(str(path))
    assert not ulog.file_corruption
    # values: the store with this flight's gains (K_R overridden); defaults: the declared gains
    flown, _ = store_params(build_param_store(gains_with_overrides(cfg.gains_overrides), CommanderParams()))
    _, defaults = store_params(build_param_store())
    assert flown["TRI_KR"] == 45.0 and defaults["TRI_KR"] != 45.0
    _check_store_params(ulog, flown, defaults)
    assert ulog.initial_parameters["TA_UG_MAX"] == pytest.approx(0.8)  # the TA limits stay
    _check_truth(ulog, BIG_SEED, PAPER_ERRORS, "DefaultGust(scale=1.0")
    assert ulog.msg_info_dict["scenario"] == "figure-r" and ulog.msg_info_dict["sim_source"] == "scenario"
    # the mission: Appendix A.6's seven waypoints, in NED, whatever the flight's duration
    (run,) = mission_waypoints(ulog)
    wps = make_scenario("figure-r").waypoints
    assert len(run["x"]) == len(wps) == 7
    assert np.allclose(run["t_arrival"], [w.t for w in wps])
    assert np.allclose(run["x"], [w.x[1] for w in wps], atol=1e-6)  # north = ENU y
    assert np.allclose(run["y"], [w.x[0] for w in wps], atol=1e-6)
    assert np.allclose(run["z"], [-w.x[2] for w in wps], atol=1e-6)  # up is -z in NED
    ypr = np.degrees(np.stack([run["yaw"], run["pitch"], run["roll"]], axis=1))
    assert np.allclose(ypr, [w.h for w in wps], atol=1e-4)
    _check_cli(path, BIG_SEED)
    text = log_info(path)
    assert "sim_seed: 5000000123" in text and "Mission runs (1)" in text
    assert "the start differs in 1: TRI_KR = 45 (default 40)" in text


def test_ideal_scenario_log_says_no_errors_and_still_air(tmp_path: Path) -> None:
    run_scenario("hover", RunConfig(seed=7, ideal=True, duration=0.05), out_dir=tmp_path)
    ulog = ULog(str(tmp_path / "flight.ulg"))
    _check_truth(ulog, 7, {}, "ConstantWind([0.0, 0.0, 0.0])")
    assert ulog.msg_info_dict["sim_ideal"] is True or ulog.msg_info_dict["sim_ideal"] == 1
    (run,) = mission_waypoints(ulog)
    assert len(run["x"]) == 2 and np.allclose(run["z"], -0.0965)


def _mission() -> list[MissionItem]:
    return [MissionItem(seq=i, frame=MavFrame.LOCAL_NED, command=MavCmd.NAV_WAYPOINT, x=x, y=0.0, z=-1.0)
            for i, x in enumerate((0.0, 0.5))]


def test_stack_log_records_changes_in_flight_the_mission_and_the_plants_truth(tmp_path: Path) -> None:
    """The stack and the plant in one process on the in-process bus (as tests/test_stack.py): the
    plant's SimInfo reaches the stack's log over the bus; a parameter set at 3 s shows at 3 s."""
    bus = InProcessBus()
    node = PlantNode(bus, PlantNodeConfig(seed=BIG_SEED))
    stack = FlightStack(bus, StackConfig(hover=1.0, log_dir=str(tmp_path)))
    start_values, start_defaults = store_params(stack.param_store)
    t_set = t_mission = None
    for k in range(round(8.0 * 2000)):
        node.period(stack.on_bundle(node.bundle()))
        if k == 6000:
            assert stack.param_store.set("TRI_KR", 45.0)[0]
            t_set = stack.clock.now()
        if k == 12000:
            chk = stack.mission_store.replace(_mission())
            assert chk.ok, chk.text
            assert stack.supervision.mission_start(0)[0]
            t_mission = stack.clock.now()
    path = Path(stack.close()["log_file"])
    ulog = ULog(str(path))
    assert not ulog.file_corruption
    _check_store_params(ulog, start_values, start_defaults)
    t0 = ulog.start_timestamp
    changes = [(t, n, v) for t, n, v in ulog.changed_parameters if n == "TRI_KR"]
    assert len(changes) == 1 and changes[0][2] == 45.0
    assert abs((changes[0][0] - t0) * 1e-6 - t_set) <= 0.005  # within one logger period (4 ms)
    _check_truth(ulog, BIG_SEED, PAPER_ERRORS, "DefaultGust(")
    assert ulog.msg_info_dict["sim_source"] == "plant process"
    items = ulog.get_dataset("mission_item").data
    assert list(items["seq"]) == [0, 1] and np.allclose(items["x"], [0.0, 0.5])
    assert np.allclose(items["z"], -1.0) and list(items["command"]) == [int(MavCmd.NAV_WAYPOINT)] * 2
    assert set(items["plan_id"]) == {stack.mission_store.plan_id}
    assert abs(items["timestamp"][0] * 1e-6 - t_mission) <= 0.005
    (run,) = mission_waypoints(ulog)
    assert abs(run["t_log"][0] - t_mission) <= 0.005
    assert 0 in set(run["seq"]) and 1 in set(run["seq"])
    last = np.flatnonzero(run["seq"] == 1)[-1]
    assert run["x"][last] == pytest.approx(0.5, abs=1e-6) and run["z"][last] == pytest.approx(-1.0, abs=1e-6)
    # the 2 kHz call's stages timed in the log (task_timing, ~10 Hz, each record the runs of its
    # window): the estimator's, the vectoring group's and the output's
    names = [n[0] for n in ulog.msg_info_multiple_dict["task_timing_names"]]
    for stage in ("estimator", "vectoring", "output"):
        tt = ulog.get_dataset("task_timing", names.index(stage)).data
        assert len(tt["runs"]) > 50 and sum(tt["runs"]) > 0.9 * 16000, stage
        assert np.all(tt["exec_us_mean"] > 0.0) and np.all(tt["exec_us_max"] >= tt["exec_us_mean"]), stage
    _check_cli(path, BIG_SEED)


def test_two_process_sitl_log_carries_every_parameter_and_the_plants_truth(tmp_path: Path) -> None:
    """``tricopter sitl``: the plant process publishes its SimInfo on ``sim_info`` over zenoh and the
    stack's logger writes it; a ``--param`` set at start-up shows as a change at the start."""
    from sim.harness.sitl import SitlConfig, run_sitl

    logs = tmp_path / "logs"
    rep = run_sitl(SitlConfig(speed=None, duration=1.5, seed=BIG_SEED, report=str(tmp_path / "r.json"),
                              extra_stack_args=["--no-mavlink", "--log-dir", str(logs), "--param=TRI_KW=90"]))
    assert rep["exit_codes"] == {"plant": 0, "stack": 0}, rep.get("errors")
    (path,) = logs.rglob("*.ulg")
    ulog = ULog(str(path))
    values, defaults = store_params(build_param_store(None, CommanderParams()))
    # a start-up value (--param, PX4's 'param set' before start) is the flight's start value, not a change
    _check_store_params(ulog, {**values, "TRI_KW": 90.0}, defaults)
    assert ulog.changed_parameters == []
    _check_truth(ulog, BIG_SEED, PAPER_ERRORS, "DefaultGust(")
    _check_cli(path, BIG_SEED)
