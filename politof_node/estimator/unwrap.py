"""Noise-aware phase unwrapping over a set of modulation frequencies (docs/RANGE.md).

Each frequency ``f_k`` gives a path phase ``theta_k`` known modulo 2 pi, i.e. a path
``L = (theta_k / 2 pi + n_k) * lambda_k`` with ``lambda_k = c / f_k`` [m of round-trip path]
and an unknown wrap count ``n_k``, and a phase standard deviation ``sd_k`` [rad] (from the
amplitude and the tap noise: :func:`phase_sd_rad`). The set repeats after the path
``c / gcd(f)`` (:func:`unambiguous_path_m`); within it every wrap hypothesis of the highest
frequency fixes the nearest wrap count of every other one, and the hypothesis is scored by
maximum likelihood under Gaussian phase noise:

    L_hat = sum_k w_k L_k / sum_k w_k,   chi2 = sum_k w_k (L_k - L_hat)^2,
    w_k = (2 pi / (lambda_k sd_k))^2  [1/m^2]

The best hypothesis gives the path; ``delta = chi2_second - chi2_best`` is twice the log
likelihood ratio against the runner-up, and ``confidence = 1 / (1 + exp(-delta / 2))`` the
posterior of the best one against it (equal priors). A pixel is *ambiguous*, and gets no path
(NaN), when ``delta < min_margin`` (two hypotheses explain the phases about equally) or
``chi2_best > max_chi2`` (no hypothesis explains them: backscatter left in a phase, a
mixed pixel, noise beyond the model); never a wrong wrap for lack of a test.

:func:`unwrap` is the numpy reference; :func:`politof_node.estimator.kernels.unwrap_ml` the
same arithmetic fused per pixel (numba), which :func:`unwrap` uses when it is available;
:func:`unwrap_descattered` the kernel with each phase's standard deviation computed on the
way from the descattered frames (the multi-frequency descatterer's path).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import reduce
from typing import Optional, Sequence

import numpy as np

from ..units import C_M_PER_S
from . import kernels

#: default decision thresholds: a margin of 2 ln(1000) (the runner-up at most 1/1000 as
#: likely) and the 99.9 % point of chi2 with 2 degrees of freedom (three frequencies)
MIN_MARGIN = 2.0 * math.log(1000.0)
MAX_CHI2 = 13.8


def gcd_hz(freqs_hz: Sequence[float]) -> float:
    """Greatest common divisor [Hz] of frequencies given in whole kHz, any number of them (a
    capture may hold more frequencies than the sensor's set of 2-4,
    :mod:`politof_node.frequencies`)."""
    khz = [int(round(float(f) / 1e3)) for f in freqs_hz]
    if any(k <= 0 or abs(k * 1e3 - float(f)) > 1e-3 for k, f in zip(khz, freqs_hz)):
        raise ValueError(f"frequencies must be positive whole kHz, got {list(freqs_hz)}")
    return float(reduce(math.gcd, khz)) * 1e3


def unambiguous_path_m(freqs_hz: Sequence[float]) -> float:
    """Round-trip path [m] after which the phases of the whole set repeat: c / gcd(f)."""
    return C_M_PER_S / gcd_hz(freqs_hz)


def phase_sd_rad(amplitude, component_var):
    """Phase standard deviation [rad] of a phasor of ``amplitude`` [DN] whose real and
    imaginary parts each have variance ``component_var`` [DN^2]: sqrt(var) / a (the
    small-noise limit; inf where the amplitude is 0)."""
    a = np.asarray(amplitude, np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt(np.asarray(component_var, np.float32)) / a


@dataclass
class UnwrapResult:
    """Per-pixel outcome (all (H, W)): ``path`` [m] float32 (NaN: ambiguous or no data);
    ``chi2`` of the best hypothesis and ``margin`` chi2_second - chi2_best (inf with one
    hypothesis); ``confidence`` in [0, 1] (0 where ambiguous; None when not asked for,
    :func:`unwrap_descattered`); ``ambiguous`` bool (the
    pixel had usable phases but failed a test); ``wraps`` the highest frequency's wrap count
    (-1: none)."""

    path: np.ndarray
    chi2: np.ndarray
    margin: np.ndarray
    confidence: Optional[np.ndarray]
    ambiguous: np.ndarray
    wraps: np.ndarray


def _order(freqs_hz):
    f = np.asarray(freqs_hz, np.float64)
    if f.ndim != 1 or f.size < 2:
        raise ValueError(f"unwrapping needs >= 2 frequencies, got {f.tolist()}")
    if len(set(f.tolist())) != f.size:
        raise ValueError(f"frequencies must differ, got {f.tolist()}")
    return f


def _window(f, max_path_m: float, min_path_m: float):
    """(lambda (F,) float32, index of the highest frequency, first and last wrap count of
    it, tolerance [m]) of the path window [``min_path_m``, ``max_path_m``] over the set
    ``f`` (ValueError when the window exceeds the set's unambiguous path)."""
    L_amb = unambiguous_path_m(f)
    if not 0 <= min_path_m < max_path_m <= L_amb * (1 + 1e-9):
        raise ValueError(f"path window [{min_path_m}, {max_path_m}] m must lie within the "
                         f"set's unambiguous path {L_amb:.3f} m "
                         f"({', '.join(f'{x / 1e6:g}' for x in f)} MHz)")
    ref = int(np.argmax(f))
    lam = (C_M_PER_S / f).astype(np.float32)                       # path per cycle [m]
    n_lo = int(math.floor(min_path_m / lam[ref]))
    n_hi = int(math.ceil(max_path_m / lam[ref]))
    # hypotheses a little outside the window still compete (noise may put the right one
    # there), but never as far as the set's repeat: the alias of a path is not a rival
    tol = np.float32(min(0.5 * lam[ref], 0.5 * (L_amb - (max_path_m - min_path_m))))
    return lam, ref, n_lo, n_hi, tol


def _outputs(shape):
    return [np.empty(shape, np.float32) for _ in range(4)] + [np.empty(shape, np.bool_),
                                                             np.empty(shape, np.int32)]


def unwrap(phase, sd, freqs_hz, max_path_m, min_path_m: float = 0.0,
           min_margin: float = MIN_MARGIN, max_chi2: float = MAX_CHI2,
           fused: bool = True) -> UnwrapResult:
    """Maximum-likelihood path per pixel from phases ``phase`` (F, H, W) [rad] (any branch:
    taken modulo 2 pi) with standard deviations ``sd`` (F, H, W) [rad] at ``freqs_hz`` (F,).

    Hypotheses are the paths in [``min_path_m``, ``max_path_m``] (at most the set's
    unambiguous path, :func:`unambiguous_path_m`; ValueError beyond). A pixel with a
    non-finite or non-positive sd at any frequency has no data: NaN path, confidence 0, not
    ambiguous (the caller flags it for what it lacks). ``fused``: the numba kernel when
    available (same results as the numpy reference below, to float32 rounding).
    """
    f = _order(freqs_hz)
    lam, ref, n_lo, n_hi, tol = _window(f, max_path_m, min_path_m)
    phase = np.asarray(phase, np.float32)
    sd = np.asarray(sd, np.float32)
    F = f.size
    if phase.shape != sd.shape or phase.shape[0] != F:
        raise ValueError(f"phase {phase.shape} and sd {sd.shape} must be (F={F}, H, W)")
    out = _outputs(phase.shape[1:])
    args = (np.ascontiguousarray(phase), np.ascontiguousarray(sd), lam, ref, n_lo, n_hi,
            np.float32(min_path_m), np.float32(max_path_m), tol, np.float32(min_margin),
            np.float32(max_chi2))
    if fused and kernels.ENABLED:
        kernels.unwrap_ml(*args, *out)
    else:
        _unwrap_numpy(*args, *out)
    return UnwrapResult(*out)


def unwrap_descattered(phase, amplitude, offset, backscatter_amplitude, flags, invalid_mask,
                       freqs_hz, max_path_m, gain_dn_per_e: float, read_noise_dn: float,
                       backscatter_error: float, min_path_m: float = 0.0,
                       min_margin: float = MIN_MARGIN, max_chi2: float = MAX_CHI2,
                       confidence: bool = True) -> UnwrapResult:
    """:func:`unwrap` of descattered frames in one fused pass (numba:
    :func:`politof_node.estimator.kernels.unwrap_descattered`), each phase's standard
    deviation computed on the way as :meth:`.multifreq.MultiFrequencyDescatterer.phase_sd`
    computes it, the reference of this function (with :func:`unwrap`):
    ``sd = sqrt(var_c + (eta A)^2) / |z_T|``, ``var_c = (gain s+ + read^2) / 2``, inf where
    ``flags & invalid_mask``.

    ``phase``, ``amplitude`` |z_T| [DN], ``offset`` s [DN], ``backscatter_amplitude`` A
    [DN], ``flags`` (uint8): one (H, W) array per frequency of ``freqs_hz``, in its order.
    ``confidence`` False: the result's confidence is left unset (not computed), for callers
    that publish none. Needs the kernels (:data:`~.kernels.ENABLED`).
    """
    if not kernels.ENABLED:
        raise RuntimeError("unwrap_descattered needs numba (POLITOF_NUMBA=0 or not installed)")
    f = _order(freqs_hz)
    lam, ref, n_lo, n_hi, tol = _window(f, max_path_m, min_path_m)
    F = f.size

    def tup(arrays, dtype):
        if len(arrays) != F:
            raise ValueError(f"{len(arrays)} frames for {F} frequencies")
        return tuple(np.ascontiguousarray(a, dtype) for a in arrays)
    ph = tup(phase, np.float32)
    shape = ph[0].shape
    out = _outputs(shape)
    kernels.unwrap_descattered(
        ph, tup(amplitude, np.float32), tup(offset, np.float32),
        tup(backscatter_amplitude, np.float32), tup(flags, np.uint8), np.uint8(invalid_mask),
        np.float32(gain_dn_per_e), np.float32(read_noise_dn ** 2),
        np.float32(backscatter_error), lam, ref, n_lo, n_hi, np.float32(min_path_m),
        np.float32(max_path_m), tol, np.float32(min_margin), np.float32(max_chi2),
        bool(confidence), *out)
    if not confidence:
        out[3] = None
    return UnwrapResult(*out)


def _unwrap_numpy(phase, sd, lam, ref, n_lo, n_hi, L_lo, L_hi, tol, min_margin, max_chi2,
                  path, chi2, margin, conf, ambiguous, wraps):
    """The reference of :func:`politof_node.estimator.kernels.unwrap_ml` (float32)."""
    inv_two_pi = np.float32(1.0 / (2 * np.pi))
    one = np.float32(1.0)
    F = phase.shape[0]
    c = phase * inv_two_pi
    frac = c - np.floor(c)                                         # cycles in [0, 1)
    frac[frac >= one] = 0
    inv_lam = (one / lam).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        w = np.square(one / (sd * (lam * inv_two_pi)[:, None, None]))
    usable = np.all((w > 0) & (w < np.inf), axis=0)
    w = np.where(usable[None], w, one)
    inv_wsum = one / np.sum(w, axis=0)
    big = np.float32(np.inf)
    best = np.full(path.shape, big, np.float32)
    second = np.full(path.shape, big, np.float32)
    best_L = np.full(path.shape, np.nan, np.float32)
    best_n = np.full(path.shape, -1, np.int32)
    for n in range(n_lo, n_hi + 1):
        L_ref = (frac[ref] + np.float32(n)) * lam[ref]
        Lk = np.empty_like(frac)
        for k in range(F):
            if k == ref:
                Lk[k] = L_ref
            else:
                nk = np.floor(L_ref * inv_lam[k] - frac[k] + np.float32(0.5))
                Lk[k] = (frac[k] + nk) * lam[k]
        L_hat = np.sum(w * Lk, axis=0) * inv_wsum
        c2 = np.sum(w * np.square(Lk - L_hat), axis=0)
        inside = (L_hat >= L_lo - tol) & (L_hat <= L_hi + tol)
        c2 = np.where(inside, c2, big)
        better = c2 < best
        second = np.where(better, best, np.minimum(second, c2))
        best = np.where(better, c2, best)
        best_L = np.where(better, L_hat, best_L)
        best_n = np.where(better, np.int32(n), best_n)
    with np.errstate(invalid="ignore"):
        m = second - best
        ok = usable & (best <= max_chi2) & (m >= min_margin) & (best_L >= L_lo) \
            & (best_L <= L_hi)
    path[...] = np.where(ok, best_L, np.float32(np.nan))
    chi2[...] = np.where(usable, best, big)
    margin[...] = np.where(usable, m, np.float32(0))
    with np.errstate(over="ignore", invalid="ignore"):
        cf = one / (one + np.exp(-np.float32(0.5) * margin))
    conf[...] = np.where(ok, cf, np.float32(0))
    ambiguous[...] = usable & ~ok
    wraps[...] = np.where(ok, best_n, np.int32(-1))
