"""The streaming core (the processing node's, without ROS): pairs frames, keeps the
scattering state, descatters every cross frame.

Frames arrive one at a time, each a parallel (0 deg) or cross (90 deg) capture
(:class:`DecodedTaps`). METHOD.md section 6: only sigma needs a parallel frame, so

- a parallel frame is paired with the newest cross frame (or, if none is usable, with the
  next one) and gives a new :class:`~politof_node.estimator.ScatteringState`;
- every cross frame is descattered with the newest state; a cross frame that arrives before
  any state is held (newest only) and descattered as soon as the first state exists, so the
  first pair's cross frame gets its own pair's state.

A new state costs several times a cross frame (the state, then per-pixel psi and R for a
descatterer armed with it), so it need not hold up the stream:
with ``state_lag_s`` > 0 it takes effect for the cross frames stamped at least
``state_lag_s`` after the pair's newer frame (and always for the pair's own cross frame,
and for any frame when there is no older state to use); until then cross frames are
descattered with the previous state. Which frames get which state depends only on the
frames' stamps and order, never on how long the computation took, so an ``executor``
(e.g. a one-thread ``ThreadPoolExecutor``) can compute the state in the background and the
results stay bit-identical with and without it. ``state_lag_s = 0``: the state applies from
the frame that completes the pair on.

Each parallel frame is used once. A pair is refused when the two frames differ in geometry
(size, intrinsics, source offset, frequency) or lie more than ``max_pair_gap_s`` apart.
The order of results depends only on the order of the frames, so the same frames (a bag)
give bit-identical outputs.

Frames at other polarizer angles (``any_angle``; METHOD.md section 7). A frame of kind
``'angled'`` (any angle), and with ``any_angle`` a parallel frame and any frame taken while
the stage moved (``moving``: never paired) too, is turned into the cross frame it stands for
by removing the polarized part of the light for its angle
(:func:`politof_node.estimator.angle.cross_equivalent`, step :meth:`ProcessingCore._as_cross`)
and is then descattered as a cross frame; its confidence is multiplied by
:func:`~politof_node.estimator.angle.angle_penalty` (before the settings' ``min_confidence``
threshold is applied). The polarized part comes with each state: the pair's
``parallel - cross`` (box-smoothed over ``polarized_smoothing_px``), or, with
``fit_window_s`` > 0, the least-squares fit over the angles of the last ``fit_window_s``
seconds (:class:`~politof_node.estimator.angle.AngleWindow`), refitted every
``refit_every_s`` and turned into a parallel + cross pair whose state replaces the current
one (step :meth:`ProcessingCore._refresh_from_window`: the sweep schedule's state refresh).
A state older than ``max_state_age_s`` (its pair's newer frame against the frame's stamp) is
not used: frames then give plain depth (uncorrected, not descattered), flagged ``NO_SIGMA``
and marked ``descattered=False`` (the stage-lost degraded mode, once its bound is passed).

Every method (:func:`politof_node.methods.get_method`, with its ``options``) runs through
the same two steps of :class:`~politof_node.methods.Method`: ``estimate`` a state when a pair
completes (and ``prepare`` its per-state work, in the ``executor`` when there is one), then
``descatter`` each cross frame with the newest state and the newest pairable parallel frame.
A method whose ``needs_state`` is set (the estimator and its robust variants) holds cross
frames until the first state exists unless ``publish_without_state``; a method without states
(``estimate`` gives None) gives no :class:`StateOutput`. A method that raises
:class:`~politof_node.methods.NeedsParallelFrame` has its cross frame held until a parallel
frame comes; any other exception is a fault and reaches the caller. The confidence is
computed only for a ``wants`` that has it, unless the settings' ``min_confidence`` needs it
(:meth:`~politof_node.methods.Method.descatter` applies the threshold).

A multi-frequency method (``range``, ``cross-mf``: ``Method.multi_frequency``) makes one
depth frame of the cross frames at every frequency of the settings' ``frequencies_hz``
(docs/RANGE.md): frames are grouped by their ``fmod_hz`` (frames at other frequencies are
counted as ``off_set`` and not used), the newest cross frame of each frequency is held, and
the set is descattered when its last frequency arrives, all within ``max_pair_gap_s`` and of
the same camera. A parallel frame pairs with the held cross frame of its frequency and gives
the state (in line: ``state_lag_s`` and the ``executor`` apply to single-frequency methods);
the state serves every frequency. Each cross frame enters one depth frame at most.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Set

import numpy as np

from .config import DEFAULT_SATURATION_DN, Calibration, Settings
from .dehaze import dehaze
from .estimator import NO_SIGMA, ScatteringState
from .estimator.angle import (AngleWindow, PolarizedPart, angle_penalty, cross_equivalent,
                              polarized_part_from_pair)
from .geometry import Geometry
from .methods import MethodContext, MethodOutput, NeedsParallelFrame, geometry_for, get_method
from .methods.registry import apply_min_confidence
from .phasor import Frame, PolarizerPair, frame_from_taps
from .sensor_constants import bind, resolve

#: per-cross-frame images the core can compute (the node asks only for subscribed ones)
IMAGE_OUTPUTS = ("depth", "amplitude", "confidence", "backscatter_amplitude",
                 "backscatter_phase", "flags")


@dataclass
class DecodedTaps:
    """One checked capture at one polarizer state.

    ``taps`` (4, H, W) uint16 raw DN in capture order, ``tap_order`` the index of the tap
    at reference shift k*90 deg; ``ambient`` (H, W) uint16 or float32 DN (the mean of the
    ambient frames); ``stamp`` [s]; ``kind`` 'parallel', 'cross' or 'angled' (any other
    angle); ``angle_deg`` polarizer angle relative to the source (at the exposure, when the
    stage moved; ``moving``: the angle is not one the stage confirmed at rest, so the frame
    is never paired); ``K`` (3, 3), ``dist`` OpenCV coefficients or None,
    ``light_offset_m`` (3,) in the optical frame [m]; ``saturation_dn`` the sensor's
    saturation level (used unless the calibration states one; <= 0: not stated). ``header`` and ``camera_info`` are the message's, carried through
    untouched for the outputs.
    """

    stamp: float
    seq_id: int
    kind: str
    angle_deg: float
    taps: np.ndarray
    ambient: np.ndarray
    tap_order: list
    fmod_hz: float
    K: np.ndarray
    dist: Optional[np.ndarray]
    light_offset_m: np.ndarray
    saturation_dn: float = 0.0
    header: Any = None
    camera_info: Any = None
    moving: bool = False

    @property
    def shape(self):
        return tuple(self.ambient.shape)


@dataclass
class CrossOutput:
    """Results of one cross frame: ``images`` name -> (H, W) array (only those asked for:
    depth float32 [m] NaN invalid, amplitude [DN], confidence [0, 1], backscatter_amplitude
    [DN], backscatter_phase [rad], flags uint8); ``state`` used (None: no state yet, or
    too old); ``frame`` the input (of a multi-frequency depth frame: its last cross frame);
    ``geometry`` for point clouds; ``ambiguous_fraction`` the share of pixels whose
    unwrapping was ambiguous (None: a single-frequency method, or no depth computed);
    ``descattered`` False when the frame got plain cross-polarized depth because its state
    was older than ``max_state_age_s``; ``state_age_s`` the frame's stamp minus its state's
    pair [s] (NaN: no state)."""

    frame: DecodedTaps
    geometry: Geometry
    images: Dict[str, np.ndarray]
    state: Optional[ScatteringState]
    ambiguous_fraction: Optional[float] = None
    descattered: bool = True
    state_age_s: float = math.nan


@dataclass
class StateOutput:
    """A new scattering state from the pair (``parallel``, ``cross``); ``dehazed`` (H, W)
    float32 dehazed intensity [DN] of the pair when asked for (None otherwise or when the
    dehazing finds no usable pixels)."""

    state: ScatteringState
    parallel: DecodedTaps
    cross: DecodedTaps
    dehazed: Optional[np.ndarray] = None


@dataclass
class _PendingState:
    """A pair whose state is being computed (``result``: a Future, or the finished
    ``(state, dehazed, polarized part)`` when computed in line); it takes effect for frames
    stamped at or after ``effective``."""

    parallel: "_Held"
    cross: "_Held"
    effective: float
    result: Any


@dataclass
class _Held:
    frame: DecodedTaps
    geometry: Geometry
    phasors: Frame
    calib: Calibration
    used: bool = False          # a parallel frame: already paired; a cross frame: output




class ProcessingCore:
    """Stateful pairing + descattering (see the module docstring).

    ``process(frame, wants)`` returns the outputs the frame triggers, in order: zero or one
    :class:`StateOutput` then zero or one :class:`CrossOutput`. ``wants`` is the set of
    image names (:data:`IMAGE_OUTPUTS`) plus ``'dehazed'`` someone listens to; an empty set
    still keeps the state current but skips descattering. ``options`` go to the method
    (:func:`~politof_node.methods.get_method`: the robust variants take
    :class:`~politof_node.estimator.RobustSettings` fields, other methods none).
    ``any_angle``, ``polarized_smoothing_px``, ``fit_window_s``, ``refit_every_s`` and
    ``max_state_age_s`` [s]: frames at any angle (the module docstring).
    """

    def __init__(self, calib: Calibration, settings: Settings, method: str = "polarimetric",
                 max_pair_gap_s: float = 60.0, publish_without_state: bool = False,
                 state_lag_s: float = 0.0, executor=None, options: Optional[dict] = None,
                 any_angle: bool = False, polarized_smoothing_px: int = 0,
                 fit_window_s: float = 0.0, refit_every_s: float = 5.0,
                 max_state_age_s: float = math.inf):
        if not state_lag_s >= 0:
            raise ValueError(f"state_lag_s: must be >= 0, got {state_lag_s}")
        if not fit_window_s >= 0 or not refit_every_s > 0 or not max_state_age_s > 0:
            raise ValueError(f"fit_window_s >= 0, refit_every_s > 0 and max_state_age_s > 0 "
                             f"[s], got {fit_window_s}, {refit_every_s}, {max_state_age_s}")
        if int(polarized_smoothing_px) < 0:
            raise ValueError(f"polarized_smoothing_px: must be >= 0, got "
                             f"{polarized_smoothing_px}")
        self.any_angle = bool(any_angle)
        self.polarized_smoothing_px = int(polarized_smoothing_px)
        self.window = AngleWindow(fit_window_s) if fit_window_s > 0 else None
        self.refit_every_s = float(refit_every_s)
        self.max_state_age_s = float(max_state_age_s)
        #: the polarized part of the newest state (None: none yet)
        self.polarized: Optional[PolarizedPart] = None
        #: stamp of the newer frame of the current state's pair [s]
        self.state_time = math.nan
        self._last_fit = -math.inf
        self.state_lag_s = float(state_lag_s)
        self.executor = executor
        self._pending: Optional[_PendingState] = None
        self.calib = calib
        #: the noise model: the calibration's measured gain and read noise where it states
        #: them (the taps messages carry no noise constants), else the settings'
        self.sensor_constants = resolve(None, calib, settings)
        self.settings = bind(None, calib, settings)[1]
        #: the method, with its own caches (ValueError names the known ones)
        self.method = get_method(method, options)
        #: the robust options the method runs with (None: not a robust method)
        self.robust = self.method.robust_options(calib)
        self.max_pair_gap_s = float(max_pair_gap_s)
        self.publish_without_state = bool(publish_without_state)
        self.state: Optional[ScatteringState] = None
        self._state_geometry: Optional[Geometry] = None
        self._parallel: Optional[_Held] = None
        self._cross: Optional[_Held] = None
        self.counts = {"pairs": 0, "cross_out": 0, "pairs_refused": 0, "held_dropped": 0,
                       "angled_out": 0, "angled_dropped": 0, "window_fits": 0,
                       "not_descattered": 0}
        #: multi-frequency methods: the newest frames by frequency [Hz]
        self._mf_cross: Dict[float, _Held] = {}
        self._mf_parallel: Dict[float, _Held] = {}
        if self.method.multi_frequency:
            self.counts["off_set"] = 0

    # -- per-frame setup ---------------------------------------------------------------------
    def _calib_for(self, f: DecodedTaps) -> Calibration:
        changes = {}
        if list(f.tap_order) != list(self.calib.tap_order):
            changes["tap_order"] = list(f.tap_order)
        # the saturation level: the calibration's where it states one, else the sensor's
        # (the message's), else the default
        if self.calib.saturation_dn is None:
            changes["saturation_dn"] = (float(f.saturation_dn) if f.saturation_dn > 0
                                        else DEFAULT_SATURATION_DN)
        return dataclasses.replace(self.calib, **changes) if changes else self.calib

    def geometry_for(self, f: DecodedTaps) -> Geometry:
        # the core's own rule, so that the node and the offline tools always build the same
        # geometry from the same setup
        return geometry_for(f, self.calib, self.settings, f.fmod_hz)

    def _hold(self, f: DecodedTaps) -> _Held:
        cal = self._calib_for(f)
        return _Held(frame=f, geometry=self.geometry_for(f),
                     phasors=frame_from_taps(f.taps, f.ambient, cal), calib=cal)

    def _pairable(self, p: _Held, c: _Held) -> bool:
        return (p.geometry is c.geometry
                and abs(p.frame.stamp - c.frame.stamp) <= self.max_pair_gap_s)

    def _context(self, c: _Held, parallel: Optional[_Held],
                 state: Optional[ScatteringState]) -> MethodContext:
        """The method's view of cross frame ``c`` (frames one at a time: no capture)."""
        pair = PolarizerPair(parallel=parallel.phasors if parallel is not None else None,
                             cross=c.phasors)
        return MethodContext(capture=None, pair=pair, geometry=c.geometry, calib=c.calib,
                             settings=self.settings, state=state, stamp=c.frame.stamp)

    # -- the state -------------------------------------------------------------------------
    def _compute_state(self, p: _Held, c: _Held, want_dehazed: bool,
                       part: Optional[PolarizedPart] = None):
        """(state or None, dehazed image or None, polarized part), the method prepared for
        the state (``part`` None: the pair's difference); touches no attribute the stream
        uses, so it may run in another thread."""
        ctx = self._context(c, p, None)
        st = self.method.estimate(ctx)
        self.method.prepare(ctx, st)
        if part is None and self.any_angle:
            part = polarized_part_from_pair(p.phasors, c.phasors,
                                            max(p.frame.stamp, c.frame.stamp),
                                            self.polarized_smoothing_px)
        return st, (self._dehaze(p, c) if want_dehazed else None), part

    def _start_pair(self, p: _Held, c: _Held, wants: Set[str],
                    part: Optional[PolarizedPart] = None) -> None:
        p.used = True
        args = (p, c, "dehazed" in wants, part)
        res = (self.executor.submit(self._compute_state, *args) if self.executor is not None
               else self._compute_state(*args))
        self._pending = _PendingState(parallel=p, cross=c, result=res,
                                      effective=max(p.frame.stamp, c.frame.stamp)
                                      + self.state_lag_s)

    def _adopt(self) -> List[StateOutput]:
        """Make the pending state the current one (waiting for it if need be); its output,
        none for a method without states."""
        job, self._pending = self._pending, None
        res = job.result
        st, dehazed, part = res.result() if hasattr(res, "result") else res
        self.counts["pairs"] += 1
        self.polarized = part
        self.state_time = max(job.parallel.frame.stamp, job.cross.frame.stamp)
        self._state_geometry = job.cross.geometry
        if st is None:
            return []
        self.state = st
        return [StateOutput(state=st, parallel=job.parallel.frame, cross=job.cross.frame,
                            dehazed=dehazed)]

    def _dehaze(self, p: _Held, c: _Held) -> Optional[np.ndarray]:
        try:
            return dehaze(p.phasors.s, c.phasors.s, self.settings.dehaze_P,
                          self.settings.dehaze_A_inf).radiance
        except ValueError:
            return None

    def _has_state_for(self, g: Geometry) -> bool:
        return self.state is not None and self._state_geometry is g

    # -- outputs ---------------------------------------------------------------------------
    def state_age(self, stamp: float) -> float:
        """Age [s] of the current state at ``stamp`` (0 for its own pair's frames; NaN: no
        state)."""
        return max(stamp - self.state_time, 0.0) if self.state is not None else math.nan

    def _cross_output(self, c: _Held, wants: Set[str],
                      penalty: Optional[np.ndarray] = None) -> Optional[CrossOutput]:
        """The outputs of cross frame ``c`` (a cross-equivalent one: its confidence times
        ``penalty``); None (the frame stays held) when the method needs a parallel frame
        that has not come yet."""
        img_wants = [k for k in IMAGE_OUTPUTS if k in wants]
        state = self.state if self._has_state_for(c.geometry) else None
        age = self.state_age(c.frame.stamp) if state is not None else math.nan
        stale = age > self.max_state_age_s
        if stale:
            state = None
        images: Dict[str, np.ndarray] = {}
        if img_wants:
            p = self._parallel
            ctx = self._context(c, p if p is not None and self._pairable(p, c) else None,
                                state)
            try:
                out = self.method.descatter(ctx, state, confidence="confidence" in img_wants)
            except NeedsParallelFrame:
                return None
            if penalty is not None and out.confidence is not None:
                # the threshold sees the confidence of the frame as it was taken
                out = apply_min_confidence(
                    dataclasses.replace(out, confidence=out.confidence * penalty),
                    self.settings.min_confidence)
            images = _images(out, img_wants)
            if stale and "flags" in images:
                images["flags"] = images["flags"] | np.uint8(NO_SIGMA)
        c.used = True
        self.counts["cross_out"] += 1
        if stale:
            self.counts["not_descattered"] += 1
        return CrossOutput(frame=c.frame, geometry=c.geometry, images=images, state=state,
                           descattered=not stale, state_age_s=age)

    # -- frames at other angles --------------------------------------------------------------
    def _as_cross(self, h: _Held) -> Optional[_Held]:
        """Angle correction: the cross-equivalent of frame ``h`` (taken at any angle); the
        frame as it is once the state is older than ``max_state_age_s`` (it gets plain
        depth, flagged); None while there is no polarized part for its geometry."""
        if self.state is not None and self.state_age(h.frame.stamp) > self.max_state_age_s:
            return h
        part = self.polarized
        if part is None or self._state_geometry is not h.geometry:
            return None
        x = cross_equivalent(h.phasors, part, h.frame.angle_deg)
        return _Held(frame=h.frame, geometry=h.geometry, phasors=x, calib=h.calib)

    def _angled_output(self, h: _Held, wants: Set[str]) -> List[CrossOutput]:
        """The output of a frame at a non-cross angle, descattered as its cross-equivalent."""
        x = self._as_cross(h)
        if x is None or not (self._has_state_for(h.geometry) or self.publish_without_state
                             or not self.method.needs_state):
            self.counts["angled_dropped"] += 1
            return []
        st = self.settings
        pen = (angle_penalty(x.phasors, self.polarized, h.frame.angle_deg, st.gain_dn_per_e,
                             st.read_noise_dn, h.frame.ambient)
               if ("confidence" in wants or st.min_confidence > 0) and x is not h else None)
        co = self._cross_output(x, wants, pen)
        if co is None:
            self.counts["angled_dropped"] += 1
            return []
        self.counts["angled_out"] += 1
        return [co]

    def _refresh_from_window(self, h: _Held, wants: Set[str]) -> List[StateOutput]:
        """State management of the sweep schedule: add frame ``h`` to the angle window and,
        every ``refit_every_s``, fit it into a parallel + cross pair and start its state."""
        if self.window is None or not math.isfinite(h.frame.angle_deg):
            return []
        self.window.add(h.phasors, h.frame.angle_deg, h.frame.stamp)
        if h.frame.stamp - self._last_fit < self.refit_every_s:
            return []
        fit = self.window.fit(h.frame.stamp, self.polarized_smoothing_px)
        if fit is None:
            return []
        self._last_fit = h.frame.stamp
        self.counts["window_fits"] += 1
        par, crs, part = fit
        hp = _Held(frame=h.frame, geometry=h.geometry, phasors=par, calib=h.calib)
        hc = _Held(frame=h.frame, geometry=h.geometry, phasors=crs, calib=h.calib, used=True)
        out: List[StateOutput] = []
        if self._pending is not None:
            out.extend(self._adopt())
        self._start_pair(hp, hc, wants, part if self.any_angle else None)
        if not self._has_state_for(h.geometry):
            out.extend(self._adopt())                    # no older state to use meanwhile
        return out

    # -- multi-frequency methods -----------------------------------------------------------
    def _mf_set(self) -> Optional[Dict[float, _Held]]:
        """The held cross frames of the whole frequency set, if they make a depth frame:
        none used yet, one camera, within ``max_pair_gap_s``."""
        freqs = self.settings.frequencies_hz
        held = [self._mf_cross.get(f) for f in freqs]
        if any(h is None or h.used for h in held):
            return None
        stamps = [h.frame.stamp for h in held]
        first = held[0].frame
        if max(stamps) - min(stamps) > self.max_pair_gap_s or any(
                h.frame.shape != first.shape or not np.array_equal(h.frame.K, first.K)
                or not np.array_equal(h.frame.light_offset_m, first.light_offset_m)
                for h in held):
            return None
        return dict(zip(freqs, held))

    def _mf_context(self, held: Dict[float, _Held], state) -> MethodContext:
        """The method's view of a set of cross frames (and the parallel frames that pair)."""
        pairs, geos = {}, {}
        for f, c in held.items():
            p = self._mf_parallel.get(f)
            par = p.phasors if p is not None and self._pairable(p, c) else None
            pairs[f] = PolarizerPair(parallel=par, cross=c.phasors)
            geos[f] = c.geometry
        top = held[max(held)]
        return MethodContext(capture=None, pair=pairs[max(held)], geometry=top.geometry,
                             calib=top.calib, settings=self.settings, state=state,
                             stamp=top.frame.stamp, frequency_pairs=pairs,
                             frequency_geometries=geos)

    def _mf_output(self, held: Dict[float, _Held], wants: Set[str]) -> List[Any]:
        if self.method.needs_state and self.state is None and not self.publish_without_state:
            return []
        img_wants = [k for k in IMAGE_OUTPUTS if k in wants]
        images: Dict[str, np.ndarray] = {}
        amb = None
        last = max(held.values(), key=lambda h: h.frame.stamp)
        if img_wants:
            ctx = self._mf_context(held, self.state)
            out = self.method.descatter(ctx, self.state, confidence="confidence" in img_wants)
            images = _images(out, img_wants)
            amb = float(np.mean(out.images["ambiguous"]))
        for h in held.values():
            h.used = True
        self.counts["cross_out"] += 1
        return [CrossOutput(frame=last.frame, geometry=held[max(held)].geometry, images=images,
                            state=self.state, ambiguous_fraction=amb)]

    def _process_mf(self, h: _Held, wants: Set[str]) -> List[Any]:
        f = h.frame
        freq = float(f.fmod_hz)
        if freq not in self.settings.frequencies_hz:
            self.counts["off_set"] += 1
            return []
        if f.kind == "angled" or f.moving:
            # a frequency set is made of frames at rest at cross and parallel only
            self.counts["angled_dropped"] += 1
            return []
        out: List[Any] = []
        if f.kind == "parallel":
            self._mf_parallel[freq] = h
            c = self._mf_cross.get(freq)
            if c is None:
                return out
            if not self._pairable(h, c):
                self.counts["pairs_refused"] += 1
                return out
            st = self.method.estimate(_single(self._mf_context({freq: c}, None)))
            h.used = True
            self.counts["pairs"] += 1
            if st is not None:
                self.state = st
                dehazed = self._dehaze(h, c) if "dehazed" in wants else None
                out.append(StateOutput(state=st, parallel=h.frame, cross=c.frame,
                                       dehazed=dehazed))
        else:
            prev = self._mf_cross.get(freq)
            if prev is not None and not prev.used:
                self.counts["held_dropped"] += 1
            self._mf_cross[freq] = h
        held = self._mf_set()
        if held is not None:
            out.extend(self._mf_output(held, wants))
        return out

    # -- entry point -----------------------------------------------------------------------
    def process(self, f: DecodedTaps, wants: Set[str]) -> List[Any]:
        """Feed one frame; returns the outputs it triggers (see the class docstring)."""
        out: List[Any] = []
        h = self._hold(f)
        if self.method.multi_frequency:
            return self._process_mf(h, wants)
        if self._pending is not None and f.stamp >= self._pending.effective:
            out.extend(self._adopt())
        out.extend(self._refresh_from_window(h, wants))
        if f.kind == "angled" or (f.moving and self.any_angle):
            # a frame taken while the stage turned (its angle interpolated) is descattered
            # but never paired: a state comes from frames taken at rest
            if self.any_angle:
                out.extend(self._angled_output(h, wants))
            return out
        if f.kind == "parallel":
            self._parallel = h
            c = self._cross
            if c is not None and self._pairable(h, c):
                if self._pending is not None:            # one pair at a time, in order
                    out.extend(self._adopt())
                self._start_pair(h, c, wants)
                if not c.used or f.stamp >= self._pending.effective:
                    out.extend(self._adopt())
                if not c.used:
                    co = self._cross_output(c, wants)
                    if co is not None:
                        out.append(co)
            elif c is not None:
                self.counts["pairs_refused"] += 1
            if self.any_angle:
                out.extend(self._angled_output(h, wants))
            return out
        # a cross frame
        prev = self._cross
        if prev is not None and not prev.used:
            self.counts["held_dropped"] += 1
        self._cross = h
        p = self._parallel
        if p is not None and not p.used and self._pairable(p, h):
            # the parallel frame came first (a bag starting on it, or the 'list' mode order):
            # this frame is the pair's own cross frame and gets the pair's state
            if self._pending is not None:
                out.extend(self._adopt())
            self._start_pair(p, h, wants)
            out.extend(self._adopt())
        if self._pending is not None and not self._has_state_for(h.geometry):
            out.extend(self._adopt())                    # no older state to use meanwhile
        if (self._has_state_for(h.geometry) or self.publish_without_state
                or not self.method.needs_state):
            co = self._cross_output(h, wants)
            if co is not None:
                out.append(co)
        return out


