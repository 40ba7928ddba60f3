"""The whole system on emulated hardware, headless, for a set time; then a summary.

Starts a private roscore, ``sim.launch`` (driver with the emulated K10CR1 and MLX75027 on one
simulated world, processing, cloud filter) and ``record.launch`` (a bag of the raw topics),
listens to the outputs for ``--seconds``, stops everything and writes to ``--out``:

By default it runs the robot's schedule: ``continuous`` mode at the real stage speed
(``--time-scale 1``: a move to parallel and back takes 2 x 9 s, during which frames keep
coming with their interpolated angles) with a parallel refresh every 30 s; ``--mode sweep``
turns the stage without stopping and refits the state from the angles seen.

- ``summary.md`` / ``summary.json``: the depth rate and the longest gap between consecutive
  depth frames (on arrival and by header stamp, the largest of each listed), where each of
  the ten largest arrival gaps began (the driver's and the processing node's ``timing_log``,
  ``timing.csv`` and ``driver_timing.csv`` in ``--out``, joined by seq_id: the stage that
  took longest over its median, or where missing frames were lost), each node's CPU time
  (``/proc/<pid>/stat``) per depth frame with the load average, depth accuracy of the live
  depth against the simulator's ground truth split by the polarizer angle of each frame (from the driver's
  joint_states, which carry each capture's header) and by whether the stage was moving, and
  overall (RMSE, relative error, coverage; median over the sampled frames),
  next to the core evaluation of the same world (``run_method`` on a capture of it: the
  estimator and plain cross-polarized ToF), rates (taps, depth, filtered cloud), processing
  latency, the scattering state over time, and the list of files;
- ``depth_color.png`` (depth colour map with its error against ground truth),
  ``cloud_open3d.png`` (the filtered point cloud rendered off screen by open3d; if open3d's
  renderer is unavailable, by matplotlib, and the summary says so), ``rviz.png`` (what rviz
  with rviz/politof.rviz shows, when rviz and xvfb are installed), ``cloud.ply``;
- ``politof.bag``: the recorded raw topics (replay with ``roslaunch politof_node
  replay.launch bag:=...``).

    python -m politof_node.ros.main_job --seconds 60 --out out/system
    tools/run_system.sh --seconds 60          (sets up the workspace first)
    tools/main.sh --scene corridor --fog vis15 --binning 4 --seconds 30   (an open scene)

An open scene (``--scene corridor`` or ``road``; fog by visibility: clear, vis15, vis8, vis4)
runs with a calibration whose fog starts at the camera's window and has no back wall
(``calibration_open.yaml`` in ``--out``), and the summary adds what the range needs: the
share of object pixels beyond one 80 MHz wrap (1.87 m), whose direct return stands above 3
sigma of the tap noise, and the live depth's error by range bin. ``--frequencies`` makes the
driver capture a frequency set (PolarTaps frequency_index / frequency_count); the processing
node descatters each frame at its own frequency.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def _harness():
    from . import harness
    return harness


#: polarizer angle classes of the accuracy table: (label, |angle - 90| mod 180 bounds [deg])
ANGLE_CLASSES = (("cross (90 +- 1 deg)", 0.0, 1.0), ("75-105 deg", 1.0, 15.0),
                 ("45-75, 105-135 deg", 15.0, 45.0), ("0-45, 135-180 deg", 45.0, 90.01))


def angle_class(angle_deg: float) -> str:
    """The :data:`ANGLE_CLASSES` label of a polarizer angle."""
    off = abs((float(angle_deg) - 90.0 + 90.0) % 180.0 - 90.0)
    for label, lo, hi in ANGLE_CLASSES:
        if lo <= off < hi:
            return label
    return "unknown"


def longest_gap_s(times, t0: float, t1: float) -> float:
    """The longest interval between consecutive times within [t0, t1] [s] (including from
    t0 to the first and from the last to t1; t1 - t0 without any)."""
    t = np.sort(np.asarray([x for x in times if t0 <= x <= t1], np.float64))
    return float(np.max(np.diff(np.concatenate([[t0], t, [t1]]))))


def _unplug_stage(seconds: float) -> None:
    """Pull the emulated stage's cable for ``seconds`` (the driver's ~sim_fault)."""
    import rospy
    from politof_node import srv
    fault = rospy.ServiceProxy("/camera/driver/sim_fault", srv.SimFault)
    fault.wait_for_service(10)
    r = fault("stage", "unplug", float(seconds))
    print(f"[main job] stage unplugged for {seconds:g} s: {r.message}", flush=True)


def _descendants(pid: int) -> List[int]:
    """``pid`` and every process below it (from /proc's parent links)."""
    import os
    kids: Dict[int, List[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    st = f.read()
                ppid = int(st[st.rindex(")") + 2:].split()[1])
            except (OSError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(kids.get(p, []))
    return out


#: the processes of the system by a part of their command line (roslaunch's __name)
NODE_NAMES = (("driver", "__name:=driver"), ("processing", "__name:=processing"),
              ("cloud", "__name:=cloud"), ("rosbag record", "record"))


def process_cpu_s(root_pids) -> Dict[str, float]:
    """CPU time (user + system) [s] so far of the system's nodes below ``root_pids``, by
    :data:`NODE_NAMES` (from /proc/<pid>/stat: every thread of the process, load-independent;
    a process that ended is missing)."""
    import os
    tick = os.sysconf("SC_CLK_TCK")
    out: Dict[str, float] = {}
    for root in root_pids:
        for p in _descendants(root):
            try:
                with open(f"/proc/{p}/cmdline", "rb") as f:
                    cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
                with open(f"/proc/{p}/stat") as f:
                    st = f.read()
            except OSError:
                continue
            name = next((n for n, key in NODE_NAMES if key in cmd), None)
            if name is None or (name == "rosbag record" and "rosbag" not in cmd):
                continue
            fields = st[st.rindex(")") + 2:].split()
            out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def _load_average() -> List[float]:
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def _largest_stamp_gaps(timeline, n: int = 5):
    """The ``n`` largest gaps between consecutive capture stamps of a timeline (arrival,
    stamp, angle), in stamp order: (gap [ms], stamp [s], arrival before [s], arrival after
    [s], angle before, angle after)."""
    if len(timeline) < 2:
        return []
    tl = sorted(timeline, key=lambda x: x[1])
    st = np.array([x[1] for x in tl])
    d = np.diff(st)
    idx = np.argsort(d)[::-1][:n]
    return [(round(1000 * float(d[i]), 1), float(st[i]), tl[i][0], tl[i + 1][0], tl[i][2],
             tl[i + 1][2]) for i in idx]


#: the stages of a depth frame's way, from the processing node's timing_log and the
#: listener's arrival: (name, from column, to column)
GAP_STAGES = (("capture to last phase received (sensor read-out, emulated bridge, driver's "
               "reads)", "stamp", "received"),
              ("driver: received to taps published", "received", "drv_published"),
              ("taps published to received (transport, rospy)", "drv_published", "callback"),
              ("waiting for the worker", "callback", "worker"),
              ("decode + compute", "worker", "computed"),
              ("depth image built and published", "computed", "depth_published"),
              ("published to received (transport, listener)", "depth_published", "arrival"))


def read_timing_log(path: Path, driver_path: Optional[Path] = None) -> Dict[float, dict]:
    """The processing node's ``timing_log`` by header stamp (rounded to the microsecond),
    each row joined by seq_id with the driver's ``timing_log`` (its columns ``received`` and
    ``drv_published``) when there is one."""
    drv: Dict[int, dict] = {}
    if driver_path is not None:
        for r in _csv_rows(driver_path):
            drv[int(r["seq_id"])] = r
    rows: Dict[float, dict] = {}
    for r in _csv_rows(path):
        d = drv.get(int(r["seq_id"]))
        if d is not None:
            r["received"], r["drv_published"] = d["received"], d["published"]
        rows[round(r["stamp"], 6)] = r
    return rows


def _csv_rows(path: Path) -> List[dict]:
    """The rows of a timing CSV as floats (malformed and partial lines skipped)."""
    rows: List[dict] = []
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return rows
    if not lines:
        return rows
    head = lines[0].split(",")
    for ln in lines[1:]:
        v = ln.split(",")
        if len(v) != len(head):
            continue
        try:
            rows.append({k: float(x) for k, x in zip(head, v)})
        except ValueError:
            continue
    return rows


def explain_gaps(gaps, timing: Dict[float, dict], arrivals: Dict[float, float],
                 frame_period_s: float) -> List[dict]:
    """Where each gap between arrivals began: for the frame after the gap, how much longer
    than their medians (over every frame of the log) its stages took [ms], the largest of them
    named as the cause, unless frame periods were missing between the capture stamps (frames
    not captured, or dropped before depth), which then is the cause. ``gaps``: (gap [ms],
    stamp before, stamp after, arrival after [s]); ``arrivals``: stamp (rounded to the
    microsecond) -> arrival [s] of every depth frame."""
    if not timing:
        return []
    rows = [dict(r, arrival=arrivals[k]) for k, r in timing.items() if k in arrivals]
    if not rows:
        return []
    stages = [(n, a, b) for n, a, b in GAP_STAGES if a in rows[0] and b in rows[0]]
    med = {name: float(np.nanmedian([r[b] - r[a] for r in rows if a in r and b in r]))
           for name, a, b in stages}
    out = []
    for gap_ms, s_before, s_after, arr_after in gaps:
        r = timing.get(round(s_after, 6))
        stamp_gap_ms = 1000 * (s_after - s_before)
        e = dict(gap_ms=gap_ms, stamp_gap_ms=round(stamp_gap_ms, 1),
                 missing_frames=max(int(round(stamp_gap_ms / 1000 / frame_period_s)) - 1, 0))
        if r is not None:
            r = dict(r, arrival=arr_after)
            e["excess_ms"] = {name: round(1000 * (r[b] - r[a] - med[name]), 1)
                              for name, a, b in stages if a in r and b in r}
            worst = max(e["excess_ms"], key=e["excess_ms"].get)
            e["cause"] = f"{worst}: +{e['excess_ms'][worst]:.0f} ms"
            rb = timing.get(round(s_before, 6))
            if e["missing_frames"] and stamp_gap_ms >= 0.8 * gap_ms:
                e["cause"] = f"{e['missing_frames']} frame periods missing between the stamps"
                if rb is not None:
                    # consecutive sequence ids: the driver never published the frames between
                    # (the sensor's stream or the bridge's FIFO lost them); a jump: the driver
                    # published them and the processing node dropped them (newest wins)
                    skipped = int(r["seq_id"] - rb["seq_id"]) - 1
                    e["skipped_seq_ids"] = skipped
                    e["cause"] += (f": {skipped} taps published by the driver, dropped by "
                                   "the processing node (newest frame wins)" if skipped > 0
                                   else ": never published by the driver (not captured, or "
                                        "lost between sensor and driver)")
        else:
            e["cause"] = "frame not in the timing log"
        out.append(e)
    return out


def _largest_gaps(timeline, n: int = 5):
    """The ``n`` largest gaps between consecutive arrivals of a timeline (arrival, stamp,
    angle): (gap [ms], arrival [s], angle before, angle after)."""
    if len(timeline) < 2:
        return []
    arr = np.array([x[0] for x in timeline])
    d = np.diff(arr)
    idx = np.argsort(d)[::-1][:n]
    return [(round(1000 * float(d[i]), 1), float(arr[i]), timeline[i][2], timeline[i + 1][2])
            for i in idx]


class _Scorer:
    """Scores sampled depth frames against ground truth in a thread of its own, so that no
    frame is held longer than its scoring: (stamp, metrics) per frame. With ``keep_depths``
    the first ``keep_depths`` depth images [m] are kept too (``depths``, for the open
    scenes' range figures)."""

    def __init__(self, gt, keep_depths: int = 0):
        import queue
        self.gt = gt
        self.keep_depths = int(keep_depths)
        self.depths: List = []
        self.q: "queue.Queue" = queue.Queue(maxsize=8)
        self.results: List = []
        self.dropped = 0
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def put(self, m) -> None:
        import queue
        try:
            self.q.put_nowait(m)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        from ..evaluate import depth_metrics
        from .conversions import image_array
        while True:
            m = self.q.get()
            if m is None:
                return
            d = image_array(m).astype(np.float64)
            self.results.append((m.header.stamp.to_sec(), depth_metrics(d, self.gt)))
            if len(self.depths) < self.keep_depths:
                self.depths.append(d)

    def close(self) -> List:
        self.q.put(None)
        self._t.join(60)
        return list(self.results)


class _Listener:
    """Keeps what the summary needs without holding every VGA frame: arrival times, the
    newest message, and every ``keep_every``-th message."""

    def __init__(self, topic, msg_type, keep_every: int = 0, keep_max: int = 200):
        import rospy
        self.times: List[float] = []
        self.stamps: List[float] = []
        self.last = None
        self.kept: List = []
        self.keep_every = keep_every
        self.keep_max = keep_max
        self.keep_period_s = 0.0
        self.on_kept = None             # instead of keeping: hand the message over
        self._last_kept = -1e18
        self._lock = threading.Lock()
        from .conversions import RECV_BUFF_SIZE
        self.sub = rospy.Subscriber(topic, msg_type, self._cb, queue_size=5,
                                    buff_size=RECV_BUFF_SIZE, tcp_nodelay=True)

    def _cb(self, m):
        with self._lock:
            self.times.append(time.time())
            st = getattr(m, "header", None)
            self.stamps.append(st.stamp.to_sec() if st is not None else float("nan"))
            self.last = m
            due = (self.keep_every and (len(self.times) - 1) % self.keep_every == 0) or \
                (self.keep_period_s and self.times[-1] - self._last_kept >= self.keep_period_s)
            if due and self.on_kept is not None:
                self.on_kept(m)
                self._last_kept = self.times[-1]
            elif due and len(self.kept) < self.keep_max:
                self.kept.append(m)
                self._last_kept = self.times[-1]

    def rate_hz(self, t0: float, t1: float) -> float:
        with self._lock:
            t = np.array(self.times)
        t = t[(t >= t0) & (t <= t1)]
        return float((t.size - 1) / (t[-1] - t[0])) if t.size > 1 else 0.0


def depth_color_figure(depth, gt, path: Path, title: str) -> None:
    """Depth colour map and its error against ground truth, side by side (matplotlib)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    ok = np.isfinite(depth)
    lo, hi = (np.percentile(depth[ok], [1, 99]) if ok.any() else (0, 1))
    im = ax[0].imshow(np.where(ok, depth, np.nan), cmap="turbo", vmin=lo, vmax=hi)
    ax[0].set_title("depth/image [m]")
    fig.colorbar(im, ax=ax[0], shrink=0.85)
    err = (depth - gt) * 100
    im = ax[1].imshow(err, cmap="RdBu_r", vmin=-10, vmax=10)
    ax[1].set_title("depth - ground truth [cm]")
    fig.colorbar(im, ax=ax[1], shrink=0.85)
    for a in ax:
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render_cloud_open3d(ply: Path, png: Path, width: int = 960, height: int = 720) -> None:
    """Render a cloud off screen with open3d's renderer (Filament; runs on Mesa's software
    Vulkan, no GPU). Colours by depth. Raises on failure."""
    import open3d as o3d
    pcd = o3d.io.read_point_cloud(str(ply))
    pts = np.asarray(pcd.points)
    if len(pts) == 0:
        raise RuntimeError("empty cloud")
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib import cm
    z = pts[:, 2]
    zn = (z - np.percentile(z, 1)) / max(np.ptp(np.percentile(z, [1, 99])), 1e-6)
    # Filament treats vertex colours as linear and writes sRGB: pre-linearise the colour map
    pcd.colors = o3d.utility.Vector3dVector(cm.turbo(np.clip(zn, 0, 1))[:, :3] ** 2.2)
    r = o3d.visualization.rendering.OffscreenRenderer(width, height)
    mat = o3d.visualization.rendering.MaterialRecord()
    mat.shader = "defaultUnlit"
    mat.point_size = 3.0
    r.scene.set_background([0.1, 0.1, 0.12, 1.0])
    r.scene.add_geometry("cloud", pcd, mat)
    c = np.median(pts, axis=0)
    # from in front of the scene, above and to the right of the camera (rviz/politof.rviz's
    # view), at the scene's centre (optical frame: y down, so "up" is -y)
    eye = c + np.array([0.55, -0.45, -1.1])
    r.setup_camera(40.0, c, eye, [0.0, -1.0, 0.0])
    img = r.render_to_image()
    o3d.io.write_image(str(png), img)


def render_cloud_matplotlib(ply: Path, png: Path) -> None:
    """Fallback: a 3-D scatter of (a subsample of) the cloud."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..geometry import read_ply
    pts = read_ply(ply)[:, :3]
    if len(pts) > 30000:
        pts = pts[np.random.default_rng(0).choice(len(pts), 30000, replace=False)]
    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(pts[:, 0], pts[:, 2], -pts[:, 1], c=pts[:, 2], cmap="turbo", s=0.5)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_zlabel("-y [m]")
    fig.savefig(png, dpi=110)
    plt.close(fig)


def _rviz_screenshot(master, out: Path, wait_s: float) -> Optional[subprocess.Popen]:
    """Start rviz with view.launch on a virtual screen; after ``wait_s`` an ImageMagick
    ``import`` writes the screen to out/rviz.png. Returns the process (None if unavailable)."""
    if not (shutil.which("xvfb-run") and shutil.which("rviz") and shutil.which("import")):
        return None
    script = (f"roslaunch politof_node view.launch & sleep {wait_s:.0f}; "
              f"import -window root {out / 'rviz.png'}; kill %1; wait")
    return subprocess.Popen(["xvfb-run", "-a", "-s", "-screen 0 1280x800x24", "bash", "-c",
                             script], env=master.env, stdout=open(out / "rviz.log", "wb"),
                            stderr=subprocess.STDOUT, start_new_session=True)


def run(args) -> dict:
    import rospy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image, JointState, PointCloud2
    from politof_node.msg import ScatteringState
    from ..config import load_calibration, load_settings
    from ..evaluate import depth_metrics
    from ..geometry import write_ply
    from ..methods import run_method
    from ..sim import World
    from .conversions import cloud_array, image_array

    h = _harness()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "politof.bag"
    if bag.exists():
        bag.unlink()
    W, H = 640 // args.binning, 480 // args.binning
    from ..sim.geometry import make_scene
    open_scene = make_scene(args.scene).open_fog
    if args.fog is None:
        args.fog = "vis15" if open_scene else "thick"
    master = h.RosMaster(out / "ros_home").start()
    h.init_test_node(master, "politof_main_job")
    launches = []
    res: Dict = dict(scene=args.scene, fog=args.fog, width=W, height=H, mode=args.mode,
                     seconds=args.seconds, method=args.method, time_scale=args.time_scale,
                     parallel_every_s=args.parallel_every_s, record=args.record)
    world = World.from_params(scene=args.scene, fog=args.fog, width=W, height=H, seed=0)
    gt = world.depth_gt
    scorer = _Scorer(gt, keep_depths=64 if open_scene else 0)
    try:
        L_depth = _Listener("/camera/depth/image", Image)
        L_depth.keep_period_s = args.sample_period_s
        L_depth.on_kept = scorer.put
        angles: Dict[float, float] = {}          # capture stamp -> polarizer angle [deg]

        joint_arrivals: List = []               # (arrival [s], polarizer angle [deg])

        def on_joint(m):
            if m.position:
                angles[m.header.stamp.to_sec()] = float(np.degrees(m.position[0]))
                joint_arrivals.append((time.time(), float(np.degrees(m.position[0]))))
        rospy.Subscriber("/camera/joint_states", JointState, on_joint, queue_size=100)
        L_points = _Listener("/camera/depth/points", PointCloud2)
        L_filt = _Listener("/camera/points_filtered", PointCloud2)
        L_state = _Listener("/camera/scattering_state", ScatteringState, keep_every=1,
                            keep_max=100000)
        diags: Dict[str, dict] = {}

        def on_diag(m):
            for s in m.status:
                diags[s.name] = dict({kv.key: kv.value for kv in s.values},
                                     _level=int(s.level if not isinstance(s.level, bytes)
                                                else s.level[0]), _message=s.message)
        rospy.Subscriber("/diagnostics", DiagnosticArray, on_diag, queue_size=50)
        if args.record:
            rec = h.Launch(master, "record.launch", ns="camera", bag=str(bag)).start()
            launches.append(rec)
            time.sleep(1.0)
        extra = {}
        if args.frequencies:
            extra.update(fmod_hz=0.0, frequencies_hz="[" + ", ".join(
                f"{f:.1f}" for f in args.frequencies) + "]")
        if open_scene:
            extra["calibration"] = str(_open_calibration(out, world, args.frequencies))
            if args.frequencies:
                extra["processing"] = str(_open_processing(out, args.frequencies))
        timing_csv = out / "timing.csv"
        if timing_csv.exists():
            timing_csv.unlink()
        extra["timing_log"] = str(timing_csv)
        driver_csv = out / "driver_timing.csv"
        if driver_csv.exists():
            driver_csv.unlink()
        extra["driver_timing_log"] = str(driver_csv)
        system = h.Launch(master, "sim.launch", ns="camera", scene=args.scene, fog=args.fog,
                          binning=args.binning, mode=args.mode, method=args.method,
                          parallel_every_s=args.parallel_every_s,
                          time_scale=args.time_scale, **extra).start()
        launches.append(system)
        print(f"[main job] sim.launch {W}x{H}, {args.fog} fog, scene {args.scene}, "
              f"{args.mode} mode, stage time_scale {args.time_scale:g}; waiting for the "
              f"first depth image ...", flush=True)
        deadline = time.monotonic() + 180
        while not L_depth.times:
            if time.monotonic() > deadline or not system.alive():
                raise RuntimeError("no depth from sim.launch:\n" + system.output()[-3000:])
            time.sleep(0.2)
        import gc
        gc.collect()
        gc.freeze()                 # the listener's start-up objects: no long full collections
        t0 = time.time()
        roots = [L.proc.pid for L in launches if L.proc is not None]
        cpu0, pc0 = process_cpu_s(roots), time.process_time()
        print(f"[main job] running for {args.seconds:g} s"
              + (f" (recording {bag.name})" if args.record else " (not recording)") + " ...",
              flush=True)
        rv = _rviz_screenshot(master, out, min(args.seconds, 25)) if args.rviz else None
        unplug = list(args.unplug_stage) if args.unplug_stage else None
        stage_diag: List = []
        while time.time() - t0 < args.seconds:
            if not system.alive():
                raise RuntimeError("sim.launch exited:\n" + system.output()[-3000:])
            if unplug and time.time() - t0 >= unplug[0]:
                _unplug_stage(unplug[1])
                res["stage_unplugged_s"] = [round(time.time() - t0, 2),
                                            round(time.time() - t0 + unplug[1], 2)]
                unplug = None
            v = next((dict(x, _t=round(time.time() - t0, 1)) for n, x in diags.items()
                      if "driver: stage" in n), None)
            if v is not None and res.get("stage_unplugged_s"):
                stage_diag.append((v["_t"], v["_level"], v.get("lost for [s]", ""),
                                   v["_message"][:80]))
            time.sleep(0.5)
        res["stage_diagnostics"] = stage_diag[::4]
        t1 = time.time()
        cpu1, pc1 = process_cpu_s(roots), time.process_time()
        res["load_average"] = _load_average()
        res["cpu_s"] = {k: cpu1[k] - cpu0[k] for k in cpu1 if k in cpu0}
        res["cpu_s"]["main job (listeners, scoring)"] = pc1 - pc0
        if rv is not None:
            try:
                rv.wait(max(5.0, 40 - args.seconds))
            except subprocess.TimeoutExpired:
                h._end_group(rv)
        last_depth, last_points, last_filt = L_depth.last, L_points.last, L_filt.last
        states = list(L_state.kept)
        res["rates_hz"] = dict(depth=L_depth.rate_hz(t0, t1), points=L_points.rate_hz(t0, t1),
                               filtered_cloud=L_filt.rate_hz(t0, t1),
                               scattering_state=L_state.rate_hz(t0, t1))
        res["diagnostics"] = diags
        res["longest_gap_ms"] = 1000 * longest_gap_s(L_depth.times, t0, t1)
        # where the longest gap is: from the run's start to its first depth frame, between
        # two depth frames, or from the last one to the run's end (depth stopped)
        res["gap_edges_ms"] = gap_edges_ms(L_depth.times, t0, t1)
        # and what the stage did meanwhile: the share of joint_states that arrived in the
        # longest gap with the polarizer off cross (the parallel refresh's moves)
        res["longest_gap_off_cross"] = off_cross_share(
            joint_arrivals, *longest_gap_interval(L_depth.times, t0, t1))
        pairs = [(s, t) for s, t in zip(L_depth.stamps, L_depth.times) if t0 <= t <= t1]
        st = sorted(s for s, _ in pairs)
        res["longest_stamp_gap_ms"] = (1000 * float(np.max(np.diff(st))) if len(st) > 1
                                       else float("nan"))
        res["depth_frames_in_run"] = len(st)
        res["depth_angles"] = [angles.get(s, float("nan")) for s in st]
        # the timeline of the run: (arrival - t0, stamp - first stamp, polarizer angle)
        s0 = st[0] if st else 0.0
        res["timeline"] = [(round(t - t0, 4), round(s - s0, 4),
                            round(angles.get(s, float("nan")), 2)) for s, t in pairs]
        res["largest_gaps"] = _largest_gaps(res["timeline"])
        res["largest_stamp_gaps"] = _largest_stamp_gaps(res["timeline"])
        # the ten largest arrival gaps, explained from the processing node's timing log
        by_arr = sorted(pairs, key=lambda x: x[1])
        d_arr = np.diff([t for _, t in by_arr])
        big = [(round(1000 * float(d_arr[i]), 1), by_arr[i][0], by_arr[i + 1][0],
                by_arr[i + 1][1]) for i in np.argsort(d_arr)[::-1][:10]] if len(d_arr) else []
        timing = read_timing_log(timing_csv, driver_csv)
        arrivals = {round(s_, 6): t for s_, t in pairs}
        res["gap_causes"] = [dict(e, at_s=round(b[3] - t0, 2)) for e, b in
                             zip(explain_gaps(big, timing, arrivals, 1 / 30.0), big)]
        # taps published in the run, from the driver's timing log (its diagnostics' rate is
        # of the last seconds only)
        n_taps = sum(1 for r in _csv_rows(driver_csv) if t0 <= r["publishing"] <= t1)
        res["taps_in_run"] = n_taps
        res["taps_rate_hz"] = n_taps / max(t1 - t0, 1e-9)
        res["cpu_ms_per_depth_frame"] = {k: 1000 * v / max(len(st), 1)
                                         for k, v in res["cpu_s"].items()}
        res["cpu_share_of_a_core"] = {k: v / max(t1 - t0, 1e-9) for k, v in res["cpu_s"].items()}
    finally:
        for L in reversed(launches):
            L.stop()
        master.stop()

    # -- accuracy against ground truth and the core evaluation of the same world ----------
    scored = scorer.close()
    live = [m for _, m in scored]
    by_class: Dict[str, List] = {}
    for stamp, m in scored:
        a = angles.get(stamp, float("nan"))
        by_class.setdefault(angle_class(a) if np.isfinite(a) else "unknown", []).append(m)
    counts: Dict[str, int] = {}
    for a in res.pop("depth_angles", []):
        k = angle_class(a) if np.isfinite(a) else "unknown"
        counts[k] = counts.get(k, 0) + 1
    cal = load_calibration(str(_open_calibration(out, world, args.frequencies))
                           if open_scene else None)
    st = load_settings(str(_open_processing(out, args.frequencies))
                       if open_scene and args.frequencies else None)
    # the core runs the method the system ran (and its baseline without descattering) on a
    # capture of the same world, with the node's calibration and settings
    core_names, fmod = core_methods(args.method, args.frequencies)
    core = {name: [] for name in core_names}
    core_depths: Dict[str, List] = {name: [] for name in core_names}
    for _ in range(2):
        cap = world.capture(fmod_hz=fmod)
        for name in core:
            d = run_method(name, cap, cal, st).depth
            core[name].append(depth_metrics(d, gt))
            core_depths[name].append(d)
    if open_scene:
        res["range"] = range_figures(world, scorer.depths)
        res["range_core"] = {name: range_figures(world, ds) for name, ds in core_depths.items()}

    def med(ms, k):
        return float(np.median([getattr(m, k) for m in ms])) if ms else float("nan")
    res["accuracy"] = {
        "live (ROS, emulated devices)": {k: med(live, k) for k in ("rmse_cm", "rel_error",
                                                                    "std_cm", "coverage")},
    }
    for name, label in zip(core_names, (f"core {core_names[0]} (run_method)",
                                        f"core {core_names[1]}, no descattering")):
        res["accuracy"][label] = {k: med(core[name], k) for k in ("rmse_cm", "rel_error",
                                                                   "std_cm", "coverage")}
    res["accuracy_by_angle"] = {
        k: dict({q: med(v, q) for q in ("rmse_cm", "rel_error", "std_cm", "coverage")},
                scored=len(v), frames=counts.get(k, 0))
        for k, v in sorted(by_class.items())}
    res["depth_frames_by_angle"] = counts
    res["scoring_dropped"] = scorer.dropped
    res["frames_scored"] = len(live)
    res["depth_frames_received"] = len(L_depth.times)
    sig = [s.sigma for s in states]
    res["scattering_state"] = dict(n=len(states), sigma_median=float(np.median(sig)) if sig else
                                   float("nan"), sigma_min=float(np.min(sig)) if sig else
                                   float("nan"), sigma_max=float(np.max(sig)) if sig else
                                   float("nan"),
                                   valid_fraction_median=float(np.median(
                                       [s.valid_fraction for s in states])) if states else
                                   float("nan"))

    # -- pictures ---------------------------------------------------------------------------
    files = [bag.name] if bag.exists() else []
    if last_depth is not None:
        depth_color_figure(image_array(last_depth), gt, out / "depth_color.png",
                           f"scene {args.scene}, {args.fog} fog, live depth via ROS")
        files.append("depth_color.png")
    cloud_src = last_filt if last_filt is not None else last_points
    res["cloud_render"] = "none"
    if cloud_src is not None:
        xyz = cloud_array(cloud_src, ("x", "y", "z"))
        n = write_ply(out / "cloud.ply", xyz.reshape(-1, 3))
        res["cloud_points"] = n
        files.append("cloud.ply")
        r = subprocess.run([sys.executable, "-m", "politof_node.ros.main_job", "--render-cloud",
                            str(out / "cloud.ply"), str(out / "cloud_open3d.png")],
                           capture_output=True, text=True, timeout=180)
        if r.returncode == 0 and (out / "cloud_open3d.png").exists():
            res["cloud_render"] = "open3d OffscreenRenderer (Filament on Mesa's software Vulkan)"
            files.append("cloud_open3d.png")
        else:
            render_cloud_matplotlib(out / "cloud.ply", out / "cloud_matplotlib.png")
            res["cloud_render"] = ("matplotlib (open3d's off-screen renderer failed: "
                                   + (r.stderr.strip().splitlines() or ["?"])[-1] + ")")
            files.append("cloud_matplotlib.png")
    if (out / "rviz.png").exists():
        files.append("rviz.png")
    res["files"] = files
    res["bag_mb"] = round(bag.stat().st_size / 1e6, 1) if bag.exists() else 0.0
    (out / "summary.json").write_text(json.dumps(res, indent=1, default=str))
    (out / "summary.md").write_text(summary_markdown(res))
    return res


def _open_calibration(out: Path, world=None, frequencies=None) -> Path:
    """The package's calibration with the open scenes' fog: from the camera's window on, no
    back wall (``fog_end`` null), the near-field constants of the emulated rig (the
    defaults of ``config.NearField``: the rig's emission profile and polarizer leak, water
    fog's phase function; docs/RANGE.md "The near field") and, for a frequency set, k0 per
    frequency (``k0_by_fmod``, the emulated sensor's demodulation contrast: the 0.71 of
    80 MHz at 60 and 50 MHz left backscatter in the descattered phasors, phantoms at 4-8 m),
    written to ``out/calibration_open.yaml``."""
    import dataclasses
    from ..calibration.common import render_updates
    from ..config import DEFAULT_CALIBRATION, NearField
    from ..sim.fog import WINDOW_Z_M
    p = out / "calibration_open.yaml"
    updates = {"fog_start": {"kind": "plane", "value_m": WINDOW_Z_M},
               "fog_end": None, "nearfield": dataclasses.asdict(NearField())}
    if world is not None and frequencies:
        updates["k0_by_fmod"] = {int(round(f / 1e6)): float(world.sensor.k0(f))
                                 for f in frequencies}
    p.write_text(render_updates(Path(DEFAULT_CALIBRATION).read_text(), updates))
    return p


#: the open scenes' depth range [m] with a frequency set (bench/bench_range.py's): the
#: chamber's max_depth_m (1.8 m) made every pixel beyond one 80 MHz wrap invalid
OPEN_MAX_DEPTH_M = 14.0
#: the open scenes' amplitude floor [DN] with a frequency set (bench_range.py's): the
#: unwrapping's noise test decides below the chamber's 4 DN
OPEN_MIN_AMPLITUDE_DN = 2.0


def open_processing_updates(frequencies) -> dict:
    """The estimator settings an open scene's frequency set needs in place of the chamber's
    (config/processing.yaml): ``max_depth_m`` up to the set's unambiguous range (at most
    :data:`OPEN_MAX_DEPTH_M`), ``min_amplitude_dn`` :data:`OPEN_MIN_AMPLITUDE_DN` and the
    set itself, as in ``bench/bench_range.py``."""
    from ..frequencies import unambiguous_range_of_set_m
    freqs = [float(f) for f in frequencies]
    return {"max_depth_m": float(min(OPEN_MAX_DEPTH_M, unambiguous_range_of_set_m(freqs))),
            "min_amplitude_dn": OPEN_MIN_AMPLITUDE_DN, "frequencies_hz": freqs}


def _open_processing(out: Path, frequencies) -> Path:
    """config/processing.yaml with :func:`open_processing_updates`, written to
    ``out/processing_open.yaml`` (the processing node's ``processing_file``)."""
    from ..calibration.common import render_updates
    from ..config import DEFAULT_PROCESSING
    p = out / "processing_open.yaml"
    p.write_text(render_updates(Path(DEFAULT_PROCESSING).read_text(),
                                open_processing_updates(frequencies)))
    return p


def core_methods(method: str, frequencies):
    """(the method the system runs and its baseline without descattering, the capture's
    ``fmod_hz``) of the core comparison: ``range`` / ``cross-mf`` on a capture of the whole
    frequency set, else the method and ``cross`` at 80 MHz."""
    from ..methods import get_method
    if frequencies and getattr(get_method(method), "multi_frequency", False):
        return (method, "cross-mf"), [float(f) for f in frequencies]
    return (method if method != "cross" else "polarimetric", "cross"), 80e6


def longest_gap_interval(times, t0: float, t1: float):
    """(start, end) [s] of the gap :func:`longest_gap_s` measures."""
    t = np.concatenate([[t0], np.sort(np.asarray([x for x in times if t0 <= x <= t1],
                                                   np.float64)), [t1]])
    i = int(np.argmax(np.diff(t)))
    return float(t[i]), float(t[i + 1])


def off_cross_share(arrivals, a: float, b: float, tolerance_deg: float = 1.0) -> dict:
    """Of the joint_states ``arrivals`` (arrival [s], polarizer angle [deg]) in [a, b]: how
    many, and the share with the polarizer more than ``tolerance_deg`` off cross (moving to
    or at the parallel angle: no frame of a depth frame is taken there)."""
    ang = np.asarray([g for t, g in arrivals if a <= t <= b], np.float64)
    off = np.abs((ang - 90.0 + 90.0) % 180.0 - 90.0) > tolerance_deg
    return dict(n=int(ang.size), share=float(off.mean()) if ang.size else float("nan"))


def gap_edges_ms(times, t0: float, t1: float) -> dict:
    """The gaps of :func:`longest_gap_s` at the edges [ms]: ``start`` (t0 to the first depth
    frame in [t0, t1]: the start-up and the first parallel refresh), ``end`` (the last one to
    t1: depth stopped before the run ended) and ``between`` (the longest between two)."""
    t = np.sort(np.asarray([x for x in times if t0 <= x <= t1], np.float64))
    if not t.size:
        return dict(start=1000 * (t1 - t0), end=float("nan"), between=float("nan"))
    return dict(start=1000 * float(t[0] - t0), end=1000 * float(t1 - t[-1]),
                between=1000 * float(np.max(np.diff(t))) if t.size > 1 else float("nan"))


#: range bins of the evaluation [m]: one 80 MHz wrap, then 4 and 8 m
RANGE_BINS_M = (0.0, 1.87, 4.0, 8.0, np.inf)


def _median_of_finite(values) -> float:
    """Median of the finite ``values``; NaN when there are none."""
    v = [x for x in values if np.isfinite(x)]
    return float(np.median(v)) if v else float("nan")


def range_figures(world, depths) -> dict:
    """What an open scene's summary adds: the share of object pixels beyond 1.87 m, the
    share whose 80 MHz direct return is above 3 sigma of the tap noise (by range bin), and
    the live depth's RMSE [cm], gross error share (> 0.5 m) and coverage per range bin."""
    t = world.truth(80e6)
    obj = t.object_mask & t.lit
    rng = t.range_m
    vis = t.direct_visible(3.0)[0]
    out = {"object_pixels": int(obj.sum()),
           "beyond_1_87_m": float(np.mean(rng[obj] > 1.87)) if obj.any() else float("nan"),
           "bins": {}}
    gt = world.depth_gt
    for lo, hi in zip(RANGE_BINS_M, RANGE_BINS_M[1:]):
        m = obj & (rng >= lo) & (rng < hi)
        name = f"{lo:g}-{hi:g} m"
        if not m.any():
            continue
        errs, cov, cov_vis, gross = [], [], [], []
        mv = m & vis
        for d in depths:
            d = np.asarray(d, np.float64)
            ok = m & np.isfinite(d)
            cov.append(ok.sum() / m.sum())
            if mv.any():
                cov_vis.append(np.count_nonzero(mv & np.isfinite(d)) / np.count_nonzero(mv))
            e = d[ok] - gt[ok]
            if e.size:
                gross.append(float(np.mean(np.abs(e) > 0.5)))
                errs.append(float(np.sqrt(np.mean(e[np.abs(e) <= 0.5] ** 2))) * 100
                            if np.any(np.abs(e) <= 0.5) else float("nan"))
        out["bins"][name] = dict(pixels=int(m.sum()), direct_above_3_sigma=float(vis[m].mean()),
                                 coverage=float(np.median(cov)) if cov else float("nan"),
                                 coverage_visible=(float(np.median(cov_vis)) if cov_vis
                                                   else float("nan")),
                                 gross_share=float(np.median(gross)) if gross else float("nan"),
                                 rmse_cm=_median_of_finite(errs))
    return out


def _off_cross_text(o) -> str:
    """What the stage did during the longest gap, for the summary."""
    if not o or not o["n"]:
        return ""
    return (f"; during the longest gap {100 * o['share']:.0f} % of {o['n']} joint_states had "
            "the polarizer off cross (continuous mode's parallel refresh: the stage turns to "
            "the parallel angle and back, and a frequency set is taken at rest only)")


def _edge_text(e) -> str:
    """The start / between / end parts of the longest gap, for the summary."""
    if not e:
        return "?"
    return (f"start of the run to the first depth frame {e['start']:.0f} ms, longest between "
            f"two depth frames {e['between']:.0f} ms, last depth frame to the end of the run "
            f"{e['end']:.0f} ms")


def _range_lines(r: dict, core: Optional[dict] = None) -> List[str]:
    """The summary's section on range (open scenes): the live figures and, per bin, the core
    methods' on captures of the same world (``core``: name -> :func:`range_figures`)."""
    core = core or {}
    lines = ["## Range (open scene, object pixels, lit)", "",
             f"{r['object_pixels']} object pixels, {100 * r['beyond_1_87_m']:.1f} % beyond 1.87 m "
             "(one 80 MHz wrap). Coverage: the share of the bin's pixels with a depth (of "
             "those whose direct return is above 3 sigma in parentheses); gross: the share of "
             "the published pixels more than 0.5 m off; RMSE of the rest.", "",
             "| range bin | pixels | direct > 3 sigma | source | coverage (of visible) | "
             "gross (> 0.5 m) | RMSE of the rest [cm] |", "|---|---|---|---|---|---|---|"]

    def pc(x):
        return f"{100 * x:.1f} %" if x is not None and np.isfinite(x) else "nan"
    for name, b in r["bins"].items():
        for src, bb in [("live (ROS)", b)] + [(f"core {k}", c["bins"].get(name, {}))
                                               for k, c in core.items()]:
            lines.append(f"| {name} | {b['pixels']} | {100 * b['direct_above_3_sigma']:.1f} % | "
                         f"{src} | {pc(bb.get('coverage'))} ({pc(bb.get('coverage_visible'))}) "
                         f"| {pc(bb.get('gross_share'))} | {bb.get('rmse_cm', float('nan')):.2f} |")
    return lines + [""]


def _gap_cause_lines(res: dict) -> List[str]:
    """The summary's table of the largest arrival gaps and where each began."""
    gc_ = res.get("gap_causes")
    if not gc_:
        return []
    lines = ["The ten largest gaps on arrival and where they began (the frame after the gap: "
             "each stage's time over its median [ms], from the processing node's timing_log "
             "and the listener's arrival):", "",
             "| at [s] | gap [ms] | stamp gap [ms] | " + " | ".join(
                 n.split(" (")[0] for n, _, _ in GAP_STAGES) + " | cause |",
             "|---" * (4 + len(GAP_STAGES)) + "|"]
    for e in gc_:
        ex = e.get("excess_ms", {})
        lines.append(f"| {e['at_s']:.1f} | {e['gap_ms']:.0f} | {e['stamp_gap_ms']:.0f} | "
                     + " | ".join(f"{ex[n]:.0f}" if n in ex else "" for n, _, _ in GAP_STAGES)
                     + f" | {e['cause']} |")
    return lines + [""]


def _cpu_lines(res: dict) -> List[str]:
    """The summary's CPU table: each process's CPU time over the run (from /proc, so
    independent of the load), per depth frame and as a share of one core."""
    cpu = res.get("cpu_s")
    if not cpu:
        return []
    n = max(res.get("depth_frames_in_run", 0), 1)
    taps_hz = res.get("taps_rate_hz")
    lines = [f"CPU per process over the run (user + system, /proc/<pid>/stat; load average "
             f"{' / '.join(f'{x:.2f}' for x in res.get('load_average', []))} at the end):", "",
             "| process | CPU [s] | per depth frame [ms] | share of a core |", "|---|---|---|---|"]
    for k, v in cpu.items():
        lines.append(f"| {k} | {v:.1f} | {1000 * v / n:.1f} | {100 * v / res['seconds']:.0f} % |")
    if "driver" in cpu and taps_hz:
        lines += ["", f"Driver CPU per taps message (frame): "
                      f"{1000 * cpu['driver'] / (taps_hz * res['seconds']):.1f} ms "
                      f"({taps_hz:.2f} Hz of taps over the run)."]
    return lines + [""]


def summary_markdown(res: dict) -> str:
    d = res.get("diagnostics", {})

    def diag(name_part, key):
        for n, v in d.items():
            if name_part in n and key in v:
                return v[key]
        return "?"
    lines = [f"# politof system run: scene {res['scene']}, {res['fog']} fog, "
             f"{res['width']}x{res['height']}, {res['mode']} mode, {res['seconds']:g} s", "",
             f"Stage time_scale {res['time_scale']:g} (1: the real K10CR1's speed), parallel "
             f"refresh every {res['parallel_every_s']:g} s (continuous mode), "
             f"{'rosbag recording' if res['record'] else 'no rosbag recording'}.", "",
             "## Depth without gaps", "",
             f"- depth/image received: {res['rates_hz']['depth']:.2f} Hz "
             f"({res['depth_frames_in_run']} frames)",
             f"- longest gap without depth: {res['longest_gap_ms']:.0f} ms on arrival "
             f"(counting the run's edges: {_edge_text(res.get('gap_edges_ms'))}), "
             f"{res['longest_stamp_gap_ms']:.0f} ms between capture stamps"
             + _off_cross_text(res.get("longest_gap_off_cross")),
             "- largest gaps on arrival [ms] (at [s], polarizer angle before -> after): "
             + ", ".join(f"{g:.0f} ({t:.1f} s, {a:.1f} -> {b:.1f})"
                         for g, t, a, b in res.get("largest_gaps", [])),
             "- largest gaps between capture stamps [ms] (at stamp [s] from the first; "
             "arrivals before and after [s]; angle before -> after): "
             + ", ".join(f"{g:.0f} ({s_:.2f} s; {ta:.2f}, {tb:.2f} s; {a:.1f} -> {b:.1f})"
                         for g, s_, ta, tb, a, b in res.get("largest_stamp_gaps", [])), "",
             *_gap_cause_lines(res),
             *_cpu_lines(res),
             "Accuracy by the polarizer angle of the frame (joint_states of its capture):", "",
             "| angle | depth frames | scored | RMSE [cm] | rel. error | coverage |",
             "|---|---|---|---|---|---|"]
    for name, m in res.get("accuracy_by_angle", {}).items():
        lines.append(f"| {name} | {m['frames']} | {m['scored']} | {m['rmse_cm']:.2f} | "
                     f"{m['rel_error']:.4f} | {100 * m['coverage']:.1f} % |")
    if res.get("stage_unplugged_s"):
        a, b = res["stage_unplugged_s"]
        tl = res.get("timeline", [])
        during = [x for x in tl if a <= x[0] <= b]
        gap = longest_gap_s([x[0] for x in tl], a, b) if tl else float("nan")
        lines += ["", f"Stage unplugged from {a:.1f} to {b:.1f} s: {len(during)} depth frames "
                      f"arrived meanwhile ({len(during) / max(b - a, 1e-9):.1f} Hz), longest gap "
                      f"{1000 * gap:.0f} ms. The driver's stage status meanwhile (time [s], "
                      "level, lost for [s], message):", ""]
        lines += [f"- {t_:.1f} s: level {lv}, lost for {lost} s: {msg}"
                  for t_, lv, lost, msg in res.get("stage_diagnostics", [])]
    lines += ["", "## Depth accuracy against the simulator's ground truth", "",
             "| | RMSE [cm] | rel. error | std [cm] | coverage |", "|---|---|---|---|---|"]
    for name, m in res["accuracy"].items():
        lines.append(f"| {name} | {m['rmse_cm']:.2f} | {m['rel_error']:.4f} | "
                     f"{m['std_cm']:.2f} | {100 * m['coverage']:.1f} % |")
    lines += ["", f"Live figures: median over {res['frames_scored']} sampled depth frames of "
                  f"{res['depth_frames_received']} received. Core figures: the same world "
                  "captured by the simulator and run through politof_node.methods.", "",
              *(_range_lines(res["range"], res.get("range_core")) if "range" in res else []),
              "## Rates and latency", "",
              f"- taps (driver): {diag('driver: capture', 'rate [Hz]')} Hz",
              f"- depth/image received: {res['rates_hz']['depth']:.2f} Hz",
              f"- depth/points received: {res['rates_hz']['points']:.2f} Hz",
              f"- points_filtered received: {res['rates_hz']['filtered_cloud']:.2f} Hz",
              f"- scattering states: {res['rates_hz']['scattering_state']:.2f} Hz",
              f"- processing latency (stamp to published) p50 "
              f"{diag('processing: processing', 'latency p50 [ms]')} ms, p99 "
              f"{diag('processing: processing', 'latency p99 [ms]')} ms",
              f"- taps dropped by the processing node (newest frame wins): "
              f"{diag('processing: processing', 'dropped cross')} cross, "
              f"{diag('processing: processing', 'dropped parallel')} parallel; lost before "
              f"it (gaps in the driver's seq_id): "
              f"{diag('processing: processing', 'lost before the node (seq_id gaps)')}",
              f"- processing time per frame p50 "
              f"{diag('processing: processing', 'processing p50 [ms]')} ms",
              f"- malformed messages: {diag('malformed messages', 'total')}", "",
              "## Scattering state", "",
              f"{res['scattering_state']['n']} states; sigma median "
              f"{res['scattering_state']['sigma_median']:.4f} /rad (range "
              f"{res['scattering_state']['sigma_min']:.4f} - "
              f"{res['scattering_state']['sigma_max']:.4f}), valid fraction median "
              f"{res['scattering_state']['valid_fraction_median']:.3f}", "",
              "## Files", ""]
    for f in res["files"]:
        lines.append(f"- {f}")
    lines += ["", f"Point cloud rendered by: {res['cloud_render']}.",
              f"Bag: {res['bag_mb']} MB; replay with `roslaunch politof_node replay.launch "
              f"bag:=$PWD/politof.bag`.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Run the emulated system headless, record a bag "
                                            "and write a summary with pictures.")
    p.add_argument("--seconds", type=float, default=60.0, help="how long to run [s]")
    p.add_argument("--out", default="out/system", help="output directory")
    p.add_argument("--scene", type=lambda t: int(t) if t.strip().isdigit() else t.strip(),
                   default=0, help="chamber scene 0-9, or an open scene: corridor, road")
    p.add_argument("--fog", default=None,
                   help="density (default thick; open scenes: vis15, also clear, vis8, vis4)")
    p.add_argument("--frequencies", type=lambda t: [float(x) for x in t.split(",") if x],
                   default=None, help="frequency set of the driver [Hz], e.g. 80e6,60e6,50e6 "
                                      "(default one, 80 MHz)")
    p.add_argument("--binning", type=int, default=1, choices=(1, 2, 4, 8),
                   help="1: 640x480; 4: 160x120")
    p.add_argument("--mode", default="continuous", choices=("pair", "continuous", "sweep"),
                   help="continuous: frames at the sensor rate, a parallel refresh every "
                        "--parallel-every-s (~40 MB/s of bag at 640x480); sweep: the stage "
                        "turns without stopping; pair: alternate cross and parallel")
    p.add_argument("--parallel-every-s", type=float, default=30.0)
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="emulated stage speed-up (1: the real K10CR1, 10 deg/s)")
    p.add_argument("--unplug-stage", nargs=2, type=float, metavar=("AT_S", "FOR_S"),
                   help="pull the emulated stage's cable AT_S seconds into the run for FOR_S "
                        "seconds (the degraded mode: depth must keep flowing)")
    p.add_argument("--no-record", dest="record", action="store_false",
                   help="no rosbag (long runs: the bag grows by ~10-40 MB/s)")
    p.add_argument("--method", default="polarimetric")
    p.add_argument("--sample-period-s", type=float, default=1.0,
                   help="score a depth frame against ground truth at most this often [s]")
    p.add_argument("--no-rviz", dest="rviz", action="store_false",
                   help="skip the rviz screenshot")
    p.add_argument("--render-cloud", nargs=2, metavar=("PLY", "PNG"), help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.render_cloud:
        render_cloud_open3d(Path(a.render_cloud[0]), Path(a.render_cloud[1]))
        return 0
    run(a)
    print((Path(a.out) / "summary.md").read_text())
    print(f"[main job] wrote {Path(a.out).resolve()}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
