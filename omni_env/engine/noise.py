"""The counter-based normals inside the kernels (numba twin of ``omni_env.model.noise``).

Normal number f of a stream under a period's key, computed where it is used: no noise buffers,
no Generator call in the hot path. The constants and the ziggurat's tables are the model's;
the arithmetic is written again here and tested equal to ``counter_normals``.
"""

from __future__ import annotations

import numba
import numpy as np

from ..model.noise import _GAMMA, _MIX1, _MIX2, _U53, _ZIG_R, ZIGGURAT

__all__ = ["normal", "uniform"]

_ZIG_K, _ZIG_W, _ZIG_F = ZIGGURAT


def _mix_impl(z):  # pragma: no cover - numba twin of _mix_np (uint64 in, uint64 out)
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def _bits_impl(key, c):  # pragma: no cover - numba twin of _bits_np
    return _mix(key ^ _mix((c + np.uint64(1)) * _GAMMA))


def _uniform_impl(key, stream, f):  # pragma: no cover
    # numba twin of counter_uniforms: uniform number f in [0, 1) of the stream under key
    c = (np.uint64(stream) << np.uint64(58)) | (np.uint64(f) << np.uint64(6))
    return np.float64(_bits(key, c) >> np.uint64(11)) * _U53


def _normal_impl(key, stream, f):  # pragma: no cover
    # numba twin of counter_normals: normal number f of the stream (int) under key (uint64).
    # Inlined at every draw is only the ziggurat's common case (98.8 %); the rare rest is a
    # call (_normal_slow): inlined too, its loops and libm calls made the fused kernel's ADC
    # loop ~9 % slower (measured alone, 548 vs 500 ns for a robot's 60 samples)
    base = (np.uint64(stream) << np.uint64(58)) | (np.uint64(f) << np.uint64(6))
    h = _bits(key, base)
    iz = np.int64(h & np.uint64(127))
    hz = np.int64(h) >> np.int64(8)
    if abs(hz) < _ZIG_K[iz]:
        return hz * _ZIG_W[iz]
    return _normal_slow(key, base, h)


def _normal_slow_impl(key, base, h):  # pragma: no cover
    # the ziggurat from draw s = 0 (bits h of counter base) on, when its common case failed
    s = np.uint64(0)
    while True:
        iz = np.int64(h & np.uint64(127))
        hz = np.int64(h) >> np.int64(8)
        x = hz * _ZIG_W[iz]
        if abs(hz) < _ZIG_K[iz]:
            return x
        if iz == 0:  # the tail beyond r
            while True:
                s += np.uint64(1)
                u1 = (np.float64(_bits(key, base | s) >> np.uint64(11)) + 1.0) * _U53
                s += np.uint64(1)
                u2 = (np.float64(_bits(key, base | s) >> np.uint64(11)) + 1.0) * _U53
                xt = -np.log(u1) / _ZIG_R
                y = -np.log(u2)
                if y + y >= xt * xt:
                    return _ZIG_R + xt if hz > 0 else -_ZIG_R - xt
        s += np.uint64(1)
        u = np.float64(_bits(key, base | s) >> np.uint64(11)) * _U53
        if _ZIG_F[iz] + u * (_ZIG_F[iz - 1] - _ZIG_F[iz]) < np.exp(-0.5 * x * x):
            return x
        s += np.uint64(1)
        h = _bits(key, base | s)



_inline = numba.njit(cache=True, inline="always")
# the hash inlined at each draw: left to LLVM, the fused kernel's ten draw sites stayed calls
# (its assembly), and a call spills the caller's live floating-point values, all of which the
# x86-64 calling convention clobbers (docs/benchmarks.md)
_mix = _inline(_mix_impl)
_bits = _inline(_bits_impl)
_normal_slow = numba.njit(cache=True)(_normal_slow_impl)
normal = _inline(_normal_impl)
uniform = _inline(_uniform_impl)
