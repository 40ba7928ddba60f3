"""An emulated MLX75027 USB bridge behind pyusb's own backend interface.

``usb.core.find(idVendor=0x1209, idProduct=0x0001, backend=EmulatedBackend(...))`` finds a
device with the descriptors of the bridge of docs/USB_BRIDGE.md; the driver (``sensor.py``)
talks to it through pyusb exactly as to real hardware. Behind the descriptors:

- **Bridge firmware** (:class:`BridgeModel`): the vendor requests of ``usb_protocol``, a FIFO
  of ``fifo_capacity`` phase frames between the sensor and the bulk endpoint (a frame is
  admitted whole, only if all its phases fit; otherwise all are dropped and the next frame
  sent carries ``Flag.OVERFLOW``), the
  illumination driver enable, and a guard that refuses, with a STALL and an error code,
  every register write the datasheet forbids in the current state: the start-up order
  (clock block in sensor standby, standby off, the whole initialisation map, >= 12 ms before
  stream on) [DS p.26-29], standby-only registers while streaming (output mode, HMAX, the
  operating mode, MIPI configuration, RANDNM0/7, ...) [DS p.30-40], prohibited values,
  read-only identifiers, and at stream-on an HMAX that does not fit the output mode, timing
  registers inconsistent with HMAX, or an invalid modulation set [DS p.33-36].
- **Sensor**: a register file with the datasheet's reset values, DeviceType and LotNr,
  PARAM_HOLD shadow registers (writes while streaming take effect at the next frame start;
  with PARAM_HOLD set they wait for its release) [DS p.35], the software trigger (first frame
  automatic at stream on, triggers during a frame ignored) [DS p.31], frame timing from the
  programmed registers (eqs. 1-3 [DS p.37]), the temperature register (0 until the first
  phase) [DS p.49], ROI, binning, flip/mirror, output modes and the PN9 test pattern
  [DS p.32, 47-49, 53].
- **Light**: each phase is rendered by the simulator of the shared simulated world
  (``simworld``): ``world.world.render_phase_frames(angle, fmod, shifts, tint,
  illumination)`` with the polarizer angle ``world.polarizer_angle_deg()`` set by the
  emulated stage, the programmed frequency, reference shifts (MODREF applied) and
  integration time, and illumination off (ambient) when the bridge's illumination is off or
  the phase's STATIC_LED holds the LED low. Raw B is tap A half a cycle later
  (``theta + pi``); A+B and A-B combine the two. The world caches the noise-free means of
  every (angle, frequency, shifts, integration time, illumination) it renders
  (``World.phase_means``), so a frame costs its noise (``sim.noise.FastNormal``, seeded by
  ``seed``), digitizing and RAW12 packing (docs/SIMULATOR.md, "The emulated sensor's
  caches").

Time: frames become available when the device clock passes the end of their read-out (plus
the USB transfer at ``usb_rate_bytes_per_s``); durations run ``time_scale`` times as fast
as programmed (1 = real time). The device clock counts microseconds since power-up and runs
``skew_ppm`` fast against the host clock. ``clock``/``sleep`` can be replaced (e.g. by a
:class:`VirtualClock`) to emulate hours in seconds. The emulator is lazy: it produces the
frames that are due whenever the host calls it, so the stage angle of a frame is sampled
then; a host that reads continuously sees it within one transfer of the frame's time.

Fault modes: :meth:`EmulatedBackend.unplug` / :meth:`replug` (every call on an open handle
raises ``USBError`` errno 19 ENODEV, as libusb does after an unplug; ``schedule_unplug``
does it after N more frames and can replug after a delay), ``inject_timeouts`` (bulk reads
time out), ``inject_corrupt`` (payload or header bytes damaged after the checksum),
``inject_drop_phase`` (a phase frame silently lost).
"""
from __future__ import annotations

import errno as _errno
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Deque, Dict, List, Optional, Tuple

import numpy as np
import usb.backend
import usb.core

from ...sim.noise import FastNormal
from .. import mlx75027 as mlx
from .. import usb_protocol as proto
from ..errors import LimitError
from ..usb_protocol import BridgeError, Flag, Request
from .simworld import get_world

# libusb error codes, as pyusb's libusb1 backend reports them
LIBUSB_ERROR_NO_DEVICE = -4
LIBUSB_ERROR_TIMEOUT = -7
LIBUSB_ERROR_PIPE = -9

FIRMWARE_VERSION = 0x0100
#: SuperSpeed (libusb_speed LIBUSB_SPEED_SUPER)
USB_SPEED_SUPER = 4


