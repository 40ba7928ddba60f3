"""The real K10CR1 driver against the emulator over a real pseudo-terminal.

Every wait is bounded: the driver's own timeouts, ``wait_until`` below, and a per-test
watchdog that dumps the stacks and ends the run instead of hanging.
"""
import faulthandler
import time
from types import SimpleNamespace
from urllib.parse import urlencode

import pytest

from politof_node.devices import apt
from politof_node.devices.errors import (DeviceDisconnected, DeviceFault,
                                         DeviceNotFound, DeviceTimeout, LimitError)
from politof_node.devices.apt import move_duration_s
from politof_node.devices.emulators.simworld import get_world
from politof_node.devices.emulators.stage_emulator import K10CR1Emulator, plan_move
from politof_node.devices.registry import open_stage
from politof_node.devices.stage import (K10CR1, StageConfig, StageFault, StageNotHomed,
                                        StageStatus, find_port, normalize_deg,
                                        plan_counter_target)
from politof_node.devices.urls import parse_url, query_bool, query_float, query_int

TS = 50.0  # emulated seconds per real second: a 90 deg move takes 0.2 s


@pytest.fixture(autouse=True)
def watchdog():
    faulthandler.dump_traceback_later(45, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture
def stages():
    opened = []

    def make(cfg=None, **params):
        params.setdefault("time_scale", TS)
        params.setdefault("power_on_angle", 20.0)
        kw = {k: params.pop(k) for k in list(params) if k in StageConfig.__dataclass_fields__
              and k != "time_scale"}
        st = open_stage("sim://stage?" + urlencode(params), config=cfg, **kw)
        opened.append(st)
        return st

    yield make
    for st in opened:
        st.close()


def wait_until(pred, timeout=5.0, step=0.01):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


def ids_received(emu):
    return [i for _, i in emu.rx_log]


# ---------------------------------------------------------------------------------------------
# Pure helpers: URL parsing, angle planning, motion profiles, config limits
# ---------------------------------------------------------------------------------------------
def test_parse_url():
    assert parse_url("sim://stage?world=default&time_scale=20") == \
        ("sim", "stage", {"world": "default", "time_scale": "20"})
    assert parse_url("serial:///dev/ttyUSB0") == ("serial", "/dev/ttyUSB0", {})
    assert parse_url("serial://55000123") == ("serial", "55000123", {})
    scheme, loc, q = parse_url("SERIAL://COM3?velocity_deg_s=5&x=1&x=2&flag")
    assert (scheme, loc) == ("serial", "COM3")
    assert q["x"] == "2" and query_bool(q, "flag") is True
    assert query_float(q, "velocity_deg_s") == 5.0 and query_int(q, "nope", 7) == 7
    with pytest.raises(ValueError):
        parse_url("/dev/ttyUSB0")
    with pytest.raises(ValueError):
        query_int({"a": "x"}, "a")


def test_normalize_and_plan_counter_target():
    assert normalize_deg(-1e-15) == 0.0 and normalize_deg(360.0) == 0.0
    assert normalize_deg(-90) == 270.0
    # shortest way, any input angle
    assert plan_counter_target(0.0, 90.0) == pytest.approx(90.0)
    assert plan_counter_target(0.0, 270.0) == pytest.approx(-90.0)
    assert plan_counter_target(350.0, 10.0) == pytest.approx(370.0)
    assert plan_counter_target(10.0, 370.0) == pytest.approx(10.0)
    assert plan_counter_target(0.0, 180.0) == pytest.approx(180.0)  # tie: positive
    # configured direction, in the stage frame
    assert plan_counter_target(0.0, 270.0, direction="increasing") == pytest.approx(270.0)
    assert plan_counter_target(0.0, 90.0, direction="decreasing") == pytest.approx(-270.0)
    assert plan_counter_target(0.0, 90.0, angle_sign=-1) == pytest.approx(-90.0)
    assert plan_counter_target(0.0, 90.0, direction="increasing", angle_sign=-1) == pytest.approx(-90.0)
    # the counter stays bounded however many moves go one way
    c = 0.0
    for k in range(200):
        c = plan_counter_target(c, 120.0 * (k + 1), direction="increasing", max_counter_deg=720.0)
        assert abs(c) <= 720.0
        assert normalize_deg(c) == pytest.approx(normalize_deg(120.0 * (k + 1)), abs=1e-6)
    # a counter left far out by someone else is brought back
    assert abs(plan_counter_target(10000.0, 45.0, max_counter_deg=720.0)) <= 720.0
    with pytest.raises(LimitError):
        plan_counter_target(0.0, float("nan"))


def test_trapezoid_profile():
    prof = plan_move(0.0, 0.0, 0.0, 90.0, vmax=10.0, acc=10.0)
    assert prof.t_end == pytest.approx(move_duration_s(90.0, 10.0, 10.0)) == pytest.approx(10.0)
    assert prof.state(prof.t_end)[0] == 90.0
    assert prof.state(5.0)[1] == pytest.approx(10.0)       # cruising at the limit
    assert prof.state(0.5)[0] == pytest.approx(1.25)       # a t^2 / 2
    tri = plan_move(0.0, 0.0, 0.0, 4.0, vmax=10.0, acc=10.0)  # never reaches 10 deg/s
    assert tri.t_end == pytest.approx(2 * (4.0 / 10.0) ** 0.5)
    # re-plan mid-move towards a point behind: brakes, reverses, arrives at rest
    x, v = prof.state(5.0)
    back = plan_move(5.0, x, v, 0.0, vmax=10.0, acc=10.0)
    assert back.state(back.t_end) == (0.0, 0.0)
    speeds = [abs(back.state(5.0 + 0.01 * k)[1]) for k in range(int((back.t_end - 5) * 100))]
    assert max(speeds) <= 10.0 + 1e-9


def test_config_limits():
    with pytest.raises(LimitError):
        StageConfig(velocity_deg_s=11.0)
    with pytest.raises(LimitError):
        StageConfig(acceleration_deg_s2=0.0)
    with pytest.raises(LimitError):
        StageConfig(home_timeout_s=60.0)
    with pytest.raises(LimitError):
        StageConfig(keepalive_interval_s=1.5)
    with pytest.raises(LimitError):
        StageConfig(max_counter_deg=20000.0)
    cfg = StageConfig()
    assert cfg.home_timeout_s >= 120.0
    drv = K10CR1.__new__(K10CR1)
    drv.cfg = cfg
    # 90 deg at 10 deg/s: 10 s of motion, the timeout covers it with margin
    assert drv.move_timeout_s(90.0) >= 10.0 + 2.0
    assert drv.home_timeout_s() >= 120.0


def test_find_port_by_usb_serial():
    ports = [SimpleNamespace(device="/dev/ttyUSB0", serial_number="83000001",
                             hwid="USB VID:PID=0403:FAF0 SER=83000001"),
             SimpleNamespace(device="/dev/ttyUSB1", serial_number=None,
                             hwid="USB VID:PID=0403:FAF0 SER=55000123 LOCATION=1-2")]
    assert find_port("55000123", ports) == "/dev/ttyUSB1"
    assert find_port(83000001, ports) == "/dev/ttyUSB0"
    with pytest.raises(DeviceNotFound, match="seen"):
        find_port("55999999", ports)


def test_open_stage_rejects_bad_urls():
    with pytest.raises(DeviceNotFound):
        open_stage("usb://stage")
    with pytest.raises(ValueError):
        open_stage("sim://stage?no_such_setting=1")
    with pytest.raises(DeviceNotFound):
        open_stage("serial:///dev/no-such-k10cr1")
    with pytest.raises(LimitError):
        open_stage("sim://stage?velocity_deg_s=25")


# ---------------------------------------------------------------------------------------------
# Open, info, parameters
# ---------------------------------------------------------------------------------------------
def test_open_and_info(stages):
    st = stages(serial=55001234)
    emu = st.emulator
    assert st.info == (55001234, "K10CR1", "3.0.10")
    serial_no, model, fw = st.info
    assert model == "K10CR1"
    ids = ids_received(emu)
    # the open sequence: updates off first, then info, enable, parameters, updates on
    assert ids[0] == apt.HW_STOP_UPDATEMSGS
    order = [apt.HW_REQ_INFO, apt.MOD_SET_CHANENABLESTATE, apt.MOT_SET_VELPARAMS,
             apt.MOT_SET_HOMEPARAMS, apt.HW_START_UPDATEMSGS]
    assert [i for i in ids if i in order][:len(order)] == order
    assert emu.velocity_params_deg() == pytest.approx((10.0, 10.0), abs=1e-6)
    assert emu.home_params()[2] == pytest.approx(5.0, abs=1e-6)
    assert emu.updates_on
    s = st.status()
    assert isinstance(s, StageStatus) and s.enabled and not s.homed and not s.moving


def test_open_flushes_stale_bytes():
    with K10CR1Emulator(time_scale=TS, power_on_angle_deg=5.0, status_period_s=0.002) as emu:
        # a previous session's leftovers: noise waiting in the port, and status updates
        # still running fast
        emu.inject_garbage(apt.get_status_update(999, 0x10) * 5 + b"\x13\x37" * 20)
        emu.set_updates(True)
        assert wait_until(lambda: emu.tx_counts[apt.MOT_GET_STATUSUPDATE] > 20, 2.0)
        with K10CR1(emu.port, config=StageConfig(time_scale=TS, status_updates=False)) as st:
            assert st.info.serial == emu.serial_number
            assert st.protocol_errors == 0           # the noise was purged, not parsed
            assert not emu.updates_on                # HW_STOP_UPDATEMSGS went first
            with st._cond:
                received = [type(m) for _, m in st._log]
            # nothing sent before the stop reached the session: the first message is the
            # reply to HW_REQ_INFO
            assert received[0] is apt.HwInfo
            assert st.status().counts == 0


def test_open_by_serial_number_uses_list_ports(monkeypatch):
    with K10CR1Emulator(serial_number=55000777, time_scale=TS) as emu:
        fake = [SimpleNamespace(device=emu.port, serial_number="55000777",
                                hwid="USB VID:PID=0403:FAF0 SER=55000777")]
        monkeypatch.setattr("serial.tools.list_ports.comports", lambda: fake)
        with open_stage("serial://55000777", time_scale=TS) as st:
            assert st.info.serial == 55000777
        with pytest.raises(DeviceNotFound):
            open_stage("serial://55000778")


def test_world_sees_the_emulated_angle(stages):
    st = stages(world="stage-test-world", homed=1)
    w = get_world("stage-test-world")
    st.move_to(30.0)
    assert w.stage_angle_deg() == pytest.approx(30.0, abs=0.1)
    st.move_to(300.0)
    assert w.stage_angle_deg() == pytest.approx(300.0, abs=0.1)


# ---------------------------------------------------------------------------------------------
# Homing
# ---------------------------------------------------------------------------------------------
def test_home_with_homed_message(stages):
    st = stages(power_on_angle=40.0)
    s = st.home()
    emu = st.emulator
    assert st.last_completion == "message"
    assert s.homed and not s.moving and abs(s.counter_deg) <= 0.1
    assert emu.homed and emu.physical_angle_deg() == pytest.approx(0.0, abs=1e-6)
    ids = ids_received(emu)
    home_at = ids.index(apt.MOT_MOVE_HOME)
    # home and velocity parameters written again right before homing (they may be lost)
    assert apt.MOT_SET_HOMEPARAMS in ids[home_at - 6:home_at]
    assert apt.MOT_SET_VELPARAMS in ids[home_at - 6:home_at]
    assert emu.ignored["home_too_soon_after_enable"] == 0


def test_home_without_homed_message(stages):
    st = stages(homed_message_probability=0.0, power_on_angle=60.0)
    s = st.home()
    assert st.emulator.suppressed["homed_dropped"] == 1
    assert st.emulator.tx_counts[apt.MOT_MOVE_HOMED] == 0
    assert st.last_completion == "status"
    assert s.homed and abs(s.counter_deg) <= 0.1
    assert st.emulator.physical_angle_deg() == pytest.approx(0.0, abs=1e-6)


def test_home_right_after_enable_is_ignored_by_the_device():
    # real timing: the controller ignores MOVE_HOME within 1 s of enabling a disabled
    # channel; a driver that does not wait gets a typed error (not a hang), one that waits
    # homes.
    with K10CR1Emulator(time_scale=1.0, power_on_angle_deg=0.2, enabled=False) as emu:
        with K10CR1(emu.port, config=StageConfig(enable_settle_s=0.0)) as st:
            t0 = time.monotonic()
            with pytest.raises(DeviceFault, match="not carried out"):
                st.home()
            assert time.monotonic() - t0 < 5.0
            assert emu.ignored["home_too_soon_after_enable"] == 1
        with K10CR1(emu.port) as st:
            st.home()
            assert emu.homed


def test_home_right_after_a_redundant_enable_is_carried_out():
    # the channel is enabled at power-on: the driver's enable is no transition, so a
    # MOVE_HOME straight after it homes (real timing)
    with K10CR1Emulator(time_scale=1.0, power_on_angle_deg=0.2) as emu:
        with K10CR1(emu.port, config=StageConfig(enable_settle_s=0.0)) as st:
            st.home()
            assert emu.homed
            assert emu.ignored["home_too_soon_after_enable"] == 0


def test_home_params_lost_would_never_finish():
    # what writing the home parameters protects against: velocity 0 after a power cycle
    with K10CR1Emulator(time_scale=TS, power_on_angle_deg=30.0) as emu:
        with K10CR1(emu.port, config=StageConfig(time_scale=TS, move_margin_s=0.3)) as st:
            emu.unplug()
            emu.replug()  # power cycle: home velocity reads 0 again
            st.reconnect()
            assert emu.home_params()[2] == pytest.approx(5.0)  # re-applied by reconnect
            st.home()
            assert emu.homed


# ---------------------------------------------------------------------------------------------
# Moves
# ---------------------------------------------------------------------------------------------
def test_moves_0_90_45_and_back(stages):
    st = stages()
    st.home()
    emu = st.emulator
    for target in (0.0, 90.0, 45.0, 0.0):
        got = st.move_to(target)
        assert abs(got - target) <= 0.1 or abs(got - target - 360) <= 0.1
        assert abs(((emu.physical_angle_deg() - target + 180) % 360) - 180) <= 0.1
        assert abs(((st.status().position_deg - target + 180) % 360) - 180) <= 0.1
    assert emu.tx_counts[apt.MOT_MOVE_COMPLETED] >= 3
    assert not emu.is_moving()


def test_move_completed_off_target_is_not_accepted(stages):
    st = stages(homed=1)
    emu = st.emulator
    st.move_to(180.0, wait=False)
    assert wait_until(lambda: emu.position_deg() > 10.0, 3.0)
    # a MOVE_COMPLETED (and an idle status) far from the target, e.g. a stale one
    fake = apt.deg_to_counts(emu.position_deg())
    emu.inject_garbage(apt.move_completed(fake, apt.STATUS_ENABLED | apt.STATUS_HOMED)
                       + apt.get_status_update(fake, apt.STATUS_ENABLED | apt.STATUS_HOMED))
    assert st.wait_move() == pytest.approx(180.0, abs=0.1)
    assert emu.physical_angle_deg() == pytest.approx(180.0, abs=0.1)
    assert not emu.is_moving()


def test_angles_are_normalised_and_counter_bounded(stages):
    st = stages(homed=1, direction="increasing", max_counter_deg=720.0)
    emu = st.emulator
    assert st.move_to(370.0) == pytest.approx(10.0, abs=0.1)
    assert st.move_to(-90.0) == pytest.approx(270.0, abs=0.1)
    for k in range(8):
        target = (k * 135.0) % 360
        got = st.move_to(target)
        assert abs(((got - target + 180) % 360) - 180) <= 0.1
        assert abs(emu.position_deg()) <= 720.0 + 0.1
        assert 0.0 <= got < 360.0


def test_counter_does_not_wrap(stages):
    st = stages(homed=1)
    emu = st.emulator
    for target in (120.0, 240.0, 350.0):   # each the short way, upwards
        st.move_to(target)
    assert st.move_to(10.0) == pytest.approx(10.0, abs=0.1)   # the short way, through 360
    assert emu.position_deg() == pytest.approx(370.0, abs=0.1)
    assert st.status().counter_deg == pytest.approx(370.0, abs=0.1)
    assert emu.physical_angle_deg() == pytest.approx(10.0, abs=0.1)


def test_angle_sign_and_direction_bits(stages):
    st = stages(homed=1, angle_sign=-1, cw_bit=apt.STATUS_MOVING_REV,
                ccw_bit=apt.STATUS_MOVING_FWD)
    emu = st.emulator
    st.move_to(90.0, wait=False)
    assert wait_until(lambda: st.status().moving, 2.0)
    s = st.status()
    # stage angle +90 is counter -90: the device moves "reverse", configured to mean CW
    assert s.direction == "cw"
    st.wait_move()
    assert emu.position_deg() == pytest.approx(-90.0, abs=0.1)
    assert st.status().position_deg == pytest.approx(90.0, abs=0.1)


def test_both_direction_bits_quirk(stages):
    st = stages(homed=1, moving_bits="both")
    st.move_to(60.0, wait=False)
    assert wait_until(lambda: st.status().moving, 2.0)
    assert st.status().direction == "both"
    assert st.wait_move() == pytest.approx(60.0, abs=0.1)


def test_move_before_homing_is_refused(stages):
    st = stages(power_on_angle=100.0)
    with pytest.raises(StageNotHomed):
        st.move_to(90.0)
    assert st.emulator.rx_counts[apt.MOT_MOVE_ABSOLUTE] == 0
    assert not st.emulator.is_moving()


def test_move_before_homing_when_allowed_is_relative_to_power_on(stages):
    st = stages(power_on_angle=100.0, require_homed=False)
    got = st.move_to(90.0)
    assert got == pytest.approx(90.0, abs=0.1)  # the counter says 90 ...
    assert st.emulator.physical_angle_deg() == pytest.approx(190.0, abs=0.1)  # ... the mount is at 190
    st.home()
    st.move_to(90.0)
    assert st.emulator.physical_angle_deg() == pytest.approx(90.0, abs=0.1)


def test_stop_during_a_move(stages):
    st = stages(homed=1)
    emu = st.emulator
    st.move_to(180.0, wait=False)
    assert wait_until(lambda: emu.position_deg() > 20.0, 3.0)
    s = st.stop()
    assert not s.moving
    assert not emu.is_moving()
    assert 20.0 < emu.position_deg() < 180.0
    assert emu.rx_counts[apt.MOT_MOVE_STOP] == 1


# ---------------------------------------------------------------------------------------------
# The keepalive quirk
# ---------------------------------------------------------------------------------------------
def test_without_keepalive_move_completed_stops(stages):
    st = stages(homed=1, keepalive=False, status_period=0.01)
    emu = st.emulator
    assert wait_until(lambda: emu.suppressed[apt.MOT_GET_STATUSUPDATE] > 0, 3.0)
    for target in (30.0, 60.0, 90.0):
        assert st.move_to(target) == pytest.approx(target, abs=0.1)
    assert emu.rx_counts[apt.MOT_ACK_DCSTATUSUPDATE] == 0
    assert emu.suppressed[apt.MOT_MOVE_COMPLETED] == 3      # the device went quiet ...
    assert st.completions["message"] == 0
    assert st.completions["status"] == 3                    # ... polling still saw the ends


def test_without_keepalive_and_replies_blocked_a_timeout_not_a_hang(stages):
    st = stages(homed=1, keepalive=False, status_period=0.01, move_margin_s=0.5,
                stop_timeout_s=0.5, reply_timeout_s=0.3)
    emu = st.emulator
    assert wait_until(lambda: emu.suppressed[apt.MOT_GET_STATUSUPDATE] > 0, 3.0)
    # a controller that has gone fully quiet: what a driver waiting only for
    # MOVE_COMPLETED would wait on forever
    st.move_to(45.0, wait=False)
    emu.keepalive_blocks_replies = True
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="MOVE_STOP sent"):
        st.wait_move()
    assert time.monotonic() - t0 < st.move_timeout_s(45.0) + 2.0
    assert emu.rx_counts[apt.MOT_MOVE_STOP] >= 1
    assert not emu.is_moving()


