"""The descattering estimator of the seed paper (METHOD.md sections 2-6), in two halves:

1. :func:`estimate_state` -- the scattering state (the decay rate sigma and what follows from
   it) from one parallel + cross pair;
2. :class:`Descatterer` -- descatters any cross-polarized frame with a given state: the
   unpolarized backscatter phasor ``A*exp(1j*psi)`` is removed and the remaining target phase
   converted to depth.

Only sigma needs the parallel frame, so a state estimated whenever a parallel capture comes in
serves every cross frame in between at the sensor's frame rate. Per-pixel quantities that
depend on the state alone (psi, R) are computed once per state, on a grid over phi0, so the
per-frame work is a handful of vectorised float32 operations.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import kernels, scattering
from .calibration.wiggle import apply_wiggle
from .config import Calibration, Settings
from .geometry import Geometry
from .phasor import Frame

# Pixel flags (uint8 bit field) shared by every method and published by the nodes.
SATURATED = 1        #: a raw tap at or above the saturation level
LOW_AMPLITUDE = 2    #: cross phasor amplitude below min_amplitude_dn
NO_SIGMA = 4         #: the state has no sigma (no polarized backscatter measurable)
NO_BACKSCATTER = 8   #: r < 0 in the amplitude root: measured contrast above k0, A = 0
PHASE_RANGE = 16     #: depth outside [min_depth_m, max_depth_m]
#: flags that make depth NaN (the others are kept as information)
INVALID = SATURATED | LOW_AMPLITUDE | PHASE_RANGE

_NAN_IF = np.array([0.0, np.nan], np.float32)   #: added to depth: NaN where invalid

MEDIUM_ONLY = 32     #: (baselines) the pixel is taken to see only the medium: no depth
NO_MODEL = 64        #: (baselines) the method's model has no solution at the pixel

FLAG_NAMES = {SATURATED: "saturated", LOW_AMPLITUDE: "low_amplitude", NO_SIGMA: "no_sigma",
              NO_BACKSCATTER: "no_backscatter", PHASE_RANGE: "phase_range",
              MEDIUM_ONLY: "medium_only", NO_MODEL: "no_model"}


@dataclass
class ScatteringState:
    """What one parallel + cross pair tells about the medium.

    ``sigma``, ``sigma_i`` [1/rad of path phase] (NaN when no pixel gave a solution: then the
    state is not ``valid`` and descattering leaves the cross phasor as it is); ``alpha``,
    ``k0`` as used; ``valid_fraction`` of pixels that gave a sigma; ``backscatter_energy`` mean
    polarized backscatter amplitude |z_d| [DN] over unsaturated pixels; ``stamp`` [s] of the
    pair; ``sigma_map`` (H, W) per-pixel estimates (NaN where none), kept for inspection.
    """

    sigma: float
    sigma_i: float
    alpha: float
    k0: float
    valid_fraction: float
    backscatter_energy: float
    fmod_hz: float
    phase_model: str = "exact"
    stamp: Optional[float] = None
    sigma_map: Optional[np.ndarray] = field(default=None, repr=False)

    @property
    def valid(self) -> bool:
        return bool(np.isfinite(self.sigma) and self.sigma > 0)

    def scalars(self) -> dict:
        """The state without its image (what the scattering-state message carries)."""
        return dict(sigma=self.sigma, sigma_i=self.sigma_i, alpha=self.alpha, k0=self.k0,
                    valid_fraction=self.valid_fraction,
                    backscatter_energy=self.backscatter_energy, fmod_hz=self.fmod_hz,
                    phase_model=self.phase_model, stamp=self.stamp)


def per_pixel_sigma(parallel: Frame, cross: Frame, geometry: Geometry, settings: Settings):
    """Per-pixel sigma [1/rad] from the PDI phasor z_d = z_p - z_x (NaN where none).

    Returns (sigma (H, W) float64, |z_d| (H, W) float32).
    """
    import cv2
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
            init = scattering.invert_phase_excess(Dv, p0, settings.phase_model)
            sv, _ = scattering.adam_fit_sigma(Dv, p0, settings.phase_model)
            sv = np.where(np.isfinite(init), sv, np.nan)
        else:
            sv = scattering.invert_phase_excess(Dv, p0, settings.phase_model)
        sigma.ravel()[idx] = sv
    return sigma, amp


def estimate_state(parallel: Frame, cross: Frame, geometry: Geometry, calib: Calibration,
                   settings: Settings, stamp: Optional[float] = None) -> ScatteringState:
    """Scattering state from one parallel + cross pair (METHOD.md section 3)."""
    sigma_map, amp = per_pixel_sigma(parallel, cross, geometry, settings)
    ok = np.isfinite(sigma_map)
    n = sigma_map.size
    sigma = float(np.median(sigma_map[ok])) if np.any(ok) else float("nan")
    unsat = ~parallel.saturated & ~cross.saturated
    energy = float(np.mean(amp[unsat])) if np.any(unsat) else float("nan")
    return ScatteringState(sigma=sigma, sigma_i=calib.alpha * sigma, alpha=calib.alpha,
                           k0=calib.k0, valid_fraction=float(np.count_nonzero(ok)) / n,
                           backscatter_energy=energy, fmod_hz=geometry.fmod_hz,
                           phase_model=settings.phase_model, stamp=stamp, sigma_map=sigma_map)


@dataclass
class DescatterResult:
    """Per-pixel outputs of one descattered frame (all (H, W)).

    ``depth`` float32 [m] along the optical axis, NaN invalid; ``amplitude`` |z_T| [DN];
    ``confidence`` float32 in [0, 1] (None when not asked for); ``backscatter_amplitude`` A [DN] and
    ``backscatter_phase`` psi [rad] of the removed unpolarized backscatter; ``flags`` uint8
    (module constants); ``phase`` unwrapped target path phase [rad]; ``offset`` s_x [DN].
    """

    depth: np.ndarray
    amplitude: np.ndarray
    confidence: np.ndarray
    backscatter_amplitude: np.ndarray
    backscatter_phase: np.ndarray
    flags: np.ndarray
    phase: np.ndarray
    offset: np.ndarray


def _bilinear(grid, ys, xs, H: int, W: int) -> np.ndarray:
    """Bilinear interpolation of ``grid`` (len(ys), len(xs)), sampled at integer pixel rows
    ``ys`` and columns ``xs`` (increasing, first 0, last H-1 / W-1), to every pixel (H, W)."""
    def weights(knots, n):
        i = np.clip(np.searchsorted(knots, np.arange(n), side="right") - 1, 0, len(knots) - 2)
        f = (np.arange(n) - knots[i]) / (knots[i + 1] - knots[i])
        return i, f
    grid = np.asarray(grid, np.float64)
    if len(xs) == 1 or len(ys) == 1:
        return np.broadcast_to(grid.mean(), (H, W)).copy()
    ix, fx = weights(xs, W)
    rows = grid[:, ix] * (1.0 - fx) + grid[:, ix + 1] * fx          # (len(ys), W)
    iy, fy = weights(ys, H)
    return rows[iy] * (1.0 - fy)[:, None] + rows[iy + 1] * fy[:, None]


class Descatterer:
    """Removes unpolarized backscatter from cross frames with a cached scattering state.

    ``set_state`` precomputes, per pixel, ``exp(1j*psi)`` (as cos, sin), ``R`` and ``R^2 - 1``
    from the state's sigma and the geometry's phi0 and phi_end (on a coarse pixel grid,
    interpolated: psi and R are smooth across the image). ``descatter`` then costs a
    few milliseconds per VGA frame: float32 throughout, no complex temporaries, no Python
    scalars that would promote arrays to float64.
    """

    _STEP = 16

    def __init__(self, geometry: Geometry, calib: Calibration, settings: Settings):
        self.geometry = geometry
        self.calib = calib
        self.settings = settings
        self.state: Optional[ScatteringState] = None
        g = geometry
        self._k0 = np.float32(calib.k0)
        self._min_amp2 = np.float32(settings.min_amplitude_dn ** 2)
        # unwrapping into [phi_min, phi_min + 2*pi) after cv2.phase's [0, 2*pi)
        self._phi_min = g.phi_min.astype(np.float32)
        self._phi_min_mod = np.mod(g.phi_min, 2 * np.pi).astype(np.float32)
        # depth = vz * (L^2 - b2) / (2 (L - vb)),  L = phase * mpr
        self._mpr = np.float32(g.mpr)
        self._half_vz = (0.5 * g.vz).astype(np.float32)
        # confidence: amp^2 / (amp^2 + kvar * var),  var = gain*s + read^2
        sd_scale = 0.5 * g.mpr / settings.confidence_tolerance_m
        self._gain_k = np.float32(settings.gain_dn_per_e * 0.5 * sd_scale ** 2)
        self._read2_k = np.float32(settings.read_noise_dn ** 2 * 0.5 * sd_scale ** 2)
        self._smooth = int(settings.backscatter_smoothing_px)
        self._bufs = {}
        self.set_state(None)

    def set_state(self, state: Optional[ScatteringState]) -> None:
        self.state = state
        g = self.geometry
        if state is None or not state.valid:
            self._ur = self._ui = self._R = self._p = None
            self._psi = np.full(g.shape, np.nan, np.float32)
            return
        psi, R = self._psi_R(state)
        self._psi = psi.astype(np.float32)
        self._ur = np.cos(psi).astype(np.float32)
        self._ui = np.sin(psi).astype(np.float32)
        self._R = R.astype(np.float32)
        self._p = (R * R - 1.0).astype(np.float32)
        self._k0 = np.float32(state.k0)

    def _psi_R(self, state: ScatteringState):
        """psi, R per pixel, evaluated on every ``_STEP``-th pixel and interpolated bilinearly
        (separably: rows of the grid first, then columns, a few ms at VGA).

        Both depend on the pixel only through phi0 (and phi_end), smooth functions of the ray;
        the closed forms cost ~1 us per pixel (complex E1), the interpolation ~50 ns.
        """
        g = self.geometry
        H, W = g.shape
        ys = np.unique(np.r_[0:H:self._STEP, H - 1])
        xs = np.unique(np.r_[0:W:self._STEP, W - 1])
        sub = np.ix_(ys, xs)
        p_end = None if g.phi_end is None else g.phi_end[sub]
        psi_s, R_s = scattering.unpolarized_backscatter(
            state.sigma, state.alpha, g.phi0[sub], self.settings.phase_model,
            self.settings.dop_origin, p_end)
        # psi relative to phi0 is the smooth part; phi0 itself is known per pixel
        rel = psi_s - g.phi0[sub]
        return g.phi0 + _bilinear(rel, ys, xs, H, W), _bilinear(R_s, ys, xs, H, W)

    def _smooth_amplitude(self, A, usable):
        """A averaged over blocks of (2k+1)^2 pixels (only the pixels with a root count) and
        interpolated back bilinearly: a low-pass of A, which is smooth across the image, at
        a fraction of a box filter's cost."""
        import cv2
        H, W = A.shape
        n = 2 * self._smooth + 1
        small = (max(1, -(-W // n)), max(1, -(-H // n)))
        w = np.multiply(usable.view(np.uint8), np.float32(1), out=self._buf("sw"))
        num = cv2.resize(np.multiply(A, w, out=self._buf("sn")), small,
                         interpolation=cv2.INTER_AREA)
        den = cv2.resize(w, small, interpolation=cv2.INTER_AREA)
        low = np.zeros_like(num)
        np.divide(num, den, out=low, where=den > np.float32(1e-3))
        return cv2.resize(low, (W, H), interpolation=cv2.INTER_LINEAR)

    @property
    def active(self) -> bool:
        return self._ur is not None

    #: use the fused kernels (politof_node.kernels) when numba is there; False: the numpy
    #: expressions of :meth:`descatter`, the reference the kernels are tested against
    fused: bool = True

    def _depth_flags(self, L, cross: Frame, m2, flags):
        """(depth [m] new array, invalid mask) from the path ``L`` by the fused kernel;
        ``flags`` gains PHASE_RANGE, SATURATED and LOW_AMPLITUDE in place."""
        g = self.geometry
        depth = np.empty(g.shape, np.float32)
        invalid = self._buf("inv", bool)
        kernels.depth_and_flags(L, g.vb, np.float32(g.b2), self._half_vz,
                                np.float32(g.min_depth_m), np.float32(g.max_depth_m),
                                cross.saturated, m2, self._min_amp2, np.uint8(INVALID),
                                flags, depth, invalid)
        return depth, invalid

    def _finish(self, cross: Frame, A, zr, zi, m2, flags, confidence: bool) -> DescatterResult:
        """The fused tail of :meth:`descatter`: target phasor -> phase -> path -> depth,
        flags and confidence (the numpy branch's operations, kernels.py)."""
        import cv2
        g = self.geometry
        B = self._buf
        amp, phase = cv2.cartToPolar(zr, zi)             # |z_T|, angle in [0, 2 pi)
        L = B("L")
        kernels.unwrap_to_path(phase, self._phi_min_mod, self._phi_min,
                               np.float32(2 * np.pi), self._mpr, L)
        L = apply_wiggle(L, self.calib)                  # no-op without a wiggling table
        depth, invalid = self._depth_flags(L, cross, m2, flags)
        conf = None
        if confidence:
            conf = np.empty(g.shape, np.float32)
            kernels.confidence(amp, cross.s, self._gain_k, self._read2_k, invalid, conf)
        return DescatterResult(depth=depth, amplitude=amp, confidence=conf,
                               backscatter_amplitude=A, backscatter_phase=self._psi,
                               flags=flags, phase=phase, offset=cross.s)

    def _buf(self, name: str, dtype=np.float32) -> np.ndarray:
        """A scratch array reused across frames: fresh VGA temporaries cost page faults."""
        b = self._bufs.get(name)
        if b is None:
            b = self._bufs[name] = np.empty(self.geometry.shape, dtype)
        return b

    def descatter(self, cross: Frame, remove: bool = True,
                  confidence: bool = True) -> DescatterResult:
        """Descatter one cross frame (``remove=False``: plain cross-polarized ToF).

        ``confidence=False`` skips the confidence image (``None`` in the result) for callers
        that publish no confidence (no work for outputs nobody subscribes to).

        Float32 throughout, scratch buffers reused across frames, masks combined
        arithmetically (bool views as uint8, shifts) rather than by boolean indexing, which
        costs milliseconds per VGA frame on scattered masks. The returned arrays are new.
        """
        import cv2
        g = self.geometry
        B = self._buf
        mr, mi, s = cross.re, cross.im, cross.s
        t0 = B("t0")
        fused = kernels.ENABLED and self.fused
        if fused and remove and self.active:
            # the same arithmetic as the numpy branch below, one pass per step (kernels.py)
            m2 = B("m2")
            A = np.empty(g.shape, np.float32)
            nob, ok = B("nob", bool), B("ok", bool)
            kernels.amplitude_root(mr, mi, s, self._ur, self._ui, self._R, self._p,
                                   self._k0, m2, A, nob, ok)
            if self._smooth:
                ok &= ~cross.saturated
                A = self._smooth_amplitude(A, ok)
            zr, zi = B("zr"), B("zi")
            kernels.subtract_backscatter(mr, mi, A, self._ur, self._ui, zr, zi)
            flags = nob.view(np.uint8) << 3              # NO_BACKSCATTER
            return self._finish(cross, A, zr, zi, m2, flags, confidence)
        m2 = np.multiply(mr, mr, out=B("m2"))
        m2 += np.multiply(mi, mi, out=t0)
        if fused:
            A = np.zeros(g.shape, np.float32)
            flags = np.full(g.shape, NO_SIGMA if remove else 0, np.uint8)
            return self._finish(cross, A, mr, mi, m2, flags, confidence)
        if remove and self.active:
            ur, ui, R = self._ur, self._ui, self._R
            c = np.multiply(s, self._k0, out=B("c"))
            q = np.multiply(mr, ur, out=B("q"))
            q += np.multiply(mi, ui, out=t0)
            q -= np.multiply(c, R, out=t0)               # q = Re(m conj(u)) - c R
            r = np.multiply(c, c, out=B("r"))
            r -= m2                                      # r = c^2 - |m|^2
            disc = np.multiply(q, q, out=B("disc"))
            disc -= np.multiply(self._p, r, out=t0)
            np.maximum(disc, np.float32(0), out=disc)
            den = np.sqrt(disc, out=B("den"))
            den -= q
            nob = np.less(r, np.float32(0), out=B("nob", bool))
            ok = np.greater(den, np.float32(0), out=B("ok", bool))
            ok &= ~nob
            A = np.zeros(g.shape, np.float32)
            np.divide(r, den, out=A, where=ok)
            if self._smooth:
                ok &= ~cross.saturated
                A = self._smooth_amplitude(A, ok)
            zr = mr - np.multiply(A, ur, out=t0)
            zi = mi - np.multiply(A, ui, out=t0)
            flags = nob.view(np.uint8) << 3              # NO_BACKSCATTER
        else:
            A = np.zeros(g.shape, np.float32)
            zr, zi = mr.copy(), mi.copy()
            flags = np.full(g.shape, NO_SIGMA if remove else 0, np.uint8)
        amp, phase = cv2.cartToPolar(zr, zi)             # |z_T|, angle in [0, 2 pi)
        phase -= self._phi_min_mod
        neg = np.less(phase, np.float32(0), out=B("neg", bool))
        phase += np.multiply(neg.view(np.uint8), np.float32(2 * np.pi), out=t0)
        phase += self._phi_min                           # [phi_min, phi_min + 2 pi)
        L = np.multiply(phase, self._mpr, out=B("L"))
        L = apply_wiggle(L, self.calib)                  # no-op without a wiggling table
        den = np.subtract(L, g.vb, out=B("den"))
        depth = L * L
        depth -= np.float32(g.b2)
        depth *= self._half_vz
        with np.errstate(divide="ignore", invalid="ignore"):
            depth /= den                                 # vz (L^2 - |b|^2) / (2 (L - v.b))
        # PHASE_RANGE: outside [min, max] (NaN compares false, so it lands here too)
        inside = np.greater_equal(depth, np.float32(g.min_depth_m), out=B("ok", bool))
        inside &= np.less_equal(depth, np.float32(g.max_depth_m), out=B("neg", bool))
        flags |= (~inside).view(np.uint8) << 4
        flags |= cross.saturated.view(np.uint8)          # SATURATED
        flags |= np.less(m2, self._min_amp2, out=B("lo", bool)).view(np.uint8) << 1
        invalid = np.not_equal(flags & INVALID, 0, out=B("inv", bool))
        np.copyto(depth, np.float32(np.nan), where=invalid)
        if not confidence:
            return DescatterResult(depth=depth, amplitude=amp, confidence=None,
                                   backscatter_amplitude=A, backscatter_phase=self._psi,
                                   flags=flags, phase=phase, offset=s)
        # confidence 1 / (1 + (sd_depth / tol)^2) = a^2 / (a^2 + k (gain s + read^2))
        a2 = np.multiply(amp, amp, out=B("a2"))
        var = np.maximum(s, np.float32(0), out=B("var"))
        var *= self._gain_k
        var += self._read2_k
        var += a2
        conf = np.divide(a2, var)
        np.copyto(conf, np.float32(0), where=invalid)
        return DescatterResult(depth=depth, amplitude=amp, confidence=conf,
                               backscatter_amplitude=A, backscatter_phase=self._psi, flags=flags,
                               phase=phase, offset=s)
