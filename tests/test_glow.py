"""Issue 15, the model half: glow removal by phasor deconvolution, the fog-presence test that
does not fire in clear air, and the cross depth bit for bit without fog."""
import dataclasses

import numpy as np
import pytest

from politof_node.config import Calibration, ConfigError, Settings
from politof_node.estimator import RobustSettings, robust_settings_for
from politof_node.estimator.glow import GlowPSF, GlowRemoval, add_glow
from politof_node.methods import get_method, make_context
from politof_node.methods.robust import run_robust
from politof_node.sim import Camera, SensorModel, World
from politof_node.sim.geometry import make_scene

PSF = GlowPSF(coeffs=(0.7, 0.15), tau_max=2.5, radius_px_vga=10.0)


def _synthetic(H=120, W=160, sigma=0.9):
    """A direct target phasor image (a near box in front of a far background, amplitudes that
    differ), the fog-start phase and the optical depth the removal computes from them."""
    yy, xx = np.mgrid[0:H, 0:W]
    phi0 = np.full((H, W), 0.9, np.float32)
    near = (abs(xx - W / 2) < W / 6) & (abs(yy - H / 2) < H / 5)
    phase = np.where(near, 1.6, 2.6).astype(np.float32)
    amp = np.where(near, 300.0, 60.0).astype(np.float32) * (1 + 0.2 * np.sin(xx / 7.0))
    xr = (amp * np.cos(phase)).astype(np.float32)
    xi = (amp * np.sin(phase)).astype(np.float32)
    tau = sigma * (phase - phi0)
    return xr, xi, phi0, tau


def test_deconvolution_inverts_a_known_psf_blur():
    xr, xi, phi0, tau = _synthetic()
    sigma = 0.9
    W = xr.shape[1]
    w = PSF.weight(tau)
    yr, yi = add_glow(xr, xi, w, PSF.radius_px_vga * W / 640)
    glow = np.hypot(yr - xr, yi - xi)
    rem = GlowRemoval(PSF, xr.shape, phi0)
    er, ei = rem.remove(yr, yi, sigma)
    err = np.hypot(er - xr, ei - xi)
    amp = np.hypot(xr, xi)
    # the glow is large (a third of the direct light and more) and leaves less than 3 % of
    # itself; the phase of every pixel comes back to a few mrad (the blur moved it by far more)
    assert np.median(glow / amp) > 0.3
    assert np.sum(err ** 2) < 0.03 ** 2 * np.sum(glow ** 2)
    dphi_before = np.abs(np.angle((yr + 1j * yi) / (xr + 1j * xi)))
    dphi_after = np.abs(np.angle((er + 1j * ei) / (xr + 1j * xi)))
    assert np.percentile(dphi_before, 99) > 0.05
    assert np.percentile(dphi_after, 99) < 0.01


def test_no_optical_depth_is_a_no_op_bit_for_bit():
    xr, xi, phi0, _ = _synthetic()
    rem = GlowRemoval(PSF, xr.shape, phi0)
    for sigma in (0.0, float("nan")):
        er, ei = rem.remove(xr, xi, sigma)
        assert er is xr and ei is xi
    off = GlowRemoval(GlowPSF(coeffs=(0.0, 0.0), tau_max=2.0), xr.shape, phi0)
    er, ei = off.remove(xr, xi, 0.8)
    assert er is xr and ei is xi
    assert np.all(PSF.weight(np.zeros(5)) == 0)


def test_glow_option_is_validated_and_round_trips():
    rs = robust_settings_for(Calibration(), {"glow": {"coeffs": [0.5, 0.1], "tau_max": 2.0,
                                                      "radius_px_vga": 6}})
    assert rs.glow == GlowPSF((0.5, 0.1), 2.0, 6.0)
    assert robust_settings_for(Calibration(), {"glow": None}).glow is None
    with pytest.raises(ConfigError, match="unknown key"):
        robust_settings_for(Calibration(), {"glow": {"coef": [1]}})
    with pytest.raises(ConfigError, match="glow"):
        robust_settings_for(Calibration(), {"glow": "on"})
    with pytest.raises(ConfigError, match="radius_px_vga"):
        GlowPSF((0.5,), 1.0, 0.0)


