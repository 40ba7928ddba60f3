"""Every calibration procedure against the simulator's known constants, the YAML it writes
against the estimator that reads it, and every procedure's refusal of captures that cannot
determine its constant (docs/CALIBRATION.md states the tolerances measured here).

Small images (160x120; 320x240 for the board views) keep the file near half a minute.
"""
import dataclasses

import numpy as np
import pytest
import yaml

from politof_node import cli
from politof_node.calibration.alpha import calibrate_alpha
from politof_node.calibration.common import render_updates
from politof_node.calibration.intrinsics import Board, calibrate_intrinsics
from politof_node.calibration.k0 import calibrate_k0
from politof_node.calibration.phase import calibrate_phase
from politof_node.calibration.light_offset import calibrate_light_offset
from politof_node.calibration.wiggle import apply_wiggle, correct_depth, wiggle_error_m
from politof_node.camera_info import load_camera_info
from politof_node.capture import load_capture, save_capture
from politof_node.config import (DEFAULT_CALIBRATION, Calibration, FogStart, Settings,
                                 load_calibration)
from politof_node.devices.emulators.simworld import reset_worlds
from politof_node.evaluate import depth_metrics
from politof_node.geometry import pixel_rays
from politof_node.methods import make_context, run_method
from politof_node.phasor import phasor_parts
from politof_node.sim import Camera, Fog, SensorModel, World
from politof_node.sim.targets import (SensorEffects, TexturedBoard, board_poses, board_world,
                                      charuco_texture, checkerboard_texture, flat_board,
                                      fog_chamber_board, patches_texture, pixel_pitch,
                                      render_capture)
from politof_node.units import metres_per_radian

F80 = 80e6
#: the simulated sensor's departures from the ideal that the calibration must find
B_TRUE = (-0.05, 0.01, 0.0)
EFFECTS = SensorEffects(phase_offset_rad=0.7, tap_order=(0, 2, 1, 3), phase_sign=1,
                        harmonic3=0.02, harmonic3_phase_rad=0.3)
FLAT_DISTANCES = (0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.95)


def politof(argv):
    """``politof ARGV`` in this process."""
    return cli.main(argv)


def rmse(depth, gt):
    return depth_metrics(depth, gt).rmse_cm


# ------------------------------------------------------------------------------------------
# simulated calibration captures (shared, built once)
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def camera():
    return Camera.default(160, 120, light_offset_m=B_TRUE)


@pytest.fixture(scope="module")
def flat_files(tmp_path_factory, camera):
    """A flat board (reflectance 0.6, filling the view) at seven known distances in the dark,
    taken by the sensor with EFFECTS."""
    d = tmp_path_factory.mktemp("flat")
    paths = []
    for i, z in enumerate(FLAT_DISTANCES):
        w = board_world(flat_board(z, camera, reflectance=0.6), camera, seed=i)
        cap = render_capture(w, (90.0,), effects=EFFECTS, meta={"target_distance_m": z})
        paths.append(save_capture(d / f"flat_{i}.npz", cap))
    return [str(p) for p in paths]


@pytest.fixture(scope="module")
def fog_files(tmp_path_factory, camera):
    """A striped board at four distances in the fog chamber (sigma_t 1.06 /m, alpha 0.3, the
    backscatter ending at the board), each with a reference without fog."""
    d = tmp_path_factory.mktemp("fog")
    fog = Fog(sigma_t=1.06, alpha=0.3, truncate_at_surface=True)
    fogs, refs = [], []
    for i, z in enumerate((0.45, 0.60, 0.75, 0.90)):
        sc = fog_chamber_board(z, camera)
        f = render_capture(World(sc, fog, camera, SensorModel(), seed=30 + i), (90.0, 0.0),
                           effects=EFFECTS, meta={"target_distance_m": z})
        r = render_capture(World(sc, None, camera, SensorModel(), seed=40 + i), (90.0, 0.0),
                           effects=EFFECTS, meta={"target_distance_m": z})
        fogs.append(str(save_capture(d / f"fog_{i}.npz", f)))
        refs.append(str(save_capture(d / f"ref_{i}.npz", r)))
    return fogs, refs


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory, flat_files, fog_files, camera):
    """The calibration file the procedures write, run through the CLI in the documented
    order, starting from the package's default calibration."""
    out = tmp_path_factory.mktemp("cal") / "calibration.yaml"
    win = render_capture(board_world(flat_board(0.30, camera, reflectance=0.3), camera, seed=9),
                         (90.0,), effects=EFFECTS)
    win_path = str(save_capture(out.parent / "window.npz", win))
    steps = [["phase", *flat_files], ["light-offset", *flat_files],
             ["phase", *flat_files], ["light-offset", *flat_files], ["phase", *flat_files],
             ["k0", *flat_files],
             ["fog-geometry", "--start-capture", win_path, "--end", "1.0"],
             ["alpha", *fog_files[0], "--reference", *fog_files[1]]]
    for s in steps:
        assert politof(["calibrate", *s, "--out", str(out)]) == 0, s
    return out


