"""Device URLs to drivers: one table from (device kind, URL scheme) to an opener.

    from politof_node.devices.registry import open_sensor, open_stage
    stage = open_stage("sim://stage?world=w&time_scale=20")         # a K10CR1 on an emulator
    camera = open_sensor("usb://1209:0001/PTOF0001", SensorConfig())   # an MLX75027Sensor

A URL chooses the transport, as ``serial_for_url`` does in pyserial.  Each backend module
lists its schemes (``URL_SCHEMES``: scheme -> opener): the stage driver ``serial://``
(:mod:`.stage`), the sensor driver ``usb://`` (:mod:`.mlx_driver`), the emulators ``sim://``
for both (:mod:`.emulators.backends`).  This module gathers them, so that no driver and no
node asks which scheme it was given; another transport is one :func:`register` call.  An
opener is called as ``opener(url, location, query, config, **options)`` (the URL, its
location and query from :func:`~.urls.parse_url`) and returns the open device.

Errors of opening name the device kind and the URL (:class:`~.errors.DeviceError`).
"""
from __future__ import annotations

from typing import Callable, Dict, List, Mapping, NamedTuple, Optional, Tuple

from . import mlx_driver, stage
from .emulators import backends as emulated
from .errors import DeviceError, DeviceNotFound
from .mlx75027 import SensorConfig
from .mlx_driver import MLX75027Sensor
from .stage import K10CR1, StageConfig
from .urls import DeviceURL, parse_url, query_bool

KINDS = ("stage", "sensor")


class Backend(NamedTuple):
    """An opener and whether the device behind it is emulated (has fault injection)."""
    open: Callable
    emulated: bool


_BACKENDS: Dict[Tuple[str, str], Backend] = {}


def register(kind: str, schemes: Mapping[str, Callable], emulated: bool = False) -> None:
    """Open ``kind`` ("stage" or "sensor") URLs of each scheme with its opener."""
    if kind not in KINDS:
        raise ValueError(f"device kind {kind!r}: one of {', '.join(KINDS)}")
    for scheme, opener in schemes.items():
        _BACKENDS[(kind, scheme.lower())] = Backend(opener, emulated)


register("stage", stage.URL_SCHEMES)
register("sensor", mlx_driver.URL_SCHEMES)
register("stage", emulated.STAGE_URL_SCHEMES, emulated=True)
register("sensor", emulated.SENSOR_URL_SCHEMES, emulated=True)


def schemes(kind: str) -> List[str]:
    """The URL schemes ``kind`` devices can be opened with, sorted."""
    return sorted(s for k, s in _BACKENDS if k == kind)


def _backend(kind: str, url: str, scheme: str) -> Backend:
    b = _BACKENDS.get((kind, scheme))
    if b is None:
        raise DeviceNotFound(f"no {kind} transport for scheme {scheme!r} (have "
                             f"{', '.join(s + '://' for s in schemes(kind))})",
                             device=kind, url=url)
    return b


def is_emulated(kind: str, url: str) -> bool:
    """True when ``url`` opens an emulator (whose faults can be injected)."""
    return _backend(kind, url, parse_url(url).scheme).emulated


def _open(kind: str, url: str, parts: DeviceURL, config, options):
    b = _backend(kind, url, parts.scheme)
    try:
        return b.open(url, parts.location, parts.query, config, **options)
    except DeviceError as e:
        e.named(kind, url)
        raise


def open_stage(url: str, config: Optional[StageConfig] = None, **overrides) -> K10CR1:
    """Open the rotation stage at ``url``.

    Any :class:`~.stage.StageConfig` field may be given in the query or as a keyword;
    ``home=1`` homes the stage after opening.  Raises DeviceNotFound for an unknown scheme
    or device, ValueError for an unknown parameter or a string that is not a URL."""
    parts = parse_url(url)
    query = dict(parts.query)
    do_home = query_bool(query, "home", False)
    query.pop("home", None)
    st = _open("stage", url, parts._replace(query=query), config, overrides)
    if do_home:
        try:
            st.home()
        except BaseException:
            st.close()
            raise
    return st


def open_sensor(url: str, config: Optional[SensorConfig] = None,
                **options) -> MLX75027Sensor:
    """Open the camera at ``url`` and configure it with ``config``.

    ``options`` go to :class:`~.mlx_driver.MLX75027Sensor` (``retries``,
    ``auto_reconnect``, ``reconnect_timeout_s``, ``capture_timeout_s``, ``clock``,
    ``sleep``). Raises DeviceNotFound if no device matches, LimitError for a bad
    parameter."""
    return _open("sensor", url, parse_url(url), config, options)


_OPENERS = {"stage": open_stage, "sensor": open_sensor}


def open_device(kind: str, url: str, config=None, **options):
    """:func:`open_stage` or :func:`open_sensor` by ``kind``."""
    if kind not in _OPENERS:
        raise ValueError(f"device kind {kind!r}: one of {', '.join(KINDS)}")
    return _OPENERS[kind](url, config, **options)


__all__ = ["KINDS", "Backend", "register", "schemes", "is_emulated", "open_stage",
           "open_sensor", "open_device"]
