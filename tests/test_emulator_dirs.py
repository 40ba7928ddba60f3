"""The K10CR1 emulator's directory under the temp dir: a process killed with its emulator
open (``kill -9`` of a driver) leaves it behind; the next emulator removes it, and only it."""
import os
import signal
import subprocess
import sys
import tempfile

import pytest

from politof_node.devices.emulators import stage_emulator
from politof_node.devices.emulators.stage_emulator import DIR_PREFIX, OWNER_FILE, K10CR1Emulator

_HOLD = ("import sys, time\n"
         "from politof_node.devices.emulators.stage_emulator import K10CR1Emulator\n"
         "e = K10CR1Emulator().start()\n"
         "print(e.port, flush=True)\n"
         "time.sleep(120)\n")


@pytest.fixture
def tmp_temp(tmp_path, monkeypatch):
    """The temp dir of this process and of its children is ``tmp_path``."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    return tmp_path


def _holder():
    """A child process with a started emulator; returns (process, emulator directory)."""
    p = subprocess.Popen([sys.executable, "-c", _HOLD], stdout=subprocess.PIPE, text=True,
                         env=dict(os.environ))
    line = p.stdout.readline().strip()
    assert line, "the child did not start its emulator"
    return p, os.path.dirname(line)


def _emulator_dirs(root):
    return sorted(str(d) for d in root.iterdir() if d.name.startswith(DIR_PREFIX))


def test_directory_records_its_owner(tmp_temp):
    e = K10CR1Emulator()
    try:
        d = os.path.dirname(e.port)
        assert os.path.dirname(d) == str(tmp_temp)
        with open(os.path.join(d, OWNER_FILE)) as f:
            assert int(f.read()) == os.getpid()
    finally:
        e.close()
    assert not os.path.exists(d)


def test_killed_owner_directory_is_removed_by_the_next_emulator(tmp_temp):
    dead, dead_dir = _holder()
    live, live_dir = _holder()
    try:
        os.kill(dead.pid, signal.SIGKILL)
        dead.wait(10)
        assert os.path.isdir(dead_dir)                  # kill -9 leaves it behind
        no_owner = tmp_temp / f"{DIR_PREFIX}manual"      # not ours to judge: no pid
        no_owner.mkdir()
        e = K10CR1Emulator()
        try:
            left = _emulator_dirs(tmp_temp)
            assert dead_dir not in left
            assert live_dir in left and str(no_owner) in left
            assert os.path.dirname(e.port) in left
        finally:
            e.close()
    finally:
        live.kill()
        live.wait(10)
        for p in (dead, live):
            p.stdout.close()


def test_remove_stale_dirs_keeps_running_and_unreadable_owners(tmp_path):
    def make(name, text):
        d = tmp_path / f"{DIR_PREFIX}{name}"
        d.mkdir()
        (d / OWNER_FILE).write_text(text)
        return str(d)

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(10)                                           # a pid that ran and is gone
    gone = make("gone", f"{p.pid}\n")
    mine = make("mine", f"{os.getpid()}\n")
    parent = make("parent", f"{os.getppid()}\n")
    garbage = make("garbage", "not a pid\n")
    (tmp_path / f"{DIR_PREFIX}file").write_text("a file, not a directory")
    removed = stage_emulator.remove_stale_dirs(str(tmp_path))
    assert removed == [gone]
    assert _emulator_dirs(tmp_path) == sorted([mine, parent, garbage,
                                               str(tmp_path / f"{DIR_PREFIX}file")])
