"""Phase offset, tap order and sign, and the wiggling table, from a flat target at known
distances (METHOD.md section 1).

A fronto-parallel board at distance d (along the optical axis) gives every pixel a known
path ``L = r + |r*v - b|`` (r = d / v_z, b the calibrated source offset), so a known path
phase. What the sensor's taps say differs from it by

- the tap order and sign: which capture tap holds which reference shift. Every one of the
  24 orders x 2 signs is tried on the raw taps; only the right ones make the measured phase
  follow the known phase with a constant difference (the others give a phase that runs
  backwards, or none at all). Orders that differ by a rotation (a multiple of pi/2 of
  offset) or a reversal with the opposite sign describe the same sensor; of those the one
  closest to the current calibration's order is kept;
- the phase offset: the constant rest, the amplitude-weighted circular mean of the
  difference;
- the wiggling: what remains, a function of the measured path, tabulated as the median error
  in bins of the measured path (:mod:`.wiggle`).

The targets need paths spread over more than a radian of phase (distances differing by 30 cm
or more at 80 MHz) to tell the sign, and three or more distances for a wiggling table.
"""
from __future__ import annotations

import itertools
import math
from typing import Optional, Sequence

import numpy as np

from ..capture import Capture
from ..config import Calibration
from ..geometry import pixel_rays
from ..units import metres_per_radian
from . import wiggle as W
from .common import (CalibrationError, Measured, Result, distinct, path_to_range_m,
                     plane_range_m, robust_sigma, same_shape, saturation_for, single_frequency,
                     target_distances, wrap_pi)

PROCEDURE = "phase"

#: fewest distinct target distances (10 cm apart) for the offset and sign, and for a table
MIN_DISTANCES = 2
MIN_DISTANCES_WIGGLE = 3
#: the known paths must span this much phase [rad] for the sign to be told
MIN_PHASE_SPAN_RAD = 0.8
#: pixels used per capture (a regular subsample: the calibration is not short of pixels)
MAX_PIXELS_PER_CAPTURE = 12000


def _candidates():
    """Every (tap_order, phase_sign): 24 orders x 2 signs."""
    for order in itertools.permutations(range(4)):
        for sign in (1, -1):
            yield list(order), sign


def _phasor(T, order, sign):
    """Phasor (N,) complex of raw taps ``T`` (4, N) read with ``order`` and ``sign``."""
    return 0.5 * ((T[order[0]] - T[order[2]]) + 1j * sign * (T[order[1]] - T[order[3]]))


