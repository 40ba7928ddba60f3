"""The simulated world: scene + fog + camera/source + sensor, rendered to raw taps.

Radiometry (all rates in electrons per second per tap, "e-/s"):

- Target light (direct, single bounce). A surface point P with normal n, reflectance rho,
  lit by the source at b and seen along the pixel ray v at range r:

      S_T = C * e(psi) * cos(i) / |P - b|^2 * rho/pi * v_z^4 * exp(-sigma_t*(l_src + l_cam))

  C the source constant (radiant intensity x quantum efficiency x pixel etendue x tap share,
  [e- m^2 / s]), e(psi) = cos(psi)^m the source's emission profile, cos(i) the incidence
  cosine, v_z^4 the natural vignetting of the lens, l_src / l_cam the fog lengths of the two
  legs. Points that the source cannot see (shadowed by an object, or facing away) get no target
  light. Path L = r + |P - b|, phase phi = 2*pi*f*L/c. The reflected light keeps the surface's
  small residual degree of polarization ``dop`` along the source's polarizer.
- Backscatter: :func:`politof_node.sim.fog.backscatter`, times C * v_z^4; split into the
  polarized (DoP) and unpolarized (1 - DoP) parts.
- Detector polarizer at angle theta from the source's (0 parallel, 90 cross), with leak
  eps = 1e-3 (extinction ratio 1000:1): polarized light passes cos^2(theta) + eps*sin^2(theta),
  unpolarized light (1 + eps)/2.
- Ambient: an unpolarized per-pixel image (a room lamp behind the camera lighting the chamber
  through its open front: reflectance x (incidence cosine + a diffuse floor) / distance^2,
  vignetted), scaled so that its mean is ``ambient_fraction`` (4 %; 3-14 % per pixel) of the
  mean cross-polarized target offset without fog; it enters the offset only (no modulation)
  and does not depend on the fog. Dark current (51 ke-/s) adds to the offset too.

Open scenes (a corridor, a road: :data:`politof_node.sim.geometry.OPEN_SCENES`): the fog
starts at the camera's window and has no back wall, so both legs of every path lie in it
whole and the backscatter integral ends at each surface (or, for the sky, where no light
returns). A scene with ``interreflection`` adds one bounce of light off its enclosure's
faces to the unpolarized target light (:mod:`politof_node.sim.bounce`); the direct return
alone stays available (:meth:`World.direct_phasor`, :meth:`World.truth`).

Taps: ``I_k = tint * (s + a*cos(phi - theta_k))`` electrons, with ``s`` the sum of all offsets
above, ``a*exp(1j*phi)`` the sum of the phasors (each ``k0(f)`` times its offset, with its own
phase), then :meth:`SensorModel.digitize` (noise, full well, 12 bits).
"""
from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Union

import numpy as np

from .. import kernels
from ..capture import Capture
from ..parse import parse_bool
from ..units import phase_rad_from_path_m, radians_per_metre
from .fog import (FOGS, OPEN_FOG_N_MIN, OPEN_FOG_NODES_PER_M, VISIBILITIES_M,
                  VISIBILITY_CONTRAST, Fog, backscatter, fog_length, open_fog_range)
from .geometry import Camera, Scene, cast, make_scene, occluded
from .sensor import SensorModel

#: reference shifts of the four taps of a capture [rad] (METHOD.md section 1)
TAP_SHIFTS_RAD = np.arange(4) * (np.pi / 2.0)

#: detector polarizer leak: transmission of light polarized across its axis (1000:1)
DEFAULT_POLARIZER_LEAK = 1e-3

#: ambient mean / mean cross-polarized target offset without fog
DEFAULT_AMBIENT_FRACTION = 0.04

#: design point of the source constant: a fronto-parallel target of reflectance 0.5 at 0.6 m
#: on the optical axis, without fog, gives a cross-polarized peak tap (s + a) of this fraction
#: of the full well at the default integration time and 80 MHz
DESIGN_PEAK_FULL_WELL_FRACTION = 0.40


def _cross_transmission(dop: float, leak: float) -> float:
    return (1.0 - dop) * 0.5 * (1.0 + leak) + dop * leak


def design_source_constant(sensor: Optional[SensorModel] = None, camera: Optional[Camera] = None,
                           leak: float = DEFAULT_POLARIZER_LEAK,
                           distance_m: float = 0.6) -> float:
    """Source constant C [e- m^2/s] of the design point (see DESIGN_PEAK_FULL_WELL_FRACTION)
    with the target at ``distance_m`` [m] on the optical axis."""
    sensor = sensor or SensorModel()
    b = (camera.light_offset_m if camera is not None else np.array([-0.04, 0.0, 0.0]))
    m = camera.emission_cos_power if camera is not None else 3.0
    P = np.array([0.0, 0.0, float(distance_m)])
    d = P - b
    ds = float(np.linalg.norm(d))
    per_c = (d[2] / ds) ** m * (d[2] / ds) / ds ** 2 * 0.5 / np.pi   # emit * cos_i / d^2 * rho/pi
    per_c *= _cross_transmission(0.02, leak)
    want = DESIGN_PEAK_FULL_WELL_FRACTION * sensor.full_well_e / (1.0 + sensor.k0(80e6))
    return want / (per_c * sensor.tint_s)


