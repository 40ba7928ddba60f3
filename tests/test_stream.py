"""The streaming core without ROS: the same numbers as the core methods, pairing rules,
determinism and the newest-frame-wins slots."""
import threading

import numpy as np
import pytest

from politof_node.config import load_calibration, load_settings
from politof_node.methods import Method, NeedsParallelFrame, registry, run_method
from politof_node.ros.latest import LatestSlots
from politof_node.stream import (IMAGE_OUTPUTS, CrossOutput, DecodedTaps, ProcessingCore,
                                 StateOutput)
from politof_node.sim import World

ALL = set(IMAGE_OUTPUTS) | {"dehazed"}


@pytest.fixture(scope="module")
def world():
    return World.from_params(scene=0, fog="thick", width=80, height=60, seed=3)


@pytest.fixture(scope="module")
def caps(world):
    return [world.capture() for _ in range(4)]


def decoded(cap, i, stamp, seq, order=(0, 1, 2, 3)):
    """Angle i of a capture as the node would decode it; taps permuted to ``order``
    (tap order[k] holds shift k*90) to exercise the tap-order path."""
    t = np.empty_like(cap.taps[i])
    for k, idx in enumerate(order):
        t[idx] = cap.taps[i][k]
    kind = "cross" if cap.angles_deg[i] == 90 else "parallel"
    return DecodedTaps(stamp=stamp, seq_id=seq, kind=kind, angle_deg=float(cap.angles_deg[i]),
                       taps=t.astype(np.uint16), ambient=cap.ambient[i].astype(np.uint16),
                       tap_order=list(order), fmod_hz=80e6, K=cap.K, dist=None,
                       light_offset_m=cap.light_offset_m,
                       saturation_dn=cap.meta["saturation_dn"])


def stream(caps, order=(0, 1, 2, 3)):
    out, t = [], 10.0
    for n, cap in enumerate(caps):
        for i in range(2):
            out.append(decoded(cap, i, t, 2 * n + i, order))
            t += 0.5
    return out


def _stating_noise(cal, st):
    """``cal`` stating the settings' noise model: the taps messages carry no gain or read
    noise, so the node takes them from the calibration (else the settings) where the offline
    tools would read the capture's metadata."""
    import dataclasses
    return dataclasses.replace(cal, gain_dn_per_e=st.gain_dn_per_e,
                               read_noise_dn=st.read_noise_dn)


def test_first_pair_equals_core_method(caps):
    st = load_settings()
    cal = _stating_noise(load_calibration(), st)
    core = ProcessingCore(cal, st)
    fr = stream(caps[:1], order=(0, 3, 1, 2))
    assert core.process(fr[0], ALL) == []                       # cross held: no state yet
    outs = core.process(fr[1], ALL)
    assert [type(o) for o in outs] == [StateOutput, CrossOutput]
    ref = run_method("polarimetric", caps[0], cal, st)
    assert outs[0].state.sigma == ref.state.sigma
    for k in ("depth", "confidence", "amplitude", "flags"):
        assert np.array_equal(outs[1].images[k], getattr(ref, k), equal_nan=True), k
    assert outs[0].dehazed is not None and outs[0].dehazed.shape == (60, 80)


@pytest.mark.parametrize("method", ["robust", "robust-box"])
def test_robust_methods_take_the_cached_path_with_the_same_numbers(caps, method):
    import dataclasses
    # a calibration carrying the robust constants: the node must use them like the CLI does
    st = load_settings()
    cal = dataclasses.replace(_stating_noise(load_calibration(), st), k0_in_fog=0.69)
    core = ProcessingCore(cal, st, method=method)
    assert core.robust.k0_in_fog == 0.69
    fr = stream(caps[:2])
    outs = [o for f in fr[:2] for o in core.process(f, ALL)]
    assert [type(o) for o in outs] == [StateOutput, CrossOutput]
    ref = run_method(method, caps[0], cal, st)
    assert outs[0].state.sigma == ref.state.sigma
    assert outs[0].state.k0 == 0.69               # the published state: the k0 used
    for k in ("depth", "confidence", "amplitude", "flags"):
        assert np.array_equal(outs[1].images[k], getattr(ref, k), equal_nan=True), k
    # the robust estimator is not the plain one on these captures
    plain = run_method("polarimetric", caps[0], cal, st)
    assert not np.array_equal(plain.depth, ref.depth, equal_nan=True)
    # the next cross frame reuses the cached descatterer and state
    nxt = core.process(fr[2], ALL)
    assert len(nxt) == 1 and nxt[0].state is outs[0].state


