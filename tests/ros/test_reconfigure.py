"""Live tuning of the processing node through dynamic_reconfigure's own client, on the
emulated system (sim.launch, 160x120): a new max depth shows in the published depth's valid
pixels from the next frames on; bad values are refused with the old ones kept; the method
can be switched; a confidence threshold drops the low-confidence pixels; a respawned node comes back with the tuned values."""
import os
import signal
import time

import numpy as np
import pytest
import rospy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image

from politof_node.ros.conversions import image_array
from politof_node.ros.harness import Collector, Launch, diagnostic_values

NS = "tune"
NODE = f"/{NS}/processing"


@pytest.fixture(scope="module")
def system(master):
    depth = Collector(f"/{NS}/depth/image", Image, keep=60)
    diag = Collector("/diagnostics", DiagnosticArray, keep=100,
                     predicate=lambda m: diagnostic_values(m, f"{NS}/processing: processing"))
    sysl = Launch(master, "sim.launch", ns=NS, binning=4, mode="pair", cloud="false",
                  respawn="true").start()
    try:
        if not depth.wait(3, 120):
            pytest.fail(f"no depth from sim.launch:\n{sysl.output()[-3000:]}")
        from dynamic_reconfigure.client import Client
        client = Client(NODE, timeout=30)
        yield dict(launch=sysl, depth=depth, diag=diag, client=client, master=master)
    finally:
        sysl.stop()
        depth.close()
        diag.close()


