"""Never blind: the whole emulated system (sim.launch at 160x120, a real roscore) keeps
publishing depth while the stage turns (sweep mode, frames with interpolated angles) and
while the stage is unplugged (continuous mode: the last state, then plain depth flagged not
descattered once it is older than max_state_age_s), and reports each degraded mode with its
age on /diagnostics; the stage re-homes after the replug without a node restart."""
import time

import numpy as np
import rospy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image

from politof_node import srv
from politof_node.estimator import NO_SIGMA
from politof_node.msg import PolarTaps, ScatteringState
from politof_node.ros.conversions import image_array
from politof_node.ros.harness import Collector, Launch, diagnostic_values


def collectors(ns):
    return {
        "taps": Collector(f"/{ns}/taps", PolarTaps, keep=3000),
        "depth": Collector(f"/{ns}/depth/image", Image, keep=3000),
        "flags": Collector(f"/{ns}/flags/image", Image, keep=3000),
        "state": Collector(f"/{ns}/scattering_state", ScatteringState, keep=200),
        "diag": Collector("/diagnostics", DiagnosticArray, keep=3000),
    }


def close(c):
    for x in c.values():
        x.close()


def diag_history(c, part, since=0.0):
    out = []
    for m, t in zip(list(c["diag"].msgs), list(c["diag"].times)):
        v = diagnostic_values(m, part)
        if v and t >= since:
            v["_t"] = t
            out.append(v)
    return out


def test_sweep_mode_gives_depth_during_every_move(master, tmp_path):
    ns = "blind_sweep"
    c = collectors(ns)
    drv_log = tmp_path / "driver_timing.csv"
    with Launch(master, "sim.launch", ns=ns, binning=4, mode="sweep", time_scale=2,
                fit_window_s=6.0, cloud="false", driver_timing_log=str(drv_log)) as launch:
        # the first state comes from the fit over the first legs of the sweep
        first = c["state"].wait(1, 120)
        assert first, launch.output()[-3000:]
        n0 = len(c["taps"].msgs)

        def fits(m):
            v = diagnostic_values(m, f"{ns}/processing: scattering state")
            return v is not None and int(v["window_fits"]) >= 3
        assert c["diag"].wait_for(fits, 120), launch.output()[-3000:]
        taps = list(c["taps"].msgs)[n0:]
        depth_stamps = {m.header.stamp for m in c["depth"].msgs}
    moving = [m for m in taps if m.moving]
    assert len(moving) >= 30, len(moving)
    angles = np.array([m.angle_measured_deg for m in moving])
    assert angles.min() < 60 and angles.max() > 120        # between the sweep's ends
    assert np.all(np.isfinite(angles))
    # no parallel and no cross frame is needed: frames during moves give depth (a frame may
    # be dropped by the newest-frame-wins hand-over when the machine is loaded)
    got = sum(m.header.stamp in depth_stamps for m in moving)
    assert got >= 0.8 * len(moving), (got, len(moving))
    lv = [d for d in diag_history(c, f"{ns}/processing: scattering state")][-1]
    assert lv["last depth descattered"] == "True", lv
    # the driver's timing log: a line per published capture, numbered one by one, each
    # capture's times in order (read-out start, data in, handed to rospy, returned)
    from politof_node.ros.driver_node import TIMING_HEADER
    lines = drv_log.read_text().splitlines()
    assert lines[0] == TIMING_HEADER
    rows = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    assert np.all(np.diff(rows[:, 0]) == 1)
    assert np.all(np.diff(rows[:, 1:], axis=1) >= 0), rows[np.any(np.diff(rows[:, 1:],
                                                                        axis=1) < 0, axis=1)]
    logged = {int(r[0]): r[1] for r in rows}
    assert all(abs(logged[m.seq_id] - m.header.stamp.to_sec()) < 1e-5 for m in taps)
    close(c)


def test_stage_unplug_keeps_depth_flowing_then_flags_it_and_rehomes(master):
    ns = "blind_unplug"
    c = collectors(ns)
    with Launch(master, "sim.launch", ns=ns, binning=4, mode="continuous",
                parallel_every_s=5.0, max_state_age_s=6.0, cloud="false") as launch:
        assert len(c["state"].wait(2, 120)) >= 2, launch.output()[-3000:]
        fault = rospy.ServiceProxy(f"/{ns}/driver/sim_fault", srv.SimFault)
        fault.wait_for_service(30)
        # unplug while the stage stands at cross, just after a parallel visit
        n_state = len(c["state"].msgs)
        c["state"].wait(n_state + 1, 60)
        after = c["state"].msgs[-1].header.stamp
        assert c["taps"].wait_for(lambda m: m.header.stamp > after and not m.moving
                                  and m.angle_commanded_deg == 90.0, 30)
        t0 = time.monotonic()
        assert fault("stage", "unplug", 12.0).success
        time.sleep(12.0)
        t_replug = time.monotonic()
        # back: re-homed, then the schedule resumes (a parallel visit gives a new state)

        def stage_ok(m):
            v = diagnostic_values(m, f"{ns}/driver: stage")
            return v is not None and v["_level"] == 0 and int(v["reconnects"]) >= 1
        assert c["diag"].wait_for(stage_ok, 90), launch.output()[-3000:]
        n_state = len(c["state"].msgs)
        assert len(c["state"].wait(n_state + 1, 60)) > n_state
        time.sleep(2.0)                          # a diagnostics period or two
        t_end = time.monotonic()
        depth = [(m, t) for m, t in zip(list(c["depth"].msgs), list(c["depth"].times))]
        flags = [(m, t) for m, t in zip(list(c["flags"].msgs), list(c["flags"].times))]
    during = [t for _, t in depth if t0 + 1.0 < t < t_replug]
    assert len(during) >= 30, len(during)                     # depth flowed while unplugged
    gaps = np.diff(during)
    assert gaps.max() < 2.0, gaps.max()
    # descattered with the last state first, then (older than 6 s) plain and flagged
    fl = [(image_array(m), t) for m, t in flags if t0 + 1.0 < t < t_replug]
    early = [f for f, t in fl if t < t0 + 4.0]
    late = [f for f, t in fl if t > t0 + 9.0]
    assert early and late
    assert all(not np.all(f & NO_SIGMA) for f in early)
    assert all(np.all(f & NO_SIGMA) for f in late)
    stage = diag_history(c, f"{ns}/driver: stage", t0)
    lost = [d for d in stage if d["_level"] == 2]
    assert lost and "stage lost for" in lost[-1]["_message"]
    assert float(lost[-1]["lost for [s]"]) > 5.0
    assert stage[-1]["_level"] == 0 and int(stage[-1]["reconnects"]) >= 1
    cap = diag_history(c, f"{ns}/driver: capture", t0)
    assert any(d["_message"].startswith("degraded: stage lost") for d in cap)
    st = diag_history(c, f"{ns}/processing: scattering state", t0)
    old = [d for d in st if "older than max_state_age_s" in d["_message"]]
    assert old and old[-1]["_level"] == 1 and float(old[-1]["state age [s]"]) > 6.0
    assert old[-1]["last depth descattered"] == "False"
    assert st[-1]["_level"] == 0 and t_end > t_replug
    close(c)
