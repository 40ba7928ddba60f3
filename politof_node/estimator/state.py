"""The scattering state: what one parallel + cross pair tells about the medium, with every
constant it was computed with (the descatterer takes them from the state, not from elsewhere,
so a published state says exactly what was used)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..units import metres_per_radian


@dataclass
class ScatteringState:
    """What one parallel + cross pair tells about the medium.

    ``sigma``, ``sigma_i`` [1/rad of path phase] (NaN when no pixel gave a solution: then the
    state is not ``valid`` and descattering leaves the cross phasor as it is); ``alpha``;
    ``k0`` the amplitude/offset ratio of target light the amplitude root of eq. (16) uses with
    this state (the calibration's k0, or the robust estimator's ``k0_in_fog``);
    ``valid_fraction`` of pixels that gave a sigma; ``backscatter_energy`` mean polarized
    backscatter amplitude |z_d| [DN] over unsaturated pixels; ``fmod_hz`` [Hz];
    ``phase_model`` and ``dop_origin`` of the backscatter model; ``stamp`` [s] of the pair;
    ``robust`` the robust estimator's options as a mapping (None: the plain estimator);
    ``sigma_map`` (H, W) per-pixel estimates (NaN where none), kept for inspection;
    ``fog_present`` the fog-presence test's verdict (True when no test was run; False: the
    state is not valid and descattering leaves the cross phasor as it is), ``earliness`` and
    ``earliness_se`` the test statistic and its standard error, ``test_pixels`` the pixels
    in the test; ``model_check`` the near-field model's check (None without one).
    """

    sigma: float
    sigma_i: float
    alpha: float
    k0: float
    valid_fraction: float
    backscatter_energy: float
    fmod_hz: float
    phase_model: str = "exact"
    stamp: Optional[float] = None
    sigma_map: Optional[np.ndarray] = field(default=None, repr=False)
    dop_origin: str = "fog_start"
    robust: Optional[dict] = None
    fog_present: bool = True
    earliness: float = float("nan")
    earliness_se: float = float("nan")
    test_pixels: int = 0
    #: the near-field model's check against the data (``estimate_state_nearfield``: block
    #: and frequency spreads of sigma_t), None for the closed forms; not in :meth:`scalars`
    model_check: Optional[dict] = field(default=None, repr=False)

    @property
    def valid(self) -> bool:
        return bool(self.fog_present and np.isfinite(self.sigma) and self.sigma > 0)

    @property
    def sigma_per_m(self) -> float:
        """sigma [1/m of round-trip path]: the medium's decay, the same at every frequency."""
        return float(self.sigma / metres_per_radian(self.fmod_hz))

    def at_frequency(self, fmod_hz: float, k0: Optional[float] = None) -> "ScatteringState":
        """The same medium seen at ``fmod_hz`` [Hz]: sigma and sigma_i per radian of that
        frequency's path phase (the decay per metre of path, alpha and the DoP law are
        properties of the medium, not of the modulation), ``k0`` the amplitude/offset ratio
        at that frequency (None: this state's). Itself at its own frequency and k0."""
        if float(fmod_hz) == self.fmod_hz and (k0 is None or k0 == self.k0):
            return self
        scale = metres_per_radian(fmod_hz) / metres_per_radian(self.fmod_hz)
        smap = None if self.sigma_map is None else (self.sigma_map * scale).astype(
            self.sigma_map.dtype)
        return dataclasses.replace(self, sigma=self.sigma * scale,
                                   sigma_i=self.sigma_i * scale, fmod_hz=float(fmod_hz),
                                   k0=self.k0 if k0 is None else float(k0), sigma_map=smap)

    def scalars(self) -> dict:
        """The state without its image (what the scattering-state message carries)."""
        return dict(sigma=self.sigma, sigma_i=self.sigma_i, alpha=self.alpha, k0=self.k0,
                    valid_fraction=self.valid_fraction,
                    backscatter_energy=self.backscatter_energy, fmod_hz=self.fmod_hz,
                    phase_model=self.phase_model, dop_origin=self.dop_origin,
                    stamp=self.stamp, robust=self.robust, fog_present=self.fog_present,
                    earliness=self.earliness, earliness_se=self.earliness_se,
                    test_pixels=self.test_pixels)


@dataclass
class RobustState(ScatteringState):
    """:class:`ScatteringState` plus what the robust estimation found: ``sigma_unweighted``
    (plain median, for comparison)."""

    sigma_unweighted: float = float("nan")

    def scalars(self) -> dict:
        d = super().scalars()
        d.update(sigma_unweighted=self.sigma_unweighted)
        return d
