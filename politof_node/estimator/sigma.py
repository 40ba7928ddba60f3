"""Sigma, the decay rate of the medium, from a parallel + cross pair (METHOD.md section 3),
and the statistics the robust estimator adds (docs/REALISTIC_FOG.md):

- :func:`per_pixel_sigma`: per pixel from the phase excess of the polarization difference
  ``z_d = z_p - z_x`` over the fog start phi0 (the plain estimator takes the median);
- :func:`weighted_median`: the robust global sigma, per-pixel values weighted by their
  inverse phase variance ``|z_d|^2 / var(z_d)``;
- :func:`truncated_sigma` / :func:`truncated_sigma_map`: per-pixel sigma from integrals that
  end where the pixel's surface is (the cross phase) instead of at the back wall;
- :func:`fog_presence`: whether a significant share of ``z_d`` arrives at the fog start
  rather than at the surface (z_d split along phi0 and the cross phase, summed over pixels,
  standard errors from the pixels' own scatter); without fog the state is not valid and the
  cross depth comes out unchanged;
- :func:`component_variance`, :func:`offset_variance`: the tap noise model behind the weights.

Units: phases [rad], sigma [1/rad of path phase], amplitudes and offsets [DN].
"""
from __future__ import annotations

from typing import Optional

import cv2
import numpy as np

from ..config import Settings
from ..geometry import Geometry
from ..phasor import Frame
from .model import J_scaled, adam_fit_sigma, exp1_scaled, invert_phase_excess, q_scaled
from .options import RobustSettings


def per_pixel_sigma(parallel: Frame, cross: Frame, geometry: Geometry, settings: Settings):
    """Per-pixel sigma [1/rad] from the PDI phasor z_d = z_p - z_x (NaN where none).

    Returns (sigma (H, W) float64, |z_d| (H, W) float32).
    """
    g = geometry
    dr = parallel.re - cross.re
    di = parallel.im - cross.im
    amp = cv2.magnitude(dr, di)
    usable = amp >= np.float32(settings.min_pdi_amplitude_dn)
    usable &= ~parallel.saturated
    usable &= ~cross.saturated
    # phase of z_d relative to phi0, wrapped to (-pi, pi]: noise just below phi0 must not
    # wrap to phi0 + 2*pi (which would read as a nearly transparent medium)
    c, s = g.cos_phi0, g.sin_phi0
    # arctan2, not cv2.phase: sigma needs the excess to better than cv2's ~2e-4 rad
    D = np.arctan2(di * c - dr * s, dr * c + di * s)
    usable &= D > 0
    sigma = np.full(g.shape, np.nan)
    idx = np.flatnonzero(usable)
    if idx.size:
        Dv = D.ravel()[idx].astype(np.float64)
        p0 = g.phi0.ravel()[idx]
        if settings.sigma_solver == "adam":
            init = invert_phase_excess(Dv, p0, settings.phase_model)
            sv, _ = adam_fit_sigma(Dv, p0, settings.phase_model)
            sv = np.where(np.isfinite(init), sv, np.nan)
        else:
            sv = invert_phase_excess(Dv, p0, settings.phase_model)
        sigma.ravel()[idx] = sv
    return sigma, amp


# -- noise ----------------------------------------------------------------------------------

def component_variance(s, settings: Settings):
    """Variance [DN^2] of the real (or imaginary) part of a phasor from taps whose
    ambient-subtracted offset is ``s`` [DN]: (var(I0) + var(I2))/4 with a tap variance of
    ``gain*s + read^2`` (shot + read noise)."""
    s = np.maximum(np.asarray(s, np.float32), np.float32(0))
    return np.float32(0.5) * (np.float32(settings.gain_dn_per_e) * s
                              + np.float32(settings.read_noise_dn ** 2))


def offset_variance(s, settings: Settings):
    """Variance [DN^2] of the offset (mean of four taps minus one ambient frame)."""
    s = np.maximum(np.asarray(s, np.float32), np.float32(0))
    tap = np.float32(settings.gain_dn_per_e) * s + np.float32(settings.read_noise_dn ** 2)
    return np.float32(0.25) * tap + np.float32(settings.read_noise_dn ** 2)


