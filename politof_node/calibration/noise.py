"""The taps' conversion gain and read noise by photon transfer: ``gain_dn_per_e`` and
``read_noise_dn``, from repeated frames of a static scene.

A tap of mean ``m`` [DN] above the black level ``b`` holds ``(m - b)/g`` electrons, whose
shot noise and the read noise ``r`` [DN] give the temporal variance
``v = g (m - b) + r^2 + q`` (q = 1/12 DN^2, the rounding to integer codes, when the taps are
integers). Every pixel of every state seen two or more times (the same polarizer angle,
modulation frequency and tap) gives one (mean, variance) pair over its frames; pooled and sorted into bins of equal pixel count, the bins' mean variance
against their mean level is a line (weighted least squares, each bin weighted by the
standard error of its mean variance). Its slope is g, its intercept ``r^2 + q``.

Left out: pixels with a saturated frame (the capture's saturation level), bins whose level
is within 6 noise standard deviations of the black level (clipped at code 0) or above 90 %
of the range to saturation (the full well's soft knee). Refused: fewer than two frames of
any state, too few pixels or bins with signal, a gain that is not positive or a read-noise
variance below zero. Doubted (nothing written without ``--force``): a gain less certain than
5 %, bins that scatter about the line more than their errors allow (a moving scene or
flickering light), or a significant curvature (a nonlinear sensor).
"""
from __future__ import annotations

import math
from typing import Dict, List, Sequence, Tuple

import numpy as np

from ..capture import Capture
from ..config import Calibration, Settings
from ..sensor_constants import from_metadata, metadata_block, resolve
from .common import CalibrationError, Measured, Result, same_shape

PROCEDURE = "noise"

#: the keys this procedure writes
KEYS = ("gain_dn_per_e", "read_noise_dn")
#: variance [DN^2] of the rounding of a tap to an integer code
QUANTIZATION_VAR_DN2 = 1.0 / 12.0
#: fewest usable pixel-states, and bins
MIN_PIXELS = 2000
MIN_BINS = 6
#: relative gain uncertainty above which the fit is doubted
MAX_GAIN_REL_SE = 0.05


def frame_groups(caps: Sequence[Capture]) -> Dict[Tuple, List[np.ndarray]]:
    """Raw tap frames (H, W) [DN] of the same state, over all captures: key (frequency [Hz],
    angle mod 180 [deg, 0.1], tap index). The ambient frames are not used: a sensor may
    record them as the mean of several read-outs, with a fraction of the variance."""
    groups: Dict[Tuple, List[np.ndarray]] = {}
    for c in caps:
        for f in c.frequencies_hz:
            cf = c.at_frequency(float(f)) if c.multi_frequency else c
            for a, taps in zip(cf.angles_deg, cf.taps):
                ang = round(float(a) % 180.0, 1)
                for k in range(taps.shape[0]):
                    groups.setdefault((round(float(f)), ang, k), []).append(taps[k])
    return groups


def _pixel_stats(groups, saturation_dn: float):
    """(mean, unbiased variance, frames) per usable pixel-state, pooled over the groups of
    two or more frames; pixels with a saturated frame are left out."""
    ms, vs, ns = [], [], []
    for frames in groups.values():
        if len(frames) < 2:
            continue
        st = np.stack(frames).astype(np.float64)             # (N, H, W)
        ok = ~np.any(st >= saturation_dn, axis=0)
        ms.append(st.mean(axis=0)[ok])
        vs.append(st.var(axis=0, ddof=1)[ok])
        ns.append(np.full(np.count_nonzero(ok), st.shape[0]))
    if not ms:
        return None
    return np.concatenate(ms), np.concatenate(vs), np.concatenate(ns)


def _bins(m, v, black: float, saturation_dn: float, n_bins: int):
    """Bins of equal pixel count: (level [DN], mean variance [DN^2], its standard error,
    pixels) of the bins kept (above the clipping at black, below the knee)."""
    order = np.argsort(m)
    rows = []
    for idx in np.array_split(order, n_bins):
        if idx.size < 20:
            continue
        x, y = m[idx], v[idx]
        level = float(x.mean())
        var = float(y.mean())
        se = float(y.std(ddof=1) / math.sqrt(idx.size))
        if level - black < 6.0 * math.sqrt(max(var, 0.0)):
            continue
        if level - black > 0.9 * (saturation_dn - black):
            continue
        rows.append((level, var, se, idx.size))
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def _wls(x, y, se, degree: int):
    """Weighted least squares polynomial ``y = sum c_k x^k``: (coefficients, covariance
    scaled by the reduced chi-square when above 1, reduced chi-square)."""
    A = np.stack([x ** k for k in range(degree + 1)], axis=1)
    w = 1.0 / se ** 2
    N = (A * w[:, None]).T @ A
    coef = np.linalg.solve(N, (A * w[:, None]).T @ y)
    chi2 = float(np.sum(w * (y - A @ coef) ** 2) / max(x.size - degree - 1, 1))
    cov = np.linalg.inv(N) * max(chi2, 1.0)
    return coef, cov, chi2


