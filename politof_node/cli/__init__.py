"""``politof``: the command-line tool over the pure core (no ROS needed).

    politof simulate --scene 2 --fog thick --out cap.npz
    politof simulate-set --out data/eval
    politof process cap.npz --out out/ [--config calibration.yaml] [--method polarimetric]
    politof evaluate data/eval --out out/eval [--methods polarimetric,cross]
    politof bench
    politof demo --out out/demo
    politof methods
    politof devices | stage status|home|move DEG | capture --angles 90,0 --out cap.npz
    politof calibrate intrinsics|phase|light-offset|k0|fog-geometry|alpha|polarizer-zero ...
    politof realistic-set | ablation   (realistic fog: docs/REALISTIC_FOG.md)

Every subcommand prints what it wrote; errors in inputs are reported in one line naming the
problem, with exit status 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np

from ..capture import CaptureError, inspect_capture, load_capture, save_capture
from ..config import ConfigError, load_calibration, load_settings
from .args import capture_files, float_list, size_wxh

DEFAULT_FOGS = ("thin", "medium", "thick")


def _progress(it, **kw):
    try:
        from tqdm import tqdm
    except ImportError:                      # tqdm is in requirements; stay usable without it
        return it
    return tqdm(it, file=sys.stderr, dynamic_ncols=True, **kw)


# -- simulate ------------------------------------------------------------------------------

def _simulate_one(scene: int, fog: str, size, angles, fmods, seed: int, noise: bool):
    from ..sim import simulate
    f = fmods[0] if len(fmods) == 1 else np.asarray(fmods)
    return simulate(scene=scene, fog=fog, width=size[0], height=size[1], angles_deg=tuple(angles),
                    fmod_hz=f, seed=seed, noise=noise)


def cmd_simulate(a) -> int:
    cap = _simulate_one(a.scene, a.fog, a.size, a.angles, a.fmod, a.seed, not a.no_noise)
    p = save_capture(a.out, cap)
    print(f"wrote {p}: scene {a.scene}, fog {a.fog}, {cap.taps.shape} taps")
    return 0


def cmd_simulate_set(a) -> int:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(s, f) for s in range(a.scenes) for f in a.fogs]
    for s, f in _progress(jobs, desc="simulate", unit="capture"):
        cap = _simulate_one(s, f, a.size, a.angles, a.fmod, a.seed + 1000 * s, not a.no_noise)
        save_capture(out / f"scene{s:02d}_{f}.npz", cap)
    print(f"wrote {len(jobs)} captures to {out}")
    return 0


# -- process -------------------------------------------------------------------------------

def _color(depth, lo=None, hi=None):
    import cv2
    d = np.asarray(depth, np.float64)
    ok = np.isfinite(d)
    if lo is None:
        lo, hi = (np.percentile(d[ok], 1), np.percentile(d[ok], 99)) if ok.any() else (0.0, 1.0)
    x = np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
    img = cv2.applyColorMap((np.nan_to_num(x) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~ok] = 0
    return img


def write_outputs(out_dir, cap, out, geometry, dehazed=None) -> List[Path]:
    """Write a method's outputs with file names that say what and in which unit."""
    import cv2
    from ..geometry import write_ply
    from ..units import depth_m_to_mm_u16
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    written: List[Path] = []

    def npy(name, arr):
        p = d / name
        np.save(p, arr)
        written.append(p)

    def png(name, img):
        p = d / name
        cv2.imwrite(str(p), img)
        written.append(p)

    npy("depth_m.npy", out.depth)
    png("depth_mm.png", depth_m_to_mm_u16(out.depth))
    png("depth_color.png", _color(out.depth))
    if out.confidence is not None:
        npy("confidence.npy", out.confidence)
        png("confidence.png", (np.clip(out.confidence, 0, 1) * 255).astype(np.uint8))
    if out.amplitude is not None:
        npy("amplitude_dn.npy", out.amplitude)
    if out.flags is not None:
        npy("flags.npy", out.flags)
    units = {"backscatter_amplitude": "_dn", "backscatter_phase": "_rad", "sigma": "_per_rad"}
    for name, img in out.images.items():
        npy(f"{name}{units.get(name, '')}.npy", img)
        if name == "backscatter_amplitude":
            png("backscatter_amplitude_color.png", _color(img))
    if cap.depth_gt is not None:
        err = out.depth - cap.depth_gt
        npy("depth_error_m.npy", err.astype(np.float32))
        png("depth_error_color.png", _color(err, -0.1, 0.1))
    if dehazed is not None:
        npy("dehazed_intensity_dn.npy", dehazed.radiance)
        npy("dehaze_beta_z.npy", dehazed.beta_z)
        npy("dehaze_bounded.npy", dehazed.bounded)
    pts = geometry.points(out.depth)
    p = d / "points.ply"
    write_ply(p, pts, out.amplitude)
    written.append(p)
    if out.state is not None:
        p = d / "scattering_state.json"
        p.write_text(json.dumps(out.state.scalars(), indent=1))
        written.append(p)
    return written


