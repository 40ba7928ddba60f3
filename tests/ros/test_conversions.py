"""Message conversions and PolarTaps checks, without a ROS graph (generated messages only)."""

import numpy as np
import pytest
import rospy
from std_msgs.msg import Header

from politof_node.camera_info import camera_info_yaml
from politof_node.ros.conversions import (OPTICAL_FROM_LINK_QUATERNION, MalformedImage, camera_info_from_yaml, cloud_array, cloud_msg, depth_images, image_array, image_msg, quaternion_matrix)
from politof_node.ros.params import config_from_mapping
from politof_node.ros.taps import MalformedTaps, capture_msgs, decode_taps, tap_order_from_shifts
from politof_node.config import ConfigError
from politof_node.sim import World


def _hdr():
    return Header(stamp=rospy.Time(12, 345), frame_id="cam_optical_frame")


def test_image_roundtrip_and_bytes():
    a = (np.arange(12, dtype=np.uint16) * 300).reshape(3, 4)
    m = image_msg(a, "mono16", _hdr())
    assert (m.height, m.width, m.step, m.is_bigendian) == (3, 4, 8, 0)
    assert m.data[:4] == bytes([0, 0, 0x2C, 0x01])          # 0, 300 little-endian
    assert np.array_equal(image_array(m), a)
    m.is_bigendian = 1
    m.data = a.astype(">u2").tobytes()
    assert np.array_equal(image_array(m), a)


def test_image_checks_name_the_reason():
    m = image_msg(np.zeros((3, 4), np.uint16), "16UC1", _hdr())
    m.data = m.data[:-2]
    with pytest.raises(MalformedImage) as e:
        image_array(m)
    assert e.value.reason == "wrong_size"
    m = image_msg(np.zeros((3, 4), np.float32), "32FC1", _hdr())
    with pytest.raises(MalformedImage) as e:
        image_array(m, ("mono16", "16UC1"))
    assert e.value.reason == "encoding"


def test_depth_pair_rep118():
    d = np.array([[0.5, np.nan], [1.2344, 70.0]], np.float32)
    d32, d16 = depth_images(d, _hdr())
    assert (d32.encoding, d16.encoding) == ("32FC1", "16UC1")
    assert d32.header is d16.header
    mm = image_array(d16)
    assert mm.tolist() == [[500, 0], [1234, 0]]              # NaN and out of range: 0
    m = image_array(d32)
    assert np.isnan(m[0, 1]) and m[0, 0] == np.float32(0.5)


def test_organized_cloud_layout():
    pts = np.random.default_rng(0).normal(size=(3, 5, 3)).astype(np.float32)
    pts[1, 2] = np.nan
    inten = np.arange(15, dtype=np.float32).reshape(3, 5)
    m = cloud_msg(pts, inten, _hdr())
    assert (m.height, m.width, m.point_step, m.row_step) == (3, 5, 16, 80)
    assert [(f.name, f.offset, f.datatype, f.count) for f in m.fields] == \
        [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("intensity", 12, 7, 1)]
    assert m.is_dense is False and len(m.data) == 3 * 80
    back = cloud_array(m, ("x", "y", "z", "intensity"))
    assert np.array_equal(back[:, :3], pts.reshape(-1, 3), equal_nan=True)
    assert np.array_equal(back[:, 3], inten.ravel())


def test_camera_info_scaling_keeps_pixel_centre_rays():
    ci = camera_info_from_yaml(camera_info_yaml(np.array([[600, 0, 319.5], [0, 600, 239.5],
                                                           [0, 0, 1.0]]), None, 640, 480),
                               160, 120)
    K = np.asarray(ci.K).reshape(3, 3)
    assert (ci.width, ci.height) == (160, 120)
    assert np.allclose(K, [[150, 0, 79.5], [0, 150, 59.5], [0, 0, 1]])
    assert np.allclose(np.asarray(ci.P).reshape(3, 4)[:, :3], K)


def test_rep103_optical_rotation():
    R = quaternion_matrix(OPTICAL_FROM_LINK_QUATERNION)
    # optical z (forward) is link x, optical x (right) is link -y, optical y (down) is link -z
    assert np.allclose(R @ [0, 0, 1], [1, 0, 0])
    assert np.allclose(R @ [1, 0, 0], [0, -1, 0])
    assert np.allclose(R @ [0, 1, 0], [0, 0, -1])


def test_tap_order_from_reference_shifts():
    assert tap_order_from_shifts([0, 90, 180, 270]) == [0, 1, 2, 3]
    assert tap_order_from_shifts([0, 180, 270, 90]) == [0, 3, 1, 2]     # MLX75027 reset order
    with pytest.raises(MalformedTaps):
        tap_order_from_shifts([0, 90, 90, 270])


@pytest.fixture(scope="module")
def sim_msgs():
    cap = World.from_params(width=32, height=24).capture()
    return cap, capture_msgs(cap, rospy.Time(100, 0))


def test_decode_taps_lossless(sim_msgs):
    cap, msgs = sim_msgs
    d = [decode_taps(m) for m in msgs]
    assert [x.kind for x in d] == ["cross", "parallel"]
    assert np.array_equal(d[0].taps.astype(np.float32), cap.taps[0])
    assert np.array_equal(d[1].ambient.astype(np.float32), cap.ambient[1])
    assert np.allclose(d[0].K, cap.K)


