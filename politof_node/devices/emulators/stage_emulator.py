"""A Thorlabs K10CR1 emulator that speaks APT bytes on a pseudo-terminal.

The emulator holds the master side of ``os.openpty()`` in a thread; the real driver opens
the slave path with pyserial exactly as it opens ``/dev/ttyUSB0`` (PLATFORM.md: pyserial
accepts a pty slave with ``rtscts=True``).  A stable symlink named like a udev
``/dev/serial/by-id`` entry (:attr:`K10CR1Emulator.port`) follows the emulator across
:meth:`~K10CR1Emulator.unplug` / :meth:`~K10CR1Emulator.replug`, as the by-id link of a real
FTDI device does.
The link lives in a directory of its own under the temp dir that records the owning
process's pid; each new emulator first removes the directories of processes that died
without closing theirs (:func:`remove_stale_dirs`: a ``kill -9`` of the driver).

Model (units: degrees, seconds of *emulated* time, APT units on the wire):

- trapezoidal, acceleration-limited motion at the velocity parameters (clamped to the
  K10CR1's 10 deg/s and 20 deg/s^2), re-planned from the current position and velocity
  when a new move arrives mid-move; profiled and immediate stop;
- the counter is the mount angle relative to the power-on position until homing; homing
  runs in reverse at the home velocity to the home switch (plus the offset distance) and
  then sets the counter to 0 there; the counter never wraps at 360 deg and is reported as
  an i32 (it would overflow after about 43 turns, like the device's);
- periodic MOT_GET_STATUSUPDATE (20 bytes) after HW_START_UPDATEMSGS, about 10 Hz of real
  time; a reply to every request of the stepper controllers' message list [APT p.266-267]
  plus the status requests (docs/STAGE.md has the table): HW_REQ_INFO (model "K10CR1"),
  REQ_CHANENABLESTATE, REQ_POSCOUNTER, REQ_ENCCOUNTER, REQ_VELPARAMS, REQ_JOGPARAMS,
  REQ_POWERPARAMS, REQ_GENMOVEPARAMS, REQ_MOVERELPARAMS, REQ_MOVEABSPARAMS, REQ_HOMEPARAMS,
  REQ_LIMSWITCHPARAMS, REQ_STATUSUPDATE, REQ_DCSTATUSUPDATE, REQ_STATUSBITS and the
  control-panel REQ_AVMODES / POTPARAMS / BUTTONPARAMS; each SET stores what the matching
  REQ returns and the moves use (short MOVE_ABSOLUTE / MOVE_RELATIVE, MOVE_JOG in single-step
  or continuous mode, MOVE_VELOCITY, backlash on reverse moves); no reply to
  SET_CHANENABLESTATE, IDENTIFY or SET_EEPROMPARAMS;
- status bits [APT p.95, p.97-98]: 0x100 (motor connected) always, 0x80000000 while the
  channel is enabled, 0x2000 (settled) when idle and enabled, 0x10 / 0x20 while moving
  (0x40 / 0x80 while jogging) in the direction of the motion, 0x200 while homing, 0x400 once
  homed, 0x4000 after a motion error;

Quirks of the real device, each switchable (HARDWARE.md "Known traps"):

- after ``keepalive_limit`` (50) status-type messages (periodic status, MOVE_COMPLETED,
  MOVE_HOMED, MOVE_STOPPED) without MOT_ACK_DCSTATUSUPDATE, those messages stop [APT p.98];
  replies to explicit requests still come (``keepalive_blocks_replies`` to stop them too);
- MOVE_HOMED is sent with probability ``homed_message_probability`` (the homed bit 0x400
  is always set);
- home parameters read back as lost (home velocity 0) after power-on when
  ``lose_home_params`` is set, so homing without writing them first never ends;
- a MOVE_HOME within ``enable_settle_s`` of enabling the channel is ignored.  Where this
  comes from: HARDWARE.md's trap "after enabling the channel wait ~1 s before homing",
  collected from public drivers' issue trackers; no document or measurement here says what
  the device does with an early MOVE_HOME, so ignoring it is an *inferred* model, not an
  observed behaviour.  It applies only after an actual disabled -> enabled transition: an
  enable sent to a channel that is already enabled (the power-on state) changes nothing;
- absolute moves before homing are relative to the power-on position.

Faults on demand: :meth:`unplug` (the pty closes, reads fail), :meth:`freeze` (stops
answering), :meth:`inject_garbage` / ``garbage_probability``, :meth:`trigger_motion_error`
(bit 0x4000, motion stops), :meth:`stall` (the move never completes, no MOVE_COMPLETED),
:meth:`send_error` (HW_RICHRESPONSE / HW_RESPONSE).

``time_scale`` runs the emulated physics faster than real time (1.0: real timing); message
timing (status period, keepalive counting) stays in real time, as it is a property of the
link, not of the motor.
"""
from __future__ import annotations

import logging
import math
import os
import random
import select
import shutil
import struct
import tempfile
import threading
import time
import tty
from collections import Counter, deque
from dataclasses import dataclass, fields, replace
from typing import Deque, List, Optional, Tuple

from .. import apt
from ..apt import MAX_ACCELERATION_DEG_S2, MAX_VELOCITY_DEG_S
from .simworld import get_world

_log = logging.getLogger(__name__)

DEFAULT_SERIAL = 55000123       #: serial numbers of K10CR1 units start with 55
_ENDLESS_DEG = 1.0e7            #: target distance of moves that only MOVE_STOP ends [deg]
#: control-panel SET ids and their data lengths [APT p.68-74]; REQ = SET + 1, GET = SET + 2
_PANEL_SETS = {apt.MOT_SET_AVMODES: 4, apt.MOT_SET_POTPARAMS: 26, apt.MOT_SET_BUTTONPARAMS: 16}


