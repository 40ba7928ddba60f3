#!/usr/bin/env python3
"""ROS benchmarks of the processing node at 640x480: sustained depth rate, latency from taps
published to depth and points received, resident memory over many frames.

Two sources of taps:

- ``--source publisher`` (default): a publisher process of its own (this script with
  ``--role publish``, standing in for the driver) publishes simulated 640x480 taps in
  continuous-mode order at ``--rate`` cross frames per second, plus a parallel frame every
  ``--parallel-every-s`` half a period after a cross frame, each stamped with the time it is
  published, into a real processing_node (and cloud_node with ``--cloud``) under a private
  roscore; this process, standing in for the consumers (navigation, rviz), subscribes to
  ``depth/image`` and ``depth/points``. Latency = arrival - stamp, i.e. taps published ->
  depth (points) received, through two ROS hops and three processes, as on a robot.
- ``--source driver``: the whole emulated system (sim.launch, continuous mode): the driver
  with the emulated MLX75027 (USB emulation, RAW12) and K10CR1. Latency here is measured
  from the capture stamp (device time of the first phase mapped to the host) and so also
  contains the sensor read-out and the driver.

Stages: the processing node writes each frame's timeline (``timing_log``), and the figures
end with where the latency went, stage by stage (taps in, waiting, compute, publishing, the
outputs' transport to this process).

CPU: the processing node's user + system time over the measured frames (``/proc/PID/stat``)
per frame and as a share of one core, next to the publisher's and this process's, so that a
reader can see where the machine's cores went.

Memory: the processing node's VmRSS (``/proc/PID/status``) is sampled every second; the
figure is the growth between the first and the last tenth of the run after a warm-up, and
a least-squares slope in MB per 1000 frames.

    python bench/bench_ros.py                          # 2000 cross frames at 30 Hz
    python bench/bench_ros.py --frames 10000           # the memory run
    python bench/bench_ros.py --source driver --seconds 30
    python bench/bench_ros.py --frames 900 --repeat 5  # the spread between runs

Prints the figures and, with ``--json FILE``, writes them.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import politof_node.ros  # noqa: E402,F401  (the generated messages' path)
from politof_node.ros.harness import Launch, RosMaster, init_test_node  # noqa: E402


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def node_pid(master, name: str) -> int:
    import xmlrpc.client
    api = xmlrpc.client.ServerProxy(master.env["ROS_MASTER_URI"])
    code, _, uri = api.lookupNode("/bench", name)
    if code != 1:
        raise RuntimeError(f"{name} is not running")
    return int(xmlrpc.client.ServerProxy(uri).getPid("/bench")[2])


class Arrivals:
    """Arrival wall time and header stamp of every message of a topic.

    Subscribed as ``rospy.AnyMsg``: a message counts as received when all its bytes have
    arrived; the stamp is read from the serialized header (seq, secs, nsecs: the first
    12 bytes of every stamped message). Deserializing the 5 MB clouds would add the
    consumer's own Python copying (about as much again) to what is measured, and take
    CPU from the node on this small machine; a C++ consumer (rviz, a planner) does not pay
    it. With ``--consumer-receive fast`` (the default) the bytes are read with one socket
    read per message (politof_node.ros.socket_patch), as a C++ consumer reads them, rather
    than in rospy's pieces. ``sizes`` keeps each message's length as a check that it was
    complete.
    """

    def __init__(self, topic, msg_type=None):
        import rospy
        self.t, self.stamp, self.sizes = [], [], []
        self._lock = threading.Lock()
        from politof_node.ros.conversions import RECV_BUFF_SIZE
        self.sub = rospy.Subscriber(topic, rospy.AnyMsg, self._cb, queue_size=5,
                                    buff_size=RECV_BUFF_SIZE, tcp_nodelay=True)

    def _cb(self, m):
        now = time.time()
        _, secs, nsecs = struct.unpack_from("<3I", m._buff, 0)
        with self._lock:
            self.t.append(now)
            self.stamp.append(secs + 1e-9 * nsecs)
            self.sizes.append(len(m._buff))

    def snapshot(self):
        with self._lock:
            return np.array(self.t), np.array(self.stamp)


class LastDiagnostics:
    """The newest key/values of the diagnostics status whose name contains ``part``."""

    def __init__(self, part):
        import rospy
        from diagnostic_msgs.msg import DiagnosticArray
        self.part = part
        self.values = {}
        self.sub = rospy.Subscriber("/diagnostics", DiagnosticArray, self._cb, queue_size=20)

    def _cb(self, m):
        for s in m.status:
            if self.part in s.name:
                self.values = {kv.key: kv.value for kv in s.values}


def percentiles_ms(lat):
    lat = np.asarray(lat) * 1000
    if lat.size == 0:
        return dict(n=0, p50=float("nan"), p90=float("nan"), p99=float("nan"), max=float("nan"))
    return dict(n=int(lat.size), p50=float(np.percentile(lat, 50)),
                p90=float(np.percentile(lat, 90)), p99=float(np.percentile(lat, 99)),
                max=float(lat.max()))


def memory_figures(samples, warmup_frames):
    """samples: [(frames_done, rss_mb)]; growth after warm-up and slope per 1000 frames."""
    s = np.array([x for x in samples if x[0] >= warmup_frames])
    if len(s) < 4:
        return dict(start_mb=float("nan"), end_mb=float("nan"), max_mb=float("nan"),
                    growth_mb=float("nan"), slope_mb_per_1000=float("nan"), samples=len(s))
    k = max(1, len(s) // 10)
    start, end = float(np.median(s[:k, 1])), float(np.median(s[-k:, 1]))
    slope = float(np.polyfit(s[:, 0], s[:, 1], 1)[0] * 1000) if np.ptp(s[:, 0]) > 0 else 0.0
    return dict(start_mb=start, end_mb=end, max_mb=float(s[:, 1].max()),
                growth_mb=end - start, slope_mb_per_1000=slope, samples=len(s))


def cpu_s(pid: int) -> float:
    """User + system CPU time [s] of a process so far."""
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def node_config_args(args, master, timing_log: str = "") -> dict:
    """Launch arguments for ``--set key=value`` (and the node's ``timing_log``): the
    processing node's YAML with those keys replaced, written next to the master's logs."""
    if not args.set and not timing_log:
        return {}
    import yaml
    cfg = yaml.safe_load((REPO / "config" / "processing_node.yaml").read_text())
    if timing_log:
        cfg["timing_log"] = timing_log
    for kv in args.set:
        key, _, value = kv.partition("=")
        if key not in cfg and key != "settings":
            raise SystemExit(f"--set {kv}: not a processing node parameter "
                             f"(config/processing_node.yaml: {', '.join(cfg)})")
        cfg[key] = yaml.safe_load(value)
    path = master.home / "processing_node.yaml"
    path.write_text(yaml.safe_dump(cfg))
    if args.set:
        print("processing node parameters changed: " + ", ".join(args.set), flush=True)
    return {"processing_node_config": str(path)}


def machine_times():
    """(busy, steal, total) jiffies of all cores from /proc/stat: what the machine did, and
    what its hypervisor took (steal) while this benchmark ran."""
    with open("/proc/stat") as fh:
        v = [int(x) for x in fh.readline().split()[1:]]
    idle = v[3] + v[4]
    steal = v[7] if len(v) > 7 else 0
    total = sum(v[:8])
    return total - idle - steal, steal, total


def _freqs(args):
    """The ``--frequencies`` set [Hz] (empty: one frequency, the simulator's)."""
    return [float(x) for x in args.frequencies.split(",") if x.strip()]


def publish_role(args) -> int:
    """``--role publish``: the taps source in a process of its own. Renders the captures,
    waits for the processing node, publishes, then prints one JSON line of figures."""
    import rospy
    from politof_node.msg import PolarTaps
    from politof_node.ros.taps import capture_msgs
    from politof_node.sim import World

    rospy.init_node("bench_publisher", anonymous=False, disable_signals=True)
    world = World.from_params(scene=args.scene, fog=args.fog, width=args.width,
                              height=args.height, seed=0)
    freqs = _freqs(args)
    if freqs:
        # a frequency set: each cross "frame" is the next frequency's, in the set's order
        # (as the driver streams it), each parallel refresh at the frequency just sent
        caps = [world.capture(fmod_hz=freqs) for _ in range(args.distinct)]
        pairs = [capture_msgs(c.at_frequency(f), rospy.Time(0)) for c in caps for f in freqs]
    else:
        pairs = [capture_msgs(world.capture(), rospy.Time(0)) for _ in range(args.distinct)]
    pub = rospy.Publisher("/bench/taps", PolarTaps, queue_size=2, tcp_nodelay=True)
    deadline = time.monotonic() + 60
    while pub.get_num_connections() < 1:
        if time.monotonic() > deadline:
            print(json.dumps(dict(error="processing node never subscribed")), flush=True)
            return 1
        time.sleep(0.1)
    time.sleep(0.5)
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    seq = published = parallels = 0
    last_parallel = -1e9
    c0, t_start = time.process_time(), time.monotonic()
    next_t = t_start

    def send(msg):
        nonlocal seq
        msg.header.stamp = rospy.Time.now()
        msg.seq_id = seq
        pub.publish(msg)
        seq += 1

    while published < args.frames:
        k = published % len(pairs) if freqs else seq % len(pairs)
        send(pairs[k][0])                                      # a cross frame
        published += 1
        now = time.monotonic()
        if now - last_parallel >= args.parallel_every_s:       # a parallel refresh, between
            last_parallel = now                                # two cross frames
            time.sleep(period / 2)
            send(pairs[k if freqs else seq % len(pairs)][1])
            parallels += 1
        if period:
            next_t += period
            sl = next_t - time.monotonic()
            if sl > 0:
                time.sleep(sl)
            else:
                next_t = time.monotonic()
    t_end = time.monotonic()
    print(json.dumps(dict(cross_published=published, parallel_published=parallels,
                          seconds=t_end - t_start, cpu_s=time.process_time() - c0)),
          flush=True)
    time.sleep(1.0)                      # let the last messages leave before the sockets go
    return 0


def run_publisher(args, master):
    import subprocess
    from sensor_msgs.msg import Image, PointCloud2

    timing = master.home / "processing_timing.csv"
    extra = {"calibration": str(Path(args.calibration).resolve())} if args.calibration else {}
    launch = Launch(master, "politof.launch", ns="bench", driver="false",
                    cloud=str(args.cloud).lower(), method=args.method, **extra,
                    **node_config_args(args, master, str(timing))).start()
    pub_proc = None
    try:
        depth = Arrivals("/bench/depth/image", Image)
        points = Arrivals("/bench/depth/points", PointCloud2)
        diag = LastDiagnostics("bench/processing: processing")
        deadline = time.monotonic() + 60
        while depth.sub.get_num_connections() < 1 or points.sub.get_num_connections() < 1:
            if time.monotonic() > deadline or not launch.alive():
                raise RuntimeError("processing node did not come up:\n" + launch.output()[-2000:])
            time.sleep(0.1)
        pid = node_pid(master, "/bench/processing")
        print(f"rendering {args.distinct} simulated {args.width}x{args.height} captures in the "
              f"publisher process; then {args.frames} cross frames at {args.rate:g} Hz "
              f"(a parallel frame every {args.parallel_every_s:g} s) ...", flush=True)
        cmd = [sys.executable, str(Path(__file__).resolve()), "--role", "publish",
               "--frames", str(args.frames), "--rate", str(args.rate),
               "--width", str(args.width), "--height", str(args.height),
               "--scene", str(args.scene), "--fog", args.fog, "--distinct", str(args.distinct),
               "--parallel-every-s", str(args.parallel_every_s)]
        if args.frequencies:
            cmd += ["--frequencies", args.frequencies]
        pub_proc = subprocess.Popen(cmd, env=master.env, stdout=subprocess.PIPE, text=True)
        # CPU is counted from the warm-up'th depth frame to the end
        mem, mark0 = [], None
        while pub_proc.poll() is None:
            n = len(depth.t)
            mem.append((n, rss_mb(pid)))
            if mark0 is None and n >= args.warmup:
                mark0 = (n, cpu_s(pid), time.process_time(), time.monotonic(),
                         machine_times())
            time.sleep(1.0)
        out = pub_proc.stdout.read().strip().splitlines()
        pub_fig = json.loads(out[-1]) if out else {}
        if "error" in pub_fig or pub_proc.returncode:
            raise RuntimeError(f"publisher: {pub_fig.get('error', pub_proc.returncode)}")
        time.sleep(1.0)
        mem.append((len(depth.t), rss_mb(pid)))
        mark1 = (len(depth.t), cpu_s(pid), time.process_time(), time.monotonic(),
                 machine_times())
        td, sd = depth.snapshot()
        tp, sp = points.snapshot()
    finally:
        if pub_proc is not None and pub_proc.poll() is None:
            pub_proc.kill()
        launch.stop()
    warm = min(args.warmup, td.size // 5)
    sel = np.arange(td.size) >= warm
    t_warm = td[warm] if td.size > warm else np.inf
    dur = max(td[sel][-1] - td[sel][0], 1e-9) if sel.sum() > 1 else float("nan")
    cpu = dict(publisher_ms_per_frame=1000 * pub_fig["cpu_s"] / pub_fig["cross_published"],
               publisher_core_share=pub_fig["cpu_s"] / pub_fig["seconds"])
    if mark0 is not None and mark1[0] > mark0[0]:
        frames, wall = mark1[0] - mark0[0], mark1[3] - mark0[3]
        cpu.update(node_ms_per_frame=1000 * (mark1[1] - mark0[1]) / frames,
                   node_core_share=(mark1[1] - mark0[1]) / wall,
                   consumer_ms_per_frame=1000 * (mark1[2] - mark0[2]) / frames,
                   consumer_core_share=(mark1[2] - mark0[2]) / wall)
        (b0, st0, t0), (b1, st1, t1) = mark0[4], mark1[4]
        cpu.update(machine_busy=(b1 - b0) / max(t1 - t0, 1),
                   machine_steal=(st1 - st0) / max(t1 - t0, 1))
    res = dict(source="publisher", width=args.width, height=args.height, method=args.method,
               rate_published_hz=pub_fig["cross_published"] / pub_fig["seconds"],
               cross_published=pub_fig["cross_published"],
               parallel_published=pub_fig["parallel_published"],
               depth_received=int(td.size), points_received=int(tp.size),
               depth_rate_hz=float((sel.sum() - 1) / dur) if sel.sum() > 1 else float("nan"),
               latency_depth_ms=percentiles_ms((td - sd)[sel]),
               latency_points_ms=percentiles_ms((tp - sp)[tp >= t_warm]),
               memory=memory_figures(mem, warm), memory_samples=mem,
               node_diagnostics=diag.values, cpu=cpu,
               series=dict(depth_arrival=td.tolist(), depth_stamp=sd.tolist(),
                           points_arrival=tp.tolist(), points_stamp=sp.tolist()),
               message_mb={"depth/image": float(np.median(depth.sizes or [0])) / 1e6,
                           "depth/points": float(np.median(points.sizes or [0])) / 1e6})
    res["stages_ms"] = stage_figures(timing, td, sd, tp, sp, t_warm)
    return res


#: the latency to points cut at the node's timing_log columns, then the consumer's arrivals
STAGES = (("taps in", "stamp", "callback"),
          ("waiting for the worker", "callback", "worker"),
          ("decode + compute", "worker", "computed"),
          ("depth published", "computed", "depth_published"),
          ("cloud built + published", "depth_published", "published"),
          ("depth: published -> received", "depth_published", "depth_rx"),
          ("points: published -> received", "published", "points_rx"))


def stage_figures(path, td, sd, tp, sp, t_warm) -> dict:
    """p50 / p90 / p99 [ms] of each stage of :data:`STAGES` over the measured frames, from the
    node's ``timing_log`` (ROS clock = wall clock here) joined with the arrivals by stamp."""
    try:
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError):
        return {}
    if rows.size == 0:
        return {}
    cols = dict(zip(("seq_id", "stamp", "callback", "worker", "computed", "depth_published",
                     "published"), rows.T))
    key = lambda x: np.round(np.asarray(x) * 1e6).astype(np.int64)
    d_rx = dict(zip(key(sd), td))
    p_rx = dict(zip(key(sp), tp))
    k = key(cols["stamp"])
    have = np.array([a in d_rx and a in p_rx for a in k], bool)
    cols = {n: v[have] for n, v in cols.items()}
    cols["depth_rx"] = np.array([d_rx[a] for a in k[have]])
    cols["points_rx"] = np.array([p_rx[a] for a in k[have]])
    sel = cols["points_rx"] >= t_warm
    out = {}
    for name, a, b in STAGES:
        x = 1000 * (cols[b] - cols[a])[sel]
        if x.size:
            out[name] = {q: float(np.percentile(x, int(q[1:]))) for q in ("p50", "p90", "p99")}
    return out


def run_driver(args, master):
    from sensor_msgs.msg import Image, PointCloud2
    launch = Launch(master, "sim.launch", ns="camera", scene=args.scene, fog=args.fog,
                    binning=640 // args.width, mode="continuous",
                    parallel_every_s=args.parallel_every_s, cloud=str(args.cloud).lower()).start()
    try:
        depth = Arrivals("/camera/depth/image", Image)
        points = Arrivals("/camera/depth/points", PointCloud2)
        deadline = time.monotonic() + 120
        while not depth.t:
            if time.monotonic() > deadline or not launch.alive():
                raise RuntimeError("no depth:\n" + launch.output()[-3000:])
            time.sleep(0.2)
        pid = node_pid(master, "/camera/processing")
        t0 = time.time()
        mem = []
        print(f"measuring for {args.seconds:g} s ...", flush=True)
        while time.time() - t0 < args.seconds:
            mem.append((len(depth.t), rss_mb(pid)))
            time.sleep(1.0)
        td, sd = depth.snapshot()
        tp, sp = points.snapshot()
    finally:
        launch.stop()
    sel = td >= t0
    dur = td[sel][-1] - td[sel][0] if sel.sum() > 1 else float("nan")
    # the stream rate without the gaps of the parallel refresh (the stage turning)
    gaps = np.diff(td[sel])
    stream = gaps[gaps < 0.5]
    return dict(source="driver", width=args.width, height=args.height, seconds=args.seconds,
                depth_received=int(sel.sum()),
                depth_rate_hz=float((sel.sum() - 1) / dur) if sel.sum() > 1 else float("nan"),
                depth_rate_streaming_hz=(float(1.0 / np.mean(stream)) if stream.size
                                         else float("nan")),
                latency_depth_ms=percentiles_ms((td - sd)[sel]),
                latency_points_ms=percentiles_ms((tp - sp)[tp >= t0]),
                memory=memory_figures(mem, 0), memory_samples=mem)


def report(res):
    print()
    print(f"source: {res['source']}, {res['width']}x{res['height']}"
          + (f", method {res['method']}" if "method" in res else ""))
    if res["source"] == "publisher":
        print(f"published cross frames: {res['cross_published']} at "
              f"{res['rate_published_hz']:.1f} Hz, and {res['parallel_published']} parallel")
    print(f"sustained depth rate: {res['depth_rate_hz']:.1f} Hz"
          + (f" (streaming between parallel refreshes: {res['depth_rate_streaming_hz']:.1f} Hz)"
             if "depth_rate_streaming_hz" in res else ""))
    if "message_mb" in res:
        print("message sizes: " + ", ".join(f"{k} {v:.2f} MB" for k, v in res["message_mb"].items()))
    for k, name in (("latency_depth_ms", "depth"), ("latency_points_ms", "points")):
        L = res[k]
        print(f"latency taps -> {name} received: p50 {L['p50']:.1f} ms, p90 {L['p90']:.1f} ms, "
              f"p99 {L['p99']:.1f} ms, max {L['max']:.1f} ms (n={L['n']})")
    m = res["memory"]
    print(f"processing node RSS: {m['start_mb']:.1f} MB -> {m['end_mb']:.1f} MB (max "
          f"{m['max_mb']:.1f}), growth {m['growth_mb']:+.1f} MB, slope "
          f"{m['slope_mb_per_1000']:+.2f} MB per 1000 frames ({m['samples']} samples)")
    c = res.get("cpu") or {}
    if "node_ms_per_frame" in c:
        print(f"CPU per cross frame: processing node {c['node_ms_per_frame']:.1f} ms "
              f"({100 * c['node_core_share']:.0f} % of a core), publisher "
              f"{c['publisher_ms_per_frame']:.1f} ms ({100 * c['publisher_core_share']:.0f} %), "
              f"consumer {c['consumer_ms_per_frame']:.1f} ms "
              f"({100 * c['consumer_core_share']:.0f} %); {os.cpu_count()} cores, load "
              f"average {os.getloadavg()[0]:.2f}; both cores {100 * c['machine_busy']:.0f} % "
              f"busy, {100 * c['machine_steal']:.1f} % taken by the hypervisor (steal)")
    st = res.get("stages_ms") or {}
    if st:
        print("where the latency goes (the node's timing_log; p50 / p90 / p99 ms):")
        for name, q in st.items():
            print(f"  {name:32s} {q['p50']:6.1f} {q['p90']:6.1f} {q['p99']:6.1f}")
    d = res.get("node_diagnostics") or {}
    if d:
        print("processing node's own figures: " + ", ".join(
            f"{k} {d[k]}" for k in ("robust options", "input latency p50 [ms]", "input latency p99 [ms]",
                                    "decode p50 [ms]", "compute p50 [ms]", "publish p50 [ms]",
                                    "processing p50 [ms]", "processing p99 [ms]",
                                    "latency p99 [ms]", "dropped cross", "dropped parallel",
                                    "gc full collections", "gc full collection max [ms]",
                                    "gc young collection max [ms]")
            if k in d))


def repeat_runs(args, argv) -> int:
    """``--repeat N``: N runs one after another; the spread between runs on a small shared
    machine is part of the result, so every run is printed, then the median."""
    import subprocess
    import tempfile
    clean, skip = [], False
    for a in argv:                        # the same arguments without --repeat / --json
        if skip:
            skip = False
            continue
        if a in ("--repeat", "--json"):
            skip = True
            continue
        if a.startswith(("--repeat=", "--json=")):
            continue
        clean.append(a)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            out = Path(tmp) / f"run{i}.json"
            r = subprocess.run([sys.executable, str(Path(__file__).resolve()), *clean,
                                "--json", str(out)], capture_output=True, text=True)
            if r.returncode or not out.exists():
                print(r.stdout[-2000:], r.stderr[-2000:])
                return 1
            res = json.loads(out.read_text())
            res.pop("series", None)
            rows.append(res)
            c = res.get("cpu", {})
            print(f"run {i + 1}: depth {res['depth_rate_hz']:.1f} Hz, p99 depth "
                  f"{res['latency_depth_ms']['p99']:.1f} ms, p99 points "
                  f"{res['latency_points_ms']['p99']:.1f} ms, node CPU "
                  f"{c.get('node_ms_per_frame', float('nan')):.1f} ms/frame, RSS growth "
                  f"{res['memory']['growth_mb']:+.1f} MB", flush=True)
    med = lambda xs: float(np.median(xs))  # noqa: E731
    print(f"median of {len(rows)} runs: depth {med([r['depth_rate_hz'] for r in rows]):.1f} Hz, "
          f"p99 depth {med([r['latency_depth_ms']['p99'] for r in rows]):.1f} ms, p99 points "
          f"{med([r['latency_points_ms']['p99'] for r in rows]):.1f} ms; runs with both p99 "
          f"<= 50 ms: {sum(max(r['latency_depth_ms']['p99'], r['latency_points_ms']['p99']) <= 50 for r in rows)}"
          f" of {len(rows)}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--source", choices=("publisher", "driver"), default="publisher")
    p.add_argument("--frames", type=int, default=2000, help="cross frames to publish")
    p.add_argument("--rate", type=float, default=30.0, help="publish rate [Hz] (0: flat out)")
    p.add_argument("--seconds", type=float, default=30.0, help="driver source: duration [s]")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--scene", type=int, default=0)
    p.add_argument("--fog", default="thick")
    p.add_argument("--distinct", type=int, default=3, help="distinct captures to cycle")
    p.add_argument("--parallel-every-s", type=float, default=5.0)
    p.add_argument("--warmup", type=int, default=100, help="frames before measuring")
    p.add_argument("--cloud", action="store_true", help="also run cloud_node")
    p.add_argument("--method", default="polarimetric",
                   help="the processing node's method (publisher source)")
    p.add_argument("--frequencies", default="",
                   help="publisher source: a frequency set [Hz], comma list (e.g. "
                        "80e6,60e6,50e6): the cross frames cycle through it at --rate, a "
                        "depth frame per set (method range or cross-mf, the node's "
                        "frequencies_hz: --set 'settings={frequencies_hz: [...], ...}')")
    p.add_argument("--calibration", default="",
                   help="the processing node's calibration file (e.g. fog_end null)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a processing node parameter for this run (repeatable), e.g. "
                        "--set gil_switch_interval_s=0.005")
    p.add_argument("--consumer-receive", choices=("fast", "rospy"), default="fast",
                   help="this process's receive path for depth and points: one socket read "
                        "per message (politof_node.ros.socket_patch, as a C++ consumer reads) "
                        "or rospy's piecewise reads")
    p.add_argument("--json", help="write the figures to this file")
    p.add_argument("--role", choices=("bench", "publish"), default="bench",
                   help=argparse.SUPPRESS)
    p.add_argument("--repeat", type=int, default=1,
                   help="run the benchmark this many times, each in a fresh process with its "
                        "own roscore, and print every run's figures and their median")
    args = p.parse_args(argv)
    if args.role == "publish":
        return publish_role(args)
    if args.repeat > 1:
        return repeat_runs(args, list(sys.argv[1:] if argv is None else argv))
    if args.consumer_receive == "fast":
        from politof_node.ros import socket_patch
        socket_patch.install()
    with RosMaster() as master:
        init_test_node(master, "bench")
        run = run_publisher if args.source == "publisher" else run_driver
        res = run(args, master)
    report(res)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
