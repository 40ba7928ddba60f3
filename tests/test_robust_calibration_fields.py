"""The robust estimator's calibrated constants as fields of the calibration file:
``k0_in_fog``, ``forward_delay_coeffs_m``, ``forward_delay_tau_max`` (docs/REALISTIC_FOG.md
section 4), :func:`robust_settings_for`, the registered methods and ``politof calibrate
robust``."""
import dataclasses
import math

import numpy as np
import pytest
import yaml

from model_capture import step_depth
from test_realistic_fog import truncated_capture
from politof_node import cli
from politof_node.calibration.common import render_updates, update_calibration_file
from politof_node.calibration.robust import calibrate_robust
from politof_node.config import (DEFAULT_CALIBRATION, Calibration, ConfigError, Settings,
                                 from_dict, load_calibration, model_settings, save_calibration,
                                 to_dict)
from politof_node.calibration.robust_fit import RobustCalibration
from politof_node.estimator import (ForwardDelayTable, RobustSettings, forward_delay_of,
                                    robust_settings_for)
from politof_node.methods import get_method, make_context
from politof_node.methods.robust import run_robust

FIELDS = dict(k0_in_fog=0.6774, forward_delay_coeffs_m=[-0.0035, 0.0253],
              forward_delay_tau_max=1.25)


@pytest.fixture(scope="module")
def thick():
    from politof_node.sim import simulate
    return simulate(scene=0, fog="thick", width=64, height=48, seed=0)


# -- the fields --------------------------------------------------------------------------------

def test_defaults_and_the_shipped_file_keep_k0():
    c = Calibration()
    assert c.k0_in_fog is None and c.forward_delay_coeffs_m == [] and c.forward_delay_tau_max == 0.0
    shipped = load_calibration(DEFAULT_CALIBRATION)
    assert shipped.k0_in_fog is None and shipped.forward_delay_coeffs_m == []
    assert shipped.forward_delay_tau_max == 0.0
    text = DEFAULT_CALIBRATION.read_text()
    for key in FIELDS:                                 # documented, with a comment
        line = next(l for l in text.splitlines() if l.startswith(key + ":"))
        assert "#" in line


def test_round_trip_through_dict_and_yaml(tmp_path):
    c = Calibration(**FIELDS)
    d = to_dict(c)
    assert d["k0_in_fog"] == 0.6774 and d["forward_delay_coeffs_m"] == [-0.0035, 0.0253]
    assert from_dict(Calibration, d) == c
    assert from_dict(Calibration, yaml.safe_load(yaml.safe_dump(d))) == c
    assert load_calibration(save_calibration(tmp_path / "c.yaml", c)) == c
    # the comment-keeping editor of `politof calibrate` writes them into the shipped file
    out = tmp_path / "cal.yaml"
    back = update_calibration_file(out, FIELDS)
    assert back == dataclasses.replace(load_calibration(DEFAULT_CALIBRATION), **FIELDS)
    assert load_calibration(out) == back
    text = out.read_text()
    assert "# amplitude/offset ratio of unscattered light" in text
    assert next(l for l in text.splitlines() if l.startswith("k0_in_fog:")).count("#") == 1
    # and back to the defaults
    none = render_updates(text, {"k0_in_fog": None, "forward_delay_coeffs_m": [],
                                 "forward_delay_tau_max": 0.0})
    assert from_dict(Calibration, yaml.safe_load(none)) == load_calibration(DEFAULT_CALIBRATION)


def test_values_are_normalised_to_floats():
    c = Calibration(k0_in_fog=1, forward_delay_coeffs_m=(0, 1), forward_delay_tau_max=2)
    assert c.forward_delay_coeffs_m == [0.0, 1.0] and isinstance(c.k0_in_fog, float)
    assert all(isinstance(x, float) for x in c.forward_delay_coeffs_m)
    assert isinstance(c.forward_delay_tau_max, float)


@pytest.mark.parametrize("kw, word", [
    (dict(k0_in_fog=0.0), "k0_in_fog"),
    (dict(k0_in_fog=-0.5), "k0_in_fog"),
    (dict(k0_in_fog=1.6), "k0_in_fog"),
    (dict(k0_in_fog=float("nan")), "k0_in_fog"),
    (dict(k0_in_fog="high"), "k0_in_fog"),
    (dict(k0_in_fog=True), "k0_in_fog"),
    (dict(forward_delay_coeffs_m=0.01), "forward_delay_coeffs_m"),
    (dict(forward_delay_coeffs_m=[0.01, float("nan")]), "forward_delay_coeffs_m"),
    (dict(forward_delay_coeffs_m=[float("inf")]), "forward_delay_coeffs_m"),
    (dict(forward_delay_coeffs_m=["a"]), "forward_delay_coeffs_m"),
    (dict(forward_delay_coeffs_m=[None]), "forward_delay_coeffs_m"),
    (dict(forward_delay_tau_max=-0.1), "forward_delay_tau_max"),
    (dict(forward_delay_tau_max=float("inf")), "forward_delay_tau_max"),
    (dict(forward_delay_tau_max=None), "forward_delay_tau_max"),
])
def test_invalid_values_are_refused_by_name(kw, word):
    with pytest.raises(ConfigError, match=word):
        Calibration(**kw)


