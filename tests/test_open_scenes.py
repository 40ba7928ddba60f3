"""Open scenes in the fast simulator: the corridor and the road, fog from the camera's window
without a back wall, one bounce of interreflection, the direct return's ground truth, and
multi-frequency capture sets."""
import math

import numpy as np
import pytest
from scipy.special import exp1

from politof_node.capture import load_capture
from politof_node.cli import main as cli_main
from politof_node.sim import Camera, SensorModel, World, make_scene
from politof_node.sim.fog import (WINDOW_Z_M, Fog, backscatter, open_fog_range,
                                  sigma_t_from_visibility)
from politof_node.sim.rangeset import truth_path
from politof_node.sim.world import GroundTruth
from politof_node.units import radians_per_metre

FREQS = [80e6, 60e6, 50e6]


def world(scene, fog, w=80, h=60, **kw):
    return World(scene, fog, Camera.default(w, h), SensorModel(noise=False), **kw)


# -- geometry ------------------------------------------------------------------------------

def test_corridor_geometry():
    wd = world("corridor", "clear")
    t = wd.truth(80e6)
    assert np.all(np.isfinite(t.range_m))                  # closed at 8 m: no sky
    assert 1.4 < np.min(t.range_m) and np.max(t.range_m) < 8.2
    obj = t.object_mask
    assert 0.2 < obj.mean() < 0.9
    d = t.depth_m[obj]
    assert d.min() > 1.3 and d.max() <= 8.0 + 1e-9        # objects 1.5-8 m (edges nearer)
    back = t.surface_id == [s.name for s in wd.scene.surfaces].index("back wall")
    assert back.sum() > 20 and np.allclose(t.depth_m[back], 8.0, atol=1e-6)
    # the enclosure: every wall point lies on a face of the 2.0 x 2.2 m section
    walls = t.surface_id == 0
    P = wd._hits.point[walls.ravel()]
    on_face = (np.isclose(np.abs(P[:, 0]), 1.0) | np.isclose(P[:, 1], 1.0)
               | np.isclose(P[:, 1], -1.2))
    assert on_face.all()
    # most object pixels lie beyond one 80 MHz wrap (1.87 m)
    assert np.mean(t.range_m[obj] > 1.87) > 0.8


def test_road_geometry_and_sky():
    wd = world("road", "clear")
    t = wd.truth(80e6)
    sky = t.surface_id == -1
    assert 0.2 < sky.mean() < 0.6
    assert np.all(np.isinf(t.range_m[sky])) and np.all(np.isnan(t.depth_m[sky]))
    assert not wd.lit[sky].any() and np.all(np.isnan(wd.depth_gt[sky]))
    ground = t.surface_id == 0
    assert t.depth_m[ground].max() <= 30.0 + 1e-9
    assert np.all(wd.rays[ground][:, 1] > 0)                       # below the horizon
    d = t.depth_m[t.object_mask]
    assert 2.0 < d.min() and d.max() < 14.6                        # objects to 12 m (+ depth)
    e = wd.expected_phasors(80e6)
    assert np.all(e.s_target[sky] == 0) and np.all(np.isfinite(e.z_target))


def test_open_scene_names_and_indices():
    assert make_scene("corridor").index == 10 and make_scene("road").index == 11
    assert make_scene(10).name == "corridor" and make_scene("11").name == "road"
    with pytest.raises(ValueError, match="corridor"):
        make_scene("tunnel")
    with pytest.raises(ValueError, match="0..9"):
        make_scene(12)


def test_open_fog_is_checked():
    with pytest.raises(ValueError, match="truncate_at_surface"):
        Fog(sigma_t=0.5, z_end_m=None)
    f = Fog.visibility("vis8")
    assert f.is_open and f.z_end_m is None and f.z_start_m == WINDOW_Z_M
    assert math.isclose(f.sigma_t, 3.912 / 8)
    assert sigma_t_from_visibility(None) == 0.0
    assert world("corridor", "vis4").fog.sigma_t == pytest.approx(3.912 / 4)
    m = world("road", "vis15").metadata()
    assert m["fog_end"] is None and m["visibility_m"] == pytest.approx(15.0)
    assert m["fog_start"] == {"kind": "plane", "value_m": WINDOW_Z_M}


# -- backscatter without a back wall --------------------------------------------------------

def _closed_form(a, R, c):
    """integral_a^R exp(-c (r - a)) / r^2 dr (complex c, Re c > 0; R may be inf)."""
    tail = 0.0 if np.isinf(R) else np.exp(-c * (R - a)) / R - c * np.exp(c * a) * exp1(c * R)
    return 1.0 / a - c * np.exp(c * a) * exp1(c * a) - tail


