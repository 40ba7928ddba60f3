"""``muraji2019``: depth from phasor distortions across modulation frequencies.

Muraji, Tanaka, Funatomi and Mukaigawa, "Depth from phasor distortions in fog", Optics Express
27(13), 2019 (the seed paper's [25]). Reconstruction from the published abstract and
introduction; the method section was not available. What they state, and this implements:

- fog adds the same phasor to every pixel at a given frequency, "just a translation of
  phasors" in the complex plane: ``z_i(f) = S(f) + a_i(f) exp(1j*2*pi*f*L_i/c)``;
- so two pixels at the same depth differ by a phasor whose phase is the depth's own phase at
  every frequency, whatever their reflectances: multi-frequency measurements carry a cue
  whether two pixels have the same depth;
- pixels are clustered by that cue, and each cluster's depth is recovered by line fitting in
  the Cartesian (complex) plane: at each frequency a cluster's phasors lie on a line through
  S(f) whose direction is the depth's phase (modulo pi).

What was assumed:

- "same depth" means the same round-trip path length L (same phase), which for the offset
  source is a surface of constant range rather than a plane; the target amplitude is
  ``a_i(f) = rho_i * c(f)``: a reflectance times a demodulation contrast common to all pixels,
  so it may change with frequency;
- observations without a detector polarizer: parallel + cross (or cross alone);
- the cue is evaluated on ``muraji_partners`` random partners per pixel; a pair's path length
  comes from the phase steps between consecutive frequencies (unambiguous up to
  ``c/(2*max step)``, 15 m at 10 MHz steps) refined by hierarchical unwrapping; pairs whose
  difference fits one path with one real amplitude across frequencies (relative residual
  within ``muraji_coherence_rad`` plus noise, :func:`fit_path`) vote for their path length;
  the demodulation contrast comes from the capture's ``meta['k0_by_fmod_hz']`` when recorded;
- clusters are the peaks of the vote histogram (bins ``muraji_bin_m``, at least
  ``muraji_cluster_spacing_m`` apart); a cluster's line at each frequency is the total least
  squares fit of its voters' phasors, its path length comes from the line directions (doubled
  angles, so the modulo-pi ambiguity does not matter);
- every pixel joins the cluster whose lines it lies closest to (distance in noise standard
  deviations, with an angular tolerance ``muraji_coherence_rad``), if within
  ``muraji_assign_sigma``; it gets that cluster's path length, i.e. each cluster is taken as
  one surface of constant range (the seed paper: the method assumes a flat scene).
"""
from __future__ import annotations

import numpy as np

from ...estimator import LOW_AMPLITUDE, PHASE_RANGE, SATURATED
from ...phasor import polarizer_pair
from ...units import (metres_per_radian, path_m_from_phase_rad, phase_rad_from_path_m,
                      radians_per_metre)
from ..registry import MethodContext, MethodOutput, register
from .common import NO_MODEL, options_from_settings, phasor_noise_dn, total_frame

MIN_FREQUENCIES = 3


def path_from_directions(u, f_hz, signed: bool = True):
    """Path length [m] whose phases ``2*pi*f*L/c`` best match unit phasors ``u`` (F, n).

    ``signed``: ``u`` may be the path's phasor times -1 at every frequency (a difference of
    two pixels whose darker one comes first); both signs are tried. Coarse L from the phase
    steps between consecutive frequencies, then each frequency, lowest first, is unwrapped
    against the running estimate. Returns ``(L (n,), residual (n,))``, the residual being the
    RMS phase misfit [rad].
    """
    f = np.asarray(f_hz, np.float64)
    order = np.argsort(f)
    f = f[order]
    u = np.asarray(u)[order]
    df = np.diff(f)
    steps = np.angle(u[1:] * np.conj(u[:-1]))                       # 2 pi df L / c
    w = df[:, None] ** 2
    L0 = np.sum(w * steps * metres_per_radian(df)[:, None], axis=0) / np.sum(w)
    best_L = best_res = None
    for sgn in ((1.0, -1.0) if signed else (1.0,)):
        phi = np.angle(sgn * u)
        L = L0
        acc_w = np.zeros_like(L0)
        acc = np.zeros_like(L0)
        Lk = np.empty_like(phi)
        for k in range(len(f)):
            ph_model = phase_rad_from_path_m(L, f[k])
            n = np.round((ph_model - phi[k]) / (2 * np.pi))
            Lk[k] = path_m_from_phase_rad(phi[k] + 2 * np.pi * n, f[k])
            acc += f[k] ** 2 * Lk[k]
            acc_w += f[k] ** 2
            L = acc / acc_w
        mis = (Lk - L) * radians_per_metre(f)[:, None]
        res = np.sqrt(np.mean(mis * mis, axis=0))
        if best_L is None:
            best_L, best_res = L, res
        else:
            better = res < best_res
            best_L = np.where(better, L, best_L)
            best_res = np.where(better, res, best_res)
    return best_L, best_res


