"""The capture file format: one ``.npz`` per capture, written by the simulator, the capture
command and other tools, read by ``politof process``/``evaluate`` and the calibration.

Keys (docs/CAPTURE_FORMAT.md has the full description):

==================  ===========================================  ===========================
key                 shape / dtype                                meaning
==================  ===========================================  ===========================
``taps``            (A, 4, H, W) or (F, A, 4, H, W) float32      raw taps [DN], ambient kept
``ambient``         (A, H, W) or (F, A, H, W) float32            illumination-off frame [DN]
``angles_deg``      (A,) float64                                  detector polarizer angle
                                                                 relative to the source's
                                                                 (0 parallel, 90 cross)
``fmod_hz``         () or (F,) float64                           modulation frequency
``K``               (3, 3) float64                               camera intrinsics
``dist``            (N,) float64, optional                       OpenCV distortion coeffs
``light_offset_m``  (3,) float64                                 source position, optical
                                                                 frame [m]
``depth_gt``        (H, W) float32, optional                     depth along the optical
                                                                 axis [m], NaN unknown
``meta_json``       () str, optional                             free-form metadata (scene,
                                                                 fog density, sensor
                                                                 settings, stamps)
==================  ===========================================  ===========================

Tap ``k`` is the correlation sample at reference shift ``k*pi/2`` (METHOD.md section 1), after
the tap order/sign and phase offset of the calibration file are applied.
"""
from __future__ import annotations

import json
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

#: angles within this many degrees of 0 (mod 180) count as parallel, of 90 as cross
ANGLE_TOLERANCE_DEG = 1.0

REQUIRED_KEYS = ("taps", "ambient", "angles_deg", "fmod_hz", "K", "light_offset_m")


class CaptureError(ValueError):
    """A capture is malformed; the message names the key and what is wrong with it."""


@dataclass
class Capture:
    """One capture: taps at one or more polarizer angles (and optionally frequencies).

    ``taps``: (A, 4, H, W) float32 [DN], or (F, A, 4, H, W) with ``fmod_hz`` of shape (F,).
    ``ambient``: (A, H, W) or (F, A, H, W) float32 [DN].
    """

    taps: np.ndarray
    ambient: np.ndarray
    angles_deg: np.ndarray
    fmod_hz: Any
    K: np.ndarray
    light_offset_m: np.ndarray
    dist: Optional[np.ndarray] = None
    depth_gt: Optional[np.ndarray] = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        validate(self)

    # -- shape helpers -------------------------------------------------------------------
    @property
    def multi_frequency(self) -> bool:
        return np.ndim(self.fmod_hz) == 1

    @property
    def frequencies_hz(self) -> np.ndarray:
        """(F,) modulation frequencies; F = 1 for a single-frequency capture."""
        return np.atleast_1d(np.asarray(self.fmod_hz, dtype=np.float64))

    @property
    def shape(self) -> tuple:
        """(H, W) of the images."""
        return tuple(self.taps.shape[-2:])

    def at_frequency(self, fmod_hz: Optional[float] = None) -> "Capture":
        """The single-frequency capture at ``fmod_hz`` (nearest; default: the first)."""
        if not self.multi_frequency:
            return self
        f = self.frequencies_hz
        i = 0 if fmod_hz is None else int(np.argmin(np.abs(f - fmod_hz)))
        return Capture(taps=self.taps[i], ambient=self.ambient[i], angles_deg=self.angles_deg,
                       fmod_hz=float(f[i]), K=self.K, light_offset_m=self.light_offset_m,
                       dist=self.dist, depth_gt=self.depth_gt, meta=dict(self.meta))

    def angle_index(self, target_deg: float, tol_deg: float = ANGLE_TOLERANCE_DEG) -> Optional[int]:
        """Index of the angle equivalent to ``target_deg`` (mod 180), or None."""
        d = np.abs(((np.asarray(self.angles_deg) - target_deg) + 90.0) % 180.0 - 90.0)
        i = int(np.argmin(d))
        return i if d[i] <= tol_deg else None


def _fail(msg: str):
    raise CaptureError(msg)


