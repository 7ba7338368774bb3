"""Logs over MAVLink (PX4's log transfer) against the real SITL: ``tricopter sim``, ``tricopter stack``
(``--log-dir``) and ``tricopter mavlink`` as three processes, the gcs library and ``tricopter-gcs`` as the
clients. Two finished logs are in the log folder before the start (seeded random bytes under PX4's
names); the stack adds the one it writes.

- the list: ids from 0, oldest first, time_utc from the names, the sizes of the files, the log being
  written last;
- a download over a clean link and one through a seeded relay that drops 10 % of the datagrams each way
  are byte-identical to the file on the vehicle (missing chunks asked for again, as QGC does);
- in flight (hovering), LOG_DATA comes at the armed rate, the telemetry rates stay within 10 % and no
  failsafe fires;
- MAVSDK's log_files plugin lists them and downloads one, byte-identical;
- ``tricopter-gcs logs list | download | erase``.
"""

from __future__ import annotations

import calendar
import random
import time
from pathlib import Path

import pytest

import gcs
from flightstack.logger.files import log_time_utc
from flightstack.mavlink.logs import RATE_ARMED
from sim.harness.mavlink_testing import LossyUdpProxy, SitlProcesses, free_udp_port

# one SITL for the module: its tests on one worker (one SITL start, not one per worker)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mavlink_logs")]
OLD = {"2026-01-01/10_00_00.ulg": 150_000, "2026-01-02/11_30_05.ulg": 40_001}


class Sitl(SitlProcesses):
    def __init__(self, folder: Path) -> None:
        self.logs = folder / "logs"
        rng = random.Random(7)
        for rel, n in OLD.items():
            p = self.logs / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(rng.randbytes(n))
        self.client_port = free_udp_port()
        self.proxy = LossyUdpProxy(self.client_port, loss=0.1, seed=3)
        super().__init__(folder, stack_args=("--log-dir", str(self.logs)),
                         gcs_port=self.proxy.vehicle_side_port)

    def close(self) -> None:
        super().close()
        self.proxy.close()


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    s = Sitl(tmp_path_factory.mktemp("logs"))
    yield s
    s.close()


def clean(s: Sitl) -> gcs.Vehicle:
    v = gcs.Vehicle(f"udpout:127.0.0.1:{s.gcs_listen}")
    try:
        v.wait_heartbeat(180.0)
    except gcs.GcsTimeoutError:
        v.close()
        pytest.fail(f"no heartbeat; logs:\n{s.log_tail()}")
    return v


def test_the_list_is_oldest_first_with_the_log_being_written_last(sitl) -> None:
    v = clean(sitl)
    entries = v.log_list()
    v.close()
    assert [e.id for e in entries] == list(range(len(OLD) + 1))
    for e, (rel, n) in zip(entries, OLD.items(), strict=False):
        assert e.size == n and e.time_utc == log_time_utc(rel) == calendar.timegm(
            time.strptime(rel[:-4], "%Y-%m-%d/%H_%M_%S"))
    current = entries[-1]
    assert current.time_utc > entries[-2].time_utc and current.size > 0


def test_downloads_over_a_clean_and_a_lossy_link_are_byte_identical(sitl, tmp_path) -> None:
    rel, n = next(iter(OLD.items()))
    want = (sitl.logs / rel).read_bytes()
    v = clean(sitl)
    dt = v.log_download(0, tmp_path / "clean.ulg", size=n)
    v.close()
    assert (tmp_path / "clean.ulg").read_bytes() == want
    lossy = gcs.Vehicle(f"udpin:127.0.0.1:{sitl.client_port}")
    lossy.wait_heartbeat(30.0)
    dropped0 = dict(sitl.proxy.dropped)
    dt_lossy = lossy.log_download(0, tmp_path / "lossy.ulg")
    lossy.close()
    assert (tmp_path / "lossy.ulg").read_bytes() == want
    assert sitl.proxy.dropped["to_client"] - dropped0["to_client"] > 100
    print(f"\n[download] {n} B: clean link {n / dt / 1e3:.1f} kB/s ({dt:.2f} s), 10 % lossy link "
          f"{n / dt_lossy / 1e3:.1f} kB/s ({dt_lossy:.2f} s)")


