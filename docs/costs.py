"""The small costs that shaped the code's hot paths (docs/measured.md, "Costs").

    .venv/bin/python docs/costs.py

prints one line per figure, in microseconds per operation (best of 5 repeats). The first run compiles
its few kernels (not cached), so it takes some seconds longer.
"""

from __future__ import annotations

import timeit

import numpy as np
from numba import njit

N = 100_000


def best(fn, number: int) -> float:
    """Best time per call [us] over 5 repeats of ``number`` calls."""
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


@njit
def _matmul_loop(A, B, n):
    s = 0.0
    for _ in range(n):
        C = A @ B  # a temporary (3, 3) per product
        s += C[0, 0]
    return s


@njit
def _scalar_loop(A, B, n):
    s = 0.0
    for _ in range(n):
        c = A[0, 0] * B[0, 0] + A[0, 1] * B[1, 0] + A[0, 2] * B[2, 0]
        for i in range(3):
            for j in range(3):
                c += A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
        s += c
    return s


@njit
def _one(a):
    return a[0]


@njit
def _twenty(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18, a19):
    return a0[0]


@njit
def _view(a):
    return a[:9][0]


@njit
def _reshape(a):
    return a[:9].reshape((3, 3))[0, 0]


def main() -> None:
    A = np.random.default_rng(0).standard_normal((3, 3))
    B = A.T.copy()
    _matmul_loop(A, B, 1), _scalar_loop(A, B, 1)
    per_mm = (best(lambda: _matmul_loop(A, B, N), 1) - best(lambda: _scalar_loop(A, B, N), 1)) / N
    print(f"numba: one small (3, 3) matmul with its temporary, beyond scalar loops: {per_mm:.3f} us")

    arrs = [np.zeros(16) for _ in range(20)]
    _one(arrs[0]), _twenty(*arrs)
    per_arg = (best(lambda: _twenty(*arrs), N) - best(lambda: _one(arrs[0]), N)) / 19
    print(f"numba: unboxing one array argument of a compiled call: {per_arg:.3f} us")

    flat = np.zeros(64)
    _view(flat), _reshape(flat)
    reshape = best(lambda: _reshape(flat), N) - best(lambda: _view(flat), N)
    print(f"numba: a reshape inside a compiled call (beyond a view): {reshape:.3f} us")

    print(f"numpy: one (3, 3) @ (3, 3): {best(lambda: A @ B, N):.2f} us")

    from flightstack.msg.messages import Fault

    f1, f2, i1, i2 = Fault(1), Fault(2), 1, 2
    print(f"IntFlag: constructing a Fault from an int: {best(lambda: Fault(3), N):.2f} us")
    print(f"IntFlag: one Fault | Fault: {best(lambda: f1 | f2, N):.2f} us "
          f"(a plain int |: {best(lambda: i1 | i2, N):.3f} us)")

    from flightstack.frames import quat_ned_frd, quat_ned_frd_from_R0

    R0 = np.eye(3)
    print(f"quaternion of one matrix: frames.quat_ned_frd {best(lambda: quat_ned_frd(R0), N // 10):.1f} us, "
          f"frames.quat_ned_frd_from_R0 {best(lambda: quat_ned_frd_from_R0(R0), N // 10):.1f} us")

    from pymavlink.dialects.v20 import common as mav

    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = link.attitude_encode(1000, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03)
    buf = msg.pack(link)
    rx = mav.MAVLink(None)
    print(f"pymavlink: pack one ATTITUDE {best(lambda: msg.pack(link), N // 10):.1f} us, "
          f"parse it {best(lambda: rx.parse_buffer(buf), N // 10):.1f} us")


if __name__ == "__main__":
    main()
