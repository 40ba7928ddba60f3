"""Depth beyond one phase cycle: descattering at every frequency of a set, then unwrapping
(docs/RANGE.md).

One scattering state serves every frequency: its decay rate per metre of path, alpha and
the DoP law belong to the medium (:meth:`~.state.ScatteringState.at_frequency` re-expresses
it per radian of each frequency's path phase, with that frequency's k0 from the
calibration). :class:`MultiFrequencyDescatterer` holds one :class:`~.descatter.Descatterer`
per frequency (so whatever that descatterer removes, backscatter and any later step, is
removed at each frequency), then unwraps the descattered target phases, each with its own
frequency's path corrections (the wiggling table of ``Calibration.at_frequency``), with
their noise (:mod:`.unwrap`):

1. each frequency's cross frame is descattered with the state at that frequency, its
   integrals running to the calibration's ``fog_end`` (None: to infinity, an open scene);
2. the target phases are unwrapped over the set: path, unwrap confidence, ambiguity;
3. with ``truncate`` (default: when ``fog_end`` is None), every frequency is descattered
   once more with its integrals ending at the unwrapped surface (light scattered beyond a
   surface never returns: eq. (16)'s psi and R for integrals on [phi0, phi_T], looked up in
   a table over (phi0, phi_end) built once per state), and unwrapped again; skipped when the
   first unwrapping gave no pixel a path (the pass would give the same bits).

Each frequency's backscatter removal is two separable steps (:class:`_EndingDescatterer`):
the model, ``backscatter(phi_end) -> Backscatter`` (per pixel), and the removal,
``remove(frame, backscatter)``; a backscatter model of its own replaces the first.

Noise of a descattered phase: ``sd = sqrt(var_c + (eta*A)^2) / |z_T|`` [rad] with ``var_c``
the phasor component variance of the cross frame's tap noise (``sigma.component_variance``)
and ``eta*A`` a share ``eta`` (``Settings.unwrap_backscatter_error``) of the removed
backscatter amplitude A: what the model leaves of the backscatter is counted as noise, so a
pixel whose phases it dominates is found ambiguous instead of unwrapped to the backscatter's
path.

With the calibration's near-field constants in an open scene (``nearfield`` set, ``fog_end``
None; docs/RANGE.md "The near field") each frequency's psi and R come from the near-field
model (:class:`_NearFieldDescatterer`, :mod:`.nearfield`), eq. (16) takes the tap noise out
of |m|^2 and the set's mean offset (:meth:`MultiFrequencyDescatterer.common_offset`), eta is
``nearfield_backscatter_error``, and a pixel needs its target detected above the noise of the
removal in both passes (:meth:`MultiFrequencyDescatterer.detection_chi2`); a state refused
by the model check (fog present, sigma NaN) gives no depth at all.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Dict, List, Optional

import cv2
import numpy as np

from ..config import Calibration, Settings
from ..geometry import Geometry, range_from_path_m
from ..phasor import Frame
from . import kernels
from .descatter import DescatterResult, Descatterer, Removal
from .flags import INVALID, LOW_AMPLITUDE, NO_MODEL, PHASE_RANGE
from .model import unpolarized_backscatter
from .nearfield import NearFieldParams, NearFieldTable
from .sigma import component_variance, offset_variance
from .state import ScatteringState
from .unwrap import UnwrapResult, unambiguous_path_m, unwrap, unwrap_descattered

#: flag of a pixel whose unwrapping was ambiguous (uses the bit of PHASE_RANGE: its depth is
#: not known within the range; ``MultiFrequencyResult.ambiguous`` tells the two apart)
AMBIGUOUS = PHASE_RANGE


@dataclass
class MultiFrequencyResult:
    """Per-pixel outputs of one multi-frequency depth frame (all (H, W)).

    ``depth`` float32 [m] along the optical axis, NaN invalid; ``path`` [m] the unwrapped
    round-trip path; ``confidence`` float32 in [0, 1] (the highest frequency's descattering
    confidence times the unwrap confidence; None when not asked for); ``amplitude`` |z_T| at
    the highest frequency [DN]; ``flags`` uint8 (the frequencies' flags or'd, AMBIGUOUS where
    the unwrapping was); ``ambiguous`` bool; ``unwrap`` the :class:`~.unwrap.UnwrapResult`;
    ``per_frequency`` each frequency's :class:`~.descatter.DescatterResult` (last pass)."""

    depth: np.ndarray
    path: np.ndarray
    confidence: Optional[np.ndarray]
    amplitude: np.ndarray
    flags: np.ndarray
    ambiguous: np.ndarray
    unwrap: UnwrapResult
    per_frequency: Dict[float, DescatterResult]

    @property
    def ambiguous_fraction(self) -> float:
        """Share of pixels whose unwrapping was ambiguous."""
        return float(np.count_nonzero(self.ambiguous)) / self.ambiguous.size


