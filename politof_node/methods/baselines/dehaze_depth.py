"""``dehaze``: instant dehazing with polarization (seed 001) on the offsets, range map to metres.

Schechner, Narasimhan and Nayar's method (METHOD.md section 7, :mod:`politof_node.dehaze`) on
the ambient-subtracted offsets, with the parallel offset as the worst polarization state and
the cross offset as the best: it gives the dehazed intensity ``R`` and the optical depth
``beta*z = -ln(1 - A/A_inf)``, a range map up to the unknown scattering coefficient beta.

Turning it into metres needs beta and where the medium starts. Assumed here:

- the airlight accumulates from the fog start, so the range along a pixel's ray is
  ``r = r0 + (beta*z)/beta`` with r0 the ray's range to the configured fog start
  (``calibration.fog_start``), and depth along the optical axis is ``r * v_z``;
- beta [1/m of range] comes from one of (``baselines.dehaze_scale``):
  ``'state'`` (default): the estimator's scattering state of the same parallel + cross pair,
  ``beta = 2*sigma_i/mpr``: sigma_i is the intensity decay per radian of path phase, mpr the
  metres of path per radian, and a round trip is two metres of path per metre of range;
  ``'config'``: ``baselines.dehaze_beta_per_m`` (e.g. from a transmissometer);
  ``'none'``: no scale, so no depth (the range map is still in the outputs).
- where beta is unknown (no valid scattering state) or ``1 - A/A_inf <= 0``, depth is NaN.

Seed 001's model has uniform (sun-like) illumination and a constant airlight DoP P. An active
source adds the inverse-square falloff of the target light and of the backscatter, which the
model does not have; that, and P and A_inf from heuristic medium-only pixels, is what this
baseline is measured against.
"""
from __future__ import annotations

import numpy as np

from ...dehaze import dehaze as dehaze_offsets
from ...estimator import PHASE_RANGE, SATURATED, ScatteringState, estimate_state
from ..registry import MethodContext, MethodOutput, register
from .common import NO_MODEL, medium_only_mask, options_from_settings


def pair_state(ctx: MethodContext) -> ScatteringState:
    """The plain estimator's scattering state of the pair (the method's first step)."""
    return estimate_state(ctx.parallel("dehaze"), ctx.pair.cross, ctx.geometry, ctx.calib,
                          ctx.settings, stamp=ctx.stamp)


def beta_per_m(ctx: MethodContext, opt):
    """Scattering coefficient [1/m of range] for the range map, or None when unknown."""
    if opt.dehaze_scale == "config":
        return float(opt.dehaze_beta_per_m)
    if opt.dehaze_scale == "none":
        return None
    state = ctx.state if ctx.state is not None else pair_state(ctx)
    if not state.valid:
        return None
    return 2.0 * state.sigma_i / ctx.geometry.mpr


def depth_from_optical_depth(beta_z, beta: float, geometry):
    """Depth along the optical axis [m] (H, W) float32 from ``beta*z`` (H, W) and beta [1/m]."""
    r = geometry.fog_range_m + np.asarray(beta_z, np.float64) / beta
    return (r * geometry.rays[..., 2]).astype(np.float32)


@register("dehaze", "instant dehazing with polarization (seed 001) on offsets: dehazed "
                    "intensity and beta*z, scaled to metres with a calibrated beta",
          estimate_fn=pair_state)
def dehaze(ctx: MethodContext) -> MethodOutput:
    opt = options_from_settings(ctx.settings)
    par = ctx.parallel("dehaze")
    cross = ctx.pair.cross
    st = ctx.settings
    mask = None
    if st.dehaze_P is None or st.dehaze_A_inf is None:
        mask, _ = medium_only_mask(par, cross, opt.medium_fraction)
    res = dehaze_offsets(par.s, cross.s, st.dehaze_P, st.dehaze_A_inf, medium_mask=mask)
    g = ctx.geometry
    sat = par.saturated | cross.saturated
    beta = beta_per_m(ctx, opt)
    flags = np.zeros(g.shape, np.uint8)
    flags[sat] |= SATURATED
    if beta is None or not beta > 0:
        depth = np.full(g.shape, np.nan, np.float32)
        flags |= np.uint8(NO_MODEL)
    else:
        depth = depth_from_optical_depth(res.beta_z, beta, g)
        flags[~np.isfinite(depth)] |= NO_MODEL
        with np.errstate(invalid="ignore"):
            out = np.isfinite(depth) & ((depth < g.min_depth_m) | (depth > g.max_depth_m))
        flags[out] |= PHASE_RANGE
    depth[flags != 0] = np.nan
    images = {"dehaze_radiance_dn": res.radiance, "dehaze_optical_depth": res.beta_z,
              "airlight_dn": res.airlight, "dehaze_bounded": res.bounded,
              "dehaze_beta_per_m": np.full(g.shape, np.nan if beta is None else beta, np.float32)}
    if res.medium_mask is not None:
        images["medium_only"] = res.medium_mask
    return MethodOutput(depth=depth, confidence=np.isfinite(depth).astype(np.float32),
                        amplitude=res.radiance, flags=flags, images=images)
