"""The decay model of the seed paper in closed form, and its inversion (METHOD.md sections 3-5).

Notation: path phase ``phi`` [rad], fog start ``phi0`` [rad], decay rates ``sigma`` [1/rad of
path phase], ``u = sigma*phi0``.  All closed forms are written in *scaled* quantities so that
nothing underflows for large u:

- ``s(u)  = exp(u) * E1(u)``              (real), ``s_c(w)`` its complex form for Re w > 0
- ``q(u)  = 1 - u*s(u)  = phi0*exp(u)*J(sigma)``            J of METHOD.md section 4
- ``g(u)  = s(u)/q(u)``                   so that ``f(sigma) = phi0*g(sigma*phi0)`` (section 3)
- ``q_c(w) = 1 - w*s_c(w)`` with ``w = (sigma - 1j)*phi0``: ``J(sigma - 1j) =
  exp(-w)/phi0 * q_c(w)``, so the exact phasor model's phase excess over phi0 is
  ``angle(q_c(w))``.

Inversions use dense monotone tables (built once, at import or first use) and direct index
arithmetic, because scipy's exp1 costs ~0.3 us per value: per-pixel evaluation at VGA would
take 100 ms, the table lookup a few.
"""
from __future__ import annotations

import functools

import numpy as np
from scipy import special

#: u range covered by the inversions; outside it a pixel has no solution
U_MIN = 1e-6
U_MAX = 1e4
_ASYMPTOTIC_FROM = 50.0
_N_ASYMPTOTIC = 24


def _asymptotic_terms(w, skip_first: bool = False):
    """Partial sums of sum_n (-1)^n n! / w^n, n = 0..N-1 (n >= 1 with ``skip_first``), for
    |w| >= 50 (error < 1e-20)."""
    term = np.ones_like(w)
    total = np.zeros_like(w) if skip_first else np.ones_like(w)
    for n in range(1, _N_ASYMPTOTIC):
        term = term * (-n / w)
        total = total + term
    return total


def _piecewise(u, direct, asymptotic):
    """``direct(u)`` where |u| < 50, ``asymptotic(u)`` beyond (both elementwise)."""
    u = np.asarray(u)
    out = np.empty(u.shape, dtype=np.result_type(u, np.float64))
    big = np.abs(u) >= _ASYMPTOTIC_FROM
    small = ~big
    if np.any(small):
        out[small] = direct(u[small])
    if np.any(big):
        out[big] = asymptotic(u[big])
    return out


def exp1_scaled(u):
    """``exp(u)*E1(u)`` for real u > 0 (or complex with Re > 0), finite for any large u."""
    return _piecewise(u, lambda x: np.exp(x) * special.exp1(x),
                      lambda x: _asymptotic_terms(x) / x)


def q_scaled(u):
    """``q(u) = 1 - u*exp(u)*E1(u)``, computed without cancellation for large |u|:
    beyond the switch ``1 - sum_{n>=0} (-1)^n n!/u^n = -sum_{n>=1} (-1)^n n!/u^n``."""
    return _piecewise(u, lambda x: 1.0 - x * np.exp(x) * special.exp1(x),
                      lambda x: -_asymptotic_terms(x, skip_first=True))


def g(u):
    """``g(u) = E1(u) / (exp(-u) - u*E1(u))``: f(sigma) = phi0 * g(sigma*phi0).

    Strictly decreasing from +inf (u -> 0) to 1 (u -> inf), g ~ 1 + 1/u for large u.
    """
    return exp1_scaled(u) / q_scaled(u)


def g_prime(u):
    """dg/du = (s^2 - q/u) / q^2."""
    u = np.asarray(u, dtype=np.float64)
    s = exp1_scaled(u)
    q = q_scaled(u)
    return (s * s - q / u) / (q * q)


def J(k, phi0):
    """``J(k) = integral_{phi0}^{inf} exp(-k*phi)/phi**2 dphi`` (Re k > 0), unscaled.

    Underflows for k*phi0 beyond ~700; the estimator uses the scaled forms instead.
    """
    k = np.asarray(k)
    w = k * phi0
    return np.exp(-w) / phi0 - k * special.exp1(w)


def phase_excess_exact(u, phi0):
    """Exact phasor model: angle(J(sigma - 1j)) - phi0 for u = sigma*phi0, in (0, pi)."""
    w = np.asarray(u, dtype=np.float64) - 1j * np.asarray(phi0, dtype=np.float64)
    return np.angle(q_scaled(w))


def phase_excess_mean(u, phi0):
    """The paper's mean-phase model: f(sigma) - phi0 = phi0 * (g(u) - 1)."""
    return np.asarray(phi0) * (g(u) - 1.0)


