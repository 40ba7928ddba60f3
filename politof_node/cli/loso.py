"""Leave-one-scene-out benchmark of the glow removal on the realistic simulator (issue 15).

    python -m politof_node.cli.loso [--out out/loso] [--scenes 0-9] [--size 160x120]
                                    [--photons 200000] [--fit-psf] [--split] [--budget]
                                    [--gauge sigma|energy]

Captures of :mod:`politof_node.sim.realistic` (noisy, one frame per polarizer angle, 80 MHz),
every scene at none / thin / medium / thick, with the Monte Carlo's component tallies
(:func:`~politof_node.sim.realistic.cross_components`), are simulated once into ``--out``
(kept: a second run reads them). Then, for each scene with object pixels in turn (the
held-out one; a scene without object pixels, the empty chamber, is left out):

1. ``robust`` is calibrated by the documented protocol (docs/CALIBRATION.md) through the
   public functions: :func:`politof_node.calibration.alpha_scenes.calibrate_alpha_scenes`
   (``politof calibrate alpha --scenes``), then
   :func:`politof_node.calibration.robust.calibrate_robust` (``politof calibrate robust
   --no-alpha``), the chamber's walls named, on the foggy captures of the *other* scenes,
   with their geometric depth as the reference (a step that refuses writes nothing);
2. the glow PSF is fitted to the Monte Carlo's glow of the other scenes
   (:func:`politof_node.glowfit.fit_glow_psf`: physics, not depth errors), and ``robust`` with
   that PSF (``robust-glow``) is calibrated as in 1;
3. the held-out scene's four captures are scored: RMSE [cm] on its object pixels
   (:func:`politof_node.object_pixels.object_mask`) against the geometric depth, for ``cross``,
   ``polarimetric`` (uncalibrated: the shipped calibration), ``robust`` and ``robust-glow``.

It prints the RMSE per capture, the means per density with their ratio to cross, the issue's
targets (thick <= 1/3 of cross; thin and medium below cross; never worse than cross on any
capture, 2 % tolerance) and whether each holds, and the shares of the cross-frame light on
object pixels per density (direct / backscatter / glow / forward / interreflection, means over
scenes). ``--split`` renders every foggy capture again without sensor noise, and without
noise and without the glow effect (same Monte Carlo seed), and scores the folds' calibrated
``robust`` and ``robust-glow`` on them: what noise and glow add. ``--fit-psf`` fits the PSF
on all the scenes given and prints it (how :data:`politof_node.estimator.glow.MONTE_CARLO_PSF`
was made, on scenes 6-9), then stops. ``--budget`` adds the oracle error budget
(:func:`oracle_budget`: the noise-free cross light with each component removed exactly) and
the split of the calibrated methods' remaining error into backscatter, glow, forward,
interreflection, noise and the path corrections (:func:`error_attribution`). ``--gauge``
chooses the glow PSF's density gauge (:class:`~politof_node.estimator.glow.GlowPSF`).
Each step of the protocol runs once per fold (the alpha step's calibration serves both
methods), and the calibration's caches (:mod:`politof_node.calibration.robust_fit`) make a
fold 12-82 s of CPU.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

FOGS = ("none", "thin", "medium", "thick")
METHODS = ("cross", "polarimetric", "robust", "robust-glow")
FMOD_HZ = 80e6
#: "never worse than cross": within this factor of cross's RMSE
TOLERANCE = 1.02


@dataclass
class Item:
    """One capture with its tallies: ``surface``, ``glow`` cross-frame phasors (H, W)
    complex, ``path`` the true round-trip path [m], ``mask`` the scene's object pixels,
    ``shares`` {component: share of the cross-frame light on them}."""

    scene: int
    fog: str
    capture: object
    surface: np.ndarray
    glow: np.ndarray
    path: np.ndarray
    mask: np.ndarray
    shares: Dict[str, float]
    #: {component of :data:`~politof_node.sim.realistic.SHARES`: its noise-free cross-frame
    #: phasor (H, W) complex64 [e-/s per tap]} (None for tallies written before they were kept)
    parts: Optional[Dict[str, np.ndarray]] = None

    @property
    def name(self) -> str:
        return f"scene{self.scene:02d}_{self.fog}"


def _simulate(out: Path, scene: int, width: int, height: int, photons: int,
              seed: int) -> Dict[str, Item]:
    """The scene's four captures and tallies, simulated into ``out`` or read from there."""
    from ..capture import load_capture, save_capture
    from ..object_pixels import object_mask
    from ..sim.realistic import SHARES, RealisticWorld, cross_components
    items = {}
    mask = None
    for i, fog in enumerate(FOGS):
        stem = out / f"scene{scene:02d}_{fog}"
        cap_p, tal_p = stem.with_suffix(".npz"), Path(f"{stem}_tallies.npz")
        if cap_p.exists() and tal_p.exists():
            t = np.load(tal_p, allow_pickle=False)
            parts = ({k: t[f"z_{k}"] for k in SHARES} if all(f"z_{k}" in t for k in SHARES)
                     else None)
            items[fog] = Item(scene, fog, load_capture(cap_p), t["surface"], t["glow"],
                              t["path"], t["mask"], json.loads(str(t["shares"])), parts)
            mask = t["mask"]
            continue
        world = RealisticWorld.from_params(scene=scene, fog=fog, width=width, height=height,
                                           seed=seed + 1000 * scene + i, photons=photons,
                                           mc_freqs_hz=(FMOD_HZ,))
        if fog == "none":
            mask = object_mask(world, FMOD_HZ)
        cap = world.capture(angles_deg=(90.0, 0.0), fmod_hz=FMOD_HZ)
        parts = cross_components(world.expected_phasors(FMOD_HZ))
        surface = parts["direct"][1] + parts["forward"][1] + parts["interreflection"][1]
        total = sum(float(np.sum(parts[k][0][mask])) for k in SHARES)
        shares = {k: (float(np.sum(parts[k][0][mask])) / total if total > 0 else float("nan"))
                  for k in SHARES}
        zs = {k: parts[k][1].astype(np.complex64) for k in SHARES}
        save_capture(cap_p, cap)
        np.savez_compressed(tal_p, surface=surface.astype(np.complex64),
                            glow=parts["glow"][1].astype(np.complex64),
                            path=world.path_gt, mask=mask, shares=json.dumps(shares),
                            **{f"z_{k}": v for k, v in zs.items()})
        items[fog] = Item(scene, fog, cap, surface.astype(np.complex64),
                          parts["glow"][1].astype(np.complex64), world.path_gt, mask, shares,
                          zs)
    return items


