"""Malformed PolarTaps into a real processing_node: each is counted by reason on
/diagnostics, nothing crashes, and good frames are processed afterwards."""
import copy
import time

import numpy as np
import rospy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image

from politof_node.msg import PolarTaps
from politof_node.ros.conversions import image_array, image_msg
from politof_node.ros.taps import capture_msgs
from politof_node.sim import World

from politof_node.ros.harness import (Collector, Launch, diagnostic_values,
                                      wait_connections)

NS = "malformed"


def _damaged(good):
    """(reason, message) pairs, one per kind of damage."""
    out = []
    m = copy.deepcopy(good)
    m.taps[2].data = m.taps[2].data[:-7]
    out.append(("wrong_size", m))
    m = copy.deepcopy(good)
    m.taps[0] = image_msg(image_array(m.taps[0]).astype(np.float32), "32FC1", m.header)
    out.append(("encoding", m))
    m = copy.deepcopy(good)
    m.taps = m.taps[:3]
    out.append(("missing_taps", m))
    m = copy.deepcopy(good)
    m.taps = []
    out.append(("missing_taps", m))
    m = copy.deepcopy(good)
    m.angle_commanded_deg = m.angle_measured_deg = float("nan")
    out.append(("unknown_angle", m))
    m = copy.deepcopy(good)
    m.taps[1] = image_msg(np.zeros((10, 12), np.uint16), "mono16", m.header)
    out.append(("inconsistent_shapes", m))
    m = copy.deepcopy(good)
    m.camera_info.width = 999
    out.append(("inconsistent_shapes", m))
    return out


def test_malformed_messages_are_counted_and_survived(master):
    world = World.from_params(scene=0, fog="thick", width=64, height=48, seed=1)
    cap = world.capture()
    diag = Collector("/diagnostics", DiagnosticArray, keep=200,
                     predicate=lambda m: any(f"{NS}/processing" in s.name for s in m.status))
    depth = Collector(f"/{NS}/depth/image", Image, keep=20)
    with Launch(master, "politof.launch", ns=NS, driver="false", cloud="false") as launch:
        pub = rospy.Publisher(f"/{NS}/taps", PolarTaps, queue_size=50)
        assert wait_connections(pub, 1, 60), launch.output()[-2000:]
        good = capture_msgs(cap, rospy.Time.now())
        bad = _damaged(good[0])
        for reason, m in bad:
            pub.publish(m)
            time.sleep(0.15)          # one at a time: the newest-frame-wins slot keeps one
        for m in capture_msgs(cap, rospy.Time.now()):
            pub.publish(m)
            time.sleep(0.15)
        got = depth.wait(1, 20)
        assert got, launch.output()[-3000:]
        want = {}
        for reason, _ in bad:
            want[reason] = want.get(reason, 0) + 1

        def counted(m):
            v = diagnostic_values(m, f"{NS}/processing: malformed messages")
            return v is not None and all(int(v[k]) >= n for k, n in want.items())
        last = diag.wait_for(counted, timeout=10)
        assert last is not None, [diagnostic_values(m, "malformed") for m in diag.msgs[-2:]]
        v = diagnostic_values(last, "malformed messages")
        assert {k: int(v[k]) for k in want} == want
        assert int(v["total"]) == len(bad)
        assert v["_level"] in (0, 1) and "malformed" in v["_message"]
        assert launch.alive()
        # still processing after all that
        d0 = len(depth.msgs)
        for m in capture_msgs(world.capture(), rospy.Time.now()):
            pub.publish(m)
            time.sleep(0.15)
        assert len(depth.wait(d0 + 1, 20)) > d0
        assert np.isfinite(image_array(depth.msgs[-1])).mean() > 0.5
    diag.close()
    depth.close()


def test_unknown_angle_is_named_in_the_last_field(master):
    """The diagnostics' "last" field names an unknown_angle message, as it names every other
    malformed message (that one is refused in the subscriber callback, before decoding)."""
    world = World.from_params(scene=0, fog="thick", width=32, height=24, seed=1)
    ns = "malformed_last"
    diag = Collector("/diagnostics", DiagnosticArray, keep=200,
                     predicate=lambda m: any(f"{ns}/processing" in s.name for s in m.status))
    with Launch(master, "politof.launch", ns=ns, driver="false", cloud="false") as launch:
        pub = rospy.Publisher(f"/{ns}/taps", PolarTaps, queue_size=5)
        assert wait_connections(pub, 1, 60), launch.output()[-2000:]
        m = capture_msgs(world.capture(), rospy.Time.now())[0]
        m.angle_commanded_deg = m.angle_measured_deg = float("nan")    # any finite angle is
        pub.publish(m)                                                  # usable

        def counted(msg):
            v = diagnostic_values(msg, f"{ns}/processing: malformed messages")
            return v is not None and int(v["unknown_angle"]) >= 1
        last = diag.wait_for(counted, timeout=20)
        assert last is not None, launch.output()[-2000:]
        v = diagnostic_values(last, f"{ns}/processing: malformed messages")
        assert v["last"].startswith("unknown_angle: polarizer angle nan deg"), v["last"]
    diag.close()
