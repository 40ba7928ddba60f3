"""Every baseline inverts its own model exactly and fails visibly when an assumption breaks.

Each test builds, independently of the simulator, a capture that satisfies one baseline's
image-formation model exactly (phasors and offsets written straight into noiseless taps), and
checks that the baseline recovers depth to 1 mm; then it breaks the one assumption the method
rests on and checks the error exceeds 1 cm, so that a baseline's failure on fog is a statement
about the method, not about the code.
"""
import numpy as np
import pytest

from model_capture import model_capture, step_depth
from politof_node import cli
from politof_node.methods.baselines import common
from politof_node.capture import Capture, save_capture
from politof_node.config import Calibration, FogStart, Settings, model_settings
from politof_node.geometry import Geometry
from politof_node.methods import available_methods, run_method

H, W = 48, 64
B_OFFSET = (-0.04, 0.0, 0.0)
FOG = FogStart("plane", 0.3)
FREQS = np.array([40e6, 50e6, 60e6, 70e6, 80e6])
MM, CM = 1e-3, 1e-2


def K_of(fx=60.0):
    return np.array([[fx, 0, (W - 1) / 2], [0, fx, (H - 1) / 2], [0, 0, 1.0]])


def geometry(f=80e6, fx=60.0):
    return Geometry(K_of(fx), (H, W), B_OFFSET, f, FOG)


def build_capture(states, fmod, depth, fx=60.0, ambient=30.0, meta=None):
    """Capture from phasors and offsets per polarizer state.

    ``states``: {angle_deg: (z (H, W) complex, s (H, W))} for one frequency, or a list of
    such dicts (one per frequency of ``fmod``). Taps ``s + ambient + Re(z exp(-1j k pi/2))``.
    """
    per_f = states if isinstance(states, list) else [states]
    angles = sorted(per_f[0])
    taps = np.stack([np.stack([np.stack([st[a][1] + ambient + np.real(st[a][0] * np.exp(-1j * k * np.pi / 2))
                                         for k in range(4)]) for a in angles]) for st in per_f])
    amb = np.full(taps.shape[:2] + (H, W), ambient)
    if not isinstance(states, list):
        taps, amb = taps[0], amb[0]
    return Capture(taps=taps.astype(np.float32), ambient=amb.astype(np.float32),
                   angles_deg=np.asarray(angles, float), fmod_hz=fmod, K=K_of(fx),
                   light_offset_m=np.asarray(B_OFFSET, float),
                   depth_gt=None if depth is None else np.asarray(depth, np.float32),
                   meta=dict(meta or {}))


def target(depth, amp, f=80e6, k0=0.71):
    """Target phasor and offset of ``amp`` (H, W) [DN] at ``depth`` (NaN or amp 0: none)."""
    g = geometry(f)
    d = np.where(np.isfinite(depth), depth, 1.0)
    z = amp * np.exp(1j * g.phase_from_depth(d))
    return np.where(amp > 0, z, 0), amp / k0


def fog_phasor(f=80e6, sigma=1.0, scale=300.0, k0=0.71):
    """A realistic backscatter phasor per pixel: the closed-form integral J of METHOD.md."""
    from politof_node.estimator import model as scattering
    g = geometry(f)
    return scale * scattering.J(sigma - 1j, g.phi0), scale * scattering.J(sigma, g.phi0) / k0


def settings_with(**baselines):
    st = Settings()
    st.baselines = baselines
    return st


def err(out, depth, where):
    e = np.abs(out.depth - depth)[where]
    assert np.all(np.isfinite(e)), f"{np.count_nonzero(~np.isfinite(e))} pixels without depth"
    return float(np.max(e))


def rmse(out, depth, where):
    e = (out.depth - depth)[where]
    return float(np.sqrt(np.nanmean(e * e)))


def boxes_depth():
    d = step_depth(H, W, near=0.5, far=0.85)
    return d


# -- pdi -----------------------------------------------------------------------------------

def _pdi_capture(p_target=0.3, polarized_backscatter=0.0):
    d = boxes_depth()
    zT, sT = target(d, np.full((H, W), 150.0))
    zB, sB = fog_phasor()
    zBp, sBp = polarized_backscatter * zB, polarized_backscatter * sB
    st = {0.0: (zB / 2 + zBp + (1 + p_target) / 2 * zT, sB / 2 + sBp + (1 + p_target) / 2 * sT),
          90.0: (zB / 2 + (1 - p_target) / 2 * zT, sB / 2 + (1 - p_target) / 2 * sT)}
    return build_capture(st, 80e6, d), d


