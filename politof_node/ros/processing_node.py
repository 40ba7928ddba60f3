"""processing_node: polarimetric taps in, descattered depth, point cloud and state out.

A thin shell over :class:`politof_node.stream.ProcessingCore` (pairing, scattering
state, descattering; METHOD.md section 6; frames grouped by frequency for the
multi-frequency methods, docs/RANGE.md). The subscriber callback only sorts messages into
newest-frame-wins slots (one for parallel, one for cross frames, and one of each per
frequency of the settings' ``frequencies_hz``,
:class:`politof_node.ros.latest.LatestSlots`); a worker thread decodes, checks and processes
them, so a slow consumer drops stale frames instead of building latency (optionally a
second thread builds and sends the output messages of one frame while the worker computes
the next: ``publish_thread``). Outputs nobody
subscribes to are not computed (``get_num_connections``). Time comes only from the message
headers, so the node works unchanged under ``use_sim_time`` with ``rosbag play --clock``.

Parameters (private, ``~name``):
  ``method`` (str, 'polarimetric')       the estimator, or any registered method
                                         (``politof methods`` lists them: cross, parallel,
                                         conventional, baselines)
  ``calibration_file`` (str, '')         calibration YAML; '' = the package's
                                         config/calibration.yaml
  ``processing_file`` (str, '')          estimator settings YAML; '' = config/processing.yaml
  ``robust`` (dict, {})                  options of the robust methods (RobustSettings
                                         fields, docs/REALISTIC_FOG.md), e.g.
                                         ``{regularization: box}``; their calibrated
                                         constants (k0_in_fog, forward delay) come from
                                         the calibration
  ``calibration`` (dict, {})             calibration keys overriding the file's
  ``settings`` (dict, {})                settings keys overriding the file's, e.g.
                                         ``{max_depth_m: 14.0, frequencies_hz: [80e6, 60e6,
                                         50e6]}`` for ``method: range`` (docs/RANGE.md)
  ``angle_tolerance_deg`` (float, 1.0)   |angle - 0| or |angle - 90| (mod 180) to count as
                                         parallel / cross
  ``any_angle`` (bool, true)             frames at any other angle (taken while the stage
                                         turns, or in sweep mode), and parallel frames, are
                                         descattered as the cross frame they stand for (the
                                         state's polarized part removed for their angle);
                                         false: other angles are malformed
  ``polarized_smoothing_px`` (int, 5)    box smoothing of the polarized part [px] (0: none)
  ``fit_window_s`` (float, 0.0)          > 0: the state is also refitted from the frames of
                                         the last this many seconds at three or more angles
                                         (the sweep mode's refresh); 0: pairs only
  ``refit_every_s`` (float, 5.0)         period of that refit [s]
  ``max_state_age_s`` (float, 60.0)      a state older than this is not used: plain depth,
                                         flagged no_sigma, and /diagnostics warns
  ``max_pair_gap_s`` (float, 60.0)       parallel and cross frames further apart [s] are
                                         not paired
  ``publish_without_state`` (bool, false) publish plain cross-polarized depth before the
                                         first parallel frame (default: wait for it)
  ``state_lag_s`` (float, 1.0)            a new scattering state is computed in a background
                                         thread and used for the cross frames stamped at
                                         least this long after its pair (earlier ones keep
                                         the previous state); the rule depends on stamps
                                         only, so a replayed bag gives the same bits. 0: in
                                         line, from the next frame on
  ``expected_rate_hz`` (float, 0.0)      depth rate the diagnostics check against (0: none)
  ``max_latency_s`` (float, 0.05)        diagnostics WARN above this p99 stamp-to-publish time
  ``queue_size`` (int, 4)                subscriber queue (messages waiting for the callback)
  ``publish_thread`` (bool, false)       build and send the outputs of a frame in a second
                                         thread while the next one is computed (helps with
                                         idle cores; on a busy machine the two threads
                                         contend for the GIL during the message copies)
  ``gil_switch_interval_s`` (float, 0.001) Python's switch interval (``sys.setswitchinterval``):
                                         how long the worker may keep the interpreter
                                         while the receiving and sending threads wait
                                         (Python's default is 0.005; bench/bench_ros.py
                                         measures both, docs/ROS.md)
  ``fast_receive`` (bool, true)           read each large message with one socket read
                                         (politof_node.ros.socket_patch) instead of rospy's
                                         piecewise reads; same messages, fewer interpreter
                                         lock hand-overs
  ``freeze_gc_after_frames`` (int, 30)   after this many frames (and the first state), one
                                         full garbage collection, then ``gc.freeze()``: the
                                         start-up's objects (numba, LLVM, rospy: hundreds of
                                         thousands) leave the collector's generations, so a
                                         later full collection walks only what came after
                                         instead of pausing every thread for ~100 ms.
                                         0: never
  ``warm_up`` (bool, true)               before subscribing: run a throwaway core of the same
                                         method on a small synthetic pair, a cross and a
                                         moving frame at 45 deg, and build every output
                                         message, so that the numba kernels and the
                                         estimator's tables are loaded then (about 0.4 s of
                                         CPU) and not when the first state arrives with the
                                         stream running (a ~1 s stall, the start-up's frames
                                         dropped); then one full garbage collection and
                                         ``gc.freeze()`` of what start-up made (instead of
                                         the one of ``freeze_gc_after_frames``, which would
                                         stall the stream right after its first state)
  ``timing_log`` (str, '')               append one CSV line per published cross frame to
                                         this file: its timeline on the ROS clock
                                         (:data:`TIMING_HEADER`); bench/bench_ros.py reads it
                                         to show where the latency goes. '': none
  ``diagnostic_period`` (float, 1.0)     diagnostic_updater's publishing period [s]

Live tuning (dynamic_reconfigure, cfg/Processing.cfg: ``rosrun rqt_reconfigure
rqt_reconfigure``, ``rosrun dynamic_reconfigure dynparam set /camera/processing
max_depth_m 1.2`` or ``dynamic_reconfigure.client.Client``): ``method`` and the settings
``backscatter_smoothing_px``, ``min_depth_m``, ``max_depth_m``, ``min_amplitude_dn``,
``confidence_tolerance_m``, ``min_confidence`` (politof_node.ros.tuning). A change takes effect from the next
frame: a fresh core with the new method and settings, whose scattering state restarts with
the next parallel + cross pair. A refused change (``min_depth_m >= max_depth_m``, an unknown
method, ...) is logged with its reason and the previous values are returned to the client.
The server keeps the values on the parameter server (``~max_depth_m`` ...), so a respawned
node starts with the values tuned before (politof.launch clears them for a new launch).

Subscribes:
  ``taps`` (politof_node/PolarTaps)      raw taps at 0 (parallel) and 90 (cross) degrees

Publishes (every per-frame output carries the cross frame's header: its stamp and optical
frame id):
  ``depth/image`` (sensor_msgs/Image 32FC1)      depth along the optical axis [m], NaN invalid
  ``depth/image_raw`` (sensor_msgs/Image 16UC1)  the same in mm, 0 invalid (REP 118)
  ``depth/camera_info`` (sensor_msgs/CameraInfo) header identical to the depth images'
  ``depth/points`` (sensor_msgs/PointCloud2)     organized, x y z intensity float32 [m, DN],
                                                 NaN where depth is invalid
  ``amplitude/image`` (32FC1)            descattered target amplitude [DN]
  ``confidence/image`` (32FC1)           depth confidence in [0, 1]
  ``backscatter/amplitude`` (32FC1)      removed unpolarized backscatter amplitude A [DN]
  ``backscatter/phase`` (32FC1)          its phase psi [rad]
  ``flags/image`` (mono8)                pixel flags (politof_node.estimator constants)
  ``dehazed/image`` (32FC1)              instant-dehazing intensity of each pair [DN]
                                         (seed 001), header of the pair's cross frame; the
                                         transmission bounded below by dehaze.T_MIN (0.1)
  ``scattering_state`` (politof_node/ScatteringState, latched)  each new state
  ``/diagnostics`` (diagnostic_msgs/DiagnosticArray)  rates, input latency (stamp -> taps
                                         received) and latency (stamp -> outputs
                                         published), processing time by stage, dropped
                                         frames, state, garbage-collector pauses,
                                         malformed messages by reason, taps lost
                                         before the node (gaps in the driver's seq_id:
                                         rospy's queues drop the oldest when full); for a
                                         multi-frequency method the share of pixels
                                         whose unwrapping was ambiguous
"""
from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Optional, Set

