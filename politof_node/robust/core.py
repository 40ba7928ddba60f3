"""Robust descattering: the estimator's options for realistic fog and real sensor noise.

Each option is a field of :class:`RobustSettings`; with every option off the estimator is the
one of :mod:`politof_node.estimator` (the paper-faithful mode stays in ``Settings``:
``paper_settings()``). The options:

- ``fog_test``: a fog-presence test on the parallel/cross pair. Backscatter of the polarized
  source arrives *before* the target light; the polarization difference ``z_d = z_p - z_x`` of
  a fog-free scene is only the target's residual polarization and has the target's phase.
  The test asks whether ``z_d`` is significantly earlier than the cross phasor:
  ``e = 1 - D_d/D_x`` (D the phase excess over the fog start phi0) per pixel, with its
  standard deviation from tap noise; the signal-weighted mean of e, over pixels whose z_d is
  measurable, must exceed ``fog_test_min_earliness`` by ``fog_test_z`` standard errors. If not,
  the state is not valid and the cross-polarized depth comes out unchanged.
- ``weighted_sigma``: the global sigma is the median of the per-pixel values weighted by their
  inverse phase variance ``|z_d|^2 / var(z_d)`` (not the plain median, which counts a pixel
  whose z_d is near the noise floor as much as one with a clean signal).
- ``truncate_sigma``: per-pixel sigma from integrals that end where the pixel's surface is
  (the cross phase, a lower bound of the target's), instead of at the back wall.
- ``regularization``: how the per-pixel amplitude A of eq. (16) is regularised: ``"none"``
  (per pixel, the paper), ``"box"`` (the defaults' normalised box average), ``"guided"``
  (normalised guided filter, edge-aware: guided by the cross phase (depth) and log
  amplitude, weighted by each pixel's inverse variance of A, signed roots kept so that noise
  does not bias A upwards).
- ``truncate_iterations``: passes in which the unpolarized backscatter integrals end at the
  estimated target phase of the previous pass (``phi_end = min(back wall, phi_T)``), from a
  per-state 2-D table over (phi0, phi_end).
- ``noise_confidence``: the confidence image includes the noise of A propagated through the
  subtraction (not only the cross frame's shot and read noise).
- ``forward_delay``: a :class:`~politof_node.robust.calibrate.ForwardDelayTable` (calibrated)
  subtracted from the path length: the late arrival of target light scattered forward by
  the fog, as a function of the state's sigma and the path.

``k0_in_fog`` and the forward-delay table are constants of the setup: fields of
:class:`~politof_node.config.Calibration` (``k0_in_fog``, ``forward_delay_coeffs_m``,
``forward_delay_tau_max``); :func:`robust_settings_for` builds the options from a
calibration and parameter overrides.

Units: phases [rad], sigma [1/rad of path phase], amplitudes and offsets [DN], depth [m].
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .. import kernels, scattering
from ..config import Calibration, ConfigError, Settings
from ..estimator import (INVALID, DescatterResult, Descatterer, ScatteringState,
                         per_pixel_sigma)
from ..geometry import Geometry
from ..phasor import Frame

REGULARIZATIONS = ("none", "box", "guided")


@dataclass
class RobustSettings:
    """Options of the robust estimator (module docstring); defaults: the measured best
    (every option on except the truncation iterations; ``k0_in_fog`` and ``forward_delay``
    come from the calibration's fields, :func:`robust_settings_for`, measured by
    :mod:`politof_node.robust.calibrate`)."""

    fog_test: bool = True
    #: the mean earliness must exceed this (0: the polarization difference has the target's
    #: phase; 1: it arrives at the fog start)
    fog_test_min_earliness: float = 0.2
    #: ... by this many standard errors
    fog_test_z: float = 5.0
    #: a pixel takes part in the test when |z_d| exceeds this many noise standard deviations
    fog_test_snr: float = 3.0
    weighted_sigma: bool = True
    truncate_sigma: bool = True
    regularization: str = "guided"
    #: window radius of the regularisation at 640 px image width [px] (scaled with the width)
    radius_px_vga: int = 12
    #: guided filter epsilon [rad^2 of the guide, the cross phase]: phase variations below
    #: its square root are smoothed over, larger ones (depth edges) kept
    guided_eps: float = 0.0025
    #: 0 by default: on the realistic simulator's captures it costs accuracy (the unpolarized
    #: light there is mostly not the model's backscatter; docs/REALISTIC_FOG.md)
    truncate_iterations: int = 0
    noise_confidence: bool = True
    #: amplitude/offset ratio of target light in the foggy chamber used in eq. (16) instead
    #: of the dark-room k0 (None: the calibration's k0); calibrated (robust.calibrate)
    k0_in_fog: Optional[float] = None
    #: a :class:`~politof_node.robust.calibrate.ForwardDelayTable` (None: no correction)
    forward_delay: Optional[object] = None

    def __post_init__(self):
        if self.regularization not in REGULARIZATIONS:
            raise ConfigError(f"regularization: one of {', '.join(REGULARIZATIONS)}, "
                              f"got {self.regularization!r}")
        if not (isinstance(self.truncate_iterations, int) and self.truncate_iterations >= 0):
            raise ConfigError("truncate_iterations: an integer >= 0")
        if not self.radius_px_vga >= 1 or not self.guided_eps > 0:
            raise ConfigError("radius_px_vga must be >= 1 and guided_eps > 0")
        if self.k0_in_fog is not None and not 0 < self.k0_in_fog <= 1.5:
            raise ConfigError(f"k0_in_fog: must be in (0, 1.5], got {self.k0_in_fog}")

    def with_(self, **kw) -> "RobustSettings":
        return dataclasses.replace(self, **kw)

    @classmethod
    def off(cls, **kw) -> "RobustSettings":
        """Every option off: the estimator of politof_node.estimator (box average per
        ``Settings.backscatter_smoothing_px``)."""
        base = dict(fog_test=False, weighted_sigma=False, truncate_sigma=False,
                    regularization="box", truncate_iterations=0, noise_confidence=False,
                    k0_in_fog=None, forward_delay=None)
        base.update(kw)
        return cls(**base)


def forward_delay_of(calib: Calibration):
    """The forward-delay table of a calibration's ``forward_delay_coeffs_m`` /
    ``forward_delay_tau_max`` (a :class:`~politof_node.robust.calibrate.ForwardDelayTable`),
    or None when it has no coefficients (no correction)."""
    from .calibrate import ForwardDelayTable
    if not calib.forward_delay_coeffs_m:
        return None
    return ForwardDelayTable([float(c) for c in calib.forward_delay_coeffs_m],
                             float(calib.forward_delay_tau_max))


def _delay_override(value):
    """A ``forward_delay`` override: None, a ForwardDelayTable, or a mapping
    ``{coeffs_m: [...], tau_max: ...}`` (as from YAML or a ROS parameter); no coefficients:
    None."""
    from .calibrate import ForwardDelayTable
    if value is None or isinstance(value, ForwardDelayTable):
        return value if value is None or value.coeffs_m else None
    if not isinstance(value, dict):
        raise ConfigError("forward_delay: expected null or a mapping {coeffs_m: [...], "
                          f"tau_max: ...}}, got {value!r}")
    unknown = sorted(map(str, set(value) - {"coeffs_m", "tau_max"}))
    if unknown:
        raise ConfigError(f"forward_delay: unknown key(s) {', '.join(unknown)}; "
                          "known: coeffs_m, tau_max")
    # the calibration's validation of the same two numbers
    c = Calibration(forward_delay_coeffs_m=value.get("coeffs_m", []),
                    forward_delay_tau_max=value.get("tau_max", 0.0))
    return forward_delay_of(c)


def _check_type(name: str, value, default) -> None:
    """Overrides come from YAML or ROS parameters: refuse a value of the wrong type (a string
    where a flag is expected would otherwise count as True)."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        ok, want = isinstance(value, bool), "true or false"
    elif isinstance(default, int):
        ok, want = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif isinstance(default, float):
        ok, want = number, "a number"
    elif isinstance(default, str):
        ok, want = isinstance(value, str), "a string"
    else:                                   # k0_in_fog: a number or null
        ok, want = value is None or number, "a number or null"
    if not ok:
        raise ConfigError(f"RobustSettings.{name}: expected {want}, got {value!r}")


