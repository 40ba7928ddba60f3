"""Noise-aware unwrapping over a frequency set (politof_node.estimator.unwrap): right at every
range within the unambiguous range, ambiguous pixels invalid (never a wrong wrap), the fused
kernel the numpy reference's decisions."""
import numpy as np
import pytest

from politof_node.estimator import kernels
from politof_node.estimator.unwrap import (MAX_CHI2, MIN_MARGIN, gcd_hz, phase_sd_rad,
                                           unambiguous_path_m, unwrap)
from politof_node.frequencies import unambiguous_range_of_set_m
from politof_node.units import C_M_PER_S

SET = [80e6, 60e6, 50e6]


def phases(path_m, freqs, sd_rad, rng):
    """(F, H, W) phases in [0, 2 pi) of paths ``path_m`` (H, W) with Gaussian noise."""
    out = []
    for f in freqs:
        ph = 2 * np.pi * f * path_m / C_M_PER_S + rng.normal(0, sd_rad, path_m.shape)
        out.append(np.mod(ph, 2 * np.pi))
    return np.stack(out).astype(np.float32)


def test_the_default_set_repeats_after_15_m():
    assert unambiguous_path_m(SET) == pytest.approx(29.979, abs=1e-3)
    assert unambiguous_range_of_set_m(SET) == pytest.approx(14.99, abs=1e-2)
    assert unambiguous_path_m([80e6, 60e6]) == pytest.approx(2 * 7.49, abs=2e-2)
    # a capture may hold five frequencies (40-80 MHz in 10 MHz steps): the same 15 m
    assert unambiguous_path_m([40e6, 50e6, 60e6, 70e6, 80e6]) == unambiguous_path_m(SET)
    assert gcd_hz([80e6, 60.5e6]) == 0.5e6
    with pytest.raises(ValueError, match="whole kHz"):
        gcd_hz([80e6, 60.0001e6])


@pytest.mark.parametrize("fused", [True, False])
def test_low_noise_unwraps_every_range_in_the_window(fused):
    rng = np.random.default_rng(1)
    L_max = unambiguous_path_m(SET) - 0.2
    path = rng.uniform(0.1, L_max, (200, 150))
    sd = 0.02
    ph = phases(path, SET, sd, rng)
    res = unwrap(ph, np.full(ph.shape, sd, np.float32), SET, L_max + 0.1, fused=fused)
    got = np.isfinite(res.path)
    # the residual test rejects the chi2 tail beyond its 99.9 % point, nothing more
    assert res.ambiguous.mean() < 0.002
    assert np.array_equal(got, ~res.ambiguous)
    assert np.abs(res.path[got] - path[got]).max() < 0.05    # no wrong wrap: within 5 cm
    assert np.all(res.confidence[got] > 0.999)


@pytest.mark.parametrize("fused", [True, False])
def test_high_noise_gives_ambiguous_pixels_not_wrong_wraps(fused):
    """At a phase noise where plain rounding would wrap many pixels wrongly, the test marks
    them ambiguous: among the pixels that get a path, wrong wraps stay below 0.5 %."""
    rng = np.random.default_rng(2)
    L_max = unambiguous_path_m(SET) - 0.2
    path = rng.uniform(0.1, L_max, (300, 200))
    sd = 0.3
    ph = phases(path, SET, sd, rng)
    res = unwrap(ph, np.full(ph.shape, sd, np.float32), SET, L_max + 0.1, fused=fused)
    got = np.isfinite(res.path)
    wrong = got & (np.abs(res.path - path) > 0.5)
    assert 0.5 < got.mean() < 0.95                      # the test has something to decide
    assert res.ambiguous.mean() == pytest.approx(1 - got.mean())
    assert wrong.sum() / got.sum() < 0.001
    # without the tests (every best hypothesis taken) the same phases wrap wrongly 10x as often
    loose = unwrap(ph, np.full(ph.shape, sd, np.float32), SET, L_max + 0.1, min_margin=0.0,
                   max_chi2=np.inf, fused=fused)
    assert (np.abs(loose.path - path) > 0.5).mean() > 10 * wrong.sum() / got.sum()