def test_with_keepalive_a_long_sequence_completes_by_message(stages):
    # 50 Hz status (5x the device's) and the driver's keepalive every 0.5 s: at most 25
    # status-type messages between two keepalives, below the limit of 50
    st = stages(homed=1, status_period=0.02)
    emu = st.emulator
    targets = [(k * 47.0) % 360 for k in range(1, 21)]
    for target in targets:
        got = st.move_to(target)
        assert abs(((got - target + 180) % 360) - 180) <= 0.1
    assert st.completions["message"] == len(targets)
    assert sum(v for k, v in emu.suppressed.items() if isinstance(k, int)) == 0
    acks = [t for t, i in emu.rx_log if i == apt.MOT_ACK_DCSTATUSUPDATE]
    assert len(acks) >= 3
    assert max(b - a for a, b in zip(acks, acks[1:])) < 1.0   # at least once a second


# ---------------------------------------------------------------------------------------------
# Faults
# ---------------------------------------------------------------------------------------------
def test_garbage_in_the_stream_is_survived(stages):
    st = stages(homed=1, garbage_probability=0.3, seed=3)
    emu = st.emulator
    for target in (90.0, 10.0, 200.0, 45.0):
        st.move_to(target, wait=False)
        emu.inject_garbage(n=50)
        got = st.wait_move()
        assert abs(((got - target + 180) % 360) - 180) <= 0.1
    assert st.protocol_errors > 0
    assert emu.garbage_bytes_sent > 200
    assert st.status().homed
    assert not emu.is_moving()


