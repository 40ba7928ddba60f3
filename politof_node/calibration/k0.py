"""k0: the amplitude/offset ratio of unscattered light (METHOD.md section 5).

Captures of a reference target in the dark -- no fog, the ambient frame subtracted (it enters
the offset, not the phasor) -- give ``k0 = |z| / s`` at every pixel that sees the target.
What makes the ratio wrong is excluded or corrected per pixel:

- saturated pixels (any tap at or above ``saturation_dn``, and their neighbours, which bloom
  on real sensors): the clipped taps shrink |z|;
- dark pixels: noise biases |z| upwards (Rician), by ``sigma^2/(2|z|)``. The tap variance
  sigma^2 is measured from the taps themselves (their alternating sum carries no signal),
  fitted against the tap level (shot + read noise), and removed from |z|^2; pixels whose
  amplitude is below ``min_snr`` times the tap noise are left out altogether.

The procedure doubts its fit (and the command writes nothing without ``--force``) when a
capture was taken through fog (its metadata says so), or when the frames of one capture
disagree: without scattering ``|z|/s`` is the same behind every polarizer angle (the polarizer
scales the target's light, not its waveform), while backscatter, which keeps the source's
polarization and arrives with another phase, changes it differently in each (simulated thin
fog: 0.70 cross, 0.61 parallel; no fog: equal to 1e-4).

k0 is the median over the remaining pixels of every frame of every capture; its uncertainty
combines the median's standard error with the spread between captures (a sensor whose
correlation waveform has harmonics makes |z|/s depend a little on the phase: several target
distances average that out and show it).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..capture import Capture
from ..config import Calibration
from ..phasor import phasor_parts
from .common import (CalibrationError, Measured, Result, median_se, robust_sigma,
                     saturation_for, single_frequency)

PROCEDURE = "k0"
#: largest relative spread of the per-frame k0 medians within one capture without doubt
FRAME_TOLERANCE = 0.03
#: fewest usable pixels a frame needs to take part in that comparison
_FRAME_MIN_PIXELS = 50


def _noise_model(cap: Capture, raw_mean, usable, order):
    """Tap variance [DN^2] against mean raw tap level [DN]: (a0, a1) of var = a0 + a1*level,
    fitted over the ``usable`` (unsaturated) pixels of the capture (q^2 is one chi-square
    draw per pixel, so the fit, not the pixel, gives the variance). The alternating sum of
    the taps in the calibrated ``order`` carries no signal of a sinusoidal correlation (nor of
    its odd harmonics), only noise of the tap variance."""
    t = cap.taps.astype(np.float64)
    o = order
    q2 = (0.5 * (t[:, o[0]] - t[:, o[1]] + t[:, o[2]] - t[:, o[3]])) ** 2   # (A, H, W)
    x = raw_mean.ravel()
    y = q2.ravel()
    ok = np.isfinite(x) & np.isfinite(y) & usable.ravel()
    if np.count_nonzero(ok) < 10:
        return 0.0, 0.0
    M = np.stack([np.ones(np.count_nonzero(ok)), x[ok]], axis=1)
    coef, *_ = np.linalg.lstsq(M, y[ok], rcond=None)
    return max(float(coef[0]), 0.0), max(float(coef[1]), 0.0)


def per_pixel_k0(cap: Capture, calib: Calibration, min_snr: float = 20.0):
    """Bias-corrected ``|z|/s`` per pixel and frame, NaN where unusable.

    Returns ``(k0 (A, H, W) float64, counts dict)`` with the numbers of saturated and dark
    pixel-frames.
    """
    import cv2
    c = single_frequency(cap)
    re, im, s = phasor_parts(c.taps, c.ambient, calib)
    re = re.astype(np.float64)
    im = im.astype(np.float64)
    s = s.astype(np.float64)
    raw_mean = c.taps.astype(np.float64).mean(axis=1)                    # (A, H, W)
    sat = np.any(c.taps >= saturation_for(c, calib), axis=1)     # (A, H, W)
    kernel = np.ones((3, 3), np.uint8)
    sat = np.stack([cv2.dilate(m.astype(np.uint8), kernel).astype(bool) for m in sat])
    a0, a1 = _noise_model(c, raw_mean, ~sat, calib.tap_order)
    var = a0 + a1 * raw_mean                                             # tap variance
    a2 = re * re + im * im - var                                         # E|z|^2 = a^2 + var
    amp = np.sqrt(np.maximum(a2, 0.0))
    dark = ~sat & ((amp < min_snr * np.sqrt(np.maximum(var, 1e-12))) | (s <= 0))
    ok = ~sat & ~dark
    k = np.full(s.shape, np.nan)
    k[ok] = amp[ok] / s[ok]
    return k, {"saturated": int(np.count_nonzero(sat)), "dark": int(np.count_nonzero(dark)),
               "total": int(s.size), "noise_dn2": (a0, a1)}


def _frames_disagree(i: int, cap: Capture, k) -> str:
    """Why capture ``i``'s frames (per-pixel k0 ``k`` (A, H, W)) disagree, or ''."""
    med = {}
    for a, frame in zip(np.atleast_1d(cap.angles_deg), k):
        v = frame[np.isfinite(frame)]
        if v.size >= _FRAME_MIN_PIXELS:
            med[float(a)] = float(np.median(v))
    if len(med) < 2:
        return ""
    lo, hi = min(med.values()), max(med.values())
    if hi - lo <= FRAME_TOLERANCE * hi:
        return ""
    per = ", ".join(f"{v:.3f} at {a:g} deg" for a, v in med.items())
    return (f"capture {i}: its frames give k0 {per} (more than {100 * FRAME_TOLERANCE:g} % "
            "apart): scattered light (fog, smoke) in the capture")


