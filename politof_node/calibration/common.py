"""What every calibration procedure shares: errors, results, frames from captures, the flat
target's geometry, and the comment-preserving update of the calibration YAML.

A procedure is a pure function from captures (and the calibration they were taken with) to a
:class:`Result`: the calibration keys it measured, and what it measured with uncertainties.
Nothing is written until a procedure has succeeded; :func:`update_calibration_file` then
changes only that procedure's keys and keeps every other line (and comment) of the file.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np
import yaml

from ..capture import Capture
from ..config import (DEFAULT_CALIBRATION, Calibration, ConfigError, Settings, from_dict,
                      load_calibration, replace_file)
from ..phasor import phasor_parts, polarizer_pair
from ..sensor_constants import resolve


class CalibrationError(ValueError):
    """The captures cannot determine the constant; the message says why and what would."""

    def __init__(self, procedure: str, message: str):
        super().__init__(f"{procedure}: {message}")
        self.procedure = procedure


@dataclass
class Measured:
    """One measured quantity: ``value`` [``unit``], standard uncertainty ``sigma`` (None when
    none can be stated), and a short ``note`` (how many pixels, residuals)."""

    name: str
    value: object
    unit: str = ""
    sigma: Optional[float] = None
    note: str = ""

    def line(self) -> str:
        v = self.value
        if isinstance(v, float):
            text = f"{v:.6g}"
        elif isinstance(v, (list, tuple)):
            text = "[" + ", ".join(f"{x:.6g}" if isinstance(x, float) else str(x) for x in v) + "]"
        else:
            text = str(v)
        if self.sigma is not None:
            text += f" +- {self.sigma:.2g}"
        if self.unit:
            text += f" {self.unit}"
        if self.note:
            text += f"  ({self.note})"
        return f"  {self.name:24s} {text}"


@dataclass
class Result:
    """Outcome of one procedure: ``updates`` (calibration key -> value, what gets written),
    ``measured`` (what is printed), ``warnings``, ``doubts`` (why the procedure itself does
    not trust the fit: the commands then write nothing unless forced) and ``details`` for
    tests and tools."""

    procedure: str
    updates: Dict[str, object]
    measured: List[Measured] = field(default_factory=list)
    warnings: List[str] = field(default_factory=list)
    details: Dict[str, object] = field(default_factory=dict)
    doubts: List[str] = field(default_factory=list)

    def report(self, warnings: bool = True) -> str:
        """The measured values, and the warnings and doubts unless ``warnings`` is False."""
        lines = [f"{self.procedure}:"] + [m.line() for m in self.measured]
        if warnings:
            lines += self.warning_lines()
        return "\n".join(lines)

    def warning_lines(self) -> List[str]:
        return ([f"  warning: {w}" for w in self.warnings]
                + [f"  doubtful: {d}" for d in self.doubts])

    def apply(self, calib: Calibration) -> Calibration:
        """``calib`` with this result's keys replaced (validated)."""
        d = {f: getattr(calib, f) for f in calib.__dataclass_fields__}
        d.update(self.updates)
        for k in ("fog_start", "fog_end"):
            v = d.get(k)
            if v is not None and not isinstance(v, dict):
                d[k] = {"kind": v.kind, "value_m": v.value_m}
        try:
            return from_dict(Calibration, d)
        except ConfigError as e:
            raise CalibrationError(self.procedure, f"the measured values are not a valid "
                                                   f"calibration: {e}") from None


# ------------------------------------------------------------------------------------------
# frames from captures
# ------------------------------------------------------------------------------------------
def single_frequency(cap: Capture, fmod_hz: Optional[float] = None) -> Capture:
    """The capture at one frequency: ``fmod_hz`` (nearest), else the one nearest 80 MHz."""
    if not cap.multi_frequency:
        return cap
    f = cap.frequencies_hz
    target = 80e6 if fmod_hz is None else fmod_hz
    return cap.at_frequency(float(f[np.argmin(np.abs(f - target))]))


