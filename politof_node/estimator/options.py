"""The robust estimator's options for realistic fog and real sensor noise (docs/REALISTIC_FOG.md).

Each option is a field of :class:`RobustSettings`; with every option off the estimator is the
plain one of :mod:`politof_node.estimator` (the paper-faithful mode stays in ``Settings``:
``paper_settings()``). The options:

- ``fog_test``: a fog-presence test on the parallel/cross pair. Backscatter of the polarized
  source arrives *before* the target light, from the fog start on; the polarization
  difference ``z_d = z_p - z_x`` of a fog-free scene is only the target's residual
  polarization (the target's phase) and tap noise (any phase). The test splits z_d per pixel
  along the fog-start phase phi0 and the cross phase, ``z_d = a exp(1j phi0) + b exp(1j
  phi_x)``, and sums over the pixels whose cross phasor is measurable: fog when
  ``sum(a + b)`` is significant and the earliness ``e = sum(a) / sum(a + b)`` exceeds
  ``fog_test_min_earliness``, both by ``fog_test_z`` standard errors from the pixels' own
  scatter (:func:`~.sigma.fog_presence`). If not, the state is not valid and the
  cross-polarized depth comes out unchanged. The ``polarimetric`` method runs the same test.
- ``weighted_sigma``: the global sigma is the median of the per-pixel values weighted by their
  inverse phase variance ``|z_d|^2 / var(z_d)`` (not the plain median, which counts a pixel
  whose z_d is near the noise floor as much as one with a clean signal).
- ``truncate_sigma``: per-pixel sigma from integrals that end where the pixel's surface is
  (the cross phase, a lower bound of the target's), instead of at the back wall.
- ``regularization``: how the per-pixel amplitude A of eq. (16) is regularised: ``"none"``
  (per pixel, the paper), ``"box"`` (the defaults' normalised box average), ``"guided"``
  (normalised guided filter, edge-aware: guided by the cross phase (depth) and log
  amplitude, weighted by each pixel's inverse variance of A, signed roots kept so that noise
  does not bias A upwards).
- ``truncate_iterations``: passes in which the unpolarized backscatter integrals end at the
  estimated target phase of the previous pass (``phi_end = min(back wall, phi_T)``), from a
  per-state 2-D table over (phi0, phi_end).
- ``noise_confidence``: the confidence image includes the noise of A propagated through the
  subtraction (not only the cross frame's shot and read noise).
- ``forward_delay``: a :class:`~.corrections.ForwardDelayTable` (calibrated)
  subtracted from the path length: the late arrival of target light scattered forward by
  the fog, as a function of the state's sigma and the path.
- ``glow``: a :class:`~.glow.GlowPSF`: the glow of target light (scattered by the fog into
  neighbouring pixels) removed from the target phasor by a phasor deconvolution whose
  weight follows the optical depth to each surface (:mod:`.glow`); its constants are fitted
  to the Monte Carlo's glow (``politof_node.glowfit``).

``k0_in_fog`` and the forward-delay table are constants of the setup: fields of
:class:`~politof_node.config.Calibration` (``k0_in_fog``, ``forward_delay_coeffs_m``,
``forward_delay_tau_max``); :func:`robust_settings_for` builds the options from a
calibration and parameter overrides. A state estimated with the options records them and, as
its ``k0``, :meth:`RobustSettings.k0_for` (``k0_in_fog`` when set): the descatterer takes k0
from the state only.

Units: phases [rad], sigma [1/rad of path phase], amplitudes and offsets [DN], depth [m].
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

from ..config import Calibration, ConfigError
from .corrections import ForwardDelayTable, forward_delay_of
from .glow import GlowPSF

REGULARIZATIONS = ("none", "box", "guided")


@dataclass
class RobustSettings:
    """Options of the robust estimator (module docstring); defaults: the measured best
    (every option on except the truncation iterations; ``k0_in_fog`` and ``forward_delay``
    come from the calibration's fields, :func:`robust_settings_for`, measured by
    :mod:`politof_node.calibration.robust_fit`)."""

    fog_test: bool = True
    #: the earliness must exceed this (0: the polarization difference has the target's
    #: phase; 1: it arrives at the fog start)
    fog_test_min_earliness: float = 0.2
    #: ... by this many standard errors (and its total must be this many above zero)
    fog_test_z: float = 5.0
    #: a pixel takes part in the test when its cross phasor exceeds this many noise standard
    #: deviations
    fog_test_snr: float = 3.0
    weighted_sigma: bool = True
    truncate_sigma: bool = True
    regularization: str = "guided"
    #: window radius of the regularisation at 640 px image width [px] (scaled with the width)
    radius_px_vga: int = 12
    #: guided filter epsilon [rad^2 of the guide, the cross phase]: phase variations below
    #: its square root are smoothed over, larger ones (depth edges) kept
    guided_eps: float = 0.0025
    #: 0 by default: on the realistic simulator's captures it costs accuracy (the unpolarized
    #: light there is mostly not the model's backscatter; docs/REALISTIC_FOG.md)
    truncate_iterations: int = 0
    noise_confidence: bool = True
    #: amplitude/offset ratio of target light in the foggy chamber used in eq. (16) instead
    #: of the dark-room k0 (None: the calibration's k0); calibrated (calibration.robust_fit)
    k0_in_fog: Optional[float] = None
    #: a :class:`~.corrections.ForwardDelayTable` (None: no correction)
    forward_delay: Optional[object] = None
    #: a :class:`~.glow.GlowPSF` (None: no glow removal)
    glow: Optional[object] = None

    def __post_init__(self):
        if self.regularization not in REGULARIZATIONS:
            raise ConfigError(f"regularization: one of {', '.join(REGULARIZATIONS)}, "
                              f"got {self.regularization!r}")
        if not (isinstance(self.truncate_iterations, int) and self.truncate_iterations >= 0):
            raise ConfigError("truncate_iterations: an integer >= 0")
        if not self.radius_px_vga >= 1 or not self.guided_eps > 0:
            raise ConfigError("radius_px_vga must be >= 1 and guided_eps > 0")
        if self.k0_in_fog is not None and not 0 < self.k0_in_fog <= 1.5:
            raise ConfigError(f"k0_in_fog: must be in (0, 1.5], got {self.k0_in_fog}")

    def with_(self, **kw) -> "RobustSettings":
        return dataclasses.replace(self, **kw)

    def k0_for(self, calib: Calibration) -> float:
        """The k0 eq. (16) uses with these options: ``k0_in_fog``, else the calibration's k0."""
        return float(calib.k0 if self.k0_in_fog is None else self.k0_in_fog)

    def as_dict(self) -> dict:
        """The options as a plain mapping (the forward-delay table as ``{coeffs_m, tau_max}``),
        as a scattering state records them."""
        return dataclasses.asdict(self)

    @classmethod
    def off(cls, **kw) -> "RobustSettings":
        """Every option off: the plain estimator (box average per
        ``Settings.backscatter_smoothing_px``)."""
        base = dict(fog_test=False, weighted_sigma=False, truncate_sigma=False,
                    regularization="box", truncate_iterations=0, noise_confidence=False,
                    k0_in_fog=None, forward_delay=None, glow=None)
        base.update(kw)
        return cls(**base)