#: at most this many pixels enter the fog test and the truncated sigma inversion (a regular
#: subsample): both are statistics of the whole frame
MAX_STAT_PIXELS = 40_000


def _stride(shape) -> int:
    """Step of the regular subsample that keeps at most MAX_STAT_PIXELS pixels."""
    n = shape[0] * shape[1]
    return max(1, int(np.ceil(np.sqrt(n / MAX_STAT_PIXELS))))


# -- the fog-presence test -----------------------------------------------------------------

def _excess_cs(re, im, c, s):
    """Phase excess of (re, im) over the phase whose cosine and sine are c, s."""
    D = np.arctan2(im * c - re * s, re * c + im * s)
    return np.where(D < -0.5 * np.pi, D + 2 * np.pi, D)


def fog_presence(parallel: Frame, cross: Frame, geometry: Geometry, settings: Settings,
                 rs: RobustSettings):
    """The fog-presence test (module docstring) on a regular subsample of the pixels.

    Fog backscatter is polarized light that arrives before the surface, from the fog start on;
    without fog the polarization difference z_d is the surface's residual polarization (the
    surface's phase, or a little earlier than the cross phase, which multipath delays) plus
    tap noise of random phase. Per pixel z_d is split along the fog-start phase phi0 and
    the cross phase phi_x: ``z_d = a exp(1j phi0) + b exp(1j phi_x)`` (a, b real [DN]), on
    pixels whose cross phasor is measurable and whose phase excess over phi0 lies in
    [0.3, pi - 0.3] rad (where the split is well conditioned). The earliness
    ``e = sum(a) / sum(a + b)`` is the share of z_d at the fog start (0: the surface's phase,
    1: all at the fog start). Fog when ``sum(a + b)`` is significant (z_d is more than noise)
    and e exceeds ``fog_test_min_earliness``, both by ``fog_test_z`` standard errors taken
    from the pixels' own scatter (not from a noise model, which may be wrong for a sensor).
    Sums, not per-pixel ratios: noise averages out instead of dominating small |z_d|.

    Returns (present, earliness, its standard error, pixels in the test)."""
    g = geometry
    k = _stride(g.shape)
    sl = (slice(None, None, k), slice(None, None, k))
    xr, xi, xs = cross.re[sl], cross.im[sl], cross.s[sl]
    dr = parallel.re[sl] - xr
    di = parallel.im[sl] - xi
    var_x = component_variance(xs, settings)
    a2x = xr * xr + xi * xi
    use = a2x > np.float32(rs.fog_test_snr ** 2) * 2 * var_x
    use &= ~parallel.saturated[sl] & ~cross.saturated[sl]
    c0, s0 = g.cos_phi0[sl], g.sin_phi0[sl]
    Dx = _excess_cs(xr, xi, c0, s0)
    use &= (Dx > _SPLIT_MARGIN) & (Dx < np.pi - _SPLIT_MARGIN)
    n = int(np.count_nonzero(use))
    if n < 16:
        return False, float("nan"), float("nan"), n
    dr, di = dr[use].astype(np.float64), di[use].astype(np.float64)
    c0, s0, Dx = c0[use], s0[use], Dx[use].astype(np.float64)
    ax = np.sqrt(a2x[use].astype(np.float64))
    cx, sx = xr[use] / ax, xi[use] / ax
    sin_dx = np.sin(Dx)
    # Im(z_d exp(-1j phi_x)) = -a sin(Dx), Im(z_d exp(-1j phi0)) = b sin(Dx)
    a = (dr * sx - di * cx) / sin_dx
    b = (di * c0 - dr * s0) / sin_dx
    t = a + b
    total = float(np.sum(t))
    se_total = float(np.sqrt(np.sum((t - t.mean()) ** 2)))
    if not total > 0:
        return False, float("nan"), float("nan"), n
    e = float(np.sum(a)) / total
    se = float(np.sqrt(np.sum((a - e * t) ** 2))) / total
    present = (total > rs.fog_test_z * se_total
               and e - rs.fog_test_min_earliness > rs.fog_test_z * se)
    return bool(present), e, se, n