def saturation_for(cap: Capture, calib: Calibration) -> float:
    """The saturation level [DN] of a capture's taps: the calibration's, else its metadata's,
    else the default (:mod:`politof_node.sensor_constants`)."""
    return resolve(cap.meta, calib, Settings()).saturation_dn


def summed_phasor(cap: Capture, calib: Calibration):
    """The phasors of every polarizer frame of a capture summed (no fog: one return, the same
    phase behind every polarizer state, so summing adds signal).

    Returns ``(z (H, W) complex128 [DN], s (H, W) float64 [DN, ambient removed],
    saturated (H, W) bool)``.
    """
    re, im, s = phasor_parts(cap.taps, cap.ambient, calib)
    z = (re.astype(np.float64) + 1j * im.astype(np.float64)).sum(axis=0)
    sat = np.any(cap.taps >= saturation_for(cap, calib), axis=(0, 1))
    return z, s.astype(np.float64).sum(axis=0), sat


def pair_frames(cap: Capture, calib: Calibration):
    """Parallel and cross frames of a capture (measured or fitted, METHOD.md section 7)."""
    c = single_frequency(cap)
    return polarizer_pair(c, dataclasses.replace(calib, saturation_dn=saturation_for(c, calib)))


def target_distances(procedure: str, caps: Sequence[Capture], distances=None) -> np.ndarray:
    """Board distances [m] along the optical axis, one per capture: ``distances`` if given,
    else each capture's ``meta['target_distance_m']``."""
    if distances is not None:
        d = np.asarray([float(x) for x in distances])
        if d.size != len(caps):
            raise CalibrationError(procedure, f"{d.size} distances for {len(caps)} captures; "
                                              "give one distance per capture")
    else:
        missing = [i for i, c in enumerate(caps) if "target_distance_m" not in c.meta]
        if missing:
            raise CalibrationError(procedure, "the board distances are not known: give "
                                              "--distances (one per capture, metres along the "
                                              "optical axis)")
        d = np.asarray([float(c.meta["target_distance_m"]) for c in caps])
    if not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise CalibrationError(procedure, f"distances must be positive metres, got {d.tolist()}")
    return d


def distinct(values, tol: float) -> int:
    """Number of distinct values (clusters closer than ``tol`` count once)."""
    v = np.sort(np.asarray(values, dtype=np.float64))
    if v.size == 0:
        return 0
    return 1 + int(np.count_nonzero(np.diff(v) > tol))


def same_shape(procedure: str, caps: Sequence[Capture]):
    shapes = {c.shape for c in caps}
    if len(shapes) != 1:
        raise CalibrationError(procedure, f"captures of different image sizes {sorted(shapes)}")
    return shapes.pop()


# ------------------------------------------------------------------------------------------
# flat target geometry
# ------------------------------------------------------------------------------------------
def plane_range_m(rays, distance_m: float, tilt=(0.0, 0.0)):
    """Range [m] along unit ``rays`` (..., 3) to the plane ``z = d + tx*x + ty*y``."""
    tx, ty = tilt
    den = rays[..., 2] - tx * rays[..., 0] - ty * rays[..., 1]
    return distance_m / den


def path_to_range_m(r, rays, b):
    """Round-trip path [m] source -> point r*v -> camera: ``r + |r*v - b|``."""
    p = np.asarray(r)[..., None] * rays - np.asarray(b, dtype=np.float64)
    return np.asarray(r) + np.linalg.norm(p, axis=-1)


def wrap_pi(x):
    """Angles [rad] wrapped to (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(x)))


def robust_sigma(x) -> float:
    """Standard deviation estimated from the median absolute deviation."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return float("nan")
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def median_se(x) -> float:
    """Standard error of the median of ``x`` (normal data: 1.2533 sigma / sqrt(n))."""
    x = np.asarray(x, dtype=np.float64)
    return 1.2533 * robust_sigma(x) / math.sqrt(max(x.size, 1))


# ------------------------------------------------------------------------------------------
# the calibration file
# ------------------------------------------------------------------------------------------
def load_base(out_path, config_path=None) -> Calibration:
    """The calibration the captures are read with: the output file if it exists (so that
    procedures run in turn build on each other), else ``config_path`` (default: the
    package's config/calibration.yaml)."""
    p = Path(out_path) if out_path is not None else None
    if p is not None and p.exists():
        return load_calibration(p)
    return load_calibration(config_path)


