"""Third-party K10CR1 clients against the emulator's pty.

pylablib's ``Thorlabs.KinesisMotor`` opens the port with pyserial and cycles RTS, which a
pseudo-terminal does not have (``ioctl`` fails with ENOTTY); the ``pty_rts`` fixture makes
pyserial's RTS/DTR updates tolerate that, in the test only.  Each client session runs in a
thread joined with a timeout, so a client that waits for a reply that never comes fails the
test instead of hanging the run.

pnpq, the other public K10CR1 driver, requires Python >= 3.13 and is not installable on
the venv's Python 3.11 (requirements-test.txt).
"""
import errno
import faulthandler
import threading
import warnings

import pytest
import serial
from pylablib.devices import Thorlabs

from politof_node.devices import apt
from politof_node.devices.emulators.stage_emulator import K10CR1Emulator

TS = 50.0  # emulated seconds per real second
SESSION_TIMEOUT_S = 30.0


@pytest.fixture(autouse=True)
def watchdog():
    faulthandler.dump_traceback_later(60, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture
def pty_rts(monkeypatch):
    """pyserial's modem-line updates ignore ENOTTY (a pty has no RTS or DTR line)."""
    def tolerant(update):
        def wrapped(self):
            try:
                update(self)
            except OSError as exc:
                if exc.errno != errno.ENOTTY:
                    raise
        return wrapped

    for name in ("_update_rts_state", "_update_dtr_state"):
        monkeypatch.setattr(serial.Serial, name, tolerant(getattr(serial.Serial, name)))


@pytest.fixture
def emulator():
    emu = K10CR1Emulator(time_scale=TS, power_on_angle_deg=20.0).start()
    yield emu
    emu.close()


def run_bounded(session, timeout=SESSION_TIMEOUT_S):
    """Run ``session()`` in a thread; its result, or a test failure after ``timeout`` s."""
    out = {}

    def target():
        try:
            out["result"] = session()
        except BaseException as exc:  # re-raised in the test's thread
            out["error"] = exc

    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(timeout)
    if th.is_alive():
        pytest.fail(f"client session still running after {timeout} s (hung)")
    if "error" in out:
        raise out["error"]
    return out["result"]


def open_kinesis(emu):
    with warnings.catch_warnings():
        # the model check against the FTDI port's USB id cannot run on a pty
        warnings.simplefilter("ignore")
        return Thorlabs.KinesisMotor(("serial", emu.port), scale="K10CR1")


def test_pylablib_info_home_move_45_and_position(pty_rts, emulator):
    def session():
        m = open_kinesis(emulator)
        try:
            info = m.get_device_info()
            scale = m.get_scale()
            # home parameters may be lost at power-off (HARDWARE.md): write them first
            m.setup_homing(velocity=5.0)
            m.home(sync=True, timeout=10.0)
            homed = m.get_status()
            m.move_to(45.0)
            m.wait_move(timeout=10.0)
            return info, scale, homed, m.get_position(), m.get_status()
        finally:
            m.close()

    info, scale, homed, position, status = run_bounded(session)
    assert (info.serial_no, info.model_no, info.fw_ver) == (55000123, "K10CR1", "3.0.10")
    assert info.nchannels == 1
    assert scale[0] == pytest.approx(apt.COUNTS_PER_DEG)          # 136533.33 counts/deg
    assert "homed" in homed and "connected" in homed and "enabled" in homed
    assert position == pytest.approx(45.0, abs=1e-4)
    assert emulator.physical_angle_deg() == pytest.approx(45.0, abs=1e-4)
    assert not {"moving_fw", "moving_bk", "homing"} & set(status)
    assert emulator.rx_counts[apt.MOT_REQ_POSCOUNTER] >= 1


def test_pylablib_parameters_jog_and_relative_move(pty_rts, emulator):
    def session():
        m = open_kinesis(emulator)
        try:
            m.setup_velocity(max_velocity=8.0, acceleration=16.0)
            vel = m.get_velocity_parameters()
            m.setup_jog(mode="step", step_size=7.5)
            jog = m.get_jog_parameters()
            m.setup_gen_move(backlash_distance=0.0)
            limits = m.get_limit_switch_parameters()
            start = m.get_position()
            m.jog("+", kind="builtin")   # MOVE_JOG with the jog parameters
            m.wait_move(timeout=10.0)
            after_jog = m.get_position()
            m.move_by(-2.5)
            m.wait_move(timeout=10.0)
            return vel, jog, limits, start, after_jog, m.get_position()
        finally:
            m.close()

    vel, jog, limits, start, after_jog, end = run_bounded(session)
    assert vel.max_velocity == pytest.approx(8.0, rel=1e-3)
    assert vel.acceleration == pytest.approx(16.0, rel=1e-3)
    assert jog.mode == "step" and jog.step_size == pytest.approx(7.5, abs=1e-4)
    assert limits.hw_kind_ccw == "make_home"
    assert start == pytest.approx(0.0)
    # pylablib sends "+" as direction byte 0x02, APT "reverse" (it also names 0x10 / 0x20
    # the other way round from [APT p.95]); the emulator follows the document, where 0x02
    # decreases the counter, so this jog goes to -7.5 deg (STAGE.md, open points)
    assert emulator.rx_counts[apt.MOT_MOVE_JOG] == 1
    assert after_jog == pytest.approx(-7.5, abs=1e-4)
    assert end == pytest.approx(-10.0, abs=1e-4)
    assert emulator.physical_angle_deg() == pytest.approx(10.0, abs=1e-4)