def test_in_flight_log_data_is_paced_and_the_telemetry_keeps_its_rates(sitl, tmp_path) -> None:
    v = clean(sitl)
    end = time.monotonic() + 120.0
    while True:
        try:
            v.arm()
            break
        except gcs.CommandDeniedError:
            if time.monotonic() > end:
                raise
            time.sleep(1.0)
    v.takeoff(1.0)
    time.sleep(4.0)

    def rates(window: float, during=None) -> dict[str, float]:
        """Messages per second: the streams on the vehicle's clock (time_boot_ms; the SITL's pace varies
        with the machine's load), LOG_DATA on the wall clock (it is paced on it)."""
        with v.expect(["ATTITUDE", "LOCAL_POSITION_NED", "LOG_DATA"]) as w:
            t0 = time.monotonic()
            if during is not None:
                during()
            got: dict[str, list[float]] = {}
            while (left := t0 + window - time.monotonic()) > 0:
                m = w.get(left)
                if m is not None:
                    got.setdefault(m.get_type(), []).append(getattr(m, "time_boot_ms", 0) / 1e3)
        out = {k: (len(ts) - 1) / (ts[-1] - ts[0]) for k, ts in got.items()
               if k != "LOG_DATA" and len(ts) > 1 and ts[-1] > ts[0]}
        out["n"] = {k: len(ts) for k, ts in got.items()}
        out["LOG_DATA"] = len(got.get("LOG_DATA", ())) / window
        return out

    before = rates(3.0)
    size = OLD["2026-01-02/11_30_05.ulg"]
    during = rates(3.0, lambda: v.send("log_request_data", v.target_system, v.target_component, 1, 0, size))
    v.send("log_request_end", v.target_system, v.target_component)
    texts = [txt for _t, sev, txt in list(v.texts) if sev <= 3]  # errors and worse: a failsafe's
    mode = v.mode
    v.land()
    v.close()
    print(f"\n[in flight] before {before}\n[in flight] during {during}")
    assert "ATTITUDE" in before and "ATTITUDE" in during, (before, during, sitl.log_tail())
    assert during["LOG_DATA"] == pytest.approx(RATE_ARMED, rel=0.15)
    for k in ("ATTITUDE", "LOCAL_POSITION_NED"):
        assert during[k] == pytest.approx(before[k], rel=0.10)
    assert not texts and mode in ("LOITER", "TAKEOFF", "AUTO.LOITER", "AUTO.TAKEOFF"), (texts, mode)


def test_mavsdk_log_files_lists_and_downloads(sitl, tmp_path) -> None:
    from sim.harness.flows.sitl import run_client

    out = run_client("mavsdk_logs", f"udpout://127.0.0.1:{sitl.gcs_listen}", "1", str(tmp_path / "m.ulg"),
                     timeout=200)
    rel, n = list(OLD.items())[1]
    assert [e[0] for e in out["entries"]][:2] == [0, 1] and out["entries"][1][2] == n, out
    assert out["download"] == "SUCCESS", out
    assert (tmp_path / "m.ulg").read_bytes() == (sitl.logs / rel).read_bytes()
    print(f"\n[mavsdk] entries {out['entries']}, log 1 in {out['seconds']:.2f} s")


def test_tricopter_gcs_logs_list_download_erase(sitl, tmp_path, capsys) -> None:
    from gcs import cli

    url = ["--connect", f"udpout:127.0.0.1:{sitl.gcs_listen}", "--timeout", "30"]
    assert cli.main([*url, "logs", "list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == len(OLD) + 1 and "2026-01-02 11:30:05" in out[1] and "40001 B" in out[1]
    assert cli.main([*url, "logs", "download", "1", "--out", str(tmp_path / "one.ulg")]) == 0
    assert (tmp_path / "one.ulg").read_bytes() == (sitl.logs / "2026-01-02/11_30_05.ulg").read_bytes()
    assert cli.main([*url, "logs", "erase"]) == 0
    capsys.readouterr()
    assert not (sitl.logs / "2026-01-01").exists() and len(list(sitl.logs.rglob("*.ulg"))) == 1
    assert cli.main([*url, "logs", "list"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 1  # the log being written