def test_motion_error_is_a_device_fault(stages):
    st = stages(homed=1)
    emu = st.emulator
    emu.trigger_motion_error(on_next_move=True)
    t0 = time.monotonic()
    with pytest.raises(DeviceFault, match="motion error"):
        st.move_to(120.0)
    assert time.monotonic() - t0 < 3.0
    assert not emu.is_moving()
    assert st.status().motion_error
    assert st.move_to(120.0) == pytest.approx(120.0, abs=0.1)  # the next move clears it
    assert not st.status().motion_error


def test_stall_times_out_after_move_stop(stages):
    st = stages(homed=1, move_margin_s=0.5)
    emu = st.emulator
    emu.stall()
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="MOVE_STOP sent"):
        st.move_to(90.0)
    elapsed = time.monotonic() - t0
    assert elapsed >= st.move_timeout_s(90.0) - 0.05
    assert elapsed < st.move_timeout_s(90.0) + 3.0
    assert emu.rx_counts[apt.MOT_MOVE_STOP] >= 1
    assert not emu.is_moving()
    assert st.move_to(90.0) == pytest.approx(90.0, abs=0.1)


def test_rich_response_is_a_fault_with_code_and_text(stages):
    st = stages(homed=1)
    emu = st.emulator
    st.move_to(200.0, wait=False)
    assert wait_until(emu.is_moving, 2.0)
    emu.send_error(code=0x2B, notes="Motor over temperature")
    with pytest.raises(StageFault) as err:
        st.wait_move()
    assert err.value.code == 0x2B and err.value.text == "Motor over temperature"
    assert isinstance(err.value, DeviceFault)
    assert wait_until(lambda: not emu.is_moving(), 3.0)   # the driver stopped the stage
    assert emu.rx_counts[apt.MOT_MOVE_STOP] >= 1


