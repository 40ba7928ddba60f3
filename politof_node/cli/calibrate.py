"""``politof calibrate <procedure>``: every constant of the calibration file measured from
captures (docs/CALIBRATION.md has the procedures, the captures each needs and the order).

    politof calibrate intrinsics board*.npz --squares 9x7 --square 0.03 --out config/camera_info.yaml
    politof calibrate phase flat*.npz --distances 0.35,0.45,0.55,0.65,0.75 --out calibration.yaml
    politof calibrate light-offset flat*.npz --distances 0.35,0.45,0.55,0.65,0.75 --out calibration.yaml
    politof calibrate k0 dark*.npz --out calibration.yaml
    politof calibrate fog-geometry --start 0.30 --end 1.0 --out calibration.yaml
    politof calibrate alpha fog*.npz --reference ref*.npz --out calibration.yaml
    politof calibrate alpha --scenes fog_scene*.npz --reference depth*.npy --out calibration.yaml
    politof calibrate polarizer-zero sweep.npz --out calibration.yaml
    politof calibrate noise static*.npz --out calibration.yaml
    politof calibrate robust fog*.npz --reference ref*.npz --out calibration.yaml

Each procedure reads the calibration the captures are interpreted with from ``--out`` when
it exists (else ``--config``, default config/calibration.yaml), changes only its own keys,
keeps every other line and comment, and prints what it measured with its uncertainty. A
procedure that cannot determine its constant from the captures, or doubts its own fit (k0
from a capture through fog), says why on stderr and writes nothing (exit status 2);
``--force`` writes a doubted fit. Warnings go to stderr. ``--dry-run`` measures and prints
without writing. The calibration file is replaced atomically, the previous one kept as
``<name>.bak``.
"""
from __future__ import annotations

import sys
from pathlib import Path

from ..calibration.common import CalibrationError, Result, load_base, update_calibration_file
from ..capture import load_capture
from .args import capture_files, float_list, size_wxh


def _captures(paths) -> list:
    """Captures from files and directories (every ``*.npz`` in a directory, sorted)."""
    return [load_capture(p) for p in capture_files(paths)]


def _report(result: Result) -> None:
    """What was measured on stdout, the warnings on stderr."""
    print(result.report(warnings=False))
    for line in result.warning_lines():
        print(line, file=sys.stderr)


def _finish(a, result: Result) -> int:
    """Print the result (warnings on stderr) and write its keys into ``--out`` (unless
    ``--dry-run``, or the procedure doubts its fit and ``--force`` is not given)."""
    if result.doubts and not a.force:
        raise CalibrationError(result.procedure, f"{'; '.join(result.doubts)}: {a.out} not "
                                                 "written (--force writes it anyway)")
    _report(result)
    if a.dry_run:
        print(f"dry run: {a.out} not written")
        return 0
    update_calibration_file(a.out, result.updates, a.config, result.procedure)
    keys = ", ".join(result.updates)
    print(f"wrote {a.out}: {keys}")
    return 0


def cmd_intrinsics(a) -> int:
    from ..camera_info import save_camera_info
    from ..calibration.intrinsics import Board, calibrate_intrinsics
    out = Path(a.out)
    if out.exists():
        import yaml
        try:
            old = yaml.safe_load(out.read_text()) or {}
        except yaml.YAMLError:
            old = {}
        if isinstance(old, dict) and "k0" in old and "camera_matrix" not in old:
            raise ValueError(f"{out} is a calibration file, not a camera_info YAML; intrinsics "
                             "are written to a camera_info file (e.g. config/camera_info.yaml)")
    caps = _captures(a.captures)
    board = Board(a.board, a.squares, a.square, a.marker, a.dictionary)
    calib = load_base(None, a.config)
    r = calibrate_intrinsics(caps, calib, board, fix_k3=not a.free_k3)
    _report(r)
    if a.dry_run:
        print(f"dry run: {a.out} not written")
        return 0
    W, H = r.details["size"]
    header = (f"Intrinsics of the politof camera at {W}x{H}, measured by `politof calibrate "
              f"intrinsics`\nfrom {len(r.details['views'])} views of a {board.kind} "
              f"({board.squares[0]}x{board.squares[1]} squares of {board.square_m} m); "
              f"reprojection rms {r.details['rms_px']:.3f} px.")
    p = save_camera_info(a.out, r.details["K"], r.details["dist"], W, H, a.camera_name, header)
    print(f"wrote {p}: camera_matrix, distortion_coefficients ({W}x{H})")
    return 0


