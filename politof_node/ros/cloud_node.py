"""cloud_node: the organized depth cloud in, a filtered cloud for navigation out (open3d).

Per cloud: finite points only, then (each optional) a voxel-grid downsampling, statistical
outlier removal and normal estimation, all by open3d. The intensity field rides along as the
first colour channel, so the voxel grid averages it with the coordinates. The output keeps the
input's header (stamp and optical frame id) and is unorganized (height 1), fields x, y, z,
intensity (+ normal_x, normal_y, normal_z with normals on) float32. Newest-frame-wins between
callback and worker: a slow filter drops stale clouds. The pure part is :func:`filter_cloud`.

Parameters (private, ``~name``):
  ``voxel_size_m`` (float, 0.01)         voxel edge [m]; 0 disables downsampling
  ``outlier_neighbors`` (int, 20)        neighbours for statistical outlier removal; 0 disables
  ``outlier_std_ratio`` (float, 2.0)     points further than mean + ratio * std are removed
  ``normals`` (bool, false)              estimate normals (oriented towards the camera)
  ``normal_radius_m`` (float, 0.05)      search radius for normals [m]
  ``normal_max_neighbors`` (int, 30)     at most this many neighbours per normal
  ``min_points`` (int, 10)               fewer finite points: publish the cloud unfiltered
  ``fast_receive`` (bool, true)          read each cloud with one socket read
                                         (politof_node.ros.socket_patch)
  ``omp_threads`` (int, 1)               threads of open3d's OpenMP loops (``OMP_NUM_THREADS``,
                                         set before open3d is imported, unless the
                                         environment sets it): one keeps the filter on one
                                         core, so that its bursts (and OpenMP's spinning
                                         waits) never take every core from the depth path;
                                         0: open3d's default, every core
  ``nice`` (int, 10)                     added to the node's scheduling niceness at start
                                         (``os.nice``): on a machine with few cores the
                                         filter, which runs as often as the CPU lets it
                                         (newest cloud wins), then yields to the driver and
                                         the processing node, whose depth must not gap; it
                                         still takes every idle cycle. 0: unchanged

Subscribes:
  ``depth/points`` (sensor_msgs/PointCloud2)   organized cloud of processing_node

Publishes:
  ``points_filtered`` (sensor_msgs/PointCloud2)  the filtered cloud, the input's header
  ``/diagnostics`` (diagnostic_msgs/DiagnosticArray)  rate, points in/out, filter time

Services:
  ``save_cloud`` (politof_node/SaveCloud)  save the newest filtered cloud as .pcd or .ply
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple

import numpy as np

from .diagnostics import OK, WARN, RateMeter, Window, start_updater


@dataclass
class CloudNodeConfig:
    """The node's parameters (see the module docstring)."""

    voxel_size_m: float = 0.01
    outlier_neighbors: int = 20
    outlier_std_ratio: float = 2.0
    normals: bool = False
    normal_radius_m: float = 0.05
    normal_max_neighbors: int = 30
    min_points: int = 10
    fast_receive: bool = True
    omp_threads: int = 1
    nice: int = 10


def filter_cloud(xyz: np.ndarray, intensity: Optional[np.ndarray], cfg: CloudNodeConfig):
    """Filter points (N, 3) [m] with per-point ``intensity`` (N,) (NaN rows are dropped).

    Returns ``(points (M, 3) float32, intensity (M,) float32, normals (M, 3) float32 or
    None, pcd)`` with ``pcd`` the open3d PointCloud (intensity in colour channel 0).
    """
    import open3d as o3d
    xyz = np.asarray(xyz, dtype=np.float64)
    ok = np.all(np.isfinite(xyz), axis=1)
    xyz = xyz[ok]
    inten = (np.zeros(len(xyz)) if intensity is None
             else np.nan_to_num(np.asarray(intensity, np.float64)[ok]))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    col = np.zeros((len(xyz), 3))
    col[:, 0] = inten
    pcd.colors = o3d.utility.Vector3dVector(col)
    if len(xyz) >= cfg.min_points:
        if cfg.voxel_size_m > 0:
            pcd = pcd.voxel_down_sample(cfg.voxel_size_m)
        if cfg.outlier_neighbors > 0 and len(pcd.points) > cfg.outlier_neighbors:
            pcd, _ = pcd.remove_statistical_outlier(nb_neighbors=cfg.outlier_neighbors,
                                                    std_ratio=cfg.outlier_std_ratio)
        if cfg.normals and len(pcd.points) >= 3:
            pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
                radius=cfg.normal_radius_m, max_nn=cfg.normal_max_neighbors))
            # the camera sits at the origin of the optical frame: normals face it
            pcd.orient_normals_towards_camera_location(np.zeros(3))
    pts = np.asarray(pcd.points, dtype=np.float32)
    out_i = np.asarray(pcd.colors, dtype=np.float32)[:, 0] if pcd.has_colors() else \
        np.zeros(len(pts), np.float32)
    nrm = np.asarray(pcd.normals, dtype=np.float32) if pcd.has_normals() else None
    return pts, out_i, nrm, pcd


