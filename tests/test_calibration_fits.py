"""The depth-fitted procedures (`calibrate robust`, `calibrate alpha --scenes`): object
pixels only, uncertainties that cover the truth, and the refusals (too few pixels, a value at
a bound, a fit worse than none), each with one clear message and no file written."""
import numpy as np
import pytest
import yaml

from model_capture import step_depth
from test_realistic_fog import truncated_capture
from politof_node import cli
from politof_node.calibration.alpha_scenes import calibrate_alpha_scenes
from politof_node.calibration.robust import calibrate_robust
from politof_node.calibration.scoring import (AtBoundError, WallPlane, minimize_1d,
                                              refuse_at_limit)
from politof_node.capture import save_capture
from politof_node.config import Calibration, load_calibration, load_settings, model_settings, to_dict
from politof_node.estimator import RobustSettings
from politof_node.sim.world import World

RS = RobustSettings.off(regularization="none", truncate_sigma=True, truncate_iterations=3)
SIM_WALLS = [WallPlane(0, -0.35), WallPlane(0, 0.35), WallPlane(1, 0.19), WallPlane(1, -0.19)]


def _items(k0_target, sigmas=(0.6, 0.9, 1.2), noise=1.0):
    d = step_depth()
    return d, [(f"s{s}", truncated_capture(d, sigma=s, k0=0.71, k0_target=k0_target,
                                           noise=noise, seed=i), d)
               for i, s in enumerate(sigmas)]


def test_k0_in_fog_is_recovered_within_its_jackknife_uncertainty():
    z = []
    for seed, truth in enumerate((0.66, 0.68, 0.70)):
        d = step_depth()
        items = [(f"s{s}", truncated_capture(d, sigma=s, k0=truth, noise=1.0,
                                             seed=10 * seed + i), d)
                 for i, s in enumerate((0.6, 0.9, 1.2))]
        r = calibrate_robust(items, Calibration(fog_end=None), model_settings(), rs=RS,
                             region="full", fit_alpha=False, fit_delay=False)
        rc = r.details["robust"]
        assert rc.folds == 3 and rc.k0_in_fog_se > 0
        assert rc.heldout_cm < rc.heldout_none_cm
        z.append((rc.k0_in_fog - truth) / max(rc.k0_in_fog_se, 1e-4))
    assert np.all(np.abs(z) < 3.0), z


def test_a_value_at_the_limit_of_the_search_is_refused():
    x, _, rng, at_limit = minimize_1d(lambda x: x, 0.4, 0.6, (0.3, 1.0), 1e-3, "k", "robust")
    assert at_limit and x == 0.3 and rng[0] == 0.3
    with pytest.raises(AtBoundError, match="at the bound 0.3"):
        refuse_at_limit("robust", "k0_in_fog", x, (0.3, 1.0))
    # a minimum past the starting interval is found by widening, not returned at its end
    x, _, rng, at_limit = minimize_1d(lambda x: (x - 0.8) ** 2, 0.4, 0.6, (0.3, 1.0), 1e-4, "k",
                                      "robust")
    assert x == pytest.approx(0.8, abs=1e-3) and rng[1] > 0.8 and not at_limit


def _cli_setup(tmp_path, items):
    caps, refs = [], []
    for name, cap, ref in items:
        caps.append(str(save_capture(tmp_path / f"{name}.npz", cap)))
        p = tmp_path / f"{name}_ref.npy"
        np.save(p, ref)
        refs.append(str(p))
    settings = tmp_path / "model.yaml"
    settings.write_text(yaml.safe_dump(to_dict(model_settings())))
    out = tmp_path / "cal.yaml"
    return caps, refs, settings, out


def test_too_few_object_pixels_is_refused_and_nothing_written(tmp_path, capsys):
    _, items = _items(0.68)
    caps, refs, settings, out = _cli_setup(tmp_path, items)
    assert cli.main(["calibrate", "robust", *caps, "--reference", *refs, "--out", str(out),
                     "--settings", str(settings), "--region", "full", "--no-alpha",
                     "--min-snr", "1e6"]) == 2
    assert "too few object pixels" in capsys.readouterr().err
    assert not out.exists()


def test_a_fit_worse_than_no_calibration_is_refused_and_nothing_written(tmp_path, capsys):
    # references that disagree from capture to capture (+-4 cm): what the fit learns from
    # the others does not hold on the one left out
    d, items = _items(None)
    items = [(n, c, r + off) for (n, c, r), off in zip(items, (0.04, -0.04, 0.04))]
    caps, refs, settings, out = _cli_setup(tmp_path, items)
    assert cli.main(["calibrate", "robust", *caps, "--reference", *refs, "--out", str(out),
                     "--settings", str(settings), "--region", "full", "--no-alpha"]) == 2
    err = capsys.readouterr().err
    assert "no better than no calibration" in err and "nothing written" in err
    assert not out.exists()


def _fog_scenes(alpha, fog, seed, size=(80, 60)):
    return [(f"s{sc}", World.from_params(scene=sc, fog=fog, width=size[0], height=size[1],
                                         seed=10 * seed + sc, alpha=alpha).capture(), None)
            for sc in (0, 1, 2)]


def test_walls_are_not_scored():
    cap = _fog_scenes(0.4, "thick", 0)[0][1]
    r = calibrate_alpha_scenes([("s0", cap, None)], load_calibration(), load_settings(),
                               walls=SIM_WALLS)
    mask = r.details["masks"][0]
    from politof_node.methods import make_context
    g = make_context(cap, load_calibration(), load_settings()).geometry
    P = g.points(cap.depth_gt)
    on_wall = (np.abs(np.abs(P[..., 0]) - 0.35) < 0.03) | (np.abs(P[..., 2] - 1.0) < 0.03)
    assert on_wall.sum() > 100 and np.count_nonzero(mask) > 500
    assert not np.any(mask & on_wall)


