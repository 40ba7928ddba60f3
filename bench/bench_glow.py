#!/usr/bin/env python3
"""CPU cost of the glow removal per VGA frame on one core, beside the descattering.

    python bench/bench_glow.py [--size 640x480] [--repeat 40]

A thick-fog capture of the fast simulator (the cost does not depend on how the light was
simulated) is descattered by the robust defaults with and without a glow PSF
(``politof_node.estimator.glow``, the Monte Carlo fit of ``MONTE_CARLO_PSF``), with a cached
state; the removal alone (``GlowRemoval.remove`` on the descattered target phasor) is timed
too. Figures: the 20th percentile of the thread CPU time of ``repeat`` runs (other processes
on a shared machine only ever add time), one core, OpenCV single-threaded.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from politof_node.cli.timing import cpu_ms  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--repeat", type=int, default=40)
    a = ap.parse_args(argv)
    import cv2
    from politof_node.config import load_calibration, load_settings
    from politof_node.estimator import RobustDescatterer, estimate_state_robust, robust_settings_for
    from politof_node.estimator.glow import MONTE_CARLO_PSF, GlowRemoval
    from politof_node.methods import make_context
    from politof_node.sim import simulate
    w, h = (int(v) for v in a.size.lower().split("x"))
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    cal, st = load_calibration(), load_settings()
    ctx = make_context(simulate(scene=0, fog="thick", width=w, height=h, seed=0), cal, st)
    rs = robust_settings_for(cal)
    state = estimate_state_robust(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, cal, st, rs)
    plain = RobustDescatterer(ctx.geometry, cal, st, rs)
    glow = RobustDescatterer(ctx.geometry, cal, st, rs.with_(glow=MONTE_CARLO_PSF))
    plain.set_state(state)
    glow.set_state(state)
    cross = ctx.pair.cross
    rem = GlowRemoval(MONTE_CARLO_PSF, ctx.geometry.shape, ctx.geometry.phi0)
    zr = np.ascontiguousarray(cross.re)
    zi = np.ascontiguousarray(cross.im)
    t_plain = cpu_ms(lambda: plain.descatter(cross), a.repeat)
    t_glow = cpu_ms(lambda: glow.descatter(cross), a.repeat)
    t_rem = cpu_ms(lambda: rem.remove(zr, zi, state.sigma), a.repeat)
    print(f"{w}x{h}, one core, 20th percentile of {a.repeat} runs, load average "
          f"{os.getloadavg()[0]:.2f}:")
    print(f"  robust descatter without glow removal: {t_plain:.2f} ms")
    print(f"  robust descatter with glow removal:    {t_glow:.2f} ms "
          f"(+{t_glow - t_plain:.2f} ms)")
    print(f"  glow removal alone:                    {t_rem:.2f} ms "
          f"(grid /{rem.factor}, {rem.iterations} iterations)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
