"""What the baselines share: their options, medium-only pixels, and phasor-to-depth output.

Every baseline ends the same way as the estimator: a phasor that is believed to hold only the
target's light is unwrapped into ``[phi_min, phi_min + 2*pi)`` and converted to depth along the
optical axis with the source offset (METHOD.md section 6), with the same flags (saturated, low
amplitude, depth out of range) and the same confidence. Doing that through
:meth:`politof_node.estimator.Descatterer.descatter` with ``remove=False`` keeps the conversion in
one place, so differences between methods come from their models, not from their bookkeeping.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np

from ...config import ConfigError, Settings, from_dict
from ...estimator import MEDIUM_ONLY, NO_MODEL, Descatterer
from ...phasor import Frame, PolarizerPair
from ..registry import MethodOutput

#: flag bits the baselines add to those of :mod:`politof_node.estimator` (1..16, defined
#: there with the others); both make depth NaN
BASELINE_FLAG_NAMES = {MEDIUM_ONLY: "medium_only", NO_MODEL: "no_model"}


@dataclass
class BaselineOptions:
    """Parameters of the baselines; the defaults are what docs/BASELINES.md was measured with.

    Read from the ``baselines`` mapping of the processing settings when there is one
    (:func:`options_from_settings`), so that ``politof process``/``evaluate`` and the node
    configure them from ``config/processing.yaml`` in one place.
    """

    #: medium-only pixels: the pixels whose offset degree of polarization
    #: ``(s_p - s_x)/(s_p + s_x)`` is in this top fraction (the sky-patch heuristic of seed 001,
    #: eqs. 22-24: where no target light arrives, the measured DoP tends to the medium's)
    medium_fraction: float = 0.01
    #: Treibitz-Schechner: backscatter DoP p_scat (None: median offset DoP of medium-only
    #: pixels) and target DoP p_obj (0: depolarizing targets)
    ts_dop: Optional[float] = None
    ts_object_dop: float = 0.0
    #: Zhang 2022: a pixel is background when its remaining target phasor is below this
    #: fraction of the estimated scattering phasor (besides the medium-only pixels themselves)
    zhang_background_ratio: float = 0.05
    #: Fujimura 2020: degree of the 2-D polynomial of the scattering phasor over the image
    #: (0: one uniform phasor), Tukey cut-off in noise standard deviations, IRLS iterations
    fujimura_degree: int = 0
    fujimura_tukey_c: float = 4.685
    fujimura_iterations: int = 100
    #: Muraji 2019: random partners per pixel for the same-depth cue; phase residual [rad]
    #: below which a pair counts as same-depth; histogram bin and cluster spacing of path
    #: length [m]; minimum votes of a depth cluster; assignment distance in noise std. devs.
    muraji_partners: int = 32
    muraji_coherence_rad: float = 0.05
    muraji_bin_m: float = 0.005
    muraji_cluster_spacing_m: float = 0.02
    muraji_min_votes: int = 20
    muraji_assign_sigma: float = 4.0
    muraji_seed: int = 0
    #: dehaze: how beta*z becomes metres: 'state' (beta = 2*sigma_i per metre of path, from
    #: the estimator's scattering state), 'config' (``dehaze_beta_per_m``) or 'none' (no depth)
    dehaze_scale: str = "state"
    dehaze_beta_per_m: Optional[float] = None

    def __post_init__(self):
        if not 0 < self.medium_fraction < 1:
            raise ConfigError(f"baselines.medium_fraction: must be in (0, 1), got {self.medium_fraction}")
        if self.ts_dop is not None and not 0 < self.ts_dop <= 1:
            raise ConfigError(f"baselines.ts_dop: must be in (0, 1] or null, got {self.ts_dop}")
        if not 0 <= self.ts_object_dop < 1:
            raise ConfigError(f"baselines.ts_object_dop: must be in [0, 1), got {self.ts_object_dop}")
        if not 0 <= self.fujimura_degree <= 4:
            raise ConfigError(f"baselines.fujimura_degree: must be 0..4, got {self.fujimura_degree}")
        if self.muraji_partners < 1:
            raise ConfigError("baselines.muraji_partners: must be >= 1")
        if self.dehaze_scale not in ("state", "config", "none"):
            raise ConfigError(f"baselines.dehaze_scale: 'state', 'config' or 'none', "
                              f"got {self.dehaze_scale!r}")
        if self.dehaze_scale == "config" and not (self.dehaze_beta_per_m or 0) > 0:
            raise ConfigError("baselines.dehaze_scale 'config' needs dehaze_beta_per_m > 0 [1/m]")

    def replace(self, **kw) -> "BaselineOptions":
        return dataclasses.replace(self, **kw)


def options_from_settings(settings: Settings) -> BaselineOptions:
    """The ``baselines`` mapping of ``settings`` (absent: the defaults), validated by name."""
    data = getattr(settings, "baselines", None)
    if isinstance(data, BaselineOptions):
        return data
    return from_dict(BaselineOptions, data or {})


# -- frames ---------------------------------------------------------------------------------

def total_frame(pair: PolarizerPair) -> Frame:
    """Parallel + cross: what the camera would see without a detector polarizer."""
    p, x = pair.parallel, pair.cross
    return Frame(re=p.re + x.re, im=p.im + x.im, s=p.s + x.s, saturated=p.saturated | x.saturated)


def phasor_noise_dn(s, settings: Settings, n_frames: int = 1):
    """Standard deviation [DN] of each phasor component (re or im) of a sum of ``n_frames``
    frames with total offset ``s`` [DN], from the tap noise model of the settings.

    A tap has variance ``gain*s_tap + read^2``; ``re = (I0 - I2)/2`` halves the sum of two taps'
    variances, so a component has half a tap's variance.
    """
    s = np.maximum(np.asarray(s, np.float64), 0.0)
    var_tap = settings.gain_dn_per_e * s + n_frames * settings.read_noise_dn ** 2
    return np.sqrt(0.5 * var_tap)


def medium_only_mask(parallel: Frame, cross: Frame, fraction: float):
    """Pixels taken to see only the medium, and the offset DoP map.

    The top ``fraction`` of unsaturated pixels by ``p = (s_p - s_x)/(s_p + s_x)``: target
    light is depolarized, so it lowers p; where none arrives p is the backscatter's own DoP
    (seed 001, eqs. 22-24). A heuristic: when every pixel sees some target (no pixel is
    medium-only), the selected pixels still hold target light and everything estimated from
    them is biased, which is part of what these baselines are compared on.
    Returns ``(mask (H, W) bool, p (H, W) float64)``.
    """
    sp = parallel.s.astype(np.float64)
    sx = cross.s.astype(np.float64)
    tot = sp + sx
    with np.errstate(divide="ignore", invalid="ignore"):
        p = (sp - sx) / tot
    ok = np.isfinite(p) & (tot > 0) & ~parallel.saturated & ~cross.saturated
    if not np.any(ok):
        raise ValueError("no unsaturated pixel with positive offset to find medium-only pixels in")
    thr = np.quantile(p[ok], 1.0 - fraction)
    return ok & (p >= thr), p


def phasor_output(ctx, z, s, saturated, no_depth=None, no_depth_flag: int = MEDIUM_ONLY,
                  images: Optional[Dict[str, np.ndarray]] = None):
    """MethodOutput with depth from the target phasor ``z`` (H, W) complex [DN].

    ``s`` (H, W) [DN] is the measured offset behind ``z`` (it sets the shot noise in the
    confidence); ``no_depth`` (H, W) bool pixels get NaN and ``no_depth_flag``. Non-finite
    phasors become 0, i.e. low amplitude.
    """
    z = np.asarray(z)
    z = np.where(np.isfinite(z), z, 0)
    des = Descatterer(ctx.geometry, ctx.calib, ctx.settings)
    res = des.descatter(Frame(z=z, s=s, saturated=saturated), remove=False)
    depth, flags, conf = res.depth, res.flags, res.confidence
    if no_depth is not None:
        no_depth = np.asarray(no_depth, bool)
        depth[no_depth] = np.nan
        flags[no_depth] |= np.uint8(no_depth_flag)
        conf[no_depth] = 0
    return MethodOutput(depth=depth, confidence=conf, amplitude=res.amplitude, flags=flags,
                        images=dict(images or {}))


def phasor_images(prefix: str, z) -> Dict[str, np.ndarray]:
    """Amplitude [DN] and phase [rad] float32 maps of a phasor (H, W).

    ``prefix='backscatter'`` gives the estimator's own keys ``backscatter_amplitude`` and
    ``backscatter_phase`` (the writers add their units), so every method's estimate of the
    removed light is published under one name; other prefixes carry the unit in the key.
    """
    z = np.asarray(z)
    a, ph = ("", "") if prefix == "backscatter" else ("_dn", "_rad")
    return {f"{prefix}_amplitude{a}": np.abs(z).astype(np.float32),
            f"{prefix}_phase{ph}": np.angle(z).astype(np.float32)}
