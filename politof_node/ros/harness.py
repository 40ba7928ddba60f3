"""A real ROS master and real nodes, for the ROS tests, the main job and the benchmarks.

``RosMaster`` runs ``roscore -p PORT`` on a free port with a private ROS_HOME
(PLATFORM.md "Running a master in tests") and is ended by its own pid. ``Launch`` runs
``roslaunch`` against it in its own process group, ended by that group's id. ``Collector``
subscribes in the test process and keeps messages.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RosMaster:
    """``roscore -p PORT``; ``env`` is what every client of this master needs."""

    def __init__(self, home: Optional[Path] = None):
        self.port = free_port()
        self.home = Path(home or tempfile.mkdtemp(prefix="politof-ros-"))
        self.home.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ)
        self.env.update(ROS_MASTER_URI=f"http://127.0.0.1:{self.port}", ROS_IP="127.0.0.1",
                        ROS_HOME=str(self.home), ROS_LOG_DIR=str(self.home / "log"),
                        PYTHONUNBUFFERED="1")
        self.env.pop("ROS_HOSTNAME", None)
        self.proc: Optional[subprocess.Popen] = None

    def start(self, timeout: float = 30.0) -> "RosMaster":
        self.log = open(self.home / "roscore.log", "wb")
        self.proc = subprocess.Popen(["roscore", "-p", str(self.port)], env=self.env,
                                     stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        import xmlrpc.client
        deadline = time.monotonic() + timeout
        uri = self.env["ROS_MASTER_URI"]
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"roscore exited: {(self.home / 'roscore.log').read_text()}")
            try:
                code, _, _ = xmlrpc.client.ServerProxy(uri).getPid("/probe")
                if code == 1:
                    # rosout comes up a moment after the master; wait for it too
                    c2, _, _ = xmlrpc.client.ServerProxy(uri).lookupNode("/probe", "/rosout")
                    if c2 == 1:
                        return self
            except OSError:
                pass
            time.sleep(0.2)
        raise RuntimeError("roscore did not answer")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            _end_group(self.proc)
        self.proc = None

    def node_pid(self, name: str) -> Optional[int]:
        """The pid of the node registered as ``name`` (None: not registered, or not
        answering: a node that was just killed or is still starting)."""
        import xmlrpc.client
        api = xmlrpc.client.ServerProxy(self.env["ROS_MASTER_URI"])
        code, _, uri = api.lookupNode("/probe", name)
        if code != 1:
            return None
        try:
            return xmlrpc.client.ServerProxy(uri).getPid("/probe")[2]
        except OSError:
            return None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def _end_group(proc: subprocess.Popen, timeout: float = 15.0) -> None:
    """SIGINT to the process group we started (roslaunch shuts its nodes down on it), then
    SIGTERM, then SIGKILL."""
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait)
            # the group may still hold children that outlived the leader
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                return
        except subprocess.TimeoutExpired:
            continue


class Launch:
    """``roslaunch --wait politof_node FILE arg:=value ...`` in its own process group."""

    def __init__(self, master: RosMaster, launch_file: str, log_name: Optional[str] = None,
                 **args):
        self.master = master
        self.cmd = ["roslaunch", "--wait", "politof_node", launch_file] + \
                   [f"{k}:={v}" for k, v in args.items()]
        self.log_path = master.home / f"{log_name or Path(launch_file).stem}-{time.time_ns()}.log"
        self.proc: Optional[subprocess.Popen] = None

    def start(self) -> "Launch":
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(self.cmd, env=self.master.env, stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def output(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self) -> None:
        if self.proc is not None:
            _end_group(self.proc)
            self._log.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


_node_lock = threading.Lock()
_node_started = False


def init_test_node(master: RosMaster, name: str = "politof_test") -> None:
    """rospy.init_node once per process, against ``master``."""
    global _node_started
    with _node_lock:
        if _node_started:
            return
        os.environ.update({k: master.env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME",
                                                      "ROS_LOG_DIR")})
        import rospy
        rospy.init_node(name, anonymous=True, disable_signals=True)
        _node_started = True


class Collector:
    """Keeps messages of one topic (with the wall time of arrival) until told to stop."""

    def __init__(self, topic: str, msg_type, keep: int = 1000,
                 predicate: Optional[Callable] = None):
        import rospy
        self.msgs: List = []
        self.times: List[float] = []
        self.keep = keep
        self.predicate = predicate
        self._cond = threading.Condition()
        from .conversions import RECV_BUFF_SIZE
        self.sub = rospy.Subscriber(topic, msg_type, self._cb, queue_size=50,
                                    buff_size=RECV_BUFF_SIZE, tcp_nodelay=True)

    def _cb(self, msg):
        t = time.monotonic()
        if self.predicate is not None and not self.predicate(msg):
            return
        with self._cond:
            self.msgs.append(msg)
            self.times.append(t)
            if len(self.msgs) > self.keep:
                del self.msgs[0], self.times[0]
            self._cond.notify_all()

    def wait(self, n: int = 1, timeout: float = 30.0) -> List:
        with self._cond:
            self._cond.wait_for(lambda: len(self.msgs) >= n, timeout)
            return list(self.msgs)

    def wait_for(self, fn: Callable, timeout: float = 30.0):
        """The first kept message with ``fn(msg)`` true, waiting up to ``timeout`` s."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for m in self.msgs:
                    if fn(m):
                        return m
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def close(self):
        self.sub.unregister()


def wait_connections(pub, n: int = 1, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pub.get_num_connections() >= n:
            return True
        time.sleep(0.05)
    return False


def diagnostic_values(diag_msg, name_part: str) -> Optional[Dict[str, str]]:
    """{key: value} of the first status whose name contains ``name_part`` (plus
    '_level' and '_message')."""
    for s in diag_msg.status:
        if name_part in s.name:
            d = {kv.key: kv.value for kv in s.values}
            lv = s.level
            d["_level"] = int.from_bytes(lv, "little") if isinstance(lv, bytes) else int(lv)
            d["_message"] = s.message
            d["_name"] = s.name
            return d
    return None