import numpy as np
import yaml

from ..config import (ConfigError, from_dict, load_calibration, load_settings, to_dict)
from ..config import Calibration, Settings
from ..units import sigma_per_m_from_per_rad
from .diagnostics import (OK, WARN, Counts, GcPauses, RateMeter, Window, open_timing_log,
                          start_updater)
from ..stream import IMAGE_OUTPUTS, CrossOutput, ProcessingCore, StateOutput, warm_up_frames


@dataclass
class ProcessingNodeConfig:
    """The node's parameters (see the module docstring)."""

    method: str = "polarimetric"
    calibration_file: str = ""
    processing_file: str = ""
    calibration: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    robust: dict = field(default_factory=dict)
    angle_tolerance_deg: float = 1.0
    any_angle: bool = True
    polarized_smoothing_px: int = 5
    fit_window_s: float = 0.0
    refit_every_s: float = 5.0
    max_state_age_s: float = 60.0
    max_pair_gap_s: float = 60.0
    publish_without_state: bool = False
    state_lag_s: float = 1.0
    expected_rate_hz: float = 0.0
    max_latency_s: float = 0.05
    queue_size: int = 4
    publish_thread: bool = False
    gil_switch_interval_s: float = 0.001
    fast_receive: bool = True
    timing_log: str = ""
    freeze_gc_after_frames: int = 30
    warm_up: bool = True


