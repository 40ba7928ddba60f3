"""alpha from fog captures of any scene whose geometry is known (no striped board): the
value of ``sigma_i = alpha*sigma`` with which the estimator's depth on the object pixels
matches the known depth best.

The scattering state's sigma comes from the PDI phase and does not depend on alpha; alpha
sets how fast the unpolarized backscatter the estimator removes from the cross frame
decays, and so where the descattered phase falls. Per capture the state is estimated once;
the mean over the captures of the depth RMSE on their object pixels
(:func:`.scoring.object_mask`) against the known depth is minimized over alpha by a search
that widens rather than stops at a bound (:func:`.scoring.minimize_1d`; alpha on a limit of
(0.02, 0.98) is refused). The uncertainty is a leave-one-out jackknife over the captures
(three or more), else over the four image quadrants.

The known depth is, per capture: a depth image [m] (``.npy``), a capture of the same scene
without fog (its cross-polarized depth), or the capture's own ``depth_gt``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence, Tuple

import numpy as np

from ..capture import Capture
from ..config import Calibration, Settings
from ..estimator import Descatterer, estimate_state
from .common import CalibrationError, Measured, Result
from .scoring import check_pixels, fold_units, jackknife_se, minimize_1d

PROCEDURE = "alpha"

#: what alpha may be; a value on these is refused
ALPHA_LIMITS = (0.02, 0.98)


def _prepare(items, calib: Calibration, settings: Settings, min_snr: float, walls,
             wall_margin_m: float):
    from ..methods import make_context
    from .robust import is_fog_free, reference_depth_of
    from .scoring import object_mask
    prepared, names, skipped = [], [], []
    for name, cap, ref in items:
        if is_fog_free(cap):
            skipped.append(name)
            continue
        ref = cap.depth_gt if ref is None else ref
        if ref is None:
            raise CalibrationError(PROCEDURE, f"{name}: no known depth: give --reference (a "
                                              "depth .npy [m] or a fog-free capture) or a "
                                              "capture with depth_gt")
        depth = reference_depth_of(ref, calib, settings)
        if depth.shape != cap.shape:
            raise CalibrationError(PROCEDURE, f"{name}: reference depth of shape {depth.shape} "
                                              f"for a capture of {cap.shape}")
        ctx = make_context(cap, calib, settings)
        if ctx.pair.parallel is None:
            raise CalibrationError(PROCEDURE, f"{name}: needs a parallel (or fitted) frame "
                                              "besides the cross frame; capture --angles 90,0")
        frame, sat = ctx.pair.cross, ctx.pair.cross.saturated | ctx.pair.parallel.saturated
        if isinstance(ref, Capture):
            rc = make_context(ref, calib, settings)
            frame, sat = rc.pair.cross, sat | rc.pair.cross.saturated
        mask = object_mask(depth, ctx.geometry, ctx.calib, ctx.settings, frame, sat, min_snr,
                           walls, wall_margin_m)
        st = estimate_state(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, ctx.calib,
                            ctx.settings)
        prepared.append((ctx, st, depth, mask))
        names.append(name)
    if not prepared:
        raise CalibrationError(PROCEDURE, "no foggy capture to fit on (captures without fog "
                                          "are left out)")
    return prepared, names, skipped


def _score(prepared, sel, alpha: float) -> float:
    """Mean over the captures of the depth RMSE [m] on the object pixels within ``sel``."""
    errs = []
    for (ctx, st, ref, mask), m in zip(prepared, sel):
        if m is not None and not np.any(m):
            continue
        if not st.valid:
            continue
        s = dataclasses.replace(st, alpha=alpha, sigma_i=alpha * st.sigma)
        d = Descatterer(ctx.geometry, dataclasses.replace(ctx.calib, alpha=alpha),
                        ctx.settings)
        d.set_state(s)
        out = d.descatter(ctx.pair.cross, confidence=False)
        ok = mask & np.isfinite(out.depth) & (True if m is None else m)
        e = out.depth[ok] - ref[ok]
        if e.size:
            errs.append(float(np.sqrt(np.mean(e * e))))
    return float(np.mean(errs)) if errs else float("nan")


def _fit(prepared, sel, start) -> Tuple[float, float, tuple]:
    return minimize_1d(lambda a: _score(prepared, sel, a), *start, ALPHA_LIMITS, 0.002,
                       "alpha", PROCEDURE, n_grid=9)


def calibrate_alpha_scenes(items: Sequence[Tuple[str, Capture, object]], calib: Calibration,
                           settings: Settings, min_snr: float = 10.0, walls=(),
                           wall_margin_m: float = 0.03, start=(0.1, 0.9)) -> Result:
    """alpha from ``items`` = (name, fog capture, known depth: array [m], fog-free capture,
    or None for the capture's ``depth_gt``) (module docstring). ``start``: the interval the
    search starts on (it widens to :data:`ALPHA_LIMITS`)."""
    prepared, names, skipped = _prepare(items, calib, settings, min_snr, walls, wall_margin_m)
    valid = [n for n, p in zip(names, prepared) if p[1].valid]
    if not valid:
        raise CalibrationError(PROCEDURE, "no capture gives a scattering state (sigma): is "
                                          "there fog in front of the objects?")
    check_pixels(PROCEDURE, names, [p[3] for p in prepared])
    n = len(prepared)
    alpha, best, rng = _fit(prepared, [None] * n, start)
    units = fold_units(n, prepared[0][2].shape)
    folds = []
    for ci, q in units:
        sel = [np.zeros(1, bool) if i == ci else None for i in range(n)] if ci is not None \
            else [~q] * n
        folds.append(_fit(prepared, sel, start)[0])
    se = math.hypot(jackknife_se(folds), 0.002 / math.sqrt(3))     # with the search's resolution
    before = _score(prepared, [None] * n, float(calib.alpha))
    n_px = int(sum(np.count_nonzero(p[3]) for p in prepared))
    sig = np.asarray([p[1].sigma for p in prepared])
    measured = [
        Measured("alpha", alpha, "", se,
                 f"depth fit on {n_px} object pixels of {n} captures; jackknife over "
                 f"{len(units)} {'captures' if n >= 3 else 'image quadrants'}; searched "
                 f"{rng[0]:.2f}-{rng[1]:.2f}"),
        Measured("depth RMSE", 100 * best, "cm",
                 note=f"{100 * before:.2f} cm with the calibration's alpha {calib.alpha:g}"),
        Measured("sigma (states)", [float(x) for x in sig], "1/rad"),
    ]
    warnings = []
    if skipped:
        warnings.append(f"left out {len(skipped)} capture(s) without fog: {', '.join(skipped)}")
    return Result(PROCEDURE, {"alpha": round(alpha, 4)}, measured, warnings,
                  dict(alpha=alpha, alpha_se=se, folds=folds, rmse_cm=100 * best,
                       rmse_cm_before=100 * before, searched=rng))
