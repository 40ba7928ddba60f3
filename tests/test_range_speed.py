"""The fast paths of the multi-frequency pipeline (docs/RANGE.md, speed) against the
references they replace: the unwrapping with each phase's sd computed on the way, the
unrolled three-frequency search, the table read of the surface-truncated pass, the
interleaved smoothing, the skipped truncated pass. Same bits unless said otherwise."""
import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from politof_node.config import Calibration, FogStart, Settings
from politof_node.estimator import kernels, multifreq
from politof_node.estimator.flags import INVALID
from politof_node.estimator.multifreq import MultiFrequencyDescatterer
from politof_node.estimator.unwrap import unwrap, unwrap_descattered
from politof_node.methods import get_method, make_context
from politof_node.methods.ranging import frequency_pairs
from politof_node.sim.rangeset import range_world

SET = [80e6, 60e6, 50e6]
UW_FIELDS = ("path", "chi2", "margin", "confidence", "ambiguous", "wraps")


def test_numba_is_there():
    # without numba every comparison below would compare the reference with itself
    assert kernels.ENABLED


def open_scene(fog="vis15", size=(96, 72), seed=0, **settings):
    """A descatterer armed with the state of the simulator's corridor at ``fog``, and its
    cross frames by frequency."""
    world = range_world("corridor", fog, size, seed)
    cap = world.capture(fmod_hz=SET)
    cal = Calibration(fog_start=FogStart("plane", 0.02), fog_end=None,
                      k0_by_fmod={int(round(f / 1e6)): world.sensor.k0(f) for f in SET})
    st = Settings(max_depth_m=14.0, frequencies_hz=SET, min_amplitude_dn=2.0, **settings)
    ctx = make_context(cap, cal, st)
    m = get_method("range")
    state = m.estimate(ctx)
    pairs = frequency_pairs(ctx)
    geos = m._geometries(ctx, sorted(pairs))
    d = MultiFrequencyDescatterer(geos, cal, st)
    d.set_state(state)
    return d, {f: p.cross for f, p in pairs.items()}


def same_uw(a, b, confidence=True):
    for k in UW_FIELDS:
        if k == "confidence" and not confidence:
            continue
        x, y = getattr(a, k), getattr(b, k)
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), k


def same_result(a, b):
    for k in ("depth", "path", "confidence", "amplitude", "flags", "ambiguous"):
        x, y = getattr(a, k), getattr(b, k)
        if x is None or y is None:
            assert x is None and y is None, k
            continue
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), k
    same_uw(a.unwrap, b.unwrap, a.confidence is not None)


def test_fused_unwrapping_gives_the_bits_of_phase_sd_then_unwrap():
    """unwrap_descattered against MultiFrequencyDescatterer.phase_sd + unwrap (the
    kernel unwrap_ml), with invalid flags, zero and NaN amplitudes, offsets below zero."""
    d, crosses = open_scene()
    res = {f: d.descatterers[f].descatter(crosses[f], confidence=False) for f in d.freqs}
    top = res[d.ref]
    top.flags[3, :10] |= np.uint8(INVALID & 1)            # saturated: no data
    top.amplitude[4, :5] = 0
    top.amplitude[5, :5] = np.nan
    crosses[d.ref].s[6, :5] = -4.0
    d.fused = False
    ref = d._unwrap(res, crosses)
    d.fused = True
    got = d._unwrap(res, crosses)
    same_uw(got, ref)
    assert np.isfinite(ref.path).mean() > 0.05 and ref.ambiguous.any()   # both branches
    quiet = d._unwrap(res, crosses, confidence=False)
    assert quiet.confidence is None
    same_uw(quiet, ref, confidence=False)


def test_a_set_in_any_order_takes_the_general_search_with_the_reference_decisions():
    """The unrolled search serves three frequencies, highest first; any other order or
    count the general loop: both decide as the numpy reference (path to float32
    rounding: the sums run in the set's order)."""
    rng = np.random.default_rng(7)
    path = rng.uniform(0.1, 29, (60, 80))
    for fs in ([50e6, 80e6, 60e6], [80e6, 60e6, 50e6, 40e6], [80e6, 60e6]):
        lmax = min(29.5, 299792458.0 / 10e6 if len(fs) > 2 else 14.9)
        sd = rng.uniform(0.01, 0.3, (len(fs),) + path.shape).astype(np.float32)
        ph = np.stack([np.mod(2 * np.pi * f * path / 299792458.0, 2 * np.pi) for f in fs])
        ph = (ph + rng.normal(size=sd.shape) * sd).astype(np.float32)
        a = unwrap(ph, sd, fs, lmax, fused=True)
        b = unwrap(ph, sd, fs, lmax, fused=False)
        assert np.array_equal(a.ambiguous, b.ambiguous) and np.array_equal(a.wraps, b.wraps)
        np.testing.assert_allclose(a.path, b.path, rtol=0, atol=1e-5, equal_nan=True)
        np.testing.assert_allclose(a.confidence, b.confidence, rtol=0, atol=1e-5)


def test_unwrap_descattered_takes_frames_of_the_set_only():
    z = [np.zeros((2, 2), np.float32)] * 2
    with pytest.raises(ValueError, match="2 frames for 3 frequencies"):
        unwrap_descattered(z, z, z, z, [np.zeros((2, 2), np.uint8)] * 2, INVALID, SET, 20.0,
                           0.01, 0.9, 1.0)


