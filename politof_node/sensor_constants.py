"""The sensor's constants (saturation level, conversion gain, read noise) for one capture,
each from the most specific place that states it.

Precedence, per constant: a calibration file that states it (``saturation_dn``,
``gain_dn_per_e``, ``read_noise_dn`` in config/calibration.yaml, e.g. written by
``politof calibrate noise``), then the capture's metadata (what the sensor or simulator
recorded), then the defaults (the calibration's datasheet saturation 1690 DN, the noise model
of config/processing.yaml). :func:`resolve` says which source gave each value.

Metadata read (docs/CAPTURE_FORMAT.md, "Sensor constants"): a ``sensor_constants`` mapping
(``saturation_dn``, ``adc_bits``, ``black_level_dn``, ``full_well_e``,
``conversion_gain_dn_per_e``, ``read_noise_e`` or ``read_noise_dn``), else the simulator's
layout (``saturation_dn`` at the top, a ``sensor`` mapping with the same names). Without a
stated ``saturation_dn`` the level follows from the rest: the ADC's top code ``2^bits - 1``,
or the black level plus the full well converted to DN if that is lower.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

from .config import DEFAULT_SATURATION_DN, Calibration, Settings

#: the names of the constants, in the order they are reported
NAMES = ("saturation_dn", "gain_dn_per_e", "read_noise_dn")


@dataclass(frozen=True)
class SensorConstants:
    """``saturation_dn`` [DN] (a raw tap at or above it is saturated), ``gain_dn_per_e``
    [DN/e-], ``read_noise_dn`` [DN rms per tap]; ``source`` names where each came from
    ('calibration', 'metadata ...', 'default ...')."""

    saturation_dn: float
    gain_dn_per_e: float
    read_noise_dn: float
    source: Tuple[Tuple[str, str], ...]

    def source_of(self, name: str) -> str:
        return dict(self.source)[name]

    def line(self) -> str:
        """One line for logs and the command line."""
        return (f"sensor constants: saturation {self.saturation_dn:g} DN "
                f"({self.source_of('saturation_dn')}), gain {self.gain_dn_per_e:.5g} DN/e- "
                f"({self.source_of('gain_dn_per_e')}), read noise {self.read_noise_dn:.4g} DN "
                f"({self.source_of('read_noise_dn')})")


def _number(v) -> Optional[float]:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def metadata_block(meta: dict) -> dict:
    """The mapping of sensor constants in ``meta`` (``sensor_constants``, else a ``sensor``
    mapping; a multi-frequency capture's first ``per_frequency`` entry), with a top-level
    ``saturation_dn``."""
    if not isinstance(meta, dict):
        return {}
    per_f = meta.get("per_frequency")
    if "sensor_constants" not in meta and isinstance(per_f, list) and per_f \
            and isinstance(per_f[0], dict):
        meta = per_f[0]
    block = meta.get("sensor_constants")
    if not isinstance(block, dict):
        block = meta.get("sensor") if isinstance(meta.get("sensor"), dict) else {}
    out = dict(block)
    if "saturation_dn" not in out and "saturation_dn" in meta:
        out["saturation_dn"] = meta["saturation_dn"]
    return out


def from_metadata(meta) -> Dict[str, Tuple[float, str]]:
    """The constants ``meta`` states: name -> (value, how it was read)."""
    b = metadata_block(meta or {})
    out: Dict[str, Tuple[float, str]] = {}
    gain = _number(b.get("conversion_gain_dn_per_e"))
    if gain is not None and gain > 0:
        out["gain_dn_per_e"] = (gain, "metadata")
    rn = _number(b.get("read_noise_dn"))
    if rn is not None and rn >= 0:
        out["read_noise_dn"] = (rn, "metadata")
    else:
        rn_e = _number(b.get("read_noise_e"))
        if rn_e is not None and rn_e >= 0 and gain is not None and gain > 0:
            out["read_noise_dn"] = (rn_e * gain, "metadata: read_noise_e x gain")
    sat = _number(b.get("saturation_dn"))
    if sat is not None and sat > 0:
        out["saturation_dn"] = (sat, "metadata")
        return out
    bits = _number(b.get("adc_bits"))
    if bits is None or not 1 <= bits <= 32:
        return out
    black = _number(b.get("black_level_dn")) or 0.0
    top = 2.0 ** int(bits) - 1.0
    level, how = top, f"metadata: {int(bits)}-bit ADC"
    well = _number(b.get("full_well_e"))
    if well is not None and gain is not None and well > 0 and black + well * gain < top:
        level = math.floor(black + well * gain + 0.5)
        how = f"metadata: full well {well:g} e- x {gain:g} DN/e-"
    if black:
        how += f", black level {black:g} DN"
    out["saturation_dn"] = (level, how)
    return out


def resolve(meta, calib: Calibration, settings: Settings) -> SensorConstants:
    """The constants of a capture with metadata ``meta`` (None: none stated) under ``calib``
    and ``settings``: calibration file, then metadata, then defaults."""
    stated = from_metadata(meta)
    defaults = {"saturation_dn": (DEFAULT_SATURATION_DN, "default"),
                "gain_dn_per_e": (settings.gain_dn_per_e, "default (settings)"),
                "read_noise_dn": (settings.read_noise_dn, "default (settings)")}
    values, source = {}, []
    for name in NAMES:
        own = getattr(calib, name)
        if own is not None:
            v, how = float(own), "calibration"
        else:
            v, how = stated.get(name, defaults[name])
        values[name] = float(v)
        source.append((name, how))
    return SensorConstants(source=tuple(source), **values)


def bind(meta, calib: Calibration, settings: Settings):
    """``(calib, settings, constants)`` for a capture with metadata ``meta``: the
    calibration with its ``saturation_dn`` set and the settings with the noise model set to
    the resolved constants (the same objects when nothing changes)."""
    c = resolve(meta, calib, settings)
    cal = calib if calib.saturation_dn == c.saturation_dn else \
        dataclasses.replace(calib, saturation_dn=c.saturation_dn)
    if settings.gain_dn_per_e == c.gain_dn_per_e and settings.read_noise_dn == c.read_noise_dn:
        st = settings
    else:
        st = dataclasses.replace(settings, gain_dn_per_e=c.gain_dn_per_e,
                                 read_noise_dn=c.read_noise_dn)
    return cal, st, c