def test_invalid_file_names_the_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(DEFAULT_CALIBRATION.read_text().replace("k0_in_fog: null", "k0_in_fog: 2.0"))
    with pytest.raises(ConfigError, match=r"bad.yaml: k0_in_fog"):
        load_calibration(p)


# -- robust_settings_for ----------------------------------------------------------------------

def test_robust_settings_for_defaults_and_calibration():
    assert robust_settings_for(Calibration()) == RobustSettings()
    rs = robust_settings_for(Calibration(**FIELDS))
    assert rs == RobustSettings(k0_in_fog=0.6774,
                                forward_delay=ForwardDelayTable([-0.0035, 0.0253], 1.25))
    # an empty table is no table, whatever tau_max says
    assert robust_settings_for(Calibration(forward_delay_tau_max=3.0)).forward_delay is None
    assert forward_delay_of(Calibration()) is None


def test_robust_settings_for_overrides_win():
    cal = Calibration(**FIELDS)
    assert robust_settings_for(cal, {"k0_in_fog": 0.65}).k0_in_fog == 0.65
    assert robust_settings_for(cal, {"k0_in_fog": None}).k0_in_fog is None
    assert robust_settings_for(cal, {"forward_delay": None}).forward_delay is None
    rs = robust_settings_for(cal, {"forward_delay": {"coeffs_m": [0.01], "tau_max": 2}})
    assert rs.forward_delay == ForwardDelayTable([0.01], 2.0) and rs.k0_in_fog == 0.6774
    assert robust_settings_for(cal, {"forward_delay": {"coeffs_m": []}}).forward_delay is None
    t = ForwardDelayTable([0.02], 1.0)
    assert robust_settings_for(cal, {"forward_delay": t}).forward_delay is t
    # other options change; the calibration's constants stay
    rs = robust_settings_for(cal, {"fog_test": False, "regularization": "box",
                                   "radius_px_vga": 8, "guided_eps": 1})
    assert rs == RobustSettings(fog_test=False, regularization="box", radius_px_vga=8,
                                guided_eps=1.0, k0_in_fog=0.6774,
                                forward_delay=ForwardDelayTable([-0.0035, 0.0253], 1.25))
    # the argument is not modified
    ov = {"forward_delay": {"coeffs_m": [0.01], "tau_max": 2}}
    robust_settings_for(cal, ov)
    assert ov == {"forward_delay": {"coeffs_m": [0.01], "tau_max": 2}}


@pytest.mark.parametrize("ov, word", [
    ({"fog_tset": True}, "known: .*fog_test.*k0_in_fog"),
    ({"fog_test": "false"}, "fog_test"),
    ({"truncate_iterations": 1.5}, "truncate_iterations"),
    ({"truncate_iterations": True}, "truncate_iterations"),
    ({"guided_eps": "0.1"}, "guided_eps"),
    ({"regularization": "median"}, "regularization"),
    ({"k0_in_fog": 1.7}, "k0_in_fog"),
    ({"k0_in_fog": "0.7"}, "k0_in_fog"),
    ({"forward_delay": [0.01]}, "forward_delay"),
    ({"forward_delay": {"coeffs": [0.01]}}, "known: coeffs_m, tau_max"),
    ({"forward_delay": {"coeffs_m": [float("nan")], "tau_max": 1}}, "forward_delay_coeffs_m"),
    ({"forward_delay": {"coeffs_m": [0.01], "tau_max": -1}}, "forward_delay_tau_max"),
])
def test_robust_settings_for_refuses_bad_overrides(ov, word):
    with pytest.raises(ConfigError, match=word):
        robust_settings_for(Calibration(), ov)


# -- the registered methods -------------------------------------------------------------------