def robust_settings_for(calib: Calibration, overrides: Optional[dict] = None) -> RobustSettings:
    """The robust options for a setup: :class:`RobustSettings` defaults, then ``k0_in_fog``
    and ``forward_delay`` from the calibration's fields (no delay when
    ``forward_delay_coeffs_m`` is empty), then ``overrides`` (RobustSettings field -> value,
    as from YAML or a ROS parameter; ``forward_delay`` may be null or
    ``{coeffs_m: [...], tau_max: ...}``). An override wins over the calibration; an unknown
    key is a :class:`ConfigError` naming the known ones."""
    names = [f.name for f in dataclasses.fields(RobustSettings)]
    ov = dict(overrides or {})
    unknown = sorted(map(str, set(ov) - set(names)))
    if unknown:
        raise ConfigError(f"RobustSettings: unknown key(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(names))}")
    defaults = RobustSettings()
    for k, v in ov.items():
        if k != "forward_delay":
            _check_type(k, v, getattr(defaults, k))
    if "forward_delay" in ov:
        ov["forward_delay"] = _delay_override(ov["forward_delay"])
    kw = dict(k0_in_fog=calib.k0_in_fog, forward_delay=forward_delay_of(calib))
    kw.update(ov)
    return defaults.with_(**kw)


@dataclass
class RobustState(ScatteringState):
    """:class:`ScatteringState` plus what the robust estimation found.

    ``fog_present`` (the test's verdict; True when the test is off), ``earliness`` and
    ``earliness_se`` (the test statistic and its standard error), ``test_pixels`` (pixels in
    the test), ``sigma_unweighted`` (plain median, for comparison).
    """

    fog_present: bool = True
    earliness: float = float("nan")
    earliness_se: float = float("nan")
    test_pixels: int = 0
    sigma_unweighted: float = float("nan")

    @property
    def valid(self) -> bool:
        return bool(self.fog_present and np.isfinite(self.sigma) and self.sigma > 0)

    def scalars(self) -> dict:
        d = super().scalars()
        d.update(fog_present=self.fog_present, earliness=self.earliness,
                 earliness_se=self.earliness_se, test_pixels=self.test_pixels,
                 sigma_unweighted=self.sigma_unweighted)
        return d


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

