"""The descattering estimator of the seed paper (METHOD.md sections 2-6) and its robust options
(docs/REALISTIC_FOG.md), in two steps:

1. the scattering state (the decay rate sigma and what follows from it) from one parallel +
   cross pair: :func:`estimate_state`, :func:`estimate_state_robust` (``estimate``), with sigma
   itself from ``sigma``;
2. descattering of any cross-polarized frame with a given state: :class:`Descatterer`,
   :class:`RobustDescatterer` (``descatter``): the unpolarized backscatter phasor
   ``A*exp(1j*psi)`` is removed and the remaining target phase converted to depth.

Only sigma needs the parallel frame, so a state estimated whenever a parallel capture comes in
serves every cross frame in between at the sensor's frame rate.

Modules: ``model`` the closed forms of the decay model and their inversion; ``sigma``
per-pixel and global sigma, the fog-presence test; ``state`` :class:`ScatteringState`;
``options`` :class:`RobustSettings`; ``corrections`` the path corrections (wiggling table,
forward-scatter delay); ``descatter`` the descatterer and its shared tail; ``kernels`` its
fused loops; ``flags`` the pixel flags.
"""
from .corrections import (ForwardDelayCorrection, ForwardDelayTable, WiggleCorrection,
                          apply_wiggle, forward_delay_of)
from .descatter import DescatterResult, Descatterer, Removal, RobustDescatterer
from .estimate import estimate_state, estimate_state_robust
from .flags import (FLAG_NAMES, INVALID, LOW_AMPLITUDE, LOW_CONFIDENCE, MEDIUM_ONLY,
                    NO_BACKSCATTER, NO_MODEL, NO_SIGMA, PHASE_RANGE, SATURATED)
from .options import REGULARIZATIONS, RobustSettings, robust_settings_for
from .sigma import fog_presence, per_pixel_sigma, truncated_sigma, weighted_median
from .state import RobustState, ScatteringState

__all__ = ["FLAG_NAMES", "INVALID", "LOW_AMPLITUDE", "LOW_CONFIDENCE", "MEDIUM_ONLY", "NO_BACKSCATTER", "NO_MODEL",
           "NO_SIGMA", "PHASE_RANGE", "REGULARIZATIONS", "SATURATED", "DescatterResult",
           "Descatterer", "ForwardDelayCorrection", "ForwardDelayTable", "Removal",
           "RobustDescatterer", "RobustSettings", "RobustState", "ScatteringState",
           "WiggleCorrection", "apply_wiggle", "estimate_state", "estimate_state_robust",
           "fog_presence", "forward_delay_of", "per_pixel_sigma", "robust_settings_for",
           "truncated_sigma", "weighted_median"]