def multi_frequency_frames(ctx: MethodContext):
    """Per-frequency phasors (F, H, W) complex128 [DN], offsets (F, H, W) [DN], saturation
    (H, W) and frequencies (F,) [Hz] of the whole capture; ValueError if it has < 3."""
    cap = ctx.capture
    if cap is None:
        raise ValueError("method 'muraji2019' needs a multi-frequency capture; the context "
                         "holds single frames (one modulation frequency)")
    freqs = cap.frequencies_hz
    if not cap.multi_frequency or len(freqs) < MIN_FREQUENCIES:
        raise ValueError(f"method 'muraji2019' needs a multi-frequency capture (>= "
                         f"{MIN_FREQUENCIES} modulation frequencies, e.g. 40-80 MHz in 10 MHz "
                         f"steps); this capture has {len(freqs)}: "
                         f"{', '.join(f'{f / 1e6:g} MHz' for f in freqs)}")
    zs, ss, sat, n_frames = [], [], None, 1
    for f in freqs:
        pair = polarizer_pair(cap, ctx.calib, float(f))
        if pair.parallel is not None:
            fr, n_frames = total_frame(pair), 2
        else:
            fr = pair.cross
        zs.append(fr.z.astype(np.complex128))
        ss.append(fr.s.astype(np.float64))
        sat = fr.saturated if sat is None else (sat | fr.saturated)
    return np.stack(zs), np.stack(ss), sat, np.asarray(freqs, np.float64), n_frames


def fit_path(d, f_hz, contrast):
    """Single-path fit of difference phasors ``d`` (F, n): ``d(f) = r*c(f)*exp(1j*2*pi*f*L/c)``.

    ``contrast`` (F,) is c(f) up to a common factor. L from the phases
    (:func:`path_from_directions`), the real ``r`` by least squares; the relative residual
    ``|d/c - r*v|/|d/c|`` is 0 exactly when the pair is at one path length (same depth).
    A two-path difference can have nearly linear phases over an octave of frequency (a
    difference of two equal phasors has the mean path's phase), but then its amplitude
    changes with frequency, which the residual sees. Returns ``(L, r, residual)``.
    """
    f = np.asarray(f_hz, np.float64)
    dn = d / np.asarray(contrast, np.float64)[:, None]
    amp = np.abs(dn)
    L, _ = path_from_directions(dn / np.where(amp > 0, amp, 1.0), f)
    v = np.exp(1j * phase_rad_from_path_m(L[None, :], f[:, None]))
    r = np.mean((dn * np.conj(v)).real, axis=0)
    res = np.sqrt(np.sum(np.abs(dn - r * v) ** 2, axis=0) / np.maximum(np.sum(amp * amp, axis=0), 1e-300))
    return L, r, res


def _pair_votes(Zv, sig, freqs, contrast, opt, L_lo, L_hi, min_amp):
    """Same-depth votes from random pairs: (pixel index (m,), path length (m,))."""
    F, N = Zv.shape
    rng = np.random.default_rng(opt.muraji_seed)
    ar = np.arange(N)
    vi, vL = [], []
    for _ in range(opt.muraji_partners):
        j = rng.integers(0, N - 1, size=N)
        j[j >= ar] += 1                                            # never the pixel itself
        d = Zv - Zv[:, j]
        amp = np.abs(d)
        sd = np.sqrt(sig * sig + sig[:, j] ** 2)
        ok = np.all(amp > np.maximum(min_amp, 3.0 * sd), axis=0)
        if not np.any(ok):
            continue
        L, _, res = fit_path(d[:, ok], freqs, contrast)
        tol = opt.muraji_coherence_rad + 2.0 * np.sqrt(np.mean((sd[:, ok] / amp[:, ok]) ** 2, axis=0))
        coh = (res < tol) & (L > L_lo) & (L < L_hi)
        ii = ar[ok][coh]
        jj = j[ok][coh]
        vi += [ii, jj]
        vL += [L[coh], L[coh]]
    if not vi:
        return np.zeros(0, np.intp), np.zeros(0)
    return np.concatenate(vi), np.concatenate(vL)


