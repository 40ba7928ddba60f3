"""alpha from fog captures of any scene whose geometry is known (no striped board).

With the depth of a pixel known, its target light has a known phase ``phi_T`` and, like all
unscattered light, the contrast k0: its phasor is ``k0 s_T exp(1j phi_T)``. So

    M = z - k0 s exp(1j phi_T)

removes the target light exactly, without knowing how bright it is, and leaves what the fog
returns spread in phase about the target's: ``M = k0 integral dB(r) (exp(1j phi(r)) -
exp(1j phi_T))`` along the pixel's ray. In the cross frame dB is the unpolarized half
(plus the polarizer's leak of the polarized part), in the difference parallel - cross
(the PDI) the polarized part; along the ray, with l(r) the fog length of both legs:

- polarized: ``dB_p ~ w(r) exp(-sigma_t l) exp(-kappa l)``,
- cross: ``dB_x ~ w(r) exp(-sigma_t l) (1 - exp(-kappa l)) / 2``,

``w(r) = p(theta(r)) cos(psi(r))^m / |r v - b|^2`` (the fog's phase function at the real
scattering angle, the source's profile at the angle psi from its axis, the inverse square
from the source; the lens's 1/r^2 cancels the slab's r^2), and
an amplitude common to both that is smooth over the image (``v_z^4`` times a quadratic in
the image coordinates, per capture: the source's power, the fog's albedo and the lens). sigma_t
and kappa are fitted over all object pixels of all captures (least squares, the amplitude's
coefficients eliminated, residuals in units of the tap noise); ``alpha = sigma_t / (sigma_t + kappa)`` (METHOD.md section 4). The PDI and cross
parts tell kappa apart from sigma_t; the spread in phase along each ray and the range of
depths over the scenes determine sigma_t, with the phase function's change over the
chamber (theta from about 172 to 178 degrees) modelled: without it sigma_t comes out 9 %
low. The phase function is the fog's near backscatter, by default water fog's two-term
Henyey-Greenstein (forward g 0.85, a 3 % backward lobe of g -0.7: its glory); ``None`` takes
it as constant.

The backscatter runs from the fog start to the surface (``truncate=True``, physical), or on to
the calibration's fog end (the paper's model; the simulator's default, recorded in a
capture's metadata as ``truncate_at_surface``). The uncertainty is the larger of the fit's
(its Jacobian, scaled by the residuals) and a leave-one-out jackknife over the captures
(three or more). Pixels scored: the object pixels (:func:`.scoring.object_mask`). The known
depth per capture: a depth image [m] (``.npy``), a capture of the same scene without fog
(its cross-polarized depth), or the capture's own ``depth_gt``.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import numpy as np

from ..capture import Capture
from ..config import Calibration, Settings
from .alpha import fog_length_m
from .common import CalibrationError, Measured, Result
from .scoring import check_pixels, jackknife_se, refuse_at_limit

PROCEDURE = "alpha"

#: water fog's phase function near backscatter: two-term Henyey-Greenstein (g, backward
#: lobe's share, its g)
WATER_FOG_PHASE = (0.85, 0.03, 0.7)
#: the polarizer's leak across its axis (extinction ratio 1000:1)
LEAK = 1e-3
#: Gauss-Legendre nodes along each ray
NODES = 24
#: at most this many object pixels per capture enter the fit (an even subsample)
MAX_PIXELS = 3000
#: the largest decay rates [1/m of path] searched (a fit on them is refused)
SIGMA_T_MAX = 50.0
KAPPA_MAX = 200.0
#: a decay rate below this share of its largest value is the fit's lower bound (0): refused
AT_ZERO = 1e-6


def phase_function(cos_theta, params=WATER_FOG_PHASE):
    """Two-term Henyey-Greenstein phase function [1/sr] at ``cos_theta``; ``params`` (g,
    backward share, backward g); None: constant (1)."""
    if params is None:
        return np.ones_like(np.asarray(cos_theta, np.float64))
    g, f, gb = params

    def hg(c, g):
        return (1 - g * g) / (4 * np.pi * (1 + g * g - 2 * g * c) ** 1.5)
    return (1 - f) * hg(cos_theta, g) + f * hg(cos_theta, -gb)


def _rays_data(cap: Capture, ref: np.ndarray, mask: np.ndarray, ctx, settings: Settings,
               truncate: bool, phase, emission_cos_power: float):
    """What the fit needs of one capture's object pixels: (M_cross, M_pdi, fog lengths
    (N, NODES), weights, exp(1j phi) - exp(1j phi_T), noise [DN])."""
    g, calib = ctx.geometry, ctx.calib
    par, cr = ctx.pair.parallel, ctx.pair.cross
    idx = np.flatnonzero(mask.ravel())
    idx = idx[::max(1, int(math.ceil(idx.size / MAX_PIXELS)))]
    k0 = float(calib.k0)
    eT = np.exp(1j * g.phase_from_depth(ref).ravel()[idx])
    sx = cr.s.ravel()[idx].astype(np.float64)
    zx = cr.z.ravel()[idx].astype(np.complex128)
    zd = (par.z - cr.z).ravel()[idx].astype(np.complex128)
    sd = (par.s - cr.s).ravel()[idx].astype(np.float64)
    Mx, Md = zx - k0 * eT * sx, zd - k0 * eT * sd
    v = g.rays.reshape(-1, 3)[idx].astype(np.float64)
    b = np.asarray(cap.light_offset_m, np.float64)
    fs, fe = calib.fog_start, calib.fog_end
    ra = np.full(idx.size, fs.value_m) if fs.kind == "range" else fs.value_m / v[:, 2]
    rT = ref.ravel()[idx] / v[:, 2]
    if truncate or fe is None:
        rb = rT
    else:
        rb = np.full(idx.size, fe.value_m) if fe.kind == "range" else fe.value_m / v[:, 2]
    keep = rb > ra
    xg, wg = np.polynomial.legendre.leggauss(NODES)
    r = ra[:, None] + 0.5 * (rb - ra)[:, None] * (1 + xg[None, :])
    P = r[..., None] * v[:, None, :]
    PB = P - b
    d_src = np.linalg.norm(PB, axis=-1)
    l = fog_length_m(P, b, fs, fe)
    cos_t = -np.sum(PB * P, axis=-1) / (d_src * np.linalg.norm(P, axis=-1))
    emit = np.clip(PB[..., 2] / d_src, 0.0, 1.0) ** emission_cos_power
    w = (0.5 * (rb - ra))[:, None] * wg[None, :] * phase_function(cos_t, phase) * emit \
        / d_src ** 2
    E = np.exp(1j * (r + d_src) / g.mpr) - eT[:, None]
    noise = np.sqrt(0.5 * (settings.gain_dn_per_e * np.maximum(sx, 1.0)
                           + settings.read_noise_dn ** 2))
    x, y = (g.xn[..., k].ravel()[idx].astype(np.float64) for k in (0, 1))
    Q = v[:, 2, None] ** 4 * np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=1)
    return tuple(a[keep] for a in (Mx, Md, l, w, E, noise, Q))


def _residuals(prm, data):
    sig_t, kap = prm
    out = []
    for Mx, Md, l, w, E, noise, Q in data:
        att = w * np.exp(-sig_t * l)
        dop = np.exp(-kap * l)
        D = np.sum(att * dop * E, axis=1) * (1 - LEAK) / noise
        X = np.sum(att * ((1 - dop) / 2 + LEAK * dop) * E, axis=1) / noise
        # the amplitude: smooth over the image, v_z^4 times a quadratic (linear least squares)
        y = np.concatenate([(Md / noise).real, (Md / noise).imag,
                            (Mx / noise).real, (Mx / noise).imag])
        A = np.concatenate([Q * D.real[:, None], Q * D.imag[:, None], Q * X.real[:, None],
                            Q * X.imag[:, None]])
        c = np.linalg.lstsq(A, y, rcond=None)[0]
        out.append(y - A @ c)
    return np.concatenate(out)


def _fit(data, x0=(1.0, 1.5)):
    """(sigma_t, kappa [1/m of path], their covariance, reduced chi-square); ``x0`` where the
    search starts (the jackknife's folds start from the full fit's solution, which is close
    to theirs: fewer iterations to the same minimum)."""
    from scipy.optimize import least_squares
    sol = least_squares(_residuals, list(x0), args=(data,),
                        bounds=([0.0, 0.0], [SIGMA_T_MAX, KAPPA_MAX]))
    n = sol.fun.size
    s2 = float(np.sum(sol.fun ** 2) / max(n - 2, 1))
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * max(s2, 1.0)
    except np.linalg.LinAlgError:
        raise CalibrationError(PROCEDURE, "the captures do not determine the fog's decay "
                                          "rates: scenes with objects at several depths") from None
    return float(sol.x[0]), float(sol.x[1]), cov, s2


def _alpha(sig_t, kap, cov):
    a = sig_t / (sig_t + kap)
    da = np.array([kap, -sig_t]) / (sig_t + kap) ** 2
    return a, float(math.sqrt(max(da @ cov @ da, 0.0)))


def calibrate_alpha_scenes(items: Sequence[Tuple[str, Capture, object]], calib: Calibration,
                           settings: Settings, min_snr: float = 10.0, walls=(),
                           wall_margin_m: float = 0.03, truncate: Optional[bool] = None,
                           phase=WATER_FOG_PHASE, emission_cos_power: float = 3.0) -> Result:
    """alpha from ``items`` = (name, fog capture, known depth: array [m], fog-free capture,
    or None for the capture's ``depth_gt``) (module docstring). ``truncate``: the
    backscatter ends at the surface (default: the captures' metadata
    ``truncate_at_surface``, else True); ``phase``: the fog's phase function
    (:func:`phase_function` parameters, None: constant); ``emission_cos_power``: the
    source's profile ``cos(psi)^m`` about its axis (the optical axis)."""
    from ..methods import make_context
    from .robust import is_fog_free, reference_depth_of
    from .scoring import object_mask
    data, names, masks, skipped = [], [], [], []
    for name, cap, ref in items:
        if is_fog_free(cap):
            skipped.append(name)
            continue
        ref = cap.depth_gt if ref is None else ref
        if ref is None:
            raise CalibrationError(PROCEDURE, f"{name}: no known depth: give --reference (a "
                                              "depth .npy [m] or a fog-free capture) or a "
                                              "capture with depth_gt")
        depth = reference_depth_of(ref, calib, settings)
        if depth.shape != cap.shape:
            raise CalibrationError(PROCEDURE, f"{name}: reference depth of shape {depth.shape} "
                                              f"for a capture of {cap.shape}")
        ctx = make_context(cap, calib, settings)
        if ctx.pair.parallel is None:
            raise CalibrationError(PROCEDURE, f"{name}: needs a parallel (or fitted) frame "
                                              "besides the cross frame; capture --angles 90,0")
        frame, sat = ctx.pair.cross, ctx.pair.cross.saturated | ctx.pair.parallel.saturated
        if isinstance(ref, Capture):
            rc = make_context(ref, calib, settings)
            frame, sat = rc.pair.cross, sat | rc.pair.cross.saturated
        m = object_mask(depth, ctx.geometry, ctx.calib, ctx.settings, frame, sat, min_snr,
                        walls, wall_margin_m)
        m &= depth > ctx.calib.fog_start.value_m + 0.02
        trunc = bool((cap.meta or {}).get("truncate_at_surface", True)) if truncate is None \
            else bool(truncate)
        names.append(name)
        masks.append(m)
        if np.any(m):
            data.append(_rays_data(cap, depth.astype(np.float64), m, ctx, ctx.settings, trunc,
                                   phase, emission_cos_power))
    if not names:
        raise CalibrationError(PROCEDURE, "no foggy capture to fit on (captures without fog "
                                          "are left out)")
    check_pixels(PROCEDURE, names, masks)
    sig_t, kap, cov, chi2 = _fit(data)
    for name, v, top in (("sigma_t", sig_t, SIGMA_T_MAX), ("kappa", kap, KAPPA_MAX)):
        if v >= 0.999 * top:
            refuse_at_limit(PROCEDURE, name, v, (0.0, top))
        if v <= AT_ZERO * top:
            # the fit ends on its lower bound: alpha would be 1 (or 0) because the bound, not
            # the captures, says so (on the realistic simulator's chamber kappa goes to 0:
            # single backscatter keeps its polarization, the cross frame's fog light is
            # multiple scattering and glow, which the DoP law does not describe)
            refuse_at_limit(PROCEDURE, name, v, (0.0, top),
                            "the backscatter's degree of polarization does not decay with "
                            "the fog length as the model has it" if name == "kappa" else "")
    if not (sig_t > 0 and kap > 0):
        raise CalibrationError(PROCEDURE, f"sigma_t {sig_t:.3g} /m, kappa {kap:.3g} /m: the "
                                          "backscatter does not show the fog's decay (is there "
                                          "fog, and is the known depth right?)")
    alpha, se_fit = _alpha(sig_t, kap, cov)
    folds = []
    if len(data) >= 3:
        for k in range(len(data)):
            s, kp, c, _ = _fit([d for i, d in enumerate(data) if i != k], (sig_t, kap))
            folds.append(_alpha(s, kp, c)[0])
    se = max(se_fit, jackknife_se(folds)) if folds else se_fit
    n_px = int(sum(d[0].size for d in data))
    measured = [
        Measured("alpha", alpha, "", se,
                 f"sigma_t / (sigma_t + kappa); {n_px} object pixels of {len(data)} captures"
                 + (f", jackknife over them {jackknife_se(folds):.2g}" if folds else "")),
        Measured("sigma_t", sig_t, "1/m of path", float(math.sqrt(cov[0, 0]))),
        Measured("kappa", kap, "1/m of path", float(math.sqrt(cov[1, 1]))),
        Measured("fit", float(math.sqrt(chi2)), "", None, "residuals over the tap noise"),
    ]
    warnings = []
    if skipped:
        warnings.append(f"left out {len(skipped)} capture(s) without fog: {', '.join(skipped)}")
    if len(data) < 3:
        warnings.append("fewer than three captures: the uncertainty is the fit's alone")
    return Result(PROCEDURE, {"alpha": round(alpha, 4)}, measured, warnings,
                  dict(alpha=alpha, alpha_se=se, sigma_t=sig_t, kappa=kap, folds=folds,
                       chi2=chi2, masks=masks))