def test_pdi_exact_with_depolarized_backscatter_and_polarized_target():
    cap, d = _pdi_capture()
    out = run_method("pdi", cap, Calibration(), Settings())
    assert err(out, d, np.ones((H, W), bool)) < MM
    assert rmse(run_method("cross", cap, Calibration(), Settings()), d, slice(None)) > CM


def test_pdi_fails_when_the_backscatter_keeps_the_source_polarization():
    cap, d = _pdi_capture(polarized_backscatter=0.3)
    out = run_method("pdi", cap, Calibration(), Settings())
    assert rmse(out, d, slice(None)) > CM


# -- treibitz_schechner --------------------------------------------------------------------

def _ts_capture(p=0.6, medium_rows=8, complex_dop=False):
    """Backscatter B with a real DoP p (or, broken, the seed paper's depth-dependent DoP)."""
    d = boxes_depth()
    amp = np.full((H, W), 150.0)
    amp[:medium_rows] = 0.0                       # rows that see only the medium
    zT, sT = target(d, amp)
    zB, sB = fog_phasor(scale=400.0)
    if complex_dop:
        # polarized part with a faster decay than the total: nearer, so another phase
        zBp, sBp = fog_phasor(sigma=5.0, scale=400.0 * p * 4.0)
    else:
        zBp, sBp = p * zB, p * sB
    st = {0.0: ((zB + zBp) / 2 + zT / 2, (sB + sBp) / 2 + sT / 2),
          90.0: ((zB - zBp) / 2 + zT / 2, (sB - sBp) / 2 + sT / 2)}
    obj = amp > 0
    return build_capture(st, 80e6, np.where(obj, d, np.nan)), d, obj


def test_treibitz_schechner_exact_with_a_known_or_estimated_backscatter_dop():
    cap, d, obj = _ts_capture(p=0.6)
    for st in (settings_with(ts_dop=0.6), Settings()):
        out = run_method("treibitz_schechner", cap, Calibration(), st)
        assert err(out, d, obj) < MM
        assert float(out.images["backscatter_dop"][0, 0]) == pytest.approx(0.6, abs=1e-6)
    assert rmse(run_method("cross", cap, Calibration(), Settings()), d, obj) > CM


def test_treibitz_schechner_fails_when_the_dop_depends_on_path_length():
    cap, d, obj = _ts_capture(p=0.6, complex_dop=True)
    out = run_method("treibitz_schechner", cap, Calibration(), Settings())
    assert rmse(out, d, obj) > CM


# -- zhang2022 -----------------------------------------------------------------------------

