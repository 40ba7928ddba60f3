"""Device URLs: one parser shared by every device layer (:mod:`.registry` opens them).

A URL chooses the transport, as ``serial_for_url`` does in pyserial, so callers need no
``if sim:``.  Examples::

    sim://stage?world=default&time_scale=20   -> ("sim", "stage", {"world": "default", ...})
    serial:///dev/ttyUSB0                     -> ("serial", "/dev/ttyUSB0", {})
    serial://55000123                         -> ("serial", "55000123", {})
    usb://1209:0001/PTOF0001                  -> ("usb", "1209:0001/PTOF0001", {})

The location is the URL's netloc followed by its path, so both ``serial:///dev/x`` (empty
netloc) and ``serial://55000123`` (netloc only) give what the user meant.
"""
from __future__ import annotations

from typing import Dict, Mapping, NamedTuple, Optional
from urllib.parse import parse_qsl, unquote, urlsplit

from ..parse import parse_bool


class DeviceURL(NamedTuple):
    """A parsed device URL; unpacks as ``scheme, location, query``."""
    scheme: str
    location: str
    query: Dict[str, str]


def parse_url(url: str) -> DeviceURL:
    """Split ``scheme://netloc/path?k=v&...`` into (scheme, location, query dict).

    ``scheme`` is lower-cased; ``location`` is the percent-decoded netloc + path; a repeated
    query key keeps its last value.  Raises ValueError when there is no ``scheme://``."""
    if not isinstance(url, str) or "://" not in url:
        raise ValueError(f"not a device URL (expected scheme://...): {url!r}")
    parts = urlsplit(url)
    if not parts.scheme:
        raise ValueError(f"device URL without a scheme: {url!r}")
    query = dict(parse_qsl(parts.query, keep_blank_values=True))
    return DeviceURL(parts.scheme.lower(), unquote(parts.netloc + parts.path), query)


def query_float(query: Mapping[str, str], key: str, default: Optional[float] = None) -> Optional[float]:
    """``key`` as a float, or ``default`` when absent; ValueError names the key when bad."""
    if key not in query:
        return default
    try:
        return float(query[key])
    except ValueError:
        raise ValueError(f"URL parameter {key}={query[key]!r} is not a number") from None


def query_int(query: Mapping[str, str], key: str, default: Optional[int] = None) -> Optional[int]:
    """``key`` as an int (decimal or 0x hex), or ``default`` when absent."""
    if key not in query:
        return default
    try:
        return int(query[key], 0)
    except ValueError:
        raise ValueError(f"URL parameter {key}={query[key]!r} is not an integer") from None


def query_bool(query: Mapping[str, str], key: str, default: Optional[bool] = None) -> Optional[bool]:
    """``key`` as a bool (:func:`politof_node.parse.parse_bool`; a bare ``?key`` is true)."""
    if key not in query:
        return default
    if not query[key].strip():
        return True
    try:
        return parse_bool(query[key])
    except ValueError:
        raise ValueError(f"URL parameter {key}={query[key]!r} is not a boolean") from None


def query_value(query: Mapping[str, str], key: str, kind: type):
    """``query[key]`` as ``kind`` (float, int, bool; anything else: the text as given)."""
    if kind is bool:
        return query_bool(query, key)
    if kind is int:
        return query_int(query, key)
    if kind is float:
        return query_float(query, key)
    return query[key]


__all__ = ["DeviceURL", "parse_url", "query_float", "query_int", "query_bool", "query_value"]