def fit_psf(items: Sequence[Item], calib, settings, rs, gauge: str = "sigma"):
    """The glow PSF fitted to the tallies of foggy ``items``, with each capture's optical depth
    from its own robust state (options ``rs``, fog test off) and the density ``gauge``
    (:class:`~politof_node.estimator.glow.GlowPSF`). Returns (psf, unexplained)."""
    from ..estimator.glow import GlowPSF
    from ..estimator import estimate_state_robust
    from ..glowfit import GlowSample, fit_glow_psf
    from ..methods import make_context
    from ..units import phase_rad_from_path_m
    samples = []
    for it in items:
        ctx = make_context(it.capture, calib, settings)
        st = estimate_state_robust(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, calib,
                                   settings, rs.with_(fog_test=False))
        if not st.valid:
            continue
        phi_t = phase_rad_from_path_m(np.asarray(it.path, np.float64), FMOD_HZ)
        density = GlowPSF(gauge=gauge).density(st)
        tau = np.where(np.isfinite(phi_t), density * (phi_t - ctx.geometry.phi0), 0.0)
        samples.append(GlowSample(surface=it.surface.astype(np.complex128),
                                  glow=it.glow.astype(np.complex128),
                                  tau=np.maximum(tau, 0.0)))
    return fit_glow_psf(samples, gauge=gauge)


def _step(name, run, cal, log):
    """``run(cal)``'s calibration applied to ``cal``, or ``cal`` itself when the step refuses
    or doubts its fit (nothing written)."""
    from ..calibration.common import CalibrationError
    try:
        res = run(cal)
        if res.doubts:
            log(f"  calibrate {name} doubted ({'; '.join(res.doubts)}): nothing written")
            return cal, res
        return res.apply(cal), res                  # validated: a bad value is refused here
    except CalibrationError as e:
        log(f"  calibrate {name} refused ({e}): nothing written")
        return cal, None


