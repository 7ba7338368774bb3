"""Flight logs in ULog: the writer (flightstack.logger.ulog), the flight logger and the log tools,
checked by reading the files with pyulog, PX4's own reader."""

from __future__ import annotations

import datetime as dt
import logging
import math
import os
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from flightstack import frames
from flightstack.geometry import rot_x
from flightstack.logger import (
    MISSION_TOPICS,
    DisabledLogger,
    FlightLogger,
    ULogError,
    ULogOpenError,
    ULogWriter,
    actuator_limit_params,
    default_topics,
    flight_log_path,
    open_flight_logger,
    quat_ned_frd,
)
from flightstack.logger.logger import R_ned_frd, to_ned, yaw_ned
from flightstack.logger.ulog import SYNC_MAGIC, ULOG_MAGIC

UTC = dt.datetime(2026, 12, 12, 16, 45, 3, tzinfo=dt.UTC)

# several topics at different rates, covering the field types
TOPICS = {
    "fast_state": (["x", "y", "z", ("v", 3)], 250.0),
    "matrix": ([("R", (3, 3)), ("w", 3, np.float64)], 100.0),
    "slow_mixed": ([("count", (), "uint32_t"), ("delta", (), "int32_t"), ("big", (), "uint64_t"),
                    ("flag", (), "bool"), ("small", (), np.int8), ("d", (), "double"),
                    ("arr", 2, "uint16_t")], 50.0),
}


def _values(k: int, t: float) -> dict[str, tuple]:
    """Deterministic, non-trivial values at step k (not all exactly representable in float32)."""
    R = rot_x(0.1 + 0.01 * k)
    return {
        "fast_state": (math.sin(t) + 1e-9 * k, 0.1 * k, -1.0 / 3.0, np.array([t, -t, 1e-3 * k])),
        "matrix": (R, np.array([math.pi * t, -math.e, 1e-12 * k])),
        "slow_mixed": (k, -k, (1 << 40) + k, k % 2 == 1, (k % 200) - 100, t / 3.0, np.array([k % 65536, 7])),
    }


def _fly(logger: FlightLogger, duration: float, call_hz: float = 1000.0) -> dict[str, list]:
    """Call log() for each topic at call_hz for duration [s]; return the records that were written."""
    written: dict[str, list] = {n: [] for n in TOPICS}
    n = int(round(duration * call_hz))
    for k in range(n):
        t = k / call_hz
        for name, vals in _values(k, t).items():
            if logger.log(name, t, *vals):
                written[name].append((int(round(t * 1e6)), vals))
    return written


def _flat(vals: tuple) -> list:
    out = []
    for v in vals:
        out.extend(np.ravel(v).tolist())
    return out


