"""The main job's figures of a run: the longest gap between depth frames, the polarizer
angle classes of its accuracy table and the summary's sections (no ROS needed)."""
import math

import pytest

from politof_node.ros.main_job import angle_class, longest_gap_s, summary_markdown


def test_longest_gap_counts_the_run_edges():
    assert longest_gap_s([1.0, 1.03, 1.2, 1.23], 1.0, 1.25) == pytest.approx(0.17)
    assert longest_gap_s([1.1, 1.2], 1.0, 2.0) == pytest.approx(0.8)     # silent at the end
    assert longest_gap_s([], 3.0, 5.0) == pytest.approx(2.0)             # nothing at all
    assert longest_gap_s([0.5, 1.0, 9.0], 0.9, 1.1) == pytest.approx(0.1)


@pytest.mark.parametrize("angle,label", [(90.0, "cross (90 +- 1 deg)"),
                                         (270.6, "cross (90 +- 1 deg)"),
                                         (80.0, "75-105 deg"), (104.0, "75-105 deg"),
                                         (45.5, "45-75, 105-135 deg"),
                                         (134.0, "45-75, 105-135 deg"),
                                         (44.0, "0-45, 135-180 deg"),
                                         (0.0, "0-45, 135-180 deg"),
                                         (-2.0, "0-45, 135-180 deg")])
def test_angle_classes(angle, label):
    assert angle_class(angle) == label


def test_summary_names_rate_gap_and_accuracy_by_angle():
    m = dict(rmse_cm=4.2, rel_error=0.03, std_cm=4.1, coverage=1.0)
    res = dict(scene=0, fog="thick", width=320, height=240, mode="continuous", seconds=60,
               time_scale=1.0, parallel_every_s=30.0, record=False,
               rates_hz=dict(depth=29.7, points=29.7, filtered_cloud=1.2, scattering_state=0.1),
               depth_frames_in_run=1782, longest_gap_ms=151.0, longest_stamp_gap_ms=100.0,
               gap_edges_ms=dict(start=40.0, between=151.0, end=12.0),
               largest_gaps=[(151.0, 50.1, 90.0, 90.0)],
               accuracy_by_angle={"cross (90 +- 1 deg)": dict(m, frames=900, scored=30)},
               accuracy={"live (ROS, emulated devices)": m}, frames_scored=30,
               depth_frames_received=1790,
               scattering_state=dict(n=2, sigma_median=1.5, sigma_min=1.5, sigma_max=1.5,
                                     valid_fraction_median=1.0),
               files=[], cloud_render="none", bag_mb=0.0, diagnostics={},
               stage_unplugged_s=[30.0, 90.0],
               timeline=[(29.0, 0.0, 90.0), (31.0, 2.0, 90.0), (89.0, 60.0, 90.0)],
               stage_diagnostics=[(40.0, 2, "10.0", "stage lost for 10 s")])
    text = summary_markdown(res)
    assert "29.70 Hz (1782 frames)" in text
    assert "151 ms on arrival" in text and "100 ms between capture stamps" in text
    assert ("start of the run to the first depth frame 40 ms, longest between two depth "
            "frames 151 ms, last depth frame to the end of the run 12 ms") in text
    assert "| cross (90 +- 1 deg) | 900 | 30 | 4.20 |" in text
    assert "Stage unplugged from 30.0 to 90.0 s: 2 depth frames" in text
    assert "longest gap 58000 ms" in text and "lost for 10.0 s" in text
    assert not math.isnan(res["longest_gap_ms"])
