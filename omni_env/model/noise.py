"""Counter-based standard normals: the simulator's noise, the same in every tier and thread.

Every normal of a period is a pure function of (key, stream, index): the fused engine computes
them in place (``omni_env.engine.noise``), the model tier draws them here with numpy, so both
tiers give the same frames for the same generator streams, whatever the thread count.

"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["STREAM_ADC", "STREAM_FAULTS", "STREAM_HOLD", "STREAM_SLIP", "ZIGGURAT", "counter_normals",
           "counter_uniforms", "draw_key"]

# Normal number f of a stream (f = flat C-order index into the period's (N, n, S) ADC noise or
# (N, loop_steps, 3) slip noise, S = the largest sample count, 1 with fast_adc) is a pure
# function of (key, stream, f): no state is carried from one number to the next, so the values
# do not depend on the thread count or on the order the robots run in. The key is one
# ``rng.integers`` draw per period and stream (``draw_key``).
#
# Uniform bits: h(c) = mix(key ^ mix((c + 1) * GAMMA)) on the 64-bit counter c = stream << 58 |
# f << 6 | s (s = 0, 1, ... the draws one normal uses), mix = splitmix64's finalizer (a
# bijection of uint64 with full avalanche). Hashing the counter before the key enters keeps two
# keys from giving shifted copies of one sequence (as key + c * GAMMA would).
# Normal: Marsaglia & Tsang's ziggurat (J. Stat. Softw. 5(8), 2000; 128 layers, exact by
# rejection): layer iz = h & 127, signed value hz = h >> 8 (56 bits, arithmetic shift); return
# hz * w[iz] when |hz| < k[iz] (98.8 % of draws, integer compare and one multiply), else the
# wedge test or the tail beyond r = 3.44 with further draws s = 1, 2, ...

STREAM_ADC = 0  # counter stream of the ADC sample noise
STREAM_SLIP = 1  # counter stream of the wheel-slip noise
STREAM_FAULTS = 2  # counter stream of the IR dropouts and outliers (uniforms)
STREAM_HOLD = 3  # counter stream of the held ADC output's own noise (one normal per reading)
_GAMMA = np.uint64(0x9E3779B97F4A7C15)  # splitmix64 increment (golden ratio)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)  # splitmix64 finalizer multipliers (Stafford mix 13)
_MIX2 = np.uint64(0x94D049BB133111EB)
_U53 = 2.0 ** -53
_ZIG_R = 3.442619855899  # start of the ziggurat's tail
_ZIG_V = 9.91256303526217e-3  # area of each of the 128 layers


def _zig_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ziggurat tables (Marsaglia & Tsang's zigset, with 2^55 in place of 2^31): k (int64
    thresholds on |hz|), w (hz -> x scale), f (exp(-x^2 / 2) at the layer edges)."""
    m1 = 2.0 ** 55
    k = np.zeros(128, dtype=np.int64)
    w = np.zeros(128)
    f = np.zeros(128)
    dn = tn = _ZIG_R
    q = _ZIG_V / math.exp(-0.5 * dn * dn)
    k[0] = int(dn / q * m1)
    w[0] = q / m1
    w[127] = dn / m1
    f[0] = 1.0
    f[127] = math.exp(-0.5 * dn * dn)
    for i in range(126, 0, -1):
        dn = math.sqrt(-2.0 * math.log(_ZIG_V / dn + math.exp(-0.5 * dn * dn)))
        k[i + 1] = int(dn / tn * m1)
        tn = dn
        f[i] = math.exp(-0.5 * dn * dn)
        w[i] = dn / m1
    for a in (k, w, f):
        a.setflags(write=False)
    return k, w, f


_ZIG_K, _ZIG_W, _ZIG_F = ZIGGURAT = _zig_tables()




def _mix_np(z: np.ndarray) -> np.ndarray:
    """splitmix64's finalizer on a uint64 array (wrapping arithmetic)."""
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def _bits_np(key: np.uint64, c: np.ndarray) -> np.ndarray:
    """The 64 uniform bits of counters c (uint64 array)."""
    return _mix_np(key ^ _mix_np((c + np.uint64(1)) * _GAMMA))