class FlatTargetSamples:
    """Pixels of flat-target captures: raw taps (4, N) summed over polarizer frames, known
    path [m] (N,), rays (N, 3), which capture (N,), and the order-independent amplitude
    (N,) [DN] (the root mean square of the taps about their mean, times sqrt(2))."""

    def __init__(self, procedure: str, captures: Sequence[Capture], calib: Calibration,
                 distances=None, fmod_hz: Optional[float] = None,
                 max_pixels: int = MAX_PIXELS_PER_CAPTURE, light_offset_m=None):
        if not captures:
            raise CalibrationError(procedure, "no captures given")
        caps = [single_frequency(c, fmod_hz) for c in captures]
        freqs = {round(float(c.fmod_hz)) for c in caps}
        if len(freqs) != 1:
            raise CalibrationError(procedure, f"captures at different frequencies "
                                              f"{sorted(freqs)} Hz; calibrate one at a time")
        self.fmod_hz = float(caps[0].fmod_hz)
        self.mpr = metres_per_radian(self.fmod_hz)
        shape = same_shape(procedure, caps)
        self.distances = target_distances(procedure, captures, distances)
        self.b = np.asarray(calib.light_offset_m if light_offset_m is None else light_offset_m,
                            dtype=np.float64)
        H, W = shape
        step = max(1, int(math.floor(math.sqrt(H * W / max_pixels))))
        sel = np.zeros((H, W), bool)
        sel[step // 2::step, step // 2::step] = True
        taps, paths, rays, which, amp, xy = [], [], [], [], [], []
        for i, (c, d) in enumerate(zip(caps, self.distances)):
            v, _ = pixel_rays(c.K, shape, c.dist)
            T = c.taps.astype(np.float64).sum(axis=0)                  # (4, H, W)
            sat = np.any(c.taps >= saturation_for(c, calib), axis=(0, 1))
            dev = T - T.mean(axis=0)
            a = np.sqrt(0.5 * np.sum(dev * dev, axis=0))               # = |z| for any order
            # dark pixels (beyond the board, black patches) carry little phase information
            ok = sel & ~sat & (a > 0.1 * np.percentile(a[~sat], 90) if np.any(~sat) else sel)
            idx = np.flatnonzero(ok)
            r = plane_range_m(v.reshape(-1, 3)[idx], d)
            taps.append(T.reshape(4, -1)[:, idx])
            paths.append(path_to_range_m(r, v.reshape(-1, 3)[idx], self.b))
            rays.append(v.reshape(-1, 3)[idx])
            which.append(np.full(idx.size, i))
            amp.append(a.ravel()[idx])
            xy.append(idx)
        self.taps = np.concatenate(taps, axis=1)
        self.path = np.concatenate(paths)
        self.rays = np.concatenate(rays)
        self.capture = np.concatenate(which)
        self.amplitude = np.concatenate(amp)
        self.pixel = np.concatenate(xy)
        self.shape = shape
        if self.path.size < 100:
            raise CalibrationError(procedure, f"only {self.path.size} usable pixels: the "
                                              "target is saturated or not lit")

    @property
    def phase(self):
        """Known path phase [rad] (N,)."""
        return self.path / self.mpr


def _spread(z, phi, w):
    """Median |phase deviation| [rad] of ``angle(z) - phi`` from its weighted circular mean:
    small only for an order that makes the measured phase follow the known one."""
    r = np.angle(z) - phi
    off = np.angle(np.sum(w * np.exp(1j * r)))
    return float(np.median(np.abs(wrap_pi(r - off))))


def _choose(scores, base_order, base_sign):
    """The (order, sign) among the equivalents of smallest spread that is closest to the base
    calibration: fewest taps moved from the base order, then the base sign, then sign +1."""
    best = min(s for s, _, _ in scores)
    tied = [(o, sg) for s, o, sg in scores if s <= best + 1e-9]

    def key(c):
        o, sg = c
        moved = sum(1 for a, b in zip(o, base_order) if a != b)
        return (moved, sg != base_sign, sg != 1)

    return min(tied, key=key), best


def calibrate_phase(captures: Sequence[Capture], calib: Calibration, distances=None,
                    wiggle: bool = True, wiggle_step_m: float = 0.02,
                    min_bin_pixels: int = 50, fmod_hz: Optional[float] = None) -> Result:
    """Tap order, sign, phase offset and (``wiggle``) the wiggling table from captures of a
    flat fronto-parallel target at ``distances`` [m] (module docstring).

    ``wiggle_step_m``: bin width of the table in measured path [m]; ``min_bin_pixels``:
    fewest pixels in a bin that is kept.
    """
    S = FlatTargetSamples(PROCEDURE, captures, calib, distances, fmod_hz)
    nd = distinct(S.distances, 0.10)
    need = MIN_DISTANCES_WIGGLE if wiggle else MIN_DISTANCES
    if nd < need:
        raise CalibrationError(
            PROCEDURE, f"{nd} distinct target distance(s) ({sorted(set(S.distances.tolist()))} m); "
                       f"the offset and sign need {MIN_DISTANCES}, a wiggling table "
                       f"{MIN_DISTANCES_WIGGLE} (at least 10 cm apart)")
    span = float(S.phase.max() - S.phase.min())
    if span < MIN_PHASE_SPAN_RAD:
        raise CalibrationError(
            PROCEDURE, f"the targets' paths span only {span:.2f} rad of phase; the sign needs "
                       f"{MIN_PHASE_SPAN_RAD} rad (distances {0.5 * MIN_PHASE_SPAN_RAD * S.mpr:.2f} m "
                       "or more apart)")
    w = S.amplitude ** 2                   # ~ inverse phase variance (shot-noise limited)
    phi = S.phase
    # the order is plain on a few thousand pixels; the table below uses them all
    sub = slice(None, None, max(1, S.path.size // 20000))
    scores = [(_spread(_phasor(S.taps[:, sub], o, sg), phi[sub], w[sub]), o, sg)
              for o, sg in _candidates()]
    (order, sign), best = _choose(scores, list(calib.tap_order), calib.phase_sign)
    z = _phasor(S.taps, order, sign)
    # the best order that describes another sensor (not this phasor turned by a constant)
    others = [sc for sc, o, sg in scores
              if _rotation_differs(_phasor(S.taps[:, :256], o, sg), z[:256])]
    runner_up = min(others) if others else math.pi
    if best > 0.1 or runner_up < max(3.0 * best, 0.15):
        raise CalibrationError(
            PROCEDURE, f"no tap order explains the known phases (median deviation {best:.3f} "
                       f"rad for the best, {runner_up:.3f} rad for the next): check the "
                       "distances, that the board is flat and square to the optical axis, and "
                       "the source offset")
    resid = np.angle(z) - phi
    inl = np.ones(resid.size, bool)
    offset = 0.0
    for _ in range(3):
        offset = float(np.angle(np.sum(w[inl] * np.exp(1j * resid[inl]))))
        e = wrap_pi(resid - offset) * S.mpr                          # path error [m]
        s_e = robust_sigma(e[inl])
        inl = np.abs(e - np.median(e[inl])) < max(6.0 * s_e, 0.005)
    n_in = int(np.count_nonzero(inl))
    e_in = e[inl]
    w_in = w[inl]
    # the offset's standard error: the weighted mean's, with the residual scatter
    n_eff = float(np.sum(w_in) ** 2 / np.sum(w_in ** 2))
    offset_se = robust_sigma(e_in) / S.mpr / math.sqrt(n_eff)
    updates = {"tap_order": [int(x) for x in order], "phase_sign": int(sign),
               "phase_offset_rad": round(wrap_pi(offset).item(), 6)}
    measured = [Measured("tap_order", [int(x) for x in order], note=f"median phase deviation {best:.4f} rad, "
                         f"{runner_up:.3f} rad for the next other order"),
                Measured("phase_sign", int(sign)),
                Measured("phase_offset_rad", float(wrap_pi(offset)), "rad", offset_se,
                         f"{math.degrees(wrap_pi(offset)):.2f} deg, {1000 * offset * S.mpr:.1f} mm "
                         f"of path; {n_in} pixels of {len(captures)} captures at "
                         f"{S.fmod_hz / 1e6:.0f} MHz")]
    details = dict(order=order, sign=sign, offset=float(offset), offset_se=offset_se,
                   residual_rms_m=float(np.sqrt(np.mean(e_in ** 2))), pixels=n_in,
                   spread=best, runner_up=runner_up)
    warnings = []
    caps_b = {tuple(np.round(np.asarray(c.light_offset_m, float), 4)) for c in captures}
    if any(np.max(np.abs(np.asarray(cb) - S.b)) > 1e-3 for cb in caps_b):
        warnings.append(f"the captures record a source offset {sorted(caps_b)} m; the known "
                        f"paths use the calibration's {S.b.tolist()} m")
    if wiggle:
        Lm = S.path[inl] + e_in                                      # measured path [m]
        p, err, se, cnt = W.build_table(Lm, e_in, wiggle_step_m, min_bin_pixels)
        if p.size < 3:
            raise CalibrationError(PROCEDURE, f"only {p.size} path bins of {wiggle_step_m} m "
                                              f"have {min_bin_pixels} pixels; use more distances "
                                              "or a wider --wiggle-step")
        corrected = e_in - np.interp(Lm, p, err)
        updates["wiggle_path_m"] = [round(float(x), 4) for x in p]
        updates["wiggle_error_m"] = [round(float(x), 5) for x in err]
        measured.append(Measured("wiggling table", f"{p.size} entries over {p[0]:.3f}-{p[-1]:.3f} m "
                                 f"of path", note=f"peak error {1000 * np.max(np.abs(err)):.1f} mm, "
                                 f"entry s.e. <= {1000 * np.max(se):.2f} mm"))
        measured.append(Measured("path residual rms", 1000 * float(np.sqrt(np.mean(e_in ** 2))),
                                 "mm", note=f"{1000 * float(np.sqrt(np.mean(corrected ** 2))):.2f} "
                                 "mm after the table"))
        details.update(table=(p, err, se, cnt),
                       corrected_rms_m=float(np.sqrt(np.mean(corrected ** 2))))
    else:
        # a table is relative to the offset it was measured with: a new offset voids it
        updates["wiggle_path_m"] = []
        updates["wiggle_error_m"] = []
        measured.append(Measured("path residual rms", 1000 * details["residual_rms_m"], "mm",
                                 note="no wiggling table (--no-wiggle): the table is cleared"))
    return Result(PROCEDURE, updates, measured, warnings, details)


def _rotation_differs(za, zb) -> bool:
    """True unless ``za`` = ``zb`` times one constant unit phasor (the same sensor with
    another offset)."""
    ok = (np.abs(za) > 0) & (np.abs(zb) > 0)
    if not np.any(ok):
        return True
    rot = za[ok] / zb[ok]
    rot = rot / np.abs(rot)
    return bool(np.max(np.abs(rot - rot[0])) > 1e-6)
