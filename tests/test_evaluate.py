"""Metrics and the evaluate command: coverage, the paper crop, methods that cannot run."""
import numpy as np
import pytest

from model_capture import model_capture, step_depth
from politof_node.capture import save_capture
from politof_node.cli import main as politof
from politof_node.config import Calibration, Settings
from politof_node.evaluate import depth_metrics, evaluate_capture
from politof_node.regions import paper_crop


def test_metrics_on_known_errors():
    gt = np.full((10, 10), 1.0)
    d = gt + 0.02
    d[0, :5] = np.nan
    m = depth_metrics(d, gt)
    assert m.rmse_cm == pytest.approx(2.0) and m.std_cm == pytest.approx(0.0, abs=1e-9)
    assert m.rel_error == pytest.approx(0.02) and m.coverage == pytest.approx(0.95)
    crop = paper_crop((480, 640))
    assert crop.sum() == 380 * 240 and crop[240, 320] and not crop[0, 0]


def test_a_method_that_cannot_run_is_skipped_and_reported(tmp_path, capsys):
    cap, _ = model_capture(step_depth(), sigma=1.0)
    cap.meta["fog"] = "thick"
    rows, _ = evaluate_capture(cap, "c", ["cross", "muraji2019"], Calibration(fog_end=None),
                               Settings())
    skipped = [r for r in rows if r.skipped]
    assert [r.method for r in skipped] == ["muraji2019"] and "frequenc" in skipped[0].skipped
    save_capture(tmp_path / "d" / "c.npz", cap)
    rc = politof(["evaluate", str(tmp_path / "d"), "--out", str(tmp_path / "o"),
                  "--methods", "cross,muraji2019"])
    assert rc == 0
    assert "skipped muraji2019" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown method"):
        evaluate_capture(cap, "c", ["nope"], Calibration(), Settings())
