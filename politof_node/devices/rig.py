"""The two devices of the camera as one rig: open, recover, capture on a schedule. No ROS.

:class:`Devices` holds the K10CR1 stage and the MLX75027 sensor opened by URL
(:mod:`.registry`), the :class:`~.sequencer.CaptureSequencer` over them, their open /
reconnect state and error counters; :class:`Acquisition` runs the capture schedule of
``mode`` as a thread and hands each :class:`Shot` to a callback:

- ``pair`` / ``list``: move to each angle of ``angles_deg`` in turn, capture the four phases
  and an ambient frame there;
- ``continuous``: stream cross frames at the sensor's frame rate (the ambient frame of the
  last refresh reused), and every ``parallel_every_s`` move to 0 deg, take parallel frames
  at rest there with a fresh ambient, and move back (METHOD.md section 6: only sigma needs
  the parallel frame);
- ``sweep``: the stage turns slowly and without stopping between the two angles of
  ``sweep_angles_deg`` (default 45 and 135 deg, around cross) while the sensor streams at its
  frame rate; a fresh ambient frame is taken at each end. The processing fits the scattering
  state over the angles seen (METHOD.md section 7);

In both, one sensor stream runs through the moves and the stops: each move ends with an
ambient set taken inside the stream (one frame period without a lit frame) and a frequency
set at rest that carries it; there is no still capture, which would restart the stream.
- ``idle``: no automatic captures.

Every capture is a frequency set (``frequencies_hz``, 2-4 frequencies, default 80 / 60 / 50
MHz; one entry for single-frequency captures): at each polarizer state the sensor is
reconfigured to each frequency in turn and captures there, so the F captures of one depth
frame share the polarizer state; each :class:`Shot` says which frequency of how many it
holds (``frequency_index``, ``frequency_count``). Continuous mode streams the set frame set
by frame set at the sensor's rate (the frequency changed between them under PARAM_HOLD).

Every move of ``continuous`` and ``sweep`` streams frames while the stage turns: each frame
gets the polarizer angle of the stage's position reports interpolated to its exposure
(:class:`~.positions.PositionTrack`) and is marked ``moving``, so that depth never stops.

A stage that goes away while the sensor works (``continuous`` and ``sweep``) does not stop
the stream: frames go on at the angle the polarizer was left at, with the measured angle NaN,
while the stage is reopened in the background; lost during a move (which the K10CR1, on its
own supply, finishes), the frames until that move would have ended get the angle predicted at
the configured velocity, marked moving. After the replug it homes again and the schedule
resumes.

A failing device is reported (its error names it: :class:`~.errors.DeviceError`), reopened
every ``reconnect_interval_s`` (the sensor re-runs its start-up sequence and configuration,
the stage re-applies its parameters and homes again if it lost its homing), and the
schedule carries on where it was.  ``politof_node.ros.driver_node`` publishes the shots.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, List, Optional

import numpy as np

from ..config import ConfigError
from ..counters import Counts
from ..frequencies import DEFAULT_FREQUENCY_SET_HZ, frequency_set_mhz
from .errors import DeviceDisconnected, DeviceError, DeviceFault, DeviceNotFound, LimitError
from .mlx75027 import SensorConfig
from .positions import PositionTrack, exposure_time
from .registry import open_sensor, open_stage
from .sequencer import CaptureSequencer, SequencerConfig, angle_difference_deg

MODES = ("pair", "continuous", "sweep", "list", "idle")
#: modes that stream frames at the sensor's rate (and go on without the stage)
STREAMING_MODES = ("continuous", "sweep")
OUTPUT_MODES = {"raw_a": "RAW_A", "raw_b": "RAW_B"}


@dataclass
class RigConfig:
    """The devices and the capture schedule (the driver node's parameters of the same
    names: ``politof_node.ros.driver_node``)."""

    stage_url: str = "sim://stage?world=camera&time_scale=20"
    sensor_url: str = "sim://sensor?world=camera&scene=0&fog=thick&width=640&height=480"
    fmod_hz: float = 0.0
    frequencies_hz: List[float] = field(default_factory=lambda: list(DEFAULT_FREQUENCY_SET_HZ))
    integration_time_us: float = 300.0
    sensor_frame_rate_hz: float = 30.0
    binning: int = 1
    output_mode: str = "raw_a"
    mode: str = "pair"
    angles_deg: List[float] = field(default_factory=lambda: [90.0, 0.0])
    parallel_every_s: float = 5.0
    settle_s: float = 0.05
    angle_tolerance_deg: float = 0.2
    rate_hz: float = 0.0
    home_on_start: bool = True
    polarizer_zero_deg: float = 0.0
    min_angle_deg: float = -180.0
    max_angle_deg: float = 360.0
    stage_velocity_deg_s: float = 10.0
    reconnect_interval_s: float = 1.0
    sweep_angles_deg: List[float] = field(default_factory=lambda: [45.0, 135.0])
    stream_without_stage: bool = True

    def __post_init__(self):
        if self.mode not in MODES:
            raise ConfigError(f"mode: {self.mode!r}; one of {', '.join(MODES)}")
        if self.output_mode not in OUTPUT_MODES:
            raise ConfigError(f"output_mode: {self.output_mode!r}; one of "
                              f"{', '.join(OUTPUT_MODES)} (the estimator needs the offset)")
        if not self.angles_deg:
            raise ConfigError("angles_deg: need at least one angle")
        for a in self.angles_deg:
            self.check_angle(a)
        if self.mode in ("pair", "continuous") and len(self.angles_deg) != 2:
            raise ConfigError(f"angles_deg: {self.mode} mode takes [cross, parallel], got "
                              f"{self.angles_deg} (mode 'list' cycles through any angles)")
        if len(self.sweep_angles_deg) != 2 or abs(angle_difference_deg(
                *(float(a) for a in self.sweep_angles_deg))) < 10.0:
            raise ConfigError(f"sweep_angles_deg: two angles at least 10 deg apart (mod 180), "
                              f"got {self.sweep_angles_deg}")
        for a in self.sweep_angles_deg:
            self.check_angle(a)
        if self.binning not in (1, 2, 4, 8):
            raise ConfigError(f"binning: 1, 2, 4 or 8, got {self.binning}")
        if self.reconnect_interval_s <= 0:
            raise ConfigError("reconnect_interval_s: must be > 0")
        if len(self.frequencies_hz) > 1:
            try:
                frequency_set_mhz(self.frequencies_hz)
            except ValueError as e:
                raise ConfigError(f"frequencies_hz: {e}") from None

    @property
    def frequency_set(self) -> List[float]:
        """The frequencies [Hz] of one depth frame, in capture order: ``[fmod_hz]`` when it
        is set (> 0: a single frequency), else ``frequencies_hz``."""
        if self.fmod_hz > 0 or not self.frequencies_hz:
            return [float(self.fmod_hz)]
        return [float(f) for f in self.frequencies_hz]

    def check_angle(self, angle_deg: float) -> None:
        """LimitError unless ``angle_deg`` is finite and within the configured range."""
        if not math.isfinite(angle_deg):
            raise LimitError(f"angle {angle_deg}: not a finite number", device="stage")
        if not self.min_angle_deg <= angle_deg <= self.max_angle_deg:
            raise LimitError(f"angle {angle_deg} deg outside [{self.min_angle_deg}, "
                             f"{self.max_angle_deg}] (min_angle_deg, max_angle_deg)",
                             device="stage")

    def sensor_config(self, fmod_hz: Optional[float] = None) -> SensorConfig:
        """The :class:`SensorConfig` of these parameters at ``fmod_hz`` [Hz] (default the
        set's first frequency), validated: LimitError."""
        f = self.frequency_set[0] if fmod_hz is None else float(fmod_hz)
        return SensorConfig(fmod_hz=f, tint_us=self.integration_time_us,
                            frame_rate_hz=self.sensor_frame_rate_hz,
                            output_mode=OUTPUT_MODES[self.output_mode],
                            binning=self.binning).validate()


@dataclass
class Shot:
    """One capture ready to publish: ``raw`` (a mlx_driver.RawCapture), the polarizer
    angles [deg] relative to the source, the ambient sum (H, W) with its frame count and
    host (monotonic) time; ``frequency_index`` of ``frequency_count`` in the frequency set;
    ``moving``: the stage turned while the frame was exposed (the measured angle is then the
    reports' at the exposure)."""

    raw: object
    angle_commanded_deg: float
    angle_measured_deg: float
    ambient_sum: np.ndarray
    ambient_count: int
    ambient_time: float
    frequency_index: int = 0
    frequency_count: int = 1
    moving: bool = False


class Devices:
    """The two devices, the capture sequencer over them, their open/reconnect state and
    error counters. Thread-safe through ``lock``, which every user holds while talking to a
    device (the sequencer is not thread-safe by itself)."""

    def __init__(self, cfg: RigConfig):
        self.cfg = cfg
        self.lock = threading.RLock()
        self.stage = None
        self.sensor = None
        self.sequencer = None                # devices.sequencer.CaptureSequencer
        self.stage_error = "not opened yet"
        self.sensor_error = "not opened yet"
        self.errors = Counts()
        self.stage_reconnects = 0
        self.sensor_reopens = 0
        self.events: List[str] = []
        self.angle_commanded = math.nan      # relative to the source [deg]
        self.angle_measured = math.nan
        self._next_try = {"stage": 0.0, "sensor": 0.0}
        #: host time the stage was lost at (NaN: it is not lost)
        self.stage_lost_since = math.nan
        #: the stage is homing again after a reopen (in the background)
        self.rehoming = False
        self._stage_thread: Optional[threading.Thread] = None

    def _note(self, text: str) -> None:
        self.events.append(f"{time.strftime('%H:%M:%S')} {text}")
        del self.events[:-20]

    @property
    def ok(self) -> bool:
        return self.sequencer is not None and not self.stage_error and not self.sensor_error

    # -- open / recover ----------------------------------------------------------------------
    @property
    def sensor_ok(self) -> bool:
        return self.sensor is not None and not self.sensor_error

    def ensure(self, log: Callable[[str], None], stage_in_background: bool = False) -> bool:
        """Open or reopen whatever is down (rate limited); True when both are usable.
        ``stage_in_background``: a lost stage is reopened (and homed) in a thread of its
        own, so that the caller may stream from the sensor meanwhile (the caller holds the
        lock; the thread takes it only to install the new sequencer)."""
        now = time.monotonic()
        changed = False
        if self.sensor is None or self.sensor_error:
            if now >= self._next_try["sensor"]:
                self._next_try["sensor"] = now + self.cfg.reconnect_interval_s
                changed |= self._recover_sensor(log)
        if self.stage is None or self.stage_error:
            if self._stage_thread is not None and self._stage_thread.is_alive():
                pass
            elif now >= self._next_try["stage"]:
                self._next_try["stage"] = now + self.cfg.reconnect_interval_s
                if stage_in_background and self.stage is not None:
                    self._stage_thread = threading.Thread(
                        target=self._recover_stage_in_background, args=(log,),
                        name="stage-reconnect", daemon=True)
                    self._stage_thread.start()
                else:
                    changed |= self._recover_stage(log)
        if changed or (self.sequencer is None and not self.stage_error
                       and not self.sensor_error):
            self.new_sequencer()
        return self.ok

    def new_sequencer(self) -> None:
        """A fresh sequencer: after a (re)open or a homing its cached angle means nothing."""
        self.sequencer = None
        if self.stage is None or self.sensor is None or self.stage_error or self.sensor_error:
            return
        c = self.cfg
        mode = c.mode if c.mode in ("pair", "continuous", "list") else "list"
        sc = SequencerConfig(mode=mode, angles_deg=list(c.angles_deg),
                             parallel_every_s=c.parallel_every_s, settle_s=c.settle_s,
                             ambient_every=1, polarizer_zero_deg=c.polarizer_zero_deg,
                             angle_tolerance_deg=c.angle_tolerance_deg)
        self.sequencer = CaptureSequencer(self.stage, self.sensor, sc)
        self.angle_commanded = self.angle_measured = math.nan

    def _unavailable(self, which: str, e: DeviceError, log) -> bool:
        """Count and report (once per distinct error) that the stage or sensor is away."""
        self.errors.inc(f"{which} {type(e).__name__}")
        msg = f"{type(e).__name__}: {e}"
        if which == "stage" and not math.isfinite(self.stage_lost_since):
            self.stage_lost_since = time.monotonic()
        if msg != getattr(self, f"{which}_error"):
            log(f"{which} unavailable: {msg}; retrying every "
                f"{self.cfg.reconnect_interval_s:g} s")
        setattr(self, f"{which}_error", msg)
        return False

    def _recover_sensor(self, log) -> bool:
        try:
            if self.sensor is None:
                # the driver reconnects itself (not inside capture()), so that an unplug is
                # seen, reported on /diagnostics and retried without blocking for long
                self.sensor = open_sensor(self.cfg.sensor_url, self.cfg.sensor_config(),
                                          auto_reconnect=False,
                                          reconnect_timeout_s=self.cfg.reconnect_interval_s)
                self._note(f"sensor opened ({self.sensor.serial})")
            else:
                self.sensor.reconnect(self.sensor_error or "reconnect")
                self.sensor_reopens += 1
                self._note("sensor reconnected, configuration re-applied")
            self.sensor_error = ""
            log(self.events[-1])
            return True
        except DeviceError as e:
            return self._unavailable("sensor", e, log)

    def _recover_stage_in_background(self, log) -> None:
        if self._recover_stage(log, home_apart=True):
            with self.lock:
                self.new_sequencer()

    def _recover_stage(self, log, home_apart: bool = False) -> bool:
        """Open or reopen the stage (homing it if configured); ``home_apart``: after a
        reopen, home as a step of its own, with ``rehoming`` set meanwhile (the stream reads
        the polarizer's angle from the stage's reports while it turns)."""
        try:
            if self.stage is None:
                self.stage = open_stage(self.cfg.stage_url,
                                        velocity_deg_s=self.cfg.stage_velocity_deg_s)
                self._note(f"stage opened ({self.stage.info.serial})")
                if self.cfg.home_on_start:
                    self.stage.home()
                    self._note("stage homed")
            else:
                rep = self.stage.reconnect(timeout=self.cfg.reconnect_interval_s,
                                           rehome=self.cfg.home_on_start and not home_apart)
                self.stage_reconnects += 1
                self._note(f"stage reconnected: {rep.message}")
                if home_apart and self.cfg.home_on_start and not rep.homed:
                    self.rehoming = True
                    try:
                        self.stage.home()
                    finally:
                        self.rehoming = False
                    self._note("stage re-homed")
            self.stage_error = ""
            self.stage_lost_since = math.nan
            log(self.events[-1])
            return True
        except DeviceError as e:
            return self._unavailable("stage", e, log)

    def fail(self, exc: DeviceError, which: Optional[str] = None) -> str:
        """Record a device error (of the device it names, else ``which``, else the stage);
        disconnects mark the device for reopening. Returns the device name."""
        which = exc.device or which or "stage"
        exc.named(which, getattr(self.cfg, f"{which}_url"))
        self.errors.inc(f"{which} {type(exc).__name__}")
        self._note(f"{type(exc).__name__}: {exc}")
        if isinstance(exc, (DeviceDisconnected, DeviceNotFound)):
            setattr(self, f"{which}_error", f"{type(exc).__name__}: {exc}")
            self._next_try[which] = 0.0
            self.sequencer = None
            if which == "stage" and not math.isfinite(self.stage_lost_since):
                self.stage_lost_since = time.monotonic()
        else:
            # the sequencer's cached angle may be wrong after a failed move or capture
            self.new_sequencer()
        return which

    # -- the operations (callers hold the lock) -----------------------------------------------
    def move(self, angle_deg: float) -> float:
        """Move the polarizer to ``angle_deg`` relative to the source (checked against the
        configured range); the measured angle [deg]."""
        self.cfg.check_angle(angle_deg)
        self.angle_commanded, self.angle_measured = float(angle_deg), math.nan
        self.angle_measured = float(self.sequencer.move(float(angle_deg)))
        return self.angle_measured

    def tune(self, fmod_hz: float) -> None:
        """Set the sensor's modulation frequency [Hz] (the other settings as configured);
        nothing is written when it is there already."""
        if float(self.sensor.config.fmod_hz) != float(fmod_hz):
            self.sensor.configure(self.cfg.sensor_config(fmod_hz))

    def capture_at(self, angle_deg: float):
        """A sequencer capture (taps + ambient policy) at ``angle_deg``: a PolarCapture."""
        self.cfg.check_angle(angle_deg)
        if self.angle_commanded != angle_deg:
            self.angle_commanded, self.angle_measured = float(angle_deg), math.nan
        cap = self.sequencer.capture_at(float(angle_deg))
        self.angle_commanded = cap.commanded_angle_deg
        self.angle_measured = cap.measured_angle_deg
        return cap

    def close(self) -> None:
        """Close both devices (the stage left stopped); a failure to close one is counted
        and does not keep the other open."""
        for which, d in (("sensor", self.sensor), ("stage", self.stage)):
            try:
                if d is not None:
                    d.close()
            except DeviceError as e:
                self.errors.inc(f"{which} {type(e).__name__} on close")


def ambient_of(raw):
    """(sum (H, W) uint16, count) of a RawCapture's ambient phase frames (an exact integer
    image, unlike their mean)."""
    a = np.asarray(raw.ambient_phases, dtype=np.float64)
    s = np.rint(a.sum(axis=0))
    return np.clip(s, 0, 65535).astype(np.uint16), int(a.shape[0])


class Acquisition:
    """The capture schedule of ``mode`` as a thread, emitting :class:`Shot` objects.

    Moves and captures with an ambient frame go through the lead's
    :class:`politof_node.devices.sequencer.CaptureSequencer` (pair and list modes, every
    parallel visit of continuous mode); between the visits continuous mode streams the
    sensor's frame sets (``MLX75027Sensor.frame_sets``) at the sensor's frame rate, with the
    ambient frame of the last visit. ROS-free: ``emit(shot)`` publishes, ``log(text)`` logs.
    Device errors go to :meth:`Devices.fail`; the loop waits for :meth:`Devices.ensure` to
    bring the device back and resumes the schedule.
    """

    def __init__(self, cfg: RigConfig, dev: Devices, emit: Callable[[Shot], None],
                 log: Callable[[str], None]):
        self.cfg = cfg
        self.dev = dev
        self.emit = emit
        self.log = log
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="acquisition", daemon=True)
        self._ambient = None            # (sum, count, host time) of the newest ambient
        self._last_parallel = -math.inf
        self._idx = 0
        #: the stage's position reports, interpolated to each frame's exposure
        self.track = PositionTrack()
        #: (angle [deg], host time [s]): where the polarizer stands from that time on (the
        #: target of the newest move and when it should have ended); None: unknown
        self.resting: Optional[tuple] = None
        self._sweep_end = 1
        #: the sensor's stream (``MLX75027Sensor.frame_sets``), kept open from one
        #: :meth:`_stream` to the next so that no frame set is lost between them, and the
        #: index in the frequency set of its next frame
        self._it = None
        self._k = 0
        #: an ambient set is wanted in the stream (taken at the next set boundary)
        self._want_ambient = False

    def start(self) -> "Acquisition":
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def _end_stream(self) -> None:
        """Close the sensor's stream (before any other use of the sensor, after an error);
        the next :meth:`_stream` opens a new one at the start of a frequency set."""
        it, self._it, self._k = self._it, None, 0
        self._want_ambient = False
        if it is not None:
            it.close()

    def _ambient_wanted(self) -> bool:
        """Asked by the stream after each lit set (frame ``_k`` of the frequency set): take
        the next set without illumination, when that makes the set after it, which brings
        the ambient, the first of a frequency set."""
        if not self._want_ambient or (self._k + 1) % len(self.cfg.frequency_set):
            return False
        self._want_ambient = False
        return True

    def _pace(self, t0: float) -> None:
        if self.cfg.rate_hz > 0:
            left = 1.0 / self.cfg.rate_hz - (time.monotonic() - t0)
            if left > 0:
                self._stop.wait(left)

    def _run(self) -> None:
        while not self._stop.is_set():
            streaming = self.cfg.mode in STREAMING_MODES and self.cfg.stream_without_stage
            with self.dev.lock:
                ok = self.dev.ensure(self.log, stage_in_background=streaming)
                without_stage = (not ok and streaming and self.dev.sensor_ok
                                 and self._ambient is not None)
            if without_stage:
                self._guarded(self._stream_without_stage)
                continue
            if not ok:
                self._stop.wait(0.1)
                continue
            if self.cfg.mode == "idle":
                self._stop.wait(0.1)
                continue
            self._guarded({"continuous": self._continuous,
                           "sweep": self._sweep}.get(self.cfg.mode, self._step_list))

    def _guarded(self, step: Callable[[], None]) -> None:
        """Run one step of the schedule; device errors go to :meth:`Devices.fail`, any other
        error is counted and logged (the node stays alive)."""
        try:
            step()
        except DeviceError as e:
            with self.dev.lock:
                self._close_stream_quietly()
                self.dev.fail(e)
            self.log(f"device error: {type(e).__name__}: {e}")
            self._stop.wait(0.05)
        except Exception as e:  # keep the node alive; the error is counted and logged
            with self.dev.lock:
                self._close_stream_quietly()
            self.dev.errors.inc(f"driver {type(e).__name__}")
            self.log(f"acquisition error: {type(e).__name__}: {e}")
            self._stop.wait(0.5)

    def _close_stream_quietly(self) -> None:
        """:meth:`_end_stream` after a failure: the device may be gone (counted, not raised)."""
        try:
            self._end_stream()
        except DeviceError as e:
            self.dev.errors.inc(f"sensor {type(e).__name__} on stream close")

    # -- one shot at an angle -----------------------------------------------------------------
    def shot(self, angle: float) -> Shot:
        """Move if needed and capture (taps and an ambient frame) at ``angle`` (NaN: where
        the stage stands, its angle unknown); the caller holds the device lock."""
        self._end_stream()
        if math.isnan(angle):
            raw = self.dev.sensor.capture(ambient=True)
            s, n = ambient_of(raw)
            self._ambient = (s, n, float(raw.ambient_host_timestamps_s[0]))
            return Shot(raw, math.nan, math.nan, s, n, self._ambient[2])
        cap = self.dev.capture_at(angle)
        raw = cap.raw
        if getattr(raw, "ambient_phases", None) is not None:
            s, n = ambient_of(raw)
            self._ambient = (s, n, float(raw.ambient_host_timestamps_s[0]))
        if self._ambient is None:
            raise DeviceFault("no ambient frame yet", device="sensor")
        s, n, t = self._ambient
        self.resting = (cap.measured_angle_deg, time.monotonic())
        return Shot(raw, cap.commanded_angle_deg, cap.measured_angle_deg, s, n, t)

    def shot_at(self, angle: float, index: int) -> Shot:
        """:meth:`shot` at frequency ``index`` of the set (the sensor tuned to it first);
        the caller holds the device lock."""
        freqs = self.cfg.frequency_set
        self.dev.tune(freqs[index])
        shot = self.shot(angle)
        shot.frequency_index, shot.frequency_count = index, len(freqs)
        return shot

    def _emit_set(self, angle: float) -> None:
        """The frequency set at ``angle``: one shot per frequency, each emitted as it comes
        (the device lock is released between them)."""
        for i in range(len(self.cfg.frequency_set)):
            with self.dev.lock:
                shot = self.shot_at(angle, i)
            self.emit(shot)

    def _step_list(self) -> None:
        t0 = time.monotonic()
        angle = float(self.cfg.angles_deg[self._idx % len(self.cfg.angles_deg)])
        self._emit_set(angle)
        self._idx += 1
        self._pace(t0)

    def _continuous(self) -> None:
        cross, par = (float(a) for a in self.cfg.angles_deg)
        self._move_streaming(cross)             # ends on a fresh ambient at the cross angle
        if time.monotonic() - self._last_parallel >= self.cfg.parallel_every_s:
            self._move_streaming(par)
            self._last_parallel = time.monotonic()
            return                  # back to the cross angle (with a fresh ambient) first
        # stream cross frame sets until the next parallel visit is due
        self._stream(lambda: time.monotonic() - self._last_parallel < self.cfg.parallel_every_s
                     and self.dev.sequencer is not None and self.dev.angle_commanded == cross
                     and self._stage_alive())

    def _sweep(self) -> None:
        """One leg of the sweep: to the next end while streaming, a fresh ambient there."""
        end = float(self.cfg.sweep_angles_deg[self._sweep_end])
        self._move_streaming(end)
        self._sweep_end = 1 - self._sweep_end

    # -- streaming -------------------------------------------------------------------------------
    def _stream(self, go_on: Callable[[], bool], frame: Optional[Callable] = None) -> None:
        """Emit the sensor's frame sets (with the newest ambient), the frequencies of the set
        in turn (each frame taken after its frequency is in place), while ``go_on()``
        (checked under the device lock before each set: a set is not cut short by it);
        ``frame(raw)`` gives a frame's (commanded, measured, moving) angles, default the
        devices' current ones, and may end the stream by raising StopIteration after its
        frame. The sensor's stream stays open when this returns (the next call goes on with
        the next frame set, none lost between them); a set that brings an ambient frame (asked
        for with ``_want_ambient``) makes it the newest ambient."""
        freqs = self.cfg.frequency_set
        while not self._stop.is_set():
            t0 = time.monotonic()
            last = False
            with self.dev.lock:
                k = self._k
                if k == 0 and not go_on():
                    return
                self.dev.tune(freqs[k])
                if self._it is None:
                    self._it = self.dev.sensor.frame_sets(ambient_wanted=self._ambient_wanted)
                raw = next(self._it)
                if getattr(raw, "ambient_phases", None) is not None:
                    s, n = ambient_of(raw)
                    self._ambient = (s, n, float(raw.ambient_host_timestamps_s[0]))
                self._k = (k + 1) % len(freqs)
                if frame is None:
                    ang = (self.dev.angle_commanded, self.dev.angle_measured, False)
                else:
                    try:
                        ang = frame(raw)
                    except StopIteration as e:
                        ang, last = e.value, True
                s, n, ta = self._ambient
            self.emit(Shot(raw, ang[0], ang[1], s, n, ta, frequency_index=k,
                           frequency_count=len(freqs), moving=ang[2]))
            if last:
                return
            self._pace(t0)
        with self.dev.lock:
            self._close_stream_quietly()

    def _stage_alive(self) -> bool:
        """True, or DeviceDisconnected when the stage's link is gone (no I/O: its last
        status), so that a stage lost while it stands still is noticed too."""
        self.dev.stage.status(fresh=False)
        return True

    def _report(self, fresh: bool = True) -> None:
        """Keep a report of where the stage is (the caller holds the lock): asked for now
        (``fresh``), or the newest one the stage sent by itself (its periodic status, ten a
        second: no round trip per frame)."""
        st = self.dev.stage.status(fresh=fresh)
        self.track.add(st.timestamp, st.position_deg - self.cfg.polarizer_zero_deg, st.moving)

    def _move_time_s(self, target: float) -> float:
        """A generous bound of how long the move to ``target`` takes [s] (real time)."""
        here = self.track.newest
        dist = 180.0 if here is None else abs(angle_difference_deg(target, here.angle_deg,
                                                                     360.0))
        scale = float(getattr(getattr(self.dev.stage, "cfg", None), "time_scale", 1.0) or 1.0)
        return (1.25 * dist / max(self.cfg.stage_velocity_deg_s, 1e-3) + 1.0) / scale

    def _move_streaming(self, target: float) -> None:
        """Turn the polarizer to ``target`` while the sensor streams: every frame gets the
        angle of the position reports interpolated to its exposure and is marked moving, up
        to ``settle_s`` after the stage stopped (the mount rings); then the stream takes an
        ambient set, and the frames from the one that brings it to the end of that frequency
        set are at rest at ``target`` (the measured angle the move's end). Nothing to do when
        the polarizer is already there."""
        with self.dev.lock:
            seq = self.dev.sequencer
            if seq is None or seq.stage is None or seq.at(target):
                return
            if self._ambient is None:
                self.shot(math.nan)               # an ambient frame where the stage stands
            self._report()
            start = target + angle_difference_deg(self.track.newest.angle_deg, target, 360.0)
            self.resting = (target, time.monotonic() + self._move_time_s(target))
            seq.begin_move(target)
            self.dev.angle_commanded, self.dev.angle_measured = float(target), math.nan
        arrived = [math.inf]
        at_rest = []                              # (commanded, measured, False) once settled
        lo, hi = min(start, target), max(start, target)

        def frame(raw):
            if at_rest:
                if getattr(raw, "ambient_phases", None) is None and len(at_rest) == 1:
                    return at_rest[0][:2] + (True,)     # settled; the ambient set not yet
                at_rest.append(raw)
                if self._k == 0:                         # this frame ended the set
                    raise StopIteration(at_rest[0])
                return at_rest[0]
            self._report(fresh=False)
            t = exposure_time(raw.host_timestamps_s, float(np.mean(raw.tint_us)) * 1e-6)
            where = self.track.at(t)
            # in the command's turn (the reports are unwrapped from wherever they began),
            # and never beyond the move's ends (an extrapolation past a deceleration)
            a = target + angle_difference_deg(where.angle_deg, target, 360.0)
            ang = (float(target), min(max(a, lo), hi), True)
            now = self.track.newest
            if not now.moving and abs(angle_difference_deg(now.angle_deg, target)) \
                    <= self.cfg.angle_tolerance_deg:
                arrived[0] = min(arrived[0], now.t)
            if time.monotonic() - arrived[0] >= self.cfg.settle_s:
                self.dev.angle_measured = seq.end_move(target)
                self.resting = (self.dev.angle_measured, time.monotonic())
                at_rest.append((float(target), self.dev.angle_measured, False))
                self._want_ambient = True
            return ang

        self._stream(lambda: self.dev.sequencer is seq, frame)

    def _finishing_move(self, target: float, last) -> Callable:
        """The frame angles of a move to ``target`` that goes on without reports after
        ``last``: at the configured velocity (emulated: times ``time_scale``), never past
        the target."""
        here = target + angle_difference_deg(last.angle_deg, target, 360.0)
        scale = float(getattr(getattr(self.dev.stage, "cfg", None), "time_scale", 1.0) or 1.0)
        v = math.copysign(self.cfg.stage_velocity_deg_s * scale, target - here)
        lo, hi = min(here, target), max(here, target)

        def frame(raw):
            t = exposure_time(raw.host_timestamps_s, float(np.mean(raw.tint_us)) * 1e-6)
            return target, min(max(here + v * (t - last.t), lo), hi), True
        return frame

    def _stream_without_stage(self) -> None:
        """The stage is lost: stream at the angle the polarizer was left at with the
        measured angle NaN, until it is back. Lost during a move (which the K10CR1, on its
        own supply, finishes): until the move would have ended, each frame's angle is
        predicted from the last report at the configured velocity (marked moving)."""
        nxt = [time.monotonic() + self.cfg.reconnect_interval_s]

        def go_on():
            if time.monotonic() >= nxt[0]:        # the stage's reopening runs meanwhile
                nxt[0] = time.monotonic() + self.cfg.reconnect_interval_s
                self.dev.ensure(self.log, stage_in_background=True)
            return self.dev.sensor_ok and bool(self.dev.stage_error)

        last = self.track.newest
        if self.resting is None or (time.monotonic() < self.resting[1]
                                    and (last is None or not last.moving)):
            self._stop.wait(0.05)                 # where it stands is not known yet
            return
        if time.monotonic() < self.resting[1]:
            self._stream(lambda: go_on() and time.monotonic() < self.resting[1],
                         self._finishing_move(float(self.resting[0]), last))
            return
        angle = float(self.resting[0])
        self.track.clear()

        def frame(raw):
            if not self.dev.rehoming:
                return angle, math.nan, False
            # homing after the replug: before it ends the counter counts from where the
            # polarizer stood at power-on (``angle``), after it from the home position
            st = self.dev.stage.status(fresh=False)
            sign = float(getattr(getattr(self.dev.stage, "cfg", None), "angle_sign", 1.0))
            here = (st.position_deg - self.cfg.polarizer_zero_deg if st.homed
                    else angle + sign * st.counter_deg)
            self.track.add(st.timestamp, here, st.moving or st.homing)
            where = self.track.at(exposure_time(raw.host_timestamps_s,
                                                float(np.mean(raw.tint_us)) * 1e-6))
            return angle, where.angle_deg, True

        self._stream(go_on, frame)


__all__ = ["RigConfig", "MODES", "STREAMING_MODES", "OUTPUT_MODES", "Shot", "Devices",
           "Acquisition", "ambient_of"]
