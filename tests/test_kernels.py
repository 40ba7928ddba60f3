"""The fused kernels (politof_node/kernels.py, politof_node/estimator/kernels.py) against the
numpy expressions they replace: the same bits on every output, in every branch of the
descatterer."""
import dataclasses

import numpy as np
import pytest

from politof_node import kernels
from politof_node.config import load_calibration, load_settings
from politof_node.estimator import Descatterer, estimate_state
from politof_node.methods import geometry_for
from politof_node.phasor import frame_from_taps
from politof_node.sim import World

FIELDS = ("depth", "amplitude", "confidence", "backscatter_amplitude", "backscatter_phase",
          "flags", "phase", "offset")


def test_numba_is_there():
    # the setup installs numba (requirements.txt); without it the reference path runs and
    # the comparisons below would compare numpy with itself
    assert kernels.ENABLED


def frames(fog, seed, calib, saturate=False, nan_px=False):
    w = World.from_params(scene=2, fog=fog, width=96, height=72, seed=seed)
    cap = w.capture()
    taps = cap.taps.copy()
    if saturate:
        taps[0, :, 10:20, 10:30] = calib.saturation_level_dn + 5   # saturated taps
    par = frame_from_taps(taps[1], cap.ambient[1], calib)
    cro = frame_from_taps(taps[0], cap.ambient[0], calib)
    if nan_px:
        cro.re[5, 5] = np.nan
        cro.s[6, 6] = np.nan
        cro.s[7, 7] = -3.0                                    # offset below zero
    return cap, par, cro


def both(cap, par, cro, calib, settings, state=True, remove=True, confidence=True):
    g = geometry_for(cap, calib, settings)
    st = estimate_state(par, cro, g, calib, settings) if state else None
    out = []
    for fused in (True, False):
        d = Descatterer(g, calib, settings)
        d.fused = fused
        d.set_state(st)
        out.append(d.descatter(cro, remove=remove, confidence=confidence))
    return out


def assert_same(a, b):
    for k in FIELDS:
        x, y = getattr(a, k), getattr(b, k)
        if x is None or y is None:
            assert x is None and y is None, k
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert np.array_equal(x, y, equal_nan=True), (k, np.nanmax(np.abs(
            x.astype(np.float64) - y.astype(np.float64))))


@pytest.mark.parametrize("fog", ["thin", "thick"])
@pytest.mark.parametrize("confidence", [True, False])
def test_descatter_same_bits(fog, confidence):
    cal, st = load_calibration(), load_settings()
    cap, par, cro = frames(fog, 1, cal, saturate=True, nan_px=True)
    a, b = both(cap, par, cro, cal, st, confidence=confidence)
    assert np.isfinite(a.depth).mean() > 0.5 and (a.flags & 1).any()      # saturated px
    assert_same(a, b)


@pytest.mark.parametrize("state,remove", [(False, True), (True, False)])
def test_plain_branches_same_bits(state, remove):
    cal, st = load_calibration(), load_settings()
    cap, par, cro = frames("medium", 2, cal, nan_px=True)
    a, b = both(cap, par, cro, cal, st, state=state, remove=remove)
    assert_same(a, b)


def test_unsmoothed_and_wiggle_table_same_bits():
    cal = dataclasses.replace(load_calibration(), wiggle_path_m=[0.5, 1.0, 1.5, 2.0],
                              wiggle_error_m=[0.004, -0.003, 0.002, 0.001])
    st = dataclasses.replace(load_settings(), backscatter_smoothing_px=0)
    cap, par, cro = frames("thick", 3, cal)
    a, b = both(cap, par, cro, cal, st)
    assert_same(a, b)


def test_kernels_see_a_difference():
    # a comparison that can fail: a changed input changes the fused result
    cal, st = load_calibration(), load_settings()
    cap, par, cro = frames("thick", 4, cal)
    a, _ = both(cap, par, cro, cal, st)
    cro.re *= np.float32(1.001)
    c, _ = both(cap, par, cro, cal, st)
    assert not np.array_equal(a.depth, c.depth, equal_nan=True)


