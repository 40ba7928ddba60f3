"""Driver for the Thorlabs K10CR1 rotation mount over APT on an FTDI serial port (pyserial).

The mount carries the detector-side linear polarizer.  Angles are degrees; the public
angle is normalised to [0, 360) in the *stage frame* (``angle_sign`` times the device
counter), while the device counter itself never wraps (HARDWARE.md "Known traps").

Usage::

    from politof_node.devices.registry import open_stage
    with open_stage("sim://stage?world=default&time_scale=20") as stage:   # a K10CR1
        stage.home()
        angle = stage.move_to(90.0)        # measured final angle [deg]
        st = stage.status()                # StageStatus
        stage.stop()

URLs (:func:`politof_node.devices.registry.open_stage`): ``serial:///dev/ttyUSB0`` opens a
path; ``serial://55000123`` finds the FTDI port whose USB serial number is 55000123
(:func:`open_serial`); ``sim://stage?...`` starts a ``K10CR1Emulator`` on a pseudo-terminal
and opens it with this same driver (``devices.emulators.backends``).

What the driver does, and why (page numbers: APT protocol issue 16):

- open [APT p.9-10]: 115200 8N1 with RTS/CTS, 50 ms, purge, 50 ms, RTS on; then
  HW_STOP_UPDATEMSGS and a flush of stale bytes so that old status messages cannot be taken
  for replies; HW_REQ_INFO (serial, model, firmware) [APT p.26-27]; channel enable [APT
  p.21] (no reply); velocity parameters [APT p.39]; status updates on [APT p.25].
- a background thread reads and demultiplexes every message (replies, periodic status,
  MOVE_COMPLETED, errors) and sends the keepalive MOT_ACK_DCSTATUSUPDATE every
  ``keepalive_interval_s`` (< 1 s) while status updates are on or a move is waited on, since
  without it the controller stops sending status-type messages after ~50 [APT p.98].
- home: home and velocity parameters are written first (they may be lost at power-off),
  at least ``enable_settle_s`` after enabling the channel; complete on MOVE_HOMED *or* on
  the homed bit 0x400 with the stage idle at 0, because MOVE_HOMED sometimes never comes;
  timeout >= 120 s.
- move_to: complete on MOVE_COMPLETED or on polled status, accepted only within
  ``tolerance_deg`` (0.1) of the target; timeout from the trapezoid at the configured
  velocity and acceleration plus a margin; on timeout MOVE_STOP is sent and
  :class:`DeviceTimeout` raised.
- errors: motion-error bit 0x4000 -> :class:`DeviceFault`; HW_RESPONSE / HW_RICHRESPONSE ->
  :class:`StageFault` (a DeviceFault with ``code`` and ``text``); port gone ->
  :class:`DeviceDisconnected`; no reply -> :class:`DeviceTimeout`.
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Deque, List, NamedTuple, Optional, Tuple, Type

import serial
import serial.tools.list_ports

from . import apt
from .apt import MAX_ACCELERATION_DEG_S2, MAX_VELOCITY_DEG_S, move_duration_s
from .errors import (DeviceDisconnected, DeviceError, DeviceFault, DeviceNotFound,
                     DeviceTimeout, LimitError, ProtocolError, names_device_errors)
from .urls import query_value

_log = logging.getLogger(__name__)

BAUDRATE = 115200
MAX_HOME_VELOCITY_DEG_S = 5.0  #: upper bound QMI's K10CR1 driver enforces for homing
#: the i32 counter overflows at 2**31 / 136533.33 = 15728 deg (43.7 turns)
COUNTER_OVERFLOW_DEG = apt.I32_MAX / apt.COUNTS_PER_DEG
#: largest |angle| [deg] :meth:`K10CR1.move_to` takes: two turns, room for a polarizer angle
#: within one turn plus a stage zero within another; beyond it (or not finite) is a mistake
MAX_MOVE_DEG = 720.0


class StageFault(DeviceFault):
    """The controller sent HW_RESPONSE / HW_RICHRESPONSE [APT p.23-24]."""

    def __init__(self, message: str, code: Optional[int] = None, text: str = "",
                 msg_ident: int = 0):
        super().__init__(message)
        self.code = code
        self.text = text
        self.msg_ident = msg_ident


class StageNotHomed(DeviceError):
    """An absolute move was asked of a stage that has not been homed (``require_homed``)."""


# ---------------------------------------------------------------------------------------------
# Configuration and results
# ---------------------------------------------------------------------------------------------
@dataclass
class StageConfig:
    """Settings of the K10CR1 driver (plain data: fill from YAML/rosparam in one place).

    Motion: ``velocity_deg_s`` (0, 10], ``acceleration_deg_s2`` (0, 20],
    ``home_velocity_deg_s`` (0, 5], ``home_offset_deg`` (distance of the home position
    from the switch; what matters is that every session writes the same value, since the
    polarizer zero is calibrated against it), ``home_direction`` / ``home_limit_switch``
    (APT words, K10CR1: reverse / reverse).

    Angles: ``direction`` chooses how a target in [0, 360) is reached: "shortest",
    "increasing" or "decreasing" (in the stage frame); ``angle_sign`` (+1 or -1) maps the
    device counter to the stage angle; ``max_counter_deg`` bounds the counter far below its
    i32 overflow (moves that would leave it go the other way round).  ``cw_bit`` /
    ``ccw_bit`` name the status bits reported as "cw" / "ccw" (libraries disagree).

    Completion: ``tolerance_deg`` (0.1), ``poll_interval_s``, ``stopped_grace_s`` (how long
    the stage may sit idle off target before the move is declared failed),
    ``move_margin_s`` (added to the trapezoid duration), ``home_timeout_s`` (>= 120),
    ``stop_timeout_s``, ``reply_timeout_s`` and ``request_retries`` for requests.

    Link: ``status_updates`` (periodic status on while open), ``keepalive`` and
    ``keepalive_interval_s`` (< 1 s), ``enable_settle_s`` (wait after enabling before
    homing).  ``time_scale``: 1.0 for hardware; an emulator's speed-up factor shrinks the
    motion-dependent timeouts and the settle time by it.
    """
    velocity_deg_s: float = 10.0
    acceleration_deg_s2: float = 10.0
    home_velocity_deg_s: float = 5.0
    home_offset_deg: float = 0.0
    home_direction: int = apt.HOME_DIR_REVERSE
    home_limit_switch: int = apt.HOME_LIMIT_REVERSE
    direction: str = "shortest"
    angle_sign: int = 1
    max_counter_deg: float = 4 * 360.0
    cw_bit: int = apt.STATUS_MOVING_FWD
    ccw_bit: int = apt.STATUS_MOVING_REV
    tolerance_deg: float = 0.1
    require_homed: bool = True
    poll_interval_s: float = 0.2
    stopped_grace_s: float = 1.0
    move_margin_s: float = 3.0
    home_timeout_s: float = 150.0
    stop_timeout_s: float = 5.0
    reply_timeout_s: float = 1.0
    request_retries: int = 1
    status_updates: bool = True
    keepalive: bool = True
    keepalive_interval_s: float = 0.5
    enable_settle_s: float = 1.0
    time_scale: float = 1.0
    model_prefix: str = "K10CR"

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise LimitError for a value outside the documented limits."""
        if not 0 < self.velocity_deg_s <= MAX_VELOCITY_DEG_S:
            raise LimitError(f"velocity_deg_s={self.velocity_deg_s} outside (0, "
                             f"{MAX_VELOCITY_DEG_S}] (K10CR1 maximum)")
        if not 0 < self.acceleration_deg_s2 <= MAX_ACCELERATION_DEG_S2:
            raise LimitError(f"acceleration_deg_s2={self.acceleration_deg_s2} outside (0, "
                             f"{MAX_ACCELERATION_DEG_S2}]")
        if not 0 < self.home_velocity_deg_s <= MAX_HOME_VELOCITY_DEG_S:
            raise LimitError(f"home_velocity_deg_s={self.home_velocity_deg_s} outside (0, "
                             f"{MAX_HOME_VELOCITY_DEG_S}]")
        if abs(self.home_offset_deg) > 360.0:
            raise LimitError(f"home_offset_deg={self.home_offset_deg} outside [-360, 360]")
        if self.direction not in ("shortest", "increasing", "decreasing"):
            raise ValueError(f"direction={self.direction!r}: shortest, increasing or decreasing")
        if self.angle_sign not in (1, -1):
            raise ValueError("angle_sign must be +1 or -1")
        if not 360.0 <= self.max_counter_deg < COUNTER_OVERFLOW_DEG - 360.0:
            raise LimitError(f"max_counter_deg={self.max_counter_deg} outside [360, "
                             f"{COUNTER_OVERFLOW_DEG - 360.0:.0f}) (i32 counter)")
        if not 0 < self.tolerance_deg <= 5.0:
            raise LimitError(f"tolerance_deg={self.tolerance_deg} outside (0, 5]")
        if not 0 < self.keepalive_interval_s < 1.0:
            raise LimitError("keepalive_interval_s must be in (0, 1): the controller wants "
                             "one at least once a second [APT p.98]")
        if self.home_timeout_s < 120.0:
            raise LimitError("home_timeout_s must be >= 120 s (HOMED can take that long)")
        if self.time_scale <= 0:
            raise LimitError("time_scale must be > 0")
        for name in ("poll_interval_s", "stopped_grace_s", "move_margin_s", "stop_timeout_s",
                     "reply_timeout_s"):
            if getattr(self, name) <= 0:
                raise LimitError(f"{name} must be > 0")


