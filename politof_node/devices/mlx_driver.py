"""MLX75027 camera driver over the politof USB bridge (pyusb), opened by URL.

    from politof_node.devices.registry import open_sensor
    with open_sensor("sim://sensor?world=default&scene=0&fog=thick&width=160&height=120",
                     SensorConfig(binning=4)) as cam:
        raw = cam.capture()                 # four phases + an ambient frame
        taps, ambient = raw.taps(), raw.ambient()    # (4, H, W), (H, W) float32 [DN]

URLs (:mod:`politof_node.devices.registry`; the ``sim`` launch argument swaps the URL, not
the code path):

- ``sim://sensor?world=NAME&scene=0&fog=thick&width=640&height=480`` -- an
  :class:`~.emulators.usb_emulator.EmulatedBackend` on the shared simulated world ``NAME``
  (``devices.emulators.backends``); more query keys: ``seed``, ``noise``,
  ``polarizer_zero_deg`` (world), ``serial``, ``chip_id``, ``time_scale``, ``skew_ppm``,
  ``fifo``, ``jitter_s``, ``virtual_time`` (emulator).
- ``usb://1209:0001/SERIAL`` -- real hardware through libusb, found by VID:PID and serial
  number (``usb://1209:0001`` or ``usb://``: the only bridge plugged in; :func:`open_usb`).

Taps. Tap ``I_k`` of the capture format (``politof_node.capture``) is the correlation
sample at reference shift ``k*pi/2``. The driver reads output mode **raw A** by default:
tap A of each phase is one such sample with the offset (ambient, backscatter, target) kept,
which the estimator needs (METHOD.md section 1; A-B cancels the offset [DS p.32]). The
phases are put in tap order by their reference shift (MODREF applied,
:meth:`SensorConfig.tap_phase_indices`): with the reset shifts (0, 180, 90, 270) and
MODREF = 1, taps 0..3 are phases (0, 3, 1, 2). Other modes map as: raw B -- tap B is tap A
half a cycle later, so tap k is the phase at reference shift ``k*90 + 180``; raw A&B --
the A half as raw A (the B half is kept in :attr:`RawCapture.phases_b`); A-B -- tap k is
``(A-B)/2`` of the phase at ``k*90``, a correct phasor with zero offset (flagged
``offset_valid = False``); A+B carries no phase and gives no taps.

Timing. Every frame header carries the bridge's microsecond clock at the start of the
phase's read-out. :class:`ClockMapper` maps it to the host clock with a skew and offset fit
of the lower envelope of (device time, host receive time) pairs (minimum-delay filter), so
timestamps neither drift nor carry the USB latency jitter.

Errors are those of ``devices.errors``: :class:`DeviceNotFound`, :class:`DeviceTimeout`,
:class:`DeviceDisconnected` (after an unplug that reconnection did not repair),
:class:`ProtocolError`, :class:`DeviceFault` (bridge refusals, capture failures after the
retries), :class:`LimitError` (settings outside the datasheet's limits).
"""
from __future__ import annotations

import array
import errno as _errno
import logging
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Deque, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import usb.core
import usb.util

from . import mlx75027 as mlx
from . import usb_protocol as proto
from ..capture import Capture
from .errors import (DeviceDisconnected, DeviceError, DeviceFault, DeviceNotFound,
                     DeviceTimeout, LimitError, ProtocolError, names_device_errors)
from .mlx75027 import OutputMode, SensorConfig
from .usb_protocol import Request

log = logging.getLogger(__name__)

#: bytes asked for per bulk read (several frames at small sizes, part of one at VGA)
READ_SIZE = 1 << 20
LIBUSB_ERROR_NO_DEVICE = -4


# --------------------------------------------------------------------------------------------
# Device clock -> host clock
# --------------------------------------------------------------------------------------------
class _Segment:
    __slots__ = ("hull", "n", "sx", "sy", "x_first", "x_last")

    def __init__(self):
        self.hull: List[Tuple[float, float]] = []
        self.n = 0
        self.sx = 0.0
        self.sy = 0.0
        self.x_first = None
        self.x_last = None

    def add(self, x: float, y: float) -> None:
        h = self.hull
        if h and x == h[-1][0]:
            if y >= h[-1][1]:
                self._sums(x, y)
                return
            h.pop()
        # lower convex hull, monotone chain: drop points that are no longer below the hull
        while len(h) >= 2 and ((h[-1][0] - h[-2][0]) * (y - h[-2][1])
                               - (h[-1][1] - h[-2][1]) * (x - h[-2][0])) <= 0:
            h.pop()
        h.append((x, y))
        self._sums(x, y)

    def _sums(self, x, y):
        self.n += 1
        self.sx += x
        self.sy += y
        if self.x_first is None:
            self.x_first = x
        self.x_last = x