def _yaml_value(v) -> str:
    if isinstance(v, float):
        return repr(float(v))
    return yaml.safe_dump(v, default_flow_style=True, width=1 << 30).strip().removesuffix("...").strip()


def _plain(v):
    """Numpy scalars and arrays as plain Python values (what yaml.safe_dump takes)."""
    if hasattr(v, "kind") and hasattr(v, "value_m"):
        return {"kind": v.kind, "value_m": float(v.value_m)}
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


_TOP_KEY = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:(.*)$")


def _split_comment(rest: str):
    """('value text', '# comment' or '') of the text after 'key:' on a line."""
    i = rest.find(" #")
    if rest.lstrip().startswith("#"):
        return "", rest.strip()
    if i < 0:
        return rest, ""
    return rest[:i], rest[i:].strip()


def render_updates(text: str, updates: Dict[str, object]) -> str:
    """``text`` of a calibration YAML with the top-level ``updates`` replaced in place.

    Every other line is kept as it is, and so is the comment after each replaced key (at its
    column where it still fits); mappings are written as an indented block, everything else
    in flow style on the key's line. Keys not in the file are appended.
    """
    lines = text.splitlines()
    out: List[str] = []
    done = set()
    i = 0
    while i < len(lines):
        line = lines[i]
        m = _TOP_KEY.match(line)
        if m is None or m.group(1) not in updates:
            out.append(line)
            i += 1
            continue
        key = m.group(1)
        _, comment = _split_comment(m.group(2))
        # the key's block: its line and the indented lines under it
        j = i + 1
        while j < len(lines) and (lines[j].startswith((" ", "\t")) or lines[j].strip() == ""):
            if lines[j].strip() == "" and (j + 1 >= len(lines) or not lines[j + 1].startswith((" ", "\t"))):
                break
            j += 1
        value = _plain(updates[key])
        col = line.find(comment) if comment else -1
        if isinstance(value, dict):
            head = f"{key}:"
            out.append(_with_comment(head, comment, col))
            for k, v in value.items():
                out.append(f"  {k}: {_yaml_value(v)}")
        else:
            out.append(_with_comment(f"{key}: {_yaml_value(value)}", comment, col))
        done.add(key)
        i = j
    for key, v in updates.items():
        if key in done:
            continue
        value = _plain(v)
        if isinstance(value, dict):
            out.append(f"{key}:")
            out.extend(f"  {k}: {_yaml_value(x)}" for k, x in value.items())
        else:
            out.append(f"{key}: {_yaml_value(value)}")
    return "\n".join(out) + "\n"


def _with_comment(text: str, comment: str, col: int) -> str:
    if not comment:
        return text
    pad = col - len(text) if col > len(text) else 2
    return text + " " * max(pad, 2) + comment


def update_calibration_file(out_path, updates: Dict[str, object], config_path=None,
                            procedure: str = "calibrate") -> Calibration:
    """Write ``updates`` into the calibration YAML at ``out_path`` and return what it now
    holds. An existing file is edited in place (other keys and comments kept); a new one
    starts as a copy of ``config_path`` (default config/calibration.yaml). The new text is
    validated with :func:`load_calibration` before it replaces the file atomically (the previous
    file kept as ``<name>.bak``, :func:`politof_node.config.replace_file`), so an invalid
    result writes nothing."""
    out = Path(out_path)
    src = out if out.exists() else Path(config_path or DEFAULT_CALIBRATION)
    try:
        text = src.read_text()
    except FileNotFoundError:
        text = ""
    new_text = render_updates(text, updates)
    try:
        data = yaml.safe_load(new_text) or {}
        calib = from_dict(Calibration, data)
    except (yaml.YAMLError, ConfigError) as e:
        raise CalibrationError(procedure, f"the updated calibration would not load: {e}") from None
    replace_file(out, new_text)
    return calib
