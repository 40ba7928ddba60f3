"""Live tuning of the processing node (dynamic_reconfigure, ``cfg/Processing.cfg``), without
ROS.

The options users tune on the robot: the depth ``method`` and the estimator settings in
:data:`TUNABLE_SETTINGS`. A change is checked as a whole before the node uses it: the
settings must make a valid :class:`~politof_node.config.Settings` (finite numbers,
``min_depth_m < max_depth_m``, an integer smoothing radius >= 0, a positive confidence
tolerance, a non-negative amplitude threshold, a confidence threshold in [0, 1]); an unknown method is refused by the core
that would run it (the node builds it before accepting the change). A refused change raises
:class:`~politof_node.config.ConfigError` naming the parameter and the reason.
"""
from __future__ import annotations

import dataclasses
from typing import Mapping, Tuple

from ..config import ConfigError, Settings

#: Settings fields tunable live, beside ``method`` (the names of cfg/Processing.cfg):
#: radius [px] of the backscatter amplitude average, valid depth range [m], the cross
#: amplitude [DN] below which a pixel is invalid, the depth deviation [m] at which the
#: confidence is 0.5, the confidence [0, 1] below which a pixel gets no depth
TUNABLE_SETTINGS = ("backscatter_smoothing_px", "min_depth_m", "max_depth_m",
                    "min_amplitude_dn", "confidence_tolerance_m", "min_confidence")
#: every parameter of cfg/Processing.cfg
TUNABLE = ("method",) + TUNABLE_SETTINGS


#: the type of each parameter (cfg/Processing.cfg: str_t, int_t, double_t)
TYPES = {"method": str, "backscatter_smoothing_px": int, "min_depth_m": float,
         "max_depth_m": float, "min_amplitude_dn": float, "confidence_tolerance_m": float,
         "min_confidence": float}


def coerce(name: str, value):
    """``value`` of parameter ``name`` as its type (a value set on the parameter server by
    hand, before the node starts); raises ConfigError if it is not one."""
    t = TYPES[name]
    if t is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: {value!r} is not a string")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name}: {value!r} is not a number")
    if t is int:
        if value != int(value):
            raise ConfigError(f"{name}: {value!r} is not an integer")
        return int(value)
    return float(value)


def current(method: str, settings: Settings) -> dict:
    """The tunable parameters' values of a node running ``method`` with ``settings``."""
    return {"method": method, **{k: getattr(settings, k) for k in TUNABLE_SETTINGS}}


def tuned(method: str, settings: Settings, request: Mapping) -> Tuple[str, Settings]:
    """(method, settings) with the tunable values in ``request`` applied (other keys, such
    as dynamic_reconfigure's ``groups``, are ignored); raises ConfigError if they are not
    valid together."""
    new_method = str(request.get("method", method)).strip()
    if not new_method:
        raise ConfigError("method: must not be empty")
    changes = {k: request[k] for k in TUNABLE_SETTINGS if k in request}
    if "backscatter_smoothing_px" in changes:
        px = changes["backscatter_smoothing_px"]
        if isinstance(px, float) and px.is_integer():
            changes["backscatter_smoothing_px"] = int(px)
    try:            # Settings checks the values together
        new_settings = dataclasses.replace(settings, **changes)
    except TypeError as e:
        raise ConfigError(str(e)) from None
    return new_method, new_settings
