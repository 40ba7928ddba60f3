"""The robust estimator in the method registry (``politof evaluate --methods robust,...``).

``robust`` runs :class:`~politof_node.robust.core.RobustDescatterer` with the process-wide
:data:`DEFAULTS` (:class:`RobustSettings` defaults); ``k0_in_fog`` and the forward-delay table
come from the method context's calibration (its fields ``k0_in_fog``,
``forward_delay_coeffs_m``, ``forward_delay_tau_max``, i.e. the file given to ``politof
evaluate/process --config``) unless :data:`DEFAULTS` sets them (:func:`configure`,
:func:`configure_from`). Each ``robust-*`` variant changes one option, for ablations
(``robust-no-delay`` goes without the delay table whatever the calibration holds).
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional

import yaml

from ..config import Calibration, ConfigError, load_calibration
from ..methods import MethodContext, MethodOutput, _require_parallel, register, result_output
from .core import RobustDescatterer, RobustSettings, estimate_state_robust, forward_delay_of

#: options used by the registered methods (``k0_in_fog`` / ``forward_delay`` None: the
#: context's calibration decides)
DEFAULTS = RobustSettings()

#: variant name -> (what it changes, overrides of DEFAULTS)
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
}


def configure(**overrides) -> RobustSettings:
    """Replace fields of :data:`DEFAULTS` (used by every registered robust method); a
    ``k0_in_fog`` or ``forward_delay`` set here wins over the context's calibration."""
    global DEFAULTS
    DEFAULTS = DEFAULTS.with_(**overrides)
    return DEFAULTS


def configure_from(path) -> RobustSettings:
    """Take k0_in_fog and the forward-delay table from a YAML file: a saved
    :class:`~politof_node.robust.calibrate.RobustCalibration`, or a calibration file with the
    :class:`~politof_node.config.Calibration` fields ``k0_in_fog``,
    ``forward_delay_coeffs_m``, ``forward_delay_tau_max``. Alpha stays the calibration's the
    method context is built with: set it there."""
    from .calibrate import RobustCalibration
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    if isinstance(data, dict) and "delay_coeffs_m" in data:
        rc = RobustCalibration.from_dict(data)
        return configure(k0_in_fog=rc.k0_in_fog,
                         forward_delay=rc.delay if rc.delay.coeffs_m else None)
    cal = load_calibration(path)
    return configure(k0_in_fog=cal.k0_in_fog, forward_delay=forward_delay_of(cal))


def settings_for(calib: Calibration, overrides: Optional[dict] = None) -> RobustSettings:
    """What a registered robust method runs with: :data:`DEFAULTS`, with ``k0_in_fog`` and
    ``forward_delay`` from ``calib`` where DEFAULTS leaves them None, then the variant's
    ``overrides``."""
    rs = DEFAULTS
    if rs.k0_in_fog is None and calib.k0_in_fog is not None:
        rs = rs.with_(k0_in_fog=calib.k0_in_fog)
    if rs.forward_delay is None:
        delay = forward_delay_of(calib)
        if delay is not None:
            rs = rs.with_(forward_delay=delay)
    return rs.with_(**(overrides or {}))


def run_robust(ctx: MethodContext, rs: RobustSettings) -> MethodOutput:
    """The robust estimator with exactly the options ``rs`` on a method context (a cached
    state in ``ctx.state`` is used as it is). ``settings_for(ctx.calib)`` gives the options of
    the registered ``robust`` method."""
    state = ctx.state
    if state is None:
        par = _require_parallel(ctx, "robust")
        state = estimate_state_robust(par, ctx.pair.cross, ctx.geometry, ctx.calib,
                                      ctx.settings, rs)
    d = RobustDescatterer(ctx.geometry, ctx.calib, ctx.settings, rs)
    d.set_state(state)
    return result_output(d.descatter(ctx.pair.cross), state)


def _make(name: str, overrides: dict):
    def fn(ctx: MethodContext) -> MethodOutput:
        return run_robust(ctx, settings_for(ctx.calib, overrides))
    fn.__name__ = name.replace("-", "_")
    return fn


for _name, (_what, _ov) in VARIANTS.items():
    register(_name, f"robust descattering (docs/REALISTIC_FOG.md): {_what}")(_make(_name, _ov))