class StageInfo(NamedTuple):
    """From HW_GET_INFO [APT p.26-27]; unpacks as ``serial, model, firmware``."""
    serial: int
    model: str
    firmware: str


@dataclass(frozen=True)
class StageStatus:
    """A snapshot of the stage.

    ``position_deg``: stage angle in [0, 360) (``angle_sign`` x counter, normalised);
    ``counter_deg``: the device counter in degrees (not wrapped; before homing relative to
    the power-on position); ``counts``: the raw counter [microsteps]; flags decoded from
    ``bits`` [APT p.95-98]; ``direction``: "cw", "ccw", "both" or None from the configured
    bits; ``timestamp``: time.monotonic() of reception."""
    position_deg: float
    counter_deg: float
    counts: int
    homed: bool
    homing: bool
    moving: bool
    enabled: bool
    motion_error: bool
    bits: int
    direction: Optional[str] = None
    timestamp: float = 0.0


@dataclass(frozen=True)
class ReconnectReport:
    """What :meth:`K10CR1.reconnect` found: the port reopened, whether the stage is homed
    and whether it lost a homing it had before (a power cycle), its position, the number of
    open attempts, and a one-line summary (also logged)."""
    port: str
    info: StageInfo
    homed: bool
    homing_lost: bool
    rehomed: bool
    position_deg: float
    attempts: int
    message: str


# ---------------------------------------------------------------------------------------------
# Angles
# ---------------------------------------------------------------------------------------------
def check_move_angle(angle_deg, bound_deg: float) -> float:
    """``angle_deg`` as a float if finite and within +-``bound_deg`` [deg], else
    :class:`LimitError` naming the bound."""
    try:
        a = float(angle_deg)
    except (TypeError, ValueError):
        raise LimitError(f"angle {angle_deg!r} is not a number [deg]") from None
    if not math.isfinite(a) or abs(a) > bound_deg:
        raise LimitError(f"angle {a:g} deg is outside the allowed "
                         f"[-{bound_deg:g}, {bound_deg:g}] deg")
    return a


def normalize_deg(angle_deg: float) -> float:
    """Angle [deg] in [0, 360)."""
    a = float(angle_deg) % 360.0
    if a >= 360.0:  # -1e-15 % 360 rounds to 360.0
        a = 0.0
    return a + 0.0  # no -0.0


