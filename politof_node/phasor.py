"""Taps to phasors and offsets; parallel/cross equivalents from any set of polarizer angles.

METHOD.md section 1: with taps ``I_k = s + a*cos(phi - k*pi/2)`` (after tap order, sign and
phase offset), ``z = ((I0 - I2) + 1j*(I1 - I3)) / 2`` and ``s = mean(I_k)``. The ambient frame
is subtracted from every tap first; it cancels in z but not in s.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .capture import Capture, CaptureError, angle_kind
from .config import Calibration


class Frame:
    """One polarizer state, ambient removed: phasor ``z`` (H, W) complex64 [DN] (kept as its
    float32 parts ``re``, ``im``, which the per-frame hot path works on), offset ``s`` (H, W)
    float32 [DN], ``saturated`` (H, W) bool (any raw tap at or above saturation)."""

    __slots__ = ("re", "im", "s", "saturated")

    def __init__(self, z=None, s=None, saturated=None, re=None, im=None):
        if z is not None:
            z = np.asarray(z)
            re, im = z.real, z.imag
        self.re = np.ascontiguousarray(re, dtype=np.float32)
        self.im = np.ascontiguousarray(im, dtype=np.float32)
        self.s = np.asarray(s, dtype=np.float32)
        self.saturated = (np.zeros(self.re.shape, bool) if saturated is None
                          else np.asarray(saturated, dtype=bool))

    @property
    def z(self) -> np.ndarray:
        out = np.empty(self.re.shape, np.complex64)
        out.real = self.re
        out.imag = self.im
        return out


def phasor_parts(taps, ambient, calib: Calibration):
    """Phasor parts and offset of taps ``(..., 4, H, W)`` with ``ambient`` ``(..., H, W)``.

    Returns ``(re, im, s)`` float32 of shape ``(..., H, W)`` [DN]; the calibration's tap order,
    phase sign and phase offset are applied, so ``atan2(im, re)`` is the path phase.
    """
    t = np.asarray(taps, dtype=np.float32)
    o = calib.tap_order
    i0, i1, i2, i3 = (t[..., o[k], :, :] for k in range(4))
    amb = np.asarray(ambient, dtype=np.float32)
    if t.ndim == 3 and i0.flags.c_contiguous and amb.ndim == 2:
        import cv2                  # one fused pass per output (the per-frame hot path)
        sgn = 0.5 * calib.phase_sign
        re = cv2.addWeighted(i0, 0.5, i2, -0.5, 0.0)
        im = cv2.addWeighted(i1, sgn, i3, -sgn, 0.0)
        s = cv2.addWeighted(i0, 0.25, i1, 0.25, 0.0)
        s += cv2.addWeighted(i2, 0.25, i3, 0.25, 0.0)
        s -= amb
    else:
        re = np.subtract(i0, i2)
        re *= np.float32(0.5)
        im = np.subtract(i1, i3)
        im *= np.float32(0.5 * calib.phase_sign)
        s = np.add(i0, i1)
        s += i2
        s += i3
        s *= np.float32(0.25)
        s -= amb
    re, im = _rotate(re, im, calib)
    return re, im, s


def _rotate(re, im, calib: Calibration):
    """The calibration's phase offset applied to the phasor parts (none: unchanged)."""
    if calib.phase_offset_rad:
        c, s_ = np.float32(np.cos(calib.phase_offset_rad)), np.float32(np.sin(calib.phase_offset_rad))
        re, im = re * c + im * s_, im * c - re * s_
    return re, im


def frame_from_taps(taps, ambient, calib: Calibration, fused: bool = True) -> Frame:
    """:class:`Frame` of one polarizer state from taps (4, H, W) and ambient (H, W) [DN].

    Raw uint16 taps (the sensor's and the ROS messages') take one fused pass
    (:func:`politof_node.kernels.taps_to_frame`, the same bits); anything else the passes
    of :func:`phasor_parts` (also with ``fused=False``: the reference the kernel is tested
    against)."""
    from . import kernels
    t = np.asarray(taps)
    amb = np.asarray(ambient)
    if (fused and kernels.ENABLED and t.dtype == np.uint16 and t.ndim == 3 and t.shape[0] == 4
            and amb.shape == t.shape[1:] and amb.dtype in (np.uint16, np.float32)):
        shape = amb.shape
        re, im, s = (np.empty(shape, np.float32) for _ in range(3))
        sat = np.empty(shape, bool)
        o = [int(k) for k in calib.tap_order]
        kernels.taps_to_frame(t, amb, o[0], o[1], o[2], o[3],
                              np.float32(0.5 * calib.phase_sign),
                              calib.saturation_level_dn, re, im, s, sat)
        re, im = _rotate(re, im, calib)
        return Frame(re=re, im=im, s=s, saturated=sat)
    re, im, s = phasor_parts(taps, ambient, calib)
    # compared as they came (uint16 DN): no second float copy
    if t.ndim == 3 and t.shape[0] == 4 and t.dtype in (np.uint16, np.float32):
        import cv2
        top = cv2.max(cv2.max(t[0], t[1]), cv2.max(t[2], t[3]))
    else:
        top = np.max(t, axis=-3)
    sat = top >= calib.saturation_level_dn
    return Frame(re=re, im=im, s=s, saturated=sat)


