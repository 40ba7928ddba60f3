"""What the depth-fitted procedures (``robust``, ``alpha`` on scenes) share: the pixels they
score, the search that no bound may decide, and the jackknife that gives each constant its
uncertainty and the held-out score.

- **Object pixels**: a finite reference depth, no saturated tap, a target-light amplitude at
  least ``min_snr`` times its noise (the fog-free reference's cross frame when there is one,
  else the fog capture's), and not on the chamber's walls: the back wall (the calibration's
  ``fog_end`` plane) and any wall plane given, within ``wall_margin_m`` of the reference's
  3-D point. Dark chamber walls carry noise, not signal; bright ones are not the objects
  the estimator is for.
- **Searches**: :func:`minimize_1d` scans a grid, refines by golden section between the best
  point's neighbours, and when the minimum lies at an end of the interval widens it towards
  the physical limits; a minimum still at an end is reported, and the procedures refuse it
  (:func:`refuse_at_limit`), so no search bound decides a value.
- **Folds**: a leave-one-out jackknife over captures (three or more), else over the four
  image quadrants of every capture. Each fold's fit is scored on what it left out, with
  and without the calibration: the held-out score.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np

from ..config import Calibration, Settings
from ..geometry import Geometry
from .common import CalibrationError

#: fewest object pixels over all captures to fit on, and per fold unit
MIN_OBJECT_PIXELS = 400
#: a capture of a scene with fewer object pixels than this is refused
MIN_PIXELS_PER_CAPTURE = 50


class AtBoundError(CalibrationError):
    """A fitted value lies at a bound of what may be searched."""


@dataclass(frozen=True)
class WallPlane:
    """A chamber wall: the plane ``axis`` (0 x, 1 y, 2 z) = ``value_m`` in the optical
    frame."""

    axis: int
    value_m: float

    @classmethod
    def parse(cls, text: str) -> "WallPlane":
        """``'x=-0.35'``, ``'y=0.19'``, ``'z=1.0'``."""
        try:
            k, v = text.split("=")
            return cls("xyz".index(k.strip().lower()), float(v))
        except ValueError:
            raise ValueError(f"wall {text!r}: expected AXIS=METRES, e.g. x=-0.35") from None


def snr_image(frame, settings: Settings) -> np.ndarray:
    """Amplitude over its noise standard deviation (H, W) of a phasor frame: the tap noise
    ``gain*s + read^2`` [DN^2] of the settings' noise model carried into |z|."""
    s = np.maximum(np.asarray(frame.s, np.float64), 0.0)
    var = 0.5 * (settings.gain_dn_per_e * s + settings.read_noise_dn ** 2)
    return np.abs(frame.z) / np.sqrt(np.maximum(var, 1e-12))


def object_mask(ref_depth: np.ndarray, geometry: Geometry, calib: Calibration,
                settings: Settings, snr_frame, saturated: np.ndarray, min_snr: float = 10.0,
                walls: Sequence[WallPlane] = (), wall_margin_m: float = 0.03,
                region: Optional[np.ndarray] = None) -> np.ndarray:
    """Object pixels (H, W) bool (module docstring). ``snr_frame``: the frame whose amplitude
    SNR decides "enough signal"; ``region``: a further mask (e.g. the paper's crop)."""
    m = np.isfinite(ref_depth) & ~np.asarray(saturated, bool)
    m &= snr_image(snr_frame, settings) >= min_snr
    P = geometry.points(np.where(np.isfinite(ref_depth), ref_depth, 0.0).astype(np.float32))
    planes = list(walls)
    if calib.fog_end is not None and calib.fog_end.kind == "plane":
        planes.append(WallPlane(2, calib.fog_end.value_m))
    for w in planes:
        m &= ~(np.abs(P[..., w.axis] - w.value_m) < wall_margin_m)
    if region is not None:
        m &= region
    return m


