"""A long run of the whole emulated system at the real stage speed: the depth rate and the
longest gap between consecutive depth frames (the target: <= 100 ms at 30 Hz, i.e. three
frame periods, over 10 minutes with a state refresh every 30 s).

It is the main job (``politof_node.ros.main_job``) with long-run defaults: 600 s,
continuous mode, a parallel refresh every 30 s (two 9 s moves each, streamed), stage
``time_scale`` 1, 320x240, and no rosbag (a bag of 10 minutes would be ~15 GB); the
summary goes to ``--out``. Any main-job option can be given, e.g. ``--mode sweep``,
``--binning 1``, ``--seconds 120``. It prints the rate, the longest gaps (on arrival and
between capture stamps) with the load average, where the five largest gaps began (the
driver's and the processing node's ``timing_log``, joined by sequence id: which stage took
longer than its median, or which frames were missing and where they were lost) and each
process's CPU time per depth frame (from /proc, independent of the load); the summary's
``summary.md`` has the ten largest.

    python bench/bench_blind.py                      (10 minutes)
    python bench/bench_blind.py --seconds 120 --out out/blind_short
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from politof_node.ros import main_job  # noqa: E402

DEFAULTS = ["--seconds", "600", "--binning", "2", "--mode", "continuous",
            "--parallel-every-s", "30", "--time-scale", "1", "--no-record", "--no-rviz",
            "--out", "out/blind"]


def main(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    rc = main_job.main(DEFAULTS + args)          # later options override the defaults
    out = Path(args[args.index("--out") + 1] if "--out" in args else "out/blind")
    import json
    res = json.loads((out / "summary.json").read_text())
    load = " / ".join(f"{x:.2f}" for x in res.get("load_average", []))
    print(f"[bench_blind] {res['width']}x{res['height']}, {res['mode']}, {res['seconds']:g} s: "
          f"depth {res['rates_hz']['depth']:.2f} Hz, longest gap {res['longest_gap_ms']:.0f} ms "
          f"(arrival), {res['longest_stamp_gap_ms']:.0f} ms (stamps); load average {load}")
    for e in res.get("gap_causes", [])[:5]:
        print(f"[bench_blind]   gap {e['gap_ms']:.0f} ms at {e['at_s']:.1f} s (stamps "
              f"{e['stamp_gap_ms']:.0f} ms): {e['cause']}")
    for k, v in res.get("cpu_ms_per_depth_frame", {}).items():
        print(f"[bench_blind]   CPU {k}: {v:.1f} ms per depth frame, "
              f"{100 * res['cpu_share_of_a_core'][k]:.0f} % of a core")
    return rc


if __name__ == "__main__":
    sys.exit(main())
