"""Depth from frames at any polarizer angle, in the simulator: RMSE at 45 deg and during
stage moves against cross frames, at each fog density.

For each fog density: one parallel + cross pair gives the state (and its polarized part,
box-smoothed as the processing node does); then ``--frames`` fresh noisy frames are rendered
at cross (90 deg), at 45 deg and during a move from cross to parallel and back at the
K10CR1's 10 deg/s and the sensor's 30 Hz (each phase frame rendered at its own angle, the
frame labelled with the angle at the middle of its exposure, as the driver's interpolation
gives it), and each is descattered by :class:`politof_node.stream.ProcessingCore` with
``any_angle``. Printed: the median per-frame depth RMSE [cm] by angle class and the ratio of
the 45 deg one to the cross one (the target: <= 1.5).

    python bench/bench_angle.py                       (320x240, 12 frames per class)
    python bench/bench_angle.py --size 160x120 --frames 6
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from politof_node.config import load_calibration, load_settings  # noqa: E402
from politof_node.evaluate import depth_metrics  # noqa: E402
from politof_node.sim import World  # noqa: E402
from politof_node.sim.world import TAP_SHIFTS_RAD  # noqa: E402
from politof_node.stream import DecodedTaps, ProcessingCore  # noqa: E402

FMOD = 80e6
WANTS = {"depth"}
#: (label, |angle - 90| bounds [deg]) of the moving frames' classes
MOVE_CLASSES = (("moving 75-105", 0.0, 15.0), ("moving 45-75", 15.0, 45.0),
                ("moving 0-45", 45.0, 90.01))


def frame_at(world, angles_deg, stamp, seq):
    """A DecodedTaps whose four phases are rendered at ``angles_deg`` (one per phase: a
    frame during a move) and labelled with their mean."""
    taps = np.stack([world.render_phase_frames(a, FMOD, [s])[0]
                     for a, s in zip(angles_deg, TAP_SHIFTS_RAD)])
    amb = world.render_phase_frames(float(np.mean(angles_deg)), FMOD, [0.0], None, False)[0]
    a = float(np.mean(angles_deg))
    off = abs((a - 90.0 + 90.0) % 180.0 - 90.0)
    kind = "cross" if off < 1e-9 else "parallel" if abs(off - 90.0) < 1e-9 else "angled"
    return DecodedTaps(stamp=stamp, seq_id=seq, kind=kind, angle_deg=a,
                       taps=np.clip(np.rint(taps), 0, 65535).astype(np.uint16),
                       ambient=np.clip(np.rint(amb), 0, 65535).astype(np.uint16),
                       tap_order=[0, 1, 2, 3], fmod_hz=FMOD, K=world.K, dist=None,
                       light_offset_m=world.camera.light_offset_m,
                       saturation_dn=float(world.sensor.saturation_dn))


def move_angles(n_frames, velocity_deg_s=10.0, rate_hz=30.0):
    """Per-phase angles of ``n_frames`` frames taken during a move 90 -> 0 -> 90 deg."""
    step = velocity_deg_s / rate_hz / 4.0           # per phase [deg]
    path = np.concatenate([np.arange(90.0, 0.0, -step), np.arange(0.0, 90.0, step)])
    starts = np.linspace(0, len(path) - 4, n_frames).astype(int)
    return [path[s:s + 4] for s in starts]


def bench_fog(fog, W, H, n, smoothing_px, seed):
    world = World.from_params(scene=0, fog=fog, width=W, height=H, seed=seed)
    gt = world.depth_gt
    core = ProcessingCore(load_calibration(), load_settings(), any_angle=True,
                          polarized_smoothing_px=smoothing_px)
    core.process(frame_at(world, [90.0] * 4, 0.0, 0), WANTS)
    core.process(frame_at(world, [0.0] * 4, 0.1, 1), WANTS)
    rmse = {}
    t, seq = 1.0, 2

    def score(label, angles):
        nonlocal t, seq
        outs = core.process(frame_at(world, angles, t, seq), WANTS)
        t, seq = t + 0.033, seq + 1
        if outs:
            rmse.setdefault(label, []).append(depth_metrics(outs[-1].images["depth"], gt).rmse_cm)

    for _ in range(n):
        score("cross 90", [90.0] * 4)
        score("45", [45.0] * 4)
    for a in move_angles(3 * n):
        off = abs(float(np.mean(a)) - 90.0)
        label = next(lab for lab, lo, hi in MOVE_CLASSES if lo <= off < hi)
        score(label, a)
    return {k: float(np.median(v)) for k, v in rmse.items()}, {k: len(v) for k, v in rmse.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="320x240")
    p.add_argument("--frames", type=int, default=12, help="frames per class")
    p.add_argument("--fogs", default="thin,medium,thick")
    p.add_argument("--smoothing-px", type=int, default=5,
                   help="box smoothing of the polarized part (the node's default)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    W, H = (int(v) for v in a.size.split("x"))
    print(f"{W}x{H}, {a.frames} frames per class, polarized part smoothed over "
          f"{a.smoothing_px} px; median per-frame depth RMSE [cm]")
    cols = ["cross 90", "45"] + [c for c, *_ in MOVE_CLASSES]
    print("| fog | " + " | ".join(cols) + " | 45 / cross |")
    print("|---" * (len(cols) + 2) + "|")
    for fog in a.fogs.split(","):
        r, n = bench_fog(fog, W, H, a.frames, a.smoothing_px, a.seed)
        ratio = r.get("45", math.nan) / r.get("cross 90", math.nan)
        print(f"| {fog} | " + " | ".join(f"{r.get(c, math.nan):.2f} ({n.get(c, 0)})"
                                          for c in cols) + f" | {ratio:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
