"""PolarTaps messages: built from the sensor's arrays, read back with every check named.

:func:`taps_msg` is what the driver publishes; :func:`decode_taps` is what the processing node
does with each message before any arithmetic: it checks the taps and the ambient frame
(encodings, sizes, count, consistent shapes), the phase shifts (a permutation of 0, 90, 180,
270 deg), the frequency, the embedded camera_info and the polarizer angle, and raises
:class:`MalformedTaps` with a short ``reason`` (for the diagnostics counters) and a message
that says what is wrong.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np
from geometry_msgs.msg import Vector3
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from ..capture import ANGLE_TOLERANCE_DEG, angle_kind
from .conversions import MalformedImage, camera_dist, camera_K, image_array, image_msg
from ..stream import DecodedTaps

from politof_node.msg import PolarTaps  # noqa: E402  (generated in the catkin devel space)

#: encodings accepted for raw taps and the ambient frame (lossless 16 bit)
TAP_ENCODINGS = ("mono16", "16UC1")

#: reasons a PolarTaps message is rejected (the keys of the diagnostics counters)
REASONS = ("encoding", "wrong_size", "empty", "missing_taps", "inconsistent_shapes",
           "unknown_angle", "phase_shifts", "frequency", "camera_info", "source_offset")


class MalformedTaps(ValueError):
    """A PolarTaps message that cannot be processed; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason = reason


def taps_msg(taps: np.ndarray, ambient: np.ndarray, header: Header, *, seq_id: int,
             angle_commanded_deg: float, angle_measured_deg: float, fmod_hz: float,
             integration_time_s: float, phase_shifts_deg: Sequence[float],
             camera_info: CameraInfo, source_offset_m: Sequence[float],
             stage_zero_deg: float = 0.0, output_mode: str = "raw_a",
             programmed_shifts_deg: Optional[Sequence[float]] = None,
             temperature_c: float = math.nan, saturation_dn: float = 4095.0,
             encoding: str = "mono16", ambient_count: int = 1,
             ambient_stamp=None, frequency_index: int = 0,
             frequency_count: int = 1, moving: bool = False) -> PolarTaps:
    """A PolarTaps message from taps (P, H, W) and ambient (H, W), raw DN (made uint16).

    ``ambient`` is the *sum* of ``ambient_count`` illumination-off frames (1: one frame).
    Values must be integers in [0, 65535] for the 16-bit images to be lossless; they are
    rounded and clipped, which changes nothing for a real sensor's counts.
    ``ambient_stamp`` (rospy.Time) defaults to the header's stamp. ``frequency_index`` of
    ``frequency_count``: the capture's place in its frequency set (0 of 1: single frequency);
    ``moving``: the stage turned during the exposure.
    """
    t = np.asarray(taps)
    if t.dtype != np.uint16:
        t = np.clip(np.rint(t), 0, 65535).astype(np.uint16)
    a = np.asarray(ambient)
    if a.dtype != np.uint16:
        a = np.clip(np.rint(a), 0, 65535).astype(np.uint16)
    if int(ambient_count) < 1:
        raise ValueError(f"ambient_count: must be >= 1, got {ambient_count}")
    m = PolarTaps()
    m.header = header
    m.seq_id = int(seq_id)
    m.angle_commanded_deg = float(angle_commanded_deg)
    m.angle_measured_deg = float(angle_measured_deg)
    m.moving = bool(moving)
    m.stage_zero_deg = float(stage_zero_deg)
    m.fmod_hz = float(fmod_hz)
    if not 0 <= int(frequency_index) < int(frequency_count) <= 255:
        raise ValueError(f"frequency_index {frequency_index} of frequency_count "
                         f"{frequency_count}: need 0 <= index < count <= 255")
    m.frequency_index = int(frequency_index)
    m.frequency_count = int(frequency_count)
    m.integration_time_s = float(integration_time_s)
    m.phase_shifts_deg = [float(x) for x in phase_shifts_deg]
    m.programmed_shifts_deg = [float(x) for x in (programmed_shifts_deg
                                                  if programmed_shifts_deg is not None
                                                  else phase_shifts_deg)]
    m.output_mode = str(output_mode)
    m.temperature_c = float(temperature_c)
    m.saturation_dn = float(saturation_dn)
    b = [float(x) for x in source_offset_m]
    m.source_offset = Vector3(x=b[0], y=b[1], z=b[2])
    ci = CameraInfo()
    ci.header = header
    ci.height, ci.width = camera_info.height, camera_info.width
    ci.distortion_model = camera_info.distortion_model
    ci.D, ci.K, ci.R, ci.P = camera_info.D, camera_info.K, camera_info.R, camera_info.P
    ci.binning_x, ci.binning_y = camera_info.binning_x, camera_info.binning_y
    ci.roi = camera_info.roi
    m.camera_info = ci
    m.taps = [image_msg(t[i], encoding, header) for i in range(t.shape[0])]
    m.ambient = image_msg(a, encoding, header)
    m.ambient_count = int(ambient_count)
    m.ambient_stamp = header.stamp if ambient_stamp is None else ambient_stamp
    return m


