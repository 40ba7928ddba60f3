"""Paired comparison: each method against a reference method on the pixels both give depth on.

``politof evaluate`` scores every method on its own coverage, as the seed paper does; a method
that gives depth only where it is easy (``fujimura2020`` and ``zhang2022`` leave out what they
take for background) then looks better than one that answers everywhere. This table puts the
reference (default: the estimator, ``polarimetric``) on exactly the same pixels as each other
method, so the two columns of a cell differ only by the method.

    python -m politof_node.cli.report data/eval --out out/eval/paired.md \\
        [--reference polarimetric] [--methods cross,pdi,...]

Per density, figures are means over captures of the per-capture RMSE [cm] on the shared pixels
(captures where they share none are left out), with the mean shared coverage.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np

from ..capture import load_capture
from ..config import load_calibration, load_settings
from ..evaluate import FOG_ORDER, SCORE_REGIONS, score_mask
from ..methods import available_methods, get_method, make_context


def _region(cap, region: str):
    """The scoring region of ``politof evaluate`` (the seed paper's centre crop by default)."""
    m = score_mask(cap, region)
    return np.ones(cap.shape, bool) if m is None else np.asarray(m, bool)


def paired_rows(cap, name: str, methods: Sequence[str], reference: str, calib, settings,
                region: str = "paper"):
    """[(capture, fog, method, rmse_method_cm, rmse_reference_cm, shared_coverage)], scored on
    the same region as ``politof evaluate``."""
    ctx = make_context(cap, calib, settings)
    gt = np.asarray(cap.depth_gt, np.float64)
    have = np.isfinite(gt) & (gt > 0) & _region(cap, region)
    ref = np.asarray(get_method(reference)(ctx).depth, np.float64)
    rows = []
    for m in methods:
        if m == reference:
            continue
        try:
            d = np.asarray(get_method(m)(ctx).depth, np.float64)
        except ValueError:            # the method cannot run on this capture
            continue
        both = have & np.isfinite(d) & np.isfinite(ref)
        n = int(np.count_nonzero(both))
        fog = str(cap.meta.get("fog", "unknown"))
        if n == 0:                    # listed, but with nothing to compare
            rows.append((name, fog, m, float("nan"), float("nan"), 0.0))
            continue
        e_m, e_r = d[both] - gt[both], ref[both] - gt[both]
        rows.append((name, fog, m, float(np.sqrt(np.mean(e_m ** 2)) * 100),
                     float(np.sqrt(np.mean(e_r ** 2)) * 100), n / max(int(np.count_nonzero(have)), 1)))
    return rows


def paired_table(rows, reference: str) -> str:
    """Markdown: methods as rows, per density 'method / reference' RMSE [cm] and coverage."""
    fogs = sorted({r[1] for r in rows}, key=lambda f: (FOG_ORDER.index(f) if f in FOG_ORDER else 99, f))
    cols = fogs + ["overall"]
    methods = list(dict.fromkeys(r[2] for r in rows))
    head = (f"| method: RMSE [cm] of method / {reference} on shared pixels (shared coverage) | "
            + " | ".join(cols) + " |")
    lines = [head, "|---|" + "---|" * len(cols)]
    for m in methods:
        cells = []
        for c in cols:
            sel = [r for r in rows if r[2] == m and (c == "overall" or r[1] == c)
                   and np.isfinite(r[3])]
            if not sel:
                cells.append("-")
                continue
            a = np.mean([r[3] for r in sel])
            b = np.mean([r[4] for r in sel])
            cov = np.mean([r[5] for r in sel])
            cells.append(f"{a:.2f} / {b:.2f} ({cov:.2f})")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m politof_node.cli.report",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("captures", help="directory of .npz captures with depth_gt")
    ap.add_argument("--out", help="write the Markdown table here (default: print only)")
    ap.add_argument("--reference", default="polarimetric")
    ap.add_argument("--methods", type=lambda s: s.split(","), default=None,
                    help="comma list (default: every registered method)")
    ap.add_argument("--region", choices=list(SCORE_REGIONS), default="paper",
                    help="score on the seed paper's centre crop (default), the full frame or the "
                         "object pixels, as politof evaluate --region")
    ap.add_argument("--config", default=None)
    ap.add_argument("--settings", default=None)
    a = ap.parse_args(argv)
    methods = a.methods or list(available_methods())
    cal, st = load_calibration(a.config), load_settings(a.settings)
    paths = sorted(Path(a.captures).glob("*.npz"))
    if not paths:
        print(f"no .npz captures in {a.captures}", file=sys.stderr)
        return 2
    rows: List = []
    for p in paths:
        rows.extend(paired_rows(load_capture(p), p.stem, methods, a.reference, cal, st, a.region))
    text = paired_table(rows, a.reference)
    print(text)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(text + "\n")
        print(f"\nwrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