def plan_counter_target(current_counter_deg: float, target_deg: float, *,
                        direction: str = "shortest", angle_sign: int = 1,
                        max_counter_deg: float = 4 * 360.0) -> float:
    """The device-counter target [deg] that puts the stage at ``target_deg`` (any angle,
    taken modulo 360) from ``current_counter_deg``.

    ``direction``: "shortest" rotation (ties go the positive way), or always "increasing" /
    "decreasing" stage angle.  When the result would leave ``[-max_counter_deg,
    max_counter_deg]`` the move goes the other way round, or back towards 0, so the i32
    counter can never overflow however many moves are made."""
    if not math.isfinite(target_deg):
        raise LimitError(f"target angle {target_deg!r} is not finite")
    want = normalize_deg(angle_sign * target_deg)          # device frame, [0, 360)
    fwd = (want - normalize_deg(current_counter_deg)) % 360.0
    if fwd < 1e-9 or fwd > 360.0 - 1e-9:
        fwd = 0.0
    back = fwd - 360.0 if fwd > 0.0 else 0.0
    if direction == "shortest":
        delta = fwd if fwd <= 180.0 else back
    elif direction in ("increasing", "decreasing"):
        device_positive = (direction == "increasing") == (angle_sign > 0)
        delta = fwd if device_positive else back
    else:
        raise ValueError(f"direction={direction!r}")
    result = current_counter_deg + delta
    if abs(result) > max_counter_deg:
        other = current_counter_deg + (back if delta == fwd else fwd)
        if abs(other) <= max_counter_deg:
            result = other
        else:
            result = want if want <= 180.0 else want - 360.0
        _log.info("counter would reach %.1f deg; going to %.1f deg instead (bound %.0f deg)",
                  current_counter_deg + delta, result, max_counter_deg)
    return result


# ---------------------------------------------------------------------------------------------
# Port discovery
# ---------------------------------------------------------------------------------------------
#: USB ids of the K10CR1's FTDI serial port: FTDI's vendor id with Thorlabs' APT product id
#: (Linux ftdi_sio's FTDI_THORLABS_PID); udev/99-politof.rules matches them
USB_VENDOR_ID = 0x0403
USB_PRODUCT_ID = 0xFAF0


def find_port(serial_number, ports=None) -> str:
    """Device path of the USB serial port whose serial number is ``serial_number``.

    Matches ``serial_number`` or ``SER=...`` in ``hwid`` of serial.tools.list_ports entries
    (``ports``: such entries, for tests).  Raises DeviceNotFound listing what was seen."""
    sn = str(serial_number).strip()
    if ports is None:
        ports = serial.tools.list_ports.comports()
    seen = []
    for p in ports:
        psn = (getattr(p, "serial_number", None) or "").strip()
        hwid = getattr(p, "hwid", "") or ""
        seen.append(psn or hwid or getattr(p, "device", "?"))
        if psn == sn or f"SER={sn}" in hwid.split():
            return p.device
    raise DeviceNotFound(f"no serial port with USB serial number {sn} "
                         f"(seen: {', '.join(seen) or 'none'})")


# ---------------------------------------------------------------------------------------------
# The driver
# ---------------------------------------------------------------------------------------------
_STATUS_TYPES = (apt.GetStatusUpdate, apt.MoveCompleted, apt.MoveStopped)
#: a status sent before a command may still arrive after it for this long [s]
_STALE_S = 0.25
_ERROR_TYPES = (apt.HwResponse, apt.HwRichResponse)