def polarizer_angle(msg: PolarTaps) -> float:
    """The angle a message was taken at [deg]: measured when known, else commanded."""
    a = msg.angle_measured_deg
    return float(a) if math.isfinite(a) else float(msg.angle_commanded_deg)


def classify(msg: PolarTaps, tol_deg: float = ANGLE_TOLERANCE_DEG,
             any_angle: bool = False) -> Optional[str]:
    """'parallel', 'cross', with ``any_angle`` 'angled' for any other finite angle, or None
    (an angle the estimator has no use for)."""
    a = polarizer_angle(msg)
    if not math.isfinite(a):
        return None
    return angle_kind(a, tol_deg) or ("angled" if any_angle else None)


def tap_order_from_shifts(shifts_deg: Sequence[float]) -> list:
    """Index of the tap at reference shift k*90 deg, k = 0..3 (the calibration's tap_order).

    Raises :class:`MalformedTaps` unless the shifts are 0, 90, 180, 270 deg in some order
    (mod 360, within 0.5 deg).
    """
    s = np.mod(np.asarray(shifts_deg, dtype=np.float64), 360.0)
    if s.shape != (4,) or not np.all(np.isfinite(s)):
        raise MalformedTaps("phase_shifts", f"phase_shifts_deg {list(shifts_deg)}: need four")
    k = np.rint(s / 90.0).astype(int) % 4
    off = np.abs(((s - 90.0 * np.rint(s / 90.0)) + 180.0) % 360.0 - 180.0)
    if np.any(off > 0.5) or sorted(k.tolist()) != [0, 1, 2, 3]:
        raise MalformedTaps("phase_shifts", f"phase_shifts_deg {list(shifts_deg)} are not a "
                                            "permutation of 0, 90, 180, 270")
    order = [0] * 4
    for idx, kk in enumerate(k.tolist()):
        order[kk] = idx
    return order


