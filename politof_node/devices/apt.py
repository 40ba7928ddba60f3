"""Thorlabs APT protocol codec for the K10CR1 rotation mount: no I/O, bytes in and out.

Page numbers ``[APT p.N]`` refer to the Thorlabs APT Communications Protocol, issue 16
(``shared/reference/APT_Communications_Protocol_Rev_16.txt``).

Framing [APT p.11-14]: every message starts with a 6-byte header ``msg_id (u16 LE), param1,
param2, dest, source``.  When bit 0x80 of ``dest`` is set, bytes 2-3 are instead the length
(u16 LE, never above 255 in practice [APT p.12]) of a data packet that follows the header.
The host is 0x01 and a single USB unit such as the K10CR1 is 0x50 [APT p.12-13].  All
multi-byte fields are little-endian [APT p.14-15].

This module offers

- message-id constants (``HW_REQ_INFO`` ... ``MOT_SET_EEPROMPARAMS``): the stepper messages
  the K10CR1 answers [APT p.266-267], the status requests and the control-panel ids;
- one frozen dataclass per message, each with ``to_bytes()``, and pure encoder functions
  from fields to bytes (``move_absolute(12288000)`` -> 12 bytes);
- ``DECODERS``, a table from message id to parser, and :func:`decode_frame`;
- :class:`Unpacker`, fed bytes incrementally (or reading from anything with ``.read(n)``),
  which yields typed messages, passes unsolicited status and error messages through in
  stream order, rejects impossible headers and resynchronises after garbage.  Bad input
  only ever produces :class:`~politof_node.devices.errors.ProtocolError`;
- the K10CR1 unit conversions (position, velocity, acceleration), each in one function, and
  its motion limits and move duration.
"""
from __future__ import annotations

import math
import struct
from collections import deque
from dataclasses import dataclass
from typing import (Callable, ClassVar, Deque, Dict, FrozenSet, Iterable, Iterator,
                    Optional, Tuple, Type, Union)

from .errors import LimitError, ProtocolError

# ---------------------------------------------------------------------------------------------
# Addresses [APT p.12-13]
# ---------------------------------------------------------------------------------------------
HOST = 0x01           #: the control PC
RACK = 0x11           #: motherboard of a card-slot system (not used by the K10CR1)
USB_UNIT = 0x50       #: generic USB hardware unit: the K10CR1
LONG_FLAG = 0x80      #: set in ``dest`` when a data packet follows the header [APT p.11]
CHAN1 = 0x01          #: the K10CR1's only channel [APT p.21]

HEADER_SIZE = 6
MAX_DATA_LENGTH = 255  #: "currently no datapacket exceeds 255 bytes" [APT p.12]

I32_MIN, I32_MAX = -(2 ** 31), 2 ** 31 - 1

# ---------------------------------------------------------------------------------------------
# Message ids (page of the definition in brackets)
# ---------------------------------------------------------------------------------------------
HW_DISCONNECT = 0x0002            # [APT p.23]
HW_REQ_INFO = 0x0005              # [APT p.26]
HW_GET_INFO = 0x0006              # [APT p.26-27]
HW_START_UPDATEMSGS = 0x0011      # [APT p.25]
HW_STOP_UPDATEMSGS = 0x0012       # [APT p.25]
HW_RESPONSE = 0x0080              # [APT p.23]
HW_RICHRESPONSE = 0x0081          # [APT p.24]
MOD_SET_CHANENABLESTATE = 0x0210  # [APT p.21]
MOD_REQ_CHANENABLESTATE = 0x0211  # [APT p.21]
MOD_GET_CHANENABLESTATE = 0x0212  # [APT p.22]
MOD_IDENTIFY = 0x0223             # [APT p.20]
MOT_SET_ENCCOUNTER = 0x0409       # [APT p.37]
MOT_REQ_ENCCOUNTER = 0x040A       # [APT p.37]
MOT_GET_ENCCOUNTER = 0x040B       # [APT p.38]
MOT_SET_POSCOUNTER = 0x0410       # [APT p.36]
MOT_REQ_POSCOUNTER = 0x0411       # [APT p.36]
MOT_GET_POSCOUNTER = 0x0412       # [APT p.36]
MOT_SET_VELPARAMS = 0x0413        # [APT p.39]
MOT_REQ_VELPARAMS = 0x0414        # [APT p.40]
MOT_GET_VELPARAMS = 0x0415        # [APT p.40]
MOT_SET_JOGPARAMS = 0x0416        # [APT p.41]
MOT_REQ_JOGPARAMS = 0x0417        # [APT p.42]
MOT_GET_JOGPARAMS = 0x0418        # [APT p.42]
MOT_SET_LIMSWITCHPARAMS = 0x0423  # [APT p.51]
MOT_REQ_LIMSWITCHPARAMS = 0x0424  # [APT p.52]
MOT_GET_LIMSWITCHPARAMS = 0x0425  # [APT p.52]
MOT_SET_POWERPARAMS = 0x0426      # [APT p.44]
MOT_REQ_POWERPARAMS = 0x0427      # [APT p.45]
MOT_GET_POWERPARAMS = 0x0428      # [APT p.45]
MOT_REQ_STATUSBITS = 0x0429       # [APT p.99]
MOT_GET_STATUSBITS = 0x042A       # [APT p.99]
MOT_SET_GENMOVEPARAMS = 0x043A    # [APT p.46]
MOT_REQ_GENMOVEPARAMS = 0x043B    # [APT p.46]
MOT_GET_GENMOVEPARAMS = 0x043C    # [APT p.46]
MOT_SET_HOMEPARAMS = 0x0440       # [APT p.49]
MOT_REQ_HOMEPARAMS = 0x0441       # [APT p.50]
MOT_GET_HOMEPARAMS = 0x0442       # [APT p.50]
MOT_MOVE_HOME = 0x0443            # [APT p.53]
MOT_MOVE_HOMED = 0x0444           # [APT p.53]
MOT_SET_MOVERELPARAMS = 0x0445    # [APT p.47]
MOT_REQ_MOVERELPARAMS = 0x0446    # [APT p.47]
MOT_GET_MOVERELPARAMS = 0x0447    # [APT p.47]
MOT_MOVE_RELATIVE = 0x0448        # [APT p.54-55]
MOT_SET_MOVEABSPARAMS = 0x0450    # [APT p.48]
MOT_REQ_MOVEABSPARAMS = 0x0451    # [APT p.48]
MOT_GET_MOVEABSPARAMS = 0x0452    # [APT p.48]
MOT_MOVE_ABSOLUTE = 0x0453        # [APT p.57-58]
MOT_MOVE_VELOCITY = 0x0457        # [APT p.60]
MOT_MOVE_COMPLETED = 0x0464       # [APT p.56]
MOT_MOVE_STOP = 0x0465            # [APT p.61]
MOT_MOVE_STOPPED = 0x0466         # [APT p.62]
MOT_MOVE_JOG = 0x046A             # [APT p.59]
MOT_SUSPEND_ENDOFMOVEMSGS = 0x046B  # [APT p.100]
MOT_RESUME_ENDOFMOVEMSGS = 0x046C   # [APT p.101]
MOT_REQ_STATUSUPDATE = 0x0480     # [APT p.96]
MOT_GET_STATUSUPDATE = 0x0481     # [APT p.95]
MOT_REQ_DCSTATUSUPDATE = 0x0490   # [APT p.98]
MOT_GET_DCSTATUSUPDATE = 0x0491   # [APT p.97]
MOT_ACK_DCSTATUSUPDATE = 0x0492   # [APT p.98]
MOT_SET_POTPARAMS = 0x04B0        # [APT p.70]  control-panel settings: the emulator
MOT_REQ_POTPARAMS = 0x04B1        # [APT p.72]  stores and returns their data packets
MOT_GET_POTPARAMS = 0x04B2        # [APT p.72]  without decoding them
MOT_SET_AVMODES = 0x04B3          # [APT p.68]
MOT_REQ_AVMODES = 0x04B4          # [APT p.69]
MOT_GET_AVMODES = 0x04B5          # [APT p.69]
MOT_SET_BUTTONPARAMS = 0x04B6     # [APT p.73]
MOT_REQ_BUTTONPARAMS = 0x04B7     # [APT p.74]
MOT_GET_BUTTONPARAMS = 0x04B8     # [APT p.74]
MOT_SET_EEPROMPARAMS = 0x04B9     # [APT p.75]