def _uses(items: Sequence[Item]):
    return [(it.name, it.capture, it.capture.depth_gt) for it in items]


def _alpha_step(items: Sequence[Item], calib, settings, log):
    """``calibrate alpha --scenes`` on ``items`` (foggy captures, geometric depth as
    reference, the chamber's walls named): (calibration, result or None)."""
    from ..calibration.alpha_scenes import calibrate_alpha_scenes
    from ..calibration.scoring import WallPlane
    walls = [WallPlane.parse(w) for w in CHAMBER_WALLS]
    return _step("alpha", lambda c: calibrate_alpha_scenes(_uses(items), c, settings,
                                                           walls=walls), calib, log)


def _calibrated(items: Sequence[Item], cal_alpha, settings, rs, log):
    """(calibration, robust options, result or None) from ``calibrate robust --no-alpha`` on
    ``items`` after the alpha step (:func:`_alpha_step`, whose calibration ``cal_alpha`` is):
    the documented protocol (docs/CALIBRATION.md). A step that refuses or doubts its fit
    writes nothing: the calibration before it is kept."""
    from ..calibration.robust import calibrate_robust
    from ..calibration.scoring import WallPlane
    from ..estimator import robust_settings_for
    walls = [WallPlane.parse(w) for w in CHAMBER_WALLS]
    cal, res = _step("robust", lambda c: calibrate_robust(_uses(items), c, settings, rs=rs,
                                                          fit_alpha=False, walls=walls),
                     cal_alpha, log)
    return cal, robust_settings_for(cal), res


#: the chamber's side walls, floor and ceiling as ``--walls`` names them (docs/CALIBRATION.md)
CHAMBER_WALLS = ("x=-0.35", "x=0.35", "y=0.19", "y=-0.19")


def _rmse_cm(depth, it: Item) -> float:
    gt = it.capture.depth_gt
    ok = it.mask & np.isfinite(depth) & np.isfinite(gt)
    e = depth[ok] - gt[ok]
    return float(np.sqrt(np.mean(e * e)) * 100) if e.size else float("nan")


def _figures(res):
    """{quantity: [value, standard uncertainty or None, note]} of a step's result; None when
    the step refused (nothing written)."""
    if res is None:
        return None
    return {m.name: [m.value, m.sigma, m.note] for m in res.measured}


def run_fold(held: int, data: Dict[int, Dict[str, Item]], calib, settings, log=print,
             gauge: str = "sigma"):
    """Scores of the held-out scene's captures: {fog: {method: RMSE cm}} and the fold's
    constants."""
    from ..estimator import robust_settings_for
    from ..methods import get_method, make_context
    from ..methods.robust import run_robust
    # scenes without object pixels (the empty chamber) give the calibration nothing to score
    others = [it for s, per in data.items() if s != held and np.any(per["none"].mask)
              for f, it in per.items() if f != "none"]
    base = robust_settings_for(calib)
    cal_a, res_a = _alpha_step(others, calib, settings, log)
    cal_r, rs_r, res_r = _calibrated(others, cal_a, settings, base, log)
    psf, unexplained = fit_psf(others, cal_a, settings, base, gauge)
    cal_g, rs_g, res_g = _calibrated(others, cal_a, settings, base.with_(glow=psf), log)
    rs_g = rs_g.with_(glow=psf)
    scores = {}
    for fog, it in data[held].items():
        ctx = make_context(it.capture, calib, settings)
        row = {"cross": _rmse_cm(get_method("cross")(ctx).depth, it),
               "polarimetric": _rmse_cm(get_method("polarimetric")(ctx).depth, it),
               "robust": _rmse_cm(run_robust(make_context(it.capture, cal_r, settings),
                                             rs_r).depth, it),
               "robust-glow": _rmse_cm(run_robust(make_context(it.capture, cal_g, settings),
                                                  rs_g).depth, it)}
        scores[fog] = row
    consts = {"alpha": _figures(res_a),
              "robust": {"alpha": cal_r.alpha, "k0_in_fog": cal_r.k0_in_fog,
                         "delay": list(cal_r.forward_delay_coeffs_m),
                         "fit": _figures(res_r)},
              "robust-glow": {"alpha": cal_g.alpha, "k0_in_fog": cal_g.k0_in_fog,
                              "delay": list(cal_g.forward_delay_coeffs_m),
                              "fit": _figures(res_g),
                              "psf": {"coeffs": list(psf.coeffs), "tau_max": psf.tau_max,
                                      "radius_px_vga": psf.radius_px_vga,
                                      "gauge": psf.gauge,
                                      "unexplained": unexplained}}}
    consts["calibrations"] = {"robust": (cal_r, rs_r), "robust-glow": (cal_g, rs_g)}
    return scores, consts


