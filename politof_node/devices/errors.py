"""One exception tree for every device, so callers catch by meaning, not by transport.

Every error knows which device raised it once that is known: ``device`` ("stage" or
"sensor") and ``url`` (the URL it was opened with), and its message then starts with them
("stage sim://stage?world=camera: K10CR1 move did not finish ...").  The drivers name their
own errors (:func:`names_device_errors`); :func:`politof_node.devices.registry.open_device`
names the errors of opening."""
from __future__ import annotations

import functools
import inspect
from typing import Optional


class DeviceError(Exception):
    """Base of every device error; ``device`` and ``url`` name the device (None: unknown)."""

    def __init__(self, *args, device: Optional[str] = None, url: Optional[str] = None):
        super().__init__(*args)
        self.device = device
        self.url = url

    def named(self, device: str, url: Optional[str] = None) -> "DeviceError":
        """Name the device (kept when already named: the innermost driver knows best)."""
        if self.device is None:
            self.device = device
        if self.url is None and url:
            self.url = url
        return self

    def __str__(self) -> str:
        text = super().__str__()
        if self.device is None:
            return text
        return f"{self.device} {self.url}: {text}" if self.url else f"{self.device}: {text}"


class DeviceNotFound(DeviceError):
    """No device matches the URL, serial number or VID:PID."""


class DeviceTimeout(DeviceError):
    """The device did not answer, or did not finish, within the stated time."""


class DeviceDisconnected(DeviceError):
    """The device went away (unplugged, port closed, USB error 19/ENODEV)."""


class ProtocolError(DeviceError):
    """Bytes that do not form a valid message (bad header, length, checksum, magic)."""


class DeviceFault(DeviceError):
    """The device reported a fault: motion error, stall, error message, sensor fault."""


class LimitError(DeviceError, ValueError):
    """A requested value lies outside the device's documented limits (the limit is named)."""


def _naming(fn):
    """``fn`` (a method of a driver) with its DeviceErrors named after ``self``."""
    if inspect.isgeneratorfunction(fn):
        @functools.wraps(fn)
        def gen(self, *args, **kw):
            try:
                yield from fn(self, *args, **kw)
            except DeviceError as e:
                e.named(self.device_kind, self.url)
                raise
        return gen

    @functools.wraps(fn)
    def call(self, *args, **kw):
        try:
            return fn(self, *args, **kw)
        except DeviceError as e:
            e.named(self.device_kind, self.url)
            raise
    return call


def names_device_errors(cls):
    """Class decorator: every DeviceError leaving a public method or property of ``cls``
    names the device by the instance's ``device_kind`` and ``url`` attributes."""
    for name, member in list(vars(cls).items()):
        if name.startswith("_"):
            continue
        if isinstance(member, property) and member.fget is not None:
            setattr(cls, name, property(_naming(member.fget), member.fset, member.fdel,
                                        member.__doc__))
        elif inspect.isfunction(member):
            setattr(cls, name, _naming(member))
    return cls


__all__ = ["DeviceError", "DeviceNotFound", "DeviceTimeout", "DeviceDisconnected",
           "ProtocolError", "DeviceFault", "LimitError", "names_device_errors"]