@pytest.mark.parametrize("alpha,fog,seed", [(0.25, "thick", 0), (0.6, "thick", 1),
                                            (0.4, "medium", 2), (0.3, "thin", 3)])
def test_scene_alpha_recovers_the_simulators_alpha_within_its_uncertainty(alpha, fog, seed):
    r = calibrate_alpha_scenes(_fog_scenes(alpha, fog, seed), load_calibration(),
                               load_settings(), walls=SIM_WALLS)
    d = r.details
    assert 0 < d["alpha_se"] < 0.02
    assert abs(d["alpha"] - alpha) < 3 * d["alpha_se"], (d["alpha"], d["alpha_se"])
    assert len(d["folds"]) == 3


def test_calibrate_alpha_scenes_cli_writes_alpha_and_refuses_too_few_pixels(tmp_path, capsys):
    files = [str(save_capture(tmp_path / f"{n}.npz", c))
             for n, c, _ in _fog_scenes(0.25, "thick", 4)]
    out = tmp_path / "cal.yaml"
    walls = ["--walls", "x=-0.35", "x=0.35", "y=0.19", "y=-0.19"]
    assert cli.main(["calibrate", "alpha", "--scenes", *files, "--out", str(out),
                     "--min-snr", "1e6", *walls]) == 2
    assert "too few object pixels" in capsys.readouterr().err and not out.exists()
    assert cli.main(["calibrate", "alpha", "--scenes", *files, "--out", str(out), *walls]) == 0
    got = load_calibration(out).alpha
    assert abs(got - 0.25) < 0.01
    # without --scenes the striped-board procedure still needs its references
    assert cli.main(["calibrate", "alpha", *files, "--out", str(tmp_path / "x.yaml")]) == 2
    assert "--reference" in capsys.readouterr().err


def test_robust_alpha_driven_to_its_limit_is_refused_on_the_simulators_chamber(tmp_path, capsys):
    # the robust estimator's depth error on the object pixels keeps falling as alpha -> 1
    # (it compensates what the model misses): no value to write
    files = []
    for sc in (0, 1, 2):
        cap = World.from_params(scene=sc, fog="thick", width=80, height=60, seed=sc).capture()
        files.append(str(save_capture(tmp_path / f"s{sc}.npz", cap)))
        np.save(tmp_path / f"s{sc}_ref.npy", cap.depth_gt)
    refs = [str(tmp_path / f"s{sc}_ref.npy") for sc in (0, 1, 2)]
    out = tmp_path / "cal.yaml"
    walls = ["--walls", "x=-0.35", "x=0.35", "y=0.19", "y=-0.19"]
    assert cli.main(["calibrate", "robust", *files, "--reference", *refs, "--out", str(out),
                     "--region", "full", *walls]) == 2
    err = capsys.readouterr().err
    assert "alpha is at the bound 0.98" in err and "--no-alpha" in err and not out.exists()
    # with alpha kept, k0_in_fog and the table are fitted and beat no calibration held out
    assert cli.main(["calibrate", "robust", *files, "--reference", *refs, "--out", str(out),
                     "--region", "full", "--no-alpha", *walls]) == 0
    text = capsys.readouterr().out
    assert "held-out RMSE" in text and 0.3 < load_calibration(out).k0_in_fog < 1.0


def test_scene_alpha_with_kappa_on_its_lower_bound_is_refused(monkeypatch):
    # the realistic simulator's chamber drives kappa to 0 (its backscatter keeps its
    # polarization): alpha would be 1 because the bound says so, not the captures
    from politof_node.calibration import alpha_scenes
    real = alpha_scenes._fit

    def at_zero(data, x0=(1.0, 1.5)):
        s, k, cov, chi2 = real(data, x0)
        return s, 1e-12, cov, chi2
    monkeypatch.setattr(alpha_scenes, "_fit", at_zero)
    with pytest.raises(AtBoundError, match="kappa is at the bound"):
        calibrate_alpha_scenes(_fog_scenes(0.25, "thick", 0), load_calibration(),
                               load_settings(), walls=SIM_WALLS)


def test_rearming_k0_is_the_descatterer_armed_with_that_k0_bit_for_bit():
    # the calibration's k0 searches re-arm one descatterer per alpha (robust_fit._descatter)
    import dataclasses
    from politof_node.estimator import RobustDescatterer, estimate_state_robust
    from politof_node.estimator.glow import MONTE_CARLO_PSF
    from politof_node.methods import make_context
    cal, st = load_calibration(), load_settings()
    ctx = make_context(World.from_params(scene=1, fog="thick", width=80, height=60,
                                         seed=3).capture(), cal, st)
    rs = RobustSettings(fog_test=False, glow=MONTE_CARLO_PSF)
    s0 = estimate_state_robust(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, ctx.calib,
                               ctx.settings, rs)
    reused = RobustDescatterer(ctx.geometry, ctx.calib, ctx.settings, rs)
    reused.set_state(dataclasses.replace(s0, k0=0.71))
    depths = set()
    for k0 in (0.64, 0.70, 0.66):
        reused.set_k0(k0)
        fresh = RobustDescatterer(ctx.geometry, ctx.calib, ctx.settings, rs)
        fresh.set_state(dataclasses.replace(s0, k0=k0))
        a = reused.descatter(ctx.pair.cross)
        b = fresh.descatter(ctx.pair.cross)
        for f in ("depth", "amplitude", "phase", "confidence", "backscatter_amplitude"):
            assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), (k0, f)
        depths.add(np.nanmean(a.depth).item())
    assert len(depths) == 3          # k0 does change the depth: the test can tell