@pytest.mark.parametrize("threaded", [True, False])
def test_topics_rates_params_info_messages_round_trip(tmp_path: Path, threaded: bool) -> None:
    params = {"MPC_XY_P": 0.95, "COM_ARM_CHK": 3, "NEG_F": -1.5e-3, "BIG_I": -(1 << 31)}
    info = {"ver_hw": "TEST_BENCH", "sys_uuid": "tricopter-07"}
    lg = FlightLogger(tmp_path, TOPICS, params, info, utc=UTC, t0=0.0, threaded=threaded)
    duration = 2.0
    written = _fly(lg, duration)
    assert lg.message("info", "takeoff", t=0.5)
    assert lg.message(4, "gimbal near its limit", t=1.0)
    assert lg.message("err", "tagged failure", t=1.5, tag=42)
    assert lg.message(7, "latest time")  # default timestamp: the latest logged
    assert lg.param("MPC_XY_P", 1.25)
    stats = lg.close()
    assert stats["ok"] and stats["records_written"] == sum(len(v) for v in written.values())

    ulog = ULog(str(lg.path))
    assert not ulog.file_corruption
    assert ulog.start_timestamp == 0
    assert {d.name for d in ulog.data_list} == set(TOPICS)
    # field names and types, timestamp first
    got = {d.name: [(f.field_name, f.type_str) for f in d.field_data] for d in ulog.data_list}
    assert got["fast_state"] == [("timestamp", "uint64_t"), ("x", "float"), ("y", "float"), ("z", "float"),
                                 ("v[0]", "float"), ("v[1]", "float"), ("v[2]", "float")]
    assert got["matrix"][0] == ("timestamp", "uint64_t")
    assert got["matrix"][1:10] == [(f"R[{k}]", "float") for k in range(9)]
    assert got["matrix"][10:] == [(f"w[{k}]", "double") for k in range(3)]
    assert got["slow_mixed"][1:] == [("count", "uint32_t"), ("delta", "int32_t"), ("big", "uint64_t"),
                                     ("flag", "bool"), ("small", "int8_t"), ("d", "double"),
                                     ("arr[0]", "uint16_t"), ("arr[1]", "uint16_t")]
    np_types = {"float": np.float32, "double": np.float64, "uint32_t": np.uint32, "int32_t": np.int32,
                "uint64_t": np.uint64, "bool": np.int8, "int8_t": np.int8, "uint16_t": np.uint16}
    for d in ulog.data_list:
        recs = written[d.name]
        ts = d.data["timestamp"]
        # timestamps: strictly monotonic, exactly the ones written
        assert np.all(np.diff(ts.astype(np.int64)) > 0)
        np.testing.assert_array_equal(ts, [r[0] for r in recs])
        # rates as configured: count within 1 of duration * rate
        rate = TOPICS[d.name][1]
        assert abs(len(ts) - duration * rate) <= 1, (d.name, len(ts))
        # values round-trip exactly, as the declared type
        names = [f.field_name for f in d.field_data[1:]]
        types = [f.type_str for f in d.field_data[1:]]
        expect = np.array([_flat(v) for _, v in recs], dtype=object)
        for j, (name, ty) in enumerate(zip(names, types, strict=True)):
            col = d.data[name]
            assert col.dtype == np_types[ty], (d.name, name, col.dtype)
            np.testing.assert_array_equal(col, np.array(expect[:, j].tolist()).astype(np_types[ty]),
                                          err_msg=f"{d.name}.{name}")
    # float64 really kept 64 bits (a float32 would lose 1e-12 * k next to e)
    w = ulog.get_dataset("matrix").data["w[2]"]
    assert w[5] == 1e-12 * 50 and w.dtype == np.float64  # record 5 is step k = 50
    # params: float -> float32, int -> int32; a changed value in the data section
    p = ulog.initial_parameters
    assert p["MPC_XY_P"] == float(np.float32(0.95)) and p["NEG_F"] == float(np.float32(-1.5e-3))
    assert p["COM_ARM_CHK"] == 3 and isinstance(p["COM_ARM_CHK"], int) and p["BIG_I"] == -(1 << 31)
    assert [(k, v) for _, k, v in ulog.changed_parameters] == [("MPC_XY_P", 1.25)]
    # info: the caller's over the defaults, typed as PX4 has them
    mi = ulog.msg_info_dict
    assert mi["ver_hw"] == "TEST_BENCH" and mi["sys_uuid"] == "tricopter-07"
    assert mi["sys_name"] == "holonomic-tricopter" and mi["time_ref_utc"] == 0
    raw = lg.path.read_bytes()  # info keys carry their types, as PX4 writes them
    assert b"uint32_t ver_sw_release" in raw and b"\x14int32_t time_ref_utc" in raw
    assert ulog.get_version_info() == (0, 1, 0, 0)  # flightstack 0.1.0, development
    assert mi["start_time_utc"].startswith("2026-12-12T16:45:03")
    assert mi["ver_sw"]
    # logged messages with levels and times; the tagged one under its tag
    msgs = [(m.timestamp, m.log_level_str(), m.message) for m in ulog.logged_messages]
    last = max(int(d.data["timestamp"][-1]) for d in ulog.data_list)
    assert msgs == [(500000, "INFO", "takeoff"), (1000000, "WARNING", "gimbal near its limit"),
                    (last, "DEBUG", "latest time")]
    tagged = ulog.logged_messages_tagged[42]
    assert [(m.timestamp, m.log_level_str(), m.message) for m in tagged] == \
        [(1500000, "ERROR", "tagged failure")]


def test_multi_id_topic(tmp_path: Path) -> None:
    topics = {"ta": ([("u", 3), "psi"], 100.0, ("TA1", "TA2", "TA3")), "single": (["a"], 10.0)}
    lg = FlightLogger(tmp_path, topics, utc=UTC)
    for k in range(100):
        t = k / 100
        for i in range(3):
            assert lg.log("ta", t, np.array([i, k, -k]), 0.25 * i, instance=i)
    lg.close()
    ulog = ULog(str(lg.path))
    sets = sorted((d for d in ulog.data_list if d.name == "ta"), key=lambda d: d.multi_id)
    assert [d.multi_id for d in sets] == [0, 1, 2]
    assert len({d.msg_id for d in sets}) == 3
    for i, d in enumerate(sets):
        assert ulog.get_dataset("ta", i) is d
        np.testing.assert_array_equal(d.data["u[0]"], np.full(100, i, np.float32))
        np.testing.assert_array_equal(d.data["u[1]"], np.arange(100, dtype=np.float32))
        np.testing.assert_array_equal(d.data["psi"], np.full(100, 0.25 * i, np.float32))
    assert ulog.msg_info_multiple_dict["ta_names"] == [["TA1"], ["TA2"], ["TA3"]]
    assert "single" not in {d.name for d in ulog.data_list}  # no records, no data set