def warm_up_frames(settings: Settings, width: int = 32,
                   height: int = 24) -> List[DecodedTaps]:
    """A small synthetic sequence that takes a core through every step of a stream: a
    cross frame at rest (held), a parallel frame (the pair: a state), a frame at 45 deg
    while the stage moves (the angle correction), another cross frame. The taps are a plain phasor
    model (a target at 0.8 m with backscatter) plus a fixed pseudo-random noise; the numbers
    do not matter, only the code paths and dtypes (the processing node runs it through a
    throwaway core before subscribing: its ``warm_up``)."""
    fmod = float(settings.frequencies_hz[0]) if settings.frequencies_hz else 80e6
    rng = np.random.default_rng(0)
    K = np.array([[0.9 * width, 0, width / 2], [0, 0.9 * width, height / 2], [0, 0, 1.0]])
    phi = 4 * np.pi * fmod * 0.8 / 299792458.0
    shifts = np.arange(4) * np.pi / 2
    out = []
    for n, (kind, angle, moving, amp) in enumerate((("cross", 90.0, False, 200.0),
                                                     ("parallel", 0.0, False, 450.0),
                                                     ("angled", 45.0, True, 325.0),
                                                     ("cross", 90.0, False, 200.0))):
        taps = 600.0 + amp * np.cos(phi - shifts)[:, None, None] \
            + 10.0 * rng.standard_normal((4, height, width))
        out.append(DecodedTaps(stamp=1.0 + 0.5 * n, seq_id=n, kind=kind, angle_deg=angle,
                               taps=np.clip(taps, 0, 4095).astype(np.uint16),
                               ambient=np.full((height, width), 200, np.uint16),
                               tap_order=[0, 1, 2, 3], fmod_hz=fmod, K=K, dist=None,
                               light_offset_m=np.array([0.02, 0.0, 0.0]),
                               saturation_dn=4095.0, moving=moving))
    return out


def _single(ctx: MethodContext) -> MethodContext:
    """A multi-frequency method's context for one pair (its ``pair``): the state's."""
    return dataclasses.replace(ctx, frequency_pairs={ctx.geometry.fmod_hz: ctx.pair},
                               frequency_geometries={ctx.geometry.fmod_hz: ctx.geometry})


def _images(out: MethodOutput, wants: List[str]) -> Dict[str, np.ndarray]:
    """The images of a method's output that are asked for (and that it gives)."""
    found = {"depth": out.depth, "amplitude": out.amplitude, "confidence": out.confidence,
             "flags": out.flags, "backscatter_amplitude": out.images.get("backscatter_amplitude"),
             "backscatter_phase": out.images.get("backscatter_phase")}
    return {k: np.asarray(found[k]) for k in wants if found[k] is not None}
