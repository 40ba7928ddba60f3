"""The second of the estimator's two steps: descattering a cross-polarized frame with a
scattering state (METHOD.md sections 4-6).

One :class:`Descatterer`, in two parts:

1. the amplitude step (:meth:`Descatterer._remove`): the unpolarized backscatter phasor
   ``A*exp(1j*psi)`` of eq. (16) and the target phasor that remains; the robust estimator
   (:class:`RobustDescatterer`, docs/REALISTIC_FOG.md) overrides this step only (signed
   root, regularisation of A, truncated integrals) and the confidence it leads to;
2. the shared tail (:meth:`Descatterer._tail`), for every frame and every descatterer:
   target phase -> path -> the path corrections (:mod:`.corrections`: the wiggling table, the
   forward-scatter delay, in the order of :attr:`Descatterer.corrections`) -> depth along
   the optical axis, flags and confidence.

Per-pixel quantities that depend on the state alone (psi, R) are computed once per state, on a
grid over phi0, so the per-frame work is a handful of vectorised float32 operations. Each
per-pixel pass exists twice: the numpy expressions here (and in
:func:`politof_node.geometry.depth_from_path_m`), the reference, and the fused kernels of
:mod:`.kernels`, which give the same bits (``tests/test_kernels.py``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, List, Optional

import cv2
import numpy as np

from ..config import Calibration, Settings
from ..geometry import Geometry, depth_from_path_m
from ..phasor import Frame
from . import kernels
from .corrections import ForwardDelayCorrection, WiggleCorrection
from .flags import INVALID, NO_SIGMA
from .glow import GlowRemoval
from .model import unpolarized_backscatter
from .options import RobustSettings
from .state import ScatteringState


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


@dataclass
class Removal:
    """What the amplitude step hands to the shared tail (all (H, W) float32 unless said).

    ``A`` backscatter amplitude [DN] and ``psi`` its phase [rad]; ``zr``, ``zi`` the target
    phasor [DN]; ``m2`` |m|^2 of the cross phasor [DN^2]; ``flags`` uint8 so far; ``state``
    the state the backscatter was removed with (None: nothing removed, plain cross-polarized
    ToF); ``confidence`` the confidence rule of the amplitude step (None: the plain one);
    ``noise`` what that rule needs besides (the robust estimator's window sums of the inverse
    variance of A).
    """

    A: np.ndarray
    zr: np.ndarray
    zi: np.ndarray
    m2: np.ndarray
    flags: np.ndarray
    psi: np.ndarray
    state: Optional[ScatteringState] = None
    confidence: Optional[Callable] = None
    noise: Optional[np.ndarray] = None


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
        #: k0 of eq. (16): the state's (set_state), the one constant it is taken from
        self._k0: Optional[np.float32] = None
        self._min_amp2 = np.float32(settings.min_amplitude_dn ** 2)
        # unwrapping into [phi_min, phi_min + 2*pi) after cv2.phase's [0, 2*pi)
        self._phi_min = g.phi_min.astype(np.float32)
        self._phi_min_mod = np.mod(g.phi_min, 2 * np.pi).astype(np.float32)
        # depth = vz * (L^2 - b2) / (2 (L - vb)),  L = phase * mpr
        self._mpr = np.float32(g.mpr)
        self._half_vz = g.half_vz
        # confidence: amp^2 / (amp^2 + kvar * var),  var = gain*s + read^2
        sd_scale = 0.5 * g.mpr / settings.confidence_tolerance_m
        self._gain_k = np.float32(settings.gain_dn_per_e * 0.5 * sd_scale ** 2)
        self._read2_k = np.float32(settings.read_noise_dn ** 2 * 0.5 * sd_scale ** 2)
        self._smooth = int(settings.backscatter_smoothing_px)
        self._bufs = {}
        self._aw = None
        #: path corrections ``(L, phase, state) -> L`` [m], applied in order by the tail
        self.corrections: List[Callable] = self._corrections()
        self.set_state(None)

    def _corrections(self) -> List[Callable]:
        """The calibration's path corrections: the wiggling table when there is one."""
        return [WiggleCorrection(self.calib)] if self.calib.wiggle_path_m else []

    def set_state(self, state: Optional[ScatteringState]) -> None:
        """Arm the descatterer with ``state`` (None or not valid: plain cross ToF): psi, R per
        pixel from its sigma and alpha, and k0 from the state."""
        self.state = state
        g = self.geometry
        if state is None or not state.valid:
            self._ur = self._ui = self._R = self._p = self._k0 = None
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
        psi_s, R_s = unpolarized_backscatter(
            state.sigma, state.alpha, g.phi0[sub], self.settings.phase_model,
            self.settings.dop_origin, p_end)
        # psi relative to phi0 is the smooth part; phi0 itself is known per pixel
        rel = psi_s - g.phi0[sub]
        return g.phi0 + _bilinear(rel, ys, xs, H, W), _bilinear(R_s, ys, xs, H, W)

    def _smooth_amplitude(self, A, usable):
        """A averaged over blocks of (2k+1)^2 pixels (only the pixels with a root count) and
        interpolated back bilinearly: a low-pass of A, which is smooth across the image, at
        a fraction of a box filter's cost."""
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

    def _smooth_weighed(self, aw):
        """:meth:`_smooth_amplitude` from ``aw`` (H, W, 2): A times the weight and the
        weight (:func:`~.kernels.weigh_amplitude`)."""
        H, W = aw.shape[:2]
        n = 2 * self._smooth + 1
        small = (max(1, -(-W // n)), max(1, -(-H // n)))
        sums = cv2.resize(aw, small, interpolation=cv2.INTER_AREA)
        num, den = sums[..., 0], sums[..., 1]
        low = np.zeros(num.shape, np.float32)
        np.divide(num, den, out=low, where=den > np.float32(1e-3))
        return cv2.resize(low, (W, H), interpolation=cv2.INTER_LINEAR)

    @property
    def active(self) -> bool:
        return self._ur is not None

    #: use the fused kernels (:mod:`.kernels`) when numba is there; False: the numpy
    #: expressions, the reference the kernels are tested against
    fused: bool = True

    @property
    def _fused(self) -> bool:
        return kernels.ENABLED and self.fused

    def _buf(self, name: str, dtype=np.float32) -> np.ndarray:
        """A scratch array reused across frames: fresh VGA temporaries cost page faults."""
        b = self._bufs.get(name)
        if b is None:
            b = self._bufs[name] = np.empty(self.geometry.shape, dtype)
        return b

    def descatter(self, cross: Frame, remove: bool = True,
                  confidence: bool = True) -> DescatterResult:
        """Descatter one cross frame (``remove=False``, or without a valid state: plain
        cross-polarized ToF, the NO_SIGMA flag set in the latter case).

        ``confidence=False`` skips the confidence image (``None`` in the result) for callers
        that publish no confidence (no work for outputs nobody subscribes to).

        Float32 throughout, scratch buffers reused across frames, masks combined
        arithmetically (bool views as uint8, shifts) rather than by boolean indexing, which
        costs milliseconds per VGA frame on scattered masks. The returned arrays are new.
        """
        rem = self._remove(cross) if remove and self.active else self._keep(cross, remove)
        return self._tail(cross, rem, confidence)

    # -- the amplitude step ----------------------------------------------------------------
    def _m2(self, cross: Frame):
        """|m|^2 [DN^2] of the cross phasor into a scratch buffer."""
        B = self._buf
        m2 = np.multiply(cross.re, cross.re, out=B("m2"))
        m2 += np.multiply(cross.im, cross.im, out=B("t0"))
        return m2

    def _keep(self, cross: Frame, remove: bool) -> Removal:
        """Nothing removed: the cross phasor is the target's (NO_SIGMA when a removal was
        asked for but there is no valid state)."""
        g = self.geometry
        return Removal(A=np.zeros(g.shape, np.float32), zr=cross.re, zi=cross.im,
                       m2=self._m2(cross),
                       flags=np.full(g.shape, NO_SIGMA if remove else 0, np.uint8),
                       psi=self._psi)

    def _remove(self, cross: Frame) -> Removal:
        """The amplitude root of eq. (16) with the state's psi, R (A = 0 where there is none,
        NO_BACKSCATTER where the contrast is above k0), optionally smoothed, and the target
        phasor ``m - A u``."""
        g = self.geometry
        B = self._buf
        mr, mi, s = cross.re, cross.im, cross.s
        if self._fused:
            # the same arithmetic as the numpy branch below, one pass per step (kernels.py)
            m2 = B("m2")
            A = np.empty(g.shape, np.float32)
            nob, ok = B("nob", bool), B("ok", bool)
            kernels.amplitude_root(mr, mi, s, self._ur, self._ui, self._R, self._p,
                                   self._k0, m2, A, nob, ok)
            if self._smooth:
                # A w and w (w: a root and no saturated tap) interleaved, so that one
                # two-channel resize averages both (the bits of two one-channel ones)
                aw = self._aw
                if aw is None:
                    aw = self._aw = np.empty(g.shape + (2,), np.float32)
                kernels.weigh_amplitude(A, ok, cross.saturated, aw)
                A = self._smooth_weighed(aw)
            zr, zi = B("zr"), B("zi")
            kernels.subtract_backscatter(mr, mi, A, self._ur, self._ui, zr, zi)
        else:
            t0 = B("t0")
            m2 = self._m2(cross)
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
        return Removal(A=A, zr=zr, zi=zi, m2=m2, flags=nob.view(np.uint8) << 3,  # NO_BACKSCATTER
                       psi=self._psi, state=self.state)

    # -- the shared tail -------------------------------------------------------------------
    def _tail(self, cross: Frame, rem: Removal, confidence: bool) -> DescatterResult:
        """Target phasor -> phase -> path -> corrections -> depth, flags and confidence."""
        amp, phase = cv2.cartToPolar(rem.zr, rem.zi)     # |z_T|, angle in [0, 2 pi)
        L = self._path(phase)
        for correct in self.corrections:
            L = correct(L, phase, rem.state)
        depth, invalid = self._depth_flags(L, cross, rem.m2, rem.flags)
        conf = None
        if confidence:
            rule = rem.confidence or self._confidence
            conf = rule(amp, phase, cross, invalid, rem)
        return DescatterResult(depth=depth, amplitude=amp, confidence=conf,
                               backscatter_amplitude=rem.A, backscatter_phase=rem.psi,
                               flags=rem.flags, phase=phase, offset=cross.s)

    def _path(self, phase):
        """Brings cv2's [0, 2 pi) ``phase`` [rad] into [phi_min, phi_min + 2 pi) in place and
        returns the path ``L = phase * mpr`` [m] (a scratch buffer)."""
        B = self._buf
        L = B("L")
        if self._fused:
            kernels.unwrap_to_path(phase, self._phi_min_mod, self._phi_min,
                                   np.float32(2 * np.pi), self._mpr, L)
            return L
        return np.multiply(self._unwrap(phase), self._mpr, out=L)

    def _unwrap(self, phase):
        """Brings cv2's [0, 2 pi) ``phase`` [rad] into [phi_min, phi_min + 2 pi), in place
        (numpy)."""
        B = self._buf
        phase -= self._phi_min_mod
        neg = np.less(phase, np.float32(0), out=B("neg", bool))
        phase += np.multiply(neg.view(np.uint8), np.float32(2 * np.pi), out=B("t0"))
        phase += self._phi_min                           # [phi_min, phi_min + 2 pi)
        return phase

    def _depth_flags(self, L, cross: Frame, m2, flags):
        """(depth [m] new array, invalid mask) from the path ``L``; ``flags`` gains
        PHASE_RANGE, SATURATED and LOW_AMPLITUDE in place."""
        g = self.geometry
        B = self._buf
        invalid = B("inv", bool)
        if self._fused:
            depth = np.empty(g.shape, np.float32)
            kernels.depth_and_flags(L, g.vb, np.float32(g.b2), self._half_vz,
                                    np.float32(g.min_depth_m), np.float32(g.max_depth_m),
                                    cross.saturated, m2, self._min_amp2, np.uint8(INVALID),
                                    flags, depth, invalid)
            return depth, invalid
        depth = depth_from_path_m(L, g.vb, np.float32(g.b2), self._half_vz)
        # PHASE_RANGE: outside [min, max] (NaN compares false, so it lands here too)
        inside = np.greater_equal(depth, np.float32(g.min_depth_m), out=B("ok", bool))
        inside &= np.less_equal(depth, np.float32(g.max_depth_m), out=B("neg", bool))
        flags |= (~inside).view(np.uint8) << 4
        flags |= cross.saturated.view(np.uint8)          # SATURATED
        flags |= np.less(m2, self._min_amp2, out=B("lo", bool)).view(np.uint8) << 1
        np.not_equal(flags & INVALID, 0, out=invalid)
        np.copyto(depth, np.float32(np.nan), where=invalid)
        return depth, invalid

    def _confidence(self, amp, phase, cross: Frame, invalid, rem: Removal):
        """``1 / (1 + (sd_depth / tol)^2) = a^2 / (a^2 + k (gain s + read^2))``, 0 where
        invalid: the cross frame's shot and read noise."""
        if self._fused:
            conf = np.empty(self.geometry.shape, np.float32)
            kernels.confidence(amp, cross.s, self._gain_k, self._read2_k, invalid, conf)
            return conf
        B = self._buf
        a2 = np.multiply(amp, amp, out=B("a2"))
        var = np.maximum(cross.s, np.float32(0), out=B("var"))
        var *= self._gain_k
        var += self._read2_k
        var += a2
        conf = np.divide(a2, var)
        np.copyto(conf, np.float32(0), where=invalid)
        return conf


class RobustDescatterer(Descatterer):
    """A :class:`Descatterer` with the options of :class:`RobustSettings`.

    With a valid state every cross frame goes through: the amplitude root of eq. (16) with
    the state's psi, R (integrals to the back wall); if ``truncate_iterations`` > 0, that
    pass only supplies the target phase, and each further pass looks psi, R up for integrals
    ending there (``min(back wall, phi_T)``); the last pass regularises A; with a ``glow``
    PSF, the glow of target light is removed from the target phasor (:mod:`.glow`); then the
    shared tail with the forward-delay correction added to the path corrections, and a
    confidence with the noise of A. Intermediate passes are not regularised: they only place
    the end of the integrals, and their noise moves it by millimetres. Float32 throughout.
    The k0 of eq. (16) is the state's (:func:`~.estimate.estimate_state_robust` records
    ``k0_in_fog`` there).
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
        self._tab = None
        self._glow = (GlowRemoval(self.robust.glow, g.shape, g.phi0)
                      if self.robust.glow is not None else None)
        # confidence a^2 / (a^2 + kvar*var), var = 2*var(component) (own constants: the base
        # class's are private)
        sd_scale = 0.5 * g.mpr / settings.confidence_tolerance_m
        self._kvar_r = np.float32(0.5 * sd_scale ** 2)
        self._gain_r = np.float32(settings.gain_dn_per_e)
        self._read2_r = np.float32(settings.read_noise_dn ** 2)

    def _set_noise_constants(self):
        """var(Re m) + k0^2 var(s) = c1*s + c0 [DN^2] (component_variance, offset_variance)."""
        g_, r2, k2 = float(self.settings.gain_dn_per_e), float(self.settings.read_noise_dn) ** 2, \
            float(self._k0) ** 2
        self._c1 = np.float32(g_ * (0.5 + 0.25 * k2))
        self._c0 = np.float32(r2 * (0.5 + 1.25 * k2))

    def _corrections(self) -> List[Callable]:
        """The calibration's corrections, then the forward-scatter delay when there is one."""
        out = super()._corrections()
        if self.robust.forward_delay is not None:
            out.append(ForwardDelayCorrection(self.robust.forward_delay, self.geometry.phi0))
        return out

    # -- per state --------------------------------------------------------------------------
    def set_state(self, state: Optional[ScatteringState]) -> None:
        super().set_state(state)
        self._tab = None
        if not self.active:
            return
        self._set_noise_constants()
        if self.robust.truncate_iterations > 0:
            self._tab = self._build_table(state)

    def set_k0(self, k0: float) -> None:
        """Re-arm with the current state and another k0 of eq. (16): what ``set_state`` with
        the state's copy of that k0 gives, bit for bit (psi, R and the truncation table do
        not depend on k0, so they are kept instead of recomputed). The calibration's
        searches over ``k0_in_fog`` (:mod:`politof_node.calibration.robust_fit`) use it."""
        if not self.active:
            return
        self.state = dataclasses.replace(self.state, k0=float(k0))
        self._k0 = np.float32(self.state.k0)
        self._set_noise_constants()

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
        psi, R = unpolarized_backscatter(state.sigma, state.alpha, P0,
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
        if self._fused:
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
        if self._fused:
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
                wsum = (cv2.blur(w, (n, n)) * np.float32(0.5 * n * n) if n > 1
                        else w * np.float32(0.5))
        else:
            w = self._weights(A, ok, disc, c, R, cross.s, cross.saturated)
            A, wsum = self._guided(A, w, guide, self.robust.noise_confidence)
            np.maximum(A, np.float32(0), out=A)
        zr = mr - A * ur
        zi = mi - A * ui
        return A, zr, zi, nob, wsum

    def _remove(self, cross: Frame) -> Removal:
        """The passes of the class docstring; the last one's A and target phasor."""
        B = self._buf
        mr, mi = cross.re, cross.im
        c = np.multiply(cross.s, self._k0, out=B("c"))
        m2 = self._m2(cross)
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
        psi = self._psi if iters == 0 else np.arctan2(ui, ur).astype(np.float32)
        if self._glow is not None:
            zr, zi = self._glow.remove(zr, zi, self.robust.glow.density(self.state))
        return Removal(A=A, zr=zr, zi=zi, m2=m2, flags=nob.view(np.uint8) << 3,  # NO_BACKSCATTER
                       psi=psi, state=self.state, confidence=self._noise_confidence, noise=wsum)

    def _noise_confidence(self, amp, phase, cross: Frame, invalid, rem: Removal):
        """The confidence with, when ``noise_confidence`` is on, the noise of A across the
        target phasor: ``+ 2 var(A_reg) sin^2(psi - phi_T)``, with var(A_reg) = 1 / (sum of
        inverse variances in the window)."""
        B = self._buf
        a2 = np.multiply(amp, amp, out=B("a2"))
        var = np.maximum(cross.s, np.float32(0), out=B("var"))
        var *= self._gain_r
        var += self._read2_r
        wsum = rem.noise
        if self.robust.noise_confidence and wsum is not None:
            d = np.subtract(rem.psi, phase, out=B("d"))
            np.sin(d, out=d)
            d *= d
            np.maximum(wsum, np.float32(2e-6), out=wsum)
            d /= wsum                                    # wsum holds 1/2 of the sum: x 2
            var += d
        var *= self._kvar_r
        var += a2
        conf = np.divide(a2, var)
        np.copyto(conf, np.float32(0), where=invalid)
        return conf
