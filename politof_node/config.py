"""Calibration constants and estimator settings, as dataclasses read from YAML.

One place fills them (``load_calibration`` / ``load_settings`` from a file, or
``from_dict`` from rosparam); everything else takes the dataclass, so tests build them
directly. ``config/calibration.yaml`` and ``config/processing.yaml`` are the defaults.
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import yaml

PACKAGE_DIR = Path(__file__).resolve().parent.parent


def _config_dir() -> Path:
    """``config/`` of the source checkout, or of the install space the package runs from
    (catkin installs it to PREFIX/lib/python3/dist-packages, config/ to
    PREFIX/share/politof_node/config)."""
    src = PACKAGE_DIR / "config"
    if src.is_dir():
        return src
    for d in PACKAGE_DIR.parents:
        installed = d / "share" / "politof_node" / "config"
        if installed.is_dir():
            return installed
    return src


CONFIG_DIR = _config_dir()
DEFAULT_CALIBRATION = CONFIG_DIR / "calibration.yaml"
DEFAULT_PROCESSING = CONFIG_DIR / "processing.yaml"


#: saturation level [DN] when neither the calibration nor the capture states one (datasheet
#: full well 160 ke- x 0.0106 DN/e- = 1696 DN, with a margin)
DEFAULT_SATURATION_DN = 1690.0


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range; the message names it."""


@dataclass
class FogStart:
    """Where scattering begins (METHOD.md section 3: phi0 per pixel).

    ``kind='plane'``: the plane z = ``value_m`` in the optical frame (a window, a chamber's
    open front). ``kind='range'``: the sphere of radius ``value_m`` around the camera.
    """

    kind: str = "plane"
    value_m: float = 0.30

    def __post_init__(self):
        if self.kind not in ("plane", "range"):
            raise ConfigError(f"fog_start.kind: must be 'plane' or 'range', got {self.kind!r}")
        if not self.value_m > 0:
            raise ConfigError(f"fog_start.value_m: must be > 0 m, got {self.value_m}")


@dataclass
class NearField:
    """Constants of the near-field backscatter model of an open scene (docs/RANGE.md, "The
    near field"; :mod:`politof_node.estimator.nearfield`): the source's emission falls off
    as ``cos^emission_cos_power`` of the angle from its axis (+z; its position is
    ``light_offset_m``); the fog's phase function is the two-term Henyey-Greenstein
    ``(1 - phase_back_fraction) HG(phase_g) + phase_back_fraction HG(-phase_g_back)``;
    ``polarizer_leak`` the detector polarizer's transmission across its axis (1 / extinction
    ratio). Measured as docs/RANGE.md says (the emission profile on a flat wall, the leak from
    the datasheet or a parallel/cross pair of a polarizing target, the phase function's
    backward lobe from the polarization difference of a fog capture)."""

    emission_cos_power: float = 3.0
    phase_g: float = 0.85
    phase_back_fraction: float = 0.03
    phase_g_back: float = 0.7
    polarizer_leak: float = 1e-3

    def __post_init__(self):
        for name in ("emission_cos_power", "phase_g", "phase_back_fraction", "phase_g_back",
                     "polarizer_leak"):
            setattr(self, name, _number(f"nearfield.{name}", getattr(self, name)))
        if not self.emission_cos_power >= 0:
            raise ConfigError(f"nearfield.emission_cos_power: must be >= 0, got "
                              f"{self.emission_cos_power}")
        if not -1 < self.phase_g < 1 or not 0 <= self.phase_g_back < 1:
            raise ConfigError("nearfield.phase_g must be in (-1, 1) and phase_g_back in [0, 1)")
        if not 0 <= self.phase_back_fraction <= 1:
            raise ConfigError(f"nearfield.phase_back_fraction: must be in [0, 1], got "
                              f"{self.phase_back_fraction}")
        if not 0 <= self.polarizer_leak < 0.5:
            raise ConfigError(f"nearfield.polarizer_leak: must be in [0, 0.5), got "
                              f"{self.polarizer_leak}")