#: pixels whose cross phase excess over phi0 is within this of 0 or pi [rad] stay out of the
#: fog test: the split of z_d along phi0 and phi_x is ill-conditioned there
_SPLIT_MARGIN = 0.3


# -- sigma -----------------------------------------------------------------------------------

def weighted_median(values, weights) -> float:
    """Median of ``values`` with non-negative ``weights`` (the value at half the weight)."""
    v = np.asarray(values, np.float64)
    w = np.asarray(weights, np.float64)
    ok = np.isfinite(v) & np.isfinite(w) & (w > 0)
    if not np.any(ok):
        return float("nan")
    v, w = v[ok], w[ok]
    o = np.argsort(v)
    c = np.cumsum(w[o])
    i = int(np.searchsorted(c, 0.5 * c[-1]))
    return float(v[o][min(i, v.size - 1)])


class _TruncatedMeanTable:
    """The mean-phase model with integrals from phi0 to phi_end: the polarized backscatter's
    mean phase excess is ``phi0 * G(u, rho)``, u = sigma*phi0, rho = phi_end/phi0, one
    universal 2-D function, decreasing in u from Gmax(rho) (u -> 0) to 0. Inverted through
    a table of log u on a grid of (rho, x = logit(G/Gmax(rho))) (x spans the real line for
    every rho, as the exact model's table in :mod:`.model`): one bilinear lookup
    per pixel, no loops."""

    def __init__(self, rho_max: float = 6.0, n_rho: int = 251, n_u: int = 4000,
                 n_x: int = 2048):
        lu = np.linspace(np.log(1e-4), np.log(400.0), n_u)
        self.rho = np.linspace(1.0, rho_max, n_rho)
        rho = np.maximum(self.rho, 1.0 + 1e-4)[:, None]
        self.gmax = self._G(np.full((n_rho, 1), 1e-7), rho)[:, 0]
        G = self._G(np.exp(lu)[None, :], rho)
        y = np.clip(G / self.gmax[:, None], 1e-300, 1 - 1e-15)
        x = np.log(y) - np.log1p(-y)                                 # decreasing in u
        # the union of the rows' ranges; a row is NaN outside its own (u beyond the table)
        self.x0 = float(np.min(x[:, -1]))
        self.x1 = float(np.max(x[:, 0]))
        self.xg = np.linspace(self.x0, self.x1, n_x)
        self.lu = np.stack([np.interp(self.xg, xr[::-1], lu[::-1], left=np.nan, right=np.nan)
                            for xr in x])
        self.dx = self.xg[1] - self.xg[0]
        self.drho = self.rho[1] - self.rho[0]

    @staticmethod
    def _G(u, rho):
        """G = (E1s(u) - e E1s(u rho)) / (q(u) - e q(u rho)/rho) - 1, e = exp(-u (rho - 1))."""
        u, rho = np.broadcast_arrays(u, rho)
        e = np.exp(-u * (rho - 1.0))
        num = exp1_scaled(u) - e * exp1_scaled(u * rho)
        den = q_scaled(u) - e * q_scaled(u * rho) / rho
        return num / den - 1.0

    def invert(self, D, phi0, phi_end):
        """sigma [1/rad] with phi0*G(sigma*phi0, phi_end/phi0) = D; NaN where none."""
        phi0 = np.asarray(phi0, np.float64)
        rho = np.clip(np.asarray(phi_end, np.float64) / phi0, self.rho[0], self.rho[-1])
        t = (rho - self.rho[0]) / self.drho
        j = np.minimum(t.astype(np.intp), self.rho.size - 2)
        fj = t - j
        gmax = self.gmax[j] * (1 - fj) + self.gmax[j + 1] * fj
        y = np.asarray(D, np.float64) / phi0 / gmax
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.log(y) - np.log1p(-y)
        k = (x - self.x0) / self.dx
        ok = (y > 0) & (y < 1) & (k >= 0) & (k <= self.xg.size - 1)
        k = np.where(ok, k, 0.0)
        i = np.minimum(k.astype(np.intp), self.xg.size - 2)
        fi = k - i
        T = self.lu
        v = ((T[j, i] * (1 - fi) + T[j, i + 1] * fi) * (1 - fj)
             + (T[j + 1, i] * (1 - fi) + T[j + 1, i + 1] * fi) * fj)
        return np.where(ok, np.exp(v), np.nan) / phi0