@dataclass
class PolarizerPair:
    """Parallel and cross frames (measured, or fitted from >= 3 angles) of one capture.

    ``theta_deg``: the fitted detector orientation at which light is parallel to the source,
    relative to the capture's angle zero (0 when 0 and 90 degree frames were measured).
    ``parallel`` is None for a cross-only capture.
    """

    parallel: Optional[Frame]
    cross: Frame
    theta_deg: float = 0.0
    fitted: bool = False


def fit_polarizer_angles(taps, ambient, angles_deg):
    """Least-squares fit of METHOD.md section 7 over A >= 3 polarizer angles.

    ``taps`` (A, 4, H, W), ``ambient`` (A, H, W). Per pixel and tap,
    ``I(alpha) = c0 + a_c*cos(2 alpha) + a_s*sin(2 alpha)``. The orientation ``theta`` is
    global (one polarizer, one stage zero): ``0.5*atan2(sum a_s, sum a_c)`` over the
    ambient-subtracted offsets, i.e. weighted by the polarized signal. Returns
    ``(taps_parallel (4, H, W), ambient_parallel (H, W), taps_cross, ambient_cross,
    theta_deg, theta_map_deg (H, W))``.
    """
    a = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    M = np.stack([np.ones_like(a), np.cos(2 * a), np.sin(2 * a)], axis=1)   # (A, 3)
    if np.linalg.matrix_rank(M) < 3:
        raise CaptureError(f"angles_deg: {np.rad2deg(a).tolist()} do not determine the fit "
                           "(need three distinct angles mod 180)")
    P = np.linalg.pinv(M)                                                    # (3, A)
    A = taps.shape[0]
    flat = np.concatenate([np.asarray(taps, np.float64).reshape(A, -1),
                           np.asarray(ambient, np.float64).reshape(A, -1)], axis=1)
    coef = P @ flat                                                          # (3, N)
    n_t = int(np.prod(taps.shape[1:]))
    ct, ca = coef[:, :n_t].reshape((3,) + taps.shape[1:]), coef[:, n_t:].reshape((3,) + ambient.shape[1:])
    off = ct.mean(axis=1) - ca                                               # (3, H, W) offsets
    theta = 0.5 * np.arctan2(off[2].sum(), off[1].sum())
    theta_map = 0.5 * np.arctan2(off[2], off[1])

    def at(c, ang):
        return (c[0] + c[1] * np.cos(2 * ang) + c[2] * np.sin(2 * ang)).astype(np.float32)

    return (at(ct, theta), at(ca, theta), at(ct, theta + np.pi / 2), at(ca, theta + np.pi / 2),
            float(np.rad2deg(theta)), np.rad2deg(theta_map).astype(np.float32))


def polarizer_pair(cap: Capture, calib: Calibration, fmod_hz: Optional[float] = None) -> PolarizerPair:
    """Parallel and cross frames of a capture (one frequency of a multi-frequency one).

    Measured 0 and 90 degree frames are used as they are (several frames at the same state are
    averaged); otherwise three or more angles are fitted (section 7).
    """
    c = cap.at_frequency(fmod_hz)
    kinds = [angle_kind(a) for a in c.angles_deg]
    if "parallel" in kinds and "cross" in kinds or (len(kinds) == 1 and kinds[0] == "cross"):
        def pick(kind):
            idx = [i for i, k in enumerate(kinds) if k == kind]
            if not idx:
                return None
            t = c.taps[idx].mean(axis=0) if len(idx) > 1 else c.taps[idx[0]]
            amb = c.ambient[idx].mean(axis=0) if len(idx) > 1 else c.ambient[idx[0]]
            sat = np.any(c.taps[idx] >= calib.saturation_level_dn, axis=(0, 1))
            re, im, s = phasor_parts(t, amb, calib)
            return Frame(re=re, im=im, s=s, saturated=sat)
        return PolarizerPair(parallel=pick("parallel"), cross=pick("cross"))
    tp, ap, tx, ax, theta, _ = fit_polarizer_angles(c.taps, c.ambient, c.angles_deg)
    sat = np.any(c.taps >= calib.saturation_level_dn, axis=(0, 1))
    pr, pi, sp = phasor_parts(tp, ap, calib)
    xr, xi, sx = phasor_parts(tx, ax, calib)
    return PolarizerPair(parallel=Frame(re=pr, im=pi, s=sp, saturated=sat),
                         cross=Frame(re=xr, im=xi, s=sx, saturated=sat.copy()),
                         theta_deg=theta, fitted=True)