def test_random_phases_are_ambiguous():
    """Phases that no surface made (noise, backscatter left over) fit no hypothesis."""
    rng = np.random.default_rng(3)
    ph = rng.uniform(0, 2 * np.pi, (3, 200, 200)).astype(np.float32)
    res = unwrap(ph, np.full(ph.shape, 0.02, np.float32), SET, unambiguous_path_m(SET))
    assert res.ambiguous.mean() > 0.99
    assert np.all(np.isnan(res.path[res.ambiguous]))
    assert np.all(res.confidence[res.ambiguous] == 0)


def test_one_biased_frequency_is_ambiguous_not_a_wrong_depth():
    """Backscatter left in one frequency's phase (0.6 rad here) leaves no hypothesis that
    explains all three: the pixel is invalid."""
    rng = np.random.default_rng(4)
    path = rng.uniform(4, 16, (100, 100))
    ph = phases(path, SET, 0.01, rng)
    ph[1] = np.mod(ph[1] + 0.6, 2 * np.pi)
    res = unwrap(ph, np.full(ph.shape, 0.01, np.float32), SET, unambiguous_path_m(SET))
    assert res.ambiguous.mean() > 0.99


def test_no_data_is_not_ambiguous():
    ph = np.zeros((3, 4, 4), np.float32)
    sd = np.full(ph.shape, 0.01, np.float32)
    sd[1, 0, 0] = np.inf
    sd[2, 1, 1] = np.nan
    res = unwrap(ph, sd, SET, 20.0)
    assert np.isnan(res.path[0, 0]) and np.isnan(res.path[1, 1])
    assert not res.ambiguous[0, 0] and not res.ambiguous[1, 1]
    assert res.path[2, 2] == pytest.approx(0.0, abs=1e-3)


def test_the_window_must_fit_in_the_unambiguous_path():
    ph = np.zeros((2, 2, 2), np.float32)
    with pytest.raises(ValueError, match="unambiguous path"):
        unwrap(ph, ph + 0.01, [80e6, 60e6], 20.0)
    with pytest.raises(ValueError, match=">= 2 frequencies"):
        unwrap(ph[:1], ph[:1] + 0.01, [80e6], 2.0)


@pytest.mark.skipif(not kernels.ENABLED, reason="numba not installed (POLITOF_NUMBA=0)")
def test_the_kernel_decides_as_the_reference():
    rng = np.random.default_rng(5)
    path = rng.uniform(0.1, 29, (120, 160))
    sd = rng.uniform(0.01, 0.4, (3, 120, 160)).astype(np.float32)
    ph = phases(path, SET, 0.0, rng) + (rng.normal(size=sd.shape) * sd).astype(np.float32)
    a = unwrap(ph, sd, SET, 29.5, fused=True)
    b = unwrap(ph, sd, SET, 29.5, fused=False)
    assert np.array_equal(a.ambiguous, b.ambiguous)
    assert np.array_equal(a.wraps, b.wraps)
    np.testing.assert_allclose(a.path, b.path, rtol=0, atol=1e-5, equal_nan=True)
    np.testing.assert_allclose(a.confidence, b.confidence, rtol=0, atol=1e-5)


def test_phase_sd_is_component_sd_over_amplitude():
    sd = phase_sd_rad(np.array([10.0, 0.0], np.float32), np.array([4.0, 4.0], np.float32))
    assert sd[0] == pytest.approx(0.2)
    assert np.isinf(sd[1])


def test_thresholds_are_the_documented_ones():
    assert MIN_MARGIN == pytest.approx(13.8155, abs=1e-3)
    assert MAX_CHI2 == 13.8
