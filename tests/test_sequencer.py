"""The capture sequencer and the capture command against both emulators (pty + pyusb)."""
import itertools

import numpy as np
import pytest

from politof_node.capture import load_capture
from politof_node.cli import main as politof
from politof_node.config import load_calibration, load_settings
from politof_node.devices.errors import DeviceError, LimitError
from politof_node.devices.mlx75027 import SensorConfig
from politof_node.devices.emulators.simworld import reset_worlds
from politof_node.devices.registry import open_sensor, open_stage
from politof_node.devices.sequencer import (CaptureSequencer, SequencerConfig,
                                            angle_difference_deg, to_capture_file)
from politof_node.evaluate import depth_metrics
from politof_node.methods import run_method
from politof_node.sim import simulate

SIZE = dict(width=160, height=120)


@pytest.fixture
def rig(request):
    reset_worlds()
    name = request.node.name.replace("[", "_").replace("]", "_")
    stage = open_stage(f"sim://stage?world={name}&time_scale=60")
    sensor = open_sensor(f"sim://sensor?world={name}&scene=2&fog=thick&width=160&height=120"
                         f"&time_scale=4", SensorConfig(binning=4))
    stage.home()
    yield stage, sensor
    sensor.close()
    stage.close()


def test_pair_mode_alternates_and_the_sensor_sees_the_polarizer(rig):
    stage, sensor = rig
    seq = CaptureSequencer(stage, sensor, SequencerConfig(mode="pair", settle_s=0.0))
    caps = list(itertools.islice(iter(seq), 4))
    assert [c.commanded_angle_deg for c in caps] == [90.0, 0.0, 90.0, 0.0]
    for c in caps:
        assert abs(angle_difference_deg(c.measured_angle_deg, c.commanded_angle_deg)) <= 0.1
        assert c.taps.shape == (4, 120, 160) and c.ambient.shape == (120, 160)
    # polarized backscatter passes the parallel polarizer only: more light at 0 deg in fog
    assert caps[1].taps.mean() > 1.2 * caps[0].taps.mean()
    assert caps[3].taps.mean() > 1.2 * caps[2].taps.mean()
    # every capture carries its settings
    s = caps[0].settings
    assert s["fmod_hz"] == 80e6 and len(s["tint_us"]) == 4 and s["temperature_c"] is not None


def test_continuous_mode_visits_parallel_on_schedule():
    t = [0.0]
    seq = CaptureSequencer(object(), None,
                           SequencerConfig(mode="continuous", parallel_every_s=1.0),
                           clock=lambda: t[0])
    got = []
    for a in seq.angles():
        got.append(a)
        t[0] += 0.25                     # each capture takes a quarter of a second
        if len(got) == 12:
            break
    # parallel first (a state is needed), then cross until a second has passed, and so on
    assert got[0] == 0.0 and got.count(0.0) == 3
    assert all(a == 90.0 for a in got[1:4])


def test_list_mode_fits_any_angles_and_processes(rig, tmp_path):
    stage, sensor = rig
    seq = CaptureSequencer(stage, sensor, SequencerConfig(mode="list", angles_deg=[10, 60, 110, 160],
                                                          settle_s=0.0))
    caps = list(seq)
    assert [round(c.commanded_angle_deg) for c in caps] == [10, 60, 110, 160]
    cap = to_capture_file(caps, np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]]),
                          [-0.04, 0, 0], depth_gt=sensor.ground_truth_depth())
    out = run_method("polarimetric", cap, load_calibration(), load_settings())
    assert out.state.valid
    m = depth_metrics(out.depth, cap.depth_gt)
    assert m.coverage > 0.9 and m.rmse_cm < 10


def test_no_stage_means_a_fixed_cross_polarizer():
    with pytest.raises(LimitError, match="rotation stage"):
        CaptureSequencer(None, None, SequencerConfig(mode="pair"))
    with pytest.raises(LimitError, match="two angles"):
        SequencerConfig(mode="pair", angles_deg=[90, 0, 45])


def test_a_stage_fault_mid_sequence_is_typed_and_leaves_the_stage_stopped(rig):
    stage, sensor = rig
    seq = CaptureSequencer(stage, sensor, SequencerConfig(mode="pair", settle_s=0.0))
    it = iter(seq)
    next(it)
    stage.emulator.trigger_motion_error(on_next_move=True)
    with pytest.raises(DeviceError):
        next(it)
    assert not stage.emulator.is_moving()


def test_capture_command_matches_the_simulator_on_the_same_scene(tmp_path, capsys):
    reset_worlds()
    out = tmp_path / "dev.npz"
    rc = politof(["capture", "--angles", "90,0", "--binning", "4", "--out", str(out),
                  "--stage", "sim://stage?world=cmd&time_scale=60",
                  "--sensor", "sim://sensor?world=cmd&scene=1&fog=medium&width=160&height=120"])
    assert rc == 0
    dev = load_capture(out)
    assert dev.taps.shape == (2, 4, 120, 160) and dev.depth_gt is not None
    sim = simulate(scene=1, fog="medium", **SIZE)
    cal, st = load_calibration(), load_settings()
    r_dev = depth_metrics(run_method("polarimetric", dev, cal, st).depth, dev.depth_gt).rmse_cm
    r_sim = depth_metrics(run_method("polarimetric", sim, cal, st).depth, sim.depth_gt).rmse_cm
    r_cross = depth_metrics(run_method("cross", dev, cal, st).depth, dev.depth_gt).rmse_cm
    assert abs(r_dev - r_sim) < 0.3 * r_sim          # same scene, another noise draw
    assert r_dev < 0.6 * r_cross