@names_device_errors
class K10CR1:
    """One K10CR1 on a serial port.  A context manager; :meth:`close` is safe twice.

    ``port``: device path; or ``serial_number``: found with serial.tools.list_ports at each
    (re)open; ``port_resolver``: a callable giving the path at each (re)open (used for
    emulators).  ``emulator``: the emulator behind the port, if any (``owns_emulator``:
    close it with the stage).  ``url``: what the stage was opened as, named on its errors
    (default ``serial://`` + port or serial number).  The port is opened at once unless
    ``open_now`` is False."""

    device_kind = "stage"

    def __init__(self, port: Optional[str] = None, *, serial_number=None,
                 config: Optional[StageConfig] = None,
                 port_resolver: Optional[Callable[[], str]] = None,
                 emulator=None, owns_emulator: bool = False,
                 url: Optional[str] = None, open_now: bool = True):
        self.url = url or (None if port is None and serial_number is None
                           else f"serial://{port if port is not None else serial_number}")
        if port is None and serial_number is None and port_resolver is None:
            raise DeviceNotFound("K10CR1 needs a port path, a USB serial number or a resolver",
                                 device=self.device_kind)
        self.cfg = config if config is not None else StageConfig()
        self.cfg.validate()
        self._port_arg = port
        self._serial_arg = None if serial_number is None else str(serial_number)
        self._resolver = port_resolver
        self.emulator = emulator
        self._owns_emulator = owns_emulator
        self.port: Optional[str] = None
        self._ser: Optional[serial.Serial] = None
        self._io_thread: Optional[threading.Thread] = None
        self._io_stop = threading.Event()
        self._cond = threading.Condition()
        self._cmd_lock = threading.RLock()
        self._wlock = threading.Lock()
        self._unpacker = apt.Unpacker(on_error=self._on_protocol_error)
        self._seq = 0
        self._log: Deque[Tuple[int, apt.Message]] = deque(maxlen=2048)
        self._last_status: Optional[Tuple[int, int, float]] = None  # counts, bits, t
        self._fault: Optional[Tuple[int, apt.Message]] = None
        self._fault_consumed = 0
        self._disconnected: Optional[BaseException] = None
        self._waiters = 0
        self._updates_on = False
        self._enabled_at = -1e9
        self._closed = True
        self._info: Optional[StageInfo] = None
        self._pending_move: Optional[Tuple[int, int, float, float]] = None
        self._was_homed = False
        # diagnostics, read by tests and the ROS diagnostics
        self.keepalives_sent = 0
        self.protocol_errors = 0
        self.last_completion: Optional[str] = None  # "message" or "status"
        self.completions = {"message": 0, "status": 0}
        if open_now:
            self.open()

    # -- context manager ------------------------------------------------------------------------
    def __enter__(self) -> "K10CR1":
        if self._closed:
            self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("disconnected" if self._disconnected else "open")
        return f"<K10CR1 {self.port or self._port_arg or self._serial_arg} {state}>"

    # -- properties -----------------------------------------------------------------------------
    @property
    def info(self) -> StageInfo:
        """(serial, model, firmware) from HW_GET_INFO."""
        if self._info is None:
            raise DeviceDisconnected("stage not open")
        return self._info

    @property
    def is_open(self) -> bool:
        return not self._closed and self._disconnected is None

    # -- open / close ---------------------------------------------------------------------------
    def _resolve_port(self) -> str:
        if self._resolver is not None:
            return self._resolver()
        if self._port_arg is not None:
            return self._port_arg
        return find_port(self._serial_arg)

    def open(self) -> "K10CR1":
        """Open the port and initialise the stage (see the module docstring)."""
        if not self._closed:
            return self
        path = self._resolve_port()
        self._open_port(path)
        try:
            self._initialise()
        except BaseException:
            self._teardown_port()
            raise
        self._closed = False
        return self

    def _open_port(self, path: str) -> None:
        ser = serial.Serial(port=None, baudrate=BAUDRATE, bytesize=serial.EIGHTBITS,
                            parity=serial.PARITY_NONE, stopbits=serial.STOPBITS_ONE,
                            rtscts=True, timeout=0.05, write_timeout=2.0)
        ser.port = path
        try:
            ser.open()
        except (serial.SerialException, OSError) as exc:
            if not os.path.exists(path):
                raise DeviceNotFound(f"no K10CR1 at {path}: {exc}") from exc
            raise DeviceDisconnected(f"cannot open {path}: {exc}") from exc
        try:
            # [APT p.9-10]: pre-purge dwell, purge, post-purge dwell, RTS on
            time.sleep(0.05)
            ser.reset_input_buffer()
            ser.reset_output_buffer()
            time.sleep(0.05)
            try:
                ser.rts = True
            except (OSError, serial.SerialException) as exc:
                # a pseudo-terminal (the emulator) has no modem lines
                _log.debug("RTS not settable on %s: %s", path, exc)
        except (OSError, serial.SerialException) as exc:
            ser.close()
            raise DeviceDisconnected(f"{path}: {exc}") from exc
        self._ser = ser
        self.port = path
        self._disconnected = None
        self._unpacker.clear()
        with self._cond:
            self._log.clear()
            self._last_status = None
            self._fault = None
            self._fault_consumed = self._seq
        # Updates a previous session left on would fill the buffer with status that could
        # be taken for replies: stop them, let the last ones land, then flush.
        self._write(apt.stop_update_msgs())
        self._updates_on = False
        time.sleep(0.15)
        try:
            ser.reset_input_buffer()
        except (OSError, serial.SerialException) as exc:
            raise DeviceDisconnected(f"{path}: {exc}") from exc
        self._io_stop.clear()
        self._io_thread = threading.Thread(target=self._io_loop, args=(ser,), daemon=True,
                                           name=f"k10cr1-io-{os.path.basename(path)}")
        self._io_thread.start()

    def _initialise(self) -> None:
        info = self._request(apt.req_info(), apt.HwInfo)
        self._info = StageInfo(info.serial_number, info.model, info.firmware_str)
        if not info.model.startswith(self.cfg.model_prefix):
            raise DeviceNotFound(f"{self.port} is a {info.model!r} (serial {info.serial_number}),"
                                 f" not a {self.cfg.model_prefix}*")
        if self._serial_arg is not None and str(info.serial_number) != self._serial_arg:
            _log.warning("%s reports serial %s, opened as %s", self.port, info.serial_number,
                         self._serial_arg)
        self._apply_parameters()
        if self.cfg.status_updates:
            self._write(apt.start_update_msgs())
            self._updates_on = True
        st = self.status()
        self._was_homed = st.homed
        _log.info("K10CR1 %s (firmware %s) on %s: %s at %.3f deg", info.serial_number,
                  self._info.firmware, self.port, "homed" if st.homed else "NOT homed",
                  st.position_deg)

    def _apply_parameters(self) -> None:
        """Channel enable and velocity / home parameters (after open and reconnect)."""
        self._write(apt.set_chan_enable_state(True))
        self._enabled_at = time.monotonic()
        self._write_motion_params()

    def _write_motion_params(self) -> None:
        c = self.cfg
        acc = apt.deg_s2_to_apt_acceleration(c.acceleration_deg_s2)
        vel = apt.deg_s_to_apt_velocity(c.velocity_deg_s)
        self._write(apt.set_vel_params(acceleration=acc, max_velocity=vel))
        hv = apt.deg_s_to_apt_velocity(c.home_velocity_deg_s)
        off = apt.deg_to_counts(c.home_offset_deg)
        self._write(apt.set_home_params(home_velocity=hv, offset_distance=off,
                                        home_dir=c.home_direction,
                                        limit_switch=c.home_limit_switch))
        # Read back: a controller that silently refused the values would home or move at
        # its own (possibly zero) speed.
        got = self._request(apt.req_vel_params(), apt.GetVelParams)
        if (got.acceleration, got.max_velocity) != (acc, vel):
            _log.warning("velocity parameters read back as %.3f deg/s, %.3f deg/s^2 (wrote "
                         "%.3f, %.3f)", got.max_velocity_deg_s, got.acceleration_deg_s2,
                         c.velocity_deg_s, c.acceleration_deg_s2)
        home = self._request(apt.req_home_params(), apt.GetHomeParams)
        if (home.home_velocity, home.offset_distance) != (hv, off):
            _log.warning("home parameters read back as velocity %d, offset %d (wrote %d, %d)",
                         home.home_velocity, home.offset_distance, hv, off)

    def close(self) -> None:
        """Leave the stage stopped, stop status updates and close the port (safe twice)."""
        if self._closed and self._ser is None:
            if self._owns_emulator and self.emulator is not None:
                self.emulator.close()
            return
        try:
            if self._ser is not None and self._disconnected is None:
                try:
                    st = self._status_request(timeout=0.5, retries=0)
                    # a move started with wait=False counts even if the reply predates it
                    if st.moving or self._pending_move is not None:
                        _log.info("closing while the stage moves: stopping it")
                        self._stop_and_wait(self.cfg.stop_timeout_s)
                except DeviceError as exc:
                    _log.warning("K10CR1 close: could not confirm the stage is stopped: %s", exc)
                    self._safe_stop()
                with self._wlock:
                    self._updates_on = False  # no keepalive after the stop of the updates
                try:
                    self._write(apt.stop_update_msgs())
                except DeviceError:
                    pass
        finally:
            self._updates_on = False
            self._teardown_port()
            self._closed = True
            if self._owns_emulator and self.emulator is not None:
                self.emulator.close()

    def _teardown_port(self) -> None:
        self._io_stop.set()
        th = self._io_thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=2.0)
        self._io_thread = None
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:  # closing a vanished port may raise anything pyserial has
                pass
        self._updates_on = False
        with self._cond:
            self._cond.notify_all()

    # -- reconnect ------------------------------------------------------------------------------
    def reconnect(self, timeout: float = 10.0, rehome: bool = False) -> ReconnectReport:
        """Reopen after an unplug (by serial number, resolver or path), re-apply the
        parameters and report the homed state; ``rehome`` homes a stage that lost it.

        Retries the open until ``timeout`` [s]; raises the last DeviceNotFound /
        DeviceDisconnected / DeviceTimeout when it never succeeds."""
        was_homed = self._was_homed
        self._teardown_port()
        self._closed = True
        deadline = time.monotonic() + timeout
        attempts = 0
        while True:
            attempts += 1
            try:
                self.open()
                break
            except (DeviceNotFound, DeviceDisconnected, DeviceTimeout) as exc:
                if time.monotonic() >= deadline:
                    _log.error("K10CR1 reconnect failed after %d attempts: %s", attempts, exc)
                    raise
                _log.debug("reconnect attempt %d: %s", attempts, exc)
                time.sleep(0.2)
        st = self.status()
        homing_lost = was_homed and not st.homed
        rehomed = False
        if rehome and not st.homed:
            st = self.home()
            rehomed = True
        if homing_lost and not rehomed:
            msg = (f"reconnected on {self.port}; the stage lost its homing (power cycle?): "
                   f"home() before absolute moves")
            _log.warning("K10CR1 %s", msg)
        else:
            msg = (f"reconnected on {self.port}; stage {'homed' if st.homed else 'not homed'}"
                   f"{' (re-homed)' if rehomed else ''} at {st.position_deg:.3f} deg")
            _log.info("K10CR1 %s", msg)
        return ReconnectReport(port=self.port, info=self.info, homed=st.homed,
                               homing_lost=homing_lost, rehomed=rehomed,
                               position_deg=st.position_deg, attempts=attempts, message=msg)

    # -- I/O ------------------------------------------------------------------------------------
    def _io_loop(self, ser: serial.Serial) -> None:
        """Read and dispatch every message; send the keepalive when it is due."""
        next_keepalive = 0.0
        while not self._io_stop.is_set():
            try:
                n = ser.in_waiting
                data = ser.read(n if n else 1)
            except Exception as exc:  # SerialException, OSError, or TypeError on a closed port
                if not self._io_stop.is_set():
                    self._set_disconnected(exc)
                return
            if data:
                self._unpacker.feed(data)
                for msg in self._unpacker:
                    self._dispatch(msg)
            if self.cfg.keepalive and (self._updates_on or self._waiters > 0):
                now = time.monotonic()
                if now >= next_keepalive:
                    try:
                        self._write(apt.ack_dcstatusupdate(), only_if_keepalive_due=True)
                    except DeviceError:
                        return
                    next_keepalive = now + self.cfg.keepalive_interval_s

    def _dispatch(self, msg: apt.Message) -> None:
        with self._cond:
            self._seq += 1
            self._log.append((self._seq, msg))
            if isinstance(msg, _STATUS_TYPES):
                self._last_status = (msg.position, msg.status_bits, time.monotonic())
                self._was_homed = bool(msg.status_bits & apt.STATUS_HOMED)
            elif isinstance(msg, apt.GetStatusBits) and self._last_status is not None:
                self._last_status = (self._last_status[0], msg.status_bits, time.monotonic())
            elif isinstance(msg, _ERROR_TYPES):
                self._fault = (self._seq, msg)
                _log.warning("K10CR1 error message: %s", msg)
            self._cond.notify_all()

    def _set_disconnected(self, exc: BaseException) -> None:
        with self._cond:
            if self._disconnected is None:
                self._disconnected = exc
                _log.warning("K10CR1 on %s disconnected: %s", self.port, exc)
            self._cond.notify_all()

    def _on_protocol_error(self, err: ProtocolError) -> None:
        self.protocol_errors += 1
        _log.debug("K10CR1 %s: %s", self.port, err)

    def _check_usable(self) -> None:
        if self._closed and self._ser is None:
            raise DeviceDisconnected("stage is closed: open() or reconnect() first")
        if self._disconnected is not None:
            raise DeviceDisconnected(f"K10CR1 on {self.port} is gone ({self._disconnected}); "
                                     f"reconnect() when it is back")

    def _write(self, frame: bytes, only_if_keepalive_due: bool = False) -> None:
        ser = self._ser
        if ser is None:
            raise DeviceDisconnected("stage is closed")
        if self._disconnected is not None:
            raise DeviceDisconnected(f"K10CR1 on {self.port} is gone ({self._disconnected})")
        with self._wlock:
            if only_if_keepalive_due:
                # re-checked under the write lock so that no keepalive follows the
                # HW_STOP_UPDATEMSGS of close()
                if not (self._updates_on or self._waiters > 0):
                    return
                self.keepalives_sent += 1
            try:
                ser.write(frame)
            except serial.SerialTimeoutException as exc:
                raise DeviceTimeout(f"write to {self.port} blocked (flow control?): {exc}") from exc
            except Exception as exc:  # SerialException, OSError, closed port
                self._set_disconnected(exc)
                raise DeviceDisconnected(f"write to {self.port} failed: {exc}") from exc

    def _take_fault(self, since: int) -> Optional[StageFault]:
        """The error message that arrived after ``since`` and was not yet raised, if any."""
        f = self._fault
        if f is None or f[0] <= max(since, self._fault_consumed):
            return None
        self._fault_consumed = f[0]
        msg = f[1]
        if isinstance(msg, apt.HwRichResponse):
            return StageFault(f"K10CR1 reported error code {msg.code}: {msg.notes!r}"
                              + (f" (in reply to 0x{msg.msg_ident:04X})" if msg.msg_ident else ""),
                              code=msg.code, text=msg.notes, msg_ident=msg.msg_ident)
        return StageFault(f"K10CR1 reported HW_RESPONSE code {msg.code}", code=msg.code)

    def _raise_pending_fault(self) -> None:
        with self._cond:
            exc = self._take_fault(0)
        if exc is not None:
            raise exc

    def _next_messages(self, cursor: int, timeout: float,
                       faults: bool = True) -> Tuple[List[apt.Message], int]:
        """Messages received after ``cursor`` (waiting up to ``timeout`` s for one)."""
        deadline = time.monotonic() + max(timeout, 0.0)
        with self._cond:
            while True:
                if faults:
                    # any error message not yet raised: one that arrived before this wait
                    # began was already raised by _raise_pending_fault at the start of the op
                    exc = self._take_fault(0)
                    if exc is not None:
                        raise exc
                if self._log and self._log[-1][0] > cursor:
                    out = [m for s, m in self._log if s > cursor]
                    return out, self._log[-1][0]
                if self._disconnected is not None:
                    raise DeviceDisconnected(f"K10CR1 on {self.port} is gone "
                                             f"({self._disconnected})") from self._disconnected
                if self._ser is None:
                    raise DeviceDisconnected("stage closed")
                left = deadline - time.monotonic()
                if left <= 0:
                    return [], cursor
                self._cond.wait(left)

    def _request(self, frame: bytes, reply: Type[apt.Message], timeout: Optional[float] = None,
                 retries: Optional[int] = None) -> apt.Message:
        """Send ``frame`` and return the first ``reply`` received after it."""
        timeout = self.cfg.reply_timeout_s if timeout is None else timeout
        retries = self.cfg.request_retries if retries is None else retries
        for attempt in range(retries + 1):
            with self._cmd_lock:
                since = self._seq
                self._write(frame)
                deadline = time.monotonic() + timeout
                cursor = since
                while True:
                    msgs, cursor = self._next_messages(cursor, deadline - time.monotonic())
                    for m in msgs:
                        if isinstance(m, reply):
                            return m
                    if time.monotonic() >= deadline:
                        break
            _log.debug("no %s within %.2f s (attempt %d)", reply.__name__, timeout, attempt + 1)
        raise DeviceTimeout(f"K10CR1 on {self.port}: no {reply.__name__} within {timeout:.2f} s "
                            f"after {retries + 1} request(s) ({frame[:2][::-1].hex()})")

    @contextlib.contextmanager
    def _waiting(self):
        """Marks a wait on motion: keeps the keepalive going even with updates off."""
        with self._cond:
            self._waiters += 1
        try:
            yield
        finally:
            with self._cond:
                self._waiters -= 1

    # -- status ---------------------------------------------------------------------------------
    def _make_status(self, counts: int, bits: int, t: Optional[float] = None) -> StageStatus:
        counter_deg = apt.counts_to_deg(counts)
        cw, ccw = bool(bits & self.cfg.cw_bit), bool(bits & self.cfg.ccw_bit)
        direction = "both" if cw and ccw else "cw" if cw else "ccw" if ccw else None
        return StageStatus(
            position_deg=normalize_deg(self.cfg.angle_sign * counter_deg),
            counter_deg=counter_deg, counts=counts,
            homed=bool(bits & apt.STATUS_HOMED), homing=bool(bits & apt.STATUS_HOMING),
            moving=bool(bits & apt.STATUS_ANY_MOTION), enabled=bool(bits & apt.STATUS_ENABLED),
            motion_error=bool(bits & apt.STATUS_MOTION_ERROR), bits=bits, direction=direction,
            timestamp=time.monotonic() if t is None else t)

    def _status_request(self, timeout: Optional[float] = None,
                        retries: Optional[int] = None) -> StageStatus:
        msg = self._request(apt.req_status_update(), apt.GetStatusUpdate, timeout=timeout,
                            retries=retries)
        return self._make_status(msg.position, msg.status_bits)

    def status(self, fresh: bool = True) -> StageStatus:
        """The stage status: requested now (``fresh``) or the last one received (periodic
        updates, replies, end-of-move messages)."""
        self._check_usable()
        if not fresh:
            with self._cond:
                last = self._last_status
            if last is not None:
                return self._make_status(last[0], last[1], last[2])
        return self._status_request()

    def position_deg(self) -> float:
        """Stage angle [deg] in [0, 360), requested now."""
        return self.status().position_deg

    def is_moving(self) -> bool:
        return self.status().moving

    # -- motion ---------------------------------------------------------------------------------
    def _scaled(self, seconds: float) -> float:
        """Emulated-motor seconds to real seconds."""
        return seconds / self.cfg.time_scale

    def move_timeout_s(self, distance_deg: float) -> float:
        """Timeout [s] for a move of ``distance_deg``: trapezoid at the configured velocity
        and acceleration, +25 %, plus ``move_margin_s``."""
        t = move_duration_s(distance_deg, self.cfg.velocity_deg_s, self.cfg.acceleration_deg_s2)
        return self._scaled(1.25 * t) + self.cfg.move_margin_s

    def home_timeout_s(self) -> float:
        """Timeout [s] for homing: at least ``home_timeout_s`` (>= 120 s) and at least a full
        turn at the home velocity plus margin (emulated stages: divided by time_scale)."""
        turn = move_duration_s(360.0 + abs(self.cfg.home_offset_deg), self.cfg.home_velocity_deg_s,
                               self.cfg.acceleration_deg_s2)
        return self._scaled(max(self.cfg.home_timeout_s, 1.5 * turn)) + self.cfg.move_margin_s

    def set_velocity(self, velocity_deg_s: float, acceleration_deg_s2: Optional[float] = None) -> None:
        """Change the move velocity [deg/s] (<= 10) and acceleration [deg/s^2] (<= 20)."""
        new = dataclasses.replace(self.cfg, velocity_deg_s=velocity_deg_s,
                                  acceleration_deg_s2=(self.cfg.acceleration_deg_s2
                                                       if acceleration_deg_s2 is None
                                                       else acceleration_deg_s2))
        self._check_usable()
        self.cfg = new
        self._write_motion_params()

    def home(self, timeout: Optional[float] = None) -> StageStatus:
        """Home the stage and return its status (counter 0 at the home position).

        Writes home and velocity parameters, waits out ``enable_settle_s`` after the channel
        enable, sends MOVE_HOME and completes on MOVE_HOMED or on the homed bit with the
        stage idle at 0.  Raises DeviceTimeout (after MOVE_STOP), DeviceFault,
        DeviceDisconnected."""
        self._check_usable()
        self._raise_pending_fault()
        self._write_motion_params()
        # +10 % and 50 ms: the controller starts its clock when it processes the enable,
        # a little after we wrote it
        settle = (self._scaled(self.cfg.enable_settle_s) * 1.1 + 0.05
                  - (time.monotonic() - self._enabled_at))
        if settle > 0:
            time.sleep(settle)
        timeout = self.home_timeout_s() if timeout is None else timeout
        with self._waiting():
            since = self._seq
            self._write(apt.move_home())
            st = self._wait_motion("home", since, time.monotonic(), timeout, target_counts=0)
        self._was_homed = True
        _log.info("K10CR1 homed (%s)", self.last_completion)
        return st

    def move_to(self, angle_deg: float, *, direction: Optional[str] = None,
                timeout: Optional[float] = None, wait: bool = True) -> float:
        """Move to stage angle ``angle_deg`` (any value, taken modulo 360) and return the
        measured final angle [deg] in [0, 360).

        ``direction`` overrides the configured rule ("shortest", "increasing",
        "decreasing").  ``wait=False`` returns the normalised target at once; finish with
        :meth:`wait_move`.  Before homing the move is refused (StageNotHomed) unless
        ``require_homed`` is False, in which case angles are relative to the power-on
        position.  A target beyond :data:`MAX_MOVE_DEG` or not finite is refused
        (:class:`LimitError`) before anything is sent."""
        check_move_angle(angle_deg, MAX_MOVE_DEG)
        self._check_usable()
        self._raise_pending_fault()
        st = self.status()
        if not st.homed:
            if self.cfg.require_homed:
                raise StageNotHomed("the K10CR1 is not homed: absolute angles mean nothing "
                                    "before home() (set require_homed=False to move relative "
                                    "to the power-on position)")
            _log.warning("moving an unhomed K10CR1: %.3f deg is relative to the power-on "
                         "position", angle_deg)
        target_deg = plan_counter_target(st.counter_deg, angle_deg,
                                         direction=direction or self.cfg.direction,
                                         angle_sign=self.cfg.angle_sign,
                                         max_counter_deg=self.cfg.max_counter_deg)
        counts = apt.deg_to_counts(target_deg)
        if timeout is None:
            timeout = self.move_timeout_s(abs(target_deg - st.counter_deg))
        since = self._seq
        self._write(apt.move_absolute(counts))
        t_cmd = time.monotonic()
        self._pending_move = (counts, since, t_cmd, timeout)
        if not wait:
            return normalize_deg(self.cfg.angle_sign * target_deg)
        return self.wait_move()

    def wait_move(self) -> float:
        """Wait for the move started by :meth:`move_to` and return the final angle [deg]."""
        if self._pending_move is None:
            return self.status().position_deg
        counts, since, t_cmd, timeout = self._pending_move
        try:
            with self._waiting():
                st = self._wait_motion("move", since, t_cmd, timeout, target_counts=counts)
        finally:
            self._pending_move = None
        return st.position_deg

    def stop(self, immediate: bool = False, timeout: Optional[float] = None) -> StageStatus:
        """MOVE_STOP (profiled unless ``immediate``) and wait for MOVE_STOPPED or an idle
        status.  Raises DeviceTimeout when the stage does not stop within ``timeout``."""
        self._check_usable()
        timeout = self.cfg.stop_timeout_s if timeout is None else timeout
        st = self._stop_and_wait(timeout, immediate=immediate)
        if st is None:
            raise DeviceTimeout(f"K10CR1 did not confirm the stop within {timeout:.1f} s")
        self._pending_move = None
        return st

    def _safe_stop(self) -> None:
        try:
            self._write(apt.move_stop())
        except DeviceError:
            pass

    def _stop_and_wait(self, timeout: float, immediate: bool = False) -> Optional[StageStatus]:
        with self._waiting():
            since = self._seq
            self._write(apt.move_stop(immediate=immediate))
            t0 = time.monotonic()
            deadline = t0 + timeout
            next_poll = t0 + 0.05
            cursor = since
            saw_motion = False
            while True:
                now = time.monotonic()
                if now >= deadline:
                    return None
                if now >= next_poll:
                    self._write(apt.req_status_update())
                    next_poll = now + self.cfg.poll_interval_s
                msgs, cursor = self._next_messages(cursor, min(deadline, next_poll) - now,
                                                   faults=False)
                for m in msgs:
                    if not isinstance(m, _STATUS_TYPES):
                        continue
                    if isinstance(m, apt.MoveStopped):
                        return self._make_status(m.position, m.status_bits)
                    if m.status_bits & apt.STATUS_ANY_MOTION:
                        saw_motion = True
                    elif saw_motion or time.monotonic() - t0 >= _STALE_S:
                        # an idle status is trusted after a moving one (the stream keeps the
                        # device's order) or once any status sent before the stop has landed
                        return self._make_status(m.position, m.status_bits)

    def _wait_motion(self, kind: str, since: int, t_cmd: float, timeout: float,
                     target_counts: int) -> StageStatus:
        """Wait for a home or a move to end; see the module docstring for the rules."""
        tol = self.cfg.tolerance_deg * apt.COUNTS_PER_DEG
        grace = self.cfg.stopped_grace_s
        deadline = t_cmd + timeout
        next_poll = t_cmd + min(self.cfg.poll_interval_s, 0.1)
        cursor = since
        saw_motion = False
        idle_since: Optional[float] = None
        last: Optional[StageStatus] = None
        while True:
            now = time.monotonic()
            if now >= deadline:
                self._abort_timeout(kind, timeout, last)
            if now >= next_poll:
                self._write(apt.req_status_update())
                next_poll = now + self.cfg.poll_interval_s
            try:
                msgs, cursor = self._next_messages(cursor, min(deadline, next_poll) - now)
            except StageFault:
                self._safe_stop()
                raise
            for m in msgs:
                if kind == "home" and isinstance(m, apt.MoveHomed):
                    return self._completed("message", self._status_after_homed())
                if not isinstance(m, _STATUS_TYPES):
                    continue
                st = self._make_status(m.position, m.status_bits)
                last = st
                now = time.monotonic()
                if st.motion_error:
                    self._safe_stop()
                    raise DeviceFault(f"K10CR1 motion error (status bit 0x4000) during {kind} "
                                      f"at {st.counter_deg:.3f} deg (target "
                                      f"{apt.counts_to_deg(target_counts):.3f} deg)")
                if st.moving:
                    saw_motion = True
                    idle_since = None
                    continue
                at_target = abs(m.position - target_counts) <= tol
                if kind == "move" and at_target:
                    return self._completed(
                        "message" if isinstance(m, apt.MoveCompleted) else "status", st)
                if (kind == "home" and at_target and st.homed
                        and (saw_motion or now - t_cmd >= grace)):
                    return self._completed("status", st)
                if kind == "move" and isinstance(m, apt.MoveCompleted):
                    _log.debug("MOVE_COMPLETED at %.4f deg not accepted (target %.4f deg)",
                               st.counter_deg, apt.counts_to_deg(target_counts))
                if idle_since is None:
                    idle_since = now
                elif now - idle_since >= grace and now - t_cmd >= grace:
                    raise DeviceFault(
                        f"K10CR1 {kind} ended off target: idle at {st.counter_deg:.3f} deg, "
                        f"target {apt.counts_to_deg(target_counts):.3f} deg"
                        + ("" if saw_motion else " (the command was not carried out)")
                        + ("" if kind == "move" or st.homed else ", not homed"))

    def _status_after_homed(self) -> StageStatus:
        try:
            return self._status_request()
        except DeviceTimeout:
            with self._cond:
                last = self._last_status
            counts, bits = (last[0], last[1]) if last else (0, 0)
            return self._make_status(counts, bits | apt.STATUS_HOMED)

    def _completed(self, source: str, st: StageStatus) -> StageStatus:
        self.last_completion = source
        self.completions[source] += 1
        return st

    def _abort_timeout(self, kind: str, timeout: float, last: Optional[StageStatus]) -> None:
        where = f" (last seen at {last.counter_deg:.3f} deg)" if last else ""
        _log.error("K10CR1 %s did not finish within %.1f s%s: sending MOVE_STOP", kind,
                   timeout, where)
        stopped = self._stop_and_wait(self.cfg.stop_timeout_s)
        raise DeviceTimeout(f"K10CR1 {kind} did not finish within {timeout:.1f} s{where}; "
                            f"MOVE_STOP sent" + ("" if stopped else ", stop not confirmed"))