# ------------------------------------------------------------------------------------------
# phase: tap order, sign, offset, wiggling; light offset
# ------------------------------------------------------------------------------------------
def _path_phasor_error(caps, calib, b):
    """Per-pixel measured minus true path [m] of flat-board captures read with ``calib``."""
    out = []
    for c in caps:
        re, im, _ = phasor_parts(c.taps[0], c.ambient[0], calib)
        sat = np.any(c.taps[0] >= calib.saturation_level_dn, axis=0)
        re = np.where(sat, np.nan, re)
        v, _ = pixel_rays(c.K, c.shape)
        r = c.meta["target_distance_m"] / v[..., 2]
        L = r + np.linalg.norm(r[..., None] * v - np.asarray(b), axis=-1)
        mpr = metres_per_radian(F80)
        meas = L + np.angle(np.exp(1j * (np.arctan2(im, re) - L / mpr))) * mpr
        out.append((meas, L))
    return out


def test_phase_and_light_offset_recover_the_sensor(calibrated, flat_files):
    cal = load_calibration(calibrated)
    # the order found is the sensor's (the equivalent closest to the default order)
    assert cal.tap_order == [0, 2, 1, 3] and cal.phase_sign == 1
    # the offset is the true one but for the mean wiggling error of the sample, which the
    # table then carries: offset and table together are what must be right
    assert abs(cal.phase_offset_rad - EFFECTS.phase_offset_rad) < 0.01
    assert np.allclose(cal.light_offset_m[:2], B_TRUE[:2], atol=1.5e-3)
    caps = [load_capture(p) for p in flat_files]
    with_table, without = [], []
    for meas, L in _path_phasor_error(caps, cal, B_TRUE):
        ok = np.isfinite(meas)
        with_table.append(np.median((np.asarray(apply_wiggle(meas, cal)) - L)[ok]))
        without.append(np.median((meas - L)[ok]))
    # per-pixel tap noise is ~4-10 mm of path; the calibration controls the bias, per
    # distance: within 1.5 mm with the table, against up to ~10 mm without it
    assert max(np.abs(with_table)) < 1.5e-3
    assert max(np.abs(without)) > 4e-3


def test_wiggling_table_matches_the_harmonic(calibrated):
    cal = load_calibration(calibrated)
    p = np.asarray(cal.wiggle_path_m)
    true_path = np.linspace(p[2], p[-3], 300)
    true_err = EFFECTS.path_error_m(true_path, F80)
    measured_path = true_path + true_err
    # the table is relative to the offset found; the offset's share is its mean
    delta = (cal.phase_offset_rad - EFFECTS.phase_offset_rad) * metres_per_radian(F80)
    got = wiggle_error_m(measured_path, cal) + delta
    assert np.sqrt(np.mean((got - true_err) ** 2)) < 2e-3         # 2 mm rms of 12 mm peak
    assert np.max(np.abs(true_err)) > 0.01


