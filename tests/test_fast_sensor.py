"""The emulated sensor's fast path: its noise source, the cached noise-free means and their
invalidation, through the real driver over pyusb, and the noise statistics of its frames."""
import math

import numpy as np
import pytest
from scipy import special

from politof_node import kernels
from politof_node.devices.emulators import simworld
from politof_node.devices.mlx75027 import SensorConfig
from politof_node.devices.registry import open_sensor
from politof_node.sim import World
from politof_node.sim import noise as fast_noise

TAP_SHIFTS = np.arange(4) * np.pi / 2
SMALL = dict(scene=0, fog="thick", width=160, height=120)


def numpy_path(monkeypatch, fn, *args, **kwargs):
    """``fn`` with the kernels switched off (the numpy reference)."""
    with monkeypatch.context() as m:
        m.setattr(kernels, "ENABLED", False)
        return fn(*args, **kwargs)


# -- the noise source -------------------------------------------------------------------------
def test_fast_normal_same_bits_with_and_without_numba(monkeypatch):
    assert kernels.ENABLED
    fused = fast_noise.FastNormal(11).standard_normal((3, 300, 400))
    ref = numpy_path(monkeypatch, fast_noise.FastNormal(11).standard_normal, (3, 300, 400))
    assert fused.dtype == np.float32 and fused.shape == (3, 300, 400)
    assert np.array_equal(fused, ref)
    assert np.abs(fused).max() > fast_noise.ZIG_R          # the tail was drawn, on both paths
    again = fast_noise.FastNormal(11)
    first = again.standard_normal((3, 300, 400))
    assert np.array_equal(first, fused)                    # a seed reproduces the frames
    assert not np.array_equal(again.standard_normal((3, 300, 400)), first)
    with pytest.raises(ValueError, match="float32"):
        again.standard_normal(4, dtype=np.float64)


def test_fast_normal_is_a_standard_normal():
    src = fast_noise.FastNormal(5)
    x = np.concatenate([src.standard_normal(1_000_000) for _ in range(4)]).astype(np.float64)
    n = x.size
    assert abs(x.mean()) < 5 / math.sqrt(n)
    assert abs(x.var() - 1) < 5 * math.sqrt(2 / n)
    edges = np.concatenate([[-np.inf], np.linspace(-4.5, 4.5, 91), [np.inf]])
    got = np.histogram(x, edges)[0]
    cdf = 0.5 * (1 + special.erf(edges / math.sqrt(2)))
    want = np.diff(cdf) * n
    chi2 = float(np.sum((got - want) ** 2 / want))
    dof = len(want) - 1
    assert chi2 < dof + 5 * math.sqrt(2 * dof), chi2       # a wrong layer or tail shows here
    tail = np.mean(np.abs(x) > fast_noise.ZIG_R)
    p_tail = special.erfc(fast_noise.ZIG_R / math.sqrt(2))
    assert abs(tail - p_tail) < 5 * math.sqrt(p_tail / n)
    # neighbours and consecutive frames are independent
    assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 5 / math.sqrt(n)
    assert abs(np.corrcoef(x[:1_000_000], x[1_000_000:2_000_000])[0, 1]) < 5e-3


# -- the cached noise-free means --------------------------------------------------------------
@pytest.mark.parametrize("angle", [0.0, 20.0, 45.0, 90.0, 137.3])
@pytest.mark.parametrize("fmod", [80e6, 50e6])
def test_cached_means_equal_the_full_render(angle, fmod):
    """World.phase_means (angle-independent parts combined per pixel in one pass) against
    ExpectedPhasors.at_angle and the tap formula, the render of the simulator's model."""
    w = World.from_params(seed=1, **SMALL)
    shifts = np.array([0.0, np.pi / 2, np.pi, 3 * np.pi / 2, 0.3])
    got = w.phase_means(angle, fmod, shifts, 400e-6)
    s, z = w.expected_phasors(fmod).at_angle(angle, w.polarizer_leak)
    want = np.empty_like(got)
    for k, th in enumerate(shifts):
        m = np.real(z) * np.float32(math.cos(th))
        m += np.imag(z) * np.float32(math.sin(th))
        m += s
        want[k] = m * np.float32(400e-6)
    assert got.dtype == np.float32 and got.shape == (5, 120, 160)
    assert np.array_equal(got, want)
    amb = w.phase_means(angle, fmod, shifts, 400e-6, illumination=False)
    base = (w.ambient_e_per_s + np.float32(w.sensor.dark_current_e_per_s)) * np.float32(400e-6)
    assert np.array_equal(amb, np.broadcast_to(base, amb.shape))


