"""The fit of the robust estimator's constants in a foggy chamber (the procedure that runs it
and writes the calibration is :mod:`.robust`).

Two effects of real fog are beyond the seed paper's model and are calibrated here from
captures of scenes with known depth (for the chamber: calibration scenes in fog, with the
reference depth measured without fog, as the paper's protocol does):

- **Contrast of target light in fog** (``k0_in_fog``): eq. (16) takes every photon that is not
  unpolarized backscatter to have the amplitude/offset ratio k0 of a dark room. In a chamber
  the target's light also arrives by interreflections and, in fog, scattered forward on both
  legs; those paths spread in phase, so the target light's contrast is lower, and the deficit
  would be read as backscatter and over-subtracted. ``k0_in_fog`` is the ratio eq. (16)
  uses instead of k0.
- **Forward-scatter delay** (:class:`ForwardDelayTable`): what remains is a path bias that grows
  with the optical depth of the target path, ``tau = sigma * (phi_T - phi0)`` (sigma of the
  state [1/rad], phi_T the target path phase, phi0 the fog start, both [rad]): target light
  scattered forward arrives late, light glowing in from nearer surfaces early. The table is a
  polynomial without constant term, ``dL = sum_k c_k tau^k`` [m of path], fitted to the path
  errors of calibration pixels; the estimator subtracts it.

:func:`calibrate` fits ``k0_in_fog`` and alpha (searches that widen rather than stop at a
bound, :func:`.scoring.minimize_1d`) and the delay table for a given estimator configuration
on the pixels it is given (the object pixels, :func:`.scoring.object_mask`), repeats the fit
leaving out each capture (or image quadrant) in turn, and returns a
:class:`RobustCalibration` with each constant's jackknife uncertainty and the held-out depth
RMSE with and without the calibration; saved and loaded as YAML.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
import yaml

from ..config import Calibration, Settings
from ..estimator import (ForwardDelayTable, RobustDescatterer, apply_wiggle,
                         estimate_state_robust)
from ..methods import make_context
from .scoring import fold_units, jackknife_se, minimize_1d


def _opt(v) -> Optional[float]:
    """A float, or None for a figure not computed."""
    return None if v is None else float(v)


@dataclass
class RobustCalibration:
    """``alpha`` and ``k0_in_fog`` for eq. (16) and the forward-delay table, with the
    calibration's own figures: ``rmse_cm`` before the delay correction and after it,
    ``captures`` used; the jackknife standard errors ``alpha_se``, ``k0_in_fog_se``,
    ``delay_se_m`` (per coefficient); the held-out depth RMSE [cm] with the calibration
    (``heldout_cm``) and without it (``heldout_none_cm``: the calibration's alpha, k0, no
    table) over ``folds`` folds; ``at_limit`` the constants whose search ended at a limit
    (:data:`ALPHA_LIMITS`, :data:`K0_LIMITS`), in the full fit or a fold."""

    alpha: float
    k0_in_fog: float
    delay: ForwardDelayTable
    rmse_cm_before_delay: float = float("nan")
    rmse_cm: float = float("nan")
    captures: List[str] = field(default_factory=list)
    alpha_se: Optional[float] = None
    k0_in_fog_se: Optional[float] = None
    delay_se_m: List[float] = field(default_factory=list)
    heldout_cm: Optional[float] = None
    heldout_none_cm: Optional[float] = None
    folds: int = 0
    #: the constants whose search ended at a limit of what they may be (value undetermined)
    at_limit: List[str] = field(default_factory=list)
    #: {constant of ``at_limit``: the limit value a jackknife fold ended on} for those whose
    #: full fit did not (not saved: it explains a refusal)
    fold_limits: dict = field(default_factory=dict, repr=False)

    def apply(self, calib: Calibration, rs, delay: bool = True):
        """(Calibration with alpha, RobustSettings with k0_in_fog and, if ``delay``, the
        delay table)."""
        return (dataclasses.replace(calib, alpha=float(self.alpha)),
                rs.with_(k0_in_fog=float(self.k0_in_fog),
                         forward_delay=self.delay if delay and self.delay.coeffs_m else None))

    def to_dict(self) -> dict:
        return {"alpha": float(self.alpha), "k0_in_fog": float(self.k0_in_fog),
                "delay_coeffs_m": [float(c) for c in self.delay.coeffs_m],
                "delay_tau_max": float(self.delay.tau_max),
                "rmse_cm_before_delay": float(self.rmse_cm_before_delay),
                "rmse_cm": float(self.rmse_cm), "captures": list(self.captures),
                "alpha_se": _opt(self.alpha_se), "k0_in_fog_se": _opt(self.k0_in_fog_se),
                "delay_se_m": [float(c) for c in self.delay_se_m],
                "heldout_cm": _opt(self.heldout_cm),
                "heldout_none_cm": _opt(self.heldout_none_cm), "folds": int(self.folds),
                "at_limit": list(self.at_limit)}

    @classmethod
    def from_dict(cls, d: dict) -> "RobustCalibration":
        return cls(alpha=float(d["alpha"]), k0_in_fog=float(d["k0_in_fog"]),
                   delay=ForwardDelayTable(list(d.get("delay_coeffs_m", [])),
                                           float(d.get("delay_tau_max", 0.0))),
                   rmse_cm_before_delay=float(d.get("rmse_cm_before_delay", float("nan"))),
                   rmse_cm=float(d.get("rmse_cm", float("nan"))),
                   captures=list(d.get("captures", [])),
                   alpha_se=_opt(d.get("alpha_se")),
                   k0_in_fog_se=_opt(d.get("k0_in_fog_se")),
                   delay_se_m=[float(c) for c in d.get("delay_se_m", [])],
                   heldout_cm=_opt(d.get("heldout_cm")),
                   heldout_none_cm=_opt(d.get("heldout_none_cm")),
                   folds=int(d.get("folds", 0)), at_limit=list(d.get("at_limit", [])))

    def save(self, path) -> Path:
        """Write as YAML (atomically, the previous file kept: config.replace_file)."""
        from ..config import replace_file
        return replace_file(path, "# robust estimator calibration (politof_node.calibration.robust_fit)\n"
                            + yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def load(cls, path) -> "RobustCalibration":
        return cls.from_dict(yaml.safe_load(Path(path).read_text()))


#: what k0_in_fog and alpha may be: the searches widen up to these and refuse a value on them
K0_LIMITS = (0.30, 1.00)
ALPHA_LIMITS = (0.02, 0.98)


@dataclass
class _Prepared:
    """One capture ready to descatter: its context, state (sigma depends on neither alpha
    nor k0), reference depth [m] and scored pixels; ``descatterers`` armed per (alpha,
    delay table) and ``rmse`` per (alpha, k0, delay table) on all its scored pixels, kept
    across the searches and the jackknife's folds (which revisit the same points: a fold
    that leaves out a capture scores the others exactly as the full fit did)."""

    name: str
    ctx: object
    state: object
    ref: np.ndarray
    mask: np.ndarray
    descatterers: dict = field(default_factory=dict)
    rmse: dict = field(default_factory=dict)


#: descatterers kept per capture (alpha searches visit a few dozen values once each)
_KEEP_DESCATTERERS = 4


def _delay_key(delay):
    return None if delay is None else (tuple(float(c) for c in delay.coeffs_m),
                                       float(delay.tau_max))


def _descatter(p: _Prepared, rs, alpha: float, k0f: float, delay=None):
    """(state, calibration, result) of the capture descattered with alpha, k0_in_fog and the
    delay table: the same as a new descatterer armed with a state of that alpha and k0
    (psi and R depend on alpha only: one descatterer per alpha, re-armed for each k0)."""
    key = (float(alpha), _delay_key(delay))
    hit = p.descatterers.get(key)
    if hit is None:
        s = dataclasses.replace(p.state, alpha=alpha, sigma_i=alpha * p.state.sigma, k0=k0f)
        cal = dataclasses.replace(p.ctx.calib, alpha=alpha)
        d = RobustDescatterer(p.ctx.geometry, cal, p.ctx.settings,
                              rs.with_(k0_in_fog=k0f, forward_delay=delay))
        d.set_state(s)
        while len(p.descatterers) >= _KEEP_DESCATTERERS:
            p.descatterers.pop(next(iter(p.descatterers)))
        hit = p.descatterers[key] = (d, cal)
    d, cal = hit
    if not d.state.k0 == float(k0f):
        d.set_k0(k0f)
    return d.state, cal, d.descatter(p.ctx.pair.cross, confidence=False)


def _rmse(p: _Prepared, rs, alpha, k0f, delay, m) -> Optional[float]:
    """Depth RMSE [m] of one capture on its scored pixels within ``m`` (None: all of them;
    remembered), None where it has no depth there."""
    key = (float(alpha), float(k0f), _delay_key(delay))
    if m is None and key in p.rmse:
        return p.rmse[key]
    _, _, out = _descatter(p, rs, alpha, k0f, delay)
    ok = p.mask & np.isfinite(out.depth) & (True if m is None else m)
    e = out.depth[ok] - p.ref[ok]
    v = float(np.sqrt(np.mean(e * e))) if e.size else None
    if m is None:
        p.rmse[key] = v
    return v


def _score(prepared, sel, rs, alpha, k0f, delay=None) -> float:
    """Mean over the captures of the depth RMSE [m] on their scored pixels within ``sel``
    (one mask or None per capture; None: all)."""
    errs = []
    for p, m in zip(prepared, sel):
        if m is not None and not np.any(m):
            continue
        v = _rmse(p, rs, alpha, k0f, delay, m)
        if v is not None:
            errs.append(v)
    return float(np.mean(errs)) if errs else float("nan")


def _delay_samples(prepared, sel, rs, alpha, k0f):
    """(tau, path error [m]) of the scored pixels, before any delay table."""
    taus, dls = [], []
    for p, m in zip(prepared, sel):
        if m is not None and not np.any(m):
            continue
        s, cal, out = _descatter(p, rs, alpha, k0f)
        if not s.valid:
            continue
        ok = p.mask & np.isfinite(out.depth) & (True if m is None else m)
        g = p.ctx.geometry
        L_ref = g.phase_from_depth(p.ref)[ok] * g.mpr
        L_est = apply_wiggle(out.phase[ok] * g.mpr, cal)
        taus.append(s.sigma * (out.phase[ok] - g.phi0[ok]))
        dls.append(L_est - L_ref)
    cat = (lambda v: np.concatenate(v) if v else np.zeros(0))
    return cat(taus), cat(dls)


def _fit(prepared, sel, calib, rs, alphas, k0_range, k0_tol, fit_alpha, fit_k0, fit_delay,
         degree, log):
    """(alpha, k0_in_fog, delay table, RMSE before the table, after, the names of the
    constants at a limit) on ``sel``."""
    def score(a, k, delay=None):
        return _score(prepared, sel, rs, a, k, delay)

    limited, k0_lim = [], False
    alpha, k0f = float(calib.alpha), float(calib.k0)
    if fit_k0:
        k0f, best, rng, k0_lim = minimize_1d(lambda k: score(alpha, k), *k0_range, K0_LIMITS,
                                             k0_tol, "k0_in_fog", "robust")
        if log:
            log(f"k0_in_fog {k0f:.4f} at alpha {alpha:.2f} (searched {rng[0]:.3f}-"
                f"{rng[1]:.3f}): {100 * best:.2f} cm")
    else:
        best = score(alpha, k0f)
    if fit_alpha:
        alpha, best, rng, a_lim = minimize_1d(lambda a: score(a, k0f), min(alphas),
                                              max(alphas), ALPHA_LIMITS, 0.005, "alpha",
                                              "robust", n_grid=max(len(alphas), 5))
        if a_lim:
            limited.append("alpha")
        if log:
            log(f"alpha {alpha:.3f} (searched {rng[0]:.2f}-{rng[1]:.2f}): {100 * best:.2f} cm")
        if fit_k0:
            k0f, best, _, k0_lim = minimize_1d(lambda k: score(alpha, k), k0f - 0.02,
                                               k0f + 0.02, K0_LIMITS, k0_tol / 2, "k0_in_fog",
                                               "robust", n_grid=5)
            if log:
                log(f"k0_in_fog {k0f:.4f} at alpha {alpha:.3f}: {100 * best:.2f} cm")
    table, after = ForwardDelayTable([], 0.0), best
    if fit_delay:
        tau, dL = _delay_samples(prepared, sel, rs, alpha, k0f)
        cand = ForwardDelayTable.fit(tau, dL, degree)
        v = score(alpha, k0f, cand) if cand.coeffs_m else best
        if log:
            log(f"delay {cand.coeffs_m} m (tau <= {cand.tau_max:.2f}): {100 * v:.2f} cm")
        if v < best:
            table, after = cand, v
    if k0_lim:
        limited.append("k0_in_fog")
    return alpha, float(k0f), table, best, after, limited


def _left_out(units, k, n):
    """(training selection, held-out selection) per capture for leaving out unit ``k``."""
    ci, q = units[k]
    if ci is not None:
        train = [np.zeros(1, bool) if i == ci else None for i in range(n)]
        held = [None if i == ci else np.zeros(1, bool) for i in range(n)]
        return train, held
    return [~q] * n, [q] * n


def calibrate(items: Sequence[Tuple[str, object, np.ndarray]], calib: Calibration,
              settings: Settings, rs, mask_fn=None, alphas=(0.2, 0.4, 0.6, 0.8),
              k0_range=(0.60, 0.72), k0_tol: float = 0.002, fit_alpha: bool = True,
              fit_k0: bool = True, fit_delay: bool = True, degree: int = 2,
              log=None, masks=None, folds: bool = False) -> RobustCalibration:
    """Calibrate ``k0_in_fog``, alpha and the delay table for estimator options ``rs``.

    ``items``: (name, Capture, reference depth (H, W) [m]) of foggy captures of calibration
    scenes; the pixels scored: ``masks`` (one (H, W) bool per capture, e.g.
    :func:`.scoring.object_mask`), and within them ``mask_fn(shape)`` (default: all).
    Objective: mean RMSE of depth over the captures. ``fit_k0=False`` keeps ``calib.k0``
    (the dark-room value), ``fit_delay=False`` fits no table. ``alphas`` and ``k0_range``
    are where the searches start; they widen past them (to :data:`ALPHA_LIMITS`,
    :data:`K0_LIMITS`) rather than return a value at their ends; a value at a limit is listed
    in ``at_limit``. ``folds``: also fit leaving out each capture (three or more) or image
    quadrant, for the jackknife uncertainties and the held-out RMSE. The
    fog test is off while calibrating (the captures are foggy by construction).
    """
    rs = rs.with_(forward_delay=None, fog_test=False)
    prepared = []
    for i, (name, cap, ref) in enumerate(items):
        ctx = make_context(cap, calib, settings)
        st = estimate_state_robust(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, ctx.calib,
                                   ctx.settings, rs)
        m = np.isfinite(ref)
        if masks is not None:
            m &= masks[i]
        if mask_fn is not None:
            m &= mask_fn(ref.shape)
        prepared.append(_Prepared(name, ctx, st, ref, m))
    n = len(prepared)
    args = (calib, rs, alphas, k0_range, k0_tol, fit_alpha, fit_k0, fit_delay, degree)
    alpha, k0f, table, best, after, limited = _fit(prepared, [None] * n, *args, log)
    rc = RobustCalibration(alpha=alpha, k0_in_fog=float(k0f), delay=table,
                           rmse_cm_before_delay=100 * best, rmse_cm=100 * after,
                           captures=[p.name for p in prepared], at_limit=limited)
    if not folds:
        return rc
    units = fold_units(n, prepared[0].ref.shape)
    fa, fk, fd, held, none = [], [], [], [], []
    for k in range(len(units)):
        train, test = _left_out(units, k, n)
        a, kf, tb, _, _, lim = _fit(prepared, train, *args, None)
        for x in lim:
            if x not in rc.at_limit:
                rc.at_limit.append(x)
                rc.fold_limits[x] = a if x == "alpha" else kf
        fa.append(a)
        fk.append(kf)
        c = list(tb.coeffs_m) + [0.0] * (degree - len(tb.coeffs_m))
        fd.append(c[:degree])
        held.append(_score(prepared, test, rs, a, kf, tb if tb.coeffs_m else None))
        none.append(_score(prepared, test, rs, float(calib.alpha), float(calib.k0)))
    # the searches' resolution (a uniform error within +-tol) adds to the folds' spread
    rc.alpha_se = math.hypot(jackknife_se(fa), 0.005 / math.sqrt(3)) if fit_alpha else 0.0
    rc.k0_in_fog_se = math.hypot(jackknife_se(fk), k0_tol / math.sqrt(3)) if fit_k0 else 0.0
    if table.coeffs_m:
        fd = np.asarray(fd)
        rc.delay_se_m = [jackknife_se(fd[:, j]) for j in range(len(table.coeffs_m))]
    rc.heldout_cm = 100 * float(np.nanmean(held))
    rc.heldout_none_cm = 100 * float(np.nanmean(none))
    rc.folds = len(units)
    return rc
