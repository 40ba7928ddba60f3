"""Issue 7: the realistic simulator (Mie, polarized Monte Carlo) and the robust estimator.

Small images (<= 80x60) and bounded photon counts keep the file to a few tens of seconds.
"""
import numpy as np
import pytest

from model_capture import step_depth
from politof_node.estimator import model as scattering
from politof_node.capture import Capture, load_capture
from politof_node.config import Calibration, FogStart, Settings, model_settings
from politof_node.geometry import Geometry
from politof_node.methods import get_method, make_context, run_method
from politof_node.sim import Camera, Fog, SensorModel, World
from politof_node.sim import montecarlo as mc
from politof_node.sim.fog import backscatter
from politof_node.sim.mie import DropletCloud, bhmie, mie_phase_matrix, scalar_phase_matrix
from politof_node.sim.realistic import EFFECTS, RealisticWorld, write_realistic_set
import politof_node.estimator as R
from politof_node.cli import ablation
from politof_node.calibration.robust_fit import RobustCalibration, calibrate
from politof_node.estimator import ForwardDelayTable, weighted_median
from politof_node.methods.robust import run_robust

F80 = 80e6


# -- Mie --------------------------------------------------------------------------------------

def test_mie_limits_and_phase_matrix():
    m = 1.33 + 0j
    x = 0.05
    _, _, _, qs = bhmie(x, m, np.array([1.0]))
    rayleigh = 8 / 3 * x ** 4 * abs((m * m - 1) / (m * m + 2)) ** 2
    assert qs == pytest.approx(rayleigh, rel=1e-3)
    _, _, qe, _ = bhmie(1000.0, m, np.array([1.0]))
    assert qe == pytest.approx(2.0, abs=0.03)                  # extinction paradox
    pm = mie_phase_matrix(DropletCloud())
    th = pm.theta
    norm = np.trapezoid(pm.m11 * np.sin(th), th) * 2 * np.pi
    assert norm == pytest.approx(1.0, abs=1e-6)
    # any sphere at 180 degrees: m12 = 0, m33 = -m11 (backscatter keeps linear polarization)
    assert abs(pm.m12[-1]) < 1e-9 * pm.m11[-1]
    assert pm.m33[-1] == pytest.approx(-pm.m11[-1], rel=1e-9)
    assert 0.6 < pm.g < 0.9 and 10 < pm.lidar_ratio_sr < 40
    # sampling follows m11 sin(theta): the mean cosine is g
    u = np.random.default_rng(0).random(200_000)
    assert np.mean(np.cos(pm.sample_theta(u))) == pytest.approx(pm.g, abs=0.01)


# -- Monte Carlo against the single-scattering integral --------------------------------------

def _world(scene, sigma_t, w=80, h=60):
    fog = Fog(sigma_t=sigma_t, alpha=0.999999, truncate_at_surface=True, albedo=1.0)
    return World(scene, fog, Camera.default(w, h), SensorModel(noise=False))


def _run(world, medium, photons, seed=0, bin_px=2):
    H, W = world.shape
    h = world._hits
    return mc.run(world.scene, world.camera, medium, world.range_gt.astype(float),
                  h.surface.reshape(H, W), h.normal.reshape(H, W, 3), (F80,),
                  mc.MonteCarloConfig(photons=photons, bin_px=bin_px, seed=seed))