class ClockMapper:
    """Device clock [us] to host clock [s]: offset and skew from (device, host) pairs.

    Each pair is a device time and a host time known to be *later* than it (a frame's
    read-out end and the host time its data arrived). The delay is positive and jittery;
    its minimum is the fixed latency. The map is the line below all pairs that is closest to
    them on average (the linear-programming clock-skew estimate of Moon, Skelly & Towsley,
    IEEE INFOCOM 1999): the lower convex hull of the points evaluated at their mean device
    time. Only the hull and running sums are kept, in segments, over a sliding ``window_s``
    so a slowly changing skew (temperature) is followed. ``add`` is O(1) amortised.
    """

    def __init__(self, window_s: float = 600.0, min_span_s: float = 5.0,
                 max_skew_ppm: float = 500.0):
        self.window_us = float(window_s) * 1e6
        # over a short span the slope is mostly jitter: fit the offset only until the pairs
        # cover min_span_s, and never believe more skew than a crystal can have
        self.min_span_us = float(min_span_s) * 1e6
        self.max_skew = float(max_skew_ppm) * 1e-6
        self.reset()

    def reset(self) -> None:
        """Forget all pairs (after a reconnect the device clock restarts)."""
        self._segs: Deque[_Segment] = deque()
        self._x0: Optional[float] = None
        self._y0 = 0.0
        self._fit: Optional[Tuple[float, float]] = None
        self.count = 0

    def add(self, device_us: float, host_s: float) -> None:
        """A device time [us] and a host time [s] that came after it."""
        if self._x0 is None:
            self._x0 = float(device_us)
            self._y0 = host_s * 1e6 - float(device_us)
        x = float(device_us) - self._x0
        y = host_s * 1e6 - float(device_us) - self._y0
        if self._segs and self._segs[-1].x_last is not None and x < self._segs[-1].x_last - 1e6:
            # the device clock went back by more than a second: it restarted
            self.reset()
            self.add(device_us, host_s)
            return
        seg_len = self.window_us / 4
        if not self._segs or (self._segs[-1].x_first is not None
                              and x - self._segs[-1].x_first > seg_len):
            self._segs.append(_Segment())
            while len(self._segs) > 5 and x - self._segs[1].x_first > self.window_us:
                self._segs.popleft()
        self._segs[-1].add(x, y)
        self.count += 1
        self._fit = None

    def _solve(self) -> Tuple[float, float]:
        if self._fit is not None:
            return self._fit
        pts: List[Tuple[float, float]] = []
        n, sx = 0, 0.0
        for s in self._segs:
            pts.extend(s.hull)
            n += s.n
            sx += s.sx
        if not pts:
            raise DeviceError("clock map: no samples yet")
        merged = _Segment()
        for x, y in sorted(pts):
            merged.add(x, y)
        h = merged.hull
        if len(h) == 1 or h[-1][0] - h[0][0] < self.min_span_us:
            self._fit = (min(p[1] for p in h), 0.0)
            return self._fit
        xm = sx / n
        xs = np.array([p[0] for p in h])
        i = int(np.clip(np.searchsorted(xs, xm) - 1, 0, len(h) - 2))
        (x1, y1), (x2, y2) = h[i], h[i + 1]
        b = float(np.clip((y2 - y1) / (x2 - x1), -self.max_skew, self.max_skew))
        self._fit = (min(p[1] - b * p[0] for p in h), b)   # stays below every pair
        return self._fit

    @property
    def ready(self) -> bool:
        return self.count > 0

    @property
    def skew_ppm(self) -> float:
        """Host time per device time, minus one [ppm] (negative: the device runs fast)."""
        return self._solve()[1] * 1e6

    def to_host_s(self, device_us: float) -> float:
        """Host time [s] of device time ``device_us`` [us] (plus the minimum latency)."""
        a, b = self._solve()
        x = float(device_us) - self._x0
        return (float(device_us) + self._y0 + a + b * x) * 1e-6