def cmd_phase(a) -> int:
    from ..calibration.phase import calibrate_phase
    calib = load_base(a.out, a.config)
    r = calibrate_phase(_captures(a.captures), calib, a.distances, wiggle=not a.no_wiggle,
                        wiggle_step_m=a.wiggle_step, fmod_hz=a.fmod)
    return _finish(a, r)


def cmd_light_offset(a) -> int:
    from ..calibration.light_offset import calibrate_light_offset
    calib = load_base(a.out, a.config)
    r = calibrate_light_offset(_captures(a.captures), calib, a.distances, fit_z=a.fit_z,
                               fit_tilt=not a.no_tilt, fmod_hz=a.fmod)
    return _finish(a, r)


def cmd_k0(a) -> int:
    from ..calibration.k0 import calibrate_k0
    calib = load_base(a.out, a.config)
    return _finish(a, calibrate_k0(_captures(a.captures), calib, min_snr=a.min_snr))


def cmd_fog_geometry(a) -> int:
    from ..calibration.fog_geometry import calibrate_fog_geometry
    calib = load_base(a.out, a.config)
    sc = load_capture(a.start_capture) if a.start_capture else None
    ec = load_capture(a.end_capture) if a.end_capture else None
    r = calibrate_fog_geometry(calib, a.start, a.end, a.kind, sc, ec, a.no_end, a.pupil)
    return _finish(a, r)


def _walls(a) -> list:
    from ..calibration.scoring import WallPlane
    return [WallPlane.parse(w) for w in (a.walls or [])]


def _scene_items(procedure, files, references) -> list:
    """(name, capture, reference or None) per capture file; references one per capture."""
    from ..calibration.robust import load_reference
    if references and len(references) != len(files):
        raise CalibrationError(procedure, f"{len(references)} references for {len(files)} "
                                          "captures; give one per capture, same order")
    refs = [load_reference(r) for r in references] if references else [None] * len(files)
    return [(f.stem, load_capture(f), r) for f, r in zip(files, refs)]


def cmd_alpha(a) -> int:
    from ..calibration.alpha import calibrate_alpha
    calib = load_base(a.out, a.config)
    if a.scenes:
        from ..calibration.alpha_scenes import calibrate_alpha_scenes
        from ..config import load_settings
        items = _scene_items("alpha", capture_files(a.captures), a.reference)
        r = calibrate_alpha_scenes(items, calib, load_settings(a.settings), min_snr=a.min_snr,
                                   walls=_walls(a))
        return _finish(a, r)
    if not a.reference:
        raise CalibrationError("alpha", "--reference (fog-free captures of the striped board, "
                                        "one per fog capture) is needed without --scenes")
    leak = 0.0 if a.extinction_ratio is None else 1.0 / a.extinction_ratio
    r = calibrate_alpha(_captures(a.captures), _captures(a.reference), calib, a.distances,
                        leak=leak, fit_entry_dop=a.fit_entry_dop)
    return _finish(a, r)


def cmd_noise(a) -> int:
    from ..calibration.noise import calibrate_noise
    calib = load_base(a.out, a.config)
    r = calibrate_noise(_captures(a.captures), calib, black_level_dn=a.black_level)
    return _finish(a, r)


def cmd_polarizer_zero(a) -> int:
    from ..calibration.polarizer_zero import calibrate_polarizer_zero
    calib = load_base(a.out, a.config)
    r = calibrate_polarizer_zero(_captures(a.captures), calib, a.capture_zero)
    return _finish(a, r)


def cmd_robust(a) -> int:
    from ..config import load_settings
    from ..calibration.robust import (PROCEDURE, calibrate_robust, load_reference,
                                      realistic_set_reference)
    if len(a.k0_range) != 2 or not a.k0_range[0] < a.k0_range[1]:
        raise CalibrationError(PROCEDURE, f"--k0-range: two values LO,HI with LO < HI, got "
                                          f"{a.k0_range}")
    calib = load_base(a.out, a.config)
    settings = load_settings(a.settings)
    files = capture_files(a.captures)
    if a.reference:
        refs = [Path(r) for r in a.reference]
        if len(refs) != len(files):
            raise CalibrationError(PROCEDURE, f"{len(refs)} references for {len(files)} "
                                              "captures; give one per capture, same order")
    else:
        refs = [realistic_set_reference(f) for f in files]
        missing = [f.name for f, r in zip(files, refs) if r is None]
        if missing:
            raise CalibrationError(PROCEDURE, f"no reference depth for {', '.join(missing)}: "
                                              "give --reference (one depth .npy [m] or "
                                              "fog-free capture per capture)")
    items = [(f.stem, load_capture(f), load_reference(r)) for f, r in zip(files, refs)]
    r = calibrate_robust(items, calib, settings, region=a.region, fit_alpha=not a.no_alpha,
                         fit_k0=not a.no_k0, fit_delay=not a.no_delay, degree=a.degree,
                         k0_range=tuple(a.k0_range), alphas=tuple(a.alphas),
                         min_snr=a.min_snr, walls=_walls(a),
                         log=(lambda m: print(f"  {m}", file=sys.stderr)) if a.verbose else None)
    if a.save_robust and not a.dry_run:
        print(f"wrote {r.details['robust'].save(a.save_robust)} (RobustCalibration)")
    return _finish(a, r)


