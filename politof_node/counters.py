"""Named event counters, thread-safe: errors by device and type, malformed messages by
reason.  ROS-free, so the device rig and the nodes' diagnostics share them."""
from __future__ import annotations

import collections
import threading
from typing import Dict, Iterable


class Counts:
    """Named counters (e.g. malformed messages by reason) with a change detector."""

    def __init__(self, names: Iterable[str] = ()):
        self._c: Dict[str, int] = collections.OrderedDict((n, 0) for n in names)
        self._lock = threading.Lock()
        self._reported = 0

    def inc(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._c[name] = self._c.get(name, 0) + n

    def snapshot(self) -> Dict[str, int]:
        with self._lock:
            return dict(self._c)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._c.values())

    def new_since_last_report(self) -> int:
        """How many were counted since the previous call (for WARN while they keep coming)."""
        with self._lock:
            t = sum(self._c.values())
            d = t - self._reported
            self._reported = t
            return d


__all__ = ["Counts"]