def test_robust_method_takes_k0_in_fog_from_the_calibration(thick):
    st = Settings()
    plain = make_context(thick, Calibration(), st)
    fitted = make_context(thick, Calibration(k0_in_fog=0.66), st)
    a = get_method("robust")(plain)
    b = get_method("robust")(fitted)
    assert np.isfinite(b.depth).mean() > 0.9
    assert not np.array_equal(a.depth, b.depth, equal_nan=True)
    assert np.nanmax(np.abs(a.depth - b.depth)) > 1e-3
    direct = run_robust(plain, RobustSettings(k0_in_fog=0.66))
    assert np.array_equal(b.depth, direct.depth, equal_nan=True)
    assert np.array_equal(b.confidence, direct.confidence, equal_nan=True)
    assert np.array_equal(a.depth, run_robust(plain, RobustSettings()).depth, equal_nan=True)


def test_robust_method_takes_the_delay_table_from_the_calibration(thick):
    st = Settings()
    table = ForwardDelayTable([0.01, 0.02], 1.5)
    plain = make_context(thick, Calibration(), st)
    cal = Calibration(forward_delay_coeffs_m=table.coeffs_m, forward_delay_tau_max=1.5)
    ctx = make_context(thick, cal, st)
    a = get_method("robust")(plain)
    b = get_method("robust")(ctx)
    assert not np.array_equal(a.depth, b.depth, equal_nan=True)
    direct = run_robust(plain, RobustSettings(forward_delay=table))
    assert np.array_equal(b.depth, direct.depth, equal_nan=True)
    # the variant without the table ignores the calibration's
    nod = get_method("robust-no-delay")(ctx)
    assert np.array_equal(nod.depth, a.depth, equal_nan=True)


def test_method_options_win_over_the_calibration_and_stay_with_their_method(thick):
    st = Settings()
    ctx = make_context(thick, Calibration(k0_in_fog=0.66), st)
    given = get_method("robust", {"k0_in_fog": 0.69})
    got = given(ctx)
    assert np.array_equal(got.depth, run_robust(ctx, RobustSettings(k0_in_fog=0.69)).depth,
                          equal_nan=True)
    assert got.state.k0 == 0.69 and got.state.robust["k0_in_fog"] == 0.69
    # options are the method's own: a method built without them keeps the calibration's
    plain = get_method("robust")(ctx)
    assert plain.state.k0 == 0.66
    assert not np.array_equal(plain.depth, got.depth, equal_nan=True)
    assert np.array_equal(given(ctx).depth, got.depth, equal_nan=True)
    with pytest.raises(ConfigError, match="unknown key"):
        get_method("robust", {"k0": 0.7})
    with pytest.raises(ConfigError, match="no options"):
        get_method("cross", {"fog_test": False})


def test_off_with_a_calibration_is_still_the_estimator(thick):
    """run_robust runs the options it is given: RobustSettings.off() stays the defaults'
    estimator even when the calibration carries the robust constants."""
    ctx = make_context(thick, Calibration(**FIELDS), Settings())
    a = get_method("polarimetric")(ctx)
    b = run_robust(ctx, RobustSettings.off())
    assert np.array_equal(a.depth, b.depth, equal_nan=True)


def test_cli_process_and_evaluate_read_the_fields(thick, tmp_path, capsys):
    from politof_node.capture import save_capture
    from politof_node.evaluate import depth_metrics
    from politof_node.regions import paper_crop
    cap_path = save_capture(tmp_path / "scene00_thick.npz", thick)
    cfg = save_calibration(tmp_path / "cal.yaml", Calibration(k0_in_fog=0.66))
    assert cli.main(["process", str(cap_path), "--out", str(tmp_path / "p"), "--method",
                     "robust", "--config", str(cfg)]) == 0
    assert cli.main(["process", str(cap_path), "--out", str(tmp_path / "p0"), "--method",
                     "robust"]) == 0
    want = run_robust(make_context(thick, Calibration(), Settings()),
                      RobustSettings(k0_in_fog=0.66)).depth
    got = np.load(tmp_path / "p" / "depth_m.npy")
    assert np.array_equal(got, want, equal_nan=True)
    assert not np.array_equal(np.load(tmp_path / "p0" / "depth_m.npy"), want, equal_nan=True)
    assert cli.main(["evaluate", str(cap_path), "--out", str(tmp_path / "e"), "--methods",
                     "robust", "--calibration", str(cfg)]) == 0
    import csv
    with open(tmp_path / "e" / "per_capture.csv") as fh:
        row = next(csv.DictReader(fh))
    m = depth_metrics(want, thick.depth_gt, paper_crop(thick.shape))
    assert float(row["rmse_cm"]) == pytest.approx(m.rmse_cm, rel=1e-12)


# -- politof calibrate robust -----------------------------------------------------------------

def _contrast_items():
    d = step_depth()
    return d, [(f"s{s}", truncated_capture(d, sigma=s, k0=0.68), d) for s in (0.6, 1.2)]


