"""Sensor constants from the sensor: saturation from a capture's metadata (ADC bits, black
level, full well), gain and read noise by photon transfer (`politof calibrate noise`), and
the precedence calibration file > metadata > defaults in `politof process`."""
import dataclasses

import numpy as np
import pytest

from politof_node import cli
from politof_node.calibration.common import CalibrationError
from politof_node.calibration.noise import calibrate_noise
from politof_node.capture import Capture, save_capture
from politof_node.config import Calibration, Settings, load_calibration, load_settings
from politof_node.estimator.flags import SATURATED
from politof_node.methods import run_method
from politof_node.sensor_constants import bind, from_metadata, resolve
from politof_node.sim.world import World

GAIN, READ_E = 0.0106, 83.0


def _twelve_bit(meta_sensor):
    """A fog-free simulated capture with its taps scaled up to 3500 DN (within a 12-bit ADC,
    above the default 1690) and metadata ``meta_sensor`` as its only sensor block."""
    cap = World.from_params(scene=1, fog="none", width=80, height=60, seed=3).capture()
    k = np.float32(3500.0 / cap.taps.max())
    meta = {"scene": cap.meta["scene"]}
    if meta_sensor is not None:
        meta["sensor_constants"] = meta_sensor
    return Capture(taps=np.rint(cap.taps * k), ambient=np.rint(cap.ambient * k), angles_deg=cap.angles_deg,
                   fmod_hz=cap.fmod_hz, K=cap.K, light_offset_m=cap.light_offset_m,
                   depth_gt=cap.depth_gt, meta=meta)


def test_a_12_bit_capture_is_not_saturated_where_the_default_would_say_so():
    cal, st = load_calibration(), load_settings()
    stated = _twelve_bit({"adc_bits": 12})
    silent = _twelve_bit(None)
    assert stated.taps.max() < 4095 and (stated.taps >= 1690).any()
    sat_default = (run_method("cross", silent, cal, st).flags & SATURATED) > 0
    sat_meta = (run_method("cross", stated, cal, st).flags & SATURATED) > 0
    assert sat_default.mean() > 0.05
    assert not sat_meta.any()
    # the calibration file, where it states a level, overrides the metadata
    own = dataclasses.replace(cal, saturation_dn=1690.0)
    assert np.array_equal((run_method("cross", stated, own, st).flags & SATURATED) > 0,
                          sat_default)
    assert resolve(stated.meta, own, st).source_of("saturation_dn") == "calibration"
    assert resolve(stated.meta, cal, st).source_of("saturation_dn") == "metadata: 12-bit ADC"


def test_saturation_follows_black_level_and_full_well():
    m = {"sensor_constants": {"adc_bits": 12, "black_level_dn": 64, "full_well_e": 160e3,
                              "conversion_gain_dn_per_e": GAIN, "read_noise_e": READ_E}}
    got = from_metadata(m)
    assert got["saturation_dn"][0] == 64 + 1696
    assert got["gain_dn_per_e"][0] == GAIN
    assert got["read_noise_dn"][0] == pytest.approx(READ_E * GAIN)
    # a full well above the ADC's range: the top code
    m["sensor_constants"]["full_well_e"] = 1e6
    assert from_metadata(m)["saturation_dn"][0] == 4095
    # an explicit level wins over what follows from the rest
    m["sensor_constants"]["saturation_dn"] = 2000
    assert from_metadata(m)["saturation_dn"] == (2000.0, "metadata")
    # nothing stated: the defaults
    c = resolve({}, Calibration(), Settings())
    assert (c.saturation_dn, c.gain_dn_per_e, c.read_noise_dn) == (1690.0, 0.0106, 0.88)
    assert c.source_of("gain_dn_per_e") == "default (settings)"


def test_the_simulators_captures_state_their_constants():
    cap = World.from_params(scene=0, fog="thin", width=32, height=24, seed=0).capture()
    cal, st, c = bind(cap.meta, Calibration(), Settings())
    assert c.saturation_dn == 1696.0 and cal.saturation_dn == 1696.0
    assert st.gain_dn_per_e == GAIN and st.read_noise_dn == pytest.approx(READ_E * GAIN)
    # the calibration file overrides the metadata
    _, st2, c2 = bind(cap.meta, Calibration(gain_dn_per_e=0.02, read_noise_dn=1.5), Settings())
    assert (st2.gain_dn_per_e, st2.read_noise_dn) == (0.02, 1.5)
    assert c2.source_of("read_noise_dn") == "calibration"


def _static(seed, scene=1, fog="none", size=(80, 60), repeats=4):
    w = World.from_params(scene=scene, fog=fog, width=size[0], height=size[1], seed=seed)
    return w.capture(angles_deg=(90.0, 0.0) * repeats)


