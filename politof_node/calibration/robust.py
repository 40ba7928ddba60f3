"""The robust estimator's constants (docs/REALISTIC_FOG.md section 4): ``k0_in_fog``, the
forward-delay table (``forward_delay_coeffs_m``, ``forward_delay_tau_max``) and alpha, fitted
for the robust estimator on foggy captures of scenes whose depth is known.

The fit is :func:`politof_node.calibration.robust_fit.calibrate` (golden section for k0_in_fog on
the mean depth RMSE, an alpha grid, a least-squares delay polynomial kept only if it lowers
the RMSE). The reference depth of a fog capture is the depth the camera measures without fog
(the seed paper's protocol): a depth image [m] (``.npy``), or a capture of the same scene
without fog, whose cross-polarized depth is taken. Captures whose metadata says there is no
fog are left out (the fit assumes fog in every capture).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..capture import Capture, load_capture
from ..config import Calibration, Settings
from .common import CalibrationError, Measured, Result

PROCEDURE = "robust"

#: the keys this procedure writes (alpha only when it is fitted)
KEYS = ("alpha", "k0_in_fog", "forward_delay_coeffs_m", "forward_delay_tau_max")


def is_fog_free(cap: Capture) -> bool:
    """The capture's metadata says it was taken without fog (simulated sets record it)."""
    m = cap.meta or {}
    return m.get("fog") == "none" or m.get("sigma_t") in (0, 0.0)


def reference_depth_of(ref, calib: Calibration, settings: Settings) -> np.ndarray:
    """Reference depth [m] (H, W) float64: an array as it is, or the cross-polarized depth of a
    fog-free :class:`Capture`."""
    if isinstance(ref, Capture):
        from ..methods import get_method, make_context
        return np.asarray(get_method("cross")(make_context(ref, calib, settings)).depth,
                          np.float64)
    return np.asarray(ref, np.float64)


def load_reference(path) -> object:
    """A reference from a file: ``.npy`` depth [m], else a capture (``.npz``)."""
    p = Path(path)
    if p.suffix == ".npy":
        return np.load(p)
    return load_capture(p)


def realistic_set_reference(path) -> Optional[Path]:
    """``sceneNN_reference_depth.npy`` next to a capture named ``sceneNN_<fog>.npz`` (the
    layout of ``politof realistic-set``), if it exists."""
    p = Path(path)
    m = re.match(r"scene(\d+)_", p.name)
    if m is None:
        return None
    r = p.parent / f"scene{int(m.group(1)):02d}_reference_depth.npy"
    return r if r.exists() else None


def calibration_updates(rc, alpha: bool = True, k0: bool = True) -> dict:
    """The :class:`Calibration` keys of a
    :class:`~.robust_fit.RobustCalibration`: ``alpha`` (if ``alpha``),
    ``k0_in_fog`` (None unless ``k0``), ``forward_delay_coeffs_m``, ``forward_delay_tau_max``."""
    updates = {}
    if alpha:
        updates["alpha"] = float(rc.alpha)
    updates["k0_in_fog"] = float(rc.k0_in_fog) if k0 else None
    updates["forward_delay_coeffs_m"] = [float(c) for c in rc.delay.coeffs_m]
    updates["forward_delay_tau_max"] = float(rc.delay.tau_max) if rc.delay.coeffs_m else 0.0
    return updates


def _object_masks(use, calib: Calibration, settings: Settings, region: str, min_snr: float,
                  walls, wall_margin_m: float):
    """Object pixels of each (name, capture, depth, reference) (:func:`.scoring.object_mask`):
    the fog-free reference capture's cross frame decides the signal when there is one."""
    from ..regions import paper_crop
    from ..methods import make_context
    from .scoring import object_mask
    masks = []
    for name, cap, depth, ref in use:
        ctx = make_context(cap, calib, settings)
        frame = ctx.pair.cross
        sat = frame.saturated
        if isinstance(ref, Capture):
            rc = make_context(ref, calib, settings)
            frame, sat = rc.pair.cross, sat | rc.pair.cross.saturated
        masks.append(object_mask(depth, ctx.geometry, ctx.calib, ctx.settings, frame, sat,
                                 min_snr, walls, wall_margin_m,
                                 paper_crop(cap.shape) if region == "paper" else None))
    return masks


