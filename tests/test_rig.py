"""The device rig without ROS: both emulators through the real transports (pty, pyusb),
the capture schedules, recovery from unplugs, and errors that name their device."""
import math
import threading
import time

import numpy as np
import pytest

from politof_node.config import ConfigError
from politof_node.devices.emulators.simworld import reset_worlds
from politof_node.devices.errors import DeviceDisconnected, LimitError
from politof_node.devices.mlx75027 import SensorConfig
from politof_node.devices.registry import open_sensor, open_stage
from politof_node.devices.rig import Acquisition, Devices, RigConfig
from politof_node.devices.sequencer import angle_difference_deg

WAIT_S = 60.0       # generous: the machine is shared; no assertion is about time


def rig_config(name, **kw):
    kw.setdefault("settle_s", 0.0)
    kw.setdefault("fmod_hz", 80e6)          # the schedules below: one frequency per shot
    return RigConfig(stage_url=f"sim://stage?world={name}&time_scale=60",
                     sensor_url=f"sim://sensor?world={name}&scene=2&fog=thick&width=160"
                                f"&height=120&time_scale=4",
                     binning=4, reconnect_interval_s=0.2, **kw)


class Recorder:
    """The emit and log callbacks of an Acquisition, with a wait for the n-th shot."""

    def __init__(self):
        self.shots = []
        self.logs = []
        self._cond = threading.Condition()

    def emit(self, shot):
        with self._cond:
            self.shots.append(shot)
            self._cond.notify_all()

    def log(self, text):
        self.logs.append(text)

    def wait(self, n, timeout=WAIT_S):
        with self._cond:
            assert self._cond.wait_for(lambda: len(self.shots) >= n, timeout), \
                f"{len(self.shots)} of {n} shots; log: {self.logs[-5:]}"
            return list(self.shots)


@pytest.fixture
def running():
    """start(cfg) -> (devices, acquisition, recorder); everything stopped and closed after."""
    reset_worlds()
    started = []

    def start(cfg):
        dev = Devices(cfg)
        rec = Recorder()
        acq = Acquisition(cfg, dev, rec.emit, rec.log).start()
        started.append((dev, acq))
        return dev, acq, rec

    yield start
    for dev, acq in started:
        acq.stop()
        with dev.lock:
            dev.close()


def test_rig_config_checks_limits():
    with pytest.raises(ConfigError, match="mode"):
        RigConfig(mode="burst")
    with pytest.raises(LimitError, match="max_angle_deg"):
        RigConfig(angles_deg=[90.0, 400.0])
    with pytest.raises(ConfigError, match="cross, parallel"):
        RigConfig(mode="pair", angles_deg=[90.0, 0.0, 45.0])
    with pytest.raises(LimitError):
        RigConfig(fmod_hz=120e6).sensor_config()
    assert math.isclose(RigConfig().sensor_config().fmod_hz, 80e6)


def test_pair_mode_alternates_and_the_parallel_frame_sees_the_backscatter(running):
    dev, acq, rec = running(rig_config("rig-pair", mode="pair"))
    shots = rec.wait(4)[:4]
    assert [s.angle_commanded_deg for s in shots] == [90.0, 0.0, 90.0, 0.0]
    for s in shots:
        assert abs(angle_difference_deg(s.angle_measured_deg, s.angle_commanded_deg)) <= 0.2
        assert s.raw.phases.shape == (4, 120, 160)
        assert s.ambient_sum.shape == (120, 160) and s.ambient_sum.dtype == np.uint16
        assert s.ambient_count == 4
    # polarized backscatter passes the parallel polarizer only: more light at 0 deg in fog
    assert shots[1].raw.taps().mean() > 1.2 * shots[0].raw.taps().mean()
    assert dev.errors.total == 0 and dev.stage_error == "" and dev.sensor_error == ""


def test_continuous_mode_streams_cross_frames_between_parallel_visits(running):
    dev, acq, rec = running(rig_config("rig-cont", mode="continuous", parallel_every_s=600.0))
    shots = rec.wait(6)[:6]
    # a cross frame with a fresh ambient, the parallel visit (a state is needed), back to
    # cross with a fresh ambient, then streamed cross frames reusing that ambient
    assert [s.angle_commanded_deg for s in shots] == [90.0, 0.0, 90.0, 90.0, 90.0, 90.0]
    assert shots[2].ambient_time != shots[1].ambient_time
    assert all(s.ambient_time == shots[2].ambient_time for s in shots[3:])
    assert all(s.raw.ambient_phases is None for s in shots[3:])       # no ambient taken
    seq = [s.raw.sequence for s in shots[2:]]
    assert seq == sorted(seq) and len(set(seq)) == len(seq)


def test_a_sensor_unplug_is_named_reported_and_recovered(running):
    cfg = rig_config("rig-unplug", mode="pair")
    dev, acq, rec = running(cfg)
    rec.wait(2)
    emu = dev.sensor.emulator
    emu.unplug()
    deadline = time.monotonic() + WAIT_S
    while not dev.sensor_error and time.monotonic() < deadline:
        time.sleep(0.05)
    assert f"sensor {cfg.sensor_url}: " in dev.sensor_error
    assert dev.errors.snapshot().get("sensor DeviceDisconnected", 0) >= 1
    assert not dev.ok and dev.stage_error == ""          # the stage is not blamed
    n = len(rec.shots)
    emu.replug()
    rec.wait(n + 2)
    assert dev.sensor_error == "" and dev.sensor_reopens >= 1


