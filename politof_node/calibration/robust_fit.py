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

:func:`calibrate` fits ``k0_in_fog`` (golden section), alpha (grid) and the delay table for a
given estimator configuration and returns a :class:`RobustCalibration`, saved and loaded as
YAML.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, List, Sequence, Tuple

import numpy as np
import yaml

from ..config import Calibration, Settings
from ..estimator import (ForwardDelayTable, RobustDescatterer, apply_wiggle,
                         estimate_state_robust)
from ..methods import make_context


@dataclass
class RobustCalibration:
    """``alpha`` and ``k0_in_fog`` for eq. (16) and the forward-delay table, with the
    calibration's own figures: ``rmse_cm`` before the delay correction and after it,
    ``captures`` used."""

    alpha: float
    k0_in_fog: float
    delay: ForwardDelayTable
    rmse_cm_before_delay: float = float("nan")
    rmse_cm: float = float("nan")
    captures: List[str] = field(default_factory=list)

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
                "rmse_cm": float(self.rmse_cm), "captures": list(self.captures)}

    @classmethod
    def from_dict(cls, d: dict) -> "RobustCalibration":
        return cls(alpha=float(d["alpha"]), k0_in_fog=float(d["k0_in_fog"]),
                   delay=ForwardDelayTable(list(d.get("delay_coeffs_m", [])),
                                           float(d.get("delay_tau_max", 0.0))),
                   rmse_cm_before_delay=float(d.get("rmse_cm_before_delay", float("nan"))),
                   rmse_cm=float(d.get("rmse_cm", float("nan"))),
                   captures=list(d.get("captures", [])))

    def save(self, path) -> Path:
        """Write as YAML (atomically, the previous file kept: config.replace_file)."""
        from ..config import replace_file
        return replace_file(path, "# robust estimator calibration (politof_node.calibration.robust_fit)\n"
                            + yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def load(cls, path) -> "RobustCalibration":
        return cls.from_dict(yaml.safe_load(Path(path).read_text()))


def _golden(f: Callable[[float], float], a: float, b: float, tol: float):
    """Minimum of a unimodal f on [a, b] (golden-section search); returns (x, f(x))."""
    gr = (np.sqrt(5) - 1) / 2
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


def calibrate(items: Sequence[Tuple[str, object, np.ndarray]], calib: Calibration,
              settings: Settings, rs, mask_fn=None, alphas=(0.2, 0.4, 0.6, 0.8),
              k0_range=(0.60, 0.72), k0_tol: float = 0.002, fit_alpha: bool = True,
              fit_k0: bool = True, fit_delay: bool = True, degree: int = 2,
              log=None) -> RobustCalibration:
    """Calibrate ``k0_in_fog``, alpha and the delay table for estimator options ``rs``.

    ``items``: (name, Capture, reference depth (H, W) [m]) of foggy captures of calibration
    scenes; ``mask_fn(shape)`` the pixels scored (default: all). Objective: mean RMSE of
    depth over the captures. The per-capture scattering states are estimated once (sigma
    depends on neither alpha nor k0). ``fit_k0=False`` keeps ``calib.k0`` (the dark-room
    value), ``fit_delay=False`` fits no table. The fog test is off while calibrating (the
    captures are foggy by construction).
    """
    rs = rs.with_(forward_delay=None, fog_test=False)
    prepared = []
    for name, cap, ref in items:
        ctx = make_context(cap, calib, settings)
        st = estimate_state_robust(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, calib,
                                   settings, rs)
        m = np.isfinite(ref)
        if mask_fn is not None:
            m &= mask_fn(ref.shape)
        prepared.append((name, ctx, st, ref, m))

    def run(alpha, k0f, delay=None, collect=False):
        errs, taus, dls = [], [], []
        r = rs.with_(k0_in_fog=k0f, forward_delay=delay)
        for name, ctx, st, ref, m in prepared:
            s = dataclasses.replace(st, alpha=alpha, sigma_i=alpha * st.sigma, k0=k0f)
            cal = dataclasses.replace(ctx.calib, alpha=alpha)
            d = RobustDescatterer(ctx.geometry, cal, ctx.settings, r)
            d.set_state(s)
            out = d.descatter(ctx.pair.cross, confidence=False)
            ok = m & np.isfinite(out.depth)
            e = out.depth[ok] - ref[ok]
            errs.append(float(np.sqrt(np.mean(e * e))) if e.size else float("nan"))
            if collect and s.valid:
                g = ctx.geometry
                L_ref = g.phase_from_depth(ref)[ok] * g.mpr
                L_est = apply_wiggle(out.phase[ok] * g.mpr, cal)    # before the delay
                taus.append(s.sigma * (out.phase[ok] - g.phi0[ok]))
                dls.append(L_est - L_ref)
        val = float(np.nanmean(errs))
        if collect:
            return val, np.concatenate(taus) if taus else np.zeros(0), \
                np.concatenate(dls) if dls else np.zeros(0)
        return val

    alpha = float(calib.alpha)
    k0f = float(calib.k0)
    if fit_k0:
        k0f, best = _golden(lambda k: run(alpha, k), *k0_range, k0_tol)
        if log:
            log(f"k0_in_fog {k0f:.4f} at alpha {alpha:.2f}: {100 * best:.2f} cm")
    else:
        best = run(alpha, k0f)
    if fit_alpha:
        for a in alphas:
            v = run(a, k0f)
            if log:
                log(f"alpha {a:.2f}: {100 * v:.2f} cm")
            if v < best:
                alpha, best = float(a), v
        if fit_k0:
            lo, hi = max(k0_range[0], k0f - 0.02), min(k0_range[1], k0f + 0.02)
            k0f, best = _golden(lambda k: run(alpha, k), lo, hi, k0_tol / 2)
            if log:
                log(f"k0_in_fog {k0f:.4f} at alpha {alpha:.2f}: {100 * best:.2f} cm")
    table = ForwardDelayTable([], 0.0)
    after = best
    if fit_delay:
        _, tau, dL = run(alpha, k0f, collect=True)
        cand = ForwardDelayTable.fit(tau, dL, degree)
        v = run(alpha, k0f, delay=cand) if cand.coeffs_m else best
        if log:
            log(f"delay {cand.coeffs_m} m (tau <= {cand.tau_max:.2f}): {100 * v:.2f} cm")
        if v < best:
            table, after = cand, v
    return RobustCalibration(alpha=alpha, k0_in_fog=float(k0f), delay=table,
                             rmse_cm_before_delay=100 * best, rmse_cm=100 * after,
                             captures=[p[0] for p in prepared])
