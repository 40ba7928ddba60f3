"""Frames at any polarizer angle: the cross-equivalent of a frame (exact on noise-free
frames), the least-squares fit over angles and its sliding window, the confidence penalty,
and the streaming core's any-angle path, sweep refresh and maximum state age."""
import math

import numpy as np
import pytest

from politof_node.config import load_calibration, load_settings
from politof_node.estimator import NO_SIGMA
from politof_node.estimator.angle import (AngleWindow, angle_penalty, cross_equivalent,
                                          fit_angles, malus_weight, polarized_part_from_pair)
from politof_node.phasor import frame_from_taps
from politof_node.sim import World
from politof_node.stream import CrossOutput, DecodedTaps, ProcessingCore, StateOutput
from model_capture import model_capture, step_depth

ANGLES = (90.0, 0.0, 45.0, 20.0, 63.0, 118.0, 135.0)
WANTS = {"depth", "confidence", "flags", "amplitude"}
NOISE = (load_settings().gain_dn_per_e, load_settings().read_noise_dn)


def frames_of(cap, calib):
    return [frame_from_taps(cap.taps[i], cap.ambient[i], calib)
            for i in range(len(cap.angles_deg))]


def decoded(cap, i, stamp, seq, angle=None, kind=None):
    a = float(cap.angles_deg[i]) if angle is None else float(angle)
    k = kind or {90.0: "cross", 0.0: "parallel"}.get(a % 180.0, "angled")
    return DecodedTaps(stamp=stamp, seq_id=seq, kind=k, angle_deg=a,
                       taps=np.asarray(cap.taps[i], np.float32),
                       ambient=np.asarray(cap.ambient[i], np.float32), tap_order=[0, 1, 2, 3],
                       fmod_hz=float(cap.fmod_hz), K=cap.K, dist=None,
                       light_offset_m=cap.light_offset_m,
                       saturation_dn=float(cap.meta.get("saturation_dn", 0.0)))


@pytest.fixture(scope="module")
def model():
    cap, _ = model_capture(step_depth(), angles=ANGLES)
    return cap


@pytest.fixture(scope="module")
def clean_world():
    return World.from_params(scene=0, fog="thick", width=80, height=60, seed=2, noise=False)


def test_malus_weight():
    assert malus_weight(0.0) == 1.0
    assert malus_weight(90.0) < 1e-30
    assert malus_weight(45.0) == pytest.approx(0.5)
    assert malus_weight(100.0, 10.0) < 1e-30          # a stage zero offset
    assert malus_weight(180.0) == pytest.approx(1.0)  # polarizers repeat every 180 deg


def test_cross_equivalent_is_exact_on_model_frames(model):
    cal = load_calibration()
    fr = frames_of(model, cal)
    part = polarized_part_from_pair(fr[1], fr[0])
    x = fr[0]
    assert cross_equivalent(x, part, 90.0) is x
    for i, a in enumerate(ANGLES[1:], start=1):
        e = cross_equivalent(fr[i], part, a)
        scale = float(np.abs(x.s).max())
        for q in ("re", "im", "s"):
            err = float(np.abs(getattr(e, q) - getattr(x, q)).max())
            assert err < 2e-5 * scale, (a, q, err)
        # before the correction the frame is far from the cross frame (the test can fail)
        assert float(np.abs(fr[i].s - x.s).max()) > 0.01 * scale


def test_fit_over_angles_gives_the_measured_pair(model):
    cal = load_calibration()
    fr = frames_of(model, cal)
    idx = [2, 3, 4, 5]                                 # 45, 20, 63, 118: no 0 or 90
    par, crs, part = fit_angles([fr[i] for i in idx], [ANGLES[i] for i in idx])
    assert part.a0_deg == pytest.approx(0.0, abs=1e-4)
    scale = float(np.abs(fr[0].s).max())
    for q in ("re", "im", "s"):
        assert np.abs(getattr(par, q) - getattr(fr[1], q)).max() < 2e-5 * scale
        assert np.abs(getattr(crs, q) - getattr(fr[0], q)).max() < 2e-5 * scale
    # the variance of d: 2 frames' worth for one pair, half that for two pairs
    two = [fr[0], fr[1], fr[2], fr[6]] * 2                # 90, 0, 45, 135 twice
    assert fit_angles(two, [90.0, 0.0, 45.0, 135.0] * 2)[2].variance_ratio == pytest.approx(1.0)
    with pytest.raises(ValueError, match="three distinct angles"):
        fit_angles([fr[2], fr[2], fr[6]], [45.0, 45.0, 225.0])


