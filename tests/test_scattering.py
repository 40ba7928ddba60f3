"""Closed forms against quadrature, inversions against a bracketing root finder."""
import numpy as np
import pytest
from scipy import integrate, optimize, special

from politof_node.estimator import model as S


def quad_weight(fn, phi0, upper=np.inf):
    return integrate.quad(fn, phi0, upper, limit=400, epsabs=0, epsrel=1e-12)[0]


@pytest.mark.parametrize("phi0,sigma", [(0.3, 0.2), (1.1, 0.7), (1.3, 3.0), (2.5, 0.05), (1.0, 40.0)])
def test_mean_phase_closed_form_matches_quadrature(phi0, sigma):
    num = quad_weight(lambda p: np.exp(-sigma * p) / p, phi0)
    den = quad_weight(lambda p: np.exp(-sigma * p) / p ** 2, phi0)
    assert phi0 * S.g(sigma * phi0) == pytest.approx(num / den, rel=1e-9)
    assert S.J(sigma, phi0) == pytest.approx(den, rel=1e-9)


@pytest.mark.parametrize("phi0,sigma", [(0.3, 0.2), (1.1, 0.7), (1.3, 3.0), (1.0, 0.05)])
def test_exact_phasor_model_matches_quadrature(phi0, sigma):
    re = quad_weight(lambda p: np.cos(p) * np.exp(-sigma * p) / p ** 2, phi0)
    im = quad_weight(lambda p: np.sin(p) * np.exp(-sigma * p) / p ** 2, phi0)
    want = np.angle(re + 1j * im) - phi0
    assert S.phase_excess_exact(sigma * phi0, phi0) == pytest.approx(want, abs=1e-9)
    Jc = S.J(sigma - 1j, phi0)
    assert Jc.real == pytest.approx(re, rel=1e-8) and Jc.imag == pytest.approx(im, rel=1e-8)


@pytest.mark.parametrize("alpha,sigma,phi0", [(0.4, 0.8, 1.1), (0.2, 3.0, 1.2), (0.7, 0.3, 0.9)])
def test_unpolarized_phase_and_ratio_match_quadrature(alpha, sigma, phi0):
    si = alpha * sigma
    w = lambda p: (np.exp(-si * p) - np.exp(-sigma * p)) / p ** 2  # noqa: E731
    Wt = quad_weight(w, phi0)
    mean_phase = quad_weight(lambda p: p * w(p), phi0) / Wt
    re = quad_weight(lambda p: np.cos(p) * w(p), phi0)
    im = quad_weight(lambda p: np.sin(p) * w(p), phi0)
    psi_m, R_m = S.unpolarized_backscatter(sigma, alpha, np.array([phi0]), "mean")
    psi_e, R_e = S.unpolarized_backscatter(sigma, alpha, np.array([phi0]), "exact")
    assert psi_m[0] == pytest.approx(mean_phase, rel=1e-9)
    assert np.angle(np.exp(1j * (psi_e[0] - np.angle(re + 1j * im)))) == pytest.approx(0, abs=1e-9)
    assert R_e[0] == pytest.approx(Wt / abs(re + 1j * im), rel=1e-8)
    assert R_m[0] == R_e[0] and R_e[0] >= 1


def test_dop_from_fog_start_weight():
    sigma, alpha, phi0 = 1.2, 0.4, 1.1
    si = alpha * sigma
    sp = sigma - si
    w = lambda p: np.exp(-si * p) * (1 - np.exp(-sp * (p - phi0))) / p ** 2  # noqa: E731
    re = quad_weight(lambda p: np.cos(p) * w(p), phi0)
    im = quad_weight(lambda p: np.sin(p) * w(p), phi0)
    psi, R = S.unpolarized_backscatter(sigma, alpha, np.array([phi0]), "exact", "fog_start")
    assert np.angle(np.exp(1j * (psi[0] - np.angle(re + 1j * im)))) == pytest.approx(0, abs=1e-9)
    assert R[0] == pytest.approx(quad_weight(w, phi0) / abs(re + 1j * im), rel=1e-8)