def _excess(re, im, g: Geometry):
    """Phase excess over phi0 [rad] in [-pi/2, 3*pi/2) (early noise stays negative)."""
    return _excess_cs(re, im, g.cos_phi0, g.sin_phi0)


def _excess_cs(re, im, c, s):
    """Phase excess of (re, im) over the phase whose cosine and sine are c, s."""
    D = np.arctan2(im * c - re * s, re * c + im * s)
    return np.where(D < -0.5 * np.pi, D + 2 * np.pi, D)


def fog_presence(parallel: Frame, cross: Frame, geometry: Geometry, settings: Settings,
                 rs: RobustSettings):
    """The fog-presence test (module docstring) on a regular subsample of the pixels.

    Returns (present, earliness, its standard error, pixels in the test)."""
    g = geometry
    k = _stride(g.shape)
    sl = (slice(None, None, k), slice(None, None, k))
    pr, pi, ps = parallel.re[sl], parallel.im[sl], parallel.s[sl]
    xr, xi, xs = cross.re[sl], cross.im[sl], cross.s[sl]
    dr = pr - xr
    di = pi - xi
    var_d = component_variance(ps, settings) + component_variance(xs, settings)
    var_x = component_variance(xs, settings)
    a2d = dr * dr + di * di
    a2x = xr * xr + xi * xi
    k2 = np.float32(rs.fog_test_snr ** 2)
    use = (a2d > k2 * 2 * var_d) & (a2x > k2 * 2 * var_x)
    use &= ~parallel.saturated[sl] & ~cross.saturated[sl]
    c0, s0 = g.cos_phi0[sl], g.sin_phi0[sl]
    Dd = _excess_cs(dr, di, c0, s0)
    Dx = _excess_cs(xr, xi, c0, s0)
    use &= Dx > 0.05
    n = int(np.count_nonzero(use))
    if n < 16:
        return False, float("nan"), float("nan"), n
    Dd, Dx = Dd[use].astype(np.float64), Dx[use].astype(np.float64)
    e = 1.0 - Dd / Dx
    # phase standard deviations: sqrt(var/|z|^2) per component
    sd_d = np.sqrt(var_d[use] / a2d[use])
    sd_x = np.sqrt(var_x[use] / a2x[use])
    sd_e = np.sqrt((sd_d / Dx) ** 2 + (Dd * sd_x / Dx ** 2) ** 2)
    w = 1.0 / (sd_e ** 2 + 1e-4)          # 1e-4: no single pixel dominates
    mean = float(np.sum(w * e) / np.sum(w))
    # standard error from the weighted scatter (it contains the scene's own variation)
    resid = e - mean
    se = float(np.sqrt(np.sum(w * w * resid * resid)) / np.sum(w))
    present = mean - rs.fog_test_min_earliness > rs.fog_test_z * se
    return bool(present), mean, se, n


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
    every rho, as the exact model's table in politof_node.scattering): one bilinear lookup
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
        num = scattering.exp1_scaled(u) - e * scattering.exp1_scaled(u * rho)
        den = scattering.q_scaled(u) - e * scattering.q_scaled(u * rho) / rho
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
        Z = scattering._J_scaled(sig - 1j, phi0, phi_end)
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


