"""The whole system on emulated hardware: sim.launch (driver with the emulated K10CR1 and
MLX75027, processing, cloud) against a real roscore, at 160x120 (binning 4) to keep it quick.

In order: depth accuracy against the core evaluation, REP conformance of every output, the
services' argument checks, an emulated unplug of each device, then a bag recorded during
the run replayed through a fresh processing node (bit-identical depth).
"""
import math
import time

import numpy as np
import pytest
import rospy
import xmlrpc.client
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from tf2_msgs.msg import TFMessage

from politof_node.config import load_calibration, load_settings
from politof_node.evaluate import depth_metrics
from politof_node.methods import run_method
from politof_node.msg import PolarTaps, ScatteringState
from politof_node.ros.conversions import (OPTICAL_FROM_LINK_QUATERNION, cloud_array,
                                          image_array)
from politof_node.sim import World
from politof_node import srv

from politof_node.ros.harness import Collector, Launch, diagnostic_values

NS = "camera"
SCENE, FOG, W, H = 0, "thick", 160, 120


@pytest.fixture(scope="module")
def system(master, tmp_path_factory):
    bag = tmp_path_factory.mktemp("bag") / "run.bag"
    c = {
        "taps": Collector(f"/{NS}/taps", PolarTaps, keep=400),
        "depth": Collector(f"/{NS}/depth/image", Image, keep=400),
        "raw": Collector(f"/{NS}/depth/image_raw", Image, keep=20),
        "info": Collector(f"/{NS}/depth/camera_info", CameraInfo, keep=20),
        "points": Collector(f"/{NS}/depth/points", PointCloud2, keep=3),
        "filtered": Collector(f"/{NS}/points_filtered", PointCloud2, keep=3),
        "state": Collector(f"/{NS}/scattering_state", ScatteringState, keep=100),
        "joint": Collector(f"/{NS}/joint_states", JointState, keep=20),
        "diag": Collector("/diagnostics", DiagnosticArray, keep=400),
        "tf": Collector("/tf_static", TFMessage, keep=5),
    }
    rec = Launch(master, "record.launch", ns=NS, bag=str(bag)).start()
    time.sleep(1.0)        # the recorder subscribes before the first taps exist
    sysl = Launch(master, "sim.launch", ns=NS, scene=SCENE, fog=FOG, binning=4,
                  mode="pair").start()
    ok = c["depth"].wait(1, 90)
    if not ok:
        out = sysl.output()
        rec.stop()
        sysl.stop()
        pytest.fail(f"no depth from sim.launch within 90 s:\n{out[-3000:]}")
    yield dict(c=c, launch=sysl, rec=rec, bag=bag, master=master)
    rec.stop()
    sysl.stop()
    for x in c.values():
        x.close()


def _node_pid(master, name):
    api = xmlrpc.client.ServerProxy(master.env["ROS_MASTER_URI"])
    code, _, uri = api.lookupNode("/probe", name)
    assert code == 1, f"{name} not registered"
    return xmlrpc.client.ServerProxy(uri).getPid("/probe")[2]


def _cross_at_rest(c, n: int, timeout: float):
    """The first ``n`` depth images whose taps were captured at cross with the stage at rest
    (``classify`` of the taps message, not ``moving``): the core's captures are at rest, and
    a frame taken during a move scores up to 1.15x a cross frame (bench_angle)."""
    from politof_node.ros.taps import classify
    deadline = time.monotonic() + timeout
    while True:
        rest = {m.header.stamp.to_nsec() for m in c["taps"].wait(0, 0)
                if not m.moving and classify(m) == "cross"}
        frames = [m for m in c["depth"].wait(0, 0) if m.header.stamp.to_nsec() in rest][:n]
        if len(frames) >= n or time.monotonic() > deadline:
            return frames
        time.sleep(0.5)


def test_depth_accuracy_matches_core_evaluation(system):
    c = system["c"]
    frames = _cross_at_rest(c, 6, 90)
    assert len(frames) == 6
    world = World.from_params(scene=SCENE, fog=FOG, width=W, height=H, seed=0)
    gt = world.depth_gt
    live = [depth_metrics(image_array(m).astype(np.float64), gt) for m in frames]
    cal = load_calibration()         # what the node uses (below the sensor's 1696 DN)
    st = load_settings()
    caps = [world.capture() for _ in range(3)]
    core = [depth_metrics(run_method("polarimetric", cp, cal, st).depth, gt) for cp in caps]
    cross = [depth_metrics(run_method("cross", cp, cal, st).depth, gt) for cp in caps]
    live_rmse = float(np.median([m.rmse_cm for m in live]))
    core_rmse = float(np.mean([m.rmse_cm for m in core]))
    cross_rmse = float(np.mean([m.rmse_cm for m in cross]))
    # the same estimator on the same world: RMSE within 15 % (the emulated sensor averages
    # its four ambient frames, the simulator's capture has one), same coverage, and far
    # better than no descattering
    assert abs(live_rmse - core_rmse) <= max(0.15 * core_rmse, 0.5), (live_rmse, core_rmse)
    assert abs(np.median([m.coverage for m in live]) - np.mean([m.coverage for m in core])) < 0.03
    assert live_rmse < 0.8 * cross_rmse, (live_rmse, cross_rmse)


