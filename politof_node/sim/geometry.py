"""Camera, light source, fog chamber and scene primitives, and vectorised ray casting.

Frame: the camera's optical frame (REP 103 ``*_optical_frame``): x right, y down, z forward,
metres, camera centre at the origin. The light source sits at ``light_offset_m`` (a few
centimetres to the left of the lens by default, as in the seed paper's setup) and points
along +z.

The fog chamber is the seed paper's: 70 cm wide (x in [-0.35, 0.35]), 38 cm tall (y in
[-0.19, 0.19], y down so the floor is y = +0.19), open at the front plane z = 0.30 m (where the
fog starts) and closed by a back wall at z = 1.0 m. With the default camera every pixel's ray
enters through the open front and ends on an object, a side wall, the floor, the ceiling or the
back wall, so every pixel has a surface hit.

Two open scenes leave the chamber (:data:`OPEN_SCENES`, ``make_scene("corridor")`` and
``make_scene("road")``): fog fills the space from the camera's window on with no back wall
(``Scene.open_fog``). The corridor is 2.0 m wide and 2.2 m high with a back wall at 8 m, the
camera on its centre line 1.0 m above the floor; the road is a ground plane 0.8 m below the
camera out to 30 m, and where a pixel sees no surface it sees the sky (``Scene.sky``: no
return, ``Hits.surface`` -1, range inf).

Surfaces are Lambertian with a per-object reflectance (albedo in [0, 1]) and a small residual
degree of polarization of the reflected light (``dop``, default 0.02). One ray per pixel
centre: no supersampling, so depth edges are sharp (no mixed pixels).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

#: residual degree of polarization of light reflected by a diffuse surface
DEFAULT_SURFACE_DOP = 0.02

#: chamber interior [m] in the optical frame (seed paper: 70 cm x 38 cm dark chamber)
CHAMBER_X = (-0.35, 0.35)
CHAMBER_Y = (-0.19, 0.19)
CHAMBER_Z = (0.30, 1.00)

#: ray parameters below this [m] are self-intersections (shadow rays leave the surface)
_EPS = 1e-6


# ------------------------------------------------------------------------------------------
# camera
# ------------------------------------------------------------------------------------------
def undistort_points(pts: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised ideal coordinates (N, 1, 2) of distorted pixel coordinates (N, 1, 2),
    iterated to convergence (OpenCV's default is a fixed 5 iterations, inexact towards the
    corners). OpenCV 5 takes the criteria in ``undistortPoints``; 4.x has
    ``undistortPointsIter``."""
    import cv2  # only needed with distortion
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(dist, dtype=np.float64).ravel()
    if hasattr(cv2, "undistortPointsIter"):
        return cv2.undistortPointsIter(pts, K, dist, None, None, crit)
    return cv2.undistortPoints(pts, K, dist, None, None, criteria=crit)