# ---------------------------------------------------------------------------------------------
# Motion profiles
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Segment:
    t0: float   # start [s, emulated]
    dur: float  # duration [s]
    x0: float   # position at start [deg]
    v0: float   # velocity at start [deg/s]
    a: float    # constant acceleration [deg/s^2]

    def state(self, t: float) -> Tuple[float, float]:
        tau = min(max(t - self.t0, 0.0), self.dur)
        return self.x0 + self.v0 * tau + 0.5 * self.a * tau * tau, self.v0 + self.a * tau


class Profile:
    """Piecewise constant-acceleration motion ending at rest at ``x_end`` (deg)."""

    def __init__(self, segments: List[_Segment], t_end: float, x_end: float, direction: int):
        self.segments = segments
        self.t_end = t_end
        self.x_end = x_end
        self.direction = direction  # +1 / -1 / 0: sign of the motion, for the status bits

    @classmethod
    def rest(cls, t: float, x: float) -> "Profile":
        return cls([], t, x, 0)

    def state(self, t: float) -> Tuple[float, float]:
        """(position [deg], velocity [deg/s]) at emulated time ``t``."""
        if t >= self.t_end or not self.segments:
            return self.x_end, 0.0
        for seg in self.segments:
            if t < seg.t0 + seg.dur:
                return seg.state(t)
        return self.x_end, 0.0

    def done(self, t: float) -> bool:
        return t >= self.t_end


def plan_move(t0: float, x0: float, v0: float, target: float, vmax: float, acc: float) -> Profile:
    """Time-optimal trapezoid from (x0 [deg], v0 [deg/s]) to rest at ``target`` [deg].

    Brakes first when moving away from the target or too fast to stop before it."""
    segs: List[_Segment] = []
    t, x, v = t0, x0, v0
    eps = 1e-12
    if abs(target - x) < 1e-9 and abs(v) < eps:
        return Profile.rest(t0, target)
    if abs(v) > eps:
        sv = 1.0 if v > 0 else -1.0
        d = target - x
        if sv * d < 0 or v * v / (2 * acc) > abs(d) + 1e-9:
            dur = abs(v) / acc
            segs.append(_Segment(t, dur, x, v, -sv * acc))
            x += v * dur / 2
            t += dur
            v = 0.0
    d = target - x
    if abs(d) < 1e-9:
        return Profile(segs, t, target, int(math.copysign(1, v0)) if segs else 0)
    s = 1.0 if d > 0 else -1.0
    w, dist = abs(v), abs(d)
    if w > vmax:  # slower limit than the current speed: come down to it first
        dur = (w - vmax) / acc
        dd = (w + vmax) / 2 * dur
        segs.append(_Segment(t, dur, x, s * w, -s * acc))
        x += s * dd
        t += dur
        dist -= dd
        w = vmax
    vp = math.sqrt(max((2 * acc * dist + w * w) / 2.0, 0.0))
    if vp <= vmax:
        t1 = (vp - w) / acc
        segs.append(_Segment(t, t1, x, s * w, s * acc))
        x += s * (w + vp) / 2 * t1
        t += t1
        t3 = vp / acc
        segs.append(_Segment(t, t3, x, s * vp, -s * acc))
        t += t3
    else:
        t1 = (vmax - w) / acc
        d1 = (w + vmax) / 2 * t1
        t3 = vmax / acc
        d3 = vmax * t3 / 2
        t2 = max(dist - d1 - d3, 0.0) / vmax
        segs.append(_Segment(t, t1, x, s * w, s * acc))
        x += s * d1
        t += t1
        segs.append(_Segment(t, t2, x, s * vmax, 0.0))
        x += s * vmax * t2
        t += t2
        segs.append(_Segment(t, t3, x, s * vmax, -s * acc))
        t += t3
    return Profile(segs, t, target, int(s))


def _fields(msg: apt.Message) -> dict:
    """The data fields of a message, to rebuild it as the matching GET."""
    return {f.name: getattr(msg, f.name) for f in fields(msg)}


def _wrap_i32(n: int) -> int:
    return ((n + 2 ** 31) % 2 ** 32) - 2 ** 31


# ---------------------------------------------------------------------------------------------
# The emulator
# ---------------------------------------------------------------------------------------------
DIR_PREFIX = "k10cr1-emu-"      #: emulator directories (the port link) under the temp dir
OWNER_FILE = "owner.pid"        #: in each: the pid of the process whose emulator it is


def _new_dir() -> str:
    """A fresh emulator directory under the temp dir, with this process's pid recorded."""
    d = tempfile.mkdtemp(prefix=DIR_PREFIX)
    with open(os.path.join(d, OWNER_FILE), "w") as f:
        f.write(f"{os.getpid()}\n")
    return d


def _pid_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:        # another user's process
        return True
    return True


def remove_stale_dirs(tmp: Optional[str] = None) -> List[str]:
    """Remove the emulator directories under ``tmp`` (default: the temp dir) whose owning
    process no longer runs: what a process killed before :meth:`K10CR1Emulator.close` (a
    ``kill -9`` of the driver) leaves.  A directory without a readable pid, or of a running
    process, stays.  Returns the paths removed."""
    tmp = tmp or tempfile.gettempdir()
    try:
        names = sorted(n for n in os.listdir(tmp) if n.startswith(DIR_PREFIX))
    except OSError:
        return []
    removed = []
    for name in names:
        d = os.path.join(tmp, name)
        if os.path.islink(d) or not os.path.isdir(d):
            continue
        try:
            with open(os.path.join(d, OWNER_FILE)) as f:
                pid = int(f.read().strip())
        except (OSError, ValueError):
            continue
        if pid <= 0 or pid == os.getpid() or _pid_running(pid):
            continue
        shutil.rmtree(d, ignore_errors=True)
        if not os.path.lexists(d):
            _log.info("removed stale emulator directory %s (its process %d is gone)", d, pid)
            removed.append(d)
    return removed