def decode_taps(msg: PolarTaps, tol_deg: float = ANGLE_TOLERANCE_DEG,
                any_angle: bool = False) -> DecodedTaps:
    """Check a PolarTaps message and return its arrays (zero-copy views) and metadata
    (``any_angle``: a frame at any finite angle is kind 'angled', not malformed)."""
    if len(msg.taps) != 4:
        raise MalformedTaps("missing_taps", f"{len(msg.taps)} tap images; need 4")
    if len(msg.phase_shifts_deg) != len(msg.taps):
        raise MalformedTaps("phase_shifts", f"{len(msg.phase_shifts_deg)} phase shifts for "
                                            f"{len(msg.taps)} tap images")
    try:
        taps = [image_array(im, TAP_ENCODINGS) for im in msg.taps]
        if not msg.ambient.data and not msg.ambient.height:
            raise MalformedTaps("missing_taps", "no ambient frame")
        ambient = image_array(msg.ambient, TAP_ENCODINGS)
    except MalformedImage as e:
        raise MalformedTaps(e.reason, str(e)) from None
    if msg.ambient_count < 1:
        raise MalformedTaps("missing_taps", "ambient_count 0: no ambient frame")
    shapes = {t.shape for t in taps} | {ambient.shape}
    if len(shapes) != 1:
        raise MalformedTaps("inconsistent_shapes", "taps/ambient sizes differ: "
                            + ", ".join(f"{s[1]}x{s[0]}" for s in sorted(shapes)))
    H, W = ambient.shape
    if H < 2 or W < 2:
        raise MalformedTaps("wrong_size", f"image of {W}x{H} pixels")
    order = tap_order_from_shifts(msg.phase_shifts_deg)
    if not (math.isfinite(msg.fmod_hz) and msg.fmod_hz > 0):
        raise MalformedTaps("frequency", f"fmod_hz {msg.fmod_hz}")
    ci = msg.camera_info
    if (int(ci.width), int(ci.height)) != (W, H):
        raise MalformedTaps("inconsistent_shapes", f"camera_info is {ci.width}x{ci.height}, "
                                                   f"taps are {W}x{H}")
    if len(ci.K) != 9:
        raise MalformedTaps("camera_info", "camera_info.K must have 9 values")
    K = camera_K(ci)
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1.0
            and K[2, 0] == 0 and K[2, 1] == 0):
        raise MalformedTaps("camera_info", f"camera_info.K {K.ravel().tolist()} is not a "
                                           "pinhole intrinsic matrix")
    dist = camera_dist(ci)
    if dist is not None and (dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist))):
        raise MalformedTaps("camera_info", f"camera_info.D has {dist.size} coefficients")
    b = np.array([msg.source_offset.x, msg.source_offset.y, msg.source_offset.z])
    if not np.all(np.isfinite(b)):
        raise MalformedTaps("source_offset", f"source_offset {b.tolist()}")
    angle = polarizer_angle(msg)
    kind = classify(msg, tol_deg, any_angle)
    if kind is None:
        raise MalformedTaps("unknown_angle", f"polarizer angle {angle} deg is "
                            + ("not a finite number" if any_angle else
                               f"neither parallel (0) nor cross (90) within {tol_deg} deg"))
    return DecodedTaps(stamp=msg.header.stamp.to_sec(), seq_id=int(msg.seq_id), kind=kind,
                       angle_deg=angle, taps=np.stack(taps),
                       ambient=(ambient if msg.ambient_count == 1 else
                                ambient.astype(np.float32) / np.float32(msg.ambient_count)),
                       tap_order=order,
                       fmod_hz=float(msg.fmod_hz), K=K, dist=dist, light_offset_m=b,
                       saturation_dn=float(msg.saturation_dn), header=msg.header,
                       camera_info=ci,
                       # an angle the stage did not confirm at rest (it moved, or it is lost
                       # and the angle is the commanded one) is never paired
                       moving=bool(msg.moving) or not math.isfinite(msg.angle_measured_deg))


def capture_msgs(cap, stamp, frame_id: str = "camera_optical_frame", seq_id: int = 0,
                 saturation_dn: Optional[float] = None, dt_s: float = 0.0) -> list:
    """PolarTaps messages, one per polarizer angle, of a single-frequency
    :class:`politof_node.capture.Capture` (a simulated or recorded one).

    ``stamp`` (rospy.Time) of the first angle, each next one ``dt_s`` later; the taps are
    taken as reference shifts 0, 90, 180, 270 deg in that order (the capture format's
    convention); the capture's K, dist and light offset go into the message.
    """
    import rospy
    from ..camera_info import camera_info_yaml
    from .conversions import camera_info_from_yaml
    H, W = cap.shape
    ci = camera_info_from_yaml(camera_info_yaml(cap.K, cap.dist, W, H))
    sat = float(cap.meta.get("saturation_dn", 4095.0) if saturation_dn is None else saturation_dn)
    out = []
    for i, a in enumerate(np.asarray(cap.angles_deg, float)):
        h = Header(stamp=stamp + rospy.Duration.from_sec(i * dt_s), frame_id=frame_id)
        out.append(taps_msg(cap.taps[i], cap.ambient[i], h, seq_id=seq_id + i,
                            angle_commanded_deg=float(a), angle_measured_deg=float(a),
                            fmod_hz=float(cap.frequencies_hz[0]),
                            integration_time_s=float(cap.meta.get("tint_s", 300e-6)),
                            phase_shifts_deg=[0.0, 90.0, 180.0, 270.0], camera_info=ci,
                            source_offset_m=cap.light_offset_m, saturation_dn=sat))
    return out