_TABLE: Optional[_TruncatedMeanTable] = None


def truncated_sigma(D, phi0, phi_end, model: str = "mean"):
    """Per-pixel sigma [1/rad] from the PDI phase excess D [rad] with the polarized
    backscatter integrated from phi0 to phi_end [rad] (arrays of equal shape).

    ``model='mean'``: the 2-D table above; ``'exact'``: bisection in log sigma on
    ``angle(J(sigma - 1j; phi0, phi_end))`` (vectorised, 48 halvings).
    """
    global _TABLE
    D = np.asarray(D, np.float64)
    phi0 = np.asarray(phi0, np.float64)
    phi_end = np.maximum(np.asarray(phi_end, np.float64), phi0 * (1 + 1e-6))
    if model == "mean":
        if _TABLE is None:
            _TABLE = _TruncatedMeanTable()
        return _TABLE.invert(D, phi0, phi_end)
    if model != "exact":
        raise ValueError(f"model: 'exact' or 'mean', got {model!r}")

    def excess(sig):
        Z = J_scaled(sig - 1j, phi0, phi_end)
        return np.angle(Z)

    lo = np.full(D.shape, np.log(1e-4))
    hi = np.full(D.shape, np.log(500.0))
    f_lo, f_hi = excess(np.exp(lo) + 0 * phi0), excess(np.exp(hi) + 0 * phi0)
    ok = (D < f_lo) & (D > f_hi)
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        big = excess(np.exp(mid)) > D            # excess decreases with sigma
        lo = np.where(big, mid, lo)
        hi = np.where(big, hi, mid)
    return np.where(ok, np.exp(0.5 * (lo + hi)), np.nan)


def truncated_sigma_map(parallel: Frame, cross: Frame, g: Geometry, settings: Settings,
                         phase_end=None):
    """Per-pixel sigma with the polarized integrals ending at ``phase_end`` (H, W) [rad]
    (None: the cross phase), and at the back wall at the latest, on a regular subsample of
    the pixels (NaN elsewhere: the state needs only their weighted median). Returns
    (sigma (H, W), |z_d| (H, W))."""
    dr = parallel.re - cross.re
    di = parallel.im - cross.im
    amp = cv2.magnitude(dr, di)
    k = _stride(g.shape)
    sl = (slice(None, None, k), slice(None, None, k))
    usable = (amp[sl] >= np.float32(settings.min_pdi_amplitude_dn))
    usable &= ~parallel.saturated[sl] & ~cross.saturated[sl]
    c0, s0 = g.cos_phi0[sl], g.sin_phi0[sl]
    D = _excess_cs(dr[sl], di[sl], c0, s0)
    if phase_end is None:
        De = _excess_cs(cross.re[sl], cross.im[sl], c0, s0)
    else:
        De = np.asarray(phase_end, np.float64)[sl] - g.phi0[sl]
    usable &= (D > 0) & (De > D)
    sub = np.full(usable.shape, np.nan)
    idx = np.flatnonzero(usable)
    if idx.size:
        p0 = g.phi0[sl].ravel()[idx]
        pe = p0 + De.ravel()[idx].astype(np.float64)
        if g.phi_end is not None:
            pe = np.minimum(pe, g.phi_end[sl].ravel()[idx])
        sub.ravel()[idx] = truncated_sigma(D.ravel()[idx], p0, pe, settings.phase_model)
    sigma = np.full(g.shape, np.nan)
    sigma[sl] = sub
    return sigma, amp
