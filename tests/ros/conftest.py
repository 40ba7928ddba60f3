"""Fixtures of the ROS tests: one real roscore for the session, the test process as a node.

Without ROS or the generated messages (a plain checkout without ``tools/setup.sh``) the run
stops with an error that says so, rather than passing without these tests; to run only the
core tests on such a machine on purpose, set ``POLITOF_SKIP_ROS=1``.
"""
import os
import shutil

import pytest

_missing = ""
try:
    import rospy  # noqa: F401
    import politof_node.ros  # noqa: F401  (extends the package path to the devel space)
    from politof_node.msg import PolarTaps  # noqa: F401
    for _tool in ("roscore", "roslaunch", "rosbag"):
        if shutil.which(_tool) is None:
            _missing = f"{_tool} is not on PATH"
except ImportError as e:
    _missing = f"{e}"

if _missing and os.environ.get("POLITOF_SKIP_ROS") != "1":
    raise pytest.UsageError(f"the ROS tests need ROS 1 and the built messages ({_missing}): run "
                            "tools/setup.sh and source tools/env.sh, or set POLITOF_SKIP_ROS=1 "
                            "to leave them out on purpose")
collect_ignore_glob = ["test_*.py"] if _missing else []


def pytest_configure(config):
    # rospy 1.15 calls Condition.notifyAll, deprecated since Python 3.10
    config.addinivalue_line("filterwarnings", "ignore:notifyAll:DeprecationWarning")


@pytest.fixture(scope="session")
def master(tmp_path_factory):
    from politof_node.ros.harness import RosMaster, init_test_node
    m = RosMaster(tmp_path_factory.mktemp("ros_home")).start()
    init_test_node(m)
    yield m
    m.stop()
