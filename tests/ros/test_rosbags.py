"""The ROS 2 path for recordings: a bag recorded from the emulated system (raw topics and the
live depth) converted to ROS 2 / MCAP with the ``rosbags`` library's ``rosbags-convert``, as
the README shows, and the depth read back with rosbags' reader and deserializer equals the
ROS 1 bag's, image for image."""
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import Image

from politof_node.ros.conversions import image_array
from politof_node.ros.harness import Collector, Launch

NS = "ros2path"
DEPTH = f"/{NS}/depth/image"


def _convert_tool():
    exe = Path(sys.executable).with_name("rosbags-convert")
    found = exe if exe.exists() else shutil.which("rosbags-convert")
    if found is None:
        pytest.fail("rosbags-convert not installed (requirements-test.txt, tools/setup.sh)")
    return str(found)


@pytest.fixture(scope="module")
def ros1_bag(master, tmp_path_factory):
    bag = tmp_path_factory.mktemp("ros1") / "run.bag"
    depth = Collector(DEPTH, Image, keep=100)
    sysl = Launch(master, "sim.launch", ns=NS, binning=4, mode="pair", cloud="false").start()
    rec = None
    try:
        if not depth.wait(1, 120):
            pytest.fail(f"no depth from sim.launch:\n{sysl.output()[-3000:]}")
        rec = Launch(master, "record.launch", ns=NS, bag=str(bag), extra_topics=DEPTH).start()
        # rosbag record subscribes a moment after it starts: record well beyond that
        n0 = len(depth.msgs)
        if len(depth.wait(n0 + 15, 90)) < n0 + 15:
            pytest.fail("depth stopped while recording")
    finally:
        if rec is not None:
            rec.stop()
        sysl.stop()
        depth.close()
    assert bag.exists(), list(bag.parent.iterdir())
    return bag


def _ros1_depth(bag):
    import rosbag
    with rosbag.Bag(str(bag)) as b:
        return [(m.header.stamp.to_nsec(), m.header.frame_id, m.encoding, image_array(m).copy())
                for _, m, _ in b.read_messages(topics=[DEPTH])]


def _ros2_depth(path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    out = []
    with Reader(path) as reader:
        assert {c.topic for c in reader.connections} >= {DEPTH, f"/{NS}/taps"}
        store = get_typestore(Stores.EMPTY)
        for c in reader.connections:
            # the converted bag carries the message definitions it was recorded with
            store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        conns = [c for c in reader.connections if c.topic == DEPTH]
        for conn, _, raw in reader.messages(connections=conns):
            m = store.deserialize_cdr(raw, conn.msgtype)
            st = m.header.stamp
            data = np.frombuffer(m.data, "<f4" if not m.is_bigendian else ">f4")
            out.append((st.sec * 10**9 + st.nanosec, m.header.frame_id, m.encoding,
                        data.reshape(m.height, m.width)))
    return out


def test_bag_converted_to_ros2_mcap_reads_back_the_same_depth(ros1_bag, tmp_path):
    dst = tmp_path / "run_ros2"
    r = subprocess.run([_convert_tool(), "--src", str(ros1_bag), "--dst", str(dst),
                        "--dst-storage", "mcap"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert list(dst.glob("*.mcap"))
    meta = yaml.safe_load((dst / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    ros1 = _ros1_depth(ros1_bag)
    ros2 = _ros2_depth(dst)
    assert len(ros1) >= 5
    assert len(ros2) == len(ros1)
    for (s1, f1, e1, a1), (s2, f2, e2, a2) in zip(ros1, ros2):
        assert (s1, f1, e1) == (s2, f2, e2) == (s1, f"{NS}_optical_frame", "32FC1")
        assert a2.shape == a1.shape
        assert np.array_equal(a1, a2, equal_nan=True)
        assert a1.tobytes() == a2.tobytes()
    assert any(np.isfinite(a).sum() > 100 for *_, a in ros2)
