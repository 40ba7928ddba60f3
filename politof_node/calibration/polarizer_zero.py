"""The stage angle at which the detector polarizer is parallel to the source's, from an angle
sweep and the least-squares fit of METHOD.md section 7.

Behind a polarizer at angle a the offset of every pixel is
``I(a) = c0 + a_c*cos(2a) + a_s*sin(2a)``: the polarized part of the light (backscatter of
fog, or a polarization-keeping target such as metal or retro-reflective film) passes as
cos^2 of the angle to its polarization, the unpolarized part as a constant. Fitted per pixel
over three or more angles (ambient removed), the orientation of maximum transmission is
``theta = atan2(sum a_s, sum a_c)/2``, summed over the image (a weighting by polarized
signal). The capture's angles are stage angles minus the zero used when it was taken, so
the stage zero is that zero plus theta.

The uncertainty is a block jackknife over 16 tiles of the image (pixel noise, and a
polarization that turns across the image, both show in it); a sweep whose polarized signal
is not well above that spread has no parallel state to find, and the procedure says so.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from ..capture import Capture, distinct_angles_mod180
from ..config import Calibration
from ..phasor import phasor_parts
from .common import CalibrationError, Measured, Result, saturation_for, single_frequency

PROCEDURE = "polarizer-zero"

#: tiles of the block jackknife (rows x columns)
TILES = (4, 4)


def _coefficients(cap: Capture, calib: Calibration):
    """Per-pixel (a_c + 1j*a_s) (H, W) complex of the offsets over the sweep, and the
    per-pixel mean offset c0 (H, W) [DN]; saturated pixels are 0."""
    c = single_frequency(cap)
    a = np.deg2rad(np.asarray(c.angles_deg, dtype=np.float64))
    M = np.stack([np.ones_like(a), np.cos(2 * a), np.sin(2 * a)], axis=1)
    if np.linalg.matrix_rank(M) < 3:
        raise CalibrationError(PROCEDURE, f"angles {c.angles_deg.tolist()} deg do not determine "
                                          "the fit: sweep three or more distinct angles (mod 180), "
                                          "e.g. --angles 0,30,60,90,120,150")
    _, _, s = phasor_parts(c.taps, c.ambient, calib)                # (A, H, W) offsets
    A = s.shape[0]
    coef = np.linalg.pinv(M) @ s.reshape(A, -1).astype(np.float64)  # (3, N)
    H, W = c.shape
    sat = np.any(c.taps >= saturation_for(c, calib), axis=(0, 1)).ravel()
    coef[:, sat] = 0.0
    return (coef[1] + 1j * coef[2]).reshape(H, W), coef[0].reshape(H, W)


def _capture_zero(cap: Capture, default: float) -> float:
    """The stage zero the capture was taken with: its metadata's, else ``default``."""
    for k in ("polarizer_zero_deg", "stage_zero_deg"):
        if k in cap.meta and cap.meta[k] is not None:
            return float(cap.meta[k])
    return float(default)


def calibrate_polarizer_zero(captures: Sequence[Capture], calib: Calibration,
                             capture_zero_deg: Optional[float] = None) -> Result:
    """polarizer_zero_deg from angle-sweep captures (module docstring).

    ``capture_zero_deg``: the stage zero the sweeps were taken with (default: each
    capture's metadata, else the calibration's current ``polarizer_zero_deg``).
    """
    if not captures:
        raise CalibrationError(PROCEDURE, "no captures given")
    zeros = []
    total = 0j
    tiles = []
    modulation, level = 0.0, 0.0
    for cap in captures:
        n = distinct_angles_mod180(cap.angles_deg)
        if n < 3:
            raise CalibrationError(PROCEDURE, f"a sweep needs three or more distinct angles "
                                              f"(mod 180); a capture has {n}: "
                                              f"{np.asarray(cap.angles_deg).tolist()} deg")
        q, c0 = _coefficients(cap, calib)
        zeros.append(_capture_zero(cap, calib.polarizer_zero_deg if capture_zero_deg is None
                                   else capture_zero_deg))
        H, W = q.shape
        ty, tx = TILES
        for i in range(ty):
            for j in range(tx):
                tiles.append(q[i * H // ty:(i + 1) * H // ty, j * W // tx:(j + 1) * W // tx].sum())
        total += q.sum()
        modulation += float(np.abs(q).sum())
        level += float(np.abs(c0).sum())
    if max(zeros) - min(zeros) > 1e-6:
        raise CalibrationError(PROCEDURE, f"the sweeps were taken with different stage zeros "
                                          f"{sorted(set(zeros))}; calibrate them one at a time")
    z_cap = zeros[0]
    t = np.asarray(tiles)
    m = t.size
    # jackknife of the summed complex coefficient over the tiles
    loo = (total - t)
    th_loo = 0.5 * np.angle(loo)
    th = 0.5 * np.angle(total)
    dth = np.angle(np.exp(2j * (th_loo - th))) / 2.0
    se_rad = math.sqrt((m - 1) / m * float(np.sum((dth - dth.mean()) ** 2)))
    se_amp = math.sqrt((m - 1) / m * float(np.sum(np.abs(loo - loo.mean()) ** 2))) * m / (m - 1)
    amp = abs(total)
    if amp < 5.0 * se_amp or amp == 0.0:
        raise CalibrationError(
            PROCEDURE, f"the sweep shows no polarized light (modulation {amp:.3g} DN summed, "
                       f"against a spread of {se_amp:.3g}): sweep through fog, or with a "
                       "polarization-keeping target (metal, retro-reflector) in the view")
    theta = math.degrees(th)
    zero = z_cap + theta
    zero = (zero + 90.0) % 180.0 - 90.0
    depth = 2.0 * amp / max(level, 1e-12)      # modulation depth of the mean offset
    measured = [Measured("polarizer_zero_deg", zero, "deg", math.degrees(se_rad),
                         f"parallel at {theta:+.3f} deg from the sweep's zero {z_cap:g} deg; "
                         f"block jackknife over {m} tiles"),
                Measured("modulation depth", depth, "", None,
                         "polarized share of the offset, (max - min)/mean over the sweep")]
    return Result(PROCEDURE, {"polarizer_zero_deg": round(zero, 4)}, measured, [],
                  dict(zero_deg=zero, theta_deg=theta, se_deg=math.degrees(se_rad),
                       capture_zero_deg=z_cap, modulation_depth=depth))
