"""Depth over a set of modulation frequencies (docs/RANGE.md): ``range`` (the estimator at
every frequency, then unwrapping) and ``cross-mf`` (conventional multi-frequency ToF on the
cross frames with the same unwrapping, no descattering: the baseline).

A context holds the frames of every frequency in ``frequency_pairs`` (the streaming core
groups them) or in its multi-frequency ``capture`` (``politof process``: every frequency the
capture holds). The state is estimated at the highest frequency that has a parallel frame
and serves every frequency (:meth:`~politof_node.estimator.ScatteringState.at_frequency`).
"""
from __future__ import annotations

import threading
from typing import Dict, List, Optional

import numpy as np

from ..config import ConfigError
from ..estimator import ScatteringState, estimate_state
from ..estimator.estimate import estimate_state_nearfield
from ..estimator.multifreq import MultiFrequencyDescatterer, MultiFrequencyResult
from ..phasor import PolarizerPair, polarizer_pair
from .registry import (Method, MethodContext, MethodOutput, NeedsParallelFrame, geometry_for,
                       register_method)


def frequency_pairs(ctx: MethodContext, minimum: int = 2) -> Dict[float, PolarizerPair]:
    """The context's frames by frequency [Hz]: its ``frequency_pairs``, else every frequency
    of its multi-frequency capture; ValueError with fewer than ``minimum``."""
    if ctx.frequency_pairs is not None:
        pairs = dict(ctx.frequency_pairs)
    elif ctx.capture is not None and ctx.capture.multi_frequency:
        pairs = {float(f): polarizer_pair(ctx.capture, ctx.calib.at_frequency(float(f)),
                                          float(f))
                 for f in ctx.capture.frequencies_hz}
    else:
        pairs = {}
    if len(pairs) < minimum:
        raise ValueError(f"multi-frequency depth needs frames at >= {minimum} modulation "
                         f"frequencies; the context has {len(pairs)}")
    return pairs


class MultiFrequencyMethod(Method):
    """``range`` (``remove=True``) or ``cross-mf`` (``remove=False``): a
    :class:`~politof_node.estimator.multifreq.MultiFrequencyDescatterer` per setup (the last
    two kept, armed with their state)."""

    _KEEP = 2

    def __init__(self, name: str, description: str, remove: bool):
        super().__init__(name, description)
        self.remove = remove
        self.needs_state = remove
        self.multi_frequency = True
        self._armed: List[tuple] = []
        self._lock = threading.Lock()

    def _geometries(self, ctx: MethodContext, freqs):
        if ctx.frequency_geometries is not None:
            return {f: ctx.frequency_geometries[f] for f in freqs}
        return {f: geometry_for(ctx.capture, ctx.calib, ctx.settings, f) for f in freqs}

    def estimate(self, ctx: MethodContext) -> Optional[ScatteringState]:
        if not self.remove:
            return None
        pairs = frequency_pairs(ctx, minimum=1)
        with_par = sorted((f for f, p in pairs.items() if p.parallel is not None), reverse=True)
        if not with_par:
            raise NeedsParallelFrame(self.name)
        f = with_par[0]
        g = self._geometries(ctx, [f])[f]
        p = pairs[f]
        calib = ctx.calib.at_frequency(f)
        if calib.nearfield is not None and calib.fog_end is None:
            geos = self._geometries(ctx, with_par)
            others = [(pairs[h].parallel, pairs[h].cross, geos[h], ctx.calib.at_frequency(h))
                      for h in with_par[1:]]
            return estimate_state_nearfield(p.parallel, p.cross, g, calib, ctx.settings,
                                            stamp=ctx.stamp, others=others)
        # the fog-presence test: without fog the state is not valid and every frequency's
        # cross phasor is kept, so the depth is cross-mf's bit for bit
        return estimate_state(p.parallel, p.cross, g, calib, ctx.settings, stamp=ctx.stamp,
                              fog_test=True)

    def descatterer(self, ctx: MethodContext, state: Optional[ScatteringState],
                    freqs) -> MultiFrequencyDescatterer:
        """The multi-frequency descatterer for the context's setup armed with ``state``."""
        geos = self._geometries(ctx, freqs)
        key = tuple(sorted(geos.items()))

        def same(e):
            return (len(e[0]) == len(key) and all(a[0] == b[0] and a[1] is b[1]
                                                  for a, b in zip(e[0], key))
                    and e[3] is state and e[1] == ctx.calib and e[2] == ctx.settings)
        with self._lock:
            for e in self._armed:
                if same(e):
                    return e[4]
        d = MultiFrequencyDescatterer(geos, ctx.calib, ctx.settings)
        d.set_state(state if self.remove else None)
        with self._lock:
            self._armed = [(key, ctx.calib, ctx.settings, state, d)] + self._armed[:self._KEEP - 1]
        return d

    def prepare(self, ctx: MethodContext, state: Optional[ScatteringState]) -> None:
        if self.remove:
            self.descatterer(ctx, state, sorted(frequency_pairs(ctx)))

    def _descatter(self, ctx: MethodContext, state: Optional[ScatteringState],
                   confidence: bool) -> MethodOutput:
        pairs = frequency_pairs(ctx)
        d = self.descatterer(ctx, state, sorted(pairs))
        res = d.descatter({f: p.cross for f, p in pairs.items()}, remove=self.remove,
                          confidence=confidence)
        return mf_output(res, state if self.remove else None)


def mf_output(res: MultiFrequencyResult, state: Optional[ScatteringState]) -> MethodOutput:
    """The :class:`MethodOutput` of a multi-frequency frame: the highest frequency's
    backscatter images, the unwrapped path and the ambiguity mask."""
    top = res.per_frequency[max(res.per_frequency)]
    images = {"backscatter_amplitude": top.backscatter_amplitude,
              "backscatter_phase": top.backscatter_phase,
              "path_m": res.path.astype(np.float32),
              "ambiguous": res.ambiguous.astype(np.float32)}
    return MethodOutput(depth=res.depth, confidence=res.confidence, amplitude=res.amplitude,
                        flags=res.flags, state=state, images=images)


RANGE = ("the estimator at every modulation frequency of the frames, then noise-aware "
         "unwrapping over the set (docs/RANGE.md; needs >= 2 frequencies)")
CROSS_MF = ("conventional multi-frequency ToF on the cross frames, the same unwrapping as "
            "'range', no descattering")


def _factory(name: str, description: str, remove: bool):
    def make(options: Optional[dict]) -> Method:
        if options:
            raise ConfigError(f"method {name!r} takes no options, got {sorted(options)}")
        return MultiFrequencyMethod(name, description, remove)
    return make


register_method("range", RANGE, _factory("range", RANGE, True))
register_method("cross-mf", CROSS_MF, _factory("cross-mf", CROSS_MF, False))
