"""Baselines built on the polarization difference of a parallel and a cross frame.

All three work on phasors ``z`` and offsets ``s`` of the parallel (p) and cross (x) frames, at
one modulation frequency. A phasor is linear in the taps and each tap is an intensity seen
through the analyzer, so every linear intensity relation of the polarization literature holds
for phasors as it does for intensities, with the same coefficients.

- ``pdi``: polarization-difference imaging (Rowe, Pugh, Tyo and Engheta, Opt. Lett. 1995), the
  seed paper's [31]. Depth from ``z_p - z_x``.
- ``treibitz_schechner``: active polarization descattering (Treibitz and Schechner, PAMI 2009),
  the seed paper's [35], with a real degree of polarization of the backscatter.
- ``zhang2022``: polarization phasor imaging (Zhang, Wang, Zhao and Fang, Sensors 2022), the
  seed paper's [40], with a complex degree-of-polarization *phasor* from background pixels.

These are reconstructions, the full texts were not available: PDI from its published
definition (the difference image of the two analyzer states), Treibitz-Schechner by inverting
the image formation its abstract states (backscatter and object signal both partially
polarized, two frames at different analyzer states), Zhang et al. from its abstract and the
seed paper's account of it; each function's docstring says what was assumed.
"""
from __future__ import annotations

import numpy as np

from ...phasor import Frame
from ..registry import MethodContext, MethodOutput, register
from .common import (MEDIUM_ONLY, medium_only_mask, options_from_settings, phasor_images,
                     phasor_output)


def _parts(par: Frame, cross: Frame):
    zp = par.z.astype(np.complex128)
    zx = cross.z.astype(np.complex128)
    sp = par.s.astype(np.float64)
    sx = cross.s.astype(np.float64)
    return zp, zx, sp, sx, par.saturated | cross.saturated


# -- PDI -----------------------------------------------------------------------------------

def pdi_phasor(par: Frame, cross: Frame):
    """Polarization-difference phasor ``z_d = z_p - z_x`` (H, W) complex [DN], sign-corrected.

    PDI's premise: light scattered by the medium is depolarized, so it is common to both
    analyzer states and cancels in the difference, while the object's light keeps part of its
    polarization. With a target DoP ``p_T`` and unpolarized backscatter ``B``,
    ``z_p = B/2 + (1 + p_T)/2 z_T`` and ``z_x = B/2 + (1 - p_T)/2 z_T``, so
    ``z_d = p_T z_T`` has the target's phase exactly. A target polarized across the source
    (p_T < 0) flips the difference, so each pixel is multiplied by the sign of its offset
    difference ``s_p - s_x`` (assumption: the offsets obey the same relation).
    """
    zp, zx, sp, sx, _ = _parts(par, cross)
    sign = np.where(sp - sx < 0, -1.0, 1.0)
    return sign * (zp - zx)


@register("pdi", "polarization-difference imaging on phasors: depth from z_parallel - z_cross "
                 "(assumes depolarized backscatter, partly polarized target)")
def pdi(ctx: MethodContext) -> MethodOutput:
    par = ctx.parallel("pdi")
    cross = ctx.pair.cross
    zd = pdi_phasor(par, cross)
    return phasor_output(ctx, zd, par.s + cross.s, par.saturated | cross.saturated,
                         images=phasor_images("pdi", zd))


# -- Treibitz & Schechner ------------------------------------------------------------------

def treibitz_schechner_phasors(par: Frame, cross: Frame, p_scat: float, p_obj: float = 0.0):
    """Object and backscatter phasors (H, W) complex [DN] of Treibitz & Schechner's model.

    Model (two analyzer states, here parallel = max and cross = min of the backscatter):
    ``I_tot = S + B`` and ``I_p - I_x = p_obj*S + p_scat*B`` with global degrees of
    polarization of the backscatter ``p_scat`` and of the object signal ``p_obj``, so

        B = (dI - p_obj*I_tot)/(p_scat - p_obj),   S = (p_scat*I_tot - dI)/(p_scat - p_obj).

    Applied to phasors, ``p_scat`` is a real number: the model assumes the polarized and the
    depolarized parts of the backscatter arrive with the same distribution of path lengths
    (a DoP that does not depend on distance). Returns ``(z_S, z_B)``.
    """
    if not p_scat > p_obj:
        raise ValueError(f"treibitz_schechner: the backscatter DoP ({p_scat:.4f}) must exceed "
                         f"the object DoP ({p_obj:.4f})")
    zp, zx, _, _, _ = _parts(par, cross)
    tot, dif = zp + zx, zp - zx
    den = p_scat - p_obj
    return (p_scat * tot - dif) / den, (dif - p_obj * tot) / den