def quadrants(shape) -> List[np.ndarray]:
    """The four image quadrants (H, W) bool."""
    H, W = shape
    out = []
    for top in (True, False):
        for left in (True, False):
            q = np.zeros((H, W), bool)
            rows = slice(0, H // 2) if top else slice(H // 2, H)
            cols = slice(0, W // 2) if left else slice(W // 2, W)
            q[rows, cols] = True
            out.append(q)
    return out


def _golden(f: Callable[[float], float], a: float, b: float, tol: float):
    """Minimum of a unimodal f on [a, b] (golden-section search); returns (x, f(x))."""
    gr = (math.sqrt(5) - 1) / 2
    c, d = b - gr * (b - a), a + gr * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - gr * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + gr * (b - a)
            fd = f(d)
    return (c, fc) if fc < fd else (d, fd)


def minimize_1d(f: Callable[[float], float], lo: float, hi: float, limits: Tuple[float, float],
                tol: float, name: str, procedure: str, n_grid: int = 7):
    """``(x, f(x), (lo, hi) searched, at_limit)``: the minimum of ``f`` over ``[lo, hi]``, the
    interval widened (doubled, within ``limits``) while the minimum lies at one of its ends.
    ``at_limit``: the minimum is at an end of ``limits`` (x is that end): the function does
    not determine the value (:func:`refuse_at_limit`)."""
    lo, hi = max(lo, limits[0]), min(hi, limits[1])
    while True:
        xs = np.linspace(lo, hi, n_grid)
        fs = [f(float(x)) for x in xs]
        finite = [i for i, v in enumerate(fs) if np.isfinite(v)]
        if not finite:
            raise CalibrationError(procedure, f"{name}: the estimator gives no depth on the "
                                              f"object pixels for any value in {lo:.3g}-{hi:.3g}")
        i = min(finite, key=lambda k: fs[k])
        at_lo, at_hi = i == 0, i == n_grid - 1
        if (at_lo and lo <= limits[0]) or (at_hi and hi >= limits[1]):
            return float(xs[i]), float(fs[i]), (float(lo), float(hi)), True
        if at_lo or at_hi:
            w = hi - lo
            lo, hi = (max(lo - w, limits[0]), lo + 0.5 * w) if at_lo \
                else (hi - 0.5 * w, min(hi + w, limits[1]))
            continue
        x, fx = _golden(f, float(xs[i - 1]), float(xs[i + 1]), tol)
        return float(x), float(fx), (float(lo), float(hi)), False


def refuse_at_limit(procedure: str, name: str, value: float, limits, hint: str = ""):
    """The :class:`AtBoundError` for ``name`` ending at ``value``, a limit of ``limits``."""
    raise AtBoundError(procedure, f"{name} is at the bound {value:.4g} of what it may be "
                                  f"({limits[0]:g}-{limits[1]:g}): the captures do not "
                                  "determine it; nothing written"
                       + (f" ({hint})" if hint else ""))


def jackknife_se(values: Sequence[float]) -> float:
    """Leave-one-out jackknife standard error of the full-sample estimate from the fold
    estimates ``values``."""
    v = np.asarray(values, dtype=np.float64)
    n = v.size
    if n < 2:
        return float("nan")
    return float(math.sqrt((n - 1) / n * np.sum((v - v.mean()) ** 2)))


def check_pixels(procedure: str, names: Sequence[str], masks: Sequence[np.ndarray]) -> None:
    """Refuse when too few object pixels are left (per capture, and over all)."""
    counts = [int(np.count_nonzero(m)) for m in masks]
    few = [f"{n} ({c})" for n, c in zip(names, counts) if c < MIN_PIXELS_PER_CAPTURE]
    if few or sum(counts) < MIN_OBJECT_PIXELS:
        raise CalibrationError(procedure, f"too few object pixels with signal: {sum(counts)} "
                                          f"over {len(counts)} capture(s)"
                                          + (f", {', '.join(few)} below "
                                             f"{MIN_PIXELS_PER_CAPTURE}" if few else "")
                                          + f" (need {MIN_OBJECT_PIXELS}); objects off the "
                                          "walls, lit, not saturated (--min-snr lowers the bar)")


def fold_units(n_captures: int, shape) -> List[Tuple[Optional[int], Optional[np.ndarray]]]:
    """The jackknife's units: (capture index, None) per capture when there are three or
    more, else (None, quadrant mask) per image quadrant."""
    if n_captures >= 3:
        return [(i, None) for i in range(n_captures)]
    return [(None, q) for q in quadrants(shape)]
