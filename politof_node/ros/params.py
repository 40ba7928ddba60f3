"""rosparam -> config dataclasses, in one place.

Node classes take plain dataclasses (tests build them directly); only the node's ``main()``
calls :func:`config_from_params`, which reads the node's private parameters, coerces them to
the dataclass field types and refuses unknown keys by name (a misspelt parameter in a launch
file is an error, not a silently ignored default).
"""
from __future__ import annotations

import typing
from typing import Any, Iterable, Optional, Type, TypeVar

from ..config import ConfigError, from_dict
from ..parse import parse_bool

T = TypeVar("T")

#: private parameters that belong to ROS libraries, not to a node's config
ROS_OWN_PARAMS = frozenset({"diagnostic_period", "tf_prefix"})


def _coerce(value: Any, type_: Any, name: str) -> Any:
    """``value`` as ``type_`` (float, int, bool, str, list, dict, Optional[...])."""
    origin = typing.get_origin(type_)
    args = typing.get_args(type_)
    if origin is typing.Union and type(None) in args:
        if value is None:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], name) if len(inner) == 1 else value
    try:
        if type_ is float:
            return float(value)
        if type_ is int:
            if isinstance(value, float) and value != int(value):
                raise ValueError
            return int(value)
        if type_ is bool:
            return parse_bool(value)
        if type_ is str:
            return str(value)
        if type_ is list or origin is list:
            if isinstance(value, str):
                value = [x for x in value.replace(",", " ").split() if x]
            if not isinstance(value, (list, tuple)):
                raise ValueError
            if args:
                return [_coerce(v, args[0], name) for v in value]
            return list(value)
        if type_ is dict or origin is dict:
            if not isinstance(value, dict):
                raise ValueError
            return dict(value)
    except (TypeError, ValueError):
        raise ConfigError(f"parameter {name}: {value!r} is not a valid "
                          f"{getattr(type_, '__name__', type_)}") from None
    return value


def config_from_mapping(cls: Type[T], data: Optional[dict], ignore: Iterable[str] = ()) -> T:
    """Dataclass ``cls`` from a mapping of parameter values (coerced to the field types).

    Keys in ``ignore`` (and ROS libraries' own parameters) are skipped; any other key that is
    not a field raises :class:`ConfigError` naming it.
    """
    data = dict(data or {})
    skip = set(ignore) | ROS_OWN_PARAMS
    hints = typing.get_type_hints(cls)
    out = {}
    for k, v in data.items():
        if k in skip:
            continue
        if k in hints:
            out[k] = _coerce(v, hints[k], k)
        else:
            out[k] = v              # from_dict names it as unknown
    return from_dict(cls, out)


def config_from_params(cls: Type[T], namespace: str = "~", ignore: Iterable[str] = ()) -> T:
    """Dataclass ``cls`` from the parameters under ``namespace`` (default: private)."""
    import rospy
    try:
        data = rospy.get_param(namespace, {})
    except KeyError:
        data = {}
    if not isinstance(data, dict):
        data = {}
    return config_from_mapping(cls, data, ignore)

