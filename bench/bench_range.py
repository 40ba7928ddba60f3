#!/usr/bin/env python3
"""Depth to 15 m (docs/RANGE.md): figures of the ``range`` method against conventional
multi-frequency ToF on the same cross frames with the same unwrapping (``cross-mf``).

    python bench/bench_range.py [--scene bench|corridor|road] [--size 160x120]
                                [--visibilities 0,15,8,4] [--seed 0] [--min-amplitude 2]
                                [--timing-size 640x480] [--repeat 20] [--no-timing]
                                [--timing-visibilities 8,0] [--stages] [--wrap-table]

Prints, per visibility V (sigma_t = 3.912 / V; 0: clear air) and range bin (0-1.87,
1.87-4, 4-8, 8+ m), over the scene's object pixels (the simulator's corridor and road:
the pixels that see an object; the benchmark's own corridor: every lit surface pixel):

- ``visible``: the pixels whose direct return at the highest frequency (the simulator's
  fog-attenuated target component behind the detector polarizer, not an estimate) is above
  3 sigma of the tap noise of the cross frame;
- ``coverage``: the share of those that get a depth;
- ``gross``: the share of published pixels more than 0.5 m off (wrong wraps, backscatter
  read as a surface);
- ``rmse``: over the pixels that both methods get within 0.5 m, for each method;
  ``own rmse`` over the pixels the method itself gets within 0.5 m.

The calibration has the near-field constants (``NearField()``, docs/RANGE.md) unless
``--closed-forms``.

Then the set's unambiguous range, with ``--wrap-table`` the wrong-wrap and ambiguous shares
of candidate sets against the amplitude SNR (synthetic phasors, the unwrapping of
:mod:`politof_node.estimator.unwrap`), and the CPU time of descattering and unwrapping all
F frequencies of one depth frame at ``--timing-size`` on one core (``thread_time``, the
process pinned to one core: the machine is shared, so wall time is printed beside it), in
the benchmark corridor at each of ``--timing-visibilities`` (at 8 m the first unwrapping
puts every pixel at the backscatter's path and the surface-truncated pass runs on all of
them; in clear air the state is valid, sigma ~0.003 /m, and both passes run too), with
``--stages`` by stage.

``--scene corridor`` or ``road``: the simulator's open scenes (``sim.rangeset``, with their
ground truth). ``--scene bench`` (the default until those were there): a corridor 2 m wide
and 2.2 m high to 12 m, with boards at 2.5, 4, 6 and 9 m, built with the fast simulator's
primitives (open fog from a window 2 cm in front of the lens, backscatter ending at each
surface, no interreflections), its source 6.25 x the chamber's design point (the chamber's is
set for 0.6 m; this one for 1.5 m), so that a board at 8 m in clear air is seen.
``--min-amplitude`` 2 DN by default: below the chamber's 4 DN, because the unwrapping's own
noise test decides (no wrong wrap at 2 DN in clear air); the 4 DN threshold would leave out
visible pixels between 3 tap sigma and 4 DN.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BINS = ((0.0, 1.87), (1.87, 4.0), (4.0, 8.0), (8.0, np.inf))
WINDOW_M = 0.02
MAX_DEPTH_M = 14.0


def settings(args, freqs):
    """The benchmark's :class:`~politof_node.config.Settings` for the frequency set
    ``freqs`` [Hz]."""
    from politof_node.config import Settings
    return Settings(max_depth_m=MAX_DEPTH_M, frequencies_hz=list(freqs),
                    unwrap_backscatter_error=args.eta, dop_origin=args.dop_origin,
                    nearfield_backscatter_error=args.nearfield_eta,
                    min_amplitude_dn=args.min_amplitude)


def corridor_world(width: int, height: int, visibility_m: float, seed: int):
    """The benchmark's open corridor (module docstring) in fog of visibility ``visibility_m``
    [m] (0: clear air)."""
    from politof_node.sim.fog import Fog
    from politof_node.sim.geometry import Camera, Chamber, Rect, Scene
    from politof_node.sim.world import DEFAULT_SOURCE_CONSTANT, World
    walls = Chamber(x=(-1.0, 1.0), y=(-1.0, 1.2), z=(WINDOW_M, 12.0), walls=0.3, floor=0.3,
                    ceiling=0.3, back=0.5)
    boards = [Rect((0.45, 0.2, 2.5), (0.3, 0.5), reflectance=0.6),
              Rect((-0.5, 0.0, 4.0), (0.35, 0.6), reflectance=0.5),
              Rect((0.3, 0.1, 6.0), (0.4, 0.6), reflectance=0.6),
              Rect((-0.3, 0.0, 9.0), (0.5, 0.7), reflectance=0.7)]
    sigma_t = 3.912 / visibility_m if visibility_m > 0 else 0.0
    fog = Fog(sigma_t=sigma_t, z_start_m=WINDOW_M, z_end_m=60.0, truncate_at_surface=True,
              name=f"V={visibility_m:g} m")
    return World(Scene(boards, walls, name="bench corridor"), fog, Camera.default(width, height),
                 seed=seed, source_constant=DEFAULT_SOURCE_CONSTANT * (1.5 / 0.6) ** 2)


def visible_mask(world, cap, f_hz: float):
    """Surface pixels whose direct return at ``f_hz`` is above 3 sigma of the tap noise."""
    e = world.expected_phasors(f_hz)
    tp, tu = world._transmissions(90.0)
    dn = world.sensor.tint_s * world.sensor.conversion_gain_dn_per_e      # e-/s -> DN
    direct = np.abs(tp * e.z_target_pol + tu * e.z_target_unpol) * dn
    s, _ = e.at_angle(90.0, world.polarizer_leak)
    g = world.sensor.conversion_gain_dn_per_e
    tap_sd = np.sqrt(g * s * dn + (world.sensor.read_noise_e * g) ** 2)
    return np.isfinite(cap.depth_gt) & (direct > 3 * tap_sd)


def calibration(world, freqs, fog_start_m: float = WINDOW_M, nearfield: bool = True,
                changes=None):
    """The open scene's calibration: the window's fog start, ``fog_end`` null, k0 per
    frequency, and with ``nearfield`` the near-field constants (``NearField()``'s defaults:
    the emission exponent and polarizer leak of the rig, the phase function of water fog),
    ``changes`` {name: value} of them (the estimator's only: the simulator is unchanged)."""
    from politof_node.config import Calibration, FogStart, NearField
    return Calibration(fog_start=FogStart("plane", fog_start_m), fog_end=None,
                       k0_by_fmod={int(round(f / 1e6)): world.sensor.k0(f) for f in freqs},
                       nearfield=NearField(**(changes or {})) if nearfield else None)


def scene_world(args, V: float):
    """(world, whether the world has a ground truth of objects and direct return) of the
    scene asked for at visibility ``V`` [m] (0: clear air)."""
    W, H = args.size
    if args.scene == "bench":
        return corridor_world(W, H, V, args.seed), False
    from politof_node.sim.rangeset import range_world
    names = {0.0: "clear", 15.0: "vis15", 8.0: "vis8", 4.0: "vis4"}
    fog = names[V] if V in names else 3.912 / V
    return range_world(args.scene, fog, (W, H), args.seed), True


def run_visibility(V, args, freqs):
    from politof_node.methods import get_method, make_context
    world, has_truth = scene_world(args, V)
    cap = world.capture(fmod_hz=freqs)
    cal = calibration(world, freqs, args.fog_start, not args.closed_forms, args.nearfield_set)
    st = settings(args, freqs)
    ctx = make_context(cap, cal, st)
    gt = cap.depth_gt
    if has_truth:
        truth = world.truth(freqs, angle_deg=90.0)
        objects = truth.object_mask & np.isfinite(gt)
        vis = truth.direct_visible(3.0)[int(np.argmax(freqs))] & objects
    else:
        objects = np.isfinite(gt)
        vis = visible_mask(world, cap, max(freqs))
    outs = {m: get_method(m)(ctx) for m in ("range", "cross-mf")}
    right = {m: np.isfinite(o.depth) & (np.abs(o.depth - gt) <= 0.5) for m, o in outs.items()}
    both = right["range"] & right["cross-mf"]
    print(f"\nV = {V:g} m" if V else "\nclear air", f"(sigma_t {3.912 / V if V else 0:.3f} /m)",
          flush=True)
    print(f"{'bin [m]':>10} {'pixels':>7} {'visible':>8} | {'method':>8} {'publ.':>6} "
          f"{'cover':>6} {'gross':>7} {'rmse cm':>8} {'own rmse':>8}")
    rows = []
    for lo, hi in BINS + ((1.87, np.inf),):
        b = objects & (gt >= lo) & (gt < hi)
        name = f"{lo:g}-{hi:g}" if np.isfinite(hi) else f"{lo:g}+"
        if lo == 1.87 and not np.isfinite(hi):
            name = ">1.87"
        for m, o in outs.items():
            pub = b & np.isfinite(o.depth)
            gross = pub & (np.abs(o.depth - gt) > 0.5)
            bv = b & vis
            cover = np.count_nonzero(bv & np.isfinite(o.depth)) / max(np.count_nonzero(bv), 1)
            sel = b & both
            rmse = (100 * np.sqrt(np.mean((o.depth[sel] - gt[sel]) ** 2)) if sel.any()
                    else float("nan"))
            gshare = np.count_nonzero(gross) / max(np.count_nonzero(pub), 1)
            own = b & right[m]
            own_rmse = (100 * np.sqrt(np.mean((o.depth[own] - gt[own]) ** 2)) if own.any()
                        else float("nan"))
            print(f"{name:>10} {np.count_nonzero(b):7d} {np.count_nonzero(b & vis):8d} | "
                  f"{m:>8} {np.count_nonzero(pub):6d} {100 * cover:5.1f}% "
                  f"{100 * gshare:6.2f}% {rmse:8.2f} {own_rmse:8.2f}")
            rows.append((V, name, m, cover, gshare, rmse))
    amb = float(np.mean(outs["range"].images["ambiguous"]))
    st_ = outs["range"].state
    alpha = cal.alpha
    print(f"  range: ambiguous {100 * amb:.1f} % of pixels; fog test "
          f"{'fog' if st_.fog_present else 'no fog'} (earliness {st_.earliness:.3f}); state "
          f"sigma_t {alpha * st_.sigma_per_m:.3f} /m (true {3.912 / V if V else 0:.3f})"
          + (f"; model check: block spread {st_.model_check['block_spread']:.3f}, frequencies "
             f"|z| {st_.model_check['frequency_z']:.1f}" if st_.model_check else ""))
    return rows


def wrap_table(freq_sets, snrs, n=200_000, seed=0):
    """Wrong-wrap and ambiguous shares against amplitude SNR (a / sd of a phasor component,
    the same at every frequency) for paths uniform in [0.1 m, the set's unambiguous path or
    2 x 14 m]."""
    from politof_node.estimator.unwrap import unambiguous_path_m, unwrap
    from politof_node.units import C_M_PER_S
    rng = np.random.default_rng(seed)
    print("\nwrong wraps (published pixels > 0.5 m off) / ambiguous, against amplitude SNR:")
    print(f"{'set [MHz]':>14} {'range m':>8} " + " ".join(f"{'SNR ' + str(s):>15}" for s in snrs))
    for fs in freq_sets:
        L_max = min(unambiguous_path_m(fs), 2 * MAX_DEPTH_M)
        L = rng.uniform(0.1, L_max - 0.1, (1, n))
        cells = []
        for snr in snrs:
            sd = 1.0 / snr
            ph = np.stack([np.mod(2 * np.pi * f * L[0] / C_M_PER_S
                                  + rng.normal(0, sd, n), 2 * np.pi) for f in fs])[:, None, :]
            res = unwrap(ph.astype(np.float32), np.full(ph.shape, sd, np.float32), fs, L_max)
            got = np.isfinite(res.path[0])
            wrong = np.count_nonzero(got & (np.abs(res.path[0] - L[0]) > 0.5))
            cells.append(f"{100 * wrong / max(got.sum(), 1):6.3f}/{100 * (1 - got.mean()):5.1f}%")
        name = "/".join(f"{f / 1e6:g}" for f in fs)
        print(f"{name:>14} {unambiguous_path_m(fs) / 2:8.2f} " + " ".join(f"{c:>15}" for c in cells))


def _cpu_ms(fn, repeat):
    """(median, min) CPU time [ms] of ``fn()`` on this thread over ``repeat`` calls."""
    cs = []
    for _ in range(repeat):
        c0 = time.thread_time()
        fn()
        cs.append(time.thread_time() - c0)
    return 1e3 * float(np.median(cs)), 1e3 * float(np.min(cs))


def stages(d, crosses, repeat):
    """CPU time [ms] (median, min) of each stage of one depth frame of the multi-frequency
    descatterer ``d`` (confidence off), as ``MultiFrequencyDescatterer.descatter`` runs
    them."""
    out = {}
    ds = d.descatterers
    res = {f: ds[f].descatter(crosses[f], confidence=False) for f in d.freqs}
    uw = d._unwrap(res, crosses, False)
    for f in d.freqs:
        out[f"pass 1: descatter {f / 1e6:g} MHz"] = _cpu_ms(
            lambda: ds[f].descatter(crosses[f], confidence=False), repeat)
    out["pass 1: unwrap"] = _cpu_ms(lambda: d._unwrap(res, crosses, False), repeat)
    if d.truncate and ds[d.ref].active and np.isfinite(uw.path).any():
        for f in d.freqs:
            pe = uw.path / d.geometries[f].mpr
            if not hasattr(ds[f], "backscatter"):        # the near-field model: one step
                out[f"pass 2: descatter {f / 1e6:g} MHz"] = _cpu_ms(
                    lambda: ds[f].descatter_ending(crosses[f], pe, confidence=False), repeat)
                continue
            out[f"pass 2: backscatter {f / 1e6:g} MHz"] = _cpu_ms(
                lambda: ds[f].backscatter(pe, phase=f == d.ref), repeat)
            bs = ds[f].backscatter(pe, phase=f == d.ref)
            out[f"pass 2: remove {f / 1e6:g} MHz"] = _cpu_ms(
                lambda: ds[f].remove(crosses[f], bs, confidence=False), repeat)
        res = {f: ds[f].descatter_ending(crosses[f], uw.path / d.geometries[f].mpr,
                                         confidence=False, phase=f == d.ref) for f in d.freqs}
        out["pass 2: unwrap"] = _cpu_ms(lambda: d._unwrap(res, crosses, False), repeat)
        uw = d._unwrap(res, crosses, False)
    out["depth, flags"] = _cpu_ms(lambda: d._result(res, uw, False), repeat)
    return out


def timing(args, freqs):
    """CPU ms per depth frame of descattering + unwrapping all F frequencies on one core,
    in the benchmark corridor at each of ``--timing-visibilities``, and by stage."""
    from politof_node.methods import get_method, make_context
    from politof_node.methods.ranging import frequency_pairs
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    W, H = args.timing_size
    for V in (float(x) for x in args.timing_visibilities.split(",")):
        world = corridor_world(W, H, V, args.seed)
        cap = world.capture(fmod_hz=freqs)
        cal = calibration(world, freqs, args.fog_start, not args.closed_forms, args.nearfield_set)
        st = settings(args, freqs)
        ctx = make_context(cap, cal, st)
        m = get_method("range")
        c0 = time.process_time()
        state = m.estimate(ctx)
        t_state = time.process_time() - c0
        pairs = frequency_pairs(ctx)
        d = m.descatterer(ctx, state, sorted(pairs))
        crosses = {f: p.cross for f, p in pairs.items()}
        c0 = time.process_time()
        m.descatterer(ctx, dataclasses.replace(state), sorted(pairs))    # a new state: set_state
        t_arm = time.process_time() - c0
        res = d.descatter(crosses, confidence=False)
        print(f"\nbench corridor, {'V = %g m' % V if V else 'clear air'} at {W}x{H}: state "
              f"{'valid' if state.valid else 'not valid'} (sigma {state.sigma_per_m:.3f} /m, "
              f"model check {state.model_check}), depth at "
              f"{100 * np.isfinite(res.depth).mean():.1f} % of the pixels; estimating the state "
              f"{1e3 * t_state:.0f} ms CPU, arming the descatterers with it {1e3 * t_arm:.0f} ms CPU")
        for conf in (False, True):
            d.descatter(crosses, confidence=conf)             # warm: kernels, buffers
            ts, cs = [], []
            for _ in range(args.repeat):
                c0, t0 = time.thread_time(), time.perf_counter()
                d.descatter(crosses, confidence=conf)
                ts.append(time.perf_counter() - t0)
                cs.append(time.thread_time() - c0)
            print(f"descattering + unwrapping {len(freqs)} frequencies at {W}x{H}"
                  f"{' with confidence' if conf else ''}: median {1e3 * np.median(ts):.1f} ms "
                  f"wall, {1e3 * np.median(cs):.1f} ms CPU (min {1e3 * np.min(cs):.1f}; one "
                  f"core; load average {os.getloadavg()[0]:.2f})")
        if args.stages:
            print("  by stage, CPU ms median (min):")
            for k, (med, mn) in stages(d, crosses, args.repeat).items():
                print(f"    {k:<34} {med:6.2f} ({mn:.2f})")


def main(argv=None) -> int:
    from politof_node.cli.args import size_wxh as size
    from politof_node.frequencies import unambiguous_range_of_set_m
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="bench", choices=("bench", "corridor", "road"))
    ap.add_argument("--size", type=size, default=(160, 120))
    ap.add_argument("--visibilities", default="0,15,8,4",
                    help="visibilities [m], comma list; 0 is clear air; empty: none (timing "
                         "only)")
    ap.add_argument("--freqs", default="80e6,60e6,50e6")
    ap.add_argument("--eta", type=float, default=None,
                    help="unwrap_backscatter_error (default: the settings' default)")
    ap.add_argument("--nearfield-eta", type=float, default=None,
                    help="nearfield_backscatter_error (default: the settings' default)")
    ap.add_argument("--fog-start", type=float, default=WINDOW_M,
                    help="the calibration's fog start plane [m] (default: the window)")
    ap.add_argument("--nearfield-set", action="append", default=[], metavar="NAME=VALUE",
                    help="change a near-field constant of the estimator's calibration (the "
                         "simulator keeps its own), e.g. phase_g_back=0.6; repeatable")
    ap.add_argument("--closed-forms", action="store_true",
                    help="the calibration without near-field constants: the closed forms")
    ap.add_argument("--dop-origin", default="fog_start", choices=("fog_start", "camera"))
    ap.add_argument("--min-amplitude", type=float, default=2.0,
                    help="min_amplitude_dn [DN] (the settings' default is 4)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timing-size", type=size, default=(640, 480))
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--timing-visibilities", default="8,0",
                    help="visibilities [m] of the timing runs, comma list; 0 is clear air")
    ap.add_argument("--stages", action="store_true", help="time each stage too")
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--wrap-table", action="store_true")
    args = ap.parse_args(argv)
    from politof_node.config import Settings
    if args.eta is None:
        args.eta = Settings().unwrap_backscatter_error
    if args.nearfield_eta is None:
        args.nearfield_eta = Settings().nearfield_backscatter_error
    args.nearfield_set = {k: float(v) for k, v in (x.split("=", 1) for x in args.nearfield_set)}
    freqs = [float(x) for x in args.freqs.split(",")]
    print(f"frequency set {', '.join(f'{f / 1e6:g}' for f in freqs)} MHz: unambiguous range "
          f"{unambiguous_range_of_set_m(freqs):.2f} m; unwrap_backscatter_error {args.eta:g}, "
          f"nearfield_backscatter_error {args.nearfield_eta:g}"
          f"{' (closed forms)' if args.closed_forms else ' (near-field model)'}")
    for V in (float(x) for x in args.visibilities.split(",") if x.strip()):
        run_visibility(V, args, freqs)
    if args.wrap_table:
        wrap_table([[80e6, 60e6], [80e6, 60e6, 50e6], [80e6, 70e6, 60e6], [100e6, 80e6, 60e6],
                    [80e6, 60e6, 50e6, 40e6]], [3, 5, 8, 12, 20])
    if not args.no_timing:
        timing(args, freqs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
