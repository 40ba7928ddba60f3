"""The descatterer's fused per-pixel loops (numba, compiled on first use; :mod:`politof_node.kernels`
holds the switch :data:`~politof_node.kernels.ENABLED` and the options).

A VGA frame through :meth:`~.descatter.Descatterer.descatter` is about thirty numpy passes
over 1.2 MB arrays; each of these kernels does a run of them in one pass, pixel by pixel, with
the same float32 operations in the same order as the numpy reference in :mod:`.descatter`
(and :func:`politof_node.geometry.depth_from_path_m`), so that the results are the same bits
(``tests/test_kernels.py``).
"""
from __future__ import annotations

import numpy as np

from ..kernels import ENABLED, JIT_OPTIONS as _JIT, njit

if ENABLED:
    from numba.core import types as _types
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def fma32(typingctx, a, b, c):
        """``a * b + c`` rounded once (llvm.fma), as cv2's kernels compute with FMA."""
        sig = _types.float32(_types.float32, _types.float32, _types.float32)

        def codegen(context, builder, signature, args):
            return builder.fma(*args)
        return sig, codegen
else:
    def fma32(a, b, c):
        return np.float32(np.float64(a) * np.float64(b) + np.float64(c))

__all__ = ["ENABLED", "amplitude_root", "confidence", "depth_and_flags", "ending_backscatter",
           "ending_distance", "ending_lookup", "fma32", "remap_linear", "root_weights",
           "signed_root", "subtract_backscatter", "unwrap_descattered", "unwrap_ml",
           "unwrap_to_path", "weigh_amplitude"]


@njit(**_JIT)
def amplitude_root(mr, mi, s, ur, ui, R, p, k0, m2, A, nob, ok):
    """|m|^2 into ``m2``; eq. (16)'s root ``A = r / (sqrt(q^2 - p r) - q)`` with
    ``q = Re(m conj(u)) - c R``, ``r = c^2 - |m|^2``, ``c = k0 s``, where it exists
    (``ok``), else 0; ``nob``: r < 0 (contrast above k0)."""
    H, W = mr.shape
    zero = np.float32(0.0)
    for i in range(H):
        for j in range(W):
            a, b = mr[i, j], mi[i, j]
            mm = a * a + b * b
            m2[i, j] = mm
            c = s[i, j] * k0
            q = a * ur[i, j] + b * ui[i, j]
            q = q - c * R[i, j]
            r = c * c - mm
            disc = q * q - p[i, j] * r
            if disc < zero:                      # np.maximum(disc, 0): NaN stays NaN
                disc = zero
            den = np.sqrt(disc) - q
            neg = r < zero
            nob[i, j] = neg
            good = (den > zero) > neg             # den > 0 and not neg
            ok[i, j] = good
            A[i, j] = r / den if good else zero


@njit(**_JIT)
def weigh_amplitude(A, ok, saturated, aw):
    """What ``Descatterer._smooth_amplitude`` averages, interleaved: ``aw[..., 1]`` the
    weight w = 1 where ``ok`` and not ``saturated``, else 0; ``aw[..., 0]`` = A w."""
    H, W = A.shape
    one = np.float32(1.0)
    zero = np.float32(0.0)
    for i in range(H):
        for j in range(W):
            w = one if ok[i, j] > saturated[i, j] else zero     # ok and not saturated
            aw[i, j, 0] = A[i, j] * w
            aw[i, j, 1] = w


@njit(**_JIT)
def subtract_backscatter(mr, mi, A, ur, ui, zr, zi):
    """The target phasor ``z = m - A u``."""
    H, W = mr.shape
    for i in range(H):
        for j in range(W):
            a = A[i, j]
            zr[i, j] = mr[i, j] - a * ur[i, j]
            zi[i, j] = mi[i, j] - a * ui[i, j]


@njit(**_JIT)
def unwrap_to_path(phase, phi_min_mod, phi_min, two_pi, mpr, L):
    """``phase`` [0, 2 pi) -> [phi_min, phi_min + 2 pi) in place; path ``L = phase * mpr``."""
    H, W = phase.shape
    zero = np.float32(0.0)
    for i in range(H):
        for j in range(W):
            ph = phase[i, j] - phi_min_mod[i, j]
            ph = ph + (two_pi if ph < zero else zero)
            ph = ph + phi_min[i, j]
            phase[i, j] = ph
            L[i, j] = ph * mpr


