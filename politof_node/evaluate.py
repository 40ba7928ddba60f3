"""Depth accuracy against ground truth, per capture, per fog density and overall.

Metrics (the seed paper's Tables 1-2): RMSE [cm], relative error mean(|d - gt| / gt) (KITTI's
absolute relative error, the paper's reference [12]), and the standard deviation of the error
[cm]; each over the pixels where both the ground truth and the method's depth exist, with that
coverage reported, so methods that give depth on part of the image are scored on their own
coverage. Regions (:data:`SCORE_REGIONS`): the seed paper's centre crop, the full frame, or
the scene's object pixels (not the chamber's walls). Per density, figures are means over the captures (the paper averages over scenes).
"""
from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Sequence

import numpy as np

from .regions import region_mask

#: the scoring regions of :func:`evaluate_capture`: the region names of :mod:`.regions` and
#: ``object`` (the scene's object pixels, :mod:`.object_pixels`; simulated captures only)
SCORE_REGIONS = ("paper", "full", "object")


def score_mask(cap, region: str = "paper"):
    """(H, W) bool pixels scored on ``cap`` for ``region`` of :data:`SCORE_REGIONS` (None:
    every pixel)."""
    if region == "object":
        from .object_pixels import capture_object_mask
        return capture_object_mask(cap)
    return region_mask(cap.shape, region)

FOG_ORDER = ["none", "thin", "medium", "thick"]


@dataclass
class Metrics:
    rmse_cm: float
    rel_error: float
    std_cm: float
    coverage: float
    n_pixels: int


def depth_metrics(depth, gt, mask=None) -> Metrics:
    """Metrics of ``depth`` against ``gt`` (both (H, W) metres, NaN where none)."""
    depth = np.asarray(depth, np.float64)
    gt = np.asarray(gt, np.float64)
    have_gt = np.isfinite(gt) & (gt > 0)
    if mask is not None:
        have_gt &= np.asarray(mask, bool)
    ok = have_gt & np.isfinite(depth)
    n_gt = int(np.count_nonzero(have_gt))
    n = int(np.count_nonzero(ok))
    if n == 0:
        return Metrics(float("nan"), float("nan"), float("nan"), 0.0, 0)
    e = depth[ok] - gt[ok]
    return Metrics(rmse_cm=float(np.sqrt(np.mean(e * e)) * 100),
                   rel_error=float(np.mean(np.abs(e) / gt[ok])),
                   std_cm=float(np.std(e) * 100), coverage=n / max(n_gt, 1), n_pixels=n)


@dataclass
class Row:
    capture: str
    scene: str
    fog: str
    method: str
    rmse_cm: float
    rel_error: float
    std_cm: float
    coverage: float
    n_pixels: int
    #: why the method gave nothing on this capture (it cannot run on it), else ""
    skipped: str = ""


def summarize(rows: Sequence[Row]) -> Dict[str, Dict[str, Metrics]]:
    """{fog density or 'overall': {method: mean Metrics over captures}}."""
    out: Dict[str, Dict[str, Metrics]] = {}
    fogs = sorted({r.fog for r in rows}, key=lambda f: (FOG_ORDER.index(f) if f in FOG_ORDER else 99, f))
    for fog in fogs + ["overall"]:
        sel = [r for r in rows if fog == "overall" or r.fog == fog]
        per: Dict[str, Metrics] = {}
        for m in dict.fromkeys(r.method for r in sel):
            rs = [r for r in sel if r.method == m and r.n_pixels > 0]
            if not rs:
                per[m] = Metrics(float("nan"), float("nan"), float("nan"), 0.0, 0)
                continue
            per[m] = Metrics(rmse_cm=float(np.mean([r.rmse_cm for r in rs])),
                             rel_error=float(np.mean([r.rel_error for r in rs])),
                             std_cm=float(np.mean([r.std_cm for r in rs])),
                             coverage=float(np.mean([r.coverage for r in rs])),
                             n_pixels=int(sum(r.n_pixels for r in rs)))
        out[fog] = per
    return out


def markdown_table(summary: Dict[str, Dict[str, Metrics]], metric: str = "rmse_cm",
                   fmt: str = "{:.2f}") -> str:
    """Methods as rows, fog densities (and overall) as columns."""
    cols = list(summary)
    methods = list(dict.fromkeys(m for per in summary.values() for m in per))
    head = f"| {metric} | " + " | ".join(cols) + " |"
    sep = "|---|" + "---|" * len(cols)
    lines = [head, sep]
    for m in methods:
        cells = []
        for c in cols:
            v = summary[c].get(m)
            cells.append("-" if v is None or not np.isfinite(getattr(v, metric)) else fmt.format(getattr(v, metric)))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def full_report(summary: Dict[str, Dict[str, Metrics]]) -> str:
    parts = ["RMSE [cm] (mean over captures)", markdown_table(summary, "rmse_cm"), "",
             "Relative error", markdown_table(summary, "rel_error", "{:.3f}"), "",
             "Std. dev. [cm]", markdown_table(summary, "std_cm"), "",
             "Coverage (fraction of ground-truth pixels with depth)",
             markdown_table(summary, "coverage", "{:.3f}")]
    return "\n".join(parts)


