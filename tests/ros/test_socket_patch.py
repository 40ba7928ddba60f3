"""The single-read receive path (politof_node.ros.socket_patch) against rospy's own: the same
messages, byte for byte, whatever the sizes and however the bytes arrive."""
import io
import socket
import struct
import threading
import time

import numpy as np
import pytest
import rospy
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from politof_node.ros import socket_patch
from politof_node.ros.conversions import image_msg


@pytest.fixture
def fast():
    socket_patch.install()
    yield
    socket_patch.uninstall()


def _frame(msg) -> bytes:
    b = io.BytesIO()
    msg.serialize(b)
    body = b.getvalue()
    return struct.pack("<I", len(body)) + body


def _img(n_px: int, seed: int, stamp=(3, 4)) -> Image:
    a = np.random.default_rng(seed).integers(0, 65535, size=(1, n_px), dtype=np.uint16)
    return image_msg(a, "16UC1", Header(stamp=rospy.Time(*stamp), frame_id="cam"))


def _receive(proto, chunks, pause_s=0.0):
    """Feed ``chunks`` through a socket pair into rospy's receive loop (TCPROSTransport's
    receive_once logic: buffer what recv returns, call read_messages when >= 4 bytes)."""
    from rospy.impl.tcpros_base import recv_buff
    a, b = socket.socketpair()

    def send():
        for c in chunks:
            a.sendall(c)
            time.sleep(pause_s)
        a.close()

    t = threading.Thread(target=send)
    t.start()
    buf, out = io.BytesIO(), []
    try:
        while True:
            if buf.tell() >= 4:
                proto.read_messages(buf, out, b)
            try:
                recv_buff(b, buf, proto.buff_size)
            except Exception:       # TransportTerminated once the sender closed
                break
        if buf.tell() >= 4:
            proto.read_messages(buf, out, b)
    finally:
        t.join()
        b.close()
    return out, buf.tell()


def _proto(cls=Image, queue_size=None):
    from rospy.impl.tcpros_pubsub import TCPROSSub
    return TCPROSSub("/t", cls, queue_size=queue_size, buff_size=65536)


@pytest.mark.parametrize("pause_s", [0.0, 0.002])
def test_large_messages_arrive_whole_and_equal(fast, pause_s):
    msgs = [_img(1_500_000, 1), _img(10, 2), _img(400_000, 3), _img(40_000, 4)]
    wire = b"".join(_frame(m) for m in msgs)
    # cut the stream at awkward places: inside a length, just after one, mid-payload
    cuts = [2, 4, 5, 70_000, 3_000_001, len(wire) - 7]
    chunks = [wire[i:j] for i, j in zip([0] + cuts, cuts + [len(wire)])]
    out, left = _receive(_proto(), chunks, pause_s)
    assert left == 0
    assert [_frame(m) for m in out] == [_frame(m) for m in msgs]
    assert all(type(m.data) is bytes for m in out)        # as rospy delivers them


def test_any_msg_keeps_the_serialized_bytes(fast):
    msgs = [_img(300_000, 5), _img(3, 6)]
    out, _ = _receive(_proto(rospy.AnyMsg), [b"".join(_frame(m) for m in msgs)])
    assert [bytes(m._buff) for m in out] == [_frame(m)[4:] for m in msgs]


def test_the_same_as_rospys_own_path():
    msgs = [_img(700_000, 7), _img(5, 8), _img(700_000, 9)]
    wire = b"".join(_frame(m) for m in msgs)
    chunks = [wire[i:i + 50_000] for i in range(0, len(wire), 50_000)]
    ref, _ = _receive(_proto(queue_size=5), chunks)
    socket_patch.install()
    try:
        got, _ = _receive(_proto(queue_size=5), chunks)
    finally:
        socket_patch.uninstall()
    assert [_frame(m) for m in got] == [_frame(m) for m in ref] == [_frame(m) for m in msgs]


def test_a_sender_that_stops_mid_message_ends_the_connection(fast):
    from rospy.impl.tcpros_base import TransportTerminated
    wire = _frame(_img(200_000, 10))
    a, b = socket.socketpair()
    a.sendall(wire[:100_000])
    a.close()
    buf = io.BytesIO()
    buf.write(b.recv(1000))
    with pytest.raises(TransportTerminated):
        _proto().read_messages(buf, [], b)
    b.close()


def test_install_is_undone_and_refuses_a_changed_rospy(monkeypatch):
    from rospy.impl.tcpros_base import TCPROSTransportProtocol
    from rospy.impl.tcpros_pubsub import TCPROSSub
    assert socket_patch.install() and socket_patch.installed()
    assert TCPROSSub.read_messages is socket_patch._fast_read_messages
    socket_patch.uninstall()
    assert not socket_patch.installed()
    assert TCPROSSub.read_messages is TCPROSTransportProtocol.read_messages
    monkeypatch.setattr(TCPROSSub, "read_messages", lambda *a: None, raising=False)
    assert socket_patch.install() is False and not socket_patch.installed()


def test_through_a_real_roscore(master, fast):
    got, done = [], threading.Event()
    sent = [_img(614_400, 20 + i, stamp=(5, i)) for i in range(4)]

    def cb(m):
        got.append(m)
        if len(got) == len(sent):
            done.set()

    sub = rospy.Subscriber("/transport_test", Image, cb, queue_size=10, buff_size=1 << 22)
    pub = rospy.Publisher("/transport_test", Image, queue_size=10)
    try:
        deadline = time.monotonic() + 10
        while pub.get_num_connections() < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        for m in sent:
            pub.publish(m)
            time.sleep(0.05)
        assert done.wait(10), f"{len(got)} of {len(sent)} received"
    finally:
        sub.unregister()
        pub.unregister()
    assert [m.data for m in got] == [m.data for m in sent]
    assert [m.header.stamp for m in got] == [m.header.stamp for m in sent]
