"""Instant dehazing where the estimated transmission nears zero: bounded and marked."""
import numpy as np
import pytest

from politof_node.config import load_calibration, load_settings
from politof_node.dehaze import T_MIN, dehaze
from politof_node.methods import make_context
from politof_node.sim import simulate


def _offsets(fog):
    cap = simulate(scene=0, fog=fog, width=320, height=240, seed=0)
    pair = make_context(cap, load_calibration(), load_settings()).pair
    return pair.parallel.s, pair.cross.s


@pytest.fixture(scope="module")
def thick():
    return _offsets("thick")


def test_dehazed_intensity_stays_bounded_in_thick_fog(thick):
    """Simulated thick fog at 320x240: unbounded, R = T/t reached a 99th percentile of
    ~25,500 DN where the fog-free scene's is ~1,000 DN (t -> 0 at pixels whose airlight
    reaches A_inf). Bounded by t_min, it stays within 1/t_min of the fog-free scene."""
    I_w, I_b = thick
    clear_w, clear_b = _offsets("none")
    r = dehaze(I_w, I_b)
    p99 = float(np.nanpercentile(r.radiance, 99))
    clear_p99 = float(np.percentile(clear_w + clear_b, 99))
    assert np.all(np.isfinite(r.radiance))
    assert p99 <= clear_p99 / T_MIN, (p99, clear_p99)


def test_bounded_pixels_are_marked_and_the_others_unchanged(thick):
    I_w, I_b = (x.astype(np.float32) for x in thick)
    r = dehaze(I_w, I_b)
    A = (I_w - I_b) / np.float32(r.P)
    T = (I_w + I_b) - A
    t = 1.0 - A / np.float32(r.A_inf)
    assert r.t_min == T_MIN
    assert np.array_equal(r.bounded, t < T_MIN)
    assert 0.01 < r.bounded.mean() < 0.5            # thick fog: some pixels, not all
    ok = ~r.bounded
    np.testing.assert_allclose(r.radiance[ok], (T / t)[ok], rtol=1e-6)
    np.testing.assert_allclose(r.radiance[r.bounded], T[r.bounded] / T_MIN, rtol=1e-6)
    # the optical depth is left as it was (the range map is scaled from it)
    with np.errstate(invalid="ignore", divide="ignore"):
        bz = np.where(t > 0, -np.log(t), np.nan)
    np.testing.assert_allclose(r.beta_z, bz, rtol=1e-6, equal_nan=True)


def test_transmission_bound_is_checked():
    I = np.ones((4, 4), np.float32)
    for bad in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="t_min"):
            dehaze(2 * I, I, P=0.5, A_inf=10.0, t_min=bad)