@pytest.mark.parametrize("phase", [True, False])
def test_the_table_read_gives_the_bits_of_cv2_remap(monkeypatch, phase):
    """The truncated pass's backscatter from the one-pass kernel equals the cv2.remap +
    numpy route, far pixels (no path) keep the state's values."""
    d, crosses = open_scene()
    e = d.descatterers[d.ref]
    rng = np.random.default_rng(3)
    pe = (e.geometry.phi0 + rng.uniform(0, 30, e.geometry.shape)).astype(np.float32)
    pe[::7] = np.nan
    pe[1, :4] = e.geometry.phi0[1, :4]                   # at the fog start: clipped to 0
    got = e.backscatter(pe, phase=phase)
    monkeypatch.setattr(multifreq, "_lookup_matches_cv2", lambda: False)
    e.fused = False
    ref = e.backscatter(pe, phase=phase)
    for k in ("ur", "ui", "R", "p", "psi"):
        x, y = getattr(got, k), getattr(ref, k)
        if not phase and k == "psi":
            assert x is None and y is None
            continue
        assert np.array_equal(x, y, equal_nan=True), k
    far = np.isnan(pe)
    assert np.array_equal(got.p[far], e._p[far]) and np.array_equal(got.R[far], e._R[far])


def test_remap_kernel_is_cv2s_arithmetic_where_the_probe_says_so():
    rng = np.random.default_rng(1)
    img = rng.uniform(-1, 2, (9, 256, 3)).astype(np.float32)
    x = rng.uniform(0, 255, (50, 70)).astype(np.float32)
    y = rng.uniform(0, 8, (50, 70)).astype(np.float32)
    got = np.empty(x.shape + (3,), np.float32)
    kernels.remap_linear(img, x, y, got)
    ref = cv2.remap(img, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    assert np.abs(got - ref).max() < 1e-6                 # the same bilinear read
    assert np.array_equal(got, ref) == multifreq._lookup_matches_cv2()


def test_the_backscatter_model_and_its_removal_are_separate_steps():
    """remove(frame, backscatter()) is descatter; remove(frame, backscatter(phi_end)) is
    descatter_ending; a model's own backscatter goes through the same removal."""
    d, crosses = open_scene()
    e, cross = d.descatterers[d.ref], crosses[d.ref]
    a = e.remove(cross, e.backscatter())
    b = e.descatter(cross)
    pe = np.full(e.geometry.shape, np.nan, np.float32)
    pe[10:30] = e.geometry.phi0[10:30] + 20
    c = e.remove(cross, e.backscatter(pe))
    dd = e.descatter_ending(cross, pe)
    for k in ("depth", "amplitude", "backscatter_amplitude", "phase", "flags"):
        assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
        assert np.array_equal(getattr(c, k), getattr(dd, k), equal_nan=True), k
    bs = e.backscatter()
    none = multifreq.Backscatter(bs.ur, bs.ui, np.zeros_like(bs.R),
                                 np.full_like(bs.p, -1), bs.psi)
    z = e.remove(cross, none)                            # R = 0: a model of no backscatter
    assert not np.array_equal(z.backscatter_amplitude, a.backscatter_amplitude)
    assert e._R is bs.R                                  # the state's own is restored


def test_the_truncated_pass_is_skipped_only_where_it_changes_nothing(monkeypatch):
    """A frame whose first unwrapping publishes no pixel: the skipped pass gives the bits
    the pass would give. A frame with paths still gets the pass."""
    # a backscatter error of 50 A: every hypothesis about as likely, nothing published
    d, crosses = open_scene(fog="vis4", unwrap_backscatter_error=50.0)
    res = {f: d.descatterers[f].descatter(crosses[f]) for f in d.freqs}
    uw = d._unwrap(res, crosses)
    assert not np.isfinite(uw.path).any()                 # nothing unwrapped at first
    nan = np.full(uw.path.shape, np.nan, np.float32)
    res2 = {f: d.descatterers[f].descatter_ending(crosses[f], nan, confidence=f == d.ref)
            for f in d.freqs}
    forced = d._result(res2, d._unwrap(res2, crosses), True)
    calls = []
    orig = multifreq._EndingDescatterer.descatter_ending
    monkeypatch.setattr(multifreq._EndingDescatterer, "descatter_ending",
                        lambda self, *a, **k: calls.append(1) or orig(self, *a, **k))
    same_result(d.descatter(crosses), forced)
    assert not calls
    d2, crosses2 = open_scene(fog="vis15", unwrap_backscatter_error=0.3)
    d2.descatter(crosses2)
    assert len(calls) == 3                                # one per frequency


REF_SCRIPT = r"""
import json, sys
import numpy as np
sys.path.insert(0, {tests!r})
from test_range_speed import open_scene
d, crosses = open_scene(fog="clear")   # a valid state (sigma ~0.003 /m), both passes
r = d.descatter(crosses)
print(json.dumps(dict(depth=np.nan_to_num(r.depth, nan=-1).tolist(),
                      ambiguous=r.ambiguous.tolist())))
"""


def test_the_numpy_reference_path_still_runs_and_agrees():
    """POLITOF_NUMBA=0: the numpy expressions end to end (descatterer, phase_sd, unwrap),
    the same decisions and depth to float32 rounding (the reference's unwrapping differs
    from the kernel's in the last bit of a sum: test_unwrap.py)."""
    out = {}
    for flag in ("0", "1"):
        env = dict(os.environ, POLITOF_NUMBA=flag)
        code = REF_SCRIPT.format(tests=os.path.dirname(os.path.abspath(__file__)))
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-2000:]
        out[flag] = json.loads(p.stdout.strip().splitlines()[-1])
    a, b = (np.array(out[k]["depth"]) for k in ("0", "1"))
    assert np.array_equal(np.array(out["0"]["ambiguous"]), np.array(out["1"]["ambiguous"]))
    assert np.array_equal(a < 0, b < 0) and (a >= 0).mean() > 0.05
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-4)