def test_phase_finds_a_reversed_sensor_and_its_offset(camera):
    fx = SensorEffects(phase_offset_rad=-2.0, tap_order=(0, 1, 2, 3), phase_sign=-1)
    caps = [render_capture(board_world(flat_board(z, camera, reflectance=0.6), camera, seed=i),
                           (90.0,), effects=fx, meta={"target_distance_m": z})
            for i, z in enumerate((0.4, 0.6, 0.8))]
    r = calibrate_phase(caps, Calibration(light_offset_m=list(B_TRUE)))
    assert r.updates["phase_sign"] == -1 and r.updates["tap_order"] == [0, 1, 2, 3]
    assert abs(r.updates["phase_offset_rad"] - (-2.0)) < 2e-3
    assert r.details["offset_se"] < 1e-3
    # the source offset from the same captures read with the phase calibration found: with
    # three distances the board's tilt and b trade off, and the stated uncertainty says so
    lo = calibrate_light_offset(caps, r.apply(Calibration(light_offset_m=[-0.04, 0.0, 0.0])))
    err = np.abs(lo.details["b"][:2] - np.asarray(B_TRUE[:2]))
    assert np.all(err < np.maximum(3 * lo.details["sigma"][:2], 1e-3))
    assert np.all(lo.details["sigma"][:2] < 4e-3)


# ------------------------------------------------------------------------------------------
# k0
# ------------------------------------------------------------------------------------------
def test_k0_from_a_target_with_saturated_and_dark_patches(camera):
    tex, _ = patches_texture([0.0, 0.05, 0.2, 0.5, 1.0], (6, 4), (1.0, 1.0))
    caps = []
    for i, z in enumerate((0.45, 0.6)):
        w = board_world(flat_board(z, camera, reflectance=0.95, texture=tex, dark=0.01), camera,
                        seed=50 + i, ambient_fraction=0.10)
        caps.append(render_capture(w, (90.0, 0.0), tint_s=600e-6, effects=SensorEffects(
            phase_offset_rad=1.1, tap_order=(0, 2, 1, 3))))
    cal = Calibration(tap_order=[0, 2, 1, 3], phase_offset_rad=1.1)
    r = calibrate_k0(caps, cal)
    sat = np.mean([np.any(c.taps >= 1696, axis=(0, 1)).mean() for c in caps])
    assert sat > 0.1                                       # the target did saturate
    assert abs(r.details["k0"] - 0.71) < 0.002             # the simulator's k0 at 80 MHz
    assert r.details["sigma"] < 0.002
    # what was left out would have been wrong: clipped taps shrink |z|/s, and on dark
    # pixels the ratio of two noisy numbers is off and scattered
    re, im, s = phasor_parts(caps[0].taps, caps[0].ambient, cal)
    k = np.hypot(re, im) / np.maximum(s, 1e-6)
    clipped = np.any(caps[0].taps >= 1696, axis=1)
    snr = np.hypot(re, im) / np.sqrt(0.0106 * caps[0].taps.mean(axis=1) + 0.88 ** 2)
    assert np.median(k[clipped]) < 0.65
    dark = k[~clipped & (s > 0) & (snr < 5)]
    assert abs(np.median(dark) - 0.71) > 0.03 and np.std(dark) > 0.1


# ------------------------------------------------------------------------------------------
# intrinsics
# ------------------------------------------------------------------------------------------
def _views(texture, half, cam, n, seed=2):
    caps = []
    for i, (c, R) in enumerate(board_poses(n, seed=seed, reach=(0.15, 0.10))):
        b = TexturedBoard(c, R, half, texture, dark=0.05, bright=0.8, pixel_pitch=pixel_pitch(cam),
                          supersample=3)
        caps.append(render_capture(board_world(b, cam, seed=60 + i), (90.0,), tint_s=200e-6))
    return caps


