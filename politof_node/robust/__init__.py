"""Descattering that holds up on realistic fog and real sensor noise (docs/REALISTIC_FOG.md).

``core``: :class:`RobustSettings`, the fog-presence test, weighted and truncated sigma,
:class:`RobustDescatterer`, :func:`robust_settings_for` (the options for a calibration);
``calibrate``: the forward-scatter delay table and the calibration that produces it (the
ablation and timing tools are in :mod:`politof_node.cli`).
Importing the package registers the ``robust*`` methods.
"""
from . import registry  # noqa: F401  (registers the robust methods)
from .core import (RobustDescatterer, RobustSettings, RobustState, estimate_state_robust,
                   fog_presence, forward_delay_of, robust_settings_for, truncated_sigma,
                   weighted_median)

__all__ = ["RobustDescatterer", "RobustSettings", "RobustState", "estimate_state_robust",
           "fog_presence", "forward_delay_of", "robust_settings_for", "truncated_sigma",
           "weighted_median"]