def test_fit_finds_a_stage_zero_offset():
    """The polarizers are parallel at a stage reading of 7 deg: the fit says so."""
    cap, _ = model_capture(step_depth(), angles=(90.0, 0.0, 45.0, 20.0, 63.0))
    cal = load_calibration()
    fr = frames_of(cap, cal)
    par, crs, part = fit_angles(fr[2:], [52.0, 27.0, 70.0])
    assert part.a0_deg == pytest.approx(7.0, abs=1e-3)
    assert np.abs(crs.s - fr[0].s).max() < 1e-4 * np.abs(fr[0].s).max()


def test_angle_window_forgets_old_frames_and_needs_spread_angles(model):
    cal = load_calibration()
    fr = frames_of(model, cal)
    w = AngleWindow(4.0, chunks=4)
    for t, a in ((0.0, 88.0), (0.1, 90.0), (0.2, 92.0)):
        w.add(fr[0], a, t)
    assert w.fit() is None                             # all near cross: undetermined
    for t, (i, a) in zip((1.0, 2.0, 3.0), ((2, 45.0), (3, 20.0), (5, 118.0))):
        w.add(fr[i], a, t)
    par, crs, _ = w.fit()
    # frames labelled 88/92 deg are really 90 deg ones: the fit is close but not exact
    assert np.abs(crs.s - fr[0].s).max() < 0.05 * np.abs(fr[0].s).max()
    assert w.count == 6
    w.add(fr[4], 63.0, 4.5)                            # the first stretch drops out
    assert w.count == 4
    par, crs, _ = w.fit()                              # 45, 20, 118 and 63: exact again
    assert np.abs(crs.s - fr[0].s).max() < 2e-5 * np.abs(fr[0].s).max()


def test_angle_penalty_is_one_at_cross_and_falls_towards_parallel(model):
    cal = load_calibration()
    fr = frames_of(model, cal)
    part = polarized_part_from_pair(fr[1], fr[0])
    one = angle_penalty(fr[0], part, 90.0, *NOISE)
    assert np.all(one == 1.0)
    p45 = angle_penalty(fr[0], part, 45.0, *NOISE)
    p20 = angle_penalty(fr[0], part, 20.0, *NOISE)
    p0 = angle_penalty(fr[0], part, 0.0, *NOISE)
    assert np.all((p45 < 1) & (p45 > p20) & (p20 > p0) & (p0 > 0))
    smooth = polarized_part_from_pair(fr[1], fr[0], smoothing_px=5)
    assert smooth.variance_ratio == pytest.approx(2.0 / 25)
    assert np.all(angle_penalty(fr[0], smooth, 45.0, *NOISE) > p45)


def test_angle_penalty_matches_the_measured_noise():
    """Noisy frames of one scene: the spread of the cross-equivalent at 45 deg over that of
    measured cross frames, against the penalty's prediction."""
    w = World.from_params(scene=0, fog="thick", width=40, height=30, seed=5)
    cal = load_calibration()
    cross, c45 = [], []
    ref = w.capture(angles_deg=(90.0, 0.0))
    rf = frames_of(ref, cal)
    part = polarized_part_from_pair(rf[1], rf[0])
    for _ in range(60):
        cap = w.capture(angles_deg=(90.0, 0.0, 45.0))
        f = frames_of(cap, cal)
        cross.append(f[0].re)
        c45.append(cross_equivalent(f[2], part, 45.0).re)
    # the pair's own noise is common to every corrected frame: compare the frame-to-frame
    # spread with the penalty for a noise-free part (variance_ratio 0)
    exact = polarized_part_from_pair(rf[1], rf[0])
    exact.variance_ratio = 0.0
    want = float(np.median(angle_penalty(rf[0], exact, 45.0, *NOISE, ref.ambient[0])))
    got = float(np.median(np.std(cross, axis=0) / np.std(c45, axis=0)))
    assert got == pytest.approx(want, rel=0.15)
    assert got < 0.97                                  # a frame at 45 deg is noisier


