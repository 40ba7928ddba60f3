"""Camera intrinsics in camera_info_manager's YAML format, without ROS.

The same file serves the driver node (which publishes it as sensor_msgs/CameraInfo), the
capture command (which writes K and dist into capture files) and the calibration (which
writes it). A sensor running at another resolution than the calibrated one (binning) gets K
scaled by the pixel-centre rule ``c' = (c + 0.5)*s - 0.5``, ``f' = f*s``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np
import yaml

from .config import CONFIG_DIR

DEFAULT_CAMERA_INFO = CONFIG_DIR / "camera_info.yaml"


@dataclass
class Intrinsics:
    """``K`` (3, 3), ``dist`` (N,) OpenCV coefficients, ``R`` (3, 3), ``P`` (3, 4), size."""

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    P: np.ndarray
    distortion_model: str = "plumb_bob"
    camera_name: str = "politof"

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """The intrinsics of the same lens read out at ``width`` x ``height`` (binning)."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        K, P = self.K.copy(), self.P.copy()
        for M in (K, P):
            M[0, 0] *= sx
            M[0, 1] *= sx
            M[0, 2] = (M[0, 2] + 0.5) * sx - 0.5
            M[1, 1] *= sy
            M[1, 2] = (M[1, 2] + 0.5) * sy - 0.5
        P[0, 3] *= sx
        P[1, 3] *= sy
        return Intrinsics(int(width), int(height), K, self.dist.copy(), self.R.copy(), P,
                          self.distortion_model, self.camera_name)


def _matrix(d: dict, key: str, rows: int, cols: int) -> Optional[np.ndarray]:
    m = d.get(key)
    if m is None:
        return None
    vals = m["data"] if isinstance(m, dict) else m
    vals = np.asarray([float(v) for v in vals])
    if vals.size != rows * cols:
        raise ValueError(f"camera_info {key}: expected {rows * cols} values, got {vals.size}")
    return vals.reshape(rows, cols)


def load_camera_info(source: Union[str, Path, dict, None] = None, width: Optional[int] = None,
                     height: Optional[int] = None) -> Intrinsics:
    """Intrinsics from a camera_info YAML (path, ``file://`` URL, mapping; None: the package's
    config/camera_info.yaml), scaled to ``width`` x ``height`` when given."""
    if source is None or source == "":
        source = DEFAULT_CAMERA_INFO
    if isinstance(source, dict):
        d = source
    else:
        s = str(source)
        if s.startswith("file://"):
            s = s[len("file://"):]
        try:
            with open(s) as fh:
                d = yaml.safe_load(fh)
        except FileNotFoundError:
            raise ValueError(f"{s}: no such camera_info file") from None
        if not isinstance(d, dict):
            raise ValueError(f"{s}: not a camera_info YAML mapping")
    try:
        w0, h0 = int(d["image_width"]), int(d["image_height"])
    except (KeyError, TypeError, ValueError):
        raise ValueError("camera_info: image_width and image_height are required") from None
    K = _matrix(d, "camera_matrix", 3, 3)
    if K is None:
        raise ValueError("camera_info: camera_matrix is missing")
    dc = d.get("distortion_coefficients") or []
    D = np.asarray([float(v) for v in (dc["data"] if isinstance(dc, dict) else dc)])
    R = _matrix(d, "rectification_matrix", 3, 3)
    P = _matrix(d, "projection_matrix", 3, 4)
    if P is None:
        P = np.zeros((3, 4))
        P[:, :3] = K
    info = Intrinsics(w0, h0, K, D, np.eye(3) if R is None else R, P,
                      str(d.get("distortion_model") or "plumb_bob"),
                      str(d.get("camera_name") or "politof"))
    return info.scaled(int(width or w0), int(height or h0))


def camera_info_yaml(K, dist, width: int, height: int, camera_name: str = "politof") -> dict:
    """camera_info_manager YAML mapping for intrinsics ``K`` (3, 3) and OpenCV ``dist``."""
    K = np.asarray(K, float)
    D = [] if dist is None else [float(x) for x in np.ravel(dist)]
    if len(D) < 5:
        D = D + [0.0] * (5 - len(D))
    P = np.zeros((3, 4))
    P[:, :3] = K
    return {"image_width": int(width), "image_height": int(height), "camera_name": camera_name,
            "camera_matrix": {"rows": 3, "cols": 3, "data": K.ravel().tolist()},
            "distortion_model": "plumb_bob" if len(D) <= 5 else "rational_polynomial",
            "distortion_coefficients": {"rows": 1, "cols": len(D), "data": D},
            "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).ravel().tolist()},
            "projection_matrix": {"rows": 3, "cols": 4, "data": P.ravel().tolist()}}


def save_camera_info(path, K, dist, width: int, height: int, camera_name: str = "politof",
                     header: str = "") -> Path:
    """Write a camera_info YAML (atomically, the previous file kept:
    :func:`politof_node.config.replace_file`)."""
    from .config import replace_file
    text = yaml.safe_dump(camera_info_yaml(K, dist, width, height, camera_name),
                          sort_keys=False, default_flow_style=None)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    return replace_file(path, text)