@dataclass
class Calibration:
    """Constants of one camera + polarizer + source setup (all measurable, issue 6)."""

    k0: float = 0.71                      #: amplitude/offset ratio of unscattered light
    alpha: float = 0.4                    #: sigma_i = alpha * sigma
    phase_offset_rad: float = 0.0         #: constant phase rotated out of every phasor
    tap_order: list = field(default_factory=lambda: [0, 1, 2, 3])  #: capture tap for shift k
    phase_sign: int = 1                   #: -1 conjugates the phasor (reversed shifts)
    fog_start: FogStart = field(default_factory=FogStart)
    #: where scattering ends (a chamber's back wall): same form as fog_start, or None for a
    #: medium that runs on past every surface (the seed paper's integrals to infinity)
    fog_end: Optional[FogStart] = field(default_factory=lambda: FogStart("plane", 1.0))
    #: taps at or above this are saturated [DN]; None: the capture's metadata states it
    #: (politof_node.sensor_constants), else DEFAULT_SATURATION_DN
    saturation_dn: Optional[float] = None
    #: the taps' conversion gain [DN/e-] and read noise [DN] measured by `politof calibrate
    #: noise`; None: the capture's metadata, else the settings' noise model
    gain_dn_per_e: Optional[float] = None
    read_noise_dn: Optional[float] = None
    #: the light source's position in the camera optical frame [m]
    light_offset_m: list = field(default_factory=lambda: [-0.04, 0.0, 0.0])
    polarizer_zero_deg: float = 0.0       #: stage angle at which detector || source
    #: residual path error [m] against measured path [m] ("wiggling"), as two equal lists
    wiggle_path_m: list = field(default_factory=list)
    wiggle_error_m: list = field(default_factory=list)
    #: amplitude/offset ratio of target light in the foggy chamber, used by the robust
    #: estimator's eq. (16) instead of k0 (None: k0); calibrated
    #: (politof_node.calibration.robust_fit)
    k0_in_fog: Optional[float] = None
    #: the robust estimator's forward-scatter delay table: path bias [m]
    #: ``sum_k c_k tau^k`` (coefficients c_1..c_n) of the target path's optical depth tau,
    #: held at its value at ``forward_delay_tau_max`` beyond it (empty: no correction)
    forward_delay_coeffs_m: list = field(default_factory=list)
    forward_delay_tau_max: float = 0.0
    #: per modulation frequency [whole MHz] of a frequency set: that frequency's own
    #: ``phase_offset_rad`` and wiggling table (``wiggle_path_m``, ``wiggle_error_m``), which
    #: replace the fields above at that frequency (:meth:`at_frequency`); a frequency not
    #: listed uses the fields above
    phase_by_fmod: dict = field(default_factory=dict)
    #: per modulation frequency [whole MHz]: k0 where it differs from ``k0`` (the
    #: demodulation contrast falls with frequency; a frequency not listed uses ``k0``),
    #: applied by :meth:`at_frequency` (docs/RANGE.md)
    k0_by_fmod: dict = field(default_factory=dict)
    #: the near-field backscatter model of an open scene (:class:`NearField`; None: the
    #: closed forms of METHOD.md, the chamber's); used by the multi-frequency ``range``
    #: method when ``fog_end`` is null
    nearfield: Optional[NearField] = None

    def __post_init__(self):
        if isinstance(self.nearfield, dict):
            self.nearfield = from_dict(NearField, self.nearfield)
        if not isinstance(self.nearfield, (NearField, type(None))):
            raise ConfigError("nearfield: expected a mapping of the near-field constants or null")
        if isinstance(self.fog_start, dict):
            self.fog_start = FogStart(**self.fog_start)
        if isinstance(self.fog_end, dict):
            self.fog_end = FogStart(**self.fog_end)
        if not isinstance(self.fog_start, FogStart) or \
                not isinstance(self.fog_end, (FogStart, type(None))):
            raise ConfigError("fog_start/fog_end: expected a mapping {kind, value_m} (fog_end "
                              "may be null)")
        for name in ("k0", "alpha", "phase_offset_rad", "polarizer_zero_deg"):
            setattr(self, name, _number(name, getattr(self, name)))
        for name in ("saturation_dn", "gain_dn_per_e"):
            if getattr(self, name) is not None:
                setattr(self, name, _number(name, getattr(self, name)))
                if not getattr(self, name) > 0:
                    raise ConfigError(f"{name}: must be > 0 or null, got {getattr(self, name)}")
        if self.read_noise_dn is not None:
            self.read_noise_dn = _number("read_noise_dn", self.read_noise_dn)
            if not self.read_noise_dn >= 0:
                raise ConfigError(f"read_noise_dn: must be >= 0 or null, got {self.read_noise_dn}")
        if self.fog_end is not None and self.fog_end.kind == self.fog_start.kind \
                and self.fog_end.value_m <= self.fog_start.value_m:
            raise ConfigError("fog_end: must lie beyond fog_start")
        if not 0 < self.k0 <= 1.5:
            raise ConfigError(f"k0: must be in (0, 1.5], got {self.k0}")
        if not 0 < self.alpha < 1:
            raise ConfigError(f"alpha: must be in (0, 1), got {self.alpha}")
        if sorted(self.tap_order) != [0, 1, 2, 3]:
            raise ConfigError(f"tap_order: must be a permutation of 0..3, got {self.tap_order}")
        if self.phase_sign not in (1, -1):
            raise ConfigError(f"phase_sign: must be 1 or -1, got {self.phase_sign}")
        if len(self.light_offset_m) != 3:
            raise ConfigError(f"light_offset_m: expected 3 values [m], got {self.light_offset_m}")
        self.light_offset_m = [_number("light_offset_m", v) for v in self.light_offset_m]
        if len(self.wiggle_path_m) != len(self.wiggle_error_m):
            raise ConfigError("wiggle_path_m and wiggle_error_m must have the same length")
        if self.k0_in_fog is not None:
            self.k0_in_fog = _number("k0_in_fog", self.k0_in_fog)
            if not 0 < self.k0_in_fog <= 1.5:
                raise ConfigError(f"k0_in_fog: must be in (0, 1.5] or null, got "
                                  f"{self.k0_in_fog}")
        if not isinstance(self.forward_delay_coeffs_m, (list, tuple)):
            raise ConfigError("forward_delay_coeffs_m: expected a list of coefficients [m] "
                              f"(empty: no correction), got {self.forward_delay_coeffs_m!r}")
        self.forward_delay_coeffs_m = [_number("forward_delay_coeffs_m", c)
                                       for c in self.forward_delay_coeffs_m]
        self.forward_delay_tau_max = _number("forward_delay_tau_max", self.forward_delay_tau_max)
        if not self.forward_delay_tau_max >= 0:
            raise ConfigError(f"forward_delay_tau_max: must be >= 0, got "
                              f"{self.forward_delay_tau_max}")
        self.phase_by_fmod = _phase_by_fmod(self.phase_by_fmod)
        self.k0_by_fmod = _k0_by_fmod(self.k0_by_fmod)

    @property
    def saturation_level_dn(self) -> float:
        """The saturation level [DN] taps are tested against: ``saturation_dn``, or
        DEFAULT_SATURATION_DN when it is not stated (a capture's metadata sets it through
        :func:`politof_node.sensor_constants.bind`)."""
        return DEFAULT_SATURATION_DN if self.saturation_dn is None else float(self.saturation_dn)

    def at_frequency(self, fmod_hz: float) -> "Calibration":
        """This calibration at modulation frequency ``fmod_hz`` [Hz]: its
        :attr:`phase_by_fmod` entry's phase offset and wiggling table in place of the
        top-level ones, and its :attr:`k0_by_fmod` k0 (itself when the frequency has
        neither)."""
        mhz = int(round(float(fmod_hz) / 1e6))
        if abs(float(fmod_hz) / 1e6 - mhz) > 1e-6:
            return self
        changes = dict(self.phase_by_fmod.get(mhz) or {})
        if mhz in self.k0_by_fmod and self.k0_by_fmod[mhz] != self.k0:
            changes["k0"] = self.k0_by_fmod[mhz]
        return dataclasses.replace(self, **changes) if changes else self