class VirtualClock:
    """A host clock that advances only when slept on: ``now()`` [s] and ``sleep(dt)``.
    Shared by the emulator and the driver, it makes an hour of streaming take seconds."""

    def __init__(self, start_s: float = 1000.0):
        self._t = float(start_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def sleep(self, dt: float) -> None:
        with self._lock:
            self._t += max(0.0, float(dt))


def _no_device():
    return usb.core.USBError("No such device (it may have been disconnected)",
                             LIBUSB_ERROR_NO_DEVICE, _errno.ENODEV)


def _timeout():
    return usb.core.USBTimeoutError("Operation timed out", LIBUSB_ERROR_TIMEOUT,
                                    _errno.ETIMEDOUT)


def _stall():
    return usb.core.USBError("Pipe error", LIBUSB_ERROR_PIPE, _errno.EPIPE)


class _Refused(Exception):
    def __init__(self, code: BridgeError, address: int = 0, why: str = ""):
        super().__init__(why or proto.error_text(code))
        self.code = code
        self.address = address


class _Desc:
    """A descriptor: the standard field names as attributes."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


# --------------------------------------------------------------------------------------------
# The board: bridge firmware + sensor + illumination driver
# --------------------------------------------------------------------------------------------
@dataclass
class _Pending:
    """A phase frame in the FIFO; ``data`` is rendered when the host first reads it."""

    header: proto.FrameHeader
    seq: int
    phase: int
    illuminated: bool
    angle_deg: float
    ref_shift_deg: int
    fmod_hz: float
    tint_s: float
    regs: Dict[int, int]
    test_pattern: bool
    corrupt: Optional[str] = None
    data: Optional[bytes] = None
    offset: int = 0


@dataclass
class _FrameState:
    start: float                  # device time of the trigger [s]
    regs: Dict[int, int]
    timing: mlx.FrameTiming
    fmod_hz: float
    shape: Tuple[int, int]
    next_phase: int = 0
    angle: Dict[int, float] = field(default_factory=dict)
    jitter: Dict[int, float] = field(default_factory=dict)
    admitted: bool = False


class BridgeModel:
    """The emulated board behind the USB descriptors (see the module docstring).

    ``world``: object with ``polarizer_angle_deg()`` and ``world`` (a simulator World with
    ``render_phase_frames``), e.g. ``simworld.get_world(name)``. Other parameters as
    :class:`EmulatedBackend`.
    """

    def __init__(self, world, *, chip_id: int = mlx.DEVICE_TYPE_MLX75027,
                 lot: Tuple[int, int] = (0x07, 0x04), time_scale: float = 1.0,
                 skew_ppm: float = 0.0, fifo_capacity: int = 16, seed: int = 0,
                 clock: Optional[Callable[[], float]] = None,
                 sleep: Optional[Callable[[float], None]] = None,
                 delivery_jitter_s: float = 0.0, ambient_temp_c: float = 25.0,
                 self_heating_c: float = 8.0, usb_rate_bytes_per_s: float = 350e6):
        if not time_scale > 0:
            raise ValueError(f"time_scale: must be > 0, got {time_scale}")
        if fifo_capacity < mlx.MAX_PHASES:
            raise ValueError(f"fifo_capacity: must hold a frame of 8 phases, got "
                             f"{fifo_capacity}")
        self.world = world
        self.chip_id = int(chip_id)
        self.lot = lot
        self.time_scale = float(time_scale)
        self.skew = float(skew_ppm) * 1e-6
        self.fifo_capacity = int(fifo_capacity)
        self._clock = clock or time.monotonic
        self._sleep = sleep or time.sleep
        self.delivery_jitter_s = float(delivery_jitter_s)
        self.ambient_temp_c = float(ambient_temp_c)
        self.self_heating_c = float(self_heating_c)
        self.usb_rate = float(usb_rate_bytes_per_s)
        self._noise = FastNormal(seed)
        self._jitter_rng = np.random.default_rng(seed + 1)
        # fault injection (counters)
        self.timeouts_pending = 0
        self.corrupt_pending: List[str] = []
        self.drop_pending: List[Optional[int]] = []
        self.unplug_after_frames: Optional[int] = None
        self.on_unplug: Optional[Callable[[], None]] = None
        self.power_on()

    # -- clocks ------------------------------------------------------------------------------
    def dev_now(self) -> float:
        """Device clock [s since power-up]."""
        return (self._clock() - self._host0) * (1.0 + self.skew)

    def host_at(self, dev_s: float) -> float:
        """Host clock [s] at device time ``dev_s``."""
        return self._host0 + dev_s / (1.0 + self.skew)

    def _scaled(self, us: float) -> float:
        """A programmed duration [us] as device time [s]."""
        return us * 1e-6 * self.time_scale

    # -- power and reset ---------------------------------------------------------------------
    def power_on(self) -> None:
        self._host0 = self._clock()
        self.illumination = False
        self._led_events: List[Tuple[float, bool]] = [(0.0, False)]
        self.fifo: Deque[_Pending] = deque()
        self.frames_sent = 0
        self.frames_dropped = 0
        self.error_count = 0
        self.last_error = BridgeError.OK
        self.error_address = 0
        self.error_request = 0
        self._overflow = False
        self._stream_time_s = 0.0
        self._first_phase_done = False
        self.reset_sensor()

    def reset_sensor(self) -> None:
        """RESETB pulse: registers to their reset values, sensor standby, stream off."""
        r = dict(mlx.RESET_VALUES)
        r[mlx.REG_DEVICE_TYPE] = (self.chip_id & 0x1F) << 3
        r[mlx.REG_LOT_NR2], r[mlx.REG_LOT_NR10] = self.lot
        self.regs: Dict[int, int] = r
        self.active: Dict[int, int] = dict(r)
        self.clock_written: Dict[int, int] = {}
        self.init_written: set = set()
        self.standby_off_at: Optional[float] = None
        self.streaming = False
        self.fault = proto.Fault.NONE
        self._events: List[Tuple[float, int, int]] = []
        self._pending: Dict[int, int] = {}
        self._shadow: Dict[int, int] = {}
        self._hold = False
        self._frame: Optional[_FrameState] = None
        self._triggers: List[float] = []
        self._next_start = 0.0
        self._seq = 0
        self._last_ready = 0.0
        self._stream_on_at = 0.0
        self.fifo.clear()

    # -- register writes ---------------------------------------------------------------------
    def _refuse(self, code: BridgeError, addr: int = 0, why: str = ""):
        raise _Refused(code, addr, why)

    def write_register(self, addr: int, value: int, t: float) -> None:
        """One I2C register write at device time ``t``, through the firmware guard."""
        addr &= 0xFFFF
        value &= 0xFF
        if addr in mlx.READ_ONLY:
            self._refuse(BridgeError.READ_ONLY, addr)
        why = mlx.prohibited_value(addr, value)
        if why:
            self._refuse(BridgeError.PROHIBITED, addr, why)
        if addr == mlx.REG_STREAM:
            self.set_stream(bool(value & 1), t)
            return
        sensor_standby = bool(self.regs[mlx.REG_STANDBY] & 1)
        clock_addrs = dict(mlx.CLOCK_SETUP)
        if sensor_standby:
            if addr in clock_addrs:
                self.clock_written[addr] = value
                self._store(addr, value)
                return
            if addr == mlx.REG_STANDBY:
                if not value & 1:
                    if self.clock_written != clock_addrs:
                        missing = [a for a, v in clock_addrs.items()
                                   if self.clock_written.get(a) != v]
                        self._refuse(BridgeError.CLOCK_NOT_SET, missing[0])
                    self.standby_off_at = t
                self._store(addr, value)
                return
            self._refuse(BridgeError.SENSOR_STANDBY, addr)
        if addr in clock_addrs:
            self._refuse(BridgeError.CLOCK_BLOCK, addr)
        if addr == mlx.REG_STANDBY:
            if value & 1 and self.streaming:
                self._refuse(BridgeError.STREAMING, addr)
            self._store(addr, value)
            return
        if self.streaming:
            if addr == mlx.REG_TRIGGER and \
                    mlx.decode_trigger_mode(self.active) == "software" and value == 0x01:
                self._triggers.append(t)
                return
            if addr in mlx.STANDBY_ONLY and self.regs.get(addr, 0) != value:
                self._refuse(BridgeError.STREAMING, addr, mlx.STANDBY_ONLY[addr])
            self.regs[addr] = value
            self._events.append((t, addr, value))
        else:
            if addr == mlx.REG_TRIGGER:
                value &= ~0x01      # bit 0 clears itself [DS p.31]
            self._store(addr, value)
        if addr in mlx.INIT_MAP_ADDRESSES:
            self.init_written.add(addr)

    def _store(self, addr: int, value: int) -> None:
        self.regs[addr] = value
        self.active[addr] = value
        if addr in mlx.INIT_MAP_ADDRESSES:
            self.init_written.add(addr)

    # -- stream on/off -----------------------------------------------------------------------
    def _check_stream_on(self, t: float) -> None:
        r = self.regs
        if r[mlx.REG_STANDBY] & 1:
            self._refuse(BridgeError.SENSOR_STANDBY, mlx.REG_STANDBY)
        missing = mlx.INIT_MAP_ADDRESSES - self.init_written
        if missing:
            self._refuse(BridgeError.INIT_INCOMPLETE, min(missing),
                         f"{len(missing)} registers of the initialisation map not written")
        if self.standby_off_at is None or \
                t - self.standby_off_at < self._scaled(mlx.T7_STANDBY_TO_STREAM_MS * 1e3):
            self._refuse(BridgeError.T7, mlx.REG_STREAM)
        mipi = mlx.decode_video_config(r)
        mode = r[mlx.REG_OUTPUT_MODE] & 0x07
        hmax = mlx.be_value(r, mlx.REG_HMAX, 2) & 0x3FFF
        want = None if mipi is None else mlx.HMAX_TABLE.get((mipi[0], mipi[1], mode == 4))
        if want is None or hmax != want:
            self._refuse(BridgeError.HMAX, mlx.REG_HMAX,
                         f"HMAX 0x{hmax:04X}, the output mode and MIPI setting need "
                         f"{'none' if want is None else f'0x{want:04X}'} [DS p.33]")
        pre = mlx.be_value(r, mlx.REG_PRETIME, 2) & 0x1FFF
        if r[mlx.REG_PLLSETUP] != mlx.pllsetup_lines(hmax):
            self._refuse(BridgeError.TIMING, mlx.REG_PLLSETUP)
        if pre * mlx.line_us(hmax) <= 11.13:
            self._refuse(BridgeError.TIMING, mlx.REG_PRETIME)
        if mlx.be_value(r, mlx.REG_RANDNM0, 3) != mlx.randnm0(
                hmax, pre, mlx.be_value(r, mlx.REG_RANDNM7, 3)):
            self._refuse(BridgeError.TIMING, mlx.REG_RANDNM0)
        try:
            mlx.decode_fmod_hz(r)
        except LimitError as e:
            self._refuse(BridgeError.MODULATION, mlx.REG_FMOD, str(e))
        if mlx.decode_trigger_mode(r) == "hardware":
            self._refuse(BridgeError.TRIGGER, mlx.REG_TRIGGER_ENABLE)

    def set_stream(self, on: bool, t: float) -> None:
        if on:
            if self.streaming:
                return
            self._check_stream_on(t)
            self._warm(mlx.decode_fmod_hz(self.regs))
            t = max(t, self.dev_now())     # the sensor starts once the world is ready
            self.streaming = True
            self.regs[mlx.REG_STREAM] = 1
            self.active = dict(self.regs)
            self._events, self._pending, self._shadow = [], {}, {}
            self._hold = bool(self.regs.get(mlx.REG_PARAM_HOLD, 0) & 1)
            self.fifo.clear()
            self.frames_sent = self.frames_dropped = 0
            self._overflow = False
            self._seq = 0
            self._frame = None
            # first data within T8 = 2.8 ms + Tint of stream on [DS p.26]: the frame starts
            # 2 ms after stream on, its first read-out PLLSETUP + PRETIME + Tint later
            self._next_start = t + self._scaled(2000.0)
            self._triggers = [self._next_start] \
                if mlx.decode_trigger_mode(self.active) == "software" else []
            self._stream_on_at = t
        else:
            if not self.streaming:
                return
            self.streaming = False
            self.regs[mlx.REG_STREAM] = 0
            self._stream_time_s += t - self._stream_on_at
            self.active = dict(self.regs)      # standby: writes apply directly
            self._events, self._pending, self._shadow = [], {}, {}
            self._frame = None                 # a frame in progress is lost

    def _warm(self, fmod_hz: float) -> None:
        """Build the simulated world (and its backscatter at ``fmod_hz``) before frames are
        due, so the one-off cost is not charged to the first frames' timing."""
        w = self.world.world
        if hasattr(w, "expected_phasors"):
            w.expected_phasors(fmod_hz)

    # -- illumination ------------------------------------------------------------------------
    def set_illumination(self, on: bool, t: float) -> None:
        self.illumination = bool(on)
        self._led_events.append((t, bool(on)))
        if len(self._led_events) > 64:
            # forget old switchings but keep the state they left behind
            cut = len(self._led_events) - 32
            self._led_events = [(0.0, self._led_events[cut - 1][1])] + self._led_events[cut:]

    def _led_at(self, t: float) -> bool:
        on = False
        for te, v in self._led_events:
            if te <= t:
                on = v
            else:
                break
        return on

    # -- frame generation --------------------------------------------------------------------
    def _apply_events(self, t: float) -> None:
        """PARAM_HOLD semantics at a frame start at ``t`` [DS p.35]: writes made without the
        hold take effect at the next frame start; writes made under the hold wait for its
        release and then take effect together."""
        keep = []
        for ev in self._events:
            te, addr, value = ev
            if te > t:
                keep.append(ev)
                continue
            if addr == mlx.REG_PARAM_HOLD:
                if value & 1:
                    self._hold = True
                else:
                    self._hold = False
                    self._pending.update(self._shadow)
                    self._shadow.clear()
                self.active[addr] = value
            elif self._hold:
                self._shadow[addr] = value
            else:
                self._pending[addr] = value
        self._events = keep
        self.active.update(self._pending)
        self._pending.clear()

    def _temperature_c(self, t: float) -> float:
        tau = 60.0
        on = self._stream_time_s + (t - self._stream_on_at if self.streaming else 0.0)
        return self.ambient_temp_c + self.self_heating_c * (1.0 - math.exp(-on / tau))

    def _start_frame(self, now: float) -> bool:
        """Start the next frame if its trigger time has come; False if not yet."""
        if mlx.decode_trigger_mode(self.active) == "software":
            # triggers during a frame are ignored [DS p.31]
            while self._triggers and self._triggers[0] < self._next_start:
                self._triggers.pop(0)
            if not self._triggers:
                return False
            start = self._triggers[0]
            if start > now:
                return False
            self._triggers.pop(0)
        else:
            start = self._next_start
            if start > now:
                return False
            if len(self.fifo) + mlx.timing_from_registers(self.active).phase_count > \
                    self.fifo_capacity and not self._events:
                # the host is away and the FIFO is full: skip whole frames at once
                tm = mlx.timing_from_registers(self.active)
                period = self._scaled(tm.frame_length_us)
                n = int((now - start) / period) - 1
                if n > 0:
                    start += n * period
                    self._seq += n
                    self.frames_dropped += n * tm.phase_count
                    self._overflow = True
        self._apply_events(start)
        try:
            fmod = mlx.decode_fmod_hz(self.active)
        except LimitError:
            self.fault = proto.Fault.MODULATION
            return False
        regs = dict(self.active)
        self._frame = _FrameState(start=start, regs=regs, timing=mlx.timing_from_registers(regs),
                                  fmod_hz=fmod, shape=mlx.output_shape(regs))
        return True

    def _phase_times(self, f: _FrameState, p: int) -> Tuple[float, float, float]:
        """(integration start, read-out start, data ready) of phase ``p`` [device s]."""
        tm = f.timing
        t_int = f.start + self._scaled(tm.integration_start_us(p))
        t_fs = f.start + self._scaled(tm.readout_start_us(p))
        nbytes = proto.HEADER_SIZE + proto.expected_payload_size(f.shape[1], f.shape[0])
        t_ready = t_fs + self._scaled(tm.readout_us) + self.time_scale * nbytes / self.usb_rate
        return t_int, t_fs, t_ready

    def _ready_time(self, f: _FrameState, p: int) -> float:
        """When phase ``p`` of ``f`` can be read [device s]: end of read-out and transfer,
        plus its delivery jitter, never before the frame ahead of it in the FIFO."""
        t_ready = self._phase_times(f, p)[2]
        if self.delivery_jitter_s > 0:
            if p not in f.jitter:           # drawn once per phase, however often we look
                f.jitter[p] = float(self._jitter_rng.exponential(self.delivery_jitter_s))
            t_ready += f.jitter[p]
        return max(t_ready, self._last_ready)

    def advance(self, now: float) -> None:
        """Produce every phase frame whose data is ready by device time ``now``."""
        while self.streaming and self.fault == proto.Fault.NONE:
            if self._frame is None and not self._start_frame(now):
                return
            f = self._frame
            p = f.next_phase
            t_int, t_fs, _ = self._phase_times(f, p)
            t_ready = self._ready_time(f, p)
            if t_ready > now:
                return
            self._last_ready = t_ready
            self._emit(f, p, t_int, t_fs)
            f.next_phase += 1
            if f.next_phase == f.timing.phase_count:
                self._frame = None
                self._seq += 1
                self._next_start = f.start + self._scaled(f.timing.frame_length_us)

    def _emit(self, f: _FrameState, p: int, t_int: float, t_fs: float) -> None:
        regs = f.regs
        self._first_phase_done = True
        temp = mlx.temperature_code(self._temperature_c(t_fs))
        self.regs[mlx.REG_TEMPERATURE] = temp
        self.active[mlx.REG_TEMPERATURE] = temp
        if self.drop_pending:
            want = self.drop_pending[0]
            if want is None or want == p:
                self.drop_pending.pop(0)
                return                       # lost between sensor and FIFO: no flag
        if p == 0:
            # whole frames or nothing: a frame is admitted only if all its phases fit, so
            # that an overflow never leaves broken frames in the FIFO
            f.admitted = len(self.fifo) + f.timing.phase_count <= self.fifo_capacity
        if not f.admitted:
            self.frames_dropped += 1
            self._overflow = True
            return
        illum = self._led_at(t_int) and \
            mlx.static_led_code(regs, p) == mlx.STATIC_LED_MODULATING
        test = regs.get(0x1407, 0) & 1 == 1 and regs.get(0x1406, 0) == 0x04
        shift_code = (regs.get(mlx.REG_PHASE_SHIFT + p // 2, 0) >> (4 * (p % 2))) & 0x07
        modref = regs.get(mlx.REG_MODREF, 0) & 1
        flags = Flag.TEMP_VALID
        if self._led_at(t_int):
            flags |= Flag.ILLUMINATION
        if not illum:
            flags |= Flag.AMBIENT
        if p == f.timing.phase_count - 1:
            flags |= Flag.LAST_PHASE
        if self._overflow:
            flags |= Flag.OVERFLOW
            self._overflow = False
        if test:
            flags |= Flag.TEST_PATTERN
        h, w = f.shape
        hdr = proto.FrameHeader(
            sequence=self._seq & 0xFFFFFFFF, phase_index=p, phase_count=f.timing.phase_count,
            output_mode=regs.get(mlx.REG_OUTPUT_MODE, 0) & 0x07, width=w, height=h,
            timestamp_us=int(t_fs * 1e6), payload_size=0, payload_crc32=0, flags=int(flags),
            temp_code=temp, shift_code=shift_code | (modref << 7),
            fmod_mhz=int(round(f.fmod_hz / 1e6)), user_id=regs.get(mlx.REG_USER_ID, 0),
            tint_ticks=mlx.be_value(regs, mlx.REG_INTEGRATION + 4 * p, 4))
        f.angle[p] = float(self.world.polarizer_angle_deg())
        corrupt = self.corrupt_pending.pop(0) if self.corrupt_pending else None
        self.fifo.append(_Pending(
            header=hdr, seq=self._seq, phase=p, illuminated=illum, angle_deg=f.angle[p],
            ref_shift_deg=mlx.reference_shift_deg(45 * shift_code, modref),
            fmod_hz=f.fmod_hz, tint_s=hdr.tint_ticks / (mlx.TICKS_PER_US * 1e6), regs=regs,
            test_pattern=test, corrupt=corrupt))
        self.frames_sent += 1

    # -- rendering ---------------------------------------------------------------------------
    def _render(self, items: List[_Pending]) -> None:
        """Render the pixel data of ``items`` (frames of one sensor frame with one
        illumination state and angle), in one simulator call."""
        first = items[0]
        mode = first.header.output_mode
        need_b = mode in (mlx.OutputMode.A_MINUS_B, mlx.OutputMode.A_PLUS_B,
                          mlx.OutputMode.RAW_B, mlx.OutputMode.RAW_AB)
        shifts = [math.radians(it.ref_shift_deg) for it in items]
        if need_b:
            shifts = shifts + [s + math.pi for s in shifts]
        stack = self.world.world.render_phase_frames(
            first.angle_deg, first.fmod_hz, np.asarray(shifts), first.tint_s,
            illumination=first.illuminated, rng=self._noise)
        n = len(items)
        for k, it in enumerate(items):
            a = self._to_output(stack[k], it.regs)
            b = self._to_output(stack[n + k], it.regs) if need_b else None
            if mode == mlx.OutputMode.RAW_A:
                values = a
            elif mode == mlx.OutputMode.RAW_B:
                values = b
            elif mode == mlx.OutputMode.A_PLUS_B:
                values = np.clip(np.rint(a), 0, 2047) + np.clip(np.rint(b), 0, 2047)
            elif mode == mlx.OutputMode.A_MINUS_B:
                values = np.clip(np.rint(a), 0, 2047) - np.clip(np.rint(b), 0, 2047)
            else:   # raw A&B: A and B of each pixel side by side (inferred order)
                values = np.empty((a.shape[0], 2 * a.shape[1]), dtype=np.float32)
                values[:, 0::2] = a
                values[:, 1::2] = b
            self._finish(it, values)

    def _finish(self, it: _Pending, values: Optional[np.ndarray]) -> None:
        """The frame's bytes from its pixel values [DN] (None: the test pattern)."""
        h = it.header
        if it.test_pattern:
            payload = proto.pn9_bytes(proto.expected_payload_size(h.width, h.height))
        else:
            if values.shape != (h.height, h.width):
                raise RuntimeError(f"emulator: rendered {values.shape}, header {h.height}x"
                                   f"{h.width}")
            payload = proto.encode_raw12(values, h.output_mode)
        data = proto.build_frame(h, payload)
        if it.corrupt:
            data = bytearray(data)
            if it.corrupt == "payload":
                data[proto.HEADER_SIZE + len(payload) // 2] ^= 0x5A   # after the CRC: bad
            elif it.corrupt == "header":
                data[20] ^= 0xFF
            elif it.corrupt == "truncate":
                del data[proto.HEADER_SIZE + len(payload) // 2:]
            data = bytes(data)
        it.data = data

    def _to_output(self, img: np.ndarray, regs: Dict[int, int]) -> np.ndarray:
        """World-resolution frame (Hw, Ww) -> this frame's pixels: the world covers the
        whole 640x480 array; binning averages blocks (inferred: the datasheet says the
        pixels are "recombined digitally"), then ROI crop and flip/mirror [DS p.47-49]."""
        b = mlx.BINNING_FACTORS[regs.get(mlx.REG_BINNING, 0) & 3]
        hb, wb = mlx.ARRAY_HEIGHT // b, mlx.ARRAY_WIDTH // b
        hw, ww = img.shape
        if (hw, ww) != (hb, wb):
            if hw % hb == 0 and ww % wb == 0 and hw // hb == ww // wb:
                k = hw // hb
                img = img.reshape(hb, k, wb, k).mean(axis=(1, 3))
            elif hb % hw == 0 and wb % ww == 0 and hb // hw == wb // ww:
                k = hb // hw
                img = np.repeat(np.repeat(img, k, axis=0), k, axis=1)
            else:
                raise RuntimeError(f"emulator: a {ww}x{hw} world cannot be resampled to the "
                                   f"{wb}x{hb} binned array")
        x1, y1, x2, y2 = mlx.decode_roi(regs)
        img = img[(y1 - 1) // b:y2 // b, (x1 - 1) // b:x2 // b]
        if regs.get(mlx.REG_IMG_ORIENTATION_V, 0) & 1:
            img = img[::-1]
        if regs.get(mlx.REG_IMG_ORIENTATION_H, 0) & 1:
            img = img[:, ::-1]
        return np.asarray(img, dtype=np.float32)

    def _materialise(self) -> None:
        todo = [it for it in self.fifo if it.data is None]
        groups: Dict[tuple, List[_Pending]] = {}
        for it in todo:
            if it.test_pattern:
                self._finish(it, None)
                continue
            groups.setdefault((it.seq, it.illuminated, it.angle_deg, it.fmod_hz, it.tint_s,
                               it.header.output_mode), []).append(it)
        for items in groups.values():
            self._render(items)

    # -- the bulk endpoint -------------------------------------------------------------------
    def _next_ready(self) -> Optional[float]:
        """Device time at which the next phase frame will be ready (an estimate for
        sleeping; None if no frame will come without a host action)."""
        if not self.streaming or self.fault != proto.Fault.NONE:
            return None
        f = self._frame
        if f is not None:
            return self._ready_time(f, f.next_phase)
        if f is None:
            soft = mlx.decode_trigger_mode(self.active) == "software"
            if soft:
                ts = [t for t in self._triggers if t >= self._next_start]
                if not ts:
                    return None
                start = ts[0]
            else:
                start = self._next_start
            regs = dict(self.active)
            for _, a, v in self._events:
                regs[a] = v
            try:
                f = _FrameState(start=start, regs=regs, timing=mlx.timing_from_registers(regs),
                                fmod_hz=80e6, shape=mlx.output_shape(regs))
            except LimitError:
                return None
        return self._phase_times(f, f.next_phase)[2]

    def read_stream(self, max_bytes: int, timeout_s: float) -> bytes:
        """Up to ``max_bytes`` of the frame stream, waiting up to ``timeout_s`` for data;
        raises USBTimeoutError if none comes. Data of several frames may be joined and a
        frame may be split across calls."""
        host_deadline = self._clock() + timeout_s
        while True:
            self.advance(self.dev_now())
            if self.timeouts_pending > 0:
                self.timeouts_pending -= 1
                self._sleep(max(0.0, host_deadline - self._clock()))
                raise _timeout()
            if self.fifo:
                return self._take(max_bytes)
            t_next = self._next_ready()
            now_host = self._clock()
            host_next = math.inf if t_next is None else self.host_at(t_next)
            if host_next > host_deadline:
                self._sleep(max(0.0, host_deadline - now_host))
                self.advance(self.dev_now())
                if self.fifo:
                    return self._take(max_bytes)
                raise _timeout()
            self._sleep(max(0.0, host_next - now_host) + 1e-6)

    def _take(self, max_bytes: int) -> bytes:
        self._materialise()
        out = bytearray()
        while self.fifo and len(out) < max_bytes:
            it = self.fifo[0]
            n = min(max_bytes - len(out), len(it.data) - it.offset)
            out += memoryview(it.data)[it.offset:it.offset + n]
            it.offset += n
            if it.offset >= len(it.data):
                self.fifo.popleft()
                if self.unplug_after_frames is not None:
                    self.unplug_after_frames -= 1
                    if self.unplug_after_frames <= 0:
                        self.unplug_after_frames = None
                        if self.on_unplug:
                            self.on_unplug()
                        break
        return bytes(out)

    def flush(self) -> None:
        self.fifo.clear()

    # -- control requests --------------------------------------------------------------------
    def status(self) -> proto.Status:
        t = self.dev_now()
        self.advance(t)
        s = proto.State(0)
        if self.regs[mlx.REG_STANDBY] & 1:
            s |= proto.State.SENSOR_STANDBY
        if self.streaming:
            s |= proto.State.STREAMING
        if self.illumination:
            s |= proto.State.ILLUMINATION
        if self.regs.get(mlx.REG_PARAM_HOLD, 0) & 1:
            s |= proto.State.PARAM_HOLD
        if self.clock_written == dict(mlx.CLOCK_SETUP):
            s |= proto.State.CLOCK_OK
        if not mlx.INIT_MAP_ADDRESSES - self.init_written:
            s |= proto.State.INIT_OK
        if self.regs.get(0x1407, 0) & 1:
            s |= proto.State.TEST_PATTERN
        if self.fault != proto.Fault.NONE:
            s |= proto.State.FAULT
        st = proto.Status(version=proto.PROTOCOL_VERSION, state=int(s),
                          last_error=int(self.last_error), fault=int(self.fault),
                          error_address=self.error_address, error_request=self.error_request,
                          error_count=self.error_count & 0xFFFFFFFF,
                          frames_sent=self.frames_sent & 0xFFFFFFFF,
                          frames_dropped=self.frames_dropped & 0xFFFFFFFF,
                          fifo_frames=len(self.fifo), fifo_capacity=self.fifo_capacity,
                          device_time_us=int(t * 1e6))
        self.last_error = BridgeError.OK
        return st

    def info(self) -> proto.Info:
        return proto.Info(protocol_version=proto.PROTOCOL_VERSION,
                          firmware_version=FIRMWARE_VERSION, fifo_capacity=self.fifo_capacity,
                          max_burst=proto.MAX_BURST, max_payload=proto.MAX_PAYLOAD)

    def control(self, request: int, value: int, data: Optional[bytes], length: int
                ) -> Optional[bytes]:
        """A vendor request: returns the IN data, None for OUT; raises _Refused."""
        t = self.dev_now()
        self.advance(t)
        try:
            return self._control(request, value, data, length, t)
        except _Refused as e:
            self.last_error = e.code
            self.error_address = e.address
            self.error_request = request
            self.error_count += 1
            raise

    def _control(self, request, value, data, length, t):
        if request == Request.REG_READ:
            if not 1 <= length <= proto.MAX_BURST or value + length > 0x10000:
                self._refuse(BridgeError.LENGTH)
            return bytes(self.regs.get(value + i, 0) for i in range(length))
        if request == Request.REG_WRITE:
            if data is None or not 1 <= len(data) <= proto.MAX_BURST \
                    or value + len(data) > 0x10000:
                self._refuse(BridgeError.LENGTH)
            for i, v in enumerate(data):
                self.write_register(value + i, v, t)
            return None
        if request == Request.REG_WRITE_LIST:
            if data is None or not 3 <= len(data) <= 3 * proto.MAX_WRITE_LIST or len(data) % 3:
                self._refuse(BridgeError.LENGTH)
            for a, v in proto.parse_write_list(data):
                self.write_register(a, v, t)
            return None
        if request == Request.STREAM:
            if value not in (0, 1):
                self._refuse(BridgeError.REQUEST)
            self.set_stream(bool(value), t)
            return None
        if request == Request.ILLUMINATION:
            if value not in (0, 1):
                self._refuse(BridgeError.REQUEST)
            self.set_illumination(bool(value), t)
            return None
        if request == Request.FLUSH:
            self.flush()
            return None
        if request == Request.SENSOR_RESET:
            self.reset_sensor()
            return None
        if request == Request.GET_STATUS:
            if length < proto.STATUS_SIZE:
                self._refuse(BridgeError.LENGTH)
            return self.status().pack()
        if request == Request.GET_INFO:
            if length < proto.INFO_SIZE:
                self._refuse(BridgeError.LENGTH)
            return self.info().pack()
        self._refuse(BridgeError.REQUEST)


# --------------------------------------------------------------------------------------------
# The pyusb backend
# --------------------------------------------------------------------------------------------
class _DeviceId:
    """What ``enumerate_devices`` yields: one plug-in of the board."""

    def __init__(self, backend: "EmulatedBackend", generation: int, address: int):
        self.backend = backend
        self.generation = generation
        self.address = address


class _Handle:
    def __init__(self, dev: _DeviceId):
        self.dev = dev
        self.generation = dev.generation
        self.claimed: set = set()
        self.configuration = 0


class EmulatedBackend(usb.backend.IBackend):
    """A pyusb backend with one emulated MLX75027 USB bridge plugged in.

    ``world``: a simulated world (``simworld.get_world(...)`` or any object with
    ``polarizer_angle_deg()`` and ``world.render_phase_frames``); a string names one;
    None: ``get_world("default")``. ``serial``: the serial-number string descriptor.
    ``chip_id``: DeviceType in 0x0308[7:3] (27; 0 emulates an early part, 26 an MLX75026).
    ``time_scale``: programmed durations run this many times as fast (1 = real time).
    ``skew_ppm``: device clock rate error against the host clock. ``fifo_capacity``: phase
    frames the bridge buffers. ``clock``/``sleep``: host time source [s] and sleep (defaults
    ``time.monotonic`` / ``time.sleep``; a :class:`VirtualClock` for simulated hours).
    ``delivery_jitter_s``: mean of an exponential extra delay per frame, modelling host and
    USB latency. ``seed``: noise of the renders.
    """

    def __init__(self, world=None, *, serial: str = "PTOF0001",
                 vendor_id: int = proto.VENDOR_ID, product_id: int = proto.PRODUCT_ID,
                 chip_id: int = mlx.DEVICE_TYPE_MLX75027, time_scale: float = 1.0,
                 skew_ppm: float = 0.0, fifo_capacity: int = 16, seed: int = 0,
                 clock=None, sleep=None, delivery_jitter_s: float = 0.0,
                 bus: int = 1, **board_kw):
        super().__init__()
        if world is None or isinstance(world, str):
            world = get_world(world or "default")
        if isinstance(clock, VirtualClock):
            clock, sleep = clock.now, clock.sleep
        self.serial = serial
        self.vendor_id = vendor_id
        self.product_id = product_id
        self.bus = bus
        self._lock = threading.RLock()
        self._clock = clock or time.monotonic
        self._sleep = sleep or time.sleep
        self.board = BridgeModel(world, chip_id=chip_id, time_scale=time_scale,
                                 skew_ppm=skew_ppm, fifo_capacity=fifo_capacity, seed=seed,
                                 clock=self._clock, sleep=self._sleep,
                                 delivery_jitter_s=delivery_jitter_s, **board_kw)
        self.board.on_unplug = self._auto_unplug
        self.plugged = True
        self.generation = 1
        self.address = 4
        self._replug_at: Optional[float] = None
        self._replug_after_s: Optional[float] = None
        self.strings = {1: "politof", 2: "politof MLX75027 USB bridge", 3: serial}

    def ground_truth_depth(self):
        """(H, W) float32 depth [m] of the emulated scene (the simulator's ``depth_gt``),
        resampled, cropped and flipped as the frames are (binning, ROI, orientation)."""
        w = getattr(self.board.world, "world", None)
        gt = None if w is None else getattr(w, "depth_gt", None)
        if gt is None:
            return None
        return self.board._to_output(np.asarray(gt, np.float32), self.board.active)

    def sensor_constants(self):
        """The emulated sensor's constants as its frames show them, for a capture's metadata
        ``sensor_constants`` (docs/CAPTURE_FORMAT.md): the simulator's pixel model at the
        output's binning (k x k blocks averaged divide the gain by k^2 and the read noise by
        k, the rounding of the averaged pixels counted in it); the raw modes' 11-bit codes cap
        the saturation level. None in the A+B and A-B
        modes (a tap pair, not one tap) and without a simulator world."""
        w = getattr(self.board.world, "world", None)
        sen = getattr(w, "sensor", None)
        regs = self.board.active
        if sen is None or (regs.get(mlx.REG_OUTPUT_MODE, 0) & 0x07) < mlx.OutputMode.RAW_A:
            return None
        b = mlx.BINNING_FACTORS[regs.get(mlx.REG_BINNING, 0) & 3]
        k = max(1, w.shape[0] // (mlx.ARRAY_HEIGHT // b))
        read = sen.conversion_gain_dn_per_e * sen.read_noise_e
        if k > 1 and sen.noise:
            read = math.sqrt(read ** 2 + 1.0 / 12.0)
        return {"source": "emulated MLX75027 (politof_node.sim.sensor.SensorModel)",
                "conversion_gain_dn_per_e": sen.conversion_gain_dn_per_e / k ** 2,
                "read_noise_dn": read / k,
                "saturation_dn": min(sen.saturation_dn, float(mlx.RAW_TAP_MAX_DN)),
                "adc_bits": 11, "black_level_dn": 0.0, "binning": k}

    # -- faults ------------------------------------------------------------------------------
    def unplug(self) -> None:
        """Pull the cable: open handles go stale (ENODEV), the device leaves enumeration."""
        with self._lock:
            self.plugged = False
            self.generation += 1

    def replug(self) -> None:
        """Plug back in: a new device (new address), board powered up from reset."""
        with self._lock:
            self._replug_at = None
            self.plugged = True
            self.generation += 1
            self.address += 1
            self.board.power_on()

    def schedule_unplug(self, after_frames: int = 1,
                        replug_after_s: Optional[float] = None) -> None:
        """Unplug once ``after_frames`` more phase frames have been read; replug
        ``replug_after_s`` [host s] later (None: stay unplugged)."""
        with self._lock:
            self.board.unplug_after_frames = int(after_frames)
            self._replug_after_s = replug_after_s

    def _auto_unplug(self):
        self.unplug()
        if self._replug_after_s is not None:
            self._replug_at = self._clock() + self._replug_after_s

    def _check_replug(self):
        if not self.plugged and self._replug_at is not None and self._clock() >= self._replug_at:
            self.replug()

    def inject_timeouts(self, n: int = 1) -> None:
        """The next ``n`` bulk reads time out (after their full timeout)."""
        with self._lock:
            self.board.timeouts_pending += int(n)

    def inject_corrupt(self, n: int = 1, where: str = "payload") -> None:
        """Damage the next ``n`` phase frames: ``payload`` (bad CRC), ``header`` (bad header
        CRC) or ``truncate`` (second half of the frame lost)."""
        if where not in ("payload", "header", "truncate"):
            raise ValueError("inject_corrupt: where must be payload, header or truncate, "
                             f"got {where!r}")
        with self._lock:
            self.board.corrupt_pending += [where] * int(n)

    def inject_drop_phase(self, n: int = 1, phase: Optional[int] = None) -> None:
        """Lose ``n`` phase frames (of index ``phase``, or the next ones) silently."""
        with self._lock:
            self.board.drop_pending += [phase] * int(n)

    # -- handle checks -----------------------------------------------------------------------
    def _alive(self, handle: _Handle) -> None:
        self._check_replug()
        if not self.plugged or handle.generation != self.generation:
            raise _no_device()

    # -- IBackend: enumeration and descriptors -----------------------------------------------
    def enumerate_devices(self):
        with self._lock:
            self._check_replug()
            if self.plugged:
                yield _DeviceId(self, self.generation, self.address)

    def get_parent(self, dev):
        return None

    def get_device_descriptor(self, dev: _DeviceId):
        return _Desc(bLength=18, bDescriptorType=1, bcdUSB=0x0300, bDeviceClass=0,
                     bDeviceSubClass=0, bDeviceProtocol=0, bMaxPacketSize0=9,
                     idVendor=self.vendor_id, idProduct=self.product_id,
                     bcdDevice=FIRMWARE_VERSION, iManufacturer=1, iProduct=2, iSerialNumber=3,
                     bNumConfigurations=1, address=dev.address, bus=self.bus, port_number=1,
                     port_numbers=(1,), speed=USB_SPEED_SUPER)

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError(config)
        return _Desc(bLength=9, bDescriptorType=2, wTotalLength=9 + 9 + 7, bNumInterfaces=1,
                     bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80,
                     bMaxPower=112, interface=None, extra=b"", extralen=0,
                     extra_descriptors=[])

    def get_interface_descriptor(self, dev, intf, alt, config):
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError((intf, alt, config))
        return _Desc(bLength=9, bDescriptorType=4, bInterfaceNumber=proto.INTERFACE,
                     bAlternateSetting=0, bNumEndpoints=1, bInterfaceClass=0xFF,
                     bInterfaceSubClass=0x00, bInterfaceProtocol=0x00, iInterface=0,
                     endpoint=None, extra=b"", extralen=0, extra_descriptors=[])

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        if (ep, intf, alt, config) != (0, 0, 0, 0):
            raise IndexError((ep, intf, alt, config))
        return _Desc(bLength=7, bDescriptorType=5, bEndpointAddress=proto.EP_FRAMES,
                     bmAttributes=0x02, wMaxPacketSize=proto.BULK_MAX_PACKET, bInterval=0,
                     bRefresh=0, bSynchAddress=0, extra=b"", extralen=0,
                     extra_descriptors=[])

    # -- IBackend: handles -------------------------------------------------------------------
    def open_device(self, dev: _DeviceId) -> _Handle:
        with self._lock:
            self._check_replug()
            if not self.plugged or dev.generation != self.generation:
                raise _no_device()
            return _Handle(dev)

    def close_device(self, dev_handle: _Handle) -> None:
        return None        # closing a handle of an unplugged device succeeds, as in libusb

    def set_configuration(self, dev_handle, config_value):
        with self._lock:
            self._alive(dev_handle)
            if config_value not in (0, 1):
                raise _stall()
            dev_handle.configuration = config_value

    def get_configuration(self, dev_handle):
        with self._lock:
            self._alive(dev_handle)
            return dev_handle.configuration

    def set_interface_altsetting(self, dev_handle, intf, altsetting):
        with self._lock:
            self._alive(dev_handle)
            if (intf, altsetting) != (0, 0):
                raise _stall()

    def claim_interface(self, dev_handle, intf):
        with self._lock:
            self._alive(dev_handle)
            if intf != proto.INTERFACE:
                raise usb.core.USBError("Entity not found", -5, _errno.ENOENT)
            dev_handle.claimed.add(intf)

    def release_interface(self, dev_handle, intf):
        with self._lock:
            self._alive(dev_handle)
            dev_handle.claimed.discard(intf)

    def clear_halt(self, dev_handle, ep):
        with self._lock:
            self._alive(dev_handle)

    def reset_device(self, dev_handle):
        with self._lock:
            self._alive(dev_handle)

    def is_kernel_driver_active(self, dev_handle, intf):
        return False

    def detach_kernel_driver(self, dev_handle, intf):
        return None

    def attach_kernel_driver(self, dev_handle, intf):
        return None

    # -- IBackend: transfers -----------------------------------------------------------------
    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        with self._lock:
            self._alive(dev_handle)
            if ep != proto.EP_FRAMES or intf not in dev_handle.claimed:
                raise _stall()
            timeout_s = (timeout if timeout and timeout > 0 else 60000) / 1000.0
            data = self.board.read_stream(len(buff) * buff.itemsize, timeout_s)
            memoryview(buff).cast("B")[:len(data)] = data
            return len(data)

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        with self._lock:
            self._alive(dev_handle)
            raise _stall()     # the bridge has no OUT endpoint

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data,
                      timeout):
        with self._lock:
            self._alive(dev_handle)
            direction_in = bool(bmRequestType & 0x80)
            rtype = (bmRequestType >> 5) & 0x03
            if rtype == 0:     # standard requests: string descriptors for get_string
                return self._standard(bmRequestType, bRequest, wValue, wIndex, data)
            if rtype != 2 or (bmRequestType & 0x1F) != 0:
                raise _stall()
            try:
                if direction_in:
                    out = self.board.control(bRequest, wValue, None, len(data))
                    if out is None:
                        raise _Refused(BridgeError.REQUEST)
                    n = min(len(out), len(data))
                    memoryview(data).cast("B")[:n] = out[:n]
                    return n
                payload = bytes(data) if data is not None else b""
                self.board.control(bRequest, wValue, payload if payload else None, 0)
                return len(payload)
            except _Refused:
                raise _stall() from None

    def _standard(self, bmRequestType, bRequest, wValue, wIndex, data):
        if bRequest == 0x06 and bmRequestType & 0x80:     # GET_DESCRIPTOR
            dtype, index = wValue >> 8, wValue & 0xFF
            if dtype == 0x03:
                if index == 0:
                    desc = bytes((4, 3, 0x09, 0x04))       # LANGID en-US
                elif index in self.strings:
                    s = self.strings[index].encode("utf-16-le")
                    desc = bytes((2 + len(s), 3)) + s
                else:
                    raise _stall()
                n = min(len(desc), len(data))
                memoryview(data).cast("B")[:n] = desc[:n]
                return n
        raise _stall()
