"""The method registry: the types every depth method shares, and methods by name.

A method (:class:`Method`) has two steps, the same for all:

1. :meth:`Method.estimate`: a scattering state from a parallel + cross pair (None for a
   method that keeps no state);
2. :meth:`Method.descatter`: a :class:`MethodOutput` from a cross frame (and whatever else the
   context holds) with a state,

so that a streaming core can estimate a state whenever a pair completes and descatter every
cross frame with it, for any method, without knowing which one it runs. Calling a method on a
context runs both (the state of the context, if it has one, instead of the first). The
``min_confidence`` setting is applied there, after every method's own step
(:func:`apply_min_confidence`), so the streaming core, the CLI and the evaluation share it.
``politof process --method``, ``politof evaluate`` and the processing node's ``method``
parameter all look methods up here (:func:`get_method`), so a method registered once is
available everywhere. This module imports no method: :mod:`politof_node.methods` lists the
modules that register them.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable, Dict, Optional

import numpy as np

from ..capture import Capture
from ..config import Calibration, ConfigError, Settings
from ..estimator.flags import LOW_CONFIDENCE
from ..estimator.state import ScatteringState
from ..geometry import Geometry
from ..phasor import Frame, PolarizerPair, polarizer_pair
from ..sensor_constants import bind


class NeedsParallelFrame(ValueError):
    """The method needs a parallel (or fitted) frame and the context has only a cross frame:
    not a fault, the caller may wait for one."""

    def __init__(self, method: str):
        super().__init__(f"method {method!r} needs a parallel (or fitted) frame besides the "
                         "cross frame; the capture has only a cross frame")
        self.method = method


@dataclass
class MethodContext:
    """What a method works on: ``capture`` (None when the frames come one at a time, as in
    the processing node: only multi-frequency methods need it), the ``pair`` of phasor frames
    at one frequency (``pair.parallel`` may be None), ``geometry``, ``calib``, ``settings``;
    ``state`` a cached scattering state to use instead of estimating one from the pair;
    ``stamp`` [s] of the pair, recorded in an estimated state."""

    capture: Optional[Capture]
    pair: PolarizerPair
    geometry: Geometry
    calib: Calibration
    settings: Settings
    state: Optional[ScatteringState] = None
    stamp: Optional[float] = None

    def parallel(self, method: str) -> Frame:
        """The parallel frame, or :class:`NeedsParallelFrame` naming ``method``."""
        if self.pair.parallel is None:
            raise NeedsParallelFrame(method)
        return self.pair.parallel


@dataclass
class MethodOutput:
    """``depth`` (H, W) float32 [m], NaN where the method gives none; optional
    ``confidence``, ``amplitude`` (H, W); ``flags`` uint8; ``state``; ``images`` extra named
    (H, W) maps (backscatter amplitude/phase, sigma map, ...)."""

    depth: np.ndarray
    confidence: Optional[np.ndarray] = None
    amplitude: Optional[np.ndarray] = None
    flags: Optional[np.ndarray] = None
    state: Optional[ScatteringState] = None
    images: Dict[str, np.ndarray] = field(default_factory=dict)


class Method:
    """A depth method in two steps (module docstring). ``name`` and ``description`` as
    registered."""

    #: whether :meth:`descatter` is the method only with a state (without one it gives
    #: plain cross-polarized ToF): a streaming core then waits for the first state
    needs_state: bool = False

    def __init__(self, name: str, description: str):
        self.name = name
        self.description = description

    def robust_options(self, calib: Calibration):
        """The :class:`~politof_node.estimator.RobustSettings` the method runs with for
        ``calib`` (None: not the robust estimator)."""
        return None

    def estimate(self, ctx: MethodContext) -> Optional[ScatteringState]:
        """The scattering state of the context's pair (stamped ``ctx.stamp``), or None for a
        method without one. :class:`NeedsParallelFrame` when the pair has no parallel frame."""
        return None

    def prepare(self, ctx: MethodContext, state: Optional[ScatteringState]) -> None:
        """Does the per-state work of :meth:`descatter` for ``state`` ahead of the first frame
        (safe to call from another thread while frames are descattered with an older state);
        nothing for methods without such work."""

    def descatter(self, ctx: MethodContext, state: Optional[ScatteringState],
                  confidence: bool = True) -> MethodOutput:
        """The method's output for the context's cross frame with ``state`` (None: no state
        yet), thresholded by ``ctx.settings.min_confidence`` (:func:`apply_min_confidence`).
        ``confidence=False``: the confidence may be left out (None); it is computed all the
        same when the threshold needs it."""
        min_conf = ctx.settings.min_confidence
        out = self._descatter(ctx, state, confidence or min_conf > 0)
        return apply_min_confidence(out, min_conf)

    def _descatter(self, ctx: MethodContext, state: Optional[ScatteringState],
                   confidence: bool) -> MethodOutput:
        """The method's own output (:meth:`descatter` without the threshold)."""
        raise NotImplementedError

    def __call__(self, ctx: MethodContext) -> MethodOutput:
        state = ctx.state if ctx.state is not None else self.estimate(ctx)
        return self.descatter(ctx, state)