def test_photon_transfer_recovers_the_simulators_gain_and_read_noise_within_uncertainty():
    z_g, z_r = [], []
    for seed in range(5):
        r = calibrate_noise([_static(seed)], Calibration())
        d = r.details
        assert not r.doubts
        z_g.append((d["gain"] - GAIN) / d["gain_se"])
        z_r.append((d["read_noise"] - READ_E * GAIN) / d["read_noise_se"])
        assert d["gain_se"] / GAIN < 0.02 and d["read_noise_se"] < 0.02
    z = np.abs(np.r_[z_g, z_r])
    assert z.max() < 3.0 and np.count_nonzero(z < 2.0) >= 8, (z_g, z_r)


def test_calibrate_noise_writes_what_process_then_uses(tmp_path, capsys):
    cap = save_capture(tmp_path / "static.npz", _static(7))
    out = tmp_path / "cal.yaml"
    assert cli.main(["calibrate", "noise", str(cap), "--out", str(out)]) == 0
    got = load_calibration(out)
    assert got.gain_dn_per_e == pytest.approx(GAIN, rel=0.02)
    assert got.read_noise_dn == pytest.approx(READ_E * GAIN, rel=0.02)
    assert got.saturation_dn is None and got.k0 == 0.71           # other keys kept
    capsys.readouterr()
    assert cli.main(["process", str(cap), "--config", str(out), "--out",
                     str(tmp_path / "o")]) == 0
    text = capsys.readouterr().out
    assert "saturation 1696 DN (metadata)" in text
    assert f"gain {got.gain_dn_per_e:.5g} DN/e- (calibration)" in text
    assert "read noise" in text and text.count("(calibration)") == 2


def test_calibrate_noise_refuses_without_repeated_frames(tmp_path, capsys):
    one = save_capture(tmp_path / "one.npz", World.from_params(
        scene=1, fog="none", width=80, height=60, seed=0).capture())
    out = tmp_path / "cal.yaml"
    assert cli.main(["calibrate", "noise", str(one), "--out", str(out)]) == 2
    assert "repeated frames" in capsys.readouterr().err and not out.exists()


def test_calibrate_noise_doubts_a_scene_that_changed_between_frames(tmp_path, capsys):
    # the light 10 % brighter in the second "repeat": the spread is the light's, not the
    # sensor's
    a = _static(0, repeats=1)
    c = _static(1, repeats=1)
    b = dataclasses.replace(c, taps=np.rint(c.taps * np.float32(1.1)))
    a, b = save_capture(tmp_path / "a.npz", a), save_capture(tmp_path / "b.npz", b)
    out = tmp_path / "cal.yaml"
    assert cli.main(["calibrate", "noise", str(a), str(b), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "doubt" in err or "scatter" in err, err
    assert not out.exists()


def test_too_few_pixels_is_refused():
    tiny = World.from_params(scene=1, fog="none", width=16, height=12, seed=0).capture(
        angles_deg=(90.0, 0.0) * 2)
    with pytest.raises(CalibrationError, match="fewer than"):
        calibrate_noise([tiny], Calibration())


@pytest.mark.parametrize("world", [(160, 120), (320, 240)])
def test_frames_of_the_emulated_sensor_give_back_the_constants_it_states(tmp_path, world):
    from politof_node.devices.emulators.simworld import reset_worlds
    from politof_node.capture import load_capture
    reset_worlds()
    W, H = world
    name = f"ptc{W}"
    static = tmp_path / "static.npz"
    rig = ["--stage", f"sim://stage?world={name}&time_scale=60", "--settle", "0",
           "--binning", "4",                                       # 160x120 frames
           "--sensor", f"sim://sensor?world={name}&scene=1&fog=none&width={W}&height={H}"]
    assert cli.main(["capture", "--angles", "90,0,90,0,90,0", "--out", str(static), *rig]) == 0
    stated = load_capture(static).meta["sensor_constants"]
    k = W // 160                                                   # world pixels per frame pixel
    assert stated["binning"] == k
    assert stated["conversion_gain_dn_per_e"] == pytest.approx(GAIN / k ** 2)
    r = calibrate_noise([load_capture(static)], Calibration())
    d = r.details
    assert abs(d["gain"] - stated["conversion_gain_dn_per_e"]) < 3 * d["gain_se"]
    assert abs(d["read_noise"] - stated["read_noise_dn"]) < 3 * d["read_noise_se"]


@pytest.mark.parametrize("key,bad", [("saturation_dn", 0), ("gain_dn_per_e", -0.01),
                                     ("read_noise_dn", -1.0), ("saturation_dn", "high")])
def test_bad_sensor_constants_in_a_calibration_are_refused_by_name(key, bad):
    from politof_node.config import ConfigError
    with pytest.raises(ConfigError, match=key):
        Calibration(**{key: bad})