#: columns of ``timing_log`` [s]: the output's header stamp; then, for the message that
#: triggered it (the frame itself, or for a cross frame held until its pair was complete, the
#: parallel frame), in the callback, decoding begun, computed; the output's depth image
#: published, every output published
TIMING_HEADER = "seq_id,stamp,callback,worker,computed,depth_published,published"


def load_processing_config(cfg: ProcessingNodeConfig):
    """(Calibration, Settings) from the files named in ``cfg`` plus its override dicts."""
    cal = load_calibration(cfg.calibration_file or None)
    st = load_settings(cfg.processing_file or None)
    if cfg.calibration:
        cal = from_dict(Calibration, {**to_dict(cal), **cfg.calibration})
    if cfg.settings:
        st = from_dict(Settings, {**to_dict(st), **cfg.settings})
    return cal, st


class ProcessingNode:
    """Publishers, subscriber, worker thread and diagnostics around a ProcessingCore."""

    def __init__(self, cfg: ProcessingNodeConfig, calib: Calibration, settings: Settings):
        import rospy
        import diagnostic_updater
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2
        from politof_node.msg import PolarTaps, ScatteringState
        from .latest import LatestSlots
        from .taps import REASONS

        self.cfg = cfg
        self._state_executor = None
        if cfg.state_lag_s > 0:
            from concurrent.futures import ThreadPoolExecutor
            self._state_executor = ThreadPoolExecutor(max_workers=1,
                                                      thread_name_prefix="state")
        self.core = self._new_core(cfg.method, settings, calib)
        self._tune_lock = threading.Lock()
        self._tuned = (cfg.method, settings)     # the values accepted last
        self._next_core = None                   # (method, core) with them, for the next frame
        # one newest-frame slot per kind, and per frequency of the set: the frames of a
        # multi-frequency depth frame come in a row and must not replace each other
        self._set_keys = {(k, float(f)): f"{k}@{f:.0f}" for k in ("parallel", "cross")
                          for f in settings.frequencies_hz}
        self.slots = LatestSlots(["parallel", "cross"] + list(self._set_keys.values()))
        self.ambiguous_fraction: Optional[float] = None
        self.malformed = Counts(REASONS + ("processing_error",))
        self.rate_in = RateMeter()
        self.rate_depth = RateMeter()
        self._last_seq: Optional[int] = None
        self.lost_upstream = 0           # taps messages lost before the callback (seq_id gaps)
        self.latency = Window()          # header stamp -> outputs published [s]
        self.latency_in = Window()       # header stamp -> taps in the callback [s]
        self.proc_time = Window()        # decode + process + publish [s]
        self.stage_time = {k: Window() for k in ("decode", "compute", "publish")}
        self.last_error = ""
        self._stop = threading.Event()
        self.gc = GcPauses()
        self._timing = open_timing_log(cfg.timing_log, TIMING_HEADER)
        self._frames = 0
        self._warmed_up = False          # the warm-up froze the start-up's objects
        self._pending_freeze = False
        self._robust_summary = _robust_summary(self.core)

        q = 2
        P = rospy.Publisher
        self.pub = {
            "depth/image": P("depth/image", Image, queue_size=q),
            "depth/image_raw": P("depth/image_raw", Image, queue_size=q),
            "depth/camera_info": P("depth/camera_info", CameraInfo, queue_size=q),
            "depth/points": P("depth/points", PointCloud2, queue_size=q),
            "amplitude/image": P("amplitude/image", Image, queue_size=q),
            "confidence/image": P("confidence/image", Image, queue_size=q),
            "backscatter/amplitude": P("backscatter/amplitude", Image, queue_size=q),
            "backscatter/phase": P("backscatter/phase", Image, queue_size=q),
            "flags/image": P("flags/image", Image, queue_size=q),
            "dehazed/image": P("dehazed/image", Image, queue_size=q),
            "scattering_state": P("scattering_state", ScatteringState, queue_size=4,
                                  latch=True),
        }
        self._ScatteringState = ScatteringState

        self.updater = diagnostic_updater.Updater()
        self.updater.setHardwareID(f"politof processing ({cfg.method})")
        self.updater.add("processing", self._diag_processing)
        self.updater.add("malformed messages", self._diag_malformed)
        self.updater.add("scattering state", self._diag_state)
        self._last_out = None            # (stamp, descattered, state age, angle, moving)

        import queue
        self._outq: "queue.Queue" = queue.Queue(maxsize=1)
        self._worker = threading.Thread(target=self._work, name="processing", daemon=True)
        self._worker.start()
        if cfg.publish_thread:
            threading.Thread(target=self._publish_loop, name="publishing", daemon=True).start()
        self._diag_thread = start_updater(self.updater, self._stop)
        if cfg.warm_up:
            self._warm_up(settings)
        from .conversions import RECV_BUFF_SIZE
        self.sub = rospy.Subscriber("taps", PolarTaps, self._on_taps,
                                    queue_size=cfg.queue_size, buff_size=RECV_BUFF_SIZE,
                                    tcp_nodelay=True)
        rospy.on_shutdown(self.shutdown)

    def _new_core(self, method: str, settings: Settings, calib=None) -> ProcessingCore:
        """A core running ``method`` with ``settings`` (ValueError: unknown method)."""
        c = self.cfg
        return ProcessingCore(calib if calib is not None else self.core.calib, settings,
                              method, c.max_pair_gap_s, c.publish_without_state, c.state_lag_s,
                              self._state_executor, c.robust, any_angle=c.any_angle,
                              polarized_smoothing_px=c.polarized_smoothing_px,
                              fit_window_s=c.fit_window_s, refit_every_s=c.refit_every_s,
                              max_state_age_s=c.max_state_age_s)

    # -- live tuning (dynamic_reconfigure) ---------------------------------------------------
    def start_reconfigure(self) -> None:
        """Start the dynamic_reconfigure server (``main`` does, after the constructor) from
        the node's method and settings."""
        import rospy
        from dynamic_reconfigure.server import Server
        from politof_node.cfg import ProcessingConfig
        from .tuning import current
        for k, v in current(*self._tuned).items():
            rospy.set_param("~" + k, v)
        self.reconfigure = Server(ProcessingConfig, self._reconfigure)

    def _reconfigure(self, config, level):
        """dynamic_reconfigure callback: accept a valid change for the next frame, or keep
        the previous values (returned to the client) and log why."""
        import rospy
        from .tuning import current, tuned
        with self._tune_lock:
            method, settings = self._tuned
            try:
                new = tuned(method, settings, config)
                if new != self._tuned:
                    self._next_core = (new[0], self._new_core(*new))
                    self._tuned = new
                    rospy.loginfo(f"processing_node: from the next frame on: "
                                  f"{current(*new)}")
            except (ConfigError, ValueError) as e:
                rospy.logwarn(f"processing_node: reconfigure refused, values kept: {e}")
            config.update(current(*self._tuned))
        return config

    def _adopt_tuning(self) -> None:
        """Run the next frames on the core of the last accepted change, if there is one."""
        with self._tune_lock:
            pending, self._next_core = self._next_core, None
        if pending is not None:
            method, self.core = pending
            self.cfg = dataclasses.replace(self.cfg, method=method)
            self._robust_summary = _robust_summary(self.core)

    # -- callback: classify and hand over, nothing else ---------------------------------------
    def _on_taps(self, msg) -> None:
        import rospy
        from .taps import classify, polarizer_angle
        self.rate_in.tick()
        # the driver numbers its messages one by one: a jump is messages lost before this
        # node (rospy's publisher and subscriber queues drop the oldest when they are full,
        # without a word); a step back is a new driver or a bag played again
        seq = int(msg.seq_id)
        if self._last_seq is not None and seq > self._last_seq + 1:
            self.lost_upstream += seq - self._last_seq - 1
        self._last_seq = seq
        self.latency_in.add((rospy.Time.now() - msg.header.stamp).to_sec())
        kind = classify(msg, self.cfg.angle_tolerance_deg, self.cfg.any_angle)
        if kind is None:
            self.malformed.inc("unknown_angle")
            self.last_error = (f"unknown_angle: polarizer angle {polarizer_angle(msg)} deg is "
                               + ("not a finite number" if self.cfg.any_angle else
                                  f"neither parallel (0) nor cross (90) within "
                                  f"{self.cfg.angle_tolerance_deg} deg"))
            return
        # frames at other angles are descattered like cross frames: the newest of either wins
        slot = "parallel" if kind == "parallel" else "cross"
        self.slots.put(self._set_keys.get((slot, float(msg.fmod_hz)), slot),
                       (msg, rospy.get_time()))

    # -- what is listened to ---------------------------------------------------------------
    def wants(self) -> Set[str]:
        n = {k: p.get_num_connections() for k, p in self.pub.items()}
        w: Set[str] = set()
        if n["depth/image"] or n["depth/image_raw"] or n["depth/points"]:
            w.add("depth")
        if n["depth/points"] or n["amplitude/image"]:
            w.add("amplitude")
        for key, topic in (("confidence", "confidence/image"),
                           ("backscatter_amplitude", "backscatter/amplitude"),
                           ("backscatter_phase", "backscatter/phase"),
                           ("flags", "flags/image"), ("dehazed", "dehazed/image")):
            if n[topic]:
                w.add(key)
        self._n = n
        return w

    # -- the worker ------------------------------------------------------------------------
    def _work(self) -> None:
        """Decode and compute; the results go to the publishing thread in order."""
        import rospy
        from .taps import MalformedTaps, decode_taps
        while not self._stop.is_set():
            got = self.slots.get(timeout=0.2)
            if got is None:
                continue
            _, (msg, t_cb) = got
            self._adopt_tuning()
            times = [msg.header.stamp.to_sec(), t_cb, rospy.get_time()] if self._timing else None
            t0 = time.monotonic()
            try:
                frame = decode_taps(msg, self.cfg.angle_tolerance_deg, self.cfg.any_angle)
            except MalformedTaps as e:
                self.malformed.inc(e.reason)
                self.last_error = f"{e.reason}: {e}"
                rospy.logwarn_throttle(5.0, f"malformed taps (seq {msg.seq_id}): {e}")
                continue
            t1 = time.monotonic()
            try:
                outs = self.core.process(frame, self.wants())
            except Exception as e:  # a bug or an unforeseen input must not stop the node
                self._processing_error(msg, e)
                continue
            t2 = time.monotonic()
            if times is not None:
                times.append(rospy.get_time())
            self.stage_time["decode"].add(t1 - t0)
            self.stage_time["compute"].add(t2 - t1)
            if outs and self.cfg.publish_thread:
                # a bounded hand-over: building and sending the messages of frame n overlaps
                # the arithmetic of frame n + 1; when publishing falls behind, the worker
                # waits here and the newest-frame slots drop the stale input instead
                self._outq.put((msg.seq_id, t0, outs, times))
            elif outs:
                self._publish_all(msg.seq_id, t0, outs, times)
            self._frames += 1
            if self._frames == self.cfg.freeze_gc_after_frames and not self._warmed_up:
                self._pending_freeze = True
            if self._pending_freeze and self.core.state is not None:
                self._freeze_gc()

    def _warm_up(self, settings: Settings) -> None:
        """Load what the first state and its frames need (see ``warm_up``) before any frame
        comes; a failure is logged, never fatal (the stream then pays at its first state)."""
        import gc
        import rospy
        t, c = time.monotonic(), time.process_time()
        try:
            core = self._new_core(self.cfg.method, settings)
            wants = set(IMAGE_OUTPUTS) | {"depth", "amplitude", "dehazed"}
            for f in warm_up_frames(settings):
                for o in core.process(f, wants):
                    if isinstance(o, CrossOutput):
                        _warm_up_messages(o, self._xn)
            self._xn_cache = None
        except Exception as e:  # best effort: the node works without it
            rospy.logwarn(f"processing_node: warm-up failed ({type(e).__name__}: {e}); the "
                          "first state will stall the stream while the kernels load")
            return
        gc.collect()
        gc.freeze()
        self._warmed_up = True
        rospy.loginfo(f"processing_node: warmed up in {1000 * (time.process_time() - c):.0f} "
                      f"ms of CPU ({1000 * (time.monotonic() - t):.0f} ms), "
                      f"{gc.get_freeze_count()} start-up objects frozen out of the garbage "
                      "collector")

    def _freeze_gc(self) -> None:
        import gc
        import rospy
        self._pending_freeze = False
        t = time.monotonic()
        gc.collect()
        gc.freeze()
        rospy.loginfo(f"processing_node: {gc.get_freeze_count()} start-up objects frozen "
                      f"out of the garbage collector ({1000 * (time.monotonic() - t):.0f} ms)")

    def _processing_error(self, msg, e) -> None:
        import rospy
        self.malformed.inc("processing_error")
        self.last_error = f"processing_error: {type(e).__name__}: {e}"
        rospy.logerr_throttle(5.0, f"processing failed (seq {msg.seq_id}): "
                                   f"{type(e).__name__}: {e}")

    def _publish_loop(self) -> None:
        import queue
        while not self._stop.is_set():
            try:
                seq, t0, outs, times = self._outq.get(timeout=0.2)
            except queue.Empty:
                continue
            self._publish_all(seq, t0, outs, times)

    def _publish_all(self, seq: int, t0: float, outs, times=None) -> None:
        """Build and send the messages of one input frame (``t0``: when its decoding began;
        ``times``: its timeline so far, for ``timing_log``)."""
        import rospy
        t2 = time.monotonic()
        try:
            for o in outs:
                if isinstance(o, StateOutput):
                    self._publish_state(o)
                elif isinstance(o, CrossOutput):
                    # each output its own timeline (a parallel frame can give a held cross
                    # frame's depth and its own)
                    self._publish_cross(o, None if times is None else list(times))
        except Exception as e:  # e.g. publishing while shutting down
            self.malformed.inc("processing_error")
            self.last_error = f"publishing: {type(e).__name__}: {e}"
            rospy.logerr_throttle(5.0, f"publishing failed (seq {seq}): "
                                       f"{type(e).__name__}: {e}")
            return
        t3 = time.monotonic()
        self.stage_time["publish"].add(t3 - t2)
        self.proc_time.add(t3 - t0)

    def _latency_now(self, header) -> float:
        import rospy
        return (rospy.Time.now() - header.stamp).to_sec()

    def _publish_state(self, o: StateOutput) -> None:
        from .conversions import image_msg
        s = o.state
        m = self._ScatteringState()
        m.header = o.cross.header
        m.sigma, m.sigma_i = float(s.sigma), float(s.sigma_i)
        m.sigma_per_m = float(sigma_per_m_from_per_rad(s.sigma, s.fmod_hz))
        m.alpha, m.k0 = float(s.alpha), float(s.k0)
        m.valid_fraction = float(s.valid_fraction)
        m.backscatter_energy_dn = float(s.backscatter_energy)
        m.fmod_hz = float(s.fmod_hz)
        m.phase_model = s.phase_model
        m.dop_origin = s.dop_origin
        m.robust_options = yaml.safe_dump(s.robust, sort_keys=True) if s.robust else ""
        m.valid = s.valid
        m.parallel_stamp = o.parallel.header.stamp
        m.cross_stamp = o.cross.header.stamp
        m.parallel_seq_id = o.parallel.seq_id
        m.cross_seq_id = o.cross.seq_id
        self.pub["scattering_state"].publish(m)
        if o.dehazed is not None:
            self.pub["dehazed/image"].publish(image_msg(o.dehazed, "32FC1", o.cross.header))

    def _publish_cross(self, o: CrossOutput, times=None) -> None:
        import rospy
        from ..units import depth_m_to_mm_u16
        from .conversions import depth_cloud_msg, image_msg
        if o.ambiguous_fraction is not None:
            self.ambiguous_fraction = o.ambiguous_fraction
        h = o.frame.header
        im = o.images
        n = getattr(self, "_n", {})
        if "depth" in im:
            if n.get("depth/image"):
                self.pub["depth/image"].publish(image_msg(im["depth"], "32FC1", h))
            if n.get("depth/image_raw"):
                self.pub["depth/image_raw"].publish(
                    image_msg(depth_m_to_mm_u16(im["depth"]), "16UC1", h))
            if times is not None:
                times.append(rospy.get_time())
            if n.get("depth/points"):
                xz, yz = self._xn(o.geometry)
                self.pub["depth/points"].publish(
                    depth_cloud_msg(im["depth"], xz, yz, im.get("amplitude"), h))
        if n.get("depth/camera_info"):
            ci = o.frame.camera_info
            ci.header = h
            self.pub["depth/camera_info"].publish(ci)
        for key, topic, enc in (("amplitude", "amplitude/image", "32FC1"),
                                ("confidence", "confidence/image", "32FC1"),
                                ("backscatter_amplitude", "backscatter/amplitude", "32FC1"),
                                ("backscatter_phase", "backscatter/phase", "32FC1"),
                                ("flags", "flags/image", "mono8")):
            if key in im and n.get(topic):
                self.pub[topic].publish(image_msg(im[key], enc, h))
        self.rate_depth.tick()
        self._last_out = (h.stamp.to_sec(), o.descattered, o.state_age_s, o.frame.angle_deg,
                          o.frame.moving)
        self.latency.add(self._latency_now(h))
        if times is not None and len(times) == 5:
            times[0] = h.stamp.to_sec()                  # a held cross frame's own stamp
            times.append(rospy.get_time())
            self._timing.write(f"{o.frame.seq_id}," + ",".join(f"{t:.6f}" for t in times) + "\n")
            self._timing.flush()

    def _xn(self, g):
        """float32 x/z, y/z (H, W) of a geometry's pixels (cached: float64 -> float32 once)."""
        c = getattr(self, "_xn_cache", None)
        if c is None or c[0] is not g:
            c = (g, np.ascontiguousarray(g.xn[..., 0], np.float32),
                 np.ascontiguousarray(g.xn[..., 1], np.float32))
            self._xn_cache = c
        return c[1], c[2]

    # -- diagnostics -----------------------------------------------------------------------

    def _diag_processing(self, stat):
        c = self.cfg
        r_out = self.rate_depth.rate_hz()
        p99 = self.latency.percentile(99)
        st = self.core.state
        level, text = OK, "processing"
        if self.rate_in.total == 0:
            level, text = WARN, "no taps received yet"
        elif st is None:
            level, text = WARN, "waiting for a parallel + cross pair"
        elif not st.valid:
            level, text = WARN, "scattering state invalid (no sigma): depth not descattered"
        if c.expected_rate_hz > 0 and r_out < 0.8 * c.expected_rate_hz and self.rate_in.total:
            level, text = WARN, f"depth rate {r_out:.1f} Hz < expected {c.expected_rate_hz:.1f}"
        if math.isfinite(p99) and p99 > c.max_latency_s:
            level = max(level, WARN)
            text += f"; p99 latency {1000 * p99:.0f} ms"
        stat.summary(level, text)
        stat.add("method", c.method)
        if self.core.robust is not None:
            stat.add("robust options", self._robust_summary)
        stat.add("taps rate [Hz]", f"{self.rate_in.rate_hz():.2f}")
        stat.add("depth rate [Hz]", f"{r_out:.2f}")
        stat.add("input latency p50 [ms]", f"{1000 * self.latency_in.percentile(50):.1f}")
        stat.add("input latency p99 [ms]", f"{1000 * self.latency_in.percentile(99):.1f}")
        stat.add("latency p50 [ms]", f"{1000 * self.latency.percentile(50):.1f}")
        stat.add("latency p99 [ms]", f"{1000 * p99:.1f}")
        stat.add("processing p50 [ms]", f"{1000 * self.proc_time.percentile(50):.1f}")
        stat.add("processing p99 [ms]", f"{1000 * self.proc_time.percentile(99):.1f}")
        for k, w in self.stage_time.items():
            stat.add(f"{k} p50 [ms]", f"{1000 * w.percentile(50):.1f}")
        gc2 = list(self.gc.last_ms)
        import gc
        stat.add("gc frozen objects", str(gc.get_freeze_count()))
        stat.add("gc full collections", str(self.gc.count[2]))
        stat.add("gc full collection max [ms]", f"{self.gc.max_ms[2]:.1f}")
        stat.add("gc young collection max [ms]", f"{max(self.gc.max_ms[:2]):.1f}")
        if gc2:
            stat.add("gc full collection last [ms]", f"{gc2[-1]:.1f}")
        stat.add("taps received", str(self.rate_in.total))
        for kind in ("parallel", "cross"):
            n = sum(v for k, v in self.slots.dropped.items() if k.split("@")[0] == kind)
            stat.add(f"dropped {kind}", str(n))
        stat.add("lost before the node (seq_id gaps)", str(self.lost_upstream))
        if self.ambiguous_fraction is not None:
            stat.add("ambiguous unwrap share", f"{self.ambiguous_fraction:.4f}")
        for k, v in self.core.counts.items():
            stat.add(k, str(v))
        if st is not None:
            stat.add("sigma [1/rad]", f"{st.sigma:.5f}")
            stat.add("state valid fraction", f"{st.valid_fraction:.3f}")
            stat.add("state stamp", f"{st.stamp:.6f}")
        return stat

    def _diag_state(self, stat):
        """The degraded modes: the state's age against ``max_state_age_s``, and whether the
        newest depth was descattered."""
        import rospy
        c, st, last = self.cfg, self.core.state, self._last_out
        age = self.core.state_age(rospy.get_time()) if st is not None else math.nan
        if st is None:
            stat.summary(WARN, "no scattering state yet")
        elif age > c.max_state_age_s:
            stat.summary(WARN, f"state {age:.0f} s old, older than max_state_age_s "
                               f"{c.max_state_age_s:g} s: depth is plain cross-polarized ToF, "
                               f"not descattered")
        elif age > 3 * max(c.refit_every_s, 5.0):
            stat.summary(OK, f"descattering with the last state ({age:.0f} s old, no refresh "
                             f"since: is the stage lost?)")
        else:
            stat.summary(OK, f"state {age:.1f} s old")
        stat.add("state age [s]", f"{age:.2f}")
        stat.add("max state age [s]", f"{c.max_state_age_s:g}")
        stat.add("last depth descattered", str(last[1]) if last else "")
        stat.add("last depth state age [s]", f"{last[2]:.2f}" if last else "")
        stat.add("last depth angle [deg]", f"{last[3]:.2f}" if last else "")
        stat.add("last depth while moving", str(last[4]) if last else "")
        for k in ("angled_out", "angled_dropped", "window_fits", "not_descattered"):
            stat.add(k, str(self.core.counts.get(k, 0)))
        return stat

    def _diag_malformed(self, stat):
        counts = self.malformed.snapshot()
        total = sum(counts.values())
        new = self.malformed.new_since_last_report()
        if total == 0:
            stat.summary(OK, "no malformed messages")
        else:
            bad = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
            stat.summary(WARN if new else OK, f"{total} malformed ({bad})")
        stat.add("total", str(total))
        for k, v in counts.items():
            stat.add(k, str(v))
        stat.add("last", self.last_error)
        return stat

    def shutdown(self) -> None:
        self._stop.set()
        if self._timing is not None:
            try:
                self._timing.flush()
            except ValueError:
                pass
        self.slots.close()
        if self._state_executor is not None:
            self._state_executor.shutdown(wait=False)
        self.gc.close()