def test_cache_returns_the_same_means_for_the_same_inputs_and_new_ones_otherwise():
    w = World.from_params(seed=1, **SMALL)
    a = w.phase_means(90.0, 80e6, TAP_SHIFTS, 300e-6)
    assert w.phase_means(90.0, 80e6, TAP_SHIFTS, 300e-6) is a
    assert not a.flags.writeable                      # a render cannot change the cache
    fresh = World.from_params(seed=1, **SMALL)
    changed = {"angle": (89.9, 80e6, TAP_SHIFTS, 300e-6, True),
               "frequency": (90.0, 60e6, TAP_SHIFTS, 300e-6, True),
               "shifts": (90.0, 80e6, TAP_SHIFTS + 0.1, 300e-6, True),
               "integration": (90.0, 80e6, TAP_SHIFTS, 310e-6, True),
               "illumination": (90.0, 80e6, TAP_SHIFTS, 300e-6, False)}
    for what, args in changed.items():
        m = w.phase_means(*args)
        assert m is not a and not np.array_equal(m, a), what
        assert np.array_equal(m, fresh.phase_means(*args)), what
    assert w.phase_means(90.0, 80e6, TAP_SHIFTS, 300e-6) is a


def test_cache_is_bounded(monkeypatch):
    w = World.from_params(seed=1, **SMALL)
    one = w.phase_means(0.0, 80e6, TAP_SHIFTS, 300e-6).nbytes
    monkeypatch.setattr(World, "MEANS_CACHE_BYTES", 3 * one)
    for a in range(10):
        w.phase_means(float(a), 80e6, TAP_SHIFTS, 300e-6)
    assert len(w._means) == 3 and w._means_bytes == 3 * one
    assert (9.0, 80e6, tuple(TAP_SHIFTS), 300e-6, True) in w._means
    assert (0.0, 80e6, tuple(TAP_SHIFTS), 300e-6, True) not in w._means


def test_render_follows_a_continuously_turning_polarizer():
    """A new angle every frame (a sweep): each frame is the render at its own angle, not a
    cached neighbour's; the mean is Malus's law c0 + a_c cos 2a + a_s sin 2a per pixel."""
    w = World.from_params(seed=1, noise=False, **SMALL)
    angles = np.linspace(0.0, 90.0, 7) + 0.01
    frames = np.stack([w.render_phase_frames(a, 80e6, [0.0])[0] for a in angles])
    fresh = World.from_params(seed=1, noise=False, **SMALL)
    for a, f in zip(angles, frames):
        assert np.array_equal(f, fresh.render_phase_frames(a, 80e6, [0.0])[0])
    A = np.stack([np.ones_like(angles), np.cos(2 * np.radians(angles)),
                  np.sin(2 * np.radians(angles))], axis=1)
    ok = frames.max(axis=0) < 0.99 * w.sensor.saturation_dn
    coef, *_ = np.linalg.lstsq(A, frames.reshape(len(angles), -1)[:, ok.ravel()], rcond=None)
    resid = frames.reshape(len(angles), -1)[:, ok.ravel()] - A @ coef
    assert np.abs(resid).max() < 1e-3 * frames.max()


# -- through the driver, over pyusb ------------------------------------------------------------
def open_small(name, cfg=None, **params):
    q = "&".join(f"{k}={v}" for k, v in dict(SMALL, noise=0, **params).items())
    return open_sensor(f"sim://sensor?world={name}&{q}&virtual_time=1",
                       cfg or SensorConfig(binning=4))


def expected(angle, tint_us, fmod=80e6, **params):
    """The full render of an independently built world, as the driver's 11-bit codes."""
    w = World.from_params(**dict(SMALL, noise=0, **params))
    taps = w.render_phase_frames(angle, fmod, TAP_SHIFTS, tint_us * 1e-6)
    return np.clip(np.rint(taps), 0, 2047)


def test_emulated_frames_follow_every_input_of_the_render():
    """The stage angle, a register write of the integration time or the modulation
    frequency, and a new scene each give the full render of the new inputs."""
    simworld.reset_worlds()
    angle = [90.0]
    simworld.get_world("inputs", **dict(SMALL, noise=0)).register_stage(lambda: angle[0])
    with open_small("inputs") as cam:
        raw = cam.capture(ambient=False)
        tint = raw.tint_us[0]                             # 300 us in whole clock ticks
        assert np.array_equal(raw.taps(), expected(90.0, tint))
        angle[0] = 35.0                                   # the stage turns
        assert np.array_equal(cam.capture(ambient=False).taps(), expected(35.0, tint))
        cam.configure(SensorConfig(binning=4, tint_us=450.0))
        raw = cam.capture(ambient=False)
        assert raw.tint_us[0] == pytest.approx(450.0, abs=2.0) and raw.tint_us[0] != tint
        assert np.array_equal(raw.taps(), expected(35.0, raw.tint_us[0]))
        cam.configure(SensorConfig(binning=4, tint_us=450.0, fmod_hz=50e6))
        raw = cam.capture(ambient=False)
        assert raw.fmod_hz == 50e6
        assert np.array_equal(raw.taps(), expected(35.0, raw.tint_us[0], 50e6))
    with open_small("inputs", scene=3) as cam:               # another scene, same stage
        want = expected(35.0, tint, scene=3)
        assert not np.array_equal(want, expected(35.0, tint))
        assert np.array_equal(cam.capture(ambient=False).taps(), want)