@njit(**_JIT)
def depth_and_flags(L, vb, b2, half_vz, min_d, max_d, saturated, m2, min_amp2, invalid_mask,
                    flags, depth, invalid):
    """Depth ``vz (L^2 - |b|^2) / (2 (L - v.b))`` and the flags: ``flags`` holds the bits set
    so far and gains PHASE_RANGE (16), SATURATED (1), LOW_AMPLITUDE (2); depth is NaN where
    ``flags & invalid_mask``."""
    H, W = L.shape
    nan = np.float32(np.nan)
    zero = np.uint8(0)
    for i in range(H):
        for j in range(W):
            x = L[i, j]
            den = x - vb[i, j]
            d = x * x
            d = d - b2
            d = d * half_vz[i, j]
            d = d / den
            f = flags[i, j]
            if not (d >= min_d and d <= max_d):
                f |= np.uint8(16)
            if saturated[i, j]:
                f |= np.uint8(1)
            if m2[i, j] < min_amp2:
                f |= np.uint8(2)
            flags[i, j] = f
            bad = (f & invalid_mask) != zero
            invalid[i, j] = bad
            depth[i, j] = nan if bad else d


@njit(**_JIT)
def confidence(amp, s, gain_k, read2_k, invalid, conf):
    """``a^2 / (a^2 + k (gain s+ + read^2))``, 0 where invalid."""
    H, W = amp.shape
    zero = np.float32(0.0)
    for i in range(H):
        for j in range(W):
            a2 = amp[i, j] * amp[i, j]
            v = s[i, j]
            if v < zero:                         # np.maximum(s, 0): NaN stays NaN
                v = zero
            v = v * gain_k
            v = v + read2_k
            v = v + a2
            conf[i, j] = zero if invalid[i, j] else a2 / v


@njit(**_JIT)
def signed_root(mr, mi, c, r, ur, ui, R, p, have_p, A, ok, disc_out, re_mu_out):
    """The robust estimator's signed root of eq. (16) (``RobustDescatterer._root``):
    ``A = r / max(den, 1e-6) * ok`` with ``ok = den > 1e-6``, ``den = sqrt(disc) - q``; also
    ``disc`` and ``Re(m conj u)``. ``p = R^2 - 1`` is computed when ``have_p`` is False."""
    H, W = mr.shape
    zero = np.float32(0.0)
    one = np.float32(1.0)
    tiny = np.float32(1e-6)
    for i in range(H):
        for j in range(W):
            rm = mr[i, j] * ur[i, j] + mi[i, j] * ui[i, j]
            re_mu_out[i, j] = rm
            Rij = R[i, j]
            q = rm - c[i, j] * Rij
            pij = p[i, j] if have_p else Rij * Rij - one
            rij = r[i, j]
            d = q * q - pij * rij
            if d < zero:
                d = zero
            disc_out[i, j] = d
            den = np.sqrt(d) - q
            good = den > tiny
            ok[i, j] = good
            if den < tiny:                           # np.maximum(den, 1e-6): NaN stays
                den = tiny
            A[i, j] = (rij / den) * (one if good else zero)


@njit(**_JIT)
def root_weights(A, ok, disc, c, R, s, saturated, c0, c1, w):
    """Inverse variance of the root (``RobustDescatterer._weights``):
    ``disc / max((c - A R)^2 (c1 s+ + c0), 1e-12)``, zero where there is no root or a tap
    saturated; ``ok`` loses the saturated pixels (in place)."""
    H, W = A.shape
    zero = np.float32(0.0)
    one = np.float32(1.0)
    floor = np.float32(1e-12)
    for i in range(H):
        for j in range(W):
            zt = c[i, j] - A[i, j] * R[i, j]
            zt = zt * zt
            nv = s[i, j]
            if nv < zero:
                nv = zero
            nv = nv * c1
            nv = nv + c0
            nv = nv * zt
            if nv < floor:
                nv = floor
            good = ok[i, j] and not saturated[i, j]
            ok[i, j] = good
            w[i, j] = (disc[i, j] / nv) * (one if good else zero)


