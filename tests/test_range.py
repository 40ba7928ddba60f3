"""Depth beyond one phase cycle (docs/RANGE.md): one state for every frequency, descattering
per frequency, unwrapping after it; the open-scene model (fog from the window, no back wall,
integrals ending at the surface) inverted exactly on data that follows it."""
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from politof_node.capture import Capture, save_capture
from politof_node.config import (Calibration, ConfigError, FogStart, Settings, model_settings)
from politof_node.estimator import model as scattering
from politof_node.estimator import ScatteringState
from politof_node.estimator.multifreq import MultiFrequencyDescatterer
from politof_node.geometry import Geometry
from politof_node.methods import get_method, make_context
from politof_node.units import metres_per_radian

SET = [80e6, 60e6, 50e6]
WINDOW = FogStart("plane", 0.02)


def test_the_state_is_the_same_medium_at_every_frequency():
    st = ScatteringState(sigma=0.3, sigma_i=0.12, alpha=0.4, k0=0.71, valid_fraction=1.0,
                         backscatter_energy=1.0, fmod_hz=80e6,
                         sigma_map=np.full((2, 2), 0.3, np.float32))
    at50 = st.at_frequency(50e6, k0=0.73)
    assert at50.sigma_per_m == pytest.approx(st.sigma_per_m, rel=1e-12)
    assert at50.sigma == pytest.approx(0.3 * 80 / 50, rel=1e-12)
    assert at50.sigma_i / at50.sigma == pytest.approx(0.4)
    assert at50.k0 == 0.73 and at50.alpha == 0.4 and at50.fmod_hz == 50e6
    assert np.allclose(at50.sigma_map, 0.48)
    assert st.at_frequency(80e6) is st
    back = at50.at_frequency(80e6, k0=0.71)
    assert back.sigma == pytest.approx(0.3, rel=1e-12)
    assert st.sigma_per_m == pytest.approx(0.3 / metres_per_radian(80e6))


def test_the_calibration_has_k0_and_phase_offset_per_frequency():
    cal = Calibration(k0_by_fmod={"50": 0.73, 60: 0.72},
                      phase_by_fmod={50: {"phase_offset_rad": 0.1, "wiggle_path_m": [],
                                          "wiggle_error_m": []}})
    assert cal.at_frequency(80e6) is cal
    assert cal.at_frequency(50e6).k0 == 0.73 and cal.at_frequency(50e6).phase_offset_rad == 0.1
    assert cal.at_frequency(60e6).k0 == 0.72 and cal.at_frequency(60e6).phase_offset_rad == 0.0
    with pytest.raises(ConfigError, match="k0_by_fmod"):
        Calibration(k0_by_fmod={50: 3.0})
    with pytest.raises(ConfigError, match="k0_by_fmod"):
        Calibration(k0_by_fmod=[0.7])
    with pytest.raises(ConfigError, match="whole number of MHz"):
        Calibration(k0_by_fmod={50.5: 0.7})


@pytest.mark.parametrize("freqs, why", [([80e6], "2-4 frequencies"), ([80e6, 80e6], "twice"),
                                        ([80e6, 60.5e6], "whole number of MHz"),
                                        ([120e6, 60e6], "outside"), ("80e6", "list")])
def test_a_bad_frequency_set_is_refused_by_name(freqs, why):
    with pytest.raises(ConfigError, match=f"frequencies_hz.*{why}|{why}"):
        Settings(frequencies_hz=freqs)


def open_model_capture(depth, sigma_per_m=0.5, alpha=0.4, k0=0.71, target_amp=100.0,
                       scale=40.0, fx=60.0, b=(-0.04, 0.0, 0.0)):
    """Noiseless multi-frequency capture (F, 2, 4, H, W) of targets at ``depth`` [m] in an open
    fog from the window, following the estimator's exact model (DoP from the camera, the
    integrals on [phi0, phi_T]: nothing returns from beyond a surface). The target phasor
    has amplitude ``target_amp`` [DN] at every depth (its fall with range does not matter
    to the model)."""
    depth = np.asarray(depth, np.float64)
    H, W = depth.shape
    K = np.array([[fx, 0, (W - 1) / 2], [0, fx, (H - 1) / 2], [0, 0, 1.0]])
    taps_f = []
    for f in SET:
        g = Geometry(K, (H, W), b, f, WINDOW, max_depth_m=14.0)
        sigma = sigma_per_m * metres_per_radian(f)
        si = alpha * sigma
        p0, pT = g.phi0, g.phase_from_depth(depth)

        def J(k):
            return scattering.J(k, p0) - scattering.J(k, pT)
        zSp, sSp = scale * J(sigma - 1j), scale * J(sigma) / k0
        zSu = scale * (J(si - 1j) - J(sigma - 1j))
        sSu = scale * (J(si) - J(sigma)) / k0
        zT = target_amp * np.exp(1j * pT)
        sT = np.abs(zT) / k0
        frames = []
        for a in (90.0, 0.0):
            c2 = np.cos(np.deg2rad(a)) ** 2
            z = c2 * zSp + 0.5 * zSu + 0.5 * zT
            s = c2 * sSp + 0.5 * sSu + 0.5 * sT
            frames.append(np.stack([s + 30 + np.real(z * np.exp(-1j * k * np.pi / 2))
                                    for k in range(4)]))
        taps_f.append(np.stack(frames))
    return Capture(taps=np.stack(taps_f).astype(np.float32),
                   ambient=np.full((len(SET), 2, H, W), 30, np.float32),
                   angles_deg=np.array([90.0, 0.0]), fmod_hz=np.array(SET), K=K,
                   light_offset_m=np.asarray(b, float), depth_gt=depth.astype(np.float32))