def test_g_monotone_and_limits_without_overflow():
    u = np.exp(np.linspace(np.log(1e-4), np.log(300.0), 5000))
    gu = S.g(u)
    assert np.all(np.diff(gu) < 0)
    assert np.all(gu > 1)
    big = np.array([60.0, 300.0, 800.0, 1e4])     # exp(-u) underflows past ~745
    assert np.all(np.isfinite(S.g(big)))
    # g ~ 1 + 1/u - 2/u^2 + 8/u^3 (from the asymptotic series of E1)
    assert S.g(big) == pytest.approx(1 + 1 / big - 2 / big ** 2 + 8 / big ** 3, rel=1e-5)
    # the direct and asymptotic branches meet smoothly at the switch point
    assert S.exp1_scaled(np.array([49.999]))[0] == pytest.approx(
        np.exp(49.999) * special.exp1(49.999), rel=1e-13)
    assert S.exp1_scaled(np.array([50.001]))[0] == pytest.approx(
        float(np.exp(50.001) * special.exp1(50.001)), rel=1e-12)


def test_invert_g_against_brentq():
    rng = np.random.default_rng(1)
    u_true = np.exp(rng.uniform(np.log(1e-3), np.log(5e3), 400))
    y = S.g(u_true)
    u = S.invert_g(y)
    for yi, ui in zip(y[::20], u[::20]):
        ref = optimize.brentq(lambda x: S.g(np.array([x]))[0] - yi, 1e-6, 1e4, xtol=1e-14, rtol=1e-14)
        assert ui == pytest.approx(ref, rel=2e-6)
    assert np.max(np.abs(u / u_true - 1)) < 2e-6
    assert np.isnan(S.invert_g(np.array([0.9, 1.0]))).all()       # g > 1 always: no solution


def test_invert_exact_against_brentq_with_per_pixel_phi0():
    rng = np.random.default_rng(2)
    phi0 = rng.uniform(0.95, 1.3, 300)
    sigma_true = np.exp(rng.uniform(np.log(0.01), np.log(50), 300))
    D = S.phase_excess_exact(sigma_true * phi0, phi0)
    sigma = S.invert_phase_excess(D, phi0, "exact")
    for i in range(0, 300, 30):
        f = lambda s: S.phase_excess_exact(np.array([s * phi0[i]]), phi0[i])[0] - D[i]  # noqa: E731
        ref = optimize.brentq(f, 1e-6, 1e4, xtol=1e-14, rtol=1e-13)
        assert sigma[i] == pytest.approx(ref, rel=1e-4)
    assert np.max(np.abs(sigma / sigma_true - 1)) < 1e-4
    # beyond the largest excess the exact model has no solution
    dmax = S.phase_excess_exact(np.array([1e-9]), np.array([1.1]))[0]
    assert np.isnan(S.invert_phase_excess(np.array([dmax + 0.01, -0.1]), np.array([1.1, 1.1]))).all()


def test_adam_reference_converges_to_the_same_sigma():
    rng = np.random.default_rng(3)
    phi0 = rng.uniform(1.0, 1.2, 50)
    sigma_true = rng.uniform(0.2, 3.0, 50)
    for model in ("mean", "exact"):
        D = S.forward_phase_excess(sigma_true, phi0, model)
        s, _ = S.adam_fit_sigma(D, phi0, model, iterations=3000, lr=0.05)
        assert np.max(np.abs(s / sigma_true - 1)) < 1e-3


def test_amplitude_root_random_round_trips():
    rng = np.random.default_rng(4)
    n = 20000
    R = 1 + rng.exponential(0.5, n)
    psi = rng.uniform(0, 2 * np.pi, n)
    u = np.exp(1j * psi)
    A = rng.uniform(0, 100, n)
    zT = rng.uniform(1, 200, n) * np.exp(1j * rng.uniform(0, 2 * np.pi, n))
    m = zT + A * u
    c = np.abs(zT) + A * R              # eq. (16) holds by construction
    A_hat, none = S.amplitude_root(m, c, u, R)
    assert not none.any()
    assert np.max(np.abs(A_hat - A)) < 1e-8 * 200
    # contrast above k0 (c < |m|): no solution, A = 0
    A0, none0 = S.amplitude_root(np.array([10 + 0j]), np.array([5.0]), np.array([1 + 0j]), np.array([1.5]))
    assert none0[0] and A0[0] == 0
    # R = 1 (p = 0) stays finite: the root of the linear equation
    A1, _ = S.amplitude_root(np.array([3 + 4j]), np.array([7.0]), np.array([1j]), np.array([1.0]))
    assert np.abs(3 + 4j - A1[0] * 1j) + A1[0] == pytest.approx(7.0)
