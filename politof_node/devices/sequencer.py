"""Capture sequencing: rotate the detector polarizer, let it settle, capture taps + ambient.

A :class:`CaptureSequencer` drives one stage and one sensor (any URL: emulated or real) and
yields :class:`PolarCapture` records stamped with the commanded and measured polarizer angle
and every sensor setting. Modes:

- ``pair``: cross and parallel alternately (each pair gives a fresh scattering state);
- ``continuous``: stay at cross and stream, visiting parallel every ``parallel_every_s`` so the
  scattering state is refreshed while cross frames come at the sensor's rate between visits;
- ``list``: the given angles in turn (for calibration sweeps and the least-squares fit of
  METHOD.md section 7).

Angles are *polarizer* angles relative to the source polarizer (0 parallel, 90 cross); the
stage angle is that plus ``polarizer_zero_deg`` (what the calibration measures).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Iterator, List, Optional, Sequence

import numpy as np

from ..capture import Capture
from .errors import DeviceError, LimitError

_log = logging.getLogger(__name__)

MODES = ("pair", "continuous", "list")


@dataclass
class SequencerConfig:
    """``angles_deg``: polarizer angles [deg] (pair: cross first, then parallel);
    ``parallel_every_s``: continuous mode's refresh period [s]; ``settle_s``: wait after a move
    before capturing [s] (the mount rings briefly); ``ambient_every``: take an ambient frame
    with every n-th capture and reuse the newest one in between (1: every capture);
    ``polarizer_zero_deg``: stage angle at which the detector polarizer is parallel;
    ``angle_tolerance_deg``: a measured angle further than this from the command is an error.
    """

    mode: str = "pair"
    angles_deg: List[float] = field(default_factory=lambda: [90.0, 0.0])
    parallel_every_s: float = 5.0
    settle_s: float = 0.05
    ambient_every: int = 1
    polarizer_zero_deg: float = 0.0
    angle_tolerance_deg: float = 0.2

    def __post_init__(self):
        if self.mode not in MODES:
            raise LimitError(f"mode: one of {', '.join(MODES)}, got {self.mode!r}")
        self.angles_deg = [float(a) for a in self.angles_deg]
        if not self.angles_deg:
            raise LimitError("angles_deg: give at least one angle")
        if self.mode in ("pair", "continuous") and len(self.angles_deg) != 2:
            raise LimitError(f"angles_deg: mode {self.mode!r} takes two angles (cross, parallel), "
                             f"got {self.angles_deg}")
        if self.parallel_every_s <= 0 or self.settle_s < 0:
            raise LimitError("parallel_every_s must be > 0 and settle_s >= 0")
        if int(self.ambient_every) < 1:
            raise LimitError("ambient_every: must be >= 1")


@dataclass
class PolarCapture:
    """One capture at one polarizer angle.

    ``taps`` (4, H, W) float32 [DN] (tap k at reference shift k*pi/2, ambient kept),
    ``ambient`` (H, W) float32 [DN] (this capture's own, or the newest one reused: see
    ``ambient_index``); angles [deg]; ``host_time_s`` of the first phase on the host clock
    (device clock mapped); ``raw`` the sensor's record with all settings and stamps.
    """

    index: int
    commanded_angle_deg: float
    measured_angle_deg: float
    stage_angle_deg: Optional[float]
    taps: np.ndarray
    ambient: np.ndarray
    ambient_index: int
    host_time_s: float
    raw: object

    @property
    def settings(self) -> dict:
        return self.raw.meta()


def angle_difference_deg(a: float, b: float, period: float = 180.0) -> float:
    """Signed a - b wrapped to (-period/2, period/2] (polarizers repeat every 180 deg)."""
    d = (a - b + period / 2) % period - period / 2
    return period / 2 if d == -period / 2 else d


class CaptureSequencer:
    """Moves ``stage`` and captures with ``sensor`` (``stage`` None: a fixed cross polarizer).

    Not thread-safe: one thread owns the sequencer, the stage and the sensor.
    """

    def __init__(self, stage, sensor, config: Optional[SequencerConfig] = None,
                 clock: Callable[[], float] = time.monotonic):
        self.stage = stage
        self.sensor = sensor
        self.config = config or SequencerConfig()
        self.clock = clock
        self._index = 0
        self._ambient = None
        self._ambient_index = -1
        self._angle: Optional[float] = None      # current commanded polarizer angle
        self._measured: Optional[float] = None
        self._stage_deg: Optional[float] = None
        if stage is None:
            bad = [a for a in self.config.angles_deg if abs(angle_difference_deg(a, 90.0)) > 1e-6]
            if bad:
                raise LimitError(f"angles_deg: {bad} need a rotation stage; without one only "
                                 "the fixed cross polarizer (90 deg) is available")

    # -- one capture -------------------------------------------------------------------------
    def move(self, polarizer_deg: float) -> float:
        """Turn the detector polarizer to ``polarizer_deg``; returns the measured angle."""
        if self.stage is None:
            self._angle = self._measured = 90.0
            return 90.0
        if self.at(polarizer_deg):
            return self._measured
        self.begin_move(polarizer_deg)
        measured = self.end_move(polarizer_deg)
        if self.config.settle_s:
            time.sleep(self.config.settle_s)
        return measured

    def at(self, polarizer_deg: float) -> bool:
        """Whether the polarizer is known to stand at ``polarizer_deg`` (no move needed)."""
        return (self._angle is not None and self._measured is not None
                and abs(angle_difference_deg(polarizer_deg, self._angle)) < 1e-9)

    def begin_move(self, polarizer_deg: float) -> None:
        """Start turning the polarizer to ``polarizer_deg`` and return at once (frames may be
        taken meanwhile); :meth:`end_move` waits for the end. The cached angle is forgotten."""
        self._angle = self._measured = None
        self.stage.move_to(polarizer_deg + self.config.polarizer_zero_deg, wait=False)

    def end_move(self, polarizer_deg: float) -> float:
        """Wait for the move :meth:`begin_move` started and check where it ended; returns the
        measured polarizer angle (next to the command, in the command's half-turn)."""
        cfg = self.config
        measured_stage = self.stage.wait_move()
        measured = measured_stage - cfg.polarizer_zero_deg
        err = angle_difference_deg(measured, polarizer_deg)
        if abs(err) > cfg.angle_tolerance_deg:
            raise DeviceError(f"polarizer at {measured:.3f} deg after a move to "
                              f"{polarizer_deg:.3f} deg (tolerance {cfg.angle_tolerance_deg} deg)",
                              device="stage")
        self._angle, self._stage_deg = polarizer_deg, measured_stage
        self._measured = polarizer_deg + err
        return self._measured

    def capture_at(self, polarizer_deg: float) -> PolarCapture:
        measured = self.move(polarizer_deg)
        want_ambient = self._ambient is None or self._index % self.config.ambient_every == 0
        raw = self.sensor.capture(ambient=want_ambient)
        if want_ambient:
            self._ambient = raw.ambient()
            self._ambient_index = self._index
        cap = PolarCapture(index=self._index, commanded_angle_deg=float(polarizer_deg),
                           measured_angle_deg=float(measured), stage_angle_deg=self._stage_deg,
                           taps=raw.taps(), ambient=self._ambient,
                           ambient_index=self._ambient_index,
                           host_time_s=float(raw.host_timestamps_s[0]), raw=raw)
        self._index += 1
        return cap

    # -- sequences ---------------------------------------------------------------------------
    def angles(self) -> Iterator[float]:
        """The polarizer angles in capture order (endless for pair/continuous)."""
        cfg = self.config
        if cfg.mode == "list":
            yield from cfg.angles_deg
            return
        cross, parallel = cfg.angles_deg
        if cfg.mode == "pair":
            while True:
                yield cross
                yield parallel
        last_parallel = None
        while True:
            now = self.clock()
            if last_parallel is None or now - last_parallel >= cfg.parallel_every_s:
                yield parallel
                last_parallel = self.clock()
            yield cross

    def __iter__(self) -> Iterator[PolarCapture]:
        for a in self.angles():
            yield self.capture_at(a)

    def capture_set(self, angles_deg: Sequence[float]) -> List[PolarCapture]:
        """One capture at each angle, in the given order."""
        return [self.capture_at(a) for a in angles_deg]

    def park(self, polarizer_deg: float = 90.0) -> None:
        """Leave the polarizer at ``polarizer_deg`` (cross by default) and the stage stopped."""
        if self.stage is not None:
            try:
                self.move(polarizer_deg)
            finally:
                try:
                    self.stage.stop()
                except DeviceError as e:          # already stopped or gone: say so, go on
                    _log.warning("stage stop after parking: %s", e)


def to_capture_file(captures: Sequence[PolarCapture], K, light_offset_m, dist=None,
                    depth_gt=None, meta: Optional[dict] = None):
    """A :class:`politof_node.capture.Capture` of captures at one frequency.

    ``angles_deg`` are the *measured* polarizer angles; the commanded ones and each capture's
    settings go to ``meta``.
    """
    f = {round(c.raw.fmod_hz) for c in captures}
    if len(f) != 1:
        raise LimitError(f"to_capture_file: captures at several frequencies {sorted(f)}; "
                         "write one file per frequency or use a multi-frequency sweep")
    m = dict(meta or {})
    m["commanded_angles_deg"] = [c.commanded_angle_deg for c in captures]
    m["sensor"] = [c.settings for c in captures]
    m["host_time_s"] = [c.host_time_s for c in captures]
    return Capture(taps=np.stack([c.taps for c in captures]).astype(np.float32),
                   ambient=np.stack([c.ambient for c in captures]).astype(np.float32),
                   angles_deg=np.array([c.measured_angle_deg for c in captures]),
                   fmod_hz=float(captures[0].raw.fmod_hz), K=np.asarray(K, float),
                   light_offset_m=np.asarray(light_offset_m, float), dist=dist,
                   depth_gt=depth_gt, meta=m)