def steps(H=24, W=48):
    """Fronto-parallel steps from 0.6 m to 12.5 m across the image."""
    return np.tile(np.linspace(0.6, 12.5, W), (H, 1))


def test_range_inverts_the_open_model_at_every_range():
    depth = steps()
    cap = open_model_capture(depth)
    cal = Calibration(fog_start=WINDOW, fog_end=None, k0=0.71)
    st = model_settings(max_depth_m=14.0, min_amplitude_dn=0.5)
    ctx = make_context(cap, cal, st)
    out = get_method("range")(ctx)
    err = out.depth - depth
    assert np.all(np.isfinite(out.depth))
    assert np.abs(err).max() < 0.01, np.abs(err).max()
    assert out.state.sigma_per_m == pytest.approx(0.5, rel=1e-3)
    assert out.images["ambiguous"].max() == 0
    # the same phases without descattering: the backscatter pulls the phases towards the
    # camera, and far pixels are wrong or rejected
    conv = get_method("cross-mf")(ctx)
    far = depth > 1.87
    right = np.isfinite(conv.depth) & (np.abs(conv.depth - depth) < 0.05)
    assert right[far].mean() < 0.5


def test_the_surface_truncation_is_what_makes_it_exact():
    """Integrals run past the surface (the chamber model's assumption, wrong in the open):
    the same data then leave depth errors of centimetres or more."""
    depth = steps()
    cap = open_model_capture(depth)
    cal = Calibration(fog_start=WINDOW, fog_end=None, k0=0.71)
    st = model_settings(max_depth_m=14.0, min_amplitude_dn=0.5)
    ctx = make_context(cap, cal, st)
    m = get_method("range")
    state = m.estimate(ctx)
    geos = {f: m._geometries(ctx, [f])[f] for f in SET}
    pairs = {f: make_context(cap, cal, st, fmod_hz=f).pair for f in SET}
    errs = {}
    for truncate in (True, False):
        d = MultiFrequencyDescatterer(geos, cal, st, truncate=truncate)
        d.set_state(state)
        res = d.descatter({f: p.cross for f, p in pairs.items()})
        errs[truncate] = np.nanmax(np.abs(res.depth - depth))
    assert errs[True] < 0.01 < errs[False]


def test_politof_process_takes_the_frequency_set_a_capture_holds(tmp_path):
    depth = steps()
    cap = open_model_capture(depth)
    cal = Calibration(fog_start=WINDOW, fog_end=None, k0=0.71)
    path = save_capture(tmp_path / "mf.npz", cap)
    import yaml
    from politof_node.config import to_dict
    (tmp_path / "cal.yaml").write_text(yaml.safe_dump(to_dict(cal)))
    st = dataclasses.asdict(model_settings(max_depth_m=14.0, min_amplitude_dn=0.5))
    (tmp_path / "st.yaml").write_text(yaml.safe_dump(st))
    r = subprocess.run([sys.executable, "-m", "politof_node.cli", "process", str(path),
                        "--method", "range", "--config", str(tmp_path / "cal.yaml"),
                        "--settings", str(tmp_path / "st.yaml"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "80, 60, 50 MHz" in r.stdout and "ambiguous 0.0 %" in r.stdout
    got = np.load(tmp_path / "o" / "depth_m.npy")
    assert np.nanmax(np.abs(got - depth)) < 0.01 and np.nanmax(got) > 12
    state = json.loads((tmp_path / "o" / "scattering_state.json").read_text())
    assert state["fmod_hz"] == 80e6


def test_each_frequency_gets_its_own_wiggling_table():
    """A path error at 60 MHz only (a wiggling of 3 cm, the same at every path), calibrated
    in that frequency's table: the unwrapping sees corrected phases; without the table the
    60 MHz phase disagrees with the others by 3 cm of path and the depth moves."""
    from politof_node.units import radians_per_metre
    depth = steps()
    cap = open_model_capture(depth, sigma_per_m=1e-6, scale=0.0)
    i60 = SET.index(60e6)
    err_m = 0.03
    z = cap.taps.astype(np.float64)
    rot = np.exp(1j * radians_per_metre(60e6) * err_m)
    for a in range(2):
        t = z[i60, a]
        s = t.mean(axis=0)
        ph = ((t[0] - s) + 1j * (t[1] - s)) * rot
        z[i60, a] = np.stack([s + np.real(ph * np.exp(-1j * k * np.pi / 2)) for k in range(4)])
    cap = dataclasses.replace(cap, taps=z.astype(np.float32))
    st = model_settings(max_depth_m=14.0, min_amplitude_dn=0.5)
    table = {"phase_offset_rad": 0.0, "wiggle_path_m": [0.0, 40.0],
             "wiggle_error_m": [err_m, err_m]}
    plain = Calibration(fog_start=WINDOW, fog_end=None)
    wiggled = dataclasses.replace(plain, phase_by_fmod={60: table})
    errs = {}
    for name, cal in (("plain", plain), ("table", wiggled)):
        out = get_method("cross-mf")(make_context(cap, cal, st))
        errs[name] = np.nanmax(np.abs(out.depth - depth))
    assert errs["table"] < 2e-3 < errs["plain"]
