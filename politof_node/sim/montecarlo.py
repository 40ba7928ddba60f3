"""Polarized Monte Carlo light transport in the fog chamber (Stokes vectors, Mie phase matrix).

What it computes, per unit source constant C (the simulator's radiometric unit; see
:mod:`politof_node.sim.world`): every path from the polarized source through the fog and off
the chamber's surfaces, to the camera, with its path length (so its iToF phasor at any
modulation frequency) and its Stokes vector. Two kinds of estimate are recorded:

- **Volume** (light the fog sends to the camera): at every scattering vertex x the *local
  estimate* (next-event estimation towards the camera, a point)
  ``w * albedo * M(theta_c) R(phi_c) S * exp(-sigma_t l_cam(x)) / |x|^2`` is binned by the
  pixel x projects to (``bin_px`` x ``bin_px`` blocks of full-resolution pixels) and by its
  range |x| (``dr_m`` shells), divided by the block's solid angle. Summing a block's shells up
  to a pixel's surface range gives that pixel's backscatter ``integral ... dr`` in the units
  of :func:`politof_node.sim.fog.backscatter`: truncation at the surface is visibility (a
  vertex behind the surface a pixel sees is hidden from it).
- **Surface** (light reaching visible surfaces other than straight from the source): every
  arrival of a photon at a surface point that the camera sees (its projected pixel shows the
  same surface at the same range), except a photon's first arrival without any scattering
  (the direct light, which the simulator computes exactly), is binned by block and surface;
  divided by the visible area of that surface in the block it is the *indirect irradiance*
  E_ind [per unit C, 1/m^2]: fog-forward-scattered source light arriving late on the target
  (class ``forward``) and light from other surfaces (``interreflection``). A Lambertian
  surface of reflectance rho then sends ``rho/pi * E_ind * exp(-sigma_t l_cam)`` to its pixel,
  as it does with its direct irradiance. The phasor is stored relative to the direct path to
  the point (``exp(1j*k*(L - |x - b|))``), so it is the delay alone and smooth over a block.

Stokes conventions (Bohren & Huffman; :mod:`politof_node.sim.mie`): each photon carries a unit
direction u, a reference vector e1 perpendicular to it, e2 = u x e1, and S = (I, Q, U, V)
normalised to I = 1 (its weight w carries the energy); Q is along e1 minus along e2, U along
(e1 + e2)/sqrt(2) minus the other diagonal. Rotating the reference by phi (from e1 towards e2)
maps (Q, U) to (Q cos 2phi + U sin 2phi, -Q sin 2phi + U cos 2phi). A scattering event picks
theta from m11, phi from ``1 + (m12/m11)(Q cos 2phi + U sin 2phi)`` (rejection), rotates S
into the scattering plane, applies the Mueller matrix and renormalises. The source emits
light polarized along the camera's x axis (its polarizer). At the camera, Stokes vectors are
referred to the x axis projected perpendicular to the arriving direction d, with e2 = d x e1:
``Q`` is what a polarizer along the source's passes minus what a crossed one passes, ``U``
the same at +-45 degrees.

Open scenes (a corridor, a road: ``Medium.z_end_m`` None): the fog fills everything from the
camera's window on, the source emits into its whole forward hemisphere (no chamber opening),
and photons further than ``MonteCarloConfig.escape_m`` from the camera are lost (counted as
``lost_far``): from there, two legs through the fog return less than exp(-2 sigma_t
escape_m) of their light. :func:`open_config` is the binning for them.

Surfaces: Lambertian, reflectance from the scene, depolarizing (the 2 % residual
polarization of the simulator's direct target light is left to the direct part). Photons
that leave the chamber through its open front (z < z_start) are lost: nothing outside
returns light. Russian roulette below ``roulette_below`` of the starting weight, and at most
``max_events`` events per photon (orders beyond that carry < 1e-4 of the light in the
chamber's dark walls).

Everything is vectorised over a batch of photons; cost ~1 us per photon event per scene
primitive. Only undistorted cameras (the binning projects with K).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Dict, Optional, Sequence

import numpy as np

from ..units import radians_per_metre
from .geometry import CHAMBER_X, CHAMBER_Y, cast
from .mie import PhaseMatrix

#: volume classes: first scattering with no surface before it; later fog events with no
#: surface before; any fog event after a surface reflection (glow around lit surfaces)
VOLUME_CLASSES = ("single", "multiple", "reflected")
#: surface classes: light scattered by the fog on its way from the source; after >= 1 surface
SURFACE_CLASSES = ("forward", "interreflection")


@dataclass(frozen=True)
class Medium:
    """Homogeneous fog filling the chamber from ``z_start_m`` to ``z_end_m`` (the back wall),
    or everything beyond ``z_start_m`` (``z_end_m`` None: an open scene).

    ``sigma_t`` [1/m] extinction; ``phase`` its :class:`PhaseMatrix` (whose albedo is used).
    """

    sigma_t: float
    phase: PhaseMatrix
    z_start_m: float = 0.30
    z_end_m: Optional[float] = 1.00

    @property
    def is_open(self) -> bool:
        return self.z_end_m is None

    @property
    def z_end(self) -> float:
        """The fog's far end [m] as a number (inf when open)."""
        return np.inf if self.z_end_m is None else float(self.z_end_m)

    @property
    def albedo(self) -> float:
        return float(self.phase.albedo)


