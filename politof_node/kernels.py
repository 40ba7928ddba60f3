"""Fused per-pixel loops (numba, compiled on first use): the phasors of raw taps, the point
cloud, and at the end of the file the emulated sensor's rendering and the RAW12 byte work. The
descatterer's kernels are in :mod:`politof_node.estimator.kernels`, next to the numpy
reference they mirror.

Each kernel does a run of numpy passes over 1.2 MB arrays in one pass, pixel by pixel, with
the same float32 operations in the same order, so that the results are the same bits
(``tests/test_kernels.py`` runs both on the same frames and compares them with
``array_equal``). The kernels release the interpreter lock while they run (``nogil``), so the
ROS node's receiving and sending threads are not held up by them.

The numpy expressions (``phasor.py``, ``ros/conversions.py``, and ``sim/`` and
``devices/usb_protocol.py`` for the emulator's kernels) stay the reference: they run when
numba is not installed or ``POLITOF_NUMBA=0`` is set (:data:`ENABLED`). ``fastmath`` stays
off, so LLVM neither reorders nor contracts the arithmetic.
"""
from __future__ import annotations

import os

import numpy as np

try:
    if os.environ.get("POLITOF_NUMBA", "1") == "0":
        raise ImportError("POLITOF_NUMBA=0")
    from numba import njit
    ENABLED = True
except ImportError:          # the numpy reference paths are used instead
    ENABLED = False

    def njit(*args, **kwargs):
        return lambda f: f

#: numba options of every kernel (here and in :mod:`politof_node.estimator.kernels`)
JIT_OPTIONS = _JIT = dict(nogil=True, cache=True, fastmath=False, error_model="numpy")


@njit(**_JIT)
def taps_to_frame(taps, ambient, o0, o1, o2, o3, sgn, sat_level, re, im, s, sat):
    """One capture's phasor parts, offset and saturation from its raw taps (4, H, W) uint16:
    ``re = (I0 - I2) / 2``, ``im = sgn (I1 - I3)`` (``sgn`` = phase sign / 2), ``s = (I0 + I1
    + I2 + I3) / 4 - ambient``, ``sat = max_k I_k >= sat_level`` (``I_k = taps[o_k]``).

    Every step before the ambient subtraction is exact in float32 (integers below 2^18 and
    their halves and quarters), so the result has the bits of phasor.py's cv2/numpy passes,
    whose float32 or float64 products and sums are just as exact; the one rounding, ``s -
    ambient``, is the same float32 subtraction there."""
    H, W = ambient.shape
    quarter = np.float32(0.25)
    half = np.float32(0.5)
    for i in range(H):
        for j in range(W):
            a0, a1 = taps[o0, i, j], taps[o1, i, j]
            a2, a3 = taps[o2, i, j], taps[o3, i, j]
            f0, f1 = np.float32(a0), np.float32(a1)
            f2, f3 = np.float32(a2), np.float32(a3)
            re[i, j] = (f0 - f2) * half
            im[i, j] = (f1 - f3) * sgn
            s[i, j] = ((f0 + f1) + (f2 + f3)) * quarter - np.float32(ambient[i, j])
            top = max(max(a0, a1), max(a2, a3))
            sat[i, j] = np.float64(top) >= sat_level


@njit(**_JIT)
def interleave_cloud(depth, x_over_z, y_over_z, intensity, out):
    """Organized x, y, z, intensity points ``out`` (H, W, 4) from depth along the optical axis
    and each pixel's normalised coordinates; ``intensity`` (H, W) or an empty array (0).
    Returns whether every depth is finite (PointCloud2's ``is_dense``)."""
    H, W = depth.shape
    has_i = intensity.size > 0
    dense = True
    for i in range(H):
        for j in range(W):
            d = depth[i, j]
            if not np.isfinite(d):
                dense = False
            out[i, j, 0] = d * x_over_z[i, j]
            out[i, j, 1] = d * y_over_z[i, j]
            out[i, j, 2] = d
            out[i, j, 3] = intensity[i, j] if has_i else np.float32(0.0)
    return dense



# --------------------------------------------------------------------------------------------
# The emulated sensor's rendering and the RAW12 byte work of the emulator and the driver
# (``sim/world.py``, ``sim/sensor.py``, ``devices/usb_protocol.py`` hold the numpy reference)
# --------------------------------------------------------------------------------------------
@njit(**_JIT)
def phase_means_at_angle(base, s_pol, s_unpol, zr_pol, zi_pol, zr_unpol, zi_unpol, tp, tu,
                         cos_k, sin_k, t, out):
    """Mean electrons of P phase frames ``out`` (P, H, W): ``(zr cos_k + zi sin_k + s) t``
    (the float32 steps of ``World.phase_means``' numpy loop in its order) of the light behind
    the detector polarizer, combined per pixel from the angle-independent parts of
    ``World.angle_parts``: ``s = base + tp s_pol + tu s_unpol``, ``z = tp z_pol + tu
    z_unpol`` (``ExpectedPhasors.at_angle``'s float32 steps), so that any polarizer angle
    costs one pass."""
    P, H, W = out.shape
    for i in range(H):
        for j in range(W):
            s = base[i, j] + tp * s_pol[i, j]
            s = s + tu * s_unpol[i, j]
            zr = tp * zr_pol[i, j]
            zr = zr + tu * zr_unpol[i, j]
            zi = tp * zi_pol[i, j]
            zi = zi + tu * zi_unpol[i, j]
            for k in range(P):
                m = zr * cos_k[k]
                m = m + zi * sin_k[k]
                m = m + s
                out[k, i, j] = m * t


