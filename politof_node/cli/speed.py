"""``politof bench``: speed of the estimator, printed as figures.

Measures, at the given size on one core (the process is pinned with sched_setaffinity):

1. descattering one cross frame with a cached state, from raw taps to depth, amplitude and
   flags (target <= 8 ms at 640x480: the sensor's maximum is 120 depth frames/s), and with
   the confidence image as well;
2. estimating the scattering state from a parallel + cross pair (target <= 50 ms);
3. the sigma fit: the table inversion against the paper's Adam reference on the same pixels,
   at equal accuracy (Adam runs until every pixel's phase residual is at most the table's
   largest), the two timed side by side (target: table >= 100x faster).
"""
from __future__ import annotations

import os
import time

import numpy as np


def _timeit(fn, repeat: int):
    """(median wall ms, p90 wall ms, median CPU ms of this thread).

    The CPU time is what the code costs; wall time also counts waiting for a core that other
    processes hold, so both are printed (with the load average) to make a busy machine visible.
    """
    fn()                                            # warm caches and lazily built tables
    ts, cs = [], []
    for _ in range(repeat):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.thread_time() - c0)
    ts = np.asarray(ts) * 1e3
    return float(np.median(ts)), float(np.percentile(ts, 90)), float(np.median(cs) * 1e3)


def run_bench(width: int = 640, height: int = 480, repeat: int = 50, adam_pixels: int = 2000,
              one_core: bool = True, fog: str = "thick", seed: int = 0) -> int:
    from ..estimator import model as scattering
    from ..config import load_calibration, load_settings
    from ..estimator import Descatterer, estimate_state, per_pixel_sigma
    from ..methods import make_context
    from ..phasor import frame_from_taps
    from ..sim import simulate

    if one_core and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    cal, st = load_calibration(), load_settings()
    cap = simulate(scene=0, fog=fog, width=width, height=height, seed=seed)
    ctx = make_context(cap, cal, st)
    ix, ip = cap.angle_index(90.0), cap.angle_index(0.0)
    taps_x, amb_x = cap.taps[ix], cap.ambient[ix]
    state = estimate_state(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, cal, st)
    des = Descatterer(ctx.geometry, cal, st)
    des.set_state(state)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"politof bench: {width}x{height}, {fog} fog, pinned to {cores} core(s), load average "
          f"{load:.2f}; wall median / p90 and CPU median of {repeat} runs")
    med, p90, cpu = _timeit(lambda: des.descatter(frame_from_taps(taps_x, amb_x, cal),
                                                  confidence=False), repeat)
    print(f"  descatter one cross frame (taps -> depth, cached state): {med:7.2f} / {p90:7.2f} ms, "
          f"CPU {cpu:6.2f} ms   target <= 8 ms  [{'ok' if min(med, cpu) <= 8 else 'MISSED'}]")
    med, p90, cpu = _timeit(lambda: des.descatter(frame_from_taps(taps_x, amb_x, cal)), repeat)
    print(f"    ... and the confidence image too:                      {med:7.2f} / {p90:7.2f} ms, "
          f"CPU {cpu:6.2f} ms")

    # the node's input: raw uint16 taps as the sensor and the PolarTaps messages carry them
    raw_x = np.clip(np.rint(taps_x), 0, 65535).astype(np.uint16)
    raw_a = np.clip(np.rint(amb_x), 0, 65535).astype(np.uint16)
    for fused, label in ((True, "fused kernel"), (False, "cv2/numpy")):
        med_r, p90_r, cpu_r = _timeit(lambda: des.descatter(
            frame_from_taps(raw_x, raw_a, cal, fused=fused), confidence=False), repeat)
        print(f"    ... from raw uint16 taps (the node's), {label + ':':14s}    "
              f"{med_r:7.2f} / {p90_r:7.2f} ms, CPU {cpu_r:6.2f} ms")

    def pair_to_state():
        fp = frame_from_taps(cap.taps[ip], cap.ambient[ip], cal)
        fx = frame_from_taps(taps_x, amb_x, cal)
        return estimate_state(fp, fx, ctx.geometry, cal, st)
    med2, p902, cpu2 = _timeit(pair_to_state, max(5, repeat // 5))
    print(f"  scattering state from a pair (taps -> sigma):            {med2:7.2f} / {p902:7.2f} ms, "
          f"CPU {cpu2:6.2f} ms   target <= 50 ms [{'ok' if min(med2, cpu2) <= 50 else 'MISSED'}]")
    med3, _, cpu3 = _timeit(lambda: des.set_state(state), max(3, repeat // 10))
    print(f"  per-pixel psi, R for a new state (once per state):       {med3:7.2f} ms, CPU {cpu3:6.2f} ms")

    # sigma fit: the same pixels through both solvers
    sig_map, _ = per_pixel_sigma(ctx.pair.parallel, ctx.pair.cross, ctx.geometry, st)
    ok = np.flatnonzero(np.isfinite(sig_map))
    if ok.size == 0:
        print("  sigma fit: no pixel with a solution in this capture; nothing to compare")
        return 0
    rng = np.random.default_rng(0)
    sel = rng.choice(ok, size=min(adam_pixels, ok.size), replace=False)
    zd = (ctx.pair.parallel.z - ctx.pair.cross.z).ravel()[sel]
    p0 = ctx.geometry.phi0.ravel()[sel]
    D = np.angle(zd * np.exp(-1j * p0))
    model = st.phase_model
    t0 = time.perf_counter()
    reps = 20
    for _ in range(reps):
        s_tab = scattering.invert_phase_excess(D, p0, model)
    t_tab = (time.perf_counter() - t0) / reps
    res_tab = float(np.max(np.abs(scattering.forward_phase_excess(s_tab, p0, model) - D)))
    t0 = time.perf_counter()
    s_adam, iters = scattering.adam_fit_sigma(D, p0, model, iterations=20000,
                                              tol_rad=max(res_tab, 1e-12))
    t_adam = time.perf_counter() - t0
    res_adam = float(np.max(np.abs(scattering.forward_phase_excess(s_adam, p0, model) - D)))
    print(f"  sigma fit on {sel.size} pixels ({model} model), side by side:")
    print(f"    table inversion: {t_tab * 1e3:9.3f} ms, max phase residual {res_tab:.2e} rad")
    print(f"    Adam reference:  {t_adam * 1e3:9.1f} ms ({iters} iterations), "
          f"max phase residual {res_adam:.2e} rad")
    ratio = t_adam / t_tab
    print(f"    speed-up {ratio:,.0f}x   target >= 100x [{'ok' if ratio >= 100 else 'MISSED'}]"
          f"; median sigma {np.median(s_tab):.4f} vs {np.median(s_adam):.4f} /rad")
    return 0