#: what a phase_by_fmod entry may hold
PHASE_BY_FMOD_KEYS = ("phase_offset_rad", "wiggle_path_m", "wiggle_error_m")


def _mhz_key(name: str, key) -> int:
    """A per-frequency table's key as whole MHz in 4..100, else a ConfigError naming it."""
    try:
        mhz = int(key)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: key {key!r} is not a whole number of MHz") from None
    if not 4 <= mhz <= 100 or float(key) != mhz:
        raise ConfigError(f"{name}: key {key!r}: a whole number of MHz in 4..100")
    return mhz


def _k0_by_fmod(data) -> dict:
    """``k0_by_fmod`` checked: {MHz (int, 4-100): k0 in (0, 1.5]}."""
    if not isinstance(data, dict):
        raise ConfigError(f"k0_by_fmod: expected a mapping of MHz to k0, got {data!r}")
    out = {}
    for key, v in data.items():
        mhz = _mhz_key("k0_by_fmod", key)
        k = _number(f"k0_by_fmod[{mhz}]", v)
        if not 0 < k <= 1.5:
            raise ConfigError(f"k0_by_fmod[{mhz}]: k0 must be in (0, 1.5], got {k}")
        out[mhz] = k
    return out


def _phase_by_fmod(data) -> dict:
    """``phase_by_fmod`` checked: {MHz (int, 4-100): {phase_offset_rad, wiggle_path_m,
    wiggle_error_m}}, each entry complete (an offset voids the table of another)."""
    if not isinstance(data, dict):
        raise ConfigError(f"phase_by_fmod: expected a mapping of MHz to entries, got {data!r}")
    out = {}
    for key, entry in data.items():
        mhz = _mhz_key("phase_by_fmod", key)
        if not isinstance(entry, dict) or sorted(entry) != sorted(PHASE_BY_FMOD_KEYS):
            raise ConfigError(f"phase_by_fmod[{mhz}]: needs exactly "
                              f"{', '.join(PHASE_BY_FMOD_KEYS)}, got {entry!r}")
        path = [_number(f"phase_by_fmod[{mhz}].wiggle_path_m", v) for v in entry["wiggle_path_m"]]
        err = [_number(f"phase_by_fmod[{mhz}].wiggle_error_m", v) for v in entry["wiggle_error_m"]]
        if len(path) != len(err):
            raise ConfigError(f"phase_by_fmod[{mhz}]: wiggle_path_m and wiggle_error_m must "
                              "have the same length")
        out[mhz] = {"phase_offset_rad": _number(f"phase_by_fmod[{mhz}].phase_offset_rad",
                                                entry["phase_offset_rad"]),
                    "wiggle_path_m": path, "wiggle_error_m": err}
    return out


