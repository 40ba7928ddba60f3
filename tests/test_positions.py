"""The polarizer angle at a frame's exposure: interpolation of the stage's position reports."""
import pytest

from politof_node.devices.positions import PositionTrack, exposure_time


def test_exposure_time_is_the_middle_of_the_phase_frames():
    assert exposure_time([1.0, 1.01, 1.02, 1.03], 0.002) == pytest.approx(1.016)
    with pytest.raises(ValueError):
        exposure_time([], 0.001)


def test_interpolation_between_reports_during_a_move():
    tr = PositionTrack()
    assert tr.at(1.0) is None
    tr.add(10.0, 90.0, False)
    tr.add(10.5, 85.0, True)
    tr.add(11.5, 75.0, True)
    tr.add(12.0, 70.0, False)
    tr.add(13.0, 70.0, False)
    a = tr.at(11.0)
    assert a.angle_deg == pytest.approx(80.0) and a.moving and not a.extrapolated
    assert tr.at(10.25).angle_deg == pytest.approx(87.5) and tr.at(10.25).moving
    still = tr.at(12.5)
    assert still.angle_deg == 70.0 and not still.moving
    before, after = tr.at(9.0), tr.at(14.0)
    assert (before.angle_deg, before.moving, before.extrapolated) == (90.0, False, True)
    assert (after.angle_deg, after.moving, after.extrapolated) == (70.0, False, True)


def test_a_moving_stage_is_extrapolated_past_its_newest_report():
    """Periodic reports come ten a second; a frame exposed after the newest one gets the
    angle the motion has reached, for at most max_extrapolation_s."""
    tr = PositionTrack()
    tr.add(0.0, 90.0, True)
    tr.add(0.1, 89.0, True)
    ahead = tr.at(0.15)
    assert ahead.angle_deg == pytest.approx(88.5) and ahead.moving and ahead.extrapolated
    far = tr.at(5.0)
    assert far.angle_deg == pytest.approx(89.0 - 10.0 * PositionTrack.max_extrapolation_s)
    tr.add(0.2, 88.0, False)                              # stopped: no extrapolation
    assert tr.at(0.5).angle_deg == 88.0 and not tr.at(0.5).moving


def test_a_report_crossing_zero_is_unwrapped_and_old_reports_are_ignored():
    tr = PositionTrack(keep=3)
    tr.add(0.0, 2.0, True)
    tr.add(1.0, 358.0, True)             # the stage reading wraps at 0
    assert tr.at(0.5).angle_deg == pytest.approx(0.0)
    tr.add(0.5, 50.0, True)              # out of order: ignored
    tr.add(1.0, 51.0, True)              # as old as the newest: ignored
    assert tr.newest.angle_deg == pytest.approx(-2.0)
    tr.add(2.0, 354.0, True)
    tr.add(3.0, 352.0, False)
    assert tr.at(0.5).extrapolated       # only the newest three are kept
    tr.add(4.0, float("nan"), False)     # a report without an angle: ignored
    assert tr.newest.t == 3.0
