"""The wiggling correction: the residual path error of a single return against its measured
path, as the calibration's table ``wiggle_path_m`` / ``wiggle_error_m``.

A correlation waveform that is not a pure sinusoid (square-ish illumination and
demodulation) has odd harmonics; sampled at four shifts they alias onto the fundamental and
move the measured phase by a cyclic error of four periods per modulation cycle. The phase
procedure (:mod:`.phase`) measures it against a flat target at known distances;
:func:`apply_wiggle` (:mod:`politof_node.estimator.corrections`, where the descatterer
applies it) removes it from measured paths. It applies to the path of one return (the target
after descattering), not to a mixture of returns. Here: the table from measurements
(:func:`build_table`) and the correction of depth computed without it (:func:`correct_depth`).
"""
from __future__ import annotations

import numpy as np

from ..config import Calibration
from ..estimator.corrections import apply_wiggle, wiggle_error_m, wiggle_table

__all__ = ["apply_wiggle", "build_table", "correct_depth", "wiggle_error_m", "wiggle_table"]


def correct_depth(depth_m, geometry, calib: Calibration):
    """Depth [m] along the optical axis (H, W) with the wiggling error removed, for depth
    that was computed without it: depth -> path (exact, with the source offset) -> corrected
    path -> depth. ``geometry`` is the :class:`politof_node.geometry.Geometry` the depth came
    from. NaN stays NaN."""
    if not calib.wiggle_path_m:
        return depth_m
    d = np.asarray(depth_m, dtype=np.float64)
    L = geometry.phase_from_depth(d) * geometry.mpr
    out = geometry.depth_from_path(apply_wiggle(L, calib))
    return out.astype(np.asarray(depth_m).dtype, copy=False)


def build_table(measured_path_m, error_m, step_m: float = 0.02, min_count: int = 50):
    """The wiggling table from per-pixel samples: the median error [m] in bins of the measured
    path [m] ``step_m`` wide, bins with at least ``min_count`` samples.

    Returns ``(centres (N,), errors (N,), standard errors (N,), counts (N,))``; the centre of
    a bin is the mean measured path of its samples (not the bin's middle), so a bin that is
    filled on one side does not shift the curve.
    """
    L = np.asarray(measured_path_m, dtype=np.float64).ravel()
    e = np.asarray(error_m, dtype=np.float64).ravel()
    ok = np.isfinite(L) & np.isfinite(e)
    L, e = L[ok], e[ok]
    if L.size == 0:
        return (np.zeros(0),) * 4
    lo = np.floor(L.min() / step_m) * step_m
    idx = np.floor((L - lo) / step_m).astype(np.int64)
    order = np.argsort(idx, kind="stable")
    idx, L, e = idx[order], L[order], e[order]
    cuts = np.flatnonzero(np.diff(idx)) + 1
    centres, errs, ses, counts = [], [], [], []
    for Lb, eb in zip(np.split(L, cuts), np.split(e, cuts)):
        if eb.size < min_count:
            continue
        med = float(np.median(eb))
        mad = 1.4826 * float(np.median(np.abs(eb - med)))
        centres.append(float(Lb.mean()))
        errs.append(med)
        ses.append(1.2533 * mad / np.sqrt(eb.size))
        counts.append(int(eb.size))
    return (np.asarray(centres), np.asarray(errs), np.asarray(ses), np.asarray(counts))