def _number(name: str, v) -> float:
    """``v`` as a finite float, else a ConfigError naming ``name``."""
    if isinstance(v, bool):
        raise ConfigError(f"{name}: expected a number, got {v!r}")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {v!r}") from None
    if not math.isfinite(x):
        raise ConfigError(f"{name}: must be finite, got {v!r}")
    return x


@dataclass
class Settings:
    """Estimator options (config/processing.yaml); defaults are the measured best
    (docs/ESTIMATOR.md). :meth:`paper` gives the seed paper's own choices."""

    #: 'exact' phasor model or the paper's 'mean' phase model (METHOD.md sections 3-4)
    phase_model: str = "mean"
    #: sigma inversion: 'table' (monotone table + Newton polish) or 'adam' (paper reference)
    sigma_solver: str = "table"
    #: where the degree of polarization of backscatter starts to decay: 'camera' (the seed
    #: paper's eq. 8, exp(-sigma_p*phi)) or 'fog_start' (exp(-sigma_p*(phi - phi0)): light
    #: depolarises with the optical depth it travels in the medium)
    dop_origin: str = "fog_start"
    #: radius [px] of the window over which the per-pixel backscatter amplitude A is averaged
    #: (0: per pixel, as in the paper). A is smooth across the image while eq. (16) amplifies
    #: tap noise where R - cos(target/backscatter phase difference) is small.
    backscatter_smoothing_px: int = 3
    min_amplitude_dn: float = 4.0         #: cross phasor amplitude below this: invalid
    min_pdi_amplitude_dn: float = 2.0     #: |z_d| below this: no sigma from that pixel
    min_depth_m: float = 0.05             #: valid depth range along the optical axis
    max_depth_m: float = 1.8
    #: instant dehazing (seed 001): P and A_inf; None = estimate from medium-only pixels
    dehaze_P: Optional[float] = None
    dehaze_A_inf: Optional[float] = None
    #: noise model of the taps for the confidence image: conversion gain and read noise
    gain_dn_per_e: float = 0.0106
    read_noise_dn: float = 0.88
    #: depth standard deviation [m] at which confidence is 0.5
    confidence_tolerance_m: float = 0.01
    #: confidence [0, 1] below which a pixel gets no depth (NaN, flag LOW_CONFIDENCE), for
    #: every method (politof_node.methods.registry); 0: off
    min_confidence: float = 0.0
    #: options of the baselines (politof_node.methods.baselines.common.BaselineOptions), by name
    baselines: dict = field(default_factory=dict)
    #: multi-frequency depth (docs/RANGE.md): the frequency set [Hz] a depth frame is made
    #: of (a capture's or stream's frames at other frequencies are not used); the unwrap
    #: decision thresholds (margin chi2_second - chi2_best, largest chi2 of the best
    #: hypothesis); the share of the removed backscatter amplitude counted as phase noise
    frequencies_hz: list = field(default_factory=lambda: [80e6, 60e6, 50e6])
    unwrap_min_margin: float = 13.8
    unwrap_max_chi2: float = 13.8
    unwrap_backscatter_error: float = 1.0
    #: the same share with the near-field model of an open scene (calibration ``nearfield``,
    #: ``fog_end`` null): what that model leaves of the backscatter (docs/RANGE.md)
    nearfield_backscatter_error: float = 0.01

    def __post_init__(self):
        if self.phase_model not in ("exact", "mean"):
            raise ConfigError(f"phase_model: must be 'exact' or 'mean', got {self.phase_model!r}")
        if self.dop_origin not in ("camera", "fog_start"):
            raise ConfigError(f"dop_origin: must be 'camera' or 'fog_start', got {self.dop_origin!r}")
        if self.sigma_solver not in ("table", "adam"):
            raise ConfigError(f"sigma_solver: must be 'table' or 'adam', got {self.sigma_solver!r}")
        if not (isinstance(self.backscatter_smoothing_px, int) and self.backscatter_smoothing_px >= 0):
            raise ConfigError("backscatter_smoothing_px: must be an integer >= 0")
        for name in ("min_amplitude_dn", "min_pdi_amplitude_dn", "min_depth_m", "max_depth_m",
                     "gain_dn_per_e", "read_noise_dn", "confidence_tolerance_m", "min_confidence"):
            setattr(self, name, _number(name, getattr(self, name)))
        if not 0 <= self.min_depth_m < self.max_depth_m:
            raise ConfigError("min_depth_m/max_depth_m: need 0 <= min < max")
        for name in ("min_amplitude_dn", "min_pdi_amplitude_dn", "read_noise_dn"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("gain_dn_per_e", "confidence_tolerance_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be > 0, got {getattr(self, name)}")
        if not 0 <= self.min_confidence <= 1:
            raise ConfigError(f"min_confidence: must be in [0, 1], got {self.min_confidence}")
        if self.dehaze_P is not None and not 0 < _number("dehaze_P", self.dehaze_P) <= 1:
            raise ConfigError(f"dehaze_P: must be in (0, 1] or null, got {self.dehaze_P}")
        if self.dehaze_A_inf is not None and not _number("dehaze_A_inf", self.dehaze_A_inf) > 0:
            raise ConfigError(f"dehaze_A_inf: must be > 0 DN or null, got {self.dehaze_A_inf}")
        if not isinstance(self.baselines, dict):
            raise ConfigError(f"baselines: expected a mapping of options, got {self.baselines!r}")
        self._check_frequencies()
        for name in ("unwrap_min_margin", "unwrap_max_chi2", "unwrap_backscatter_error",
                     "nearfield_backscatter_error"):
            setattr(self, name, _number(name, getattr(self, name)))
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: must be >= 0, got {getattr(self, name)}")

    def _check_frequencies(self):
        """``frequencies_hz``: a frequency set of the MLX75027 (2-4 distinct whole MHz in
        4-100 MHz, :func:`politof_node.frequencies.frequency_set_mhz`), as floats [Hz]."""
        from .frequencies import frequency_set_mhz
        f = self.frequencies_hz
        if not isinstance(f, (list, tuple)):
            raise ConfigError(f"frequencies_hz: expected a list of frequencies [Hz], got {f!r}")
        try:
            mhz = frequency_set_mhz([_number("frequencies_hz", x) for x in f])
        except ValueError as e:
            raise ConfigError(f"frequencies_hz: {e}") from None
        self.frequencies_hz = [m * 1e6 for m in mhz]


def paper_settings(**overrides) -> Settings:
    """The seed paper's estimator as published: mean-phase model, DoP decaying from the
    camera (eq. 8), per-pixel amplitude (eq. 16); use with ``Calibration(fog_end=None)`` for
    its integrals to infinity."""
    kw = dict(phase_model="mean", dop_origin="camera", backscatter_smoothing_px=0)
    kw.update(overrides)
    return Settings(**kw)


def model_settings(**overrides) -> Settings:
    """Settings under which the estimator inverts METHOD.md's exact phasor model exactly."""
    kw = dict(phase_model="exact", dop_origin="camera", backscatter_smoothing_px=0)
    kw.update(overrides)
    return Settings(**kw)


def from_dict(cls, data: Optional[dict]):
    """Build dataclass ``cls`` from a mapping, refusing unknown keys by name."""
    data = dict(data or {})
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown key(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(names))}")
    try:
        return cls(**data)
    except TypeError as e:
        raise ConfigError(f"{cls.__name__}: {e}") from None