# --------------------------------------------------------------------------------------------
# A captured frame set
# --------------------------------------------------------------------------------------------
@dataclass
class RawCapture:
    """One frame set (all phases, illumination on) and optionally an ambient set.

    ``phases``: (P, H, W) float32 [DN] in sensor phase order: tap A (raw A, raw A&B), tap B
    (raw B), A+B or A-B by output mode; ``phases_b``: (P, H, W) tap B in raw A&B mode.
    ``ambient_phases``: the same for the set taken with the illumination off, or None.
    ``reference_shifts_deg``: (P,) reference shift of each phase (MODREF applied);
    ``phase_shifts_deg``: (P,) programmed Px_PHASE_SHIFT. ``fmod_hz`` [Hz];
    ``tint_us``: (P,) integration times [us]; ``temperature_c``: junction temperature of
    the set [deg C] (None if not yet valid); ``device_timestamps_us``: (P,) bridge clock at
    each phase's read-out start [us]; ``host_timestamps_s``: the same on the host clock [s]
    (:class:`ClockMapper`); ``receive_times_s``: (P,) host time each phase's data arrived;
    ``sequence`` / ``ambient_sequence``: frame counters; ``attempts``: frame sets tried;
    ``settings``: the :class:`SensorConfig` as a dict plus driver facts; ``codes``: the lit
    phases as received, (P, H, W) uint16 (the values of ``phases``), in the unsigned
    single-tap modes (raw A, raw B, A+B; None in the others).
    """

    phases: np.ndarray
    output_mode: OutputMode
    reference_shifts_deg: Tuple[int, ...]
    phase_shifts_deg: Tuple[int, ...]
    fmod_hz: float
    tint_us: Tuple[float, ...]
    temperature_c: Optional[float]
    device_timestamps_us: np.ndarray
    host_timestamps_s: np.ndarray
    receive_times_s: np.ndarray
    sequence: int
    phases_b: Optional[np.ndarray] = None
    ambient_phases: Optional[np.ndarray] = None
    ambient_phases_b: Optional[np.ndarray] = None
    ambient_sequence: Optional[int] = None
    ambient_device_timestamps_us: Optional[np.ndarray] = None
    ambient_host_timestamps_s: Optional[np.ndarray] = None
    attempts: int = 1
    settings: Dict[str, Any] = field(default_factory=dict)
    codes: Optional[np.ndarray] = None

    @property
    def shape(self) -> Tuple[int, int]:
        return tuple(self.phases.shape[-2:])

    @property
    def offset_valid(self) -> bool:
        """False in A-B mode, whose taps carry no offset."""
        return self.output_mode is not OutputMode.A_MINUS_B

    def tap_phase_indices(self) -> Tuple[int, ...]:
        """Phase index of tap k = 0..3 for this output mode (module docstring)."""
        ref = list(self.reference_shifts_deg)
        off = 180 if self.output_mode is OutputMode.RAW_B else 0
        if self.output_mode is OutputMode.A_PLUS_B:
            raise LimitError("output_mode: A+B carries no phase information; use raw A, "
                             "raw B, raw A&B or A-B for taps [DS p.32]")
        out = []
        for k in range(4):
            want = (90 * k + off) % 360
            if want not in ref:
                raise LimitError(f"phase_shifts: no phase at reference shift {want} deg "
                                 f"(have {tuple(ref)}); four taps need 0, 90, 180, 270")
            out.append(ref.index(want))
        return tuple(out)

    def _taps_of(self, stack: np.ndarray) -> np.ndarray:
        t = stack[list(self.tap_phase_indices())]
        if self.output_mode is OutputMode.A_MINUS_B:
            t = t * np.float32(0.5)
        return np.ascontiguousarray(t, dtype=np.float32)

    def taps(self) -> np.ndarray:
        """(4, H, W) float32 [DN]: tap k at reference shift k*pi/2, ambient kept."""
        return self._taps_of(self.phases)

    def ambient(self) -> np.ndarray:
        """(H, W) float32 [DN]: the ambient taps averaged over the phases of the set taken
        with the illumination off (each phase sees the same ambient light)."""
        if self.ambient_phases is None:
            raise LimitError("ambient: this capture was taken without an ambient frame")
        a = self.ambient_phases.mean(axis=0)
        if self.output_mode in (OutputMode.A_MINUS_B, OutputMode.A_PLUS_B):
            a = a * 0.5
        return a.astype(np.float32)

    def meta(self) -> dict:
        """JSON-able record of the settings and stamps (for a capture's ``meta``)."""
        m = dict(self.settings)
        m.update(
            output_mode=self.output_mode.name, fmod_hz=self.fmod_hz,
            reference_shifts_deg=list(self.reference_shifts_deg),
            phase_shifts_deg=list(self.phase_shifts_deg),
            tap_phase_indices=list(self.tap_phase_indices())
            if self.output_mode is not OutputMode.A_PLUS_B else None,
            tint_us=list(self.tint_us), temperature_c=self.temperature_c,
            sequence=self.sequence, ambient_sequence=self.ambient_sequence,
            device_timestamps_us=[int(v) for v in self.device_timestamps_us],
            host_timestamps_s=[float(v) for v in self.host_timestamps_s],
            ambient_device_timestamps_us=None if self.ambient_device_timestamps_us is None
            else [int(v) for v in self.ambient_device_timestamps_us],
            attempts=self.attempts, offset_valid=self.offset_valid, shape=list(self.shape))
        return m


def assemble_capture(raws, angles_deg, K, light_offset_m, dist=None, depth_gt=None,
                     meta: Optional[dict] = None):
    """A :class:`politof_node.capture.Capture` from raw captures at polarizer angles.

    ``raws``: A RawCaptures, one per angle of ``angles_deg`` (A,), or F lists of A for F
    modulation frequencies. Taps (A, 4, H, W) / (F, A, 4, H, W) float32 with the ambient
    kept, ambient (A, H, W) / (F, A, H, W). ``meta['sensor']`` lists each capture's
    :meth:`RawCapture.meta`.
    """
    multi = len(raws) > 0 and not isinstance(raws[0], RawCapture)
    groups = raws if multi else [raws]
    taps, amb, fm, metas = [], [], [], []
    for g in groups:
        f = {r.fmod_hz for r in g}
        if len(f) != 1:
            raise LimitError(f"assemble_capture: captures of one group differ in fmod {f}")
        fm.append(f.pop())
        taps.append(np.stack([r.taps() for r in g]))
        amb.append(np.stack([r.ambient() for r in g]))
        metas.append([r.meta() for r in g])
    m = dict(meta or {})
    m["sensor"] = metas if multi else metas[0]
    return Capture(taps=np.stack(taps) if multi else taps[0],
                   ambient=np.stack(amb) if multi else amb[0],
                   angles_deg=np.asarray(angles_deg, dtype=np.float64),
                   fmod_hz=np.asarray(fm) if multi else fm[0], K=np.asarray(K, float),
                   light_offset_m=np.asarray(light_offset_m, float), dist=dist,
                   depth_gt=depth_gt, meta=m)


# --------------------------------------------------------------------------------------------
# The driver
# --------------------------------------------------------------------------------------------
def _is_disconnect(e: usb.core.USBError) -> bool:
    return e.errno == _errno.ENODEV or getattr(e, "backend_error_code", None) == \
        LIBUSB_ERROR_NO_DEVICE


def serial_of(dev) -> Optional[str]:
    """The USB serial number of ``dev``, or None when it cannot be read (permissions)."""
    try:
        return dev.serial_number
    except (usb.core.USBError, ValueError, NotImplementedError):
        return None