#: the source constant used unless a World is given another one [e- m^2/s]
DEFAULT_SOURCE_CONSTANT = design_source_constant()

#: the open scenes' source (a robot's camera lights metres, not a 70 cm chamber): the design
#: point's target at 1.0 m, 2.8x the chamber's; a brighter one saturates the parallel frame's
#: backscatter in 4 m visibility (with this one ~10 % of its pixels reach the full well there)
OPEN_SCENE_SOURCE_CONSTANT = design_source_constant(distance_m=1.0)


@dataclass
class ExpectedPhasors:
    """Noise-free light per pixel at one modulation frequency, before the detector polarizer.

    Offsets ``s_*`` (H, W) float32 and phasors ``z_*`` (H, W) complex64, in e-/s per tap
    (multiply by the integration time for electrons); each phasor is ``k0`` times its light's
    offset-weighted ``exp(1j*phi)`` (phi the path phase, METHOD.md section 1):

    - ``*_target_pol`` / ``*_target_unpol``: target light, its residual polarized part (the
      surface's dop) and the unpolarized rest
    - ``*_bs_pol`` / ``*_bs_unpol``: fog backscatter, polarized (DoP) and unpolarized parts
    - ``ambient`` (H, W) float32: ambient light after the polarizer [e-/s], offset only
    - ``dark_e_per_s``: dark current [e-/s per tap]
    """

    fmod_hz: float
    k0: float
    s_target_pol: np.ndarray
    s_target_unpol: np.ndarray
    z_target_pol: np.ndarray
    z_target_unpol: np.ndarray
    s_bs_pol: np.ndarray
    s_bs_unpol: np.ndarray
    z_bs_pol: np.ndarray
    z_bs_unpol: np.ndarray
    ambient: np.ndarray
    dark_e_per_s: float

    @property
    def s_target(self) -> np.ndarray:
        return self.s_target_pol + self.s_target_unpol

    @property
    def z_target(self) -> np.ndarray:
        return self.z_target_pol + self.z_target_unpol

    def at_angle(self, angle_deg: float, leak: float = DEFAULT_POLARIZER_LEAK,
                 illumination: bool = True):
        """(s, z): offset (H, W) float32 and phasor (H, W) complex64 [e-/s per tap] behind the
        detector polarizer at ``angle_deg`` from the source's, ambient and dark current
        included in ``s`` (METHOD.md section 2 with a finite extinction ratio)."""
        th = math.radians(float(angle_deg))
        tp = np.float32(math.cos(th) ** 2 + leak * math.sin(th) ** 2)
        tu = np.float32(0.5 * (1.0 + leak))
        s = self.ambient + np.float32(self.dark_e_per_s)
        if not illumination:
            return s, np.zeros_like(self.z_target_pol)
        s = s + tp * (self.s_target_pol + self.s_bs_pol) + tu * (self.s_target_unpol
                                                                  + self.s_bs_unpol)
        z = tp * (self.z_target_pol + self.z_bs_pol) + tu * (self.z_target_unpol
                                                             + self.z_bs_unpol)
        return s.astype(np.float32), z.astype(np.complex64)


def _as_fog(fog, open_fog: bool = False) -> Fog:
    """A :class:`Fog` from a Fog, a name of :data:`FOGS` or :data:`VISIBILITIES_M`, or a
    sigma_t [1/m]; in an open scene (``open_fog``) names and numbers give an open fog."""
    if isinstance(fog, Fog):
        return fog
    make = Fog.open if open_fog else (lambda sigma_t, name: Fog(sigma_t=sigma_t, name=name))
    if fog is None:
        return make(0.0, "clear" if open_fog else "none")
    if isinstance(fog, str):
        if fog in VISIBILITIES_M:
            v = Fog.visibility(fog)
            return v if open_fog else make(v.sigma_t, fog)
        if fog in FOGS:
            return Fog.named(fog) if not open_fog else make(FOGS[fog], fog)
        try:
            return make(float(fog), f"sigma_t={float(fog):g}")
        except ValueError:
            raise ValueError(f"fog: unknown density {fog!r}; known: {', '.join(FOGS)}, "
                             f"{', '.join(VISIBILITIES_M)}, or a sigma_t in 1/m") from None
    return make(float(fog), f"sigma_t={float(fog):g}")