def to_dict(obj) -> dict:
    return dataclasses.asdict(obj)


#: largest configuration YAML read [bytes]; the package's own are a few kB (a wiggle table
#: of a thousand entries is ~40 kB)
MAX_YAML_BYTES = 1 << 20


def _read_yaml(path) -> dict:
    """The top-level mapping of a YAML file; ConfigError for a missing, unreadable, too large
    (> :data:`MAX_YAML_BYTES`), undecodable or invalid file, or one that is not a mapping (the
    message does not repeat the path: the callers put it in front)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_YAML_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError("no such file") from None
    except IsADirectoryError:
        raise ConfigError("is a directory, not a YAML file") from None
    except OSError as e:
        raise ConfigError(f"cannot be read ({e.strerror})") from None
    if len(raw) > MAX_YAML_BYTES:
        raise ConfigError(f"larger than {MAX_YAML_BYTES} bytes: not a configuration file")
    try:
        data = yaml.safe_load(raw.decode("utf-8")) or {}
    except UnicodeDecodeError:
        raise ConfigError("not a text (UTF-8) file") from None
    except yaml.YAMLError as e:
        text = " ".join(str(e).split())
        raise ConfigError(f"not valid YAML ({text})") from None
    if not isinstance(data, dict):
        raise ConfigError("expected a mapping at the top level")
    return data


def _load(cls, path):
    try:
        return from_dict(cls, _read_yaml(path))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def load_calibration(path=None) -> Calibration:
    """The calibration in YAML file ``path`` (default config/calibration.yaml)."""
    return _load(Calibration, DEFAULT_CALIBRATION if path is None else path)


def load_settings(path=None) -> Settings:
    """The estimator settings in YAML file ``path`` (default config/processing.yaml)."""
    return _load(Settings, DEFAULT_PROCESSING if path is None else path)


def save_calibration(path, calib: Calibration, header: str = "") -> Path:
    """Write ``calib`` as YAML to ``path`` (atomically, the previous file kept:
    :func:`replace_file`)."""
    text = yaml.safe_dump(to_dict(calib), sort_keys=False, default_flow_style=None)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    return replace_file(path, text)


#: suffix of the copy of a calibration file kept when it is replaced
BACKUP_SUFFIX = ".bak"


def replace_file(path, text: str) -> Path:
    """Replace ``path`` with ``text`` atomically: written to a temporary file in the same
    directory, flushed to disk, then renamed over ``path``, so a reader sees the old file or
    the new one, never a part. An existing file is kept as ``path`` + :data:`BACKUP_SUFFIX`
    (the one before the last write; an older backup is replaced). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=str(path.parent))
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        if path.is_file():
            backup = path.with_name(path.name + BACKUP_SUFFIX)
            shutil.copy2(path, backup)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def _fsync_dir(directory: Path) -> None:
    """Flush a directory's entries (the rename) to disk where the platform allows it."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