@njit(**_JIT)
def ending_backscatter(tab, cos0, sin0, far, ur0, ui0, R0, p0, ur, ui, R, p):
    """The backscatter of integrals ending at a surface from the table's look-up ``tab``
    (H, W, 3: cos and sin of psi - phi0, R; ``_EndingDescatterer.backscatter``): ``u`` turned
    by phi0, ``p = R^2 - 1``; where ``far`` the state's ``ur0, ui0, R0, p0``."""
    H, W = far.shape
    one = np.float32(1.0)
    for i in range(H):
        for j in range(W):
            if far[i, j]:
                ur[i, j] = ur0[i, j]
                ui[i, j] = ui0[i, j]
                R[i, j] = R0[i, j]
                p[i, j] = p0[i, j]
            else:
                cr, sr, r = tab[i, j, 0], tab[i, j, 1], tab[i, j, 2]
                c0, s0 = cos0[i, j], sin0[i, j]
                ur[i, j] = cr * c0 - sr * s0
                ui[i, j] = cr * s0 + sr * c0
                R[i, j] = r
                p[i, j] = r * r - one


@njit(**_JIT)
def remap_linear(img, x, y, out):
    """cv2.remap(img, x, y, INTER_LINEAR, BORDER_REPLICATE) of an (n0, ne, C) float32 table
    at coordinates inside it (0 <= x <= ne-1, 0 <= y <= n0-1) in OpenCV 5's arithmetic:
    ``a = fma(p01 - p00, fx, p00)``, ``b = fma(p11 - p10, fx, p10)``, ``fma(b - a, fy, a)``
    (``tests/test_range_speed.py`` holds it to cv2's bits; :func:`ending_lookup` uses it only
    where it gives them)."""
    H, W = x.shape
    n0, ne, C = img.shape
    for i in range(H):
        for j in range(W):
            _lerp(img, x[i, j], y[i, j], n0, ne, C, out[i, j])


@njit(**_JIT, inline="always")
def _lerp(img, xv, yv, n0, ne, C, dst):
    x0 = int(np.floor(xv))
    y0 = int(np.floor(yv))
    fx = xv - np.float32(x0)
    fy = yv - np.float32(y0)
    x1 = min(x0 + 1, ne - 1)
    y1 = min(y0 + 1, n0 - 1)
    for c in range(C):
        p00, p01 = img[y0, x0, c], img[y0, x1, c]
        p10, p11 = img[y1, x0, c], img[y1, x1, c]
        a = fma32(p01 - p00, fx, p00)
        b = fma32(p11 - p10, fx, p10)
        dst[c] = fma32(b - a, fy, a)


@njit(**_JIT)
def ending_distance(phi_end, p0min, floor, far, x):
    """``far`` = phi_end is NaN, ``x = max(phi_end - p0min, floor)`` (NaN where far): what
    ``_EndingDescatterer.backscatter`` takes the logarithm of."""
    H, W = phi_end.shape
    for i in range(H):
        for j in range(W):
            pe = phi_end[i, j]
            far[i, j] = np.isnan(pe)
            v = pe - p0min
            if v < floor:                            # np.maximum: NaN stays NaN
                v = floor
            x[i, j] = v