# ---------------------------------------------------------------------------------------------
# Status bits [APT p.95-98]
# ---------------------------------------------------------------------------------------------
STATUS_LIMIT_FWD = 0x00000001      #: forward (CW) hardware limit switch active
STATUS_LIMIT_REV = 0x00000002      #: reverse (CCW) hardware limit switch active
STATUS_SOFT_LIMIT_FWD = 0x00000004  #: forward (CW) software limit active [APT p.95]
STATUS_SOFT_LIMIT_REV = 0x00000008  #: reverse (CCW) software limit active [APT p.95]
STATUS_MOVING_FWD = 0x00000010     #: in motion, moving forward (CW)
STATUS_MOVING_REV = 0x00000020     #: in motion, moving reverse (CCW)
STATUS_JOGGING_FWD = 0x00000040
STATUS_JOGGING_REV = 0x00000080
STATUS_MOTOR_CONNECTED = 0x00000100  #: motor connected [APT p.95] (stepper status table)
STATUS_HOMING = 0x00000200
STATUS_HOMED = 0x00000400
STATUS_TRACKING = 0x00001000
STATUS_SETTLED = 0x00002000
STATUS_MOTION_ERROR = 0x00004000   #: excessive position error
STATUS_CURRENT_LIMIT = 0x01000000
STATUS_ENABLED = 0x80000000        #: channel is enabled
STATUS_ANY_MOTION = (STATUS_MOVING_FWD | STATUS_MOVING_REV | STATUS_JOGGING_FWD
                     | STATUS_JOGGING_REV | STATUS_HOMING)

# Parameter values
ENABLE = 0x01           #: [APT p.21]
DISABLE = 0x02
STOP_IMMEDIATE = 0x01   #: [APT p.61]
STOP_PROFILED = 0x02
JOG_FORWARD = 0x01      #: MOVE_JOG / MOVE_VELOCITY direction byte [APT p.59-60]
JOG_REVERSE = 0x02
JOG_CONTINUOUS = 1      #: jog mode word [APT p.41]
JOG_SINGLE_STEP = 2
HOME_DIR_FORWARD = 1    #: home direction word (K10CR1 homes in reverse)
HOME_DIR_REVERSE = 2
HOME_LIMIT_REVERSE = 1  #: limit switch word used for homing (K10CR1: hardware reverse)
HOME_LIMIT_FORWARD = 4

# ---------------------------------------------------------------------------------------------
# K10CR1 units (pyLabLib kinesis.py, QMI k10cr1.py; the APT table [APT p.18] lists the same
# Trinamic factors 53.68 (velocity) and 1/90.9 (acceleration) for other stages).
# 409600 microsteps per motor turn, 3 degrees of mount rotation per motor turn.
# ---------------------------------------------------------------------------------------------
COUNTS_PER_DEG = 409600.0 / 3.0   #: 136533.33 microsteps per degree
VEL_PER_DEG_S = 7329109.0         #: APT velocity units per deg/s
ACC_PER_DEG_S2 = 1502.0           #: APT acceleration units per deg/s^2


def deg_to_counts(angle_deg: float) -> int:
    """Mount angle [deg] to APT position [microsteps], rounded to the nearest count."""
    return int(round(float(angle_deg) * COUNTS_PER_DEG))


def counts_to_deg(counts: int) -> float:
    """APT position [microsteps] to mount angle [deg]."""
    return float(counts) / COUNTS_PER_DEG


def deg_s_to_apt_velocity(velocity_deg_s: float) -> int:
    """Angular velocity [deg/s] to APT velocity units (7329109 per deg/s), rounded."""
    return int(round(float(velocity_deg_s) * VEL_PER_DEG_S))


def apt_velocity_to_deg_s(velocity: int) -> float:
    """APT velocity units to angular velocity [deg/s]."""
    return float(velocity) / VEL_PER_DEG_S


def deg_s2_to_apt_acceleration(acceleration_deg_s2: float) -> int:
    """Angular acceleration [deg/s^2] to APT acceleration units (1502 per deg/s^2), rounded."""
    return int(round(float(acceleration_deg_s2) * ACC_PER_DEG_S2))


def apt_acceleration_to_deg_s2(acceleration: int) -> float:
    """APT acceleration units to angular acceleration [deg/s^2]."""
    return float(acceleration) / ACC_PER_DEG_S2


# ---------------------------------------------------------------------------------------------
# K10CR1 motion limits and the trapezoid both the driver (timeouts) and the emulator (motion)
# follow
# ---------------------------------------------------------------------------------------------
MAX_VELOCITY_DEG_S = 10.0       #: K10CR1 limit (HARDWARE.md; K10CR2: 20 deg/s)
MAX_ACCELERATION_DEG_S2 = 20.0  #: acceleration limit used by QMI's K10CR1 driver


def move_duration_s(distance_deg: float, velocity_deg_s: float, acceleration_deg_s2: float) -> float:
    """Duration [s] of a trapezoidal move from rest to rest over ``distance_deg``."""
    d = abs(distance_deg)
    v, a = velocity_deg_s, acceleration_deg_s2
    if d <= v * v / a:
        return 2.0 * math.sqrt(d / a)
    return d / v + v / a


# ---------------------------------------------------------------------------------------------
# Framing
# ---------------------------------------------------------------------------------------------
_SHORT = struct.Struct("<HBBBB")
_LONG = struct.Struct("<HHBB")


