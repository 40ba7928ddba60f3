"""The realistic simulator: the fast single-bounce world plus what the seed paper's model leaves
out, from a polarized Monte Carlo of the chamber (:mod:`politof_node.sim.montecarlo`).

:class:`RealisticWorld` is a :class:`~politof_node.sim.world.World` (same scenes, camera,
source, sensor noise, ambient light and capture interface) whose light per pixel is:

- **direct target light**: as in the World (single bounce, Beer-Lambert on both legs, the
  surface's 2 % residual polarization);
- **single-scattering backscatter** with the Mie phase *matrix* of fog droplets
  (:mod:`politof_node.sim.mie`) applied to the source's Stokes vector in the real geometry,
  integrated per pixel by Gauss-Legendre quadrature (noise-free) and **truncated at the
  surface** (``effects`` "truncate"; without it, on to the back wall as the seed paper's
  model assumes). There is no phenomenological DoP law: single backscatter from spheres keeps
  the source polarization (m12 = 0, m33 = -m11 at 180 degrees, and the source-camera baseline
  lies in every scattering plane);
- **multiple scattering** ("multiple"): fog events after the first, binned by the Monte Carlo
  and truncated at each pixel's surface; its depolarization comes from the Mueller matrices;
- **glow** ("glow"): fog events of light reflected by a surface before, towards the camera
  (light of lit surfaces scattered into neighbouring pixels, and target light scattered on
  its way back);
- **forward-scattered target light** ("forward"): source light scattered by the fog on its
  way to a visible surface, reflected to the camera; arrives late (its delay phasor is kept);
- **interreflections** ("interreflection"): light reaching a visible surface from other
  surfaces (walls, objects), possibly through the fog.

All Monte Carlo light is unpolarized at the surfaces (Lambertian, depolarizing). The Monte
Carlo runs once per world, for every frequency asked (``mc_freqs_hz``, and any frequency a
capture later needs triggers a rerun with the same seed). Its noise is the only randomness of
the expected light; the sensor adds its own per frame.

Stokes components map onto the World's categories: the part polarized along the source
(Stokes Q in the camera frame) is "pol", ``I - Q`` "unpol", and U (diagonal) a third term
that only polarizer angles other than 0 and 90 degrees see (:class:`RealisticPhasors`).

Named densities :data:`REALISTIC_FOGS` [1/m] are tuned as :data:`politof_node.sim.FOGS` is:
plain cross-polarized ToF has the seed paper's Table 1 errors, here against the paper's own
reference (:func:`reference_depth`: the chamber measured without fog).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Dict, FrozenSet, Iterable, List, Optional, Sequence, Union

import numpy as np

from .fog import VISIBILITIES_M, WINDOW_Z_M, Fog, fog_length, sigma_t_from_visibility
from .geometry import Camera, Scene, make_scene
from .mie import DropletCloud, PhaseMatrix, mie_phase_matrix
from .montecarlo import (Medium, MonteCarloConfig, MonteCarloResult, open_config, run,
                         single_scatter_stokes)
from .sensor import SensorModel
from .world import DEFAULT_POLARIZER_LEAK, ExpectedPhasors, World

#: every effect the realistic world can add to the fast world's light
EFFECTS: FrozenSet[str] = frozenset({"truncate", "multiple", "glow", "forward",
                                     "interreflection"})

#: named densities: extinction [1/m] at which plain cross-polarized ToF has the seed paper's
#: Table 1 errors (2.78 / 5.46 / 9.11 cm) against the paper's reference (the chamber measured
#: without fog), mean over scenes 0-8, 160x120, noise-free, 200k photons: from
#: ``solve_densities()`` (0.539, 1.152, 1.873). Multiple scattering depolarizes more slowly
#: than the fast world's DoP law, so the same errors need about 1.1-1.8x its extinction.
REALISTIC_FOGS: Dict[str, float] = {"none": 0.0, "thin": 0.54, "medium": 1.15, "thick": 1.87}


@dataclass(frozen=True)
class RealisticFog:
    """Fog of droplets ``cloud`` with extinction ``sigma_t`` [1/m] in the chamber slab, or
    from ``z_start_m`` on without end (``z_end_m`` None: an open scene)."""

    sigma_t: float = 0.0
    cloud: DropletCloud = field(default_factory=DropletCloud)
    z_start_m: float = 0.30
    z_end_m: Optional[float] = 1.00
    name: str = "custom"

    def __post_init__(self):
        if not self.sigma_t >= 0:
            raise ValueError(f"sigma_t: must be >= 0 [1/m], got {self.sigma_t}")

    @classmethod
    def named(cls, name: str, **kw) -> "RealisticFog":
        if name not in REALISTIC_FOGS:
            raise ValueError(f"fog: unknown density {name!r}; known: {', '.join(REALISTIC_FOGS)}")
        return cls(sigma_t=REALISTIC_FOGS[name], name=name, **kw)

    @property
    def phase(self) -> PhaseMatrix:
        return mie_phase_matrix(self.cloud)

    def medium(self) -> Medium:
        return Medium(self.sigma_t, self.phase, self.z_start_m, self.z_end_m)

    def fast_fog(self, truncate: bool) -> Fog:
        """The fast world's Fog with the same extinction and slab (for the direct light);
        an open fog always ends at each surface."""
        return Fog(sigma_t=self.sigma_t, albedo=self.phase.albedo, z_start_m=self.z_start_m,
                   z_end_m=self.z_end_m, truncate_at_surface=truncate or self.z_end_m is None,
                   name=self.name)


@dataclass
class RealisticPhasors(ExpectedPhasors):
    """:class:`ExpectedPhasors` plus the diagonally polarized part of the backscatter.

    ``s_bs_diag`` (H, W) float32, ``z_bs_diag`` (H, W) complex64 [e-/s per tap]: Stokes U in
    the camera frame (along +45 degrees minus -45 degrees from the source's polarizer). A
    polarizer at angle theta with leak eps passes ``(1 - eps)/2 * sin(2 theta)`` of it.
    ``components`` keeps named parts (offsets [e-/s per tap]) for inspection and
    ``component_z`` their phasors (complex64 [e-/s per tap]): ``direct_pol``,
    ``direct_unpol`` (the direct target light), ``NAME_I``/``NAME_Q`` (Stokes I and Q of
    ``single``, ``multiple``, ``glow``) and ``forward``, ``interreflection`` (unpolarized);
    :func:`cross_components` gives what the cross frame sees of each.
    """

    s_bs_diag: Optional[np.ndarray] = None
    z_bs_diag: Optional[np.ndarray] = None
    components: Dict[str, np.ndarray] = field(default_factory=dict)
    component_z: Dict[str, np.ndarray] = field(default_factory=dict)

    def at_angle(self, angle_deg: float, leak: float = DEFAULT_POLARIZER_LEAK,
                 illumination: bool = True):
        s, z = super().at_angle(angle_deg, leak, illumination)
        if illumination and self.s_bs_diag is not None:
            td = np.float32(0.5 * (1.0 - leak) * math.sin(2.0 * math.radians(float(angle_deg))))
            if td != 0:
                s = (s + td * self.s_bs_diag).astype(np.float32)
                z = (z + td * self.z_bs_diag).astype(np.complex64)
        return s, z


class RealisticWorld(World):
    """A :class:`World` with the Monte Carlo effects of the module docstring.

    ``fog``: a :class:`RealisticFog`, a name of :data:`REALISTIC_FOGS` or a sigma_t [1/m];
    ``effects``: subset of :data:`EFFECTS` (default all); ``mc``: the Monte Carlo
    configuration (its seed defaults to the world's); ``mc_freqs_hz``: frequencies whose
    phasors the Monte Carlo accumulates in its first run. Other keywords as for World.
    """

    def __init__(self, scene: Union[Scene, int] = 0, fog=None, camera: Optional[Camera] = None,
                 sensor: Optional[SensorModel] = None, seed: int = 0, *,
                 effects: Iterable[str] = EFFECTS, mc: Optional[MonteCarloConfig] = None,
                 mc_freqs_hz: Sequence[float] = (80e6,), **world_kw):
        sc = scene if isinstance(scene, Scene) else make_scene(scene)
        rfog = _as_realistic_fog(fog)
        if sc.open_fog and rfog.z_end_m is not None:     # no chamber slab in an open scene
            rfog = dataclasses.replace(rfog, z_start_m=WINDOW_Z_M, z_end_m=None)
        eff = frozenset(effects)
        unknown = sorted(eff - EFFECTS)
        if unknown:
            raise ValueError(f"effects: unknown {', '.join(unknown)}; known: {', '.join(sorted(EFFECTS))}")
        self.realistic_fog = rfog
        self.effects = eff
        self.mc_config = mc if mc is not None else (
            open_config(seed=int(seed)) if sc.open_fog else MonteCarloConfig(seed=int(seed)))
        cam = camera if camera is not None else Camera.default()
        if self.mc_config.bin_px is None:
            # blocks of 1/20 of the image width (2.8 degrees): multiple scattering and glow vary
            # on that scale or slower (truncation at depth edges is per pixel)
            self.mc_config = dataclasses.replace(self.mc_config,
                                                 bin_px=max(2, int(round(cam.width / 20))))
        camera = cam
        self._mc_freqs = [float(f) for f in mc_freqs_hz]
        self._mc: Optional[MonteCarloResult] = None
        super().__init__(sc, rfog.fast_fog("truncate" in eff), camera, sensor, seed, **world_kw)

    @classmethod
    def from_params(cls, scene=0, fog="thick", width=640, height=480, seed=0, noise=True,
                    photons: Optional[int] = None, effects: Iterable[str] = EFFECTS,
                    tint_s: Optional[float] = None, mc_freqs_hz: Sequence[float] = (80e6,),
                    **world_kw) -> "RealisticWorld":
        """A realistic world from plain parameters (``photons`` of the Monte Carlo)."""
        sensor = SensorModel(noise=bool(noise), **({} if tint_s is None else {"tint_s": tint_s}))
        kw = dict(seed=int(seed), **({} if photons is None else {"photons": int(photons)}))
        mc = open_config(**kw) if make_scene(scene).open_fog else MonteCarloConfig(**kw)
        return cls(scene, fog, Camera.default(int(width), int(height)), sensor, int(seed),
                   effects=effects, mc=mc, mc_freqs_hz=mc_freqs_hz, **world_kw)

    # -- the Monte Carlo --------------------------------------------------------------------
    @property
    def needs_monte_carlo(self) -> bool:
        return (self.realistic_fog.sigma_t > 0 or "interreflection" in self.effects) and bool(
            self.effects & {"multiple", "glow", "forward", "interreflection"})

    def monte_carlo(self, freqs_hz: Sequence[float] = ()) -> Optional[MonteCarloResult]:
        """The Monte Carlo result covering ``freqs_hz`` (run, or rerun, on demand)."""
        if not self.needs_monte_carlo:
            return None
        want = sorted(set(self._mc_freqs) | {float(f) for f in freqs_hz})
        if self._mc is None or any(np.min(np.abs(self._mc.freqs_hz - f)) > 1.0 for f in want):
            H, W = self.shape
            h = self._hits
            self._mc_freqs = want
            self._mc = run(self.scene, self.camera, self.realistic_fog.medium(),
                           self._range, h.surface.reshape(H, W), h.normal.reshape(H, W, 3),
                           want, self.mc_config)
        return self._mc

    # -- expected light ---------------------------------------------------------------------
    def _compute_phasors(self, freqs: List[float], v, r_a, r_b):
        # self.fog is rf.fast_fog("truncate" in effects): the same slab and truncation
        H, W = self.shape
        rf = self.realistic_fog
        med = rf.medium()
        eff = self.effects
        (sI, sQ, sU), (zI, zQ, zU) = single_scatter_stokes(
            v, r_a, r_b, self.camera.light_offset_m, med, freqs,
            emission_cos_power=self.camera.emission_cos_power)
        scale = (self.source_constant * self._vign).reshape(H, W)
        shape = (H, W)
        parts_s = {"single": [x.reshape(shape) * scale for x in (sI, sQ, sU)]}
        parts_z = {"single": [[x[j].reshape(shape) * scale for x in (zI, zQ, zU)]
                              for j in range(len(freqs))]}
        mcres = self.monte_carlo(freqs)
        vol_classes = [c for c in ("multiple", "glow") if c in eff]
        hits = self._hits
        rho = hits.reflectance.reshape(shape)
        l_cam = fog_length(hits.point, np.zeros(3), rf.z_start_m, rf.z_end_m,
                           dist=np.where(np.isfinite(hits.t), hits.t, 0.0)).reshape(shape)
        to_pixel = (self.source_constant * self._vign.reshape(shape) * rho / np.pi
                    * np.exp(-rf.sigma_t * l_cam))
        ind_s = np.zeros(shape)
        ind_z = [np.zeros(shape, np.complex128) for _ in freqs]
        surf_classes = [c for c in ("forward", "interreflection") if c in eff]
        comps: Dict[str, np.ndarray] = {}
        surf_z: List[Dict[str, np.ndarray]] = [{} for _ in freqs]
        if mcres is not None:
            for c in vol_classes:
                mc_cls = "reflected" if c == "glow" else c
                for j, f in enumerate(freqs):
                    out = mcres.volume_per_pixel(self._range, (mc_cls,), f)
                    if j == 0:
                        parts_s[c] = [x * scale for x in out[:3]]
                        parts_z[c] = []
                    parts_z[c].append([x * scale for x in out[3:]])
            if surf_classes:
                sid = hits.surface.reshape(shape)
                for j, f in enumerate(freqs):
                    E, Ez = mcres.indirect_irradiance(sid, surf_classes, f)
                    if j == 0:
                        ind_s = E * to_pixel
                    ind_z[j] = Ez * to_pixel
                for c in surf_classes:
                    E, _ = mcres.indirect_irradiance(sid, (c,), None)
                    comps[c] = (E * to_pixel).astype(np.float32)
                    for j, f in enumerate(freqs):
                        surf_z[j][c] = mcres.indirect_irradiance(sid, (c,), f)[1] * to_pixel
        for name, (a, q, _) in parts_s.items():
            comps[f"{name}_I"] = a.astype(np.float32)
            comps[f"{name}_Q"] = q.astype(np.float32)
        comps["direct_pol"] = self._s_target_pol.astype(np.float32)
        comps["direct_unpol"] = self._s_target_unpol.astype(np.float32)
        s_I = sum(p[0] for p in parts_s.values())
        s_Q = sum(p[1] for p in parts_s.values())
        s_U = sum(p[2] for p in parts_s.values())
        s_bp = s_Q.astype(np.float32)
        s_bu = (s_I - s_Q).astype(np.float32)
        s_bd = s_U.astype(np.float32)
        s_tu = (self._s_target_unpol + ind_s).astype(np.float32)
        for j, f in enumerate(freqs):
            k0 = self.sensor.k0(f)
            z_I = sum(p[j][0] for p in parts_z.values())
            z_Q = sum(p[j][1] for p in parts_z.values())
            z_U = sum(p[j][2] for p in parts_z.values())
            e_t = self._direct_phase(f)
            cz = {f"{name}_{x}": (k0 * p[j][i]).astype(np.complex64)
                  for name, p in parts_z.items() for i, x in enumerate("IQ")}
            cz.update({c: (k0 * v * e_t).astype(np.complex64) for c, v in surf_z[j].items()})
            cz["direct_pol"] = (k0 * self._s_target_pol * e_t).astype(np.complex64)
            cz["direct_unpol"] = (k0 * self._s_target_unpol * e_t).astype(np.complex64)
            self._phasors[f] = RealisticPhasors(
                fmod_hz=f, k0=k0,
                s_target_pol=self._s_target_pol.astype(np.float32),
                s_target_unpol=s_tu,
                z_target_pol=(k0 * self._s_target_pol * e_t).astype(np.complex64),
                z_target_unpol=(k0 * (self._s_target_unpol * e_t + ind_z[j] * e_t)).astype(np.complex64),
                s_bs_pol=s_bp, s_bs_unpol=s_bu,
                z_bs_pol=(k0 * z_Q).astype(np.complex64),
                z_bs_unpol=(k0 * (z_I - z_Q)).astype(np.complex64),
                ambient=self._ambient, dark_e_per_s=float(self.sensor.dark_current_e_per_s),
                s_bs_diag=s_bd, z_bs_diag=(k0 * z_U).astype(np.complex64), components=comps,
                component_z=cz)

    def metadata(self) -> dict:
        meta = super().metadata()
        rf = self.realistic_fog
        pm = rf.phase
        meta.update(source="politof_node.sim.realistic", fog=rf.name, sigma_t=rf.sigma_t,
                    alpha=None, kappa=None, g=pm.g, albedo=pm.albedo,
                    truncate_at_surface="truncate" in self.effects,
                    effects=sorted(self.effects), phase_matrix=pm.name,
                    lidar_ratio_sr=pm.lidar_ratio_sr,
                    droplets={"median_radius_um": rf.cloud.median_radius_um,
                              "sigma_g": rf.cloud.sigma_g, "n_real": rf.cloud.n_real,
                              "wavelength_um": rf.cloud.wavelength_um})
        if self._mc is not None:
            meta["monte_carlo"] = {"photons": self._mc.photons, "seed": self.mc_config.seed,
                                   "bin_px": self._mc.bin_px, "seconds": round(self._mc.seconds, 2),
                                   **{k: round(v, 6) for k, v in self._mc.info.items()}}
        return meta


#: the component shares :func:`cross_components` reports, in order
SHARES = ("direct", "backscatter", "glow", "forward", "interreflection")


def cross_components(ph: RealisticPhasors, angle_deg: float = 90.0,
                     leak: float = DEFAULT_POLARIZER_LEAK) -> Dict[str, tuple]:
    """What the detector polarizer at ``angle_deg`` (the cross frame by default) passes of each
    part of the light: {name of :data:`SHARES`: (offset (H, W) float64, phasor (H, W)
    complex128) [e-/s per tap]}. ``backscatter`` is fog-only light (single and multiple
    scattering), ``glow`` target light the fog scattered on its way to the camera,
    ``forward`` source light the fog scattered on its way to the surface, ``interreflection``
    light from other surfaces; parts a world does not simulate are zero."""
    th = math.radians(float(angle_deg))
    tp = math.cos(th) ** 2 + leak * math.sin(th) ** 2
    tu = 0.5 * (1.0 + leak)
    c, cz = ph.components, ph.component_z
    zero = np.zeros(ph.s_target_pol.shape)

    def stokes(name):
        if f"{name}_I" not in c:
            return zero, zero.astype(np.complex128)
        sI, sQ = c[f"{name}_I"].astype(np.float64), c[f"{name}_Q"].astype(np.float64)
        zI, zQ = cz[f"{name}_I"].astype(np.complex128), cz[f"{name}_Q"].astype(np.complex128)
        return tp * sQ + tu * (sI - sQ), tp * zQ + tu * (zI - zQ)

    def unpol(name):
        if name not in c:
            return zero, zero.astype(np.complex128)
        return tu * c[name].astype(np.float64), tu * cz[name].astype(np.complex128)

    single, multiple = stokes("single"), stokes("multiple")
    return {"direct": (tp * c["direct_pol"] + tu * c["direct_unpol"].astype(np.float64),
                       tp * cz["direct_pol"] + tu * cz["direct_unpol"].astype(np.complex128)),
            "backscatter": (single[0] + multiple[0], single[1] + multiple[1]),
            "glow": stokes("glow"), "forward": unpol("forward"),
            "interreflection": unpol("interreflection")}


def _as_realistic_fog(fog) -> RealisticFog:
    if fog is None:
        return RealisticFog.named("none")
    if isinstance(fog, RealisticFog):
        return fog
    if isinstance(fog, Fog):
        return RealisticFog(sigma_t=fog.sigma_t, z_start_m=fog.z_start_m, z_end_m=fog.z_end_m,
                            name=fog.name)
    if isinstance(fog, str):
        if fog in REALISTIC_FOGS:
            return RealisticFog.named(fog)
        if fog in VISIBILITIES_M:         # the open scenes' densities, by visibility
            return RealisticFog(sigma_t=sigma_t_from_visibility(VISIBILITIES_M[fog]),
                                z_start_m=WINDOW_Z_M, z_end_m=None, name=fog)
        return RealisticFog(sigma_t=float(fog), name=f"sigma_t={float(fog):g}")
    return RealisticFog(sigma_t=float(fog), name=f"sigma_t={float(fog):g}")


def simulate_realistic(scene=0, fog="thick", width=320, height=240, angles_deg=(90.0, 0.0),
                       fmod_hz=80e6, seed=0, noise=True, photons: Optional[int] = None,
                       effects: Iterable[str] = EFFECTS, **kw):
    """One capture of the realistic world (:class:`politof_node.capture.Capture`)."""
    freqs = [float(f) for f in np.atleast_1d(fmod_hz)]
    world = RealisticWorld.from_params(scene=scene, fog=fog, width=width, height=height,
                                       seed=seed, noise=noise, photons=photons, effects=effects,
                                       mc_freqs_hz=freqs, **kw)
    return world.capture(angles_deg=angles_deg, fmod_hz=fmod_hz)


# -- the paper's ground truth and the density table ----------------------------------------

def cross_depth(world: World, fmod_hz: float = 80e6, rng=None):
    """Depth [m] (H, W) of plain cross-polarized ToF from one rendered cross frame of
    ``world`` (noise as its sensor says), NaN where the surface is unlit or a tap saturates;
    and the taps (4, H, W) [DN]."""
    from .tune import cross_tof_depth
    taps = world.render_phase_frames(90.0, fmod_hz, np.arange(4) * np.pi / 2, rng=rng)
    d = cross_tof_depth(taps, world.rays, world.camera.light_offset_m, fmod_hz)
    ok = np.isfinite(world.depth_gt) & (taps.max(axis=0) < world.sensor.saturation_dn)
    return np.where(ok, d, np.nan).astype(np.float32), taps


def reference_depth(scene: int, width: int, height: int, fmod_hz: float = 80e6,
                    effects: Iterable[str] = EFFECTS, photons: Optional[int] = None,
                    seed: int = 0) -> np.ndarray:
    """The seed paper's ground truth: depth [m] (H, W) that the cross-polarized camera
    measures in the chamber *without fog*, noise-free (a long average), NaN where unlit or
    saturated. It keeps the chamber's own multipath (interreflections), which is no fog
    effect; the paper's Table 1 is against this reference."""
    sensor = SensorModel(noise=False)
    mc = MonteCarloConfig(seed=int(seed), **({} if photons is None else {"photons": int(photons)}))
    w = RealisticWorld(int(scene), "none", Camera.default(int(width), int(height)), sensor,
                       int(seed), effects=effects, mc=mc, mc_freqs_hz=(fmod_hz,))
    return cross_depth(w, fmod_hz)[0]


def mean_cross_rmse_cm(sigma_t: float, scenes: Sequence[int], width: int = 160,
                       height: int = 120, photons: int = 200_000, references=None,
                       crop: bool = True) -> float:
    """Mean over ``scenes`` of the noise-free cross-polarized depth RMSE [cm] against
    :func:`reference_depth`, within the paper's crop, at extinction ``sigma_t`` [1/m]."""
    from ..regions import paper_crop
    vals = []
    for s in scenes:
        ref = (references or {}).get(s)
        if ref is None:
            ref = reference_depth(s, width, height, photons=photons)
        w = RealisticWorld(int(s), float(sigma_t), Camera.default(width, height),
                           SensorModel(noise=False), 0, mc=MonteCarloConfig(photons=photons))
        d, _ = cross_depth(w)
        ok = np.isfinite(ref) & np.isfinite(d)
        if crop:
            ok &= paper_crop(d.shape)
        vals.append(float(np.sqrt(np.mean((d[ok] - ref[ok]) ** 2)) * 100))
    return float(np.mean(vals))


def solve_densities(targets_cm: Optional[Dict[str, float]] = None, scenes=tuple(range(9)),
                    width: int = 160, height: int = 120, photons: int = 200_000,
                    lo: float = 0.2, hi: float = 4.0, tol: float = 0.02, log=print):
    """sigma_t [1/m] per density whose mean cross-polarized RMSE (paper protocol) is the seed
    paper's Table 1 (bisection; the RMSE grows with sigma_t over the bracket)."""
    from .tune import PAPER_CROSS_RMSE_CM
    targets = targets_cm or PAPER_CROSS_RMSE_CM
    refs = {s: reference_depth(s, width, height, photons=photons) for s in scenes}
    out = {}
    for name, want in targets.items():
        a, b = lo, hi
        while b - a > tol:
            mid = 0.5 * (a + b)
            got = mean_cross_rmse_cm(mid, scenes, width, height, photons, refs)
            log(f"{name}: sigma_t {mid:.3f} /m -> {got:.2f} cm (want {want:.2f})")
            a, b = (mid, b) if got < want else (a, mid)
        out[name] = round(0.5 * (a + b), 3)
    return out


def reference_path(out_dir, scene: int):
    """Where :func:`write_realistic_set` keeps the paper-protocol reference of a scene."""
    from pathlib import Path
    return Path(out_dir) / f"scene{int(scene):02d}_reference_depth.npy"


def write_realistic_set(out_dir, scenes=range(6), fogs=("none", "thin", "medium", "thick"),
                        width: int = 320, height: int = 240, photons: int = 1_000_000,
                        seed: int = 0, effects: Iterable[str] = EFFECTS, fmod_hz=80e6,
                        progress=None):
    """Noisy realistic captures ``sceneNN_FOG.npz`` (cross + parallel, ``depth_gt`` the
    geometric truth) and per scene ``sceneNN_reference_depth.npy`` (:func:`reference_depth`,
    the paper's protocol) in ``out_dir``. Seeds: the capture of scene s uses seed
    ``seed + 1000*s + fog index`` for its Monte Carlo and its sensor noise. Returns the paths."""
    from pathlib import Path
    from ..capture import save_capture
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    jobs = [(s, f) for s in scenes for f in fogs]
    it = progress(jobs) if progress is not None else jobs
    for s, f in it:
        ref = reference_path(out, s)
        if not ref.exists():
            np.save(ref, reference_depth(s, width, height, fmod_hz, effects, photons,
                                         seed + 1000 * int(s) + 999))
        sd = seed + 1000 * int(s) + list(fogs).index(f)
        cap = simulate_realistic(scene=s, fog=f, width=width, height=height, seed=sd,
                                 photons=photons, effects=effects, fmod_hz=fmod_hz)
        paths.append(save_capture(out / f"scene{int(s):02d}_{f}.npz", cap))
    return paths
