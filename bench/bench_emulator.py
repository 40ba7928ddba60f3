#!/usr/bin/env python3
"""What one capture costs the emulated MLX75027 (``sim://sensor``) at 640x480: wall and CPU
time per capture (four phases and the ambient frame, through the USB bridge emulation and
the driver's decoding), and the share of the pixel noise model
(``politof_node.sim.sensor.SensorModel.digitize``) in it, by cProfile.

    python bench/bench_emulator.py [--captures 10] [--size 640x480]

It explains the rate of ``bench/bench_ros.py --source driver``: the emulator renders every
frame with photon and read noise in the driver's process. A capture is two frame sets (the
four phases lit, then with the illumination off) at the sensor's frame rate, 30 Hz by
default, so its wall time cannot drop below about 67 ms; CPU below that is what the
emulator leaves to the rest of the system. ``POLITOF_NUMBA=0`` runs the numpy reference of
the rendering and RAW12 kernels (``politof_node/kernels.py``) for comparison.
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--captures", type=int, default=10)
    p.add_argument("--size", default="640x480")
    a = p.parse_args(argv)
    w, h = (int(x) for x in a.size.split("x"))
    from politof_node.devices.registry import open_sensor
    s = open_sensor(f"sim://sensor?world=bench&scene=0&fog=thick&width={w}&height={h}")
    for _ in range(2):
        s.capture()
    t, c = time.perf_counter(), time.process_time()
    for _ in range(a.captures):
        s.capture()
    wall = (time.perf_counter() - t) / a.captures * 1e3
    cpu = (time.process_time() - c) / a.captures * 1e3
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(a.captures):
        s.capture()
    prof.disable()
    st = pstats.Stats(prof)
    noise = sum(v[3] for k, v in st.stats.items()          # SensorModel.digitize, inclusive
                if k[2] == "digitize" and k[0].endswith("sensor.py"))
    total = sum(v[2] for v in st.stats.values())
    print(f"emulated capture at {w}x{h}: wall {wall:.1f} ms, CPU {cpu:.1f} ms per capture; "
          f"noise model (digitize) {1e3 * noise / a.captures:.1f} ms of "
          f"{1e3 * total / a.captures:.1f} ms profiled")
    return 0


if __name__ == "__main__":
    sys.exit(main())
