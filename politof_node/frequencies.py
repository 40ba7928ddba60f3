"""Frequency sets: the modulation frequencies of one multi-frequency depth frame.

A depth frame is F = 2-4 captures at the same polarizer state, one per modulation frequency,
each 4-100 MHz in 1 MHz steps (the MLX75027's FMOD register, [DS p.36]). The phases of the
set agree again after the path of the set's greatest common divisor: its unambiguous range is
``c / (2 gcd(f_1 .. f_F))``, 15.0 m for the default 80 / 60 / 50 MHz (gcd 10 MHz) against
1.87 m for 80 MHz alone.
"""
from __future__ import annotations

import math
from functools import reduce
from typing import Sequence, Tuple

from .units import C_M_PER_S

#: the default set [Hz]: 80 / 60 / 50 MHz, 15 m unambiguous range
DEFAULT_FREQUENCY_SET_HZ: Tuple[float, ...] = (80e6, 60e6, 50e6)

#: how many frequencies a set may hold
MIN_FREQUENCIES = 2
MAX_FREQUENCIES = 4

#: the sensor's modulation range [MHz], 1 MHz steps
FMOD_MIN_MHZ = 4
FMOD_MAX_MHZ = 100


def frequency_set_mhz(freqs_hz: Sequence[float]) -> Tuple[int, ...]:
    """The set ``freqs_hz`` [Hz] as whole MHz, checked: 2-4 distinct frequencies of 4-100 MHz
    in 1 MHz steps; ValueError naming the problem otherwise."""
    freqs = [float(f) for f in freqs_hz]
    if not MIN_FREQUENCIES <= len(freqs) <= MAX_FREQUENCIES:
        raise ValueError(f"frequency set: {MIN_FREQUENCIES}-{MAX_FREQUENCIES} frequencies, "
                         f"got {len(freqs)}")
    out = []
    for f in freqs:
        n = int(round(f / 1e6))
        if not math.isfinite(f) or abs(f / 1e6 - n) > 1e-6:
            raise ValueError(f"frequency set: {f:g} Hz is not a whole number of MHz")
        if not FMOD_MIN_MHZ <= n <= FMOD_MAX_MHZ:
            raise ValueError(f"frequency set: {n} MHz outside {FMOD_MIN_MHZ}..{FMOD_MAX_MHZ} MHz")
        out.append(n)
    if len(set(out)) != len(out):
        raise ValueError(f"frequency set: a frequency appears twice in {out} MHz")
    return tuple(out)


def unambiguous_range_of_set_m(freqs_hz: Sequence[float]) -> float:
    """Unambiguous range [m] of a frequency set: c / (2 gcd), co-located source."""
    g = reduce(math.gcd, frequency_set_mhz(freqs_hz)) * 1e6
    return C_M_PER_S / (2.0 * g)
