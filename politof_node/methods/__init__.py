"""Depth methods by name: the estimator and everything it is compared with.

``registry`` holds the types every method shares (:class:`MethodContext`,
:class:`MethodOutput`, :class:`Method` with its two steps, :class:`NeedsParallelFrame`) and
the lookup by name; it imports no method. The modules below register the methods when this
package is imported, in this order:

- ``builtin``: ``polarimetric`` (the estimator), ``cross``, ``parallel``, ``conventional``;
- ``robust``: ``robust`` and its ``robust-*`` variants (docs/REALISTIC_FOG.md);
- ``ranging``: ``range`` and ``cross-mf``, depth over a set of frequencies (docs/RANGE.md);
- ``baselines``: the methods the estimator is compared with (docs/BASELINES.md).
"""
from . import builtin  # noqa: F401  (registers the estimator and conventional ToF)
from . import robust  # noqa: F401  (registers the robust variants)
from . import ranging  # noqa: F401  (registers the multi-frequency methods)
from .baselines import dehaze_depth  # noqa: F401  (registers the baselines)
from .baselines import multifrequency  # noqa: F401
from .baselines import polarization_difference  # noqa: F401
from .baselines import scattering_background  # noqa: F401
from .registry import (DESCRIPTIONS, FACTORIES, FunctionMethod, Method, MethodContext,
                       MethodOutput, NeedsParallelFrame, available_methods, geometry_for,
                       get_method, make_context, register, register_method, run_method)

__all__ = ["DESCRIPTIONS", "FACTORIES", "FunctionMethod", "Method", "MethodContext",
           "MethodOutput", "NeedsParallelFrame", "available_methods", "geometry_for",
           "get_method", "make_context", "register", "register_method", "run_method"]