@njit(**_JIT)
def ending_lookup(lx, far, y, img, lpe0, inv_dl, cos0, sin0, ur0, ui0, R0, p0, ur, ui, R, p,
                  want_cs, cr, sr):
    """``_EndingDescatterer.backscatter`` after its logarithm, in one pass: the table
    column ``clip((lx - lpe0) * inv_dl, 0, ne - 1)`` (``lx`` the log of the end's distance
    from the fog start), the (n0, ne, 3) table read as :func:`remap_linear` reads it, then
    :func:`ending_backscatter`; where ``far`` the state's values. ``want_cs``: the looked-up
    cos, sin of psi - phi0 into ``cr``, ``sr`` (1, 0 where far)."""
    H, W = far.shape
    n0, ne, _ = img.shape
    top = np.float32(ne - 1)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    for i in range(H):
        for j in range(W):
            if far[i, j]:
                ur[i, j] = ur0[i, j]
                ui[i, j] = ui0[i, j]
                R[i, j] = R0[i, j]
                p[i, j] = p0[i, j]
                if want_cs:
                    cr[i, j] = one
                    sr[i, j] = zero
                continue
            xv = lx[i, j] - lpe0
            xv = xv * inv_dl
            if xv < zero:                            # np.clip(x, 0, ne - 1)
                xv = zero
            if xv > top:
                xv = top
            yv = y[i, j]
            x0 = int(np.floor(xv))
            y0 = int(np.floor(yv))
            fx = xv - np.float32(x0)
            fy = yv - np.float32(y0)
            x1 = min(x0 + 1, ne - 1)
            y1 = min(y0 + 1, n0 - 1)
            a = fma32(img[y0, x1, 0] - img[y0, x0, 0], fx, img[y0, x0, 0])
            b = fma32(img[y1, x1, 0] - img[y1, x0, 0], fx, img[y1, x0, 0])
            c = fma32(b - a, fy, a)
            a = fma32(img[y0, x1, 1] - img[y0, x0, 1], fx, img[y0, x0, 1])
            b = fma32(img[y1, x1, 1] - img[y1, x0, 1], fx, img[y1, x0, 1])
            s_ = fma32(b - a, fy, a)
            a = fma32(img[y0, x1, 2] - img[y0, x0, 2], fx, img[y0, x0, 2])
            b = fma32(img[y1, x1, 2] - img[y1, x0, 2], fx, img[y1, x0, 2])
            r = fma32(b - a, fy, a)
            a, b = cos0[i, j], sin0[i, j]
            ur[i, j] = c * a - s_ * b
            ui[i, j] = c * b + s_ * a
            R[i, j] = r
            p[i, j] = r * r - one
            if want_cs:
                cr[i, j] = c
                sr[i, j] = s_


@njit(**_JIT)
def _prepare_row(k, frac, w, inv_wsum, usable, ph_row, sd_row, sd_scale):
    """Frequency ``k``'s part of a row: its phase as cycles in [0, 1) into ``frac[k]``, its
    weight ``(1 / (sd * lambda / 2 pi))^2`` into ``w[k]`` (1 where not usable), added to
    ``inv_wsum`` (which the caller inverts), ``usable`` and'ed with its finiteness."""
    inv_two_pi = np.float32(1.0 / (2 * np.pi))
    one = np.float32(1.0)
    zero = np.float32(0.0)
    big = np.float32(np.inf)
    W = ph_row.shape[0]
    for j in range(W):
        c = ph_row[j] * inv_two_pi
        fr = c - np.floor(c)                             # cycles in [0, 1)
        frac[k, j] = zero if fr >= one else fr
        x = one / (sd_row[j] * sd_scale)
        wk = x * x
        good = (wk > zero) & (wk < big)
        usable[j] = usable[j] & good
        w[k, j] = wk if good else one
        inv_wsum[j] += w[k, j]


