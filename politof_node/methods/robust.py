"""The robust estimator as methods (``politof evaluate --methods robust,...``;
docs/REALISTIC_FOG.md).

``robust`` runs the estimator with :func:`~politof_node.estimator.robust_settings_for` of the
context's calibration: the :class:`~politof_node.estimator.RobustSettings` defaults, with
``k0_in_fog`` and the forward-delay table from the calibration's fields (``k0_in_fog``,
``forward_delay_coeffs_m``, ``forward_delay_tau_max``, i.e. the file given to ``politof
evaluate/process --config``), then the options given to :func:`~.registry.get_method` (a
mapping of RobustSettings fields). Each ``robust-*`` variant changes one option, for
ablations (``robust-no-delay`` goes without the delay table whatever the calibration holds;
``robust-glow`` adds the glow removal with the Monte Carlo's PSF).
Options are passed, never process-wide: two methods built with different options do not
affect each other.
"""
from __future__ import annotations

from typing import Dict, Optional

from ..config import Calibration
from ..estimator import RobustSettings, robust_settings_for
from ..estimator.glow import MONTE_CARLO_PSF
from .builtin import EstimatorMethod
from .registry import MethodContext, MethodOutput, register_method

#: variant name -> (what it changes, its options)
VARIANTS: Dict[str, tuple] = {
    "robust": ("the measured best options", {}),
    "robust-no-fog-test": ("without the fog-presence test", {"fog_test": False}),
    "robust-unweighted-sigma": ("plain sigma median", {"weighted_sigma": False}),
    "robust-untruncated-sigma": ("sigma from integrals to the back wall",
                                 {"truncate_sigma": False}),
    "robust-box": ("box average of A instead of the guided filter", {"regularization": "box"}),
    "robust-truncation": ("backscatter integrals ending at the estimated target (2 passes)",
                          {"truncate_iterations": 1}),
    "robust-no-delay": ("without the forward-delay correction", {"forward_delay": None}),
    "robust-glow": ("with the glow removal of the Monte Carlo's PSF (MONTE_CARLO_PSF)",
                    {"glow": MONTE_CARLO_PSF}),
}


class RobustMethod(EstimatorMethod):
    """The estimator with robust options: ``overrides`` (RobustSettings fields) on top of
    what the context's calibration gives, or exactly ``settings`` when given."""

    def __init__(self, name: str, description: str, overrides: Optional[dict] = None,
                 settings: Optional[RobustSettings] = None):
        super().__init__(name, description)
        self.overrides = dict(overrides or {})
        self.settings = settings
        robust_settings_for(Calibration(), self.overrides)     # a bad option fails here

    def robust_options(self, calib: Calibration) -> RobustSettings:
        if self.settings is not None:
            return self.settings
        return robust_settings_for(calib, self.overrides)


def run_robust(ctx: MethodContext, rs: RobustSettings) -> MethodOutput:
    """The robust estimator with exactly the options ``rs`` on a method context (a cached
    state in ``ctx.state`` is used as it is)."""
    return RobustMethod("robust", "robust descattering with given options", settings=rs)(ctx)


def _factory(name: str, description: str, overrides: dict):
    def factory(options: Optional[dict]) -> RobustMethod:
        return RobustMethod(name, description, {**overrides, **(options or {})})
    return factory


for _name, (_what, _ov) in VARIANTS.items():
    _desc = f"robust descattering (docs/REALISTIC_FOG.md): {_what}"
    register_method(_name, _desc, _factory(_name, _desc, _ov))