@names_device_errors
class MLX75027Sensor:
    """The camera: an MLX75027 behind the politof USB bridge (see the module docstring).

    Build with :func:`politof_node.devices.registry.open_sensor`. ``finder()`` returns the
    matching pyusb devices (called again to reconnect); ``config``: the
    :class:`SensorConfig` applied at open and after a reconnect. ``retries``: frame sets a
    capture may lose (dropped phase, corrupt frame) before it fails; ``auto_reconnect``: on
    an unplug during a capture, find the bridge again by serial within
    ``reconnect_timeout_s``, run the start-up sequence, re-apply the configuration and
    carry on. ``clock``/``sleep``: host time [s] and sleep. ``url``: what
    the sensor was opened as, named on its errors (default ``description``).
    ``time_scale``: device time per programmed time (1 for hardware; an emulator may run
    faster), used to place a phase's timestamp within its frame.

    One thread owns a sensor object (the capture sequencer, or a node's worker thread): its
    calls are not synchronised against each other.
    """

    device_kind = "sensor"

    def __init__(self, finder: Callable[[], List[Any]], config: Optional[SensorConfig] = None,
                 *, serial: Optional[str] = None, description: str = "", retries: int = 3,
                 auto_reconnect: bool = True, reconnect_timeout_s: float = 10.0,
                 capture_timeout_s: Optional[float] = None,
                 clock: Optional[Callable[[], float]] = None,
                 sleep: Optional[Callable[[float], None]] = None, emulator=None,
                 time_scale: float = 1.0, url: Optional[str] = None):
        self._finder = finder
        self.url = url or description or None
        self.time_scale = float(time_scale)
        self._config = (config or SensorConfig()).validate()
        self.serial = serial
        self.description = description
        self.retries = int(retries)
        self.auto_reconnect = bool(auto_reconnect)
        self.reconnect_timeout_s = float(reconnect_timeout_s)
        self.capture_timeout_s = capture_timeout_s
        self._clock = clock or time.monotonic
        self._sleep = sleep or time.sleep
        self.emulator = emulator
        self.clock = ClockMapper()
        self.events: List[Tuple[float, str]] = []
        self.reconnects = 0
        self.chip_note: Optional[str] = None
        self.lot_number: Optional[int] = None
        self.info: Optional[proto.Info] = None
        self._dev = None
        self._buf = array.array("B", bytes(READ_SIZE))
        self._parser = proto.FrameParser()
        self._shadow: Dict[int, int] = {}
        self._streaming = False
        self._illumination = False
        self._standby_off_at = 0.0
        self._valid_from_us = 0
        self._last_set_start_us: Optional[int] = None
        self._closed = False

    # -- context manager ---------------------------------------------------------------------
    def __enter__(self) -> "MLX75027Sensor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self):
        return f"<MLX75027Sensor {self.description or ''} serial={self.serial}>"

    @property
    def config(self) -> SensorConfig:
        return self._config

    def ground_truth_depth(self) -> Optional[np.ndarray]:
        """Depth [m] (H, W) of what the camera sees when that is known: the scene of an
        emulated bridge; None for real hardware. Lets a capture carry ``depth_gt`` without
        its caller knowing whether the device is emulated."""
        fn = getattr(self.emulator, "ground_truth_depth", None)
        return None if fn is None else fn()

    def sensor_constants(self) -> Optional[dict]:
        """The sensor's constants (gain, read noise, saturation level, ADC bits, black level)
        when the device states them: an emulated bridge's; None for real hardware, whose
        constants come from `politof calibrate noise` and the calibration file."""
        fn = getattr(self.emulator, "sensor_constants", None)
        return None if fn is None else fn()

    @property
    def streaming(self) -> bool:
        return self._streaming

    # -- open / close ------------------------------------------------------------------------
    def open(self) -> "MLX75027Sensor":
        """Find the bridge, run the start-up sequence and apply the configuration."""
        devs = self._find()
        if not devs:
            raise DeviceNotFound(f"no MLX75027 USB bridge {self.description} "
                                 f"(serial {self.serial or 'any'}) is connected")
        if len(devs) > 1 and not self.serial:
            raise DeviceNotFound(f"{len(devs)} bridges match {self.description}; give the "
                                 f"serial number: {[serial_of(d) for d in devs]}")
        self._attach(devs[0])
        self._startup()
        return self

    def _find(self) -> List[Any]:
        try:
            return list(self._finder())
        except usb.core.NoBackendError as e:
            raise DeviceNotFound(f"libusb is not available: {e}") from None
        except usb.core.USBError as e:
            raise DeviceNotFound(f"USB enumeration failed: {e}") from None

    def _attach(self, dev) -> None:
        try:
            try:
                dev.set_configuration()
            except usb.core.USBError as e:
                if e.errno != _errno.EBUSY:
                    raise
            usb.util.claim_interface(dev, proto.INTERFACE)
        except usb.core.USBError as e:
            if _is_disconnect(e):
                raise DeviceDisconnected(f"bridge went away while opening: {e}") from None
            raise DeviceFault(f"cannot claim the bridge's interface: {e}") from None
        self._dev = dev
        self.serial = serial_of(dev) or self.serial
        self._parser = proto.FrameParser()
        self.clock.reset()
        self._shadow = {}
        self._streaming = False
        self._illumination = False
        self._closed = False
        self.info = proto.Info.parse(self._ctrl_in(Request.GET_INFO, 0, proto.INFO_SIZE))
        if self.info.protocol_version != proto.PROTOCOL_VERSION:
            raise ProtocolError(f"bridge speaks protocol {self.info.protocol_version}, this "
                                f"driver {proto.PROTOCOL_VERSION}")

    def _dispose(self) -> None:
        dev, self._dev = self._dev, None
        if dev is None:
            return
        try:
            usb.util.release_interface(dev, proto.INTERFACE)
        except (usb.core.USBError, ValueError):
            pass        # an unplugged device cannot release; the handle is closed anyway
        try:
            usb.util.dispose_resources(dev)
        except usb.core.USBError:
            pass

    def close(self) -> None:
        """Stop the stream, switch the illumination off, release the device. Safe to call
        twice and after an unplug."""
        if self._closed:
            return
        self._closed = True
        if self._dev is not None:
            for req in (Request.STREAM, Request.ILLUMINATION):
                try:
                    self._ctrl_out(req, 0)
                except DeviceError:
                    break
        self._streaming = False
        self._dispose()

    def _check_open(self) -> None:
        if self._closed or self._dev is None:
            raise DeviceDisconnected(f"bridge {self.serial} is closed")

    # -- control transfers -------------------------------------------------------------------
    def _usb_error(self, e: usb.core.USBError, what: str) -> DeviceError:
        if _is_disconnect(e):
            return DeviceDisconnected(f"bridge {self.serial}: {what}: device gone ({e})")
        if isinstance(e, usb.core.USBTimeoutError):
            return DeviceTimeout(f"bridge {self.serial}: {what}: timed out")
        if e.errno == _errno.EPIPE:
            try:
                st = self.status()
                why = st.describe_error()
            except DeviceError:
                why = "(status unavailable)"
            return DeviceFault(f"bridge {self.serial} refused {what}: {why}")
        return DeviceFault(f"bridge {self.serial}: {what}: {e}")

    def _ctrl_out(self, req: Request, value: int = 0, data: bytes = b"",
                  timeout_ms: int = 1000) -> None:
        if self._dev is None:
            raise DeviceDisconnected(f"bridge {self.serial} is not connected")
        try:
            self._dev.ctrl_transfer(proto.REQTYPE_OUT, int(req), value, 0, data or None,
                                    timeout_ms)
        except usb.core.USBError as e:
            raise self._usb_error(e, f"{req.name} 0x{value:04X}") from None

    def _ctrl_in(self, req: Request, value: int, length: int, timeout_ms: int = 1000) -> bytes:
        if self._dev is None:
            raise DeviceDisconnected(f"bridge {self.serial} is not connected")
        try:
            return bytes(self._dev.ctrl_transfer(proto.REQTYPE_IN, int(req), value, 0, length,
                                                 timeout_ms))
        except usb.core.USBError as e:
            raise self._usb_error(e, f"{req.name} 0x{value:04X}") from None

    def status(self) -> proto.Status:
        """The bridge's status (reading it clears the last error)."""
        return proto.Status.parse(self._ctrl_in(Request.GET_STATUS, 0, proto.STATUS_SIZE))

    def write_registers(self, writes: Sequence[Tuple[int, int]]) -> None:
        """Register writes in order, up to 256 per control transfer."""
        for chunk in proto.chunks(list(writes), proto.MAX_WRITE_LIST):
            self._ctrl_out(Request.REG_WRITE_LIST, 0, proto.pack_write_list(chunk))
            for a, v in chunk:
                self._shadow[a] = v

    def read_registers(self, addresses: Sequence[int]) -> Dict[int, int]:
        """{address: value}, read in bursts of consecutive addresses."""
        out: Dict[int, int] = {}
        for start, n in proto.contiguous_runs(addresses):
            data = self._ctrl_in(Request.REG_READ, start, n)
            if len(data) != n:
                raise ProtocolError(f"register read 0x{start:04X}+{n}: got {len(data)} bytes")
            for i, v in enumerate(data):
                out[start + i] = v
        return out

    def read_register(self, address: int) -> int:
        return self.read_registers([address])[address]

    def _verify(self, writes: Sequence[Tuple[int, int]]) -> None:
        want: Dict[int, int] = {}
        for a, v in writes:
            want[a] = v
        want.pop(mlx.REG_STREAM, None)
        want.pop(mlx.REG_STANDBY, None)
        if mlx.REG_TRIGGER in want:
            want[mlx.REG_TRIGGER] &= ~0x01      # self-clearing trigger bit [DS p.31]
        got = self.read_registers(list(want))
        bad = [(a, v, got.get(a)) for a, v in want.items() if got.get(a) != v]
        if bad:
            a, v, g = bad[0]
            raise DeviceFault(f"bridge {self.serial}: {len(bad)} registers read back wrong, "
                              f"e.g. 0x{a:04X} = 0x{g:02X}, written 0x{v:02X}")

    # -- start-up and configuration ----------------------------------------------------------
    def _startup(self) -> None:
        """Reset, chip id check and the start-up sequence up to stream-on [DS p.26-29]."""
        self._ctrl_out(Request.SENSOR_RESET)
        self._sleep(mlx.T6_RESET_TO_I2C_US * 1e-6)
        ids = self.read_registers([mlx.REG_LOT_NR2, mlx.REG_LOT_NR10, mlx.REG_DEVICE_TYPE])
        try:
            self.chip_note = mlx.check_chip_id(ids[mlx.REG_DEVICE_TYPE])
        except LimitError as e:
            raise DeviceFault(f"bridge {self.serial}: {e}") from None
        if self.chip_note:
            log.warning("sensor %s: %s", self.serial, self.chip_note)
        self.lot_number = mlx.lot_number(ids[mlx.REG_LOT_NR2], ids[mlx.REG_LOT_NR10])
        self._shadow = {}
        self.write_registers(mlx.CLOCK_SETUP)
        self.write_registers([(mlx.REG_STANDBY, 0x00)])
        self._standby_off_at = self._clock()
        self.write_registers(mlx.INIT_MAP)
        self._verify(mlx.CLOCK_SETUP + mlx.INIT_MAP)
        self._apply(self._config, streaming=False)

    def _apply(self, cfg: SensorConfig, streaming: bool) -> None:
        writes = cfg.to_register_writes()
        changed = [(a, v) for a, v in writes if self._shadow.get(a) != v]
        if streaming and changed:
            # several parameters at once while streaming: through the shadow registers so
            # that no frame sees half of them [DS p.35]
            self.write_registers([(mlx.REG_PARAM_HOLD, 1)])
            self.write_registers(changed)
            self.write_registers([(mlx.REG_PARAM_HOLD, 0)])
        else:
            self.write_registers(changed)
        self._verify(writes)
        self._config = cfg
        self._timing = cfg.timing()
        # frames that started before this point may carry the old settings
        self._valid_from_us = self.status().device_time_us

    def configure(self, config: SensorConfig) -> None:
        """Apply ``config`` (validated first: LimitError names the limit). While streaming,
        settings that may change on the fly go through PARAM_HOLD; the others (output mode,
        binning, ROI, MIPI, trigger mode) stop the stream, change and restart it."""
        config.validate()
        self._check_open()
        if not self._streaming:
            self._apply(config, streaming=False)
        elif config.streaming_safe(self._config):
            self._apply(config, streaming=True)
        else:
            self.stop()
            self._apply(config, streaming=False)
            self.start()

    # -- stream and illumination -------------------------------------------------------------
    def start(self) -> None:
        """Stream on (waiting out T7 = 12 ms after standby off [DS p.26]) and the
        illumination on."""
        self._check_open()
        if not self._illumination:
            self.set_illumination(True)
        if self._streaming:
            return
        wait = mlx.T7_STANDBY_TO_STREAM_MS * 1e-3 - (self._clock() - self._standby_off_at)
        if wait > 0:
            self._sleep(wait + 1e-4)
        self._ctrl_out(Request.STREAM, 1)
        self._parser.reset()
        self._streaming = True
        self._last_set_start_us = None

    def stop(self) -> None:
        """Stream off (frames already buffered in the bridge are dropped on the next start)."""
        if self._dev is not None and self._streaming:
            self._ctrl_out(Request.STREAM, 0)
        self._streaming = False

    def set_illumination(self, on: bool) -> None:
        """Enable or hold off the illumination driver (ambient frames)."""
        self._ctrl_out(Request.ILLUMINATION, 1 if on else 0)
        self._illumination = bool(on)

    def software_trigger(self) -> None:
        """Start a frame in software trigger mode (ignored during a frame [DS p.31])."""
        self.write_registers([mlx.SOFTWARE_TRIGGER_WRITE])

    def temperature_c(self) -> float:
        """Junction temperature [deg C] from 0x1403 (valid after the first phase) [DS p.49]."""
        self._check_open()
        return mlx.temperature_c(self.read_register(mlx.REG_TEMPERATURE))

    # -- reconnect ---------------------------------------------------------------------------
    def reconnect(self, reason: str = "device disconnected") -> None:
        """Find the bridge again by serial, run the start-up sequence, re-apply the
        configuration and restore the stream. DeviceDisconnected if it does not return
        within ``reconnect_timeout_s``."""
        was_streaming = self._streaming
        self._dispose()
        t0 = self._clock()
        while True:
            devs = self._find()
            if devs:
                break
            if self._clock() - t0 > self.reconnect_timeout_s:
                self._closed = True
                raise DeviceDisconnected(f"bridge {self.serial}: {reason}; not found again "
                                         f"within {self.reconnect_timeout_s:.1f} s")
            self._sleep(0.05)
        self._attach(devs[0])
        self._startup()
        if was_streaming:
            self.start()
        self.reconnects += 1
        msg = (f"bridge {self.serial}: {reason}; found again after "
               f"{self._clock() - t0:.2f} s, start-up sequence and configuration re-applied"
               f"{', stream restarted' if was_streaming else ''}")
        log.warning(msg)
        self.events.append((self._clock(), msg))

    # -- frames ------------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> bytes:
        try:
            n = self._dev.read(proto.EP_FRAMES, self._buf, max(1, int(timeout_s * 1000)))
        except usb.core.USBTimeoutError:
            raise
        except usb.core.USBError as e:
            raise self._usb_error(e, "bulk read") from None
        return bytes(memoryview(self._buf)[:n])

    def _frame_matches(self, h: proto.FrameHeader) -> bool:
        """The frame was taken with the current settings (stale frames after a change are
        skipped, not counted as errors)."""
        cfg = self._config
        n = h.phase_index
        if h.phase_count != cfg.phase_count or h.output_mode != int(cfg.output_mode):
            return False
        if (h.height, h.width) != cfg.output_shape or h.fmod_mhz != round(cfg.fmod_hz / 1e6):
            return False
        if h.tint_ticks != mlx.integration_ticks(cfg.tint_us[n], cfg.hmax):
            return False
        return h.phase_shift_deg == mlx.shift_code(cfg.phase_shifts_deg[n]) * 45 and \
            h.modref == cfg.modref

    def _set_start_us(self, h: proto.FrameHeader) -> float:
        """Device time [us] of the trigger of the frame a phase belongs to."""
        return h.timestamp_us - self._timing.readout_start_us(h.phase_index) \
            * self._time_factor()

    def _time_factor(self) -> float:
        return self.time_scale

    def _collect(self, want_ambient: bool, after_us: float, timeout_s: float,
                 retries: int) -> Tuple[List[Tuple[proto.Frame, float]], int]:
        """The first complete frame set that started at or after device time ``after_us``
        with the illumination state wanted. Returns its frames (phase order, with receive
        times) and the number of sets tried."""
        cfg = self._config
        P = cfg.phase_count
        soft = cfg.trigger == "software"
        sets: Dict[int, Dict[int, Tuple[proto.Frame, float]]] = {}
        failed: set = set()
        reasons: List[str] = []
        attempts = 0
        deadline = self._clock() + timeout_s
        read_timeout = max(0.05, 3.0 * self._timing.frame_length_us * 1e-6
                           * self._time_factor())

        def fail(seq: int, why: str):
            nonlocal attempts
            if seq in failed:
                return
            failed.add(seq)
            sets.pop(seq, None)
            attempts += 1
            reasons.append(why)
            if attempts > retries:
                raise DeviceFault(f"bridge {self.serial}: no complete frame set after "
                                  f"{attempts} attempts: {'; '.join(reasons[-4:])}")
            if soft:
                self.software_trigger()

        if soft:
            self.software_trigger()
        while True:
            remaining = deadline - self._clock()
            if remaining <= 0:
                raise DeviceTimeout(
                    f"bridge {self.serial}: no complete {'ambient' if want_ambient else 'lit'}"
                    f" frame set within {timeout_s:.2f} s"
                    + (f" ({'; '.join(reasons[-4:])})" if reasons else ""))
            try:
                data = self._read(min(remaining, read_timeout))
            except usb.core.USBTimeoutError:
                reasons.append("bulk read timed out")
                if soft:
                    self.software_trigger()
                continue
            recv = self._clock()
            self._parser.feed(data)
            while True:
                try:
                    fr = self._parser.next_frame()
                except ProtocolError as e:
                    bad = self._parser.last_bad_header
                    if bad is not None:
                        fail(bad.sequence, str(e))
                    else:
                        reasons.append(str(e))
                    continue
                if fr is None:
                    break
                h = fr.header
                # read-out end: the earliest the bridge can have sent the last byte
                self.clock.add(h.timestamp_us + self._timing.readout_us
                               * self._time_factor(), recv)
                if not self._frame_matches(h):
                    continue
                start = self._set_start_us(h)
                if start < max(after_us, self._valid_from_us) - 1:
                    continue
                if h.sequence in failed:
                    continue
                if h.ambient != want_ambient or (not want_ambient and not h.illuminated):
                    # the illumination changed during this set: not one of ours
                    failed.add(h.sequence)
                    sets.pop(h.sequence, None)
                    continue
                for s in [s for s in sets if s < h.sequence]:
                    miss = sorted(set(range(P)) - set(sets[s]))
                    fail(s, f"frame {s}: phase {miss} lost")
                cur = sets.setdefault(h.sequence, {})
                expect = max(cur) + 1 if cur else 0
                if h.phase_index != expect:
                    fail(h.sequence, f"frame {h.sequence}: phase {h.phase_index} after "
                                     f"{expect - 1}, phase(s) lost"
                         + (" (bridge FIFO overflow)" if h.flags & proto.Flag.OVERFLOW
                            else ""))
                    continue
                cur[h.phase_index] = (fr, recv)
                if len(cur) == P:
                    return [cur[k] for k in range(P)], attempts + 1

    def _build(self, lit, amb, attempts: int) -> RawCapture:
        cfg = self._config
        mode = cfg.output_mode

        def stack(frames):
            codes = np.stack([f.values() for f, _ in frames])
            a = codes.astype(np.float32)
            if mode is OutputMode.RAW_AB:
                return (np.ascontiguousarray(a[..., 0::2]), np.ascontiguousarray(a[..., 1::2]),
                        None)
            return a, None, codes if codes.dtype == np.uint16 else None

        ph, ph_b, codes = stack(lit)
        hdrs = [f.header for f, _ in lit]
        ts = np.array([h.timestamp_us for h in hdrs], dtype=np.int64)
        temps = [mlx.temperature_c(h.temp_code) for h in hdrs if h.flags & proto.Flag.TEMP_VALID]
        raw = RawCapture(
            phases=ph, phases_b=ph_b, output_mode=mode,
            reference_shifts_deg=tuple(mlx.reference_shift_deg(h.phase_shift_deg, h.modref)
                                       for h in hdrs),
            phase_shifts_deg=tuple(h.phase_shift_deg for h in hdrs),
            fmod_hz=hdrs[0].fmod_mhz * 1e6,
            tint_us=tuple(h.tint_ticks / mlx.TICKS_PER_US for h in hdrs),
            temperature_c=float(np.mean(temps)) if temps else None,
            device_timestamps_us=ts,
            host_timestamps_s=np.array([self.clock.to_host_s(t) for t in ts]),
            receive_times_s=np.array([r for _, r in lit]), sequence=hdrs[0].sequence,
            attempts=attempts, codes=codes,
            settings=dict(config=cfg.to_dict(), serial=self.serial, lot_number=self.lot_number,
                          reconnects=self.reconnects, clock_skew_ppm=self.clock.skew_ppm,
                          frame_rate_hz=self._timing.frame_rate_hz))
        if amb is not None:
            a, a_b, _ = stack(amb)
            raw.ambient_phases, raw.ambient_phases_b = a, a_b
            raw.ambient_sequence = amb[0][0].header.sequence
            ats = np.array([f.header.timestamp_us for f, _ in amb], dtype=np.int64)
            raw.ambient_device_timestamps_us = ats
            raw.ambient_host_timestamps_s = np.array([self.clock.to_host_s(t) for t in ats])
        return raw

    def _default_timeout(self) -> float:
        if self.capture_timeout_s is not None:
            return self.capture_timeout_s
        set_s = self._timing.frame_length_us * 1e-6 * self._time_factor()
        return 2.0 + 3.0 * set_s * (self.retries + 2)

    def capture(self, n_phases: int = 4, ambient: bool = True, *,
                timeout_s: Optional[float] = None, retries: Optional[int] = None) -> RawCapture:
        """A frame set that started after this call (illumination on) and, with
        ``ambient``, the next set with the illumination held off; the illumination is on
        again afterwards. Lost phases and corrupt frames are retried up to ``retries`` sets
        (then DeviceFault); each set must complete within ``timeout_s`` (DeviceTimeout); an
        unplug reconnects once (``auto_reconnect``) and starts over."""
        if n_phases != self._config.phase_count:
            raise LimitError(f"n_phases: {n_phases}, but the sensor is configured for "
                             f"{self._config.phase_count} phases")
        retries = self.retries if retries is None else int(retries)
        reconnected = False
        while True:
            try:
                return self._capture_once(ambient, timeout_s, retries)
            except DeviceDisconnected as e:
                if not self.auto_reconnect or reconnected or self._closed:
                    raise
                self.reconnect(str(e))
                reconnected = True

    def _capture_once(self, ambient: bool, timeout_s: Optional[float], retries: int
                      ) -> RawCapture:
        self._check_open()
        self.start()
        timeout_s = self._default_timeout() if timeout_s is None else timeout_s
        after = self.status().device_time_us
        lit, n1 = self._collect(False, after, timeout_s, retries)
        amb, n2 = None, 0
        if ambient:
            self.set_illumination(False)
            try:
                amb, n2 = self._collect(True, self.status().device_time_us, timeout_s,
                                        retries)
            finally:
                try:
                    self.set_illumination(True)
                except DeviceError:
                    pass
        raw = self._build(lit, amb, n1 + n2)
        self._last_set_start_us = int(self._set_start_us((amb or lit)[0][0].header))
        return raw

    def frame_sets(self, timeout_s: Optional[float] = None,
                   ambient_wanted: Optional[Callable[[], bool]] = None
                   ) -> Iterator[RawCapture]:
        """Every complete lit frame set from now on, in order: the stream a node publishes.
        Lost sets are skipped; DeviceTimeout if none arrives in time; an unplug reconnects
        (``auto_reconnect``) and the stream goes on from there.

        ``ambient_wanted()``, asked after each lit set: True holds the illumination off for
        the next set, which becomes the ambient set of the lit set after it (that set comes
        with ``ambient_phases``), so the stream loses one frame period, not a restart. The
        illumination is switched right after a set's last phase arrived, in the idle time
        before the next set starts, and is on again when the stream ends."""
        self.start()
        after = self.status().device_time_us
        timeout = timeout_s or self._default_timeout()
        amb = None
        try:
            while True:
                try:
                    if not self._illumination:
                        amb, _ = self._collect(True, after, timeout, retries=1 << 30)
                        self.set_illumination(True)
                        after = self._set_start_us(amb[0][0].header) + 1
                    lit, n = self._collect(False, after, timeout, retries=1 << 30)
                except DeviceDisconnected as e:
                    if not self.auto_reconnect or self._closed:
                        raise
                    self.reconnect(str(e))
                    after = self.status().device_time_us
                    amb = None
                    continue
                after = self._set_start_us(lit[0][0].header) + 1
                if ambient_wanted is not None and ambient_wanted():
                    self.set_illumination(False)
                raw = self._build(lit, amb, n)
                amb = None
                yield raw
        finally:
            if not self._illumination and self._dev is not None and not self._closed:
                try:
                    self.set_illumination(True)
                except DeviceError:
                    pass