def test_intrinsics_from_a_checkerboard_through_the_cli(tmp_path):
    cam = Camera.default(320, 240, dist=[-0.15, 0.08, 0.0, 0.0, 0.0])
    tex, half = checkerboard_texture((10, 8), 0.025)
    paths = [str(save_capture(tmp_path / f"view_{i}.npz", c))
             for i, c in enumerate(_views(tex, half, cam, 12))]
    out = tmp_path / "camera_info.yaml"
    assert politof(["calibrate", "intrinsics", *paths, "--squares", "10x8", "--square", "0.025",
                    "--out", str(out)]) == 0
    info = load_camera_info(out)                            # what the driver reads
    assert (info.width, info.height) == (320, 240)
    K = info.K
    assert abs(K[0, 0] / 300.0 - 1) < 0.005 and abs(K[1, 1] / 300.0 - 1) < 0.005
    assert abs(K[0, 2] - 159.5) < 2.0 and abs(K[1, 2] - 119.5) < 2.0
    # rays through every pixel agree with the lens's (distortion included) to ~1 px
    v_true, _ = pixel_rays(cam.K, (240, 320), cam.dist)
    v_got, _ = pixel_rays(K, (240, 320), info.dist)
    err_px = np.arccos(np.clip(np.sum(v_true * v_got, axis=-1), -1, 1)) * 300.0
    assert np.percentile(err_px, 95) < 1.5
    # ignoring the distortion would be off by several pixels in the corners
    v_pin, _ = pixel_rays(cam.K, (240, 320), None)
    assert np.max(np.arccos(np.clip(np.sum(v_true * v_pin, axis=-1), -1, 1))) * 300.0 > 5.0


def test_intrinsics_from_a_charuco_board():
    cam = Camera.default(320, 240)
    tex, half = charuco_texture((7, 5), 0.04, 0.03)
    r = calibrate_intrinsics(_views(tex, half, cam, 8, seed=3), Calibration(),
                             Board("charuco", (7, 5), 0.04, 0.03))
    K = r.details["K"]
    assert len(r.details["views"]) >= 6
    assert abs(K[0, 0] / 300.0 - 1) < 0.01 and abs(K[1, 1] / 300.0 - 1) < 0.01
    assert abs(K[0, 2] - 159.5) < 4.0 and abs(K[1, 2] - 119.5) < 4.0


# ------------------------------------------------------------------------------------------
# alpha and fog geometry
# ------------------------------------------------------------------------------------------
def test_alpha_from_the_decay_with_distance(fog_files):
    fogs, refs = ([load_capture(p) for p in ps] for ps in fog_files)
    cal = Calibration(tap_order=[0, 2, 1, 3], phase_offset_rad=0.7, light_offset_m=list(B_TRUE))
    r = calibrate_alpha(fogs, refs, cal)
    assert abs(r.details["alpha"] - 0.3) < 0.01            # the simulated fog's, not the default
    assert abs(r.details["sigma_t"] / 1.06 - 1) < 0.02
    kappa_true = 1.06 * (1 - 0.3) / 0.3
    assert abs(r.details["kappa"] / kappa_true - 1) < 0.05
    assert r.details["alpha_se"] < 0.01


def test_fog_start_from_a_board_at_the_opening(calibrated):
    cal = load_calibration(calibrated)
    assert cal.fog_start.kind == "plane" and abs(cal.fog_start.value_m - 0.30) < 0.003
    assert cal.fog_end == FogStart("plane", 1.0)


# ------------------------------------------------------------------------------------------
# polarizer zero through the capture command and the emulated stage
# ------------------------------------------------------------------------------------------
def test_polarizer_zero_from_a_sweep_and_the_next_sweep_is_parallel(tmp_path):
    reset_worlds()
    sweep, out = tmp_path / "sweep.npz", tmp_path / "calibration.yaml"
    rig = ["--stage", "sim://stage?world=pz&time_scale=60", "--settle", "0", "--binning", "4",
           "--sensor", "sim://sensor?world=pz&scene=0&fog=thick&width=160&height=120"
                       "&polarizer_zero_deg=7.5"]
    assert politof(["capture", "--angles", "0,30,60,90,120,150", "--out", str(sweep), *rig]) == 0
    assert politof(["calibrate", "polarizer-zero", str(sweep), "--out", str(out)]) == 0
    zero = load_calibration(out).polarizer_zero_deg
    assert abs(zero - 7.5) < 0.05
    # a sweep taken with the calibrated zero finds the polarizers parallel at its own zero
    assert politof(["capture", "--angles", "0,60,120", "--out", str(sweep), "--config", str(out),
                    *rig]) == 0
    from politof_node.calibration.polarizer_zero import calibrate_polarizer_zero
    r = calibrate_polarizer_zero([load_capture(sweep)], load_calibration(out))
    assert abs(r.details["theta_deg"]) < 0.05 and abs(r.details["zero_deg"] - 7.5) < 0.05