# -- inversion of the mean-phase model: one universal table --------------------------------

class _MeanTable:
    """log u tabulated on a uniform grid of x = log(g(u) - 1) (monotone decreasing in u)."""

    def __init__(self, n: int = 8192):
        lu = np.linspace(np.log(U_MIN), np.log(U_MAX), 4 * n)
        x = np.log(g(np.exp(lu)) - 1.0)           # decreasing in lu
        self.x0, self.x1 = float(x[-1]), float(x[0])
        self.xg = np.linspace(self.x0, self.x1, n)
        self.lu = np.interp(self.xg, x[::-1], lu[::-1])
        self.dx = self.xg[1] - self.xg[0]

    def __call__(self, y):
        """u with g(u) = y (y > 1); NaN where y lies outside g([U_MIN, U_MAX])."""
        y = np.asarray(y, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            x = np.log(y - 1.0)
        return np.exp(_uniform_lookup(x, self.x0, self.dx, self.lu))


def _uniform_lookup(x, x0, dx, table):
    """Linear interpolation of ``table`` on the uniform grid x0 + i*dx; NaN outside."""
    t = (x - x0) / dx
    n = table.shape[-1]
    ok = (t >= 0) & (t <= n - 1)
    t = np.where(ok, t, 0.0)
    i = np.minimum(t.astype(np.intp), n - 2)
    f = t - i
    out = table[..., i] * (1.0 - f) + table[..., i + 1] * f
    return np.where(ok, out, np.nan)


@functools.lru_cache(maxsize=1)
def _mean_table() -> _MeanTable:
    return _MeanTable()


def invert_g(y):
    """u with g(u) = y for y > 1 (NaN where none in [U_MIN, U_MAX])."""
    return _mean_table()(y)


# -- inversion of the exact phasor model: a table over (phi0, logit of the excess) ---------

class _ExactTable:
    """For each phi0 column: log u on a uniform grid of x = logit(D / Dmax(phi0)).

    D(u, phi0) = phase_excess_exact decreases from Dmax(phi0) (u -> 0) to 0 (u -> inf).
    """

    def __init__(self, phi0_min: float, phi0_max: float, n_phi0: int = 49, n: int = 4096):
        self.p0 = float(phi0_min)
        self.dp = (float(phi0_max) - self.p0) / (n_phi0 - 1) if phi0_max > phi0_min else 1.0
        p0s = self.p0 + self.dp * np.arange(n_phi0)
        lu = np.linspace(np.log(U_MIN), np.log(U_MAX), 4 * n)
        D = phase_excess_exact(np.exp(lu)[None, :], p0s[:, None])     # (n_phi0, 4n)
        dmax = phase_excess_exact(np.full(n_phi0, U_MIN * 1e-3), p0s)
        y = np.clip(D / dmax[:, None], 1e-300, 1 - 1e-16)
        x = np.log(y) - np.log1p(-y)                                    # decreasing in lu
        self.dmax = dmax
        # Dmax on a fine grid of its own: near Dmax (tiny sigma) the logit is steep, and a
        # coarse linear interpolation of Dmax would dominate the error there
        self.n_fine = 64 * (n_phi0 - 1) + 1
        self.dp_fine = self.dp * (n_phi0 - 1) / (self.n_fine - 1)
        pf = self.p0 + self.dp_fine * np.arange(self.n_fine)
        self.dmax_fine = phase_excess_exact(np.full(self.n_fine, U_MIN * 1e-3), pf)
        self.x0 = float(np.max(x[:, -1]))
        self.x1 = float(np.min(x[:, 0]))
        self.xg = np.linspace(self.x0, self.x1, n)
        self.dx = self.xg[1] - self.xg[0]
        self.lu = np.stack([np.interp(self.xg, xr[::-1], lu[::-1]) for xr in x])
        self.n_phi0 = n_phi0

    def covers(self, phi0) -> bool:
        phi0 = np.asarray(phi0)
        hi = self.p0 + self.dp * (self.n_phi0 - 1)
        return bool(np.all((phi0 >= self.p0 - 1e-12) & (phi0 <= hi + 1e-12)))

    def __call__(self, D, phi0):
        """u with phase_excess_exact(u, phi0) = D; NaN where no solution."""
        D = np.asarray(D, dtype=np.float64)
        phi0 = np.asarray(phi0, dtype=np.float64)
        c = np.clip((phi0 - self.p0) / self.dp, 0, self.n_phi0 - 1)
        j = np.minimum(c.astype(np.intp), max(self.n_phi0 - 2, 0))
        fj = c - j
        j1 = np.minimum(j + 1, self.n_phi0 - 1)
        cf = np.clip((phi0 - self.p0) / self.dp_fine, 0, self.n_fine - 1)
        jf = np.minimum(cf.astype(np.intp), self.n_fine - 2)
        ff = cf - jf
        dmax = self.dmax_fine[jf] * (1 - ff) + self.dmax_fine[jf + 1] * ff
        with np.errstate(invalid="ignore", divide="ignore"):
            y = D / dmax
            x = np.log(y) - np.log1p(-y)
        t = (x - self.x0) / self.dx
        n = self.lu.shape[1]
        ok = (t >= 0) & (t <= n - 1) & (y > 0) & (y < 1)
        t = np.where(ok, t, 0.0)
        i = np.minimum(t.astype(np.intp), n - 2)
        f = t - i
        a = self.lu[j, i] * (1 - f) + self.lu[j, i + 1] * f
        b = self.lu[j1, i] * (1 - f) + self.lu[j1, i + 1] * f
        return np.where(ok, np.exp(a * (1 - fj) + b * fj), np.nan)


@functools.lru_cache(maxsize=8)
def _exact_table(phi0_min: float, phi0_max: float) -> _ExactTable:
    return _ExactTable(phi0_min, phi0_max)


def exact_table_for(phi0) -> _ExactTable:
    """The exact-model table covering the given phi0 values (cached by a rounded range)."""
    phi0 = np.asarray(phi0)
    lo = np.floor(float(np.min(phi0)) * 20) / 20
    hi = np.ceil(float(np.max(phi0)) * 20) / 20
    if hi <= lo:
        hi = lo + 0.05
    return _exact_table(lo, hi)


def invert_phase_excess(D, phi0, model: str = "exact"):
    """sigma [1/rad] per pixel from the PDI phase excess ``D = phi_d - phi0`` [rad].

    ``model='mean'``: the paper's f(sigma) = phi0*g(sigma*phi0); ``'exact'``: angle of
    J(sigma - 1j). NaN where the excess has no solution (D <= 0 or beyond the model's range).
    """
    D = np.asarray(D, dtype=np.float64)
    phi0 = np.asarray(phi0, dtype=np.float64)
    if model == "mean":
        u = invert_g(1.0 + D / phi0)
    elif model == "exact":
        u = exact_table_for(phi0)(D, phi0)
    else:
        raise ValueError(f"model: 'exact' or 'mean', got {model!r}")
    return u / phi0


def forward_phase_excess(sigma, phi0, model: str = "exact"):
    """Model phase excess over phi0 [rad] for decay ``sigma`` [1/rad] (no table)."""
    u = np.asarray(sigma, dtype=np.float64) * phi0
    if model == "mean":
        return phase_excess_mean(u, phi0)
    if model == "exact":
        return phase_excess_exact(u, phi0)
    raise ValueError(f"model: 'exact' or 'mean', got {model!r}")


def adam_fit_sigma(D, phi0, model: str = "exact", iterations: int = 3000, lr: float = 0.05,
                   sigma_init: float = 1.0, tol_rad: float = 1e-9):
    """The paper's reference solver (eq. 6): per-pixel Adam on (D - f(sigma))^2.

    Vectorised over pixels; optimises log(sigma) so that sigma stays positive. The gradient
    is analytic (d/du of the model), as an autodiff framework would give. A pixel stops once
    its residual |f(sigma) - D| is below ``tol_rad`` (Adam's normalised step would otherwise
    keep it oscillating around the optimum). Returns (sigma, iterations run).
    """
    D = np.asarray(D, dtype=np.float64)
    phi0 = np.broadcast_to(np.asarray(phi0, dtype=np.float64), D.shape)
    th = np.full(D.shape, np.log(sigma_init))
    m = np.zeros_like(th)
    v = np.zeros_like(th)
    active = np.ones(D.shape, bool)
    b1, b2, eps = 0.9, 0.999, 1e-12
    it = 0
    for it in range(1, iterations + 1):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            it -= 1
            break
        sigma = np.exp(th.flat[idx])
        p0 = phi0.flat[idx]
        u = sigma * p0
        if model == "mean":
            f = p0 * (g(u) - 1.0)
            dfdu = p0 * g_prime(u)
        else:
            w = u - 1j * p0
            qc = q_scaled(w)
            sc = exp1_scaled(w)
            f = np.angle(qc)
            dfdu = np.imag((qc - sc) / qc)       # d angle(q_c)/du, dq_c/dw = q_c - s_c
        res = f - D.flat[idx]
        done = np.abs(res) < tol_rad
        grad = 2.0 * res * dfdu * p0 * sigma                # d/d(log sigma)
        mi = b1 * m.flat[idx] + (1 - b1) * grad
        vi = b2 * v.flat[idx] + (1 - b2) * grad * grad
        step = lr * (mi / (1 - b1 ** it)) / (np.sqrt(vi / (1 - b2 ** it)) + eps)
        step[done] = 0.0
        m.flat[idx] = mi
        v.flat[idx] = vi
        th.flat[idx] = th.flat[idx] - step
        active.flat[idx[done]] = False
    return np.exp(th), it


# -- unpolarized backscatter phase and amplitude ratio (sections 4-5) ----------------------

def J_scaled(k, a, b=None):
    """``exp(k*a) * integral_a^b exp(-k*phi)/phi^2 dphi`` (b = None: to infinity)."""
    out = q_scaled(k * a) / a
    if b is not None:
        out = out - np.exp(-k * (b - a)) * q_scaled(k * b) / b
    return out


def E1_scaled(k, a, b=None):
    """``exp(k*a) * integral_a^b exp(-k*phi)/phi dphi`` = exp(ka)*(E1(ka) - E1(kb))."""
    out = exp1_scaled(k * a)
    if b is not None:
        out = out - np.exp(-k * (b - a)) * exp1_scaled(k * b)
    return out


def unpolarized_backscatter(sigma: float, alpha: float, phi0, model: str = "exact",
                            dop_origin: str = "camera", phi_end=None):
    """Phase ``psi`` [rad] and amplitude ratio ``R >= 1`` of unpolarized backscatter.

    Weight (exp(-sigma_i*phi) - exp(-sigma*phi))/phi^2 on [phi0, inf), sigma_i = alpha*sigma
    (METHOD.md section 4). ``model='exact'``: psi = angle(J(sigma_i - 1j) - J(sigma - 1j));
    ``'mean'``: the paper's weighted mean phase (eq. 9 with E1). R = (J(sigma_i) - J(sigma))
    / |Z| in both.

    ``dop_origin='fog_start'`` lets the degree of polarization decay from phi0 instead of from
    0: weight exp(-sigma_i*phi) - exp(sigma_p*phi0)*exp(-sigma*phi), which vanishes at phi0
    (single scattering at the medium's entry keeps the source polarization). ``phi_end``
    (same shape as phi0, or None) ends the integrals where the medium ends (a chamber's back
    wall, or a surface). Every J is written with the common factor exp(-sigma_i*phi0) taken
    out, so nothing underflows. Returns float64 arrays shaped like phi0.
    """
    phi0 = np.asarray(phi0, dtype=np.float64)
    b = None if phi_end is None else np.asarray(phi_end, dtype=np.float64)
    si = alpha * sigma
    if dop_origin == "fog_start":
        e = np.ones_like(phi0)                   # exp(sigma_p*phi0) * exp(-(sigma - si)*phi0)
    elif dop_origin == "camera":
        e = np.exp(-(sigma - si) * phi0)
    else:
        raise ValueError(f"dop_origin: 'camera' or 'fog_start', got {dop_origin!r}")
    Jr = J_scaled(si, phi0, b) - e * J_scaled(sigma, phi0, b)
    # the complex J carry exp(-(k - 1j)*phi0): the extra exp(1j*phi0) is added back to psi
    Zc = J_scaled(si - 1j, phi0, b) - e * J_scaled(sigma - 1j, phi0, b)
    R = Jr / np.abs(Zc)
    if model == "exact":
        psi = phi0 + np.angle(Zc)
    elif model == "mean":
        psi = (E1_scaled(si, phi0, b) - e * E1_scaled(sigma, phi0, b)) / Jr
    else:
        raise ValueError(f"model: 'exact' or 'mean', got {model!r}")
    return psi, R


def amplitude_root(m, c, u, R):
    """Closed-form amplitude A of unpolarized backscatter (METHOD.md section 5).

    Solves ``c = |m - A*u| + A*R`` for A in [0, c/R]: ``m`` cross phasor (complex), ``c =
    k0*s_x``, ``u = exp(1j*psi)``, ``R >= 1``. Returns (A, no_solution) where no_solution marks
    r = c^2 - |m|^2 < 0 (contrast above k0), for which A = 0.
    """
    p = R * R - 1.0
    mu = m * np.conj(u)
    q = mu.real - c * R
    r = c * c - (m.real * m.real + m.imag * m.imag)
    disc = np.maximum(q * q - p * r, 0.0)
    den = -q + np.sqrt(disc)
    no_solution = r < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        A = np.where(no_solution | (den <= 0), 0.0, r / den)
    return A, no_solution