@pytest.mark.parametrize("opts", [
    {},                                                   # the robust defaults (guided A)
    {"regularization": "box"},
    {"regularization": "none", "noise_confidence": False},
    {"truncate_iterations": 1},
    {"k0_in_fog": 0.68, "forward_delay": {"coeffs_m": [-0.0035, 0.0253], "tau_max": 1.15}},
])
@pytest.mark.parametrize("confidence", [True, False])
def test_robust_descatter_same_bits(opts, confidence):
    from politof_node.estimator import (RobustDescatterer, estimate_state_robust,
                                        robust_settings_for)
    cal, st = load_calibration(), load_settings()
    rs = robust_settings_for(cal, opts)
    cap, par, cro = frames("thick", 5, cal, saturate=True, nan_px=True)
    g = geometry_for(cap, cal, st)
    state = estimate_state_robust(par, cro, g, cal, st, rs)
    assert state.valid
    out = []
    for fused in (True, False):
        d = RobustDescatterer(g, cal, st, rs)
        d.fused = fused
        d.set_state(state)
        out.append(d.descatter(cro, confidence=confidence))
    assert_same(*out)


def raw_taps(seed, H=48, W=64, ambient_dtype=np.float32):
    """uint16 taps as the sensor and the ROS messages carry them, some of them saturated,
    and an ambient frame (a mean of several frames, so fractional, or raw uint16)."""
    rng = np.random.default_rng(seed)
    taps = rng.integers(0, 4096, size=(4, H, W), dtype=np.uint16)
    taps[rng.integers(0, 4), :3, :5] = 4095
    if ambient_dtype == np.uint16:
        amb = rng.integers(0, 300, size=(H, W), dtype=np.uint16)
    else:
        amb = (rng.integers(0, 1200, size=(H, W)) / np.float32(4)).astype(np.float32)
        amb[0, 0] = np.float32(1) / np.float32(3)        # a value with a rounding in s
    return taps, amb


@pytest.mark.parametrize("ambient_dtype", [np.float32, np.uint16])
@pytest.mark.parametrize("order,sign,offset", [([0, 1, 2, 3], 1, 0.0), ([2, 3, 0, 1], -1, 0.0),
                                               ([1, 0, 3, 2], 1, 0.3)])
def test_taps_kernel_gives_the_bits_of_the_cv2_and_numpy_passes(ambient_dtype, order, sign,
                                                                offset):
    cal = dataclasses.replace(load_calibration(), tap_order=order, phase_sign=sign,
                              phase_offset_rad=offset, saturation_dn=4000.0)
    taps, amb = raw_taps(3, ambient_dtype=ambient_dtype)
    fused = frame_from_taps(taps, amb, cal)
    ref = frame_from_taps(taps, amb, cal, fused=False)
    for k in ("re", "im", "s", "saturated"):
        x, y = getattr(fused, k), getattr(ref, k)
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert np.array_equal(x, y), k
    assert fused.saturated.any() and not fused.saturated.all()
    # and the numpy branch of phasor_parts (non-contiguous taps) agrees too
    ref2 = frame_from_taps(np.asfortranarray(taps), amb, cal, fused=False)
    assert np.array_equal(ref2.s, fused.s) and np.array_equal(ref2.re, fused.re)


def test_taps_kernel_runs_for_raw_taps_only(monkeypatch):
    cal = load_calibration()
    taps, amb = raw_taps(4)
    calls = []
    real = kernels.taps_to_frame
    monkeypatch.setattr(kernels, "taps_to_frame", lambda *a: calls.append(1) or real(*a))
    frame_from_taps(taps, amb, cal)
    assert calls == [1]
    frame_from_taps(taps.astype(np.float32), amb, cal)    # float taps: the cv2 passes
    assert calls == [1]


# -- the emulated sensor and the RAW12 byte work ---------------------------------------------
def reference(monkeypatch, fn, *args, **kwargs):
    """``fn`` on the numpy reference path (the kernels switched off for this one call)."""
    with monkeypatch.context() as m:
        m.setattr(kernels, "ENABLED", False)
        return fn(*args, **kwargs)


