"""A fast source of standard normal float32 noise for the emulated sensor's frames.

:class:`FastNormal` has the one method of ``numpy.random.Generator`` that
:meth:`politof_node.sim.sensor.SensorModel.digitize` uses, ``standard_normal(shape,
dtype=np.float32)``, at a fraction of its cost: a frame's noise is the exact normal
distribution, drawn with Marsaglia and Tsang's ziggurat (256 layers, 23-bit abscissae, as
numpy's own float32 normals) from counter-based 64-bit words: word ``c`` of a frame is
SplitMix64's output for state ``key + (c + 1) * 0x9E3779B97F4A7C15`` (Steele, Lea and Flood
2014; it passes BigCrush), ``key`` a fresh 64-bit draw of numpy's default Generator per frame.

Sample ``i`` of an ``n``-sample frame first takes word ``i``: bits 0-7 pick the layer, bit 8
the sign, bits 9-31 the abscissa; ~99 % are accepted at once. The rest: the layer's wedge
test (bits 40-63 of the word are its uniform), or in the base layer the tail beyond r = 3.654
(uniforms from the key ``key ^ TAIL_KEY``, tried until a tail sample comes, :func:`_tail`);
a sample that the wedge test rejects tries word ``a n + i`` at attempt ``a``.
``kernels.normals`` does the first words in one tight loop and the rejected samples one by
one after it, :func:`_first_pass` and :func:`_settle` the same integer and float steps with
numpy, so a frame's noise has the same bits with and without numba (up to the last bit of
``exp``/``log`` in a wedge or tail decision, where libm's and numpy's may differ: by estimate
a chance below 1e-6 per frame).
"""
from __future__ import annotations

import math

import numpy as np

from .. import kernels

#: SplitMix64's increment and output multipliers
GOLDEN = np.uint64(0x9E3779B97F4A7C15)
MIX1 = np.uint64(0xBF58476D1CE4E5B9)
MIX2 = np.uint64(0x94D049BB133111EB)
#: key of the tail's uniforms, XOR-ed into the frame's key
TAIL_KEY = np.uint64(0xD1B54A32D192ED03)

#: ziggurat layers, the base strip's edge r and the layer area v (Marsaglia & Tsang 2000)
ZIG_LAYERS = 256
ZIG_R = 3.6541528853610088
ZIG_V = 4.92867323399e-3
_M = float(1 << 23)          # abscissae are 23-bit integers


def _tables():
    """(k uint32, w float32, f float64): accept below ``k[i]``, abscissa ``j * w[i]``, density
    ``f[i]`` at layer i's outer edge; ``k`` rounded down, so a fast accept is always right."""
    k = np.zeros(ZIG_LAYERS, np.float64)
    w = np.zeros(ZIG_LAYERS, np.float64)
    f = np.zeros(ZIG_LAYERS, np.float64)
    dn = tn = ZIG_R
    q = ZIG_V / math.exp(-0.5 * dn * dn)
    k[0] = dn / q * _M
    w[0] = q / _M
    w[-1] = dn / _M
    f[0] = 1.0
    f[-1] = math.exp(-0.5 * dn * dn)
    for i in range(ZIG_LAYERS - 2, 0, -1):
        dn = math.sqrt(-2.0 * math.log(ZIG_V / dn + math.exp(-0.5 * dn * dn)))
        k[i + 1] = dn / tn * _M
        tn = dn
        f[i] = math.exp(-0.5 * dn * dn)
        w[i] = dn / _M
    return np.floor(k).astype(np.uint32), w.astype(np.float32), f


ZIG_K, ZIG_W, ZIG_F = _tables()


def splitmix(key: np.uint64, counters: np.ndarray) -> np.ndarray:
    """SplitMix64 words (uint64) for the given counters (uint64) of stream ``key``."""
    with np.errstate(over="ignore"):
        z = np.uint64(key) + (counters + np.uint64(1)) * GOLDEN
        z = (z ^ (z >> np.uint64(30))) * MIX1
        z = (z ^ (z >> np.uint64(27))) * MIX2
    return z ^ (z >> np.uint64(31))


def _abscissa(z: np.ndarray):
    """(layer, |x| float32, accepted at once, sign negative) of words ``z``."""
    idx = (z & np.uint64(0xFF)).astype(np.intp)
    j = ((z >> np.uint64(9)) & np.uint64(0x7FFFFF)).astype(np.uint32)
    x = j.astype(np.float32) * ZIG_W[idx]
    neg = ((z >> np.uint64(8)) & np.uint64(1)).astype(bool)
    return idx, x, j < ZIG_K[idx], neg


