"""driver_node: the K10CR1 polarizer stage and the MLX75027 sensor, published as PolarTaps.

A thin rospy shell over :mod:`politof_node.devices.rig` (no ROS inside): the rig opens both
devices by URL (``sim://`` for the emulators, one shared simulated world; the hardware URLs
otherwise: the code path is the same), homes the stage, configures the sensor and runs the
capture schedule of ``mode`` (``pair``, ``list``, ``continuous``, ``idle``) in a thread,
recovering from unplugs without a restart of the node (a stage lost in ``continuous`` or
``sweep`` mode does not stop the frames: they go on at the angle the polarizer was left at,
the measured angle NaN, while the stage is reopened and re-homed; /diagnostics says so, with
the time it has been lost); this node publishes each capture,
serves the services and reports the rig's state on /diagnostics.

Parameters (private, ``~name``):
  ``stage_url`` (str, sim://stage?world=camera&time_scale=20)   K10CR1 URL
  ``sensor_url`` (str, sim://sensor?world=camera&...)           MLX75027 bridge URL
  ``camera_name`` (str, 'camera')        frames ``<camera_name>_link`` and
                                         ``<camera_name>_optical_frame``
  ``frame_id`` (str, '')                 optical frame id; '' = <camera_name>_optical_frame
  ``camera_info_url`` (str, '')          camera_info_manager YAML (file:// or path);
                                         '' = the package's config/camera_info.yaml
  ``frequencies_hz`` (list, [80e6, 60e6, 50e6])  the frequency set of a depth frame [Hz]:
                                         2-4 frequencies captured in turn at each polarizer
                                         state (PolarTaps frequency_index / frequency_count),
                                         4-100 MHz in 1 MHz steps
  ``fmod_hz`` (float, 0)                 > 0: a single modulation frequency [Hz] instead
                                         of the set; 0 = ``frequencies_hz``
  ``integration_time_us`` (float, 300)   integration time per phase [us]
  ``sensor_frame_rate_hz`` (float, 30)   sensor frame rate [Hz] (continuous streaming rate)
  ``binning`` (int, 1)                   1, 2, 4 or 8: 640x480 / binning images
  ``output_mode`` (str, 'raw_a')         'raw_a' or 'raw_b' (the estimator needs the offset)
  ``mode`` (str, 'pair')                 'pair', 'continuous', 'sweep', 'list' or 'idle'
                                         (continuous and sweep stream during stage moves,
                                         each frame with its interpolated angle)
  ``angles_deg`` (list, [90, 0])         polarizer angles relative to the source [deg];
                                         continuous mode: [cross, parallel]
  ``sweep_angles_deg`` (list, [45, 135]) sweep mode: the stage turns between these two
                                         angles without stopping [deg]
  ``stream_without_stage`` (bool, true)  continuous/sweep: keep streaming at the last angle
                                         while the stage is lost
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
  ``timing_log`` (str, '')               append one CSV line per published capture to this
                                         file, on the ROS clock [s]: seq_id, its stamp (the
                                         read-out start of its first phase), when its last
                                         phase's data arrived from the bridge, when the
                                         message was handed to rospy and when that returned
                                         (:data:`TIMING_HEADER`; the main job joins it with
                                         the processing node's by seq_id). '': none
  ``freeze_gc_after_frames`` (int, 30)   after this many captures (the first move of the
                                         schedule, long before the first depth: a state
                                         needs the parallel visit), one full garbage
                                         collection, then ``gc.freeze()``: the start-up's
                                         objects (numba, LLVM, the emulator's caches, rospy)
                                         leave the collector's generations, so that a later
                                         full collection, which stops the capture thread,
                                         walks only what came after. 0: never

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
from typing import List

import diagnostic_updater
import numpy as np
import rospy
import tf2_ros
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CameraInfo, JointState
from std_msgs.msg import Header

from politof_node import srv
from politof_node.msg import PolarTaps
from politof_node.srv import (CaptureOnceResponse, HomeStageResponse, SetAngleResponse,
                              SimFaultResponse, WriteRegisterResponse)
from ..config import PACKAGE_DIR, ConfigError, load_calibration
from ..devices import mlx75027 as mlx
from ..devices.errors import DeviceError
from ..devices.mlx75027 import OutputMode
from ..devices.registry import is_emulated
from ..devices.rig import STREAMING_MODES, Acquisition, Devices, RigConfig, Shot
from .conversions import OPTICAL_FROM_LINK_QUATERNION, camera_info_from_yaml
from .diagnostics import ERROR, OK, WARN, GcPauses, RateMeter, open_timing_log, start_updater
from .params import config_from_params
from .taps import taps_msg


#: columns of the driver's ``timing_log``
TIMING_HEADER = "seq_id,stamp,received,publishing,published"


@dataclass
class DriverConfig(RigConfig):
    """The node's parameters (see the module docstring): the rig's and the ROS side's."""

    camera_name: str = "camera"
    frame_id: str = ""
    camera_info_url: str = ""
    source_offset_m: List[float] = field(default_factory=list)
    calibration_file: str = ""
    saturation_dn: float = 1696.0
    allow_register_writes: bool = False
    expected_rate_hz: float = 0.0
    publish_tf: bool = True
    joint_name: str = ""
    freeze_gc_after_frames: int = 30
    timing_log: str = ""

    def __post_init__(self):
        super().__post_init__()
        if self.source_offset_m and len(self.source_offset_m) != 3:
            raise ConfigError("source_offset_m: three values [m] (or none: from the "
                              "calibration file)")

    @property
    def optical_frame(self) -> str:
        return self.frame_id or f"{self.camera_name}_optical_frame"

    @property
    def link_frame(self) -> str:
        return f"{self.camera_name}_link"

    @property
    def joint(self) -> str:
        return self.joint_name or f"{self.camera_name}_polarizer_joint"

    def source_offset(self) -> List[float]:
        """The light source in the optical frame [m]: the parameter, or the calibration
        file's ``light_offset_m``."""
        if self.source_offset_m:
            return [float(v) for v in self.source_offset_m]
        cal = load_calibration(self.calibration_file or None)
        return [float(v) for v in getattr(cal, "light_offset_m", [-0.04, 0.0, 0.0])]