def add_commands(sub) -> None:
    """Register ``calibrate`` and its procedures on the ``politof`` parser."""
    p = sub.add_parser("calibrate", help="measure the calibration constants from captures",
                       description=__doc__.split("\n\n")[0])
    procs = p.add_subparsers(dest="procedure", required=True, metavar="PROCEDURE")

    def common(q, captures=True, out_help="calibration YAML to update (created from --config)"):
        if captures:
            q.add_argument("captures", nargs="+", help="capture files or directories of them")
        q.add_argument("--out", required=True, help=out_help)
        q.add_argument("--config", default=None,
                       help="calibration the captures are read with when --out does not exist "
                            "(default config/calibration.yaml)")
        q.add_argument("--dry-run", action="store_true", help="measure and print, write nothing")
        q.add_argument("--force", action="store_true",
                       help="write a fit the procedure doubts (e.g. k0 through fog)")

    def scored(q):
        q.add_argument("--min-snr", type=float, default=10.0,
                       help="object pixels: target-light amplitude over its noise at least this "
                            "(default 10)")
        q.add_argument("--walls", nargs="+", default=None, metavar="AXIS=M",
                       help="chamber wall planes in the optical frame, e.g. x=-0.35 x=0.35 "
                            "y=0.19 y=-0.19 (the back wall is the calibration's fog_end); "
                            "their pixels are not scored")

    def flat(q):
        q.add_argument("--distances", type=float_list, default=None,
                       help="board distance per capture [m] along the optical axis (default: "
                            "the captures' meta target_distance_m)")
        q.add_argument("--fmod", type=float, default=None,
                       help="frequency of a multi-frequency capture [Hz] (default nearest 80 MHz)")

    q = procs.add_parser("intrinsics", help="K and distortion from a checkerboard/ChArUco board "
                                            "-> camera_info YAML")
    common(q, out_help="camera_info YAML to write (e.g. config/camera_info.yaml)")
    q.add_argument("--board", choices=["checkerboard", "charuco"], default="checkerboard")
    q.add_argument("--squares", type=size_wxh, default=(9, 7),
                   help="squares COLSxROWS (default 9x7: 8x6 inner corners)")
    q.add_argument("--square", type=float, default=0.03, help="square side [m]")
    q.add_argument("--marker", type=float, default=None, help="ChArUco marker side [m]")
    q.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco ArUco dictionary")
    q.add_argument("--free-k3", action="store_true", help="fit the sixth-order radial term too")
    q.add_argument("--camera-name", default="politof")
    q.set_defaults(fn=cmd_intrinsics)

    q = procs.add_parser("phase", help="tap order, sign, phase offset and wiggling table from a "
                                       "flat board at known distances")
    common(q)
    flat(q)
    q.add_argument("--no-wiggle", action="store_true", help="offset and order only (two "
                                                            "distances suffice)")
    q.add_argument("--wiggle-step", type=float, default=0.02,
                   help="table bin width in measured path [m] (default 0.02)")
    q.set_defaults(fn=cmd_phase)

    q = procs.add_parser("light-offset", help="the source's offset from the camera from the "
                                              "phase of a flat board across the image")
    common(q)
    flat(q)
    q.add_argument("--fit-z", action="store_true", help="fit the offset along the optical axis "
                                                        "too (weakly determined)")
    q.add_argument("--no-tilt", action="store_true",
                   help="the board is square to the optical axis: do not fit its tilt")
    q.set_defaults(fn=cmd_light_offset)

    q = procs.add_parser("k0", help="amplitude/offset ratio from a reference target in the dark")
    common(q)
    q.add_argument("--min-snr", type=float, default=20.0,
                   help="amplitude over tap noise below which a pixel is too dark (default 20)")
    q.set_defaults(fn=cmd_k0)

    q = procs.add_parser("fog-geometry", help="fog start and end from the setup's dimensions or "
                                              "board captures")
    common(q, captures=False)
    q.add_argument("--start", type=float, default=None, help="fog start [m]")
    q.add_argument("--end", type=float, default=None, help="fog end [m]")
    q.add_argument("--kind", choices=["plane", "range"], default="plane",
                   help="plane z = value (default) or sphere of radius value")
    q.add_argument("--start-capture", default=None, help="capture of a board at the opening")
    q.add_argument("--end-capture", default=None, help="capture of a board at the back wall")
    q.add_argument("--no-end", action="store_true", help="the medium runs on past every surface")
    q.add_argument("--pupil", type=float, default=0.0,
                   help="distance [m] from the camera's front to its entrance pupil, added to "
                        "--start/--end measured from the front")
    q.set_defaults(fn=cmd_fog_geometry)

    q = procs.add_parser("alpha", help="sigma_i/sigma from a striped board through fog at "
                                       "several distances")
    common(q)
    q.add_argument("--reference", nargs="+", default=None,
                   help="captures without fog, one per fog capture, same order (with --scenes: "
                        "depth [m] .npy or fog-free captures; default the captures' depth_gt)")
    q.add_argument("--scenes", action="store_true",
                   help="fog captures of any scenes of known depth (no striped board): alpha "
                        "fitted to the estimator's depth on their object pixels")
    q.add_argument("--settings", default=None,
                   help="estimator YAML for --scenes (default config/processing.yaml)")
    scored(q)
    q.add_argument("--distances", type=float_list, default=None,
                   help="board distance per capture pair [m] (default: metadata, else measured)")
    q.add_argument("--extinction-ratio", type=float, default=None,
                   help="the detector polarizer's extinction ratio (default: ignore its leak)")
    q.add_argument("--fit-entry-dop", action="store_true",
                   help="fit the backscatter's degree of polarization at the opening (default: 1)")
    q.set_defaults(fn=cmd_alpha)

    q = procs.add_parser("noise", help="conversion gain and read noise by photon transfer "
                                       "from repeated frames of a static scene")
    common(q)
    q.add_argument("--black-level", type=float, default=None,
                   help="the sensor's black level [DN] (default: the captures' metadata, else 0)")
    q.set_defaults(fn=cmd_noise)

    q = procs.add_parser("polarizer-zero", help="stage angle of parallel polarizers from an "
                                                "angle sweep")
    common(q)
    q.add_argument("--capture-zero", type=float, default=None,
                   help="stage zero the sweep was captured with [deg] (default: the capture's "
                        "metadata, else the calibration's polarizer_zero_deg)")
    q.set_defaults(fn=cmd_polarizer_zero)

    q = procs.add_parser("robust", help="the robust estimator's k0_in_fog, forward-delay table "
                                        "and alpha from foggy captures of known scenes")
    common(q)
    q.add_argument("--reference", nargs="+", default=None,
                   help="reference per capture, same order: depth [m] (.npy) or a capture "
                        "without fog (.npz); default: sceneNN_reference_depth.npy next to "
                        "each capture (politof realistic-set)")
    q.add_argument("--settings", default=None,
                   help="estimator YAML (default config/processing.yaml)")
    q.add_argument("--region", choices=["paper", "full"], default="paper",
                   help="pixels scored: the object pixels of the seed paper's centre crop "
                        "(default) or of the whole image")
    scored(q)
    q.add_argument("--no-alpha", action="store_true", help="keep the calibration's alpha")
    q.add_argument("--no-k0", action="store_true", help="no k0_in_fog (eq. (16) uses k0)")
    q.add_argument("--no-delay", action="store_true", help="no forward-delay table")
    q.add_argument("--degree", type=int, default=2, help="delay polynomial degree (default 2)")
    q.add_argument("--k0-range", type=float_list, default=[0.60, 0.72],
                   help="interval the k0_in_fog search starts on; it widens (to 0.3-1.0) "
                        "while the minimum is at an end (default 0.60,0.72)")
    q.add_argument("--alphas", type=float_list, default=[0.2, 0.4, 0.6, 0.8],
                   help="alpha grid the search starts on; it widens (to 0.02-0.98) while the "
                        "minimum is at an end (default 0.2,0.4,0.6,0.8)")
    q.add_argument("--save-robust", default=None,
                   help="also save the fit as a RobustCalibration YAML (with its RMSE figures)")
    q.add_argument("--verbose", action="store_true", help="print the fit's steps")
    q.set_defaults(fn=cmd_robust)

