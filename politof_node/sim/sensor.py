"""MLX75027 pixel model: demodulation contrast, noise, full well, 12-bit output.

Figures from the MLX75027 datasheet v1.0, section 4.2 "Pixel & Image Array Characteristics"
(p.17, Table 13) and Figure 11 (p.17):

- pixel dark noise 83 e- (temporal, per tap read-out)
- single tap conversion gain 0.0106 DN/e-
- single tap full well 160 ke- typical (106 ke- minimum)
- single tap dark current 51 ke-/s typical (20 min, 508 max)
- AC demodulation contrast at 30 deg C (Figure 11, read off the plotted points):
  86.7 % at 20 MHz, 85.2 % at 40 MHz, 82.2 % at 60 MHz, 81.0 % at 80 MHz, 78.4 % at 100 MHz
  (Table 13: 85 % at 40 MHz, 78 % at 100 MHz).

A tap value is one raw tap (output mode "raw A") of one phase frame: the correlation sample
``I_k = s + a*cos(phi - theta_k)`` at reference shift ``theta_k``, in electrons collected over
the integration time. The amplitude/offset ratio of unscattered light is
``k0(f) = 0.71 * contrast(f) / contrast(80 MHz)`` (0.71 is the seed paper's dark-room value
at 80 MHz; the remainder below the pixel's contrast is the source's modulation depth);
contrast is interpolated linearly between the datasheet points and held constant outside
20-100 MHz.

Digitisation: electrons (mean + shot noise + read noise, a Gaussian with variance
``mean + 83^2``; the Poisson counts here are all well above 20 e-, where the Gaussian is exact
to the test tolerance) are clipped at the full well, converted with 0.0106 DN/e-, rounded to
integers and clipped to the 12-bit range. The full well is reached first:
160 ke- * 0.0106 DN/e- = 1696 DN < 4095, so a saturated tap reads exactly 1696 DN
(:attr:`SensorModel.saturation_dn`). No black level (0 e- reads 0 DN) and no fixed-pattern
noise or phase non-uniformity are modelled. ``noise=False``: no noise and no rounding, only the
full-well clip, for tests of the estimator.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from .. import kernels

#: datasheet Figure 11, 30 deg C curve: modulation frequency [Hz] and AC demodulation contrast
CONTRAST_FREQ_HZ = (20e6, 40e6, 60e6, 80e6, 100e6)
CONTRAST = (0.867, 0.852, 0.822, 0.810, 0.784)


@dataclass
class SensorModel:
    """Pixel, noise and read-out parameters of the MLX75027 (datasheet p.17).

    ``tint_s`` is the default integration time per phase frame [s] (300 us: the datasheet's
    120 distance frames/s configuration).
    """

    conversion_gain_dn_per_e: float = 0.0106
    read_noise_e: float = 83.0
    dark_current_e_per_s: float = 51e3
    full_well_e: float = 160e3
    adc_bits: int = 12
    k0_ref: float = 0.71
    f_ref_hz: float = 80e6
    contrast_freq_hz: Tuple[float, ...] = CONTRAST_FREQ_HZ
    contrast: Tuple[float, ...] = CONTRAST
    tint_s: float = 300e-6
    noise: bool = True

    def __post_init__(self):
        if len(self.contrast_freq_hz) != len(self.contrast) or len(self.contrast) < 1:
            raise ValueError("contrast_freq_hz and contrast must be equal, non-empty lists")
        if not self.tint_s > 0:
            raise ValueError(f"tint_s: must be > 0, got {self.tint_s}")

    def demodulation_contrast(self, fmod_hz):
        """Pixel AC demodulation contrast at ``fmod_hz`` (datasheet Figure 11)."""
        return np.interp(fmod_hz, self.contrast_freq_hz, self.contrast)

    def k0(self, fmod_hz) -> float:
        """Amplitude/offset ratio of unscattered light at ``fmod_hz``; 0.71 at 80 MHz."""
        if float(fmod_hz) == float(self.f_ref_hz):
            return float(self.k0_ref)      # exactly, without interpolation round-off
        return float(self.k0_ref * self.demodulation_contrast(fmod_hz)
                     / self.demodulation_contrast(self.f_ref_hz))

    @property
    def adc_max_dn(self) -> float:
        return float(2 ** self.adc_bits - 1)

    @property
    def saturation_dn(self) -> float:
        """Tap value [DN] of a saturated tap: the full well, or the ADC's top code if lower."""
        return float(min(np.floor(self.full_well_e * self.conversion_gain_dn_per_e + 0.5),
                         self.adc_max_dn))

    def tap_std_dn(self, mean_e):
        """Predicted temporal standard deviation [DN] of a tap with ``mean_e`` electrons:
        shot noise, read noise and the rounding to integers (1/12 DN^2)."""
        g = self.conversion_gain_dn_per_e
        var = g * g * (np.asarray(mean_e, dtype=np.float64) + self.read_noise_e ** 2)
        return np.sqrt(var + (1.0 / 12.0 if self.noise else 0.0))

    def digitize(self, mean_e: np.ndarray, rng: Optional[np.random.Generator]) -> np.ndarray:
        """Raw tap values [DN] float32 (same shape as ``mean_e``) from mean electrons per tap.

        ``rng`` (a numpy Generator, or anything with its ``standard_normal(shape,
        dtype=np.float32)``, e.g. :class:`politof_node.sim.noise.FastNormal`) is needed when
        ``noise`` is on. Works in place on a float32 copy.
        """
        if self.noise and rng is None:
            raise ValueError("digitize: an rng is needed with noise on")
        if kernels.ENABLED:                   # one pass (kernels.digitize), the same bits
            m = np.ascontiguousarray(mean_e, dtype=np.float32)
            n = (rng.standard_normal(m.shape, dtype=np.float32) if self.noise
                 else np.empty(0, np.float32))
            out = np.empty(m.shape, dtype=np.float32)
            kernels.digitize(m.reshape(-1), n.reshape(-1), self.noise,
                             np.float32(self.read_noise_e ** 2),
                             np.float32(self.conversion_gain_dn_per_e),
                             np.float32(self.saturation_dn), out.reshape(-1))
            return out
        e = np.array(mean_e, dtype=np.float32)
        if self.noise:
            sd = np.maximum(e, 0.0)
            sd += np.float32(self.read_noise_e ** 2)
            np.sqrt(sd, out=sd)
            sd *= rng.standard_normal(e.shape, dtype=np.float32)
            e += sd
        e *= np.float32(self.conversion_gain_dn_per_e)
        if self.noise:
            np.rint(e, out=e)
        # the full well (= saturation_dn after conversion) clips in DN, so that a saturated
        # tap reads saturation_dn exactly, without float32 round-off below it
        np.clip(e, 0.0, np.float32(self.saturation_dn), out=e)
        return e