# ------------------------------------------------------------------------------------------
# the round trip: calibrate -> YAML -> load_calibration -> run_method
# ------------------------------------------------------------------------------------------
def test_round_trip_calibrated_yaml_gives_the_accuracy_of_the_true_constants(calibrated):
    cal = load_calibration(calibrated)
    st = Settings()
    world = World.from_params(scene=0, fog="thick", width=160, height=120, seed=5,
                              light_offset_m=B_TRUE, alpha=0.3)
    cap = render_capture(world, (90.0, 0.0), effects=EFFECTS)
    # the capture command records the calibration's source offset in every capture
    cap.light_offset_m = np.asarray(cal.light_offset_m)
    truth = Calibration(alpha=0.3, tap_order=list(EFFECTS.tap_order),
                        phase_offset_rad=EFFECTS.phase_offset_rad)
    true_cap = dataclasses.replace(cap, light_offset_m=np.asarray(B_TRUE))
    r_true = rmse(run_method("polarimetric", true_cap, truth, st).depth, cap.depth_gt)
    r_cal = rmse(run_method("polarimetric", cap, cal, st).depth, cap.depth_gt)
    r_default = rmse(run_method("polarimetric", cap, load_calibration(), st).depth, cap.depth_gt)
    assert r_cal < r_true + 0.25                           # cm
    assert r_default > 5 * r_true                          # the sensor needed calibrating


def test_wiggling_correction_removes_the_harmonic_error_from_depth(calibrated):
    cal = load_calibration(calibrated)
    st = Settings()
    # noiseless, so that the depth error is the harmonic's and the table's alone
    world = World.from_params(scene=1, fog="none", width=160, height=120, seed=6,
                              light_offset_m=B_TRUE, noise=False)
    ideal = render_capture(world, (90.0, 0.0),
                           effects=dataclasses.replace(EFFECTS, harmonic3=0.0))
    cap = render_capture(world, (90.0, 0.0), effects=EFFECTS)
    for c in (ideal, cap):
        c.light_offset_m = np.asarray(cal.light_offset_m)
    no_table = dataclasses.replace(cal, wiggle_path_m=[], wiggle_error_m=[])
    ctx = make_context(cap, no_table, st)
    plain = run_method("cross", cap, no_table, st).depth
    # the estimator applies the table itself; correct_depth does the same afterwards
    fixed = run_method("cross", cap, cal, st).depth
    after = correct_depth(plain, ctx.geometry, cal)
    r_ideal = rmse(run_method("cross", ideal, no_table, st).depth, ideal.depth_gt)
    r_plain, r_fixed = rmse(plain, cap.depth_gt), rmse(fixed, cap.depth_gt)
    assert r_ideal < 0.1 and r_plain > 0.25                 # cm: the harmonic costs millimetres
    assert r_fixed < 0.1
    assert np.nanmax(np.abs(after - fixed)) < 1e-4
    assert fixed.dtype == plain.dtype == after.dtype


def test_apply_wiggle_interpolates_the_table_and_costs_nothing_without_one():
    cal = Calibration(wiggle_path_m=[1.0, 1.5, 2.0], wiggle_error_m=[0.01, -0.01, 0.02])
    x = np.array([0.5, 1.0, 1.2, 1.5, 1.9, 2.0, 3.0, np.nan], np.float32)
    y = apply_wiggle(x, cal)
    want = x - np.interp(x, cal.wiggle_path_m, cal.wiggle_error_m)
    assert y.dtype == np.float32 and np.isnan(y[-1])
    assert np.allclose(y[:-1], want[:-1], atol=3e-5)
    none = np.ones((4, 4), np.float32)
    assert apply_wiggle(none, Calibration()) is none