# --------------------------------------------------------------------------------------------
# URLs
# --------------------------------------------------------------------------------------------
def open_usb(url: str, location: str, query, config: Optional[SensorConfig] = None,
             **options) -> MLX75027Sensor:
    """``usb://VVVV:PPPP/SERIAL``: the bridge found by VID:PID (hex; default the project's)
    and USB serial number (default: the only one plugged in), through libusb."""
    if query:
        raise LimitError(f"{url}: unknown parameter(s) {', '.join(sorted(query))}; usb:// "
                         "takes none")
    ids, _, serial = location.partition("/")
    vid, pid = proto.VENDOR_ID, proto.PRODUCT_ID
    if ids:
        try:
            v, p = ids.split(":")
            vid, pid = int(v, 16), int(p, 16)
        except ValueError:
            raise DeviceNotFound(f"usb://{ids}: expected usb://VVVV:PPPP[/SERIAL]") from None
    serial = serial.strip("/") or None

    def finder():
        devs = list(usb.core.find(find_all=True, idVendor=vid, idProduct=pid))
        return [d for d in devs if serial is None or serial_of(d) == serial]

    s = MLX75027Sensor(finder, config, serial=serial,
                       description=f"usb://{vid:04x}:{pid:04x}", url=url, **options)
    return s.open()


#: the sensor transports of this module, by URL scheme (:mod:`politof_node.devices.registry`)
URL_SCHEMES = {"usb": open_usb}
