"""The package as ``catkin_make install`` installs it: built into a temporary prefix, then run
from the installed tree alone (its PYTHONPATH, a working directory outside the checkout, the
checkout taken off ``sys.path``), the way a robot that installed the package runs it.

It lists the methods and runs the hardware's default method, ``robust``, on a small simulated
capture; the installed run must give the same depth, bit for bit, as this checkout.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from politof_node.capture import load_capture
from politof_node.config import load_calibration, load_settings
from politof_node.methods import run_method

REPO = Path(__file__).resolve().parents[1]

#: environment variables of a sourced workspace, which must not leak into the build or the run
WORKSPACE_VARS = ("CMAKE_PREFIX_PATH", "ROS_PACKAGE_PATH", "PYTHONPATH", "LD_LIBRARY_PATH",
                  "PKG_CONFIG_PATH", "ROSLISP_PACKAGE_DIRECTORIES")

#: runs an installed script with the checkout removed from sys.path (the venv's .pth puts it
#: there), then checks that every politof_node module came from the install prefix
BOOT = r"""
import os, runpy, sys
repo, prefix, script = sys.argv[1:4]
sys.path[:] = [p for p in sys.path if os.path.realpath(p or os.getcwd()) != repo]
sys.argv = [script] + sys.argv[4:]
try:
    runpy.run_path(script, run_name="__main__")
finally:
    stray = sorted(n for n, m in list(sys.modules.items())
                   if n.split(".")[0] == "politof_node" and getattr(m, "__file__", None)
                   and not os.path.realpath(m.__file__).startswith(prefix + os.sep))
    if stray:
        print("not from the install space: " + ", ".join(stray), file=sys.stderr)
        os._exit(3)
"""


def _clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in WORKSPACE_VARS}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(install prefix, the installed ``politof`` script, its PYTHONPATH)."""
    assert shutil.which("catkin_make"), "catkin_make is not on PATH: run tools/setup.sh"
    ws = tmp_path_factory.mktemp("catkin_ws")
    (ws / "src").mkdir()
    (ws / "src" / "politof_node").symlink_to(REPO)
    prefix = ws / "install"
    run = subprocess.run(
        ["catkin_make", "-C", str(ws), "install", f"-DCMAKE_INSTALL_PREFIX={prefix}",
         f"-DPYTHON_EXECUTABLE={sys.executable}", "-DCMAKE_BUILD_TYPE=Release"],
        cwd=ws, env=_clean_env(), capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    site = sorted(prefix.glob("lib/python3*/*-packages"))
    assert len(site) == 1, f"no single site directory in {prefix}/lib: {site}"
    script = prefix / "lib" / "politof_node" / "politof"
    assert script.is_file(), f"{script} not installed"
    return prefix.resolve(), script, site[0]


def politof(installed, cwd, *args) -> subprocess.CompletedProcess:
    prefix, script, site = installed
    return subprocess.run([sys.executable, "-c", BOOT, str(REPO), str(prefix), str(script),
                           *args], cwd=cwd, env=_clean_env(PYTHONPATH=str(site)),
                          capture_output=True, text=True)


def test_installed_tree_lists_the_methods(installed, tmp_path):
    run = politof(installed, tmp_path, "methods")
    assert run.returncode == 0, run.stderr
    names = {line.split()[0] for line in run.stdout.splitlines() if line.strip()}
    assert {"polarimetric", "cross", "robust"} <= names, run.stdout


def test_installed_tree_runs_robust_as_the_checkout_does(installed, tmp_path):
    cap_path = tmp_path / "cap.npz"
    run = politof(installed, tmp_path, "simulate", "--scene", "0", "--fog", "thick",
                  "--size", "80x60", "--out", str(cap_path))
    assert run.returncode == 0, run.stderr
    run = politof(installed, tmp_path, "process", str(cap_path), "--method", "robust",
                  "--out", str(tmp_path / "robust"))
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("robust: wrote"), run.stdout
    depth = np.load(tmp_path / "robust" / "depth_m.npy")
    # the installed run read the installed config/ (the same files as the checkout's)
    cap = load_capture(cap_path)
    ref = run_method("robust", cap, load_calibration(), load_settings())
    assert np.isfinite(ref.depth).mean() > 0.5
    assert np.array_equal(depth, ref.depth, equal_nan=True)
