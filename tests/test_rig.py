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


def slow_config(name, **kw):
    """The stage at 5 x its real speed (50 deg/s): a move lasts many frames."""
    cfg = rig_config(name, **kw)
    cfg.stage_url = f"sim://stage?world={name}&time_scale=5"
    cfg.sensor_url = cfg.sensor_url.replace("time_scale=4", "time_scale=1")
    return cfg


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
    deadline = time.monotonic() + WAIT_S
    while sum(not s.moving for s in rec.shots) < 6 and time.monotonic() < deadline:
        rec.wait(len(rec.shots) + 1)
    # a cross frame with a fresh ambient, the parallel visit (a state is needed), back to
    # cross with a fresh ambient, then streamed cross frames reusing that ambient; the
    # frames streamed during the moves in between are marked moving
    shots = [s for s in rec.shots if not s.moving][:6]
    assert [s.angle_commanded_deg for s in shots] == [90.0, 0.0, 90.0, 90.0, 90.0, 90.0]
    assert shots[2].ambient_time != shots[1].ambient_time
    assert all(s.ambient_time == shots[2].ambient_time for s in shots[3:])
    assert all(s.raw.ambient_phases is None for s in shots[3:])       # no ambient taken
    seq = [s.raw.sequence for s in shots[2:]]
    assert seq == sorted(seq) and len(set(seq)) == len(seq)


def moving_legs(shots):
    """[(commanded, [measured angles of its moving shots], ended)] of the runs of
    consecutive shots with one commanded angle (a move and what follows it); ``ended``: a
    still shot came after the move."""
    legs = []
    for s in shots:
        if not legs or legs[-1][0] != s.angle_commanded_deg:
            legs.append((s.angle_commanded_deg, [], []))
        (legs[-1][1] if s.moving else legs[-1][2]).append(s.angle_measured_deg)
    return [(c, a, bool(still)) for c, a, still in legs]


def wait_legs(rec, n):
    """Wait until ``n`` legs have ended."""
    deadline = time.monotonic() + WAIT_S
    while sum(e for *_, e in moving_legs(rec.shots)) < n and time.monotonic() < deadline:
        rec.wait(len(rec.shots) + 1)
    return moving_legs(rec.shots)


def test_frames_during_a_move_get_the_interpolated_angle(running):
    """The stage turns at 10 deg/s x 5 (time_scale); the sensor streams meanwhile. Each
    moving frame's angle lies between the ends and follows the motion, and is close to the
    emulated mount's angle when the frame was read."""
    reset_worlds()
    cfg = slow_config("rig-move", mode="continuous", parallel_every_s=600.0)
    truth = []
    dev = Devices(cfg)
    rec = Recorder()

    def emit(shot):
        truth.append(dev.stage.emulator.physical_angle_deg())
        rec.emit(shot)

    acq = Acquisition(cfg, dev, emit, rec.log).start()
    try:
        legs = wait_legs(rec, 3)
    finally:
        acq.stop()
        with dev.lock:
            dev.close()
    # from the home position to cross, to parallel, back to cross
    assert [c for c, *_ in legs[:3]] == [90.0, 0.0, 90.0]
    for target, angles, _ in legs[:3]:
        a = np.asarray(angles)
        assert len(a) >= 5                                  # ~1.8 s of streaming per leg
        assert np.all((a >= -0.5) & (a <= 90.5))
        # the angle follows the motion; a frame past the newest report is extrapolated and
        # the next report may set the next one back a little (at 5 x the real speed)
        step = np.diff(a) * (1 if target == 90.0 else -1)
        assert np.all(step >= -1.0) and np.sum(step > 0) >= len(a) // 2
    moving = [(s.angle_measured_deg, tr) for s, tr in zip(rec.shots, truth) if s.moving]
    err = np.array([abs(angle_difference_deg(m, tr, 360.0)) for m, tr in moving])
    # the mount turns 50 deg/s: about 2.5 deg between a frame's exposure and its emission
    assert np.median(err) < 5.0, err


def test_sweep_mode_streams_between_its_ends_without_stopping(running):
    dev, acq, rec = running(slow_config("rig-sweep", mode="sweep",
                                        sweep_angles_deg=[60.0, 120.0]))
    legs = wait_legs(rec, 3)
    # after homing: to 120, then 60, 120, ... with one still frame (a fresh ambient) at
    # each end and every other frame taken while the stage turns
    assert [c for c, *_ in legs[:3]] == [120.0, 60.0, 120.0]
    for target, angles, _ in legs[1:3]:
        assert len(angles) >= 5 and all(59.5 <= a <= 120.5 for a in angles)
    still = [s for s in rec.shots if not s.moving]
    assert len(still) <= len(legs) + 1
    with pytest.raises(ConfigError, match="sweep_angles_deg"):
        RigConfig(mode="sweep", sweep_angles_deg=[90.0, 95.0])