def calibrate_robust(items: Sequence[Tuple[str, Capture, object]], calib: Calibration,
                     settings: Settings, rs=None, region: str = "paper",
                     fit_alpha: bool = True, fit_k0: bool = True, fit_delay: bool = True,
                     degree: int = 2, k0_range=(0.60, 0.72), alphas=(0.2, 0.4, 0.6, 0.8),
                     log=None, min_snr: float = 10.0, walls=(),
                     wall_margin_m: float = 0.03) -> Result:
    """Fit the robust estimator's constants on ``items`` = (name, fog capture, reference:
    depth array [m] or fog-free capture).

    ``rs``: the robust options the constants are fitted for (default
    :func:`~politof_node.estimator.robust_settings_for` of ``calib``; its k0_in_fog and
    delay are refitted, not used); ``region``: 'paper' (the seed paper's centre crop, as the
    ablation scores) or 'full', within which only object pixels are scored
    (:func:`.scoring.object_mask` with ``min_snr``, ``walls``, ``wall_margin_m``). Returns a
    :class:`Result` whose updates are the :class:`Calibration` keys (alpha only if
    ``fit_alpha``) and whose ``details['robust']`` is the
    :class:`~.robust_fit.RobustCalibration`. Refused (:class:`CalibrationError`): too few
    object pixels, a constant at a bound of what it may be, and a fit whose held-out RMSE
    is not below the RMSE without it.
    """
    from ..methods import make_context
    from ..estimator import robust_settings_for
    from .robust_fit import ALPHA_LIMITS, K0_LIMITS, calibrate
    from .scoring import check_pixels, refuse_at_limit
    if region not in ("paper", "full"):
        raise CalibrationError(PROCEDURE, f"region: 'paper' or 'full', got {region!r}")
    rs = robust_settings_for(calib) if rs is None else rs
    use, skipped = [], []
    for name, cap, ref in items:
        if is_fog_free(cap):
            skipped.append(name)
            continue
        depth = reference_depth_of(ref, calib, settings)
        if depth.shape != cap.shape:
            raise CalibrationError(PROCEDURE, f"{name}: reference depth of shape {depth.shape} "
                                              f"for a capture of {cap.shape}")
        if not np.any(np.isfinite(depth)):
            raise CalibrationError(PROCEDURE, f"{name}: the reference has no valid depth")
        if make_context(cap, calib, settings).pair.parallel is None:
            raise CalibrationError(PROCEDURE, f"{name}: needs a parallel (or fitted) frame "
                                              "besides the cross frame; capture --angles 90,0")
        use.append((name, cap, depth, ref))
    if not use:
        raise CalibrationError(PROCEDURE, "no foggy capture to fit on (captures without fog "
                                          "are left out); give captures of known scenes "
                                          "through fog")
    masks = _object_masks(use, calib, settings, region, min_snr, walls, wall_margin_m)
    check_pixels(PROCEDURE, [u[0] for u in use], masks)
    rc = calibrate([u[:3] for u in use], calib, settings,
                   rs.with_(k0_in_fog=None, forward_delay=None), masks=masks, alphas=alphas,
                   k0_range=k0_range, fit_alpha=fit_alpha, fit_k0=fit_k0,
                   fit_delay=fit_delay, degree=degree, log=log, folds=True)
    for name in rc.at_limit:
        limits = ALPHA_LIMITS if name == "alpha" else K0_LIMITS
        value = rc.alpha if name == "alpha" else rc.k0_in_fog
        hint = ("--no-alpha keeps the value of `politof calibrate alpha`, which measures it"
                if name == "alpha" else "")
        if name in rc.fold_limits:
            # the full fit found a value; a jackknife fold (a capture left out) ended on the limit
            hint = "; ".join(h for h in (f"in a jackknife fold (the full fit gives {value:.4g})",
                                         hint) if h)
            value = rc.fold_limits[name]
        refuse_at_limit(PROCEDURE, name, value, limits, hint)
    if not np.isfinite(rc.rmse_cm):
        raise CalibrationError(PROCEDURE, "the estimator gave no depth on the scored pixels "
                                          "of any capture")
    if not rc.heldout_cm < rc.heldout_none_cm:
        raise CalibrationError(PROCEDURE, f"the fit is no better than no calibration on the "
                                          f"pixels it was not fitted to: held-out RMSE "
                                          f"{rc.heldout_cm:.2f} cm with it, "
                                          f"{rc.heldout_none_cm:.2f} cm without "
                                          f"({rc.folds} folds); nothing written")
    updates = calibration_updates(rc, alpha=fit_alpha, k0=fit_k0)
    n_px = int(sum(np.count_nonzero(m) for m in masks))
    measured = [
        Measured("alpha", float(rc.alpha), "", rc.alpha_se if fit_alpha else None,
                 note="fitted" if fit_alpha else "kept"),
        Measured("k0_in_fog", float(rc.k0_in_fog), "", rc.k0_in_fog_se if fit_k0 else None,
                 note="fitted" if fit_k0 else "not fitted: k0 is used"),
        Measured("forward_delay_coeffs_m", [float(c) for c in rc.delay.coeffs_m], "m",
                 note=(("tau <= %.3f; +- " % rc.delay.tau_max)
                       + ", ".join(f"{c:.2g}" for c in rc.delay_se_m)) if rc.delay.coeffs_m
                 else ("not fitted" if not fit_delay else "no table lowers the RMSE")),
        Measured("depth RMSE", float(rc.rmse_cm), "cm",
                 note=f"before the delay table {rc.rmse_cm_before_delay:.2f} cm; "
                      f"{len(use)} captures, {n_px} object pixels, {region} region"),
        Measured("held-out RMSE", float(rc.heldout_cm), "cm",
                 note=f"{rc.heldout_none_cm:.2f} cm without the calibration; leave-one-out "
                      f"over {rc.folds} {'captures' if len(use) >= 3 else 'image quadrants'}"),
    ]
    warnings: List[str] = []
    if skipped:
        warnings.append(f"left out {len(skipped)} capture(s) without fog: {', '.join(skipped)}")
    if fit_alpha:
        warnings.append("alpha is fitted for the robust estimator's depth; it replaces the "
                        "value of `politof calibrate alpha` (--no-alpha keeps it)")
    return Result(PROCEDURE, updates, measured, warnings,
                  details={"robust": rc, "skipped": skipped, "masks": masks})
