"""Hash every method's outputs on every capture of a directory, and compare with a reference.

A refactoring that must not change results (or a change that must change only what it says)
is checked by fingerprinting the same captures before and after::

    politof simulate-set --out data/fp --scenes 6 --size 160x120 --fmod 40e6,50e6,60e6,70e6,80e6
    python tools/fingerprint.py --data data/fp --out before.json          # on the old code
    python tools/fingerprint.py --data data/fp --out after.json --compare before.json

Each entry (capture/method) holds a short SHA-1 of the depth, flags, confidence and amplitude
images (bytes, dtype and shape) and the state's scalars. Exit 1 when any entry differs, with one
line per difference naming the fields.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

STATE_FIELDS = ("sigma", "sigma_i", "alpha", "k0", "valid_fraction")


def digest(a) -> str | None:
    if a is None:
        return None
    a = np.ascontiguousarray(a)
    return hashlib.sha1(a.tobytes() + f"{a.dtype}{a.shape}".encode()).hexdigest()[:16]


def fingerprint(data: Path, names=None) -> dict:
    from politof_node import methods
    from politof_node.capture import load_capture
    from politof_node.config import load_calibration, load_settings
    names = list(methods.available_methods()) if names is None else names
    cal, st = load_calibration(), load_settings()
    out = {}
    for path in sorted(Path(data).glob("*.npz")):
        cap = load_capture(path)
        for name in names:
            key = f"{path.stem}/{name}"
            try:
                o = methods.run_method(name, cap, cal, st)
            except ValueError as e:      # a method that cannot run on this capture says why
                out[key] = {"error": f"{type(e).__name__}: {e}"[:200]}
                continue
            state = None
            if o.state is not None:
                sc = o.state.scalars()
                state = {k: round(float(sc[k]), 12) for k in STATE_FIELDS}
            out[key] = dict(depth=digest(o.depth), flags=digest(o.flags),
                            conf=digest(o.confidence), amp=digest(o.amplitude), state=state)
    return out


def compare(base: dict, new: dict) -> int:
    bad = 0
    for key in sorted(set(base) | set(new)):
        b, n = base.get(key) or {}, new.get(key) or {}
        fields = sorted(f for f in set(b) | set(n) if b.get(f) != n.get(f))
        if fields:
            bad += 1
            print(f"differs {key}: {', '.join(fields)}")
    print(f"{bad} of {len(set(base) | set(new))} entries differ")
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="directory of capture files (.npz)")
    ap.add_argument("--out", required=True, help="fingerprint to write (JSON)")
    ap.add_argument("--compare", help="reference fingerprint (JSON) to compare with")
    ap.add_argument("--methods", type=lambda s: s.split(","), help="default: every method")
    a = ap.parse_args(argv)
    res = fingerprint(Path(a.data), a.methods)
    Path(a.out).write_text(json.dumps(res, indent=1, sort_keys=True))
    print(f"{len(res)} entries -> {a.out}")
    if a.compare:
        return 1 if compare(json.loads(Path(a.compare).read_text()), res) else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