# ------------------------------------------------------------------------------------------
# the file: only a procedure's own keys change
# ------------------------------------------------------------------------------------------
def test_a_procedure_changes_only_its_keys_and_keeps_the_comments(tmp_path, flat_files):
    out = tmp_path / "calibration.yaml"
    # the sensor's phase calibration (k0 reads the taps with it), a k0 to be replaced, and
    # values of other procedures that must survive
    text = render_updates(DEFAULT_CALIBRATION.read_text(), {
        "tap_order": [0, 2, 1, 3], "phase_offset_rad": 0.7, "k0": 0.65, "alpha": 0.37,
        "polarizer_zero_deg": 3.25})
    assert load_calibration(DEFAULT_CALIBRATION).k0 != 0.65     # the edit did something
    out.write_text(text)
    assert politof(["calibrate", "k0", *flat_files[:2], "--out", str(out),
                    "--config", str(out)]) == 0
    new = out.read_text()
    before = {k: v for k, v in yaml.safe_load(text).items()}
    after = yaml.safe_load(new)
    changed = {k for k in before if before[k] != after[k]}
    assert changed == {"k0"}
    # every comment line and every other line is kept
    old_lines = [ln for ln in text.splitlines() if not ln.startswith("k0:")]
    assert [ln for ln in new.splitlines() if not ln.startswith("k0:")] == old_lines
    assert "# amplitude/offset ratio" in next(ln for ln in new.splitlines() if ln.startswith("k0:"))
    # a mapping replaces a null and back
    t2 = render_updates("fog_end: null  # where it ends\nk0: 0.7\n",
                        {"fog_end": FogStart("plane", 0.9)})
    assert yaml.safe_load(t2) == {"fog_end": {"kind": "plane", "value_m": 0.9}, "k0": 0.7}
    assert "# where it ends" in t2


# ------------------------------------------------------------------------------------------
# captures that cannot determine the constant: a clear error, exit 2, nothing written
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def undeterminable(tmp_path_factory, camera):
    d = tmp_path_factory.mktemp("bad")
    flat = render_capture(board_world(flat_board(0.5, camera, reflectance=0.6), camera, seed=70),
                          (90.0,), meta={"target_distance_m": 0.5})
    bright = render_capture(board_world(flat_board(0.35, camera, reflectance=0.95), camera, seed=71),
                            (90.0,), tint_s=3000e-6)
    depol = render_capture(board_world(flat_board(0.5, camera, reflectance=0.6, dop=0.0), camera,
                                       seed=72), (0.0, 45.0, 90.0, 135.0))
    fog = Fog(sigma_t=1.06, truncate_at_surface=True)
    sc = fog_chamber_board(0.6, camera)
    fog1 = render_capture(World(sc, fog, camera, SensorModel(), seed=73), (90.0, 0.0),
                          meta={"target_distance_m": 0.6})
    ref1 = render_capture(World(sc, None, camera, SensorModel(), seed=74), (90.0, 0.0),
                          meta={"target_distance_m": 0.6})
    p = {}
    for name, c in dict(flat=flat, bright=bright, depol=depol, fog1=fog1, ref1=ref1).items():
        p[name] = str(save_capture(d / f"{name}.npz", c))
    return p


@pytest.mark.parametrize("args, message", [
    (["intrinsics", "{flat}", "{flat}", "{flat}"], "found in 0 of 3"),
    (["phase", "{flat}"], "1 distinct target distance"),
    (["phase", "{flat}", "{flat}", "--no-wiggle"], "1 distinct target distance"),
    (["light-offset", "{flat}"], "one distance cannot tell"),
    (["k0", "{bright}"], "saturated"),
    (["alpha", "{fog1}", "--reference", "{ref1}"], "1 distinct board distance"),
    (["polarizer-zero", "{depol}"], "no polarized light"),
    (["polarizer-zero", "{flat}"], "three or more distinct angles"),
    (["fog-geometry", "--start", "0.8", "--end", "0.5"], "must lie beyond"),
])
def test_undeterminable_captures_fail_clearly_and_write_nothing(undeterminable, tmp_path, capsys,
                                                                args, message):
    out = tmp_path / "calibration.yaml"
    argv = ["calibrate"] + [a.format(**undeterminable) for a in args] + ["--out", str(out)]
    assert politof(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "error" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    # an existing file is left byte for byte as it was
    out.write_text("k0: 0.7  # kept\n")
    assert politof(argv) == 2
    assert out.read_text() == "k0: 0.7  # kept\n"
