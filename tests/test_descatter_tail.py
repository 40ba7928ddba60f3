"""One tail for every descatterer: the path corrections (wiggling table, forward delay) apply
to the robust estimator as to the plain one, and the state says the k0 it was used with."""
import dataclasses

import numpy as np
import pytest

from politof_node.config import load_calibration, load_settings
from politof_node.methods import make_context, run_method
from politof_node.sim import simulate

#: a constant 5 cm path error: every measured path 5 cm too long
FIVE_CM = dict(wiggle_path_m=[0.0, 10.0], wiggle_error_m=[0.05, 0.05])


@pytest.fixture(scope="module")
def thick():
    return simulate(scene=0, fog="thick", width=96, height=72, seed=0)


def median_shift(method, cap, cal, st):
    """Median depth without the table minus with it [m], on pixels valid in both."""
    a = run_method(method, cap, cal, st).depth
    b = run_method(method, cap, dataclasses.replace(cal, **FIVE_CM), st).depth
    ok = np.isfinite(a) & np.isfinite(b)
    assert ok.mean() > 0.5
    return float(np.median((a - b)[ok]))


@pytest.mark.parametrize("method", ["robust", "robust-box", "robust-truncation"])
def test_a_wiggling_table_moves_robust_depth_as_it_moves_the_estimators(thick, method):
    cal, st = load_calibration(), load_settings()
    plain = median_shift("polarimetric", thick, cal, st)
    assert 0.02 < plain < 0.03                 # 5 cm of round-trip path: ~2.5 cm of depth
    assert median_shift(method, thick, cal, st) == pytest.approx(plain, abs=2e-3)


@pytest.mark.parametrize("fused", [True, False])
def test_robust_depth_is_the_corrected_path_in_the_shared_tail(thick, fused):
    """Depth of the robust descatterer = depth of (path - wiggle error - forward delay), the
    corrections in that order, in the fused kernels and in the numpy reference."""
    from politof_node.estimator import (ForwardDelayTable, RobustDescatterer,
                                        estimate_state_robust, robust_settings_for)
    from politof_node.geometry import depth_from_path_m
    cal = dataclasses.replace(load_calibration(), **FIVE_CM)
    st = load_settings()
    table = ForwardDelayTable([0.004, 0.01], 1.5)
    rs = robust_settings_for(cal, {"forward_delay": table})
    ctx = make_context(thick, cal, st)
    g = ctx.geometry
    state = estimate_state_robust(ctx.pair.parallel, ctx.pair.cross, g, cal, st, rs)
    assert state.valid
    d = RobustDescatterer(g, cal, st, rs)
    d.fused = fused
    d.set_state(state)
    res = d.descatter(ctx.pair.cross)
    L = res.phase * np.float32(g.mpr) - np.float32(0.05)
    L -= table.path_bias_m(state.sigma, res.phase, g.phi0)
    want = depth_from_path_m(L, g.vb, np.float32(g.b2), g.half_vz)
    ok = np.isfinite(res.depth)
    assert ok.mean() > 0.5
    np.testing.assert_allclose(res.depth[ok], want[ok], rtol=0, atol=2e-6)
    # and the forward delay needs the state: plain cross ToF gets the wiggling table only
    plain = d.descatter(ctx.pair.cross, remove=False)
    Lp = plain.phase * np.float32(g.mpr) - np.float32(0.05)
    ok = np.isfinite(plain.depth)
    np.testing.assert_allclose(plain.depth[ok],
                               depth_from_path_m(Lp, g.vb, np.float32(g.b2), g.half_vz)[ok],
                               rtol=0, atol=2e-6)


def test_the_robust_state_says_the_k0_it_was_used_with(thick):
    cal = dataclasses.replace(load_calibration(), k0=0.71, k0_in_fog=0.65)
    st = load_settings()
    out = run_method("robust", thick, cal, st)
    assert out.state.valid
    assert out.state.k0 == 0.65
    # what the state says is what was used: the same depth as with k0 = 0.65 and no k0_in_fog
    ref = run_method("robust", thick, dataclasses.replace(cal, k0=0.65, k0_in_fog=None), st)
    assert ref.state.k0 == 0.65
    assert np.array_equal(out.depth, ref.depth, equal_nan=True)
    # the plain estimator keeps the dark-room k0, and says so
    assert run_method("polarimetric", thick, cal, st).state.k0 == 0.71
