"""Argument types shared by the ``politof`` subcommands."""
from __future__ import annotations

from pathlib import Path
from typing import List, Tuple

from ..capture import CaptureError


def float_list(text: str) -> List[float]:
    """``'90,0'`` -> [90.0, 0.0] (empty items ignored)."""
    return [float(x) for x in text.split(",") if x.strip()]


def size_wxh(text: str) -> Tuple[int, int]:
    """``'640x480'`` -> (640, 480): width x height [px], or columns x rows."""
    w, h = text.lower().split("x")
    return int(w), int(h)


def capture_files(paths) -> List[Path]:
    """The capture files named: files as they are, directories as their ``*.npz``, sorted."""
    files: List[Path] = []
    for x in paths:
        p = Path(x)
        files.extend(sorted(p.glob("*.npz")) if p.is_dir() else [p])
    if not files:
        raise CaptureError(f"no .npz captures in {', '.join(map(str, paths))}")
    return files
