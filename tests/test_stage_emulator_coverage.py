"""Every request the K10CR1 answers per the APT document, sent as bytes through the pty.

One test per row of the coverage table in docs/STAGE.md.  Requests are built with yaq's
``thorlabs_apt_protocol`` encoders where it has one (an encoder independent of the
project's codec) and with ``politof_node.devices.apt`` otherwise; every reply is decoded
by both codecs, which must agree, and its fields are checked.
"""
import faulthandler
import io
import struct
import time

import pytest
import serial
import thorlabs_apt_protocol as yaq

from politof_node.devices import apt
from politof_node.devices.emulators.stage_emulator import K10CR1Emulator

TS = 50.0      # emulated seconds per real second
D, S = apt.USB_UNIT, apt.HOST   # dest, source of a request
CPD = apt.COUNTS_PER_DEG


@pytest.fixture(autouse=True)
def watchdog():
    faulthandler.dump_traceback_later(45, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


class _Stream:
    """A ``read(n)`` source fed with bytes, for yaq's Unpacker."""

    def __init__(self):
        self.buf = bytearray()

    def read(self, n: int = -1) -> bytes:
        n = len(self.buf) if n < 0 else n
        out = bytes(self.buf[:n])
        del self.buf[:n]
        return out


class Link:
    """The host side of the emulator's pty: raw bytes out; the bytes in go to both codecs,
    which must find the same messages in the same order."""

    def __init__(self, emu: K10CR1Emulator):
        self.emu = emu
        self.port = serial.Serial(emu.port, 115200, timeout=0.05, rtscts=True)
        self.unpacker = apt.Unpacker()
        self._yaq_in = _Stream()
        self.yaq = yaq.Unpacker(self._yaq_in, on_error="raise")
        self.raw = bytearray()       # every byte received, for the whole-stream check
        self.messages = []           # (ours, yaq's) in arrival order

    def send(self, frame: bytes) -> None:
        self.port.write(frame)

    def _pump(self) -> None:
        data = self.port.read(4096)
        if not data:
            return
        self.raw += data
        self.unpacker.feed(data)
        self._yaq_in.buf += data
        ours = list(self.unpacker)
        theirs = list(self.yaq)
        assert [m.msg_id for m in ours] == [m.msgid for m in theirs]
        assert self.unpacker.skipped_bytes == 0
        self.messages += zip(ours, theirs)

    def wait_for(self, msg_id: int, timeout: float = 3.0):
        """The next message with ``msg_id`` (ours, yaq's), failing after ``timeout`` s."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self._pump()
            for k, (ours, theirs) in enumerate(self.messages):
                if ours.msg_id == msg_id:
                    del self.messages[:k + 1]
                    return ours, theirs
        raise AssertionError(f"no 0x{msg_id:04X} within {timeout} s")

    def ask(self, request: bytes, reply_id: int):
        self.send(request)
        return self.wait_for(reply_id)

    def quiet(self, seconds: float = 0.3):
        """Our decodings of what arrives within ``seconds`` (and of anything pending)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._pump()
        got, self.messages = self.messages, []
        return [m for m, _ in got]

    def close(self):
        self.port.close()


@pytest.fixture
def link():
    emu = K10CR1Emulator(time_scale=TS, power_on_angle_deg=20.0, lose_home_params=False,
                         enable_settle_s=0.0).start()
    lk = Link(emu)
    yield lk
    lk.close()
    emu.close()


def wait_idle(link, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and link.emu.is_moving():
        time.sleep(0.01)
    assert not link.emu.is_moving()


# ---------------------------------------------------------------------------------------------
# Requests and their replies
# ---------------------------------------------------------------------------------------------
def test_hw_req_info(link):
    ours, theirs = link.ask(yaq.hw_req_info(D, S), apt.HW_GET_INFO)
    assert (ours.serial_number, ours.model, ours.n_channels) == (55000123, "K10CR1", 1)
    assert theirs.serial_number == 55000123 and theirs.model_number == b"K10CR1\x00\x00"
    assert tuple(theirs.firmware_version) == ours.firmware == (3, 0, 10) and theirs.nchs == 1
    assert (theirs.dest, theirs.source) == (apt.HOST, apt.USB_UNIT)


def test_mod_req_chanenablestate(link):
    ours, theirs = link.ask(yaq.mod_req_chanenablestate(D, S, 1), apt.MOD_GET_CHANENABLESTATE)
    assert ours.enable_state == apt.ENABLE and theirs.enabled
    link.send(yaq.mod_set_chanenablestate(D, S, 1, 0x02))
    assert link.quiet(0.2) == []                      # no reply to SET [APT p.21]
    ours, theirs = link.ask(yaq.mod_req_chanenablestate(D, S, 1), apt.MOD_GET_CHANENABLESTATE)
    assert ours.enable_state == apt.DISABLE and not theirs.enabled


def test_mot_req_poscounter(link):
    ours, theirs = link.ask(yaq.mot_req_poscounter(D, S, 1), apt.MOT_GET_POSCOUNTER)
    assert ours.position == theirs.position == 0     # counter 0 at the power-on position
    link.send(yaq.mot_set_poscounter(D, S, 1, 1000))
    ours, theirs = link.ask(yaq.mot_req_poscounter(D, S, 1), apt.MOT_GET_POSCOUNTER)
    assert ours.position == theirs.position == 1000
    assert link.emu.physical_angle_deg() == pytest.approx(20.0)   # nothing moved
    link.send(yaq.mot_move_absolute(D, S, 1, 1000 + apt.deg_to_counts(10.0)))
    link.wait_for(apt.MOT_MOVE_COMPLETED)
    _, theirs = link.ask(yaq.mot_req_poscounter(D, S, 1), apt.MOT_GET_POSCOUNTER)
    assert theirs.position == 1000 + apt.deg_to_counts(10.0)
    assert link.emu.physical_angle_deg() == pytest.approx(30.0, abs=1e-5)


def test_mot_req_enccounter(link):
    ours, theirs = link.ask(yaq.mot_req_enccounter(D, S, 1), apt.MOT_GET_ENCCOUNTER)
    assert ours.enc_count == theirs.encoder_count == 0
    link.send(yaq.mot_set_enccounter(D, S, 1, -77))
    ours, theirs = link.ask(yaq.mot_req_enccounter(D, S, 1), apt.MOT_GET_ENCCOUNTER)
    assert ours.enc_count == theirs.encoder_count == -77


def test_mot_req_velparams(link):
    _, theirs = link.ask(yaq.mot_req_velparams(D, S, 1), apt.MOT_GET_VELPARAMS)
    assert theirs.max_velocity == apt.deg_s_to_apt_velocity(10.0)
    link.send(yaq.mot_set_velparams(D, S, 1, 0, apt.deg_s2_to_apt_acceleration(5.0),
                                    apt.deg_s_to_apt_velocity(2.0)))
    ours, theirs = link.ask(yaq.mot_req_velparams(D, S, 1), apt.MOT_GET_VELPARAMS)
    assert theirs.acceleration == ours.acceleration == apt.deg_s2_to_apt_acceleration(5.0)
    assert theirs.max_velocity == apt.deg_s_to_apt_velocity(2.0)
    assert link.emu.velocity_params_deg() == pytest.approx((2.0, 5.0), abs=1e-6)


def test_mot_req_jogparams(link):
    ours, theirs = link.ask(yaq.mot_req_jogparams(D, S, 1), apt.MOT_GET_JOGPARAMS)
    assert theirs.jog_mode == apt.JOG_SINGLE_STEP and theirs.step_size == ours.step_size > 0
    step = apt.deg_to_counts(7.5)
    link.send(yaq.mot_set_jogparams(D, S, 1, apt.JOG_SINGLE_STEP, step, 0,
                                    apt.deg_s2_to_apt_acceleration(20.0),
                                    apt.deg_s_to_apt_velocity(8.0), apt.STOP_IMMEDIATE))
    ours, theirs = link.ask(yaq.mot_req_jogparams(D, S, 1), apt.MOT_GET_JOGPARAMS)
    assert (theirs.step_size, theirs.max_velocity, theirs.stop_mode) == \
        (step, apt.deg_s_to_apt_velocity(8.0), apt.STOP_IMMEDIATE)
    assert ours == apt.GetJogParams(chan=1, jog_mode=2, step_size=step, min_velocity=0,
                                    acceleration=apt.deg_s2_to_apt_acceleration(20.0),
                                    max_velocity=apt.deg_s_to_apt_velocity(8.0), stop_mode=1)


def test_mot_req_homeparams(link):
    _, theirs = link.ask(yaq.mot_req_homeparams(D, S, 1), apt.MOT_GET_HOMEPARAMS)
    assert theirs.home_velocity == apt.deg_s_to_apt_velocity(5.0)
    link.send(yaq.mot_set_homeparams(D, S, 1, apt.HOME_DIR_REVERSE, apt.HOME_LIMIT_REVERSE,
                                     apt.deg_s_to_apt_velocity(3.0), apt.deg_to_counts(1.0)))
    ours, theirs = link.ask(yaq.mot_req_homeparams(D, S, 1), apt.MOT_GET_HOMEPARAMS)
    assert (theirs.home_dir, theirs.home_velocity, theirs.offset_distance) == \
        (apt.HOME_DIR_REVERSE, apt.deg_s_to_apt_velocity(3.0), apt.deg_to_counts(1.0))
    assert ours.offset_distance == theirs.offset_distance


def test_mot_req_limswitchparams(link):
    ours, theirs = link.ask(yaq.mot_req_limswitchparams(D, S, 1), apt.MOT_GET_LIMSWITCHPARAMS)
    assert (theirs.cw_hardlimit, theirs.ccw_hardlimit) == (0x01, 0x04)
    link.send(yaq.mot_set_limswitchparams(D, S, 1, 0x02, 0x03, 100, 200, 0x03))
    ours, theirs = link.ask(yaq.mot_req_limswitchparams(D, S, 1), apt.MOT_GET_LIMSWITCHPARAMS)
    assert (theirs.cw_hardlimit, theirs.ccw_hardlimit, theirs.cw_softlimit,
            theirs.ccw_softlimit, theirs.soft_limit_mode) == (2, 3, 100, 200, 3)
    assert ours.ccw_soft_limit == 200


def test_mot_req_powerparams(link):
    _, theirs = link.ask(yaq.mot_req_powerparams(D, S, 1), apt.MOT_GET_POWERPARAMS)
    assert (theirs.rest_factor, theirs.move_factor) == (5, 30)      # [APT p.44]
    link.send(yaq.mot_set_powerparams(D, S, 1, 10, 100))
    ours, theirs = link.ask(yaq.mot_req_powerparams(D, S, 1), apt.MOT_GET_POWERPARAMS)
    assert (theirs.rest_factor, theirs.move_factor) == (ours.rest_factor, ours.move_factor) == (10, 100)


def test_mot_req_genmoveparams_and_backlash_on_reverse_moves(link):
    _, theirs = link.ask(yaq.mot_req_genmoveparams(D, S, 1), apt.MOT_GET_GENMOVEPARAMS)
    assert theirs.backlash_distance == 0
    backlash = apt.deg_to_counts(20.0)   # large, so that polling sees the overshoot
    link.send(yaq.mot_set_genmoveparams(D, S, 1, backlash))
    ours, theirs = link.ask(yaq.mot_req_genmoveparams(D, S, 1), apt.MOT_GET_GENMOVEPARAMS)
    assert ours.backlash == theirs.backlash_distance == backlash
    # a reverse move overshoots by the backlash, then approaches forwards: one MOVE_COMPLETED
    link.send(yaq.mot_move_absolute(D, S, 1, apt.deg_to_counts(-10.0)))
    end = time.monotonic() + 5.0
    while link.emu.rx_counts[apt.MOT_MOVE_ABSOLUTE] == 0 and time.monotonic() < end:
        time.sleep(0.001)
    lowest = 0.0
    while link.emu.is_moving() and time.monotonic() < end:
        lowest = min(lowest, link.emu.position_deg())
        time.sleep(0.002)
    ours, _ = link.wait_for(apt.MOT_MOVE_COMPLETED)
    assert ours.position == apt.deg_to_counts(-10.0)
    assert lowest < -15.0                      # went beyond the target, below it
    assert not any(isinstance(m, apt.MoveCompleted) for m in link.quiet(0.2))
    assert link.emu.tx_counts[apt.MOT_MOVE_COMPLETED] == 1
    # forward moves are not corrected
    link.send(yaq.mot_move_absolute(D, S, 1, 0))
    link.wait_for(apt.MOT_MOVE_COMPLETED)
    assert link.emu.position_deg() == pytest.approx(0.0, abs=1e-5)


def test_mot_req_moverelparams_and_short_move_relative(link):
    _, theirs = link.ask(yaq.mot_req_moverelparams(D, S, 1), apt.MOT_GET_MOVERELPARAMS)
    assert theirs.relative_distance == 0
    dist = apt.deg_to_counts(-15.0)
    link.send(yaq.mot_set_moverelparams(D, S, 1, dist))
    ours, theirs = link.ask(yaq.mot_req_moverelparams(D, S, 1), apt.MOT_GET_MOVERELPARAMS)
    assert ours.distance == theirs.relative_distance == dist
    link.send(yaq.mot_move_relative(D, S, 1))                    # short form: stored distance
    link.wait_for(apt.MOT_MOVE_COMPLETED)
    assert link.emu.physical_angle_deg() == pytest.approx(5.0, abs=1e-5)
    link.send(yaq.mot_move_relative(D, S, 1, apt.deg_to_counts(30.0)))   # long form
    ours, _ = link.wait_for(apt.MOT_MOVE_COMPLETED)
    assert link.emu.physical_angle_deg() == pytest.approx(35.0, abs=1e-5)
    assert ours.position == apt.deg_to_counts(15.0)


def test_mot_req_moveabsparams_and_short_move_absolute(link):
    _, theirs = link.ask(yaq.mot_req_moveabsparams(D, S, 1), apt.MOT_GET_MOVEABSPARAMS)
    assert theirs.absolute_position == 0
    link.send(yaq.mot_set_moveabsparams(D, S, 1, apt.deg_to_counts(40.0)))
    ours, theirs = link.ask(yaq.mot_req_moveabsparams(D, S, 1), apt.MOT_GET_MOVEABSPARAMS)
    assert ours.position == theirs.absolute_position == apt.deg_to_counts(40.0)
    link.send(yaq.mot_move_absolute(D, S, 1))                    # short form: stored position
    ours, theirs = link.wait_for(apt.MOT_MOVE_COMPLETED)
    assert ours.position == apt.deg_to_counts(40.0)
    assert link.emu.physical_angle_deg() == pytest.approx(60.0, abs=1e-5)


def _check_status_fields(ours, theirs):
    assert theirs.position == ours.position
    assert theirs.motor_connected and theirs.channel_enabled          # 0x100, 0x80000000
    assert ours.status_bits & apt.STATUS_MOTOR_CONNECTED


def test_mot_req_statusupdate(link):
    ours, theirs = link.ask(yaq.mot_req_statusupdate(D, S, 1), apt.MOT_GET_STATUSUPDATE)
    assert len(ours.to_bytes()) == 20
    _check_status_fields(ours, theirs)
    assert not theirs.homed and not theirs.moving_forward and not theirs.moving_reverse


def test_mot_req_dcstatusupdate(link):
    ours, theirs = link.ask(yaq.mot_req_dcstatusupdate(D, S, 1), apt.MOT_GET_DCSTATUSUPDATE)
    assert len(ours.to_bytes()) == 20
    _check_status_fields(ours, theirs)
    assert theirs.velocity == 0


def test_mot_req_statusbits(link):
    ours, theirs = link.ask(apt.req_status_bits(), apt.MOT_GET_STATUSBITS)
    assert ours.status_bits == link.emu.status_bits()
    assert theirs.motor_connected and theirs.channel_enabled and not theirs.homed


@pytest.mark.parametrize("set_frame, req_frame, get_id, field, value", [
    (yaq.mot_set_avmodes(D, S, 1, 0x09), yaq.mot_req_avmodes(D, S, 1),
     apt.MOT_GET_AVMODES, "mode_bits", 0x09),
    (yaq.mot_set_potparams(D, S, 1, 20, 3430, 50, 6860, 80, 10290, 100, 17152),
     yaq.mot_req_potparams(D, S, 1), apt.MOT_GET_POTPARAMS, "vel4", 17152),
    (yaq.mot_set_buttonparams(D, S, 1, 2, 1000, 2000, 1500, 0),
     # yaq's mot_req_buttonparams builds a SET_EEPROMPARAMS frame (0x04B9): ours instead
     apt.encode_short(apt.MOT_REQ_BUTTONPARAMS, 1), apt.MOT_GET_BUTTONPARAMS, "position2", 2000),
], ids=["avmodes", "potparams", "buttonparams"])
def test_control_panel_params_read_back(link, set_frame, req_frame, get_id, field, value):
    _, theirs = link.ask(req_frame, get_id)
    assert theirs.chan_ident == 1 and getattr(theirs, field) == 0
    link.send(set_frame)
    _, theirs = link.ask(req_frame, get_id)
    assert getattr(theirs, field) == value


# ---------------------------------------------------------------------------------------------
# Commands without a reply, and the messages they cause
# ---------------------------------------------------------------------------------------------
def test_mot_move_home_bits_and_homed(link):
    link.send(yaq.mot_move_absolute(D, S, 1, apt.deg_to_counts(30.0)))
    link.wait_for(apt.MOT_MOVE_COMPLETED)
    link.send(yaq.mot_move_home(D, S, 1))
    _, during = link.ask(yaq.mot_req_statusupdate(D, S, 1), apt.MOT_GET_STATUSUPDATE)
    assert during.homing and during.moving_reverse and not during.homed
    link.wait_for(apt.MOT_MOVE_HOMED, timeout=5.0)
    _, after = link.ask(yaq.mot_req_statusupdate(D, S, 1), apt.MOT_GET_STATUSUPDATE)
    assert after.homed and not after.homing and after.position == 0
    assert link.emu.physical_angle_deg() == pytest.approx(0.0, abs=1e-6)


def test_home_after_enable_transition_is_ignored_only_after_a_real_transition():
    emu = K10CR1Emulator(time_scale=1.0, power_on_angle_deg=1.0, lose_home_params=False).start()
    lk = Link(emu)
    try:
        # enabled at power-on: a redundant enable does not start the settle window
        lk.send(yaq.mod_set_chanenablestate(D, S, 1, 0x01))
        lk.send(yaq.mot_move_home(D, S, 1))
        lk.wait_for(apt.MOT_MOVE_HOMED, timeout=5.0)
        assert emu.ignored["home_too_soon_after_enable"] == 0
        # disabled -> enabled: MOVE_HOME within enable_settle_s (1 s) is ignored
        lk.send(yaq.mod_set_chanenablestate(D, S, 1, 0x02))
        lk.send(yaq.mod_set_chanenablestate(D, S, 1, 0x01))
        lk.send(yaq.mot_move_home(D, S, 1))
        assert lk.quiet(0.3) == []
        assert emu.ignored["home_too_soon_after_enable"] == 1
        time.sleep(1.0)
        lk.send(yaq.mot_move_home(D, S, 1))
        lk.wait_for(apt.MOT_MOVE_HOMED, timeout=5.0)
    finally:
        lk.close()
        emu.close()


def test_mot_move_jog_single_step(link):
    link.send(yaq.mot_set_jogparams(D, S, 1, apt.JOG_SINGLE_STEP, apt.deg_to_counts(5.0), 0,
                                    apt.deg_s2_to_apt_acceleration(10.0),
                                    apt.deg_s_to_apt_velocity(5.0), apt.STOP_PROFILED))
    link.send(yaq.mot_move_jog(D, S, 1, apt.JOG_REVERSE))
    _, during = link.ask(yaq.mot_req_statusupdate(D, S, 1), apt.MOT_GET_STATUSUPDATE)
    assert during.jogging_reverse and not during.jogging_forward and not during.moving_reverse
    ours, theirs = link.wait_for(apt.MOT_MOVE_COMPLETED)
    assert ours.position == apt.deg_to_counts(-5.0)
    link.send(yaq.mot_move_jog(D, S, 1, apt.JOG_FORWARD))
    link.wait_for(apt.MOT_MOVE_COMPLETED)
    assert link.emu.position_deg() == pytest.approx(0.0, abs=1e-5)


def test_mot_move_jog_continuous_until_stop(link):
    link.send(yaq.mot_set_jogparams(D, S, 1, apt.JOG_CONTINUOUS, 0, 0,
                                    apt.deg_s2_to_apt_acceleration(10.0),
                                    apt.deg_s_to_apt_velocity(5.0), apt.STOP_PROFILED))
    link.send(yaq.mot_move_jog(D, S, 1, apt.JOG_FORWARD))
    time.sleep(0.1)                                   # 5 s emulated
    _, during = link.ask(yaq.mot_req_statusupdate(D, S, 1), apt.MOT_GET_STATUSUPDATE)
    assert during.jogging_forward and link.emu.position_deg() > 10.0
    link.send(yaq.mot_move_stop(D, S, 1, apt.STOP_PROFILED))
    ours, theirs = link.wait_for(apt.MOT_MOVE_STOPPED)
    assert not (theirs.jogging_forward or theirs.moving_forward)
    assert ours.position == apt.deg_to_counts(link.emu.position_deg())


def test_mot_move_velocity_until_stop(link):
    link.send(yaq.mot_move_velocity(D, S, 1, apt.JOG_REVERSE))
    time.sleep(0.1)
    _, during = link.ask(yaq.mot_req_statusupdate(D, S, 1), apt.MOT_GET_STATUSUPDATE)
    assert during.moving_reverse and during.position < apt.deg_to_counts(-10.0)
    link.send(yaq.mot_move_stop(D, S, 1, apt.STOP_IMMEDIATE))
    ours, theirs = link.wait_for(apt.MOT_MOVE_STOPPED)
    assert not theirs.moving_reverse
    assert not link.emu.is_moving()


def test_mot_move_stop_when_idle_answers_stopped(link):
    link.send(yaq.mot_move_stop(D, S, 1, apt.STOP_PROFILED))
    ours, theirs = link.wait_for(apt.MOT_MOVE_STOPPED)
    assert theirs.position == ours.position == 0


def test_hw_start_and_stop_updatemsgs(link):
    link.send(yaq.hw_start_updatemsgs(D, S))
    got = link.quiet(0.35)
    assert sum(isinstance(m, apt.GetStatusUpdate) for m in got) >= 2
    link.send(yaq.hw_stop_updatemsgs(D, S))
    link.quiet(0.15)
    assert link.quiet(0.3) == []


def test_mot_ack_dcstatusupdate_keeps_status_coming():
    emu = K10CR1Emulator(time_scale=TS, keepalive_limit=3, status_period_s=0.02).start()
    lk = Link(emu)
    try:
        lk.send(yaq.hw_start_updatemsgs(D, S))
        assert len(lk.quiet(0.3)) == 3                 # then silence without the keepalive
        assert lk.quiet(0.1) == []
        lk.send(yaq.mot_ack_dcstatusupdate(D, S))
        assert len(lk.quiet(0.3)) == 3
    finally:
        lk.close()
        emu.close()


def test_suspend_and_resume_endofmovemsgs(link):
    link.send(yaq.mot_suspend_endofmovemsges(D, S))
    link.send(yaq.mot_move_absolute(D, S, 1, apt.deg_to_counts(5.0)))
    wait_idle(link)
    assert not any(isinstance(m, apt.MoveCompleted) for m in link.quiet(0.2))
    link.send(yaq.mot_resume_endofmovemsges(D, S))
    link.send(yaq.mot_move_absolute(D, S, 1, 0))
    link.wait_for(apt.MOT_MOVE_COMPLETED)


def test_identify_and_eeprom_have_no_reply(link):
    link.send(yaq.mod_identify(D, S, 1))
    link.send(yaq.mot_set_eepromparams(D, S, 1, apt.MOT_SET_JOGPARAMS))
    assert link.quiet(0.3) == []
    assert link.emu.rx_counts[apt.MOD_IDENTIFY] == 1
    assert link.emu.rx_counts[apt.MOT_SET_EEPROMPARAMS] == 1
    assert not link.emu.ignored


def test_yaq_decodes_every_byte_the_emulator_sent(link):
    """A session touching every reply and end-of-move message, decoded whole by yaq."""
    for req in (yaq.hw_req_info(D, S), yaq.mod_req_chanenablestate(D, S, 1),
                yaq.mot_req_poscounter(D, S, 1), yaq.mot_req_enccounter(D, S, 1),
                yaq.mot_req_velparams(D, S, 1), yaq.mot_req_jogparams(D, S, 1),
                yaq.mot_req_homeparams(D, S, 1), yaq.mot_req_limswitchparams(D, S, 1),
                yaq.mot_req_powerparams(D, S, 1), yaq.mot_req_genmoveparams(D, S, 1),
                yaq.mot_req_moverelparams(D, S, 1), yaq.mot_req_moveabsparams(D, S, 1),
                yaq.mot_req_statusupdate(D, S, 1), yaq.mot_req_dcstatusupdate(D, S, 1),
                apt.req_status_bits(), yaq.mot_req_avmodes(D, S, 1),
                yaq.mot_req_potparams(D, S, 1), apt.encode_short(apt.MOT_REQ_BUTTONPARAMS, 1)):
        link.send(req)
    link.send(yaq.hw_start_updatemsgs(D, S))
    link.send(yaq.mot_move_home(D, S, 1))
    link.wait_for(apt.MOT_MOVE_HOMED)
    link.send(yaq.mot_move_absolute(D, S, 1, apt.deg_to_counts(45.0)))
    link.wait_for(apt.MOT_MOVE_COMPLETED)
    link.send(yaq.mot_move_stop(D, S, 1, apt.STOP_PROFILED))
    link.wait_for(apt.MOT_MOVE_STOPPED)
    link.send(yaq.hw_stop_updatemsgs(D, S))
    link.quiet(0.2)
    decoded = list(yaq.Unpacker(io.BytesIO(bytes(link.raw)), on_error="raise"))
    assert sum(link.emu.tx_counts.values()) == len(decoded) == link.unpacker.messages_decoded
    assert {m.msgid for m in decoded} >= {
        0x0006, 0x0212, 0x0412, 0x040B, 0x0415, 0x0418, 0x0442, 0x0425, 0x0428, 0x043C,
        0x0447, 0x0452, 0x0481, 0x0491, 0x042A, 0x04B5, 0x04B2, 0x04B8, 0x0444, 0x0464,
        0x0466}
    positions = [m.position for m in decoded if m.msg == "mot_move_completed"]
    assert positions == [apt.deg_to_counts(45.0)]
    assert struct.unpack("<H", bytes(link.raw[:2]))[0] == 0x0006