def validate(cap: Capture) -> None:
    """Check shapes, dtypes and values; raise :class:`CaptureError` naming the problem."""
    taps = cap.taps
    if not isinstance(taps, np.ndarray):
        _fail("taps: must be a numpy array")
    if taps.dtype != np.float32:
        _fail(f"taps: dtype must be float32, got {taps.dtype}")
    fm = np.asarray(cap.fmod_hz, dtype=np.float64)
    if fm.ndim == 0:
        if taps.ndim != 4:
            _fail(f"taps: expected shape (A, 4, H, W) for a scalar fmod_hz, got {taps.shape}")
        amb_shape = (taps.shape[0],) + taps.shape[2:]
    elif fm.ndim == 1:
        if taps.ndim != 5 or taps.shape[0] != fm.shape[0]:
            _fail(f"taps: expected shape (F={fm.shape[0]}, A, 4, H, W) for fmod_hz of shape "
                  f"{fm.shape}, got {taps.shape}")
        amb_shape = taps.shape[:2] + taps.shape[3:]
    else:
        _fail(f"fmod_hz: must be a scalar or 1-D array, got shape {fm.shape}")
    if not np.all(np.isfinite(fm)) or np.any(fm <= 0):
        _fail(f"fmod_hz: must be positive and finite, got {fm}")
    if taps.shape[-3] != 4:
        _fail(f"taps: the tap axis must have 4 entries, got shape {taps.shape}")
    if taps.shape[-1] < 2 or taps.shape[-2] < 2:
        _fail(f"taps: image too small, shape {taps.shape}")
    if not np.all(np.isfinite(taps)):
        n = int(np.size(taps) - np.count_nonzero(np.isfinite(taps)))
        _fail(f"taps: {n} values are NaN or infinite")
    amb = cap.ambient
    if not isinstance(amb, np.ndarray) or tuple(amb.shape) != tuple(amb_shape):
        _fail(f"ambient: expected shape {tuple(amb_shape)}, got "
              f"{getattr(amb, 'shape', type(amb).__name__)}")
    if not np.issubdtype(amb.dtype, np.floating):
        _fail(f"ambient: dtype must be floating, got {amb.dtype}")
    if not np.all(np.isfinite(amb)):
        _fail("ambient: contains NaN or infinite values")
    ang = np.asarray(cap.angles_deg, dtype=np.float64)
    n_angles = taps.shape[-4]
    if ang.shape != (n_angles,):
        _fail(f"angles_deg: expected shape ({n_angles},), got {ang.shape}")
    if not np.all(np.isfinite(ang)):
        _fail("angles_deg: contains NaN or infinite values")
    K = np.asarray(cap.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 \
            or abs(K[2, 2] - 1.0) > 1e-9 or np.any(K[2, :2] != 0):
        _fail(f"K: must be a 3x3 pinhole intrinsic matrix with fx, fy > 0, got {K.tolist()}")
    b = np.asarray(cap.light_offset_m, dtype=np.float64)
    if b.shape != (3,) or not np.all(np.isfinite(b)):
        _fail(f"light_offset_m: expected 3 finite values [m], got {b}")
    if cap.dist is not None:
        d = np.asarray(cap.dist, dtype=np.float64).ravel()
        if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
            _fail(f"dist: expected 4, 5, 8, 12 or 14 finite OpenCV coefficients, got {d.size}")
    if cap.depth_gt is not None:
        g = np.asarray(cap.depth_gt)
        if g.shape != taps.shape[-2:]:
            _fail(f"depth_gt: expected shape {taps.shape[-2:]}, got {g.shape}")
    if not has_pair_equivalent(ang) and not (n_angles == 1 and angle_kind(ang[0]) == "cross"):
        _fail(f"angles_deg: {ang.tolist()} has no parallel and cross equivalent: give 0 and 90 "
              f"degrees, three or more distinct angles (mod 180) for the least-squares fit, "
              f"or a single cross (90) frame")


def angle_kind(angle_deg: float, tol_deg: float = ANGLE_TOLERANCE_DEG) -> Optional[str]:
    """'parallel', 'cross' or None for an angle in degrees (mod 180)."""
    a = float(angle_deg) % 180.0
    if min(a, 180.0 - a) <= tol_deg:
        return "parallel"
    if abs(a - 90.0) <= tol_deg:
        return "cross"
    return None


def distinct_angles_mod180(angles_deg, tol_deg: float = ANGLE_TOLERANCE_DEG) -> int:
    a = np.sort(np.asarray(angles_deg, dtype=np.float64) % 180.0)
    if a.size == 0:
        return 0
    n = 1
    for x, y in zip(a[:-1], a[1:]):
        if y - x > tol_deg:
            n += 1
    if n > 1 and (a[0] + 180.0 - a[-1]) <= tol_deg:
        n -= 1
    return n


def has_pair_equivalent(angles_deg) -> bool:
    """True when parallel and cross frames exist or can be fitted (METHOD.md section 7)."""
    kinds = {angle_kind(a) for a in np.atleast_1d(angles_deg)}
    return {"parallel", "cross"} <= kinds or distinct_angles_mod180(angles_deg) >= 3


def save_capture(path, cap: Capture) -> Path:
    """Write ``cap`` to ``path`` (``.npz``, compressed). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = dict(taps=cap.taps.astype(np.float32, copy=False),
                  ambient=np.asarray(cap.ambient, dtype=np.float32),
                  angles_deg=np.asarray(cap.angles_deg, dtype=np.float64),
                  fmod_hz=np.asarray(cap.fmod_hz, dtype=np.float64),
                  K=np.asarray(cap.K, dtype=np.float64),
                  light_offset_m=np.asarray(cap.light_offset_m, dtype=np.float64),
                  meta_json=np.asarray(json.dumps(cap.meta, default=_json_default)))
    if cap.dist is not None:
        arrays["dist"] = np.asarray(cap.dist, dtype=np.float64).ravel()
    if cap.depth_gt is not None:
        arrays["depth_gt"] = np.asarray(cap.depth_gt, dtype=np.float32)
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return path


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


#: largest array member a capture may declare [bytes]: the largest legitimate capture is 4
#: frequencies x 12 polarizer angles x 4 taps x 480 x 640 float32 taps (225 MiB); 256 MiB
#: leaves a margin. Override per call (``max_member_bytes``) or with the environment variable
#: ``POLITOF_MAX_CAPTURE_MB`` (MiB; it sets this limit and twice it for the whole file).
MAX_MEMBER_BYTES = 256 * 2 ** 20
#: largest sum of all members read [bytes] (taps, ambient, depth_gt and the small ones)
MAX_CAPTURE_BYTES = 2 * MAX_MEMBER_BYTES
#: ``.npy`` header slack beyond the data [bytes] a member's uncompressed size may have
_HEADER_SLACK = 1 << 16

#: dtype kinds a member may have: booleans, integers, floats; ``meta_json`` also unicode
_NUMERIC_KINDS = "biuf"


@dataclass(frozen=True)
class MemberHeader:
    """What a member's ``.npy`` header declares, read before its data: ``shape``, ``dtype``,
    ``nbytes`` (shape x itemsize [bytes]) and the member's uncompressed size [bytes]."""

    shape: tuple
    dtype: np.dtype
    nbytes: int
    file_size: int


def _limits(max_member_bytes, max_capture_bytes):
    """The size limits [bytes] in force: the arguments, else ``POLITOF_MAX_CAPTURE_MB``, else
    :data:`MAX_MEMBER_BYTES` / :data:`MAX_CAPTURE_BYTES`."""
    env = os.environ.get("POLITOF_MAX_CAPTURE_MB")
    member, total = MAX_MEMBER_BYTES, MAX_CAPTURE_BYTES
    if env:
        try:
            member = int(float(env) * 2 ** 20)
        except ValueError:
            raise CaptureError(f"POLITOF_MAX_CAPTURE_MB={env!r} is not a number [MiB]") from None
        total = 2 * member
    return (member if max_member_bytes is None else int(max_member_bytes),
            total if max_capture_bytes is None else int(max_capture_bytes))


def read_member_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> MemberHeader:
    """The ``.npy`` header of one zip member, reading only the header's bytes (nothing of the
    data is decompressed). Raises :class:`CaptureError` on a header numpy cannot parse."""
    name = info.filename[:-4]
    fmt = np.lib.format
    try:
        with zf.open(info) as fh:
            version = fmt.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = fmt.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, _, dtype = fmt.read_array_header_2_0(fh)
            else:
                raise ValueError(f".npy format version {version} is not supported")
    except Exception as e:  # bad magic, unparsable header, truncated or corrupt member
        raise CaptureError(f"{name}: not a readable .npy array ({e})") from None
    if any(int(n) < 0 for n in shape):
        raise CaptureError(f"{name}: negative dimension in shape {shape}")
    nbytes = int(dtype.itemsize) * math.prod(int(n) for n in shape)
    return MemberHeader(tuple(int(n) for n in shape), dtype, nbytes, int(info.file_size))


def _check_header(name: str, h: MemberHeader, max_member_bytes: int) -> None:
    """Refuse a member by its header alone: object or non-numeric dtypes, a declared or
    uncompressed size beyond ``max_member_bytes``."""
    if h.dtype.hasobject:
        _fail(f"{name}: object (pickled) dtype {h.dtype} is not allowed in a capture")
    kinds = _NUMERIC_KINDS + ("U" if name == "meta_json" else "")
    if h.dtype.kind not in kinds or h.dtype.fields is not None:
        _fail(f"{name}: dtype {h.dtype} is not allowed in a capture (bool, integer or float "
              f"arrays{', or a string' if name == 'meta_json' else ''})")
    if h.nbytes > max_member_bytes or h.file_size > max_member_bytes + _HEADER_SLACK:
        size = max(h.nbytes, h.file_size)
        _fail(f"{name}: declares {size / 2 ** 20:.6g} MiB (shape {h.shape}, {h.dtype}), beyond "
              f"the {max_member_bytes / 2 ** 20:.0f} MiB limit of a capture member "
              f"(POLITOF_MAX_CAPTURE_MB raises it)")
    if h.file_size > h.nbytes + _HEADER_SLACK:
        _fail(f"{name}: {h.file_size} bytes uncompressed for {h.nbytes} bytes of data "
              f"declared: not a .npy member written by numpy")


def _check_shapes(heads: dict) -> None:
    """The members' declared shapes agree with each other (before any is read)."""
    taps = heads["taps"].shape
    if len(taps) not in (4, 5):
        _fail(f"taps: expected shape (A, 4, H, W) or (F, A, 4, H, W), got {taps}")
    amb = taps[:-3] + taps[-2:]
    if heads["ambient"].shape != amb:
        _fail(f"ambient: expected shape {amb} for taps of shape {taps}, got "
              f"{heads['ambient'].shape}")
    if heads["angles_deg"].shape != (taps[-4],):
        _fail(f"angles_deg: expected shape ({taps[-4]},) for taps of shape {taps}, got "
              f"{heads['angles_deg'].shape}")
    fm = heads["fmod_hz"].shape
    if len(fm) > 1:
        _fail(f"fmod_hz: must be a scalar or 1-D array, got shape {fm}")
    if len(fm) == 1 and (len(taps) != 5 or taps[0] != fm[0]):
        _fail(f"taps: expected shape (F={fm[0]}, A, 4, H, W) for fmod_hz of shape {fm}, "
              f"got {taps}")
    if not fm and len(taps) != 4:
        _fail(f"taps: expected shape (A, 4, H, W) for a scalar fmod_hz, got {taps}")
    if "depth_gt" in heads and heads["depth_gt"].shape != taps[-2:]:
        _fail(f"depth_gt: expected shape {taps[-2:]}, got {heads['depth_gt'].shape}")


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    name = info.filename[:-4]
    try:
        with zf.open(info) as fh:
            return np.lib.format.read_array(fh, allow_pickle=False)
    except Exception as e:  # CRC errors, truncated data, zlib errors
        raise CaptureError(f"{name}: could not be read ({type(e).__name__}: {e})") from None


def _open_zip(path: Path) -> zipfile.ZipFile:
    """The capture's zip archive; a file that is not one is named as such."""
    if path.is_dir():
        raise CaptureError(f"{path}: is a directory, not a capture file (.npz)")
    if not path.exists():
        raise CaptureError(f"{path}: no such file")
    if not path.is_file():
        raise CaptureError(f"{path}: not a regular file, not a capture (.npz)")
    try:
        with open(path, "rb") as fh:
            head = fh.read(6)
    except OSError as e:
        raise CaptureError(f"{path}: cannot be read ({e.strerror})") from None
    if not zipfile.is_zipfile(path):
        what = ("a single .npy array" if head == b"\x93NUMPY" else
                "empty" if not head else "not a zip archive, or truncated")
        raise CaptureError(f"{path}: not a capture (.npz zip archive of arrays): {what}")
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise CaptureError(f"{path}: not a capture (.npz zip archive of arrays): {e}") from None


def _members(zf: zipfile.ZipFile) -> dict:
    """The capture's members (key -> ZipInfo) the loader reads."""
    infos = {i.filename[:-4]: i for i in zf.infolist() if i.filename.endswith(".npy")}
    missing = [k for k in REQUIRED_KEYS if k not in infos]
    if missing:
        _fail(f"missing key(s) {', '.join(missing)}")
    return {k: infos[k] for k in REQUIRED_KEYS + ("dist", "depth_gt", "meta_json") if k in infos}


def _checked_headers(zf: zipfile.ZipFile, infos: dict, max_member_bytes: int,
                     max_capture_bytes: int) -> dict:
    heads = {k: read_member_header(zf, info) for k, info in infos.items()}
    for k, h in heads.items():
        _check_header(k, h, max_member_bytes)
    total = sum(h.nbytes for h in heads.values())
    if total > max_capture_bytes:
        _fail(f"the members declare {total / 2 ** 20:.6g} MiB together, beyond the "
              f"{max_capture_bytes / 2 ** 20:.0f} MiB limit of a capture")
    _check_shapes(heads)
    return heads


def _read_capture(zf: zipfile.ZipFile, max_member_bytes: int, max_capture_bytes: int) -> Capture:
    infos = _members(zf)
    _checked_headers(zf, infos, max_member_bytes, max_capture_bytes)
    arr = {k: _read_member(zf, info) for k, info in infos.items()}
    meta = {}
    if "meta_json" in arr:
        try:
            meta = json.loads(str(arr["meta_json"]))
        except ValueError as e:
            _fail(f"meta_json is not valid JSON ({e})")
        if not isinstance(meta, dict):
            _fail(f"meta_json: expected a JSON object, got {type(meta).__name__}")
    fm = arr["fmod_hz"]
    return Capture(taps=arr["taps"], ambient=arr["ambient"], angles_deg=arr["angles_deg"],
                   fmod_hz=float(fm) if fm.ndim == 0 else fm, K=arr["K"],
                   light_offset_m=arr["light_offset_m"], dist=arr.get("dist"),
                   depth_gt=arr.get("depth_gt"), meta=meta)


def load_capture(path, max_member_bytes: Optional[int] = None,
                 max_capture_bytes: Optional[int] = None) -> Capture:
    """Read and validate a capture file; :class:`CaptureError` names what is wrong.

    Every member's ``.npy`` header is read first and the file refused, before any array is
    allocated or decompressed, when a member declares an object dtype, a size beyond
    ``max_member_bytes`` (default :data:`MAX_MEMBER_BYTES`), all together beyond
    ``max_capture_bytes`` (default :data:`MAX_CAPTURE_BYTES`), or shapes that disagree."""
    path = Path(path)
    limits = _limits(max_member_bytes, max_capture_bytes)
    with _open_zip(path) as zf:
        try:
            return _read_capture(zf, *limits)
        except CaptureError as e:
            raise CaptureError(f"{path}: {e}") from None


def inspect_capture(path, max_member_bytes: Optional[int] = None,
                    max_capture_bytes: Optional[int] = None) -> dict:
    """The checks :func:`load_capture` makes before reading any data (zip archive, required
    members, headers, sizes, dtypes, shapes), without reading it: key -> :class:`MemberHeader`.
    For commands that check every input before they write anything."""
    path = Path(path)
    limits = _limits(max_member_bytes, max_capture_bytes)
    with _open_zip(path) as zf:
        try:
            return _checked_headers(zf, _members(zf), *limits)
        except CaptureError as e:
            raise CaptureError(f"{path}: {e}") from None
