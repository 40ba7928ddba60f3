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
def phase_means(s, zr, zi, cos_k, sin_k, t, out):
    """Mean electrons of P phase frames ``out`` (P, H, W): ``(zr cos_k + zi sin_k + s) t``,
    the float32 steps of ``World.render_phase_frames`` in its order."""
    P, H, W = out.shape
    for k in range(P):
        c, sn = cos_k[k], sin_k[k]
        for i in range(H):
            for j in range(W):
                m = zr[i, j] * c
                m = m + zi[i, j] * sn
                m = m + s[i, j]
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
