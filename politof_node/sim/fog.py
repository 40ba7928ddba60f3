"""Fog: extinction, single-scattering backscatter with a Henyey-Greenstein phase function (a
forward lobe g = 0.85 plus a weak backward lobe for the droplets' glory), and the
depolarization model of the seed paper.

Units: lengths in metres, coefficients per metre of path, phase functions per steradian
(normalised to 1 over the sphere). The fog fills the slab ``z_start <= z <= z_end`` of the
optical frame; inside the chamber that is the chamber's interior (front opening at
z = 0.30 m to the back wall at z = 1.0 m). An *open* fog (``z_end`` None: a corridor, a road)
fills everything from the camera's window (z = :data:`WINDOW_Z_M`) on, with no back wall. A
leg of light from the source (or to the camera) to a point P has the fog length ``l_fog`` =
the part of the straight segment inside that slab.

Light that has crossed fog lengths ``l`` (summed over both legs) is attenuated by
``exp(-sigma_t * l)`` (Beer-Lambert, ballistic light). Its degree of polarization, for light
scattered back by the fog, is ``DoP = exp(-kappa * l)`` with ``kappa = sigma_t*(1-alpha)/alpha``:
so the polarized part decays as ``exp(-sigma_t*l/alpha)`` and the paper's relation
``sigma_i = alpha*sigma`` holds between the intensity and the total decay rates.

Backscatter into a pixel with unit ray v (single scattering, real source/camera geometry):

    B = integral over r of  albedo*sigma_t * p(theta(r)) * e(psi(r)) * exp(-sigma_t*l(r))
                            / |r*v - b|^2  dr

per unit source constant and pixel etendue: the slab volume of a pixel cone grows as r^2 dr and
its light reaches the lens with 1/r^2, so r^2 cancels. ``theta`` is the real scattering angle
between the source-to-point direction and the point-to-camera direction (near 180 degrees),
``e(psi)`` the source's emission profile at the angle psi from its axis, ``l(r)`` the fog length
of both legs. The integral runs from the fog start (the ray's crossing of z = z_start) to the
surface hit (``truncate_at_surface=True``, physically right) or on to the plane z = z_end
regardless of the surface (``False``, the default: the assumption of the paper's model, whose
integrals run past the target). Each slice contributes offset ``dB`` and phasor
``k0(f) * dB * exp(1j*2*pi*f*L(r)/c)`` with the path ``L(r) = r + |r*v - b|``.

In an open fog the integral always ends at the surface hit, or, where the pixel sees no
surface (sky), at the range :func:`open_fog_range` beyond which both legs together have lost
more than ``exp(-OPEN_FOG_OPTICAL_DEPTH)`` of the light (the rest of the integral to infinity
is below 1e-13 of it).

Quadrature: Gauss-Legendre per pixel on [r_a, r_b]; the integrand is smooth there (the fog
boundary is crossed only at r_a), so convergence is fast. The node count follows the span,
``clip(ceil((nodes_per_m + 2*(sigma_t + kappa)) * span), n_min, n_max)`` (30/m, at least 16,
at most 400 by default: 27-30 nodes in the chamber at the named densities), chosen per chunk of
pixels sorted by span, and the work is chunked to bound memory. Against a 256-800 node reference
the defaults agree to 1e-11 (offsets and phasors, relative) for sigma_t from 0.3 to 20 /m, both
truncation modes. An open fog starts a few centimetres from the lens, where the source's cone
first enters the pixel's view: the integrand rises from 0 to its peak within ~0.1 m and then
falls as 1/r^2 over tens of metres, so there each ray's span is cut at the fixed ranges
:data:`OPEN_FOG_BREAKS_M` and every piece gets its own Gauss-Legendre rule, with
:data:`OPEN_FOG_NODES_PER_M` (10/m, at least 8 per piece: the integrand is smooth within a
piece; against 12x the nodes the relative error is 4e-10).

Not modelled: multiple scattering (its depolarizing effect is what the DoP law stands for, its
intensity is not added), forward-scattered light around the target, fog shadows of objects
(the source-to-slice leg is not tested for occlusion), and ambient light scattered by the fog.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Dict, Optional, Sequence

import numpy as np

from ..units import radians_per_metre
from .geometry import CHAMBER_Z

#: where an open fog starts [m]: the camera's window, 2 cm in front of the lens and the source
WINDOW_Z_M = 0.02

#: an open fog's backscatter integral ends where both legs have this optical depth (sky pixels)
OPEN_FOG_OPTICAL_DEPTH = 30.0

#: ranges [m] at which an open fog's integral is cut into pieces (each its own quadrature)
OPEN_FOG_BREAKS_M = (0.06, 0.15, 0.35, 0.8, 1.6, 3.0, 5.0, 8.0, 12.0, 18.0, 27.0, 40.0, 60.0,
                     90.0)

#: an open fog's quadrature: nodes per metre and per piece at least (relative error 4e-10
#: against 12x the nodes at 80-100 MHz, visibility 4-15 m, sky pixels to 58 m)
OPEN_FOG_NODES_PER_M = 10.0
OPEN_FOG_N_MIN = 8

#: Koschmieder's constant: meteorological visibility V [m] = VISIBILITY_CONTRAST / sigma_t
VISIBILITY_CONTRAST = 3.912

#: the open scenes' named densities: meteorological visibility [m] (None: clear air)
VISIBILITIES_M: Dict[str, Optional[float]] = {"clear": None, "vis15": 15.0, "vis8": 8.0,
                                              "vis4": 4.0}


def sigma_t_from_visibility(visibility_m: Optional[float]) -> float:
    """Extinction [1/m] of a fog of meteorological visibility ``visibility_m`` [m]
    (Koschmieder, 2 % contrast: sigma_t = 3.912 / V); None or inf is clear air (0)."""
    if visibility_m is None or math.isinf(visibility_m):
        return 0.0
    if not visibility_m > 0:
        raise ValueError(f"visibility: must be > 0 m, got {visibility_m}")
    return VISIBILITY_CONTRAST / float(visibility_m)


#: extinction coefficient sigma_t [1/m] per named density, tuned (``python -m
#: politof_node.sim.tune --solve``, 320x240) so that the plain cross-polarized ToF depth RMSE,
#: mean over the object scenes 0-8 in the paper's centre crop, is the seed paper's Table 1
#: (2.78, 5.46, 9.11 cm); docs/SIMULATOR.md has the measured table.
FOGS: Dict[str, float] = {
    "none": 0.0,
    "thin": 0.50,
    "medium": 0.78,
    "thick": 1.06,
}


@dataclass(frozen=True)
class Fog:
    """A homogeneous fog in the slab ``z_start_m <= z <= z_end_m``, or from ``z_start_m`` on
    without end (``z_end_m`` None: an open fog, :meth:`open`).

    - ``sigma_t`` [1/m]: extinction coefficient (0: no fog)
    - ``albedo``: single-scattering albedo (scattering / extinction); water fog ~1 in the NIR
    - ``g``: Henyey-Greenstein asymmetry (fog droplets scatter forward strongly)
    - ``alpha``: medium parameter of the DoP decay, kappa = sigma_t*(1-alpha)/alpha
    - ``truncate_at_surface``: end the backscatter integral at the surface hit (True) or
      run it on to z = z_end_m (False, the paper's model assumption; default). An open fog
      has no z_end_m to run on to: it must be True there
    - ``back_fraction``, ``g_back``: the backward lobe of the two-term HG phase function
      ``(1-w)*HG(g) + w*HG(-g_back)``, w = 0.03 and g_back = 0.7 by default. A plain HG with
      g = 0.85 has p(180 deg) = 0.0035 /sr, a lidar ratio of ~290 sr, while water fog's glory
      gives ~18-20 sr; the lobe brings p(180 deg) to 0.048 /sr (lidar ratio 21 sr). Without it
      (``back_fraction=0``) matching the paper's depth errors needs so much extinction that
      the far target drowns in read noise. FOGS is tuned with the lobe.
    - ``name``: the density's name in metadata
    """

    sigma_t: float = 0.0
    albedo: float = 0.99
    g: float = 0.85
    alpha: float = 0.4
    back_fraction: float = 0.03
    g_back: float = 0.7
    z_start_m: float = CHAMBER_Z[0]
    z_end_m: Optional[float] = CHAMBER_Z[1]
    truncate_at_surface: bool = False
    name: str = "custom"

    def __post_init__(self):
        if not self.sigma_t >= 0:
            raise ValueError(f"sigma_t: must be >= 0 [1/m], got {self.sigma_t}")
        if not 0 <= self.albedo <= 1:
            raise ValueError(f"albedo: must be in [0, 1], got {self.albedo}")
        if not -1 < self.g < 1:
            raise ValueError(f"g: must be in (-1, 1), got {self.g}")
        if not 0 < self.alpha < 1:
            raise ValueError(f"alpha: must be in (0, 1), got {self.alpha}")
        if not 0 <= self.back_fraction <= 1 or not 0 <= self.g_back < 1:
            raise ValueError("back_fraction must be in [0, 1] and g_back in [0, 1)")
        if self.z_end_m is None:
            if not self.truncate_at_surface:
                raise ValueError("an open fog (z_end_m None) has no back wall to integrate on "
                                 "to: truncate_at_surface must be True")
        elif not self.z_end_m > self.z_start_m:
            raise ValueError("z_end_m must be beyond z_start_m")

    @classmethod
    def open(cls, sigma_t: float = 0.0, name: str = "custom", **kw) -> "Fog":
        """An open fog of extinction ``sigma_t`` [1/m]: from the camera's window
        (:data:`WINDOW_Z_M`) on, no back wall, backscatter ending at each surface."""
        kw.setdefault("z_start_m", WINDOW_Z_M)
        return cls(sigma_t=sigma_t, z_end_m=None, truncate_at_surface=True, name=name, **kw)

    @classmethod
    def visibility(cls, name: str, **kw) -> "Fog":
        """The open fog of :data:`VISIBILITIES_M` ``name`` ("clear", "vis15", "vis8",
        "vis4"), sigma_t = 3.912 / V."""
        if name not in VISIBILITIES_M:
            raise ValueError(f"fog: unknown visibility {name!r}; known: "
                             f"{', '.join(VISIBILITIES_M)}")
        return cls.open(sigma_t_from_visibility(VISIBILITIES_M[name]), name=name, **kw)

    @property
    def is_open(self) -> bool:
        """True for an open fog (no back wall)."""
        return self.z_end_m is None

    @classmethod
    def named(cls, name: str, **kw) -> "Fog":
        """The density ``name`` of :data:`FOGS` ("none", "thin", "medium", "thick")."""
        if name not in FOGS:
            raise ValueError(f"fog: unknown density {name!r}; known: {', '.join(FOGS)}")
        return cls(sigma_t=FOGS[name], name=name, **kw)

    @property
    def kappa(self) -> float:
        """DoP decay rate [1/m of fog path]."""
        return self.sigma_t * (1.0 - self.alpha) / self.alpha

    @property
    def sigma_s(self) -> float:
        """Scattering coefficient [1/m]."""
        return self.albedo * self.sigma_t

    def with_(self, **kw) -> "Fog":
        return replace(self, **kw)

    def phase_function(self, cos_theta):
        """The fog's phase function [1/sr] at the scattering angle's cosine."""
        p = henyey_greenstein(cos_theta, self.g)
        if self.back_fraction > 0:
            p = (1.0 - self.back_fraction) * p + self.back_fraction * henyey_greenstein(
                cos_theta, -self.g_back)
        return p


def henyey_greenstein(cos_theta, g: float):
    """HG phase function [1/sr] at the scattering angle's cosine (1 = forward)."""
    if g == 0.0:
        return np.full(np.shape(cos_theta), 1.0 / (4.0 * np.pi))
    gg = g * g
    den = 1.0 + gg - 2.0 * g * np.asarray(cos_theta)
    return (1.0 - gg) / (4.0 * np.pi) / (den * np.sqrt(den))


def open_fog_range(sigma_t: float) -> float:
    """Range [m] at which an open fog's backscatter integral ends where no surface ends it:
    both legs (about 2 r) reach the optical depth :data:`OPEN_FOG_OPTICAL_DEPTH`."""
    return OPEN_FOG_OPTICAL_DEPTH / (2.0 * float(sigma_t))


def fog_length(points: np.ndarray, origin: np.ndarray, z_start: float,
               z_end: Optional[float], dist: Optional[np.ndarray] = None) -> np.ndarray:
    """Length [m] of the segment from ``origin`` (3,) to each point (..., 3) inside the slab
    z_start <= z <= z_end (``z_end`` None: no end). ``dist`` = |point - origin| if already
    known. The origin must lie in front of the slab (origin z < z_start), as the camera and
    the source do."""
    origin = np.asarray(origin, dtype=np.float64)
    if z_end is None:
        z_end = np.inf
    pz = points[..., 2]
    if dist is None:
        dist = np.linalg.norm(points - origin, axis=-1)
    oz = origin[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (np.minimum(pz, z_end) - z_start) / (pz - oz)
    return dist * np.clip(np.nan_to_num(frac, nan=0.0), 0.0, 1.0)


@functools.lru_cache(maxsize=64)
def _gauss_legendre(n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    return x, w


@dataclass
class Backscatter:
    """Backscatter integrals of N rays, per unit source constant and pixel etendue.

    ``s_pol``, ``s_unpol`` (N,) [1/sr/m^2]: offsets of the polarized (DoP) and unpolarized
    (1 - DoP) parts; ``z_pol``, ``z_unpol`` (F, N) complex: the same integrals weighted by
    ``exp(1j*2*pi*f*L/c)`` for each frequency (k0 not applied). ``n_nodes`` (N,) int.
    """

    s_pol: np.ndarray
    s_unpol: np.ndarray
    z_pol: np.ndarray
    z_unpol: np.ndarray
    n_nodes: np.ndarray


def ray_quadrature(r_a, span, active, per_m: float, n_min: int, n_max: int,
                   chunk_elems: int):
    """Gauss-Legendre nodes along rays, in chunks: yields ``(idx, r, wt, n)`` with ``idx``
    (m,) ray indices, ``r`` (m, n) node ranges [m] on [r_a, r_a + span], ``wt`` (m, n)
    weights [m] and the node count n.

    Rays ``active`` are sorted by span and walked from the longest down, so each chunk gets
    the node count (``per_m`` per metre, clipped to [n_min, n_max]) its longest span needs,
    and ``chunk_elems`` bounds the memory of one chunk.
    """
    order = active[np.argsort(span[active], kind="stable")]
    r_a = np.asarray(r_a)
    i = order.size
    while i > 0:
        n = int(np.clip(np.ceil(per_m * span[order[i - 1]]), n_min, n_max))
        m = max(1, chunk_elems // n)
        idx = order[max(0, i - m):i]
        i -= idx.size
        x, w = _gauss_legendre(n)
        half = 0.5 * span[idx][:, None]
        yield idx, r_a[idx][:, None] + half * (1.0 + x[None, :]), half * w[None, :], n


def integration_pieces(r_a: np.ndarray, r_b: np.ndarray, open_fog: bool):
    """The integration limits (lo, hi) (N,) [m] of each piece of the rays' spans: the whole
    span in a slab fog; an open fog's span cut at :data:`OPEN_FOG_BREAKS_M`."""
    r_a = np.asarray(r_a, dtype=np.float64)
    r_b = np.asarray(r_b, dtype=np.float64)
    if not open_fog:
        return [(r_a, r_b)]
    edges = (0.0,) + OPEN_FOG_BREAKS_M + (np.inf,)
    return [(np.clip(lo, r_a, r_b), np.clip(hi, r_a, r_b)) for lo, hi in zip(edges, edges[1:])]


def backscatter(rays: np.ndarray, r_a: np.ndarray, r_b: np.ndarray, source: Sequence[float],
                fog: Fog, freqs_hz: Sequence[float], emission_cos_power: float = 3.0,
                nodes_per_m: float = 30.0, n_min: int = 16, n_max: int = 400,
                chunk_elems: int = 1 << 19, phase_function=None) -> Backscatter:
    """Integrate the single-scattering backscatter along each ray from ``r_a`` to ``r_b``.

    ``rays`` (N, 3) unit directions; ``r_a``, ``r_b`` (N,) [m] the integration limits along
    them (nothing where r_b <= r_a; finite: an open fog's sky pixels end at
    :func:`open_fog_range`); ``source`` (3,) [m]; ``freqs_hz`` (F,). The fog slab
    bounds of ``fog`` define the fog lengths of both legs. ``phase_function(cos_theta)``
    replaces the fog's own (tests use a constant). See the module docstring for the
    integrand; returns a :class:`Backscatter`. ``n_nodes`` counts the nodes of all pieces.
    """
    rays = np.asarray(rays, dtype=np.float64)
    N = rays.shape[0]
    b = np.asarray(source, dtype=np.float64)
    freqs = np.atleast_1d(np.asarray(freqs_hz, dtype=np.float64))
    F = freqs.size
    out_sp = np.zeros(N)
    out_su = np.zeros(N)
    out_zp = np.zeros((F, N), dtype=np.complex128)
    out_zu = np.zeros((F, N), dtype=np.complex128)
    n_used = np.zeros(N, dtype=np.int64)
    span = np.asarray(r_b, dtype=np.float64) - np.asarray(r_a, dtype=np.float64)
    active = np.flatnonzero((span > 0) & np.isfinite(span))
    if fog.sigma_t <= 0 or fog.albedo <= 0 or active.size == 0:
        return Backscatter(out_sp, out_su, out_zp, out_zu, n_used)
    pf = phase_function or fog.phase_function
    sig, kap, z0 = fog.sigma_t, fog.kappa, fog.z_start_m
    z1 = np.inf if fog.z_end_m is None else fog.z_end_m
    kf = radians_per_metre(freqs)                 # rad per metre of path
    # dense fog concentrates the polarized part near r_a (decay 2*(sigma_t + kappa) per metre
    # of range): more nodes per metre keep the rule converged there
    per_m = nodes_per_m + 2.0 * (sig + kap)
    for k, (lo, hi) in enumerate(integration_pieces(r_a, r_b, fog.is_open)):
        span = hi - lo
        active = np.flatnonzero((span > 0) & np.isfinite(span))
        for idx, r, wt, n in ray_quadrature(lo, span, active, per_m, n_min, n_max,
                                            chunk_elems):
            v = rays[idx]
            vx, vy, vz = v[:, 0:1], v[:, 1:2], v[:, 2:3]
            pz = r * vz
            dx = r * vx - b[0]
            dy = r * vy - b[1]
            dz = pz - b[2]
            d2 = dx * dx + dy * dy + dz * dz
            ds = np.sqrt(d2)
            # scattering angle: from (P - b)/|P - b| into -v
            cos_th = -(dx * vx + dy * vy + dz * vz) / ds
            emit = np.clip(dz / ds, 0.0, 1.0) ** emission_cos_power
            zc = np.minimum(pz, z1)
            l_cam = r * np.clip((zc - z0) / pz, 0.0, 1.0)
            l_src = ds * np.clip((zc - z0) / dz, 0.0, 1.0)
            lt = l_cam + l_src
            base = (fog.sigma_s * wt) * pf(cos_th) * emit * np.exp(-sig * lt) / d2
            pol = base * np.exp(-kap * lt)
            unp = base - pol
            L = r + ds
            zp = np.empty((F, idx.size), dtype=np.complex128)
            zu = np.empty((F, idx.size), dtype=np.complex128)
            for j in range(F):
                ph = kf[j] * L
                c = np.cos(ph)
                s = np.sin(ph)
                zp[j] = (pol * c).sum(axis=1) + 1j * (pol * s).sum(axis=1)
                zu[j] = (unp * c).sum(axis=1) + 1j * (unp * s).sum(axis=1)
            if k == 0:          # the slab fog's single piece: stored as summed, bit for bit
                out_sp[idx] = pol.sum(axis=1)
                out_su[idx] = unp.sum(axis=1)
                out_zp[:, idx] = zp
                out_zu[:, idx] = zu
                n_used[idx] = n
            else:
                out_sp[idx] += pol.sum(axis=1)
                out_su[idx] += unp.sum(axis=1)
                out_zp[:, idx] += zp
                out_zu[:, idx] += zu
                n_used[idx] += n
    return Backscatter(out_sp, out_su, out_zp, out_zu, n_used)