@dataclass
class MonteCarloConfig:
    """``photons`` traced in batches of ``batch``; binning ``bin_px`` [px] x ``dr_m`` [m] of
    range up to ``r_max_m`` (``bin_px=None``: the caller chooses, RealisticWorld takes 1/20 of
    the image width); ``max_events`` per photon; ``seed`` of the generator."""

    photons: int = 400_000
    batch: int = 50_000
    bin_px: Optional[int] = None
    dr_m: float = 0.025
    r_min_m: float = 0.30
    r_max_m: float = 1.35
    max_events: int = 16
    roulette_below: float = 0.02
    seed: int = 0
    #: visible-surface test: the arrival's range must be within this of the pixel's [m]
    surface_tolerance_m: float = 0.015
    #: photons further than this from the camera [m] are lost (open scenes; None: never)
    escape_m: Optional[float] = None

    def __post_init__(self):
        if self.photons < 1 or self.batch < 1 or (self.bin_px is not None and self.bin_px < 1):
            raise ValueError("photons, batch and bin_px must be >= 1")
        if not 0 < self.dr_m < self.r_max_m - self.r_min_m:
            raise ValueError("dr_m must be > 0 and smaller than the range span")


def open_config(**kw) -> MonteCarloConfig:
    """A :class:`MonteCarloConfig` for open scenes: range shells of 0.1 m from the camera's
    window to 40 m, photons lost beyond 60 m, and a visible-surface tolerance of 0.3 m
    (a wall seen at a grazing angle spans decimetres of range within one pixel; the
    arrival must still be on the pixel's own surface) (``kw`` overrides any field)."""
    from .fog import WINDOW_Z_M
    base = dict(dr_m=0.1, r_min_m=WINDOW_Z_M, r_max_m=40.0, escape_m=60.0,
                surface_tolerance_m=0.3)
    base.update(kw)
    return MonteCarloConfig(**base)


# -- geometry helpers -----------------------------------------------------------------------

def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _normalize(a):
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def _perp_reference(u, axis=np.array([1.0, 0.0, 0.0])):
    """Unit vectors (N, 3): ``axis`` projected perpendicular to the unit directions u (N, 3)
    (another axis where u is nearly parallel to it)."""
    e = axis[None, :] - _dot(u, np.broadcast_to(axis, u.shape))[:, None] * u
    n = np.linalg.norm(e, axis=1)
    bad = n < 1e-6
    if np.any(bad):
        alt = np.array([0.0, 1.0, 0.0])
        e[bad] = alt - (u[bad] @ alt)[:, None] * u[bad]
        n[bad] = np.linalg.norm(e[bad], axis=1)
    return e / n[:, None]


def scatter_toward(u, e1, S, d, phase: PhaseMatrix):
    """Stokes (I, Q, U) [1/sr] of light arriving along ``u`` (N, 3) with reference ``e1``
    (N, 3) and Stokes ``S`` (N, 4), scattered once into the unit directions ``d`` (N, 3),
    referred to the camera frame (x axis projected perpendicular to d). Per unit incident
    intensity: I is ``m11 + m12*Q'`` of the scattering-plane frame."""
    cos_t = np.clip(_dot(u, d), -1.0, 1.0)
    dperp = d - cos_t[:, None] * u
    sin_t = np.linalg.norm(dperp, axis=1)
    tiny = sin_t < 1e-12
    e1p = np.where(tiny[:, None], e1, dperp / np.where(tiny, 1.0, sin_t)[:, None])
    e2 = np.cross(u, e1)
    c = _dot(e1p, e1)
    s = _dot(e1p, e2)
    cos2, sin2 = c * c - s * s, 2.0 * c * s
    q1 = S[:, 1] * cos2 + S[:, 2] * sin2
    u1 = -S[:, 1] * sin2 + S[:, 2] * cos2
    m11, m12, m33, m34 = phase.elements(cos_t)
    I2 = m11 * S[:, 0] + m12 * q1
    Q2 = m12 * S[:, 0] + m11 * q1
    U2 = m33 * u1 + m34 * S[:, 3]
    e1c = -sin_t[:, None] * u + cos_t[:, None] * e1p
    e2c = np.cross(d, e1c)
    xc = _perp_reference(d)
    cb = _dot(xc, e1c)
    sb = _dot(xc, e2c)
    cos2b, sin2b = cb * cb - sb * sb, 2.0 * cb * sb
    return I2, Q2 * cos2b + U2 * sin2b, -Q2 * sin2b + U2 * cos2b


