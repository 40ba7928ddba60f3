"""The processing node's timing log and its garbage-collector freeze, in a real node."""
import time

import numpy as np
import rospy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image

from politof_node.msg import PolarTaps
from politof_node.ros.harness import Collector, Launch, diagnostic_values, wait_connections
from politof_node.ros.processing_node import TIMING_HEADER
from politof_node.ros.taps import capture_msgs
from politof_node.sim import World

NS = "timing"


def test_timing_log_and_gc_freeze(master, tmp_path):
    from pathlib import Path
    cfg = yaml.safe_load((Path(__file__).resolve().parents[2] / "config"
                          / "processing_node.yaml").read_text())
    log = tmp_path / "timing.csv"
    cfg.update(timing_log=str(log), freeze_gc_after_frames=3)
    cfg_path = tmp_path / "processing_node.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    cap = World.from_params(scene=0, fog="thick", width=64, height=48, seed=2).capture()
    depth = Collector(f"/{NS}/depth/image", Image, keep=50)
    diag = Collector("/diagnostics", DiagnosticArray, keep=200,
                     predicate=lambda m: any(f"{NS}/processing" in s.name for s in m.status))
    with Launch(master, "politof.launch", ns=NS, driver="false", cloud="false",
                processing_node_config=str(cfg_path)) as launch:
        pub = rospy.Publisher(f"/{NS}/taps", PolarTaps, queue_size=50)
        assert wait_connections(pub, 1, 60), launch.output()[-2000:]
        t0 = rospy.Time.now()
        # pairs until four depth frames have come out: the node's newest-frame-wins slot may
        # drop a cross frame that arrives while the first state is computed (a loaded machine)
        for k in range(16):
            for m in capture_msgs(cap, t0 + rospy.Duration(0.5 * k), seq_id=2 * k):
                m.header.stamp = rospy.Time.now()
                pub.publish(m)
                time.sleep(0.2)
            if len(depth.wait(4, 2.0)) >= 4:
                break
        assert len(depth.wait(4, 30)) >= 4, launch.output()[-3000:]

        def frozen(m):
            v = diagnostic_values(m, f"{NS}/processing: processing")
            return v is not None and int(v["gc frozen objects"]) > 0
        assert diag.wait_for(frozen, timeout=10) is not None, launch.output()[-2000:]
    lines = log.read_text().splitlines()
    assert lines[0] == TIMING_HEADER
    rows = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    assert len(rows) == len(depth.msgs) >= 4
    # each frame's timeline runs forward: stamp <= callback <= ... <= published
    assert np.all(np.diff(rows[:, 1:], axis=1) >= 0), rows
    stamps = {m.header.stamp.to_sec() for m in depth.msgs}
    assert {round(s, 6) for s in rows[:, 1]} == {round(s, 6) for s in stamps}


def test_warm_up_before_subscribing_and_lost_taps_counted(master):
    """The node warms up (and freezes the garbage collector) before it subscribes, so the
    freeze is there before any frame; taps whose seq_id skips numbers are counted as lost
    before the node (rospy's queues drop without a word)."""
    cap = World.from_params(scene=0, fog="thick", width=64, height=48, seed=2).capture()
    depth = Collector(f"/{NS}/depth/image", Image, keep=50)
    diag = Collector("/diagnostics", DiagnosticArray, keep=200,
                     predicate=lambda m: any(f"{NS}/processing" in s.name for s in m.status))
    with Launch(master, "politof.launch", ns=NS, driver="false", cloud="false") as launch:
        pub = rospy.Publisher(f"/{NS}/taps", PolarTaps, queue_size=50)
        assert wait_connections(pub, 1, 60), launch.output()[-2000:]

        def has(key, test):
            def fn(m):
                v = diagnostic_values(m, f"{NS}/processing: processing")
                return v is not None and key in v and test(v[key])
            return diag.wait_for(fn, timeout=15) is not None
        assert has("gc frozen objects", lambda v: int(v) > 0)       # before any taps came
        assert "warmed up in" in launch.output()
        t0 = rospy.Time.now()
        # seq ids 0, 1 then 5, 6, 7, 8: three lost between them
        for k, seq in enumerate((0, 4, 7)):
            for m in capture_msgs(cap, t0 + rospy.Duration(0.5 * k), seq_id=seq):
                m.header.stamp = rospy.Time.now()
                if seq == 4:
                    m.seq_id += 1
                pub.publish(m)
                time.sleep(0.2)
        assert len(depth.wait(2, 30)) >= 2, launch.output()[-3000:]
        assert has("lost before the node (seq_id gaps)", lambda v: v == "3"), \
            launch.output()[-2000:]
    seen = {v.get("lost before the node (seq_id gaps)") for v in (
        diagnostic_values(m, f"{NS}/processing: processing") for m in diag.msgs) if v}
    assert seen <= {"0", "3"}, seen