def test_calibrate_robust_finds_k0_in_fog_and_writes_the_fields():
    d, items = _contrast_items()
    cal, st = Calibration(fog_end=None, k0=0.71), model_settings()
    rs = RobustSettings.off(regularization="none", truncate_sigma=True, truncate_iterations=3)
    r = calibrate_robust(items, cal, st, rs=rs, region="full", fit_alpha=False,
                         fit_delay=False, k0_range=(0.62, 0.72))
    assert set(r.updates) == {"k0_in_fog", "forward_delay_coeffs_m", "forward_delay_tau_max"}
    assert r.updates["k0_in_fog"] == pytest.approx(0.68, abs=0.002)
    assert r.updates["forward_delay_coeffs_m"] == [] and r.updates["forward_delay_tau_max"] == 0.0
    assert r.details["robust"].k0_in_fog == r.updates["k0_in_fog"]
    new = r.apply(cal)
    assert new.k0_in_fog == r.updates["k0_in_fog"] and new.alpha == cal.alpha
    # the written calibration is what the robust method then uses
    ctx = make_context(items[0][1], new, st)
    out = run_robust(ctx, robust_settings_for(new, {"regularization": "none",
                                                    "truncate_iterations": 3,
                                                    "fog_test": False}))
    before = run_robust(ctx, robust_settings_for(cal, {"regularization": "none",
                                                       "truncate_iterations": 3,
                                                       "fog_test": False}))
    assert np.sqrt(np.nanmean((out.depth - d) ** 2)) < 0.3 * np.sqrt(
        np.nanmean((before.depth - d) ** 2))


def test_calibrate_robust_cli(tmp_path, capsys):
    from politof_node.capture import save_capture
    d, items = _contrast_items()
    caps, refs = [], []
    for name, cap, ref in items:
        caps.append(str(save_capture(tmp_path / f"{name}.npz", cap)))
        p = tmp_path / f"{name}_ref.npy"
        np.save(p, ref)
        refs.append(str(p))
    base = save_calibration(tmp_path / "base.yaml", Calibration(fog_end=None, k0=0.71))
    out = tmp_path / "cal.yaml"
    out.write_text(render_updates(DEFAULT_CALIBRATION.read_text(), {"fog_end": None}))
    before_text = out.read_text()
    settings = tmp_path / "model.yaml"
    settings.write_text(yaml.safe_dump(to_dict(model_settings())))
    args = ["calibrate", "robust", *caps, "--reference", *refs, "--out", str(out),
            "--settings", str(settings), "--region", "full", "--no-alpha", "--k0-range",
            "0.62,0.72", "--save-robust", str(tmp_path / "robust.yaml")]
    assert cli.main(args + ["--dry-run"]) == 0
    assert out.read_text() == before_text
    assert not (tmp_path / "robust.yaml").exists()
    assert cli.main(args) == 0
    got = load_calibration(out)
    want = calibrate_robust(items, load_calibration(base), model_settings(), region="full",
                            fit_alpha=False, k0_range=(0.62, 0.72))
    assert got.k0_in_fog == pytest.approx(want.updates["k0_in_fog"], abs=1e-12)
    assert got.forward_delay_coeffs_m == pytest.approx(want.updates["forward_delay_coeffs_m"])
    assert got.alpha == 0.4 and got.k0 == 0.71 and got.fog_end is None   # other keys kept
    # the search starts on 0.62-0.72 and widens past its end rather than stop on it
    assert math.isfinite(got.k0_in_fog) and 0.30 < got.k0_in_fog < 1.0
    assert abs(got.k0_in_fog - 0.72) > 0.005
    assert "# amplitude/offset ratio of unscattered light" in out.read_text()
    rc = RobustCalibration.load(tmp_path / "robust.yaml")
    assert rc.k0_in_fog == got.k0_in_fog
    # a reference count that does not match, and fog-free captures only: exit 2, nothing written
    text = out.read_text()
    assert cli.main(["calibrate", "robust", *caps, "--reference", refs[0], "--out",
                     str(out)]) == 2
    assert "2 captures" in capsys.readouterr().err and out.read_text() == text
    from politof_node.sim import simulate
    clear = save_capture(tmp_path / "clear.npz", simulate(scene=0, fog="none", width=64,
                                                           height=48, seed=1))
    np.save(tmp_path / "clear_ref.npy", np.zeros((48, 64)))
    assert cli.main(["calibrate", "robust", str(clear), "--reference",
                     str(tmp_path / "clear_ref.npy"), "--out", str(out)]) == 2
    assert "no foggy capture" in capsys.readouterr().err and out.read_text() == text
