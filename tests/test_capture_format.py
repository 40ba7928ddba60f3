"""The capture file: round trip, and every malformed input refused with its name."""
import numpy as np
import pytest

from model_capture import model_capture, step_depth
from politof_node.capture import Capture, CaptureError, load_capture, save_capture


@pytest.fixture
def cap():
    return model_capture(step_depth(12, 16), sigma=1.0, fx=40.0)[0]


def test_round_trip_is_bit_exact(tmp_path, cap):
    cap.meta["scene"] = 3
    p = save_capture(tmp_path / "c.npz", cap)
    back = load_capture(p)
    assert back.taps.dtype == np.float32 and np.array_equal(back.taps, cap.taps)
    assert np.array_equal(back.ambient, cap.ambient)
    assert np.array_equal(back.depth_gt, cap.depth_gt, equal_nan=True)
    assert back.fmod_hz == cap.fmod_hz and back.meta["scene"] == 3
    assert np.array_equal(back.K, cap.K)


def _write(tmp_path, **arrays):
    p = tmp_path / "bad.npz"
    np.savez(p, **arrays)
    return p


def _arrays(cap):
    return dict(taps=cap.taps, ambient=cap.ambient, angles_deg=cap.angles_deg,
                fmod_hz=np.asarray(cap.fmod_hz), K=cap.K, light_offset_m=cap.light_offset_m)


@pytest.mark.parametrize("change,message", [
    (lambda a: a.pop("ambient"), "missing key.*ambient"),
    (lambda a: a.update(taps=a["taps"].astype(np.float64)), "taps: dtype must be float32"),
    (lambda a: a.update(taps=a["taps"][:, :3]), "tap axis must have 4"),
    (lambda a: a.update(taps=np.where(np.arange(16) == 3, np.nan, a["taps"]).astype(np.float32)),
     "taps: .* NaN"),
    (lambda a: a.update(ambient=a["ambient"][:1]), "ambient: expected shape"),
    (lambda a: a.update(angles_deg=np.array([90.0, 30.0])), "no parallel and cross equivalent"),
    (lambda a: a.update(angles_deg=np.array([90.0])), "angles_deg: expected shape"),
    (lambda a: a.update(K=np.eye(2)), "K: must be a 3x3"),
    (lambda a: a.update(light_offset_m=np.zeros(2)), "light_offset_m"),
    (lambda a: a.update(fmod_hz=np.array(-1.0)), "fmod_hz: must be positive"),
    (lambda a: a.update(fmod_hz=np.array([40e6, 80e6])), "expected shape \\(F=2"),
])
def test_malformed_captures_are_refused_by_name(tmp_path, cap, change, message):
    a = _arrays(cap)
    change(a)
    with pytest.raises(CaptureError, match=message):
        load_capture(_write(tmp_path, **a))


def test_unreadable_and_missing_files(tmp_path):
    p = tmp_path / "junk.npz"
    p.write_bytes(b"not a zip file")
    with pytest.raises(CaptureError, match="not a capture"):
        load_capture(p)
    with pytest.raises(CaptureError, match="no such file"):
        load_capture(tmp_path / "absent.npz")


def test_multi_frequency_and_fitted_angles_are_accepted(cap):
    taps = np.stack([cap.taps, cap.taps])
    amb = np.stack([cap.ambient, cap.ambient])
    m = Capture(taps=taps, ambient=amb, angles_deg=cap.angles_deg, fmod_hz=np.array([40e6, 80e6]),
                K=cap.K, light_offset_m=cap.light_offset_m)
    assert m.multi_frequency and m.at_frequency(79e6).fmod_hz == 80e6
    three = Capture(taps=np.concatenate([cap.taps, cap.taps[:1]]),
                    ambient=np.concatenate([cap.ambient, cap.ambient[:1]]),
                    angles_deg=np.array([10.0, 70.0, 130.0]), fmod_hz=80e6, K=cap.K,
                    light_offset_m=cap.light_offset_m)
    assert three.angle_index(90.0) is None
    cross_only = Capture(taps=cap.taps[:1], ambient=cap.ambient[:1], angles_deg=np.array([90.0]),
                         fmod_hz=80e6, K=cap.K, light_offset_m=cap.light_offset_m)
    assert cross_only.angle_index(270.0) == 0