def _zhang_capture(D=0.5 * np.exp(-0.3j), D_right=None, medium_rows=8):
    d = boxes_depth()
    amp = np.full((H, W), 150.0)
    amp[:medium_rows] = 0.0
    zT, sT = target(d, amp)
    zB, sB = fog_phasor(scale=400.0)
    Dmap = np.full((H, W), D, complex)
    if D_right is not None:
        Dmap[:, W // 2:] = D_right
    zd, sd = Dmap * zB, 0.6 * sB                   # offsets: a real DoP of 0.6
    st = {0.0: ((zB + zT + zd) / 2, (sB + sT + sd) / 2),
          90.0: ((zB + zT - zd) / 2, (sB + sT - sd) / 2)}
    obj = amp > 0
    return build_capture(st, 80e6, np.where(obj, d, np.nan)), d, obj


def test_zhang2022_exact_with_a_uniform_dop_phasor_and_no_depth_in_the_background():
    cap, d, obj = _zhang_capture()
    out = run_method("zhang2022", cap, Calibration(), Settings())
    assert err(out, d, obj) < MM
    assert np.all(np.isnan(out.depth[~obj]))
    assert np.all(out.flags[~obj] & common.MEDIUM_ONLY)
    assert float(out.images["dop_phasor_amplitude"][0, 0]) == pytest.approx(0.5, rel=1e-5)
    assert float(out.images["dop_phasor_phase_rad"][0, 0]) == pytest.approx(-0.3, abs=1e-5)
    # a real DoP (Treibitz-Schechner) cannot remove a scattering of another phase
    assert rmse(run_method("treibitz_schechner", cap, Calibration(), Settings()), d, obj) > CM


def test_zhang2022_fails_when_the_dop_phasor_varies_over_the_image():
    cap, d, obj = _zhang_capture(D_right=0.5 * np.exp(-1.0j))
    out = run_method("zhang2022", cap, Calibration(), Settings())
    assert rmse(out, d, obj) > CM


# -- fujimura2020 --------------------------------------------------------------------------

def _fujimura_capture(wall_amp=0.0, quadratic=0.0):
    """Objects in front of a background that returns only a scattering phasor S (uniform,
    or with a quadratic falloff over the image); optionally a faint far wall behind it."""
    d = np.full((H, W), np.nan)
    d[10:38, 6:26] = 0.45
    d[14:44, 34:58] = 0.7
    obj = np.isfinite(d)
    zT, sT = target(d, np.where(obj, 120.0, 0.0))
    y, x = np.meshgrid(np.linspace(-1, 1, H), np.linspace(-1, 1, W), indexing="ij")
    S = 250.0 * np.exp(1.1j) * (1.0 - quadratic * (x * x + 0.5 * y * y))
    sS = np.abs(S) / 0.5
    if wall_amp:
        zW, sW = target(np.full((H, W), 1.3), np.full((H, W), wall_amp))
        zT = np.where(obj, zT, zW)
        sT = np.where(obj, sT, sW)
    z, s = S + zT, sS + sT
    st = {0.0: (z / 2, s / 2), 90.0: (z / 2, s / 2)}
    return build_capture(st, 80e6, np.where(obj, d, np.nan)), np.where(obj, d, 0), obj


def test_fujimura2020_exact_with_a_uniform_scattering_phasor():
    cap, d, obj = _fujimura_capture()
    out = run_method("fujimura2020", cap, Calibration(), Settings())
    assert err(out, d, obj) < MM
    assert np.array_equal(out.images["object_region"], obj)
    assert np.all(np.isnan(out.depth[~obj]))


def test_fujimura2020_polynomial_scattering_needs_the_matching_degree():
    cap, d, obj = _fujimura_capture(quadratic=0.15)
    out = run_method("fujimura2020", cap, Calibration(), settings_with(fujimura_degree=2))
    assert err(out, d, obj) < MM
    out0 = run_method("fujimura2020", cap, Calibration(), Settings())
    assert rmse(out0, d, obj) > CM


def test_fujimura2020_fails_when_the_background_is_not_only_scattering():
    cap, d, obj = _fujimura_capture(wall_amp=40.0)
    out = run_method("fujimura2020", cap, Calibration(), Settings())
    assert rmse(out, d, obj) > CM


# -- muraji2019 ----------------------------------------------------------------------------

def flat_regions():
    """Three regions of constant path length (constant phase at every frequency)."""
    g = geometry()
    region = np.zeros((H, W), int)
    region[:, W // 3: 2 * W // 3] = 1
    region[:, 2 * W // 3:] = 2
    paths = np.array([1.05, 1.4, 1.8])
    return g.depth_from_path(paths[region]).astype(np.float64), region


def _muraji_capture(depth, fog_gradient=0.0, seed=0, meta=None):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.3, 1.0, (H, W))
    x = np.linspace(0.0, 1.0, W)[None, :]
    per_f = []
    meta = dict(meta or {})
    # demodulation contrast falls with f; the capture records it, as the capture tools do
    meta["k0_by_fmod_hz"] = {f"{f:.0f}": 0.8 - 0.004 * (f / 1e6 - 40.0) for f in FREQS}
    for f in FREQS:
        contrast = meta["k0_by_fmod_hz"][f"{f:.0f}"]
        zT, sT = target(depth, 220.0 * rho * contrast, f)
        S = 260.0 * np.exp(1j * (0.4 + 2 * np.pi * f * 0.9 / 3e8)) * (1 + fog_gradient * (x - 0.5))
        S = np.broadcast_to(S, (H, W))
        sS, sT = np.abs(S) / 0.5, 220.0 * rho / 0.71
        # the fog keeps part of the source polarization (the sum, all Muraji uses, is S + zT)
        per_f.append({0.0: ((1.5 * S + zT) / 2, (1.5 * sS + sT) / 2),
                      90.0: ((0.5 * S + zT) / 2, (0.5 * sS + sT) / 2)})
    return build_capture(per_f, FREQS, depth, meta=meta)


def test_muraji2019_exact_on_a_flat_scene_with_uniform_fog():
    d, region = flat_regions()
    cap = _muraji_capture(d)
    out = run_method("muraji2019", cap, Calibration(), Settings())
    assert err(out, d, np.ones((H, W), bool)) < MM
    ids = out.images["cluster_id"]
    assert len(np.unique(ids)) == 3


def test_muraji2019_fails_when_the_fog_phasor_varies_over_the_image():
    d, _ = flat_regions()
    cap = _muraji_capture(d, fog_gradient=0.6)
    out = run_method("muraji2019", cap, Calibration(), Settings())
    covered = np.isfinite(out.depth)
    assert np.count_nonzero(covered) > 0.2 * covered.size
    assert rmse(out, d, covered) > CM


def test_muraji2019_refuses_a_single_frequency_capture():
    cap, _ = model_capture(step_depth(H, W))
    with pytest.raises(ValueError, match="multi-frequency"):
        run_method("muraji2019", cap, Calibration(), Settings())


# -- dehaze --------------------------------------------------------------------------------

def _dehaze_capture(beta=2.0, P=0.7, A_inf=800.0, medium_rows=6):
    g = geometry()
    d = boxes_depth()
    R = np.random.default_rng(1).uniform(200.0, 900.0, (H, W))
    r = d / g.rays[..., 2]
    t = np.exp(-beta * (r - g.fog_range_m))
    A, T = A_inf * (1 - t), R * t
    A[:medium_rows], T[:medium_rows] = A_inf, 0.0          # seen through "infinite" medium
    s_x, s_p = T / 2 + A * (1 - P) / 2, T / 2 + A * (1 + P) / 2
    z = 0.3 * s_x * np.exp(1j * g.phase_from_depth(d))      # phasors do not enter the model
    st = {0.0: (0.3 * s_p * np.exp(1j * g.phase_from_depth(d)), s_p), 90.0: (z, s_x)}
    obj = np.ones((H, W), bool)
    obj[:medium_rows] = False
    return build_capture(st, 80e6, np.where(obj, d, np.nan)), d, obj


def test_dehaze_range_map_scaled_with_a_known_beta_is_exact():
    cap, d, obj = _dehaze_capture()
    out = run_method("dehaze", cap, Calibration(),
                     settings_with(dehaze_scale="config", dehaze_beta_per_m=2.0))
    assert err(out, d, obj) < MM
    assert np.all(np.isnan(out.depth[~obj]))
    # no scale: the range map is there, the depth is not
    out = run_method("dehaze", cap, Calibration(), settings_with(dehaze_scale="none"))
    assert np.all(np.isnan(out.depth)) and np.any(np.isfinite(out.images["dehaze_optical_depth"]))


def test_dehaze_fails_without_medium_only_pixels():
    cap, d, obj = _dehaze_capture(medium_rows=0)
    out = run_method("dehaze", cap, Calibration(),
                     settings_with(dehaze_scale="config", dehaze_beta_per_m=2.0))
    assert rmse(out, d, obj) > CM


def test_dehaze_scale_from_the_scattering_state_on_the_estimator_model():
    # on the estimator's own model the state gives beta, so there is a depth; the dehazing
    # model does not hold there (active source), so it is not accurate
    cap, _ = model_capture(step_depth(H, W))
    out = run_method("dehaze", cap, Calibration(), model_settings())
    beta = float(out.images["dehaze_beta_per_m"][0, 0])
    assert beta == pytest.approx(2 * 0.4 * 0.8 / Geometry.get(
        cap.K, (H, W), cap.light_offset_m, 80e6, FogStart()).mpr, rel=1e-3)


# -- options and the evaluation ------------------------------------------------------------

def test_unknown_or_bad_baseline_options_are_refused_by_name():
    from politof_node.config import ConfigError
    with pytest.raises(ConfigError, match="fujimura_degre"):
        common.options_from_settings(settings_with(fujimura_degre=2))
    with pytest.raises(ConfigError, match="dehaze_beta_per_m"):
        common.options_from_settings(settings_with(dehaze_scale="config"))


def test_every_method_runs_through_politof_evaluate(tmp_path, capsys):
    d, _ = flat_regions()
    for i, fog in enumerate(("thin", "thick")):
        cap = _muraji_capture(d, seed=i, meta={"scene": "flat", "fog": fog})
        save_capture(tmp_path / "caps" / f"flat_{fog}.npz", cap)
    methods = list(available_methods())
    rc = cli.main(["evaluate", str(tmp_path / "caps"), "--out", str(tmp_path / "out"),
                   "--methods", ",".join(methods)])
    assert rc == 0
    table = (tmp_path / "out" / "summary.md").read_text()
    rows = {line.split("|")[1].strip() for line in table.splitlines() if line.startswith("| ")}
    assert set(methods) <= rows, set(methods) - rows
    assert {"polarimetric", "pdi", "treibitz_schechner", "zhang2022", "fujimura2020",
            "muraji2019", "dehaze"} <= set(methods)
    # and the paired table puts each of them beside the estimator on their shared pixels
    from politof_node.cli import report
    assert report.main([str(tmp_path / "caps"), "--out", str(tmp_path / "paired.md")]) == 0
    paired = (tmp_path / "paired.md").read_text()
    assert all(f"| {m} |" in paired for m in methods if m != "polarimetric")
