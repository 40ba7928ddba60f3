"""Pixel rays, fog-start phase, path length to range and depth, organized point clouds.

Optical frame (REP 103 ``*_optical_frame``): x right, y down, z forward, metres. A pixel's
unit ray ``v`` comes from the intrinsics K (and OpenCV distortion, undistorted exactly with
cv2.undistortPoints). The source sits at ``b`` (``light_offset_m``), so light reaching the
point ``r*v`` travels the round-trip path ``L(r) = r + |r*v - b|`` (METHOD.md section 3, 6).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .config import FogStart
from .units import metres_per_radian


def pixel_rays(K, shape, dist=None):
    """Unit rays (H, W, 3) float64 and normalised coordinates (H, W, 2) (x/z, y/z)."""
    H, W = shape
    K = np.asarray(K, dtype=np.float64)
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    if dist is not None and np.any(np.asarray(dist) != 0):
        import cv2
        pts = np.stack([u.ravel(), v.ravel()], axis=-1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        # the iterative solver with a tight criterion: the default 5 iterations leave
        # ~0.1 px of error at the corners of a wide lens
        und = cv2.undistortPoints(pts, K, np.asarray(dist, dtype=np.float64).ravel(),
                                  None, None, criteria=crit)
        xn = und.reshape(H, W, 2)
    else:
        xn = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], axis=-1)
        # a skewed K: x depends on y too
        if K[0, 1] != 0:
            xn[..., 0] -= K[0, 1] * xn[..., 1] / K[0, 0]
    d = np.concatenate([xn, np.ones((H, W, 1))], axis=-1)
    rays = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return rays, xn


def path_length_m(r, rays, b):
    """Round-trip path [m] ``r + |r*v - b|`` for range ``r`` [m] along unit ``rays``."""
    p = np.asarray(r)[..., None] * rays - np.asarray(b)
    return np.asarray(r) + np.linalg.norm(p, axis=-1)


def depth_from_path_m(L, vb, b2, half_vz):
    """Depth along the optical axis [m] from the round-trip path ``L`` [m]: the exact inverse
    of ``L = r + |r*v - b|`` for the range r, times v_z: ``v_z (L^2 - |b|^2) / (2 (L - v.b))``.

    ``vb`` = v.b per pixel [m], ``b2`` = |b|^2 [m^2], ``half_vz`` = v_z / 2 per pixel (0.5: the
    range itself). In ``L``'s precision, in the order of the descatterer's kernel
    (:func:`politof_node.estimator.kernels.depth_and_flags`), which it is the reference of;
    division by zero gives inf/NaN, without a warning.
    """
    den = L - vb
    d = L * L
    d -= b2
    d *= half_vz
    with np.errstate(divide="ignore", invalid="ignore"):
        d /= den
    return d


def range_from_path_m(L, vb, b2):
    """Range along the ray [m] from path ``L`` [m] (:func:`depth_from_path_m` with v_z = 1)."""
    return depth_from_path_m(np.asarray(L, np.result_type(L, np.float32)), vb, b2, 0.5)


@dataclass(frozen=True)
class GeometryKey:
    K: tuple
    dist: tuple
    shape: tuple
    b: tuple
    fmod_hz: float
    fog_kind: str
    fog_value_m: float
    fog_end: tuple
    min_depth_m: float
    max_depth_m: float


class Geometry:
    """Everything per pixel that depends only on the camera, source and configuration.

    Built once per (intrinsics, distortion, image size, source offset, frequency, fog start,
    depth limits) and shared by every frame (``Geometry.get`` caches instances). Arrays:

    - ``rays`` (H, W, 3) float64 unit rays; ``xn`` (H, W, 2) normalised image coordinates
    - ``vz``, ``vb`` (H, W) float32: v_z and v.b; ``b2`` scalar |b|^2 [m^2]
    - ``phi0`` (H, W) float64: path phase [rad] where scattering begins
    - ``phi_min`` (H, W) float32: path phase of ``min_depth_m``; depths are unwrapped into
      [phi_min, phi_min + 2*pi)
    """

    def __init__(self, K, shape, light_offset_m, fmod_hz, fog_start: FogStart,
                 dist=None, min_depth_m: float = 0.05, max_depth_m: float = 1.8,
                 fog_end: Optional[FogStart] = None):
        self.K = np.asarray(K, dtype=np.float64)
        self.dist = None if dist is None else np.asarray(dist, dtype=np.float64).ravel()
        self.shape = tuple(shape)
        self.b = np.asarray(light_offset_m, dtype=np.float64)
        self.fmod_hz = float(fmod_hz)
        self.fog_start = fog_start
        self.min_depth_m = float(min_depth_m)
        self.max_depth_m = float(max_depth_m)
        self.mpr = metres_per_radian(self.fmod_hz)          # metres of path per radian
        self.rays, self.xn = pixel_rays(self.K, self.shape, self.dist)
        v = self.rays
        self.vz = v[..., 2].astype(np.float32)
        self.half_vz = (0.5 * v[..., 2]).astype(np.float32)
        self.vb = (v @ self.b).astype(np.float32)
        self.b2 = float(self.b @ self.b)
        if fog_start.kind == "plane":
            r0 = fog_start.value_m / v[..., 2]
        else:
            r0 = np.full(self.shape, fog_start.value_m)
        self.fog_range_m = r0
        self.phi0 = self.path_phase(r0)
        if np.any(self.phi0 <= 0):
            raise ValueError("fog start gives phi0 <= 0; it must lie in front of the camera")
        self.fog_end = fog_end
        self.phi_end = None
        if fog_end is not None:
            r1 = fog_end.value_m / v[..., 2] if fog_end.kind == "plane" else np.full(self.shape, fog_end.value_m)
            self.phi_end = self.path_phase(r1)
            if np.any(self.phi_end <= self.phi0):
                raise ValueError("fog end lies in front of the fog start for some pixels")
        rmin = self.min_depth_m / v[..., 2]
        self.phi_min = self.path_phase(rmin).astype(np.float32)
        # unit phasors used on the hot path (complex64 to halve memory traffic)
        self.rot_phi0 = np.exp(-1j * self.phi0).astype(np.complex64)
        self.cos_phi0 = np.cos(self.phi0).astype(np.float32)
        self.sin_phi0 = np.sin(self.phi0).astype(np.float32)
        self.rot_unwrap = np.exp(-1j * (self.phi_min.astype(np.float64) + np.pi)).astype(np.complex64)
        self.unwrap_base = (self.phi_min + np.float32(np.pi)).astype(np.float32)

    @classmethod
    def get(cls, K, shape, light_offset_m, fmod_hz, fog_start: FogStart, dist=None,
            min_depth_m=0.05, max_depth_m=1.8, fog_end: Optional[FogStart] = None) -> "Geometry":
        """Cached constructor: the same setup returns the same instance."""
        key = GeometryKey(tuple(np.asarray(K, dtype=np.float64).ravel().tolist()),
                          tuple([] if dist is None else np.asarray(dist, float).ravel().tolist()),
                          tuple(shape), tuple(np.asarray(light_offset_m, float).tolist()),
                          float(fmod_hz), fog_start.kind, float(fog_start.value_m),
                          () if fog_end is None else (fog_end.kind, float(fog_end.value_m)),
                          float(min_depth_m), float(max_depth_m))
        return _cached_geometry(key)

    def unwrap_phase(self, z):
        """Path phase [rad] of phasors ``z`` brought into [phi_min, phi_min + 2*pi), float32."""
        w = z * self.rot_unwrap
        return np.arctan2(w.imag, w.real) + self.unwrap_base

    def depth_from_phase(self, phase_rad):
        """Depth along the optical axis [m] (float32) from unwrapped path phase [rad]."""
        return depth_from_path_m(phase_rad * np.float32(self.mpr), self.vb, np.float32(self.b2),
                                 self.half_vz)

    def depth_from_path(self, L):
        """Depth along the optical axis [m] from round-trip path [m] (in L's precision)."""
        return depth_from_path_m(np.asarray(L, np.result_type(L, np.float32)), self.vb,
                                 self.b2, self.half_vz)

    def phase_from_depth(self, depth_m):
        """Path phase [rad] of depth ``depth_m`` along the optical axis (inverse of the above)."""
        return self.path_phase(np.asarray(depth_m, dtype=np.float64) / self.rays[..., 2])

    def path_phase(self, r):
        """Path phase [rad] (float64) of range ``r`` [m] along each pixel's ray."""
        return path_length_m(r, self.rays, self.b) / self.mpr

    def points(self, depth_m):
        """Organized point cloud (H, W, 3) float32 [m] from depth along the optical axis."""
        d = np.asarray(depth_m, dtype=np.float32)
        out = np.empty(self.shape + (3,), dtype=np.float32)
        out[..., 0] = d * self.xn[..., 0]
        out[..., 1] = d * self.xn[..., 1]
        out[..., 2] = d
        return out


@functools.lru_cache(maxsize=16)
def _cached_geometry(key: GeometryKey) -> Geometry:
    return Geometry(np.asarray(key.K).reshape(3, 3), key.shape, key.b, key.fmod_hz,
                    FogStart(key.fog_kind, key.fog_value_m),
                    dist=np.asarray(key.dist) if key.dist else None,
                    min_depth_m=key.min_depth_m, max_depth_m=key.max_depth_m,
                    fog_end=FogStart(*key.fog_end) if key.fog_end else None)


def write_ply(path, points, intensity=None):
    """Binary little-endian PLY of the finite points of an (H, W, 3) cloud [m].

    ``intensity`` (H, W) is stored as a float property when given.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    ok = np.all(np.isfinite(pts), axis=1)
    cols = [pts[ok]]
    props = ["property float x", "property float y", "property float z"]
    if intensity is not None:
        inten = np.asarray(intensity, dtype=np.float32).reshape(-1)[ok]
        inten = np.where(np.isfinite(inten), inten, 0).astype(np.float32)
        cols.append(inten[:, None])
        props.append("property float intensity")
    data = np.ascontiguousarray(np.concatenate(cols, axis=1).astype("<f4"))
    header = "\n".join(["ply", "format binary_little_endian 1.0", f"element vertex {len(data)}",
                        *props, "end_header"]) + "\n"
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(data.tobytes())
    return int(len(data))


def read_ply(path):
    """Read a PLY written by :func:`write_ply`: (N, 3 or 4) float32."""
    with open(path, "rb") as fh:
        raw = fh.read()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    n = int(next(line.split()[2] for line in header if line.startswith("element vertex")))
    nprop = sum(1 for line in header if line.startswith("property"))
    return np.frombuffer(raw[end:], dtype="<f4").reshape(n, nprop)
