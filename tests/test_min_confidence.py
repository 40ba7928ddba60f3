"""The ``min_confidence`` setting: pixels whose confidence is below it get no depth (NaN, 0 in
16UC1) and the flag LOW_CONFIDENCE, for every method, in the streaming core and the CLI alike;
0 (the default) changes nothing."""
import dataclasses
import math

import numpy as np
import pytest
import yaml

from politof_node import cli
from politof_node.config import ConfigError, Settings, load_calibration, load_settings
from politof_node.estimator import FLAG_NAMES, INVALID, LOW_CONFIDENCE
from politof_node.methods import get_method, make_context, registry
from politof_node.sim import World
from politof_node.stream import IMAGE_OUTPUTS, CrossOutput, ProcessingCore
from politof_node.units import depth_m_to_mm_u16

from test_stream import decoded

#: methods of every kind: the estimator, its robust variant, conventional ToF, baselines
METHODS = ("polarimetric", "robust", "cross", "pdi", "fujimura2020", "dehaze")


@pytest.fixture(scope="module")
def cap():
    return World.from_params(scene=0, fog="thick", width=80, height=60, seed=3).capture()


def own_and_thresholded(name, cap, thr):
    """(the method's own output, its output through ``descatter`` with ``min_confidence``
    ``thr``) on ``cap``."""
    cal, st = load_calibration(), load_settings()
    m = get_method(name)
    ctx = make_context(cap, cal, st)
    state = m.estimate(ctx)
    own = m._descatter(ctx, state, True)
    ctx_t = dataclasses.replace(ctx, settings=dataclasses.replace(ctx.settings,
                                                                  min_confidence=thr))
    return own, get_method(name).descatter(ctx_t, state)


@pytest.mark.parametrize("bad", [float("nan"), -0.01, 1.01, "high", True])
def test_bad_thresholds_are_refused_by_name(bad):
    with pytest.raises(ConfigError, match="min_confidence"):
        Settings(min_confidence=bad)


def test_the_threshold_is_off_by_default_and_has_a_flag_name():
    assert Settings().min_confidence == 0.0 and load_settings().min_confidence == 0.0
    assert Settings(min_confidence=1).min_confidence == 1.0
    assert FLAG_NAMES[LOW_CONFIDENCE] == "low_confidence" and LOW_CONFIDENCE & INVALID
    assert LOW_CONFIDENCE not in set(FLAG_NAMES) - {LOW_CONFIDENCE}
    assert LOW_CONFIDENCE < 256 and math.log2(LOW_CONFIDENCE).is_integer()


@pytest.mark.parametrize("name", METHODS)
def test_zero_leaves_every_method_bit_identical(cap, name):
    own, out = own_and_thresholded(name, cap, 0.0)
    assert np.array_equal(out.depth, own.depth, equal_nan=True)
    assert out.depth.dtype == own.depth.dtype
    assert np.array_equal(out.flags, own.flags)


@pytest.mark.parametrize("name", METHODS)
def test_exactly_the_pixels_below_the_threshold_lose_their_depth(cap, name):
    own, _ = own_and_thresholded(name, cap, 0.0)
    conf = own.confidence
    assert conf is not None
    ok = np.isfinite(own.depth)
    thr = float(np.median(conf[ok]))
    if not 0 < thr < 1:                         # a binary confidence (dehaze)
        thr = 0.5
    own, out = own_and_thresholded(name, cap, thr)
    low = own.confidence < thr
    assert np.array_equal(out.confidence, own.confidence)
    assert out.depth.dtype == np.float32
    assert np.all(np.isnan(out.depth[low]))
    assert np.array_equal(out.depth[~low], own.depth[~low], equal_nan=True)
    assert np.array_equal((out.flags & LOW_CONFIDENCE) != 0, low)
    assert np.array_equal(out.flags & ~np.uint8(LOW_CONFIDENCE), own.flags)
    assert np.all(depth_m_to_mm_u16(out.depth)[low] == 0)
    keep = ~low & ok
    assert np.array_equal(depth_m_to_mm_u16(out.depth)[keep],
                          depth_m_to_mm_u16(own.depth)[keep])
    if name != "dehaze":                  # a threshold inside the confidence's range
        assert 0 < np.count_nonzero(low & ok) < np.count_nonzero(ok)


def test_a_method_without_confidence_is_left_as_it_is(cap):
    depth = np.ones(cap.shape, np.float32)
    m = registry.FunctionMethod("noconf", "no confidence",
                                lambda ctx: registry.MethodOutput(depth=depth))
    ctx = make_context(cap, load_calibration(), Settings(min_confidence=0.9))
    out = m(ctx)
    assert out.depth is depth and out.flags is None and out.confidence is None


def test_the_stream_thresholds_without_a_confidence_subscriber(cap):
    """The core skips the confidence nobody asks for, except when the threshold needs it."""
    cal = load_calibration()
    thr = 0.6

    def run(settings, wants):
        core = ProcessingCore(cal, settings)
        outs = core.process(decoded(cap, 1, 10.0, 0), wants)
        outs += core.process(decoded(cap, 0, 10.5, 1), wants)
        return [o for o in outs if isinstance(o, CrossOutput)][0].images

    full = run(Settings(), set(IMAGE_OUTPUTS))
    only = run(Settings(min_confidence=thr), {"depth", "flags"})
    assert set(only) == {"depth", "flags"}
    low = full["confidence"] < thr
    assert np.count_nonzero(low & np.isfinite(full["depth"])) > 0
    want = np.where(low, np.float32(np.nan), full["depth"])
    assert np.array_equal(only["depth"], want, equal_nan=True)
    assert np.array_equal((only["flags"] & LOW_CONFIDENCE) != 0, low)
    assert np.array_equal(run(Settings(), {"depth"})["depth"], full["depth"], equal_nan=True)


def test_cli_process_reads_the_threshold_from_the_settings_file(cap, tmp_path):
    from politof_node.capture import save_capture
    cap_path = save_capture(tmp_path / "scene00_thick.npz", cap)
    settings = yaml.safe_load(open(cli.__file__.rsplit("/politof_node/", 1)[0]
                                   + "/config/processing.yaml"))
    settings["min_confidence"] = 0.6
    path = tmp_path / "processing.yaml"
    path.write_text(yaml.safe_dump(settings))
    assert cli.main(["process", str(cap_path), "--out", str(tmp_path / "p"),
                     "--settings", str(path)]) == 0
    assert cli.main(["process", str(cap_path), "--out", str(tmp_path / "p0")]) == 0
    depth, conf = (np.load(tmp_path / "p" / n) for n in ("depth_m.npy", "confidence.npy"))
    flags = np.load(tmp_path / "p" / "flags.npy")
    base = np.load(tmp_path / "p0" / "depth_m.npy")
    low = conf < 0.6
    assert np.count_nonzero(low & np.isfinite(base)) > 0
    assert np.array_equal(depth, np.where(low, np.float32(np.nan), base), equal_nan=True)
    assert np.array_equal((flags & LOW_CONFIDENCE) != 0, low)
