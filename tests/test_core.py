"""Core hygiene and the small pure pieces: no rospy, units, geometry, point clouds, dehazing."""
import os
import subprocess
import sys

import numpy as np
import pytest

from politof_node import units
from politof_node.config import (Calibration, ConfigError, FogStart, Settings, load_calibration,
                                 load_settings, save_calibration)
from politof_node.dehaze import dehaze
from politof_node.geometry import Geometry, read_ply, write_ply


def test_core_import_leaves_rospy_out():
    code = ("import sys, politof_node, politof_node.estimator, politof_node.methods, "
            "politof_node.sim, politof_node.cli, politof_node.evaluate, politof_node.cli.speed, "
            "politof_node.stream, "
            "politof_node.devices.apt, politof_node.devices.stage, "
            "politof_node.devices.emulators.stage_emulator, politof_node.devices.mlx_driver, "
            "politof_node.devices.emulators.usb_emulator, politof_node.devices.sequencer, "
            "politof_node.methods.baselines; politof_node.methods.available_methods(); "
            "bad = [m for m in sys.modules if m == 'rospy' or m.startswith('rospy.')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert r.returncode == 0, r.stdout + r.stderr


def test_depth_encodings_follow_rep118():
    d = np.array([[0.5, np.nan], [0.0004, 70.0]], np.float32)
    mm = units.depth_m_to_mm_u16(d)
    assert mm.dtype == np.uint16 and mm.tolist() == [[500, 0], [0, 0]]
    back = units.depth_mm_u16_to_m(mm)
    assert back[0, 0] == pytest.approx(0.5) and np.isnan(back[0, 1])
    assert units.unambiguous_range_m(80e6) == pytest.approx(1.8737, abs=1e-4)


@pytest.mark.parametrize("fog", [FogStart("plane", 0.3), FogStart("range", 0.35)])
def test_geometry_path_range_depth_inverse_and_phi0(fog):
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    g = Geometry(K, (48, 64), (-0.04, 0.01, 0.0), 80e6, fog)
    depth = np.random.default_rng(0).uniform(0.3, 1.5, (48, 64))
    phase = g.phase_from_depth(depth)
    assert np.max(np.abs(g.depth_from_phase(phase.astype(np.float32)) - depth)) < 1e-5
    # phi0 is the path phase of the fog start along each ray
    if fog.kind == "plane":
        z0 = np.full((48, 64), 0.3)
    else:
        z0 = 0.35 * g.rays[..., 2]
    assert np.allclose(g.phi0, g.phase_from_depth(z0))
    # organized cloud: z is the depth, x/z and y/z follow the intrinsics
    pts = g.points(depth)
    assert np.allclose(pts[..., 2], depth)
    assert pts[0, 0, 0] / pts[0, 0, 2] == pytest.approx((0 - 31.5) / 60.0, rel=1e-6)


def test_distortion_rays_undistort_exactly():
    import cv2
    K = np.array([[80.0, 0, 40], [0, 80.0, 30], [0, 0, 1]])
    dist = np.array([-0.2, 0.05, 0.001, -0.002, 0.0])
    g = Geometry(K, (60, 80), (0, 0, 0), 80e6, FogStart(), dist=dist)
    pts3 = g.rays.reshape(-1, 3)
    proj, _ = cv2.projectPoints(pts3, np.zeros(3), np.zeros(3), K, dist)
    u, v = np.meshgrid(np.arange(80), np.arange(60))
    assert np.max(np.abs(proj.reshape(60, 80, 2) - np.stack([u, v], -1))) < 1e-6


def test_ply_round_trip(tmp_path):
    pts = np.random.default_rng(1).normal(size=(4, 5, 3)).astype(np.float32)
    pts[0, 0] = np.nan
    n = write_ply(tmp_path / "c.ply", pts, intensity=np.arange(20.0).reshape(4, 5))
    back = read_ply(tmp_path / "c.ply")
    assert n == 19 and back.shape == (19, 4)
    assert np.array_equal(back[:, :3], pts.reshape(-1, 3)[1:])
    assert np.array_equal(back[:, 3], np.arange(1.0, 20.0))


def test_instant_dehazing_inverts_its_model():
    rng = np.random.default_rng(2)
    Rad = rng.uniform(50, 200, (30, 40))
    bz = rng.uniform(0.1, 2.0, (30, 40))
    A_inf, P = 300.0, 0.6
    A = A_inf * (1 - np.exp(-bz))
    T = Rad * np.exp(-bz)
    I_w = T / 2 + A * (1 + P) / 2          # airlight polarized along the source: worst state
    I_b = T / 2 + A * (1 - P) / 2
    out = dehaze(I_w, I_b, P=P, A_inf=A_inf)
    assert np.allclose(out.radiance, Rad, rtol=1e-4)
    assert np.allclose(out.beta_z, bz, rtol=1e-4, atol=1e-5)
    # medium-only pixels (no object light) give P and A_inf
    I_w[:3] = A_inf * (1 + P) / 2
    I_b[:3] = A_inf * (1 - P) / 2
    mask = np.zeros_like(I_w, bool)
    mask[:3] = True
    est = dehaze(I_w, I_b, medium_mask=mask)
    assert est.P == pytest.approx(P) and est.A_inf == pytest.approx(A_inf)


def test_config_files_load_and_round_trip(tmp_path):
    cal = load_calibration()
    st = load_settings()
    assert isinstance(cal, Calibration) and isinstance(st, Settings)
    cal.k0 = 0.66
    save_calibration(tmp_path / "c.yaml", cal, header="test")
    assert load_calibration(tmp_path / "c.yaml") == cal
    (tmp_path / "bad.yaml").write_text("k0: 0.7\nbogus: 1\n")
    with pytest.raises(ConfigError, match="unknown key.*bogus"):
        load_calibration(tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="alpha"):
        Calibration(alpha=1.5)
