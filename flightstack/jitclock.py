"""The monotonic clock inside compiled code: ``clock_ns()`` is CLOCK_MONOTONIC in nanoseconds, the
clock ``time.perf_counter`` reads on Linux, so a compiled step's timestamps and the scheduler's
agree. An LLVM call of libc's ``clock_gettime`` by name (not a ctypes pointer), so the kernels
that use it stay in numba's cache."""

from __future__ import annotations

from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["clock_ns", "clock_s"]

CLOCK_MONOTONIC = 1


@intrinsic
def _clock_gettime_ns(typingctx):
    def codegen(context, builder, signature, args):
        i32, i64 = ir.IntType(32), ir.IntType(64)
        timespec = ir.LiteralStructType([i64, i64])
        fnty = ir.FunctionType(i32, [i32, timespec.as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(fn, [ir.Constant(i32, CLOCK_MONOTONIC), ts])
        sec = builder.load(cgutils.gep_inbounds(builder, ts, 0, 0))
        nsec = builder.load(cgutils.gep_inbounds(builder, ts, 0, 1))
        return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)

    return types.int64(), codegen


@njit(cache=True, nogil=True)
def clock_ns() -> int:
    """CLOCK_MONOTONIC [ns]."""
    return _clock_gettime_ns()


@njit(cache=True, nogil=True)
def clock_s() -> float:
    """CLOCK_MONOTONIC [s] (``time.perf_counter``'s clock)."""
    return _clock_gettime_ns() * 1e-9