def _cluster_centres(vL, L_lo, L_hi, opt):
    """Peaks of the vote histogram, at least the cluster spacing apart [m]."""
    h = opt.muraji_bin_m
    edges = np.arange(L_lo, L_hi + h, h)
    if edges.size < 3 or vL.size == 0:
        return np.zeros(0)
    cnt, _ = np.histogram(vL, edges)
    sm = np.convolve(cnt, [0.25, 0.5, 0.25], mode="same")
    pad = np.concatenate([[-1.0], sm, [-1.0]])
    is_peak = (sm >= pad[:-2]) & (sm > pad[2:]) & (cnt > 0)
    cand = np.flatnonzero(is_peak & (sm >= opt.muraji_min_votes))
    cand = cand[np.argsort(-sm[cand])]
    centres = []
    for b in cand:
        c = 0.5 * (edges[b] + edges[b + 1])
        if all(abs(c - x) >= opt.muraji_cluster_spacing_m for x in centres):
            centres.append(c)
    centres = np.sort(np.asarray(centres))
    # refine each to the mean of its votes (sorted once: each centre's votes are a slice)
    half = 0.5 * opt.muraji_cluster_spacing_m
    srt = np.sort(vL)
    csum = np.concatenate([[0.0], np.cumsum(srt)])
    lo = np.searchsorted(srt, centres - half, side="left")
    hi = np.searchsorted(srt, centres + half, side="right")
    n = hi - lo
    return np.where(n > 0, (csum[hi] - csum[lo]) / np.maximum(n, 1), centres)


def _nearest(sorted_centres, x):
    """Index of the nearest of ``sorted_centres`` for each of ``x``."""
    i = np.clip(np.searchsorted(sorted_centres, x), 1, max(sorted_centres.size - 1, 1))
    if sorted_centres.size == 1:
        return np.zeros(x.shape, np.intp)
    left = sorted_centres[i - 1]
    right = sorted_centres[i]
    return np.where(np.abs(x - left) <= np.abs(right - x), i - 1, i)


def muraji_paths(Z, s, saturated, freqs, geometry, settings, opt, n_frames: int = 2,
                 contrast=None):
    """Per-pixel path length [m] of the cluster each pixel joins (NaN: none).

    ``Z`` (F, H, W) complex [DN], ``s`` (F, H, W) offsets [DN], ``saturated`` (H, W),
    ``freqs`` (F,) [Hz], ``contrast`` (F,) demodulation contrast up to a factor (None: equal).
    Returns ``(path (H, W) float64, cluster (H, W) int (-1 none),
    score (H, W) float64 distance to the cluster's lines in noise std. devs.)``.
    """
    F, H, W = Z.shape
    sig = phasor_noise_dn(s, settings, n_frames)
    finite = np.all(np.isfinite(Z), axis=0)
    valid = ~saturated & finite & np.all(np.abs(Z) >= settings.min_amplitude_dn, axis=0)
    path = np.full(H * W, np.nan)
    cluster = np.full(H * W, -1, np.int64)
    score = np.full(H * W, np.inf)
    idx = np.flatnonzero(valid)
    if idx.size < 3:
        return path.reshape(H, W), cluster.reshape(H, W), score.reshape(H, W)
    Zv = Z.reshape(F, -1)[:, idx]
    Sv = sig.reshape(F, -1)[:, idx]
    mpr = geometry.mpr
    L_lo = float(np.min(geometry.phi_min)) * mpr
    L_hi = float(np.max(geometry.phase_from_depth(np.full(geometry.shape, geometry.max_depth_m)))) * mpr
    contrast = np.ones(F) if contrast is None else np.asarray(contrast, np.float64)
    vi, vL = _pair_votes(Zv, Sv, freqs, contrast, opt, L_lo, L_hi, settings.min_amplitude_dn)
    centres = _cluster_centres(vL, L_lo, L_hi, opt)
    if centres.size == 0:
        return path.reshape(H, W), cluster.reshape(H, W), score.reshape(H, W)
    # voters of each cluster: the pixels whose votes fall mostly on it
    K = centres.size
    N = idx.size
    k_of = _nearest(centres, vL)
    near = np.abs(vL - centres[k_of]) <= 0.5 * opt.muraji_cluster_spacing_m
    counts = np.bincount(vi[near] * K + k_of[near], minlength=N * K).reshape(N, K)
    owner = np.where(counts.max(axis=1) > 0, counts.argmax(axis=1), -1)
    # each cluster's lines: through the mean of its voters, along its path length's phase
    L_of = np.array(centres)
    P = np.full((K, F), np.nan + 0j)
    for k in range(K):
        mem = owner == k
        if np.count_nonzero(mem) < 3:
            continue
        pts = Zv[:, mem]
        p = pts.mean(axis=1)
        wv = pts - p[:, None]
        m2 = np.sum(wv * wv, axis=1)                               # |m2| / sum|w|^2 = linearity
        lin = np.abs(m2) / np.maximum(np.sum(np.abs(wv) ** 2, axis=1), 1e-300)
        if np.all(lin > 0.5):
            Lk, _ = path_from_directions(np.exp(1j * np.angle(m2))[:, None], 2 * freqs, signed=False)
            if abs(Lk[0] - centres[k]) <= opt.muraji_cluster_spacing_m:
                L_of[k] = Lk[0]
        P[k] = p
    usable = np.flatnonzero(np.isfinite(P[:, 0]))
    best = np.full(N, np.inf)
    best_k = np.full(N, -1, np.int64)
    if usable.size == 0:
        return path.reshape(H, W), cluster.reshape(H, W), score.reshape(H, W)
    dirs = np.exp(1j * phase_rad_from_path_m(L_of[usable, None], freqs[None, :]))   # (K', F)
    sv2 = Sv * Sv
    eps2 = opt.muraji_coherence_rad ** 2
    cc = contrast[:, None]
    for i, k in enumerate(usable):
        rel = (Zv - P[k][:, None]) * np.conj(dirs[i])[:, None]                         # (F, N)
        tol2 = sv2 + eps2 * (rel.real ** 2 + rel.imag ** 2)
        # across the line: 0 on it; along it: (rho_i - mean rho)*c(f), the same after /c(f)
        along = rel.real / cc
        along_dev = (along - np.mean(along, axis=0)) * cc
        sc = np.sqrt(np.mean((rel.imag ** 2 + along_dev ** 2) / tol2, axis=0))
        upd = sc < best
        best[upd] = sc[upd]
        best_k[upd] = k
    ok = best <= opt.muraji_assign_sigma
    path[idx[ok]] = L_of[best_k[ok]]
    cluster[idx[ok]] = best_k[ok]
    score[idx] = best
    return path.reshape(H, W), cluster.reshape(H, W), score.reshape(H, W)