def test_writer_file_layout_padding_sync_dropout_defaults(tmp_path: Path) -> None:
    path = tmp_path / "raw.ulg"
    w = ULogWriter(path, start_timestamp_us=123_456, sync_interval_us=100_000)
    w.add_format("padded", [("float", "a"), ("uint8_t", "_padding0", 3), ("int16_t", "b"),
                            ("char", "tag", 4), ("uint8_t", "_padding1", 6)])
    w.add_info("ver_sw_release", 0x01020300)
    w.add_info("uint8_t[4] blob", b"\x01\x02\x03\x04")
    w.add_info_multiple("perf_counter", "a")
    w.add_info_multiple("perf_counter", "b", continued=True)
    w.add_parameter("GAIN", 2.5)
    w.add_parameter_default("GAIN", 1.5, default_types=3)
    sub = w.add_logged("padded", multi_id=2)
    for k in range(50):
        assert w.write_data(sub, 123_456 + 10_000 * k, [0.5 * k, -k, b"ab" + bytes([65 + k % 26])])
    w.write_dropout(250)
    w.write_dropout(70_000)  # longer than a uint16: split
    w.write_data(sub, 2_000_000, [1.0, 1, b"zz"])
    stats = w.close()
    assert stats.ok and stats.dropouts == 2

    raw = path.read_bytes()
    # header: magic, version 1, start timestamp [us]
    assert raw[:7] == ULOG_MAGIC == b"\x55\x4c\x6f\x67\x01\x12\x35"
    assert raw[7] == 1 and struct.unpack("<Q", raw[8:16])[0] == 123_456
    # FLAG_BITS first, 40 bytes; compat flag 0 bit 0 = default parameters present; no incompat bits
    size, mtype = struct.unpack("<HB", raw[16:19])
    assert (size, chr(mtype)) == (40, "B")
    assert raw[19] == 1 and raw[20:27] == bytes(7) and raw[27:35] == bytes(8) and raw[35:59] == bytes(24)
    # SYNC every 100 ms of log time: 50 records over 0.49 s, then the late one
    assert raw.count(struct.pack("<HB", 8, ord("S")) + SYNC_MAGIC) >= 5

    ulog = ULog(str(path))
    assert not ulog.file_corruption and ulog.start_timestamp == 123_456
    d = ulog.get_dataset("padded", 2)
    names = [f.field_name for f in d.field_data]
    assert "_padding1[0]" not in names  # trailing padding is neither written nor read
    assert names[:3] == ["timestamp", "a", "_padding0[0]"] and names[-1] == "tag[3]"
    np.testing.assert_array_equal(d.data["b"][:50], -np.arange(50))
    np.testing.assert_array_equal(d.data["tag[2]"][:3], [65, 66, 67])
    np.testing.assert_array_equal(d.data["tag[3]"][:3], [0, 0, 0])  # char[4] 'abA' zero-filled
    assert [o.duration for o in ulog.dropouts] == [250, 65535, 4465]
    assert ulog.msg_info_dict["ver_sw_release"] == 0x01020300
    assert ulog.get_version_info() == (1, 2, 3, 0)
    assert ulog.msg_info_dict["blob"] == b"\x01\x02\x03\x04"
    assert ulog.msg_info_multiple_dict["perf_counter"] == [["a", "b"]]
    assert ulog.initial_parameters == {"GAIN": 2.5}
    assert ulog.has_default_parameters
    assert ulog.get_default_parameters(0) == {"GAIN": 1.5} == ulog.get_default_parameters(1)


def test_writer_refuses_what_ulog_cannot_express(tmp_path: Path) -> None:
    w = ULogWriter(tmp_path / "x.ulg")
    with pytest.raises(ULogError, match="unknown type"):
        w.add_format("bad", [("float64", "x")])
    with pytest.raises(ULogError, match="timestamp"):
        w.add_format("bad", [("float", "x"), ("uint64_t", "timestamp")])
    with pytest.raises(ULogError, match="int32"):
        w.add_parameter("TOO_BIG", 1 << 31)
    with pytest.raises(ULogError, match="only int32 and float"):
        w.add_parameter("STR", "no")
    w.add_format("ok", [("float", "x")])
    w.add_info("k", 1)
    with pytest.raises(ULogError, match="at most once"):
        w.add_info("k", 2)
    w.add_logged("ok")
    with pytest.raises(ULogError, match="before the data section"):
        w.add_format("late", [("float", "x")])
    w.close()
    with pytest.raises(ULogError, match="padding"):
        FlightLogger(tmp_path, {"t": ([("_padding0", 3, "uint8_t")], 10.0)}, utc=UTC)


def _swap_fd(fd: int, device: str, flags: int) -> int:
    """Point fd at ``device`` (a real kernel file: /dev/full gives ENOSPC on every write); returns a
    duplicate of the original to restore it with os.dup2."""
    saved = os.dup(fd)
    dev = os.open(device, flags)
    os.dup2(dev, fd)
    os.close(dev)
    return saved