def test_monte_carlo_single_scattering_matches_the_quadrature():
    """Scalar medium (the fast simulator's phase function, no polarization): the Monte Carlo's
    first-scattering light per pixel, truncated at the surface, is the numeric integral."""
    world = _world(0, 1.06)
    pm = scalar_phase_matrix(world.fog.phase_function, albedo=1.0)
    res = _run(world, mc.Medium(1.06, pm), 150_000)
    sI, _, _, zI, _, _ = res.volume_per_pixel(world.range_gt, ("single",), F80)
    v = world.rays.reshape(-1, 3)
    r_b = np.minimum(world.range_gt.ravel(), 1.0 / v[:, 2])
    bs = backscatter(v, world.fog_start_range.ravel(), r_b, world.camera.light_offset_m,
                     world.fog, [F80], phase_function=pm.phase_function)
    q = (bs.s_pol + bs.s_unpol).reshape(world.shape)
    qz = (bs.z_pol[0] + bs.z_unpol[0]).reshape(world.shape)
    assert sI.sum() / q.sum() == pytest.approx(1.0, abs=0.02)
    assert abs(np.angle(zI.sum() / qz.sum())) < 0.02
    # blocks of 10 x 10 pixels
    blk = lambda a: a.reshape(6, 10, 8, 10).sum(axis=(1, 3))
    assert np.max(np.abs(blk(sI) / blk(q) - 1)) < 0.15
    # the energy budget closes: absorbed + lost through the front + left after max events
    tot = res.info["absorbed"] + res.info["lost_front"] + res.info["max_events_weight"]
    assert tot == pytest.approx(1.0, abs=0.01)


def test_monte_carlo_polarized_single_scattering_and_depolarizing_orders():
    """Mie phase matrix: the Monte Carlo's single scattering matches the Stokes quadrature
    (fully polarized along the source in this geometry); higher orders depolarize."""
    world = _world(9, 1.5)
    med = mc.Medium(1.5, mie_phase_matrix())
    res = _run(world, med, 120_000, seed=1)
    v = world.rays.reshape(-1, 3)
    r_b = np.minimum(world.range_gt.ravel(), 1.0 / v[:, 2])
    (qI, qQ, qU), _ = mc.single_scatter_stokes(v, world.fog_start_range.ravel(), r_b,
                                                world.camera.light_offset_m, med, [F80])
    sI, sQ, sU = res.volume_per_pixel(world.range_gt, ("single",))
    assert sI.sum() / qI.sum() == pytest.approx(1.0, abs=0.03)
    assert qQ.sum() / qI.sum() == pytest.approx(1.0, abs=1e-6)
    assert sQ.sum() / sI.sum() == pytest.approx(1.0, abs=1e-6)
    mI, mQ, _ = res.volume_per_pixel(world.range_gt, ("multiple",))
    dop = mQ.sum() / mI.sum()
    assert 0.1 < dop < 0.8                        # multiple scattering depolarizes, partly
    assert 0.1 < mI.sum() / sI.sum() < 1.0


def test_monte_carlo_without_fog_sees_only_interreflections():
    world = _world(0, 0.0)
    res = _run(world, mc.Medium(0.0, mie_phase_matrix()), 20_000)
    assert not np.any(res.vol_I)
    H, W = world.shape
    E, Ez = res.indirect_irradiance(world._hits.surface.reshape(H, W), fmod_hz=F80)
    lit = world.lit
    assert np.mean(E[lit] > 0) > 0.9
    # light from other surfaces travels further: it arrives late
    assert np.angle(Ez[lit].sum()) > 0.1


# -- the realistic world ---------------------------------------------------------------------

def _cross_bias_cm(world):
    from politof_node.sim.realistic import cross_depth
    d, _ = cross_depth(world)
    ok = np.isfinite(d)
    return float(np.mean(d[ok] - world.depth_gt[ok]) * 100)


def test_realistic_world_effects_are_selectable():
    cam = Camera.default(48, 36)
    sensor = SensorModel(noise=False)
    cfg = mc.MonteCarloConfig(photons=30_000)
    # single scattering alone keeps the source polarization: the cross frame is almost clean
    w1 = RealisticWorld(0, "thick", cam, sensor, effects={"truncate"}, mc=cfg)
    assert w1.monte_carlo() is None
    assert abs(_cross_bias_cm(w1)) < 0.2
    # forward-scattered target light arrives late: the cross depth moves away
    w2 = RealisticWorld(0, "thick", cam, sensor, effects={"truncate", "forward"}, mc=cfg)
    assert _cross_bias_cm(w2) > 0.2
    # multiple scattering brings unpolarized backscatter: the cross depth comes closer
    w3 = RealisticWorld(0, "thick", cam, sensor, effects={"truncate", "multiple"}, mc=cfg)
    assert _cross_bias_cm(w3) < -0.5
    e = w3.expected_phasors(F80)
    assert np.all(e.components["multiple_I"] >= e.components["multiple_Q"] - 1e-3)
    with pytest.raises(ValueError, match="effects"):
        RealisticWorld(0, "thick", cam, sensor, effects={"rain"})


