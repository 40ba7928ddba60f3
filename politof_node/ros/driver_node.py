"""driver_node: the K10CR1 polarizer stage and the MLX75027 sensor, published as PolarTaps.

Opens both devices by URL (``sim://`` for the emulators, one shared simulated world; the
hardware URLs otherwise: the code path is the same), homes the stage, configures the sensor
and runs an acquisition thread (:class:`Acquisition`, no ROS inside) over the devices'
:class:`~politof_node.devices.sequencer.CaptureSequencer`:

- ``pair`` / ``list``: move to each angle of ``angles_deg`` in turn, capture the four phases
  and an ambient frame there;
- ``continuous``: stream cross frames at the sensor's frame rate (the ambient frame of the
  last refresh reused), and every ``parallel_every_s`` move to 0 deg, capture a parallel
  frame and a fresh ambient, and move back (METHOD.md section 6: only sigma needs the
  parallel frame);
- ``idle``: no automatic captures (services only).

It survives an unplug: a failing device is reported on /diagnostics (ERROR, with the
error), reopened every ``reconnect_interval_s`` (the sensor re-runs its start-up sequence
and configuration, the stage re-applies its parameters and homes again if it lost its
homing), and acquisition carries on where it was, without a restart of the node.

Parameters (private, ``~name``):
  ``stage_url`` (str, sim://stage?world=camera&time_scale=20)   K10CR1 URL
  ``sensor_url`` (str, sim://sensor?world=camera&...)           MLX75027 bridge URL
  ``camera_name`` (str, 'camera')        frames ``<camera_name>_link`` and
                                         ``<camera_name>_optical_frame``
  ``frame_id`` (str, '')                 optical frame id; '' = <camera_name>_optical_frame
  ``camera_info_url`` (str, '')          camera_info_manager YAML (file:// or path);
                                         '' = the package's config/camera_info.yaml
  ``fmod_hz`` (float, 80e6)              modulation frequency [Hz], 4-100 MHz, 1 MHz steps
  ``integration_time_us`` (float, 300)   integration time per phase [us]
  ``sensor_frame_rate_hz`` (float, 30)   sensor frame rate [Hz] (continuous streaming rate)
  ``binning`` (int, 1)                   1, 2, 4 or 8: 640x480 / binning images
  ``output_mode`` (str, 'raw_a')         'raw_a' or 'raw_b' (the estimator needs the offset)
  ``mode`` (str, 'pair')                 'pair', 'continuous', 'list' or 'idle'
  ``angles_deg`` (list, [90, 0])         polarizer angles relative to the source [deg];
                                         continuous mode: [cross, parallel]
  ``parallel_every_s`` (float, 5.0)      continuous mode: parallel refresh period [s]
  ``settle_s`` (float, 0.05)             wait after a move before capturing [s]
  ``angle_tolerance_deg`` (float, 0.2)   a measured polarizer angle further than this from
                                         the command is an error (the stage is re-driven)
  ``rate_hz`` (float, 0.0)               capture rate limit [Hz]; 0 = as fast as possible
  ``home_on_start`` (bool, true)         home the stage when it is opened
  ``polarizer_zero_deg`` (float, 0.0)    stage reading at which the polarizers are parallel
  ``min_angle_deg``/``max_angle_deg`` (float, -180/360)  allowed polarizer angles [deg]
  ``stage_velocity_deg_s`` (float, 10.0) stage velocity (K10CR1: at most 10 deg/s)
  ``source_offset_m`` (list, [])         light source in the optical frame [m]; empty =
                                         ``light_offset_m`` of the calibration file
  ``calibration_file`` (str, '')         calibration YAML; '' = config/calibration.yaml
  ``saturation_dn`` (float, 1696)        tap value of a full pixel [DN] (160 ke- x 0.0106)
  ``allow_register_writes`` (bool, false) let ``write_register`` write raw registers
  ``reconnect_interval_s`` (float, 1.0)  pause between reopen attempts [s]
  ``expected_rate_hz`` (float, 0.0)      capture rate the diagnostics check; 0 = in
                                         continuous mode the sensor frame rate, else none
  ``publish_tf`` (bool, true)            publish the static link -> optical frame TF
  ``joint_name`` (str, '')               polarizer joint; '' = <camera_name>_polarizer_joint

Publishes:
  ``taps`` (politof_node/PolarTaps)      every capture (self-describing, see the message)
  ``camera_info`` (sensor_msgs/CameraInfo)  with each capture, the same header
  ``joint_states`` (sensor_msgs/JointState) polarizer angle [rad] relative to the source
  ``/tf_static`` (tf2_msgs/TFMessage)    ``<camera>_link`` -> ``<camera>_optical_frame``
                                         (REP 103: optical z forward, x right, y down)
  ``/diagnostics``                       capture rate vs expected, sensor (temperature,
                                         reconnects, errors), stage (homed, angle, errors)

Services:
  ``home_stage`` (politof_node/HomeStage)     home the stage
  ``set_angle`` (politof_node/SetAngle)       move the polarizer (checked against the limits)
  ``capture_once`` (politof_node/CaptureOnce) capture at an angle (or here), publish, return
  ``write_register`` (politof_node/WriteRegister)  raw register write; refused unless
                                         ``allow_register_writes``; address and value
                                         checked against the datasheet's rules
  ``~sim_fault`` (politof_node/SimFault)      sim:// only: unplug / replug an emulated device
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, List, Optional

import numpy as np

from ..config import ConfigError
from ..devices.registry import is_emulated
from .diagnostics import ERROR, OK, WARN, Counts, RateMeter

MODES = ("pair", "continuous", "list", "idle")
OUTPUT_MODES = {"raw_a": "RAW_A", "raw_b": "RAW_B"}


@dataclass
class DriverConfig:
    """The node's parameters (see the module docstring)."""

    stage_url: str = "sim://stage?world=camera&time_scale=20"
    sensor_url: str = "sim://sensor?world=camera&scene=0&fog=thick&width=640&height=480"
    camera_name: str = "camera"
    frame_id: str = ""
    camera_info_url: str = ""
    fmod_hz: float = 80e6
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
    source_offset_m: List[float] = field(default_factory=list)
    calibration_file: str = ""
    saturation_dn: float = 1696.0
    allow_register_writes: bool = False
    reconnect_interval_s: float = 1.0
    expected_rate_hz: float = 0.0
    publish_tf: bool = True
    joint_name: str = ""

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
        if self.source_offset_m and len(self.source_offset_m) != 3:
            raise ConfigError("source_offset_m: three values [m] (or none: from the "
                              "calibration file)")
        if self.binning not in (1, 2, 4, 8):
            raise ConfigError(f"binning: 1, 2, 4 or 8, got {self.binning}")
        if self.reconnect_interval_s <= 0:
            raise ConfigError("reconnect_interval_s: must be > 0")

    @property
    def optical_frame(self) -> str:
        return self.frame_id or f"{self.camera_name}_optical_frame"

    @property
    def link_frame(self) -> str:
        return f"{self.camera_name}_link"

    @property
    def joint(self) -> str:
        return self.joint_name or f"{self.camera_name}_polarizer_joint"

    def check_angle(self, angle_deg: float) -> None:
        """LimitError-style check of a polarizer angle against the configured range."""
        from ..devices.errors import LimitError
        if not math.isfinite(angle_deg):
            raise LimitError(f"angle {angle_deg}: not a finite number")
        if not self.min_angle_deg <= angle_deg <= self.max_angle_deg:
            raise LimitError(f"angle {angle_deg} deg outside [{self.min_angle_deg}, "
                             f"{self.max_angle_deg}] (min_angle_deg, max_angle_deg)")

    def source_offset(self) -> List[float]:
        """The light source in the optical frame [m]: the parameter, or the calibration
        file's ``light_offset_m``."""
        if self.source_offset_m:
            return [float(v) for v in self.source_offset_m]
        from ..config import load_calibration
        cal = load_calibration(self.calibration_file or None)
        return [float(v) for v in getattr(cal, "light_offset_m", [-0.04, 0.0, 0.0])]

    def sensor_config(self):
        """The :class:`SensorConfig` of these parameters (validated: LimitError)."""
        from ..devices.mlx75027 import SensorConfig
        return SensorConfig(fmod_hz=self.fmod_hz, tint_us=self.integration_time_us,
                            frame_rate_hz=self.sensor_frame_rate_hz,
                            output_mode=OUTPUT_MODES[self.output_mode],
                            binning=self.binning).validate()