# ---------------------------------------------------------------------------------------------
# URLs
# ---------------------------------------------------------------------------------------------
_KINDS = {"float": float, "int": int, "bool": bool, "str": str}


def config_from_query(query, config: Optional[StageConfig], overrides) -> StageConfig:
    """``config`` (default: :class:`StageConfig`) with the :class:`StageConfig` fields named
    in ``query`` and then ``overrides`` replaced; LimitError (a ValueError) for any other
    key or a value of the wrong type."""
    types = {f.name: _KINDS.get(str(f.type), str) for f in dataclasses.fields(StageConfig)}
    unknown = [k for k in query if k not in types]
    if unknown:
        raise LimitError(f"unknown parameter(s) {', '.join(sorted(unknown))}")
    try:
        values = {key: query_value(query, key, types[key]) for key in query}
    except ValueError as e:
        raise LimitError(str(e)) from None
    for key, v in overrides.items():
        if key not in types:
            raise LimitError(f"unknown stage setting {key!r}")
        values[key] = v
    base = config if config is not None else StageConfig()
    return dataclasses.replace(base, **values)


def open_serial(url: str, location: str, query, config: Optional[StageConfig] = None,
                **overrides) -> K10CR1:
    """``serial:///dev/ttyUSB0`` (a port path) or ``serial://55000123`` (the USB serial
    number of the FTDI port, found with serial.tools.list_ports at each open)."""
    cfg = config_from_query(query, config, overrides)
    if not location:
        raise DeviceNotFound(f"{url}: no port path or serial number")
    if location.isdigit():
        return K10CR1(serial_number=location, config=cfg, url=url)
    return K10CR1(port=location, config=cfg, url=url)


#: the stage transports of this module, by URL scheme (:mod:`politof_node.devices.registry`)
URL_SCHEMES = {"serial": open_serial}


__all__ = ["K10CR1", "StageStatus", "StageConfig", "StageInfo", "ReconnectReport",
           "StageFault", "StageNotHomed", "open_serial", "config_from_query", "find_port", "normalize_deg", "plan_counter_target", "COUNTER_OVERFLOW_DEG"]