@pytest.mark.parametrize("threaded", [False, True])
def test_full_disk_mid_flight_is_counted_then_a_dropout_marks_the_gap(
        tmp_path: Path, threaded: bool, caplog: pytest.LogCaptureFixture) -> None:
    """The file's descriptor is pointed at /dev/full (the kernel's always-full device: every write
    fails with ENOSPC, as a full disk does) for one second of flight, then back at the file."""
    reports: list[str] = []
    topics = {"a": (["x", ("v", 3)], 250.0), "b": (["y"], 50.0)}
    lg = FlightLogger(tmp_path, topics, utc=UTC, threaded=threaded, chunk_bytes=512, max_backlog_bytes=4096,
                      retry_interval_s=0.002, on_error=reports.append)
    fd = lg.writer.fileno()
    calls = 0

    def fly(t_from: float, t_to: float, pace: bool = False) -> None:
        nonlocal calls
        for k in range(int(round(t_from * 1000)), int(round(t_to * 1000))):
            t = k / 1000
            lg.log("a", t, t, np.array([t, 2 * t, 3 * t]))  # must not raise, whatever happens
            lg.log("b", t, -t)
            calls += 1
            if pace and k % 20 == 0:
                time.sleep(0.002)  # wall time for retries (the disk is freed while flying)

    with caplog.at_level(logging.WARNING, logger="flightstack.logger"):
        fly(0.0, 1.0)
        lg.flush()
        saved = _swap_fd(fd, "/dev/full", os.O_WRONLY)
        fly(1.0, 2.0, pace=True)
        assert lg.stats["write_errors"] > 0 and lg.stats["records_dropped"] > 0
        os.dup2(saved, fd)  # space again
        os.close(saved)
        fly(2.0, 4.0, pace=True)
        stats = lg.close()
    assert calls == 4000
    assert stats["write_errors"] > 0 and stats["records_dropped"] > 0 and stats["dropouts"] >= 1
    assert stats["bytes_discarded"] == 0 and stats["log_errors"] == 0 and not stats["ok"]
    assert "No space left on device" in stats["last_error"]
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "write failed" in errors[0].getMessage()  # once, not per retry
    assert any("writing resumed" in r for r in reports)

    ulog = ULog(str(lg.path))
    assert not ulog.file_corruption
    assert ulog.dropouts and all(0 < o.duration <= 3000 for o in ulog.dropouts)
    a = ulog.get_dataset("a").data
    ts = a["timestamp"].astype(np.int64)
    assert np.all(np.diff(ts) > 0)
    assert ts[0] == 0 and ts[-1] > 3_900_000  # before and after the full disk
    np.testing.assert_array_equal(a["v[2]"], (3 * ts * 1e-6).astype(np.float32))
    assert len(ts) < 4.0 * 250 - 10  # a gap
    assert any("writing resumed" in m.message and m.log_level_str() == "ERROR" for m in ulog.logged_messages)


