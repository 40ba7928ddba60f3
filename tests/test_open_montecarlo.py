"""The Monte Carlo in open scenes (no chamber: fog from the camera's window without a back
wall, the source's whole forward hemisphere, the sky): its single scattering against the
fast simulator's integral, its first bounce against the fast simulator's interreflection,
and the realistic world's multi-frequency captures of the corridor and the road."""
import numpy as np
import pytest

from politof_node.sim import Camera, SensorModel, World
from politof_node.sim.fog import backscatter
from politof_node.sim.mie import scalar_phase_matrix
from politof_node.sim.montecarlo import Medium, open_config, run
from politof_node.sim.realistic import RealisticWorld

W, H = 40, 30


@pytest.mark.parametrize("scene,fog", [("corridor", "vis8"), ("road", "vis15")])
def test_single_scattering_matches_the_integral_to_each_surface_or_the_sky(scene, fog):
    wd = World(scene, fog, Camera.default(W, H), SensorModel(noise=False))
    f = wd.fog
    pm = scalar_phase_matrix(f.phase_function, albedo=f.albedo)
    h = wd._hits
    res = run(wd.scene, wd.camera, Medium(f.sigma_t, pm, f.z_start_m, None), wd._range,
              h.surface.reshape(H, W), h.normal.reshape(H, W, 3), (80e6,),
              open_config(photons=200_000, seed=3, bin_px=2, max_events=1))
    sI, _, _, zI, _, _ = res.volume_per_pixel(wd._range, ("single",), 80e6)
    _, v, r_a, r_b = wd._backscatter_setup([80e6])
    bs = backscatter(v, r_a, r_b, wd.camera.light_offset_m, f, [80e6],
                     phase_function=pm.phase_function)
    q = (bs.s_pol + bs.s_unpol).reshape(H, W)
    qz = (bs.z_pol[0] + bs.z_unpol[0]).reshape(H, W)
    assert sI.sum() / q.sum() == pytest.approx(1.0, abs=0.05)
    assert abs(np.angle(zI.sum() / qz.sum())) < 0.05
    if scene == "road":        # the sky's fog returns light too
        sky = wd._hits.surface.reshape(H, W) == -1
        assert sI[sky].sum() / q[sky].sum() == pytest.approx(1.0, abs=0.08)
    assert res.power_in == pytest.approx(2 * np.pi / 4)           # cos^3 over a hemisphere
    assert sum(res.info.values()) == pytest.approx(1.0, abs=0.02)  # every photon accounted


def test_first_bounce_matches_the_fast_interreflection_and_higher_orders_add():
    cam = Camera.default(W, H)
    fast = World("corridor", "clear", cam, SensorModel(noise=False))
    one = fast.expected_phasors(80e6).s_target_unpol - fast._s_target_unpol.astype(np.float32)
    mc1 = RealisticWorld("corridor", "clear", cam, SensorModel(noise=False), 0,
                         mc=open_config(photons=300_000, seed=0, max_events=2))
    b1 = mc1.expected_phasors(80e6).components["interreflection"]
    # the fast bounce leaves out object occlusion and light off objects: within 15 %
    assert b1.sum() / one.sum() == pytest.approx(1.0, abs=0.15)
    mc = RealisticWorld("corridor", "clear", cam, SensorModel(noise=False), 0,
                        mc=open_config(photons=300_000, seed=0))
    all_orders = mc.expected_phasors(80e6).components["interreflection"]
    assert 1.3 < all_orders.sum() / b1.sum() < 3.0                 # albedo ~0.5: 1 + 0.5 + ...


def test_realistic_open_scene_captures():
    w = RealisticWorld.from_params("road", "vis8", W, H, seed=1, photons=20_000,
                                   mc_freqs_hz=(80e6, 60e6, 50e6))
    assert w.fog.is_open and w.realistic_fog.z_end_m is None
    cap = w.capture(fmod_hz=[80e6, 60e6, 50e6])
    assert cap.taps.shape == (3, 2, 4, H, W) and np.all(np.isfinite(cap.taps))
    assert w.metadata()["fog_end"] is None
    e = w.expected_phasors(50e6)
    assert e.components["multiple_I"].sum() > 0 and e.components["forward"].sum() > 0