@njit(**_JIT)
def _search_row(frac, w, inv_wsum, lam, inv_lam, ref, n_lo, n_hi, lo, hi, best, second,
                best_L, best_n, Lk, acc, c2):
    """Every wrap hypothesis of the highest frequency for one row: best and runner-up chi2,
    the best path and wrap count. ``inv_wsum`` holds 1 / sum of the weights. Three
    frequencies with the highest first (the multi-frequency descatterer's order) take a
    loop with the frequencies unrolled, which vectorizes; any other set the general one;
    both do the same float32 operations in the same order."""
    F, W = frac.shape
    half = np.float32(0.5)
    zero = np.float32(0.0)
    big = np.float32(np.inf)
    for j in range(W):
        best[j] = big
        second[j] = big
        best_L[j] = np.float32(np.nan)
        best_n[j] = -1
    if F == 3 and ref == 0:
        lam0, lam1, lam2 = lam[0], lam[1], lam[2]
        il1, il2 = inv_lam[1], inv_lam[2]
        f0, f1, f2 = frac[0], frac[1], frac[2]
        w0, w1, w2 = w[0], w[1], w[2]
        for n in range(n_lo, n_hi + 1):
            fn = np.float32(n)
            for j in range(W):
                L0 = (f0[j] + fn) * lam0
                n1 = np.floor(L0 * il1 - f1[j] + half)
                L1 = (f1[j] + n1) * lam1
                n2 = np.floor(L0 * il2 - f2[j] + half)
                L2 = (f2[j] + n2) * lam2
                a = zero + w0[j] * L0
                a = a + w1[j] * L1
                a = a + w2[j] * L2
                L_hat = a * inv_wsum[j]
                d = L0 - L_hat
                v = zero + w0[j] * (d * d)
                d = L1 - L_hat
                v = v + w1[j] * (d * d)
                d = L2 - L_hat
                v = v + w2[j] * (d * d)
                v = v if ((L_hat >= lo) & (L_hat <= hi)) else big
                b = best[j]
                better = v < b
                second[j] = b if better else min(second[j], v)
                best_L[j] = L_hat if better else best_L[j]
                best_n[j] = n if better else best_n[j]
                best[j] = v if better else b
        return
    for n in range(n_lo, n_hi + 1):
        fn = np.float32(n)
        for j in range(W):
            Lk[ref, j] = (frac[ref, j] + fn) * lam[ref]
            acc[j] = zero
        for k in range(F):
            if k != ref:
                for j in range(W):
                    nk = np.floor(Lk[ref, j] * inv_lam[k] - frac[k, j] + half)
                    Lk[k, j] = (frac[k, j] + nk) * lam[k]
        for k in range(F):
            for j in range(W):
                acc[j] += w[k, j] * Lk[k, j]
        for j in range(W):
            acc[j] *= inv_wsum[j]                        # L_hat
            c2[j] = zero
        for k in range(F):
            for j in range(W):
                d = Lk[k, j] - acc[j]
                c2[j] += w[k, j] * (d * d)
        for j in range(W):
            L_hat = acc[j]
            v = c2[j] if (L_hat >= lo and L_hat <= hi) else big
            better = v < best[j]
            second[j] = best[j] if better else min(second[j], v)
            best_L[j] = L_hat if better else best_L[j]
            best_n[j] = n if better else best_n[j]
            best[j] = v if better else best[j]


@njit(**_JIT)
def _finish_row(i, usable, best, second, best_L, best_n, L_lo, L_hi, min_margin, max_chi2,
                want_conf, path, chi2, margin, conf, ambiguous, wraps):
    """Row ``i``'s outputs from its search: the tests, path, chi2, margin, confidence (only
    with ``want_conf``: the exponential is most of this loop), ambiguity, wrap count."""
    half = np.float32(0.5)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    big = np.float32(np.inf)
    W = best.shape[0]
    for j in range(W):
        b = best[j]
        m = second[j] - b
        u = usable[j]
        ok = (u & (b <= max_chi2) & (m >= min_margin) & (best_L[j] >= L_lo)
              & (best_L[j] <= L_hi))
        path[i, j] = best_L[j] if ok else np.float32(np.nan)
        chi2[i, j] = b if u else big
        margin[i, j] = m if u else zero
        ambiguous[i, j] = u & (not ok)
        wraps[i, j] = best_n[j] if ok else -1
    if want_conf:
        for j in range(W):
            m = margin[i, j]
            conf[i, j] = one / (one + np.exp(-half * m)) if np.isfinite(path[i, j]) else zero


@njit(**_JIT)
def unwrap_ml(phase, sd, lam, ref, n_lo, n_hi, L_lo, L_hi, tol, min_margin, max_chi2,
              path, chi2, margin, conf, ambiguous, wraps):
    """:func:`politof_node.estimator.unwrap._unwrap_numpy` row by row: the maximum
    likelihood wrap hypothesis over the frequency set, its path, chi2, margin to the
    runner-up, confidence and the ambiguity test, in the reference's float32 operations. The
    loops over a row's pixels are innermost and branch-free, so that they vectorize."""
    F, H, W = phase.shape
    inv_two_pi = np.float32(1.0 / (2 * np.pi))
    one = np.float32(1.0)
    zero = np.float32(0.0)
    inv_lam = np.empty(F, np.float32)
    sd_scale = np.empty(F, np.float32)
    for k in range(F):
        inv_lam[k] = one / lam[k]
        sd_scale[k] = lam[k] * inv_two_pi
    frac = np.empty((F, W), np.float32)
    w = np.empty((F, W), np.float32)
    inv_wsum = np.empty(W, np.float32)
    usable = np.empty(W, np.bool_)
    best = np.empty(W, np.float32)
    second = np.empty(W, np.float32)
    best_L = np.empty(W, np.float32)
    best_n = np.empty(W, np.int32)
    acc = np.empty(W, np.float32)
    c2 = np.empty(W, np.float32)
    Lk = np.empty((F, W), np.float32)
    lo = L_lo - tol
    hi = L_hi + tol
    for i in range(H):
        for j in range(W):
            usable[j] = True
            inv_wsum[j] = zero
        for k in range(F):
            _prepare_row(k, frac, w, inv_wsum, usable, phase[k, i], sd[k, i], sd_scale[k])
        for j in range(W):
            inv_wsum[j] = one / inv_wsum[j]
        _search_row(frac, w, inv_wsum, lam, inv_lam, ref, n_lo, n_hi, lo, hi, best, second,
                    best_L, best_n, Lk, acc, c2)
        _finish_row(i, usable, best, second, best_L, best_n, L_lo, L_hi, min_margin, max_chi2,
                    True, path, chi2, margin, conf, ambiguous, wraps)


