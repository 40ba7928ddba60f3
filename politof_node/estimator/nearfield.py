"""The near-field backscatter model of an open scene (docs/RANGE.md, "The near field").

With fog from the camera's window (``fog_end`` null) most of the backscatter comes from the
first tens of centimetres, where the closed forms of :mod:`.model` (a source on the lens,
weight ``exp(-sigma phi) / phi^2``, the scattering angle 180 degrees) do not hold: the
source sits ``light_offset_m`` beside the lens, its emission falls off as ``cos^m`` of the
angle from its axis, and the scattering angle is far from 180 degrees within ~0.3 m, where
the fog's phase function is a fraction of its backward value. This module integrates the
single-scattering backscatter of each pixel ray with that geometry numerically, with
constants of the calibration (:class:`~politof_node.config.NearField`: the emission
exponent, a two-term Henyey-Greenstein phase function, the detector polarizer's leak; the
source offset is the calibration's ``light_offset_m``), never with the simulator's:

    dB(r) = p(theta(r)) e(psi(r)) exp(-sigma_t l(r)) / |r v - b|^2 dr,
    polarized part dB exp(-kappa l), unpolarized dB (1 - exp(-kappa l)),
    kappa = sigma_t (1 - alpha) / alpha      (the DoP law of METHOD.md, sigma_i = alpha sigma)

``l(r)`` the fog length of both legs (fog from the plane z = fog start), the phasor of each
slice ``exp(1j 2 pi f L(r) / c)`` with ``L(r) = r + |r v - b|``. The overall scale (source
power, albedo, etendue) is unknown and not needed: eq. (16) takes the backscatter's phase
psi and its offset/amplitude ratio R, and sigma comes from a phase.

Numpy reference, in separate functions for a later fast path:

- :func:`phase_function`, :func:`node_offsets`: the integrand's pieces;
- :func:`cumulative_backscatter`: per ray the integrals from the fog start to every node of a
  range grid (cumulative trapezoid on log-then-linear nodes), polarized and unpolarized,
  offsets and phasors;
- :class:`NearFieldTable`: those integrals on a coarse grid of pixels (knots) for one state
  and frequency, and :meth:`NearFieldTable.lookup`, the cross frame's backscatter direction
  ``u`` and ratio ``R`` at every pixel for integrals ending at a range per pixel (bilinear
  over the knots, linear in the range);
- :func:`estimate_sigma_t`: sigma_t [1/m] from the polarization difference of a parallel +
  cross pair, block means of ``z_d`` against the model's polarized phase, median over blocks.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from ..units import radians_per_metre

#: the range grid of the integrals, measured from each ray's fog start [m]: log-spaced to
#: KNEE_M (the integrand rises and peaks within ~0.1 m), then linear steps of at most
#: LINEAR_STEP_M (the phasor turns 2 k dr: 0.17 rad at 80 MHz)
FIRST_NODE_M = 1e-4
KNEE_M = 0.6
N_LOG = 160
LINEAR_STEP_M = 0.05
#: the integrals end where both legs have this optical depth (the rest is below exp(-30))
OPTICAL_DEPTH_END = 30.0
#: at most this range [m] is integrated (thin fog: sigma_t -> 0)
MAX_RANGE_M = 60.0


def phase_function(cos_theta, g: float, back_fraction: float, g_back: float):
    """Two-term Henyey-Greenstein phase function [1/sr]: ``(1 - w) HG(g) + w HG(-g_back)``
    at the scattering angle's cosine (1 = forward)."""
    def hg(c, gg):
        den = 1.0 + gg * gg - 2.0 * gg * c
        return (1.0 - gg * gg) / (4.0 * np.pi) / (den * np.sqrt(den))
    c = np.asarray(cos_theta, np.float64)
    p = hg(c, g)
    if back_fraction > 0:
        p = (1.0 - back_fraction) * p + back_fraction * hg(c, -g_back)
    return p


def range_nodes(sigma_t: float, max_range_m: float = MAX_RANGE_M) -> np.ndarray:
    """The node offsets t [m] from the fog start (0 first) for a fog of ``sigma_t``."""
    far = OPTICAL_DEPTH_END / (2.0 * sigma_t) if sigma_t > 0 else max_range_m
    far = float(min(max(far, 2 * KNEE_M), max_range_m))
    log = np.geomspace(FIRST_NODE_M, KNEE_M, N_LOG)
    n_lin = int(np.ceil((far - KNEE_M) / LINEAR_STEP_M))
    lin = np.linspace(KNEE_M, far, n_lin + 1)[1:]
    return np.concatenate([[0.0], log, lin])