@pytest.mark.parametrize("vis", [15.0, 4.0])
def test_backscatter_without_back_wall_grows_and_saturates_as_the_closed_form(vis):
    # source at the lens, isotropic phase function and emission: along a ray the integrand
    # is sigma_s p exp(-2 sigma_t (r - r_a)) / r^2 (both legs in the fog from the window),
    # its polarized part exp(-2 (sigma_t + kappa) (r - r_a)) / r^2, the phasor's exp(1j k 2 r)
    fog = Fog.open(sigma_t_from_visibility(vis))
    p = 1.0 / (4.0 * np.pi)
    v = np.array([[0.0, 0.0, 1.0], [0.3, -0.2, 0.93]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    ranges = [1.0, 2.0, 4.0, 8.0, 16.0, open_fog_range(fog.sigma_t)]
    got_s, got_z = [], []
    for R in ranges:
        r_a = WINDOW_Z_M / v[:, 2]
        bs = backscatter(v, r_a, np.full(2, R), (0, 0, 0), fog, [80e6], emission_cos_power=0.0,
                         phase_function=lambda c: np.full(c.shape, p))
        k = radians_per_metre(80e6)
        for i in range(2):
            a = r_a[i]
            sp = fog.sigma_s * p * _closed_form(a, R, 2 * (fog.sigma_t + fog.kappa))
            st = fog.sigma_s * p * _closed_form(a, R, 2 * fog.sigma_t)
            zt = fog.sigma_s * p * np.exp(2j * k * a) * _closed_form(a, R, 2 * fog.sigma_t - 2j * k)
            assert bs.s_pol[i] == pytest.approx(sp, rel=1e-8)
            assert bs.s_pol[i] + bs.s_unpol[i] == pytest.approx(st, rel=1e-8)
            assert abs(bs.z_pol[0, i] + bs.z_unpol[0, i] - zt) < 1e-8 * st
        got_s.append(bs.s_pol[0] + bs.s_unpol[0])
        got_z.append(bs.z_pol[0, 0] + bs.z_unpol[0, 0])
    s = np.array(got_s)
    assert np.all(np.diff(s) >= 0) and np.all(np.diff(s)[:3] > 0)  # grows with range ...
    a = WINDOW_Z_M
    inf = fog.sigma_s * p * _closed_form(a, np.inf, 2 * fog.sigma_t)
    assert s[-1] == pytest.approx(inf, rel=1e-12)                  # ... to its limit
    for R, x in zip(ranges, s):                                    # the rest beyond R
        assert inf - x <= fog.sigma_s * p * np.exp(-2 * fog.sigma_t * (R - a)) / (
            2 * fog.sigma_t * R * R) * (1 + 1e-9) + 1e-12 * inf


def test_world_backscatter_ends_at_each_surface_or_where_light_no_longer_returns():
    wd = world("road", "vis8")
    _, v, r_a, r_b = wd._backscatter_setup([80e6])
    rng = wd.range_gt.ravel()
    sky = ~np.isfinite(rng)
    assert np.allclose(r_a, WINDOW_Z_M / v[:, 2])
    assert np.array_equal(r_b[~sky], wd._range.ravel()[~sky])
    assert np.all(r_b[sky] == open_fog_range(wd.fog.sigma_t))
    e = wd.expected_phasors(80e6)
    s = (e.s_bs_pol + e.s_bs_unpol).ravel()
    assert np.all(s > 0) and np.all(np.isfinite(e.z_bs_pol)) and np.all(np.isfinite(e.z_bs_unpol))
    assert wd.expected_phasors(80e6) is e                          # cached per frequency


# -- the direct return and interreflection -------------------------------------------------

@pytest.mark.parametrize("fog", ["clear", "vis8"])
def test_direct_component_matches_the_closed_form(fog):
    # a lit pixel of the corridor's back wall (z = 8 m): the single-bounce formula of
    # docs/SIMULATOR.md by hand, Beer-Lambert on both legs from the window on
    wd = world("corridor", fog, w=81, h=61)
    back = [s.name for s in wd.scene.surfaces].index("back wall")
    sid = wd._hits.surface.reshape(wd.shape)
    i, j = np.argwhere((sid == back) & wd.lit)[0]
    v = wd.rays[i, j]
    P = v * (8.0 / v[2])
    b = wd.camera.light_offset_m
    db = np.linalg.norm(P - b)
    cos_i = (P - b)[2] / db                                        # the wall faces -z
    emit = ((P - b)[2] / db) ** 3
    rho, dop = 0.6, 0.02
    C = wd.source_constant
    s = C * emit * cos_i / db ** 2 * rho / np.pi * v[2] ** 4
    sig = wd.fog.sigma_t
    lf = (np.linalg.norm(P) + db) * (8.0 - WINDOW_Z_M) / 8.0
    s *= np.exp(-sig * lf)
    leak = wd.polarizer_leak
    cross = s * ((1 - dop) * 0.5 * (1 + leak) + dop * leak)
    tint, g = wd.sensor.tint_s, wd.sensor.conversion_gain_dn_per_e
    t = wd.truth(FREQS)
    for n, f in enumerate(FREQS):
        want = wd.sensor.k0(f) * cross * tint * g
        assert t.direct_amplitude_dn[n, i, j] == pytest.approx(want, rel=1e-6)
        L = np.linalg.norm(P) + db
        zd = wd.direct_phasor(f, 90.0)[i, j]
        assert np.angle(zd * np.exp(-1j * radians_per_metre(f) * L)) == pytest.approx(0, abs=1e-6)
    # the noise is the tap's own: shot noise of all its light and read noise
    e = wd.expected_phasors(80e6)
    s_all, _ = e.at_angle(90.0)
    assert t.tap_noise_dn[0, i, j] == pytest.approx(
        wd.sensor.tap_std_dn(float(s_all[i, j]) * tint), rel=1e-6)


def test_corridor_interreflection_is_present_and_separate_from_the_direct_return():
    wd = world("corridor", "clear")
    e = wd.expected_phasors(80e6)
    direct = wd._s_target_pol + wd._s_target_unpol
    total = e.s_target_pol + e.s_target_unpol
    lit = wd.lit
    ratio = (total - direct)[lit] / direct[lit]
    assert np.all(ratio >= 0) and 0.05 < np.median(ratio) < 1.5    # one bounce, albedo ~0.5
    assert np.all(total[~lit] > 0) and (~lit).any()                # shadows get bounced light
    # the bounced light arrives later than the direct light: its phasor's phase is larger
    ind = e.z_target_unpol - wd.sensor.k0(80e6) * wd._s_target_unpol * wd._direct_phase(80e6)
    lag = np.angle(ind / wd._direct_phase(80e6))
    assert np.median(lag[lit]) > 0
    # the truth's direct amplitude holds none of it; the road (no bounce) adds none
    t = wd.truth(80e6)
    assert np.allclose(t.direct_amplitude_dn[0],
                       np.abs(wd.direct_phasor(80e6)) * wd.sensor.tint_s
                       * wd.sensor.conversion_gain_dn_per_e)
    wr = world("road", "clear")
    er = wr.expected_phasors(80e6)
    assert np.array_equal(er.s_target_unpol, wr._s_target_unpol.astype(np.float32))


def test_fog_hides_far_surfaces_below_the_tap_noise():
    shares = []
    for fog in ("clear", "vis15", "vis8", "vis4"):
        t = world("corridor", fog).truth(80e6)
        far = t.object_mask & (t.range_m > 1.87)
        shares.append(t.direct_visible(3.0)[0][far].mean())
    assert shares[0] > 0.8 and shares[-1] < 0.02
    assert all(a > b for a, b in zip(shares, shares[1:]))


# -- capture sets ------------------------------------------------------------------------

def test_multi_frequency_capture_and_truth_files(tmp_path):
    rc = cli_main(["simulate-range", "--out", str(tmp_path), "--size", "40x30",
                   "--scenes", "corridor,road", "--fogs", "clear,vis8",
                   "--fmod", "80e6,60e6,50e6"])
    assert rc == 0
    caps = sorted(tmp_path.glob("*.npz"))
    assert [p.name for p in caps] == ["corridor_clear.npz", "corridor_vis8.npz",
                                      "road_clear.npz", "road_vis8.npz"]
    for p in caps:
        cap = load_capture(p)
        assert cap.taps.shape == (3, 2, 4, 30, 40) and cap.ambient.shape == (3, 2, 30, 40)
        assert list(cap.fmod_hz) == FREQS and list(cap.angles_deg) == [90.0, 0.0]
        t = GroundTruth.load(truth_path(p))
        assert t.direct_amplitude_dn.shape == (3, 30, 40) and t.tap_noise_dn.shape == (3, 30, 40)
        assert list(t.fmod_hz) == FREQS and t.object_mask.dtype == bool
        ok = np.isfinite(cap.depth_gt)
        assert np.allclose(cap.depth_gt[ok], t.depth_m[ok])
    # a frequency set the sensor cannot take is refused by name
    assert cli_main(["simulate-range", "--out", str(tmp_path / "x"), "--fmod", "80e6,80.5e6"]) == 2
    assert cli_main(["simulate-range", "--out", str(tmp_path / "x"), "--scenes", "3"]) == 2


# -- the main job's range summary -------------------------------------------------------------

def test_main_job_range_figures_and_open_calibration(tmp_path):
    from politof_node.config import load_calibration
    from politof_node.ros.main_job import _open_calibration, range_figures
    cal = load_calibration(str(_open_calibration(tmp_path)))
    assert cal.fog_end is None and cal.fog_start.value_m == WINDOW_Z_M
    wd = world("corridor", "clear")
    gt = wd.depth_gt
    exact = range_figures(wd, [gt])
    assert exact["beyond_1_87_m"] > 0.8
    for b in exact["bins"].values():
        assert b["coverage"] == 1.0 and b["gross_share"] == 0.0 and b["rmse_cm"] == 0.0
    # a depth wrapped at one 80 MHz cycle: every pixel beyond it is a gross error
    wrapped = range_figures(wd, [np.where(np.isfinite(gt), gt % 1.87, np.nan)])
    assert wrapped["bins"]["0-1.87 m"]["gross_share"] == 0.0
    assert wrapped["bins"]["1.87-4 m"]["gross_share"] > 0.9
    assert wrapped["bins"]["4-8 m"]["gross_share"] == 1.0
