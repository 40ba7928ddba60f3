"""One shared simulated world behind the emulated devices.

The stage emulator registers the physical angle of its mount here; the sensor emulator asks
for it when it renders a frame, so that rotating the emulated stage changes what the emulated
sensor sees, exactly as with real hardware.  Worlds are named (``sim://...?world=NAME``) so
that two emulated cameras in one process do not share a stage.
"""
from __future__ import annotations

import threading
from typing import Callable, Dict, Optional

from ...sim import World

_LOCK = threading.Lock()
_WORLDS: Dict[str, "SimWorld"] = {}


class SimWorld:
    """The scene, fog and camera of the simulator plus the emulated stage angle.

    ``params`` are the simulator's scene parameters (``scene``, ``fog``, ``width``,
    ``height``, ``seed``); the :class:`politof_node.sim.World` is built lazily on first use.
    ``polarizer_zero_deg`` is the stage angle at which the detector polarizer is parallel to
    the source in this simulated setup (what ``politof calibrate polarizer-zero`` measures).
    """

    def __init__(self, name: str, **params):
        self.name = name
        self.params = dict(params)
        self.polarizer_zero_deg = float(self.params.pop("polarizer_zero_deg", 0.0))
        self._stage_angle: Optional[Callable[[], float]] = None
        self._world = None
        self._lock = threading.Lock()

    # -- stage side ------------------------------------------------------------------------
    def register_stage(self, angle_fn: Optional[Callable[[], float]]) -> None:
        """The stage emulator's physical mount angle [deg] (None: no stage, cross fixed)."""
        self._stage_angle = angle_fn

    def stage_angle_deg(self) -> Optional[float]:
        fn = self._stage_angle
        return None if fn is None else float(fn())

    def polarizer_angle_deg(self) -> float:
        """Detector polarizer angle relative to the source polarizer [deg]."""
        a = self.stage_angle_deg()
        return 90.0 if a is None else a - self.polarizer_zero_deg

    # -- sensor side -----------------------------------------------------------------------
    @property
    def world(self):
        """The simulator's World for this scene (built once, thread-safe)."""
        with self._lock:
            if self._world is None:
                self._world = World.from_params(**self.params)
            return self._world


def get_world(name: str = "default", **params) -> SimWorld:
    """The world called ``name``, created with ``params`` on first use.

    Later calls with different non-empty ``params`` replace the scene (a new ``sim://`` URL
    naming another scene), keeping the registered stage.
    """
    with _LOCK:
        w = _WORLDS.get(name)
        if w is None:
            w = _WORLDS[name] = SimWorld(name, **params)
        elif params and params != dict(w.params, polarizer_zero_deg=w.polarizer_zero_deg) \
                and params != w.params:
            stage = w._stage_angle
            w = _WORLDS[name] = SimWorld(name, **params)
            w._stage_angle = stage
        return w


def reset_worlds() -> None:
    """Forget every world (tests)."""
    with _LOCK:
        _WORLDS.clear()