def error_split(held: int, fog: str, mask, fold, settings, width: int, height: int,
                photons: int, seed: int) -> Dict[str, Dict[str, float]]:
    """{method: {'noisy', 'noise-free', 'noise-free, no glow'}} RMSE [cm] of the fold's
    calibrated ``robust`` and ``robust-glow`` on the held-out capture rendered again without
    sensor noise, and without sensor noise and without the glow effect (the same Monte Carlo
    seed): what noise and glow add to the error."""
    from ..methods import make_context
    from ..methods.robust import run_robust
    from ..sim.realistic import EFFECTS, RealisticWorld
    i = FOGS.index(fog)
    caps = {}
    for label, eff in (("noise-free", EFFECTS), ("noise-free, no glow", EFFECTS - {"glow"})):
        w = RealisticWorld.from_params(scene=held, fog=fog, width=width, height=height,
                                       seed=seed + 1000 * held + i, photons=photons,
                                       noise=False, effects=eff, mc_freqs_hz=(FMOD_HZ,))
        caps[label] = w.capture(angles_deg=(90.0, 0.0), fmod_hz=FMOD_HZ)
    out = {}
    for m, (cal, rs) in fold["calibrations"].items():
        row = {}
        for label, cap in caps.items():
            d = run_robust(make_context(cap, cal, settings), rs).depth
            ok = mask & np.isfinite(d) & np.isfinite(cap.depth_gt)
            e = d[ok] - cap.depth_gt[ok]
            row[label] = float(np.sqrt(np.mean(e * e)) * 100) if e.size else float("nan")
        out[m] = row
    return out


#: the oracle's exact removals: (label, components removed from the noise-free cross light)
ORACLE_REMOVALS = (
    ("all light (noise-free cross)", ()),
    ("- backscatter", ("backscatter",)),
    ("- glow", ("glow",)),
    ("- forward", ("forward",)),
    ("- interreflection", ("interreflection",)),
    ("- backscatter - glow", ("backscatter", "glow")),
    ("- every fog component (direct + interreflection)", ("backscatter", "glow", "forward")),
    ("direct only", ("backscatter", "glow", "forward", "interreflection")),
)


def _depth_of_phasor(z, geometry) -> np.ndarray:
    """Depth [m] (H, W) of noise-free phasors ``z`` (true path phase: the simulator's
    sensor has no phase offset) through the capture's geometry."""
    return np.asarray(geometry.depth_from_phase(geometry.unwrap_phase(z)), np.float64)


def oracle_budget(it: Item, calib, settings) -> Dict[str, float]:
    """{removal label of :data:`ORACLE_REMOVALS`: RMSE [cm] on the object pixels against the
    geometric depth} of the depth of the noise-free cross-frame light (the Monte Carlo's
    tallies) with those components removed exactly: what is left when an estimator removes
    each component perfectly, and nothing else."""
    from ..methods import make_context
    g = make_context(it.capture, calib, settings).geometry
    out = {}
    for label, removed in ORACLE_REMOVALS:
        z = sum(it.parts[k].astype(np.complex128) for k in it.parts if k not in removed)
        out[label] = _rmse_cm(_depth_of_phasor(z, g), it)
    return out


#: the terms of :func:`error_attribution`, in the order they are printed
TERMS = ("backscatter", "glow", "forward", "interreflection", "noise", "corrections")