@pytest.mark.parametrize("noise", [True, False])
def test_digitize_kernel_gives_the_bits_of_the_numpy_passes(monkeypatch, noise):
    from politof_node.sim.sensor import SensorModel
    sm = SensorModel(noise=noise)
    rng = np.random.default_rng(3)
    mean = rng.uniform(-1e4, 2.2e5, (3, 40, 50)).astype(np.float32)   # below 0 to past full well
    mean[0, :5] = 0.0
    fused = sm.digitize(mean, np.random.default_rng(7))
    ref = reference(monkeypatch, sm.digitize, mean, np.random.default_rng(7))
    assert fused.dtype == ref.dtype == np.float32 and fused.shape == ref.shape
    assert np.array_equal(fused, ref)
    assert (fused == sm.saturation_dn).any() and (fused == 0).any()   # both clips were hit
    with pytest.raises(ValueError, match="rng"):
        SensorModel().digitize(mean, None)


@pytest.mark.parametrize("illumination", [True, False])
def test_rendered_phase_frames_same_bits(monkeypatch, illumination):
    w = World.from_params(scene=1, fog="thick", width=80, height=60, seed=2)
    shifts = np.array([0.0, np.pi / 2, np.pi, 3 * np.pi / 2, 0.3])
    kw = dict(tint_s=400e-6, illumination=illumination)
    fused = w.render_phase_frames(20.0, 80e6, shifts, rng=np.random.default_rng(5), **kw)
    ref = reference(monkeypatch, w.render_phase_frames, 20.0, 80e6, shifts,
                    rng=np.random.default_rng(5), **kw)
    assert fused.shape == (5, 60, 80) and np.array_equal(fused, ref)


@pytest.mark.parametrize("mode", [0, 1, 2, 3, 4])
def test_raw12_kernels_give_the_bytes_of_the_numpy_passes(monkeypatch, mode):
    from politof_node.devices import usb_protocol as proto
    rng = np.random.default_rng(mode)
    v = rng.uniform(-3000.0, 5000.0, (30, 64)).astype(np.float32)
    v[0, :8] = [-2048.5, -0.5, 0.5, 1.5, 2046.5, 2047.5, 4094.5, 4095.5]   # ties and edges
    fused = proto.encode_raw12(v, mode)
    ref = reference(monkeypatch, proto.encode_raw12, v, mode)
    assert fused == ref == proto.pack_raw12(proto.encode_values(v, mode))
    back = proto.decode_values(fused, 64, 30, mode)
    assert np.array_equal(back, reference(monkeypatch, proto.decode_values, fused, 64, 30, mode))
    assert back.dtype == (np.int16 if mode == 0 else np.uint16)
    raw = rng.integers(0, 256, 3 * 1000, dtype=np.uint8).tobytes()     # any bytes at all
    assert np.array_equal(proto.unpack_raw12(raw),
                          reference(monkeypatch, proto.unpack_raw12, raw))
    with pytest.raises(ValueError, match="pairs"):
        proto.encode_raw12(np.zeros(3, np.float32), mode)


def test_emulated_capture_same_bits(monkeypatch):
    """The whole emulated path, sensor to driver, with the kernels and without."""
    from politof_node.devices.mlx75027 import SensorConfig
    from politof_node.devices.registry import open_sensor

    def capture():
        url = ("sim://sensor?world=kernels&scene=2&fog=thick&width=160&height=120&seed=4"
               "&virtual_time=1")
        with open_sensor(url, SensorConfig(binning=4)) as s:
            return s.capture()

    fused = capture()
    ref = reference(monkeypatch, capture)
    assert fused.phases.shape == (4, 120, 160) and fused.phases.dtype == ref.phases.dtype
    assert np.array_equal(fused.phases, ref.phases)
    assert np.array_equal(fused.ambient_phases, ref.ambient_phases)
    assert fused.phases.std() > 0