def _warm_up_messages(o: CrossOutput, xn) -> None:
    """Build and serialize (then drop) every message of a cross output, as publishing
    would."""
    from io import BytesIO
    from std_msgs.msg import Header
    from ..units import depth_m_to_mm_u16
    from .conversions import depth_cloud_msg, image_msg
    im, h = o.images, Header()
    msgs = []
    if "depth" in im:
        msgs += [image_msg(im["depth"], "32FC1", h),
                 image_msg(depth_m_to_mm_u16(im["depth"]), "16UC1", h)]
        xz, yz = xn(o.geometry)
        msgs.append(depth_cloud_msg(im["depth"], xz, yz, im.get("amplitude"), h))
    for key, enc in (("amplitude", "32FC1"), ("confidence", "32FC1"),
                     ("backscatter_amplitude", "32FC1"), ("backscatter_phase", "32FC1"),
                     ("flags", "mono8")):
        if key in im:
            msgs.append(image_msg(im[key], enc, h))
    for m in msgs:
        m.serialize(BytesIO())


def _robust_summary(core: ProcessingCore) -> str:
    """A robust core's options that differ from the defaults (diagnostics); '' otherwise."""
    if core.robust is None:
        return ""
    from ..estimator import RobustSettings
    base = RobustSettings()
    text = ", ".join(f"{f.name}={getattr(core.robust, f.name)!r}"
                     for f in dataclasses.fields(base)
                     if f.name != "forward_delay"
                     and getattr(core.robust, f.name) != getattr(base, f.name)) or "defaults"
    if core.robust.forward_delay is not None:
        text += ", forward delay table"
    return text


