"""The first of the estimator's two steps: the scattering state from one parallel + cross pair
(METHOD.md section 3), plain (:func:`estimate_state`) or with the robust options
(:func:`estimate_state_robust`, docs/REALISTIC_FOG.md). The state records the constants it was
computed with; the descatterer (:mod:`.descatter`) takes them from it."""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from ..config import Calibration, Settings
from ..geometry import Geometry
from ..phasor import Frame
from .descatter import RobustDescatterer
from .nearfield import NearFieldParams, estimate_sigma_t
from .options import RobustSettings
from .sigma import (_stride, component_variance, fog_presence, per_pixel_sigma,
                    truncated_sigma_map, weighted_median)
from .state import RobustState, ScatteringState


def _energy(amp, parallel: Frame, cross: Frame) -> float:
    """Mean polarized backscatter amplitude |z_d| [DN] over pixels unsaturated in both."""
    unsat = ~parallel.saturated & ~cross.saturated
    return float(np.mean(amp[unsat])) if np.any(unsat) else float("nan")


def _median(sigma_map) -> float:
    ok = np.isfinite(sigma_map)
    return float(np.median(sigma_map[ok])) if np.any(ok) else float("nan")


def estimate_state(parallel: Frame, cross: Frame, geometry: Geometry, calib: Calibration,
                   settings: Settings, stamp: Optional[float] = None,
                   fog_test: bool = False) -> ScatteringState:
    """Scattering state from one parallel + cross pair (METHOD.md section 3): the median of
    the per-pixel sigma, the calibration's alpha and k0. ``fog_test``: run the fog-presence
    test (:func:`.sigma.fog_presence`, thresholds of :class:`RobustSettings`) first; without
    fog the state is not valid (descattering gives the cross depth)."""
    test = dict(fog_present=True)
    if fog_test:
        present, earl, se, n = fog_presence(parallel, cross, geometry, settings,
                                            RobustSettings())
        test = dict(fog_present=present, earliness=earl, earliness_se=se, test_pixels=n)
    sigma_map, amp = per_pixel_sigma(parallel, cross, geometry, settings)
    sigma = _median(sigma_map)
    return ScatteringState(sigma=sigma, sigma_i=calib.alpha * sigma, alpha=calib.alpha,
                           k0=calib.k0,
                           valid_fraction=float(np.count_nonzero(np.isfinite(sigma_map)))
                           / sigma_map.size,
                           backscatter_energy=_energy(amp, parallel, cross),
                           fmod_hz=geometry.fmod_hz, phase_model=settings.phase_model,
                           dop_origin=settings.dop_origin, stamp=stamp, sigma_map=sigma_map,
                           **test)