@pytest.mark.parametrize("damage,reason", [
    (lambda m: m.taps.pop(), "missing_taps"),
    (lambda m: setattr(m.taps[1], "data", m.taps[1].data[:-10]), "wrong_size"),
    (lambda m: setattr(m.taps[2], "encoding", "rgb8"), "encoding"),
    (lambda m: setattr(m, "angle_measured_deg", 45.0), "unknown_angle"),
    (lambda m: setattr(m, "ambient", image_msg(np.zeros((5, 5), np.uint16), "mono16")),
     "inconsistent_shapes"),
    (lambda m: setattr(m, "phase_shifts_deg", [0.0, 0.0, 180.0, 270.0]), "phase_shifts"),
    (lambda m: setattr(m, "fmod_hz", 0.0), "frequency"),
    (lambda m: setattr(m.camera_info, "K", [0.0] * 9), "camera_info"),
])
def test_decode_taps_rejects(sim_msgs, damage, reason):
    import copy
    m = copy.deepcopy(sim_msgs[1][0])
    damage(m)
    with pytest.raises(MalformedTaps) as e:
        decode_taps(m)
    assert e.value.reason == reason


def test_params_coerce_and_refuse_unknown():
    from politof_node.ros.processing_node import ProcessingNodeConfig
    c = config_from_mapping(ProcessingNodeConfig, {"max_pair_gap_s": 3, "queue_size": "7",
                                                   "publish_without_state": "true",
                                                   "diagnostic_period": 2})
    assert c.max_pair_gap_s == 3.0 and c.queue_size == 7 and c.publish_without_state is True
    with pytest.raises(ConfigError, match="mehtod"):
        config_from_mapping(ProcessingNodeConfig, {"mehtod": "cross"})
    with pytest.raises(ConfigError, match="queue_size"):
        config_from_mapping(ProcessingNodeConfig, {"queue_size": 1.5})


def test_driver_config_adds_the_ros_side_to_the_rig_checks():
    # the rig's own checks are tested without ROS in tests/test_rig.py
    from politof_node.ros.driver_node import DriverConfig
    with pytest.raises(ConfigError, match="mode"):
        DriverConfig(mode="burst")
    with pytest.raises(ConfigError, match="source_offset_m"):
        DriverConfig(source_offset_m=[0.04, 0.0])
    c = config_from_mapping(DriverConfig, {"binning": "2", "publish_tf": "false",
                                           "camera_name": "cam"})
    assert c.sensor_config().binning == 2 and c.publish_tf is False
    assert c.optical_frame == "cam_optical_frame" and c.joint == "cam_polarizer_joint"


def test_depth_cloud_equals_geometry_points():
    from politof_node.config import FogStart
    from politof_node.geometry import Geometry
    from politof_node.ros.conversions import depth_cloud_msg
    g = Geometry(np.array([[50.0, 0, 15.5], [0, 50.0, 11.5], [0, 0, 1]]), (24, 32),
                 [-0.04, 0, 0], 80e6, FogStart())
    d = np.random.default_rng(1).uniform(0.3, 1.5, (24, 32)).astype(np.float32)
    d[3, 4] = np.nan
    a = np.ones_like(d)
    m1 = depth_cloud_msg(d, g.xn[..., 0].astype(np.float32), g.xn[..., 1].astype(np.float32),
                         a, _hdr())
    m2 = cloud_msg(g.points(d), a, _hdr())
    # the same points to float32 rounding (geometry.points multiplies in float64)
    p1, p2 = (cloud_array(m, ("x", "y", "z", "intensity")) for m in (m1, m2))
    assert np.allclose(p1, p2, rtol=1e-6, atol=0, equal_nan=True)
    assert np.array_equal(np.isnan(p1), np.isnan(p2))
    assert (m1.height, m1.width, m1.row_step, m1.fields) == (m2.height, m2.width, m2.row_step,
                                                             m2.fields)
    assert m1.is_dense is False


def test_payload_cloud_is_the_plain_message_on_the_wire():
    import io
    from sensor_msgs.msg import PointCloud2
    from politof_node import kernels
    from politof_node.ros.conversions import depth_cloud_msg
    rng = np.random.default_rng(2)
    d = rng.uniform(0.3, 1.5, (24, 32)).astype(np.float32)
    d[5, 6] = np.nan
    xz, yz, a = (rng.normal(size=(24, 32)).astype(np.float32) for _ in range(3))
    m = depth_cloud_msg(d, xz, yz, a, _hdr())
    plain = PointCloud2(header=m.header, height=m.height, width=m.width, fields=m.fields,
                        is_bigendian=m.is_bigendian, point_step=m.point_step,
                        row_step=m.row_step, data=bytes(m.data), is_dense=m.is_dense)
    b1, b2 = io.BytesIO(), io.BytesIO()
    m.serialize(b1)
    plain.serialize(b2)
    assert b1.getvalue() == b2.getvalue() and len(m.data) == 24 * 32 * 16
    # and it deserializes as a PointCloud2 with these points
    back = PointCloud2().deserialize(b1.getvalue())
    assert back.data == m.data and back.is_dense is False
    # the kernel writes what the numpy expressions write
    buf = np.empty((24, 32, 4), "<f4")
    np.multiply(d, xz, out=buf[..., 0])
    np.multiply(d, yz, out=buf[..., 1])
    buf[..., 2] = d
    buf[..., 3] = a
    assert kernels.ENABLED and bytes(m.data) == buf.tobytes()
    assert isinstance(m, PointCloud2) and m._type == "sensor_msgs/PointCloud2"