class K10CR1Emulator:
    """An emulated K10CR1 on a pseudo-terminal; see the module docstring for the model.

    Parameters (angles in degrees, times in seconds):
        serial_number: reported by HW_GET_INFO and used in the by-id link name.
        time_scale: emulated seconds per real second for the motion (>= 1 speeds tests up).
        power_on_angle_deg: physical mount angle at power-on (None: drawn from ``seed``).
        home_switch_deg: physical angle of the home switch.
        homed: start already homed (the counter then reads the physical angle - switch).
        enabled: channel enabled at power-on (the real default; False makes the host's first
            enable a transition).
        homed_message_probability: chance that MOVE_HOMED is sent after a homing.
        keepalive_limit: status-type messages sent without a keepalive before they stop.
        keepalive_blocks_replies: the limit also silences replies to requests.
        status_period_s: real-time period of the periodic status updates.
        lose_home_params: home velocity reads 0 after power-on until written.
        enable_settle_s: emulated time after a disabled -> enabled transition during which
            MOVE_HOME is ignored.
        garbage_probability: chance of random bytes before each outgoing frame.
        replug_keeps_homing: :meth:`replug` keeps the homing (cable only) instead of
            modelling a power cycle.
        moving_bits: "direction" (0x10 forward, 0x20 reverse) or "both" (both bits while
            moving, as QMI reports for some units).
        stall: every move stalls (never completes) until cleared with ``stall(False)``.
        world: name of the simulated world whose stage angle this emulator provides.
        seed: random seed for the power-on angle, garbage and MOVE_HOMED drop.
    """

    def __init__(self, serial_number: int = DEFAULT_SERIAL, *, time_scale: float = 1.0,
                 power_on_angle_deg: Optional[float] = None, home_switch_deg: float = 0.0,
                 homed: bool = False, enabled: bool = True,
                 homed_message_probability: float = 1.0, keepalive_limit: int = 50,
                 keepalive_blocks_replies: bool = False, status_period_s: float = 0.1,
                 lose_home_params: bool = True, enable_settle_s: float = 1.0,
                 garbage_probability: float = 0.0, replug_keeps_homing: bool = False,
                 moving_bits: str = "direction", stall: bool = False,
                 world: Optional[str] = None, seed: int = 0,
                 firmware: Tuple[int, int, int] = (3, 0, 10)):
        if time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        if moving_bits not in ("direction", "both"):
            raise ValueError("moving_bits must be 'direction' or 'both'")
        self.serial_number = int(serial_number)
        self.firmware = tuple(firmware)
        self.time_scale = float(time_scale)
        self.home_switch_deg = float(home_switch_deg)
        self.homed_message_probability = float(homed_message_probability)
        self.keepalive_limit = int(keepalive_limit)
        self.keepalive_blocks_replies = bool(keepalive_blocks_replies)
        self.status_period_s = float(status_period_s)
        self.lose_home_params = bool(lose_home_params)
        self.enable_settle_s = float(enable_settle_s)
        self.garbage_probability = float(garbage_probability)
        self.replug_keeps_homing = bool(replug_keeps_homing)
        self.moving_bits = moving_bits
        self.world = world
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._wlock = threading.Lock()
        self._stop_evt = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self._thread: Optional[threading.Thread] = None
        self._master: Optional[int] = None
        self._slave: Optional[int] = None
        remove_stale_dirs()
        self._dir = _new_dir()
        self.port = os.path.join(
            self._dir, f"usb-Thorlabs_Kinesis_K10CR1_Rotary_Stage_{self.serial_number}-if00-port0")
        self.pty_path: Optional[str] = None
        self._frozen = False
        self._plugged = False
        self._unpacker = apt.Unpacker(dests=(apt.USB_UNIT,), sources=(apt.HOST,),
                                      on_error=self._on_protocol_error)
        # statistics for tests and diagnostics
        self.rx_counts: Counter = Counter()   # host messages received, by id
        self.tx_counts: Counter = Counter()   # messages sent, by id
        self.suppressed: Counter = Counter()  # status-type messages withheld, by id
        self.ignored: Counter = Counter()     # commands ignored, by reason
        self.rx_log: Deque[Tuple[float, int]] = deque(maxlen=4096)  # (monotonic, id)
        self.tx_log: Deque[Tuple[float, int]] = deque(maxlen=4096)
        self.protocol_errors = 0
        self.dropped_bytes = 0
        self.garbage_bytes_sent = 0
        # physical state
        t = self._emu_now_raw()
        if power_on_angle_deg is None:
            power_on_angle_deg = self._rng.uniform(0.0, 360.0)
        self._profile = Profile.rest(t, float(power_on_angle_deg))
        self._power_on(t, keep_position=True)
        self._homed = False
        if homed:
            self._homed = True
            self._zero = self.home_switch_deg
        self._enabled = bool(enabled)
        self._stall_always = bool(stall)

    # -- clock ----------------------------------------------------------------------------------
    _real0 = None

    def _emu_now_raw(self) -> float:
        if self._real0 is None:
            self._real0 = time.monotonic()
            self._emu0 = 0.0
        return self._emu0 + (time.monotonic() - self._real0) * self.time_scale

    # -- power-on state -------------------------------------------------------------------------
    def _power_on(self, t: float, keep_position: bool) -> None:
        x, _ = self._profile.state(t)
        self._profile = Profile.rest(t, x)
        self._mode: Optional[str] = None     # "move" | "home" | "stop" | None
        self._zero = x                       # counter reads 0 at the power-on position
        self._homed = False
        self._enabled = True
        self._enabled_at = -1e9
        self._motion_error = False
        self._stalled = False
        self._stall_at: Optional[float] = None
        self._error_at: Optional[float] = None
        self._stall_next = False
        self._error_next = False
        self._updates_on = False
        self._next_status = 0.0
        self._unacked = 0
        self._eom_suspended = False
        self._vel = (0, apt.deg_s2_to_apt_acceleration(10.0), apt.deg_s_to_apt_velocity(10.0))
        home_vel = 0 if self.lose_home_params else apt.deg_s_to_apt_velocity(5.0)
        self._home = (apt.HOME_DIR_REVERSE, apt.HOME_LIMIT_REVERSE, home_vel, 0)
        # parameters a host can set and read back; power-on values are this emulator's
        # choice (the K10CR1's factory values are not known here), except the phase powers,
        # which are the APTServer defaults the document quotes [APT p.44]
        self._jog = apt.GetJogParams(
            jog_mode=apt.JOG_SINGLE_STEP, step_size=apt.deg_to_counts(5.0),
            acceleration=apt.deg_s2_to_apt_acceleration(10.0),
            max_velocity=apt.deg_s_to_apt_velocity(5.0), stop_mode=apt.STOP_PROFILED)
        self._power = apt.GetPowerParams(rest_factor=5, move_factor=30)
        self._limits_sw = apt.GetLimSwitchParams(
            cw_hard_limit=0x01, ccw_hard_limit=0x04, soft_limit_mode=0x81)
        self._backlash = 0          # [microsteps]; applied on reverse moves
        self._rel_distance = 0      # [microsteps] for the short MOVE_RELATIVE
        self._abs_position = 0      # [microsteps] for the short MOVE_ABSOLUTE
        self._enc_count = 0         # no encoder on the K10CR1: a stored value
        self._panel = {}            # control-panel settings: GET id -> data packet
        self._pending_target: Optional[float] = None  # second leg of a backlash move [deg]

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> "K10CR1Emulator":
        """Create the pty, start the thread and register with the simulated world."""
        with self._lock:
            if self._thread is not None:
                return self
            self._open_pty()
            self._thread = threading.Thread(target=self._run, name=f"k10cr1-emu-{self.serial_number}",
                                            daemon=True)
            self._thread.start()
        if self.world is not None:
            get_world(self.world).register_stage(self.physical_angle_deg)
        _log.info("K10CR1 emulator %d on %s (%s), time_scale %.3g", self.serial_number,
                  self.port, self.pty_path, self.time_scale)
        return self

    def close(self) -> None:
        """Stop the thread and remove the pty and its link (safe to call twice)."""
        self._stop_evt.set()
        self._wake()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=2.0)
        with self._lock:
            self._close_pty()
            for fd in (self._wake_r, self._wake_w):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._wake_r = self._wake_w = -1
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> "K10CR1Emulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line discipline before the driver configures the port
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.pty_path = os.ttyname(slave)
        try:
            os.unlink(self.port)
        except FileNotFoundError:
            pass
        os.symlink(self.pty_path, self.port)
        self._unpacker.clear()
        self._plugged = True

    def _close_pty(self) -> None:
        self._plugged = False
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        try:
            os.unlink(self.port)
        except (FileNotFoundError, OSError):
            pass

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except (OSError, ValueError):
            pass

    # -- faults and the cable -------------------------------------------------------------------
    def unplug(self, power_loss: bool = False) -> None:
        """Pull the cable: the pty closes, the driver's reads and writes fail.

        The K10CR1 has its own supply, so a move in progress goes on to its end unless
        ``power_loss`` stops it at once."""
        with self._lock:
            t = self._emu_now_raw()
            self._advance(t)
            if power_loss:
                self._halt(t)
            self._close_pty()
        _log.info("emulator %d unplugged%s", self.serial_number, " (power lost)" if power_loss else "")

    def replug(self, keep_homing: Optional[bool] = None) -> None:
        """Plug the cable back in: a new pty behind the same :attr:`port` link.

        Unless ``keep_homing`` (default: the ``replug_keeps_homing`` flag) the replug is a
        power cycle: motion stops, homing, velocity and home parameters are lost and the
        counter restarts at 0 where the mount stands."""
        if keep_homing is None:
            keep_homing = self.replug_keeps_homing
        with self._lock:
            if self._plugged:
                self._close_pty()
            t = self._emu_now_raw()
            self._advance(t)
            if not keep_homing:
                self._power_on(t, keep_position=True)
            else:
                self._updates_on = False
                self._unacked = 0
            self._frozen = False
            self._open_pty()
        self._wake()
        _log.info("emulator %d replugged on %s (%s)", self.serial_number, self.pty_path,
                  "homing kept" if keep_homing else "power cycle, homing lost")

    def set_updates(self, on: bool = True) -> None:
        """Switch the periodic status on or off as HW_START/STOP_UPDATEMSGS would (e.g. as
        a previous host session left them)."""
        with self._lock:
            self._updates_on = bool(on)
            self._next_status = time.monotonic()
        self._wake()

    @property
    def plugged(self) -> bool:
        return self._plugged

    def freeze(self, frozen: bool = True) -> None:
        """Stop answering (bytes are read and dropped) while the pty stays open."""
        with self._lock:
            self._frozen = bool(frozen)

    def inject_garbage(self, data: Optional[bytes] = None, n: int = 32) -> bytes:
        """Write ``data`` (default: ``n`` random bytes) into the stream now."""
        if data is None:
            data = bytes(self._rng.getrandbits(8) for _ in range(n))
        with self._lock:
            self._write_raw(data)
            self.garbage_bytes_sent += len(data)
        return data

    def trigger_motion_error(self, on_next_move: bool = False) -> None:
        """Set the motion-error bit 0x4000 and stop the motor abruptly (now, or part-way
        through the next move).  The bit clears at the next move or home command."""
        with self._lock:
            if on_next_move:
                self._error_next = True
                return
            t = self._emu_now_raw()
            self._advance(t)
            self._halt(t)
            self._motion_error = True

    def stall(self, on: bool = True, always: bool = False) -> None:
        """Make the current (or next) move stall part-way: moving bits stay set, the
        position stops changing, no MOVE_COMPLETED.  A MOVE_STOP ends it.  ``always``
        stalls every move until ``stall(False)``."""
        with self._lock:
            if not on:
                self._stall_always = False
                self._stall_next = False
                return
            if always:
                self._stall_always = True
            t = self._emu_now_raw()
            self._advance(t)
            if self._mode in ("move", "home"):
                self._stall_at = t
                self._advance(t)
            else:
                self._stall_next = True

    def send_error(self, code: int = 0x0011, notes: str = "Hardware Time Out Error",
                   rich: bool = True, msg_ident: int = 0) -> None:
        """Send HW_RICHRESPONSE (or the plain HW_RESPONSE) as an unsolicited error [APT p.23-24]."""
        with self._lock:
            msg = (apt.HwRichResponse(msg_ident=msg_ident, code=code, notes=notes) if rich
                   else apt.HwResponse(code=code))
            self._send(msg, status_type=False)

    # -- observation (any thread) ---------------------------------------------------------------
    def physical_angle_deg(self) -> float:
        """Physical mount angle [deg] in [0, 360), for the simulated world."""
        with self._lock:
            x, _ = self._state_now()
            return x % 360.0

    def position_deg(self) -> float:
        """The device counter as an angle [deg] (not wrapped)."""
        with self._lock:
            x, _ = self._state_now()
            return x - self._zero

    def is_moving(self) -> bool:
        with self._lock:
            self._advance(self._emu_now_raw())
            return self._mode is not None

    @property
    def homed(self) -> bool:
        with self._lock:
            self._advance(self._emu_now_raw())
            return self._homed

    @property
    def motion_error(self) -> bool:
        with self._lock:
            return self._motion_error

    @property
    def updates_on(self) -> bool:
        return self._updates_on

    def status_bits(self) -> int:
        with self._lock:
            self._advance(self._emu_now_raw())
            return self._bits()

    def velocity_params_deg(self) -> Tuple[float, float]:
        """(max velocity [deg/s], acceleration [deg/s^2]) as stored."""
        with self._lock:
            return (apt.apt_velocity_to_deg_s(self._vel[2]),
                    apt.apt_acceleration_to_deg_s2(self._vel[1]))

    def home_params(self) -> Tuple[int, int, float, float]:
        """(direction, limit switch, velocity [deg/s], offset [deg]) as stored."""
        with self._lock:
            d, lim, v, off = self._home
            return d, lim, apt.apt_velocity_to_deg_s(v), apt.counts_to_deg(off)

    # -- internals: state -----------------------------------------------------------------------
    def _state_now(self) -> Tuple[float, float]:
        t = self._emu_now_raw()
        self._advance(t)
        return self._profile.state(t)

    def _counts(self, x: float) -> int:
        return _wrap_i32(int(round((x - self._zero) * apt.COUNTS_PER_DEG)))

    def _limits(self) -> Tuple[float, float]:
        vmax = min(apt.apt_velocity_to_deg_s(self._vel[2]), MAX_VELOCITY_DEG_S)
        acc = min(apt.apt_acceleration_to_deg_s2(self._vel[1]), MAX_ACCELERATION_DEG_S2)
        return vmax, acc

    def _bits(self) -> int:
        bits = apt.STATUS_MOTOR_CONNECTED  # the motor is built into the mount [APT p.95]
        if self._enabled:
            bits |= apt.STATUS_ENABLED
        if self._homed:
            bits |= apt.STATUS_HOMED
        if self._motion_error:
            bits |= apt.STATUS_MOTION_ERROR
        if self._mode is not None:
            fwd, rev = ((apt.STATUS_JOGGING_FWD, apt.STATUS_JOGGING_REV) if self._mode == "jog"
                        else (apt.STATUS_MOVING_FWD, apt.STATUS_MOVING_REV))
            if self.moving_bits == "both":
                bits |= fwd | rev
            elif self._profile.direction >= 0:
                bits |= fwd
            else:
                bits |= rev
            if self._mode == "home":
                bits |= apt.STATUS_HOMING
        elif self._enabled:
            bits |= apt.STATUS_SETTLED
        return bits

    def _status(self, cls) -> apt.Message:
        x, _ = self._profile.state(self._emu_now_raw())
        return cls(chan=apt.CHAN1, position=self._counts(x), enc_count=self._enc_count,
                   status_bits=self._bits())

    def _dc_status(self) -> apt.GetDcStatusUpdate:
        """The DC-servo status layout [APT p.97], sent in answer to REQ_DCSTATUSUPDATE.

        Its velocity word has no documented scale for a stepper mount: sent as 0."""
        x, _ = self._profile.state(self._emu_now_raw())
        return apt.GetDcStatusUpdate(chan=apt.CHAN1, position=self._counts(x), velocity=0,
                                     status_bits=self._bits())

    def _halt(self, t: float) -> None:
        """Stop dead where the mount is (no message)."""
        x, _ = self._profile.state(t)
        self._profile = Profile.rest(t, x)
        self._mode = None
        self._stalled = False
        self._stall_at = self._error_at = None
        self._pending_target = None

    def _advance(self, t: float) -> None:
        """Bring the motion state up to emulated time ``t`` and send end-of-move messages."""
        if self._mode is None:
            return
        if self._stalled:
            return
        if self._error_at is not None and t >= self._error_at:
            self._halt(self._error_at)
            self._motion_error = True
            _log.info("emulator %d: motion error", self.serial_number)
            return
        if self._stall_at is not None and t >= self._stall_at:
            x, _ = self._profile.state(self._stall_at)
            direction = self._profile.direction
            self._profile = Profile([], float("inf"), x, direction)
            self._stalled = True
            self._stall_at = None
            _log.info("emulator %d: stalled at %.3f deg", self.serial_number, x - self._zero)
            return
        if not self._profile.done(t):
            return
        mode = self._mode
        self._mode = None
        x_end = self._profile.x_end
        self._profile = Profile.rest(self._profile.t_end, x_end)
        if mode == "move" and self._pending_target is not None:
            # backlash: the overshoot is done, now approach the target forwards
            target, self._pending_target = self._pending_target, None
            vmax, acc = self._limits()
            self._start_profile("move", target, vmax, acc, t_start=self._profile.t_end)
            self._advance(t)
            return
        if mode == "home":
            self._zero = x_end
            self._homed = True
            if self._rng.random() < self.homed_message_probability:
                self._send(apt.MoveHomed(chan=apt.CHAN1), status_type=True, end_of_move=True)
            else:
                self.suppressed["homed_dropped"] += 1
        elif mode in ("move", "jog", "velocity"):
            self._send(self._status(apt.MoveCompleted), status_type=True, end_of_move=True)
        elif mode == "stop":
            self._send(self._status(apt.MoveStopped), status_type=True, end_of_move=True)

    def _start_profile(self, mode: str, target_x: float, vmax: float, acc: float,
                       t_start: Optional[float] = None) -> None:
        """Plan a move to ``target_x`` [deg] from the state at ``t_start`` (default: now)."""
        t = self._emu_now_raw() if t_start is None else t_start
        if t_start is None:
            self._advance(t)
            self._pending_target = None
        x, v = self._profile.state(t)
        self._motion_error = False
        self._stall_at = self._error_at = None
        self._stalled = False
        if vmax <= 0 or acc <= 0:
            # zero velocity parameters (e.g. lost at power-off): the motor never gets anywhere
            self._profile = Profile([], float("inf"), x, 1 if target_x >= x else -1)
            self._mode = mode
            self._stalled = True
            self.ignored[f"{mode}_zero_velocity"] += 1
            return
        prof = plan_move(t, x, v, target_x, vmax, acc)
        self._profile = prof
        self._mode = mode
        if prof.t_end <= t:
            self._advance(t)
            return
        if self._stall_next or self._stall_always:
            self._stall_next = False
            self._stall_at = t + 0.4 * (prof.t_end - t)
        if self._error_next:
            self._error_next = False
            self._error_at = t + 0.4 * (prof.t_end - t)

    # -- internals: commands --------------------------------------------------------------------
    def _handle(self, msg: apt.Message) -> None:
        self.rx_counts[msg.msg_id] += 1
        self.rx_log.append((time.monotonic(), msg.msg_id))
        if self._frozen:
            return
        t = self._emu_now_raw()
        self._advance(t)
        reply = self._reply_to(msg)
        if reply is not None:
            self._send(reply)
        elif not (self._set_param(msg) or self._command(t, msg)):
            self.ignored[f"id_0x{msg.msg_id:04X}"] += 1

    def _reply_to(self, msg: apt.Message) -> Optional[apt.Message]:
        """The GET answering a request (with the request's channel), or None."""
        if isinstance(msg, apt.ReqInfo):
            return apt.HwInfo(serial_number=self.serial_number, model="K10CR1", hw_type=16,
                              firmware=self.firmware, notes="K10CR1 emulator",
                              hw_version=1, mod_state=0, n_channels=1)
        if isinstance(msg, apt.UnknownMessage):
            return self._panel_reply(msg)
        if not hasattr(msg, "chan"):
            return None
        chan = msg.chan
        x, _ = self._profile.state(self._emu_now_raw())
        if isinstance(msg, apt.ReqChanEnableState):
            return apt.GetChanEnableState(chan=chan, enable_state=apt.ENABLE if self._enabled
                                          else apt.DISABLE)
        if isinstance(msg, apt.ReqVelParams):
            vmin, acc, vmax = self._vel
            return apt.GetVelParams(chan=chan, min_velocity=vmin, acceleration=acc,
                                    max_velocity=vmax)
        if isinstance(msg, apt.ReqHomeParams):
            d, lim, v, off = self._home
            return apt.GetHomeParams(chan=chan, home_dir=d, limit_switch=lim, home_velocity=v,
                                     offset_distance=off)
        if isinstance(msg, apt.ReqStatusUpdate):
            return replace(self._status(apt.GetStatusUpdate), chan=chan)
        if isinstance(msg, apt.ReqDcStatusUpdate):
            return replace(self._dc_status(), chan=chan)
        if isinstance(msg, apt.ReqStatusBits):
            return apt.GetStatusBits(chan=chan, status_bits=self._bits())
        if isinstance(msg, apt.ReqPosCounter):
            return apt.GetPosCounter(chan=chan, position=self._counts(x))
        if isinstance(msg, apt.ReqEncCounter):
            return apt.GetEncCounter(chan=chan, enc_count=self._enc_count)
        if isinstance(msg, apt.ReqJogParams):
            return replace(self._jog, chan=chan)
        if isinstance(msg, apt.ReqPowerParams):
            return replace(self._power, chan=chan)
        if isinstance(msg, apt.ReqLimSwitchParams):
            return replace(self._limits_sw, chan=chan)
        if isinstance(msg, apt.ReqGenMoveParams):
            return apt.GetGenMoveParams(chan=chan, backlash=self._backlash)
        if isinstance(msg, apt.ReqMoveRelParams):
            return apt.GetMoveRelParams(chan=chan, distance=self._rel_distance)
        if isinstance(msg, apt.ReqMoveAbsParams):
            return apt.GetMoveAbsParams(chan=chan, position=self._abs_position)
        return None

    def _panel_reply(self, msg: apt.UnknownMessage) -> Optional[apt.Message]:
        """Control-panel settings (LED modes, pot, buttons) [APT p.68-74]: a SET stores its
        data packet, a REQ returns it as the GET (zeros with channel 1 before any SET)."""
        n = _PANEL_SETS.get(msg.msg_id - 1)
        if n is None or msg.data is not None:
            return None
        get_id = msg.msg_id + 1
        data = self._panel.get(get_id, struct.pack("<H", apt.CHAN1) + bytes(n - 2))
        return apt.UnknownMessage(raw_id=get_id, data=data)

    def _set_param(self, msg: apt.Message) -> bool:
        """Store what a SET message carries; True when ``msg`` was one."""
        if isinstance(msg, apt.UnknownMessage):
            if msg.data is None or len(msg.data) != _PANEL_SETS.get(msg.msg_id):
                return False
            self._panel[msg.msg_id + 2] = bytes(msg.data)
            return True
        if isinstance(msg, apt.SetVelParams):
            self._vel = (msg.min_velocity, max(msg.acceleration, 0), max(msg.max_velocity, 0))
        elif isinstance(msg, apt.SetHomeParams):
            self._home = (msg.home_dir, msg.limit_switch, max(msg.home_velocity, 0),
                          msg.offset_distance)
        elif isinstance(msg, apt.SetJogParams):
            self._jog = apt.GetJogParams(**_fields(msg))
        elif isinstance(msg, apt.SetPowerParams):
            self._power = apt.GetPowerParams(chan=msg.chan, rest_factor=msg.rest_factor,
                                             move_factor=msg.move_factor)
        elif isinstance(msg, apt.SetLimSwitchParams):
            self._limits_sw = apt.GetLimSwitchParams(**_fields(msg))
        elif isinstance(msg, apt.SetGenMoveParams):
            self._backlash = msg.backlash
        elif isinstance(msg, apt.SetMoveRelParams):
            self._rel_distance = msg.distance
        elif isinstance(msg, apt.SetMoveAbsParams):
            self._abs_position = msg.position
        elif isinstance(msg, apt.SetPosCounter):
            # the counter is redefined where the mount stands; nothing moves [APT p.36]
            x, _ = self._profile.state(self._emu_now_raw())
            self._zero = x - msg.position / apt.COUNTS_PER_DEG
        elif isinstance(msg, apt.SetEncCounter):
            self._enc_count = msg.enc_count
        elif isinstance(msg, (apt.SetEepromParams, apt.Identify)):
            pass  # saved to / flashed on the device: nothing to emulate, no reply [APT p.20, 75]
        else:
            return False
        return True

    def _command(self, t: float, msg: apt.Message) -> bool:
        """Carry out a command that has no reply; True when ``msg`` was one."""
        if isinstance(msg, apt.AckDcStatusUpdate):
            self._unacked = 0
        elif isinstance(msg, apt.StartUpdateMsgs):
            self._updates_on = True
            self._next_status = time.monotonic()
        elif isinstance(msg, apt.StopUpdateMsgs):
            self._updates_on = False
        elif isinstance(msg, apt.SetChanEnableState):
            self._cmd_enable(t, msg.enable_state)
        elif isinstance(msg, apt.MoveHome):
            self._cmd_home(t)
        elif isinstance(msg, apt.MoveAbsolute):
            position = self._abs_position if msg.position is None else msg.position
            self._cmd_move(self._zero + position / apt.COUNTS_PER_DEG)
        elif isinstance(msg, apt.MoveRelative):
            distance = self._rel_distance if msg.distance is None else msg.distance
            x, _ = self._profile.state(t)
            self._cmd_move(x + distance / apt.COUNTS_PER_DEG)
        elif isinstance(msg, apt.MoveJog):
            self._cmd_jog(t, msg.direction)
        elif isinstance(msg, apt.MoveVelocity):
            self._cmd_velocity(msg.direction)
        elif isinstance(msg, apt.MoveStop):
            self._cmd_stop(t, msg.stop_mode)
        elif isinstance(msg, apt.SuspendEndOfMoveMsgs):
            self._eom_suspended = True
        elif isinstance(msg, apt.ResumeEndOfMoveMsgs):
            self._eom_suspended = False
        else:
            return False
        return True

    def _cmd_enable(self, t: float, state: int) -> None:
        """MOD_SET_CHANENABLESTATE; no reply, the K10CR1 does not acknowledge [APT p.21].

        Only a disabled -> enabled transition starts the ``enable_settle_s`` window; an
        enable of a channel that is already enabled changes nothing."""
        if state == apt.ENABLE:
            if not self._enabled:
                self._enabled_at = t
            self._enabled = True
        elif state == apt.DISABLE:
            if self._mode is not None:
                self._halt(t)
            self._enabled = False

    def _cmd_home(self, t: float) -> None:
        if not self._enabled:
            self.ignored["home_disabled"] += 1
            return
        if t - self._enabled_at < self.enable_settle_s:
            self.ignored["home_too_soon_after_enable"] += 1
            _log.info("emulator %d: MOVE_HOME %.2f s after enabling ignored", self.serial_number,
                      t - self._enabled_at)
            return
        home_dir, _lim, vel, off = self._home
        x, _ = self._profile.state(t)
        home_x = self.home_switch_deg + apt.counts_to_deg(off)
        if home_dir == apt.HOME_DIR_FORWARD:
            target = x + ((home_x - x) % 360.0)
        else:
            target = x - ((x - home_x) % 360.0)
        self._homed = False
        _vmax, acc = self._limits()
        vhome = min(apt.apt_velocity_to_deg_s(vel), MAX_VELOCITY_DEG_S)
        self._start_profile("home", target, vhome, acc)

    def _cmd_move(self, target: float) -> None:
        """Absolute or relative move to ``target`` [deg, physical] at the velocity parameters.

        With a backlash distance set, a move in the reverse direction overshoots the target
        by it and approaches it forwards, with one MOVE_COMPLETED at the end (*inferred* from
        the APT description of backlash correction [APT p.46]; the default backlash is 0)."""
        if not self._enabled:
            self.ignored["move_disabled"] += 1
            return
        x, _ = self._profile.state(self._emu_now_raw())
        vmax, acc = self._limits()
        backlash = self._backlash / apt.COUNTS_PER_DEG
        if backlash > 0 and target < x:
            self._start_profile("move", target - backlash, vmax, acc)
            self._pending_target = target
        else:
            self._start_profile("move", target, vmax, acc)

    def _cmd_jog(self, t: float, direction: int) -> None:
        """MOVE_JOG [APT p.59]: one step of the jog step size (single-step mode) or a move
        until MOVE_STOP (continuous mode), at the jog velocity and acceleration."""
        if not self._enabled:
            self.ignored["jog_disabled"] += 1
            return
        sign = self._direction_sign(direction)
        if sign == 0:
            self.ignored["jog_bad_direction"] += 1
            return
        jog = self._jog
        vmax = min(apt.apt_velocity_to_deg_s(jog.max_velocity), MAX_VELOCITY_DEG_S)
        acc = min(apt.apt_acceleration_to_deg_s2(jog.acceleration), MAX_ACCELERATION_DEG_S2)
        x, _ = self._profile.state(t)
        if jog.jog_mode == apt.JOG_CONTINUOUS:
            target = x + sign * _ENDLESS_DEG
        else:
            target = x + sign * abs(jog.step_size) / apt.COUNTS_PER_DEG
        self._start_profile("jog", target, vmax, acc)

    def _cmd_velocity(self, direction: int) -> None:
        """MOVE_VELOCITY [APT p.60]: move at the velocity parameters until MOVE_STOP."""
        if not self._enabled:
            self.ignored["velocity_disabled"] += 1
            return
        sign = self._direction_sign(direction)
        if sign == 0:
            self.ignored["velocity_bad_direction"] += 1
            return
        x, _ = self._profile.state(self._emu_now_raw())
        vmax, acc = self._limits()
        self._start_profile("velocity", x + sign * _ENDLESS_DEG, vmax, acc)

    @staticmethod
    def _direction_sign(direction: int) -> int:
        """+1 for 0x01 (forward), -1 for 0x02 (reverse), 0 otherwise [APT p.59-60]."""
        return {apt.JOG_FORWARD: 1, apt.JOG_REVERSE: -1}.get(direction, 0)

    def _cmd_stop(self, t: float, mode: int) -> None:
        x, v = self._profile.state(t)
        if self._mode is None:
            self._send(self._status(apt.MoveStopped), status_type=True, end_of_move=True)
            return
        if self._mode == "home":
            self._homed = False
        self._pending_target = None
        _vmax, acc = self._limits()
        if mode == apt.STOP_IMMEDIATE or self._stalled or acc <= 0 or abs(v) < 1e-12:
            self._halt(t)
            self._send(self._status(apt.MoveStopped), status_type=True, end_of_move=True)
            return
        dur = abs(v) / acc
        s = 1.0 if v > 0 else -1.0
        seg = _Segment(t, dur, x, v, -s * acc)
        self._profile = Profile([seg], t + dur, x + v * dur / 2, int(s))
        self._mode = "stop"
        self._stall_at = self._error_at = None

    # -- internals: output ----------------------------------------------------------------------
    def _send(self, msg: apt.Message, status_type: bool = False, end_of_move: bool = False) -> None:
        if end_of_move and self._eom_suspended:
            self.suppressed[f"eom_0x{msg.msg_id:04X}"] += 1
            return
        if status_type or self.keepalive_blocks_replies:
            if self._unacked >= self.keepalive_limit:
                self.suppressed[msg.msg_id] += 1
                return
        if status_type:
            self._unacked += 1
        frame = msg.to_bytes()
        if self.garbage_probability and self._rng.random() < self.garbage_probability:
            junk = bytes(self._rng.getrandbits(8) for _ in range(self._rng.randint(1, 24)))
            self.garbage_bytes_sent += len(junk)
            frame = junk + frame
        if self._write_raw(frame):
            self.tx_counts[msg.msg_id] += 1
            self.tx_log.append((time.monotonic(), msg.msg_id))

    def _write_raw(self, data: bytes) -> bool:
        if not self._plugged or self._master is None or self._frozen:
            return False
        with self._wlock:
            try:
                n = os.write(self._master, data)
            except BlockingIOError:
                # the host is not reading: bytes are lost, as in an overflowing USB buffer
                self.dropped_bytes += len(data)
                return False
            except OSError:
                return False
            if n < len(data):
                self.dropped_bytes += len(data) - n
        return True

    def _on_protocol_error(self, err) -> None:
        self.protocol_errors += 1
        _log.debug("emulator %d: %s", self.serial_number, err)

    # -- the thread -----------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop_evt.is_set():
            with self._lock:
                master = self._master if self._plugged else None
                timeout = self._next_wakeup()
            fds = [self._wake_r] + ([master] if master is not None else [])
            try:
                ready, _, _ = select.select(fds, [], [], timeout)
            except (OSError, ValueError):
                ready = []
                time.sleep(0.01)
            if self._wake_r in ready:
                try:
                    os.read(self._wake_r, 4096)
                except OSError:
                    pass
            with self._lock:
                if master is not None and master in ready and self._master == master:
                    try:
                        data = os.read(master, 4096)
                    except (BlockingIOError, InterruptedError):
                        data = b""
                    except OSError:
                        data = b""
                    if data:
                        self._unpacker.feed(data)
                        for msg in self._unpacker:
                            self._handle(msg)
                self._advance(self._emu_now_raw())
                self._periodic()

    def _next_wakeup(self) -> float:
        timeout = 0.05
        now = time.monotonic()
        if self._updates_on and self._plugged:
            timeout = min(timeout, max(self._next_status - now, 0.0))
        if self._mode is not None and not self._stalled:
            t = self._emu_now_raw()
            ends = [self._profile.t_end]
            if self._stall_at is not None:
                ends.append(self._stall_at)
            if self._error_at is not None:
                ends.append(self._error_at)
            dt = (min(ends) - t) / self.time_scale
            timeout = min(timeout, max(dt, 0.0005))
        return max(timeout, 0.0005)

    def _periodic(self) -> None:
        if not (self._updates_on and self._plugged) or self._frozen:
            return
        now = time.monotonic()
        if now >= self._next_status:
            self._send(self._status(apt.GetStatusUpdate), status_type=True)
            self._next_status = max(self._next_status + self.status_period_s, now)


__all__ = ["K10CR1Emulator", "Profile", "plan_move", "DEFAULT_SERIAL"]
