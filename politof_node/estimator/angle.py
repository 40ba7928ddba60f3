"""Frames at any polarizer angle, turned into cross-equivalent frames (METHOD.md section 7).

Behind a detector polarizer at angle ``a`` from the source's, every per-pixel quantity of the
light (the offset s and the phasor z) follows the seed 001 model
``I(a) = c0 + a_c*cos(2a) + a_s*sin(2a)``: unpolarized light passes by half at any angle, the
polarized part (the polarized backscatter, and whatever target light keeps the source's
polarization) with Malus's weight ``cos^2(a - a0)``, ``a0`` the detector orientation of
maximum transmission. So with the polarized part ``d = parallel - cross`` known per pixel
(:class:`PolarizedPart`, from a parallel + cross pair or from the least-squares fit over three
or more angles), a frame at angle ``a`` gives the cross frame it stands for,
``x = I(a) - cos^2(a - a0) * d`` (:func:`cross_equivalent`), which is then descattered as any
cross frame (section 6). :func:`angle_penalty` says how much noisier such a frame is than a
measured cross frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from ..phasor import Frame


@dataclass
class PolarizedPart:
    """The polarized part of the light at full transmission (the parallel frame minus the
    cross one): ``re``, ``im`` phasor parts and ``s`` offset, (H, W) float32 [DN];
    ``a0_deg`` the detector angle of maximum transmission [deg] (relative to the source);
    ``variance_ratio`` the variance of this estimate of ``d`` per pixel in units of the
    variance of one frame (2 for the difference of one pair, less for a fit over many
    frames or a smoothed estimate); ``stamp`` [s] of the newest frame it came from."""

    re: np.ndarray
    im: np.ndarray
    s: np.ndarray
    a0_deg: float = 0.0
    variance_ratio: float = 2.0
    stamp: Optional[float] = None

    @property
    def shape(self):
        return self.s.shape


def malus_weight(angle_deg: float, a0_deg: float = 0.0) -> float:
    """``cos^2(angle - a0)``: the share of the polarized part a detector at ``angle_deg``
    passes (1 parallel, 0 cross)."""
    return math.cos(math.radians(float(angle_deg) - float(a0_deg))) ** 2


def _smooth(img: np.ndarray, px: int) -> np.ndarray:
    if px <= 1:
        return np.ascontiguousarray(img, np.float32)
    import cv2
    return cv2.blur(np.ascontiguousarray(img, np.float32), (int(px), int(px)),
                    borderType=cv2.BORDER_REFLECT)


def polarized_part_from_pair(parallel: Frame, cross: Frame, stamp: Optional[float] = None,
                             smoothing_px: int = 0, a0_deg: float = 0.0) -> PolarizedPart:
    """``d = parallel - cross`` of a measured pair (``a0_deg``: where the parallel frame was
    taken), box-smoothed over ``smoothing_px`` pixels (0 or 1: not smoothed; the
    backscatter varies slowly across the image, its estimate's noise does not)."""
    px = int(smoothing_px)
    parts = [_smooth(np.subtract(a, b, dtype=np.float32), px)
             for a, b in ((parallel.re, cross.re), (parallel.im, cross.im),
                          (parallel.s, cross.s))]
    return PolarizedPart(*parts, a0_deg=float(a0_deg),
                         variance_ratio=2.0 / max(px, 1) ** 2, stamp=stamp)


def fit_angles(frames: Sequence[Frame], angles_deg: Sequence[float],
               stamp: Optional[float] = None, smoothing_px: int = 0,
               a0_deg: Optional[float] = None) -> Tuple[Frame, Frame, PolarizedPart]:
    """Least squares of ``I(a) = c0 + a_c*cos(2a) + a_s*sin(2a)`` per pixel over A >= 3
    frames at distinct angles (mod 180) (the fit of
    :func:`politof_node.phasor.fit_polarizer_angles`, on phasors): the parallel and cross
    frames it gives at ``a0`` and ``a0 + 90`` and the polarized part. ``a0_deg`` None: the
    orientation is fitted, ``0.5*atan2(sum a_s, sum a_c)`` over the offsets. ValueError when
    the angles do not determine the fit."""
    if len(frames) != len(angles_deg) or not frames:
        raise ValueError(f"fit_angles: {len(frames)} frames, {len(angles_deg)} angles")
    ch = _Chunk(frames[0].s.shape, 0.0)
    for f, a in zip(frames, angles_deg):
        ch.add(f, a, 0.0)
    if _condition(ch.N) > 1e6:
        raise ValueError(f"fit_angles: angles {np.round(angles_deg, 3).tolist()} deg do not "
                         "determine the fit (need three distinct angles mod 180)")
    return _solve(ch.N, ch.B, ch.saturated, stamp, smoothing_px, a0_deg)


def _condition(N: np.ndarray) -> float:
    """Condition number of the design whose normal matrix is ``N`` (inf: undetermined)."""
    if not np.all(np.isfinite(N)) or np.linalg.matrix_rank(N) < 3:
        return math.inf
    return float(math.sqrt(np.linalg.cond(N)))


def _solve(N, B, saturated, stamp, smoothing_px, a0_deg):
    """(parallel, cross, polarized part) from the normal equations ``N`` (3, 3) and ``B``
    (3 quantities re/im/s, 3, H, W)."""
    Ninv = np.linalg.inv(N)
    c_re, c_im, c_s = np.einsum("kj,qj...->qk...", Ninv, B)
    th = (0.5 * math.atan2(float(c_s[2].sum()), float(c_s[1].sum())) if a0_deg is None
          else math.radians(float(a0_deg)))
    cos2, sin2 = math.cos(2 * th), math.sin(2 * th)

    def at(c, sign):
        return (c[0] + sign * (c[1] * cos2 + c[2] * sin2)).astype(np.float32)

    par = Frame(re=at(c_re, 1), im=at(c_im, 1), s=at(c_s, 1), saturated=saturated)
    crs = Frame(re=at(c_re, -1), im=at(c_im, -1), s=at(c_s, -1), saturated=saturated.copy())
    px = int(smoothing_px)
    d = [_smooth(2.0 * (c[1] * cos2 + c[2] * sin2), px) for c in (c_re, c_im, c_s)]
    v = np.array([0.0, 2 * cos2, 2 * sin2])
    var = float(v @ Ninv @ v)
    return par, crs, PolarizedPart(*d, a0_deg=math.degrees(th),
                                   variance_ratio=var / max(px, 1) ** 2, stamp=stamp)


def cross_equivalent(frame: Frame, part: PolarizedPart, angle_deg: float) -> Frame:
    """The cross frame that ``frame``, taken at detector angle ``angle_deg``, stands for:
    ``frame - cos^2(angle - a0) * part`` (a frame at the cross angle is returned as it is)."""
    w = malus_weight(angle_deg, part.a0_deg)
    if w < 1e-12:
        return frame
    w32 = np.float32(w)
    return Frame(re=frame.re - w32 * part.re, im=frame.im - w32 * part.im,
                 s=frame.s - w32 * part.s, saturated=frame.saturated)


def angle_penalty(cross: Frame, part: PolarizedPart, angle_deg: float,
                  gain_dn_per_e: float, read_noise_dn: float, ambient=0.0) -> np.ndarray:
    """(H, W) float32 in (0, 1]: the standard deviation of a measured cross frame over that
    of the cross-equivalent ``cross`` of a frame at ``angle_deg`` (1 at the cross angle).

    A tap's variance is ``g*(s + ambient) + r^2`` [DN^2] (shot noise of the light,
    ``gain_dn_per_e`` g, and read noise ``read_noise_dn`` r). The frame at ``a`` carries
    ``w = cos^2(a - a0)`` of the polarized offset ``s_d`` on top of the cross offset ``s_x``,
    and the subtraction adds ``w^2`` times the variance of the estimate of ``d``
    (``part.variance_ratio`` frames' worth, each with about the light of a frame half way
    between cross and parallel): with ``n = s_x + ambient + r^2/g``, the variance ratio is
    ``(n + w s_d + w^2 v (n + s_d/2)) / n``."""
    w = malus_weight(angle_deg, part.a0_deg)
    if w < 1e-12:
        return np.ones(cross.s.shape, np.float32)
    floor = np.float32(read_noise_dn ** 2 / max(gain_dn_per_e, 1e-12))
    n = np.maximum(cross.s + np.asarray(ambient, np.float32) + floor, np.float32(1e-3))
    sd = np.maximum(part.s, np.float32(0.0))
    extra = np.float32(w) * sd + np.float32(w * w * part.variance_ratio) * (n + 0.5 * sd)
    return (1.0 / np.sqrt(1.0 + extra / n)).astype(np.float32)


class _Chunk:
    """Normal equations of the frames of one stretch of time: ``N`` (3, 3) = sum m m^T and
    ``B`` (3 quantities, 3, H, W) = sum m I with m = (1, cos 2a, sin 2a), float64
    (the solve of a design far from orthogonal needs the digits float32 sums lack)."""

    def __init__(self, shape, start: float):
        self.start = self.end = float(start)
        self.N = np.zeros((3, 3))
        self.B = np.zeros((3, 3) + tuple(shape))
        self.count = 0
        self.saturated = np.zeros(shape, bool)

    def add(self, frame: Frame, angle_deg: float, stamp: float) -> None:
        a = math.radians(float(angle_deg))
        m = (1.0, math.cos(2 * a), math.sin(2 * a))
        self.N += np.outer(m, m)
        for q, img in enumerate((frame.re, frame.im, frame.s)):
            for k in range(3):
                self.B[q, k] += m[k] * img
        self.saturated |= frame.saturated
        self.count += 1
        self.end = max(self.end, float(stamp))


class AngleWindow:
    """The least-squares fit of :func:`fit_angles` over the frames of the last ``window_s``
    seconds, kept as running normal equations in ``chunks`` stretches of time (memory: a
    few images per stretch, whatever the frame rate); a stretch whose newest frame is older
    than the window is forgotten whole, so the fit covers between ``window_s`` and
    ``window_s * (1 + 1/chunks)`` seconds. ``max_condition`` bounds the condition number of
    the fit's design (angles too close together, e.g. all near cross, give no fit)."""

    def __init__(self, window_s: float, chunks: int = 3, max_condition: float = 30.0):
        if not window_s > 0:
            raise ValueError(f"window_s: must be > 0, got {window_s}")
        self.window_s = float(window_s)
        self.chunk_s = self.window_s / max(int(chunks), 1)
        self.max_condition = float(max_condition)
        self._chunks: list = []
        self._shape = None

    def reset(self) -> None:
        self._chunks = []
        self._shape = None

    def add(self, frame: Frame, angle_deg: float, stamp: float) -> None:
        """Add a frame taken at ``angle_deg`` (stamped ``stamp`` [s]); a frame of another
        size starts the window afresh."""
        if self._shape != frame.s.shape:
            self.reset()
            self._shape = frame.s.shape
        self._chunks = [c for c in self._chunks if c.end >= stamp - self.window_s]
        if not self._chunks or stamp - self._chunks[-1].start >= self.chunk_s:
            self._chunks.append(_Chunk(self._shape, stamp))
        self._chunks[-1].add(frame, angle_deg, stamp)

    @property
    def count(self) -> int:
        return sum(c.count for c in self._chunks)

    def _normal(self) -> np.ndarray:
        return sum((c.N for c in self._chunks), np.zeros((3, 3)))

    def condition(self) -> float:
        """Condition number of the fit over the frames held (inf: undetermined)."""
        return _condition(self._normal())

    def fit(self, stamp: Optional[float] = None, smoothing_px: int = 0,
            a0_deg: Optional[float] = None) -> Optional[Tuple[Frame, Frame, PolarizedPart]]:
        """(parallel, cross, polarized part) of the fit over the window, as
        :func:`fit_angles` gives them; None while the angles held do not determine it."""
        if not self._chunks or self.condition() > self.max_condition:
            return None
        B = sum(c.B for c in self._chunks)
        sat = np.zeros(self._shape, bool)
        for c in self._chunks:
            sat |= c.saturated
        return _solve(self._normal(), B, sat, stamp, smoothing_px, a0_deg)


__all__ = ["AngleWindow", "PolarizedPart", "malus_weight", "polarized_part_from_pair", "fit_angles",
           "cross_equivalent", "angle_penalty"]
