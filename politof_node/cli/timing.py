"""What each robust option costs per frame: CPU time at VGA on one core, cached state.

The frames come from the fast simulator (the cost does not depend on how the light was
simulated). Each configuration adds one option to the defaults; the table gives the CPU
median of ``repeat`` runs (thread time: what the code costs, independent of other processes
on a shared machine) of descattering one cross frame (phasor to depth and confidence), and of
the per-state work (scattering state from a pair; psi, R tables for a new state).
"""
from __future__ import annotations

import os
import time
from typing import Dict, List, Tuple

import numpy as np


def cpu_ms(fn, repeat: int) -> float:
    fn()
    ts = []
    for _ in range(repeat):
        c0 = time.thread_time()
        fn()
        ts.append(time.thread_time() - c0)
    # the 20th percentile: a shared machine's other processes only ever add time (cache
    # and memory-bus contention count even in CPU time)
    return float(np.percentile(ts, 20) * 1e3)


def measure(width: int = 640, height: int = 480, repeat: int = 30,
            one_core: bool = True) -> List[Tuple[str, float, float, float]]:
    """[(configuration, descatter ms, state ms, set_state ms)] at ``width`` x ``height``."""
    import cv2
    from ..config import load_calibration, load_settings
    from ..estimator import Descatterer, estimate_state
    from ..methods import make_context
    from ..sim import simulate
    from ..estimator import (ForwardDelayTable, RobustDescatterer, RobustSettings,
                             estimate_state_robust)
    if one_core and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        cal, st = load_calibration(), load_settings()
        cap = simulate(scene=0, fog="thick", width=width, height=height, seed=0)
        ctx = make_context(cap, cal, st)
        par, cross = ctx.pair.parallel, ctx.pair.cross
        rows = []
        base_state = estimate_state(par, cross, ctx.geometry, cal, st)
        d = Descatterer(ctx.geometry, cal, st)
        d.set_state(base_state)
        rows.append(("defaults (politof_node.estimator)",
                     cpu_ms(lambda: d.descatter(cross), repeat),
                     cpu_ms(lambda: estimate_state(par, cross, ctx.geometry, cal, st), 5),
                     cpu_ms(lambda: d.set_state(base_state), 3)))
        off = RobustSettings.off()
        delay = ForwardDelayTable([0.004, -0.001], 2.0)
        configs: Dict[str, RobustSettings] = {
            "robust, every option off (= defaults)": off,
            "+ fog test": off.with_(fog_test=True),
            "+ k0 in fog": off.with_(k0_in_fog=0.68),
            "+ weighted sigma": off.with_(weighted_sigma=True),
            "+ truncated sigma": off.with_(truncate_sigma=True),
            "+ guided A (instead of box)": off.with_(regularization="guided"),
            "+ truncation (1 iteration)": off.with_(truncate_iterations=1),
            "+ forward delay": off.with_(forward_delay=delay),
            "+ noise confidence": off.with_(noise_confidence=True),
            "robust defaults (RobustSettings())": RobustSettings(k0_in_fog=0.68),
            "robust defaults without the noise confidence":
                RobustSettings(k0_in_fog=0.68, noise_confidence=False),
            "robust, real-time profile (box A, no noise confidence)":
                RobustSettings(k0_in_fog=0.68, regularization="box", noise_confidence=False),
        }
        for name, rs in configs.items():
            s = estimate_state_robust(par, cross, ctx.geometry, cal, st, rs)
            r = RobustDescatterer(ctx.geometry, cal, st, rs)
            r.set_state(s)
            rows.append((name, cpu_ms(lambda: r.descatter(cross), repeat),
                         cpu_ms(lambda: estimate_state_robust(par, cross, ctx.geometry, cal,
                                                               st, rs), 5),
                         cpu_ms(lambda: r.set_state(s), 3)))
        return rows
    finally:
        cv2.setNumThreads(threads)


def timing_table(width: int = 640, height: int = 480, repeat: int = 40) -> str:
    """Markdown table of :func:`measure`."""
    rows = measure(width, height, repeat)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [f"Cost per frame at {width}x{height}, one core, 20th percentile of the CPU time of "
             f"{repeat} runs "
             f"(load average {load:.1f} while measuring):", "",
             "| configuration | descatter one cross frame [ms] | state from a pair [ms] | "
             "new state: psi, R [ms] |", "|---|---|---|---|"]
    for name, a, b, c in rows:
        lines.append(f"| {name} | {a:.1f} | {b:.1f} | {c:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(timing_table())