def _sample_scatter(u, e1, S, phase: PhaseMatrix, rng):
    """One scattering event: new (u, e1, S) with S renormalised to I = 1."""
    n = u.shape[0]
    theta = phase.sample_theta(rng.random(n))
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    m11, m12, m33, m34 = phase.elements(cos_t)
    a = np.where(m11 > 0, m12 / np.where(m11 > 0, m11, 1.0), 0.0)
    Q, U = S[:, 1], S[:, 2]
    bound = 1.0 + np.abs(a) * np.sqrt(Q * Q + U * U)
    phi = np.empty(n)
    todo = np.arange(n)
    while todo.size:
        ph = 2.0 * np.pi * rng.random(todo.size)
        acc = rng.random(todo.size) * bound[todo] <= 1.0 + a[todo] * (
            Q[todo] * np.cos(2 * ph) + U[todo] * np.sin(2 * ph))
        phi[todo[acc]] = ph[acc]
        todo = todo[~acc]
    cp, sp = np.cos(phi), np.sin(phi)
    e2 = np.cross(u, e1)
    e1p = cp[:, None] * e1 + sp[:, None] * e2
    cos2, sin2 = cp * cp - sp * sp, 2.0 * cp * sp
    q1 = Q * cos2 + U * sin2
    u1 = -Q * sin2 + U * cos2
    I2 = m11 + m12 * q1
    S2 = np.empty_like(S)
    S2[:, 0] = 1.0
    S2[:, 1] = (m12 + m11 * q1) / I2
    S2[:, 2] = (m33 * u1 + m34 * S[:, 3]) / I2
    S2[:, 3] = (-m34 * u1 + m33 * S[:, 3]) / I2
    un = cos_t[:, None] * u + sin_t[:, None] * e1p
    en = -sin_t[:, None] * u + cos_t[:, None] * e1p
    # renormalise against round-off drift over many events
    un = _normalize(un)
    en = _normalize(en - _dot(en, un)[:, None] * un)
    return un, en, S2


def _lambertian(normal, rng):
    """Cosine-weighted unit directions (N, 3) about the unit normals (N, 3)."""
    n = normal.shape[0]
    r1, r2 = rng.random(n), rng.random(n)
    ct = np.sqrt(1.0 - r1)
    st = np.sqrt(r1)
    ph = 2.0 * np.pi * r2
    t1 = _perp_reference(normal)
    t2 = np.cross(normal, t1)
    return (ct[:, None] * normal + (st * np.cos(ph))[:, None] * t1
            + (st * np.sin(ph))[:, None] * t2)