@dataclass
class Camera:
    """Pinhole camera with optional OpenCV distortion, and the light source beside it.

    ``K`` (3, 3) intrinsics [px] for an image of ``width`` x ``height`` pixels (pixel centres
    at integer coordinates, OpenCV convention); ``dist`` OpenCV distortion coefficients
    (4, 5, 8, 12 or 14) or None; ``light_offset_m`` (3,) source position [m];
    ``emission_cos_power``: the source's radiant intensity falls off as
    ``cos(psi)**emission_cos_power`` with the angle psi from its axis (+z), a smooth falloff
    to about 60 % in the image corners for the default 3.
    """

    width: int
    height: int
    K: np.ndarray
    dist: Optional[np.ndarray] = None
    light_offset_m: np.ndarray = field(default_factory=lambda: np.array([-0.04, 0.0, 0.0]))
    emission_cos_power: float = 3.0

    def __post_init__(self):
        self.width = int(self.width)
        self.height = int(self.height)
        self.K = np.asarray(self.K, dtype=np.float64)
        if self.K.shape != (3, 3):
            raise ValueError(f"K: expected a 3x3 matrix, got shape {self.K.shape}")
        if self.dist is not None:
            self.dist = np.asarray(self.dist, dtype=np.float64).ravel()
            if not np.any(self.dist != 0):
                self.dist = None
        self.light_offset_m = np.asarray(self.light_offset_m, dtype=np.float64).reshape(3)
        if self.width < 2 or self.height < 2:
            raise ValueError(f"image too small: {self.width}x{self.height}")

    @classmethod
    def default(cls, width: int = 640, height: int = 480, dist=None,
                light_offset_m=(-0.04, 0.0, 0.0), emission_cos_power: float = 3.0) -> "Camera":
        """The MLX75027 camera of the setup: fx = fy = 600 px at 640x480, scaled with the
        resolution so the field of view (56 x 44 degrees) stays the same."""
        fx = 600.0 * width / 640.0
        fy = 600.0 * height / 480.0
        K = np.array([[fx, 0.0, (width - 1) / 2.0],
                      [0.0, fy, (height - 1) / 2.0],
                      [0.0, 0.0, 1.0]])
        return cls(width, height, K, dist, np.asarray(light_offset_m, dtype=np.float64),
                   emission_cos_power)

    @property
    def shape(self) -> Tuple[int, int]:
        """(H, W)."""
        return (self.height, self.width)

    def rays(self) -> np.ndarray:
        """Unit ray directions (H, W, 3) float64 through every pixel centre.

        With distortion, pixel coordinates are undistorted exactly (iterated to 1e-12) with
        OpenCV before normalising, so the rays agree with any consumer that uses the same
        K and dist.
        """
        H, W = self.shape
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        if self.dist is not None:
            pts = np.stack([u.ravel(), v.ravel()], axis=-1).reshape(-1, 1, 2)
            xn = undistort_points(pts, self.K, self.dist).reshape(H, W, 2)
        else:
            K = self.K
            yn = (v - K[1, 2]) / K[1, 1]
            xn = np.stack([(u - K[0, 2] - K[0, 1] * yn) / K[0, 0], yn], axis=-1)
        d = np.concatenate([xn, np.ones((H, W, 1))], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


# ------------------------------------------------------------------------------------------
# primitives: each intersects N rays (origins (N, 3), unit directions (N, 3)) at once
# ------------------------------------------------------------------------------------------
class Primitive:
    """A surface. ``intersect(o, d)`` -> (t, normal): t (N,) [m] of the nearest hit with
    t > eps (inf when none) and the unit normal (N, 3) at it (any orientation; callers turn
    it towards the ray)."""

    reflectance: float
    dop: float
    name: str

    def intersect(self, o: np.ndarray, d: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


@dataclass
class Sphere(Primitive):
    """Sphere of ``radius`` [m] at ``center`` (3,) [m]."""

    center: Sequence[float]
    radius: float
    reflectance: float = 0.5
    dop: float = DEFAULT_SURFACE_DOP
    name: str = "sphere"

    def intersect(self, o, d):
        c = np.asarray(self.center, dtype=np.float64)
        oc = o - c
        b = np.einsum("ij,ij->i", d, oc)
        cc = np.einsum("ij,ij->i", oc, oc) - self.radius ** 2
        disc = b * b - cc
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t1 = -b - sq
        t2 = -b + sq
        t = np.where(t1 > _EPS, t1, np.where(t2 > _EPS, t2, np.inf))
        t = np.where(ok, t, np.inf)
        p = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
        n = (p - c) / self.radius
        return t, n


def _rows(a: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Row vectors (N, 3) times a 3x3 (or 3-vector) M. einsum: numpy's matmul of tall (N, 3)
    arrays goes through BLAS and is ~10x slower here."""
    return np.einsum("ij,j...->i...", a, M)


def _rot_y(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])


def _rot_x(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])


@dataclass
class Box(Primitive):
    """Box with half-extents ``half_size`` (3,) [m] at ``center`` (3,) [m], turned by
    ``yaw_deg`` about the vertical (y) axis and then ``pitch_deg`` about x."""

    center: Sequence[float]
    half_size: Sequence[float]
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    reflectance: float = 0.5
    dop: float = DEFAULT_SURFACE_DOP
    name: str = "box"

    def _R(self):
        return _rot_x(self.pitch_deg) @ _rot_y(self.yaw_deg)

    def intersect(self, o, d):
        R = self._R()
        c = np.asarray(self.center, dtype=np.float64)
        h = np.asarray(self.half_size, dtype=np.float64)
        ol = _rows(o - c, R)           # R^T (o - c), row vectors
        dl = _rows(d, R)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dl
            t1 = (-h - ol) * inv
            t2 = (h - ol) * inv
        # a direction component of 0 inside the slab gives (-inf, inf): nan only when on the face
        t1 = np.nan_to_num(t1, nan=-np.inf)
        t2 = np.nan_to_num(t2, nan=np.inf)
        tlo = np.minimum(t1, t2)
        thi = np.maximum(t1, t2)
        tmin = tlo.max(axis=1)
        tmax = thi.min(axis=1)
        hit = (tmax >= tmin) & (tmax > _EPS)
        entering = tmin > _EPS
        t = np.where(hit, np.where(entering, tmin, tmax), np.inf)
        axis = np.where(entering, tlo.argmax(axis=1), thi.argmin(axis=1))
        nl = np.zeros_like(ol)
        nl[np.arange(len(axis)), axis] = 1.0
        return t, _rows(nl, R.T)


@dataclass
class Rect(Primitive):
    """Flat rectangle (a finite plane) at ``center`` (3,) [m], facing -z (the camera) before
    it is turned by ``yaw_deg`` about y and ``pitch_deg`` about x; ``half_size`` (2,) [m] is
    its half width (x) and half height (y)."""

    center: Sequence[float]
    half_size: Sequence[float]
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    reflectance: float = 0.5
    dop: float = DEFAULT_SURFACE_DOP
    name: str = "plane"

    def intersect(self, o, d):
        R = _rot_x(self.pitch_deg) @ _rot_y(self.yaw_deg)
        ex, ey, n = R[:, 0], R[:, 1], R[:, 2]
        c = np.asarray(self.center, dtype=np.float64)
        dn = _rows(d, n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = _rows(c - o, n) / dn
        t = np.where(np.isfinite(t) & (t > _EPS), t, np.inf)
        p = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d - c
        hx, hy = self.half_size
        inside = (np.abs(_rows(p, ex)) <= hx) & (np.abs(_rows(p, ey)) <= hy)
        t = np.where(inside, t, np.inf)
        return t, np.broadcast_to(n, d.shape).copy()


@dataclass
class Chamber(Primitive):
    """The inside of the fog chamber: an axis-aligned box open at its front face z = z[0].

    Rays are expected to start inside its x and y extent (the camera, points in the chamber);
    the hit is where the ray leaves through a side wall, the floor, the ceiling or the back
    wall. Reflectances per wall: ``walls`` (x = +-0.35), ``floor`` (y = +0.19), ``ceiling``
    (y = -0.19), ``back`` (z = 1.0).
    """

    x: Tuple[float, float] = CHAMBER_X
    y: Tuple[float, float] = CHAMBER_Y
    z: Tuple[float, float] = CHAMBER_Z
    walls: float = 0.30
    floor: float = 0.35
    ceiling: float = 0.25
    back: float = 0.55
    dop: float = DEFAULT_SURFACE_DOP
    name: str = "chamber"

    @property
    def reflectance(self):  # per wall: see hit_reflectance
        return self.back

    def intersect(self, o, d):
        t_all, n_all = self._exits(o, d)
        k = t_all.argmin(axis=1)
        idx = np.arange(len(k))
        return t_all[idx, k], n_all[k]

    def _exits(self, o, d):
        lo = np.array([self.x[0], self.y[0], -np.inf])
        hi = np.array([self.x[1], self.y[1], self.z[1]])
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hi = (hi - o) / d
            t_lo = (lo - o) / d
        t = np.where(d > 0, t_hi, np.where(d < 0, t_lo, np.inf))
        t = np.where(np.isfinite(t) & (t > _EPS), t, np.inf)
        # normals of the walls hit: -x face etc.; index 0..2 with sign by direction
        n = np.eye(3)
        return t, n

    def hit_reflectance(self, o, d):
        """Reflectance (N,) of the wall each ray leaves through."""
        t_all, _ = self._exits(o, d)
        k = t_all.argmin(axis=1)
        sign_y = d[np.arange(len(k)), 1] > 0
        refl = np.where(k == 0, self.walls,
                        np.where(k == 1, np.where(sign_y, self.floor, self.ceiling), self.back))
        return refl


@dataclass
class Ground(Primitive):
    """A horizontal ground plane ``height_m`` below the camera (y = +height_m, y down),
    ``half_width_m`` to either side and from the camera out to ``length_m`` in z; beyond it
    the sky (no hit)."""

    height_m: float = 0.8
    length_m: float = 30.0
    half_width_m: float = 15.0
    reflectance: float = 0.15
    dop: float = DEFAULT_SURFACE_DOP
    name: str = "ground"

    def intersect(self, o, d):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.height_m - o[:, 1]) / d[:, 1]
        t = np.where(np.isfinite(t) & (t > _EPS), t, np.inf)
        p = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
        inside = (p[:, 2] > 0) & (p[:, 2] <= self.length_m) & (
            np.abs(p[:, 0]) <= self.half_width_m)
        t = np.where(inside, t, np.inf)
        n = np.zeros_like(d)
        n[:, 1] = 1.0
        return t, n


@dataclass
class Scene:
    """An enclosure (the chamber, a corridor, the road's ground) and the objects in it.
    ``index`` and ``name`` identify it in metadata. ``open_fog``: the fog of the scene fills
    everything from the camera's window on (no back wall); ``sky``: pixels may see no
    surface (no return). ``interreflection``: the fast World adds one bounce of light between
    the enclosure's surfaces and everything the camera sees (:mod:`politof_node.sim.bounce`)."""

    objects: List[Primitive]
    chamber: Primitive = field(default_factory=Chamber)
    name: str = "scene"
    index: int = -1
    open_fog: bool = False
    sky: bool = False
    interreflection: bool = False

    @property
    def surfaces(self) -> List[Primitive]:
        return [self.chamber] + list(self.objects)


@dataclass
class Hits:
    """First surface hit of N rays: range ``t`` (N,) [m], ``point`` (N, 3) [m], unit
    ``normal`` (N, 3) turned towards the ray origin, ``reflectance`` (N,), ``dop`` (N,),
    ``surface`` (N,) int index into ``Scene.surfaces`` (0 = chamber)."""

    t: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    reflectance: np.ndarray
    dop: np.ndarray
    surface: np.ndarray


def cast(scene: Scene, o: np.ndarray, d: np.ndarray) -> Hits:
    """Nearest hit of rays (origins ``o`` (N, 3) or (3,), unit directions ``d`` (N, 3))."""
    d = np.asarray(d, dtype=np.float64)
    o = np.broadcast_to(np.asarray(o, dtype=np.float64), d.shape)
    N = d.shape[0]
    best_t = np.full(N, np.inf)
    best_n = np.zeros((N, 3))
    best_i = np.full(N, -1, dtype=np.int64)
    refl = np.zeros(N)
    dop = np.zeros(N)
    for i, s in enumerate(scene.surfaces):
        t, n = s.intersect(o, d)
        closer = t < best_t
        best_t = np.where(closer, t, best_t)
        best_n[closer] = n[closer]
        best_i[closer] = i
        # surfaces whose reflectance varies over them (the chamber's walls, textured
        # calibration boards in sim/targets.py) give it per ray
        hit_reflectance = getattr(s, "hit_reflectance", None)
        if hit_reflectance is not None:
            r = hit_reflectance(o, d)
            refl[closer] = r[closer]
        else:
            refl[closer] = s.reflectance
        dop[closer] = s.dop
    flip = np.einsum("ij,ij->i", best_n, d) > 0
    best_n[flip] *= -1.0
    t_ok = np.where(np.isfinite(best_t), best_t, 0.0)
    return Hits(best_t, o + t_ok[:, None] * d, best_n, refl, dop, best_i)


def occluded(scene: Scene, points: np.ndarray, normals: np.ndarray, target: np.ndarray,
             skip_chamber: bool = True) -> np.ndarray:
    """(N,) bool: the segment from each surface point (N, 3) to ``target`` (3,) is blocked.

    The chamber's walls cannot block a segment between two points inside its x-y extent
    (the extent is convex and the source is inside it), so only objects are tested.
    """
    target = np.asarray(target, dtype=np.float64)
    seg = target - points
    dist = np.linalg.norm(seg, axis=1)
    d = seg / dist[:, None]
    # leave the surface along its normal so the surface itself does not count
    o = points + 1e-7 * normals
    blocked = np.zeros(points.shape[0], dtype=bool)
    for s in (scene.objects if skip_chamber else scene.surfaces):
        t, _ = s.intersect(o, d)
        blocked |= t < dist - 1e-7
    return blocked


# ------------------------------------------------------------------------------------------
# scenes
# ------------------------------------------------------------------------------------------
_FLOOR = CHAMBER_Y[1]


def _on_floor(x, z, half, **kw) -> Box:
    """A box standing on the chamber floor (y = +0.19)."""
    return Box(center=(x, _FLOOR - half[1], z), half_size=half, **kw)


def _scene_0():
    return "box_sphere_plane", [
        _on_floor(0.10, 0.72, (0.09, 0.10, 0.08), yaw_deg=25, reflectance=0.6, name="box"),
        Sphere((-0.12, 0.02, 0.55), 0.08, reflectance=0.5, name="sphere"),
        Rect((-0.02, -0.05, 0.88), (0.18, 0.10), yaw_deg=-20, reflectance=0.8, name="board"),
    ], dict(back=0.55)


def _scene_1():
    return "fronto_steps", [
        Rect((-0.16, 0.0, 0.45), (0.07, 0.12), reflectance=0.3, name="near"),
        Rect((0.0, 0.0, 0.65), (0.10, 0.15), reflectance=0.6, name="mid"),
        Rect((0.18, 0.0, 0.85), (0.12, 0.17), reflectance=0.9, name="far"),
    ], dict(back=0.4)


def _scene_2():
    # one large board slanted from 0.45 m (left) to 0.9 m (right)
    return "slanted_board", [
        Rect((0.0, 0.0, 0.675), (0.30, 0.17), yaw_deg=-56.3, reflectance=0.5, name="slant"),
    ], dict(back=0.6)


def _scene_3():
    return "spheres", [
        Sphere((-0.15, 0.05, 0.50), 0.07, reflectance=0.85, name="white ball"),
        Sphere((0.05, -0.02, 0.68), 0.10, reflectance=0.35, name="grey ball"),
        Sphere((0.20, 0.08, 0.85), 0.09, reflectance=0.6, dop=0.06, name="glossy ball"),
    ], dict(back=0.5)


def _scene_4():
    return "turned_boxes", [
        _on_floor(-0.15, 0.60, (0.07, 0.12, 0.07), yaw_deg=40, reflectance=0.7, name="tall box"),
        _on_floor(0.12, 0.78, (0.12, 0.06, 0.08), yaw_deg=-15, reflectance=0.4, name="low box"),
        Box((0.02, -0.08, 0.48), (0.05, 0.05, 0.05), yaw_deg=30, pitch_deg=30,
            reflectance=0.55, name="tilted cube"),
    ], dict(back=0.65)


def _scene_5():
    # steps rising towards the back on the floor, and a ramp above them
    objs = [_on_floor(-0.18 + 0.13 * i, 0.50 + 0.12 * i, (0.06, 0.03 + 0.035 * i, 0.06),
                      reflectance=0.45 + 0.1 * i, name=f"step {i}") for i in range(4)]
    objs.append(Rect((0.0, -0.10, 0.70), (0.22, 0.06), pitch_deg=55, reflectance=0.5,
                     name="ramp"))
    return "staircase", objs, dict(back=0.5)


def _scene_6():
    # very dark next to very bright: contrast of the measured amplitude, k0 independence
    return "dark_and_bright", [
        Rect((-0.10, 0.0, 0.55), (0.08, 0.14), reflectance=0.06, name="black felt"),
        Rect((0.08, 0.0, 0.55), (0.08, 0.14), reflectance=0.92, name="white card"),
        Sphere((0.0, 0.10, 0.45), 0.04, reflectance=0.9, name="white ball"),
        _on_floor(0.0, 0.85, (0.25, 0.12, 0.05), reflectance=0.2, name="dark block"),
    ], dict(back=0.7)


def _scene_7():
    # clutter: thin poles and small objects give many depth edges
    objs = [Box((-0.20 + 0.1 * i, 0.0, 0.55 + 0.08 * (i % 3)), (0.012, 0.19, 0.012),
                reflectance=0.3 + 0.12 * i, name=f"pole {i}") for i in range(5)]
    objs += [Sphere((0.15, 0.06, 0.62), 0.06, reflectance=0.75, name="ball"),
             _on_floor(-0.05, 0.90, (0.20, 0.09, 0.04), reflectance=0.55, name="crate"),
             Rect((0.20, -0.08, 0.45), (0.04, 0.04), yaw_deg=30, reflectance=0.8, name="tag")]
    return "poles_and_clutter", objs, dict(back=0.45)


def _scene_8():
    # a person-like silhouette of a head sphere and torso box, plus a floor object
    return "figure", [
        Sphere((0.02, -0.10, 0.70), 0.055, reflectance=0.45, name="head"),
        Box((0.02, 0.05, 0.72), (0.09, 0.10, 0.05), yaw_deg=10, reflectance=0.5, name="torso"),
        _on_floor(-0.20, 0.48, (0.05, 0.04, 0.05), yaw_deg=45, reflectance=0.8, name="cube"),
        Sphere((0.22, 0.12, 0.58), 0.05, reflectance=0.2, name="dark ball"),
    ], dict(back=0.6)


def _scene_9():
    # the empty chamber: only walls, floor, ceiling and back wall (fog-only references)
    return "empty_chamber", [], dict(back=0.6)


_SCENES = [_scene_0, _scene_1, _scene_2, _scene_3, _scene_4, _scene_5, _scene_6, _scene_7,
           _scene_8, _scene_9]

#: number of scenes ``make_scene`` knows (indices 0 .. N_SCENES-1; the last is the empty chamber)
N_SCENES = len(_SCENES)


# -- open scenes ---------------------------------------------------------------------------
#: corridor interior [m] in the optical frame: 2.0 m wide, 2.2 m high (ceiling 1.2 m above the
#: camera, floor 1.0 m below), back wall at 8 m; the camera looks down its centre line
CORRIDOR_X = (-1.0, 1.0)
CORRIDOR_Y = (-1.2, 1.0)
CORRIDOR_LENGTH_M = 8.0
#: road: camera height above the ground [m] and how far the ground goes [m]
ROAD_CAMERA_HEIGHT_M = 0.8
ROAD_LENGTH_M = 30.0


def _corridor():
    """Painted walls (0.55), a light ceiling (0.70), a grey floor (0.30); objects 1.5-8 m:
    a crate, a ball, a person, a cabinet, a pillar, a door frame board and the back wall (an
    object, so that its pixels count as objects)."""
    fl = CORRIDOR_Y[1]

    def on_floor(x, z, half, **kw):
        return Box(center=(x, fl - half[1], z), half_size=half, **kw)
    objs = [
        on_floor(-0.45, 1.6, (0.25, 0.25, 0.2), yaw_deg=15, reflectance=0.5, name="crate"),
        Sphere((0.45, fl - 0.2, 2.3), 0.2, reflectance=0.7, name="ball"),
        on_floor(0.1, 3.2, (0.22, 0.6, 0.12), yaw_deg=-10, reflectance=0.4, name="person body"),
        Sphere((0.1, fl - 1.32, 3.2), 0.11, reflectance=0.45, name="person head"),
        on_floor(-0.7, 4.6, (0.28, 0.9, 0.3), reflectance=0.6, name="cabinet"),
        on_floor(0.78, 6.0, (0.2, 1.1, 0.2), reflectance=0.5, name="pillar"),
        Rect((-0.3, 0.1, 7.0), (0.25, 0.35), yaw_deg=20, reflectance=0.8, name="sign board"),
        Rect((0.0, 0.5 * (CORRIDOR_Y[0] + CORRIDOR_Y[1]), CORRIDOR_LENGTH_M),
             (0.5 * (CORRIDOR_X[1] - CORRIDOR_X[0]), 0.5 * (CORRIDOR_Y[1] - CORRIDOR_Y[0])),
             reflectance=0.6, name="back wall"),
    ]
    # the enclosure's own back face lies just behind the back wall: rays through its very
    # edge still end on a surface
    walls = Chamber(x=CORRIDOR_X, y=CORRIDOR_Y, z=(0.0, CORRIDOR_LENGTH_M + 0.01), walls=0.55,
                    floor=0.30, ceiling=0.70, back=0.6, name="corridor")
    return Scene(objects=objs, chamber=walls, name="corridor", index=10, open_fog=True,
                 interreflection=True)


def _road():
    """Asphalt (0.15) to 30 m and the sky; objects 2-12 m: a cone, a cyclist, a pedestrian,
    a post, a car, a sign and a van."""
    h = ROAD_CAMERA_HEIGHT_M

    def on_ground(x, z, half, **kw):
        return Box(center=(x, h - half[1], z), half_size=half, **kw)
    objs = [
        on_ground(0.6, 2.4, (0.15, 0.35, 0.15), yaw_deg=45, reflectance=0.6, name="cone"),
        on_ground(-1.2, 4.0, (0.3, 0.8, 0.9), yaw_deg=5, reflectance=0.35, name="cyclist"),
        on_ground(1.4, 5.5, (0.25, 0.85, 0.15), reflectance=0.4, name="pedestrian"),
        Sphere((1.4, h - 1.82, 5.5), 0.12, reflectance=0.45, name="pedestrian head"),
        on_ground(-2.6, 7.0, (0.06, 1.5, 0.06), reflectance=0.5, name="post"),
        on_ground(0.4, 9.0, (0.9, 0.75, 2.1), yaw_deg=-8, reflectance=0.5, name="car"),
        Rect((3.0, h - 2.2, 10.5), (0.4, 0.3), yaw_deg=-15, reflectance=0.85, name="sign"),
        on_ground(-2.2, 12.0, (1.0, 1.2, 2.5), yaw_deg=3, reflectance=0.6, name="van"),
    ]
    return Scene(objects=objs, chamber=Ground(height_m=h, length_m=ROAD_LENGTH_M), name="road",
                 index=11, open_fog=True, sky=True)


#: the open scenes by name (``make_scene(name)``); their indices follow the chamber's
OPEN_SCENES = {"corridor": _corridor, "road": _road}


def make_scene(index) -> Scene:
    """Scene ``index`` (0 .. N_SCENES-1): objects at 0.4-0.95 m in the chamber, with varied
    shapes (boards, boxes, spheres, poles), reflectances (0.06-0.92) and depth edges.
    Index N_SCENES-1 is the empty chamber. A name of :data:`OPEN_SCENES` ("corridor",
    "road", also as a string of their index 10 / 11) gives an open scene."""
    if isinstance(index, str) and index.strip().lower() in OPEN_SCENES:
        return OPEN_SCENES[index.strip().lower()]()
    try:
        index = int(index)
    except ValueError:
        raise ValueError(f"scene: expected an index 0..{N_SCENES - 1} or one of "
                         f"{', '.join(OPEN_SCENES)}, got {index!r}") from None
    for make in OPEN_SCENES.values():
        if make().index == index:
            return make()
    if not 0 <= index < N_SCENES:
        raise ValueError(f"scene: index must be in 0..{N_SCENES - 1}, got {index}")
    name, objs, chamber_kw = _SCENES[index]()
    return Scene(objects=objs, chamber=Chamber(**chamber_kw), name=name, index=index)