def cmd_process(a) -> int:
    from ..dehaze import dehaze
    from ..evaluate import depth_metrics
    from ..methods import get_method, make_context
    from ..sensor_constants import resolve as resolve_sensor_constants
    cal = load_calibration(a.config)
    st = load_settings(a.settings)
    cap = load_capture(a.capture)
    ctx = make_context(cap, cal, st)
    out = get_method(a.method)(ctx)
    dh = None
    if ctx.pair.parallel is not None:
        dh = dehaze(ctx.pair.parallel.s, ctx.pair.cross.s, st.dehaze_P, st.dehaze_A_inf)
    files = write_outputs(a.out, cap, out, ctx.geometry, dh)
    print(f"{a.method}: wrote {len(files)} files to {a.out}")
    print(f"  {resolve_sensor_constants(cap.meta, cal, st).line()}")
    if out.state is not None:
        s = out.state
        print(f"  scattering state: sigma {s.sigma:.4f}/rad, sigma_i {s.sigma_i:.4f}/rad, "
              f"valid {100 * s.valid_fraction:.1f} % of pixels")
    if cap.depth_gt is not None:
        m = depth_metrics(out.depth, cap.depth_gt)
        print(f"  against depth_gt: RMSE {m.rmse_cm:.2f} cm, rel {m.rel_error:.4f}, "
              f"std {m.std_cm:.2f} cm, coverage {100 * m.coverage:.1f} %")
    return 0


# -- evaluate ------------------------------------------------------------------------------

def cmd_evaluate(a) -> int:
    from ..evaluate import (evaluate_capture, full_report, plot_depth_and_error,
                           plot_error_vs_density, summarize, write_results)
    cal = load_calibration(a.config)
    st = load_settings(a.settings)
    files = capture_files(a.captures)
    for p in files:                  # every file's headers before anything is written
        inspect_capture(p)
    out = Path(a.out)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for p in _progress(files, desc="evaluate", unit="capture"):
        cap = load_capture(p)
        r, depths = evaluate_capture(cap, p.stem, a.methods, cal, st, keep_depth=True,
                                     region=a.region)
        rows.extend(r)
        plot_depth_and_error(cap.depth_gt, depths, fig_dir / f"{p.stem}_depth_error.png", title=p.stem)
    paths = write_results(rows, out)
    summary = summarize(rows)
    for r in rows:
        if r.skipped:
            print(f"skipped {r.method} on {r.capture}: {r.skipped}", file=sys.stderr)
    plot_error_vs_density(summary, fig_dir / "rmse_vs_density.png")
    print(full_report(summary))
    print(f"\nwrote {paths['markdown']}, {paths['summary_csv']}, {paths['rows_csv']} and {fig_dir}/")
    return 0


# -- demo ----------------------------------------------------------------------------------

def cmd_demo(a) -> int:
    from ..evaluate import evaluate_capture, full_report, plot_depth_and_error, summarize
    from ..methods import make_context, run_method
    cal = load_calibration(a.config)
    st = load_settings(a.settings)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    last = None
    for fog in _progress(list(a.fogs), desc="demo", unit="capture"):
        cap = _simulate_one(a.scene, fog, a.size, (90.0, 0.0), [80e6], a.seed, True)
        r, depths = evaluate_capture(cap, f"scene{a.scene}_{fog}", ["cross", "polarimetric"], cal, st,
                                     keep_depth=True, region="paper")
        rows.extend(r)
        plot_depth_and_error(cap.depth_gt, depths, out / f"depth_error_{fog}.png",
                             title=f"scene {a.scene}, {fog} fog")
        last = (cap, fog)
    cap, fog = last
    ctx = make_context(cap, cal, st)
    res = run_method("polarimetric", cap, cal, st)
    files = write_outputs(out / f"polarimetric_{fog}", cap, res, ctx.geometry)
    print(full_report(summarize(rows)))
    print(f"\nwrote depth/error figures to {out}/ and {len(files)} outputs "
          f"(depth PNG, error map, points.ply) to {out / f'polarimetric_{fog}'}/")
    return 0


