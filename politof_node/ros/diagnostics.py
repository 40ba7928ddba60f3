"""Small thread-safe meters for the nodes' /diagnostics: rates, latencies, counters.

They take times as plain floats (wall-clock seconds from ``time.monotonic()`` by default),
so they work the same under ``use_sim_time`` and can be tested without ROS; the nodes fill
``diagnostic_updater`` tasks from :meth:`RateMeter.rate_hz`, :meth:`Window.percentile` and
:class:`Counts` (:mod:`politof_node.counters`, imported here for the nodes).
"""
from __future__ import annotations

import collections
import threading
import time
from typing import Deque, Optional

import numpy as np

from ..counters import Counts  # noqa: F401

OK, WARN, ERROR, STALE = 0, 1, 2, 3


def start_updater(updater, stop: threading.Event, period_s: float = 0.25) -> threading.Thread:
    """Call ``updater.update()`` (a ``diagnostic_updater.Updater``) every ``period_s`` [s] in a
    daemon thread until ``stop`` is set. An update that raises is dropped: it happens when the
    node publishes while rospy shuts its publishers down, and diagnostics must never take a
    node down."""
    def loop():
        while not stop.wait(period_s):
            try:
                updater.update()
            except Exception:  # publishing during shutdown
                pass
    t = threading.Thread(target=loop, name="diagnostics", daemon=True)
    t.start()
    return t


class RateMeter:
    """Events per second over the last ``window_s`` seconds."""

    def __init__(self, window_s: float = 5.0):
        self.window_s = float(window_s)
        self._t: Deque[float] = collections.deque()
        self._lock = threading.Lock()
        self.total = 0

    def tick(self, t: Optional[float] = None) -> None:
        t = time.monotonic() if t is None else t
        with self._lock:
            self._t.append(t)
            self.total += 1
            self._trim(t)

    def _trim(self, now: float) -> None:
        while self._t and self._t[0] < now - self.window_s:
            self._t.popleft()

    def rate_hz(self, now: Optional[float] = None) -> float:
        now = time.monotonic() if now is None else now
        with self._lock:
            self._trim(now)
            n = len(self._t)
            if n < 2:
                return 0.0
            span = max(now - self._t[0], self._t[-1] - self._t[0])
            return (n - 1) / span if span > 0 else 0.0


class Window:
    """The last ``size`` values of a quantity (latencies [s], processing times [s])."""

    def __init__(self, size: int = 500):
        self._v: Deque[float] = collections.deque(maxlen=int(size))
        self._lock = threading.Lock()

    def add(self, v: float) -> None:
        with self._lock:
            self._v.append(float(v))

    def percentile(self, q: float) -> float:
        with self._lock:
            return float(np.percentile(self._v, q)) if self._v else float("nan")

    def mean(self) -> float:
        with self._lock:
            return float(np.mean(self._v)) if self._v else float("nan")

    def __len__(self) -> int:
        return len(self._v)


def fmt(v: float, digits: int = 3) -> str:
    """A diagnostics value as text ('nan' stays 'nan')."""
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


class GcPauses:
    """Pauses of Python's cyclic garbage collector in this process, by generation.

    A full (generation 2) collection walks every object the interpreter holds, about 30-50 ms
    with rospy, numpy and OpenCV loaded, during which no thread of the node runs; the
    diagnostics report how many there were and how long they took, so that a latency spike
    can be told apart from one. The callback keeps no locks (a collection can start inside
    any allocation, also while a lock is held).
    """

    def __init__(self, size: int = 200):
        import gc
        self.count = [0, 0, 0]
        self.last_ms: Deque[float] = collections.deque(maxlen=int(size))   # generation 2
        self.max_ms = [0.0, 0.0, 0.0]
        self._t0 = 0.0
        self._gc = gc
        gc.callbacks.append(self._cb)

    def _cb(self, phase, info) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        ms = 1000.0 * (time.perf_counter() - self._t0)
        g = int(info.get("generation", 0))
        self.count[g] += 1
        if ms > self.max_ms[g]:
            self.max_ms[g] = ms
        if g == 2:
            self.last_ms.append(ms)

    def close(self) -> None:
        try:
            self._gc.callbacks.remove(self._cb)
        except ValueError:
            pass


def open_timing_log(path: str, header: str):
    """A node's per-frame timing log (CSV, appended to, line-buffered in 64 KiB), its
    ``header`` written when the file is new; None without ``path``. A path that cannot be
    opened is a :class:`~politof_node.config.ConfigError`, named."""
    from ..config import ConfigError
    if not path:
        return None
    try:
        f = open(path, "a", buffering=1 << 16)
    except OSError as e:
        raise ConfigError(f"timing_log: cannot open {path!r}: {e}") from e
    if f.tell() == 0:
        f.write(header + "\n")
    return f