def test_stage_unplug_in_continuous_mode_keeps_frames_flowing_and_rehomes(running):
    cfg = rig_config("rig-lost", mode="continuous", parallel_every_s=600.0)
    dev, acq, rec = running(cfg)
    deadline = time.monotonic() + WAIT_S
    while sum(not s.moving for s in rec.shots) < 4 and time.monotonic() < deadline:
        rec.wait(len(rec.shots) + 1)
    emu = dev.stage.emulator
    emu.unplug()
    while not dev.stage_error and time.monotonic() < deadline:
        time.sleep(0.02)
    assert dev.stage_error and math.isfinite(dev.stage_lost_since)
    n = len(rec.shots)
    rec.wait(n + 10)                                    # the sensor goes on
    lost = [s for s in rec.shots[n:] if math.isnan(s.angle_measured_deg) and not s.moving]
    assert len(lost) >= 5 and all(s.angle_commanded_deg == 90.0 for s in lost)
    emu.replug()                                        # a power cycle: homing lost
    while dev.stage_error and time.monotonic() < deadline:
        time.sleep(0.05)
    assert dev.stage_error == "" and not math.isfinite(dev.stage_lost_since)
    assert any("re-homed" in e for e in dev.events)
    m = len(rec.shots)
    while sum(not s.moving and math.isfinite(s.angle_measured_deg)
              for s in rec.shots[m:]) < 3 and time.monotonic() < deadline:
        rec.wait(len(rec.shots) + 1)
    back = [s for s in rec.shots[m:] if not s.moving and math.isfinite(s.angle_measured_deg)]
    assert abs(angle_difference_deg(back[-1].angle_measured_deg, 90.0)) <= 0.2
    assert dev.sensor_error == ""


def test_stage_unplug_during_a_move_predicts_the_angle_to_the_target(running):
    cfg = slow_config("rig-lost-moving", mode="continuous", parallel_every_s=600.0)
    dev, acq, rec = running(cfg)
    # the move from cross to parallel, half way
    got = None
    deadline = time.monotonic() + WAIT_S
    while got is None and time.monotonic() < deadline:
        rec.wait(len(rec.shots) + 1)
        s = rec.shots[-1]
        if s.moving and s.angle_commanded_deg == 0.0 and s.angle_measured_deg < 60.0:
            got = s
    assert got is not None
    dev.stage.emulator.unplug()
    n = len(rec.shots)
    while not (len(rec.shots) > n + 5 and not rec.shots[-1].moving) \
            and time.monotonic() < deadline:
        rec.wait(len(rec.shots) + 1)
    after = rec.shots[n:]
    moving = [s.angle_measured_deg for s in after if s.moving]
    still = [s for s in after if not s.moving]
    assert moving and all(0.0 <= a <= 60.0 for a in moving)
    assert np.all(np.diff(moving) <= 1.0)                 # on towards parallel
    assert still and all(s.angle_commanded_deg == 0.0 and math.isnan(s.angle_measured_deg)
                         for s in still)
    assert dev.stage_error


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
    wait_legs(rec, 3)
    shots = rec.wait(len(rec.shots) + 6)
    n = len(shots) - len(shots) % 2
    assert [s.raw.fmod_hz for s in shots[:n]] == [80e6, 50e6] * (n // 2)
    assert [s.frequency_index for s in shots[:n]] == [0, 1] * (n // 2)
    # one stream from the first frame on: the moves, the ambient sets at their ends and the
    # frames at rest come in the sensor's order, no set taken twice, none restarted
    seq = [s.raw.sequence for s in shots]
    assert seq == sorted(seq) and len(set(seq)) == len(seq)
    # each move to cross, parallel, cross ends at rest on a fresh ambient, the set kept whole
    rest = [s for s in shots if not s.moving]
    ends = [i for i, s in enumerate(shots) if s.raw.ambient_phases is not None]
    assert [shots[i].angle_commanded_deg for i in ends[:3]] == [90.0, 0.0, 90.0]
    for i in ends[:3]:
        assert not shots[i].moving and shots[i].ambient_time == pytest.approx(
            float(shots[i].raw.ambient_host_timestamps_s[0]))
        assert shots[i].frequency_index == 0           # and its frequency set at rest
        assert not shots[i + 1].moving and shots[i + 1].angle_measured_deg == \
            shots[i].angle_measured_deg
        assert shots[i - 1].moving                    # the frame before it: still settling
        # the ambient set is the one between them: one frame period without a lit frame
        assert shots[i].raw.ambient_sequence == shots[i].raw.sequence - 1
        assert shots[i].raw.sequence == shots[i - 1].raw.sequence + 2
    assert {s.angle_commanded_deg for s in rest} == {90.0, 0.0}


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