# -- bench ---------------------------------------------------------------------------------

def cmd_bench(a) -> int:
    from .speed import run_bench
    return run_bench(width=a.size[0], height=a.size[1], repeat=a.repeat,
                     adam_pixels=a.adam_pixels, one_core=not a.all_cores)


def cmd_methods(a) -> int:
    from ..methods import available_methods
    for name, desc in available_methods().items():
        print(f"{name:24s} {desc}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="politof", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    def common_config(p):
        p.add_argument("--config", "--calibration", dest="config", default=None,
                       help="calibration YAML (default config/calibration.yaml); its k0_in_fog "
                            "and forward_delay_* fields feed the robust* methods")
        p.add_argument("--settings", default=None, help="estimator YAML (default config/processing.yaml)")

    def sim_args(p):
        p.add_argument("--size", type=size_wxh, default=(640, 480), help="WxH (default 640x480)")
        p.add_argument("--angles", type=float_list, default=[90.0, 0.0], help="polarizer angles [deg]")
        p.add_argument("--fmod", type=float_list, default=[80e6],
                       help="modulation frequency [Hz], comma list for a multi-frequency capture")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--no-noise", action="store_true", help="noiseless sensor")

    p = sub.add_parser("simulate", help="simulate one foggy capture with ground truth")
    p.add_argument("--scene", type=int, default=0)
    p.add_argument("--fog", default="thick")
    p.add_argument("--out", required=True)
    sim_args(p)
    p.set_defaults(fn=cmd_simulate)

    p = sub.add_parser("simulate-set", help="simulate scenes x fog densities into a directory")
    p.add_argument("--out", required=True)
    p.add_argument("--scenes", type=int, default=6)
    p.add_argument("--fogs", type=lambda s: s.split(","), default=list(DEFAULT_FOGS))
    sim_args(p)
    p.set_defaults(fn=cmd_simulate_set)

    p = sub.add_parser("process", help="run a method on a capture, write depth/confidence/cloud")
    p.add_argument("capture")
    p.add_argument("--out", required=True)
    p.add_argument("--method", default="polarimetric")
    common_config(p)
    p.set_defaults(fn=cmd_process)

    p = sub.add_parser("evaluate", help="accuracy tables and figures over captures with depth_gt")
    p.add_argument("captures", nargs="+", help="capture files or directories of them")
    p.add_argument("--out", required=True)
    p.add_argument("--methods", type=lambda s: s.split(","), default=["cross", "polarimetric"])
    p.add_argument("--region", choices=["paper", "full"], default="paper",
                   help="score on the seed paper's 380x240 centre crop (default) or the full frame")
    common_config(p)
    p.set_defaults(fn=cmd_evaluate)

    p = sub.add_parser("demo", help="offline demo: simulate, descatter, write pictures and a table")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--scene", type=int, default=0)
    p.add_argument("--fogs", type=lambda s: s.split(","), default=list(DEFAULT_FOGS))
    p.add_argument("--size", type=size_wxh, default=(640, 480))
    p.add_argument("--seed", type=int, default=0)
    common_config(p)
    p.set_defaults(fn=cmd_demo)

    p = sub.add_parser("bench", help="speed of the estimator at VGA on one core")
    p.add_argument("--size", type=size_wxh, default=(640, 480))
    p.add_argument("--repeat", type=int, default=50)
    p.add_argument("--adam-pixels", type=int, default=2000,
                   help="pixels on which the table and Adam sigma fits are timed side by side")
    p.add_argument("--all-cores", action="store_true", help="do not pin to one core")
    p.set_defaults(fn=cmd_bench)

    p = sub.add_parser("methods", help="list the available depth methods")
    p.set_defaults(fn=cmd_methods)

    from ..devices.commands import add_commands
    add_commands(sub)
    from .calibrate import add_commands as add_calibration_commands
    add_calibration_commands(sub)
    from .ablation import add_commands as add_robust_commands
    add_robust_commands(sub)
    return ap


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    from ..devices.errors import DeviceError
    try:
        return int(args.fn(args) or 0)
    except (CaptureError, ConfigError, ValueError, DeviceError, OSError) as e:
        print(f"politof {args.command}: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
