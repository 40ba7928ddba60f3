"""The streaming core with a multi-frequency method: frames grouped by frequency, one depth
frame per set of cross frames, the state of one frequency's pair serving all, the same bits as
``politof process`` on the same taps."""
import dataclasses
import sys
from pathlib import Path

import numpy as np

from politof_node.config import Calibration
from politof_node.methods import get_method, make_context
from politof_node.stream import IMAGE_OUTPUTS, CrossOutput, DecodedTaps, ProcessingCore, StateOutput

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_range import SET, WINDOW, open_model_capture, steps  # noqa: E402
from politof_node.config import model_settings  # noqa: E402

ALL = set(IMAGE_OUTPUTS)


def setup():
    depth = steps()
    cap = open_model_capture(depth)
    cap = dataclasses.replace(cap, taps=np.rint(cap.taps).astype(np.float32),
                              ambient=np.rint(cap.ambient).astype(np.float32))
    cal = Calibration(fog_start=WINDOW, fog_end=None, k0=0.71, saturation_dn=4095.0)
    st = model_settings(max_depth_m=14.0, min_amplitude_dn=0.5, frequencies_hz=SET)
    return depth, cap, cal, st


def frame(cap, fi, ai, stamp, seq):
    kind = "cross" if cap.angles_deg[ai] == 90 else "parallel"
    return DecodedTaps(stamp=stamp, seq_id=seq, kind=kind, angle_deg=float(cap.angles_deg[ai]),
                       taps=cap.taps[fi, ai].astype(np.uint16),
                       ambient=cap.ambient[fi, ai].astype(np.uint16), tap_order=[0, 1, 2, 3],
                       fmod_hz=float(cap.fmod_hz[fi]), K=cap.K, dist=None,
                       light_offset_m=cap.light_offset_m, saturation_dn=4095.0)


def test_a_frequency_set_streams_to_the_depth_politof_process_gives():
    depth, cap, cal, st = setup()
    core = ProcessingCore(cal, st, method="range")
    outs = []
    seq = 0
    # the sequence a driver makes: the set's cross frames, then a parallel frame at 80 MHz,
    # plus a frame at a frequency outside the set
    stray = frame(cap, 0, 0, 9.5, 99)
    stray.fmod_hz = 40e6
    outs += core.process(stray, ALL)
    for fi in range(3):
        outs += core.process(frame(cap, fi, 0, 10.0 + 0.01 * fi, seq), ALL)
        seq += 1
    assert outs == []                                   # no state yet: held
    outs += core.process(frame(cap, 0, 1, 10.05, seq), ALL)
    states = [o for o in outs if isinstance(o, StateOutput)]
    assert len(states) == 1 and states[0].state.fmod_hz == 80e6
    # the held set is descattered with the first state as soon as it exists
    assert [type(o) for o in outs] == [StateOutput, CrossOutput]
    first = outs[1]
    # the next set's cross frames come: one depth frame when the last frequency is in
    outs = []
    for fi in range(3):
        outs += core.process(frame(cap, fi, 0, 10.1 + 0.01 * fi, seq), ALL)
        seq += 1
        assert len(outs) == (1 if fi == 2 else 0)
    got = outs[0]
    assert got.frame.fmod_hz == 50e6 and got.geometry.fmod_hz == 80e6
    assert np.array_equal(got.images["depth"], first.images["depth"], equal_nan=True)
    assert core.counts["off_set"] == 1
    assert got.ambiguous_fraction == 0.0
    ref = get_method("range")(make_context(cap, cal, st))
    assert np.array_equal(got.images["depth"], ref.depth, equal_nan=True)
    assert np.nanmax(got.images["depth"]) > 12
    assert np.nanmax(np.abs(got.images["depth"] - depth)) < 0.02


def test_an_incomplete_set_gives_no_depth_and_each_cross_frame_is_used_once():
    _, cap, cal, st = setup()
    core = ProcessingCore(cal, st, method="cross-mf")
    outs = []
    outs += core.process(frame(cap, 0, 0, 1.0, 0), ALL)
    outs += core.process(frame(cap, 1, 0, 1.1, 1), ALL)
    assert outs == []
    outs += core.process(frame(cap, 2, 0, 1.2, 2), ALL)
    assert len(outs) == 1
    # a parallel frame neither repeats the set nor (cross-mf has no state) gives a state
    outs += core.process(frame(cap, 0, 1, 1.3, 3), ALL)
    assert len(outs) == 1
    # a set that spans more than max_pair_gap_s is not a depth frame
    core = ProcessingCore(cal, st, method="cross-mf", max_pair_gap_s=1.0)
    outs = core.process(frame(cap, 0, 0, 1.0, 0), ALL)
    outs += core.process(frame(cap, 1, 0, 1.5, 1), ALL)
    outs += core.process(frame(cap, 2, 0, 2.6, 2), ALL)
    assert outs == []
