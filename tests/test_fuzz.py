"""Bounded runs of both fuzz targets from their committed seed corpora.

Each harness runs in a subprocess for a fixed number of executions (with a time budget as
a backstop on a loaded machine); the run must end with exit 0, no finding written, and a
coverage from the seeds well above that of a blind run (the usb harness once started at
coverage 9 with a corpus directory).  ``tools/fuzz.sh`` runs the same to 1,000,000.
"""
import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUNS = 30000
BUDGET_S = 40


@pytest.mark.parametrize("target, min_cov, extra", [
    ("apt", 100, []),
    ("usb_frames", 40, ["-max_len=4096"]),
])
def test_fuzzer_bounded_run_finds_nothing(tmp_path, target, min_cov, extra):
    corpus = os.path.join(ROOT, "fuzz", "corpus", target)
    seeds = sorted(os.listdir(corpus))
    assert len(seeds) >= 30
    work = tmp_path / "corpus"
    work.mkdir()
    artifacts = tmp_path / "artifacts"
    artifacts.mkdir()
    cmd = [sys.executable, os.path.join(ROOT, "fuzz", f"fuzz_{target}.py"), str(work), corpus,
           f"-runs={RUNS}", f"-max_total_time={BUDGET_S}", f"-artifact_prefix={artifacts}/",
           "-print_final_stats=1", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=BUDGET_S + 120,
                          cwd=tmp_path)
    log = proc.stderr
    assert proc.returncode == 0, log[-3000:]
    # findings; a "slow-unit-*" file only says the machine was busy and is not one
    findings = [p.name for p in artifacts.iterdir() if not p.name.startswith("slow-unit-")]
    assert findings == [], log[-3000:]
    inited = re.search(r"INITED cov: (\d+)", log)
    done = re.search(r"stat::number_of_executed_units: (\d+)", log)
    assert inited and done, log[-3000:]
    assert int(inited.group(1)) >= min_cov
    assert int(done.group(1)) >= len(seeds)
    # the committed seeds are read, never rewritten
    assert sorted(os.listdir(corpus)) == seeds