def calibrate_noise(caps: Sequence[Capture], calib: Calibration, n_bins: int = 40,
                    black_level_dn=None) -> Result:
    """Gain [DN/e-] and read noise [DN] from repeated frames of a static scene (module
    docstring). ``black_level_dn``: the sensor's black level (default: the captures'
    metadata, else 0)."""
    if not caps:
        raise CalibrationError(PROCEDURE, "no captures given")
    same_shape(PROCEDURE, caps)
    sc = resolve(caps[0].meta, calib, Settings())
    sat = sc.saturation_dn
    if black_level_dn is None:
        black_level_dn = float(metadata_block(caps[0].meta).get("black_level_dn") or 0.0)
    black = float(black_level_dn)
    groups = frame_groups(caps)
    most = max(len(f) for f in groups.values())
    if most < 2:
        raise CalibrationError(PROCEDURE, "no state was captured twice: photon transfer needs "
                                          "repeated frames of a static scene (capture --angles "
                                          "90,90,90,90, or several captures of the same scene)")
    stats = _pixel_stats(groups, sat)
    if stats is None or stats[0].size < MIN_PIXELS:
        n = 0 if stats is None else stats[0].size
        raise CalibrationError(PROCEDURE, f"{n} unsaturated pixel-states in repeated frames, "
                                          f"fewer than {MIN_PIXELS}: capture a larger or less "
                                          "bright view")
    m, v, ns = stats
    rows = _bins(m, v, black, sat, n_bins)
    if rows.shape[0] < MIN_BINS:
        raise CalibrationError(PROCEDURE, f"{rows.shape[0]} signal levels above the black "
                                          f"level and below saturation, fewer than {MIN_BINS}: "
                                          "the scene needs bright and dim parts (a lit target "
                                          "with a range of reflectances)")
    x, y, se = rows[:, 0] - black, rows[:, 1], rows[:, 2]
    coef, cov, chi2 = _wls(x, y, se, 1)
    c0, g = float(coef[0]), float(coef[1])
    g_se, c0_se = float(math.sqrt(cov[1, 1])), float(math.sqrt(cov[0, 0]))
    if not g > 0:
        raise CalibrationError(PROCEDURE, f"the variance does not grow with the signal (slope "
                                          f"{g:.3g} DN/e-): is the scene static and lit?")
    integer = bool(np.all(np.stack([f[0] for f in groups.values()]) % 1.0 == 0.0))
    q = QUANTIZATION_VAR_DN2 if integer else 0.0
    r2 = c0 - q
    if r2 < -3.0 * c0_se and chi2 <= 4.0:
        raise CalibrationError(PROCEDURE, f"the variance at the black level ({c0:.3g} DN^2) is "
                                          f"below the rounding's {q:.3g} DN^2: the black level "
                                          f"{black:g} DN is wrong (--black-level)")
    r = math.sqrt(max(r2, 0.0))
    r_se = c0_se / (2.0 * r) if r > 0 else math.sqrt(c0_se)
    coef2, cov2, _ = _wls(x, y, se, 2)
    curv_z = abs(coef2[2]) / math.sqrt(cov2[2, 2])
    doubts = []
    if g_se / g > MAX_GAIN_REL_SE:
        doubts.append(f"the gain is uncertain by {100 * g_se / g:.1f} % (more than "
                      f"{100 * MAX_GAIN_REL_SE:.0f} %): more frames or a wider range of signal")
    if chi2 > 4.0:
        doubts.append(f"the levels scatter about the line {math.sqrt(chi2):.1f}x their errors: "
                      "a scene or light that changed between frames")
    elif curv_z > 4.0:
        doubts.append(f"the variance curves with the signal ({curv_z:.1f} standard errors): "
                      "a nonlinear response")
    stated = from_metadata(caps[0].meta)
    measured = [
        Measured("gain_dn_per_e", g, "DN/e-", g_se,
                 f"{rows.shape[0]} levels {x.min():.0f}-{x.max():.0f} DN, {m.size} pixel-states"
                 f" of {int(ns.min())}-{int(ns.max())} frames"),
        Measured("read_noise_dn", r, "DN", r_se,
                 f"{r / g:.1f} e-; the rounding's {q:.3g} DN^2 removed" if q
                 else f"{r / g:.1f} e-"),
        Measured("fit", float(math.sqrt(chi2)), "", None,
                 "scatter of the levels about the line over their errors"),
    ]
    for name in ("gain_dn_per_e", "read_noise_dn"):
        if name in stated:
            measured.append(Measured(f"metadata {name}", float(stated[name][0]), "", None,
                                     stated[name][1]))
    measured.append(Measured("saturation_dn", float(sat), "DN", None,
                             f"{sc.source_of('saturation_dn')}; not written"))
    return Result(PROCEDURE, {"gain_dn_per_e": float(f"{g:.6g}"),
                              "read_noise_dn": float(f"{r:.5g}")}, measured, [],
                  dict(gain=g, gain_se=g_se, read_noise=r, read_noise_se=r_se, chi2=chi2,
                       bins=rows, black_level_dn=black, quantization_var=q),
                  doubts=doubts)