def test_rep_headers_encodings_frames(system):
    c = system["c"]
    d = c["depth"].msgs[-1]
    assert d.encoding == "32FC1" and d.header.frame_id == f"{NS}_optical_frame"
    assert (d.width, d.height, d.step) == (W, H, 4 * W)
    a = image_array(d)
    assert np.isnan(a).any() or np.isfinite(a).all()
    assert np.nanmin(a) > 0 and np.nanmax(a) < 1.9                # metres, 80 MHz range
    raws = c["raw"].wait(3, 20)
    infos = c["info"].wait(3, 20)
    by_stamp = {m.header.stamp: m for m in c["depth"].msgs}
    r = next(m for m in raws if m.header.stamp in by_stamp)
    assert r.encoding == "16UC1" and r.header.frame_id == d.header.frame_id
    mm = image_array(r)
    m32 = image_array(by_stamp[r.header.stamp])
    assert np.array_equal(mm == 0, ~np.isfinite(m32))               # 0 <=> NaN
    ok = mm > 0
    assert np.max(np.abs(mm[ok] / 1000.0 - m32[ok])) <= 0.0005 + 1e-6
    i = next(m for m in infos if m.header.stamp in by_stamp)
    dh = by_stamp[i.header.stamp].header
    assert (i.header.stamp, i.header.frame_id, i.header.seq) == (dh.stamp, dh.frame_id, dh.seq)
    K = np.asarray(i.K).reshape(3, 3)
    assert np.allclose(K, [[150, 0, 79.5], [0, 150, 59.5], [0, 0, 1]])
    assert (i.width, i.height) == (W, H)
    # depth stamps are the taps' (device time mapped to the host clock), and increase
    stamps = [m.header.stamp.to_sec() for m in c["depth"].msgs]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    tap_stamps = {m.header.stamp for m in c["taps"].msgs}
    assert all(m.header.stamp in tap_stamps for m in c["depth"].msgs[-5:])


def test_point_clouds(system):
    c = system["c"]
    p = c["points"].wait(1, 20)[-1]
    assert (p.height, p.width, p.point_step, p.row_step) == (H, W, 16, 16 * W)
    assert [(f.name, f.offset, f.datatype) for f in p.fields] == \
        [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7)]
    assert p.header.frame_id == f"{NS}_optical_frame"
    xyz = cloud_array(p, ("x", "y", "z")).reshape(H, W, 3)
    assert p.is_dense == bool(np.isfinite(xyz).all())
    depth = {m.header.stamp: image_array(m) for m in c["depth"].msgs}[p.header.stamp]
    assert np.array_equal(np.isnan(xyz[..., 2]), np.isnan(depth))
    assert np.allclose(xyz[..., 2], depth, equal_nan=True)
    # organized: pixel (u, v) at x = z (u - cx) / fx
    u = np.arange(W)[None, :]
    assert np.allclose(xyz[..., 0], depth * (u - 79.5) / 150.0, equal_nan=True, atol=1e-6)
    f = c["filtered"].wait(1, 20)[-1]
    assert f.height == 1 and 100 < f.width < np.isfinite(depth).sum()
    assert f.header.frame_id == p.header.frame_id
    assert f.header.stamp in {m.header.stamp for m in c["depth"].msgs}     # input's stamp
    assert np.all(np.isfinite(cloud_array(f)))