def test_error_while_idle_surfaces_at_the_next_operation(stages):
    st = stages(homed=1)
    st.emulator.send_error(code=7, rich=False)
    time.sleep(0.2)
    with pytest.raises(StageFault) as err:
        st.move_to(10.0)
    assert err.value.code == 7
    assert st.move_to(10.0) == pytest.approx(10.0, abs=0.1)   # raised once only


def test_frozen_device_times_out(stages):
    st = stages(homed=1, reply_timeout_s=0.3)
    st.emulator.freeze()
    # a periodic update written just before the freeze may still be on its way; once the
    # driver has read every message the emulator sent, nothing more can arrive
    sent = sum(st.emulator.tx_counts.values())
    assert wait_until(lambda: st._seq >= sent, 2.0), (st._seq, sent)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout):
        st.status()
    assert time.monotonic() - t0 < 2.0
    st.emulator.freeze(False)
    assert st.status().homed
    assert not st.emulator.is_moving()


def test_unplug_during_a_move_is_a_disconnect(stages):
    st = stages(homed=1)
    emu = st.emulator
    st.move_to(270.0, wait=False)
    assert wait_until(emu.is_moving, 2.0)
    emu.unplug(power_loss=True)
    t0 = time.monotonic()
    with pytest.raises(DeviceDisconnected):
        st.wait_move()
    assert time.monotonic() - t0 < 2.0
    assert not emu.is_moving()
    with pytest.raises(DeviceDisconnected):
        st.status()


