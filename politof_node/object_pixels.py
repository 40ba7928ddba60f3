"""Object pixels: where depth is scored against the geometric truth besides the paper's crop
(docs/REALISTIC_FOG.md section 8).

The chamber's walls, floor, ceiling and back are no target: in a real chamber they are black
and give noise, in the simulator they carry the chamber's own multipath. Object pixels are
the pixels that see one of the scene's objects with enough direct light in the cross frame
(``min_signal`` of the median over the objects' pixels: grazing and shadowed pixels are
out), from the simulator's geometry of the scene, without fog.
"""
from __future__ import annotations

import numpy as np

#: an object pixel's fog-free direct light must be at least this share of the objects' median
MIN_OBJECT_SIGNAL = 0.1


def object_mask(world, fmod_hz: float = 80e6, min_signal: float = MIN_OBJECT_SIGNAL):
    """(H, W) bool object pixels of a simulator world (:class:`politof_node.sim.World` or
    :class:`~politof_node.sim.realistic.RealisticWorld`); its direct target light decides
    the signal (for a realistic world the direct part only, not the Monte Carlo's)."""
    surf = (world.surface_index != 0) & np.isfinite(world.depth_gt)
    if not np.any(surf):
        return surf
    ph = world.expected_phasors(fmod_hz)
    comps = getattr(ph, "components", {})
    direct = comps["direct_unpol"] if "direct_unpol" in comps else ph.s_target_unpol
    return surf & (direct >= min_signal * float(np.median(direct[surf])))


def capture_object_mask(cap, min_signal: float = MIN_OBJECT_SIGNAL):
    """The object pixels of a simulated capture: its scene (metadata ``scene``) rebuilt
    without fog in the simulator's camera of the capture's size. ValueError when the capture
    does not say its scene or its camera is not the simulator's."""
    from .sim import Camera, SensorModel, World
    scene = cap.meta.get("scene")
    if scene is None or not str(scene).lstrip("-").isdigit():
        raise ValueError("object pixels need a simulated capture whose metadata names its "
                         "scene (meta 'scene')")
    H, W = cap.shape
    cam = Camera.default(W, H)
    if not np.allclose(np.asarray(cap.K, np.float64), cam.K, rtol=1e-6, atol=1e-6):
        raise ValueError("object pixels: the capture's camera matrix is not the simulator's "
                         f"for {W}x{H}")
    world = World(int(scene), "none", cam, SensorModel(noise=False), 0)
    f = float(np.atleast_1d(cap.fmod_hz)[-1])
    return object_mask(world, f, min_signal)