@functools.lru_cache(maxsize=1)
def _lookup_matches_cv2() -> bool:
    """Whether :func:`~.kernels.remap_linear` gives cv2.remap's bits here (its bilinear
    arithmetic is OpenCV 5's with FMA, which cv2 dispatches to on CPUs that have it): a probe
    table read at random and edge coordinates. Otherwise the table is read by cv2.remap."""
    if not kernels.ENABLED:
        return False
    rng = np.random.default_rng(0)
    img = rng.uniform(-1, 2, (9, 256, 3)).astype(np.float32)
    x = rng.uniform(0, 255, (64, 64)).astype(np.float32)
    y = rng.uniform(0, 8, (64, 64)).astype(np.float32)
    x[0], y[1], x[2, :8], y[3, :8] = 255, 8, 0, 0
    ref = cv2.remap(img, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    got = np.empty_like(ref)
    kernels.remap_linear(img, x, y, got)
    return bool(np.array_equal(ref, got))


@dataclass
class Backscatter:
    """The unpolarized backscatter of one frequency per pixel, as the amplitude root of
    eq. (16) takes it (all (H, W) float32): ``ur``, ``ui`` cos and sin of its phase, ``R``
    its amplitude over the polarized backscatter's, ``p`` = R^2 - 1, ``psi`` its phase [rad]
    (None where not needed: only the highest frequency's is published)."""

    ur: np.ndarray
    ui: np.ndarray
    R: np.ndarray
    p: np.ndarray
    psi: Optional[np.ndarray]


#: false-alarm probability of the near-field detection test (:meth:`MultiFrequencyDescatterer.
#: detection_chi2`): a pixel of pure backscatter passes it with this probability in each pass
DETECTION_FALSE_ALARM = 1e-5


@functools.lru_cache(maxsize=8)
def _chi2_isf(p: float, dof: int) -> float:
    """The point of chi2 with ``dof`` degrees of freedom exceeded with probability ``p``."""
    from scipy.stats import chi2
    return float(chi2.isf(p, dof))


class _EndingDescatterer(Descatterer):
    """A :class:`~.descatter.Descatterer` in two separable steps, so that a backscatter
    model can replace the first and keep the second:

    - :meth:`backscatter`: the model. The backscatter at every pixel (:class:`Backscatter`)
      for integrals to the geometry's end (the state's, from ``set_state``) or ending per
      pixel at a surface ``phi_end``: psi, R looked up in a table over (phi0, phi_end);
    - :meth:`remove`: the frame with that backscatter removed (the amplitude root, its
      smoothing, the subtraction) and the shared tail (phase, flags, amplitude, confidence).
    """

    def set_state(self, state: Optional[ScatteringState]) -> None:
        super().set_state(state)
        self._tab = self._build_table(state) if self.active else None

    def _build_table(self, state: ScatteringState):
        """cos, sin of (psi - phi0) and R on a grid (rows phi0, columns phi_end) for
        cv2.remap, and the row coordinate of every pixel's phi0."""
        g = self.geometry
        p0min, p0max = float(g.phi0.min()), float(g.phi0.max())
        n0 = 9 if p0max - p0min > 1e-6 else 2
        p0 = np.linspace(p0min, max(p0max, p0min + 1e-6), n0)
        # ends from just past the fog start to the farthest path the frequency's
        # unwrapping can give (beyond it the integrals are those to infinity, held)
        pe_max = float(g.phase_from_depth(np.full(g.shape, g.max_depth_m)).max())
        ne = 256
        # log-spaced ends: psi and R change fastest just past phi0
        pe = p0min + np.geomspace(1e-3, max(pe_max - p0min, 2e-3), ne)
        P0, PE = np.meshgrid(p0, pe, indexing="ij")
        PE = np.maximum(PE, P0 + 1e-3)
        psi, R = unpolarized_backscatter(state.sigma, state.alpha, P0,
                                         self.settings.phase_model, self.settings.dop_origin,
                                         PE)
        rel = psi - P0
        img = np.ascontiguousarray(np.stack([np.cos(rel), np.sin(rel), R], axis=-1),
                                   dtype=np.float32)
        y = ((g.phi0 - p0[0]) / (p0[1] - p0[0])).astype(np.float32)
        return dict(img=img, lpe0=np.float32(np.log(1e-3)),
                    inv_dl=np.float32((ne - 1) / (np.log(pe[-1] - p0min) - np.log(1e-3))),
                    p0min=np.float32(p0min), ne=ne, y=y)

    def backscatter(self, phi_end=None, phase: bool = True) -> Backscatter:
        """The backscatter at every pixel: the state's (integrals to the geometry's end) when
        ``phi_end`` is None, else with the integrals ending at ``phi_end`` (H, W) [rad] (NaN
        pixels: the state's, the same bits). ``phase`` False leaves ``psi`` None (an
        arctangent per pixel that only the published frequency needs)."""
        if phi_end is None or not self.active:
            return Backscatter(self._ur, self._ui, self._R, self._p, self._psi)
        t = self._tab
        g = self.geometry
        pe = np.asarray(phi_end, np.float32)
        if self._fused:
            far, x = np.empty(g.shape, np.bool_), np.empty(g.shape, np.float32)
            kernels.ending_distance(pe, t["p0min"], np.float32(1e-3), far, x)
        else:
            far = np.isnan(pe)
            x = np.subtract(pe, t["p0min"])
            np.maximum(x, np.float32(1e-3), out=x)
        np.log(x, out=x)
        psi = None
        if self._fused and _lookup_matches_cv2():
            ur, ui, R, p = (np.empty(g.shape, np.float32) for _ in range(4))
            cr, sr = (np.empty(g.shape, np.float32) for _ in range(2)) if phase else (ur, ui)
            kernels.ending_lookup(x, far, t["y"], t["img"], t["lpe0"], t["inv_dl"],
                                  g.cos_phi0, g.sin_phi0, self._ur, self._ui, self._R,
                                  self._p, ur, ui, R, p, phase, cr, sr)
        else:
            x -= t["lpe0"]
            x *= t["inv_dl"]
            np.clip(x, 0, t["ne"] - 1, out=x)
            x[far] = 0
            out = cv2.remap(t["img"], x, t["y"], cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
            cr, sr, R = cv2.split(out)
            if self._fused:
                ur, ui, p = (np.empty(g.shape, np.float32) for _ in range(3))
                kernels.ending_backscatter(out, g.cos_phi0, g.sin_phi0, far, self._ur,
                                           self._ui, self._R, self._p, ur, ui, R, p)
            else:
                ur = cr * g.cos_phi0 - sr * g.sin_phi0
                ui = cr * g.sin_phi0 + sr * g.cos_phi0
                p = R * R - np.float32(1)
                for new, old in ((ur, self._ur), (ui, self._ui), (R, self._R), (p, self._p)):
                    np.copyto(new, old, where=far)
        if phase:
            psi = g.phi0.astype(np.float32) + np.arctan2(sr, cr)
            np.copyto(psi, self._psi, where=far)
        return Backscatter(ur, ui, R, p, psi)

    def remove(self, cross: Frame, bs: Backscatter, confidence: bool = True
               ) -> DescatterResult:
        """``cross`` descattered with the backscatter ``bs`` (:meth:`backscatter`) instead of
        the state's: the amplitude root, smoothing and subtraction of
        :meth:`~.descatter.Descatterer.descatter`, then its tail."""
        if not self.active:
            return self.descatter(cross, confidence=confidence)
        keep = self._ur, self._ui, self._R, self._p, self._psi
        try:
            self._ur, self._ui, self._R, self._p = bs.ur, bs.ui, bs.R, bs.p
            self._psi = bs.psi if bs.psi is not None else keep[4]
            return self.descatter(cross, confidence=confidence)
        finally:
            self._ur, self._ui, self._R, self._p, self._psi = keep

    def descatter_ending(self, cross: Frame, phi_end, confidence: bool = True,
                         phase: bool = True) -> DescatterResult:
        """Descatter ``cross`` with the integrals ending at ``phi_end`` (H, W) [rad] (NaN:
        the geometry's end, as :meth:`descatter`): :meth:`remove` of :meth:`backscatter`."""
        if not self.active:
            return self.descatter(cross, confidence=confidence)
        return self.remove(cross, self.backscatter(phi_end, phase=phase), confidence)


class _NearFieldDescatterer(Descatterer):
    """A :class:`~.descatter.Descatterer` whose backscatter phase psi and ratio R come from
    the near-field model of an open scene (:mod:`.nearfield`: the calibration's source
    offset, emission profile and phase function, integrals ending per pixel at a surface)
    instead of the closed forms; eq. (16) and the tail are the base class's."""

    def __init__(self, geometry: Geometry, calib: Calibration, settings: Settings):
        self.params = NearFieldParams.from_calibration(calib, geometry.b)
        self.table: Optional[NearFieldTable] = None
        super().__init__(geometry, calib, settings)

    def set_state(self, state: Optional[ScatteringState]) -> None:
        self.table = None
        if state is None or not state.valid:
            super().set_state(None)
            self.state = state
            return
        self.state = state
        sigma_t = state.alpha * state.sigma_per_m          # sigma per metre = sigma_t / alpha
        kappa = sigma_t * (1.0 - state.alpha) / state.alpha
        self.table = NearFieldTable(self.geometry.rays, self.params, sigma_t, kappa,
                                    self.geometry.fmod_hz)
        self._set(*self.table.lookup(None))
        self.last_R = self._R
        self._k0 = np.float32(state.k0)

    def _remove(self, cross: Frame) -> Removal:
        """The amplitude root of eq. (16) with the tap noise taken out of |m|^2 (numpy; the
        base class's root otherwise, smoothing included).

        ``c = |z_T| + A R`` with ``|z_T|`` the magnitude of a noisy phasor: where the target
        is weak (every pixel in smoke) ``|m - A u|`` is at least the noise's Rayleigh mean,
        and the root takes it from ``A R``: A comes out low by ``sd / sqrt(R^2 - 1)``, 2-5
        DN at 80-50 MHz in 4 m visibility, a residual along the backscatter's phase at
        every frequency, which unwraps to a phantom near the camera. Squared, eq. (16) is
        ``(c - A R)^2 = |m - A u|^2``; with ``|m - A u|^2 - 2 var_c`` (var_c the phasor
        component variance of the cross frame's tap noise) on the right, an unbiased
        estimate of ``|z_T|^2``, it is the same quadratic with ``r = c^2 - |m|^2 + 2
        var_c``."""
        mr, mi, s = cross.re, cross.im, cross.s
        ur, ui, R = self._ur, self._ui, self._R
        m2 = self._m2(cross)
        var2 = np.float32(2) * component_variance(s, self.settings)
        c = s * self._k0
        q = mr * ur + mi * ui - c * R                    # Re(m conj(u)) - c R
        r = c * c - (m2 - var2)                          # c^2 - (|m|^2 - 2 var_c)
        disc = np.maximum(q * q - self._p * r, np.float32(0))
        den = np.sqrt(disc) - q
        nob = r < 0
        ok = (den > 0) & ~nob
        A = np.zeros(self.geometry.shape, np.float32)
        np.divide(r, den, out=A, where=ok)
        if self._smooth:
            ok &= ~cross.saturated
            A = self._smooth_amplitude(A, ok)
        zr = mr - A * ur
        zi = mi - A * ui
        return Removal(A=A, zr=zr, zi=zi, m2=m2, flags=nob.view(np.uint8) << 3,  # NO_BACKSCATTER
                       psi=self._psi, state=self.state)

    def _set(self, ur, ui, R, psi):
        self._ur, self._ui, self._R, self._psi = ur, ui, R, psi
        self._p = R * R - np.float32(1)

    def descatter_ending(self, cross: Frame, phi_end, confidence: bool = True,
                         phase: bool = True) -> DescatterResult:
        """Descatter ``cross`` with the integrals ending at ``phi_end`` (H, W) [rad of this
        frequency's path phase] (NaN: no surface, the integrals run on). ``phase`` is
        accepted for the closed forms' signature and ignored: the detection test needs
        every frequency's backscatter phase."""
        if not self.active:
            return self.descatter(cross, confidence=confidence)
        g = self.geometry
        L = np.asarray(phi_end, np.float64) * g.mpr
        r_end = range_from_path_m(L, g.vb.astype(np.float64), g.b2)
        keep = self._ur, self._ui, self._R, self._p, self._psi
        try:
            self._set(*self.table.lookup(r_end))
            self.last_R = self._R
            return self.descatter(cross, confidence=confidence)
        finally:
            self._ur, self._ui, self._R, self._p, self._psi = keep


class MultiFrequencyDescatterer:
    """Descattering per frequency and unwrapping over the set (module docstring).

    ``geometries``: frequency [Hz] -> :class:`~.geometry.Geometry` of the same camera at that
    frequency (>= 2 frequencies); the settings' ``max_depth_m`` bounds the unwrapping (and
    the set's unambiguous range does); ``truncate``: the second pass with integrals ending
    at the surface (None: when the calibration has no ``fog_end``).
    """

    #: the fused unwrapping (:func:`~.unwrap.unwrap_descattered`) when numba is there; False:
    #: :meth:`phase_sd` and :func:`~.unwrap.unwrap`, the reference it is tested against
    fused: bool = True

    def __init__(self, geometries: Dict[float, Geometry], calib: Calibration,
                 settings: Settings, truncate: Optional[bool] = None):
        if len(geometries) < 2:
            raise ValueError(f"multi-frequency descattering needs >= 2 frequencies, got "
                             f"{sorted(geometries)}")
        self.freqs: List[float] = sorted((float(f) for f in geometries), reverse=True)
        self.geometries = {f: geometries[f] for f in self.freqs}
        self.calib = calib
        self.settings = settings
        self.truncate = calib.fog_end is None if truncate is None else bool(truncate)
        self.ref = self.freqs[0]
        g = self.geometries[self.ref]
        self.max_path_m = min(
            float(np.max(g.phase_from_depth(np.full(g.shape, settings.max_depth_m)))) * g.mpr,
            unambiguous_path_m(self.freqs))
        #: the near-field model (calibration ``nearfield``) in an open scene (``fog_end``
        #: null); else the closed forms with a table over (phi0, phi_end)
        self.nearfield = calib.nearfield is not None and calib.fog_end is None
        kind = _NearFieldDescatterer if self.nearfield else _EndingDescatterer
        #: the share of A counted as phase noise (module docstring)
        self.eta = (settings.nearfield_backscatter_error if self.nearfield
                    else settings.unwrap_backscatter_error)
        self.descatterers = {f: kind(self.geometries[f], calib.at_frequency(f), settings)
                             for f in self.freqs}
        self.state: Optional[ScatteringState] = None

    def set_state(self, state: Optional[ScatteringState]) -> None:
        """Arm every frequency's descatterer with ``state`` (estimated at any frequency)."""
        self.state = state
        for f, d in self.descatterers.items():
            d.set_state(None if state is None
                        else state.at_frequency(f, k0=self._k0_at(state, f)))

    def _k0_at(self, state: ScatteringState, f: float) -> float:
        """k0 at ``f``: the calibration's there, scaled as the state's k0 is to the
        calibration's at the state's own frequency (the robust estimator's k0 in fog)."""
        own = self.calib.at_frequency(state.fmod_hz).k0
        return self.calib.at_frequency(f).k0 * (state.k0 / own)

    def phase_sd(self, res: DescatterResult, cross: Frame):
        """Standard deviation [rad] of a descattered target phase (module docstring)."""
        eta = np.float32(self.eta)
        var = component_variance(cross.s, self.settings)
        var = var + np.square(eta * res.backscatter_amplitude)
        with np.errstate(divide="ignore", invalid="ignore"):
            sd = np.sqrt(var) / res.amplitude
        bad = (res.flags & INVALID) != 0
        return np.where(bad, np.float32(np.inf), sd).astype(np.float32)

    def target_phase(self, f: float, res: DescatterResult):
        """The descattered target phase [rad] at ``f`` with that frequency's path
        corrections (its calibration's wiggling table, ``Calibration.at_frequency``) applied,
        as the single-frequency tail applies them to the path."""
        d = self.descatterers[f]
        if not d.corrections:
            return res.phase
        mpr = np.float32(d.geometry.mpr)
        L = res.phase * mpr
        for correct in d.corrections:
            L = correct(L, res.phase, d.state)
        return L / mpr

    def _nothing(self, crosses: Dict[float, Frame], confidence: bool) -> MultiFrequencyResult:
        """No depth anywhere (flag NO_MODEL and LOW_AMPLITUDE): there is fog, but the
        near-field model does not explain it (``estimate_state_nearfield``), so what the
        cross frames hold is backscatter as far as anyone can tell."""
        res = {f: self.descatterers[f].descatter(crosses[f], remove=False,
                                                 confidence=confidence and f == self.ref)
               for f in self.freqs}
        uw = self._unwrap(res, crosses)
        out = self._result(res, uw, confidence)
        out.flags |= np.uint8(NO_MODEL | LOW_AMPLITUDE)
        out.depth[:] = np.nan
        if out.confidence is not None:
            out.confidence[:] = 0
        return out

    def common_offset(self, crosses: Dict[float, Frame]) -> Dict[float, Frame]:
        """The cross frames with their offsets replaced by the mean offset of the set.

        The offset is the light's (target, backscatter, ambient removed), the same at every
        modulation frequency (the source's mean power does not depend on it); the mean of F
        frames has 1/F of one frame's noise. Eq. (16) divides the offset's noise by
        ``R - cos(psi - phi_T)``, 0.1-0.3 in smoke (R near 1: the backscatter is
        concentrated near the camera), so the offset's noise dominates A's there."""
        s = np.mean(np.stack([crosses[f].s for f in self.freqs]), axis=0, dtype=np.float32)
        return {f: Frame(re=c.re, im=c.im, s=s, saturated=c.saturated)
                for f, c in crosses.items()}

    def _unwrap(self, results: Dict[float, DescatterResult], crosses: Dict[float, Frame],
                confidence: bool = True) -> UnwrapResult:
        """The unwrapping of the descattered frames (``confidence`` False: the result's
        confidence may be None)."""
        st = self.settings
        phase = [self.target_phase(f, results[f]) for f in self.freqs]
        if self.fused and kernels.ENABLED:
            r = [results[f] for f in self.freqs]
            return unwrap_descattered(
                phase, [x.amplitude for x in r], [crosses[f].s for f in self.freqs],
                [x.backscatter_amplitude for x in r], [x.flags for x in r], INVALID,
                self.freqs, self.max_path_m, st.gain_dn_per_e, st.read_noise_dn,
                self.eta, 0.0, st.unwrap_min_margin, st.unwrap_max_chi2,
                confidence=confidence)
        sd = np.stack([self.phase_sd(results[f], crosses[f]) for f in self.freqs])
        return unwrap(np.stack(phase), sd, self.freqs, self.max_path_m, 0.0,
                      st.unwrap_min_margin, st.unwrap_max_chi2)

    def descatter(self, crosses: Dict[float, Frame], remove: bool = True,
                  confidence: bool = True) -> MultiFrequencyResult:
        """Depth from the cross frames ``crosses`` (frequency [Hz] -> Frame, one for each of
        :attr:`freqs`); ``remove=False``: no descattering (conventional multi-frequency ToF,
        the same unwrapping).

        The truncated pass (module docstring, step 3) is skipped when the first unwrapping
        gave no pixel a path: every pixel then keeps the state's backscatter, and the pass
        would give the first one's result again."""
        missing = [f for f in self.freqs if f not in crosses]
        if missing:
            raise ValueError(f"no cross frame at {', '.join(f'{f / 1e6:g} MHz' for f in missing)}")
        if remove and self.nearfield and self.state is not None and self.state.fog_present \
                and not self.state.valid:
            return self._nothing(crosses, confidence)
        if remove and self.nearfield and self.descatterers[self.ref].active:
            crosses = self.common_offset(crosses)
        res = {f: self.descatterers[f].descatter(crosses[f], remove=remove,
                                                 confidence=confidence and f == self.ref)
               for f in self.freqs}
        uw = self._unwrap(res, crosses, confidence)
        first = None
        if remove and self.nearfield and self.descatterers[self.ref].active:
            first = self.detection_chi2(res, crosses)
        if (remove and self.truncate and self.descatterers[self.ref].active
                and np.isfinite(uw.path).any()):
            res = {f: self.descatterers[f].descatter_ending(
                crosses[f], uw.path / self.geometries[f].mpr,
                confidence=confidence and f == self.ref, phase=f == self.ref)
                for f in self.freqs}
            uw = self._unwrap(res, crosses, confidence)
        out = self._result(res, uw, confidence)
        if first is not None:
            self._detect(out, crosses, first)
        return out

    def detection_chi2(self, res: Dict[float, DescatterResult], crosses: Dict[float, Frame]):
        """Per pixel, how far the descattered target phasors of the set are from zero in
        units of their noise, sum over the frequencies of

            b^2 / var_c + a^2 / (var_c + var_A + (eta A)^2)

        with ``a``, ``b`` the parts of z_T along and across the backscatter's phase psi:
        an error of A moves z_T along psi only, and a residual of the backscatter there has
        psi's phase at every frequency, so it unwraps consistently to a path near the
        camera (a phantom) and its phases alone do not tell it from a target. ``var_A =
        (2 var_c + k0^2 var_s) / (R^2 - 1)``: the spread of eq. (16)'s root where the target
        is weak (the root moves by ``sd / sqrt(R^2 - 1)`` for a phasor error ``sd`` across
        psi), ``var_s`` the offset's variance (:func:`.sigma.offset_variance` of the mean of
        the set's F frames)."""
        eta = np.float32(self.eta)
        F = len(self.freqs)
        total = np.zeros(self.geometries[self.ref].shape, np.float32)
        for f in self.freqs:
            r, c, d = res[f], crosses[f], self.descatterers[f]
            var_c = component_variance(c.s, self.settings)
            var_s = offset_variance(c.s, self.settings) / np.float32(F)
            R = d.last_R
            var_A = (2 * var_c + np.float32(d._k0) ** 2 * var_s) / np.maximum(
                R * R - 1, np.float32(1e-4))
            rel = r.phase - r.backscatter_phase
            a = r.amplitude * np.cos(rel)
            b = r.amplitude * np.sin(rel)
            total += b * b / var_c + a * a / (var_c + var_A + np.square(eta * r.backscatter_amplitude))
        return total

    def _detect(self, out: MultiFrequencyResult, crosses: Dict[float, Frame],
                first: np.ndarray) -> None:
        """Pixels whose target is not detected above the noise of the backscatter's removal
        (:meth:`detection_chi2` below the point of chi2 with 2F degrees of freedom exceeded with
        probability :data:`DETECTION_FALSE_ALARM`),
        in the last pass or in the first, get no depth, flag LOW_AMPLITUDE.

        The first pass (integrals to infinity) counts because the truncated pass has a
        phantom fixed point: a path unwrapped near the camera by noise ends the integrals
        there, the backscatter beyond it is left in z_T, and that residual lies near the
        camera at every frequency, so it unwraps to the same path and is 'detected' (20 DN
        in 4 m visibility). A real surface is already there in the first pass: its direct
        return, less the tail of backscatter beyond it that the first pass removes too."""
        chi2 = self.detection_chi2(out.per_frequency, crosses)
        thr = np.float32(_chi2_isf(DETECTION_FALSE_ALARM, 2 * len(self.freqs)))
        weak = ~((chi2 >= thr) & (first >= thr))
        out.flags |= weak.view(np.uint8) * np.uint8(LOW_AMPLITUDE)
        out.depth[weak] = np.nan
        if out.confidence is not None:
            out.confidence[weak] = 0
        out.detection_chi2 = chi2

    def _result(self, res, uw: UnwrapResult, confidence: bool) -> MultiFrequencyResult:
        g = self.geometries[self.ref]
        flags = np.zeros(g.shape, np.uint8)
        for r in res.values():
            flags |= r.flags
        flags |= uw.ambiguous.view(np.uint8) * np.uint8(AMBIGUOUS)
        depth = g.depth_from_path(uw.path).astype(np.float32)
        with np.errstate(invalid="ignore"):
            out = (depth < g.min_depth_m) | (depth > self.settings.max_depth_m)
        flags |= out.view(np.uint8) * np.uint8(PHASE_RANGE)
        depth[(flags & INVALID) != 0] = np.nan
        conf = None
        if confidence:
            conf = (res[self.ref].confidence * uw.confidence).astype(np.float32)
            conf[~np.isfinite(depth)] = 0
        return MultiFrequencyResult(depth=depth, path=uw.path, confidence=conf,
                                    amplitude=res[self.ref].amplitude, flags=flags,
                                    ambiguous=uw.ambiguous, unwrap=uw, per_frequency=res)