def test_robust_options_are_checked():
    with pytest.raises(ValueError, match="robust options"):
        ProcessingCore(load_calibration(), load_settings(), options={"fog_test": False})
    with pytest.raises(Exception, match="nonesuch"):
        ProcessingCore(load_calibration(), load_settings(), method="robust",
                       options={"nonesuch": 1})
    core = ProcessingCore(load_calibration(), load_settings(), method="robust",
                          options={"regularization": "box"})
    assert core.robust.regularization == "box"
    assert ProcessingCore(load_calibration(), load_settings()).robust is None


def test_every_cross_uses_newest_state(caps):
    core = ProcessingCore(load_calibration(), load_settings())
    res = [o for f in stream(caps) for o in core.process(f, ALL)]
    crosses = [o for o in res if isinstance(o, CrossOutput)]
    states = [o for o in res if isinstance(o, StateOutput)]
    assert len(crosses) == 4 and len(states) == 4
    # the second cross frame is descattered with the first pair's state
    assert crosses[1].state is states[0].state
    assert crosses[3].state is states[2].state


def test_same_frames_same_bits(caps):
    def run():
        core = ProcessingCore(load_calibration(), load_settings())
        return [o.images["depth"] for f in stream(caps) for o in core.process(f, {"depth"})
                if isinstance(o, CrossOutput)]
    a, b = run(), run()
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b)) and len(a) == 4


def _lagged_run(caps, executor):
    core = ProcessingCore(load_calibration(), load_settings(), state_lag_s=0.6,
                          executor=executor)
    return [o for f in stream(caps) for o in core.process(f, ALL)]


def test_lagged_state_applies_by_stamp_not_by_compute_time(caps):
    from concurrent.futures import ThreadPoolExecutor
    inline = _lagged_run(caps, None)
    with ThreadPoolExecutor(max_workers=1) as ex:
        threaded = _lagged_run(caps, ex)
    for res in (inline, threaded):
        crosses = [o for o in res if isinstance(o, CrossOutput)]
        states = [o for o in res if isinstance(o, StateOutput)]
        # frames 0.5 s apart, lag 0.6 s: the first pair's cross frame gets its own state
        # (there is no older one); the pair completed at 11.5 s takes effect from 12.1 s,
        # so the cross frame of 12.0 s still uses the first state, that of 13.0 s the second
        assert len(crosses) == 4 and len(states) == 3
        assert [c.state for c in crosses] == [states[0].state] * 3 + [states[1].state]
        assert [s.parallel.stamp for s in states] == [10.5, 11.5, 12.5]
    for a, b in zip(inline, threaded):
        assert type(a) is type(b)
        if isinstance(a, CrossOutput):
            for k in a.images:
                assert np.array_equal(a.images[k], b.images[k], equal_nan=True), k
        else:
            assert a.state.sigma == b.state.sigma


def test_lagged_state_differs_from_immediate(caps):
    # the lag is not a no-op: the cross frame of 12.0 s is descattered with another state
    core = ProcessingCore(load_calibration(), load_settings())
    now = [o for f in stream(caps) for o in core.process(f, {"depth"})
           if isinstance(o, CrossOutput)]
    lag = [o for o in _lagged_run(caps, None) if isinstance(o, CrossOutput)]
    assert now[2].state is not None and now[2].state.sigma != lag[2].state.sigma
    assert not np.array_equal(now[2].images["depth"], lag[2].images["depth"], equal_nan=True)
    assert np.array_equal(now[0].images["depth"], lag[0].images["depth"], equal_nan=True)


def test_no_work_without_listeners(caps):
    core = ProcessingCore(load_calibration(), load_settings())
    res = [o for f in stream(caps[:2]) for o in core.process(f, set())]
    assert all(o.images == {} for o in res if isinstance(o, CrossOutput))
    assert core.state is not None                               # the state stays current


def test_pair_refused_across_gap_or_geometry(caps, world):
    core = ProcessingCore(load_calibration(), load_settings(), max_pair_gap_s=1.0)
    fr = stream(caps[:1])
    fr[1].stamp = fr[0].stamp + 5.0
    core.process(fr[0], ALL)
    assert core.process(fr[1], ALL) == [] and core.counts["pairs_refused"] == 1
    small = World.from_params(scene=0, fog="thick", width=40, height=30).capture()
    core2 = ProcessingCore(load_calibration(), load_settings())
    core2.process(decoded(small, 0, 1.0, 0), ALL)
    assert core2.process(decoded(caps[0], 1, 1.1, 1), ALL) == []


