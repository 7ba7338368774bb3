"""Campaigns (sim.harness.campaign): the spec, seeds and sampling, a small campaign on a LocalCluster
and against a real ``dask scheduler`` + ``dask worker``, a worker killed mid-campaign, resume after an
interrupt, replay of one run, and a bad spec refused naming the key. Short runs (0.5-1 s scenarios)."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sim.harness.campaign import (
    QUIET_SCHEDULER,
    TARGETS,
    SpecError,
    evaluate_targets,
    load_spec,
    read_runs,
    replay,
    run_campaign,
    run_seed,
    sample_conditions,
    spec_from_dict,
)

REPO = Path(__file__).resolve().parent.parent
DASK = Path(sys.executable).parent / "dask"
if not DASK.exists():
    DASK = Path(shutil.which("dask") or DASK)


@pytest.fixture(scope="module")
def client():
    """A LocalCluster of two single-threaded worker processes. allowed-failures = 0: Dask itself never
    reruns a task whose worker died, so what keeps the results is the campaign's own resubmission."""
    import dask
    from distributed import Client, LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.CRITICAL, scheduler_kwargs=QUIET_SCHEDULER)
        c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def small(client, tmp_path_factory):
    """4 runs of step30 (0.5 s) over the default spec: (out dir, summary)."""
    out = tmp_path_factory.mktemp("small")
    summary = run_campaign("step30", 4, out, seed=11, duration=0.5, client=client, progress=False)
    return out, summary


# --- spec and sampling (no cluster) ---------------------------------------------------------------------


def test_default_spec_is_the_papers_errors_and_sampling_depends_only_on_seed_and_run() -> None:
    spec = load_spec()
    paper = {"b_T": -0.10, "b_m": -0.32, "m0": -0.10, "m": 0.034, "J": 0.33}
    for name, e in paper.items():
        d = spec.quantities[f"err.{name}"]
        assert d.kind == "uniform"
        assert 0.5 * (d.params["low"] + d.params["high"]) == pytest.approx(e)  # the paper's, centred
    fixed = load_spec(REPO / "sim/harness/campaigns/paper.yaml")
    assert {k[4:]: d.to_json() for k, d in fixed.quantities.items() if k.startswith("err.")} == paper
    assert fixed.varied == []
    a = sample_conditions(spec, 5, 3)
    assert a == sample_conditions(spec, 5, 3)
    assert a["seed"] == run_seed(5, 3) == a["noise_seed"]
    assert a != sample_conditions(spec, 5, 4) and a != sample_conditions(spec, 6, 3)
    seeds = {run_seed(5, k) for k in range(200)}
    assert len(seeds) == 200
    # a quantity's draw does not depend on the other quantities of the spec
    other = spec_from_dict({"errors": {"b_m": {"dist": "uniform", "low": -0.48, "high": -0.16}}})
    assert sample_conditions(other, 5, 3)["err.b_m"] == a["err.b_m"]
    toml = load_spec(REPO / "sim/harness/campaigns/envelope.toml")
    assert "gain.pose.K_R" in toml.varied and "paper_laws" in toml.varied


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"erorrs": {}}, "erorrs"),
        ({"errors": {"b_m": {"dist": "uniform", "low": -0.4}}}, "errors.b_m.high"),
        ({"errors": {"b_x": 0.1}}, "errors.b_x"),
        ({"errors": {"m0": {"dist": "gauss", "mean": 0, "sd": 1}}}, "errors.m0.dist"),
        ({"errors": {"m0": {"dist": "normal", "mean": 0.0, "sd": 0.5}}}, "errors.m0"),  # may draw <= -1
        ({"errors": {"J": "big"}}, "errors.J"),
        ({"wind": {"scale": -1.0}}, "wind.scale"),
        ({"wind": {"profile": "hurricane"}}, "wind.profile"),
        ({"gains": {"pose.K_Z": 1.0}}, "gains.pose.K_Z"),
        ({"gains": {"pose": {"K_R": {"dist": "uniform", "low": -5.0, "high": 50.0}}}}, "gains.pose.K_R"),
        ({"noise": {"seed": -3}}, "noise.seed"),
        ({"paper_laws": "yes"}, "paper_laws"),
    ],
)
def test_a_bad_spec_is_refused_naming_the_key(data, key) -> None:
    with pytest.raises(SpecError, match=f"spec: {key.replace('.', '[.]')}"):
        spec_from_dict(data)