def _delay_override(value):
    """A ``forward_delay`` override: None, a ForwardDelayTable, or a mapping
    ``{coeffs_m: [...], tau_max: ...}`` (as from YAML or a ROS parameter); no coefficients:
    None."""
    if value is None or isinstance(value, ForwardDelayTable):
        return value if value is None or value.coeffs_m else None
    if not isinstance(value, dict):
        raise ConfigError("forward_delay: expected null or a mapping {coeffs_m: [...], "
                          f"tau_max: ...}}, got {value!r}")
    unknown = sorted(map(str, set(value) - {"coeffs_m", "tau_max"}))
    if unknown:
        raise ConfigError(f"forward_delay: unknown key(s) {', '.join(unknown)}; "
                          "known: coeffs_m, tau_max")
    # the calibration's validation of the same two numbers
    c = Calibration(forward_delay_coeffs_m=value.get("coeffs_m", []),
                    forward_delay_tau_max=value.get("tau_max", 0.0))
    return forward_delay_of(c)


def _glow_override(value):
    """A ``glow`` override: None, a GlowPSF, or a mapping ``{coeffs: [...], tau_max: ...,
    radius_px_vga: ...}``; no coefficients: None."""
    if value is None or isinstance(value, GlowPSF):
        return value if value is None or value.active else None
    if not isinstance(value, dict):
        raise ConfigError("glow: expected null or a mapping {coeffs: [...], tau_max: ..., "
                          f"radius_px_vga: ...}}, got {value!r}")
    known = {"coeffs", "tau_max", "radius_px_vga", "gauge", "energy_scale_dn"}
    unknown = sorted(map(str, set(value) - known))
    if unknown:
        raise ConfigError(f"glow: unknown key(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(known))}")
    try:
        psf = GlowPSF(tuple(float(c) for c in value.get("coeffs", [])),
                      float(value.get("tau_max", 0.0)), float(value.get("radius_px_vga", 8.0)),
                      str(value.get("gauge", "sigma")),
                      float(value.get("energy_scale_dn", 60.0)))
    except (TypeError, ValueError) as e:
        raise ConfigError(f"glow: {e}") from None
    return psf if psf.active else None


def _check_type(name: str, value, default) -> None:
    """Overrides come from YAML or ROS parameters: refuse a value of the wrong type (a string
    where a flag is expected would otherwise count as True)."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        ok, want = isinstance(value, bool), "true or false"
    elif isinstance(default, int):
        ok, want = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif isinstance(default, float):
        ok, want = number, "a number"
    elif isinstance(default, str):
        ok, want = isinstance(value, str), "a string"
    else:                                   # k0_in_fog: a number or null
        ok, want = value is None or number, "a number or null"
    if not ok:
        raise ConfigError(f"RobustSettings.{name}: expected {want}, got {value!r}")


def robust_settings_for(calib: Calibration, overrides: Optional[dict] = None) -> RobustSettings:
    """The robust options for a setup: :class:`RobustSettings` defaults, then ``k0_in_fog``
    and ``forward_delay`` from the calibration's fields (no delay when
    ``forward_delay_coeffs_m`` is empty), then ``overrides`` (RobustSettings field -> value,
    as from YAML or a ROS parameter; ``forward_delay`` may be null or
    ``{coeffs_m: [...], tau_max: ...}``). An override wins over the calibration; an unknown
    key is a :class:`ConfigError` naming the known ones."""
    names = [f.name for f in dataclasses.fields(RobustSettings)]
    ov = dict(overrides or {})
    unknown = sorted(map(str, set(ov) - set(names)))
    if unknown:
        raise ConfigError(f"RobustSettings: unknown key(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(names))}")
    defaults = RobustSettings()
    for k, v in ov.items():
        if k not in ("forward_delay", "glow"):
            _check_type(k, v, getattr(defaults, k))
    if "forward_delay" in ov:
        ov["forward_delay"] = _delay_override(ov["forward_delay"])
    if "glow" in ov:
        ov["glow"] = _glow_override(ov["glow"])
    kw = dict(k0_in_fog=calib.k0_in_fog, forward_delay=forward_delay_of(calib))
    kw.update(ov)
    return defaults.with_(**kw)