def test_tf_joint_state_and_diagnostics(system):
    c = system["c"]
    tf = c["tf"].wait(1, 10)
    t = next(t for m in tf for t in m.transforms if t.child_frame_id == f"{NS}_optical_frame")
    assert t.header.frame_id == f"{NS}_link"
    q = t.transform.rotation
    assert np.allclose([q.x, q.y, q.z, q.w], OPTICAL_FROM_LINK_QUATERNION)
    js = c["joint"].wait(2, 10)
    assert js[-1].name == [f"{NS}_polarizer_joint"]
    angles = {round(math.degrees(m.position[0])) for m in js}
    assert angles <= {0, 90} and len(angles) == 2
    tp = c["taps"].msgs[-1]
    assert tp.phase_shifts_deg == (0.0, 180.0, 270.0, 90.0) and tp.ambient_count == 4
    assert [x.encoding for x in tp.taps] == ["mono16"] * 4 and 20 < tp.temperature_c < 80
    seqs = [m.seq_id for m in c["taps"].msgs]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    names = {s.name for m in c["diag"].msgs for s in m.status}
    for want in (f"{NS}/driver: capture", f"{NS}/driver: sensor", f"{NS}/driver: stage",
                 f"{NS}/processing: processing", f"{NS}/processing: malformed messages",
                 f"{NS}/cloud: cloud filter"):
        assert want in names, (want, names)
    # the processing diagnostics report the depth rate while depth flows (bounded wait: run on
    # its own this test starts before the first depth frame)
    def flowing(m):
        v = diagnostic_values(m, "processing: processing")
        return bool(v) and float(v["depth rate [Hz]"]) > 0.3
    assert c["diag"].wait_for(flowing, 60) is not None


def test_scattering_state_from_each_pair(system):
    c = system["c"]
    states = c["state"].wait(3, 30)
    taps = {m.header.stamp: m for m in c["taps"].msgs}
    for st in states[-3:]:
        assert st.valid and st.sigma > 0 and abs(st.sigma_i - st.alpha * st.sigma) < 1e-9
        assert 0.5 < st.valid_fraction <= 1 and st.backscatter_energy_dn > 0
        assert st.header.stamp == st.cross_stamp and st.header.frame_id == f"{NS}_optical_frame"
        # the constants it was computed with: the settings' backscatter model and, for the
        # robust estimator, its options and the k0 its descatterer used
        assert st.dop_origin == load_settings().dop_origin
        if st.robust_options:
            opts = yaml.safe_load(st.robust_options)
            assert opts["k0_in_fog"] in (None, st.k0) and isinstance(opts["fog_test"], bool)
        else:
            assert st.k0 == load_calibration().k0
        p, x = taps.get(st.parallel_stamp), taps.get(st.cross_stamp)
        if p is not None and x is not None:       # both still kept: the pair is real
            assert abs(p.angle_measured_deg) < 0.5 and abs(x.angle_measured_deg - 90) < 0.5
            assert (p.seq_id, x.seq_id) == (st.parallel_seq_id, st.cross_seq_id)
    # one state per pair in pair mode, every cross frame descattered
    sig = [s.sigma for s in states]
    assert np.std(sig) < 0.05 * np.mean(sig)              # one fog: a steady sigma


def test_services_check_their_arguments(system):
    rospy.wait_for_service(f"/{NS}/set_angle", 10)
    set_angle = rospy.ServiceProxy(f"/{NS}/set_angle", srv.SetAngle)
    r = set_angle(720.0)
    assert not r.success and "outside" in r.message
    r = set_angle(float("nan"))
    assert not r.success
    wr = rospy.ServiceProxy(f"/{NS}/write_register", srv.WriteRegister)
    r = wr(0x1001, 0)
    assert not r.success and "allow_register_writes" in r.message
    cap = rospy.ServiceProxy(f"/{NS}/capture_once", srv.CaptureOnce)
    r = cap(400.0)
    assert not r.success
    r = cap(90.0)
    assert r.success and len(r.taps.taps) == 4 and abs(r.taps.angle_measured_deg - 90) < 0.2
    home = rospy.ServiceProxy(f"/{NS}/home_stage", srv.HomeStage)
    assert not home(-1.0).success


def test_cloud_node_saves_pcd_and_ply(system, tmp_path):
    rospy.wait_for_service(f"/{NS}/save_cloud", 10)
    save = rospy.ServiceProxy(f"/{NS}/save_cloud", srv.SaveCloud)
    import open3d as o3d
    for name, binary in (("cloud.ply", True), ("cloud.pcd", False)):
        r = save(str(tmp_path / name), binary)
        assert r.success, r.message
        pcd = o3d.io.read_point_cloud(r.path)
        assert len(pcd.points) == r.n_points > 100
        z = np.asarray(pcd.points)[:, 2]
        assert 0.05 < z.min() and z.max() < 1.9            # metres, optical frame
    r = save(str(tmp_path / "cloud.txt"), True)
    assert not r.success and ".pcd or .ply" in r.message


def _diag_history(c, part, since):
    out = []
    for m, t in zip(list(c["diag"].msgs), list(c["diag"].times)):
        if t >= since:
            v = diagnostic_values(m, part)
            if v:
                out.append(v)
    return out


