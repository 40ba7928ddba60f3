"""The two devices of the camera as one rig: open, recover, capture on a schedule. No ROS.

:class:`Devices` holds the K10CR1 stage and the MLX75027 sensor opened by URL
(:mod:`.registry`), the :class:`~.sequencer.CaptureSequencer` over them, their open /
reconnect state and error counters; :class:`Acquisition` runs the capture schedule of
``mode`` as a thread and hands each :class:`Shot` to a callback:

- ``pair`` / ``list``: move to each angle of ``angles_deg`` in turn, capture the four phases
  and an ambient frame there;
- ``continuous``: stream cross frames at the sensor's frame rate (the ambient frame of the
  last refresh reused), and every ``parallel_every_s`` move to 0 deg, capture a parallel
  frame and a fresh ambient, and move back (METHOD.md section 6: only sigma needs the
  parallel frame);
- ``idle``: no automatic captures.

Every capture is a frequency set (``frequencies_hz``, 2-4 frequencies, default 80 / 60 / 50
MHz; one entry for single-frequency captures): at each polarizer state the sensor is
reconfigured to each frequency in turn and captures there, so the F captures of one depth
frame share the polarizer state; each :class:`Shot` says which frequency of how many it
holds (``frequency_index``, ``frequency_count``). Continuous mode streams the set frame set
by frame set at the sensor's rate (the frequency changed between them under PARAM_HOLD).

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
from .registry import open_sensor, open_stage
from .sequencer import CaptureSequencer, SequencerConfig

MODES = ("pair", "continuous", "list", "idle")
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
    host (monotonic) time; ``frequency_index`` of ``frequency_count`` in the frequency set."""

    raw: object
    angle_commanded_deg: float
    angle_measured_deg: float
    ambient_sum: np.ndarray
    ambient_count: int
    ambient_time: float
    frequency_index: int = 0
    frequency_count: int = 1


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

    def _note(self, text: str) -> None:
        self.events.append(f"{time.strftime('%H:%M:%S')} {text}")
        del self.events[:-20]

    @property
    def ok(self) -> bool:
        return self.sequencer is not None and not self.stage_error and not self.sensor_error

    # -- open / recover ----------------------------------------------------------------------
    def ensure(self, log: Callable[[str], None]) -> bool:
        """Open or reopen whatever is down (rate limited); True when both are usable."""
        now = time.monotonic()
        changed = False
        if self.sensor is None or self.sensor_error:
            if now >= self._next_try["sensor"]:
                self._next_try["sensor"] = now + self.cfg.reconnect_interval_s
                changed |= self._recover_sensor(log)
        if self.stage is None or self.stage_error:
            if now >= self._next_try["stage"]:
                self._next_try["stage"] = now + self.cfg.reconnect_interval_s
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

    def _recover_stage(self, log) -> bool:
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
                                           rehome=self.cfg.home_on_start)
                self.stage_reconnects += 1
                self._note(f"stage reconnected: {rep.message}")
            self.stage_error = ""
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

    def start(self) -> "Acquisition":
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def _pace(self, t0: float) -> None:
        if self.cfg.rate_hz > 0:
            left = 1.0 / self.cfg.rate_hz - (time.monotonic() - t0)
            if left > 0:
                self._stop.wait(left)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self.dev.lock:
                ok = self.dev.ensure(self.log)
            if not ok:
                self._stop.wait(0.1)
                continue
            if self.cfg.mode == "idle":
                self._stop.wait(0.1)
                continue
            try:
                if self.cfg.mode == "continuous":
                    self._continuous()
                else:
                    self._step_list()
            except DeviceError as e:
                with self.dev.lock:
                    self.dev.fail(e)
                self.log(f"device error: {type(e).__name__}: {e}")
                self._stop.wait(0.05)
            except Exception as e:  # keep the node alive; the error is counted and logged
                self.dev.errors.inc(f"driver {type(e).__name__}")
                self.log(f"acquisition error: {type(e).__name__}: {e}")
                self._stop.wait(0.5)

    # -- one shot at an angle -----------------------------------------------------------------
    def shot(self, angle: float) -> Shot:
        """Move if needed and capture (taps and an ambient frame) at ``angle``; the caller
        holds the device lock."""
        cap = self.dev.capture_at(angle)
        raw = cap.raw
        if getattr(raw, "ambient_phases", None) is not None:
            s, n = ambient_of(raw)
            self._ambient = (s, n, float(raw.ambient_host_timestamps_s[0]))
        if self._ambient is None:
            raise DeviceFault("no ambient frame yet", device="sensor")
        s, n, t = self._ambient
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
        freqs = self.cfg.frequency_set
        self._emit_set(cross)                   # a fresh ambient at the cross angle
        if time.monotonic() - self._last_parallel >= self.cfg.parallel_every_s:
            self._emit_set(par)
            self._last_parallel = time.monotonic()
            return                  # back to the cross angle (with a fresh ambient) first
        # stream cross frame sets until the next parallel visit is due, the frequencies of
        # the set in turn (each set frame taken after its frequency is in place)
        it = None
        k = 0
        try:
            while not self._stop.is_set():
                t0 = time.monotonic()
                if k == 0 and t0 - self._last_parallel >= self.cfg.parallel_every_s:
                    return
                with self.dev.lock:
                    if self.dev.sequencer is None or self.dev.angle_commanded != cross:
                        return      # a service moved the stage, or a device failed
                    self.dev.tune(freqs[k])
                    if it is None:
                        it = self.dev.sensor.frame_sets()
                    raw = next(it)
                    s, n, ta = self._ambient
                    shot = Shot(raw, self.dev.angle_commanded, self.dev.angle_measured,
                                s, n, ta, k, len(freqs))
                k = (k + 1) % len(freqs)
                self.emit(shot)
                self._pace(t0)
        finally:
            if it is not None:
                it.close()


__all__ = ["RigConfig", "MODES", "OUTPUT_MODES", "Shot", "Devices", "Acquisition", "ambient_of"]
