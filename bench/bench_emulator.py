#!/usr/bin/env python3
"""Captures per second of the emulated MLX75027 (``sim://sensor``) on one core, through the
whole path the driver uses: the driver asks the emulated bridge over pyusb for frames, the
bridge renders them at the stage's polarizer angle (cached noise-free means, per-frame noise,
digitizing, RAW12 packing, the frame stream) and the driver reassembles and decodes them.

    python bench/bench_emulator.py [--sizes 320x240,640x480] [--seconds 5] [--core 0]
                                   [--profile]

Two figures per size: ``stream``, the lit frame sets of ``MLX75027Sensor.frame_sets`` (four
phases: what the continuous and sweep modes publish), and ``capture``, ``capture()`` with its
ambient set (eight phases: what a stage visit takes). The emulator and the driver share a
virtual clock (``virtual_time=1``), so the sensor's frame rate does not bound the figures:
they are what one core can produce, the rest of a 30 Hz stream's time is left to the rest of
the system. The process is pinned to ``--core``; the load average is printed next to the
figures, because on a shared machine other jobs on that core slow it down. ``--profile``
adds cProfile's top functions of the stream at each size. ``POLITOF_NUMBA=0`` runs the numpy
reference of the kernels (``politof_node/kernels.py``) for comparison.
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ARRAY_WIDTH = 640


def _rate(step, seconds: float):
    """(calls per second of wall time, CPU ms per call) of ``step`` over ``seconds``."""
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds or n < 3:
        step()
        n += 1
    wall = time.perf_counter() - t0
    return n / wall, (time.process_time() - c0) / n * 1e3


def bench_size(width: int, height: int, seconds: float, profile: bool) -> None:
    from politof_node.devices.mlx75027 import SensorConfig
    from politof_node.devices.registry import open_sensor
    url = (f"sim://sensor?world=bench-{width}x{height}&scene=0&fog=thick&width={width}"
           f"&height={height}&virtual_time=1")
    with open_sensor(url, SensorConfig(binning=ARRAY_WIDTH // width)) as s:
        stream = s.frame_sets()
        for _ in range(3):                   # world, backscatter and caches built
            next(stream)
        load = os.getloadavg()[0]
        sets, sets_cpu = _rate(lambda: next(stream), seconds)
        caps, caps_cpu = _rate(s.capture, seconds)
        print(f"{width}x{height}: stream {sets:.1f} frame sets/s ({sets_cpu:.1f} ms CPU each), "
              f"capture {caps:.1f} captures/s ({caps_cpu:.1f} ms CPU each); "
              f"load average {load:.2f} before, {os.getloadavg()[0]:.2f} after", flush=True)
        if profile:
            prof = cProfile.Profile()
            prof.enable()
            for _ in range(20):
                next(stream)
            prof.disable()
            pstats.Stats(prof).sort_stats("tottime").print_stats(12)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="320x240,640x480")
    p.add_argument("--seconds", type=float, default=5.0, help="per figure")
    p.add_argument("--core", type=int, default=0, help="the one core to run on")
    p.add_argument("--profile", action="store_true")
    a = p.parse_args(argv)
    os.sched_setaffinity(0, {a.core})
    from politof_node import kernels
    print(f"one core ({a.core}) of {os.cpu_count()}, kernels "
          f"{'on' if kernels.ENABLED else 'off (numpy reference)'}")
    for size in a.sizes.split(","):
        w, h = (int(x) for x in size.split("x"))
        bench_size(w, h, a.seconds, a.profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