def error_attribution(it: Item, cal, rs, settings) -> Dict[str, object]:
    """What the estimator's remaining depth error on the object pixels is made of.

    The estimator's target phasor is ``x = m - A u - g_hat`` (the cross phasor, its
    backscatter estimate, its glow estimate when ``rs.glow``); the true one is ``k d`` (the
    direct light of the tallies, ``k`` the complex factor from e-/s to the frame's DN,
    fitted over the object pixels). ``x - k d`` is exactly the sum of the terms: backscatter
    left (``k b - A u``), glow left (``k g - g_hat``), forward light (``k f``),
    interreflections (``k i``) and noise (``m - k z``, z every component). The phase error
    ``delta = angle(x / (k d))`` has ``tan(delta) = sum_j Im(t_j conj(k d)) / Re(x conj(k
    d))``: each term's share of it is its part of the sum in the numerator, which adds up to
    delta exactly; its depth error is that phase times the depth's slope in phase. The
    ``corrections`` term is what the path corrections (forward delay, wiggling) add after
    the phase. Returns {term: (RMSE [cm], mean [cm])} of each term on the object pixels,
    ``total`` the estimator's own, ``sum`` that of the terms' sum (equal to ``total`` but for
    the depth's curvature in phase), ``k`` (|k|, arg k [rad]), ``noise_relative`` the noise
    term's power over the frame's."""
    from ..estimator import RobustDescatterer, estimate_state_robust
    from ..methods import make_context
    ctx = make_context(it.capture, cal, settings)
    g = ctx.geometry
    cross = ctx.pair.cross
    st = estimate_state_robust(ctx.pair.parallel, cross, g, ctx.calib, ctx.settings, rs)
    d = RobustDescatterer(g, ctx.calib, ctx.settings, rs)
    d.set_state(st)
    out = d.descatter(cross, confidence=False)
    m = cross.z.astype(np.complex128)
    x = out.amplitude.astype(np.float64) * np.exp(1j * out.phase.astype(np.float64))
    Au = np.zeros_like(m)
    if d.active:
        Au = out.backscatter_amplitude * np.exp(1j * out.backscatter_phase.astype(np.float64))
    g_hat = m - Au - x                                   # 0 without glow removal
    P = {k: v.astype(np.complex128) for k, v in it.parts.items()}
    z = sum(P.values())
    gt = it.capture.depth_gt
    mask = it.mask & np.isfinite(out.depth) & np.isfinite(gt)
    k = complex(np.sum(m[mask] * np.conj(z[mask])) / np.sum(np.abs(z[mask]) ** 2))
    kd = k * P["direct"]
    terms = {"backscatter": k * P["backscatter"] - Au, "glow": k * P["glow"] - g_hat,
             "forward": k * P["forward"], "interreflection": k * P["interreflection"],
             "noise": m - k * z}
    phi_d = g.phase_from_depth(np.where(np.isfinite(gt), gt, 1.0))
    eps = 1e-3
    slope = (np.asarray(g.depth_from_phase(phi_d + eps), np.float64)
             - np.asarray(g.depth_from_phase(phi_d - eps), np.float64)) / (2 * eps)
    inphase = np.real(x * np.conj(kd))
    delta = np.angle(x * np.conj(kd))
    with np.errstate(divide="ignore", invalid="ignore"):    # pixels off the mask: NaN
        scale = np.where(np.abs(delta) > 1e-9, delta / np.tan(delta), 1.0) / inphase
        res = {n: np.imag(r * np.conj(kd)) * scale * slope for n, r in terms.items()}
    res["corrections"] = out.depth - np.asarray(g.depth_from_phase(out.phase), np.float64)
    stats = (lambda e: (float(np.sqrt(np.mean(e[mask] ** 2)) * 100),
                        float(np.mean(e[mask]) * 100)))
    rel = float(np.sqrt(np.sum(np.abs(terms["noise"][mask]) ** 2)
                        / np.sum(np.abs(m[mask]) ** 2)))
    return {**{n: stats(res[n]) for n in TERMS}, "total": stats(out.depth - gt),
            "sum": stats(sum(res[n] for n in TERMS)), "k": (abs(k), float(np.angle(k))),
            "noise_relative": rel}


def summarize(scores: Dict[int, Dict[str, Dict[str, float]]]):
    """({fog: {method: mean RMSE}}, [(target, holds, detail)])."""
    mean = {f: {m: float(np.mean([scores[s][f][m] for s in scores])) for m in METHODS}
            for f in FOGS}
    checks = []
    for m in ("robust", "robust-glow"):
        r = mean["thick"][m] / mean["thick"]["cross"]
        checks.append((f"{m}: thick <= 1/3 of cross", r <= 1 / 3, f"{r:.2f}"))
        for f in ("thin", "medium"):
            r = mean[f][m] / mean[f]["cross"]
            checks.append((f"{m}: {f} below cross", r < 1, f"{r:.2f}"))
        worse = [f"scene{s:02d}_{f} {scores[s][f][m] / scores[s][f]['cross']:.3f}"
                 for s in scores for f in FOGS
                 if not scores[s][f][m] <= TOLERANCE * scores[s][f]["cross"]]
        checks.append((f"{m}: never worse than cross (2 %)", not worse,
                       ", ".join(worse) if worse else "every capture"))
    return mean, checks