@njit(**_JIT)
def unwrap_descattered(phase, amp, s, A, flags, invalid_mask, gain, read2, eta, lam, ref,
                       n_lo, n_hi, L_lo, L_hi, tol, min_margin, max_chi2, want_conf,
                       path, chi2, margin, conf, ambiguous, wraps):
    """:func:`unwrap_ml` on descattered frames, with each phase's standard deviation
    computed on the way (:func:`politof_node.estimator.unwrap.descattered_phase_sd`, the
    reference, in its float32 operations): ``phase``, ``amp`` |z_T|, ``s`` the cross
    frame's offset, ``A`` the removed backscatter amplitude, ``flags`` are tuples of one
    (H, W) array per frequency; ``sd = sqrt(0.5 (gain s+ + read2) + (eta A)^2) / amp``,
    inf where ``flags & invalid_mask``. ``want_conf`` False leaves ``conf`` unwritten."""
    F = len(phase)
    H, W = phase[0].shape
    inv_two_pi = np.float32(1.0 / (2 * np.pi))
    half = np.float32(0.5)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    big = np.float32(np.inf)
    none = np.uint8(0)
    inv_lam = np.empty(F, np.float32)
    sd_scale = np.empty(F, np.float32)
    for k in range(F):
        inv_lam[k] = one / lam[k]
        sd_scale[k] = lam[k] * inv_two_pi
    sd_row = np.empty(W, np.float32)
    frac = np.empty((F, W), np.float32)
    w = np.empty((F, W), np.float32)
    inv_wsum = np.empty(W, np.float32)
    usable = np.empty(W, np.bool_)
    best = np.empty(W, np.float32)
    second = np.empty(W, np.float32)
    best_L = np.empty(W, np.float32)
    best_n = np.empty(W, np.int32)
    acc = np.empty(W, np.float32)
    c2 = np.empty(W, np.float32)
    Lk = np.empty((F, W), np.float32)
    lo = L_lo - tol
    hi = L_hi + tol
    for i in range(H):
        for j in range(W):
            usable[j] = True
            inv_wsum[j] = zero
        for k in range(F):
            sk, Ak, ak, fk = s[k], A[k], amp[k], flags[k]
            for j in range(W):
                v = sk[i, j]
                if v < zero:                     # np.maximum(s, 0): NaN stays NaN
                    v = zero
                v = gain * v
                v = v + read2
                v = half * v                     # the phasor component's variance
                x = eta * Ak[i, j]
                v = v + x * x
                d = np.sqrt(v) / ak[i, j]
                sd_row[j] = big if (fk[i, j] & invalid_mask) != none else d
            _prepare_row(k, frac, w, inv_wsum, usable, phase[k][i], sd_row, sd_scale[k])
        for j in range(W):
            inv_wsum[j] = one / inv_wsum[j]
        _search_row(frac, w, inv_wsum, lam, inv_lam, ref, n_lo, n_hi, lo, hi, best, second,
                    best_L, best_n, Lk, acc, c2)
        _finish_row(i, usable, best, second, best_L, best_n, L_lo, L_hi, min_margin, max_chi2,
                    want_conf, path, chi2, margin, conf, ambiguous, wraps)