def test_stream_depth_at_any_angle_equals_cross_depth_without_noise(clean_world):
    cap = clean_world.capture(angles_deg=(90.0, 0.0, 45.0, 30.0, 70.0, 120.0))
    cal, st = load_calibration(), load_settings()
    core = ProcessingCore(cal, st, any_angle=True)
    assert core.process(decoded(cap, 0, 1.0, 0), WANTS) == []
    outs = core.process(decoded(cap, 1, 1.1, 1), WANTS)
    assert [type(o) for o in outs] == [StateOutput, CrossOutput, CrossOutput]
    ref = outs[1].images["depth"]
    assert outs[2].frame.kind == "parallel" and outs[2].state is outs[1].state
    ok = np.isfinite(ref)
    assert ok.mean() > 0.5
    for i in range(2, 6):
        o = core.process(decoded(cap, i, 1.2 + 0.1 * i, i), WANTS)
        assert len(o) == 1 and isinstance(o[0], CrossOutput)
        d = o[0].images["depth"]
        assert np.array_equal(np.isfinite(d), ok), cap.angles_deg[i]
        assert np.nanmax(np.abs(d - ref)) < 1e-4, cap.angles_deg[i]      # [m]
        assert np.all(o[0].images["confidence"][ok] <= outs[1].images["confidence"][ok])
    # the same frame taken as it is (no correction) is far off: the removal is what works
    raw = ProcessingCore(cal, st, publish_without_state=True)
    d45 = raw.process(decoded(cap, 2, 2.0, 9, kind="cross"), WANTS)[0].images["depth"]
    assert np.nanmedian(np.abs(d45 - ref)) > 0.01
    assert core.counts["angled_out"] == 5


def test_stream_without_any_angle_ignores_other_angles(clean_world):
    cap = clean_world.capture(angles_deg=(90.0, 0.0, 45.0))
    core = ProcessingCore(load_calibration(), load_settings())
    core.process(decoded(cap, 0, 1.0, 0), WANTS)
    outs = core.process(decoded(cap, 1, 1.1, 1), WANTS)
    assert [type(o) for o in outs] == [StateOutput, CrossOutput]
    assert core.process(decoded(cap, 2, 1.2, 2), WANTS) == []
    assert core.polarized is None


def test_sweep_window_gives_states_and_depth_from_every_frame(clean_world):
    """No parallel and no cross frame at all: a slow sweep between 30 and 80 deg."""
    angles = [55.0 + 25.0 * math.sin(2 * math.pi * k / 16) for k in range(40)]
    cap = clean_world.capture(angles_deg=angles)
    ref_cap = clean_world.capture(angles_deg=(90.0, 0.0))
    cal, st = load_calibration(), load_settings()
    ref_core = ProcessingCore(cal, st)
    ref_core.process(decoded(ref_cap, 0, 0.0, 0), WANTS)
    ref_out = ref_core.process(decoded(ref_cap, 1, 0.1, 1), WANTS)
    ref_state, ref = ref_out[0].state, ref_out[1].images["depth"]
    core = ProcessingCore(cal, st, any_angle=True, fit_window_s=3.0, refit_every_s=1.0)
    states, depths = [], []
    for k, a in enumerate(angles):
        for o in core.process(decoded(cap, k, 0.1 * k, k), WANTS):
            (states if isinstance(o, StateOutput) else depths).append(o)
    # (the last fit's state may still wait for a frame stamped after it)
    assert len(states) >= 3 and core.counts["window_fits"] - len(states) in (0, 1)
    assert states[0].state.sigma == pytest.approx(ref_state.sigma, rel=1e-4)
    # every frame from the first fit on gives depth, equal to the cross depth
    first = next(k for k, a in enumerate(angles) if 0.1 * k >= states[0].cross.stamp)
    assert len(depths) == len(angles) - first
    for o in depths:
        assert np.nanmax(np.abs(o.images["depth"] - ref)) < 1e-3