def estimate_state_robust(parallel: Frame, cross: Frame, geometry: Geometry, calib: Calibration,
                          settings: Settings, rs: RobustSettings,
                          stamp: Optional[float] = None) -> RobustState:
    """The scattering state with the robust options (fog test, weighted and truncated sigma).

    With ``truncate_sigma`` the per-pixel integrals end at the cross phase (earlier than the
    target's in fog, so a conservative end); if the descatterer truncates too
    (``truncate_iterations`` > 0), the cross frame is then descattered with that state and
    sigma estimated once more with the integrals ending at the descattered target phase (at
    the back wall at the latest), which makes the pair consistent: on data that follows the
    truncated model both are then exact.
    """
    g = geometry
    present, earl, se, n_test = (True, float("nan"), float("nan"), 0)
    if rs.fog_test:
        present, earl, se, n_test = fog_presence(parallel, cross, g, settings, rs)
    var_d = None
    if rs.weighted_sigma:
        var_d = component_variance(parallel.s, settings) + component_variance(cross.s, settings)

    def state_from(sigma_map, amp):
        ok = np.isfinite(sigma_map)
        plain = float(np.median(sigma_map[ok])) if np.any(ok) else float("nan")
        if rs.weighted_sigma and np.any(ok):
            sigma = weighted_median(sigma_map[ok], (amp * amp / (2 * var_d))[ok])
        else:
            sigma = plain
        unsat = ~parallel.saturated & ~cross.saturated
        energy = float(np.mean(amp[unsat])) if np.any(unsat) else float("nan")
        k = _stride(g.shape) if rs.truncate_sigma else 1
        n_in = (-(-g.shape[0] // k)) * (-(-g.shape[1] // k))      # pixels that were tried
        return RobustState(sigma=sigma, sigma_i=calib.alpha * sigma, alpha=calib.alpha,
                           k0=calib.k0, valid_fraction=float(np.count_nonzero(ok)) / n_in,
                           backscatter_energy=energy, fmod_hz=g.fmod_hz,
                           phase_model=settings.phase_model, stamp=stamp, sigma_map=sigma_map,
                           fog_present=present, earliness=earl, earliness_se=se,
                           test_pixels=n_test, sigma_unweighted=plain)

    if not rs.truncate_sigma:
        return state_from(*per_pixel_sigma(parallel, cross, g, settings))
    first = state_from(*_truncated_sigma_map(parallel, cross, g, settings, None))
    if not (np.isfinite(first.sigma) and first.sigma > 0) or rs.truncate_iterations == 0:
        # without truncation in the descatterer the cross phase is the end used (a second
        # pass would need psi, R for every pixel: a set_state, ~60 ms at VGA)
        return first
    d = RobustDescatterer(g, calib, settings, rs.with_(fog_test=False, forward_delay=None,
                                                        noise_confidence=False))
    d.set_state(dataclasses.replace(first, fog_present=True))
    phase_T = d.descatter(cross, confidence=False).phase
    return state_from(*_truncated_sigma_map(parallel, cross, g, settings, phase_T))


def _truncated_sigma_map(parallel: Frame, cross: Frame, g: Geometry, settings: Settings,
                         phase_end=None):
    """Per-pixel sigma with the polarized integrals ending at ``phase_end`` (H, W) [rad]
    (None: the cross phase), and at the back wall at the latest, on a regular subsample of
    the pixels (NaN elsewhere: the state needs only their weighted median). Returns
    (sigma (H, W), |z_d| (H, W))."""
    import cv2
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


# -- descattering -----------------------------------------------------------------------------

class RobustDescatterer(Descatterer):
    """A :class:`Descatterer` with the options of :class:`RobustSettings`.

    With a valid state every cross frame goes through: the amplitude root of eq. (16) with
    the state's psi, R (integrals to the back wall); if ``truncate_iterations`` > 0, that
    pass only supplies the target phase, and each further pass looks psi, R up for integrals
    ending there (``min(back wall, phi_T)``); the last pass regularises A; then the
    forward-delay correction of the path, depth, flags and a confidence with the noise of A.
    Intermediate passes are not regularised: they only place the end of the integrals, and
    their noise moves it by millimetres. Float32 throughout.
    """

    def __init__(self, geometry: Geometry, calib: Calibration, settings: Settings,
                 robust: Optional[RobustSettings] = None):
        self.robust = robust or RobustSettings()
        super().__init__(geometry, calib, settings)
        g = geometry
        W = g.shape[1]
        self._radius = max(1, int(round(self.robust.radius_px_vga * W / 640.0)))
        # fast guided filter: coefficients on a grid subsampled by f (He & Sun 2015)
        self._fgf = max(1, self._radius // 3)
        self._cos0 = g.cos_phi0
        self._sin0 = g.sin_phi0
        self._phi_back = (g.phi_end if g.phi_end is not None
                          else g.phi0 + 2 * np.pi).astype(np.float32)
        self._phi0_f32 = g.phi0.astype(np.float32)
        self._tab = None
        self._delay = None
        # confidence a^2 / (a^2 + kvar*var), var = 2*var(component) (own constants: the base
        # class's are private)
        sd_scale = 0.5 * g.mpr / settings.confidence_tolerance_m
        self._kvar_r = np.float32(0.5 * sd_scale ** 2)
        self._gain_r = np.float32(settings.gain_dn_per_e)
        self._read2_r = np.float32(settings.read_noise_dn ** 2)
        self._set_noise_constants()

    def _set_noise_constants(self):
        """var(Re m) + k0^2 var(s) = c1*s + c0 [DN^2] (component_variance, offset_variance)."""
        g_, r2, k2 = float(self.settings.gain_dn_per_e), float(self.settings.read_noise_dn) ** 2, \
            float(self._k0) ** 2
        self._c1 = np.float32(g_ * (0.5 + 0.25 * k2))
        self._c0 = np.float32(r2 * (0.5 + 1.25 * k2))

    # -- per state --------------------------------------------------------------------------
    def set_state(self, state: Optional[ScatteringState]) -> None:
        super().set_state(state)
        self._tab = None
        self._delay = None
        if not self.active:
            return
        if self.robust.k0_in_fog is not None:
            self._k0 = np.float32(self.robust.k0_in_fog)
        self._set_noise_constants()
        if self.robust.truncate_iterations > 0:
            self._tab = self._build_table(state)
        self._delay = self.robust.forward_delay

    def _build_table(self, state: ScatteringState):
        """cos, sin of (psi - phi0) and R on a grid of (phi0, phi_end) as one 3-channel
        float32 image (rows phi0, columns phi_end) for cv2.remap, and the row coordinate
        of every pixel's phi0. ~1600 closed-form evaluations: a few milliseconds."""
        g = self.geometry
        p0min, p0max = float(g.phi0.min()), float(g.phi0.max())
        n0 = 9 if p0max - p0min > 1e-6 else 2
        p0 = np.linspace(p0min, max(p0max, p0min + 1e-6), n0)
        pe_max = float(np.max(self._phi_back))
        ne = 192
        pe = np.linspace(p0min + 1e-3, pe_max, ne)
        P0, PE = np.meshgrid(p0, pe, indexing="ij")
        PE = np.maximum(PE, P0 + 1e-3)
        psi, R = scattering.unpolarized_backscatter(state.sigma, state.alpha, P0,
                                                    self.settings.phase_model,
                                                    self.settings.dop_origin, PE)
        rel = psi - P0
        img = np.ascontiguousarray(np.stack([np.cos(rel), np.sin(rel), R], axis=-1),
                                   dtype=np.float32)
        y = ((g.phi0 - p0[0]) / (p0[1] - p0[0])).astype(np.float32)
        return dict(img=img, pe0=np.float32(pe[0]), inv_dpe=np.float32(1.0 / (pe[1] - pe[0])),
                    ne=ne, y=y)

    def _lookup(self, phi_end):
        """(cos psi, sin psi, R) per pixel (float32 (H, W)) for integrals ending at
        ``phi_end`` [rad] (H, W): one bilinear cv2.remap of the 3-channel table."""
        import cv2
        t = self._tab
        x = np.subtract(phi_end, t["pe0"], out=self._buf("lx"))
        x *= t["inv_dpe"]
        np.clip(x, 0, t["ne"] - 1, out=x)
        out = cv2.remap(t["img"], x, t["y"], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        cr, sr, R = cv2.split(out)
        ur = cr * self._cos0
        ur -= sr * self._sin0
        ui = cr * self._sin0
        ui += sr * self._cos0
        return ur, ui, R

    # -- per frame --------------------------------------------------------------------------
    def _root(self, mr, mi, c, r, ur, ui, R, p=None):
        """Signed amplitude root of eq. (16) (METHOD.md section 5): (A, ok, disc, re_mu).

        ``r = c^2 - |m|^2`` is shared by all passes, ``p = R^2 - 1`` (computed if None).
        Where the measured contrast is above k0 (r < 0) the continuation of the root below
        zero is kept (the caller clips it where the method wants the paper's A = 0), so
        that averages of A are unbiased. ``re_mu = Re(m conj(u))``. Unmasked arithmetic:
        masked numpy ops cost ~2 ms each at VGA.
        """
        B = self._buf
        if kernels.ENABLED and self.fused:
            A = np.empty(mr.shape, np.float32)
            ok, disc, re_mu = B("ok", bool), B("disc"), B("rm")
            have_p = p is not None
            kernels.signed_root(mr, mi, c, r, ur, ui, R, p if have_p else R, have_p, A, ok,
                                disc, re_mu)
            return A, ok, disc, re_mu
        re_mu = np.multiply(mr, ur, out=B("rm"))
        re_mu += np.multiply(mi, ui, out=B("t1"))
        q = np.multiply(c, R, out=B("q"))
        np.subtract(re_mu, q, out=q)                       # q = Re(m conj u) - c R
        if p is None:
            p = np.multiply(R, R, out=B("p"))
            p -= np.float32(1)
        disc = np.multiply(q, q, out=B("disc"))
        disc -= np.multiply(p, r, out=B("t1"))
        np.maximum(disc, np.float32(0), out=disc)
        den = np.sqrt(disc, out=B("den"))
        den -= q
        ok = np.greater(den, np.float32(1e-6), out=B("ok", bool))
        np.maximum(den, np.float32(1e-6), out=den)
        A = np.divide(r, den)
        A *= ok
        return A, ok, disc, re_mu

    def _weights(self, A, ok, disc, c, R, s, sat):
        """Inverse variance of the root [1/DN^2]: var(A) = |z_T|^2 (var_m + k0^2 var_s) / disc
        (implicit differentiation of eq. (16): dA = (Re(conj(z_T) dm) - |z_T| dc)/(pA + q),
        and pA + q = -sqrt(disc)), with |z_T| = c - A R from eq. (16) itself; zero where
        there is no root or a tap saturated."""
        B = self._buf
        if kernels.ENABLED and self.fused:
            w = np.empty(A.shape, np.float32)
            kernels.root_weights(A, ok, disc, c, R, s, sat, self._c0, self._c1, w)
            return w
        zt = np.multiply(A, R, out=B("a2T"))
        np.subtract(c, zt, out=zt)                          # |z_T| = c - A R
        zt *= zt
        nv = np.maximum(s, np.float32(0), out=B("nv"))
        nv *= self._c1
        nv += self._c0
        nv *= zt
        np.maximum(nv, np.float32(1e-12), out=nv)
        w = np.divide(disc, nv)
        ok &= ~sat                                          # (ok is this pass's scratch)
        w *= ok
        return w

    def _guided(self, A, w, I, want_sum: bool):
        """Fast weighted guided filter of A (weights w, guide I [rad]): per window A ~ a*I + b
        by weighted least squares, ``a = cov_w(I, A) / (var_w(I) + eps)``, coefficients
        box-averaged; statistics on a grid subsampled by f (He & Sun 2015) and the
        coefficients interpolated back. Returns (A regularised, sum of w in each window or
        None)."""
        import cv2
        B = self._buf
        H, W = A.shape
        f = self._fgf
        small = (max(1, -(-W // f)), max(1, -(-H // f)))
        rs = max(1, int(round(self._radius / f)))
        k = (2 * rs + 1,) * 2
        area = cv2.INTER_AREA
        wI = np.multiply(w, I, out=B("g1"))
        wA = np.multiply(w, A, out=B("g2"))
        sw = cv2.blur(cv2.resize(w, small, interpolation=area), k)
        sI = cv2.blur(cv2.resize(wI, small, interpolation=area), k)
        sA = cv2.blur(cv2.resize(wA, small, interpolation=area), k)
        sIA = cv2.blur(cv2.resize(np.multiply(wI, A, out=B("g3")), small, interpolation=area), k)
        sII = cv2.blur(cv2.resize(np.multiply(wI, I, out=B("g3")), small, interpolation=area), k)
        good = sw > np.float32(1e-6) * max(float(sw.max()), 1e-30)
        inv = np.zeros_like(sw)
        np.divide(np.float32(1), sw, out=inv, where=good)
        mI, mA = sI * inv, sA * inv
        a = (sIA * inv - mI * mA) / (sII * inv - mI * mI + np.float32(self.robust.guided_eps))
        a[~good] = 0
        b = mA - a * mI
        if not np.all(good):
            # windows without weight take the mean coefficient of their neighbourhood
            kk = (3 * k[0],) * 2
            bw = cv2.blur(np.where(good, b, 0).astype(np.float32), kk)
            nw = cv2.blur(good.astype(np.float32), kk)
            fill = np.zeros_like(b)
            np.divide(bw, nw, out=fill, where=nw > 0)
            b = np.where(good, b, fill).astype(np.float32)
        lin = cv2.INTER_LINEAR
        out = cv2.resize(cv2.blur(a, k), (W, H), interpolation=lin)
        out *= I
        out += cv2.resize(cv2.blur(b, k), (W, H), interpolation=lin)
        wsum = None
        if want_sum:
            # half the sum of weights of a full-resolution window (mean weight x window
            # area / 2): the confidence needs 2 var(A_reg) = 2 / sum = 1 / (sum / 2)
            wsum = cv2.resize(sw, (W, H), interpolation=lin)
            wsum *= np.float32(0.5 * (2 * self._radius + 1) ** 2)
        return out, wsum

    def _pass(self, cross: Frame, c, r, m2, ur, ui, R, guide, final: bool):
        """One pass: root, regularisation (final pass only), subtraction.

        Returns (A (H, W), z_T real, z_T imag, no-backscatter mask, half the window sums of
        the inverse variances or None)."""
        mr, mi = cross.re, cross.im
        A, ok, disc, re_mu = self._root(mr, mi, c, r, ur, ui, R, self._p if R is self._R else None)
        nob = r < 0
        mode = self.robust.regularization
        wsum = None
        if not final or mode in ("none", "box"):
            # the defaults (and the paper for 'none'): A = 0 where there is no root
            usable = ok & ~nob
            A *= usable
            if final and mode == "box" and self._smooth:
                A = self._smooth_amplitude(A, usable & ~cross.saturated)
            if final and self.robust.noise_confidence:
                w = self._weights(A, ok, disc, c, R, cross.s, cross.saturated)
                n = 2 * (self._smooth if mode == "box" else 0) + 1
                import cv2
                wsum = (cv2.blur(w, (n, n)) * np.float32(0.5 * n * n) if n > 1
                        else w * np.float32(0.5))
        else:
            w = self._weights(A, ok, disc, c, R, cross.s, cross.saturated)
            A, wsum = self._guided(A, w, guide, self.robust.noise_confidence)
            np.maximum(A, np.float32(0), out=A)
        zr = mr - A * ur
        zi = mi - A * ui
        return A, zr, zi, nob, wsum

    def _unwrap(self, phase):
        """Bring cv2's [0, 2 pi) phase [rad] into [phi_min, phi_min + 2 pi), in place."""
        phase -= self._phi_min_mod
        phase += (phase < 0).view(np.uint8) * np.float32(2 * np.pi)
        phase += self._phi_min
        return phase

    def descatter(self, cross: Frame, remove: bool = True,
                  confidence: bool = True) -> DescatterResult:
        """Descatter one cross frame (without a valid state, or ``remove=False``: the base
        class's plain cross-polarized ToF, bit for bit)."""
        if not remove or not self.active:
            return super().descatter(cross, remove, confidence)
        import cv2
        g = self.geometry
        B = self._buf
        mr, mi = cross.re, cross.im
        c = np.multiply(cross.s, self._k0, out=B("c"))
        m2 = np.multiply(mr, mr, out=B("m2"))
        m2 += np.multiply(mi, mi, out=B("t0"))
        r = np.multiply(c, c, out=B("r"))
        r -= m2
        iters = self.robust.truncate_iterations if self._tab is not None else 0
        guide = None
        if self.robust.regularization == "guided":
            # cv2's [0, 2 pi) phase: it wraps only beyond 1.87 m of range at 80 MHz (past
            # max_depth), so it serves as the depth guide without unwrapping
            guide = cv2.phase(mr, mi)
        ur, ui, R = self._ur, self._ui, self._R
        for it in range(iters + 1):
            final = it == iters
            A, zr, zi, nob, wsum = self._pass(cross, c, r, m2, ur, ui, R, guide, final)
            if not final:
                pe = self._unwrap(cv2.phase(zr, zi))
                np.minimum(pe, self._phi_back, out=pe)
                ur, ui, R = self._lookup(pe)
        amp, phase = cv2.cartToPolar(zr, zi)
        if kernels.ENABLED and self.fused:
            L = B("L")
            kernels.unwrap_to_path(phase, self._phi_min_mod, self._phi_min,
                                   np.float32(2 * np.pi), self._mpr, L)
            if self._delay is not None:
                L -= self._delay.path_bias_m(self.state.sigma, phase, self._phi0_f32)
            flags = nob.view(np.uint8) << 3              # NO_BACKSCATTER
            depth, invalid = self._depth_flags(L, cross, m2, flags)
            return self._result(cross, A, ur, ui, iters, amp, phase, depth, flags, invalid,
                                wsum, confidence)
        self._unwrap(phase)
        L = np.multiply(phase, self._mpr, out=B("L"))
        if self._delay is not None:
            L -= self._delay.path_bias_m(self.state.sigma, phase, self._phi0_f32)
        den = np.subtract(L, g.vb, out=B("den"))
        depth = L * L
        depth -= np.float32(g.b2)
        depth *= self._half_vz
        with np.errstate(divide="ignore", invalid="ignore"):
            depth /= den                                 # vz (L^2 - |b|^2) / (2 (L - v.b))
        flags = nob.view(np.uint8) << 3                  # NO_BACKSCATTER
        flags |= cross.saturated.view(np.uint8)          # SATURATED
        flags |= np.less(m2, self._min_amp2, out=B("lo", bool)).view(np.uint8) << 1
        inside = np.greater_equal(depth, np.float32(g.min_depth_m), out=B("in", bool))
        inside &= np.less_equal(depth, np.float32(g.max_depth_m), out=B("in2", bool))
        flags |= (~inside).view(np.uint8) << 4           # PHASE_RANGE (NaN included)
        invalid = np.not_equal(flags & INVALID, 0, out=B("inv", bool))
        np.copyto(depth, np.float32(np.nan), where=invalid)
        return self._result(cross, A, ur, ui, iters, amp, phase, depth, flags, invalid, wsum,
                            confidence)

    def _result(self, cross, A, ur, ui, iters, amp, phase, depth, flags, invalid, wsum,
                confidence: bool) -> DescatterResult:
        """The backscatter phase and the confidence of :meth:`descatter`'s result."""
        B = self._buf
        psi = self._psi if iters == 0 else np.arctan2(ui, ur).astype(np.float32)
        if not confidence:
            return DescatterResult(depth=depth, amplitude=amp, confidence=None,
                                   backscatter_amplitude=A, backscatter_phase=psi,
                                   flags=flags, phase=phase, offset=cross.s)
        a2 = np.multiply(amp, amp, out=B("a2"))
        var = np.maximum(cross.s, np.float32(0), out=B("var"))
        var *= self._gain_r
        var += self._read2_r
        if self.robust.noise_confidence and wsum is not None:
            # + 2 var(A_reg) sin^2(psi - phi_T): the part of A's noise across z_T, with
            # var(A_reg) = 1 / (sum of inverse variances in the window)
            d = np.subtract(psi, phase, out=B("d"))
            np.sin(d, out=d)
            d *= d
            np.maximum(wsum, np.float32(2e-6), out=wsum)
            d /= wsum                                    # wsum holds 1/2 of the sum: x 2
            var += d
        var *= self._kvar_r
        var += a2
        conf = np.divide(a2, var)
        np.copyto(conf, np.float32(0), where=invalid)
        return DescatterResult(depth=depth, amplitude=amp, confidence=conf,
                               backscatter_amplitude=A, backscatter_phase=psi, flags=flags,
                               phase=phase, offset=cross.s)