def test_cli_refuses_a_bad_spec_before_any_run(tmp_path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("errors:\n  b_m: {dist: uniform, low: -0.4, hihg: 0.0}\n")
    out = tmp_path / "c"
    cmd = [sys.executable, "-m", "sim.harness.cli", "campaign", "hover", "--runs", "2", "--out", str(out),
           "--vary", str(bad)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "errors.b_m.hihg" in proc.stderr
    assert not out.exists()  # nothing started


def test_targets_follow_the_scenario_issue() -> None:
    good = {"position_error_final_m": 0.01, "psi_ta_max_pct": 0.001, "attitude_error_final_deg": 0.5,
            "psi0_final_pct": 0.01}
    assert evaluate_targets("step30", good)[:2] == (True, True)
    assert evaluate_targets("step30", {**good, "attitude_error_final_deg": 3.0})[:2] == (True, False)
    assert evaluate_targets("step30", {**good, "position_error_final_m": float("nan")})[:2] == (False, False)
    p90 = {"nutation_deviation_pct": -0.6, "nutation_peak_ratio": 4.0, "position_error_max_m": 0.05,
           "attitude_error_final_deg": 1.0, "u_gimbal_p99_after_1s_nm": 0.3}
    assert evaluate_targets("pitch90", p90)[:2] == (True, True)
    assert evaluate_targets("pitch90", {**p90, "nutation_deviation_pct": -1.2})[0] is False
    assert evaluate_targets("pitch90", {**p90, "nutation_peak_ratio": 1.5})[0] is False  # the line stands out
    assert evaluate_targets("pitch90", {**p90, "nutation_peak_ratio": 0.0})[0] is False
    assert set(TARGETS) == {"step30", "pitch90", "figure-r", "hover"}


# --- on a LocalCluster ----------------------------------------------------------------------------------


def test_small_campaign_on_a_local_cluster(small) -> None:
    out, s = small
    assert (s["runs"], s["completed"], s["failed"], s["pending"]) == (4, 4, 0, 0)
    for key in ("success_rate", "success_rate_beyond", "percentiles", "target_pass_rate", "timing"):
        assert key in s
    assert 0.0 <= s["success_rate_beyond"] <= s["success_rate"] <= 1.0
    assert s["percentiles"]["psi_ta_max_pct"]["n"] == 4
    assert s["timing"]["workers"] == 2
    assert json.loads((out / "summary.json").read_text())["completed"] == 4
    _, rows = read_runs(out / "runs.csv")
    assert sorted(r["run"] for r in rows) == [0, 1, 2, 3]
    spec = load_spec()
    for r in rows:
        assert r["status"] == "ok" and r["attempts"] == 1
        assert r["seed"] == run_seed(11, r["run"])
        cond = sample_conditions(spec, 11, r["run"])
        assert {k: r[k] for k in cond} == cond  # the sampled conditions, written exactly
        assert -0.48 <= r["err.b_m"] <= -0.16
        assert r["sim_seconds"] == 0.5
    assert len({r["worker"] for r in rows}) >= 1
    assert (out / "envelope.png").stat().st_size > 0 and (out / "distributions.png").stat().st_size > 0
    assert not (out / "runs").exists()  # no per-run outputs unless --keep-runs


def test_replay_of_one_run_reproduces_its_metrics_exactly(small, tmp_path) -> None:
    out, _ = small
    metrics, row, mismatches = replay(out / "runs.csv", 2, out_dir=tmp_path / "r2")
    assert mismatches == {}
    for key in ("psi0_max_pct", "position_error_final_m", "psi_ta_max_pct", "u_gimbal_max_nm",
                "spin_mean_rad_s"):
        assert metrics[key] == row[key]
    assert (tmp_path / "r2" / "timeseries.npz").exists()


def test_resume_after_an_interrupt_runs_only_the_missing_runs(client, tmp_path) -> None:
    seen: list[int] = []

    def interrupt_after_two(row) -> None:
        seen.append(row["run"])
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign("hover", 4, tmp_path, seed=3, duration=0.5, client=client, progress=False,
                     on_result=interrupt_after_two, plots=False)
    first = (tmp_path / "runs.csv").read_text()
    assert sorted(r["run"] for r in read_runs(tmp_path / "runs.csv")[1]) == sorted(seen)
    partial = json.loads((tmp_path / "summary.json").read_text())
    assert (partial["completed"], partial["pending"]) == (2, 2)

    again: list[int] = []
    s = run_campaign("hover", 4, tmp_path, seed=3, duration=0.5, client=client, progress=False,
                     on_result=lambda row: again.append(row["run"]), plots=False)
    assert sorted(again) == sorted(set(range(4)) - set(seen))
    assert (s["completed"], s["skipped_already_done"], s["sessions"]) == (4, 2, 2)
    assert (tmp_path / "runs.csv").read_text().startswith(first)  # the earlier rows untouched
    assert sorted(r["run"] for r in read_runs(tmp_path / "runs.csv")[1]) == [0, 1, 2, 3]
    # nothing left: a third call runs nothing; another seed in the same directory is refused
    assert run_campaign("hover", 4, tmp_path, seed=3, duration=0.5, client=client, progress=False,
                        plots=False)["skipped_already_done"] == 4
    with pytest.raises(SpecError, match="seed"):
        run_campaign("hover", 4, tmp_path, seed=4, duration=0.5, client=client, progress=False)


def test_a_worker_killed_mid_campaign_loses_no_run(client, tmp_path) -> None:
    pids = client.run(os.getpid)
    killed: dict[str, object] = {}

    def executing(dask_worker=None) -> list[str]:
        return [str(ts.key) for ts in dask_worker.state.executing]

    def killer() -> None:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not killed:
            for addr, pid in pids.items():
                try:
                    keys = client.run(executing, workers=[addr]).get(addr, [])
                except Exception:
                    continue
                if any("-run" in k for k in keys):
                    os.kill(pid, signal.SIGKILL)
                    killed.update(addr=addr, keys=keys)
                    return
            time.sleep(0.01)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    s = run_campaign("hover", 4, tmp_path, seed=8, duration=1.0, client=client, progress=False, plots=False)
    th.join(timeout=5)
    assert killed, "no run was seen executing"
    assert (s["completed"], s["failed"]) == (4, 0)
    rows = read_runs(tmp_path / "runs.csv")[1]
    assert sorted(r["run"] for r in rows) == [0, 1, 2, 3]
    lost = [int(k.split("-run")[1].split("-")[0]) for k in killed["keys"]]
    for r in rows:
        if r["run"] in lost:
            assert r["attempts"] == 2  # resubmitted by the campaign (Dask's allowed-failures is 0)
    client.wait_for_workers(2, timeout=60)  # the nanny restarts the killed worker


def test_a_run_failing_twice_is_recorded_with_its_error(client, tmp_path) -> None:
    # a valid gains file whose vectoring period the plant step does not divide: every attempt raises
    # inside the run (a result, not a lost task)
    bad = tmp_path / "bad"
    spec = spec_from_dict({"gains": {"rates.vectoring_hz": 1500.0, "rates.pose_hz": 500.0}})
    s = run_campaign("hover", 1, bad, seed=0, duration=0.5, client=client, progress=False, plots=False,
                     spec=spec)
    assert (s["completed"], s["failed"]) == (0, 1)
    (row,) = read_runs(bad / "runs.csv")[1]
    assert row["status"] == "failed" and row["attempts"] == 2
    assert "dt" in row["error"] and s["failures"][0]["error"] == row["error"]


# --- against a real scheduler and worker ---------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.fixture
def real_cluster(tmp_path):
    """``dask scheduler`` and one ``dask worker`` on loopback; both process groups killed at teardown."""
    from distributed import Client

    if not DASK.exists():
        pytest.skip("no dask command line (dask scheduler / dask worker) next to this Python")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    log = open(tmp_path / "dask.log", "w")
    procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], cwd=REPO, stdout=log, stderr=log, start_new_session=True)]
    try:
        procs.append(subprocess.Popen([str(DASK), "worker", addr, "--nworkers", "1", "--nthreads", "1",
                                       "--no-dashboard", "--host", "127.0.0.1"], cwd=REPO, stdout=log,
                                      stderr=log, start_new_session=True))
        with Client(addr, timeout="60s") as c:
            c.wait_for_workers(1, timeout=60)
        yield addr
    finally:
        for p in reversed(procs):
            _stop(p)
        log.close()


def test_campaign_and_replay_against_a_real_scheduler(real_cluster, tmp_path) -> None:
    out = tmp_path / "c"
    cli = [sys.executable, "-m", "sim.harness.cli"]
    proc = subprocess.run(cli + ["campaign", "hover", "--runs", "3", "--out", str(out), "--seed", "5",
                                 "--duration", "0.5", "--scheduler", real_cluster, "--no-progress"],
                          capture_output=True, text=True, timeout=180, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    head = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (head["completed"], head["failed"], head["timing"]["workers"]) == (3, 0, 1)
    _, rows = read_runs(out / "runs.csv")
    assert sorted(r["run"] for r in rows) == [0, 1, 2]
    cmd = cli + ["scenario", "hover", "--replay", str(out / "runs.csv"), "--run", "1",
                 "--out", str(tmp_path / "r1")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "every metric equals" in proc.stderr
    m = json.loads((tmp_path / "r1" / "metrics.json").read_text())
    (row,) = [r for r in rows if r["run"] == 1]
    assert m["position_error_max_m"] == row["position_error_max_m"]
    assert m["seed"] == row["noise_seed"] == run_seed(5, 1)
