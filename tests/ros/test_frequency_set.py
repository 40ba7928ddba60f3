"""The driver node sequencing a frequency set through the emulated K10CR1 and MLX75027
against a real roscore: the corridor (an open scene, clear air), 80/60/50 MHz
at each polarizer state, every PolarTaps message holding the light of its own frequency."""
import time

import numpy as np
import pytest

from politof_node.msg import PolarTaps
from politof_node.ros.conversions import image_array
from politof_node.ros.harness import Collector, Launch
from politof_node.sim import World

NS = "fset"
SCENE, FOG, W, H = "corridor", "clear", 160, 120
FREQS = [80e6, 60e6, 50e6]


@pytest.fixture(scope="module")
def taps(master):
    c = Collector(f"/{NS}/taps", PolarTaps, keep=50)
    launch = Launch(master, "politof.launch", ns=NS, sim="true", scene=SCENE, fog=FOG,
                    binning=4, mode="pair", fmod_hz=0.0, processing_node="false",
                    cloud="false").start()
    # the first messages may go out before the subscription is connected: wait for two
    # whole sets from a frequency_index 0 on
    deadline = time.monotonic() + 240
    ok = False
    while not ok and time.monotonic() < deadline:
        idx = [m.frequency_index for m in c.wait(len(c.msgs) + 1, 10)]
        ok = 0 in idx and len(idx) >= idx.index(0) + 6
    out = launch.output()
    launch.stop()
    c.close()
    if not ok:
        pytest.fail(f"no two frequency sets within 240 s:\n{out[-3000:]}")
    first = [m.frequency_index for m in c.msgs].index(0)
    return c.msgs[first:first + 6]


def test_each_polarizer_state_gets_the_whole_set_in_order(taps):
    assert [round(m.fmod_hz) for m in taps] == [round(f) for f in FREQS] * 2
    assert [(m.frequency_index, m.frequency_count) for m in taps] == [(0, 3), (1, 3), (2, 3)] * 2
    angles = [m.angle_commanded_deg for m in taps]
    assert angles in ([90.0] * 3 + [0.0] * 3, [0.0] * 3 + [90.0] * 3)
    seq = [m.seq_id for m in taps]
    assert seq == sorted(seq) and len(set(seq)) == 6
    stamps = [m.header.stamp.to_sec() for m in taps]
    assert stamps == sorted(stamps)


def test_each_message_holds_its_own_frequency(taps):
    # the phase of every frame against the emulated world's own phasors at its frequency
    # and polarizer angle: the corridor's surfaces at 1.5-8 m turn the phase by radians from
    # one frequency to the next, so a frame rendered at another frequency is far off
    world = World.from_params(scene=SCENE, fog=FOG, width=W, height=H, seed=0, noise=False)
    for m in taps:
        assert list(m.phase_shifts_deg) == [0.0, 180.0, 270.0, 90.0]  # the MODREF order
        t = {s: image_array(img).astype(np.float64) for s, img in zip(m.phase_shifts_deg,
                                                                      m.taps)}
        got = np.angle((t[0.0] - t[180.0]) + 1j * (t[90.0] - t[270.0]))
        a = m.angle_commanded_deg
        want = np.angle(world.expected_phasors(m.fmod_hz).at_angle(a)[1])
        err = np.abs(np.angle(np.exp(1j * (got - want))))
        other = np.abs(np.angle(np.exp(1j * (got - np.angle(
            world.expected_phasors(FREQS[(m.frequency_index + 1) % 3]).at_angle(a)[1])))))
        assert np.median(err) < 0.1, (m.fmod_hz, a, np.median(err))
        assert np.median(other) > 0.5, (m.fmod_hz, a, np.median(other))