def _check_range(name: str, value: int, lo: int, hi: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise LimitError(f"{name}={value} outside [{lo}, {hi}]")
    return value


def encode_short(msg_id: int, param1: int = 0, param2: int = 0, *, dest: int = USB_UNIT,
                 src: int = HOST) -> bytes:
    """A header-only (6-byte) frame [APT p.11]."""
    _check_range("msg_id", msg_id, 0, 0xFFFF)
    _check_range("param1", param1, 0, 0xFF)
    _check_range("param2", param2, 0, 0xFF)
    _check_range("dest", dest, 0, 0x7F)
    _check_range("src", src, 0, 0xFF)
    return _SHORT.pack(msg_id, param1, param2, dest, src)


def encode_long(msg_id: int, data: bytes, *, dest: int = USB_UNIT, src: int = HOST) -> bytes:
    """A header plus data packet, with ``dest | 0x80`` and the data length in bytes 2-3."""
    _check_range("msg_id", msg_id, 0, 0xFFFF)
    _check_range("dest", dest, 0, 0x7F)
    _check_range("src", src, 0, 0xFF)
    if len(data) > MAX_DATA_LENGTH:
        raise LimitError(f"data packet of {len(data)} bytes exceeds {MAX_DATA_LENGTH}")
    return _LONG.pack(msg_id, len(data), dest | LONG_FLAG, src) + bytes(data)


# ---------------------------------------------------------------------------------------------
# Messages
# ---------------------------------------------------------------------------------------------
class Message:
    """Base of every decoded message.

    ``msg_id`` is the APT id; ``TO_HOST`` says which way the message normally travels, which
    sets the default ``dest``/``src`` of :meth:`to_bytes`.
    """
    msg_id: ClassVar[int] = -1
    TO_HOST: ClassVar[bool] = False

    def _payload(self) -> Union[Tuple[int, int], bytes]:
        """(param1, param2) for a header-only frame, or the data packet."""
        raise NotImplementedError

    def to_bytes(self, dest: Optional[int] = None, src: Optional[int] = None) -> bytes:
        """The complete frame.  Defaults: host->unit (0x50, 0x01) or unit->host (0x01, 0x50)."""
        if dest is None:
            dest = HOST if self.TO_HOST else USB_UNIT
        if src is None:
            src = USB_UNIT if self.TO_HOST else HOST
        p = self._payload()
        if isinstance(p, tuple):
            return encode_short(self.msg_id, p[0], p[1], dest=dest, src=src)
        return encode_long(self.msg_id, p, dest=dest, src=src)


def _u8(name, v):
    return _check_range(name, v, 0, 0xFF)


# -- header-only messages with a channel in param1 ----------------------------------------------
@dataclass(frozen=True)
class _ChanOnly(Message):
    chan: int = CHAN1

    def _payload(self):
        return (_u8("chan", self.chan), 0)

    @classmethod
    def _from_params(cls, p1, p2):
        return cls(chan=p1)


@dataclass(frozen=True)
class _NoParams(Message):
    def _payload(self):
        return (0, 0)

    @classmethod
    def _from_params(cls, p1, p2):
        return cls()


@dataclass(frozen=True)
class HwDisconnect(_NoParams):
    """MGMSG_HW_DISCONNECT: either side leaves the bus [APT p.23]."""
    msg_id: ClassVar[int] = HW_DISCONNECT


@dataclass(frozen=True)
class ReqInfo(_NoParams):
    """MGMSG_HW_REQ_INFO [APT p.26]."""
    msg_id: ClassVar[int] = HW_REQ_INFO


@dataclass(frozen=True)
class StartUpdateMsgs(Message):
    """MGMSG_HW_START_UPDATEMSGS: periodic status updates on (about 10 Hz) [APT p.25].

    ``rate`` is the optional update-rate byte in param1 (ignored by many controllers)."""
    msg_id: ClassVar[int] = HW_START_UPDATEMSGS
    rate: int = 0

    def _payload(self):
        return (_u8("rate", self.rate), 0)

    @classmethod
    def _from_params(cls, p1, p2):
        return cls(rate=p1)


@dataclass(frozen=True)
class StopUpdateMsgs(_NoParams):
    """MGMSG_HW_STOP_UPDATEMSGS [APT p.25]."""
    msg_id: ClassVar[int] = HW_STOP_UPDATEMSGS


@dataclass(frozen=True)
class HwResponse(Message):
    """MGMSG_HW_RESPONSE: a fault needing user intervention [APT p.23].

    The page shows the params as zero; ``code`` is param1 | param2 << 8 (*inferred*)."""
    msg_id: ClassVar[int] = HW_RESPONSE
    TO_HOST: ClassVar[bool] = True
    code: int = 0

    def _payload(self):
        _check_range("code", self.code, 0, 0xFFFF)
        return (self.code & 0xFF, self.code >> 8)

    @classmethod
    def _from_params(cls, p1, p2):
        return cls(code=p1 | (p2 << 8))


@dataclass(frozen=True)
class HwRichResponse(Message):
    """MGMSG_HW_RICHRESPONSE: fault with a text [APT p.24].

    Data (68 bytes): MsgIdent word (the message that caused it, or 0), Code word, Notes
    char[64] zero-terminated ASCII."""
    msg_id: ClassVar[int] = HW_RICHRESPONSE
    TO_HOST: ClassVar[bool] = True
    msg_ident: int = 0
    code: int = 0
    notes: str = ""
    _S: ClassVar[struct.Struct] = struct.Struct("<HH64s")

    def _payload(self):
        _check_range("msg_ident", self.msg_ident, 0, 0xFFFF)
        _check_range("code", self.code, 0, 0xFFFF)
        return self._S.pack(self.msg_ident, self.code, _cstr_encode(self.notes, 64))

    @classmethod
    def _from_data(cls, data):
        ident, code, notes = cls._S.unpack(data)
        return cls(msg_ident=ident, code=code, notes=_cstr_decode(notes))


@dataclass(frozen=True)
class SetChanEnableState(Message):
    """MGMSG_MOD_SET_CHANENABLESTATE: 0x01 enable, 0x02 disable; no reply [APT p.21]."""
    msg_id: ClassVar[int] = MOD_SET_CHANENABLESTATE
    chan: int = CHAN1
    enable_state: int = ENABLE

    def _payload(self):
        return (_u8("chan", self.chan), _u8("enable_state", self.enable_state))

    @classmethod
    def _from_params(cls, p1, p2):
        return cls(chan=p1, enable_state=p2)


@dataclass(frozen=True)
class ReqChanEnableState(_ChanOnly):
    """MGMSG_MOD_REQ_CHANENABLESTATE [APT p.21]."""
    msg_id: ClassVar[int] = MOD_REQ_CHANENABLESTATE


@dataclass(frozen=True)
class GetChanEnableState(SetChanEnableState):
    """MGMSG_MOD_GET_CHANENABLESTATE [APT p.22]."""
    msg_id: ClassVar[int] = MOD_GET_CHANENABLESTATE
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class Identify(_ChanOnly):
    """MGMSG_MOD_IDENTIFY: flash the front-panel LED [APT p.20]."""
    msg_id: ClassVar[int] = MOD_IDENTIFY


@dataclass(frozen=True)
class ReqVelParams(_ChanOnly):
    """MGMSG_MOT_REQ_VELPARAMS [APT p.40]."""
    msg_id: ClassVar[int] = MOT_REQ_VELPARAMS


@dataclass(frozen=True)
class ReqHomeParams(_ChanOnly):
    """MGMSG_MOT_REQ_HOMEPARAMS [APT p.50]."""
    msg_id: ClassVar[int] = MOT_REQ_HOMEPARAMS


@dataclass(frozen=True)
class ReqStatusBits(_ChanOnly):
    """MGMSG_MOT_REQ_STATUSBITS [APT p.99]."""
    msg_id: ClassVar[int] = MOT_REQ_STATUSBITS


@dataclass(frozen=True)
class MoveHome(_ChanOnly):
    """MGMSG_MOT_MOVE_HOME: start homing with the home parameters [APT p.53]."""
    msg_id: ClassVar[int] = MOT_MOVE_HOME


@dataclass(frozen=True)
class MoveHomed(_ChanOnly):
    """MGMSG_MOT_MOVE_HOMED: homing completed, header only [APT p.53]."""
    msg_id: ClassVar[int] = MOT_MOVE_HOMED
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class MoveStop(Message):
    """MGMSG_MOT_MOVE_STOP: 0x01 immediate, 0x02 profiled [APT p.61]."""
    msg_id: ClassVar[int] = MOT_MOVE_STOP
    chan: int = CHAN1
    stop_mode: int = STOP_PROFILED

    def _payload(self):
        return (_u8("chan", self.chan), _u8("stop_mode", self.stop_mode))

    @classmethod
    def _from_params(cls, p1, p2):
        return cls(chan=p1, stop_mode=p2)


@dataclass(frozen=True)
class SuspendEndOfMoveMsgs(_NoParams):
    """MGMSG_MOT_SUSPEND_ENDOFMOVEMSGS [APT p.100]."""
    msg_id: ClassVar[int] = MOT_SUSPEND_ENDOFMOVEMSGS


@dataclass(frozen=True)
class ResumeEndOfMoveMsgs(_NoParams):
    """MGMSG_MOT_RESUME_ENDOFMOVEMSGS [APT p.101]."""
    msg_id: ClassVar[int] = MOT_RESUME_ENDOFMOVEMSGS


@dataclass(frozen=True)
class ReqStatusUpdate(_ChanOnly):
    """MGMSG_MOT_REQ_STATUSUPDATE; the K10CR1 answers MOT_GET_STATUSUPDATE [APT p.96]."""
    msg_id: ClassVar[int] = MOT_REQ_STATUSUPDATE


@dataclass(frozen=True)
class ReqDcStatusUpdate(_ChanOnly):
    """MGMSG_MOT_REQ_DCSTATUSUPDATE [APT p.98] (DC servo controllers)."""
    msg_id: ClassVar[int] = MOT_REQ_DCSTATUSUPDATE


@dataclass(frozen=True)
class AckDcStatusUpdate(_NoParams):
    """MGMSG_MOT_ACK_DCSTATUSUPDATE, the "server alive" keepalive [APT p.98].

    Without it at least once a second the controller stops sending status-update type
    messages (periodic status, MOVE_COMPLETED ...) after about 50 of them."""
    msg_id: ClassVar[int] = MOT_ACK_DCSTATUSUPDATE


# -- long messages --------------------------------------------------------------------------------
def _cstr_encode(text: str, size: int) -> bytes:
    raw = text.encode("latin-1", errors="replace")[:size]
    return raw + b"\x00" * (size - len(raw))


def _cstr_decode(raw: bytes) -> str:
    return raw.split(b"\x00", 1)[0].decode("latin-1")


@dataclass(frozen=True)
class HwInfo(Message):
    """MGMSG_HW_GET_INFO, 84-byte data packet [APT p.26-27].

    ``serial_number`` long; ``model`` char[8]; ``hw_type`` word; ``firmware`` as
    (major, interim, minor) from bytes 22, 21, 20 of the frame; ``notes`` char[48];
    12 empty bytes; ``hw_version``, ``mod_state``, ``n_channels`` words."""
    msg_id: ClassVar[int] = HW_GET_INFO
    TO_HOST: ClassVar[bool] = True
    serial_number: int = 0
    model: str = ""
    hw_type: int = 0
    firmware: Tuple[int, int, int] = (0, 0, 0)
    notes: str = ""
    hw_version: int = 0
    mod_state: int = 0
    n_channels: int = 1
    _S: ClassVar[struct.Struct] = struct.Struct("<l8sH4B48s12sHHH")

    @property
    def firmware_str(self) -> str:
        """Firmware as "major.interim.minor"."""
        return "{}.{}.{}".format(*self.firmware)

    def _payload(self):
        _check_range("serial_number", self.serial_number, I32_MIN, I32_MAX)
        major, interim, minor = (int(v) for v in self.firmware)
        for name, v in (("firmware major", major), ("firmware interim", interim),
                        ("firmware minor", minor)):
            _u8(name, v)
        for name, v in (("hw_type", self.hw_type), ("hw_version", self.hw_version),
                        ("mod_state", self.mod_state), ("n_channels", self.n_channels)):
            _check_range(name, v, 0, 0xFFFF)
        return self._S.pack(self.serial_number, _cstr_encode(self.model, 8), self.hw_type,
                            minor, interim, major, 0, _cstr_encode(self.notes, 48),
                            b"\x00" * 12, self.hw_version, self.mod_state, self.n_channels)

    @classmethod
    def _from_data(cls, data):
        (sn, model, hw_type, minor, interim, major, _unused, notes, _empty, hw_version,
         mod_state, nchs) = cls._S.unpack(data)
        return cls(serial_number=sn, model=_cstr_decode(model), hw_type=hw_type,
                   firmware=(major, interim, minor), notes=_cstr_decode(notes),
                   hw_version=hw_version, mod_state=mod_state, n_channels=nchs)


@dataclass(frozen=True)
class _VelParams(Message):
    """Trapezoidal velocity parameters, 14 bytes [APT p.39-40]: Chan word, MinVel long
    (always 0), Acceleration long, MaxVel long, in APT units (see the K10CR1 factors)."""
    chan: int = CHAN1
    min_velocity: int = 0
    acceleration: int = 0
    max_velocity: int = 0
    _S: ClassVar[struct.Struct] = struct.Struct("<Hlll")

    def _payload(self):
        _check_range("chan", self.chan, 0, 0xFFFF)
        for name in ("min_velocity", "acceleration", "max_velocity"):
            _check_range(name, getattr(self, name), I32_MIN, I32_MAX)
        return self._S.pack(self.chan, self.min_velocity, self.acceleration, self.max_velocity)

    @classmethod
    def _from_data(cls, data):
        chan, vmin, acc, vmax = cls._S.unpack(data)
        return cls(chan=chan, min_velocity=vmin, acceleration=acc, max_velocity=vmax)

    @property
    def max_velocity_deg_s(self) -> float:
        return apt_velocity_to_deg_s(self.max_velocity)

    @property
    def acceleration_deg_s2(self) -> float:
        return apt_acceleration_to_deg_s2(self.acceleration)


@dataclass(frozen=True)
class SetVelParams(_VelParams):
    """MGMSG_MOT_SET_VELPARAMS [APT p.39]."""
    msg_id: ClassVar[int] = MOT_SET_VELPARAMS


@dataclass(frozen=True)
class GetVelParams(_VelParams):
    """MGMSG_MOT_GET_VELPARAMS [APT p.40]."""
    msg_id: ClassVar[int] = MOT_GET_VELPARAMS
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class _HomeParams(Message):
    """Home parameters, 14 bytes [APT p.49-50]: Chan word, HomeDir word, LimitSwitch word,
    HomeVelocity long (APT velocity units), OffsetDistance long (microsteps)."""
    chan: int = CHAN1
    home_dir: int = HOME_DIR_REVERSE
    limit_switch: int = HOME_LIMIT_REVERSE
    home_velocity: int = 0
    offset_distance: int = 0
    _S: ClassVar[struct.Struct] = struct.Struct("<HHHll")

    def _payload(self):
        for name in ("chan", "home_dir", "limit_switch"):
            _check_range(name, getattr(self, name), 0, 0xFFFF)
        for name in ("home_velocity", "offset_distance"):
            _check_range(name, getattr(self, name), I32_MIN, I32_MAX)
        return self._S.pack(self.chan, self.home_dir, self.limit_switch, self.home_velocity,
                            self.offset_distance)

    @classmethod
    def _from_data(cls, data):
        chan, hdir, lim, vel, off = cls._S.unpack(data)
        return cls(chan=chan, home_dir=hdir, limit_switch=lim, home_velocity=vel,
                   offset_distance=off)


@dataclass(frozen=True)
class SetHomeParams(_HomeParams):
    """MGMSG_MOT_SET_HOMEPARAMS [APT p.49]."""
    msg_id: ClassVar[int] = MOT_SET_HOMEPARAMS


@dataclass(frozen=True)
class GetHomeParams(_HomeParams):
    """MGMSG_MOT_GET_HOMEPARAMS [APT p.50]."""
    msg_id: ClassVar[int] = MOT_GET_HOMEPARAMS
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class GetStatusBits(Message):
    """MGMSG_MOT_GET_STATUSBITS, 6 bytes: Chan word, StatusBits dword [APT p.99]."""
    msg_id: ClassVar[int] = MOT_GET_STATUSBITS
    TO_HOST: ClassVar[bool] = True
    chan: int = CHAN1
    status_bits: int = 0
    _S: ClassVar[struct.Struct] = struct.Struct("<HI")

    def _payload(self):
        _check_range("chan", self.chan, 0, 0xFFFF)
        _check_range("status_bits", self.status_bits, 0, 0xFFFFFFFF)
        return self._S.pack(self.chan, self.status_bits)

    @classmethod
    def _from_data(cls, data):
        chan, bits = cls._S.unpack(data)
        return cls(chan=chan, status_bits=bits)


@dataclass(frozen=True)
class MoveAbsolute(Message):
    """MGMSG_MOT_MOVE_ABSOLUTE [APT p.57-58].

    Long form: Chan word, absolute position long [microsteps].  ``position=None`` is the
    short form, which moves to a position set earlier with SET_MOVEABSPARAMS."""
    msg_id: ClassVar[int] = MOT_MOVE_ABSOLUTE
    chan: int = CHAN1
    position: Optional[int] = None
    _S: ClassVar[struct.Struct] = struct.Struct("<Hl")

    def _payload(self):
        if self.position is None:
            return (_u8("chan", self.chan), 0)
        _check_range("chan", self.chan, 0, 0xFFFF)
        _check_range("position", self.position, I32_MIN, I32_MAX)
        return self._S.pack(self.chan, self.position)

    @classmethod
    def _from_params(cls, p1, p2):
        return cls(chan=p1, position=None)

    @classmethod
    def _from_data(cls, data):
        chan, pos = cls._S.unpack(data)
        return cls(chan=chan, position=pos)


@dataclass(frozen=True)
class _MotStatus(Message):
    """The stepper status structure shared by GET_STATUSUPDATE, MOVE_COMPLETED and
    MOVE_STOPPED [APT p.95, p.56, p.62]: Chan word, Position long [microsteps], EncCount
    long, StatusBits dword (14 bytes; the K10CR1 frame is 20 bytes).

    The K10CR2 sends a 34-byte status (HARDWARE.md); only its first 14 data bytes are read
    here, assumed to have the same layout (*inferred*)."""
    TO_HOST: ClassVar[bool] = True
    chan: int = CHAN1
    position: int = 0
    enc_count: int = 0
    status_bits: int = 0
    _S: ClassVar[struct.Struct] = struct.Struct("<HllI")

    def _payload(self):
        _check_range("chan", self.chan, 0, 0xFFFF)
        _check_range("position", self.position, I32_MIN, I32_MAX)
        _check_range("enc_count", self.enc_count, I32_MIN, I32_MAX)
        _check_range("status_bits", self.status_bits, 0, 0xFFFFFFFF)
        return self._S.pack(self.chan, self.position, self.enc_count, self.status_bits)

    @classmethod
    def _from_data(cls, data):
        chan, pos, enc, bits = cls._S.unpack_from(data)
        return cls(chan=chan, position=pos, enc_count=enc, status_bits=bits)

    @property
    def position_deg(self) -> float:
        return counts_to_deg(self.position)


@dataclass(frozen=True)
class GetStatusUpdate(_MotStatus):
    """MGMSG_MOT_GET_STATUSUPDATE, periodic (about 10 Hz) or requested [APT p.95]."""
    msg_id: ClassVar[int] = MOT_GET_STATUSUPDATE


@dataclass(frozen=True)
class MoveCompleted(_MotStatus):
    """MGMSG_MOT_MOVE_COMPLETED with the status at the end of the move [APT p.56]."""
    msg_id: ClassVar[int] = MOT_MOVE_COMPLETED


@dataclass(frozen=True)
class MoveStopped(_MotStatus):
    """MGMSG_MOT_MOVE_STOPPED with the status after a stop [APT p.62]."""
    msg_id: ClassVar[int] = MOT_MOVE_STOPPED


@dataclass(frozen=True)
class GetDcStatusUpdate(Message):
    """MGMSG_MOT_GET_DCSTATUSUPDATE [APT p.97]: Chan word, Position long, Velocity word,
    Reserved word, StatusBits dword (DC servo controllers; decoded for completeness)."""
    msg_id: ClassVar[int] = MOT_GET_DCSTATUSUPDATE
    TO_HOST: ClassVar[bool] = True
    chan: int = CHAN1
    position: int = 0
    velocity: int = 0
    status_bits: int = 0
    _S: ClassVar[struct.Struct] = struct.Struct("<HlHHI")

    def _payload(self):
        _check_range("chan", self.chan, 0, 0xFFFF)
        _check_range("position", self.position, I32_MIN, I32_MAX)
        _check_range("velocity", self.velocity, 0, 0xFFFF)
        _check_range("status_bits", self.status_bits, 0, 0xFFFFFFFF)
        return self._S.pack(self.chan, self.position, self.velocity, 0, self.status_bits)

    @classmethod
    def _from_data(cls, data):
        chan, pos, vel, _res, bits = cls._S.unpack(data)
        return cls(chan=chan, position=pos, velocity=vel, status_bits=bits)


# -- counters, jog / limit / power / move parameters, further moves [APT p.36-60] ---------------
@dataclass(frozen=True)
class _ChanLong(Message):
    """Chan word then one signed long named by ``_FIELD`` (6-byte data packet)."""
    _FIELD: ClassVar[str] = ""
    _S: ClassVar[struct.Struct] = struct.Struct("<Hl")

    def _payload(self):
        _check_range("chan", self.chan, 0, 0xFFFF)
        value = getattr(self, self._FIELD)
        _check_range(self._FIELD, value, I32_MIN, I32_MAX)
        return self._S.pack(self.chan, value)

    @classmethod
    def _from_data(cls, data):
        chan, value = cls._S.unpack(data)
        return cls(**{"chan": chan, cls._FIELD: value})


@dataclass(frozen=True)
class _PosCounter(_ChanLong):
    """The live position counter [microsteps] [APT p.36]."""
    chan: int = CHAN1
    position: int = 0
    _FIELD: ClassVar[str] = "position"


@dataclass(frozen=True)
class SetPosCounter(_PosCounter):
    """MGMSG_MOT_SET_POSCOUNTER: set the counter without moving [APT p.36]."""
    msg_id: ClassVar[int] = MOT_SET_POSCOUNTER


@dataclass(frozen=True)
class ReqPosCounter(_ChanOnly):
    """MGMSG_MOT_REQ_POSCOUNTER [APT p.36]."""
    msg_id: ClassVar[int] = MOT_REQ_POSCOUNTER


@dataclass(frozen=True)
class GetPosCounter(_PosCounter):
    """MGMSG_MOT_GET_POSCOUNTER [APT p.36]."""
    msg_id: ClassVar[int] = MOT_GET_POSCOUNTER
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class _EncCounter(_ChanLong):
    """The encoder counter [APT p.37] (the K10CR1 has no encoder: a stored value)."""
    chan: int = CHAN1
    enc_count: int = 0
    _FIELD: ClassVar[str] = "enc_count"


@dataclass(frozen=True)
class SetEncCounter(_EncCounter):
    """MGMSG_MOT_SET_ENCCOUNTER [APT p.37]."""
    msg_id: ClassVar[int] = MOT_SET_ENCCOUNTER


@dataclass(frozen=True)
class ReqEncCounter(_ChanOnly):
    """MGMSG_MOT_REQ_ENCCOUNTER [APT p.37] (the page prints the header as ``11 04``, the
    POSCOUNTER id: a misprint, the id is 0x040A)."""
    msg_id: ClassVar[int] = MOT_REQ_ENCCOUNTER


@dataclass(frozen=True)
class GetEncCounter(_EncCounter):
    """MGMSG_MOT_GET_ENCCOUNTER [APT p.38]."""
    msg_id: ClassVar[int] = MOT_GET_ENCCOUNTER
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class _GenMoveParams(_ChanLong):
    """General move parameters: the backlash distance [microsteps] [APT p.46]."""
    chan: int = CHAN1
    backlash: int = 0
    _FIELD: ClassVar[str] = "backlash"


@dataclass(frozen=True)
class SetGenMoveParams(_GenMoveParams):
    """MGMSG_MOT_SET_GENMOVEPARAMS [APT p.46]."""
    msg_id: ClassVar[int] = MOT_SET_GENMOVEPARAMS


@dataclass(frozen=True)
class ReqGenMoveParams(_ChanOnly):
    """MGMSG_MOT_REQ_GENMOVEPARAMS [APT p.46]."""
    msg_id: ClassVar[int] = MOT_REQ_GENMOVEPARAMS


@dataclass(frozen=True)
class GetGenMoveParams(_GenMoveParams):
    """MGMSG_MOT_GET_GENMOVEPARAMS [APT p.46]."""
    msg_id: ClassVar[int] = MOT_GET_GENMOVEPARAMS
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class _MoveRelParams(_ChanLong):
    """Relative move distance [microsteps] for the short MOVE_RELATIVE [APT p.47]."""
    chan: int = CHAN1
    distance: int = 0
    _FIELD: ClassVar[str] = "distance"


@dataclass(frozen=True)
class SetMoveRelParams(_MoveRelParams):
    """MGMSG_MOT_SET_MOVERELPARAMS [APT p.47]."""
    msg_id: ClassVar[int] = MOT_SET_MOVERELPARAMS


@dataclass(frozen=True)
class ReqMoveRelParams(_ChanOnly):
    """MGMSG_MOT_REQ_MOVERELPARAMS [APT p.47]."""
    msg_id: ClassVar[int] = MOT_REQ_MOVERELPARAMS


@dataclass(frozen=True)
class GetMoveRelParams(_MoveRelParams):
    """MGMSG_MOT_GET_MOVERELPARAMS [APT p.47]."""
    msg_id: ClassVar[int] = MOT_GET_MOVERELPARAMS
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class _MoveAbsParams(_ChanLong):
    """Absolute move position [microsteps] for the short MOVE_ABSOLUTE [APT p.48]."""
    chan: int = CHAN1
    position: int = 0
    _FIELD: ClassVar[str] = "position"


@dataclass(frozen=True)
class SetMoveAbsParams(_MoveAbsParams):
    """MGMSG_MOT_SET_MOVEABSPARAMS [APT p.48]."""
    msg_id: ClassVar[int] = MOT_SET_MOVEABSPARAMS


@dataclass(frozen=True)
class ReqMoveAbsParams(_ChanOnly):
    """MGMSG_MOT_REQ_MOVEABSPARAMS [APT p.48]."""
    msg_id: ClassVar[int] = MOT_REQ_MOVEABSPARAMS


@dataclass(frozen=True)
class GetMoveAbsParams(_MoveAbsParams):
    """MGMSG_MOT_GET_MOVEABSPARAMS [APT p.48]."""
    msg_id: ClassVar[int] = MOT_GET_MOVEABSPARAMS
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class _JogParams(Message):
    """Jog parameters, 22 bytes [APT p.41-42]: Chan word, JogMode word (1 continuous, 2
    single step), StepSize long [microsteps], MinVel long (0), Acceleration long, MaxVel
    long (APT units), StopMode word (1 immediate, 2 profiled)."""
    chan: int = CHAN1
    jog_mode: int = JOG_SINGLE_STEP
    step_size: int = 0
    min_velocity: int = 0
    acceleration: int = 0
    max_velocity: int = 0
    stop_mode: int = STOP_PROFILED
    _S: ClassVar[struct.Struct] = struct.Struct("<HHllllH")

    def _payload(self):
        for name in ("chan", "jog_mode", "stop_mode"):
            _check_range(name, getattr(self, name), 0, 0xFFFF)
        for name in ("step_size", "min_velocity", "acceleration", "max_velocity"):
            _check_range(name, getattr(self, name), I32_MIN, I32_MAX)
        return self._S.pack(self.chan, self.jog_mode, self.step_size, self.min_velocity,
                            self.acceleration, self.max_velocity, self.stop_mode)

    @classmethod
    def _from_data(cls, data):
        chan, mode, step, vmin, acc, vmax, stop = cls._S.unpack(data)
        return cls(chan=chan, jog_mode=mode, step_size=step, min_velocity=vmin,
                   acceleration=acc, max_velocity=vmax, stop_mode=stop)


@dataclass(frozen=True)
class SetJogParams(_JogParams):
    """MGMSG_MOT_SET_JOGPARAMS [APT p.41]."""
    msg_id: ClassVar[int] = MOT_SET_JOGPARAMS


@dataclass(frozen=True)
class ReqJogParams(_ChanOnly):
    """MGMSG_MOT_REQ_JOGPARAMS [APT p.42]."""
    msg_id: ClassVar[int] = MOT_REQ_JOGPARAMS


@dataclass(frozen=True)
class GetJogParams(_JogParams):
    """MGMSG_MOT_GET_JOGPARAMS [APT p.42]."""
    msg_id: ClassVar[int] = MOT_GET_JOGPARAMS
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class _PowerParams(Message):
    """Phase powers, 6 bytes [APT p.44]: Chan word, RestFactor word, MoveFactor word
    (percent of full power, 1-100)."""
    chan: int = CHAN1
    rest_factor: int = 0
    move_factor: int = 0
    _S: ClassVar[struct.Struct] = struct.Struct("<HHH")

    def _payload(self):
        for name in ("chan", "rest_factor", "move_factor"):
            _check_range(name, getattr(self, name), 0, 0xFFFF)
        return self._S.pack(self.chan, self.rest_factor, self.move_factor)

    @classmethod
    def _from_data(cls, data):
        chan, rest, move = cls._S.unpack(data)
        return cls(chan=chan, rest_factor=rest, move_factor=move)


@dataclass(frozen=True)
class SetPowerParams(_PowerParams):
    """MGMSG_MOT_SET_POWERPARAMS [APT p.44]."""
    msg_id: ClassVar[int] = MOT_SET_POWERPARAMS


@dataclass(frozen=True)
class ReqPowerParams(_ChanOnly):
    """MGMSG_MOT_REQ_POWERPARAMS [APT p.45]."""
    msg_id: ClassVar[int] = MOT_REQ_POWERPARAMS


@dataclass(frozen=True)
class GetPowerParams(_PowerParams):
    """MGMSG_MOT_GET_POWERPARAMS [APT p.45]."""
    msg_id: ClassVar[int] = MOT_GET_POWERPARAMS
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class _LimSwitchParams(Message):
    """Limit switch parameters, 16 bytes [APT p.51-52]: Chan word, CW and CCW hard-limit
    words, CW and CCW soft limits (unsigned long, microsteps), soft-limit mode word."""
    chan: int = CHAN1
    cw_hard_limit: int = 0
    ccw_hard_limit: int = 0
    cw_soft_limit: int = 0
    ccw_soft_limit: int = 0
    soft_limit_mode: int = 0
    _S: ClassVar[struct.Struct] = struct.Struct("<HHHIIH")

    def _payload(self):
        for name in ("chan", "cw_hard_limit", "ccw_hard_limit", "soft_limit_mode"):
            _check_range(name, getattr(self, name), 0, 0xFFFF)
        for name in ("cw_soft_limit", "ccw_soft_limit"):
            _check_range(name, getattr(self, name), 0, 0xFFFFFFFF)
        return self._S.pack(self.chan, self.cw_hard_limit, self.ccw_hard_limit,
                            self.cw_soft_limit, self.ccw_soft_limit, self.soft_limit_mode)

    @classmethod
    def _from_data(cls, data):
        chan, cw, ccw, cws, ccws, mode = cls._S.unpack(data)
        return cls(chan=chan, cw_hard_limit=cw, ccw_hard_limit=ccw, cw_soft_limit=cws,
                   ccw_soft_limit=ccws, soft_limit_mode=mode)


@dataclass(frozen=True)
class SetLimSwitchParams(_LimSwitchParams):
    """MGMSG_MOT_SET_LIMSWITCHPARAMS [APT p.51]."""
    msg_id: ClassVar[int] = MOT_SET_LIMSWITCHPARAMS


@dataclass(frozen=True)
class ReqLimSwitchParams(_ChanOnly):
    """MGMSG_MOT_REQ_LIMSWITCHPARAMS [APT p.52]."""
    msg_id: ClassVar[int] = MOT_REQ_LIMSWITCHPARAMS


@dataclass(frozen=True)
class GetLimSwitchParams(_LimSwitchParams):
    """MGMSG_MOT_GET_LIMSWITCHPARAMS [APT p.52]."""
    msg_id: ClassVar[int] = MOT_GET_LIMSWITCHPARAMS
    TO_HOST: ClassVar[bool] = True


@dataclass(frozen=True)
class MoveRelative(Message):
    """MGMSG_MOT_MOVE_RELATIVE [APT p.54-55].

    Long form: Chan word, relative distance long [microsteps].  ``distance=None`` is the
    short form, which moves by the distance set with SET_MOVERELPARAMS."""
    msg_id: ClassVar[int] = MOT_MOVE_RELATIVE
    chan: int = CHAN1
    distance: Optional[int] = None
    _S: ClassVar[struct.Struct] = struct.Struct("<Hl")

    def _payload(self):
        if self.distance is None:
            return (_u8("chan", self.chan), 0)
        _check_range("chan", self.chan, 0, 0xFFFF)
        _check_range("distance", self.distance, I32_MIN, I32_MAX)
        return self._S.pack(self.chan, self.distance)

    @classmethod
    def _from_params(cls, p1, p2):
        return cls(chan=p1, distance=None)

    @classmethod
    def _from_data(cls, data):
        chan, dist = cls._S.unpack(data)
        return cls(chan=chan, distance=dist)


@dataclass(frozen=True)
class _DirectionMove(Message):
    """Header-only move with the channel in param1 and a direction byte in param2
    (0x01 forward, 0x02 reverse)."""
    chan: int = CHAN1
    direction: int = JOG_FORWARD

    def _payload(self):
        return (_u8("chan", self.chan), _u8("direction", self.direction))

    @classmethod
    def _from_params(cls, p1, p2):
        return cls(chan=p1, direction=p2)


@dataclass(frozen=True)
class MoveJog(_DirectionMove):
    """MGMSG_MOT_MOVE_JOG: a jog with the jog parameters [APT p.59]."""
    msg_id: ClassVar[int] = MOT_MOVE_JOG


@dataclass(frozen=True)
class MoveVelocity(_DirectionMove):
    """MGMSG_MOT_MOVE_VELOCITY: move at the velocity parameters until MOVE_STOP [APT p.60]."""
    msg_id: ClassVar[int] = MOT_MOVE_VELOCITY


@dataclass(frozen=True)
class SetEepromParams(Message):
    """MGMSG_MOT_SET_EEPROMPARAMS: save the parameters set by ``msg_ident`` [APT p.75].

    Data (4 bytes): Chan word, MsgID word."""
    msg_id: ClassVar[int] = MOT_SET_EEPROMPARAMS
    chan: int = CHAN1
    msg_ident: int = 0
    _S: ClassVar[struct.Struct] = struct.Struct("<HH")

    def _payload(self):
        _check_range("chan", self.chan, 0, 0xFFFF)
        _check_range("msg_ident", self.msg_ident, 0, 0xFFFF)
        return self._S.pack(self.chan, self.msg_ident)

    @classmethod
    def _from_data(cls, data):
        chan, ident = cls._S.unpack(data)
        return cls(chan=chan, msg_ident=ident)


@dataclass(frozen=True)
class UnknownMessage(Message):
    """A well-framed message whose id this codec does not know (passed through, not lost)."""
    raw_id: int = 0
    param1: int = 0
    param2: int = 0
    data: Optional[bytes] = None
    TO_HOST: ClassVar[bool] = True

    @property
    def msg_id(self) -> int:  # type: ignore[override]
        return self.raw_id

    def _payload(self):
        if self.data is None:
            return (_u8("param1", self.param1), _u8("param2", self.param2))
        return bytes(self.data)


# ---------------------------------------------------------------------------------------------
# Decoder table
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Spec:
    """How a message id is framed: the parser for the header-only form (or None), the
    accepted data lengths of the long form (empty: no long form) and its parser, and which
    way it travels (True: unit -> host, None: either way)."""
    cls: Type[Message]
    short: Optional[Callable[[int, int], Message]]
    lengths: FrozenSet[int]
    long: Optional[Callable[[bytes], Message]]
    to_host: Optional[bool]


def _spec(cls, short=False, lengths=(), both_ways=False):
    return Spec(cls=cls, short=cls._from_params if short else None,
                lengths=frozenset(lengths), long=cls._from_data if lengths else None,
                to_host=None if both_ways else cls.TO_HOST)


DECODERS: Dict[int, Spec] = {s.cls.msg_id: s for s in (
    _spec(HwDisconnect, short=True, both_ways=True),   # either side [APT p.23]
    _spec(ReqInfo, short=True),
    _spec(HwInfo, lengths=(84,)),
    _spec(StartUpdateMsgs, short=True),
    _spec(StopUpdateMsgs, short=True),
    _spec(HwResponse, short=True),
    _spec(HwRichResponse, lengths=(68,)),
    _spec(SetChanEnableState, short=True),
    _spec(ReqChanEnableState, short=True),
    _spec(GetChanEnableState, short=True),
    _spec(Identify, short=True),
    _spec(SetVelParams, lengths=(14,)),
    _spec(ReqVelParams, short=True),
    _spec(GetVelParams, lengths=(14,)),
    _spec(ReqStatusBits, short=True),
    _spec(GetStatusBits, lengths=(6,)),
    _spec(SetHomeParams, lengths=(14,)),
    _spec(ReqHomeParams, short=True),
    _spec(GetHomeParams, lengths=(14,)),
    _spec(MoveHome, short=True),
    _spec(MoveHomed, short=True),
    _spec(MoveAbsolute, short=True, lengths=(6,)),
    # [APT p.56, p.62] draw the header as header-only but say a 14-byte packet follows;
    # only the long form carries a position, so only it is accepted.
    _spec(MoveCompleted, lengths=(14,)),
    _spec(MoveStop, short=True),
    _spec(MoveStopped, lengths=(14,)),
    _spec(SuspendEndOfMoveMsgs, short=True),
    _spec(ResumeEndOfMoveMsgs, short=True),
    _spec(ReqStatusUpdate, short=True),
    _spec(GetStatusUpdate, lengths=(14, 28)),
    _spec(ReqDcStatusUpdate, short=True),
    _spec(GetDcStatusUpdate, lengths=(14,)),
    _spec(AckDcStatusUpdate, short=True),
    _spec(SetPosCounter, lengths=(6,)),
    _spec(ReqPosCounter, short=True),
    _spec(GetPosCounter, lengths=(6,)),
    _spec(SetEncCounter, lengths=(6,)),
    _spec(ReqEncCounter, short=True),
    _spec(GetEncCounter, lengths=(6,)),
    _spec(SetGenMoveParams, lengths=(6,)),
    _spec(ReqGenMoveParams, short=True),
    _spec(GetGenMoveParams, lengths=(6,)),
    _spec(SetMoveRelParams, lengths=(6,)),
    _spec(ReqMoveRelParams, short=True),
    _spec(GetMoveRelParams, lengths=(6,)),
    _spec(SetMoveAbsParams, lengths=(6,)),
    _spec(ReqMoveAbsParams, short=True),
    _spec(GetMoveAbsParams, lengths=(6,)),
    _spec(SetJogParams, lengths=(22,)),
    _spec(ReqJogParams, short=True),
    _spec(GetJogParams, lengths=(22,)),
    _spec(SetPowerParams, lengths=(6,)),
    _spec(ReqPowerParams, short=True),
    _spec(GetPowerParams, lengths=(6,)),
    _spec(SetLimSwitchParams, lengths=(16,)),
    _spec(ReqLimSwitchParams, short=True),
    _spec(GetLimSwitchParams, lengths=(16,)),
    _spec(MoveRelative, short=True, lengths=(6,)),
    _spec(MoveJog, short=True),
    _spec(MoveVelocity, short=True),
    _spec(SetEepromParams, lengths=(4,)),
)}


def decode_frame(frame: bytes) -> Message:
    """Decode one complete frame (header plus data), without address checks.

    Raises ProtocolError for a frame that is not exactly one well-formed message."""
    frame = bytes(frame)
    if len(frame) < HEADER_SIZE:
        raise ProtocolError(f"frame of {len(frame)} bytes is shorter than the 6-byte header")
    msg_id = frame[0] | (frame[1] << 8)
    spec = DECODERS.get(msg_id)
    if frame[4] & LONG_FLAG:
        length = frame[2] | (frame[3] << 8)
        if len(frame) != HEADER_SIZE + length:
            raise ProtocolError(f"0x{msg_id:04X}: header says {length} data bytes, frame has "
                                f"{len(frame) - HEADER_SIZE}")
        data = frame[HEADER_SIZE:]
        if spec is None:
            if length > MAX_DATA_LENGTH:
                raise ProtocolError(f"unknown id 0x{msg_id:04X} with absurd length {length}")
            return UnknownMessage(raw_id=msg_id, data=data)
        if length not in spec.lengths:
            raise ProtocolError(f"{spec.cls.__name__}: data length {length} not in "
                                f"{sorted(spec.lengths) or 'header-only'}")
        try:
            return spec.long(data)
        except (struct.error, ValueError) as exc:  # defensive: lengths are checked above
            raise ProtocolError(f"{spec.cls.__name__}: {exc}") from None
    if len(frame) != HEADER_SIZE:
        raise ProtocolError(f"0x{msg_id:04X}: header-only frame with {len(frame) - 6} extra bytes")
    if spec is None:
        return UnknownMessage(raw_id=msg_id, param1=frame[2], param2=frame[3])
    if spec.short is None:
        raise ProtocolError(f"{spec.cls.__name__} needs a data packet, got a header-only frame")
    return spec.short(frame[2], frame[3])


# ---------------------------------------------------------------------------------------------
# Encoders: pure functions from fields to bytes (host -> unit unless stated)
# ---------------------------------------------------------------------------------------------
def req_info() -> bytes:
    """HW_REQ_INFO [APT p.26]."""
    return ReqInfo().to_bytes()


def start_update_msgs(rate: int = 0) -> bytes:
    """HW_START_UPDATEMSGS [APT p.25]."""
    return StartUpdateMsgs(rate=rate).to_bytes()


def stop_update_msgs() -> bytes:
    """HW_STOP_UPDATEMSGS [APT p.25]."""
    return StopUpdateMsgs().to_bytes()


def set_chan_enable_state(enable: bool = True, chan: int = CHAN1) -> bytes:
    """MOD_SET_CHANENABLESTATE [APT p.21]."""
    return SetChanEnableState(chan=chan, enable_state=ENABLE if enable else DISABLE).to_bytes()


def req_chan_enable_state(chan: int = CHAN1) -> bytes:
    return ReqChanEnableState(chan=chan).to_bytes()


def identify(chan: int = CHAN1) -> bytes:
    return Identify(chan=chan).to_bytes()


def set_vel_params(acceleration: int, max_velocity: int, chan: int = CHAN1,
                   min_velocity: int = 0) -> bytes:
    """MOT_SET_VELPARAMS in APT units [APT p.39]."""
    return SetVelParams(chan=chan, min_velocity=min_velocity, acceleration=acceleration,
                        max_velocity=max_velocity).to_bytes()


def req_vel_params(chan: int = CHAN1) -> bytes:
    return ReqVelParams(chan=chan).to_bytes()


def set_home_params(home_velocity: int, offset_distance: int = 0,
                    home_dir: int = HOME_DIR_REVERSE, limit_switch: int = HOME_LIMIT_REVERSE,
                    chan: int = CHAN1) -> bytes:
    """MOT_SET_HOMEPARAMS: velocity in APT units, offset in microsteps [APT p.49]."""
    return SetHomeParams(chan=chan, home_dir=home_dir, limit_switch=limit_switch,
                         home_velocity=home_velocity, offset_distance=offset_distance).to_bytes()


def req_home_params(chan: int = CHAN1) -> bytes:
    return ReqHomeParams(chan=chan).to_bytes()


def move_home(chan: int = CHAN1) -> bytes:
    """MOT_MOVE_HOME [APT p.53]: ``43 04 01 00 50 01``."""
    return MoveHome(chan=chan).to_bytes()


def move_absolute(position: int, chan: int = CHAN1) -> bytes:
    """MOT_MOVE_ABSOLUTE long form, position in microsteps [APT p.57-58]."""
    return MoveAbsolute(chan=chan, position=position).to_bytes()


def move_stop(immediate: bool = False, chan: int = CHAN1) -> bytes:
    """MOT_MOVE_STOP, profiled unless ``immediate`` [APT p.61]."""
    return MoveStop(chan=chan, stop_mode=STOP_IMMEDIATE if immediate else STOP_PROFILED).to_bytes()


def req_status_update(chan: int = CHAN1) -> bytes:
    return ReqStatusUpdate(chan=chan).to_bytes()


def req_status_bits(chan: int = CHAN1) -> bytes:
    return ReqStatusBits(chan=chan).to_bytes()


def ack_dcstatusupdate() -> bytes:
    """MOT_ACK_DCSTATUSUPDATE keepalive [APT p.98]: ``92 04 00 00 50 01``."""
    return AckDcStatusUpdate().to_bytes()


# unit -> host (the emulator's side)
def get_info(serial_number: int, model: str = "K10CR1", hw_type: int = 0,
             firmware: Tuple[int, int, int] = (0, 0, 0), notes: str = "", hw_version: int = 0,
             mod_state: int = 0, n_channels: int = 1) -> bytes:
    return HwInfo(serial_number=serial_number, model=model, hw_type=hw_type, firmware=firmware,
                  notes=notes, hw_version=hw_version, mod_state=mod_state,
                  n_channels=n_channels).to_bytes()


def get_status_update(position: int, status_bits: int, enc_count: int = 0,
                      chan: int = CHAN1) -> bytes:
    return GetStatusUpdate(chan=chan, position=position, enc_count=enc_count,
                           status_bits=status_bits).to_bytes()


def move_completed(position: int, status_bits: int, enc_count: int = 0, chan: int = CHAN1) -> bytes:
    return MoveCompleted(chan=chan, position=position, enc_count=enc_count,
                         status_bits=status_bits).to_bytes()


def move_stopped(position: int, status_bits: int, enc_count: int = 0, chan: int = CHAN1) -> bytes:
    return MoveStopped(chan=chan, position=position, enc_count=enc_count,
                       status_bits=status_bits).to_bytes()


def move_homed(chan: int = CHAN1) -> bytes:
    return MoveHomed(chan=chan).to_bytes()


def get_status_bits(status_bits: int, chan: int = CHAN1) -> bytes:
    return GetStatusBits(chan=chan, status_bits=status_bits).to_bytes()


def hw_rich_response(code: int, notes: str, msg_ident: int = 0) -> bytes:
    return HwRichResponse(msg_ident=msg_ident, code=code, notes=notes).to_bytes()


# ---------------------------------------------------------------------------------------------
# Stream unpacker
# ---------------------------------------------------------------------------------------------
class Unpacker:
    """Turns a byte stream into messages, resynchronising after garbage.

    ``dests``/``sources``: the addresses a valid frame may carry (default: frames for the
    host from the USB unit).  ``direction``: ``"to_host"`` (default when HOST is in
    ``dests``), ``"to_device"``, or None; known ids travelling the other way are rejected,
    which makes a false frame start inside garbage much less likely.

    A candidate header at the front of the buffer is rejected when its addresses are wrong,
    its id is known but framed the wrong way or with the wrong data length, or its id is
    unknown with a data length above 255 [APT p.12].  A rejected candidate costs one byte and
    the search moves on.  Each run of skipped bytes is reported once as a ProtocolError to
    ``on_error`` and kept in :attr:`errors`; with ``strict=True`` it is raised instead (the
    offending byte is consumed first, so the next call goes on with the stream).
    """

    def __init__(self, *, dests: Iterable[int] = (HOST,), sources: Iterable[int] = (USB_UNIT,),
                 direction: Optional[str] = "auto", strict: bool = False,
                 on_error: Optional[Callable[[ProtocolError], None]] = None,
                 max_buffer: int = 1 << 16):
        self.dests = frozenset(dests)
        self.sources = frozenset(sources)
        if direction == "auto":
            direction = "to_host" if HOST in self.dests else "to_device"
        if direction not in (None, "to_host", "to_device"):
            raise ValueError(f"direction must be 'to_host', 'to_device' or None, not {direction!r}")
        self.direction = direction
        self.strict = strict
        self.on_error = on_error
        self.max_buffer = max_buffer
        self._buf = bytearray()
        self._pos = 0
        self._in_garbage = False
        self.skipped_bytes = 0           #: total bytes dropped while resynchronising
        self.messages_decoded = 0
        self.errors: Deque[ProtocolError] = deque(maxlen=64)

    # -- input ----------------------------------------------------------------------------------
    def feed(self, data: bytes) -> None:
        """Append received bytes (any split, any size)."""
        if self._pos:
            del self._buf[:self._pos]
            self._pos = 0
        self._buf += data
        if len(self._buf) > self.max_buffer:
            # Nothing valid is longer than 261 bytes, so a huge backlog is stale garbage.
            drop = len(self._buf) - self.max_buffer
            del self._buf[:drop]
            self._skip_report(drop, f"receive buffer overflow, dropped {drop} bytes")

    @property
    def buffered(self) -> int:
        """Bytes held that do not yet form a message."""
        return len(self._buf) - self._pos

    def clear(self) -> None:
        """Forget buffered bytes (after a port purge)."""
        self._buf.clear()
        self._pos = 0
        self._in_garbage = False

    # -- output ---------------------------------------------------------------------------------
    def __iter__(self) -> Iterator[Message]:
        return self.messages()

    def messages(self) -> Iterator[Message]:
        """Every complete message in the buffer, in stream order."""
        while True:
            msg = self.next_message()
            if msg is None:
                return
            yield msg

    def next_message(self) -> Optional[Message]:
        """The next complete message, or None when more bytes are needed."""
        buf = self._buf
        while len(buf) - self._pos >= HEADER_SIZE:
            p = self._pos
            reason, total = self._check_header(buf, p)
            if reason is not None:
                self._pos = p + 1
                self._skip_report(1, reason)
                continue
            if len(buf) - p < total:
                return None            # a plausible header whose data has not all arrived
            frame = bytes(buf[p:p + total])
            try:
                msg = decode_frame(frame)
            except ProtocolError as exc:
                self._pos = p + 1
                self._skip_report(1, str(exc))
                continue
            self._pos = p + total
            self._in_garbage = False
            self.messages_decoded += 1
            return msg
        return None

    def read_message(self, stream, max_reads: int = 1 << 12) -> Optional[Message]:
        """Read from ``stream.read(n)`` until one message is complete.

        Returns None when ``read`` returns nothing (a timeout or end of stream)."""
        for _ in range(max_reads):
            msg = self.next_message()
            if msg is not None:
                return msg
            need = self._bytes_wanted()
            chunk = stream.read(need)
            if not chunk:
                return None
            self.feed(chunk)
        return self.next_message()

    def unpack(self, stream) -> Iterator[Message]:
        """Messages read from ``stream`` until its ``read`` returns nothing."""
        while True:
            msg = self.read_message(stream)
            if msg is None:
                return
            yield msg

    # -- internals ------------------------------------------------------------------------------
    def _bytes_wanted(self) -> int:
        have = len(self._buf) - self._pos
        if have < HEADER_SIZE:
            return HEADER_SIZE - have
        reason, total = self._check_header(self._buf, self._pos)
        if reason is None and total > have:
            return total - have
        return 1

    def _check_header(self, buf: bytearray, p: int) -> Tuple[Optional[str], int]:
        """(reason to reject, or None; total frame length) of the header at ``p``."""
        msg_id = buf[p] | (buf[p + 1] << 8)
        dest_byte, src = buf[p + 4], buf[p + 5]
        is_long = bool(dest_byte & LONG_FLAG)
        dest = dest_byte & 0x7F
        if dest not in self.dests:
            return f"0x{msg_id:04X}: destination 0x{dest_byte:02X} is not for us", 0
        if src not in self.sources:
            return f"0x{msg_id:04X}: unexpected source 0x{src:02X}", 0
        spec = DECODERS.get(msg_id)
        if is_long:
            length = buf[p + 2] | (buf[p + 3] << 8)
            if spec is None:
                if length > MAX_DATA_LENGTH:
                    return f"unknown id 0x{msg_id:04X} with absurd length {length}", 0
            elif length not in spec.lengths:
                return (f"{spec.cls.__name__}: impossible data length {length}"), 0
            total = HEADER_SIZE + length
        else:
            if spec is not None and spec.short is None:
                return f"{spec.cls.__name__} without its data packet", 0
            total = HEADER_SIZE
        if spec is not None and self.direction is not None and spec.to_host is not None:
            if spec.to_host != (self.direction == "to_host"):
                return f"{spec.cls.__name__} travelling the wrong way", 0
        return None, total

    def _skip_report(self, n: int, reason: str) -> None:
        self.skipped_bytes += n
        if self._in_garbage and not self.strict:
            return
        self._in_garbage = True
        err = ProtocolError(f"skipping bad input: {reason}")
        self.errors.append(err)
        if self.strict:
            raise err
        if self.on_error is not None:
            self.on_error(err)


__all__ = [n for n in dir() if not n.startswith("_")]
