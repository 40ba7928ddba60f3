"""numpy <-> sensor_msgs conversions: Image, PointCloud2, CameraInfo (one place for each rule).

Images: ``32FC1`` depth in metres with NaN invalid and ``16UC1`` millimetres with 0 invalid
(REP 118; the metre -> millimetre rule itself is :func:`politof_node.units.depth_m_to_mm_u16`),
``mono16``/``16UC1`` raw taps in DN. Every payload is built from a numpy buffer in one step
(``tobytes``) and read back as a zero-copy view (``frombuffer``), never by a loop over pixels.

PointCloud2: organized (``height`` = image rows, ``width`` = columns), fields x, y, z,
intensity as float32 at offsets 0, 4, 8, 12, ``point_step`` 16, NaN where there is no point,
``is_dense`` False; coordinates in the optical frame (REP 103), metres.

CameraInfo: read from camera_info_manager's YAML format (``image_width``, ``image_height``,
``camera_name``, ``camera_matrix``, ``distortion_model``, ``distortion_coefficients``,
``rectification_matrix``, ``projection_matrix``) and scaled to another resolution by the
pixel-centre rule when the sensor runs binned or cropped to a smaller size.
"""
from __future__ import annotations

import io
import struct
import sys
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple, Union

import numpy as np
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField
from std_msgs.msg import Header

from ..units import depth_m_to_mm_u16

#: ``buff_size`` of the subscribers to frame-sized topics. rospy allocates this many bytes for
#: every ``recv`` of the connection, so a buffer far larger than a message costs CPU in
#: allocation alone; a message larger than it is simply read in more calls. 4 MiB holds a
#: whole VGA taps message (3 MB). ``python bench/bench_transport.py`` (4.9 MB clouds at 30 Hz
#: over loopback): 64 MiB was the slowest and most costly in every run (subscriber CPU 9.5 ms
#: per message against 7.0-8.0 ms for 64 KiB to 8 MiB, which differed by less than the spread
#: between runs).
RECV_BUFF_SIZE = 1 << 22

#: encoding -> (numpy dtype, channels)
ENCODINGS: Dict[str, Tuple[np.dtype, int]] = {
    "32FC1": (np.dtype(np.float32), 1),
    "64FC1": (np.dtype(np.float64), 1),
    "16UC1": (np.dtype(np.uint16), 1),
    "mono16": (np.dtype(np.uint16), 1),
    "8UC1": (np.dtype(np.uint8), 1),
    "mono8": (np.dtype(np.uint8), 1),
    "bgr8": (np.dtype(np.uint8), 3),
    "rgb8": (np.dtype(np.uint8), 3),
    "8UC3": (np.dtype(np.uint8), 3),
}

_LITTLE = sys.byteorder == "little"


class MalformedImage(ValueError):
    """An Image message that cannot be read; ``reason`` is a short key for counting
    ('encoding', 'wrong_size', 'empty'), the message says what is wrong."""

    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason = reason