def test_a_stage_fault_is_attributed_to_the_stage_and_the_schedule_goes_on(running):
    cfg = rig_config("rig-fault", mode="pair")
    dev, acq, rec = running(cfg)
    rec.wait(1)
    with dev.lock:
        dev.stage.emulator.trigger_motion_error(on_next_move=True)
    n = len(rec.shots)
    rec.wait(n + 3)
    counts = dev.errors.snapshot()
    assert counts.get("stage DeviceFault", 0) == 1 and dev.errors.total == 1
    assert any(e.split(" ", 1)[1].startswith("DeviceFault: stage " + cfg.stage_url)
               for e in dev.events)
    assert dev.sensor_error == "" and dev.stage_error == ""


def test_device_errors_name_the_device_and_its_url():
    reset_worlds()
    stage_url = "sim://stage?world=rig-names&time_scale=60&homed=1"
    sensor_url = "sim://sensor?world=rig-names&width=160&height=120&noise=0"
    with open_stage(stage_url) as st, \
            open_sensor(sensor_url, SensorConfig(binning=4), auto_reconnect=False) as cam:
        cam.emulator.unplug()
        with pytest.raises(DeviceDisconnected) as e:
            cam.capture()
        assert (e.value.device, e.value.url) == ("sensor", sensor_url)
        assert str(e.value).startswith(f"sensor {sensor_url}: ")
        frames = cam.frame_sets()
        with pytest.raises(DeviceDisconnected) as e:      # a generator's errors, too
            next(frames)
        assert e.value.device == "sensor"
        st.emulator.unplug()
        with pytest.raises(DeviceDisconnected) as e:
            st.move_to(30.0)
        assert (e.value.device, e.value.url) == ("stage", stage_url)


def test_a_frequency_set_is_captured_in_turn_at_each_polarizer_state(running):
    # pair mode with the default 80/60/50 MHz set: every angle gets the whole set, in order,
    # each capture rendered by the emulated sensor at its own frequency
    dev, acq, rec = running(rig_config("rig-freq", mode="pair", fmod_hz=0.0))
    shots = rec.wait(6)[:6]
    assert [s.angle_commanded_deg for s in shots] == [90.0] * 3 + [0.0] * 3
    assert [s.raw.fmod_hz for s in shots] == [80e6, 60e6, 50e6] * 2
    assert [(s.frequency_index, s.frequency_count) for s in shots] == \
        [(0, 3), (1, 3), (2, 3)] * 2
    # the emulated world's own phasors at each frequency: the measured phase of the cross
    # frames follows the frequency (a target at ~0.7 m has 0.9 rad more phase at 80 than at
    # 50 MHz), so each capture really holds its frequency's light
    from politof_node.devices.emulators.simworld import get_world
    w = get_world("rig-freq").world
    for s in shots[:3]:
        z = w.expected_phasors(s.raw.fmod_hz).at_angle(90.0)[1]
        want = np.angle(z)
        t = s.raw.taps().astype(np.float64)
        got = np.angle((t[0] - t[2]) + 1j * (t[1] - t[3]))
        err = np.angle(np.exp(1j * (got - want)))
        assert np.median(np.abs(err)) < 0.05, s.raw.fmod_hz
    assert dev.errors.total == 0


def test_continuous_mode_streams_the_frequency_set_frame_set_by_frame_set(running):
    dev, acq, rec = running(rig_config("rig-freq-cont", mode="continuous", fmod_hz=0.0,
                                       frequencies_hz=[80e6, 50e6], parallel_every_s=600.0))
    shots = rec.wait(10)[:10]
    # cross set, parallel set, cross set with fresh ambients, then streamed cross frame sets
    assert [s.angle_commanded_deg for s in shots[:6]] == [90.0, 90.0, 0.0, 0.0, 90.0, 90.0]
    assert [s.raw.fmod_hz for s in shots] == [80e6, 50e6] * 5
    assert [s.frequency_index for s in shots] == [0, 1] * 5
    assert all(s.raw.ambient_phases is None for s in shots[6:])       # streamed
    seq = [s.raw.sequence for s in shots[4:]]
    assert seq == sorted(seq) and len(set(seq)) == len(seq)


def test_a_frequency_set_is_checked():
    with pytest.raises(ConfigError, match="frequencies_hz"):
        RigConfig(frequencies_hz=[80e6, 80e6])
    with pytest.raises(ConfigError, match="frequencies_hz"):
        RigConfig(frequencies_hz=[80e6, 60e6, 50e6, 40e6, 30e6])
    with pytest.raises(ConfigError, match="whole number of MHz"):
        RigConfig(frequencies_hz=[80e6, 60.5e6])
    assert RigConfig().frequency_set == [80e6, 60e6, 50e6]
    assert RigConfig(fmod_hz=40e6).frequency_set == [40e6]


def test_a_frequency_change_while_streaming_warms_the_emulated_world_first():
    # the driver retunes between the captures of a set under PARAM_HOLD; the emulator builds
    # the world's light at the new frequency on the hold's release, not in the first frame
    # set at it (which would then time out on a loaded machine)
    from politof_node.devices.emulators.simworld import get_world
    reset_worlds()
    url = "sim://sensor?world=rig-warm&scene=corridor&fog=clear&width=80&height=60&noise=0"
    with open_sensor(url, SensorConfig(binning=8), auto_reconnect=False) as cam:
        cam.capture()
        assert cam.streaming
        w = get_world("rig-warm").world
        assert 60e6 not in w._phasors
        cam.configure(SensorConfig(binning=8, fmod_hz=60e6))
        assert 60e6 in w._phasors
        assert cam.capture().fmod_hz == 60e6