def _frames_after(c, t, n, timeout=60):
    """``n`` messages that arrived after monotonic time ``t``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = [m for m, tm in zip(list(c.msgs), list(c.times)) if tm > t]
        if len(got) >= n:
            return got[:n]
        time.sleep(0.2)
    return []


def test_starts_from_the_node_configuration(system):
    cfg = system["client"].get_configuration(timeout=10)
    assert cfg["method"] == "polarimetric"
    assert cfg["max_depth_m"] == pytest.approx(1.8) and cfg["min_depth_m"] == pytest.approx(0.05)
    assert cfg["backscatter_smoothing_px"] == 3


def test_max_depth_changes_the_valid_pixels_from_the_next_frames(system):
    depth, client = system["depth"], system["client"]
    before = [image_array(m) for m in depth.wait(3, 30)[-3:]]
    valid_before = np.mean([np.isfinite(a).sum() for a in before])
    limit = float(np.nanpercentile(before[-1], 50))         # half the pixels lie beyond
    assert np.nanmax(before[-1]) > limit + 0.05
    t = time.monotonic()
    cfg = client.update_configuration({"max_depth_m": limit})
    assert cfg["max_depth_m"] == pytest.approx(limit)
    assert rospy.get_param(f"{NODE}/max_depth_m") == pytest.approx(limit)
    # the frames in flight may still use the old limit; later ones all use the new one
    after = _frames_after(depth, t, 6)
    assert len(after) == 6, system["launch"].output()[-3000:]
    last = [image_array(m) for m in after[-3:]]
    for a in last:
        assert np.nanmax(a) <= limit + 1e-6
        assert np.isfinite(a).sum() < 0.7 * valid_before


def test_bad_values_are_refused_and_the_old_ones_kept(system):
    depth, client = system["depth"], system["client"]
    old = client.get_configuration(timeout=10)
    cfg = client.update_configuration({"min_depth_m": 1.5, "max_depth_m": 0.5})
    assert (cfg["min_depth_m"], cfg["max_depth_m"]) == (old["min_depth_m"], old["max_depth_m"])
    cfg = client.update_configuration({"method": "no-such-method"})
    assert cfg["method"] == old["method"]
    assert rospy.get_param(f"{NODE}/method") == old["method"]
    # depth keeps flowing with the kept limit
    t = time.monotonic()
    after = _frames_after(depth, t, 3)
    assert len(after) == 3
    assert all(np.nanmax(image_array(m)) <= old["max_depth_m"] + 1e-6 for m in after)


def test_method_switches_live(system):
    depth, diag, client = system["depth"], system["diag"], system["client"]
    t = time.monotonic()
    cfg = client.update_configuration({"method": "cross", "max_depth_m": 1.8})
    assert cfg["method"] == "cross"

    def says_cross(m):
        v = diagnostic_values(m, f"{NS}/processing: processing")
        return v is not None and v["method"] == "cross" and \
            diag.times[diag.msgs.index(m)] > t
    assert diag.wait_for(says_cross, 30) is not None
    assert len(_frames_after(depth, time.monotonic(), 3)) == 3


def _by_stamp(msgs):
    return {m.header.stamp.to_nsec(): m for m in msgs}


def test_min_confidence_drops_the_low_confidence_pixels_live(system):
    """With nobody on confidence/image, a threshold still drops exactly the flagged pixels:
    NaN in depth/image, 0 in depth/image_raw."""
    from politof_node.estimator import LOW_CONFIDENCE
    depth, client = system["depth"], system["client"]
    flags = Collector(f"/{NS}/flags/image", Image, keep=60)
    raw = Collector(f"/{NS}/depth/image_raw", Image, keep=60)
    conf = Collector(f"/{NS}/confidence/image", Image, keep=5)
    try:
        c = image_array(conf.wait(1, 60)[-1])
        conf.close()
        before = [image_array(m) for m in depth.wait(3, 30)[-3:]]
        thr = float(np.median(c[np.isfinite(before[-1])]))      # about half the valid pixels
        assert 0 < thr < 1
        t = time.monotonic()
        cfg = client.update_configuration({"min_confidence": thr})
        assert cfg["min_confidence"] == pytest.approx(thr)
        assert rospy.get_param(f"{NODE}/min_confidence") == pytest.approx(thr)
        after = _frames_after(depth, t, 6)
        assert len(after) == 6, system["launch"].output()[-3000:]
        fl, rw = _by_stamp(flags.wait(1, 30)), _by_stamp(raw.wait(1, 30))
        checked = 0
        for m in after[-3:]:
            k = m.header.stamp.to_nsec()
            if k not in fl or k not in rw:
                continue
            d, low = image_array(m), (image_array(fl[k]) & LOW_CONFIDENCE) != 0
            assert np.all(np.isnan(d[low])) and np.all(image_array(rw[k])[low] == 0)
            assert 0 < np.count_nonzero(low) and np.isfinite(d).sum() < 0.8 * np.mean(
                [np.isfinite(a).sum() for a in before])
            checked += 1
        assert checked > 0
        cfg = client.update_configuration({"min_confidence": 0.0})
        assert cfg["min_confidence"] == 0.0
    finally:
        flags.close()
        raw.close()
        conf.close()


def test_a_respawned_node_keeps_the_tuned_values(system):
    from dynamic_reconfigure.client import Client
    master, depth = system["master"], system["depth"]
    limit = float(np.nanpercentile(image_array(depth.msgs[-1]), 50))
    cfg = system["client"].update_configuration({"max_depth_m": limit})
    assert cfg["max_depth_m"] == pytest.approx(limit) and cfg["method"] == "cross"
    old = master.node_pid(NODE)
    os.kill(old, signal.SIGKILL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and master.node_pid(NODE) in (None, old):
        time.sleep(0.5)
    assert master.node_pid(NODE) not in (None, old), system["launch"].output()[-3000:]
    t = time.monotonic()
    cfg = Client(NODE, timeout=30).get_configuration(timeout=10)
    assert cfg["max_depth_m"] == pytest.approx(limit) and cfg["method"] == "cross"
    after = _frames_after(depth, t, 3, timeout=120)
    assert len(after) == 3, system["launch"].output()[-3000:]
    assert all(np.nanmax(image_array(m)) <= limit + 1e-6 for m in after)


def test_a_new_launch_starts_from_the_files_not_the_tuned_values(system):
    from dynamic_reconfigure.client import Client
    cfg = system["client"].update_configuration({"max_depth_m": 1.0})
    assert cfg["max_depth_m"] == pytest.approx(1.0)
    system["launch"].stop()
    again = Launch(system["master"], "sim.launch", ns=NS, binning=4, mode="pair",
                   cloud="false").start()
    try:
        t = time.monotonic()
        assert _frames_after(system["depth"], t, 1, timeout=120), again.output()[-3000:]
        cfg = Client(NODE, timeout=30).get_configuration(timeout=10)
        assert cfg["max_depth_m"] == pytest.approx(1.8) and cfg["method"] == "polarimetric"
    finally:
        again.stop()


def test_a_wrongly_typed_tuning_parameter_stops_the_node_with_one_error(master):
    import subprocess
    import sys
    from pathlib import Path
    exe = Path(__file__).resolve().parents[2] / "scripts" / "processing_node"
    r = subprocess.run([sys.executable, str(exe), "__ns:=badtune",
                        "__name:=processing", "_max_depth_m:=far"], env=master.env,
                       capture_output=True, text=True, timeout=120)
    out = r.stdout + r.stderr
    assert r.returncode == 2, out[-3000:]
    assert "max_depth_m: 'far' is not a number" in out
    assert "Traceback" not in out
