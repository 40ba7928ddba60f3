"""Glow removal: target light that the fog scatters on its way back to the camera
(docs/REALISTIC_FOG.md section 8).

Light a surface reflects is partly scattered by the droplets between the surface and the
camera; the forward-peaked Mie lobe sends most of it into neighbouring pixels, where it keeps
the modulation of its surface (its phase is the surface's path). The measured target phasor
(after the backscatter step) is then the direct image blurred by the fog's point spread of
target light:

    y = x + K * (w(tau) x)

``x`` the direct target phasor, ``K`` a normalised Gaussian kernel (its width an angle, so
it scales with the image width), ``w(tau)`` the glow of a surface relative to its direct
light, a function of the optical depth ``tau = sigma (phi_T - phi0)`` of the pixel's path
through the fog (the state's sigma [1/rad], the target and fog-start phases [rad]), the
optical depth :class:`~.corrections.ForwardDelayTable` uses too. ``w(tau) = sum c_k tau^k``
(held beyond ``tau_max``); the constants are fitted to the Monte Carlo's glow
(:func:`politof_node.glowfit.fit_glow_psf`), not to scored captures.

:class:`GlowRemoval` inverts the blur per frame. The glow ``g = K * (w x)`` is smooth (a
low-pass of the image), so it is solved on a grid subsampled by ``f`` (a power of two, the
kernel's width two to four cells there) by the damped fixed point
``g <- (1 - l) g + l K * (w (y - g))`` (``l = 2 / (2 + max w)``, which converges for any
w >= 0: the operator ``g -> K*(w g)`` has its spectrum in [0, max w]), w taken at each step
from the phase of the current estimate ``y - g``, then ``x = y - g`` at full resolution, with
at most :data:`MAX_GLOW_SHARE` of a pixel's phasor removed. A phasor deconvolution
(Mure-Dubois and Hugli 2007) with a PSF whose weight follows the optical depth to each
surface (Narasimhan and Nayar 2003), at the cost of two area resizes, two linear resizes and a
few small Gaussian blurs per frame. With w = 0 everywhere (no fog, no coefficients) the target
phasor is returned unchanged, bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

from ..config import ConfigError


#: the density gauges of :attr:`GlowPSF.gauge`
GAUGES = ("sigma", "energy")


@dataclass(frozen=True)
class GlowPSF:
    """The fog's point spread of target light.

    ``coeffs`` (c_1, ..., c_n): glow weight ``w(tau) = sum c_k tau^k`` relative to the
    direct light; ``tau_max``: w is held at its value there beyond; ``radius_px_vga``: the
    Gaussian kernel's standard deviation [px at 640 px image width].
    """

    coeffs: Sequence[float] = field(default_factory=tuple)
    tau_max: float = 0.0
    radius_px_vga: float = 8.0
    #: what gauges the fog's density in ``tau = density * (phi_T - phi0)``: ``"sigma"`` the
    #: state's sigma [1/rad]; ``"energy"`` the state's polarized backscatter energy (mean
    #: |z_d| over the frame [DN], :attr:`~.state.ScatteringState.backscatter_energy`) over
    #: ``energy_scale_dn``, which tracks the density where sigma does not
    #: (docs/REALISTIC_FOG.md section 8; a constant of the rig's source, exposure and gain,
    #: like the fitted coefficients)
    gauge: str = "sigma"
    energy_scale_dn: float = 60.0

    def __post_init__(self):
        if not all(np.isfinite(c) for c in self.coeffs):
            raise ConfigError(f"glow coefficients must be finite, got {list(self.coeffs)}")
        if not (self.tau_max >= 0 and self.radius_px_vga > 0):
            raise ConfigError("glow: tau_max must be >= 0 and radius_px_vga > 0, got "
                              f"{self.tau_max}, {self.radius_px_vga}")
        if self.gauge not in GAUGES:
            raise ConfigError(f"glow: gauge one of {', '.join(GAUGES)}, got {self.gauge!r}")
        if not self.energy_scale_dn > 0:
            raise ConfigError(f"glow: energy_scale_dn must be > 0, got {self.energy_scale_dn}")

    def density(self, state) -> float:
        """The density [1/rad] of ``tau = density * (phi_T - phi0)`` for a scattering state
        (:attr:`gauge`)."""
        if self.gauge == "energy":
            return float(state.backscatter_energy) / float(self.energy_scale_dn)
        return float(state.sigma)

    @property
    def active(self) -> bool:
        return bool(self.coeffs) and self.tau_max > 0

    def weight(self, tau):
        """w(tau) (float32 array like ``tau``), >= 0, tau clipped to [0, tau_max]."""
        t = np.clip(np.asarray(tau, np.float32), np.float32(0), np.float32(self.tau_max))
        out = np.zeros_like(t)
        for c in reversed(self.coeffs):                  # Horner: (c_n tau + ...) tau
            out += np.float32(c)
            out *= t
        np.maximum(out, np.float32(0), out=out)
        return out


def blur(img, sigma_px: float):
    """Normalised Gaussian blur [``sigma_px`` px], reflected borders (float32)."""
    return cv2.GaussianBlur(img, (0, 0), sigmaX=float(sigma_px), sigmaY=float(sigma_px),
                            borderType=cv2.BORDER_REFLECT)


def add_glow(xr, xi, w, sigma_px: float):
    """The forward model at full resolution: ``y = x + K * (w x)`` (float32 (H, W) each);
    ``w`` (H, W) the glow weight per source pixel, ``sigma_px`` the kernel's width [px]."""
    gr = blur(np.float32(w) * xr, sigma_px)
    gi = blur(np.float32(w) * xi, sigma_px)
    return (xr + gr).astype(np.float32), (xi + gi).astype(np.float32)