class World:
    """A scene in the fog chamber, seen by the polarimetric iToF camera.

    ``scene``: a :class:`Scene`, or an index or open-scene name for :func:`make_scene`;
    ``fog``: a :class:`Fog`, a name of :data:`FOGS` or :data:`~.fog.VISIBILITIES_M`, or a
    sigma_t [1/m] (an open fog in an open scene); ``camera``: a :class:`Camera` (default 640x480);
    ``sensor``: a :class:`SensorModel`; ``seed``: seeds the world's numpy Generator, used for
    the noise of every render that is not given its own ``rng`` (so a new World with the same
    seed reproduces the same sequence of frames).

    Keyword options: ``ambient_fraction`` (0.04), ``source_constant`` [e- m^2/s]
    (default :data:`DEFAULT_SOURCE_CONSTANT`, :data:`OPEN_SCENE_SOURCE_CONSTANT` in an open
    scene), ``polarizer_leak`` (1e-3), ``shadows`` (True),
    and the backscatter quadrature ``nodes_per_m`` (30; an open fog 10), ``n_min`` (16; 8),
    ``n_max`` (400).

    Geometry is cast at construction; backscatter is integrated on first use of a frequency and
    cached (:meth:`expected_phasors`), so rendering frames is cheap afterwards.
    """

    def __init__(self, scene: Union[Scene, int] = 0, fog: Union[Fog, str, float, None] = None,
                 camera: Optional[Camera] = None, sensor: Optional[SensorModel] = None,
                 seed: int = 0, *, ambient_fraction: float = DEFAULT_AMBIENT_FRACTION,
                 source_constant: Optional[float] = None,
                 polarizer_leak: float = DEFAULT_POLARIZER_LEAK, shadows: bool = True,
                 nodes_per_m: Optional[float] = None, n_min: Optional[int] = None,
                 n_max: int = 400):
        self.scene = scene if isinstance(scene, Scene) else make_scene(scene)
        self.fog = _as_fog(fog, self.scene.open_fog)
        self.camera = camera if camera is not None else Camera.default()
        self.sensor = sensor if sensor is not None else SensorModel()
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.ambient_fraction = float(ambient_fraction)
        if source_constant is None:
            source_constant = (OPEN_SCENE_SOURCE_CONSTANT if self.scene.open_fog
                               else DEFAULT_SOURCE_CONSTANT)
        self.source_constant = float(source_constant)
        self.polarizer_leak = float(polarizer_leak)
        self.shadows = bool(shadows)
        is_open = self.fog.is_open
        if nodes_per_m is None:
            nodes_per_m = OPEN_FOG_NODES_PER_M if is_open else 30.0
        if n_min is None:
            n_min = OPEN_FOG_N_MIN if is_open else 16
        self.quadrature = dict(nodes_per_m=float(nodes_per_m), n_min=int(n_min),
                               n_max=int(n_max))
        self._phasors: Dict[float, ExpectedPhasors] = {}
        self._angle_cache: "OrderedDict[tuple, tuple]" = OrderedDict()
        self._angle_parts: Dict[float, tuple] = {}
        self._means: "OrderedDict[tuple, np.ndarray]" = OrderedDict()
        self._means_bytes = 0
        self._bs_offsets = None
        # emulated devices render from their own threads: fill the caches once
        self._lock = threading.RLock()
        self._build()

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_params(cls, scene=0, fog="thick", width=640, height=480, seed=0, noise=True,
                    **options) -> "World":
        """A world from plain parameters (strings accepted, as from a ``sim://`` URL query).

        ``options``: ``tint_s`` (default integration time [s]), ``truncate_at_surface``,
        ``sigma_t`` (overrides the named density), ``alpha``, ``g``, ``ambient_fraction``,
        ``polarizer_leak``, ``shadows``, ``light_offset_m`` (3 values), ``dist``.
        """
        known = {"tint_s", "truncate_at_surface", "sigma_t", "alpha", "g", "ambient_fraction",
                 "polarizer_leak", "shadows", "light_offset_m", "dist"}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"World.from_params: unknown parameter(s) {', '.join(unknown)}; "
                             f"known: scene, fog, width, height, seed, noise, "
                             f"{', '.join(sorted(known))}")
        f = _as_fog(fog, make_scene(scene).open_fog)
        fog_kw = {}
        if "sigma_t" in options and float(options["sigma_t"]) != f.sigma_t:
            fog_kw["sigma_t"] = float(options["sigma_t"])
            fog_kw["name"] = f"sigma_t={fog_kw['sigma_t']:g}"
        if "alpha" in options:
            fog_kw["alpha"] = float(options["alpha"])
        if "g" in options:
            fog_kw["g"] = float(options["g"])
        if "truncate_at_surface" in options:
            fog_kw["truncate_at_surface"] = parse_bool(options["truncate_at_surface"])
        if fog_kw:
            f = f.with_(**fog_kw)

        def floats(v):
            if isinstance(v, str):
                v = [x for x in v.replace(",", " ").split() if x]
            return np.asarray(v, dtype=np.float64)

        cam_kw = {}
        if "light_offset_m" in options:
            cam_kw["light_offset_m"] = floats(options["light_offset_m"])
        if "dist" in options and options["dist"] is not None:
            cam_kw["dist"] = floats(options["dist"])
        camera = Camera.default(int(width), int(height), **cam_kw)
        sensor_kw = dict(noise=parse_bool(noise))
        if "tint_s" in options:
            sensor_kw["tint_s"] = float(options["tint_s"])
        world_kw = {}
        for k in ("ambient_fraction", "polarizer_leak"):
            if k in options:
                world_kw[k] = float(options[k])
        if "shadows" in options:
            world_kw["shadows"] = parse_bool(options["shadows"])
        return cls(scene, f, camera, SensorModel(**sensor_kw), int(seed), **world_kw)

    def _build(self):
        cam = self.camera
        H, W = cam.shape
        rays = cam.rays()
        v = rays.reshape(-1, 3)
        hits = cast(self.scene, np.zeros(3), v)
        hit = np.isfinite(hits.t)
        if not self.scene.sky and not np.all(hit):
            raise ValueError("some pixel rays hit no surface: the field of view leaves the "
                             "chamber")
        b = cam.light_offset_m
        P = hits.point
        d = b - P
        ds = np.linalg.norm(d, axis=1)
        cos_i = np.einsum("ij,ij->i", hits.normal, d) / ds
        lit = (cos_i > 0) & hit
        if self.shadows:
            lit &= ~occluded(self.scene, P, hits.normal, b)
        emit = np.clip(-d[:, 2] / ds, 0.0, 1.0) ** cam.emission_cos_power
        vign = v[:, 2] ** 4
        # unattenuated target rate [e-/s per tap], before the polarizer
        s0 = np.where(lit, self.source_constant * emit * np.maximum(cos_i, 0.0) / ds ** 2
                      * hits.reflectance / np.pi * vign, 0.0)
        fog = self.fog
        t_hit = np.where(hit, hits.t, 0.0)              # sky: no surface, no target light
        l_fog = (fog_length(P, np.zeros(3), fog.z_start_m, fog.z_end_m, dist=t_hit)
                 + fog_length(P, b, fog.z_start_m, fog.z_end_m, dist=ds))
        sT = s0 * np.exp(-fog.sigma_t * l_fog)
        self._rays = rays
        self._hits = hits
        self._vign = vign
        self._lit = lit.reshape(H, W)
        self._range = hits.t.reshape(H, W)
        self._path = np.where(hit, hits.t + ds, np.inf).reshape(H, W)
        self._s_target_pol = (sT * hits.dop).reshape(H, W)
        self._s_target_unpol = (sT * (1.0 - hits.dop)).reshape(H, W)
        self._l_fog = l_fog.reshape(H, W)
        # fog starts where the ray crosses the plane z = z_start (all rays point forward)
        self._r_fog_start = (fog.z_start_m / v[:, 2]).reshape(H, W)
        self._ambient = self._ambient_image(s0, hits).reshape(H, W).astype(np.float32)

    def _ambient_image(self, s0, hits):
        """Ambient [e-/s per tap after the polarizer]: a room lamp above, behind and to the
        right of the camera lights the chamber through its open front (Lambertian, no
        shadows: a broad lamp), so the ambient share of each pixel varies smoothly."""
        if self.ambient_fraction <= 0:
            return np.zeros_like(s0)
        lamp = np.array([0.25, -0.45, -0.8])
        d = lamp - hits.point
        q = np.sum(d * d, axis=1)
        cos_l = np.clip(np.einsum("ij,ij->i", hits.normal, d) / np.sqrt(q), 0.0, 1.0)
        # a floor of diffuse room light for surfaces turned away from the lamp
        # the lens vignettes ambient light as it does the source's
        pattern = hits.reflectance * (0.3 * cos_l + 0.1) / q * self._vign
        cross0 = s0 * _cross_transmission(0.02, self.polarizer_leak)
        return pattern * (self.ambient_fraction * cross0.mean() / pattern.mean())

    # -- ground truth ------------------------------------------------------------------------
    @property
    def shape(self):
        """(H, W)."""
        return self.camera.shape

    @property
    def K(self) -> np.ndarray:
        return self.camera.K

    @property
    def rays(self) -> np.ndarray:
        """(H, W, 3) float64 unit pixel rays."""
        return self._rays

    @property
    def lit(self) -> np.ndarray:
        """(H, W) bool: the source lights the surface the pixel sees (not in a shadow)."""
        return self._lit

    @property
    def range_gt(self) -> np.ndarray:
        """(H, W) float32 range [m] along the pixel ray to the surface hit (every pixel)."""
        return self._range.astype(np.float32)

    @property
    def surface_index(self) -> np.ndarray:
        """(H, W) int index into ``scene.surfaces`` of the surface each pixel sees (0: the
        chamber)."""
        return self._hits.surface.reshape(self.shape)

    @property
    def path_gt(self) -> np.ndarray:
        """(H, W) float32 round-trip path [m] source -> surface -> camera (every pixel)."""
        return self._path.astype(np.float32)

    @property
    def depth_gt(self) -> np.ndarray:
        """(H, W) float32 depth [m] along the optical axis; NaN where the source does not light
        the surface (shadows, faces turned away): no ToF can measure those pixels."""
        d = (self._range * self._rays[..., 2]).astype(np.float32)
        d[~self._lit] = np.nan
        return d

    @property
    def fog_start_range(self) -> np.ndarray:
        """(H, W) float64 range [m] at which each pixel's ray enters the fog."""
        return self._r_fog_start

    @property
    def ambient_e_per_s(self) -> np.ndarray:
        """(H, W) float32 ambient light [e-/s per tap]."""
        return self._ambient

    # -- expected (noise-free) light ---------------------------------------------------------
    def expected_phasors(self, fmod_hz: float) -> ExpectedPhasors:
        """Noise-free components per pixel at ``fmod_hz`` [Hz] (cached per frequency)."""
        f = float(fmod_hz)
        if f not in self._phasors:
            self._compute_frequencies([f])
        return self._phasors[f]

    def _compute_frequencies(self, freqs: Sequence[float]):
        with self._lock:
            self._compute_frequencies_locked(freqs)

    def _backscatter_setup(self, freqs: Sequence[float]):
        """What computing new frequencies starts with: None if every one of ``freqs`` is
        cached, else (the uncached frequencies [Hz], each checked > 0; pixel rays (N, 3);
        range [m] at which each ray enters the fog; range [m] at which its backscatter
        integral ends: the back wall of ``self.fog``, or the surface if the fog is truncated
        there)."""
        freqs = [float(f) for f in freqs if float(f) not in self._phasors]
        if not freqs:
            return None
        for f in freqs:
            if not f > 0:
                raise ValueError(f"fmod_hz: must be > 0, got {f}")
        v = self._rays.reshape(-1, 3)
        fog = self.fog
        r_a = self._r_fog_start.ravel()
        if fog.is_open:                 # to each surface, or (sky) as far as light returns
            far = open_fog_range(fog.sigma_t) if fog.sigma_t > 0 else 0.0
            return freqs, v, r_a, np.minimum(self._range.ravel(), far)
        r_end = fog.z_end_m / v[:, 2]
        r_b = np.minimum(self._range.ravel(), r_end) if fog.truncate_at_surface else r_end
        return freqs, v, r_a, r_b

    def _compute_frequencies_locked(self, freqs: Sequence[float]):
        setup = self._backscatter_setup(freqs)
        if setup is not None:
            self._compute_phasors(*setup)

    def _compute_phasors(self, freqs: List[float], v, r_a, r_b):
        """The expected phasors at the new frequencies ``freqs`` [Hz] into ``self._phasors``,
        from the rays ``v`` (N, 3) and the ranges [m] (N,) where the fog along them begins
        (``r_a``) and ends (``r_b``)."""
        H, W = self.shape
        fog = self.fog
        bs = backscatter(v, r_a, r_b, self.camera.light_offset_m, fog, freqs,
                         emission_cos_power=self.camera.emission_cos_power, **self.quadrature)
        scale = self.source_constant * self._vign
        if self._bs_offsets is None:
            self._bs_offsets = ((bs.s_pol * scale).reshape(H, W).astype(np.float32),
                                (bs.s_unpol * scale).reshape(H, W).astype(np.float32))
        s_bp, s_bu = self._bs_offsets
        ind = self._indirect(freqs)
        for j, f in enumerate(freqs):
            k0 = self.sensor.k0(f)
            e_t = self._direct_phase(f)
            s_tu, z_tu = self._s_target_unpol, k0 * self._s_target_unpol * e_t
            if ind is not None:         # interreflected light: unpolarized, its own delay
                s_tu, z_tu = s_tu + ind[0], z_tu + k0 * ind[1][j]
            self._phasors[f] = ExpectedPhasors(
                fmod_hz=f, k0=k0,
                s_target_pol=self._s_target_pol.astype(np.float32),
                s_target_unpol=s_tu.astype(np.float32),
                z_target_pol=(k0 * self._s_target_pol * e_t).astype(np.complex64),
                z_target_unpol=z_tu.astype(np.complex64),
                s_bs_pol=s_bp, s_bs_unpol=s_bu,
                z_bs_pol=(k0 * scale * bs.z_pol[j]).reshape(H, W).astype(np.complex64),
                z_bs_unpol=(k0 * scale * bs.z_unpol[j]).reshape(H, W).astype(np.complex64),
                ambient=self._ambient, dark_e_per_s=float(self.sensor.dark_current_e_per_s))

    def _direct_phase(self, fmod_hz: float) -> np.ndarray:
        """(H, W) complex ``exp(1j*phi)`` of the direct path at ``fmod_hz`` [Hz] (1 where
        the pixel sees the sky)."""
        path = np.where(np.isfinite(self._path), self._path, 0.0)
        return np.exp(1j * phase_rad_from_path_m(path, fmod_hz))

    def _indirect(self, freqs: Sequence[float]):
        """The interreflected light of a scene that has it, else None: offset (H, W)
        [e-/s per tap, before the polarizer] and its phasors without k0 (F, H, W) complex
        at ``freqs`` (:mod:`politof_node.sim.bounce`)."""
        if not self.scene.interreflection:
            return None
        from .bounce import chamber_patches, indirect_irradiance, lit_patches
        H, W = self.shape
        fog, cam, h = self.fog, self.camera, self._hits
        patches = chamber_patches(self.scene.chamber)
        rad, leg = lit_patches(self.scene, patches, cam.light_offset_m, fog,
                               self.source_constant, cam.emission_cos_power)
        hit = np.isfinite(h.t)
        E, Z = indirect_irradiance(h.point, np.where(hit[:, None], h.normal, 0.0), patches,
                                   rad, leg, fog, freqs)
        t = np.where(hit, h.t, 0.0)
        l_cam = fog_length(h.point, np.zeros(3), fog.z_start_m, fog.z_end_m, dist=t)
        to_px = np.where(hit, h.reflectance / np.pi * self._vign
                         * np.exp(-fog.sigma_t * l_cam), 0.0)
        cam_leg = np.exp(1j * radians_per_metre(np.asarray(freqs))[:, None] * t[None, :])
        s = (E * to_px).reshape(H, W)
        z = (Z * to_px * cam_leg).reshape(len(freqs), H, W)
        return s, z

    def _at_angle(self, angle_deg: float, fmod_hz: float):
        """(s, z.real, z.imag) float32 images [e-/s per tap] behind the polarizer (cached)."""
        key = (round(float(angle_deg) % 180.0, 9), float(fmod_hz))
        with self._lock:
            hit = self._angle_cache.get(key)
            if hit is not None:
                self._angle_cache.move_to_end(key)
                return hit
            s, z = self.expected_phasors(fmod_hz).at_angle(angle_deg, self.polarizer_leak)
            val = (s, np.ascontiguousarray(z.real), np.ascontiguousarray(z.imag))
            self._angle_cache[key] = val
            while len(self._angle_cache) > 16:
                self._angle_cache.popitem(last=False)
            return val

    def angle_parts(self, fmod_hz: float):
        """The angle-independent images [e-/s per tap] of the light behind the detector
        polarizer at ``fmod_hz`` (cached per frequency), float32 (H, W) each: ``base`` (ambient
        + dark current), offsets ``s_pol``, ``s_unpol`` and phasor parts ``zr_pol``,
        ``zi_pol``, ``zr_unpol``, ``zi_unpol`` of the polarized and unpolarized light. At angle
        theta, ``s = base + tp s_pol + tu s_unpol`` and ``z = tp z_pol + tu z_unpol`` with
        ``tp = cos^2 theta + leak sin^2 theta``, ``tu = (1 + leak) / 2`` (Malus's law; the
        float32 sums of :meth:`ExpectedPhasors.at_angle`)."""
        f = float(fmod_hz)
        with self._lock:
            hit = self._angle_parts.get(f)
            if hit is None:
                e = self.expected_phasors(f)
                z_pol = e.z_target_pol + e.z_bs_pol
                z_unpol = e.z_target_unpol + e.z_bs_unpol
                hit = tuple(np.ascontiguousarray(a, np.float32) for a in (
                    e.ambient + np.float32(e.dark_e_per_s), e.s_target_pol + e.s_bs_pol,
                    e.s_target_unpol + e.s_bs_unpol, z_pol.real, z_pol.imag, z_unpol.real,
                    z_unpol.imag))
                self._angle_parts[f] = hit
            return hit

    def _transmissions(self, angle_deg: float):
        """(tp, tu) float32: detector polarizer transmission of polarized and unpolarized
        light at ``angle_deg`` (ExpectedPhasors.at_angle's)."""
        th = math.radians(float(angle_deg))
        leak = self.polarizer_leak
        return (np.float32(math.cos(th) ** 2 + leak * math.sin(th) ** 2),
                np.float32(0.5 * (1.0 + leak)))

    # -- rendering ---------------------------------------------------------------------------
    #: bound of the cache of noise-free phase means [bytes] (:meth:`phase_means`)
    MEANS_CACHE_BYTES = 64 << 20

    def phase_means(self, angle_deg: float, fmod_hz: float, shifts_rad,
                    tint_s: Optional[float] = None, illumination: bool = True) -> np.ndarray:
        """Noise-free mean electrons (P, H, W) float32, read-only, of the P phase frames that
        :meth:`render_phase_frames` digitizes; cached (least recently used first out, at most
        :attr:`MEANS_CACHE_BYTES`) by the exact angle, frequency, shifts, integration time and
        illumination, every input of the render (the scene, fog and camera are the World's
        own and never change)."""
        tint = float(self.sensor.tint_s if tint_s is None else tint_s)
        shifts = tuple(float(x) for x in np.atleast_1d(np.asarray(shifts_rad, np.float64)))
        key = ((float(angle_deg), float(fmod_hz), shifts, tint, True) if illumination
               else (None, None, len(shifts), tint, False))
        with self._lock:
            hit = self._means.get(key)
            if hit is not None:
                self._means.move_to_end(key)
                return hit
            mean = self._render_means(angle_deg, fmod_hz, np.asarray(shifts), tint,
                                      illumination)
            mean.flags.writeable = False
            self._means[key] = mean
            self._means_bytes += mean.nbytes
            while self._means_bytes > self.MEANS_CACHE_BYTES and len(self._means) > 1:
                self._means_bytes -= self._means.popitem(last=False)[1].nbytes
            return mean

    def _render_means(self, angle_deg, fmod_hz, shifts, tint, illumination) -> np.ndarray:
        H, W = self.shape
        P = shifts.size
        mean = np.empty((P, H, W), dtype=np.float32)
        t = np.float32(tint)
        if illumination and kernels.ENABLED:         # the loop below in one pass, same bits
            tp, tu = self._transmissions(angle_deg)
            kernels.phase_means_at_angle(
                *self.angle_parts(fmod_hz), tp, tu,
                np.array([math.cos(x) for x in shifts], np.float32),
                np.array([math.sin(x) for x in shifts], np.float32), t, mean)
        elif illumination:
            s, zr, zi = self._at_angle(angle_deg, fmod_hz)
            for k in range(P):
                # I_k = s + Re(z * exp(-1j*theta_k)) = s + zr*cos(theta_k) + zi*sin(theta_k)
                np.multiply(zr, np.float32(math.cos(shifts[k])), out=mean[k])
                mean[k] += zi * np.float32(math.sin(shifts[k]))
                mean[k] += s
                mean[k] *= t
        else:
            amb = (self._ambient + np.float32(self.sensor.dark_current_e_per_s)) * t
            mean[:] = amb
        return mean

    def render_phase_frames(self, angle_deg: float, fmod_hz: float, shifts_rad,
                            tint_s: Optional[float] = None, illumination: bool = True,
                            rng=None) -> np.ndarray:
        """Raw tap frames (P, H, W) float32 [DN] for the P reference shifts ``shifts_rad``.

        ``angle_deg``: detector polarizer angle relative to the source's; ``tint_s``:
        integration time per frame [s] (default: the sensor's). Noise (unless the sensor is
        noiseless), full well and 12 bits applied to the cached means of
        :meth:`phase_means`; each frame has its own noise.
        ``illumination=False``: the ambient frames (illumination off, same integration): P
        frames of ambient light + dark current, each with its own noise, shape (P, H, W) too.
        ``rng``: a numpy Generator or :class:`politof_node.sim.noise.FastNormal` (anything
        with ``standard_normal(shape, dtype=np.float32)``), default the world's Generator.
        """
        mean = self.phase_means(angle_deg, fmod_hz, shifts_rad, tint_s, illumination)
        return self.sensor.digitize(mean, self.rng if rng is None else rng)

    def capture(self, angles_deg=(90.0, 0.0), fmod_hz=80e6, tint_s: Optional[float] = None,
                rng: Optional[np.random.Generator] = None) -> Capture:
        """A :class:`politof_node.capture.Capture`: four taps (shifts 0, pi/2, pi, 3*pi/2) and an
        ambient frame per polarizer angle, taps (A, 4, H, W) float32 [DN] with the ambient not
        subtracted, ambient (A, H, W); ``fmod_hz`` a list gives (F, A, 4, H, W) and (F, A, H, W).
        ``meta`` records scene, fog, sigma_t, alpha, kappa, k0 per frequency, seed,
        saturation_dn, tint_s and the fog start plane."""
        multi = np.ndim(fmod_hz) == 1
        freqs = [float(f) for f in np.atleast_1d(fmod_hz)]
        angles = np.asarray(angles_deg, dtype=np.float64).ravel()
        tint = float(self.sensor.tint_s if tint_s is None else tint_s)
        self._compute_frequencies(freqs)
        taps, amb = [], []
        for f in freqs:
            tf, af = [], []
            for a in angles:
                tf.append(self.render_phase_frames(a, f, TAP_SHIFTS_RAD, tint, True, rng))
                af.append(self.render_phase_frames(a, f, [0.0], tint, False, rng)[0])
            taps.append(np.stack(tf))
            amb.append(np.stack(af))
        taps = np.stack(taps) if multi else taps[0]
        amb = np.stack(amb) if multi else amb[0]
        k0s = [self.sensor.k0(f) for f in freqs]
        meta = self.metadata()
        meta.update(tint_s=tint, k0=k0s if multi else k0s[0],
                    k0_by_fmod_hz={f"{f:.0f}": k for f, k in zip(freqs, k0s)})
        return Capture(taps=taps.astype(np.float32, copy=False),
                       ambient=amb.astype(np.float32, copy=False), angles_deg=angles,
                       fmod_hz=np.asarray(freqs) if multi else freqs[0], K=self.K.copy(),
                       light_offset_m=self.camera.light_offset_m.copy(),
                       dist=None if self.camera.dist is None else self.camera.dist.copy(),
                       depth_gt=self.depth_gt, meta=meta)

    def metadata(self) -> dict:
        """What a capture's meta records about this world (JSON-serialisable)."""
        fog, sen = self.fog, self.sensor
        return {
            "source": "politof_node.sim",
            "scene": self.scene.index, "scene_name": self.scene.name,
            "fog": fog.name, "sigma_t": fog.sigma_t, "alpha": fog.alpha, "kappa": fog.kappa,
            "albedo": fog.albedo, "g": fog.g, "truncate_at_surface": fog.truncate_at_surface,
            "fog_start": {"kind": "plane", "value_m": fog.z_start_m}, "fog_end_z_m": fog.z_end_m,
            "seed": self.seed, "noise": sen.noise, "saturation_dn": sen.saturation_dn,
            "polarizer_leak": self.polarizer_leak, "ambient_fraction": self.ambient_fraction,
            "source_constant": self.source_constant, "shadows": self.shadows,
            "lit_fraction": float(self._lit.mean()),
            "sensor": {"conversion_gain_dn_per_e": sen.conversion_gain_dn_per_e,
                       "read_noise_e": sen.read_noise_e,
                       "dark_current_e_per_s": sen.dark_current_e_per_s,
                       "full_well_e": sen.full_well_e, "adc_bits": sen.adc_bits},
        } | (self._open_metadata() if self.scene.open_fog or fog.is_open else {})

    def _open_metadata(self) -> dict:
        """What an open scene's capture adds to :meth:`metadata`: the fog without back wall
        (``fog_end`` null, as config/calibration.yaml writes it), the visibility [m] and the
        interreflection; the chamber's captures keep their metadata as it was."""
        fog = self.fog
        return {"fog_end": None if fog.is_open else {"kind": "plane", "value_m": fog.z_end_m},
                "visibility_m": (VISIBILITY_CONTRAST / fog.sigma_t if fog.sigma_t > 0
                                 else None),
                "interreflection": bool(self.scene.interreflection), "sky": self.scene.sky}

    # -- ground truth of the direct return -----------------------------------------------------
    def direct_phasor(self, fmod_hz: float, angle_deg: float = 90.0) -> np.ndarray:
        """(H, W) complex128 [e-/s per tap]: the direct return alone (single bounce,
        attenuated on both legs, k0 applied) behind the detector polarizer at ``angle_deg``;
        no backscatter, interreflection or ambient light."""
        th = math.radians(float(angle_deg))
        leak = self.polarizer_leak
        tp = math.cos(th) ** 2 + leak * math.sin(th) ** 2
        tu = 0.5 * (1.0 + leak)
        s = tp * self._s_target_pol + tu * self._s_target_unpol
        return self.sensor.k0(fmod_hz) * s * self._direct_phase(fmod_hz)

    def truth(self, fmod_hz=80e6, angle_deg: float = 90.0,
              tint_s: Optional[float] = None) -> "GroundTruth":
        """The ground truth a range benchmark needs (:class:`GroundTruth`) at the
        frequencies ``fmod_hz`` (one or a list [Hz]) and the polarizer ``angle_deg``."""
        freqs = [float(f) for f in np.atleast_1d(fmod_hz)]
        self._compute_frequencies(freqs)
        tint = float(self.sensor.tint_s if tint_s is None else tint_s)
        g = self.sensor.conversion_gain_dn_per_e
        amp, noise = [], []
        for f in freqs:
            amp.append(np.abs(self.direct_phasor(f, angle_deg)) * tint * g)
            s, _ = self.expected_phasors(f).at_angle(angle_deg, self.polarizer_leak)
            noise.append(self.sensor.tap_std_dn(np.asarray(s, np.float64) * tint))
        H, W = self.shape
        sid = self._hits.surface.reshape(H, W)
        depth = (self._range * self._rays[..., 2]).astype(np.float32)
        depth[~np.isfinite(depth)] = np.nan
        return GroundTruth(fmod_hz=np.asarray(freqs), angle_deg=float(angle_deg),
                           range_m=self.range_gt, depth_m=depth, lit=self._lit.copy(),
                           surface_id=sid.astype(np.int16), object_mask=sid >= 1,
                           direct_amplitude_dn=np.stack(amp).astype(np.float32),
                           tap_noise_dn=np.stack(noise).astype(np.float32))