def _scenes(text: str) -> List[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(v) for v in text.split(",")]


def main(argv=None) -> int:
    from ..config import load_calibration, load_settings
    from ..estimator import robust_settings_for
    from .args import size_wxh
    ap = argparse.ArgumentParser(prog="politof loso", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/loso", help="captures and results directory")
    ap.add_argument("--scenes", default="0-9", help="e.g. 0-9 or 0,2,5")
    ap.add_argument("--size", type=size_wxh, default=(160, 120))
    ap.add_argument("--photons", type=int, default=200_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fit-psf", action="store_true",
                    help="fit the glow PSF on every scene given, print it and stop")
    ap.add_argument("--gauge", default="sigma", choices=("sigma", "energy"),
                    help="the glow PSF's density gauge (GlowPSF.gauge): the state's sigma "
                         "(default) or its polarized backscatter energy")
    ap.add_argument("--budget", action="store_true",
                    help="also the oracle error budget (the noise-free cross light with each "
                         "component removed exactly) and the split of the calibrated "
                         "methods' remaining error into backscatter, glow, forward, "
                         "interreflection, noise and the path corrections")
    ap.add_argument("--split", action="store_true",
                    help="also render every foggy capture without sensor noise, and without "
                         "noise and glow, and score the calibrated methods on them")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    calib, settings = load_calibration(), load_settings()
    scenes = _scenes(a.scenes)
    data = {}
    for s in scenes:
        data[s] = _simulate(out, s, a.size[0], a.size[1], a.photons, a.seed)
        print(f"scene {s}: captures ready", flush=True)
    if a.fit_psf:
        items = [it for per in data.values() for f, it in per.items() if f != "none"]
        psf, unexplained = fit_psf(items, calib, settings, robust_settings_for(calib),
                                   a.gauge)
        print(f"glow PSF on scenes {a.scenes}: coeffs {[round(c, 4) for c in psf.coeffs]}, "
              f"tau_max {psf.tau_max:.3f}, radius {psf.radius_px_vga:g} px at VGA; "
              f"{100 * unexplained:.1f} % of the glow power unexplained")
        return 0
    scored = [s for s in scenes if np.any(data[s]["none"].mask)]
    for s in sorted(set(scenes) - set(scored)):
        print(f"scene {s}: no object pixels (left out)")
    scores, consts = {}, {}
    for s in scored:
        t0 = time.process_time()
        scores[s], consts[s] = run_fold(s, data, calib, settings, gauge=a.gauge)
        consts[s]["cpu_s"] = time.process_time() - t0
        print(f"fold {s} ({consts[s]['cpu_s']:.0f} s CPU): " + "; ".join(
            f"{f} " + " ".join(f"{scores[s][f][m]:.2f}" for m in METHODS) for f in FOGS),
            flush=True)
    split = {}
    if a.split:
        for s in scored:
            for f in FOGS[1:]:
                split.setdefault(f, []).append(error_split(
                    s, f, data[s][f].mask, consts[s], settings, a.size[0], a.size[1],
                    a.photons, a.seed))
    budget, attribution = {}, {}
    if a.budget:
        for s in scored:
            for f in FOGS:
                it = data[s][f]
                if it.parts is None:
                    raise SystemExit(f"{it.name}: its tallies predate the components; "
                                     "simulate again into an empty --out")
                budget.setdefault(f, []).append(oracle_budget(it, calib, settings))
                for m_, (cal, rs) in consts[s]["calibrations"].items():
                    attribution.setdefault(f, {}).setdefault(m_, []).append(
                        error_attribution(it, cal, rs, settings))
    for s in scored:
        consts[s].pop("calibrations")
    mean, checks = summarize(scores)
    print("\nRMSE [cm] on object pixels against the geometric depth, leave one scene out")
    print("| capture | " + " | ".join(METHODS) + " | robust-glow / cross |")
    print("|---|" + "---|" * (len(METHODS) + 1))
    for s in scored:
        for f in FOGS:
            r = scores[s][f]
            print(f"| scene{s:02d}_{f} | " + " | ".join(f"{r[m]:.2f}" for m in METHODS)
                  + f" | {r['robust-glow'] / r['cross']:.2f} |")
    print("\nMean over scenes")
    print("| density | " + " | ".join(METHODS) + " | robust / cross | robust-glow / cross |")
    print("|---|" + "---|" * (len(METHODS) + 2))
    for f in FOGS:
        r = mean[f]
        print(f"| {f} | " + " | ".join(f"{r[m]:.2f}" for m in METHODS)
              + f" | {r['robust'] / r['cross']:.2f} | {r['robust-glow'] / r['cross']:.2f} |")
    print("\nTargets")
    for what, ok, detail in checks:
        print(f"- {what}: {'yes' if ok else 'NO'} ({detail})")
    from ..sim.realistic import SHARES
    print("\nShares of the cross-frame light on object pixels (Monte Carlo, mean over scenes)")
    print("| density | " + " | ".join(SHARES) + " |")
    print("|---|" + "---|" * len(SHARES))
    for f in FOGS:
        print(f"| {f} | " + " | ".join(
            f"{np.mean([data[s][f].shares[k] for s in scored]):.3f}" for k in SHARES) + " |")
    split_mean = {}
    if split:
        print("\nWhat noise and glow add (mean RMSE [cm] over scenes, the same calibrations)")
        print("| density | method | noisy | noise-free | noise-free, no glow |")
        print("|---|---|---|---|---|")
        for f, rows in split.items():
            for m in ("robust", "robust-glow"):
                v = {k: float(np.mean([r[m][k] for r in rows]))
                     for k in ("noise-free", "noise-free, no glow")}
                v["noisy"] = mean[f][m]
                split_mean.setdefault(f, {})[m] = v
                print(f"| {f} | {m} | {v['noisy']:.2f} | {v['noise-free']:.2f} | "
                      f"{v['noise-free, no glow']:.2f} |")
    budget_mean, attribution_mean = {}, {}
    if budget:
        print("\nOracle: RMSE [cm] of the noise-free cross light with components removed "
              "exactly (Monte Carlo tallies, object pixels, geometric depth, mean over scenes)")
        labels = [lab for lab, _ in ORACLE_REMOVALS]
        print("| removed | " + " | ".join(FOGS) + " |")
        print("|---|" + "---|" * len(FOGS))
        for lab in labels:
            budget_mean[lab] = {f: float(np.mean([b[lab] for b in budget[f]])) for f in FOGS}
            print(f"| {lab} | " + " | ".join(f"{budget_mean[lab][f]:.2f}" for f in FOGS) + " |")
        print("\nThe calibrated methods' remaining error by term: RMSE [cm] (mean [cm]) of "
              "each term alone, mean over scenes")
        cols = ("total", "sum") + TERMS
        print("| density | method | " + " | ".join(cols) + " |")
        print("|---|---|" + "---|" * len(cols))
        for f in FOGS:
            for m_, rows in attribution[f].items():
                v = {c: [float(np.mean([r[c][j] for r in rows])) for j in (0, 1)] for c in cols}
                attribution_mean.setdefault(f, {})[m_] = v
                print(f"| {f} | {m_} | " + " | ".join(
                    f"{v[c][0]:.2f} ({v[c][1]:+.2f})" for c in cols) + " |")
        ks = [r["k"][1] for f in FOGS for rows in attribution[f].values() for r in rows]
        print(f"(frame/tally factor: arg k within {min(ks):+.4f} .. {max(ks):+.4f} rad)")
    (out / "loso.json").write_text(json.dumps(
        {"scores": {str(s): v for s, v in scores.items()}, "mean": mean,
         "constants": {str(s): v for s, v in consts.items()},
         "checks": [list(c) for c in checks], "split": split_mean,
         "budget": budget_mean, "attribution": attribution_mean,
         "shares": {f: {k: float(np.mean([data[s][f].shares[k] for s in scored]))
                        for k in SHARES} for f in FOGS}}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
