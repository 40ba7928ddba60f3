"""Instant dehazing with polarization (second seed paper; METHOD.md section 7).

Here the images are the ambient-subtracted offsets: with polarized active illumination the
backscatter keeps the source polarization, so the parallel offset is the "worst" state
``I_w`` (most airlight) and the cross offset the "best" ``I_b``.

Where the estimated transmission ``t = 1 - A/A_inf`` nears zero (pixels that see little but
the medium: the seed paper's sky, which it leaves undehazed, footnote 3), ``R = T/t`` divides
noise by almost nothing. The transmission is therefore bounded from below by ``t_min``
(:data:`T_MIN`, as the dark-channel prior's ``t0`` of He et al., CVPR 2009) and the pixels
where the bound acted are returned as ``bounded``; the optical depth ``beta*z = -ln t`` is
left unbounded (NaN where ``t <= 0``), since the range map is scaled from it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

#: lower bound of the estimated transmission exp(-beta z) the radiance is divided by
T_MIN = 0.1


@dataclass
class DehazeResult:
    """``radiance`` R (H, W) float32 dehazed intensity [DN]; ``beta_z`` (H, W) float32 optical
    depth -ln(1 - A/A_inf) (range up to the scattering coefficient); ``airlight`` A [DN];
    ``P`` and ``A_inf`` as used; ``medium_mask`` the pixels they were estimated from (or None);
    ``bounded`` (H, W) bool, where the transmission was below ``t_min`` and ``radiance`` is
    ``T/t_min`` (an underestimate there); ``t_min`` as used.
    """

    radiance: np.ndarray
    beta_z: np.ndarray
    airlight: np.ndarray
    P: float
    A_inf: float
    medium_mask: Optional[np.ndarray]
    bounded: np.ndarray
    t_min: float


def estimate_airlight_parameters(I_w, I_b, medium_mask=None, top_fraction: float = 0.01):
    """P and A_inf from pixels that see only the medium.

    With no mask, the pixels whose degree of polarization ``(I_w - I_b)/(I_w + I_b)`` is in
    the top ``top_fraction`` are taken as medium-only (the seed paper's sky patch: where
    almost no object light arrives, p -> P and I -> A_inf, eqs. 22-24). A heuristic: a scene
    with no such pixels biases P low, which the paper also observed and corrected by hand.
    """
    I_w = np.asarray(I_w, np.float64)
    I_b = np.asarray(I_b, np.float64)
    tot = I_w + I_b
    with np.errstate(divide="ignore", invalid="ignore"):
        p = (I_w - I_b) / tot
    finite = np.isfinite(p) & (tot > 0)
    if medium_mask is None:
        if not np.any(finite):
            raise ValueError("no pixel with positive intensity to estimate P and A_inf from")
        thr = np.quantile(p[finite], 1.0 - top_fraction)
        medium_mask = finite & (p >= thr)
    else:
        medium_mask = np.asarray(medium_mask, bool) & finite
        if not np.any(medium_mask):
            raise ValueError("the medium mask selects no usable pixel")
    P = float(np.median(p[medium_mask]))
    A_inf = float(np.median(tot[medium_mask]))
    return P, A_inf, medium_mask


def dehaze(I_w, I_b, P: Optional[float] = None, A_inf: Optional[float] = None,
           medium_mask=None, t_min: float = T_MIN) -> DehazeResult:
    """Dehazed intensity and beta*z map from worst/best polarization images (H, W) [DN];
    the transmission is bounded below by ``t_min`` in (0, 1) (module docstring)."""
    mask = None
    if P is None or A_inf is None:
        P_e, A_e, mask = estimate_airlight_parameters(I_w, I_b, medium_mask)
        P = P_e if P is None else P
        A_inf = A_e if A_inf is None else A_inf
    if not (0 < P <= 1):
        raise ValueError(f"P: degree of polarization must be in (0, 1], got {P}")
    if not A_inf > 0:
        raise ValueError(f"A_inf: must be > 0, got {A_inf}")
    if not 0 < t_min < 1:
        raise ValueError(f"t_min: the transmission bound must be in (0, 1), got {t_min}")
    I_w = np.asarray(I_w, np.float32)
    I_b = np.asarray(I_b, np.float32)
    A = (I_w - I_b) / np.float32(P)
    I = I_w + I_b
    T = I - A
    with np.errstate(divide="ignore", invalid="ignore"):
        t = 1.0 - A / np.float32(A_inf)               # estimated transmission exp(-beta z)
        bounded = ~(t >= t_min)
        R = T / np.maximum(t, np.float32(t_min))
        bz = np.where(t > 0, -np.log(t), np.nan)
    return DehazeResult(radiance=R.astype(np.float32), beta_z=bz.astype(np.float32),
                        airlight=A.astype(np.float32), P=float(P), A_inf=float(A_inf),
                        medium_mask=mask, bounded=bounded, t_min=float(t_min))
