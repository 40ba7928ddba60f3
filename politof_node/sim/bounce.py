"""One bounce of interreflected light for the fast World: enclosure walls lit by the source
light every surface the camera sees.

The enclosure's faces (a corridor's side walls, floor, ceiling and back face) are cut into
square patches of about ``cell_m``. A patch q (centre, inward unit normal n_q, area A_q,
reflectance rho_q) lit by the source at b (not shadowed by an object) has the irradiance

    E_q = C e(psi_q) cos(i_q) / |q - b|^2 * exp(-sigma_t l(b, q))

and sends the radiance ``rho_q/pi * E_q`` (Lambertian). A surface point P (normal n_P) seen
by a pixel receives from all patches the indirect irradiance

    E_ind(P) = sum_q rho_q/pi E_q A_q cos_q cos_P / (d^2 + A_q/pi) * exp(-sigma_t l(q, P))

with d = |P - q|, cos_q = n_q . (P - q)/d and cos_P = n_P . (q - P)/d (both > 0); the
``A_q/pi`` in the denominator is the on-axis form factor of a disc of area A_q, which keeps
patches next to P finite. The pixel then gets ``rho_P/pi * E_ind * v_z^4 *
exp(-sigma_t l_cam)`` [e-/s per tap], unpolarized (Lambertian surfaces depolarize), with the
phasor of each path ``|q - b| + d + r`` (r the pixel's range). ``l(., .)`` is the fog length
of a segment (:func:`segment_fog_length`).

Not modelled: occlusion of the patch-to-point segment by objects (a corridor's walls see
each other unobstructed; objects cast no shadows of the bounced light), light bounced off
objects, second and higher bounces, fog scattering of the bounced light.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..units import radians_per_metre
from .fog import Fog
from .geometry import Chamber, Scene, occluded

#: patch edge of the enclosure's faces [m]
DEFAULT_CELL_M = 0.25


@dataclass
class Patches:
    """M patches: ``center`` (M, 3) [m], inward unit ``normal`` (M, 3), ``area`` (M,) [m^2],
    ``reflectance`` (M,)."""

    center: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    reflectance: np.ndarray


def _face(u_rng, v_rng, cell, make_point, normal, refl):
    nu = max(1, int(np.ceil((u_rng[1] - u_rng[0]) / cell)))
    nv = max(1, int(np.ceil((v_rng[1] - v_rng[0]) / cell)))
    du = (u_rng[1] - u_rng[0]) / nu
    dv = (v_rng[1] - v_rng[0]) / nv
    u, v = np.meshgrid(u_rng[0] + (np.arange(nu) + 0.5) * du,
                       v_rng[0] + (np.arange(nv) + 0.5) * dv)
    pts = make_point(u.ravel(), v.ravel())
    m = pts.shape[0]
    return (pts, np.tile(np.asarray(normal, np.float64), (m, 1)), np.full(m, du * dv),
            np.full(m, float(refl)))


def chamber_patches(ch: Chamber, cell_m: float = DEFAULT_CELL_M) -> Patches:
    """Patches of a :class:`Chamber`-shaped enclosure: the two side walls, ceiling, floor
    (from its open front z[0] to its back z[1]) and the back face."""
    (x0, x1), (y0, y1), (z0, z1) = ch.x, ch.y, ch.z
    faces = [
        _face((z0, z1), (y0, y1), cell_m, lambda z, y: np.stack([np.full_like(z, x0), y, z], 1),
              (1, 0, 0), ch.walls),
        _face((z0, z1), (y0, y1), cell_m, lambda z, y: np.stack([np.full_like(z, x1), y, z], 1),
              (-1, 0, 0), ch.walls),
        _face((z0, z1), (x0, x1), cell_m, lambda z, x: np.stack([x, np.full_like(z, y0), z], 1),
              (0, 1, 0), ch.ceiling),
        _face((z0, z1), (x0, x1), cell_m, lambda z, x: np.stack([x, np.full_like(z, y1), z], 1),
              (0, -1, 0), ch.floor),
        _face((x0, x1), (y0, y1), cell_m, lambda x, y: np.stack([x, y, np.full_like(x, z1)], 1),
              (0, 0, -1), ch.back),
    ]
    return Patches(*(np.concatenate([f[i] for f in faces]) for i in range(4)))


def segment_fog_length(p: np.ndarray, q: np.ndarray, d: np.ndarray, fog: Fog) -> np.ndarray:
    """Fog length [m] of the segments from points ``p`` (..., 3) to ``q`` (..., 3) of length
    ``d`` (...) [m]: the share of each segment's z extent inside the fog's slab."""
    z_end = np.inf if fog.z_end_m is None else fog.z_end_m
    za, zb = p[..., 2], q[..., 2]
    lo, hi = np.minimum(za, zb), np.maximum(za, zb)
    inside = np.clip(np.minimum(hi, z_end) - np.maximum(lo, fog.z_start_m), 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(hi > lo, inside / (hi - lo),
                        ((lo >= fog.z_start_m) & (lo <= z_end)).astype(np.float64))
    return d * frac


def lit_patches(scene: Scene, patches: Patches, source, fog: Fog, source_constant: float,
                emission_cos_power: float):
    """Radiance factor ``rho_q/pi * E_q`` (M,) [e- /s /m^2 /sr per tap, with C] of each patch
    and its source leg |q - b| (M,) [m]."""
    b = np.asarray(source, np.float64)
    d = b - patches.center
    ds = np.linalg.norm(d, axis=1)
    cos_i = np.einsum("ij,ij->i", patches.normal, d) / ds
    # tested 2 cm in front of the patch: an object flush with the face (a corridor's back
    # wall board) is not a shadow on it
    lit = (cos_i > 0) & ~occluded(scene, patches.center + 0.02 * patches.normal,
                                  patches.normal, b)
    emit = np.clip(-d[:, 2] / ds, 0.0, 1.0) ** emission_cos_power
    l_src = segment_fog_length(patches.center, np.broadcast_to(b, d.shape), ds, fog)
    E = np.where(lit, source_constant * emit * np.maximum(cos_i, 0.0) / ds ** 2
                 * np.exp(-fog.sigma_t * l_src), 0.0)
    return patches.reflectance / np.pi * E, ds


def indirect_irradiance(points: np.ndarray, normals: np.ndarray, patches: Patches,
                        radiance: np.ndarray, src_leg: np.ndarray, fog: Fog,
                        freqs_hz: Sequence[float], chunk_elems: int = 1 << 21):
    """Indirect irradiance E_ind (N,) [e-/s/m^2 per tap, with C] of surface ``points``
    (N, 3) with unit ``normals`` (N, 3) (towards the camera), and (F, N) complex: the same
    weighted by ``exp(1j*2*pi*f*(|q - b| + d)/c)`` (the path up to P). Points with a zero
    normal (sky) get 0."""
    freqs = np.atleast_1d(np.asarray(freqs_hz, np.float64))
    kf = radians_per_metre(freqs)
    N, M = points.shape[0], patches.center.shape[0]
    E = np.zeros(N)
    Z = np.zeros((freqs.size, N), np.complex128)
    keep = np.flatnonzero(radiance > 0)
    # float32 pair terms (relative error ~1e-7, far below the model's): a corridor has
    # ~1000 lit patches for every pixel
    f4 = np.float32
    qc = patches.center[keep].astype(f4)
    qn = patches.normal[keep].astype(f4)
    w_q = (radiance * patches.area)[keep].astype(f4)
    reg = (patches.area / np.pi)[keep].astype(f4)
    # the source leg's phase goes with the patch: exp(1j k (leg + d)) = w_leg * exp(1j k d)
    w_leg = np.exp(1j * kf[:, None] * src_leg[keep][None, :])
    step = max(1, chunk_elems // max(1, keep.size))
    for a in range(0, N, step):
        P = points[a:a + step].astype(f4)
        n = normals[a:a + step].astype(f4)
        # q -> P, component by component: (n, M) arrays, no (n, M, 3) temporaries
        dx = P[:, 0:1] - qc[None, :, 0]
        dy = P[:, 1:2] - qc[None, :, 1]
        dz = P[:, 2:3] - qc[None, :, 2]
        d2 = dx * dx + dy * dy + dz * dz
        d = np.sqrt(d2)
        cq = dx * qn[None, :, 0] + dy * qn[None, :, 1] + dz * qn[None, :, 2]
        cp = -(dx * n[:, 0:1] + dy * n[:, 1:2] + dz * n[:, 2:3])
        g = np.where((cq > 0) & (cp > 0), cq * cp, f4(0.0)) / (d2 * (d2 + reg))
        if fog.sigma_t > 0:
            # an open fog holds every segment between surfaces beyond the window whole
            l_fog = d if fog.is_open else segment_fog_length(
                np.broadcast_to(P[:, None, :], P.shape[:1] + qc.shape),
                np.broadcast_to(qc, P.shape[:1] + qc.shape), d, fog)
            g *= np.exp(f4(-fog.sigma_t) * l_fog)
        g *= w_q
        E[a:a + step] = g.sum(axis=1, dtype=np.float64)
        for j, k in enumerate(kf):
            ph = f4(k) * d
            wr, wi = w_leg[j].real.astype(f4), w_leg[j].imag.astype(f4)
            c, sn = np.cos(ph), np.sin(ph)
            # (g c + 1j g s) (wr + 1j wi), summed over the patches
            re = (g * c) @ wr - (g * sn) @ wi
            im = (g * c) @ wi + (g * sn) @ wr
            Z[j, a:a + step] = re.astype(np.float64) + 1j * im.astype(np.float64)
    return E, Z