def wrap_deg(a: float) -> float:
    """Angle [deg] in (-180, 180]."""
    a = math.fmod(a, 360.0)
    if a > 180.0:
        a -= 360.0
    elif a <= -180.0:
        a += 360.0
    return a + 0.0


@dataclass
class Shot:
    """One capture ready to publish: ``raw`` (a devices.sensor.RawCapture), the polarizer
    angles [deg] relative to the source, the ambient sum (H, W) with its frame count and
    host (monotonic) time."""

    raw: object
    angle_commanded_deg: float
    angle_measured_deg: float
    ambient_sum: np.ndarray
    ambient_count: int
    ambient_time: float


class _Tagged:
    """A device whose DeviceErrors say which device raised them (``_politof_device``), so
    errors coming out of the sequencer can be attributed to the stage or the sensor."""

    def __init__(self, obj, name: str):
        self._obj = obj
        self._name = name

    def __getattr__(self, attr):
        v = getattr(self._obj, attr)
        if not callable(v):
            return v

        def call(*args, **kw):
            from ..devices.errors import DeviceError
            try:
                return v(*args, **kw)
            except DeviceError as e:
                e._politof_device = self._name
                raise
        return call


class Devices:
    """The two devices, the capture sequencer over them, their open/reconnect state and
    error counters. Thread-safe through ``lock``, which every user holds while talking to a
    device (the sequencer is not thread-safe by itself)."""

    def __init__(self, cfg: DriverConfig):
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
        from ..devices.sequencer import CaptureSequencer, SequencerConfig
        self.sequencer = None
        if self.stage is None or self.sensor is None or self.stage_error or self.sensor_error:
            return
        c = self.cfg
        mode = c.mode if c.mode in ("pair", "continuous", "list") else "list"
        sc = SequencerConfig(mode=mode, angles_deg=list(c.angles_deg),
                             parallel_every_s=c.parallel_every_s, settle_s=c.settle_s,
                             ambient_every=1, polarizer_zero_deg=c.polarizer_zero_deg,
                             angle_tolerance_deg=c.angle_tolerance_deg)
        self.sequencer = CaptureSequencer(_Tagged(self.stage, "stage"),
                                          _Tagged(self.sensor, "sensor"), sc)
        self.angle_commanded = self.angle_measured = math.nan

    def _unavailable(self, which: str, e: Exception, log) -> bool:
        """Count and report (once per distinct error) that the stage or sensor is away."""
        self.errors.inc(f"{which} {type(e).__name__}")
        msg = f"{type(e).__name__}: {e}"
        if msg != getattr(self, f"{which}_error"):
            log(f"{which} unavailable: {msg}; retrying every "
                f"{self.cfg.reconnect_interval_s:g} s")
        setattr(self, f"{which}_error", msg)
        return False

    def _recover_sensor(self, log) -> bool:
        from ..devices.errors import DeviceError
        from ..devices.registry import open_sensor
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
        from ..devices.errors import DeviceError
        from ..devices.registry import open_stage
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

    def fail(self, exc: BaseException, which: Optional[str] = None) -> str:
        """Record a device error (attributed by its tag, else to ``which``, else the stage:
        the sequencer's own errors are about the polarizer angle); disconnects mark the
        device for reopening. Returns the device name."""
        from ..devices.errors import DeviceDisconnected, DeviceNotFound
        which = getattr(exc, "_politof_device", None) or which or "stage"
        self.errors.inc(f"{which} {type(exc).__name__}")
        self._note(f"{which}: {type(exc).__name__}: {exc}")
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
        for d in (self.sensor, self.stage):
            try:
                if d is not None:
                    d.close()
            except Exception:
                pass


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

    def __init__(self, cfg: DriverConfig, dev: Devices, emit: Callable[[Shot], None],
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
        from ..devices.errors import DeviceError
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
                    which = self.dev.fail(e)
                self.log(f"{which} error: {type(e).__name__}: {e}")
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
            raise RuntimeError("no ambient frame yet")
        s, n, t = self._ambient
        return Shot(raw, cap.commanded_angle_deg, cap.measured_angle_deg, s, n, t)

    def _step_list(self) -> None:
        t0 = time.monotonic()
        angle = float(self.cfg.angles_deg[self._idx % len(self.cfg.angles_deg)])
        with self.dev.lock:
            shot = self.shot(angle)
        self._idx += 1
        self.emit(shot)
        self._pace(t0)

    def _continuous(self) -> None:
        from ..devices.errors import DeviceError
        cross, par = (float(a) for a in self.cfg.angles_deg)
        with self.dev.lock:
            shot = self.shot(cross)             # a fresh ambient at the cross angle
        self.emit(shot)
        if time.monotonic() - self._last_parallel >= self.cfg.parallel_every_s:
            with self.dev.lock:
                shot = self.shot(par)
            self._last_parallel = time.monotonic()
            self.emit(shot)
            return                  # back to the cross angle (with a fresh ambient) first
        # stream cross frames until the next parallel visit is due
        it = None
        try:
            while not self._stop.is_set():
                t0 = time.monotonic()
                if t0 - self._last_parallel >= self.cfg.parallel_every_s:
                    return
                with self.dev.lock:
                    if self.dev.sequencer is None or self.dev.angle_commanded != cross:
                        return      # a service moved the stage, or a device failed
                    if it is None:
                        it = self.dev.sensor.frame_sets()
                    try:
                        raw = next(it)
                    except DeviceError as e:
                        e._politof_device = "sensor"
                        raise
                    s, n, ta = self._ambient
                    shot = Shot(raw, self.dev.angle_commanded, self.dev.angle_measured,
                                s, n, ta)
                self.emit(shot)
                self._pace(t0)
        finally:
            if it is not None:
                it.close()


class DriverNode:
    """Publishers, services, diagnostics and the acquisition thread."""

    def __init__(self, cfg: DriverConfig):
        import rospy
        import diagnostic_updater
        from sensor_msgs.msg import CameraInfo, JointState
        from politof_node.msg import PolarTaps
        from politof_node import srv
        from .conversions import camera_info_from_yaml

        self.cfg = cfg
        from ..config import PACKAGE_DIR
        self._ci_source = cfg.camera_info_url or str(PACKAGE_DIR / "config" / "camera_info.yaml")
        camera_info_from_yaml(self._ci_source)       # fail early on a bad file
        self._ci_cache = {}
        self._source_offset = cfg.source_offset()
        self.dev = Devices(cfg)
        self.rate = RateMeter()
        self.seq_id = 0                  # the next capture's sequence id
        self._emit_lock = threading.Lock()   # acquisition thread and capture_once service
        self.temperature = math.nan
        self._last_stamp = None
        self.pub_taps = rospy.Publisher("taps", PolarTaps, queue_size=4, tcp_nodelay=True)
        self.pub_info = rospy.Publisher("camera_info", CameraInfo, queue_size=4)
        self.pub_joint = rospy.Publisher("joint_states", JointState, queue_size=10)
        if cfg.publish_tf:
            self._publish_tf()
        self.services = [
            rospy.Service("home_stage", srv.HomeStage, self._srv_home),
            rospy.Service("set_angle", srv.SetAngle, self._srv_set_angle),
            rospy.Service("capture_once", srv.CaptureOnce, self._srv_capture),
            rospy.Service("write_register", srv.WriteRegister, self._srv_write_register),
        ]
        if is_emulated("stage", cfg.stage_url) or is_emulated("sensor", cfg.sensor_url):
            self.services.append(rospy.Service("~sim_fault", srv.SimFault, self._srv_sim_fault))
        self.updater = diagnostic_updater.Updater()
        self.updater.setHardwareID(f"politof {cfg.camera_name}")
        self.updater.add("capture", self._diag_capture)
        self.updater.add("sensor", self._diag_sensor)
        self.updater.add("stage", self._diag_stage)
        self._stop = threading.Event()
        threading.Thread(target=self._diag_loop, name="diagnostics", daemon=True).start()
        self.acq = Acquisition(cfg, self.dev, self._emit, rospy.loginfo).start()
        rospy.on_shutdown(self.shutdown)

    # -- publishing ----------------------------------------------------------------------------
    def _publish_tf(self) -> None:
        import tf2_ros
        from geometry_msgs.msg import TransformStamped
        import rospy
        from .conversions import OPTICAL_FROM_LINK_QUATERNION
        t = TransformStamped()
        t.header.stamp = rospy.Time.now()
        t.header.frame_id = self.cfg.link_frame
        t.child_frame_id = self.cfg.optical_frame
        q = OPTICAL_FROM_LINK_QUATERNION
        t.transform.rotation.x, t.transform.rotation.y = q[0], q[1]
        t.transform.rotation.z, t.transform.rotation.w = q[2], q[3]
        self._tf = tf2_ros.StaticTransformBroadcaster()
        self._tf.sendTransform(t)

    def camera_info(self, width: int, height: int):
        from .conversions import camera_info_from_yaml
        key = (width, height)
        if key not in self._ci_cache:
            self._ci_cache[key] = camera_info_from_yaml(self._ci_source, width, height)
        return self._ci_cache[key]

    def _ros_time(self, host_monotonic_s: float):
        import rospy
        return rospy.Time.now() - rospy.Duration.from_sec(time.monotonic() - host_monotonic_s)

    def make_msg(self, shot: Shot):
        from std_msgs.msg import Header
        from ..devices.mlx75027 import OutputMode
        from .taps import taps_msg
        raw = shot.raw
        stamp = self._ros_time(float(raw.host_timestamps_s[0]))
        h = Header(stamp=stamp, frame_id=self.cfg.optical_frame)
        H, W = raw.shape
        extra = 180 if raw.output_mode is OutputMode.RAW_B else 0
        shifts = [float((r + extra) % 360) for r in raw.reference_shifts_deg]
        if raw.temperature_c is not None:
            self.temperature = float(raw.temperature_c)
        # raw.phases: tap A per phase (raw A), tap B (raw B: reference shift + 180 deg)
        m = taps_msg(raw.phases, shot.ambient_sum, h, seq_id=self.seq_id,
                     angle_commanded_deg=shot.angle_commanded_deg,
                     angle_measured_deg=shot.angle_measured_deg,
                     stage_zero_deg=self.cfg.polarizer_zero_deg, fmod_hz=raw.fmod_hz,
                     integration_time_s=float(np.mean(raw.tint_us)) * 1e-6,
                     phase_shifts_deg=shifts,
                     programmed_shifts_deg=[float(s) for s in raw.phase_shifts_deg],
                     output_mode=raw.output_mode.name.lower(),
                     temperature_c=(math.nan if raw.temperature_c is None
                                    else float(raw.temperature_c)),
                     saturation_dn=self.cfg.saturation_dn, camera_info=self.camera_info(W, H),
                     source_offset_m=self._source_offset,
                     ambient_count=shot.ambient_count,
                     ambient_stamp=self._ros_time(shot.ambient_time))
        self.seq_id += 1
        return m

    def _emit(self, shot: Shot):
        from sensor_msgs.msg import JointState
        with self._emit_lock:
            m = self.make_msg(shot)
            self.pub_taps.publish(m)
        self.pub_info.publish(m.camera_info)
        js = JointState()
        js.header = m.header
        js.name = [self.cfg.joint]
        ang = shot.angle_measured_deg if math.isfinite(shot.angle_measured_deg) \
            else shot.angle_commanded_deg
        js.position = [math.radians(ang)]
        self.pub_joint.publish(js)
        self.rate.tick()
        self._last_stamp = m.header.stamp
        return m

    # -- services ------------------------------------------------------------------------------
    def _srv_home(self, req):
        from politof_node.srv import HomeStageResponse
        from ..devices.errors import DeviceError
        if not (req.timeout_s == 0 or 0 < req.timeout_s <= 300):
            return HomeStageResponse(False, f"timeout_s {req.timeout_s}: 0 (default) or "
                                            "(0, 300] s", math.nan)
        with self.dev.lock:
            if self.dev.stage is None or self.dev.stage_error:
                return HomeStageResponse(False, f"stage unavailable: {self.dev.stage_error}",
                                         math.nan)
            try:
                st = self.dev.stage.home(timeout=req.timeout_s or None)
            except DeviceError as e:
                self.dev.fail(e, "stage")
                return HomeStageResponse(False, f"{type(e).__name__}: {e}", math.nan)
            self.dev.new_sequencer()         # its cached angle is gone with the homing
        return HomeStageResponse(True, "homed", st.position_deg)

    def _srv_set_angle(self, req):
        from politof_node.srv import SetAngleResponse
        from ..devices.errors import DeviceError
        try:
            self.cfg.check_angle(req.angle_deg)
        except ValueError as e:
            return SetAngleResponse(False, str(e), math.nan)
        with self.dev.lock:
            if not self.dev.ok:
                return SetAngleResponse(False, f"devices unavailable: stage "
                                               f"{self.dev.stage_error or 'ok'}, sensor "
                                               f"{self.dev.sensor_error or 'ok'}", math.nan)
            try:
                got = self.dev.move(req.angle_deg)
            except DeviceError as e:
                self.dev.fail(e, "stage")
                return SetAngleResponse(False, f"{type(e).__name__}: {e}", math.nan)
        self._publish_joint(got)
        return SetAngleResponse(True, f"at {got:.3f} deg", got)

    def _publish_joint(self, angle_deg: float):
        import rospy
        from sensor_msgs.msg import JointState
        js = JointState()
        js.header.stamp = rospy.Time.now()
        js.header.frame_id = self.cfg.optical_frame
        js.name = [self.cfg.joint]
        js.position = [math.radians(angle_deg)]
        self.pub_joint.publish(js)

    def _srv_capture(self, req):
        from politof_node.msg import PolarTaps
        from politof_node.srv import CaptureOnceResponse
        from ..devices.errors import DeviceError
        angle = None if math.isnan(req.angle_deg) else float(req.angle_deg)
        if angle is not None:
            try:
                self.cfg.check_angle(angle)
            except ValueError as e:
                return CaptureOnceResponse(False, str(e), PolarTaps())
        with self.dev.lock:
            if not self.dev.ok:
                return CaptureOnceResponse(False, f"devices unavailable: stage "
                                                  f"{self.dev.stage_error or 'ok'}, sensor "
                                                  f"{self.dev.sensor_error or 'ok'}",
                                           PolarTaps())
            if angle is None:
                angle = self.dev.angle_commanded
                if not math.isfinite(angle):
                    return CaptureOnceResponse(False, "the polarizer angle is not known yet "
                                                      "(after a homing): give angle_deg",
                                               PolarTaps())
            try:
                shot = self.acq.shot(angle)
            except (DeviceError, RuntimeError) as e:
                which = getattr(e, "_politof_device", "sensor")
                if isinstance(e, DeviceError):
                    which = self.dev.fail(e)
                return CaptureOnceResponse(False, f"{which}: {type(e).__name__}: {e}",
                                           PolarTaps())
        m = self._emit(shot)
        return CaptureOnceResponse(True, f"seq {m.seq_id} at {shot.angle_measured_deg:.3f} deg",
                                   m)

    def _srv_write_register(self, req):
        from politof_node.srv import WriteRegisterResponse
        from ..devices import mlx75027 as mlx
        from ..devices.errors import DeviceError
        if not self.cfg.allow_register_writes:
            return WriteRegisterResponse(False, "register writes are disabled: set the "
                                                "driver's allow_register_writes parameter", 0)
        a, v = int(req.address), int(req.value)
        if a in mlx.READ_ONLY:
            return WriteRegisterResponse(False, f"0x{a:04X} is read-only", 0)
        if a in (mlx.REG_STREAM, mlx.REG_STANDBY):
            return WriteRegisterResponse(False, f"0x{a:04X} (stream/standby) is the driver's "
                                                "to control", 0)
        why = mlx.prohibited_value(a, v)
        if why:
            return WriteRegisterResponse(False, why, 0)
        with self.dev.lock:
            if self.dev.sensor is None or self.dev.sensor_error:
                return WriteRegisterResponse(False, f"sensor unavailable: "
                                                    f"{self.dev.sensor_error}", 0)
            try:
                self.dev.sensor.write_registers([(a, v)])
                rb = self.dev.sensor.read_register(a)
            except DeviceError as e:
                self.dev.fail(e, "sensor")
                return WriteRegisterResponse(False, f"{type(e).__name__}: {e}", 0)
        import rospy
        rospy.logwarn(f"raw register write 0x{a:04X} = 0x{v:02X} (read back 0x{rb:02X})")
        return WriteRegisterResponse(True, f"0x{a:04X} = 0x{v:02X}", rb)

    def _srv_sim_fault(self, req):
        from politof_node.srv import SimFaultResponse
        if req.device not in ("stage", "sensor") or req.action not in ("unplug", "replug"):
            return SimFaultResponse(False, "device: stage or sensor; action: unplug or replug")
        d = self.dev.stage if req.device == "stage" else self.dev.sensor
        emu = getattr(d, "emulator", None)
        if emu is None:
            return SimFaultResponse(False, f"the {req.device} is not emulated (or not open)")
        if req.action == "unplug":
            emu.unplug()
            if req.duration_s > 0:
                threading.Timer(req.duration_s, emu.replug).start()
        else:
            emu.replug()
        self.dev._note(f"sim_fault: {req.device} {req.action} {req.duration_s:g} s")
        return SimFaultResponse(True, f"{req.device} {req.action}")

    # -- diagnostics ---------------------------------------------------------------------------
    def _diag_loop(self) -> None:
        while not self._stop.wait(0.25):
            try:
                self.updater.update()
            except Exception:
                pass

    def _expected_rate(self) -> float:
        if self.cfg.expected_rate_hz > 0:
            return self.cfg.expected_rate_hz
        if self.cfg.mode == "continuous":
            return self.cfg.sensor_frame_rate_hz
        return 0.0

    def _diag_capture(self, stat):
        r = self.rate.rate_hz()
        exp = self._expected_rate()
        if not self.dev.ok:
            down = [f"{name} {err}" for name, err in (("stage", self.dev.stage_error),
                                                       ("sensor", self.dev.sensor_error)) if err]
            stat.summary(ERROR, "devices unavailable: " + "; ".join(down))
        elif self.cfg.mode == "idle":
            stat.summary(OK, "idle (services only)")
        elif self.rate.total == 0:
            stat.summary(WARN, "no capture yet")
        elif exp > 0 and r < 0.8 * exp:
            stat.summary(WARN, f"capture rate {r:.1f} Hz below the expected {exp:.1f} Hz")
        else:
            stat.summary(OK, f"capturing ({self.cfg.mode})")
        stat.add("mode", self.cfg.mode)
        stat.add("rate [Hz]", f"{r:.2f}")
        stat.add("expected rate [Hz]", f"{exp:.2f}")
        stat.add("captures", str(self.rate.total))
        stat.add("sequence id", str(self.seq_id))
        for k, v in self.dev.errors.snapshot().items():
            stat.add(f"errors: {k}", str(v))
        stat.add("errors total", str(self.dev.errors.total))
        stat.add("last event", self.dev.events[-1] if self.dev.events else "")
        return stat

    def _diag_sensor(self, stat):
        s = self.dev.sensor
        if self.dev.sensor_error:
            stat.summary(ERROR, f"sensor: {self.dev.sensor_error}")
        else:
            stat.summary(OK, "sensor streaming" if s is not None and s.streaming else "sensor open")
        stat.add("url", self.cfg.sensor_url)
        stat.add("serial", str(getattr(s, "serial", "")))
        stat.add("temperature [C]", f"{self.temperature:.1f}")
        reconnects = (getattr(s, "reconnects", 0) or 0)
        stat.add("reconnects", str(reconnects))
        stat.add("reopens by driver", str(self.dev.sensor_reopens))
        stat.add("fmod [Hz]", f"{self.cfg.fmod_hz:.0f}")
        stat.add("integration [us]", f"{self.cfg.integration_time_us:g}")
        stat.add("output mode", self.cfg.output_mode)
        return stat

    def _diag_stage(self, stat):
        st = self.dev.stage
        if self.dev.stage_error:
            stat.summary(ERROR, f"stage: {self.dev.stage_error}")
        else:
            stat.summary(OK, "stage ready")
        stat.add("url", self.cfg.stage_url)
        stat.add("angle commanded [deg]", f"{self.dev.angle_commanded:.3f}")
        stat.add("angle measured [deg]", f"{self.dev.angle_measured:.3f}")
        stat.add("reconnects", str(self.dev.stage_reconnects))
        if st is not None and not self.dev.stage_error:
            try:
                s = st.status(fresh=False)
                stat.add("homed", str(s.homed))
                stat.add("moving", str(s.moving))
                stat.add("position [deg]", f"{s.position_deg:.3f}")
            except Exception as e:  # the status is informational only
                stat.add("status", f"{type(e).__name__}: {e}")
        return stat

    def shutdown(self) -> None:
        self._stop.set()
        self.acq.stop()
        with self.dev.lock:
            self.dev.close()


def main(argv=None) -> int:
    import rospy
    from ..devices.errors import LimitError
    from .params import config_from_params
    rospy.init_node("driver_node", argv=argv)
    try:
        cfg = config_from_params(DriverConfig)
        cfg.sensor_config()
        DriverNode(cfg)
    except (ConfigError, LimitError, ValueError, OSError) as e:
        rospy.logfatal(f"driver_node: {e}")
        return 2
    rospy.loginfo(f"driver_node: {cfg.mode} mode, stage {cfg.stage_url}, "
                  f"sensor {cfg.sensor_url}")
    rospy.spin()
    return 0