def demodulation_contrast(cap, freqs):
    """Relative demodulation contrast (F,) of the camera at ``freqs``: the capture's recorded
    amplitude/offset ratio of unscattered light per frequency (``meta['k0_by_fmod_hz']``, a
    sensor calibration the capture tools write) when present, else equal at every frequency."""
    table = (cap.meta or {}).get("k0_by_fmod_hz")
    if not table:
        return np.ones(len(freqs))
    try:
        known = {float(k): float(v) for k, v in table.items()}
        return np.array([known[min(known, key=lambda x: abs(x - f))] for f in freqs])
    except (TypeError, ValueError, AttributeError):
        return np.ones(len(freqs))


@register("muraji2019", "Muraji et al. Optics Express 2019: same-depth clusters from phasor "
                        "differences across frequencies, depth per cluster by line fitting "
                        "(needs a multi-frequency capture)")
def muraji2019(ctx: MethodContext) -> MethodOutput:
    opt = options_from_settings(ctx.settings)
    Z, s, sat, freqs, n_frames = multi_frequency_frames(ctx)
    g = ctx.geometry
    path, cluster, score = muraji_paths(Z, s, sat, freqs, g, ctx.settings, opt, n_frames,
                                        demodulation_contrast(ctx.capture, freqs))
    depth = g.depth_from_path(path).astype(np.float32)
    flags = np.zeros(g.shape, np.uint8)
    flags[sat] |= SATURATED
    flags[np.any(np.abs(Z) < ctx.settings.min_amplitude_dn, axis=0)] |= LOW_AMPLITUDE
    flags[~np.isfinite(path)] |= NO_MODEL
    with np.errstate(invalid="ignore"):
        out_of_range = np.isfinite(depth) & ((depth < g.min_depth_m) | (depth > g.max_depth_m))
    flags[out_of_range] |= PHASE_RANGE
    depth[(flags != 0)] = np.nan
    conf = np.where(np.isfinite(depth),
                    np.clip(1.0 - score / opt.muraji_assign_sigma, 0.0, 1.0), 0.0).astype(np.float32)
    i80 = int(np.argmin(np.abs(freqs - g.fmod_hz)))
    return MethodOutput(depth=depth, confidence=conf, amplitude=np.abs(Z[i80]).astype(np.float32),
                        flags=flags,
                        images={"cluster_id": cluster.astype(np.float32),
                                "path_m": path.astype(np.float32)})
