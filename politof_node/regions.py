"""The image regions depth is scored on: the seed paper's centre crop, or the full frame.

Shared by the evaluation, the simulator's fog tuning, the calibration of the robust
estimator and the ablation, so all of them score the same pixels.
"""
from __future__ import annotations

import numpy as np

REGIONS = ("paper", "full")


def paper_crop(shape) -> np.ndarray:
    """(H, W) bool: the seed paper's 380x240 centre crop of a 640x480 frame, scaled to ``shape``.

    The paper evaluates on that crop (its rotation stage occludes the border); so do the
    tables here unless ``region='full'``.
    """
    H, W = shape
    m = np.zeros((H, W), dtype=bool)
    h, w = int(round(H * 240 / 480)), int(round(W * 380 / 640))
    y0, x0 = (H - h) // 2, (W - w) // 2
    m[y0:y0 + h, x0:x0 + w] = True
    return m


def region_mask(shape, region: str = "paper"):
    """(H, W) bool mask of ``region`` ('paper': :func:`paper_crop`), or None for 'full'
    (every pixel)."""
    if region == "paper":
        return paper_crop(shape)
    if region == "full":
        return None
    raise ValueError(f"region: one of {', '.join(REGIONS)}, got {region!r}")