@pytest.mark.parametrize("device", ["sensor", "stage"])
def test_emulated_unplug_recovers_without_restart(system, device):
    c, master = system["c"], system["master"]
    pid = _node_pid(master, f"/{NS}/driver")
    fault = rospy.ServiceProxy(f"/{NS}/driver/sim_fault", srv.SimFault)
    seq0 = c["taps"].msgs[-1].seq_id
    t0 = time.monotonic()
    assert fault(device, "unplug", 2.0).success
    # frames resume after the replug (stage: re-homed first)
    got = c["taps"].wait_for(lambda m: m.seq_id > seq0 + 3 and c["taps"].times[
        c["taps"].msgs.index(m)] > t0 + 2.0, timeout=40)
    assert got is not None, system["launch"].output()[-3000:]
    hist = _diag_history(c, f"driver: {device}", t0)
    assert any(h["_level"] == 2 for h in hist), "the unplug was not reported as an error"
    assert hist[-1]["_level"] == 0, hist[-1]
    cap = _diag_history(c, "driver: capture", t0)[-1]
    assert int(cap["errors total"]) >= 1
    assert _node_pid(master, f"/{NS}/driver") == pid          # the same process
    assert system["launch"].alive()
    # and depth flows again
    d_seq = c["depth"].msgs[-1].header.stamp
    assert c["depth"].wait_for(lambda m: m.header.stamp > d_seq, timeout=20) is not None


def test_recorded_bag_replays_bit_identical(system, master):
    c = system["c"]
    c["depth"].wait(len(c["depth"].msgs) + 6, 30)
    c["taps"].wait(12, 60)          # run alone, the bag must still hold enough to replay
    system["rec"].stop()
    system["launch"].stop()
    live = {m.header.stamp: image_array(m).copy() for m in c["depth"].msgs}
    bag = system["bag"]
    assert bag.exists(), list(bag.parent.iterdir())
    import rosbag
    with rosbag.Bag(str(bag)) as b:
        n_taps = b.get_message_count(f"/{NS}/taps")
        assert n_taps >= 10
        assert b.get_message_count("/tf_static") >= 1
        span = b.get_end_time() - b.get_start_time()
    replayed = Collector(f"/{NS}/depth/image", Image, keep=1000)
    rdiag = Collector("/diagnostics", DiagnosticArray, keep=50,
                      predicate=lambda m: any("processing: processing" in s.name
                                              for s in m.status))
    try:
        # the last 15 s of the bag at half speed: a loaded machine must not make the replay
        # drop frames that the live node processed
        rp = Launch(master, "replay.launch", ns=NS, bag=str(bag), delay=3.0, rate=0.5,
                    start=f"{max(0.0, span - 15.0):.2f}", cloud="false").start()
        try:
            deadline = time.monotonic() + 60
            while rp.alive() and time.monotonic() < deadline:
                time.sleep(0.5)
            time.sleep(1.0)
        finally:
            rp.stop()
        msgs = sorted(replayed.msgs, key=lambda m: m.header.stamp)
    finally:
        replayed.close()
        rdiag.close()
        rospy.set_param("/use_sim_time", False)
        rospy.delete_param("/use_sim_time")
    live_diag = next((diagnostic_values(m, f"{NS}/processing: processing")
                      for m in reversed(c["diag"].msgs)
                      if diagnostic_values(m, f"{NS}/processing: processing")), {})
    rep_diag = diagnostic_values(rdiag.msgs[-1], "processing: processing") if rdiag.msgs else {}
    drops = {k: (live_diag.get(k), rep_diag.get(k)) for k in ("dropped cross",
                                                              "dropped parallel")}
    matched = [(m.header.stamp, image_array(m)) for m in msgs if m.header.stamp in live]
    assert len(matched) >= 5, (len(msgs), len(matched), drops)
    # the bag starts mid-stream: until the replay has formed the pair the live node's state
    # came from, its first frames (a cross frame paired with another parallel frame, the
    # parallel and moving frames descattered with that state, any_angle) may differ; from
    # the first identical frame on, every frame must be identical to the bit
    same = [np.array_equal(a, live[s], equal_nan=True) for s, a in matched]
    first = same.index(True) if True in same else len(same)
    assert first <= 4 and len(same) - first >= 3, (same, "dropped (live, replay):", drops)
    assert all(same[first:]), (same, "dropped (live, replay):", drops)
    assert all(m.encoding == "32FC1" and m.header.frame_id == f"{NS}_optical_frame"
               for m in msgs)
