"""Corrections of the target path after descattering, before it becomes depth.

A :class:`~politof_node.estimator.descatter.Descatterer` runs its list of corrections, in
order, on every frame's path ``L`` [m] (the shared tail: phase -> path -> corrections ->
depth); each correction is a callable ``(L, phase, state) -> L`` that may work in place or
return a new array (float32 (H, W)). ``phase`` [rad] is the unwrapped target path phase the
path came from, ``state`` the descatterer's :class:`~.state.ScatteringState` when
backscatter was removed with it (None for plain cross-polarized ToF).

- :class:`WiggleCorrection`: the cyclic path error of the sensor's correlation waveform,
  the calibration's table ``wiggle_path_m`` / ``wiggle_error_m`` (measured by
  :mod:`politof_node.calibration.phase`; docs/CALIBRATION.md). Between table entries the error
  is interpolated linearly in the measured path (read from a 0.25 mm look-up table, which
  keeps the per-frame cost near 1 ms at VGA); outside the calibrated range it is held at the
  end values.
- :class:`ForwardDelayCorrection`: the late arrival of target light scattered forward by
  the fog (:class:`ForwardDelayTable`, calibrated by
  :mod:`politof_node.calibration.robust_fit`), as a function of the state's sigma and the
  path; it needs a state and leaves the path alone without one.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple

import numpy as np

from ..config import Calibration

#: spacing [m] of the uniform look-up table the correction is read from (nearest entry): at
#: 0.25 mm the read-out differs from the linear interpolant by less than 0.25 mm x the
#: table's slope (a few micrometres for wiggling of a few centimetres)
_LUT_STEP_M = 2.5e-4


def wiggle_table(calib: Calibration) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """(measured path [m], error [m]) as increasing float64 arrays, or None when empty."""
    if not calib.wiggle_path_m:
        return None
    p = np.asarray(calib.wiggle_path_m, dtype=np.float64)
    e = np.asarray(calib.wiggle_error_m, dtype=np.float64)
    order = np.argsort(p)
    return p[order], e[order]


@functools.lru_cache(maxsize=8)
def _lut(path: tuple, error: tuple):
    """Uniform table (start [m], 1/step [1/m], errors (N,) float32) of the linear interpolant,
    so that the per-frame work is one index computation and one gather in float32 (~1 ms at
    VGA, against ~10 ms for np.interp, which works in float64)."""
    p = np.asarray(path)
    e = np.asarray(error)
    if p.size == 1:
        return float(p[0]), 0.0, np.asarray([e[0]], np.float32)
    n = max(2, int(np.ceil((p[-1] - p[0]) / _LUT_STEP_M)) + 1)
    grid = np.linspace(p[0], p[-1], n)
    return float(p[0]), (n - 1) / (p[-1] - p[0]), np.interp(grid, p, e).astype(np.float32)


def _lookup(x, calib: Calibration):
    """Table errors [m] at paths ``x`` (same shape; x's float dtype); NaN paths read the
    first entry (the caller's NaN path stays NaN when the error is subtracted)."""
    t = wiggle_table(calib)
    start, inv_step, lut = _lut(tuple(t[0].tolist()), tuple(t[1].tolist()))
    dt = x.dtype if x.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    u = x.astype(dt, copy=True)
    u -= dt.type(start)
    u *= dt.type(inv_step)
    u += dt.type(0.5)                     # nearest entry
    np.clip(u, 0, lut.size - 1, out=u)
    np.copyto(u, 0, where=~np.isfinite(u))
    return lut[u.astype(np.int32)].astype(dt, copy=False)


def wiggle_error_m(path_m, calib: Calibration):
    """The calibrated error [m] at measured paths ``path_m`` (any shape; float32 in, float32
    out): 0 where there is no table, NaN at NaN paths."""
    x = np.asarray(path_m)
    if not calib.wiggle_path_m:
        return np.zeros_like(x, dtype=x.dtype if x.dtype.kind == "f" else np.float64)
    err = _lookup(x, calib)
    return np.where(np.isfinite(x), err, np.nan).astype(err.dtype, copy=False)


def apply_wiggle(path_m, calib: Calibration):
    """Measured round-trip paths [m] (any shape) with the calibrated wiggling error removed:
    ``path - error(path)``. Returns ``path_m`` itself when the calibration has no table, so
    the estimator pays nothing by default; otherwise a new array of the same dtype."""
    if not calib.wiggle_path_m:
        return path_m
    x = np.asarray(path_m)
    return x - _lookup(x, calib)



@dataclass
class ForwardDelayTable:
    """Path bias [m] as a polynomial in the optical depth tau of the target path.

    ``coeffs_m`` (c_1, ..., c_n): ``dL(tau) = sum c_k tau^k``; ``tau_max``: beyond the
    calibrated range the polynomial is held at its value there (no extrapolation).
    """

    coeffs_m: Sequence[float] = field(default_factory=list)
    tau_max: float = 0.0

    def path_bias_m(self, sigma: float, phase, phi0):
        """dL [m] (float32 array like ``phase``) for state sigma [1/rad], target path phase
        and fog-start phase [rad]."""
        tau = np.subtract(np.asarray(phase, np.float32), np.asarray(phi0, np.float32))
        tau *= np.float32(sigma)
        np.clip(tau, np.float32(0), np.float32(self.tau_max), out=tau)
        out = np.zeros_like(tau)
        for c in reversed(self.coeffs_m):               # Horner: (c_n tau + ...) tau
            out += np.float32(c)
            out *= tau
        return out

    @classmethod
    def fit(cls, tau, dL, degree: int = 2, trim: float = 3.0) -> "ForwardDelayTable":
        """Least squares of ``dL`` [m] on tau^1..tau^degree, after dropping points more than
        ``trim`` robust standard deviations from the median (edge pixels, outliers)."""
        tau = np.asarray(tau, np.float64).ravel()
        dL = np.asarray(dL, np.float64).ravel()
        ok = np.isfinite(tau) & np.isfinite(dL) & (tau >= 0)
        tau, dL = tau[ok], dL[ok]
        if tau.size < degree + 1:
            return cls([], 0.0)
        med = np.median(dL)
        mad = 1.4826 * np.median(np.abs(dL - med)) + 1e-9
        keep = np.abs(dL - med) < trim * mad
        tau, dL = tau[keep], dL[keep]
        X = np.stack([tau ** k for k in range(1, degree + 1)], axis=1)
        c, *_ = np.linalg.lstsq(X, dL, rcond=None)
        return cls([float(v) for v in c], float(np.percentile(tau, 99)))


class WiggleCorrection:
    """Removes the calibrated wiggling error from the path (:func:`apply_wiggle`)."""

    def __init__(self, calib: Calibration):
        self.calib = calib

    def __call__(self, L, phase, state):
        return apply_wiggle(L, self.calib)


class ForwardDelayCorrection:
    """Subtracts the forward-scatter delay of a :class:`ForwardDelayTable` from the path;
    ``phi0`` (H, W) [rad] the fog-start phase of the geometry."""

    def __init__(self, table: "ForwardDelayTable", phi0):
        self.table = table
        self._phi0 = np.asarray(phi0).astype(np.float32)

    def __call__(self, L, phase, state):
        if state is None:
            return L
        L -= self.table.path_bias_m(state.sigma, phase, self._phi0)
        return L


def forward_delay_of(calib: Calibration) -> Optional["ForwardDelayTable"]:
    """The forward-delay table of a calibration's ``forward_delay_coeffs_m`` /
    ``forward_delay_tau_max``, or None when it has no coefficients (no correction)."""
    if not calib.forward_delay_coeffs_m:
        return None
    return ForwardDelayTable([float(c) for c in calib.forward_delay_coeffs_m],
                             float(calib.forward_delay_tau_max))
