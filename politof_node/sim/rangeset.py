"""Capture sets of the open scenes (corridor, road) at the named visibilities, with the
ground truth a range benchmark needs (``politof simulate-range``).

    from politof_node.sim.rangeset import write_range_set, truth_path
    paths = write_range_set("data/range", size=(320, 240))   # corridor/road x clear..vis4
    truth = GroundTruth.load(truth_path(paths[0]))

Each capture ``SCENE_FOG.npz`` (capture format, F frequencies x cross + parallel) has its
:class:`~politof_node.sim.world.GroundTruth` in ``truth/SCENE_FOG.npz`` (a subdirectory, so
that tools reading a directory's captures do not meet it).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable, List, Optional, Sequence, Tuple

from ..capture import save_capture
from ..frequencies import DEFAULT_FREQUENCY_SET_HZ
from .fog import VISIBILITIES_M
from .geometry import OPEN_SCENES
from .sensor import SensorModel
from .world import Camera, World

#: the open scenes' capture sets: scenes and fogs by default
RANGE_SCENES: Tuple[str, ...] = tuple(OPEN_SCENES)
RANGE_FOGS: Tuple[str, ...] = tuple(VISIBILITIES_M)


def truth_path(capture_path) -> Path:
    """Where :func:`write_range_set` keeps the ground truth of a capture."""
    p = Path(capture_path)
    return p.parent / "truth" / p.name


def range_world(scene: str, fog: str, size: Tuple[int, int] = (320, 240), seed: int = 0,
                noise: bool = True) -> World:
    """The World of open scene ``scene`` in fog ``fog`` (a name of VISIBILITIES_M or a
    sigma_t [1/m]) at ``size`` (W, H)."""
    return World(scene, fog, Camera.default(int(size[0]), int(size[1])),
                 SensorModel(noise=bool(noise)), int(seed))


def write_range_set(out_dir, scenes: Iterable[str] = RANGE_SCENES,
                    fogs: Sequence[str] = RANGE_FOGS, size: Tuple[int, int] = (320, 240),
                    fmod_hz: Sequence[float] = DEFAULT_FREQUENCY_SET_HZ,
                    angles_deg: Sequence[float] = (90.0, 0.0), seed: int = 0,
                    noise: bool = True, progress: Optional[Callable] = None) -> List[Path]:
    """Write ``SCENE_FOG.npz`` captures (taps (F, A, 4, H, W)) and their truths for every
    scene x fog into ``out_dir``; the capture of scene i (in :data:`RANGE_SCENES` order),
    fog j has the seed ``seed + 1000 i + j``. Returns the capture paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    freqs = [float(f) for f in fmod_hz]
    jobs = [(s, f) for s in scenes for f in fogs]
    paths = []
    for s, f in (progress(jobs) if progress is not None else jobs):
        sd = seed + 1000 * list(OPEN_SCENES).index(s) + list(fogs).index(f)
        world = range_world(s, f, size, sd, noise)
        cap = world.capture(angles_deg=angles_deg, fmod_hz=freqs)
        p = save_capture(out / f"{s}_{f}.npz", cap)
        world.truth(freqs, angle_deg=90.0).save(truth_path(p))
        paths.append(p)
    return paths