def node_offsets(rays, r, b, z0: float, sigma_t: float, kappa: float, emission_cos_power: float,
                 pf):
    """Integrand at ranges ``r`` (N, M) [m] along unit ``rays`` (N, 3): (polarized,
    unpolarized) offsets per metre (N, M) and the path ``L`` (N, M) [m]. ``pf(cos_theta)``
    the phase function; fog from the plane z = ``z0`` on, no end."""
    v = np.asarray(rays, np.float64)
    vx, vy, vz = v[:, 0:1], v[:, 1:2], v[:, 2:3]
    pz = r * vz
    dx = r * vx - b[0]
    dy = r * vy - b[1]
    dz = pz - b[2]
    d2 = dx * dx + dy * dy + dz * dz
    ds = np.sqrt(d2)
    cos_th = -(dx * vx + dy * vy + dz * vz) / ds
    emit = np.clip(dz / ds, 0.0, 1.0) ** emission_cos_power
    with np.errstate(divide="ignore", invalid="ignore"):
        l_cam = r * np.clip(np.nan_to_num((pz - z0) / pz), 0.0, 1.0)
        l_src = ds * np.clip(np.nan_to_num((pz - z0) / dz), 0.0, 1.0)
    lt = l_cam + l_src
    base = pf(cos_th) * emit * np.exp(-sigma_t * lt) / d2
    pol = base * np.exp(-kappa * lt)
    return pol, base - pol, r + ds


def _cumtrapz(y, t):
    """Cumulative trapezoid of ``y`` (..., M) over nodes ``t`` (M,), 0 at the first node."""
    dt = np.diff(t)
    out = np.zeros(y.shape, y.dtype)
    np.cumsum(0.5 * (y[..., 1:] + y[..., :-1]) * dt, axis=-1, out=out[..., 1:])
    return out


def cumulative_backscatter(rays, r0, b, z0: float, sigma_t: float, kappa: float,
                           freqs_hz, emission_cos_power: float, pf, t=None):
    """Per ray the backscatter integrals from the fog start ``r0`` (N,) [m] to every node
    ``r0 + t`` (``t`` default :func:`range_nodes`): offsets ``S_pol``, ``S_unp`` (N, M) and
    phasors ``Z_pol``, ``Z_unp`` (F, N, M) (no k0, no scale). Returns (t, S_pol, S_unp,
    Z_pol, Z_unp)."""
    if t is None:
        t = range_nodes(sigma_t)
    r = np.asarray(r0, np.float64)[:, None] + t[None, :]
    pol, unp, L = node_offsets(rays, r, np.asarray(b, np.float64), z0, sigma_t, kappa,
                               emission_cos_power, pf)
    S_pol, S_unp = _cumtrapz(pol, t), _cumtrapz(unp, t)
    kf = radians_per_metre(np.atleast_1d(np.asarray(freqs_hz, np.float64)))
    Zp, Zu = [], []
    for k in kf:
        e = np.exp(1j * k * L)
        Zp.append(_cumtrapz(pol * e, t))
        Zu.append(_cumtrapz(unp * e, t))
    return t, S_pol, S_unp, np.stack(Zp), np.stack(Zu)