def save_pcd(pcd, path: str, binary: bool = True) -> Tuple[int, Path]:
    """Write an open3d cloud to ``path`` (.pcd or .ply); the intensity is kept in the
    colour channels scaled to [0, 1] (PCD/PLY colours), so viewers show it as grey."""
    import open3d as o3d
    p = Path(path).expanduser()
    if p.suffix.lower() not in (".pcd", ".ply"):
        raise ValueError(f"{path}: the file name must end in .pcd or .ply")
    p.parent.mkdir(parents=True, exist_ok=True)
    out = o3d.geometry.PointCloud(pcd)
    if out.has_colors():
        c = np.asarray(out.colors)[:, 0]
        hi = float(np.max(c)) if c.size else 0.0
        g = np.clip(c / hi, 0, 1) if hi > 0 else np.zeros_like(c)
        out.colors = o3d.utility.Vector3dVector(np.repeat(g[:, None], 3, axis=1))
    if not o3d.io.write_point_cloud(str(p), out, write_ascii=not binary):
        raise IOError(f"{p}: open3d could not write the cloud")
    return len(out.points), p.resolve()


class CloudNode:
    """Subscriber, worker thread, publisher and save service around :func:`filter_cloud`."""

    def __init__(self, cfg: CloudNodeConfig):
        import rospy
        import diagnostic_updater
        from sensor_msgs.msg import PointCloud2
        from politof_node.srv import SaveCloud
        from .latest import LatestSlots

        self.cfg = cfg
        self.slots = LatestSlots(["cloud"])
        self.rate = RateMeter()
        self.ftime = Window()
        self.n_in = self.n_out = 0
        self.errors = 0
        self._latest = None                 # (open3d cloud, header)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.pub = rospy.Publisher("points_filtered", PointCloud2, queue_size=2)
        self.srv = rospy.Service("save_cloud", SaveCloud, self._on_save)
        self.updater = diagnostic_updater.Updater()
        self.updater.setHardwareID("politof cloud filter")
        self.updater.add("cloud filter", self._diag)
        threading.Thread(target=self._work, name="cloud", daemon=True).start()
        start_updater(self.updater, self._stop)
        from .conversions import RECV_BUFF_SIZE
        self.sub = rospy.Subscriber("depth/points", PointCloud2,
                                    lambda m: self.slots.put("cloud", m), queue_size=2,
                                    buff_size=RECV_BUFF_SIZE, tcp_nodelay=True)
        rospy.on_shutdown(self._shutdown)

    def _work(self) -> None:
        import rospy
        from .conversions import cloud_array, cloud_msg
        while not self._stop.is_set():
            got = self.slots.get(timeout=0.2)
            if got is None:
                continue
            msg = got[1]
            t0 = time.monotonic()
            try:
                names = [f.name for f in msg.fields]
                fields = ["x", "y", "z"] + (["intensity"] if "intensity" in names else [])
                a = cloud_array(msg, fields)
                pts, inten, nrm, pcd = filter_cloud(a[:, :3], a[:, 3] if a.shape[1] > 3 else None,
                                                    self.cfg)
                extra = None if nrm is None else {"normal_x": nrm[:, 0], "normal_y": nrm[:, 1],
                                                  "normal_z": nrm[:, 2]}
                with self._lock:
                    self._latest = (pcd, msg.header)
                if self.pub.get_num_connections():
                    self.pub.publish(cloud_msg(pts, inten, msg.header, extra))
                self.n_in, self.n_out = int(np.count_nonzero(np.isfinite(a[:, 2]))), len(pts)
                self.rate.tick()
                self.ftime.add(time.monotonic() - t0)
            except Exception as e:  # a malformed cloud must not stop the node
                self.errors += 1
                rospy.logwarn_throttle(5.0, f"cloud_node: {type(e).__name__}: {e}")

    def _on_save(self, req):
        from politof_node.srv import SaveCloudResponse
        with self._lock:
            latest = self._latest
        if latest is None:
            return SaveCloudResponse(success=False, message="no cloud received yet",
                                     n_points=0, path="")
        try:
            n, p = save_pcd(latest[0], req.path, binary=req.binary)
        except (ValueError, IOError, OSError) as e:
            return SaveCloudResponse(success=False, message=str(e), n_points=0, path="")
        return SaveCloudResponse(success=True, message=f"saved {n} points (stamp "
                                 f"{latest[1].stamp.to_sec():.6f}, frame {latest[1].frame_id})",
                                 n_points=n, path=str(p))


    def _diag(self, stat):
        r = self.rate.rate_hz()
        stat.summary(OK if self.rate.total else WARN,
                     "filtering" if self.rate.total else "no cloud received yet")
        stat.add("rate [Hz]", f"{r:.2f}")
        stat.add("points in (finite)", str(self.n_in))
        stat.add("points out", str(self.n_out))
        stat.add("filter p50 [ms]", f"{1000 * self.ftime.percentile(50):.1f}")
        stat.add("filter p99 [ms]", f"{1000 * self.ftime.percentile(99):.1f}")
        stat.add("dropped clouds", str(self.slots.dropped["cloud"]))
        stat.add("errors", str(self.errors))
        return stat

    def _shutdown(self) -> None:
        self._stop.set()
        self.slots.close()


def main(argv=None) -> int:
    import rospy
    from ..config import ConfigError
    from .params import config_from_params
    rospy.init_node("cloud_node", argv=argv)
    try:
        cfg = config_from_params(CloudNodeConfig)
    except ConfigError as e:
        rospy.logfatal(f"cloud_node: {e}")
        return 2
    if cfg.fast_receive:
        from . import socket_patch
        socket_patch.install()
    import os
    if cfg.omp_threads > 0:
        os.environ.setdefault("OMP_NUM_THREADS", str(int(cfg.omp_threads)))
    if cfg.nice:
        try:
            os.nice(int(cfg.nice))
        except OSError as e:
            rospy.logwarn(f"cloud_node: nice {cfg.nice}: {e}")
    CloudNode(cfg)
    rospy.spin()
    return 0
