"""The near-field backscatter model of an open scene (docs/RANGE.md, "The near field"):
the model against the simulator's integral with the same constants, sigma from the
polarization difference, clear air bit for bit cross-mf, and no phantoms in dense smoke."""
import numpy as np
import pytest

from politof_node.config import (Calibration, ConfigError, FogStart, NearField, Settings,
                                 load_calibration, save_calibration)
from politof_node.estimator.nearfield import (NearFieldParams, NearFieldTable,
                                              cumulative_backscatter, range_nodes)
from politof_node.methods import get_method, make_context
from politof_node.methods.registry import geometry_for
from politof_node.sim.rangeset import range_world

SET = [80e6, 60e6, 50e6]


def open_calibration(world, nearfield=True):
    return Calibration(fog_start=FogStart("plane", 0.02), fog_end=None,
                       k0_by_fmod={int(f / 1e6): world.sensor.k0(f) for f in SET},
                       nearfield=NearField() if nearfield else None)


def test_the_calibration_holds_the_near_field_constants():
    cal = Calibration(nearfield={"emission_cos_power": 2.5, "phase_g_back": 0.6})
    assert isinstance(cal.nearfield, NearField)
    assert cal.nearfield.emission_cos_power == 2.5 and cal.nearfield.phase_g == 0.85
    assert Calibration().nearfield is None
    for bad, why in (({"phase_g": 1.0}, "phase_g"), ({"polarizer_leak": -1}, "leak"),
                     ({"nope": 1}, "unknown"), ("yes", "mapping")):
        with pytest.raises(ConfigError, match=why):
            Calibration(nearfield=bad)


def test_the_near_field_constants_survive_a_calibration_file(tmp_path):
    cal = Calibration(fog_end=None, nearfield=NearField(phase_back_fraction=0.05))
    back = load_calibration(save_calibration(tmp_path / "c.yaml", cal))
    assert back == cal and back.nearfield.phase_back_fraction == 0.05


def test_the_quadrature_converges():
    rays = np.array([[0.0, 0.0, 1.0], [0.3, -0.2, 0.93]])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    p = NearFieldParams(3.0, 0.85, 0.03, 0.7, 1e-3, np.array([-0.04, 0, 0]), 0.02)
    r0 = 0.02 / rays[:, 2]
    t = range_nodes(0.5)
    fine = np.unique(np.concatenate([t, 0.5 * (t[1:] + t[:-1])]))
    a = cumulative_backscatter(rays, r0, p.b, p.z0, 0.5, 0.75, SET, 3.0, p.pf, t)
    b = cumulative_backscatter(rays, r0, p.b, p.z0, 0.5, 0.75, SET, 3.0, p.pf, fine)
    for i in (3, 4):          # the phasors, polarized and unpolarized, to the end
        rel = np.abs(a[i][..., -1] - b[i][..., -1]) / np.abs(b[i][..., -1])
        assert np.all(rel < 2e-3), rel


@pytest.mark.parametrize("fog", ["vis15", "vis4"])
def test_the_model_is_the_simulators_integral_given_the_same_constants(fog):
    """With the rig's constants (which NearField's defaults are) and the true sigma_t, the
    model's cross backscatter phase and ratio R are the simulator's (sim.fog.backscatter,
    integrated independently), the integrals ending at each pixel's surface."""
    world = range_world("road", fog, (32, 24), 0, noise=False)
    f = 80e6
    e = world.expected_phasors(f)
    leak = world.polarizer_leak
    z = leak * e.z_bs_pol + 0.5 * (1 + leak) * e.z_bs_unpol
    s = leak * e.s_bs_pol + 0.5 * (1 + leak) * e.s_bs_unpol
    cap = world.capture(fmod_hz=[f])
    cal = open_calibration(world)
    g = geometry_for(cap, cal, Settings(max_depth_m=14), f)
    st = world.fog.sigma_t
    tab = NearFieldTable(g.rays, NearFieldParams.from_calibration(cal, g.b), st,
                         st * 1.5, f)          # kappa = sigma_t (1 - alpha) / alpha, alpha 0.4
    rng = world.range_gt
    ur, ui, R, psi = tab.lookup(np.where(np.isfinite(rng), rng, np.nan))
    dphi = np.angle(z * np.exp(-1j * psi.astype(np.float64)))
    assert np.max(np.abs(dphi)) < 2e-3
    assert np.max(np.abs(R / (e.k0 * s / np.abs(z)) - 1)) < 2e-3
    # the closed forms' backscatter is not: the model matters
    tab_far = tab.lookup(None)
    assert np.max(np.abs(np.angle(z * np.exp(-1j * tab_far[3])))) > 2e-3 or fog == "vis4"