def test_density_gauge_of_the_psf():
    # tau = density * (phi_T - phi0): the state's sigma, or its polarized backscatter energy
    # over a scale (the gauge that tracks the fog's density, docs/REALISTIC_FOG.md section 8)
    from types import SimpleNamespace
    st = SimpleNamespace(sigma=0.45, backscatter_energy=30.0)
    assert GlowPSF((0.5,), 1.0).density(st) == 0.45
    assert GlowPSF((0.5,), 1.0, gauge="energy", energy_scale_dn=60.0).density(st) == 0.5
    rs = robust_settings_for(Calibration(), {"glow": {"coeffs": [0.5], "tau_max": 1.0,
                                                      "gauge": "energy",
                                                      "energy_scale_dn": 40.0}})
    assert rs.glow.gauge == "energy" and rs.glow.density(st) == 0.75
    with pytest.raises(ConfigError, match="gauge"):
        GlowPSF((0.5,), 1.0, gauge="density")
    with pytest.raises(ConfigError, match="energy_scale_dn"):
        GlowPSF((0.5,), 1.0, gauge="energy", energy_scale_dn=0.0)


def test_the_descatterer_removes_glow_with_the_psf_gauge():
    # the same PSF with the energy gauge at a scale that gives the state's sigma back removes
    # exactly the same glow; another scale removes another amount
    cal, st = Calibration(), Settings()
    w = World.from_params(scene=0, fog="thick", width=80, height=60, seed=2)
    ctx = make_context(w.capture(), cal, st)
    rs = RobustSettings(fog_test=False, glow=PSF)
    from politof_node.estimator import RobustDescatterer, estimate_state_robust
    state = estimate_state_robust(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, ctx.calib,
                                  ctx.settings, rs)
    out = {}
    for name, scale in (("sigma", None), ("same", state.backscatter_energy / state.sigma),
                        ("half", 2 * state.backscatter_energy / state.sigma)):
        psf = PSF if scale is None else dataclasses.replace(PSF, gauge="energy",
                                                            energy_scale_dn=float(scale))
        d = RobustDescatterer(ctx.geometry, ctx.calib, ctx.settings, rs.with_(glow=psf))
        d.set_state(state)
        out[name] = d.descatter(ctx.pair.cross, confidence=False).depth
    np.testing.assert_allclose(out["same"], out["sigma"], rtol=0, atol=2e-6)
    assert np.nanmax(np.abs(out["half"] - out["sigma"])) > 1e-3


def _depolarizing(scene: int):
    s = make_scene(scene)
    s.objects = [dataclasses.replace(o, dop=0.0) for o in s.objects]
    s.chamber = dataclasses.replace(s.chamber, dop=0.0)
    return s


def _capture(scene, fog, seed, dop_zero=True, w=96, h=72):
    sc = _depolarizing(scene) if dop_zero else scene
    world = World(sc, fog, Camera.default(w, h), SensorModel(noise=True), seed)
    return world.capture(angles_deg=(90.0, 0.0), fmod_hz=80e6)


@pytest.mark.parametrize("scene,seed", [(0, 1), (3, 2), (7, 3)])
def test_without_fog_every_method_gives_the_cross_depth_exactly(scene, seed):
    """Perfectly depolarizing surfaces, no fog, tap noise: the polarization difference is pure
    noise; the fog test must not fire, and `polarimetric` and `robust` (with and without the
    glow removal) give the cross depth bit for bit."""
    cal, st = Calibration(), Settings()
    ctx = make_context(_capture(scene, "none", seed), cal, st)
    cross = get_method("cross")(ctx).depth
    for name in ("polarimetric", "robust"):
        out = get_method(name)(make_context(ctx.capture, cal, st))
        assert not out.state.fog_present and not out.state.valid, name
        assert np.array_equal(out.depth, cross, equal_nan=True), name
    out = run_robust(make_context(ctx.capture, cal, st), robust_settings_for(cal).with_(glow=PSF))
    assert np.array_equal(out.depth, cross, equal_nan=True)


def test_fog_test_false_in_clear_air_true_in_fog():
    cal, st = Calibration(), Settings()
    rs = RobustSettings()
    from politof_node.estimator import fog_presence
    for scene, seed in ((1, 4), (5, 5)):
        for dop_zero in (True, False):
            ctx = make_context(_capture(scene, "none", seed, dop_zero), cal, st)
            present, e, se, n = fog_presence(ctx.pair.parallel, ctx.pair.cross, ctx.geometry,
                                             st, rs)
            assert not present and n > 100, (scene, dop_zero, e, se)
        for fog in ("thin", "medium", "thick"):
            ctx = make_context(_capture(scene, fog, seed, True), cal, st)
            present, e, se, n = fog_presence(ctx.pair.parallel, ctx.pair.cross, ctx.geometry,
                                             st, rs)
            assert present and e > 0.3, (scene, fog, e, se)