@njit(**_JIT)
def digitize(mean, normals, noise, read2, gain, sat_dn, out):
    """``SensorModel.digitize`` of flat float32 ``mean`` into ``out``: with ``noise``, ``e +
    sqrt(max(e, 0) + read2) n`` (``n`` from ``normals``), times ``gain``, rounded; then clipped
    to 0..``sat_dn``. The same float32 operations in the same order as the numpy passes."""
    zero = np.float32(0.0)
    for i in range(mean.size):
        e = mean[i]
        if noise:
            sd = e if e > zero else zero
            sd = np.sqrt(sd + read2) * normals[i]
            e = e + sd
        e = e * gain
        if noise:
            e = np.rint(e)
        if e < zero:
            e = zero
        if e > sat_dn:
            e = sat_dn
        out[i] = e


@njit(**_JIT)
def encode_raw12(values, lo, hi, out):
    """RAW12 bytes ``out`` (3 per pair) of flat float32 pixel values [DN], each rounded,
    clipped to ``lo``..``hi`` and kept to its low 12 bits (two's complement for negative codes):
    ``usb_protocol.pack_raw12(encode_values(values, mode))`` in one pass."""
    for p in range(values.size // 2):
        a = np.rint(values[2 * p])
        b = np.rint(values[2 * p + 1])
        a = min(max(a, lo), hi)
        b = min(max(b, lo), hi)
        ca = np.int32(a) & 0xFFF
        cb = np.int32(b) & 0xFFF
        out[3 * p] = ca >> 4
        out[3 * p + 1] = cb >> 4
        out[3 * p + 2] = (ca & 0x0F) | ((cb & 0x0F) << 4)


@njit(**_JIT)
def decode_raw12(data, out):
    """uint16 codes ``out`` from RAW12 bytes ``data`` (``usb_protocol.unpack_raw12``)."""
    for p in range(data.size // 3):
        b0 = np.uint16(data[3 * p])
        b1 = np.uint16(data[3 * p + 1])
        b2 = np.uint16(data[3 * p + 2])
        out[2 * p] = (b0 << 4) | (b2 & 0x0F)
        out[2 * p + 1] = (b1 << 4) | (b2 >> 4)


@njit(**_JIT)
def _splitmix(key, c):
    """SplitMix64's word ``c`` (uint64) of stream ``key`` (``sim.noise.splitmix``)."""
    z = key + (c + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(**_JIT)
def _ziggurat_slow(key, tail_key, n, i, z, k_table, w_table, f_table, r):
    """Sample ``i`` whose first word ``z`` its layer did not accept at once: the wedge test
    or the tail, then the next attempt's word (``sim.noise._settle``'s steps, one sample)."""
    one = np.uint64(1)
    attempt = np.uint64(0)
    while True:
        c = attempt * n + np.uint64(i)
        if attempt > 0:
            z = _splitmix(key, c)
        idx = z & np.uint64(0xFF)
        j = np.uint32((z >> np.uint64(9)) & np.uint64(0x7FFFFF))
        x = np.float32(j) * w_table[idx]
        neg = (z >> np.uint64(8)) & one
        if j < k_table[idx]:
            return -x if neg else x
        if idx == 0:                                   # the tail (sim.noise._tail)
            t = np.uint64(0)
            while True:
                base = np.uint64(2) * c + t * np.uint64(1 << 40)
                u1 = np.float64(_splitmix(tail_key, base) >> np.uint64(11)) + 1.0
                u2 = np.float64(_splitmix(tail_key, base + one) >> np.uint64(11)) + 1.0
                xt = -np.log(u1 * 2.0 ** -53) / r
                yt = -np.log(u2 * 2.0 ** -53)
                if yt + yt > xt * xt:
                    x = np.float32(r + xt)
                    return -x if neg else x
                t += one
        u = np.float64(z >> np.uint64(40)) * 2.0 ** -24
        xw = np.float64(x)
        if f_table[idx] + u * (f_table[idx - 1] - f_table[idx]) < np.exp(-0.5 * xw * xw):
            return -x if neg else x
        attempt += one


@njit(**_JIT)
def normals(key, tail_key, k_table, w_table, f_table, r, out):
    """Standard normal float32 samples ``out`` (flat) of ``sim.noise``'s stream ``key``:
    sample ``i`` from SplitMix64 word ``i`` where its abscissa lies inside its layer (``j <
    k_table[layer]``: ``+-j w_table[layer]``, no branch but the rare rejection: the sign is
    a table lookup); the others (NaN until then) afterwards by :func:`_ziggurat_slow`."""
    one = np.uint64(1)
    sign = np.array([1.0, -1.0], np.float32)
    cap = out.size // 16 + 64                      # ~1.2 % are rejected
    rejected = np.empty(cap, np.intp)
    m = 0
    for i in range(out.size):
        z = _splitmix(key, np.uint64(i))
        idx = z & np.uint64(0xFF)
        j = np.uint32((z >> np.uint64(9)) & np.uint64(0x7FFFFF))
        out[i] = np.float32(j) * w_table[idx] * sign[(z >> np.uint64(8)) & one]
        if j >= k_table[idx]:
            out[i] = np.float32(np.nan)
            if m < cap:
                rejected[m] = i
            m += 1
    n = np.uint64(out.size)
    for q in range(m if m <= cap else out.size):
        i = rejected[q] if m <= cap else q
        if np.isnan(out[i]):
            out[i] = _ziggurat_slow(key, tail_key, n, i, _splitmix(key, np.uint64(i)),
                                    k_table, w_table, f_table, r)
