"""The phase calibration of a frequency set: each frequency's own phase offset and wiggling
table (``phase_by_fmod``, keyed by MHz), one tap order and sign for the sensor."""
import numpy as np
import pytest
import yaml

from politof_node import cli
from politof_node.calibration.common import CalibrationError
from politof_node.calibration.phase import calibrate_phase_per_frequency
from politof_node.capture import Capture, save_capture
from politof_node.config import Calibration, ConfigError, from_dict, load_calibration
from politof_node.sim import Camera
from politof_node.sim.targets import SensorEffects, board_world, flat_board, render_capture

B = (-0.05, 0.01, 0.0)
#: each frequency's own delay (drivers and illumination delay the modulation differently)
OFFSETS = {80e6: 0.7, 60e6: 1.3, 50e6: -0.4}
DISTANCES = (0.35, 0.5, 0.65, 0.8)


def flat_set(camera, order=(0, 2, 1, 3), offsets=OFFSETS):
    """Multi-frequency flat-board captures (F, 1, 4, H, W), one per distance."""
    caps = []
    for i, z in enumerate(DISTANCES):
        w = board_world(flat_board(z, camera, reflectance=0.6), camera, seed=i)
        per_f = [render_capture(w, (90.0,), f, effects=SensorEffects(
            phase_offset_rad=off, tap_order=order, harmonic3=0.02, harmonic3_phase_rad=0.3))
            for f, off in offsets.items()]
        c0 = per_f[0]
        caps.append(Capture(taps=np.stack([c.taps for c in per_f]),
                            ambient=np.stack([c.ambient for c in per_f]),
                            angles_deg=c0.angles_deg, fmod_hz=np.array(list(offsets)), K=c0.K,
                            light_offset_m=c0.light_offset_m, meta={"target_distance_m": z}))
    return caps


@pytest.fixture(scope="module")
def camera():
    return Camera.default(120, 90, light_offset_m=B)


@pytest.fixture(scope="module")
def caps(camera):
    return flat_set(camera)


def test_each_frequency_gets_its_own_offset_and_table(caps):
    r = calibrate_phase_per_frequency(caps, Calibration(light_offset_m=list(B)))
    assert r.updates["tap_order"] == [0, 2, 1, 3] and r.updates["phase_sign"] == 1
    table = r.updates["phase_by_fmod"]
    assert sorted(table) == [50, 60, 80]
    for f, off in OFFSETS.items():
        e = table[int(f / 1e6)]
        assert abs(e["phase_offset_rad"] - off) < 0.02, (f, e["phase_offset_rad"])
        assert len(e["wiggle_path_m"]) >= 3 and len(e["wiggle_path_m"]) == len(e["wiggle_error_m"])
    cal = r.apply(Calibration(light_offset_m=list(B)))
    assert cal.at_frequency(60e6).phase_offset_rad == table[60]["phase_offset_rad"]
    assert cal.at_frequency(60e6).wiggle_path_m == table[60]["wiggle_path_m"]
    assert cal.at_frequency(70e6) is cal                   # not calibrated: the top level


def test_the_cli_writes_phase_by_fmod_and_keeps_other_frequencies(caps, tmp_path):
    paths = [str(save_capture(tmp_path / f"flat{i}.npz", c)) for i, c in enumerate(caps)]
    out = tmp_path / "cal.yaml"
    out.write_text(yaml.safe_dump({"light_offset_m": list(B), "phase_by_fmod": {
        20: {"phase_offset_rad": 0.1, "wiggle_path_m": [], "wiggle_error_m": []}}}))
    assert cli.main(["calibrate", "phase", *paths, "--per-frequency", "--out", str(out)]) == 0
    cal = load_calibration(str(out))
    assert sorted(cal.phase_by_fmod) == [20, 50, 60, 80]
    assert cal.phase_by_fmod[20]["phase_offset_rad"] == 0.1
    for f, off in OFFSETS.items():
        assert abs(cal.at_frequency(f).phase_offset_rad - off) < 0.02
    # one frequency alone (--fmod) updates its entry only
    assert cli.main(["calibrate", "phase", *paths, "--per-frequency", "--fmod", "60e6",
                     "--no-wiggle", "--out", str(out)]) == 0
    cal2 = load_calibration(str(out))
    assert cal2.phase_by_fmod[60]["wiggle_path_m"] == []
    assert cal2.phase_by_fmod[80] == cal.phase_by_fmod[80]


def test_a_doubted_set_writes_nothing(caps, tmp_path):
    # two of the four boards only: too few distances for a table: refused, nothing written
    with pytest.raises(CalibrationError, match="distinct target distance"):
        calibrate_phase_per_frequency(caps[:2], Calibration(light_offset_m=list(B)))
    paths = [str(save_capture(tmp_path / f"flat{i}.npz", c)) for i, c in enumerate(caps[:2])]
    out = tmp_path / "cal.yaml"
    assert cli.main(["calibrate", "phase", *paths, "--per-frequency", "--out", str(out)]) == 2
    assert not out.exists()


def test_phase_by_fmod_is_checked():
    with pytest.raises(ConfigError, match="whole number of MHz"):
        from_dict(Calibration, {"phase_by_fmod": {"eighty": {}}})
    with pytest.raises(ConfigError, match="4..100"):
        from_dict(Calibration, {"phase_by_fmod": {120: {"phase_offset_rad": 0.0,
                                                         "wiggle_path_m": [],
                                                         "wiggle_error_m": []}}})
    with pytest.raises(ConfigError, match="needs exactly"):
        from_dict(Calibration, {"phase_by_fmod": {80: {"phase_offset_rad": 0.1}}})
    with pytest.raises(ConfigError, match="same length"):
        from_dict(Calibration, {"phase_by_fmod": {80: {"phase_offset_rad": 0.1,
                                                        "wiggle_path_m": [1.0],
                                                        "wiggle_error_m": []}}})
    assert load_calibration().phase_by_fmod == {}