def test_noise_far_above_the_model_does_not_pass_the_fog_test():
    """The test takes its standard errors from the pixels' scatter, not from the settings'
    noise model: with tap noise 10x what the settings assume it still says no fog."""
    cal, st = Calibration(), Settings()
    cap = _capture(2, "none", 6)
    rng = np.random.default_rng(0)
    taps = cap.taps.astype(np.float64)
    taps += rng.normal(0, 10 * st.read_noise_dn + 20, taps.shape)
    noisy = dataclasses.replace(cap, taps=taps.astype(cap.taps.dtype))
    ctx = make_context(noisy, cal, st)
    from politof_node.estimator import fog_presence
    present, e, se, n = fog_presence(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, st,
                                     RobustSettings())
    assert not present, (e, se, n)


# -- the Monte Carlo's component tallies, object pixels, the PSF fit ------------------------

@pytest.fixture(scope="module")
def thick_world():
    from politof_node.sim.realistic import RealisticWorld
    return RealisticWorld.from_params(scene=0, fog="thick", width=48, height=36, seed=0,
                                      photons=20_000)


def test_component_tallies_add_up_to_the_cross_frame(thick_world):
    from politof_node.sim.realistic import SHARES, cross_components
    ph = thick_world.expected_phasors(80e6)
    parts = cross_components(ph)
    assert list(parts) == list(SHARES)
    s, z = ph.at_angle(90.0)
    s_sum = sum(p[0] for p in parts.values())
    z_sum = sum(p[1] for p in parts.values())
    light = s - ph.ambient - np.float32(ph.dark_e_per_s)
    assert np.allclose(s_sum, light, rtol=1e-4, atol=1e-3 * float(light.max()))
    assert np.allclose(z_sum, z, rtol=1e-4, atol=1e-3 * float(np.abs(z).max()))
    assert float(parts["glow"][0].sum()) > 0.1 * float(parts["direct"][0].sum())


def test_object_pixels_are_the_objects_with_signal(thick_world):
    from politof_node.object_pixels import capture_object_mask, object_mask
    from politof_node.sim.realistic import RealisticWorld
    clear = RealisticWorld.from_params(scene=0, fog="none", width=48, height=36, seed=0,
                                       photons=5_000)
    m = object_mask(clear)
    walls = clear.surface_index == 0
    assert m.any() and not np.any(m & walls)
    objects = ~walls & np.isfinite(clear.depth_gt)
    assert np.count_nonzero(m) > 0.8 * np.count_nonzero(objects)
    # a capture's object pixels are its scene's without fog, whatever its fog
    cap = thick_world.capture(angles_deg=(90.0, 0.0), fmod_hz=80e6)
    assert np.array_equal(capture_object_mask(cap), m)
    from politof_node.evaluate import evaluate_capture
    rows, _ = evaluate_capture(cap, "c", ["cross"], Calibration(), Settings(), region="object")
    have = m & np.isfinite(get_method("cross")(make_context(cap, Calibration(), Settings())).depth)
    assert rows[0].n_pixels == np.count_nonzero(have) > 0
    bad = dataclasses.replace(cap, meta={k: v for k, v in cap.meta.items() if k != "scene"})
    with pytest.raises(ValueError, match="scene"):
        capture_object_mask(bad)


def test_the_fit_recovers_a_known_psf():
    from politof_node.glowfit import RADII_PX_VGA, GlowSample, fit_glow_psf
    true = GlowPSF(coeffs=(0.6, 0.2), tau_max=3.0, radius_px_vga=RADII_PX_VGA[6])
    samples = []
    for sigma in (0.3, 0.6, 0.9):
        xr, xi, phi0, tau = _synthetic(sigma=sigma)
        yr, yi = add_glow(xr, xi, true.weight(tau), true.radius_px_vga * xr.shape[1] / 640)
        samples.append(GlowSample(surface=xr + 1j * xi.astype(np.float64),
                                  glow=(yr - xr) + 1j * (yi - xi).astype(np.float64),
                                  tau=tau.astype(np.float64)))
    psf, unexplained = fit_glow_psf(samples)
    assert psf.radius_px_vga == true.radius_px_vga
    assert np.allclose(psf.coeffs, true.coeffs, atol=0.01)
    assert unexplained < 1e-3


