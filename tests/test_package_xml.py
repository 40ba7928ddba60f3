"""package.xml: a valid format 2/3 manifest that names, by rosdep key, every package the
code imports and every ROS package its launch files start (``rosdep install --from-paths``
on a fresh robot)."""
import ast
import re
import sys
from pathlib import Path

from catkin_pkg.package import parse_package

ROOT = Path(__file__).resolve().parents[1]

#: top-level import name -> rosdep key (ros/rosdistro rosdep/python.yaml for the Python
#: libraries; ROS packages are keys under their own names)
IMPORT_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "numba": "python3-numba",
    "cv2": "python3-opencv",
    "yaml": "python3-yaml",
    "serial": "python3-serial",
    "usb": "python3-usb",
    "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm",
    "open3d": "python3-open3d-pip",
    "rospy": "rospy",
    "genpy": "genpy",
    "rosbag": "rosbag",
    "roslaunch": "roslaunch",
    "tf2_ros": "tf2_ros",
    "diagnostic_updater": "diagnostic_updater",
    "diagnostic_msgs": "diagnostic_msgs",
    "dynamic_reconfigure": "dynamic_reconfigure",
    "std_msgs": "std_msgs",
    "sensor_msgs": "sensor_msgs",
    "geometry_msgs": "geometry_msgs",
}


def _package():
    return parse_package(str(ROOT / "package.xml"))      # raises on an invalid manifest


def _run_keys(pkg):
    return {d.name for d in pkg.exec_depends} | {d.name for d in pkg.run_depends}


def _imports():
    """Top-level names of the third-party modules the installed code imports."""
    files = list((ROOT / "politof_node").rglob("*.py")) + \
        [p for p in (ROOT / "scripts").iterdir() if p.is_file()]
    names = set()
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != "politof_node"}


def test_manifest_is_valid_format_2_or_3():
    pkg = _package()
    assert pkg.package_format in (2, 3)
    assert pkg.name == "politof_node"
    pkg.validate()
    assert [d.name for d in pkg.buildtool_depends][:1] == ["catkin"]


def test_every_imported_package_is_a_run_dependency():
    imported = _imports()
    unmapped = imported - set(IMPORT_KEYS)
    assert not unmapped, f"imports without a rosdep key in IMPORT_KEYS: {sorted(unmapped)}"
    run = _run_keys(_package())
    missing = {IMPORT_KEYS[m] for m in imported} - run
    assert not missing, f"package.xml lacks exec_depend for {sorted(missing)}"


def test_every_package_the_launch_files_start_is_a_run_dependency():
    started = set()
    for f in (ROOT / "launch").glob("*.launch"):
        started |= set(re.findall(r'<node[^>]*\bpkg="([^"$]+)"', f.read_text(), re.S))
    started.discard("politof_node")
    assert started >= {"rosbag", "rviz"}
    assert started <= _run_keys(_package()), started - _run_keys(_package())


def test_message_generation_is_declared_for_the_build():
    pkg = _package()
    build = {d.name for d in pkg.build_depends}
    assert {"message_generation", "dynamic_reconfigure", "std_msgs", "sensor_msgs"} <= build
    assert "message_runtime" in _run_keys(pkg)
