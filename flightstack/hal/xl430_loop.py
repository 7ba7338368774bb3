"""The XL430 servo cycle as one compiled loop that runs without the GIL: a thread enters
``_loop`` once and stays in it, writing Goal PWM every period and reading the feedback every
``read_every``-th, until it is stopped.

Why: the interpreter is shared. A Python I/O thread takes the GIL back after each system call of
its cycle (write, poll, read: four or more a cycle), and while another thread of the process runs
Python each of those waits up to the switch interval; at 2 kHz that costs the deadlines
(docs/measured.md). Here the system calls are libc's ``write``, ``read``, ``poll`` and
``clock_nanosleep``, called from nopython code (numba ``ExternalFunction``), so a cycle touches no
Python object. Python talks to the loop through arrays: the command mailbox (torques, rates and a
sequence counter), the readings (a sequence counter odd while the loop writes them, so a reader
never takes a torn set) and per-servo fault latches with the read count that raised each.

What a cycle does is ``XL430Driver.cycle``'s with ``codec="compiled"``: ``TorqueMap.pwm`` of the
latest command (0 with torque off), one SYNC WRITE of Goal PWM, and on read cycles one FAST SYNC
READ whose slots are checked one by one (a short reply still gives the servos that answered; a
corrupted one is a miss for the servos after the bad slot, no SDK fallback runs here), then the
driver's fault rules (``_evaluate``). Set-up (ping, configuration, torque enable) stays the
driver's, through the SDK, while the loop is paused (``paused()``).

Deadline bookkeeping: slot k is due at t0 + k T; a cycle that starts a whole period or more after
its slot skips the slots it overran (``missed_slots``) and keeps the grid.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

import numba as nb
import numpy as np
from numba import types
from numba.core import cgutils
from numba.core.extending import intrinsic

from flightstack import xl430_table as xt
from flightstack.hal import protocol2 as p2
from flightstack.hal.dynamixel import (
    _RAD_PER_COUNT,
    _RADS_PER_VEL_COUNT,
    FAULT_KINDS,
    READ_LEN,
    XL430Driver,
    _decode_kernel,
    _write_kernel,
)

__all__ = ["XL430Loop", "warm_loop"]

_c_write = types.ExternalFunction("write", types.intp(types.int32, types.voidptr, types.uintp))
_c_read = types.ExternalFunction("read", types.intp(types.int32, types.voidptr, types.uintp))
_c_poll = types.ExternalFunction("poll", types.int32(types.voidptr, types.uint64, types.int32))
_c_clock_gettime = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.voidptr))
_c_nanosleep = types.ExternalFunction("clock_nanosleep",
                                      types.int32(types.int32, types.int32, types.voidptr, types.voidptr))
_CLOCK_MONOTONIC = 1  # Linux: time.monotonic()'s clock
_TIMER_ABSTIME = 1
_POLLIN = 1


@intrinsic
def _addr(typingctx, arr):
    """The data pointer of a contiguous array, as void * for libc."""
    sig = types.voidptr(arr)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.bitcast(ary.data, cgutils.voidptr_t)

    return sig, codegen


# ctrl (int64) slots
STOP, PAUSE, PAUSED, ENABLED, PERIOD_NS, READ_EVERY, FD, TIMEOUT_NS, MISS_LIMIT, CMD_SEQ, RD_SEQ, \
    RUNNING = range(12)
# counters (int64) slots
CYCLES, WRITES, READS, MISSED_SLOTS, FAST_SHORT, CORRUPT, STATUS_ERRORS, MISSED, WRITE_ERRORS, \
    LATE_MAX_NS, READ_NS_MAX, CYCLE_NS_MAX = range(12)
COUNTER_NAMES = ("cycles", "writes", "reads", "missed_slots", "fast_short", "corrupt", "status_errors",
                 "missed", "write_errors", "late_max_ns", "read_ns_max", "cycle_ns_max")
# fparams (float64) slots
F_STALL, F_W0, F_VNOM, F_VFLOOR, F_FULL, F_LIMIT, F_OVERHEAT, F_BROWNOUT, F_OVERVOLT = range(9)
# readings rows
R_ANGLE, R_RATE, R_PWM, R_LOAD, R_VOLT, R_TEMP, R_HWERR, R_TORQUE, R_WD, R_FRESH, R_STAMP, R_CMD = range(12)
_K = {k: i for i, k in enumerate(FAULT_KINDS)}
K_NO_RESPONSE, K_HW, K_OVERHEAT, K_BROWNOUT, K_OVERVOLT, K_TORQUE_OFF, K_WATCHDOG, K_BUS = (
    _K["no_response"], _K["hardware_error"], _K["overheat"], _K["brownout"], _K["overvoltage"],
    _K["torque_off"], _K["bus_watchdog"], _K["bus_error"])


@nb.njit(cache=True, nogil=True)
def _now_ns(ts: np.ndarray) -> int:
    _c_clock_gettime(_CLOCK_MONOTONIC, _addr(ts))
    return ts[0] * 1_000_000_000 + ts[1]


@nb.njit(cache=True, nogil=True)
def _sleep_until(t_ns: int, ts: np.ndarray) -> None:
    ts[0] = t_ns // 1_000_000_000
    ts[1] = t_ns % 1_000_000_000
    _c_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, _addr(ts), _addr(ts))


@nb.njit(cache=True, nogil=True)
def _latch(k: int, kind: int, faults: np.ndarray, fault_read: np.ndarray, fault_ns: np.ndarray,
           reads: int, now: int) -> None:
    if faults[k, kind] == 0:
        faults[k, kind] = 1
        fault_read[k, kind] = reads
        fault_ns[k, kind] = now


@nb.njit(cache=True, nogil=True)
def _loop(ctrl, counters, fparams, cmd, rd, ids, signs, zero, tx, tmp, rx, fast_req, wdata, pwm,
          rdata, rerr, got, volt, rate, angle, pwm_r, load, temp, hwerr, torque, wd, fresh, status_err,
          misses, v_low, v_high, faults, fault_read, fault_ns, pfd, ts, tau, omega) -> None:
    n = ids.shape[0]
    t_next = _now_ns(ts)
    cycle = 0
    ctrl[RUNNING] = 1
    while ctrl[STOP] == 0:
        if ctrl[PAUSE] != 0:
            ctrl[PAUSED] = 1
            _sleep_until(_now_ns(ts) + 200_000, ts)
            t_next = _now_ns(ts)
            continue
        ctrl[PAUSED] = 0
        period = ctrl[PERIOD_NS]
        now = _now_ns(ts)
        if now < t_next:
            _sleep_until(t_next, ts)
            now = _now_ns(ts)
        late = now - t_next
        if late > counters[LATE_MAX_NS]:
            counters[LATE_MAX_NS] = late
        if late >= period:
            skipped = late // period
            counters[MISSED_SLOTS] += skipped
            t_next += skipped * period
        t_next += period
        t_cycle = now
        # the latest command (the writer bumps CMD_SEQ to odd, writes, bumps to even)
        for _ in range(100):
            s1 = ctrl[CMD_SEQ]
            if s1 & 1:
                continue
            for k in range(n):
                tau[k] = cmd[0, k]
                omega[k] = cmd[1, k]
            if ctrl[CMD_SEQ] == s1:
                break
        enabled = ctrl[ENABLED] != 0
        fd = ctrl[FD]
        m = _write_kernel(tau, omega, volt, enabled, fparams[F_STALL], fparams[F_W0], fparams[F_VNOM],
                          fparams[F_VFLOOR], fparams[F_FULL], np.int64(fparams[F_LIMIT]), signs, ids, pwm,
                          wdata, tx, tmp)
        if _c_write(fd, _addr(tx), m) != m:
            counters[WRITE_ERRORS] += 1
        else:
            counters[WRITES] += 1
        cycle += 1
        counters[CYCLES] += 1
        if (cycle - 1) % max(ctrl[READ_EVERY], 1) != 0:
            # the command row of the readings follows every write
            ctrl[RD_SEQ] += 1
            for k in range(n):
                rd[R_CMD, k] = pwm[k]
            ctrl[RD_SEQ] += 1
            continue
        # --- FAST SYNC READ ---
        while _c_read(fd, _addr(rx), rx.size) > 0:  # stale bytes out (the SDK's clearPort)
            pass
        q = fast_req.shape[0]
        if _c_write(fd, _addr(fast_req), q) != q:
            counters[WRITE_ERRORS] += 1
        t_read = _now_ns(ts)
        deadline = t_read + ctrl[TIMEOUT_NS]  # the reply's wire time plus the latency
        got[:] = False
        nrx = 0
        res = p2.FRAME_NEED_MORE
        start = 0
        total = 0
        pfd[0] = fd | (_POLLIN << 32)
        while True:
            res, start, total = p2.frame_status(rx, 0, nrx, p2.BROADCAST_ID)
            if res != p2.FRAME_NEED_MORE or nrx >= rx.size:
                break
            # what has arrived first (the descriptor does not block): a reader that was not
            # scheduled until after its deadline still takes the reply that came in time
            k = _c_read(fd, _addr(rx[nrx:]), rx.size - nrx)
            if k > 0:
                nrx += k
                continue
            wait = deadline - _now_ns(ts)
            if wait <= 0:
                break
            _c_poll(_addr(pfd), 1, max(1, np.int32((wait + 999_999) // 1_000_000)))
        taken = 0
        if res == p2.FRAME_CORRUPT:
            counters[CORRUPT] += 1
        elif nrx - start >= 8:
            end = start + total if res == p2.FRAME_OK else nrx
            taken = p2.parse_fast_status(rx, start, end - start, ids, READ_LEN, rdata, rerr, got)
            if taken < n:
                if res == p2.FRAME_OK:
                    counters[CORRUPT] += 1
                else:
                    counters[FAST_SHORT] += 1
        now = _now_ns(ts)
        counters[READS] += 1
        reads = counters[READS]
        dt_read = now - t_read
        if dt_read > counters[READ_NS_MAX]:
            counters[READ_NS_MAX] = dt_read
        # readings (seqlock: odd while written)
        ctrl[RD_SEQ] += 1
        fresh[:] = False
        counters[STATUS_ERRORS] += _decode_kernel(rdata, got, rerr, signs, zero, angle, rate, pwm_r, load,
                                                  volt, temp, hwerr, torque, wd, fresh, status_err,
                                                  _RAD_PER_COUNT, _RADS_PER_VEL_COUNT,
                                                  xt.LOAD_UNIT_PERCENT, xt.VOLTAGE_UNIT_V)
        for k in range(n):
            rd[R_ANGLE, k] = angle[k]
            rd[R_RATE, k] = rate[k]
            rd[R_PWM, k] = pwm_r[k]
            rd[R_LOAD, k] = load[k]
            rd[R_VOLT, k] = volt[k]
            rd[R_TEMP, k] = temp[k]
            rd[R_HWERR, k] = hwerr[k]
            rd[R_TORQUE, k] = 1.0 if torque[k] else 0.0
            rd[R_WD, k] = wd[k]
            rd[R_FRESH, k] = 1.0 if fresh[k] else 0.0
            if fresh[k]:
                rd[R_STAMP, k] = now * 1e-9
            rd[R_CMD, k] = pwm[k]
        ctrl[RD_SEQ] += 1
        # the driver's fault rules (XL430Driver._evaluate), latched with the read that raised them
        for k in range(n):
            if not fresh[k]:
                counters[MISSED] += 1
                misses[k] += 1
                if misses[k] >= ctrl[MISS_LIMIT]:
                    _latch(k, K_NO_RESPONSE, faults, fault_read, fault_ns, reads, now)
                continue
            misses[k] = 0
            if hwerr[k] != 0 or (status_err[k] & xt.STATUS_ALERT) != 0:
                _latch(k, K_HW, faults, fault_read, fault_ns, reads, now)
            if temp[k] >= fparams[F_OVERHEAT]:
                _latch(k, K_OVERHEAT, faults, fault_read, fault_ns, reads, now)
            v_low[k] = v_low[k] + 1 if volt[k] < fparams[F_BROWNOUT] else 0
            v_high[k] = v_high[k] + 1 if volt[k] > fparams[F_OVERVOLT] else 0
            if v_low[k] >= 2:
                _latch(k, K_BROWNOUT, faults, fault_read, fault_ns, reads, now)
            if v_high[k] >= 2:
                _latch(k, K_OVERVOLT, faults, fault_read, fault_ns, reads, now)
            if enabled and not torque[k]:
                _latch(k, K_TORQUE_OFF, faults, fault_read, fault_ns, reads, now)
            if wd[k] == -1:
                _latch(k, K_WATCHDOG, faults, fault_read, fault_ns, reads, now)
        dt_cycle = _now_ns(ts) - t_cycle
        if dt_cycle > counters[CYCLE_NS_MAX]:
            counters[CYCLE_NS_MAX] = dt_cycle
    ctrl[RUNNING] = 0


class XL430Loop:
    """Runs an opened, configured ``XL430Driver``'s cycle in ``_loop`` on a thread of its own
    (module docstring). ``command(tau, omega)`` from any thread, ``poll()`` (readings into
    ``driver.readings``, latched faults into ``driver.faults()``, counters into ``driver.stats``),
    ``paused()`` around set-up calls, ``stop()``.

    rate_hz   servo writes per second (the slot grid)
    """

    def __init__(self, driver: XL430Driver, rate_hz: float = 2000.0) -> None:
        if not rate_hz > 0.0:
            raise ValueError("rate_hz: expected a positive rate [Hz]")
        d = self.driver = driver
        n = d.n
        self.rate_hz = float(rate_hz)
        self.ctrl = np.zeros(12, dtype=np.int64)
        self.counters = np.zeros(len(COUNTER_NAMES), dtype=np.int64)
        m = d.torque_map
        self.fparams = np.array([m.stall_torque, m.no_load_speed, m.v_nominal, m.v_floor, float(m.pwm_full),
                                 float(m.pwm_limit), d.overheat_c, d.brownout_v, d.overvoltage_v])
        self.cmd = np.zeros((2, n))
        self.rd = np.zeros((12, n))
        self.rd[R_VOLT] = np.nan
        self.rd[R_STAMP] = -np.inf
        self._ws = dict(
            volt=np.full(n, np.nan), rate=np.zeros(n), angle=np.zeros(n), pwm_r=np.zeros(n), load=np.zeros(n),
            temp=np.full(n, np.nan), hwerr=np.zeros(n, np.int64), torque=np.zeros(n, np.bool_),
            wd=np.zeros(n, np.int64), fresh=np.zeros(n, np.bool_), status_err=np.zeros(n, np.int64),
            misses=np.zeros(n, np.int64), v_low=np.zeros(n, np.int64), v_high=np.zeros(n, np.int64),
            faults=np.zeros((n, len(FAULT_KINDS)), np.int64),
            fault_read=np.zeros((n, len(FAULT_KINDS)), np.int64),
            fault_ns=np.zeros((n, len(FAULT_KINDS)), np.int64),
            pfd=np.zeros(1, np.int64), ts=np.zeros(2, np.int64), tau=np.zeros(n), omega=np.zeros(n))
        self._fast_req = np.frombuffer(d._fast_req, dtype=np.uint8).copy()
        self._rx = np.zeros(4096, dtype=np.uint8)
        self._thread: threading.Thread | None = None
        self._reads_seen = 0
        self._sync()

    def _sync(self) -> None:
        d, c = self.driver, self.ctrl
        c[ENABLED] = 1 if d.enabled else 0
        c[PERIOD_NS] = int(round(1e9 / self.rate_hz))
        c[READ_EVERY] = d.read_every
        c[FD] = d._fd
        c[MISS_LIMIT] = d.miss_limit
        port = d._port
        if port is not None:
            c[TIMEOUT_NS] = int((port.tx_time_per_byte * d._fast_reply_len + port.latency_ms) * 1e6)

    def _args(self) -> tuple:
        d, w = self.driver, self._ws
        return (self.ctrl, self.counters, self.fparams, self.cmd, self.rd, d._ids_u8, d.signs, d.zero_counts,
                d._tx, d._tmp, self._rx, self._fast_req, d._wdata, d._pwm, d._rdata, d._rerr, d._got,
                w["volt"], w["rate"], w["angle"], w["pwm_r"], w["load"], w["temp"], w["hwerr"], w["torque"],
                w["wd"], w["fresh"], w["status_err"], w["misses"], w["v_low"], w["v_high"], w["faults"],
                w["fault_read"], w["fault_ns"], w["pfd"], w["ts"], w["tau"], w["omega"])

    # --- life ---------------------------------------------------------------------------------------
    def start(self) -> XL430Loop:
        if self.driver._port is None:
            raise ValueError("XL430Loop: open the driver first")
        self._fast_req = np.frombuffer(self.driver._fast_req, dtype=np.uint8).copy()
        self._sync()
        self.ctrl[STOP] = 0
        self._thread = threading.Thread(target=_loop, args=self._args(), name="xl430-loop", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.ctrl[STOP] = 1
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        self.poll()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @contextlib.contextmanager
    def paused(self, timeout_s: float = 1.0) -> Iterator[None]:
        """The loop off the bus (between cycles) while the body talks to the servos (set-up, the
        SDK); the driver's ``enabled``, ``read_every`` and fault clearing are taken over after."""
        if not self.running:
            yield
            self._sync()
            return
        self.ctrl[PAUSED] = 0
        self.ctrl[PAUSE] = 1
        t_end = time.monotonic() + timeout_s
        while self.ctrl[PAUSED] == 0 and time.monotonic() < t_end:
            time.sleep(1e-4)
        try:
            yield
        finally:
            self._sync()
            self.ctrl[PAUSE] = 0

    def clear_faults(self) -> None:
        """The driver's and the loop's fault latches cleared (``driver.clear_faults``)."""
        with self.paused():
            self.driver.clear_faults()
            w = self._ws
            for name in ("faults", "fault_read", "fault_ns", "misses", "v_low", "v_high"):
                w[name][:] = 0

    # --- the other threads' side ---------------------------------------------------------------------
    def command(self, tau: np.ndarray, omega: np.ndarray | None = None) -> None:
        """The gimbal-axis torques [N m] (and rates [rad/s] for the torque map; default the servos'
        last velocities) for the next write."""
        c = self.ctrl
        t = np.asarray(tau, dtype=float).reshape(-1)
        w = self.rd[R_RATE] if omega is None else np.asarray(omega, dtype=float).reshape(-1)
        c[CMD_SEQ] += 1
        self.cmd[0] = t
        self.cmd[1] = w
        c[CMD_SEQ] += 1

    def poll(self) -> bool:
        """Readings, counters and new fault latches into the driver; True if a read came since."""
        d, c = self.driver, self.ctrl
        snap = np.empty_like(self.rd)
        for _ in range(1000):
            s1 = c[RD_SEQ]
            if s1 & 1:
                continue
            snap[:] = self.rd
            if c[RD_SEQ] == s1:
                break
        r = d.readings
        r.angle[:] = snap[R_ANGLE]
        r.rate[:] = snap[R_RATE]
        r.pwm[:] = snap[R_PWM]
        r.load[:] = snap[R_LOAD]
        r.voltage[:] = snap[R_VOLT]
        r.temperature[:] = snap[R_TEMP]
        r.hw_error[:] = snap[R_HWERR]
        r.torque_on[:] = snap[R_TORQUE] != 0.0
        r.watchdog[:] = snap[R_WD]
        r.fresh[:] = snap[R_FRESH] != 0.0
        r.stamp[:] = snap[R_STAMP]
        r.pwm_command[:] = snap[R_CMD]
        k = self.counters
        st = d.stats
        for i, name in enumerate(COUNTER_NAMES):
            st["loop_" + name] = int(k[i])
        st["cycles"] = int(k[CYCLES])
        st["reads"] = int(k[READS])
        st["missed"] = int(k[MISSED])
        st["corrupt"] = int(k[CORRUPT])
        st["fast_short"] = int(k[FAST_SHORT])
        st["status_errors"] = int(k[STATUS_ERRORS])
        st["max_cycle_s"] = k[CYCLE_NS_MAX] * 1e-9
        w = self._ws
        for sk, kind_i in zip(*np.nonzero(w["faults"]), strict=True):
            sid = d.ids[sk]
            kind = FAULT_KINDS[kind_i]
            if (sid, kind) in d._faults:
                continue
            d._raise(sid, kind, self._detail(int(sk), kind, int(w["fault_read"][sk, kind_i])))
            f = d._faults[(sid, kind)]
            f.cycle = int(w["fault_read"][sk, kind_i])
            f.time = w["fault_ns"][sk, kind_i] * 1e-9
        if c[READ_EVERY] != d.read_every:
            c[READ_EVERY] = d.read_every
        new = int(k[READS]) > self._reads_seen
        self._reads_seen = int(k[READS])
        return new

    def _detail(self, k: int, kind: str, read: int) -> str:
        r = self.driver.readings
        if kind == "no_response":
            return f"no valid status for {self.driver.miss_limit} reads (read {read})"
        if kind == "hardware_error":
            return ", ".join(xt.decode_hw_error(int(r.hw_error[k])) or ["alert"])
        if kind == "overheat":
            return f"{r.temperature[k]:.0f} degC >= {self.driver.overheat_c:.0f}"
        if kind == "brownout":
            return f"{r.voltage[k]:.1f} V < {self.driver.brownout_v:.1f} V"
        if kind == "overvoltage":
            return f"{r.voltage[k]:.1f} V > {self.driver.overvoltage_v:.1f} V"
        if kind == "torque_off":
            return "Torque Enable reads 0 (servo shut down)"
        return "Bus Watchdog tripped (-1): servo stopped"


def warm_loop() -> None:
    """Compile/load ``_loop`` (the warm-up): entered stopped, so it returns before a cycle."""
    loop = XL430Loop(XL430Driver("/dev/null"))
    loop.ctrl[STOP] = 1
    _loop(*loop._args())