def test_realistic_set_is_written_and_loads(tmp_path):
    paths = write_realistic_set(tmp_path, scenes=[1], fogs=("none", "thick"), width=48,
                                height=36, photons=20_000)
    assert len(paths) == 2
    cap = load_capture(paths[1])
    assert cap.taps.shape == (2, 4, 36, 48) and cap.meta["source"] == "politof_node.sim.realistic"
    assert cap.meta["effects"] == sorted(EFFECTS)
    ref = np.load(tmp_path / "scene01_reference_depth.npy")
    # the reference is the no-fog measurement: geometric depth plus the chamber's multipath
    ok = np.isfinite(ref) & np.isfinite(cap.depth_gt)
    assert ok.mean() > 0.8
    assert 0 < np.mean(ref[ok] - cap.depth_gt[ok]) < 0.1
    items = ablation.items_of(tmp_path, [1], ["none", "thick"])
    assert [i[3] for i in items] == ["none", "thick"]


# -- the robust estimator --------------------------------------------------------------------

def truncated_capture(depth, sigma=0.8, alpha=0.4, k0=0.71, k0_target=None, T=200.0, P=400.0,
                      U=400.0, amb=30.0, fx=150.0, noise=0.0, seed=0):
    """Capture following the estimator's model with every integral ending at the target
    (METHOD.md sections 2-5, phi_end = target phase), DoP decaying from the camera.
    ``k0_target``: the target light's contrast (default k0); ``noise``: Gaussian tap noise
    [DN]."""
    H, W = depth.shape
    K = np.array([[fx, 0, (W - 1) / 2], [0, fx, (H - 1) / 2], [0, 0, 1.0]])
    b = (-0.04, 0.0, 0.0)
    g = Geometry(K, (H, W), b, F80, FogStart("plane", 0.3))
    p0, pT = g.phi0, g.phase_from_depth(depth)
    si = alpha * sigma

    def J(k):
        return np.exp(-k * p0) * scattering.J_scaled(k, p0, pT)
    zSp, sSp = P * J(sigma - 1j), P * J(sigma).real / k0
    zSu = U * (J(si - 1j) - J(sigma - 1j))
    sSu = U * (J(si).real - J(sigma).real) / k0
    zT, sT = T * np.exp(1j * pT), T / (k0 if k0_target is None else k0_target)
    rng = np.random.default_rng(seed)
    frames = []
    for a in (90.0, 0.0):
        c2 = np.cos(np.deg2rad(a)) ** 2
        z = c2 * zSp + 0.5 * zSu + 0.5 * zT
        s = c2 * sSp + 0.5 * sSu + 0.5 * sT
        taps = np.stack([s + amb + np.real(z * np.exp(-1j * k * np.pi / 2)) for k in range(4)])
        frames.append(taps + noise * rng.standard_normal(taps.shape))
    return Capture(taps=np.stack(frames).astype(np.float32),
                   ambient=np.full((2, H, W), amb, np.float32), angles_deg=np.array([90.0, 0.0]),
                   fmod_hz=F80, K=K, light_offset_m=np.array(b), depth_gt=depth.astype(np.float32))


def _rmse_mm(depth, gt):
    return float(np.sqrt(np.nanmean((depth - gt) ** 2)) * 1000)