def test_unplug_replug_reconnect_power_cycle(stages):
    st = stages(power_on_angle=10.0)
    emu = st.emulator
    st.home()
    st.move_to(90.0)
    emu.unplug()
    assert wait_until(lambda: not st.is_open, 2.0)
    with pytest.raises(DeviceDisconnected):
        st.move_to(45.0)
    with pytest.raises(DeviceNotFound):
        st.reconnect(timeout=0.3)      # nothing there yet
    emu.replug()                       # a power cycle: homing lost
    report = st.reconnect()
    assert report.homing_lost and not report.homed and not report.rehomed
    assert "lost its homing" in report.message
    assert st.info.serial == emu.serial_number
    assert emu.velocity_params_deg() == pytest.approx((10.0, 10.0))   # re-applied
    with pytest.raises(StageNotHomed):
        st.move_to(45.0)
    st.home()
    assert st.move_to(45.0) == pytest.approx(45.0, abs=0.1)
    assert emu.physical_angle_deg() == pytest.approx(45.0, abs=0.1)


def test_unplug_replug_reconnect_keeping_homing(stages):
    st = stages(homed=1, replug_keeps_homing=1)
    emu = st.emulator
    st.move_to(90.0)
    emu.unplug()
    emu.replug()
    report = st.reconnect()
    assert report.homed and not report.homing_lost
    assert report.position_deg == pytest.approx(90.0, abs=0.1)
    assert st.move_to(135.0) == pytest.approx(135.0, abs=0.1)


