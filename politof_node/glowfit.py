"""The glow PSF (:class:`politof_node.estimator.glow.GlowPSF`) fitted to the Monte Carlo's glow
of target light (docs/REALISTIC_FOG.md section 8).

The Monte Carlo tallies, per pixel and per component, what the cross frame sees
(:func:`~.realistic.cross_components`): the light that leaves the surfaces towards the camera
(direct, forward-scattered on the way in, interreflected) and the part of it the fog scattered
into the pixel on the way back (``glow``). :func:`fit_glow_psf` finds the kernel width and the
polynomial ``w(tau)`` for which ``K * (w(tau) x)`` best explains the glow phasor (least
squares over every pixel, complex), with ``tau = sigma (phi_T - phi0)`` from each capture's
own scattering state and the surface's true path phase: the same optical depth the
descatterer computes from its state. The fit uses the physics (the tallies), never the depth
error of scored captures.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence

import numpy as np

from .estimator.glow import GlowPSF, blur
from .units import phase_rad_from_path_m
from .sim.realistic import RealisticWorld, cross_components


@dataclass
class GlowSample:
    """One world's tallies in the cross frame: ``surface`` light leaving the surfaces (direct +
    forward + interreflection) and ``glow`` phasors (H, W) complex128 [e-/s per tap], ``tau``
    (H, W) the state's optical depth to each surface (0 where there is none)."""

    surface: np.ndarray
    glow: np.ndarray
    tau: np.ndarray


def glow_sample(world: RealisticWorld, sigma: float, phi0, fmod_hz: float = 80e6) -> GlowSample:
    """The tallies of ``world`` at ``fmod_hz`` with the optical depth of a state of ``sigma``
    [1/rad] over the geometry's fog-start phase ``phi0`` (H, W) [rad]."""
    parts = cross_components(world.expected_phasors(fmod_hz))
    surface = parts["direct"][1] + parts["forward"][1] + parts["interreflection"][1]
    phi_t = phase_rad_from_path_m(np.asarray(world.path_gt, np.float64), fmod_hz)
    tau = np.where(np.isfinite(phi_t), sigma * (phi_t - np.asarray(phi0, np.float64)), 0.0)
    return GlowSample(surface=surface, glow=parts["glow"][1], tau=np.maximum(tau, 0.0))


def _basis(sample: GlowSample, sigma_px: float, degree: int) -> List[np.ndarray]:
    """K * (tau^k x), k = 1..degree, complex (H, W) each."""
    out = []
    for k in range(1, degree + 1):
        t = (sample.tau ** k)
        re = blur((t * sample.surface.real).astype(np.float32), sigma_px)
        im = blur((t * sample.surface.imag).astype(np.float32), sigma_px)
        out.append(re.astype(np.float64) + 1j * im.astype(np.float64))
    return out


#: kernel widths [px at 640 px width] :func:`fit_glow_psf` tries (a factor sqrt(2) apart)
RADII_PX_VGA = tuple(float(round(2 * 2 ** (k / 2), 1)) for k in range(14))


def fit_glow_psf(samples: Sequence[GlowSample], radii_px_vga=RADII_PX_VGA, degree: int = 2,
                 gauge: str = "sigma", energy_scale_dn: float = 60.0):
    """The :class:`GlowPSF` that explains the samples' glow best: for each kernel width of
    ``radii_px_vga`` [px at 640 px width] the least-squares coefficients, then the width with
    the smallest residual. Returns (psf, share of the glow power it leaves unexplained).
    ``gauge``, ``energy_scale_dn``: the PSF's density gauge (:class:`GlowPSF`), the one the
    samples' ``tau`` were computed with.
    A best width at either end of the grid is an error (the grid, not the glow, would decide
    it)."""
    if not samples:
        raise ValueError("fit_glow_psf: no samples")
    W = samples[0].tau.shape[1]
    power = sum(float(np.sum(np.abs(s.glow) ** 2)) for s in samples)
    if not power > 0:
        raise ValueError("fit_glow_psf: the samples have no glow (no fog)")
    best = None
    for r in radii_px_vga:
        rows, rhs = [], []
        for s in samples:
            B = _basis(s, r * W / 640.0, degree)
            X = np.stack([b.ravel() for b in B], axis=1)
            rows.append(np.concatenate([X.real, X.imag]))
            rhs.append(np.concatenate([s.glow.ravel().real, s.glow.ravel().imag]))
        A, y = np.concatenate(rows), np.concatenate(rhs)
        c, *_ = np.linalg.lstsq(A, y, rcond=None)
        res = float(np.sum((A @ c - y) ** 2)) / power
        if best is None or res < best[0]:
            best = (res, r, c)
    res, r, c = best
    if r in (min(radii_px_vga), max(radii_px_vga)):
        raise ValueError(f"fit_glow_psf: the best kernel width {r:g} px is at the end of the "
                         f"grid {min(radii_px_vga):g}-{max(radii_px_vga):g} px")
    lit = np.concatenate([s.tau[np.abs(s.surface) > 0] for s in samples])
    tau_max = float(np.percentile(lit, 99)) if lit.size else 0.0
    return GlowPSF(tuple(float(v) for v in c), tau_max, float(r), gauge,
                   float(energy_scale_dn)), res