def test_max_state_age_gives_plain_cross_depth_flagged(clean_world):
    cap = clean_world.capture(angles_deg=(90.0, 0.0, 45.0))
    cal, st = load_calibration(), load_settings()
    core = ProcessingCore(cal, st, any_angle=True, max_state_age_s=2.0)
    core.process(decoded(cap, 0, 1.0, 0), WANTS)
    first = core.process(decoded(cap, 1, 1.1, 1), WANTS)[1]
    assert first.descattered and first.state_age_s == pytest.approx(0.0)
    young = core.process(decoded(cap, 0, 3.0, 2), WANTS)[0]
    assert young.descattered and young.state_age_s == pytest.approx(1.9)
    assert np.array_equal(young.images["depth"], first.images["depth"], equal_nan=True)
    old = core.process(decoded(cap, 0, 3.2, 3), WANTS)
    assert len(old) == 1 and not old[0].descattered and old[0].state is None
    assert old[0].state_age_s == pytest.approx(2.1)
    assert np.all(old[0].images["flags"] & NO_SIGMA)
    plain = ProcessingCore(cal, st, publish_without_state=True)
    want = plain.process(decoded(cap, 0, 3.2, 3), WANTS)[0].images["depth"]
    assert np.array_equal(old[0].images["depth"], want, equal_nan=True)
    assert not np.allclose(want, first.images["depth"], equal_nan=True)
    # a frame at another angle is not corrected with a state that old either
    o45 = core.process(decoded(cap, 2, 3.3, 4), WANTS)
    assert len(o45) == 1 and not o45[0].descattered and np.all(o45[0].images["flags"] & NO_SIGMA)
    want45 = plain.process(decoded(cap, 2, 3.3, 4, kind="cross"), WANTS)[0].images["depth"]
    assert np.array_equal(o45[0].images["depth"], want45, equal_nan=True)
    assert core.counts["not_descattered"] == 2


def test_a_frame_taken_while_moving_is_descattered_but_never_paired(clean_world):
    import dataclasses
    cap = clean_world.capture(angles_deg=(90.0, 0.0, 0.0))
    cal, st = load_calibration(), load_settings()
    core = ProcessingCore(cal, st, any_angle=True)
    core.process(decoded(cap, 0, 1.0, 0), WANTS)
    first = core.process(decoded(cap, 1, 1.1, 1), WANTS)
    assert [type(o) for o in first] == [StateOutput, CrossOutput, CrossOutput]
    passing = dataclasses.replace(decoded(cap, 2, 1.2, 2), moving=True)   # kind 'parallel'
    outs = core.process(passing, WANTS)
    assert [type(o) for o in outs] == [CrossOutput] and core.counts["pairs"] == 1
    assert np.nanmax(np.abs(outs[0].images["depth"] - first[1].images["depth"])) < 1e-4
    # the same frame at rest completes a pair with the held cross frame: a new state
    again = core.process(decoded(cap, 2, 1.3, 3), WANTS)
    assert isinstance(again[0], StateOutput) and core.counts["pairs"] == 2


def test_min_confidence_applies_to_the_penalised_confidence(clean_world):
    import dataclasses
    from politof_node.estimator import LOW_CONFIDENCE
    cap = clean_world.capture(angles_deg=(90.0, 0.0, 45.0))
    cal, st = load_calibration(), load_settings()

    def run(settings):
        core = ProcessingCore(cal, settings, any_angle=True)
        core.process(decoded(cap, 0, 1.0, 0), WANTS)
        cross = core.process(decoded(cap, 1, 1.1, 1), WANTS)[1]
        return cross, core.process(decoded(cap, 2, 1.2, 2), WANTS)[0]

    cross, a45 = run(st)
    c45 = a45.images["confidence"]
    ok = np.isfinite(a45.images["depth"])
    t = float(np.median(c45[ok]))
    assert np.mean(cross.images["confidence"][ok] < t) < np.mean(c45[ok] < t)
    cross_t, a45_t = run(dataclasses.replace(st, min_confidence=t))
    low = (a45_t.images["flags"] & LOW_CONFIDENCE) > 0
    assert np.array_equal(low[ok], c45[ok] < t)
    assert np.all(np.isnan(a45_t.images["depth"][low]))
    low_x = (cross_t.images["flags"] & LOW_CONFIDENCE) > 0
    assert low_x[ok].sum() < low[ok].sum()