def test_leave_one_scene_out_benchmark_runs_and_keeps_clear_air_at_cross(tmp_path, capsys,
                                                                        monkeypatch):
    """The benchmark end to end on two tiny scenes: it calibrates through the public
    calibrate_robust on the other scene only, prints the targets, and every fog-free capture
    scores exactly cross's RMSE for every method."""
    import json
    from politof_node.calibration import robust as robust_cal
    from politof_node.cli import loso
    seen = []
    real = robust_cal.calibrate_robust

    def spy(items, *a, **kw):
        seen.append(sorted({name.split("_")[0] for name, _, _ in items}))
        return real(items, *a, **kw)
    monkeypatch.setattr(robust_cal, "calibrate_robust", spy)
    assert loso.main(["--out", str(tmp_path), "--scenes", "0,1", "--size", "48x36",
                      "--photons", "5000"]) == 0
    text = capsys.readouterr().out
    assert "Targets" in text and "Shares of the cross-frame light" in text
    out = json.loads((tmp_path / "loso.json").read_text())
    for s in ("0", "1"):
        none = out["scores"][s]["none"]
        assert none["robust"] == none["cross"] == none["polarimetric"] == none["robust-glow"]
    # fold 0 calibrates on scene 1 only and fold 1 on scene 0 only, each twice (robust, glow)
    assert seen == [["scene01"]] * 2 + [["scene00"]] * 2
    sh = out["shares"]
    assert sh["none"]["glow"] == 0 and sh["thick"]["glow"] > sh["thin"]["glow"] > 0
    assert sum(sh["thick"].values()) == pytest.approx(1.0)


def test_ablation_scores_object_pixels(tmp_path, monkeypatch):
    """The ablation's third table: object pixels against the geometric depth (the fog-free
    capture: robust equals cross there)."""
    from politof_node.cli import ablation
    from politof_node.sim.realistic import write_realistic_set
    monkeypatch.setattr(ablation, "EVAL_SCENES", (0,))
    monkeypatch.setattr(ablation, "CALIBRATION_SCENES", (6,))
    monkeypatch.setattr(ablation, "FOGS", ("none", "thick"))
    kw = dict(fogs=("none", "thick"), width=40, height=30, photons=4000)
    write_realistic_set(tmp_path / "eval", scenes=(0,), **kw)
    write_realistic_set(tmp_path / "cal", scenes=(6,), **kw)
    rows = [r for r in ablation.ROWS if r.name in ("cross", "robust")]
    res = ablation.run_ablation(tmp_path / "eval", tmp_path / "cal", rows=rows, log=None)
    obj = res["rmse"]["object"]
    assert obj["robust"]["none"] == obj["cross"]["none"] and np.isfinite(obj["cross"]["thick"])
    assert obj["cross"]["thick"] != res["rmse"]["geometric"]["cross"]["thick"]
    assert "object pixels against the geometric depth" in ablation.markdown(res, "politof ablation")


def test_oracle_budget_and_error_split_add_up(tmp_path):
    """The oracle's direct light alone is the geometric depth; the error split's terms add up
    to the estimator's own error (exactly but for the depth's curvature in phase), and
    without fog there is nothing but interreflections and noise."""
    from politof_node.cli import loso
    from politof_node.config import load_calibration, load_settings
    from politof_node.estimator import robust_settings_for
    cal, st = load_calibration(), load_settings()
    items = loso._simulate(tmp_path, 0, 64, 48, 20000, 0)
    rs = robust_settings_for(cal).with_(k0_in_fog=0.62)
    for fog in ("none", "thick"):
        it = items[fog]
        assert it.parts is not None
        b = loso.oracle_budget(it, cal, st)
        assert b["direct only"] < 1e-3
        assert b["all light (noise-free cross)"] > 0.5
        r = loso.error_attribution(it, cal, rs, st)
        assert abs(r["sum"][0] - r["total"][0]) < 0.02 * r["total"][0]
        assert abs(r["sum"][1] - r["total"][1]) < 0.02 * abs(r["total"][0])
        assert abs(r["k"][1]) < 1e-3                   # the frame's phase is the tallies'
        if fog == "none":
            assert r["backscatter"][0] == r["forward"][0] == 0
            assert r["glow"][0] < 0.01          # the float32 target phasor's rounding
            assert r["interreflection"][0] > 1.0
        else:
            assert r["backscatter"][0] > 0 and r["glow"][0] > 0
    # the tallies are read back with their components
    again = loso._simulate(tmp_path, 0, 64, 48, 20000, 0)
    assert np.array_equal(again["thick"].parts["glow"], items["thick"].parts["glow"])
