"""The settings and calibration the main job gives the processing node for an open scene's
frequency set (docs/RANGE.md "Through ROS"): loaded the node's way
(``load_processing_config``), they must let ``range`` publish the corridor beyond one
80 MHz wrap in smoke, without phantoms. The chamber's settings (config/processing.yaml:
``max_depth_m`` 1.8 m), which the node got before, publish nothing there; k0 of 80 MHz at
every frequency left backscatter in the 60 and 50 MHz phasors (no ROS needed)."""
import numpy as np
import pytest

from politof_node.config import load_settings
from politof_node.frequencies import unambiguous_range_of_set_m
from politof_node.methods import run_method
from politof_node.ros.main_job import (_open_calibration, _open_processing, core_methods,
                                       gap_edges_ms, longest_gap_interval, off_cross_share,
                                       range_figures)
from politof_node.ros.processing_node import ProcessingNodeConfig, load_processing_config
from politof_node.sim import World

FREQS = [80e6, 60e6, 50e6]


@pytest.fixture(scope="module")
def corridor():
    w = World.from_params(scene="corridor", fog="vis15", width=160, height=120, seed=0)
    return w, w.capture(fmod_hz=FREQS)


def _beyond(world, depth):
    """(coverage of the visible object pixels beyond 1.87 m, gross share of the published
    ones there)."""
    t = world.truth(80e6)
    m = t.object_mask & t.lit & (t.range_m >= 1.87)
    vis = m & t.direct_visible(3.0)[0]
    gt = world.depth_gt
    pub = m & np.isfinite(depth)
    gross = pub & (np.abs(np.where(pub, depth, 0.0) - np.where(pub, gt, 0.0)) > 0.5)
    return (np.count_nonzero(vis & np.isfinite(depth)) / np.count_nonzero(vis),
            np.count_nonzero(gross) / max(np.count_nonzero(pub), 1))


def test_open_processing_settings_cover_the_set(tmp_path):
    st = load_settings(str(_open_processing(tmp_path, FREQS)))
    assert st.max_depth_m > 1.87 and st.max_depth_m <= unambiguous_range_of_set_m(FREQS)
    assert st.frequencies_hz == FREQS and st.min_amplitude_dn == 2.0
    assert load_settings().max_depth_m < 1.87        # the chamber's: one wrap at most


def test_node_config_of_the_main_job_publishes_the_corridor_beyond_one_wrap(tmp_path,
                                                                            corridor):
    world, cap = corridor
    cfg = ProcessingNodeConfig(method="range",
                               calibration_file=str(_open_calibration(tmp_path, world, FREQS)),
                               processing_file=str(_open_processing(tmp_path, FREQS)))
    cal, st = load_processing_config(cfg)
    assert sorted(cal.k0_by_fmod) == [50, 60, 80]
    cov, gross = _beyond(world, run_method("range", cap, cal, st).depth)
    assert cov >= 0.9 and gross <= 0.02, (cov, gross)
    # what the node got before: the open calibration with the chamber's settings
    cfg_old = ProcessingNodeConfig(method="range",
                                   calibration_file=str(_open_calibration(tmp_path)))
    cal0, st0 = load_processing_config(cfg_old)
    cov0, _ = _beyond(world, run_method("range", cap, cal0, st0).depth)
    assert cov0 < 0.1, cov0


def test_core_comparison_runs_the_method_of_the_system():
    assert core_methods("range", FREQS) == (("range", "cross-mf"), FREQS)
    assert core_methods("polarimetric", None) == (("polarimetric", "cross"), 80e6)


def test_gap_edges_say_where_the_longest_gap_is():
    e = gap_edges_ms([7.0, 7.1, 7.25, 27.0], 0.0, 40.0)
    assert e["start"] == pytest.approx(7000) and e["end"] == pytest.approx(13000)
    assert e["between"] == pytest.approx(19750)
    assert gap_edges_ms([], 0.0, 2.0)["start"] == pytest.approx(2000)
    a, b = longest_gap_interval([7.0, 7.1, 7.25, 27.0], 0.0, 40.0)
    assert (a, b) == (7.25, 27.0)
    # the stage at cross until 10 s, then away (a refresh), back at 26 s
    joints = [(t, 90.0 if t < 10 or t >= 26 else 45.0) for t in np.arange(0.0, 40.0, 1.0)]
    o = off_cross_share(joints, a, b)
    assert o["n"] == 20 and o["share"] == pytest.approx(16 / 20)
    assert np.isnan(off_cross_share([], a, b)["share"])


def test_range_figures_count_the_visible_pixels(corridor):
    world, _ = corridor
    r = range_figures(world, [world.depth_gt])
    b = r["bins"]["1.87-4 m"]
    assert b["coverage"] == 1.0 and b["coverage_visible"] == 1.0
