"""The polarizer angle at a frame's exposure, from the stage's position reports.

The stage reports its position now and then (each status reply, with the host time it was
received); a frame is exposed over its phase frames. :class:`PositionTrack` keeps the recent
reports and interpolates them linearly to the middle of a frame's exposure
(:func:`exposure_time`), so that a frame captured while the stage moves gets the angle the
polarizer had while it was exposed, and whether it moved meanwhile.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import List, Optional, Sequence


@dataclass(frozen=True)
class Report:
    """One position report: host (monotonic) time ``t`` [s], polarizer angle ``angle_deg``
    relative to the source (unwrapped: consecutive reports differ by the motion, not by a
    turn) and whether the stage said it was moving."""

    t: float
    angle_deg: float
    moving: bool


@dataclass(frozen=True)
class Interpolated:
    """The angle at an instant [deg]; ``moving``: the stage moved during the interval the
    reports around it span; ``extrapolated``: the instant lies outside the reports (the
    nearest one's angle is given)."""

    angle_deg: float
    moving: bool
    extrapolated: bool = False


def exposure_time(phase_starts_s: Sequence[float], tint_s: float) -> float:
    """Middle of a frame's exposure [s]: the mean of its phase frames' middles (each starts
    at its host time and integrates ``tint_s``)."""
    if not len(phase_starts_s):
        raise ValueError("exposure_time: no phase frames")
    return float(sum(phase_starts_s)) / len(phase_starts_s) + 0.5 * float(tint_s)


class PositionTrack:
    """Recent position reports, the newest ``keep`` of them, in time order."""

    #: how far past the newest report a moving stage's angle is extrapolated [s]
    max_extrapolation_s = 0.25

    def __init__(self, keep: int = 256):
        self.keep = int(keep)
        self._reports: List[Report] = []

    def clear(self) -> None:
        self._reports = []

    def add(self, t: float, angle_deg: float, moving: bool) -> None:
        """A report received at host time ``t`` [s]; the angle is unwrapped against the
        previous report (a stage reading in [0, 360) jumps by a turn when it crosses 0).
        A report not newer than the newest is ignored."""
        if not (math.isfinite(t) and math.isfinite(angle_deg)):
            return
        a = float(angle_deg)
        if self._reports:
            last = self._reports[-1]
            if t <= last.t:
                return
            a += 360.0 * round((last.angle_deg - a) / 360.0)
        self._reports.append(Report(float(t), a, bool(moving)))
        del self._reports[:-self.keep]

    @property
    def newest(self) -> Optional[Report]:
        return self._reports[-1] if self._reports else None

    def at(self, t: float) -> Optional[Interpolated]:
        """The angle at host time ``t``, linear between the reports around it; after the
        newest report, while it says the stage moves, extrapolated with the rate of the last
        two (for at most ``max_extrapolation_s``); else the nearest report's (None: no
        report yet)."""
        r = self._reports
        if not r:
            return None
        if t >= r[-1].t and r[-1].moving and len(r) > 1 and r[-1].t - r[-2].t > 0:
            a, b = r[-2], r[-1]
            dt = min(t - b.t, self.max_extrapolation_s)
            rate = (b.angle_deg - a.angle_deg) / (b.t - a.t)
            return Interpolated(b.angle_deg + rate * dt, True, extrapolated=t != b.t)
        if t <= r[0].t or t >= r[-1].t:
            near = r[0] if t <= r[0].t else r[-1]
            return Interpolated(near.angle_deg, near.moving, extrapolated=t != near.t)
        i = bisect.bisect_right([x.t for x in r], t)
        a, b = r[i - 1], r[i]
        f = (t - a.t) / (b.t - a.t)
        moving = a.moving or b.moving or abs(b.angle_deg - a.angle_deg) > 1e-9
        return Interpolated(a.angle_deg + f * (b.angle_deg - a.angle_deg), moving)


__all__ = ["Report", "Interpolated", "PositionTrack", "exposure_time"]