@pytest.mark.parametrize("fog, sigma_t", [("vis15", 0.2608), ("vis8", 0.489)])
def test_sigma_t_comes_from_the_polarization_difference(fog, sigma_t):
    world = range_world("corridor", fog, (64, 48), 0, noise=False)
    cap = world.capture(fmod_hz=SET)
    ctx = make_context(cap, open_calibration(world), Settings(max_depth_m=14, frequencies_hz=SET))
    state = get_method("range").estimate(ctx)
    assert state.fog_present and state.valid
    assert state.alpha * state.sigma_per_m == pytest.approx(sigma_t, rel=0.03)
    # the closed forms' estimate is an order of magnitude off (docs/RANGE.md)
    ctx2 = make_context(cap, open_calibration(world, False),
                        Settings(max_depth_m=14, frequencies_hz=SET))
    st2 = get_method("range").estimate(ctx2)
    assert not st2.alpha * st2.sigma_per_m == pytest.approx(sigma_t, rel=0.3)


def test_range_in_clear_air_is_cross_mf_bit_for_bit():
    world = range_world("road", "clear", (64, 48), 0)
    cap = world.capture(fmod_hz=SET)
    for nearfield in (True, False):
        ctx = make_context(cap, open_calibration(world, nearfield),
                           Settings(max_depth_m=14, frequencies_hz=SET, min_amplitude_dn=2))
        rng, base = get_method("range")(ctx), get_method("cross-mf")(ctx)
        assert not rng.state.fog_present and not rng.state.valid
        assert np.isfinite(base.depth).mean() > 0.3          # the sky has none
        assert np.array_equal(rng.depth, base.depth, equal_nan=True)
        assert np.array_equal(rng.confidence, base.confidence)


def _figures(fog, scene="road", size=(80, 60), seed=0):
    world = range_world(scene, fog, size, seed)
    cap = world.capture(fmod_hz=SET)
    ctx = make_context(cap, open_calibration(world),
                       Settings(max_depth_m=14, frequencies_hz=SET, min_amplitude_dn=2))
    out = get_method("range")(ctx)
    truth = world.truth(SET, angle_deg=90.0)
    gt = cap.depth_gt
    far = truth.object_mask & np.isfinite(gt) & (gt > 1.87)
    vis = truth.direct_visible(3.0)[0] & far
    pub = np.isfinite(out.depth) & far
    gross = pub & (np.abs(out.depth - gt) > 0.5)
    cover = np.count_nonzero(vis & pub & ~gross) / max(np.count_nonzero(vis), 1)
    return np.count_nonzero(vis), cover, np.count_nonzero(gross), np.count_nonzero(pub)


def test_smoke_gets_depth_beyond_one_cycle_without_phantoms():
    n_vis, cover, gross, pub = _figures("vis15")
    assert n_vis > 100 and cover > 0.85 and gross <= 0.02 * pub


def test_dense_smoke_publishes_no_phantoms():
    """4 m visibility: no object beyond 1.87 m is visible; the residual of the backscatter
    (80-100 DN against a direct return of hundredths of a DN) must not become a depth."""
    n_vis, cover, gross, pub = _figures("vis4")
    assert n_vis == 0 and gross == 0


def test_a_near_field_model_that_does_not_fit_publishes_nothing():
    """Constants off by a little (the emission profile cos^2.5 instead of the rig's cos^3)
    give a sigma that depends on the frequency it is measured at: the state is refused and
    the method publishes no depth, not cross-mf's and not the wrong model's phantoms."""
    world = range_world("road", "vis8", (80, 60), 0)
    cap = world.capture(fmod_hz=SET)
    st = Settings(max_depth_m=14, frequencies_hz=SET, min_amplitude_dn=2)
    good = get_method("range")(make_context(cap, open_calibration(world), st))
    assert good.state.valid and good.state.model_check["frequency_z"] < 4.0
    cal = open_calibration(world)
    cal.nearfield = NearField(emission_cos_power=2.5)
    out = get_method("range")(make_context(cap, cal, st))
    assert out.state.fog_present and not out.state.valid
    assert out.state.model_check["frequency_z"] > 4.0
    assert not np.any(np.isfinite(out.depth))