def image_msg(array: np.ndarray, encoding: str, header: Optional[Header] = None) -> Image:
    """An Image of ``array`` (H, W) or (H, W, C) in ``encoding`` (see :data:`ENCODINGS`).

    The array is converted to the encoding's dtype (little-endian, C order) and copied once.
    """
    dtype, ch = ENCODINGS[encoding]
    a = np.ascontiguousarray(array, dtype=dtype.newbyteorder("<"))
    if a.ndim != (2 if ch == 1 else 3) or (ch > 1 and a.shape[2] != ch):
        raise ValueError(f"image_msg: shape {a.shape} does not fit encoding {encoding}")
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(a.shape[0]), int(a.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(a.shape[1] * ch * dtype.itemsize)
    msg.data = a.tobytes()
    return msg


def image_array(msg: Image, encodings: Optional[Sequence[str]] = None) -> np.ndarray:
    """The pixels of ``msg`` as a read-only numpy view (H, W) or (H, W, C).

    ``encodings``: the accepted encodings (default: any of :data:`ENCODINGS`). Rows padded
    beyond ``width`` (``step`` larger than a row) are sliced off. Raises
    :class:`MalformedImage` for an unknown or unexpected encoding, a zero size, or data whose
    length does not match ``height * step``.
    """
    enc = msg.encoding
    if enc not in ENCODINGS or (encodings is not None and enc not in encodings):
        want = ", ".join(encodings) if encodings else ", ".join(ENCODINGS)
        raise MalformedImage("encoding", f"encoding {enc!r}; expected one of {want}")
    dtype, ch = ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h == 0 or w == 0:
        raise MalformedImage("empty", f"image of size {w}x{h}")
    row = w * ch * dtype.itemsize
    if step < row or step % dtype.itemsize:
        raise MalformedImage("wrong_size", f"step {step} < width {w} x {ch * dtype.itemsize} B")
    data = msg.data
    if len(data) != h * step:
        raise MalformedImage("wrong_size", f"{len(data)} bytes of data for {h} rows of {step} B")
    dt = dtype.newbyteorder(">" if msg.is_bigendian else "<")
    a = np.frombuffer(data, dtype=dt).reshape(h, step // dtype.itemsize)
    a = a[:, : w * ch]
    if ch > 1:
        a = a.reshape(h, w, ch)
    if dt.byteorder not in ("=", "|") and (dt.byteorder == ">") == _LITTLE:
        a = a.astype(dtype)           # foreign byte order: one swap to native
    return a


def depth_images(depth_m: np.ndarray, header: Header) -> Tuple[Image, Image]:
    """REP 118 pair of depth images with the same header: ``32FC1`` metres (NaN invalid)
    and ``16UC1`` millimetres (0 invalid), from depth (H, W) float32 [m]."""
    return (image_msg(depth_m, "32FC1", header),
            image_msg(depth_m_to_mm_u16(depth_m), "16UC1", header))


# -- PointCloud2 -----------------------------------------------------------------------------

POINT_FIELDS_XYZI = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                     for i, n in enumerate(("x", "y", "z", "intensity"))]

_PF_DTYPES = {PointField.INT8: "i1", PointField.UINT8: "u1", PointField.INT16: "i2",
              PointField.UINT16: "u2", PointField.INT32: "i4", PointField.UINT32: "u4",
              PointField.FLOAT32: "f4", PointField.FLOAT64: "f8"}


def cloud_msg(points: np.ndarray, intensity: Optional[np.ndarray], header: Header,
              extra: Optional[Dict[str, np.ndarray]] = None) -> PointCloud2:
    """A PointCloud2 of float32 fields x, y, z, intensity (and ``extra`` named fields).

    ``points`` (H, W, 3) gives an organized cloud (height H, width W); (N, 3) an unorganized
    one (height 1). ``intensity`` (H, W) / (N,) or None (then 0). ``extra``: more per-point
    float32 fields in order (e.g. normal_x, normal_y, normal_z). NaN coordinates mark
    missing points; ``is_dense`` is False whenever any coordinate is not finite.
    """
    pts = np.asarray(points, dtype=np.float32)
    organized = pts.ndim == 3
    shape = pts.shape[:-1]
    names = ["x", "y", "z", "intensity"] + list(extra or {})
    buf = np.empty(shape + (len(names),), dtype="<f4")
    buf[..., :3] = pts
    buf[..., 3] = 0.0 if intensity is None else np.asarray(intensity, np.float32).reshape(shape)
    for i, name in enumerate(extra or {}, start=4):
        buf[..., i] = np.asarray(extra[name], np.float32).reshape(shape)
    msg = PointCloud2()
    msg.header = header
    msg.height, msg.width = (int(shape[0]), int(shape[1])) if organized else (1, int(shape[0]))
    msg.fields = (POINT_FIELDS_XYZI if not extra else
                  [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                   for i, n in enumerate(names)])
    msg.is_bigendian = False
    msg.point_step = 4 * len(names)
    msg.row_step = msg.point_step * msg.width
    msg.is_dense = bool(np.all(np.isfinite(pts)))
    msg.data = buf.tobytes()
    return msg


class PayloadCloud(PointCloud2):
    """A PointCloud2 whose ``data`` is a memoryview of the numpy buffer it was built in.

    genpy serializes ``uint8[]`` by packing it into a new bytes object, and the node would
    first have copied the buffer into bytes for it; for a 4.9 MB VGA cloud those two copies
    cost about a millisecond per frame. :meth:`serialize` writes the same bytes on the wire
    (tested against the plain message) from the buffer itself. ``len``, ``bytes()``,
    ``np.frombuffer`` and ``==`` work on ``data`` as on bytes."""

    __slots__ = ()

    def serialize(self, buff):
        data = self.data
        self.data = b""
        try:
            head = io.BytesIO()
            PointCloud2.serialize(self, head)
        finally:
            self.data = data
        h = head.getvalue()            # ... row_step, uint32 length 0, is_dense (1 byte)
        buff.write(h[:-5])
        buff.write(struct.pack("<I", len(data)))
        buff.write(data)
        buff.write(h[-1:])


def depth_cloud_msg(depth_m: np.ndarray, x_over_z: np.ndarray, y_over_z: np.ndarray,
                    intensity: Optional[np.ndarray], header: Header) -> PointCloud2:
    """Organized x, y, z, intensity cloud straight from depth (H, W) float32 [m] along the
    optical axis and the normalised image coordinates ``x/z``, ``y/z`` (H, W) float32 of each
    pixel: one pass into the message buffer (no (H, W, 3) temporary), and the buffer itself
    is the payload (:class:`PayloadCloud`). NaN depth gives NaN points. Same layout as
    :func:`cloud_msg`."""
    from .. import kernels
    d = np.ascontiguousarray(depth_m, dtype=np.float32)
    H, W = d.shape
    buf = np.empty((H, W, 4), dtype="<f4")
    if kernels.ENABLED:
        inten = (np.empty((0, 0), np.float32) if intensity is None
                 else np.ascontiguousarray(intensity, dtype=np.float32))
        dense = kernels.interleave_cloud(d, np.ascontiguousarray(x_over_z, np.float32),
                                         np.ascontiguousarray(y_over_z, np.float32), inten, buf)
    else:
        np.multiply(d, x_over_z, out=buf[..., 0])
        np.multiply(d, y_over_z, out=buf[..., 1])
        buf[..., 2] = d
        buf[..., 3] = 0.0 if intensity is None else intensity
        dense = np.isfinite(d).all()
    msg = PayloadCloud()
    msg.header = header
    msg.height, msg.width = H, W
    msg.fields = POINT_FIELDS_XYZI
    msg.is_bigendian = False
    msg.point_step = 16
    msg.row_step = 16 * W
    msg.is_dense = bool(dense)
    msg.data = memoryview(buf).cast("B")
    return msg


def cloud_array(msg: PointCloud2, fields: Sequence[str] = ("x", "y", "z")) -> np.ndarray:
    """The named fields of every point as (height*width, len(fields)) float32 (a copy).

    Works for any field layout and padding (a structured dtype over ``point_step``); raises
    ValueError naming a missing field or a data length that does not match the header.
    """
    by_name = {f.name: f for f in msg.fields}
    missing = [n for n in fields if n not in by_name]
    if missing:
        raise ValueError(f"PointCloud2 has no field(s) {', '.join(missing)}; "
                         f"fields: {', '.join(by_name)}")
    n = int(msg.width) * int(msg.height)
    if len(msg.data) != int(msg.row_step) * int(msg.height) \
            or msg.row_step < msg.point_step * msg.width:
        raise ValueError(f"PointCloud2: {len(msg.data)} bytes for {msg.height} rows of "
                         f"{msg.row_step} B")
    order = ">" if msg.is_bigendian else "<"
    dt = np.dtype({"names": list(fields),
                   "formats": [order + _PF_DTYPES[by_name[f].datatype] for f in fields],
                   "offsets": [by_name[f].offset for f in fields],
                   "itemsize": int(msg.point_step)})
    rows = np.frombuffer(msg.data, dtype=np.uint8).reshape(int(msg.height), int(msg.row_step))
    rows = rows[:, : int(msg.point_step) * int(msg.width)]
    rec = np.ascontiguousarray(rows).view(dt).reshape(n)
    out = np.empty((n, len(fields)), dtype=np.float32)
    for i, f in enumerate(fields):
        out[:, i] = rec[f]
    return out


# -- CameraInfo ------------------------------------------------------------------------------

def camera_info_from_yaml(source: Union[str, Path, dict], width: Optional[int] = None,
                          height: Optional[int] = None) -> CameraInfo:
    """A CameraInfo from camera_info_manager YAML, optionally for another image size (K and
    P scaled by the pixel-centre rule: :mod:`politof_node.camera_info`, which also serves the
    capture command and the calibration)."""
    from ..camera_info import load_camera_info
    intr = load_camera_info(source, width, height)
    msg = CameraInfo()
    msg.width, msg.height = intr.width, intr.height
    msg.distortion_model = intr.distortion_model
    msg.D = [float(v) for v in intr.dist]
    msg.K = [float(v) for v in intr.K.ravel()]
    msg.R = [float(v) for v in intr.R.ravel()]
    msg.P = [float(v) for v in intr.P.ravel()]
    return msg


def camera_K(info: CameraInfo) -> np.ndarray:
    """Intrinsics (3, 3) float64 of a CameraInfo."""
    return np.asarray(info.K, dtype=np.float64).reshape(3, 3)


def camera_dist(info: CameraInfo) -> Optional[np.ndarray]:
    """OpenCV distortion coefficients of a CameraInfo, or None when all zero / absent."""
    d = np.asarray(info.D, dtype=np.float64)
    return d if d.size and np.any(d != 0) else None


# -- frames ----------------------------------------------------------------------------------

#: quaternion (x, y, z, w) rotating ``<camera>_link`` (x forward, y left, z up; REP 103) into
#: ``<camera>_optical_frame`` (x right, y down, z forward): roll -90 deg, then yaw -90 deg
OPTICAL_FROM_LINK_QUATERNION = (-0.5, 0.5, -0.5, 0.5)


def quaternion_matrix(q) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