def test_reconnect_can_rehome(stages):
    st = stages(homed=1, power_on_angle=15.0)
    emu = st.emulator
    st.move_to(30.0)
    emu.unplug()
    emu.replug()
    report = st.reconnect(rehome=True)
    assert report.homing_lost and report.rehomed and report.homed
    assert emu.homed


# ---------------------------------------------------------------------------------------------
# Close
# ---------------------------------------------------------------------------------------------
def test_close_twice_leaves_the_stage_stopped():
    st = open_stage(f"sim://stage?time_scale={TS}&homed=1")
    emu = st.emulator
    st.move_to(300.0, wait=False)
    assert wait_until(emu.is_moving, 2.0)
    st.close()
    assert not emu.is_moving()
    assert emu.rx_counts[apt.MOT_MOVE_STOP] == 1
    assert emu.rx_log[-1][1] == apt.HW_STOP_UPDATEMSGS
    st.close()
    with pytest.raises(DeviceDisconnected):
        st.status()


def test_context_manager_and_close_after_unplug():
    with open_stage(f"sim://stage?time_scale={TS}&homed=1") as st:
        emu = st.emulator
        assert st.move_to(20.0) == pytest.approx(20.0, abs=0.1)
        emu.unplug()
        assert wait_until(lambda: not st.is_open, 2.0)
    st.close()  # after the with-block's close: still fine

