"""Crash recovery: sim.launch respawn:=true on emulated hardware; the processing node and the
cloud filter are killed with SIGKILL and come back, and depth and filtered clouds flow again
from new processes (bounded waits)."""
import os
import signal
import time

import pytest
from sensor_msgs.msg import Image, PointCloud2

from politof_node.ros.harness import Collector, Launch

NS = "respawn"


def _wait_new_pid(master, name, old, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pid = master.node_pid(name)
        if pid is not None and pid != old:
            return pid
        time.sleep(0.5)
    return None


@pytest.fixture(scope="module")
def system(master):
    depth = Collector(f"/{NS}/depth/image", Image, keep=50)
    clouds = Collector(f"/{NS}/points_filtered", PointCloud2, keep=5)
    sysl = Launch(master, "sim.launch", ns=NS, binning=4, mode="pair", respawn="true").start()
    try:
        if not depth.wait(1, 120) or not clouds.wait(1, 60):
            pytest.fail(f"no depth or filtered cloud from sim.launch:\n{sysl.output()[-3000:]}")
        yield dict(launch=sysl, depth=depth, clouds=clouds, master=master)
    finally:
        sysl.stop()
        depth.close()
        clouds.close()


def test_killed_processing_and_cloud_nodes_come_back(system):
    master, depth, clouds = system["master"], system["depth"], system["clouds"]
    pids = {n: master.node_pid(f"/{NS}/{n}") for n in ("processing", "cloud", "driver")}
    assert all(pids.values()), pids
    for n in ("processing", "cloud"):
        os.kill(pids[n], signal.SIGKILL)
    t_kill = time.monotonic()
    for n in ("processing", "cloud"):
        new = _wait_new_pid(master, f"/{NS}/{n}", pids[n], 60)
        assert new is not None, f"{n} was not restarted:\n{system['launch'].output()[-3000:]}"

    def after_kill(c):
        return lambda m: c.times[c.msgs.index(m)] > t_kill + 0.5

    assert depth.wait_for(after_kill(depth), 120) is not None, \
        f"depth did not resume:\n{system['launch'].output()[-3000:]}"
    assert clouds.wait_for(after_kill(clouds), 60) is not None, "filtered clouds did not resume"
    assert master.node_pid(f"/{NS}/driver") == pids["driver"]       # left alone
    assert system["launch"].alive()