def write_results(rows: Sequence[Row], out_dir) -> Dict[str, Path]:
    """Per-capture CSV, summary CSV, Markdown report and JSON in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"rows_csv": out / "per_capture.csv", "summary_csv": out / "summary.csv",
             "markdown": out / "summary.md", "json": out / "summary.json"}
    with open(paths["rows_csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(asdict(rows[0]).keys()))
        w.writeheader()
        for r in rows:
            w.writerow(asdict(r))
    summary = summarize(rows)
    with open(paths["summary_csv"], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["fog", "method", "rmse_cm", "rel_error", "std_cm", "coverage", "n_pixels"])
        for fog, per in summary.items():
            for m, v in per.items():
                w.writerow([fog, m, f"{v.rmse_cm:.4f}", f"{v.rel_error:.5f}", f"{v.std_cm:.4f}",
                            f"{v.coverage:.4f}", v.n_pixels])
    paths["markdown"].write_text(full_report(summary) + "\n")
    paths["json"].write_text(json.dumps({f: {m: asdict(v) for m, v in per.items()}
                                         for f, per in summary.items()}, indent=1))
    return paths


def plot_error_vs_density(summary: Dict[str, Dict[str, Metrics]], path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fogs = [f for f in summary if f != "overall"]
    methods = list(dict.fromkeys(m for f in fogs for m in summary[f]))
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    for m in methods:
        ax.plot(fogs, [summary[f][m].rmse_cm if m in summary[f] else np.nan for f in fogs],
                marker="o", label=m)
    ax.set_xlabel("fog density")
    ax.set_ylabel("RMSE [cm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def plot_depth_and_error(gt, depths: Dict[str, np.ndarray], path, title: str = "",
                         err_range_cm: float = 10.0) -> Path:
    """Ground truth, then each method's depth (top) and signed error (bottom)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = len(depths) + 1
    fig, axes = plt.subplots(2, n, figsize=(3.0 * n, 4.6), dpi=100, squeeze=False)
    finite = np.isfinite(gt)
    lo, hi = (np.nanpercentile(gt, 1), np.nanpercentile(gt, 99)) if finite.any() else (0, 1)
    axes[0, 0].imshow(gt, vmin=lo, vmax=hi, cmap="turbo")
    axes[0, 0].set_title("ground truth [m]", fontsize=9)
    axes[1, 0].axis("off")
    for i, (name, d) in enumerate(depths.items(), start=1):
        im = axes[0, i].imshow(d, vmin=lo, vmax=hi, cmap="turbo")
        axes[0, i].set_title(name, fontsize=9)
        err = (d - gt) * 100
        m = depth_metrics(d, gt)
        e = axes[1, i].imshow(err, vmin=-err_range_cm, vmax=err_range_cm, cmap="coolwarm")
        axes[1, i].set_title(f"error, RMSE {m.rmse_cm:.2f} cm", fontsize=9)
    for a in axes.ravel():
        a.set_xticks([])
        a.set_yticks([])
    fig.colorbar(im, ax=axes[0, :].tolist(), shrink=0.8, label="depth [m]")
    fig.colorbar(e, ax=axes[1, :].tolist(), shrink=0.8, label="error [cm]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def evaluate_capture(cap, name: str, methods: Iterable[str], calib, settings,
                     keep_depth: bool = False, region: str = "paper"):
    """Rows for one capture (and the depth maps when ``keep_depth``), scored on ``region``
    (:func:`score_mask`)."""
    from .methods import make_context, get_method
    if cap.depth_gt is None:
        raise ValueError(f"{name}: the capture has no depth_gt to evaluate against")
    rows: List[Row] = []
    depths: Dict[str, np.ndarray] = {}
    ctx = make_context(cap, calib, settings)
    mask = score_mask(cap, region)
    fns = {m: get_method(m) for m in methods}          # an unknown name is an error at once
    for m, fn in fns.items():
        common = dict(capture=name, scene=str(cap.meta.get("scene", "")),
                      fog=str(cap.meta.get("fog", "unknown")), method=m)
        try:
            out = fn(ctx)
        except ValueError as e:                        # e.g. a multi-frequency method on one
            rows.append(Row(**common, rmse_cm=float("nan"), rel_error=float("nan"),
                            std_cm=float("nan"), coverage=0.0, n_pixels=0, skipped=str(e)))
            continue
        met = depth_metrics(out.depth, cap.depth_gt, mask)
        rows.append(Row(**common, **asdict(met)))
        if keep_depth:
            depths[m] = out.depth
    return rows, depths
