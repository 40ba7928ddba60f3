"""``fujimura2020``: scattering phasor from background pixels, objects as outliers.

Fujimura, Sonogashira and Iiyama, "Simultaneous estimation of object region and depth in
participating media using a ToF camera", IEICE Trans. Inf. & Syst. E103-D(3), 2020 (the seed
paper's [10]). Reconstruction from the published abstract; the full text was not available.
What the abstract states, and this module implements:

- the scattered light is saturated, so its phasor does not depend on scene depth;
- light returning from distant points is negligible after attenuation, so those pixels hold
  the scattering component only (background);
- the scattering component in the object region is estimated from the background by robust
  estimation in which object pixels are outliers, solved by iteratively reweighted least
  squares (IRLS), which gives the object region (the outliers) and, after subtracting the
  scattering phasor, the objects' depth at the same time.

What was assumed where the abstract is silent:

- the observation is the phasor without a detector polarizer (their camera has none): here
  the sum of the parallel and cross frames, or the cross frame of a cross-only capture;
- the scattering phasor over the image is a 2-D polynomial of the normalised pixel
  coordinates of degree ``fujimura_degree`` (0, the default: one uniform phasor);
- Tukey's biweight, with the scale from the median residual (the median of a Rayleigh
  distributed residual is 1.1774 sigma) floored at the sensor noise, so that object pixels get
  exactly zero weight; the object region is the pixels with zero final weight;
- no depth (NaN, flag ``MEDIUM_ONLY``) in the background.
"""
from __future__ import annotations

import numpy as np

from ..registry import MethodContext, MethodOutput, register
from .common import (MEDIUM_ONLY, options_from_settings, phasor_images, phasor_noise_dn,
                     phasor_output, total_frame)

_RAYLEIGH_MEDIAN = np.sqrt(2.0 * np.log(2.0))


def _design(shape, degree: int):
    """Monomials x^i y^j (i + j <= degree) of coordinates normalised to [-1, 1]: (H*W, M)."""
    H, W = shape
    y, x = np.meshgrid(np.linspace(-1.0, 1.0, H), np.linspace(-1.0, 1.0, W), indexing="ij")
    cols = [(x ** i * y ** (d - i)).ravel() for d in range(degree + 1) for i in range(d + 1)]
    return np.stack(cols, axis=1)


def fit_scattering_phasor(z, valid, noise_dn, degree: int = 0, c: float = 4.685,
                          iterations: int = 100):
    """IRLS fit of a smooth scattering phasor to ``z`` (H, W) complex [DN].

    ``valid`` (H, W) bool pixels take part; ``noise_dn`` floors the residual scale [DN].
    Returns ``(scattering (H, W) complex128, object_region (H, W) bool, scale_dn)``:
    object pixels are the valid ones with zero Tukey weight at convergence.
    """
    H, W = z.shape
    X = _design((H, W), degree)
    zf = z.ravel().astype(np.complex128)
    v = valid.ravel()
    if np.count_nonzero(v) < X.shape[1]:
        raise ValueError("fujimura2020: too few valid pixels to fit the scattering phasor")
    Xv, zv = X[v], zf[v]
    # start from the coordinate-wise median (robust while the background is the majority) and
    # raise the degree one step at a time, each from the previous fit: a full polynomial
    # fitted to all pixels at once would follow the objects
    coef = np.zeros(X.shape[1], np.complex128)
    coef[0] = complex(np.median(zv.real), np.median(zv.imag))
    scale = noise_dn
    w = np.ones(zv.shape)
    for deg in range(degree + 1):
        m = (deg + 1) * (deg + 2) // 2
        coef, w, scale = _irls(Xv[:, :m], zv, coef[:m], noise_dn, c, iterations)
        coef = np.concatenate([coef, np.zeros(X.shape[1] - m, np.complex128)])
    S = (X @ coef).reshape(H, W)
    obj = np.zeros(H * W, bool)
    obj[np.flatnonzero(v)] = w == 0
    return S, obj.reshape(H, W), scale


def _irls(X, z, coef, noise_dn, c, iterations):
    """Tukey-biweight IRLS of ``z ~ X @ coef``; returns (coef, weights, scale)."""
    w = np.ones(z.shape)
    scale = float(noise_dn)
    for _ in range(iterations):
        r = np.abs(z - X @ coef)
        scale = max(float(np.median(r)) / _RAYLEIGH_MEDIAN, float(noise_dn))
        t = r / (c * scale)
        w_new = np.where(t < 1.0, (1.0 - t * t) ** 2, 0.0)
        if np.count_nonzero(w_new) < X.shape[1]:
            break
        sw = np.sqrt(w_new)
        new, *_ = np.linalg.lstsq(X * sw[:, None], z * sw, rcond=None)
        done = np.all(np.abs(new - coef) <= 1e-9 * (1.0 + np.abs(coef[0])))
        coef, w = new, w_new
        if done:
            break
    return coef, w, scale


@register("fujimura2020", "Fujimura et al. IEICE 2020: depth-independent scattering phasor "
                          "fitted robustly (IRLS, objects as outliers); depth only on objects")
def fujimura2020(ctx: MethodContext) -> MethodOutput:
    opt = options_from_settings(ctx.settings)
    if ctx.pair.parallel is not None:
        frame, n_frames = total_frame(ctx.pair), 2
    else:
        frame, n_frames = ctx.pair.cross, 1
    z = frame.z.astype(np.complex128)
    valid = ~frame.saturated & np.isfinite(z)
    noise = float(np.median(phasor_noise_dn(frame.s[valid], ctx.settings, n_frames)))
    S, obj, _ = fit_scattering_phasor(z, valid, noise, opt.fujimura_degree, opt.fujimura_tukey_c,
                                      opt.fujimura_iterations)
    images = phasor_images("backscatter", S)
    images["object_region"] = obj
    return phasor_output(ctx, z - S, frame.s, frame.saturated, no_depth=valid & ~obj,
                         no_depth_flag=MEDIUM_ONLY, images=images)