class DriverNode:
    """Publishers, services, diagnostics and the acquisition thread."""

    def __init__(self, cfg: DriverConfig):
        self.cfg = cfg
        self._ci_source = cfg.camera_info_url or str(PACKAGE_DIR / "config" / "camera_info.yaml")
        camera_info_from_yaml(self._ci_source)       # fail early on a bad file
        self._ci_cache = {}
        self._source_offset = cfg.source_offset()
        self.dev = Devices(cfg)
        self.rate = RateMeter()
        self.gc = GcPauses()
        self.seq_id = 0                  # the next capture's sequence id
        self._emit_lock = threading.Lock()   # acquisition thread and capture_once service
        self.temperature = math.nan
        self._last_stamp = None
        self._timing = open_timing_log(cfg.timing_log, TIMING_HEADER)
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
        start_updater(self.updater, self._stop)
        self.acq = Acquisition(cfg, self.dev, self._emit, rospy.loginfo).start()
        rospy.on_shutdown(self.shutdown)

    # -- publishing ----------------------------------------------------------------------------
    def _publish_tf(self) -> None:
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
        key = (width, height)
        if key not in self._ci_cache:
            self._ci_cache[key] = camera_info_from_yaml(self._ci_source, width, height)
        return self._ci_cache[key]

    def _ros_time(self, host_monotonic_s: float):
        return rospy.Time.now() - rospy.Duration.from_sec(time.monotonic() - host_monotonic_s)

    def make_msg(self, shot: Shot):
        raw = shot.raw
        stamp = self._ros_time(float(raw.host_timestamps_s[0]))
        h = Header(stamp=stamp, frame_id=self.cfg.optical_frame)
        H, W = raw.shape
        extra = 180 if raw.output_mode is OutputMode.RAW_B else 0
        shifts = [float((r + extra) % 360) for r in raw.reference_shifts_deg]
        if raw.temperature_c is not None:
            self.temperature = float(raw.temperature_c)
        # raw.phases: tap A per phase (raw A), tap B (raw B: reference shift + 180 deg); their
        # codes as received, when the mode has them, go into the message without a conversion
        taps = raw.phases if raw.codes is None else raw.codes
        m = taps_msg(taps, shot.ambient_sum, h, seq_id=self.seq_id,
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
                     ambient_stamp=self._ros_time(shot.ambient_time),
                     frequency_index=shot.frequency_index,
                     frequency_count=shot.frequency_count, moving=shot.moving)
        self.seq_id += 1
        return m

    def _emit(self, shot: Shot):
        with self._emit_lock:
            m = self.make_msg(shot)
            t_pub = rospy.get_time()
            self.pub_taps.publish(m)
            if self._timing is not None:
                rx = getattr(shot.raw, "receive_times_s", None)
                t_rx = (self._ros_time(float(np.max(rx))).to_sec() if rx is not None
                        and len(rx) else math.nan)
                self._timing.write(f"{m.seq_id},{m.header.stamp.to_sec():.6f},{t_rx:.6f},"
                                   f"{t_pub:.6f},{rospy.get_time():.6f}\n")
                self._timing.flush()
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
        if self.rate.total == self.cfg.freeze_gc_after_frames:
            self._freeze_gc()
        return m

    def _freeze_gc(self) -> None:
        import gc
        t = time.monotonic()
        gc.collect()
        gc.freeze()
        rospy.loginfo(f"driver_node: {gc.get_freeze_count()} start-up objects frozen out of "
                      f"the garbage collector ({1000 * (time.monotonic() - t):.0f} ms)")

    # -- services ------------------------------------------------------------------------------
    def _srv_home(self, req):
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
        js = JointState()
        js.header.stamp = rospy.Time.now()
        js.header.frame_id = self.cfg.optical_frame
        js.name = [self.cfg.joint]
        js.position = [math.radians(angle_deg)]
        self.pub_joint.publish(js)

    def _srv_capture(self, req):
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
                shot = self.acq.shot_at(angle, 0)
            except DeviceError as e:
                self.dev.fail(e)
                return CaptureOnceResponse(False, f"{type(e).__name__}: {e}", PolarTaps())
        m = self._emit(shot)
        return CaptureOnceResponse(True, f"seq {m.seq_id} at {shot.angle_measured_deg:.3f} deg",
                                   m)

    def _srv_write_register(self, req):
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
        rospy.logwarn(f"raw register write 0x{a:04X} = 0x{v:02X} (read back 0x{rb:02X})")
        return WriteRegisterResponse(True, f"0x{a:04X} = 0x{v:02X}", rb)

    def _srv_sim_fault(self, req):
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

    def _expected_rate(self) -> float:
        if self.cfg.expected_rate_hz > 0:
            return self.cfg.expected_rate_hz
        if self.cfg.mode in STREAMING_MODES:
            return self.cfg.sensor_frame_rate_hz
        return 0.0

    def _stage_lost_s(self) -> float:
        """How long the stage has been lost [s] (NaN: it is not)."""
        t = self.dev.stage_lost_since
        return time.monotonic() - t if math.isfinite(t) else math.nan

    def _diag_capture(self, stat):
        r = self.rate.rate_hz()
        exp = self._expected_rate()
        lost = self._stage_lost_s()
        if not self.dev.ok and self.dev.sensor_ok and self.cfg.mode in STREAMING_MODES \
                and self.cfg.stream_without_stage:
            stat.summary(WARN, f"degraded: stage lost for {lost:.0f} s, frames at the last "
                               f"angle ({self.acq.resting[0] if self.acq.resting else math.nan:.1f}"
                               f" deg), rate {r:.1f} Hz")
        elif not self.dev.ok:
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
        stat.add("stage lost for [s]", f"{lost:.1f}")
        stat.add("rate [Hz]", f"{r:.2f}")
        stat.add("expected rate [Hz]", f"{exp:.2f}")
        stat.add("captures", str(self.rate.total))
        import gc
        stat.add("gc frozen objects", str(gc.get_freeze_count()))
        stat.add("gc full collections", str(self.gc.count[2]))
        stat.add("gc full collection max [ms]", f"{self.gc.max_ms[2]:.1f}")
        stat.add("gc young collection max [ms]", f"{max(self.gc.max_ms[:2]):.1f}")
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
        stat.add("fmod [Hz]", ", ".join(f"{f:.0f}" for f in self.cfg.frequency_set))
        stat.add("integration [us]", f"{self.cfg.integration_time_us:g}")
        stat.add("output mode", self.cfg.output_mode)
        return stat

    def _diag_stage(self, stat):
        st = self.dev.stage
        lost = self._stage_lost_s()
        if self.dev.stage_error:
            what = " (re-homing)" if self.dev.rehoming else ""
            stat.summary(ERROR, f"stage lost for {lost:.0f} s{what}: {self.dev.stage_error}")
        else:
            stat.summary(OK, "stage ready")
        stat.add("url", self.cfg.stage_url)
        stat.add("angle commanded [deg]", f"{self.dev.angle_commanded:.3f}")
        stat.add("angle measured [deg]", f"{self.dev.angle_measured:.3f}")
        stat.add("reconnects", str(self.dev.stage_reconnects))
        stat.add("lost for [s]", f"{lost:.1f}")
        stat.add("re-homing", str(self.dev.rehoming))
        if st is not None and not self.dev.stage_error:
            try:
                s = st.status(fresh=False)
                stat.add("homed", str(s.homed))
                stat.add("moving", str(s.moving))
                stat.add("position [deg]", f"{s.position_deg:.3f}")
            except DeviceError as e:  # the status is informational only
                stat.add("status", f"{type(e).__name__}: {e}")
        return stat

    def shutdown(self) -> None:
        self._stop.set()
        self.acq.stop()
        if self._timing is not None:
            try:
                self._timing.flush()
            except ValueError:
                pass
        with self.dev.lock:
            self.dev.close()


def main(argv=None) -> int:
    rospy.init_node("driver_node", argv=argv)
    try:
        cfg = config_from_params(DriverConfig)
        for f in cfg.frequency_set:             # every frequency of the set is valid
            cfg.sensor_config(f)
        DriverNode(cfg)
    except (ConfigError, DeviceError, ValueError, OSError) as e:
        rospy.logfatal(f"driver_node: {type(e).__name__}: {e}")
        return 2
    rospy.loginfo(f"driver_node: {cfg.mode} mode, stage {cfg.stage_url}, "
                  f"sensor {cfg.sensor_url}")
    rospy.spin()
    return 0