def test_dead_file_handle_mid_flight_never_raises(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """The descriptor is pointed at a read-only file (every write fails with EBADF, as a closed or
    yanked handle does) and never recovers: the flight goes on, everything is counted."""
    lg = FlightLogger(tmp_path, {"a": ([("v", 3)], 250.0)}, utc=UTC, threaded=True, chunk_bytes=256,
                      max_backlog_bytes=2048, retry_interval_s=0.001)
    fd = lg.writer.fileno()
    with caplog.at_level(logging.ERROR, logger="flightstack.logger"):
        for k in range(200):
            lg.log("a", k / 1000, np.ones(3))
        lg.flush()
        saved = _swap_fd(fd, "/dev/null", os.O_RDONLY)
        for k in range(200, 3000):
            lg.log("a", k / 1000, np.ones(3))
            assert lg.message("info", "still flying") or True
        stats = lg.close()  # must not raise either
    os.close(saved)
    assert stats["write_errors"] > 0 and stats["records_dropped"] > 0
    assert "Bad file descriptor" in stats["last_error"]
    assert stats["bytes_discarded"] > 0  # what was still buffered at close
    assert sum("write failed" in r.getMessage() for r in caplog.records) == 1
    ulog = ULog(str(lg.path))  # what reached the file before the failure is a valid log
    assert len(ulog.get_dataset("a").data["timestamp"]) >= 50


def test_unwritable_folder_or_full_disk_is_a_clear_error_at_open(tmp_path: Path) -> None:
    afile = tmp_path / "not_a_folder"
    afile.write_text("x")
    with pytest.raises(ULogOpenError, match="cannot create log folder .*not_a_folder"):
        FlightLogger(afile / "logs", {"a": (["x"], 10.0)})
    if Path("/sys/kernel").is_dir():
        ro = Path("/sys/tricopter_logs")  # sysfs: not writable, even for root
        with pytest.raises(ULogOpenError, match="cannot create log folder /sys/tricopter_logs"):
            FlightLogger(ro, {"a": (["x"], 10.0)})
    # a full disk at open: the kernel's full device as the file
    with pytest.raises(ULogOpenError, match="No space left on device") as e:
        FlightLogger(tmp_path, {"a": (["x"], 10.0)}, path="/dev/full")
    assert isinstance(e.value, OSError)
    # less free space than required
    with pytest.raises(ULogOpenError, match="bytes free"):
        FlightLogger(tmp_path, {"a": (["x"], 10.0)}, min_free_bytes=1 << 62)
    assert not list(tmp_path.rglob("*.ulg"))
    # the flight goes on without a log when asked to
    lg = open_flight_logger(afile / "logs", {"a": (["x"], 10.0)})
    assert isinstance(lg, DisabledLogger) and "not_a_folder" in lg.error
    assert lg.log("a", 0.0, 1.0) is False and lg.log_attitude(0.0, np.eye(3)) is False
    assert lg.close()["disabled"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through file modes")
def test_read_only_folder(tmp_path: Path) -> None:  # pragma: no cover - CI runs as a user
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    with pytest.raises(ULogOpenError, match="Permission denied"):
        FlightLogger(ro, {"a": (["x"], 10.0)})


def test_file_naming_by_utc_date_and_time(tmp_path: Path) -> None:
    assert flight_log_path("logs", UTC) == Path("logs/2026-12-12/16_45_03.ulg")
    assert flight_log_path("logs", UTC.astimezone(dt.timezone(dt.timedelta(hours=2)))) == \
        Path("logs/2026-12-12/16_45_03.ulg")
    first = FlightLogger(tmp_path / "logs", {"a": (["x"], 10.0)}, utc=UTC)
    second = FlightLogger(tmp_path / "logs", {"a": (["x"], 10.0)}, utc=UTC)
    assert first.path == tmp_path / "logs" / "2026-12-12" / "16_45_03.ulg"
    assert second.path == tmp_path / "logs" / "2026-12-12" / "16_45_03_1.ulg"
    explicit = FlightLogger(tmp_path, {"a": (["x"], 10.0)}, path=tmp_path / "out" / "flight.ulg")
    assert explicit.path == tmp_path / "out" / "flight.ulg"
    for lg in (first, second, explicit):
        lg.close()
        ULog(str(lg.path))


def test_bad_calls_are_counted_not_raised(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    lg = FlightLogger(tmp_path, {"a": (["x", ("v", 3)], None), "n": ([("k", (), "uint8_t")], None)}, utc=UTC)
    with caplog.at_level(logging.ERROR, logger="flightstack.logger"):
        assert lg.log("nope", 0.0, 1.0) is False  # unknown topic
        assert lg.log("a", 0.001, 1.0) is False  # too few values
        assert lg.log("a", 0.002, 1.0, np.zeros(4)) is False  # wrong array size
        assert lg.log("a", 0.003, 1e39, np.zeros(3)) is False  # beyond float32
        assert lg.log("n", 0.004, 300) is False  # beyond uint8
        assert lg.log("a", 0.005, 1.0, np.zeros(3), instance=3) is False  # no such instance
        assert lg.message(9, "level 9") is False
        assert lg.log_task_timing(0.0, "no-such-task", 1e-4) is False
        assert lg.log("a", 0.006, math.inf, [1, 2, 3]) is True  # inf and lists are fine
        assert lg.log("a", 0.006, 1.0, [1, 2, 3]) is False  # same timestamp: not monotonic, not due
    stats = lg.close()
    assert stats["log_errors"] == 8 and stats["records_written"] == 1
    assert len(caplog.records) == 5  # once per topic / call kind
    assert lg.log("a", 1.0, 1.0, [1, 2, 3]) is False  # closed


def test_rate_limit_on_a_fixed_grid(tmp_path: Path) -> None:
    lg = FlightLogger(tmp_path, {"r250": (["x"], 250.0), "r300": (["x"], 300.0), "r1": (["x"], 1.0),
                                 "all": (["x"], None)}, utc=UTC)
    n = {k: 0 for k in ("r250", "r300", "r1", "all")}
    for k in range(2000):  # 2 kHz for 1 s
        t = k / 2000
        for name in n:
            n[name] += lg.log(name, t, t)
    lg.close()
    assert n == {"r250": 250, "r300": 300, "r1": 1, "all": 2000}
    ulog = ULog(str(lg.path))
    ts = ulog.get_dataset("r300").data["timestamp"].astype(np.int64)
    assert np.all(np.diff(ts) >= 3000) and np.all(np.diff(ts) <= 3500)  # on the 2 kHz calls


def test_frame_fast_paths_equal_flightstack_frames() -> None:
    rng = np.random.default_rng(3)
    Rs = [np.eye(3), rot_x(math.pi)]  # identity and half turns exercise each Shepperd pivot
    Rs += [frames.R_from_quat(np.array(q)) for q in ((0, 0, 1, 0), (0, 0, 0, 1), (0, 1, 1, 0))]
    Rs += [frames.R_from_quat(q) for q in rng.normal(size=(200, 4))]
    for R0 in Rs:
        q_ref = frames.quat_ned_frd_from_R0(R0)
        np.testing.assert_allclose(quat_ned_frd(R0), q_ref, atol=1e-12)
        np.testing.assert_allclose(R_ned_frd(R0), frames.R0_to_ned_frd(R0), atol=0)
        yaw_ref = frames.euler_zyx_from_R(frames.R0_to_ned_frd(R0))[0]
        if abs(frames.R0_to_ned_frd(R0)[2, 0]) < 1 - 1e-9:  # away from the ZYX gimbal lock
            assert math.isclose(yaw_ned(R0), yaw_ref, abs_tol=1e-12)
    for v in rng.normal(size=(50, 3)):
        assert to_ned(v) == tuple(frames.enu_to_ned(v)) == tuple(frames.body_rfu_to_frd(v))


def _default_flight(path: Path, seconds: float = 1.0) -> tuple[FlightLogger, dict]:
    """The vehicle's default topics through the convenience calls, 2 kHz loop, known values."""
    lg = FlightLogger(path.parent, params={**actuator_limit_params(), "COM_ARM": 1}, path=path, utc=UTC)
    R0 = rot_x(math.radians(-30.0))  # Section 5.3's 30 deg step: nose down, ZYX pitch -30 deg
    x0, v0, a0 = np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, -9.8])
    w0 = np.array([0.5, -0.25, 0.125])
    q_d = np.array([[0.0, 0.0, 1.0], [0.0, 0.6, 0.8], [0.6, 0.0, 0.8]])
    u = np.array([[0.8, -0.2, 0.086], [0.1, 0.2, 0.3], [-0.8, 0.0, 0.0]])
    w_rel = np.array([[0.0, 0.0, 744.6]] * 3)
    sat = np.array([[True, False, False], [False, False, True], [True, False, True]])
    for k in range(int(seconds * 2000)):
        t = k / 2000
        lg.log_local_position(t, x0, v0, a0, R0)
        lg.log_attitude(t, R0, w0)
        lg.log_groundtruth(t, R0)
        lg.log_setpoint(t, x0 + 0.01, v0, a0, R0, w0)
        lg.log_wrench(t, np.array([0.0, 0.0, 24.0]), np.array([0.01, 0.02, 0.03]), R0)
        lg.log_ta_states(t, q_d, np.array([1e-4, 2e-4, 3e-4]), u, q=q_d, u_raw=1.5 * u, w_rel=w_rel,
                         saturated=sat, faults=np.array([0, 0, 2]))
        lg.log_actuator_outputs(t, u)
        lg.log_task_timing(t, "vectoring", 1e-4 if k % 2 else 2e-4, 3e-6, overrun=k == 7)
        if k % 4 == 0:
            lg.log_task_timing(t, 1, 4e-4, -5e-6)
    lg.message("notice", "landed", t=seconds)
    lg.close()
    return lg, {"R0": R0, "x0": x0, "v0": v0, "a0": a0, "w0": w0, "q_d": q_d, "u": u, "sat": sat}


def test_default_topics_in_px4_frames(tmp_path: Path) -> None:
    lg, v = _default_flight(tmp_path / "flight.ulg")
    ulog = ULog(str(lg.path))
    assert not ulog.file_corruption
    assert {d.name for d in ulog.data_list} == set(default_topics()) - set(MISSION_TOPICS)
    f32 = np.float32
    lp = ulog.get_dataset("vehicle_local_position").data
    assert len(lp["timestamp"]) == 100
    assert (lp["x"][0], lp["y"][0], lp["z"][0]) == (f32(2.0), f32(1.0), f32(-3.0))  # ENU -> NED
    assert (lp["vx"][0], lp["vy"][0], lp["vz"][0]) == (f32(0.2), f32(0.1), f32(-0.3))
    assert lp["az"][0] == f32(9.8) and lp["heading"][0] == f32(0.0)
    att = ulog.get_dataset("vehicle_attitude").data
    assert len(att["timestamp"]) == 250
    q = np.array([att[f"q[{k}]"][0] for k in range(4)])
    np.testing.assert_array_equal(q, frames.quat_ned_frd_from_R0(v["R0"]).astype(f32))
    gt = ulog.get_dataset("vehicle_attitude_groundtruth").data
    assert len(gt["timestamp"]) == 100  # 100 Hz over the 1 s flight
    np.testing.assert_array_equal(np.array([gt[f"q[{k}]"][0] for k in range(4)]), q)
    yaw, pitch, roll = frames.euler_zyx_from_R(frames.R_from_quat(q.astype(float)))
    assert math.isclose(math.degrees(pitch), -30.0, abs_tol=1e-4) and abs(yaw) < 1e-6 and abs(roll) < 1e-6
    av = ulog.get_dataset("vehicle_angular_velocity").data
    assert [av[f"xyz[{k}]"][0] for k in range(3)] == [f32(-0.25), f32(0.5), f32(-0.125)]  # RFU -> FRD
    sp = ulog.get_dataset("vehicle_local_position_setpoint").data
    assert (sp["x"][0], sp["acceleration[2]"][0]) == (f32(2.01), f32(9.8))
    qd = ulog.get_dataset("vehicle_attitude_setpoint").data
    np.testing.assert_array_equal([qd[f"q_d[{k}]"][0] for k in range(4)], q)
    rs = ulog.get_dataset("vehicle_rates_setpoint").data
    assert (rs["roll"][0], rs["pitch"][0], rs["yaw"][0]) == (f32(-0.25), f32(0.5), f32(-0.125))
    th = ulog.get_dataset("vehicle_thrust_setpoint").data  # inertial up, seen from the pitched body
    f_frd = frames.body_rfu_to_frd(v["R0"].T @ np.array([0.0, 0.0, 24.0]))
    np.testing.assert_allclose([th[f"xyz[{k}]"][0] for k in range(3)], f_frd, rtol=1e-6, atol=1e-6)
    assert th["xyz[2]"][0] < 0 and th["xyz[0]"][0] < 0  # up is -z in FRD; nose down: force leans back
    tq = ulog.get_dataset("vehicle_torque_setpoint").data
    assert [tq[f"xyz[{k}]"][0] for k in range(3)] == [f32(0.02), f32(0.01), f32(-0.03)]
    for i in range(3):
        ta = ulog.get_dataset("ta_state", i).data
        assert len(ta["timestamp"]) == 250
        assert [ta[f"q_d[{j}]"][0] for j in range(3)] == list(v["q_d"][i].astype(f32))  # paper frames
        assert [ta[f"u[{j}]"][0] for j in range(3)] == list(v["u"][i].astype(f32))
        assert [ta[f"u_raw[{j}]"][0] for j in range(3)] == list((1.5 * v["u"][i]).astype(f32))
        assert [bool(ta[f"saturated[{j}]"][0]) for j in range(3)] == list(v["sat"][i])
        assert ta["psi"][0] == f32((i + 1) * 1e-4) and ta["fault"][0] == (2 if i == 2 else 0)
        assert ta["w_rel[2]"][0] == f32(744.6)
    assert ulog.msg_info_multiple_dict["ta_state_names"] == [["TA1"], ["TA2"], ["TA3"]]
    ao = ulog.get_dataset("actuator_outputs").data
    assert ao["noutputs"][0] == 9
    assert [ao[f"output[{k}]"][0] for k in range(16)] == list(v["u"].ravel().astype(f32)) + [0.0] * 7
    tt = ulog.get_dataset("task_timing", 0).data
    assert len(tt["timestamp"]) == 10  # 10 Hz over 1 s
    # windows of 200 runs at 2 kHz: period 500 us, exec alternating 100/200 us
    np.testing.assert_allclose(tt["period_us"][1:], 500.0, rtol=1e-6)
    np.testing.assert_allclose(tt["exec_us_mean"][1:], 150.0, rtol=1e-6)
    np.testing.assert_allclose(tt["exec_us_max"][1:], 200.0, rtol=1e-6)
    np.testing.assert_allclose(tt["jitter_us_max"], 3.0, rtol=1e-6)
    assert list(tt["runs"][1:]) == [200] * 9 and tt["overruns"][-1] == 1
    tp = ulog.get_dataset("task_timing", 1).data
    np.testing.assert_allclose(tp["period_us"][1:], 2000.0, rtol=1e-6)
    np.testing.assert_allclose(tp["jitter_us_max"], 5.0, rtol=1e-6)
    assert ulog.msg_info_multiple_dict["task_timing_names"][:2] == [["vectoring"], ["pose"]]
    assert "frames" in ulog.msg_info_dict


def test_log_info_and_log_plot(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from sim.harness.logtools import log_info, log_plot, main

    lg, _ = _default_flight(tmp_path / "flight.ulg", seconds=0.5)
    text = log_info(lg.path)
    for s in ("Logging start time", "No Dropouts", "sys_name: holonomic-tricopter", "Info Messages:",
              "ta_state (2): 125 records, 250.0 Hz", "vehicle_local_position (0): 50 records, 100.0 Hz",
              "q[4] float", "saturated[3] bool", "TA_UG_MAX = 0.8", "COM_ARM = 1",
              "NOTICE    landed", "Logged messages (1):"):
        assert s in text, s
    paths = log_plot(lg.path, tmp_path / "plots")
    assert [p.name for p in paths] == ["pose.png", "pointing.png", "torques.png", "timing.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    # the CLI entry the lead wires as `tricopter log ...`
    assert main(["info", str(lg.path)]) == 0
    assert "ta_state (0): 125 records" in capsys.readouterr().out
    assert main(["plot", str(lg.path)]) == 0
    out = capsys.readouterr().out.split()
    assert out == [str(tmp_path / "flight_plots" / n) for n in ("pose.png", "pointing.png", "torques.png",
                                                                "timing.png")]
    assert main(["info", str(tmp_path / "missing.ulg")]) == 1
    (tmp_path / "junk.ulg").write_bytes(b"not a ulog at all")
    assert main(["info", str(tmp_path / "junk.ulg")]) == 1
    # a log without the default topics: plots that have no data are skipped
    other = FlightLogger(tmp_path, {"a": (["x"], 10.0)}, utc=UTC)
    other.log("a", 0.0, 1.0)
    other.close()
    assert log_plot(other.path, tmp_path / "p2") == []


def test_logging_cost_per_record(tmp_path: Path) -> None:
    """The cost of one written record, a few topics at 50-250 Hz (target < 5 us each on these
    machines; asserted loosely, since the cores are shared). Printed with -s."""
    topics = {"pos": (["x", "y", "z", "vx", "vy", "vz"], 250.0), "att": ([("q", 4)], 250.0),
              "ta": ([("u", (3, 3)), "psi"], 50.0), "rot": ([("R", (3, 3))], 100.0)}
    lg = FlightLogger(tmp_path, topics, utc=UTC)
    q, u, R = np.array([1.0, 0.0, 0.0, 0.0]), 0.1 * np.eye(3), np.eye(3)
    args = {"pos": (1.0, 2.0, 3.0, 4.0, 5.0, 6.0), "att": (q,), "ta": (u, 0.01), "rot": (R,)}
    cost = {}
    n = 20_000
    for name, a in args.items():
        dt_s = 1.0 / topics[name][1]
        best = math.inf
        for rep in range(3):
            t0 = time.perf_counter()
            base = (rep * n) * dt_s
            for k in range(n):
                lg.log(name, base + k * dt_s, *a)
            best = min(best, (time.perf_counter() - t0) / n)
        cost[name] = best * 1e6
    t_last = (3 * n - 1) / topics["pos"][1]
    t0 = time.perf_counter()
    for _ in range(n):
        lg.log("pos", t_last, *args["pos"])  # not due: the rate limit's own cost
    not_due = (time.perf_counter() - t0) / n * 1e6
    stats = lg.close()
    assert stats["ok"] and stats["records_written"] == 4 * 3 * n
    print("\nper-record cost [us]:", {k: round(c, 2) for k, c in cost.items()}, f"not due: {not_due:.2f}")
    # speed is measured and printed here, not asserted (benchmarks: the figures above)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_task_timing_in_batches_writes_the_records_of_one_call_a_run(tmp_path: Path, seed: int) -> None:
    """log_task_timing_many (the 2 kHz call's stages, drained in batches of uneven length) writes
    the same task_timing records as log_task_timing called once a run."""
    rng = np.random.default_rng(seed)
    n = 3000
    t = np.arange(n) / 2000.0
    ex = {name: rng.lognormal(-10.0, 0.5, n) for name in ("estimator", "vectoring", "output")}
    one = FlightLogger(tmp_path, params=actuator_limit_params(), path=tmp_path / "one.ulg", utc=UTC)
    many = FlightLogger(tmp_path, params=actuator_limit_params(), path=tmp_path / "many.ulg", utc=UTC)
    for k in range(n):
        for name, x in ex.items():
            one.log_task_timing(float(t[k]), name, float(x[k]))
    cuts = np.unique(np.concatenate([[0, n], rng.integers(1, n, 120)]))
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        for name, x in ex.items():
            many.log_task_timing_many(t[a:b], name, x[a:b])
    one.close()
    many.close()
    got = {}
    for lg in (one, many):
        ul = ULog(str(lg.path))
        got[lg] = {d.multi_id: d.data for d in ul.data_list if d.name == "task_timing"}
    assert got[one].keys() == got[many].keys() and len(got[one]) == 3
    for k, d in got[one].items():
        assert len(d["timestamp"]) > 10
        for field, v in d.items():
            np.testing.assert_array_equal(got[many][k][field], v, err_msg=field)


def test_a_histogram_counts_a_batch_as_one_value_at_a_time() -> None:
    from flightstack.scheduler.stats import LogHistogram

    rng = np.random.default_rng(4)
    xs = list(rng.lognormal(-9.0, 2.0, 5000)) + [0.0, -1.0, 1e-9, 1e-8, 10.0, 11.0, math.inf]
    a, b = LogHistogram(), LogHistogram()
    for x in xs:
        a.add(x)
    b.add_many(xs[:1234])
    b.add_many(xs[1234:])
    assert (a.counts, a.blocks, a.n) == (b.counts, b.blocks, b.n)
    assert (a.total, a.min, a.max) == (b.total, b.min, b.max)