@dataclass
class GroundTruth:
    """Per-pixel truth of a world beyond the capture's ``depth_gt``, at F frequencies.

    - ``range_m`` (H, W) float32: range along the pixel ray to the surface [m], inf = sky
    - ``depth_m`` (H, W) float32: geometric depth along the optical axis [m] of every surface,
      lit or not (NaN = sky)
    - ``lit`` (H, W) bool: the source lights the surface (``depth_gt`` is finite there)
    - ``surface_id`` (H, W) int16: index into ``Scene.surfaces`` (0 the enclosure: walls,
      floor, ceiling, ground; >= 1 the objects; -1 the sky)
    - ``object_mask`` (H, W) bool: the pixel sees an object (``surface_id >= 1``)
    - ``direct_amplitude_dn`` (F, H, W) float32: amplitude ``a`` [DN] of the direct return
      alone (attenuated, behind the polarizer at ``angle_deg``), per frequency
    - ``tap_noise_dn`` (F, H, W) float32: temporal standard deviation [DN] of one tap of that
      frame (shot noise of all its light, read noise, rounding)
    """

    fmod_hz: np.ndarray
    angle_deg: float
    range_m: np.ndarray
    depth_m: np.ndarray
    lit: np.ndarray
    surface_id: np.ndarray
    object_mask: np.ndarray
    direct_amplitude_dn: np.ndarray
    tap_noise_dn: np.ndarray

    def direct_visible(self, n_sigma: float = 3.0) -> np.ndarray:
        """(F, H, W) bool: the direct return's amplitude is above ``n_sigma`` tap noise."""
        return self.direct_amplitude_dn > n_sigma * self.tap_noise_dn

    def save(self, path) -> Path:
        """Write the truth as a ``.npz`` of its fields."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(p, **{k: np.asarray(v) for k, v in self.__dict__.items()})
        return p

    @classmethod
    def load(cls, path) -> "GroundTruth":
        """Read a truth written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            kw = {k: z[k] for k in z.files}
        kw["angle_deg"] = float(kw["angle_deg"])
        return cls(**kw)


def simulate(scene=0, fog="thick", width=640, height=480, angles_deg=(90.0, 0.0), fmod_hz=80e6,
             seed=0, noise=True, tint_s: Optional[float] = None, **options) -> Capture:
    """One capture of scene ``scene`` in fog ``fog``: ``World.from_params(...).capture(...)``."""
    world = World.from_params(scene=scene, fog=fog, width=width, height=height, seed=seed,
                              noise=noise, **options)
    return world.capture(angles_deg=angles_deg, fmod_hz=fmod_hz, tint_s=tint_s)
