"""Measure (and optionally solve for) the fog densities of :data:`politof_node.sim.FOGS`.

The yardstick is the seed paper's Table 1: plain ToF depth from the cross-polarized frame has an
RMSE of 2.78, 5.46 and 9.11 cm in thin, medium and thick fog (six scenes, averaged). Here: the
depth from the angle of the cross-polarized phasor, converted with the exact range formula
``r = (L^2 - |b|^2) / (2*(L - v.b))``, ``z = r*v_z``, against ``depth_gt``, over the lit,
unsaturated pixels of the paper's evaluation window (its 380x240 centre crop of 640x480, scaled
to the image size; ``--full`` for the whole frame); the per-scene RMSEs are averaged over the
object scenes (0-8), sensor noise included (one frame, seed 0).

    python -m politof_node.sim.tune                  # table for the current FOGS
    python -m politof_node.sim.tune --solve          # sigma_t per density matching Table 1
    python -m politof_node.sim.tune --sigma 0.5 1 2  # RMSE at given sigma_t values
"""
from __future__ import annotations

import argparse
import sys
from typing import Dict, Iterable, Optional, Sequence

import numpy as np

from ..geometry import range_from_path_m
from ..regions import paper_crop
from ..units import path_m_from_phase_rad
from .fog import FOGS
from .geometry import N_SCENES
from .world import World

#: seed paper Table 1, conventional ToF with cross polarization [cm]
PAPER_CROSS_RMSE_CM = {"thin": 2.78, "medium": 5.46, "thick": 9.11}

#: scenes used for tuning: every scene with objects (the last one is the empty chamber)
TUNE_SCENES = tuple(range(N_SCENES - 1))


def cross_tof_depth(taps: np.ndarray, rays: np.ndarray, light_offset_m, fmod_hz: float):
    """Depth [m] (H, W) along the optical axis from four taps (4, H, W) of one frame.

    The phasor ``z = ((I0 - I2) + 1j*(I1 - I3))/2`` (METHOD.md section 1), its angle in
    [0, 2*pi) as the path phase, the path ``L``, then the exact range for a source at ``b``.
    """
    t = np.asarray(taps, dtype=np.float64)
    z = (t[0] - t[2]) + 1j * (t[1] - t[3])
    L = path_m_from_phase_rad(np.mod(np.angle(z), 2.0 * np.pi), fmod_hz)
    b = np.asarray(light_offset_m, dtype=np.float64)
    vb = np.einsum("...j,j->...", rays, b)
    return range_from_path_m(L, vb, b @ b) * rays[..., 2]


def cross_rmse_m(world: World, fmod_hz: float = 80e6, rng=None, crop: bool = True) -> float:
    """RMSE [m] of the cross-polarized ToF depth against ``depth_gt`` of one cross frame
    (noisy or not as the world's sensor says), over lit pixels with no saturated tap, within
    :func:`paper_crop` if ``crop``."""
    taps = world.render_phase_frames(90.0, fmod_hz, np.arange(4) * np.pi / 2, rng=rng)
    d = cross_tof_depth(taps, world.rays, world.camera.light_offset_m, fmod_hz)
    gt = world.depth_gt
    ok = np.isfinite(gt) & (taps.max(axis=0) < world.sensor.saturation_dn)
    if crop:
        ok &= paper_crop(gt.shape)
    return float(np.sqrt(np.mean((d[ok] - gt[ok]) ** 2)))


def mean_cross_rmse_m(sigma_t: float, scenes: Iterable[int] = TUNE_SCENES, width: int = 160,
                      height: int = 120, noise: bool = True, seed: int = 0,
                      truncate_at_surface: bool = False, crop: bool = True) -> float:
    """Mean over ``scenes`` of the per-scene cross-polarized depth RMSE [m] at ``sigma_t``."""
    vals = []
    for s in scenes:
        w = World.from_params(scene=s, fog="none", width=width, height=height, seed=seed,
                              noise=noise, sigma_t=sigma_t,
                              truncate_at_surface=truncate_at_surface)
        vals.append(cross_rmse_m(w, crop=crop))
    return float(np.mean(vals))


def solve_sigma(target_m: float, lo: float = 0.0, hi: float = 8.0, tol: float = 2e-3,
                **kw) -> float:
    """sigma_t [1/m] whose mean cross RMSE is ``target_m`` (bisection; the RMSE increases
    with sigma_t over this bracket)."""
    f_lo = mean_cross_rmse_m(lo, **kw) - target_m
    f_hi = mean_cross_rmse_m(hi, **kw) - target_m
    if f_lo > 0 or f_hi < 0:
        raise ValueError(f"target {target_m} m not bracketed by sigma_t in [{lo}, {hi}]")
    while hi - lo > tol * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        if mean_cross_rmse_m(mid, **kw) > target_m:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def table(fogs: Optional[Dict[str, float]] = None, **kw) -> Dict[str, float]:
    """{density: mean cross RMSE [m]} for ``fogs`` (default :data:`FOGS`)."""
    fogs = FOGS if fogs is None else fogs
    return {name: mean_cross_rmse_m(sig, **kw) for name, sig in fogs.items()}


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m politof_node.sim.tune", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--noiseless", action="store_true", help="no sensor noise")
    ap.add_argument("--truncate", action="store_true",
                    help="end the backscatter integral at the surface")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--full", action="store_true",
                    help="whole frame instead of the paper's centre crop")
    ap.add_argument("--solve", action="store_true",
                    help="find sigma_t per density matching the paper's Table 1")
    ap.add_argument("--sigma", type=float, nargs="*", help="RMSE at these sigma_t [1/m]")
    a = ap.parse_args(argv)
    kw = dict(width=a.width, height=a.height, noise=not a.noiseless, seed=a.seed,
              truncate_at_surface=a.truncate, crop=not a.full)
    print(f"cross-polarized ToF depth RMSE, mean over scenes {TUNE_SCENES[0]}-{TUNE_SCENES[-1]}, "
          f"{a.width}x{a.height}, {'full frame' if a.full else 'paper crop'}, "
          f"noise {'off' if a.noiseless else 'on'}, "
          f"truncate_at_surface={a.truncate}")
    if a.sigma:
        for s in a.sigma:
            print(f"  sigma_t = {s:6.3f} /m   RMSE = {100 * mean_cross_rmse_m(s, **kw):6.2f} cm")
        return 0
    if a.solve:
        print(f"{'density':8s} {'paper [cm]':>10s} {'sigma_t [1/m]':>14s} {'RMSE [cm]':>10s}")
        for name, target_cm in PAPER_CROSS_RMSE_CM.items():
            s = solve_sigma(target_cm / 100.0, **kw)
            print(f"{name:8s} {target_cm:10.2f} {s:14.3f} "
                  f"{100 * mean_cross_rmse_m(s, **kw):10.2f}")
        return 0
    print(f"{'density':8s} {'sigma_t [1/m]':>14s} {'RMSE [cm]':>10s} {'paper [cm]':>10s}")
    for name, sig in FOGS.items():
        rm = mean_cross_rmse_m(sig, **kw)
        paper = PAPER_CROSS_RMSE_CM.get(name)
        print(f"{name:8s} {sig:14.3f} {100 * rm:10.2f} "
              f"{'' if paper is None else f'{paper:10.2f}'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
