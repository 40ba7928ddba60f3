"""The processing node with a multi-frequency method: PolarTaps at 80, 60 and 50 MHz in, depth
beyond one phase cycle (1.87 m at 80 MHz) out, the ambiguous share in the diagnostics."""
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import rospy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image

from politof_node.msg import PolarTaps
from politof_node.ros.harness import Collector, Launch, diagnostic_values, wait_connections
from politof_node.ros.taps import capture_msgs

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from test_range import SET, open_model_capture, steps  # noqa: E402

NS = "range"


def test_unwrapped_depth_beyond_one_cycle_from_multi_frequency_taps(master, tmp_path):
    depth = steps()
    cap = open_model_capture(depth)
    cap = dataclasses.replace(cap, taps=np.rint(cap.taps).astype(np.float32),
                              ambient=np.rint(cap.ambient).astype(np.float32),
                              meta={"saturation_dn": 4095.0})
    cfg = yaml.safe_load((Path(__file__).resolve().parents[2] / "config"
                          / "processing_node.yaml").read_text())
    # an open scene's calibration: fog from the window, no back wall (fog_end null, which a
    # ROS parameter cannot hold: it comes in the calibration file)
    cal = yaml.safe_load((Path(__file__).resolve().parents[2] / "config"
                          / "calibration.yaml").read_text())
    cal.update(fog_start={"kind": "plane", "value_m": 0.02}, fog_end=None, saturation_dn=4095.0)
    cal_path = tmp_path / "calibration.yaml"
    cal_path.write_text(yaml.safe_dump(cal))
    cfg.update(method="range", state_lag_s=0.0,
               settings={"max_depth_m": 14.0, "frequencies_hz": SET, "phase_model": "exact",
                         "dop_origin": "camera", "backscatter_smoothing_px": 0,
                         "min_amplitude_dn": 0.5})
    cfg_path = tmp_path / "processing_node.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    got = Collector(f"/{NS}/depth/image", Image, keep=20)
    diag = Collector("/diagnostics", DiagnosticArray, keep=200,
                     predicate=lambda m: any(f"{NS}/processing" in s.name for s in m.status))
    with Launch(master, "politof.launch", ns=NS, driver="false", cloud="false", method="range",
                calibration=str(cal_path), processing_node_config=str(cfg_path)) as launch:
        pub = rospy.Publisher(f"/{NS}/taps", PolarTaps, queue_size=50)
        assert wait_connections(pub, 1, 60), launch.output()[-2000:]
        for k in range(10):
            t0 = rospy.Time.now()
            for fi, f in enumerate(SET):
                for m in capture_msgs(cap.at_frequency(f), t0 + rospy.Duration(0.01 * fi),
                                      seq_id=10 * k + 2 * fi, dt_s=0.001):
                    pub.publish(m)
                    time.sleep(0.05)
            if got.wait(1, 2.0):
                break
        msgs = got.wait(1, 30)
        assert msgs, launch.output()[-3000:]
        m = msgs[-1]
        d = np.frombuffer(m.data, np.float32).reshape(m.height, m.width)
        assert np.isfinite(d).mean() > 0.99, launch.output()[-3000:]
        assert np.nanmax(d) > 12.0
        assert np.nanmax(np.abs(d - depth)) < 0.02

        def reported(msg):
            v = diagnostic_values(msg, f"{NS}/processing: processing")
            return v is not None and "ambiguous unwrap share" in v
        dm = diag.wait_for(reported, timeout=15)
        assert dm is not None, launch.output()[-2000:]
        v = diagnostic_values(dm, f"{NS}/processing: processing")
        assert float(v["ambiguous unwrap share"]) < 0.01