def estimate_state_robust(parallel: Frame, cross: Frame, geometry: Geometry, calib: Calibration,
                          settings: Settings, rs: RobustSettings,
                          stamp: Optional[float] = None) -> RobustState:
    """The scattering state with the robust options (fog test, weighted and truncated sigma);
    its ``k0`` is the one the robust descatterer uses (``rs.k0_in_fog``, else the
    calibration's) and ``robust`` holds the options.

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
        plain = _median(sigma_map)
        if rs.weighted_sigma and np.any(ok):
            sigma = weighted_median(sigma_map[ok], (amp * amp / (2 * var_d))[ok])
        else:
            sigma = plain
        k = _stride(g.shape) if rs.truncate_sigma else 1
        n_in = (-(-g.shape[0] // k)) * (-(-g.shape[1] // k))      # pixels that were tried
        return RobustState(sigma=sigma, sigma_i=calib.alpha * sigma, alpha=calib.alpha,
                           k0=rs.k0_for(calib),
                           valid_fraction=float(np.count_nonzero(ok)) / n_in,
                           backscatter_energy=_energy(amp, parallel, cross), fmod_hz=g.fmod_hz,
                           phase_model=settings.phase_model, dop_origin=settings.dop_origin,
                           stamp=stamp, sigma_map=sigma_map, robust=rs.as_dict(),
                           fog_present=present, earliness=earl, earliness_se=se,
                           test_pixels=n_test, sigma_unweighted=plain)

    if not rs.truncate_sigma:
        return state_from(*per_pixel_sigma(parallel, cross, g, settings))
    first = state_from(*truncated_sigma_map(parallel, cross, g, settings, None))
    if not (np.isfinite(first.sigma) and first.sigma > 0) or rs.truncate_iterations == 0:
        # without truncation in the descatterer the cross phase is the end used (a second
        # pass would need psi, R for every pixel: a set_state, ~60 ms at VGA)
        return first
    d = RobustDescatterer(g, calib, settings, rs.with_(fog_test=False, forward_delay=None,
                                                        noise_confidence=False))
    d.set_state(dataclasses.replace(first, fog_present=True))
    phase_T = d.descatter(cross, confidence=False).phase
    return state_from(*truncated_sigma_map(parallel, cross, g, settings, phase_T))


#: the near-field model must explain the polarization difference: the block estimates of
#: sigma_t spread by at most this share of their median (interquartile range), and, block by
#: block, the estimates at each other frequency of the set agree with the state's: the median
#: of the paired relative differences within this many of its standard errors (from their
#: own scatter, 0.93 IQR / sqrt(blocks)) (docs/RANGE.md)
NEARFIELD_MAX_BLOCK_SPREAD = 0.05
NEARFIELD_MAX_FREQUENCY_Z = 4.0
#: ... and paired differences below this share are accepted whatever their standard error:
#: with the right constants they reach 0.53 % (the benchmark corridor; the polarized
#: integrals of the estimate run past the walls and boards, whose truncation differs per
#: frequency), without noise the standard error is ~0; constants off enough to matter give
#: 0.6-8 % (docs/RANGE.md, the sensitivity table)
NEARFIELD_FREQUENCY_TOLERANCE = 6e-3


def estimate_state_nearfield(parallel: Frame, cross: Frame, geometry: Geometry,
                             calib: Calibration, settings: Settings,
                             stamp: Optional[float] = None, others=()) -> ScatteringState:
    """The scattering state of an open scene with the near-field model (calibration
    ``nearfield``, :mod:`.nearfield`): the fog-presence test first (without fog the state
    is not valid: descattering gives the cross depth bit for bit), then sigma_t from block
    means of the polarization difference matched to the model's polarized phase
    (:func:`.nearfield.estimate_sigma_t`); ``sigma`` = sigma_t / alpha per metre of path,
    in radians of this frequency's path phase, as every state.

    ``others``: (parallel, cross, geometry, calibration) of the set's other frequencies that
    have a parallel frame. The model is **checked** against the data: the block estimates
    must agree (interquartile range at most :data:`NEARFIELD_MAX_BLOCK_SPREAD` of the
    median) and so must, block by block, the estimates at every other frequency (the median
    of the paired differences within :data:`NEARFIELD_MAX_FREQUENCY_Z` of its standard
    errors, from their scatter): near-field constants that do not describe the
    rig (a phase function, an emission profile off by a little) give a sigma that depends on
    where in the image and at which frequency it is measured. Then sigma is NaN with
    ``fog_present`` True: the multi-frequency descatterer publishes no depth rather than the
    phantoms a wrong model leaves (docs/RANGE.md, the sensitivity table)."""
    g = geometry
    present, earl, se, n = fog_presence(parallel, cross, g, settings, RobustSettings())
    dr = parallel.re - cross.re
    di = parallel.im - cross.im
    amp = np.hypot(dr, di)
    sigma, frac, spread, fspread, fd = float("nan"), 0.0, float("nan"), float("nan"), float("nan")
    if present:
        def sigma_t_at(par, cr, geo, cal):
            usable = ~par.saturated & ~cr.saturated
            params = NearFieldParams.from_calibration(cal, geo.b)
            return estimate_sigma_t(par.re - cr.re, par.im - cr.im, usable, geo.rays, params,
                                    cal.alpha, geo.fmod_hz)
        sigma_t, blocks = sigma_t_at(parallel, cross, g, calib)
        ok = np.isfinite(blocks)
        frac = float(np.mean(ok))
        if np.any(ok):
            q1, q3 = np.percentile(blocks[ok], [25, 75])
            spread = float((q3 - q1) / sigma_t)
        fz, fd = 0.0, 0.0
        for o in others:
            d = (sigma_t_at(*o)[1] - blocks) / sigma_t
            d = d[np.isfinite(d)]
            if d.size < 8:
                fz = float("inf")
                continue
            q1, q3 = np.percentile(d, [25, 75])
            se = 0.93 * (q3 - q1) / np.sqrt(d.size)
            fz = max(fz, abs(float(np.median(d))) / max(se, 1e-12))
            fd = max(fd, abs(float(np.median(d))))
        fspread = fz
        if spread <= NEARFIELD_MAX_BLOCK_SPREAD and (fz <= NEARFIELD_MAX_FREQUENCY_Z
                                                     or fd <= NEARFIELD_FREQUENCY_TOLERANCE):
            sigma = sigma_t / calib.alpha * g.mpr
    state = ScatteringState(sigma=sigma, sigma_i=calib.alpha * sigma, alpha=calib.alpha,
                            k0=calib.k0, valid_fraction=frac,
                            backscatter_energy=_energy(amp, parallel, cross),
                            fmod_hz=g.fmod_hz, phase_model=settings.phase_model,
                            dop_origin=settings.dop_origin, stamp=stamp, sigma_map=None,
                            fog_present=present, earliness=earl, earliness_se=se,
                            test_pixels=n,
                            model_check=dict(block_spread=spread, frequency_z=fspread,
                                             frequency_difference=fd))
    return state