def opening_intensity_integral(source, z_open: float = 0.30, emission_cos_power: float = 3.0,
                               n: int = 800) -> float:
    """Integral of the emission profile ``cos(psi)^m`` over the solid angle of the chamber's
    open front seen from ``source`` (3,) [m] [sr]: the power entering the chamber per unit
    source constant (midpoint rule on the opening, n x n/2 cells)."""
    b = np.asarray(source, dtype=np.float64)
    nx, ny = n, max(n // 2, 8)
    xs = CHAMBER_X[0] + (np.arange(nx) + 0.5) * (CHAMBER_X[1] - CHAMBER_X[0]) / nx
    ys = CHAMBER_Y[0] + (np.arange(ny) + 0.5) * (CHAMBER_Y[1] - CHAMBER_Y[0]) / ny
    X, Y = np.meshgrid(xs - b[0], ys - b[1])
    Z = z_open - b[2]
    d = np.sqrt(X * X + Y * Y + Z * Z)
    dA = (CHAMBER_X[1] - CHAMBER_X[0]) * (CHAMBER_Y[1] - CHAMBER_Y[0]) / (nx * ny)
    return float(np.sum((Z / d) ** emission_cos_power * Z / d ** 3) * dA)


def _emit(n, source, z_open, m_pow, rng, chamber: bool = True):
    """n directions (N, 3) from the cos^m profile that enter the open front (``chamber``;
    else every forward direction: an open scene), and the points (N, 3) where they cross
    the plane z = z_open."""
    b = np.asarray(source, dtype=np.float64)
    dirs, pts = [], []
    got = 0
    while got < n:
        k = int(1.6 * (n - got)) + 64
        ct = rng.random(k) ** (1.0 / (m_pow + 1.0))
        st = np.sqrt(1.0 - ct * ct)
        ph = 2.0 * np.pi * rng.random(k)
        u = np.stack([st * np.cos(ph), st * np.sin(ph), ct], axis=1)
        t = (z_open - b[2]) / u[:, 2]
        p = b + t[:, None] * u
        ok = ((p[:, 0] > CHAMBER_X[0]) & (p[:, 0] < CHAMBER_X[1])
              & (p[:, 1] > CHAMBER_Y[0]) & (p[:, 1] < CHAMBER_Y[1])) if chamber else \
            (u[:, 2] > 0)
        dirs.append(u[ok])
        pts.append(p[ok])
        got += int(ok.sum())
    return np.concatenate(dirs)[:n], np.concatenate(pts)[:n]


# -- the result ---------------------------------------------------------------------------

@dataclass
class MonteCarloResult:
    """Binned estimates of one run (units per unit source constant C).

    Volume tables ``vol_I``, ``vol_Q``, ``vol_U`` (C_v, BV, BU, NR) [1/(sr m^2) * m, i.e. the
    ``backscatter`` integral's unit, per block solid angle] and ``vol_zI``/``zQ``/``zU``
    (F, C_v, BV, BU, NR) complex (the same weighted by ``exp(1j*k*L)``, k = 2 pi f / c, L the
    whole path); C_v indexes :data:`VOLUME_CLASSES`, shells [r_edges[j], r_edges[j+1]).
    Surface tables ``surf_w`` (C_s, S, BV, BU) [1/m^2 * m^2: summed weight] and ``surf_z``
    (F, C_s, S, BV, BU) complex (weighted by the delay phasor) by class, surface index and
    block, and ``surf_area`` (S, BV, BU) [m^2] visible area of each surface in each block.
    """

    shape: tuple
    bin_px: int
    r_edges: np.ndarray
    freqs_hz: np.ndarray
    vol_I: np.ndarray
    vol_Q: np.ndarray
    vol_U: np.ndarray
    vol_zI: np.ndarray
    vol_zQ: np.ndarray
    vol_zU: np.ndarray
    surf_w: np.ndarray
    surf_z: np.ndarray
    surf_area: np.ndarray
    photons: int
    power_in: float
    seconds: float
    events: int
    info: Dict[str, float] = field(default_factory=dict)

    def freq_index(self, fmod_hz: float) -> int:
        i = int(np.argmin(np.abs(self.freqs_hz - float(fmod_hz))))
        if abs(self.freqs_hz[i] - float(fmod_hz)) > 1.0:
            raise KeyError(f"the Monte Carlo run has no frequency {fmod_hz:g} Hz")
        return i

    def _pixel_coords(self):
        H, W = self.shape
        g = self.bin_px
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        return (v + 0.5) / g - 0.5, (u + 0.5) / g - 0.5

    def volume_per_pixel(self, range_m, classes: Sequence[str] = ("multiple", "reflected"),
                         fmod_hz: Optional[float] = None):
        """Per-pixel volume light up to each pixel's range ``range_m`` (H, W) [m].

        Returns (s_I, s_Q, s_U) (H, W) float64 and, with ``fmod_hz``, (z_I, z_Q, z_U) (H, W)
        complex, in the units of :func:`politof_node.sim.fog.backscatter` (per unit C, without
        the lens vignetting). Shells are summed up to the range with the last one prorated;
        blocks are interpolated bilinearly.
        """
        ci = [VOLUME_CLASSES.index(c) for c in classes]
        tabs = [self.vol_I[ci].sum(0), self.vol_Q[ci].sum(0), self.vol_U[ci].sum(0)]
        if fmod_hz is not None:
            j = self.freq_index(fmod_hz)
            tabs += [self.vol_zI[j, ci].sum(0), self.vol_zQ[j, ci].sum(0), self.vol_zU[j, ci].sum(0)]
        r = np.asarray(range_m, dtype=np.float64)
        edges = self.r_edges
        dr = edges[1] - edges[0]
        nr = edges.size - 1
        t = np.clip((r - edges[0]) / dr, 0.0, nr)
        k = np.minimum(t.astype(np.intp), nr - 1)
        frac = t - k
        cv, cu = self._pixel_coords()
        v0, u0, v1, u1, fv, fu = _bilinear_corners(tabs[0].shape[:2], cv, cu)
        out = []
        for T in tabs:
            cum = np.concatenate([np.zeros(T.shape[:2] + (1,), T.dtype), np.cumsum(T, axis=2)],
                                 axis=2)                      # (BV, BU, NR + 1)

            def at(vi, ui):
                c0 = cum[vi, ui, k]
                c1 = cum[vi, ui, k + 1]
                return c0 + (c1 - c0) * frac
            val = ((1 - fv) * ((1 - fu) * at(v0, u0) + fu * at(v0, u1))
                   + fv * ((1 - fu) * at(v1, u0) + fu * at(v1, u1)))
            out.append(val)
        return tuple(out)

    def indirect_irradiance(self, surface_id, classes: Sequence[str] = SURFACE_CLASSES,
                            fmod_hz: Optional[float] = None, smooth_blocks: int = 1):
        """Indirect irradiance per pixel (H, W) [per unit C, 1/m^2] of the surface each pixel
        sees (``surface_id`` (H, W) int), and with ``fmod_hz`` its delay phasor (H, W) complex
        (relative to the direct path). Normalised convolution per surface: summed weights and
        areas are box-averaged over (2*smooth_blocks + 1)^2 blocks, interpolated bilinearly
        to the pixels, then divided."""
        import cv2
        ci = [SURFACE_CLASSES.index(c) for c in classes]
        sid = np.asarray(surface_id)
        H, W = self.shape
        E = np.zeros((H, W))
        Ez = np.zeros((H, W), np.complex128) if fmod_hz is not None else None
        j = self.freq_index(fmod_hz) if fmod_hz is not None else None
        cv, cu = self._pixel_coords()
        k = 2 * int(smooth_blocks) + 1
        for s in np.unique(sid):
            if s < 0 or s >= self.surf_area.shape[0]:
                continue
            m = sid == s
            A = cv2.blur(self.surf_area[s].astype(np.float32), (k, k),
                         borderType=cv2.BORDER_CONSTANT)
            planes = [self.surf_w[ci, s].sum(0)]
            if j is not None:
                zz = self.surf_z[j, ci, s].sum(0)
                planes += [zz.real, zz.imag]
            sm = [cv2.blur(p.astype(np.float32), (k, k), borderType=cv2.BORDER_CONSTANT)
                  for p in planes]
            pts_v, pts_u = cv[m], cu[m]
            den = _bilinear(A, pts_v, pts_u)
            ok = den > 0
            vals = [_bilinear(p, pts_v, pts_u) for p in sm]
            e = np.zeros(den.shape)
            e[ok] = vals[0][ok] / den[ok]
            E[m] = e
            if j is not None:
                z = np.zeros(den.shape, np.complex128)
                z[ok] = (vals[1][ok] + 1j * vals[2][ok]) / den[ok]
                Ez[m] = z
        return E, Ez


def _bilinear_corners(shape, v, u):
    """(v0, u0, v1, u1, fv, fu): the four neighbouring cells of a (BV, BU) block grid
    around fractional block coordinates ``v``, ``u`` and the weights of the upper ones,
    clamped to the grid."""
    BV, BU = shape
    v0 = np.clip(np.floor(v).astype(np.intp), 0, BV - 1)
    u0 = np.clip(np.floor(u).astype(np.intp), 0, BU - 1)
    v1 = np.minimum(v0 + 1, BV - 1)
    u1 = np.minimum(u0 + 1, BU - 1)
    fv = np.clip(v - v0, 0.0, 1.0)
    fu = np.clip(u - u0, 0.0, 1.0)
    return v0, u0, v1, u1, fv, fu


def _bilinear(img, v, u):
    """Bilinear samples of ``img`` (BV, BU) at fractional block coordinates, clamped."""
    v0, u0, v1, u1, fv, fu = _bilinear_corners(img.shape, v, u)
    img = img.astype(np.float64)
    return ((1 - fv) * ((1 - fu) * img[v0, u0] + fu * img[v0, u1])
            + fv * ((1 - fu) * img[v1, u0] + fu * img[v1, u1]))


# -- the transport ------------------------------------------------------------------------

def run(scene, camera, medium: Medium, range_m, surface_id, normal, freqs_hz=(80e6,),
        config: Optional[MonteCarloConfig] = None, record_orders: bool = True) -> MonteCarloResult:
    """Trace ``config.photons`` photons through ``scene`` (:class:`~.geometry.Scene`) seen by
    ``camera`` (:class:`~.geometry.Camera`, no distortion) in ``medium``.

    ``range_m`` (H, W) range [m] of each pixel's surface, ``surface_id`` (H, W) int its index
    in ``scene.surfaces``, ``normal`` (H, W, 3) its unit normal (towards the camera): the
    visible-surface test and visible areas. ``freqs_hz`` the modulation frequencies whose
    phasors are accumulated. Returns a :class:`MonteCarloResult`.
    """
    cfg = config or MonteCarloConfig()
    if camera.dist is not None:
        raise ValueError("the Monte Carlo bins with the pinhole K: use a camera without distortion")
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    H, W = camera.shape
    K = camera.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    g = int(cfg.bin_px) if cfg.bin_px is not None else max(2, int(round(W / 20)))
    BV, BU = -(-H // g), -(-W // g)
    r_edges = np.arange(cfg.r_min_m, cfg.r_max_m + 0.5 * cfg.dr_m, cfg.dr_m)
    NR = r_edges.size - 1
    freqs = np.atleast_1d(np.asarray(freqs_hz, dtype=np.float64))
    F = freqs.size
    kf = radians_per_metre(freqs)
    NCV, NCS = len(VOLUME_CLASSES), len(SURFACE_CLASSES)
    nsurf = len(scene.surfaces)
    n_vol = NCV * BV * BU * NR
    n_srf = NCS * nsurf * BV * BU
    acc_v = np.zeros((3 + 6 * F, n_vol))
    acc_s = np.zeros((1 + 2 * F, n_srf))

    # block solid angles and visible surface areas from the full-resolution pixels
    rays = camera.rays()
    vz = rays[..., 2]
    omega_px = vz ** 3 / (fx * fy)                         # pinhole: d(omega) = cos^3 du dv / f^2
    pv, pu = np.mgrid[0:H, 0:W]
    blk = (pv // g) * BU + (pu // g)
    omega_blk = np.bincount(blk.ravel(), omega_px.ravel(), BV * BU).reshape(BV, BU)
    rng_px = np.asarray(range_m, dtype=np.float64)
    sid_px = np.asarray(surface_id, dtype=np.int64)
    cosv = np.abs(np.einsum("ijk,ijk->ij", np.asarray(normal, np.float64), rays))
    seen = sid_px >= 0                                     # the sky (-1) has no area
    area_px = np.where(seen, rng_px ** 2 * omega_px / np.maximum(cosv, 0.05), 0.0)
    surf_area = np.bincount((np.where(seen, sid_px, 0) * BV * BU + blk).ravel(),
                            area_px.ravel(), nsurf * BV * BU).reshape(nsurf, BV, BU)

    b = np.asarray(camera.light_offset_m, dtype=np.float64)
    z0, z1 = medium.z_start_m, medium.z_end
    sig = float(medium.sigma_t)
    alb = medium.albedo
    pm = medium.phase
    chamber = not medium.is_open
    # an open scene: the whole forward hemisphere, integral of cos^m = 2 pi / (m + 1)
    power_in = (opening_intensity_integral(b, z0, camera.emission_cos_power) if chamber
                else 2.0 * np.pi / (camera.emission_cos_power + 1.0))
    w0 = power_in / cfg.photons
    events = 0
    scalars = {"lost_front": 0.0, "absorbed": 0.0, "max_events_weight": 0.0}
    if cfg.escape_m is not None:
        scalars["lost_far"] = 0.0

    done = 0
    while done < cfg.photons:
        n = min(cfg.batch, cfg.photons - done)
        done += n
        u, pos = _emit(n, b, z0, camera.emission_cos_power, rng, chamber)
        L = np.linalg.norm(pos - b, axis=1)
        e1 = _perp_reference(u)
        S = np.zeros((n, 4))
        S[:, 0] = 1.0
        S[:, 1] = 1.0                                       # polarized along x
        w = np.full(n, w0)
        n_fog = np.zeros(n, np.int64)
        n_bnc = np.zeros(n, np.int64)
        for ev in range(cfg.max_events):
            if u.shape[0] == 0:
                break
            events += u.shape[0]
            hits = cast(scene, pos, u)
            t_surf = hits.t
            with np.errstate(divide="ignore"):
                t_front = np.where(u[:, 2] < 0, (z0 - pos[:, 2]) / u[:, 2], np.inf)
            t_front = np.maximum(t_front, 0.0)
            t_end = np.minimum(t_surf, t_front)
            if sig > 0:
                s = -np.log1p(-rng.random(u.shape[0])) / sig
            else:                                        # no fog: surfaces only
                s = np.full(u.shape[0], np.inf)
            fog = s < t_end
            srf = ~fog & (t_surf <= t_front) & np.isfinite(t_surf)
            scalars["lost_front"] += float(w[~fog & ~srf].sum())

            # fog vertices: local estimate to the camera, then scatter
            fi = np.flatnonzero(fog)
            if fi.size:
                x = pos[fi] + s[fi, None] * u[fi]
                Lf = L[fi] + s[fi]
                nf = n_fog[fi] + 1
                rx = np.linalg.norm(x, axis=1)
                d = -x / rx[:, None]
                I_c, Q_c, U_c = scatter_toward(u[fi], e1[fi], S[fi], d, pm)
                l_cam = rx * np.clip((np.minimum(x[:, 2], z1) - z0) / x[:, 2], 0.0, 1.0)
                amp = w[fi] * alb * np.exp(-sig * l_cam) / (rx * rx)
                up = fx * x[:, 0] / x[:, 2] + cx
                vp = fy * x[:, 1] / x[:, 2] + cy
                inside = ((up >= -0.5) & (up < W - 0.5) & (vp >= -0.5) & (vp < H - 0.5)
                          & (rx >= r_edges[0]) & (rx < r_edges[-1]))
                if np.any(inside):
                    ii = np.flatnonzero(inside)
                    bu = ((up[ii] + 0.5) // g).astype(np.int64)
                    bv = ((vp[ii] + 0.5) // g).astype(np.int64)
                    br = ((rx[ii] - r_edges[0]) // cfg.dr_m).astype(np.int64)
                    br = np.minimum(br, NR - 1)
                    cls = np.where(n_bnc[fi][ii] > 0, 2, np.where(nf[ii] == 1, 0, 1))
                    flat = ((cls * BV + bv) * BU + bu) * NR + br
                    a = amp[ii] / omega_blk[bv, bu]
                    vals = [a * I_c[ii], a * Q_c[ii], a * U_c[ii]]
                    for q, v in enumerate(vals):
                        acc_v[q] += np.bincount(flat, v, n_vol)
                    Lt = Lf[ii] + rx[ii]
                    for jf in range(F):
                        c, sn = np.cos(kf[jf] * Lt), np.sin(kf[jf] * Lt)
                        for q, v in enumerate(vals):
                            acc_v[3 + 6 * jf + 2 * q] += np.bincount(flat, v * c, n_vol)
                            acc_v[4 + 6 * jf + 2 * q] += np.bincount(flat, v * sn, n_vol)
                un, en, Sn = _sample_scatter(u[fi], e1[fi], S[fi], pm, rng)
                pos[fi] = x
                u[fi], e1[fi], S[fi] = un, en, Sn
                L[fi] = Lf
                n_fog[fi] = nf
                scalars["absorbed"] += float(w[fi].sum() * (1.0 - alb))
                w[fi] *= alb

            # surface arrivals: record indirect irradiance on visible surfaces, then reflect
            si = np.flatnonzero(srf)
            if si.size:
                x = hits.point[si]
                Ls = L[si] + t_surf[si]
                sid = hits.surface[si]
                indirect = (n_fog[si] > 0) | (n_bnc[si] > 0)
                rx = np.linalg.norm(x, axis=1)
                with np.errstate(divide="ignore", invalid="ignore"):
                    up = fx * x[:, 0] / x[:, 2] + cx
                    vp = fy * x[:, 1] / x[:, 2] + cy
                pu_i = np.rint(up).astype(np.int64, copy=False) if up.size else up
                pv_i = np.rint(vp).astype(np.int64, copy=False) if vp.size else vp
                inside = (indirect & (x[:, 2] > 0) & (pu_i >= 0) & (pu_i < W)
                          & (pv_i >= 0) & (pv_i < H))
                ii = np.flatnonzero(inside)
                if ii.size:
                    qv, qu = pv_i[ii], pu_i[ii]
                    vis = ((sid_px[qv, qu] == sid[ii])
                           & (np.abs(rng_px[qv, qu] - rx[ii]) < cfg.surface_tolerance_m))
                    ii = ii[vis]
                    qv, qu = qv[vis], qu[vis]
                    cls = np.where(n_bnc[si][ii] > 0, 1, 0)
                    flat = ((cls * nsurf + sid[ii]) * BV + qv // g) * BU + qu // g
                    ww = w[si][ii]
                    acc_s[0] += np.bincount(flat, ww, n_srf)
                    delay = Ls[ii] - np.linalg.norm(x[ii] - b, axis=1)
                    for jf in range(F):
                        acc_s[1 + 2 * jf] += np.bincount(flat, ww * np.cos(kf[jf] * delay), n_srf)
                        acc_s[2 + 2 * jf] += np.bincount(flat, ww * np.sin(kf[jf] * delay), n_srf)
                nrm = hits.normal[si]
                un = _lambertian(nrm, rng)
                pos[si] = x + 1e-7 * nrm
                u[si] = un
                e1[si] = _perp_reference(un)
                S[si] = np.array([1.0, 0.0, 0.0, 0.0])
                L[si] = Ls
                n_bnc[si] += 1
                rho = hits.reflectance[si]
                scalars["absorbed"] += float((w[si] * (1.0 - rho)).sum())
                w[si] *= rho

            keep = fog | srf
            if cfg.escape_m is not None:
                far = keep & (np.einsum("ij,ij->i", pos, pos) > cfg.escape_m ** 2)
                scalars["lost_far"] += float(w[far].sum())
                keep &= ~far
            # Russian roulette: unbiased, bounds the work on dim photons
            low = keep & (w < cfg.roulette_below * w0)
            if np.any(low):
                li = np.flatnonzero(low)
                survive = rng.random(li.size) < 0.2
                w[li[survive]] *= 5.0
                keep[li[~survive]] = False
            if ev == cfg.max_events - 1:
                scalars["max_events_weight"] += float(w[keep].sum())
            ki = np.flatnonzero(keep)
            pos, u, e1, S, w, L = pos[ki], u[ki], e1[ki], S[ki], w[ki], L[ki]
            n_fog, n_bnc = n_fog[ki], n_bnc[ki]

    vol = acc_v.reshape((3 + 6 * F, NCV, BV, BU, NR))
    zs = [vol[3 + 6 * jf + 2 * q] + 1j * vol[4 + 6 * jf + 2 * q]
          for jf in range(F) for q in range(3)]
    zs = np.stack(zs).reshape(F, 3, NCV, BV, BU, NR)
    srf_t = acc_s.reshape((1 + 2 * F, NCS, nsurf, BV, BU))
    sz = np.stack([srf_t[1 + 2 * jf] + 1j * srf_t[2 + 2 * jf] for jf in range(F)])
    info = {k: v / power_in for k, v in scalars.items()}
    return MonteCarloResult(shape=(H, W), bin_px=g, r_edges=r_edges, freqs_hz=freqs,
                            vol_I=vol[0], vol_Q=vol[1], vol_U=vol[2], vol_zI=zs[:, 0],
                            vol_zQ=zs[:, 1], vol_zU=zs[:, 2], surf_w=srf_t[0], surf_z=sz,
                            surf_area=surf_area, photons=cfg.photons, power_in=power_in,
                            seconds=time.perf_counter() - t0, events=events, info=info)


# -- the single-scattering integral with Stokes vectors -------------------------------------

def single_scatter_stokes(rays, r_a, r_b, source, medium: Medium, freqs_hz,
                          emission_cos_power: float = 3.0, nodes_per_m: float = 40.0,
                          n_min: int = 16, n_max: int = 400, chunk_elems: int = 1 << 18):
    """Single-scattering backscatter of the polarized source along each ray, with Stokes.

    The integrand of :func:`politof_node.sim.fog.backscatter`, ``albedo sigma_t
    M(theta) e(psi) exp(-sigma_t l(r)) / |r v - b|^2``, with the Mueller matrix of the
    medium applied to the source's Stokes vector (1, 1, 0, 0) (polarized along x) in the real
    scattering geometry, referred to the camera frame (:func:`scatter_toward`). ``rays``
    (N, 3), ``r_a``, ``r_b`` (N,) [m] limits (nothing where r_b <= r_a), ``freqs_hz`` (F,).
    Gauss-Legendre per ray as there. Returns (s_I, s_Q, s_U) (N,) and (z_I, z_Q, z_U) (F, N)
    complex, per unit source constant, without vignetting.
    """
    from .fog import integration_pieces, ray_quadrature
    rays = np.asarray(rays, dtype=np.float64)
    N = rays.shape[0]
    b = np.asarray(source, dtype=np.float64)
    freqs = np.atleast_1d(np.asarray(freqs_hz, dtype=np.float64))
    F = freqs.size
    kf = radians_per_metre(freqs)
    s_out = np.zeros((3, N))
    z_out = np.zeros((3, F, N), np.complex128)
    span = np.asarray(r_b, np.float64) - np.asarray(r_a, np.float64)
    active = np.flatnonzero((span > 0) & np.isfinite(span))
    sig = float(medium.sigma_t)
    if sig <= 0 or active.size == 0:
        return tuple(s_out), tuple(z_out)
    z0, z1 = medium.z_start_m, medium.z_end
    per_m = nodes_per_m + 2.0 * sig
    pieces = integration_pieces(r_a, r_b, medium.is_open)
    chunks = (c for lo, hi in pieces for c in ray_quadrature(
        lo, hi - lo, np.flatnonzero((hi - lo > 0) & np.isfinite(hi - lo)), per_m, n_min,
        n_max, chunk_elems))
    for idx, r, wt, _ in chunks:
        v = rays[idx]
        P = r[..., None] * v[:, None, :]                           # (m, n, 3)
        dvec = P - b
        ds = np.linalg.norm(dvec, axis=-1)
        uin = (dvec / ds[..., None]).reshape(-1, 3)
        dout = np.broadcast_to(-v[:, None, :], P.shape).reshape(-1, 3)
        e1 = _perp_reference(uin)
        S = np.zeros((uin.shape[0], 4))
        S[:, 0] = 1.0
        S[:, 1] = 1.0
        I_c, Q_c, U_c = scatter_toward(uin, e1, S, dout, medium.phase)
        emit = np.clip(dvec[..., 2] / ds, 0.0, 1.0) ** emission_cos_power
        pz = P[..., 2]
        zc = np.minimum(pz, z1)
        l_cam = r * np.clip((zc - z0) / pz, 0.0, 1.0)
        l_src = ds * np.clip((zc - z0) / dvec[..., 2], 0.0, 1.0)
        base = (medium.albedo * sig * wt) * emit * np.exp(-sig * (l_cam + l_src)) / ds ** 2
        L = r + ds
        for q, comp in enumerate((I_c, Q_c, U_c)):
            val = base * comp.reshape(r.shape)
            zq = [(val * np.cos(kf[jf] * L)).sum(axis=1) + 1j * (val * np.sin(kf[jf] * L)).sum(axis=1)
                  for jf in range(F)]
            if medium.is_open:         # the pieces of a ray add up
                s_out[q, idx] += val.sum(axis=1)
                for jf in range(F):
                    z_out[q, jf, idx] += zq[jf]
            else:                      # one piece per ray: stored as summed, bit for bit
                s_out[q, idx] = val.sum(axis=1)
                for jf in range(F):
                    z_out[q, jf, idx] = zq[jf]
    return tuple(s_out), tuple(z_out)


# -- validation against the single-scattering integral --------------------------------------

def validate(photons: int = 1_000_000, width: int = 80, height: int = 60, bin_px: int = 2,
             scenes=(0, 9), sigma_t: float = 1.06, seed: int = 0, log=print) -> dict:
    """The Monte Carlo's first-scattering light against the numeric integrals, where both
    apply (single scattering, truncated at the surface).

    Scalar medium (the fast simulator's phase function): against
    :func:`politof_node.sim.fog.backscatter`; Mie phase matrix: against
    :func:`single_scatter_stokes`. Per scene: total offset ratio MC / integral, phase of the
    summed phasor ratio [rad], the worst ratio over 10 x 10 pixel blocks, and for Mie the
    Stokes Q/I of both, the depolarization of the higher orders and the energy budget.
    """
    from .fog import Fog, backscatter
    from .geometry import Camera
    from .mie import mie_phase_matrix, scalar_phase_matrix
    from .sensor import SensorModel
    from .world import World
    out = {}
    for scene in scenes:
        fog = Fog(sigma_t=sigma_t, alpha=0.999999, truncate_at_surface=True, albedo=1.0)
        world = World(scene, fog, Camera.default(width, height), SensorModel(noise=False))
        H, W = world.shape
        h = world._hits
        rng_m = world.range_gt.astype(np.float64)
        args = (rng_m, h.surface.reshape(H, W), h.normal.reshape(H, W, 3), (80e6,))
        v = world.rays.reshape(-1, 3)
        r_a = world.fog_start_range.ravel()
        r_b = np.minimum(rng_m.ravel(), fog.z_end_m / v[:, 2])
        cfg = MonteCarloConfig(photons=photons, bin_px=bin_px, seed=seed)
        b = 10 if (H % 10 == 0 and W % 10 == 0) else 1

        def blocks(a):
            return a.reshape(H // b, b, W // b, b).sum(axis=(1, 3))

        pm = scalar_phase_matrix(fog.phase_function, albedo=1.0)
        res = run(world.scene, world.camera, Medium(sigma_t, pm), *args, config=cfg)
        sI, _, _, zI, _, _ = res.volume_per_pixel(rng_m, ("single",), 80e6)
        bs = backscatter(v, r_a, r_b, world.camera.light_offset_m, fog, [80e6],
                         phase_function=pm.phase_function)
        q = (bs.s_pol + bs.s_unpol).reshape(H, W)
        qz = (bs.z_pol[0] + bs.z_unpol[0]).reshape(H, W)
        scal = dict(offset_ratio=float(sI.sum() / q.sum()),
                    phase_rad=float(np.angle(zI.sum() / qz.sum())),
                    worst_block=float(np.max(np.abs(blocks(sI) / blocks(q) - 1))),
                    seconds=res.seconds)
        med = Medium(sigma_t, mie_phase_matrix())
        res = run(world.scene, world.camera, med, *args, config=cfg)
        (qI, qQ, _), (qzI, _, _) = single_scatter_stokes(v, r_a, r_b, world.camera.light_offset_m,
                                                         med, [80e6])
        sI, sQ, _, zI, _, _ = res.volume_per_pixel(rng_m, ("single",), 80e6)
        mI, mQ, _ = res.volume_per_pixel(rng_m, ("multiple",))
        gI, gQ, _ = res.volume_per_pixel(rng_m, ("reflected",))
        qI = qI.reshape(H, W)
        mie = dict(offset_ratio=float(sI.sum() / qI.sum()),
                   phase_rad=float(np.angle(zI.sum() / qzI[0].sum())),
                   worst_block=float(np.max(np.abs(blocks(sI) / blocks(qI) - 1))),
                   dop_single_mc=float(sQ.sum() / sI.sum()),
                   dop_single_integral=float(qQ.sum() / qI.sum()),
                   multiple_over_single=float(mI.sum() / sI.sum()),
                   dop_multiple=float(mQ.sum() / mI.sum()),
                   glow_over_single=float(gI.sum() / sI.sum()),
                   energy_budget=float(sum(res.info.values())), seconds=res.seconds)
        out[scene] = {"scalar": scal, "mie": mie}
        if log:
            log(f"scene {scene}: scalar {scal}")
            log(f"scene {scene}: mie    {mie}")
    return out


if __name__ == "__main__":           # python -m politof_node.sim.montecarlo [photons]
    import sys
    validate(int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000)
