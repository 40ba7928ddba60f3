#!/usr/bin/env python3
"""The floor of ROS 1 transport for a VGA point cloud: a prebuilt 640x480 x 16-byte
PointCloud2 (4.9 MB) published at 30 Hz from one process to a subscriber in another under a
private roscore, nothing else running; latency stamp -> last byte received, and the
subscriber's CPU per message, for several ``buff_size`` values of the subscriber.

    python bench/bench_transport.py                      # 64 KiB, 2, 4, 8, 64 MiB
    python bench/bench_transport.py --buff 4194304 --messages 600

First the same bytes through a plain loopback socket (the kernel's floor, no ROS), then
rospy with its own receive path and with ``politof_node.ros.socket_patch``'s single read. This
is what ``politof_node.ros.conversions.RECV_BUFF_SIZE`` was chosen on, and the part of the
processing node's latency to points that no change to the node can remove.
"""
from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import politof_node.ros  # noqa: E402,F401  (the generated messages' path)
from politof_node.ros.harness import RosMaster, init_test_node  # noqa: E402


def publish(n: int, rate: float) -> int:
    import rospy
    from sensor_msgs.msg import PointCloud2
    from politof_node.ros.conversions import POINT_FIELDS_XYZI
    rospy.init_node("transport_publisher", disable_signals=True)
    m = PointCloud2(height=480, width=640, fields=POINT_FIELDS_XYZI, point_step=16,
                    row_step=16 * 640, data=bytes(640 * 480 * 16), is_dense=True)
    pub = rospy.Publisher("/transport", PointCloud2, queue_size=2, tcp_nodelay=True)
    while pub.get_num_connections() < 1:
        time.sleep(0.05)
    time.sleep(0.5)
    c0 = time.process_time()
    for _ in range(n):
        m.header.stamp = rospy.Time.now()
        pub.publish(m)
        time.sleep(1.0 / rate)
    print(json.dumps(dict(cpu_ms=1000 * (time.process_time() - c0) / n)), flush=True)
    time.sleep(1.0)
    return 0


def raw_loopback(n_bytes: int, n: int, rate: float) -> None:
    """The kernel's own floor: the same bytes through a plain loopback TCP socket between two
    processes (sendall, one recv_into(MSG_WAITALL)), no ROS, no Python copies."""
    import os
    import socket
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    pid = os.fork()
    if pid == 0:                                     # the sender
        c = socket.create_connection(srv.getsockname())
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        data = bytes(n_bytes)
        for _ in range(n):
            c.sendall(struct.pack("<d", time.time()))
            c.sendall(data)
            time.sleep(1.0 / rate)
        os._exit(0)
    s, _ = srv.accept()
    buf = bytearray(n_bytes)
    mv = memoryview(buf)
    lat = []
    c0 = time.process_time()
    for _ in range(n):
        (t0,) = struct.unpack("<d", s.recv(8, socket.MSG_WAITALL))
        got = 0
        while got < n_bytes:
            got += s.recv_into(mv[got:], n_bytes - got, socket.MSG_WAITALL)
        lat.append(time.time() - t0)
    cpu = 1000 * (time.process_time() - c0) / n
    os.waitpid(pid, 0)
    l = np.array(lat[20:]) * 1000
    print(f"raw loopback TCP, {n_bytes / 1e6:.1f} MB: latency p50 {np.percentile(l, 50):.1f} ms, "
          f"p99 {np.percentile(l, 99):.1f} ms; receiver CPU {cpu:.1f} ms per message", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--buff", type=int, action="append", help="subscriber buff_size [bytes]")
    p.add_argument("--messages", type=int, default=300)
    p.add_argument("--rate", type=float, default=30.0)
    p.add_argument("--receive", choices=("rospy", "fast", "both"), default="both",
                   help="the subscriber's receive path: rospy's own, or "
                        "politof_node.ros.socket_patch's single read (default: both, in turn)")
    p.add_argument("--role", default="bench", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.role == "publish":
        return publish(a.messages, a.rate)
    raw_loopback(640 * 480 * 16, a.messages, a.rate)
    sizes = a.buff or [1 << 16, 1 << 21, 1 << 22, 1 << 23, 1 << 26]
    with RosMaster() as master:
        init_test_node(master, "transport")
        import rospy
        from politof_node.ros import socket_patch
        paths = ("rospy", "fast") if a.receive == "both" else (a.receive,)
        for path, bs in [(p_, b_) for p_ in paths for b_ in sizes]:
            if path == "fast":
                socket_patch.install()
            else:
                socket_patch.uninstall()
            lat = []

            def cb(msg, lat=lat):
                _, s, ns = struct.unpack_from("<3I", msg._buff, 0)
                lat.append(time.time() - (s + 1e-9 * ns))

            sub = rospy.Subscriber("/transport", rospy.AnyMsg, cb, queue_size=5,
                                   buff_size=bs, tcp_nodelay=True)
            c0 = time.process_time()
            r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--role",
                                "publish", "--messages", str(a.messages), "--rate",
                                str(a.rate)], env=master.env, capture_output=True, text=True)
            cpu = 1000 * (time.process_time() - c0) / max(len(lat), 1)
            sub.unregister()
            time.sleep(0.5)
            pub = json.loads(r.stdout.strip().splitlines()[-1]) if r.stdout.strip() else {}
            l = np.array(lat[20:]) * 1000
            print(f"{path:5s} receive, buff_size {bs:>9d}: {len(lat)} received, latency p50 "
                  f"{np.percentile(l, 50):.1f} ms, p99 {np.percentile(l, 99):.1f} ms; "
                  f"subscriber CPU {cpu:.1f} ms, publisher CPU "
                  f"{pub.get('cpu_ms', float('nan')):.1f} ms per message", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