def _first_pass(key: np.uint64, out: np.ndarray) -> np.ndarray:
    """``out`` (flat float32) gets the samples that word ``i`` accepts at once, NaN
    elsewhere; returns the indices of the others."""
    z = splitmix(key, np.arange(out.size, dtype=np.uint64))
    _, x, ok, neg = _abscissa(z)
    out[:] = np.where(ok, np.where(neg, -x, x), np.float32(np.nan))
    return np.flatnonzero(~ok)


def _settle(key: np.uint64, out: np.ndarray, todo: np.ndarray) -> None:
    """The samples ``todo`` (indices into flat ``out``) that the first pass left: the wedge
    test or the tail, then, if rejected, the next attempt's word."""
    n = np.uint64(out.size)
    tail_key = np.uint64(key) ^ TAIL_KEY
    attempt = 0
    while todo.size:
        c = np.uint64(attempt) * n + todo.astype(np.uint64)
        z = splitmix(key, c)
        idx, x, ok, neg = _abscissa(z)
        done = ok.copy()
        u = (z >> np.uint64(40)).astype(np.float64) * 2.0 ** -24
        wedge = ~ok & (idx > 0)
        iw = idx[wedge]
        xw = x[wedge].astype(np.float64)
        done[wedge] = ZIG_F[iw] + u[wedge] * (ZIG_F[iw - 1] - ZIG_F[iw]) < np.exp(-0.5 * xw * xw)
        tail = ~ok & (idx == 0)
        if tail.any():
            x[tail] = _tail(tail_key, c[tail])
            done[tail] = True
        acc = todo[done]
        out[acc] = np.where(neg[done], -x[done], x[done])
        todo = todo[~done]
        attempt += 1


def _tail(tail_key: np.uint64, c: np.ndarray) -> np.ndarray:
    """|x| float32 beyond r for the samples of counters ``c`` that fell in the tail:
    Marsaglia's ``r + x``, ``x = -ln(u1) / r``, tried until ``2 (-ln u2) > x^2``; try ``t``
    takes words ``2 c + t 2^40`` and ``2 c + 1 + t 2^40`` of ``tail_key``."""
    x = np.zeros(c.size, np.float64)
    left = np.arange(c.size)
    t = 0
    while left.size:
        base = np.uint64(2) * c[left] + np.uint64(t) * np.uint64(1 << 40)
        u1 = (splitmix(tail_key, base) >> np.uint64(11)).astype(np.float64) + 1.0
        u2 = (splitmix(tail_key, base + np.uint64(1)) >> np.uint64(11)).astype(np.float64) + 1.0
        xt = -np.log(u1 * 2.0 ** -53) / ZIG_R                # uniforms in (0, 1]
        yt = -np.log(u2 * 2.0 ** -53)
        ok = yt + yt > xt * xt
        x[left[ok]] = ZIG_R + xt[ok]
        left = left[~ok]
        t += 1
    return x.astype(np.float32)


def standard_normal_f32(key: int, out: np.ndarray) -> np.ndarray:
    """Fill the flat float32 array ``out`` with standard normal samples of stream ``key``
    (the same bits with the numba kernel and without); returns ``out``."""
    key = np.uint64(key)
    if kernels.ENABLED:
        kernels.normals(key, key ^ TAIL_KEY, ZIG_K, ZIG_W, ZIG_F, ZIG_R, out)
    else:
        _settle(key, out, _first_pass(key, out))
    return out


class FastNormal:
    """Standard normal float32 noise, a fresh SplitMix64 stream per call, keyed by numpy's
    default Generator seeded with ``seed`` (so a seed reproduces the sequence of frames)."""

    def __init__(self, seed=None):
        self._keys = np.random.default_rng(seed)

    def standard_normal(self, shape, dtype=np.float32) -> np.ndarray:
        """An array of ``shape`` float32 standard normal samples (float32 only)."""
        if np.dtype(dtype) != np.float32:
            raise ValueError(f"FastNormal: float32 only, got {np.dtype(dtype)}")
        out = np.empty(shape, np.float32)
        key = self._keys.integers(0, 2 ** 64, dtype=np.uint64)
        standard_normal_f32(key, out.reshape(-1))
        return out
