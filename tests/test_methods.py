"""Every method in the registry with the same two steps (a state from a pair, a frame
descattered with a state), a typed exception for a missing parallel frame, options passed
to the method and kept there."""
import dataclasses
import threading

import numpy as np
import pytest

from politof_node.config import ConfigError, load_calibration, load_settings
from politof_node.estimator import ScatteringState
from politof_node.methods import (Method, MethodContext, NeedsParallelFrame, available_methods,
                                  get_method, make_context, run_method)
from politof_node.phasor import PolarizerPair
from politof_node.sim import simulate

FREQS = [40e6, 50e6, 60e6, 70e6, 80e6]
OUTPUTS = ("depth", "confidence", "amplitude", "flags")


@pytest.fixture(scope="module")
def caps():
    """Two captures of one fog with every frequency a method may need (muraji2019 needs
    several), the second a different scene."""
    return [simulate(scene=s, fog="medium", width=64, height=48, seed=s, fmod_hz=FREQS)
            for s in (1, 2)]


def same(a, b):
    for k in OUTPUTS:
        x, y = getattr(a, k), getattr(b, k)
        assert (x is None) == (y is None), k
        if x is not None:
            assert np.array_equal(x, y, equal_nan=True), k


@pytest.mark.parametrize("name", sorted(available_methods()))
def test_two_steps_give_what_running_the_method_gives(caps, name):
    cal, st = load_calibration(), load_settings()
    m = get_method(name)
    assert isinstance(m, Method) and m.name == name
    assert m.needs_state == (name == "polarimetric" or name.startswith("robust"))
    assert (m.robust_options(cal) is not None) == name.startswith("robust")
    ctx = make_context(caps[0], cal, st)
    state = m.estimate(ctx)
    assert state is None or isinstance(state, ScatteringState)
    out = m.descatter(ctx, state)
    same(out, run_method(name, caps[0], cal, st))
    assert np.isfinite(out.depth).any()
    if name != "muraji2019":                      # the one method that needs every frequency
        same(m.descatter(dataclasses.replace(ctx, capture=None), state), out)
    # the state of one pair serves another frame: the same as handing it in the context
    other = make_context(caps[1], cal, st)
    same(m.descatter(other, state), run_method(name, caps[1], cal, st, state=state))


@pytest.mark.parametrize("name", ["polarimetric", "robust", "dehaze"])
def test_methods_with_a_state_need_the_parallel_frame_for_it_only(caps, name):
    cal, st = load_calibration(), load_settings()
    ctx = make_context(caps[0], cal, st)
    m = get_method(name)
    state = m.estimate(ctx)
    cross_only = dataclasses.replace(ctx, capture=None,
                                     pair=PolarizerPair(parallel=None, cross=ctx.pair.cross))
    with pytest.raises(NeedsParallelFrame, match=name) as e:
        m.estimate(cross_only)
    assert e.value.method == name
    if name != "dehaze":                          # dehaze uses the parallel offsets as well
        same(m.descatter(cross_only, state), m.descatter(ctx, state))


@pytest.mark.parametrize("name", ["parallel", "conventional", "pdi", "treibitz_schechner",
                                  "zhang2022"])
def test_a_missing_parallel_frame_is_a_typed_error(caps, name):
    cal, st = load_calibration(), load_settings()
    ctx = make_context(caps[0], cal, st)
    cross_only = dataclasses.replace(ctx, pair=PolarizerPair(parallel=None, cross=ctx.pair.cross))
    m = get_method(name)
    with pytest.raises(NeedsParallelFrame, match=name):
        m(cross_only)
    assert m.estimate(cross_only) is None          # no state to estimate: not the reason


def test_cross_frames_one_at_a_time_without_a_capture(caps):
    """What a streaming core does: a context without a capture, the state prepared in another
    thread while an older one is still in use."""
    cal, st = load_calibration(), load_settings()
    ref = [make_context(c, cal, st) for c in caps]
    m = get_method("robust")
    frames = []
    for r in ref:
        # the sensor constants the capture states (a core has them from its calibration)
        frames.append(MethodContext(capture=None, pair=r.pair, geometry=r.geometry,
                                    calib=r.calib, settings=r.settings, stamp=1.5))
    s0 = m.estimate(frames[0])
    assert s0.stamp == 1.5 and s0.robust is not None
    first = m.descatter(frames[0], s0)
    s1 = m.estimate(frames[1])
    t = threading.Thread(target=m.prepare, args=(frames[1], s1))
    t.start()
    again = m.descatter(frames[0], s0)            # the older state, meanwhile
    t.join()
    same(first, again)
    same(m.descatter(frames[1], s1), run_method("robust", caps[1], cal, st))
    # a method that needs the whole capture says so (not a missing parallel frame)
    with pytest.raises(ValueError, match="multi-frequency") as e:
        get_method("muraji2019")(frames[0])
    assert not isinstance(e.value, NeedsParallelFrame)
    # confidence=False leaves it out and changes nothing else
    lean = m.descatter(frames[0], s0, confidence=False)
    assert lean.confidence is None and np.array_equal(lean.depth, first.depth, equal_nan=True)


def test_options_belong_to_the_method_built_with_them(caps):
    cal, st = load_calibration(), load_settings()
    ctx = make_context(caps[0], cal, st)
    box = get_method("robust", {"regularization": "box"})
    default = get_method("robust")
    a = box(ctx)
    b = default(ctx)
    assert a.state.robust["regularization"] == "box" and b.state.robust["regularization"] == "guided"
    assert not np.array_equal(a.depth, b.depth, equal_nan=True)
    same(get_method("robust-box")(ctx), a)
    same(get_method("robust")(ctx), b)            # building `box` changed nobody else's
    with pytest.raises(ConfigError):
        get_method("polarimetric", {"fog_test": False})
    with pytest.raises(ValueError, match="unknown method"):
        get_method("no-such-method")