def draw_key(rng: np.random.Generator) -> np.uint64:
    """One period's 64-bit noise key from ``rng``: its next raw 64-bit output, the value
    ``rng.integers(0, 2**64, dtype=np.uint64)`` returns, at a fifth of the cost."""
    return np.uint64(rng.bit_generator.random_raw())


def counter_normals(key: int | np.uint64, shape: tuple[int, ...], stream: int) -> np.ndarray:
    """Standard normals of ``shape`` from the counter-based generator (numpy reference).

    Element f (flat C-order index) is a function of (key, stream, f) only; the fused kernel
    computes the same numbers in place (see the comment above ``_zig_tables``). Vectorized: the
    ziggurat's rare slow cases are redone on the shrinking set of pending elements.
    """
    if not 0 <= stream < 64:
        raise ValueError(f"stream must be in [0, 64), got {stream}")
    key = np.uint64(key)
    size = math.prod(shape)
    if size >= 2**52:
        raise ValueError(f"too many normals for the counter: {size}")
    z = np.empty(size)
    pend = np.arange(size)
    base = (np.uint64(stream) << np.uint64(58)) | (pend.astype(np.uint64) << np.uint64(6))
    s = np.zeros(size, dtype=np.uint64)
    h = _bits_np(key, base)
    while pend.size:
        iz = (h & np.uint64(127)).astype(np.intp)
        hz = h.view(np.int64) >> np.int64(8)
        x = hz * _ZIG_W[iz]
        fast = np.abs(hz) < _ZIG_K[iz]
        z[pend[fast]] = x[fast]
        tail = ~fast & (iz == 0)
        if tail.any():
            z[pend[tail]] = _tail_np(key, base[tail], s[tail], hz[tail] > 0)
        wedge = ~fast & (iz != 0)
        pend, base, s, iz, x = pend[wedge], base[wedge], s[wedge] + np.uint64(1), iz[wedge], \
            x[wedge]
        u = (_bits_np(key, base | s) >> np.uint64(11)).astype(np.float64) * _U53
        ok = _ZIG_F[iz] + u * (_ZIG_F[iz - 1] - _ZIG_F[iz]) < np.exp(-0.5 * x * x)
        z[pend[ok]] = x[ok]
        pend, base, s = pend[~ok], base[~ok], s[~ok] + np.uint64(1)
        h = _bits_np(key, base | s)
    return z.reshape(shape)


def _tail_np(key: np.uint64, base: np.ndarray, s: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """The ziggurat's tail beyond r for the pending elements (counters base | s, s going on)."""
    out = np.empty(len(base))
    todo = np.arange(len(base))
    while todo.size:
        s = s + np.uint64(1)
        u1 = ((_bits_np(key, base | s) >> np.uint64(11)).astype(np.float64) + 1.0) * _U53
        s = s + np.uint64(1)
        u2 = ((_bits_np(key, base | s) >> np.uint64(11)).astype(np.float64) + 1.0) * _U53
        xt = -np.log(u1) / _ZIG_R
        y = -np.log(u2)
        ok = y + y >= xt * xt
        out[todo[ok]] = np.where(pos[ok], _ZIG_R + xt[ok], -_ZIG_R - xt[ok])
        todo, base, s, pos = todo[~ok], base[~ok], s[~ok], pos[~ok]
    return out


def counter_uniforms(key: int | np.uint64, shape: tuple[int, ...], stream: int) -> np.ndarray:
    """Uniforms in [0, 1) of ``shape``: element f is the top 53 bits of h(stream << 58 | f << 6)
    times 2^-53 (the bits a normal's first draw uses; a stream holds normals or uniforms, not
    both). The fused kernel computes the same numbers in place (``engine.noise.uniform``)."""
    if not 0 <= stream < 64:
        raise ValueError(f"stream must be in [0, 64), got {stream}")
    f = np.arange(math.prod(shape), dtype=np.uint64)
    c = (np.uint64(stream) << np.uint64(58)) | (f << np.uint64(6))
    return ((_bits_np(np.uint64(key), c) >> np.uint64(11)).astype(np.float64) * _U53).reshape(shape)