def test_baseline_method_runs(caps):
    core = ProcessingCore(load_calibration(), load_settings(), method="cross")
    outs = core.process(stream(caps[:1])[0], {"depth"})
    assert len(outs) == 1 and np.isfinite(outs[0].images["depth"]).mean() > 0.5
    with pytest.raises(ValueError, match="unknown method"):
        ProcessingCore(load_calibration(), load_settings(), method="nonesuch")


def test_latest_slots_keep_kinds_apart():
    s = LatestSlots(["parallel", "cross"])
    s.put("cross", 1)
    s.put("parallel", "P")
    s.put("cross", 2)                   # replaces 1, not the parallel frame
    assert s.dropped == {"parallel": 0, "cross": 1}
    assert s.get(0) == ("parallel", "P") and s.get(0) == ("cross", 2)
    assert s.get(0.01) is None
    got = []
    t = threading.Thread(target=lambda: got.append(s.get(2.0)))
    t.start()
    s.put("cross", 3)
    t.join()
    assert got == [("cross", 3)]


class _Faulty(Method):
    """A method whose descattering raises ``error`` (a stateless one, like ``cross``)."""

    def __init__(self, error):
        super().__init__("faulty", "raises on every cross frame")
        self.error = error

    def descatter(self, ctx, state, confidence=True):
        raise self.error


@pytest.fixture
def faulty(monkeypatch):
    """Registers method 'faulty' for one test: ``faulty(error)`` sets what it raises."""
    holder = {}
    monkeypatch.setitem(registry.FACTORIES, "faulty", lambda options: _Faulty(holder["e"]))

    def make(error):
        holder["e"] = error
        return ProcessingCore(load_calibration(), load_settings(), method="faulty")
    return make


def test_a_method_waiting_for_a_parallel_frame_holds_the_cross_frame(caps, faulty):
    core = faulty(NeedsParallelFrame("faulty"))
    cross, par = stream(caps[:1])
    assert core.process(cross, ALL) == [] and core.counts["cross_out"] == 0
    assert not core._cross.used                                 # held, not dropped


def test_a_plain_value_error_of_a_method_is_a_fault_not_waiting(caps, faulty):
    # a bug in a method (here: a ValueError that is not NeedsParallelFrame) must reach the
    # caller, which counts and logs it, instead of passing for "waiting for a parallel frame"
    core = faulty(ValueError("operands could not be broadcast together"))
    cross, par = stream(caps[:1])
    with pytest.raises(ValueError, match="broadcast"):
        core.process(cross, ALL)
    with pytest.raises(ValueError, match="broadcast"):
        core.process(par, ALL)                                  # the held frame, again
    assert core.counts["cross_out"] == 0


def test_methods_that_need_the_parallel_frame_get_it(caps):
    # conventional ToF sums both frames: the cross frame waits for the parallel one, then
    # gives what the method gives on the whole capture
    cal, st = load_calibration(), load_settings()
    core = ProcessingCore(cal, st, method="conventional")
    cross, par = stream(caps[:1])
    assert core.process(cross, {"depth"}) == []
    outs = core.process(par, {"depth"})
    assert [type(o) for o in outs] == [CrossOutput] and outs[0].state is None
    ref = run_method("conventional", caps[0], cal, st)
    assert np.array_equal(outs[0].images["depth"], ref.depth, equal_nan=True)


def test_warm_up_frames_take_a_core_through_every_step():
    """The processing node's warm-up sequence: a held cross frame, the pair's state, the
    angle correction of a moving frame and a plain cross frame, each with finite depth (so
    that the kernels the stream needs are the ones it loads)."""
    from politof_node.stream import warm_up_frames
    cal, st = load_calibration(), load_settings()
    core = ProcessingCore(cal, st, "polarimetric", any_angle=True)
    kinds = []
    for f in warm_up_frames(st):
        for o in core.process(f, ALL):
            kinds.append(type(o).__name__)
            if isinstance(o, CrossOutput):
                assert set(o.images) == set(IMAGE_OUTPUTS)
                assert np.isfinite(o.images["depth"]).mean() > 0.9
    assert kinds.count("StateOutput") == 1 and kinds.count("CrossOutput") == 4
    assert core.counts["angled_out"] == 2 and core.counts["pairs"] == 1