def calibrate_k0(captures: Sequence[Capture], calib: Calibration, min_snr: float = 20.0,
                 min_pixels: int = 200) -> Result:
    """k0 from captures of a reference target in the dark (module docstring).

    ``min_snr``: amplitude over tap noise below which a pixel is dark; ``min_pixels``: fewest
    usable pixel-frames that determine k0.
    """
    if not captures:
        raise CalibrationError(PROCEDURE, "no captures given")
    vals, per_cap = [], []
    n_sat = n_dark = n_tot = 0
    doubts = []
    for i, cap in enumerate(captures):
        if float(cap.meta.get("sigma_t", 0.0) or 0.0) > 0:
            doubts.append(f"capture {i} was taken through fog (sigma_t "
                            f"{cap.meta['sigma_t']} /m): backscatter lowers |z|/s")
        k, cnt = per_pixel_k0(cap, calib, min_snr)
        doubt = _frames_disagree(i, cap, k)
        if doubt:
            doubts.append(doubt)
        n_sat += cnt["saturated"]
        n_dark += cnt["dark"]
        n_tot += cnt["total"]
        v = k[np.isfinite(k)]
        if v.size:
            vals.append(v)
            per_cap.append(float(np.median(v)))
    n = int(sum(v.size for v in vals))
    if n < min_pixels:
        fix = ("lower the integration time or move the target further away" if n_sat >= n_dark
               else "use a brighter target, bring it nearer or integrate longer")
        raise CalibrationError(
            PROCEDURE, f"only {n} of {n_tot} pixel-frames are usable ({100 * n_sat / n_tot:.0f} % "
                       f"saturated, {100 * n_dark / n_tot:.0f} % too dark for SNR {min_snr:g}); "
                       f"need {min_pixels}: {fix}")
    allv = np.concatenate(vals)
    k0 = float(np.median(allv))
    se = median_se(allv)
    spread = float(np.std(per_cap, ddof=1)) if len(per_cap) > 1 else 0.0
    sigma = float(np.sqrt(se ** 2 + spread ** 2 / max(len(per_cap), 1)))
    note = (f"median of {n} pixel-frames of {len(captures)} capture(s); pixel spread "
            f"{robust_sigma(allv):.3g}; {100 * n_sat / n_tot:.1f} % saturated, "
            f"{100 * n_dark / n_tot:.1f} % dark left out")
    measured = [Measured("k0", k0, "", sigma, note)]
    if len(per_cap) > 1:
        measured.append(Measured("k0 per capture", [round(x, 4) for x in per_cap]))
    return Result(PROCEDURE, {"k0": round(k0, 4)}, measured, [],
                  {"k0": k0, "sigma": sigma, "per_capture": per_cap, "pixels": n}, doubts)