def test_every_option_off_is_the_estimator():
    from politof_node.sim import simulate
    cap = simulate(scene=0, fog="thick", width=64, height=48, seed=0)
    ctx = make_context(cap, Calibration(), Settings())
    a = get_method("polarimetric")(ctx)
    b = run_robust(ctx, R.RobustSettings.off())
    assert np.array_equal(a.depth, b.depth, equal_nan=True)


def test_fog_test_leaves_the_cross_depth_unchanged_without_fog():
    from politof_node.sim import simulate
    cal, st = Calibration(), Settings()
    clear = make_context(simulate(scene=0, fog="none", width=64, height=48, seed=3), cal, st)
    out = run_robust(clear, R.RobustSettings())
    assert not out.state.fog_present and not out.state.valid
    assert out.state.earliness < 0.2
    cross = get_method("cross")(clear)
    assert np.array_equal(out.depth, cross.depth, equal_nan=True)
    # without the test the estimator subtracts what the target's residual polarization
    # makes look like backscatter
    assert run_robust(clear, R.RobustSettings(fog_test=False)).state.valid
    thin = make_context(simulate(scene=0, fog="thin", width=64, height=48, seed=3), cal, st)
    s = run_robust(thin, R.RobustSettings()).state
    assert s.fog_present and s.earliness > 0.4


def test_truncated_integrals_invert_the_truncated_model():
    d = step_depth()
    cap = truncated_capture(d, sigma=0.5)
    ctx = make_context(cap, Calibration(fog_end=None), model_settings())
    base = get_method("polarimetric")(ctx)
    off = R.RobustSettings.off(regularization="none")
    tr = run_robust(ctx, off.with_(truncate_sigma=True, truncate_iterations=3))
    assert _rmse_mm(base.depth, d) > 5
    assert _rmse_mm(tr.depth, d) < 0.2
    assert tr.state.sigma == pytest.approx(0.5, rel=0.02)


@pytest.mark.parametrize("model", ["mean", "exact"])
def test_truncated_sigma_inversion(model):
    rng = np.random.default_rng(0)
    p0 = rng.uniform(0.5, 0.7, 500)
    sig = np.exp(rng.uniform(np.log(0.05), np.log(10), 500))
    pe = p0 * rng.uniform(1.05, 5, 500)
    if model == "mean":
        def fwd(s):
            return scattering.E1_scaled(s, p0, pe) / scattering.J_scaled(s, p0, pe) - p0
    else:
        def fwd(s):
            return np.angle(scattering.J_scaled(s - 1j, p0, pe))
    D = fwd(sig)
    est = R.truncated_sigma(D, p0, pe, model)
    assert np.all(np.isfinite(est))
    assert np.max(np.abs(fwd(est) - D)) < 1e-4          # phase residual [rad]


def test_weighted_median():
    assert weighted_median([1, 2, 3], [1, 1, 1]) == 2
    assert weighted_median([1, 2, 3], [1, 1, 10]) == 3
    assert weighted_median([1, np.nan, 3], [5, 1, 1]) == 1
    assert np.isnan(weighted_median([np.nan], [1]))


def test_guided_regularisation_beats_the_per_pixel_root_under_noise():
    """Eq. (16) amplifies tap noise; the edge-aware regularisation takes most of it out
    (depth edges kept: the step scene's edges are in the error too)."""
    d = step_depth(H=60, W=80)
    cap = truncated_capture(d, sigma=1.0, T=200.0, U=800.0, noise=1.0, seed=2)
    ctx = make_context(cap, Calibration(fog_end=None), model_settings())
    off = R.RobustSettings.off(truncate_sigma=True, truncate_iterations=2)
    per_pixel = run_robust(ctx, off.with_(regularization="none"))
    guided = run_robust(ctx, off.with_(regularization="guided", radius_px_vga=24))
    assert _rmse_mm(guided.depth, d) < 0.7 * _rmse_mm(per_pixel.depth, d)