def test_emulated_noise_per_pixel_matches_the_model():
    """Mean and variance of every pixel over many frame sets through the driver: the
    noise-free render and shot + read + rounding noise (SensorModel.tap_std_dn)."""
    simworld.reset_worlds()
    n = 150
    w = simworld.get_world("stats", **dict(SMALL, fog="thin", seed=3))
    w.register_stage(lambda: 90.0)
    url = "sim://sensor?world=stats&scene=0&fog=thin&width=160&height=120&seed=3&virtual_time=1"
    with open_sensor(url, SensorConfig(binning=4)) as cam:
        stream = cam.frame_sets()
        taps = np.stack([next(stream).taps() for _ in range(n)]).astype(np.float64)
        tint = cam.capture(ambient=False).tint_us[0]
    quiet = World.from_params(**dict(SMALL, fog="thin", noise=0))
    mean_dn = quiet.render_phase_frames(90.0, 80e6, TAP_SHIFTS, tint * 1e-6)
    ok = (mean_dn < 0.9 * quiet.sensor.saturation_dn) & (mean_dn > 5)
    sensor = w.world.sensor
    var = sensor.tap_std_dn(mean_dn / sensor.conversion_gain_dn_per_e) ** 2
    z = (taps.mean(axis=0) - mean_dn)[ok] / np.sqrt(var[ok] / n)
    assert abs(z.mean()) < 0.05 and 0.9 < z.std() < 1.1        # unbiased, right spread
    ratio = taps.var(axis=0, ddof=1)[ok] / var[ok]
    assert abs(np.median(ratio) - 1) < 0.03
    assert abs(ratio.mean() - 1) < 0.02


def test_an_ambient_set_inside_the_stream_costs_one_frame_period():
    """``frame_sets(ambient_wanted=...)``: asked True after a lit set, the next set is taken
    with the illumination off and comes with the lit set after it; the stream goes on
    without a restart, and the illumination is on again, also when the stream is closed
    while it is off."""
    from politof_node.devices import usb_protocol as proto
    simworld.reset_worlds()
    simworld.get_world("amb", **dict(SMALL, noise=0)).register_stage(lambda: 90.0)
    asked = iter([False, False, True, False, False])
    with open_small("amb") as cam:
        stream = cam.frame_sets(ambient_wanted=lambda: next(asked))
        raws = [next(stream) for _ in range(5)]
        seq = [r.sequence for r in raws]
        s0 = seq[0]
        assert seq == [s0, s0 + 1, s0 + 2, s0 + 4, s0 + 5]     # one set: the ambient one
        assert [r.ambient_phases is None for r in raws] == [True, True, True, False, True]
        assert raws[3].ambient_sequence == s0 + 3
        tint = raws[0].tint_us[0]
        for r in raws:                                  # every lit set fully lit
            assert np.array_equal(r.taps(), expected(90.0, tint))
        stream.close()
        still = cam.capture(ambient=True)               # the ambient of a still capture
        assert np.array_equal(raws[3].ambient_phases, still.ambient_phases)
        assert raws[3].ambient_host_timestamps_s[0] < raws[3].host_timestamps_s[0]
        # closed while the illumination is held off: it is switched on again
        stream = cam.frame_sets(ambient_wanted=lambda: True)
        next(stream)
        assert not cam.status().state & proto.State.ILLUMINATION
        stream.close()
        assert cam.status().state & proto.State.ILLUMINATION


def test_the_codes_as_received_give_the_message_the_same_taps():
    """``RawCapture.codes`` (uint16, what the driver puts into the taps message without a
    conversion) are the values of ``phases``: the message is the one the float phases
    rounded and clipped to uint16 gave."""
    simworld.reset_worlds()
    simworld.get_world("codes", **dict(SMALL, seed=2)).register_stage(lambda: 60.0)
    url = "sim://sensor?world=codes&scene=0&fog=thick&width=160&height=120&seed=2&virtual_time=1"
    with open_sensor(url, SensorConfig(binning=4)) as cam:
        for raw in (cam.capture(ambient=True), next(cam.frame_sets())):
            assert raw.codes.dtype == np.uint16 and raw.codes.shape == raw.phases.shape
            assert np.array_equal(raw.codes, np.clip(np.rint(raw.phases), 0, 65535)
                                  .astype(np.uint16))
            assert np.array_equal(raw.codes.astype(np.float32), raw.phases)
            assert len(np.unique(raw.codes)) > 100                  # noisy, not a constant
        cam.configure(SensorConfig(binning=4, output_mode="A_MINUS_B"))
        assert cam.capture(ambient=False).codes is None            # signed: no codes