def estimate_backscatter_dop(par: Frame, cross: Frame, fraction: float):
    """p_scat as the median offset DoP of medium-only pixels (Treibitz & Schechner take it from
    a background region without objects). Returns ``(p_scat, mask)``."""
    mask, p = medium_only_mask(par, cross, fraction)
    return float(np.median(p[mask])), mask


@register("treibitz_schechner", "active polarization descattering (PAMI 2009) on phasors: "
                                "backscatter = polarization difference / DoP, subtracted")
def treibitz_schechner(ctx: MethodContext) -> MethodOutput:
    opt = options_from_settings(ctx.settings)
    par = ctx.parallel("treibitz_schechner")
    cross = ctx.pair.cross
    mask = None
    p_scat = opt.ts_dop
    if p_scat is None:
        p_scat, mask = estimate_backscatter_dop(par, cross, opt.medium_fraction)
    zS, zB = treibitz_schechner_phasors(par, cross, p_scat, opt.ts_object_dop)
    images = phasor_images("backscatter", zB)
    images["backscatter_dop"] = np.full(zS.shape, p_scat, np.float32)
    if mask is not None:
        images["medium_only"] = mask
    return phasor_output(ctx, zS, par.s + cross.s, par.saturated | cross.saturated,
                         no_depth=mask, images=images)


# -- Zhang et al. 2022 ---------------------------------------------------------------------

def estimate_dop_phasor(par: Frame, cross: Frame, mask) -> complex:
    """The DoP phasor ``D = (z_p - z_x)/(z_p + z_x)`` of background pixels (complex).

    Median of the real and imaginary parts over ``mask`` (robust to a few target pixels in
    it); exact when D is the same at every background pixel.
    """
    zp, zx, _, _, _ = _parts(par, cross)
    tot = zp[mask] + zx[mask]
    ok = np.abs(tot) > 0
    if not np.any(ok):
        raise ValueError("zhang2022: the background pixels have no phasor to estimate the DoP "
                         "phasor from")
    r = (zp[mask] - zx[mask])[ok] / tot[ok]
    return complex(np.median(r.real), np.median(r.imag))


def zhang_phasors(par: Frame, cross: Frame, dop_phasor: complex):
    """Target and scattering phasors (H, W) complex [DN] for a DoP phasor.

    Reconstruction from the abstract and the seed paper: the target light is unpolarized, so
    the polarization difference ``z_p - z_x`` is the polarized part of the scattering only, and
    the scattering phasor of the total light is that difference divided by the DoP phasor,
    which is assumed the same over the whole image: ``z_scat = (z_p - z_x)/D``,
    ``z_target = (z_p + z_x) - z_scat``. D is complex because the polarized part of the
    backscatter comes from nearer than the depolarized part (different phase).
    Returns ``(z_target, z_scat)``.
    """
    if dop_phasor == 0:
        raise ValueError("zhang2022: the DoP phasor is 0 (no polarized backscatter)")
    zp, zx, _, _, _ = _parts(par, cross)
    z_scat = (zp - zx) / dop_phasor
    return (zp + zx) - z_scat, z_scat


@register("zhang2022", "Zhang et al. Sensors 2022: scattering = polarization difference / "
                       "DoP phasor of background pixels; depth where objects are")
def zhang2022(ctx: MethodContext) -> MethodOutput:
    opt = options_from_settings(ctx.settings)
    par = ctx.parallel("zhang2022")
    cross = ctx.pair.cross
    mask, _ = medium_only_mask(par, cross, opt.medium_fraction)
    D = estimate_dop_phasor(par, cross, mask)
    zT, zS = zhang_phasors(par, cross, D)
    # background: the medium-only pixels, and wherever almost nothing is left after the
    # scattering is removed (the paper gives no depth for the background region)
    background = mask | (np.abs(zT) < opt.zhang_background_ratio * np.abs(zS))
    images = phasor_images("backscatter", zS)
    images["dop_phasor_amplitude"] = np.full(zT.shape, abs(D), np.float32)
    images["dop_phasor_phase_rad"] = np.full(zT.shape, np.angle(D), np.float32)
    images["medium_only"] = background
    return phasor_output(ctx, zT, par.s + cross.s, par.saturated | cross.saturated,
                         no_depth=background, no_depth_flag=MEDIUM_ONLY, images=images)