def test_noise_confidence_ranks_the_errors():
    """Where eq. (16) amplifies noise the confidence says so: the more confident half of the
    pixels has the smaller errors, which the shot/read-noise confidence alone misses."""
    d = step_depth(H=60, W=80)
    cap = truncated_capture(d, sigma=1.0, T=200.0, U=800.0, noise=1.0, seed=4)
    ctx = make_context(cap, Calibration(fog_end=None), model_settings())
    rs = R.RobustSettings.off(regularization="none", truncate_sigma=True, truncate_iterations=2,
                              noise_confidence=True)
    out = run_robust(ctx, rs)
    plain = run_robust(ctx, rs.with_(noise_confidence=False))
    ok = np.isfinite(out.depth)
    assert np.all(out.confidence[ok] <= plain.confidence[ok] + 1e-6)
    err = np.abs(out.depth - d)

    def halves(c):
        hi = ok & (c >= np.median(c[ok]))
        return np.sqrt(np.mean(err[hi] ** 2)), np.sqrt(np.mean(err[ok & ~hi] ** 2))
    hi, lo = halves(out.confidence)
    assert hi < 0.7 * lo
    assert hi < 0.8 * halves(plain.confidence)[0]


def test_forward_delay_table_fit_and_calibration_round_trip(tmp_path):
    tau = np.linspace(0, 2, 400)
    dL = 0.01 * tau - 0.002 * tau ** 2
    t = ForwardDelayTable.fit(tau, dL, degree=2)
    assert t.coeffs_m == pytest.approx([0.01, -0.002], abs=1e-9)
    # held at the calibrated range's end
    v = t.path_bias_m(1.0, np.array([0.5, 10.0], np.float32), np.array([0.5, 0.5], np.float32))
    assert v[0] == 0 and v[1] == pytest.approx(t.path_bias_m(1.0, [t.tau_max + 0.5], [0.5])[0])
    rc = RobustCalibration(alpha=0.5, k0_in_fog=0.68, delay=t, rmse_cm_before_delay=1.2,
                           rmse_cm=1.0, captures=["a"])
    back = RobustCalibration.load(rc.save(tmp_path / "robust.yaml"))
    assert back.to_dict() == rc.to_dict()


def test_calibration_finds_the_contrast_of_target_light():
    """Light with contrast 0.68 read with the dark-room k0 = 0.71: over-subtraction; the
    calibration finds 0.68 from known depth."""
    d = step_depth()
    items = [(f"s{s}", truncated_capture(d, sigma=s, k0=0.68), d) for s in (0.6, 1.2)]
    cal, st = Calibration(fog_end=None, k0=0.71), model_settings()
    rs = R.RobustSettings.off(regularization="none", truncate_sigma=True, truncate_iterations=3)
    rc = calibrate(items, cal, st, rs, fit_alpha=False, fit_delay=False, k0_range=(0.62, 0.72))
    assert rc.k0_in_fog == pytest.approx(0.68, abs=0.002)
    before = run_robust(make_context(items[0][1], cal, st), rs)
    after = run_robust(make_context(items[0][1], cal, st), rs.with_(k0_in_fog=rc.k0_in_fog))
    assert _rmse_mm(after.depth, d) < 0.3 * _rmse_mm(before.depth, d)


def test_registered_methods_and_doc_block(tmp_path):
    from politof_node.methods import available_methods
    names = available_methods()
    assert "robust" in names and "robust-truncation" in names
    cap = truncated_capture(step_depth(), sigma=1.0)
    out = run_method("robust", cap, Calibration(fog_end=None), model_settings())
    assert out.state.valid and np.isfinite(out.depth).mean() > 0.9
    doc = tmp_path / "doc.md"
    doc.write_text("# title\n\ntext\n")
    ablation.write_into_doc(doc, "| a |\n|---|")
    ablation.write_into_doc(doc, "| b |\n|---|")
    body = doc.read_text()
    assert body.count(ablation.MARK_BEGIN) == 1 and "| b |" in body and "| a |" not in body
    assert body.startswith("# title")