def knots(shape, step: Optional[int] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Knot rows and columns of the coarse pixel grid (first and last row/column included):
    every ``step``-th pixel, default about 40 knots across the width at any resolution."""
    H, W = shape
    if step is None:
        step = max(2, int(round(W / 40)))
    ys = np.unique(np.r_[0:H:step, H - 1])
    xs = np.unique(np.r_[0:W:step, W - 1])
    return ys, xs


def _weights(knots_, n):
    i = np.clip(np.searchsorted(knots_, np.arange(n), side="right") - 1, 0,
                max(len(knots_) - 2, 0))
    if len(knots_) == 1:
        return i, np.zeros(n)
    f = (np.arange(n) - knots_[i]) / (knots_[i + 1] - knots_[i])
    return i, f


@dataclass
class NearFieldParams:
    """What the model needs besides the state: the calibration's near-field constants,
    the source offset ``b`` [m] and the fog start plane ``z0`` [m]."""

    emission_cos_power: float
    g: float
    back_fraction: float
    g_back: float
    polarizer_leak: float
    b: np.ndarray
    z0: float

    @classmethod
    def from_calibration(cls, calib, light_offset_m=None) -> "NearFieldParams":
        nf = calib.nearfield
        if nf is None:
            raise ValueError("the calibration has no near-field constants (nearfield: null)")
        if calib.fog_start.kind != "plane":
            raise ValueError("the near-field model needs a fog start plane (fog_start.kind "
                             "'plane': the window)")
        b = calib.light_offset_m if light_offset_m is None else light_offset_m
        return cls(float(nf.emission_cos_power), float(nf.phase_g),
                   float(nf.phase_back_fraction), float(nf.phase_g_back),
                   float(nf.polarizer_leak), np.asarray(b, np.float64),
                   float(calib.fog_start.value_m))

    def pf(self, cos_theta):
        return phase_function(cos_theta, self.g, self.back_fraction, self.g_back)


def _r0(rays, z0: float):
    """Range [m] at which each ray crosses the fog start plane z = z0."""
    return z0 / np.asarray(rays, np.float64)[..., 2]


class NearFieldTable:
    """The cross frame's backscatter of one state at one frequency, on the knots of a
    coarse pixel grid and a range grid (module docstring): complex ``Z`` (K, M) and offset
    ``S`` (K, M) of ``leak * polarized + (1 + leak) / 2 * unpolarized``, the integrals from
    the fog start to each node. :meth:`lookup` gives every pixel's (u, R) for integrals
    ending at a range per pixel."""

    def __init__(self, rays, params: NearFieldParams, sigma_t: float, kappa: float,
                 fmod_hz: float, step: Optional[int] = None):
        H, W = rays.shape[:2]
        self.shape = (H, W)
        ys, xs = knots((H, W), step)
        kr = rays[np.ix_(ys, xs)].reshape(-1, 3)
        t, Sp, Su, Zp, Zu = cumulative_backscatter(
            kr, _r0(kr, params.z0), params.b, params.z0, sigma_t, kappa, [fmod_hz],
            params.emission_cos_power, params.pf)
        leak = params.polarizer_leak
        tu = 0.5 * (1.0 + leak)
        self.t = t
        self.S = (leak * Sp + tu * Su).astype(np.float64)
        self.Z = (leak * Zp[0] + tu * Zu[0]).astype(np.complex128)
        self.nk = len(xs)
        # bilinear corner indices and weights of every pixel over the knots
        iy, fy = _weights(ys, H)
        ix, fx = _weights(xs, W)
        nx = len(xs)
        iy1 = np.minimum(iy + 1, len(ys) - 1)
        ix1 = np.minimum(ix + 1, nx - 1)
        self._corners = [(iy[:, None] * nx + ix[None, :], (1 - fy)[:, None] * (1 - fx)[None, :]),
                         (iy[:, None] * nx + ix1[None, :], (1 - fy)[:, None] * fx[None, :]),
                         (iy1[:, None] * nx + ix[None, :], fy[:, None] * (1 - fx)[None, :]),
                         (iy1[:, None] * nx + ix1[None, :], fy[:, None] * fx[None, :])]
        self.r0 = _r0(rays, params.z0)

    def lookup(self, r_end=None):
        """(u_re, u_im, R, psi) float32 (H, W) at every pixel for the integrals from its fog
        start to range ``r_end`` (H, W) [m] (None or NaN: the end of the grid, an open fog
        without surface)."""
        M = self.t.size
        if r_end is None:
            j = np.full(self.shape, M - 2)
            f = np.ones(self.shape)
        else:
            te = np.asarray(r_end, np.float64) - self.r0
            te = np.where(np.isfinite(te), te, self.t[-1])
            te = np.clip(te, 0.0, self.t[-1])
            j = np.clip(np.searchsorted(self.t, te, side="right") - 1, 0, M - 2)
            f = (te - self.t[j]) / (self.t[j + 1] - self.t[j])
        Z = np.zeros(self.shape, np.complex128)
        S = np.zeros(self.shape, np.float64)
        Zf, Sf = self.Z.ravel(), self.S.ravel()
        for k, w in self._corners:
            i0 = k * M + j
            Z += w * (Zf[i0] * (1 - f) + Zf[i0 + 1] * f)
            S += w * (Sf[i0] * (1 - f) + Sf[i0 + 1] * f)
        a = np.abs(Z)
        with np.errstate(divide="ignore", invalid="ignore"):
            R = np.where(a > 0, S / a, 1.0)
            ur = np.where(a > 0, Z.real / a, 1.0)
            ui = np.where(a > 0, Z.imag / a, 0.0)
        R = np.maximum(R, 1.0)
        return (ur.astype(np.float32), ui.astype(np.float32), R.astype(np.float32),
                np.angle(Z).astype(np.float32))


#: sigma_t grid [1/m] of the inversion (visibility ~4 km to 0.4 m)
SIGMA_T_GRID = np.geomspace(1e-3, 10.0, 49)


def polarized_phase(rays, params: NearFieldParams, sigma_t_grid, fmod_hz: float):
    """Phase [rad] of the polarization difference the model predicts, ``(1 - leak)`` times
    the polarized backscatter integrated from the fog start on (no surface), for each ray
    (N, 3) and sigma_t of the grid: (G, N), unwrapped along the grid."""
    out = []
    r0 = _r0(rays, params.z0)
    for s in sigma_t_grid:
        # the polarized phase does not depend on alpha's split: kappa enters only through
        # the decay sigma_t + kappa = sigma_t / alpha, passed in whole by the caller
        _, _, _, Zp, _ = cumulative_backscatter(rays, r0, params.b, params.z0, s, 0.0,
                                                [fmod_hz], params.emission_cos_power,
                                                params.pf)
        out.append(np.angle(Zp[0, :, -1]))
    return np.unwrap(np.stack(out), axis=0)


def estimate_sigma_t(dr, di, usable, rays, params: NearFieldParams, alpha: float,
                     fmod_hz: float, blocks: Tuple[int, int] = (16, 12),
                     min_pixels: int = 8) -> Tuple[float, np.ndarray]:
    """sigma_t [1/m] from the polarization difference ``z_d = dr + 1j di`` (H, W) of a
    parallel + cross pair: ``z_d`` averaged over ``blocks`` (columns, rows) of the image
    (``usable`` pixels only), each block mean's phase matched to the model's polarized
    phase at the block's mean ray on the grid of decays (the polarized part decays as
    sigma_t / alpha per metre of fog path), the median over blocks. Returns (sigma_t, per
    block estimates (rows, columns), NaN where none)."""
    H, W = dr.shape
    bx, by = blocks
    ye = np.linspace(0, H, by + 1).astype(int)
    xe = np.linspace(0, W, bx + 1).astype(int)
    zs, rs, keep = [], [], []
    for i in range(by):
        for j in range(bx):
            sl = (slice(ye[i], ye[i + 1]), slice(xe[j], xe[j + 1]))
            u = usable[sl]
            n = int(np.count_nonzero(u))
            # the block's mean ray over the pixels summed (not the pixel nearest the
            # block's centre: half a pixel off it moves sigma by tenths of a percent, which
            # the frequency check would see)
            ray = rays[sl][u].mean(axis=0) if n else rays[sl].reshape(-1, 3).mean(axis=0)
            rs.append(ray / np.linalg.norm(ray))
            if n < min_pixels:
                keep.append(False)
                zs.append(0j)
                continue
            zs.append(complex(np.sum(dr[sl][u], dtype=np.float64),
                              np.sum(di[sl][u], dtype=np.float64)))
            keep.append(True)
    zs = np.asarray(zs)
    rs = np.asarray(rs)
    keep = np.asarray(keep)
    est = np.full(zs.size, np.nan)
    if np.any(keep):
        # the polarized decay per metre of fog path is sigma_t / alpha: the grid in that
        decay = SIGMA_T_GRID / alpha
        ph = polarized_phase(rs[keep], params, decay, fmod_hz)          # (G, n)
        meas = np.angle(zs[keep])
        # bring the measured phase to the branch of the model's at the grid's middle
        ref = ph[ph.shape[0] // 2]
        meas = ref + np.angle(np.exp(1j * (meas - ref)))
        for n_, col in enumerate(ph.T):
            # the model's phase falls with the decay; invert by interpolation
            if not (col[-1] <= meas[n_] <= col[0]):
                continue
            est_k = np.interp(-meas[n_], -col, np.log(SIGMA_T_GRID))
            est[np.flatnonzero(keep)[n_]] = np.exp(est_k)
    ok = np.isfinite(est)
    sigma_t = float(np.median(est[ok])) if np.any(ok) else float("nan")
    return sigma_t, est.reshape(by, bx)