class FunctionMethod(Method):
    """A method in one function ``fn(ctx) -> MethodOutput`` (the baselines), which reads the
    state, if it uses one, from ``ctx.state``; ``estimate_fn(ctx)`` its first step (None: the
    method keeps no state)."""

    def __init__(self, name: str, description: str, fn: Callable[[MethodContext], MethodOutput],
                 estimate_fn: Optional[Callable[[MethodContext], ScatteringState]] = None):
        super().__init__(name, description)
        self.fn = fn
        self.estimate_fn = estimate_fn

    def estimate(self, ctx: MethodContext) -> Optional[ScatteringState]:
        return None if self.estimate_fn is None else self.estimate_fn(ctx)

    def _descatter(self, ctx: MethodContext, state: Optional[ScatteringState],
                   confidence: bool) -> MethodOutput:
        return self.fn(dataclasses.replace(ctx, state=state))


def apply_min_confidence(out: MethodOutput, min_confidence: float) -> MethodOutput:
    """``out`` with NaN depth and flag LOW_CONFIDENCE where its confidence is below
    ``min_confidence`` (in [0, 1]; 0: ``out`` itself, untouched). An output without a
    confidence has nothing to threshold: it is returned as it is."""
    if not min_confidence > 0 or out.confidence is None:
        return out
    low = np.asarray(out.confidence) < min_confidence
    depth = np.where(low, np.float32(np.nan), out.depth).astype(np.float32, copy=False)
    flags = np.zeros(low.shape, np.uint8) if out.flags is None else out.flags
    flags = flags | (low.view(np.uint8) * np.uint8(LOW_CONFIDENCE))
    return dataclasses.replace(out, depth=depth, flags=flags)


#: name -> factory(options) of a new :class:`Method` (options: a mapping, or None)
FACTORIES: Dict[str, Callable[[Optional[dict]], Method]] = {}
DESCRIPTIONS: Dict[str, str] = {}


def register_method(name: str, description: str,
                    factory: Callable[[Optional[dict]], Method]) -> None:
    """Make a method available by ``name``: ``factory(options)`` builds an instance."""
    FACTORIES[name] = factory
    DESCRIPTIONS[name] = description


def register(name: str, description: str,
             estimate_fn: Optional[Callable[[MethodContext], ScatteringState]] = None):
    """Decorator: make a one-function method ``fn(ctx) -> MethodOutput`` available by
    ``name`` (:class:`FunctionMethod`; it takes no options)."""
    def deco(fn: Callable[[MethodContext], MethodOutput]):
        def factory(options: Optional[dict]) -> Method:
            if options:
                raise ConfigError(f"method {name!r} takes no options, got {sorted(options)}")
            return FunctionMethod(name, description, fn, estimate_fn)
        register_method(name, description, factory)
        return fn
    return deco


def get_method(name: str, options: Optional[dict] = None) -> Method:
    """A new instance of method ``name`` (its own caches) with ``options`` (a mapping the
    method validates: the robust estimator's :class:`~politof_node.estimator.RobustSettings`
    fields; other methods take none)."""
    try:
        factory = FACTORIES[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(sorted(FACTORIES))}") from None
    return factory(options)


def available_methods() -> Dict[str, str]:
    """Method name -> description, sorted by name."""
    return dict(sorted(DESCRIPTIONS.items()))


def geometry_for(cap, calib: Calibration, settings: Settings,
                 fmod_hz: Optional[float] = None) -> Geometry:
    """The geometry of a capture (or anything with its ``K``, ``shape``, ``light_offset_m``,
    ``dist``, ``frequencies_hz``) at ``fmod_hz`` (default: its first frequency)."""
    f = float(cap.frequencies_hz[0] if fmod_hz is None else fmod_hz)
    return Geometry.get(cap.K, cap.shape, cap.light_offset_m, f, calib.fog_start,
                        dist=cap.dist, min_depth_m=settings.min_depth_m,
                        max_depth_m=settings.max_depth_m, fog_end=calib.fog_end)


def make_context(cap: Capture, calib: Calibration, settings: Settings,
                 state: Optional[ScatteringState] = None,
                 fmod_hz: Optional[float] = None) -> MethodContext:
    """Context at one frequency (default: the multi-frequency capture's nearest to 80 MHz),
    with the sensor constants of the capture (:func:`politof_node.sensor_constants.bind`:
    the calibration's, else the capture's metadata's, else the defaults)."""
    if fmod_hz is None and cap.multi_frequency:
        fmod_hz = float(cap.frequencies_hz[np.argmin(np.abs(cap.frequencies_hz - 80e6))])
    calib, settings, _ = bind(cap.meta, calib, settings)
    pair = polarizer_pair(cap, calib, fmod_hz)
    f = fmod_hz if fmod_hz is not None else float(cap.frequencies_hz[0])
    return MethodContext(capture=cap, pair=pair, geometry=geometry_for(cap, calib, settings, f),
                         calib=calib, settings=settings, state=state)


def run_method(name: str, cap: Capture, calib: Calibration, settings: Settings,
               state: Optional[ScatteringState] = None,
               options: Optional[dict] = None) -> MethodOutput:
    """Run method ``name`` (with ``options``) on a capture."""
    return get_method(name, options)(make_context(cap, calib, settings, state))
