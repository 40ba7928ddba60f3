"""The estimator (``polarimetric``) and conventional ToF (``cross``, ``parallel``,
``conventional``) as methods.

:class:`EstimatorMethod` is the estimator's two steps (:mod:`politof_node.estimator`):
:meth:`~EstimatorMethod.estimate` the scattering state of a pair, and
:meth:`~EstimatorMethod.descatter` a cross frame with a
:class:`~politof_node.estimator.Descatterer` armed with that state, kept between frames (the
per-state work, psi and R per pixel, costs several frames' worth); the robust variants
(:mod:`.robust`) are the same class with options.
"""
from __future__ import annotations

import threading
from typing import List, Optional

import numpy as np

from ..config import ConfigError
from ..estimator import (DescatterResult, Descatterer, RobustDescatterer, ScatteringState,
                         estimate_state, estimate_state_robust)
from ..phasor import Frame
from .registry import Method, MethodContext, MethodOutput, register, register_method


def result_output(res: DescatterResult, state: Optional[ScatteringState]) -> MethodOutput:
    """The :class:`MethodOutput` of a descattered frame: the backscatter images and, with a
    state that has one, its sigma map."""
    images = {"backscatter_amplitude": res.backscatter_amplitude,
              "backscatter_phase": res.backscatter_phase}
    if state is not None and state.sigma_map is not None:
        images["sigma"] = state.sigma_map.astype(np.float32)
    return MethodOutput(depth=res.depth, confidence=res.confidence, amplitude=res.amplitude,
                        flags=res.flags, state=state, images=images)


class EstimatorMethod(Method):
    """The estimator as a method: the plain one, or with the robust options that
    :meth:`robust_options` gives for a calibration (None: the plain estimator).

    The descatterers armed for the last two (geometry, calibration, settings, state) are
    kept, so that frame after frame with one state costs no per-state work, and a state
    prepared in another thread (:meth:`prepare`) does not disturb the frames descattered
    with the previous one meanwhile.
    """

    _KEEP = 2
    needs_state = True

    def __init__(self, name: str, description: str):
        super().__init__(name, description)
        self._armed: List[tuple] = []
        self._lock = threading.Lock()

    def estimate(self, ctx: MethodContext) -> ScatteringState:
        par = ctx.parallel(self.name)
        rs = self.robust_options(ctx.calib)
        if rs is None:
            return estimate_state(par, ctx.pair.cross, ctx.geometry, ctx.calib, ctx.settings,
                                  stamp=ctx.stamp, fog_test=True)
        return estimate_state_robust(par, ctx.pair.cross, ctx.geometry, ctx.calib,
                                     ctx.settings, rs, stamp=ctx.stamp)

    def descatterer(self, ctx: MethodContext, state: Optional[ScatteringState]) -> Descatterer:
        """The descatterer for the context's setup armed with ``state`` (kept, see above)."""
        def same(e):
            return (e[0] is ctx.geometry and e[3] is state and e[1] == ctx.calib
                    and e[2] == ctx.settings)
        with self._lock:
            for e in self._armed:
                if same(e):
                    return e[4]
        rs = self.robust_options(ctx.calib)
        d = (Descatterer(ctx.geometry, ctx.calib, ctx.settings) if rs is None
             else RobustDescatterer(ctx.geometry, ctx.calib, ctx.settings, rs))
        d.set_state(state)
        with self._lock:
            self._armed = [(ctx.geometry, ctx.calib, ctx.settings, state, d)] \
                + self._armed[:self._KEEP - 1]
        return d

    def prepare(self, ctx: MethodContext, state: Optional[ScatteringState]) -> None:
        self.descatterer(ctx, state)

    def _descatter(self, ctx: MethodContext, state: Optional[ScatteringState],
                   confidence: bool) -> MethodOutput:
        d = self.descatterer(ctx, state)
        return result_output(d.descatter(ctx.pair.cross, confidence=confidence), state)


POLARIMETRIC = ("the seed paper's estimator: cross frame minus modelled unpolarized "
                "backscatter (METHOD.md)")


def _polarimetric(options: Optional[dict]) -> Method:
    if options:
        raise ConfigError(f"method 'polarimetric' takes no options, got {sorted(options)}; "
                          "the robust options apply to 'robust' and its variants")
    return EstimatorMethod("polarimetric", POLARIMETRIC)


register_method("polarimetric", POLARIMETRIC, _polarimetric)


def _plain(frame: Frame, ctx: MethodContext) -> MethodOutput:
    res = Descatterer(ctx.geometry, ctx.calib, ctx.settings).descatter(frame, remove=False)
    return MethodOutput(depth=res.depth, confidence=res.confidence, amplitude=res.amplitude,
                        flags=res.flags)


@register("cross", "conventional ToF through crossed polarizers (no descattering)")
def cross(ctx: MethodContext) -> MethodOutput:
    return _plain(ctx.pair.cross, ctx)


@register("parallel", "conventional ToF through parallel polarizers")
def parallel(ctx: MethodContext) -> MethodOutput:
    return _plain(ctx.parallel("parallel"), ctx)


@register("conventional", "conventional ToF without a detector polarizer "
                          "(sum of parallel and cross)")
def conventional(ctx: MethodContext) -> MethodOutput:
    par = ctx.parallel("conventional")
    c = ctx.pair.cross
    return _plain(Frame(z=par.z + c.z, s=par.s + c.s, saturated=par.saturated | c.saturated), ctx)