class GlowRemoval:
    """Inverts :func:`add_glow` per frame for an image of ``shape`` (H, W) with fog-start
    phase ``phi0`` (H, W) [rad] (module docstring). ``iterations`` of the fixed point on the
    subsampled grid."""

    def __init__(self, psf: GlowPSF, shape, phi0, iterations: int = 8):
        self.psf = psf
        H, W = shape
        self.shape = (H, W)
        sigma = psf.radius_px_vga * W / 640.0
        # a power of two: area resizes by integer factors take OpenCV's fast path
        self.factor = 1 << max(0, int(np.floor(np.log2(max(sigma / 2.0, 1.0)))))
        self.small = (max(1, -(-W // self.factor)), max(1, -(-H // self.factor)))
        self.sigma_small = sigma / self.factor
        self.iterations = int(iterations)
        phi0_s = cv2.resize(np.asarray(phi0, np.float32), self.small,
                            interpolation=cv2.INTER_AREA)
        self._phi0_s = np.mod(phi0_s, np.float32(2 * np.pi)).astype(np.float32)
        #: the largest weight the PSF gives (sets the damping of the fixed point)
        self._wmax = float(np.max(psf.weight(np.linspace(0.0, psf.tau_max, 257))))

    def weights(self, xr_s, xi_s, sigma: float):
        """w(tau) on the subsampled grid from a subsampled target phasor: tau = sigma
        (phi_T - phi0) with phi_T its phase, taken as the excess over phi0 in [0, 2 pi)."""
        D = cv2.phase(xr_s, xi_s)                        # [0, 2 pi), ~2e-4 rad: ample for w
        D -= self._phi0_s
        D += np.float32(2 * np.pi) * (D < 0)
        D *= np.float32(sigma)
        return self.psf.weight(D)

    def remove(self, yr, yi, sigma: float):
        """(x real, x imag): the direct target phasor (new float32 (H, W) arrays), or ``yr``,
        ``yi`` themselves when the glow weight is zero everywhere. The weights follow the
        current estimate of the direct phasor (its phase is the surface's, the measured one
        is pulled towards the neighbours'); the glow removed from a pixel is at most
        :data:`MAX_GLOW_SHARE` of its phasor."""
        if not (self.psf.active and np.isfinite(sigma) and sigma > 0 and self._wmax > 0):
            return yr, yi
        area = cv2.INTER_AREA
        yr_s = cv2.resize(yr, self.small, interpolation=area)
        yi_s = cv2.resize(yi, self.small, interpolation=area)
        lam = np.float32(2.0 / (2.0 + self._wmax))
        keep = np.float32(1.0) - lam
        gr = np.zeros_like(yr_s)
        gi = np.zeros_like(yi_s)
        for _ in range(self.iterations):
            xr_s, xi_s = yr_s - gr, yi_s - gi
            w = self.weights(xr_s, xi_s, sigma)
            gr = keep * gr + lam * blur(w * xr_s, self.sigma_small)
            gi = keep * gi + lam * blur(w * xi_s, self.sigma_small)
        H, W = self.shape
        lin = cv2.INTER_LINEAR
        gr = cv2.resize(gr, (W, H), interpolation=lin)
        gi = cv2.resize(gi, (W, H), interpolation=lin)
        self._limit(yr, yi, gr, gi)
        return yr - gr, yi - gi

    def _limit(self, yr, yi, gr, gi) -> None:
        """Scales the glow down in place where it exceeds :data:`MAX_GLOW_SHARE` of the
        measured phasor: a dim pixel beside bright ones, where the smooth glow estimate is
        larger than the pixel's light, keeps its phase instead of flipping."""
        g = cv2.magnitude(gr, gi)
        scale = cv2.magnitude(yr, yi)
        scale *= np.float32(MAX_GLOW_SHARE)
        g += np.float32(1e-12)
        scale /= g                                       # unmasked: masked ops cost ms
        np.minimum(scale, np.float32(1), out=scale)
        gr *= scale
        gi *= scale


#: the glow removed from a pixel is at most this share of its measured phasor
MAX_GLOW_SHARE = 0.75


#: the PSF fitted to the Monte Carlo's glow of the calibration scenes 6-9 in thin, medium and
#: thick fog at 160x120, 200k photons (``python -m politof_node.cli.loso --scenes 6-9
#: --fit-psf``: 34.5 % of the glow power unexplained; docs/REALISTIC_FOG.md section 8)
MONTE_CARLO_PSF = GlowPSF(coeffs=(0.3683, 0.4598), tau_max=1.456, radius_px_vga=45.3)
