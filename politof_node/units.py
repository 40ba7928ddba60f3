"""Physical constants and unit conversions, each in one function named with its units.

Phase convention (docs/METHOD.md section 1): after the calibrated phase offset, the phasor
angle is the *path phase* ``phi = 2*pi*f*L/c`` of the round-trip path length ``L`` in metres.
"""
from __future__ import annotations

import numpy as np

C_M_PER_S = 299_792_458.0


def metres_per_radian(fmod_hz):
    """Path length [m] per radian of path phase: c / (2*pi*f)."""
    return C_M_PER_S / (2.0 * np.pi * fmod_hz)


def radians_per_metre(fmod_hz):
    """Path phase [rad] per metre of path: 2*pi*f / c."""
    return 2.0 * np.pi * fmod_hz / C_M_PER_S


def path_m_from_phase_rad(phase_rad, fmod_hz):
    """Round-trip path length [m] from path phase [rad] at modulation frequency [Hz]."""
    return np.asarray(phase_rad) * metres_per_radian(fmod_hz)


def phase_rad_from_path_m(path_m, fmod_hz):
    """Path phase [rad] of a round-trip path length [m] at modulation frequency [Hz]."""
    return np.asarray(path_m) * radians_per_metre(fmod_hz)


def unambiguous_range_m(fmod_hz):
    """Range [m] of one phase cycle for a co-located source: c / (2*f)."""
    return C_M_PER_S / (2.0 * fmod_hz)


def sigma_per_m_from_per_rad(sigma_per_rad, fmod_hz):
    """Decay rate per metre of path from decay rate per radian of path phase."""
    return np.asarray(sigma_per_rad) / metres_per_radian(fmod_hz)


def sigma_per_rad_from_per_m(sigma_per_m, fmod_hz):
    """Decay rate per radian of path phase from decay rate per metre of path."""
    return np.asarray(sigma_per_m) * metres_per_radian(fmod_hz)


def depth_m_to_mm_u16(depth_m):
    """REP 118 16UC1: metres (NaN invalid) to uint16 millimetres with 0 = invalid.

    Depths that do not fit (<= 0.5 mm or >= 65.5355 m) are invalid (0), never clipped.
    """
    d = np.asarray(depth_m, dtype=np.float64) * 1000.0
    ok = np.isfinite(d) & (d >= 0.5) & (d < 65535.5)
    out = np.zeros(d.shape, dtype=np.uint16)
    out[ok] = np.rint(d[ok]).astype(np.uint16)
    return out


def depth_mm_u16_to_m(depth_mm):
    """REP 118 16UC1 millimetres (0 invalid) to float32 metres (NaN invalid)."""
    d = np.asarray(depth_mm)
    out = d.astype(np.float32) / np.float32(1000.0)
    out[d == 0] = np.nan
    return out