def main(argv=None) -> int:
    import rospy
    from .params import config_from_params
    from .tuning import TUNABLE_SETTINGS, coerce, tuned
    rospy.init_node("processing_node", argv=argv)
    try:
        cfg = config_from_params(ProcessingNodeConfig, ignore=TUNABLE_SETTINGS)
        calib, settings = load_processing_config(cfg)
        # values tuned live before a respawn: dynamic_reconfigure keeps them as private
        # parameters (a new launch clears them)
        kept = {k: coerce(k, rospy.get_param("~" + k)) for k in TUNABLE_SETTINGS
                if rospy.has_param("~" + k)}
        _, settings = tuned(cfg.method, settings, kept)
        if not cfg.gil_switch_interval_s > 0:
            raise ConfigError("gil_switch_interval_s: must be > 0")
        sys.setswitchinterval(cfg.gil_switch_interval_s)
        if cfg.fast_receive:
            from . import socket_patch
            if not socket_patch.install():
                rospy.logwarn("processing_node: fast_receive: this rospy's subscriber "
                              "already reads from the socket itself; left as it is")
        node = ProcessingNode(cfg, calib, settings)
        node.start_reconfigure()
    except (ConfigError, ValueError) as e:
        rospy.logfatal(f"processing_node: {e}")
        return 2
    rospy.loginfo(f"processing_node: method {cfg.method}, waiting for {node.sub.resolved_name}")
    sc = node.core.sensor_constants
    rospy.loginfo(f"processing_node: gain {sc.gain_dn_per_e:.5g} DN/e- "
                  f"({sc.source_of('gain_dn_per_e')}), read noise {sc.read_noise_dn:.4g} DN "
                  f"({sc.source_of('read_noise_dn')}); saturation "
                  + (f"{calib.saturation_dn:g} DN (calibration)"
                     if calib.saturation_dn is not None else "from each taps message"))
    rospy.spin()
    return 0
