"""USB bridge protocol, the emulated bridge behind pyusb, and the sensor driver."""
import errno
import subprocess
import sys
import time
import zlib

import numpy as np
import pytest
import usb.core
import usb.util

from politof_node.devices import mlx75027 as mlx
from politof_node.devices import usb_protocol as proto
from politof_node.devices.emulators import simworld
from politof_node.devices.emulators.usb_emulator import EmulatedBackend, VirtualClock
from politof_node.devices.errors import (DeviceDisconnected, DeviceFault, DeviceNotFound,
                                         DeviceTimeout, LimitError, ProtocolError)
from politof_node.devices.mlx75027 import SensorConfig
from politof_node.devices.mlx_driver import ClockMapper, assemble_capture
from politof_node.devices.registry import open_sensor
from politof_node.devices.usb_protocol import BridgeError, Request

SMALL = "scene=0&fog=none&width=160&height=120&noise=0"
TAP_SHIFTS = np.arange(4) * np.pi / 2


def small_world(name, angle=None):
    w = simworld.get_world(name, scene=0, fog="none", width=160, height=120, noise="0")
    if angle is not None:
        w.register_stage(lambda: angle)
    return w


def open_small(name, cfg=None, extra="", **kw):
    return open_sensor(f"sim://sensor?world={name}&{SMALL}{extra}",
                       cfg or SensorConfig(binning=4), **kw)


def expected_taps(world, angle_deg, tint_us, fmod_hz=80e6, illumination=True):
    """What the sensor must deliver: the simulator's render, rounded to 11-bit codes."""
    ref = world.world.render_phase_frames(angle_deg, fmod_hz, TAP_SHIFTS, tint_us * 1e-6,
                                          illumination=illumination)
    return np.clip(np.rint(ref), 0, 2047)


# ================================================================================================
# Protocol: RAW12, headers, the frame parser
# ================================================================================================
def test_raw12_round_trip_and_hand_packed_bytes():
    rng = np.random.default_rng(1)
    v = rng.integers(0, 4096, size=(48, 64))
    assert np.array_equal(proto.unpack_raw12(proto.pack_raw12(v)).reshape(48, 64), v)
    # P1[11:4], P2[11:4], P2[3:0] << 4 | P1[3:0] [DS p.25]
    assert proto.pack_raw12([0xABC, 0x123]) == bytes([0xAB, 0x12, 0x3C])
    # the PN9 example of DS p.53: bytes FF E1 1D 9A ED 85 are pixels 0xFFD 0xE11 0x9A5 0xED8
    assert proto.pack_raw12([0xFFD, 0xE11, 0x9A5, 0xED8]) == bytes.fromhex("ffe11d9aed85")
    assert proto.pn9_bytes(6) == bytes.fromhex("ffe11d9aed85")
    assert list(proto.unpack_raw12(proto.pn9_bytes(6))) == [4093, 3601, 2469, 3800]
    with pytest.raises(ProtocolError):
        proto.unpack_raw12(b"\x00\x01")
    with pytest.raises(ValueError):
        proto.pack_raw12([1, 2, 3])


def test_signed_a_minus_b_codes():
    v = np.array([[-2048, -1, 0, 2047]], dtype=np.float32)
    codes = proto.encode_values(v, 0)
    assert list(codes.ravel()) == [0x800, 0xFFF, 0x000, 0x7FF]
    back = proto.decode_values(proto.pack_raw12(codes), 4, 1, 0)
    assert back.dtype == np.int16 and list(back.ravel()) == [-2048, -1, 0, 2047]
    assert list(proto.encode_values(np.array([-3.0, 2047.4, 5000.0]), 2)) == [0, 2047, 2047]


def make_frame(seq=7, phase=1, w=8, h=2, value=5):
    hdr = proto.FrameHeader(sequence=seq, phase_index=phase, phase_count=4, output_mode=2,
                            width=w, height=h, timestamp_us=123456789012, payload_size=0,
                            payload_crc32=0, flags=int(proto.Flag.ILLUMINATION), temp_code=65,
                            shift_code=4 | 0x80, fmod_mhz=80, user_id=3, tint_ticks=36088)
    payload = proto.pack_raw12(np.full(w * h, value))
    return proto.build_frame(hdr, payload)


def test_header_round_trip():
    data = make_frame()
    h = proto.parse_header(data[:proto.HEADER_SIZE])
    assert (h.sequence, h.phase_index, h.phase_count, h.width, h.height) == (7, 1, 4, 8, 2)
    assert h.timestamp_us == 123456789012 and h.tint_ticks == 36088 and h.user_id == 3
    assert h.payload_size == 24 and h.payload_crc32 == zlib.crc32(data[48:])
    assert h.phase_shift_deg == 180 and h.modref == 1 and h.illuminated and not h.ambient
    assert h.pack() == data[:48]
    bad = bytearray(data[:48])
    bad[8] ^= 1
    with pytest.raises(ProtocolError, match="checksum"):
        proto.parse_header(bytes(bad))
    wrong = proto.FrameHeader(sequence=0, phase_index=0, phase_count=4, output_mode=2, width=8,
                              height=2, timestamp_us=0, payload_size=99, payload_crc32=0)
    with pytest.raises(ProtocolError, match="payload size"):
        proto.parse_header(wrong.pack())


def test_parser_reassembles_split_and_joined_transfers():
    frames = [make_frame(seq=s, phase=p, value=s * 4 + p) for s in range(2) for p in range(4)]
    stream = b"".join(frames)
    # every split point of the first two frames, then random splits of the whole stream
    for cut in range(1, 2 * len(frames[0])):
        ps = proto.FrameParser()
        ps.feed(stream[:cut])
        got, err = ps.drain()
        ps.feed(stream[cut:])
        more, err2 = ps.drain()
        assert not err and not err2 and len(got) + len(more) == 8
    rng = np.random.default_rng(2)
    ps = proto.FrameParser()
    got = []
    i = 0
    while i < len(stream):
        n = int(rng.integers(1, 200))
        ps.feed(stream[i:i + n])
        i += n
        f, e = ps.drain()
        assert not e
        got += f
    assert [(f.header.sequence, f.header.phase_index) for f in got] == \
        [(s, p) for s in range(2) for p in range(4)]
    assert [int(f.values()[0, 0]) for f in got] == list(range(8))


def test_parser_resynchronises_after_bad_bytes():
    a, b, c = make_frame(seq=1), make_frame(seq=2), make_frame(seq=3)
    corrupt = bytearray(b)
    corrupt[60] ^= 0xFF                                   # payload byte: CRC fails
    truncated = make_frame(seq=4)[:48 + 12]               # a frame cut short
    ps = proto.FrameParser()
    ps.feed(b"garbage!" + a + bytes(corrupt) + truncated + c)
    frames, errors = ps.drain()
    assert [f.header.sequence for f in frames] == [1, 3]
    assert any("magic" in str(e) for e in errors)
    assert any("checksum" in str(e) for e in errors)
    assert ps.buffered == 0
    # the lost frame is named, so a driver knows which set to retry
    ps.feed(bytes(corrupt))
    with pytest.raises(ProtocolError):
        ps.next_frame()
    assert ps.last_bad_header.sequence == 2


def test_parser_fuzz_smoke_only_protocol_errors():
    """~20k seeded random inputs (pure noise and mutated frames): only ProtocolError, and
    every error consumes bytes (no endless loop)."""
    rng = np.random.default_rng(1234)
    seeds = [make_frame(seq=s, phase=s % 4, w=int(rng.integers(1, 8)) * 2,
                        h=int(rng.integers(1, 4))) for s in range(8)]
    n_frames = 0
    for i in range(20000):
        kind = i % 4
        if kind == 0:
            data = rng.bytes(int(rng.integers(0, 300)))
        else:
            data = bytearray(b"".join(seeds[j] for j in rng.integers(0, 8, size=3)))
            for _ in range(int(rng.integers(0, 6))):
                op = rng.integers(0, 3)
                pos = int(rng.integers(0, len(data)))
                if op == 0:
                    data[pos] = int(rng.integers(0, 256))
                elif op == 1:
                    del data[pos:pos + int(rng.integers(1, 40))]
                else:
                    data[pos:pos] = rng.bytes(int(rng.integers(1, 40)))
            data = bytes(data)
        ps = proto.FrameParser()
        k = 0
        while k < len(data):
            n = int(rng.integers(1, 128))
            ps.feed(data[k:k + n])
            k += n
            for _ in range(10000):
                before = ps.buffered
                try:
                    f = ps.next_frame()
                except ProtocolError:
                    assert ps.buffered < before
                    continue
                if f is None:
                    break
                n_frames += 1
            else:
                pytest.fail("parser made no progress")
    assert n_frames > 1000            # the mutated inputs still carried many good frames


# ================================================================================================
# The emulated bridge through pyusb
# ================================================================================================
@pytest.fixture
def vclock():
    return VirtualClock()


@pytest.fixture
def emu(vclock):
    return EmulatedBackend(small_world("emu"), serial="PTOF0042", clock=vclock)


def find(emu, **kw):
    return usb.core.find(idVendor=0x1209, idProduct=0x0001, backend=emu, **kw)


def ctrl_write(dev, writes):
    for chunk in proto.chunks(list(writes), proto.MAX_WRITE_LIST):
        dev.ctrl_transfer(proto.REQTYPE_OUT, Request.REG_WRITE_LIST, 0, 0,
                          proto.pack_write_list(chunk))


def ctrl_read(dev, addr, n=1):
    return bytes(dev.ctrl_transfer(proto.REQTYPE_IN, Request.REG_READ, addr, 0, n))


def status(dev):
    return proto.Status.parse(bytes(dev.ctrl_transfer(proto.REQTYPE_IN, Request.GET_STATUS,
                                                      0, 0, proto.STATUS_SIZE)))


def refused(dev, fn):
    with pytest.raises(usb.core.USBError) as e:
        fn()
    assert e.value.errno == errno.EPIPE
    return status(dev)


def stream(dev, on):
    dev.ctrl_transfer(proto.REQTYPE_OUT, Request.STREAM, int(on), 0, None)


def test_find_sees_the_emulated_device(emu):
    dev = find(emu)
    assert dev is not None
    assert (dev.idVendor, dev.idProduct, dev.bcdUSB) == (0x1209, 0x0001, 0x0300)
    assert dev.serial_number == "PTOF0042"
    assert dev.product == "politof MLX75027 USB bridge" and dev.manufacturer == "politof"
    cfg = dev[0]
    intf = cfg[(0, 0)]
    assert intf.bInterfaceClass == 0xFF and intf.bNumEndpoints == 1
    ep = intf[0]
    assert ep.bEndpointAddress == 0x81 and usb.util.endpoint_type(ep.bmAttributes) == \
        usb.util.ENDPOINT_TYPE_BULK and ep.wMaxPacketSize == 1024
    assert find(emu, custom_match=lambda d: d.serial_number == "other") is None


def test_register_access_over_control_transfers(emu):
    dev = find(emu)
    dev.set_configuration()
    assert ctrl_read(dev, 0x0308) == bytes([27 << 3])        # DeviceType 27 [DS p.55]
    assert ctrl_read(dev, 0x0002, 2) == bytes([0x07, 0x04])
    assert ctrl_read(dev, 0x1403) == b"\x00"                  # no phase acquired yet
    assert ctrl_read(dev, 0x21B4, 2) == bytes([0x40, 0x62])   # reset phase shifts
    ctrl_write(dev, mlx.CLOCK_SETUP)
    assert ctrl_read(dev, 0x1040, 5) == bytes([0x00, 0x96, 0x01, 0x00, 0x00])
    ctrl_write(dev, [(0x1000, 0)])
    dev.ctrl_transfer(proto.REQTYPE_OUT, Request.REG_WRITE, 0x2120, 0,
                      bytes([0x00, 0x00, 0x8C, 0xF8]))        # a burst write
    assert ctrl_read(dev, 0x2120, 4) == bytes([0x00, 0x00, 0x8C, 0xF8])
    info = proto.Info.parse(bytes(dev.ctrl_transfer(proto.REQTYPE_IN, Request.GET_INFO, 0, 0,
                                                    proto.INFO_SIZE)))
    assert info.protocol_version == 1 and info.max_burst == 256


def bring_up(dev, vclock, cfg):
    ctrl_write(dev, list(mlx.CLOCK_SETUP) + [(0x1000, 0)] + list(mlx.INIT_MAP)
               + cfg.to_register_writes())
    vclock.sleep(0.013)                                        # T7 >= 12 ms
    dev.ctrl_transfer(proto.REQTYPE_OUT, Request.ILLUMINATION, 1, 0, None)
    stream(dev, True)


def test_state_rules_of_the_datasheet(emu, vclock):
    dev = find(emu)
    dev.set_configuration()
    st = refused(dev, lambda: ctrl_write(dev, [(0x10D2, 0x00)]))
    assert st.last_error == BridgeError.SENSOR_STANDBY and st.error_address == 0x10D2
    st = refused(dev, lambda: ctrl_write(dev, [(0x1000, 0x00)]))
    assert st.last_error == BridgeError.CLOCK_NOT_SET
    ctrl_write(dev, list(mlx.CLOCK_SETUP) + [(0x1000, 0)])
    st = refused(dev, lambda: ctrl_write(dev, [(0x1041, 0x96)]))
    assert st.last_error == BridgeError.CLOCK_BLOCK
    st = refused(dev, lambda: stream(dev, True))
    assert st.last_error == BridgeError.INIT_INCOMPLETE
    ctrl_write(dev, list(mlx.INIT_MAP) + SensorConfig(binning=4).to_register_writes())
    st = refused(dev, lambda: stream(dev, True))               # no time has passed: T7
    assert st.last_error == BridgeError.T7
    vclock.sleep(0.0121)
    stream(dev, True)
    assert status(dev).streaming
    st = refused(dev, lambda: ctrl_write(dev, [(0x0828, 0)]))  # output mode [DS p.32]
    assert st.last_error == BridgeError.STREAMING and st.error_address == 0x0828
    st = refused(dev, lambda: ctrl_write(dev, [(0x0801, 0x14)]))   # HMAX [DS p.33]
    assert st.last_error == BridgeError.STREAMING
    ctrl_write(dev, [(0x0828, 2)])                             # same value: no change
    st = refused(dev, lambda: ctrl_write(dev, [(0x0308, 0)]))
    assert st.last_error == BridgeError.READ_ONLY
    st = refused(dev, lambda: ctrl_write(dev, [(0x21E8, 9)]))
    assert st.last_error == BridgeError.PROHIBITED
    st = refused(dev, lambda: ctrl_write(dev, [(0x1000, 1)]))  # standby while streaming
    assert st.last_error == BridgeError.STREAMING
    stream(dev, False)
    ctrl_write(dev, [(0x0828, 4)])             # raw A&B, but HMAX left at the raw A value
    st = refused(dev, lambda: stream(dev, True))
    assert st.last_error == BridgeError.HMAX
    ctrl_write(dev, [(0x0828, 2), (0x4010, 0x60)])
    st = refused(dev, lambda: stream(dev, True))
    assert st.last_error == BridgeError.TIMING and st.error_address == 0x4010


def read_frames(dev, n, timeout_s=5.0):
    ps = proto.FrameParser()
    out = []
    t0 = time.monotonic()
    while len(out) < n and time.monotonic() - t0 < timeout_s:
        try:
            data = dev.read(0x81, 1 << 16, 200)
        except usb.core.USBTimeoutError:
            continue
        ps.feed(bytes(data))
        f, e = ps.drain()
        assert not e
        out += f
    return out


def test_param_hold_defers_changes_while_streaming(emu, vclock):
    dev = find(emu)
    dev.set_configuration()
    cfg = SensorConfig(binning=4, frame_rate_hz=100.0)
    bring_up(dev, vclock, cfg)
    t1 = mlx.integration_ticks(300, 0x2B6)
    t2 = mlx.integration_ticks(200, 0x2B6)
    assert all(f.header.tint_ticks == t1 for f in read_frames(dev, 8))
    ctrl_write(dev, [(0x0102, 1)] + mlx.be_writes(0x2120, t2, 4))
    held = read_frames(dev, 12)                 # three frames later: still held
    assert all(f.header.tint_ticks == t1 for f in held)
    assert ctrl_read(dev, 0x2120, 4) == t2.to_bytes(4, "big")   # the register reads new
    ctrl_write(dev, [(0x0102, 0)])
    after = read_frames(dev, 12)
    p0 = [f.header.tint_ticks for f in after if f.header.phase_index == 0]
    assert p0[-1] == t2 and p0.index(t2) <= 1   # released: the next frame uses it
    # without PARAM_HOLD a write lands at the next frame start too
    ctrl_write(dev, mlx.be_writes(0x2120, t1, 4))
    p0 = [f.header.tint_ticks for f in read_frames(dev, 12) if f.header.phase_index == 0]
    assert p0[-1] == t1
    # the temperature register holds a value once phases were acquired [DS p.49]
    assert mlx.temperature_c(ctrl_read(dev, 0x1403)[0]) == pytest.approx(25.0, abs=9.0)


def test_frame_timing_follows_the_registers(vclock):
    emu = EmulatedBackend(small_world("timing"), clock=vclock)
    dev = find(emu)
    dev.set_configuration()
    cfg = SensorConfig(binning=4, frame_rate_hz=30.0, tint_us=500)
    bring_up(dev, vclock, cfg)
    frames = read_frames(dev, 40)
    tm = cfg.timing()
    ts = np.array([f.header.timestamp_us for f in frames], dtype=float)
    p0 = ts[[f.header.phase_index == 0 for f in frames]]
    assert np.allclose(np.diff(p0), tm.frame_length_us, atol=1.0)
    first = ts[:4] - ts[0]
    assert np.allclose(first, [tm.readout_start_us(k) - tm.readout_start_us(0)
                               for k in range(4)], atol=1.0)
    assert np.allclose(np.diff(first), tm.phase_us[0], atol=1.0)


def test_unplug_raises_enodev_and_replug_restores(emu):
    dev = find(emu)
    dev.set_configuration()
    emu.unplug()
    with pytest.raises(usb.core.USBError) as e:
        ctrl_read(dev, 0x0308)
    assert e.value.errno == 19 and e.value.backend_error_code == -4
    with pytest.raises(usb.core.USBError) as e:
        dev.read(0x81, 64, 10)
    assert e.value.errno == 19
    assert find(emu) is None
    emu.replug()
    dev2 = find(emu)
    assert dev2 is not None and dev2.address != dev.address
    dev2.set_configuration()
    assert ctrl_read(dev2, 0x0308) == bytes([27 << 3])


# ================================================================================================
# The driver
# ================================================================================================
def test_capture_through_pyusb_matches_the_simulated_world_at_the_stage_angle():
    world = small_world("angle", angle=30.0)
    with open_small("angle") as cam:
        raw = cam.capture()
        assert raw.taps().shape == (4, 120, 160) and raw.taps().dtype == np.float32
        assert raw.ambient().shape == (120, 160) and raw.ambient().dtype == np.float32
        assert raw.phases.shape == (4, 120, 160) and raw.ambient_phases.shape == (4, 120, 160)
        tint = raw.tint_us[0]
        want = expected_taps(world, 30.0, tint)
        assert np.array_equal(raw.taps(), want)
        assert not np.array_equal(raw.taps(), expected_taps(world, 90.0, tint))
        amb = expected_taps(world, 30.0, tint, illumination=False)
        assert np.array_equal(raw.ambient(), amb.mean(axis=0))
        assert raw.ambient().mean() < 0.2 * raw.taps().mean()
        assert raw.tap_phase_indices() == (0, 3, 1, 2)
        assert raw.reference_shifts_deg == (0, 180, 270, 90)
        assert raw.fmod_hz == 80e6 and raw.temperature_c is not None
        assert raw.ambient_sequence > raw.sequence
        assert np.all(np.diff(raw.device_timestamps_us) > 0)
        meta = raw.meta()
        assert meta["config"]["output_mode"] == "RAW_A" and meta["serial"] == "PTOF0001"
        world.register_stage(lambda: 0.0)     # the stage turns: the next capture follows
        assert np.array_equal(cam.capture(ambient=False).taps(),
                              expected_taps(world, 0.0, tint))


def test_capture_returns_a_set_that_started_after_the_call():
    small_world("fresh", angle=90.0)
    with open_small("fresh") as cam:
        cam.capture()
        time.sleep(0.3)                   # the bridge FIFO fills with frames from the past
        assert cam.status().fifo_frames >= 8
        t_call = cam.status().device_time_us
        raw = cam.capture(ambient=False)
        tm = cam.config.timing()
        start = raw.device_timestamps_us[0] - tm.readout_start_us(0)
        assert t_call <= start < t_call + 2 * tm.frame_length_us


def test_phasor_gives_the_simulator_depth_within_1cm():
    from politof_node.geometry import range_from_path_m
    from politof_node.units import path_m_from_phase_rad
    world = small_world("depth", angle=90.0)
    with open_small("depth", SensorConfig(binning=4, tint_us=600)) as cam:
        raw = cam.capture()
    t = raw.taps() - raw.ambient()
    z = ((t[0] - t[2]) + 1j * (t[1] - t[3])) / 2
    L = path_m_from_phase_rad(np.mod(np.angle(z), 2 * np.pi), raw.fmod_hz)
    W = world.world
    b, v = W.camera.light_offset_m, W.rays
    depth = range_from_path_m(L, v @ b, b @ b) * v[..., 2]
    gt = W.depth_gt
    ok = np.isfinite(gt) & (np.abs(z) > 20.0)   # 20 DN: 12-bit rounding keeps < 1 cm
    assert ok.mean() > 0.9
    err = np.abs(depth - gt)[ok]
    assert err.max() < 0.01 and np.median(err) < 0.002


def test_full_vga_path():
    world = simworld.get_world("vga", scene=0, fog="none", width=640, height=480, noise="0")
    world.register_stage(lambda: 90.0)
    with open_sensor("sim://sensor?world=vga&scene=0&fog=none&width=640&height=480&noise=0",
                     SensorConfig()) as cam:
        raw = cam.capture()
    assert raw.taps().shape == (4, 480, 640) and raw.ambient().shape == (480, 640)
    assert np.array_equal(raw.taps(), expected_taps(world, 90.0, raw.tint_us[0]))


def test_assemble_capture_format():
    world = small_world("assemble")
    with open_small("assemble") as cam:
        raws = []
        for a in (0.0, 90.0):
            world.register_stage(lambda a=a: a)
            raws.append(cam.capture())
    cap = assemble_capture(raws, [0.0, 90.0], world.world.K, world.world.camera.light_offset_m,
                           depth_gt=world.world.depth_gt)
    assert cap.taps.shape == (2, 4, 120, 160) and cap.ambient.shape == (2, 120, 160)
    assert cap.fmod_hz == 80e6 and len(cap.meta["sensor"]) == 2


@pytest.mark.parametrize("mode", ["raw B", "A-B", "raw A&B"])
def test_output_modes_map_to_the_same_taps(mode):
    world = small_world("modes", angle=90.0)
    with open_small("modes") as cam:
        ref = cam.capture()
        cam.configure(SensorConfig(binning=4, output_mode=mode))   # stops, changes, restarts
        raw = cam.capture()
    assert raw.output_mode == mlx.OutputMode.parse(mode)
    # raw A&B has its own HMAX, so 300 us quantises to another integration time [DS p.33, 41]
    gain = raw.tint_us[0] / ref.tint_us[0]
    assert (gain == 1.0) == (mode != "raw A&B")
    z = lambda t: (t[0] - t[2]) + 1j * (t[1] - t[3])
    assert np.abs(z(raw.taps()) - gain * z(ref.taps())).max() <= 4.0   # rounding of A, B
    if mode == "A-B":
        assert not raw.offset_valid and np.abs(raw.ambient()).max() <= 1.0
    else:
        assert np.abs(raw.taps() - gain * ref.taps()).max() <= 1.0 + 0.01 * ref.taps().max()
    if mode == "raw A&B":
        assert raw.phases_b.shape == raw.phases.shape


def test_a_plus_b_has_no_taps():
    small_world("aplusb", angle=90.0)
    with open_small("aplusb", SensorConfig(binning=4, output_mode="A+B")) as cam:
        raw = cam.capture()
    with pytest.raises(LimitError, match="A\\+B"):
        raw.taps()
    assert raw.ambient().shape == (120, 160)


def test_software_trigger_mode():
    small_world("soft", angle=90.0)
    with open_small("soft", SensorConfig(binning=4, trigger="software")) as cam:
        raw = cam.capture()
        assert raw.taps().shape == (4, 120, 160)
        sent = cam.status().frames_sent
        time.sleep(0.1)                          # no trigger: no frames [DS p.31]
        assert cam.status().frames_sent == sent
        cam.capture(ambient=False)
        assert cam.status().frames_sent > sent


def test_reconfigure_while_streaming_uses_param_hold():
    small_world("reconf", angle=90.0)
    with open_small("reconf") as cam:
        cam.capture()
        cam.configure(SensorConfig(binning=4, tint_us=150, fmod_hz=60e6))
        assert cam.streaming
        raw = cam.capture()
        assert raw.fmod_hz == 60e6
        assert raw.tint_us[0] == pytest.approx(mlx.integration_ticks(150, 0x2B6) / 120)
        assert cam.read_register(0x0102) == 0
        with pytest.raises(LimitError, match="tint_max"):
            cam.configure(SensorConfig(binning=4, tint_us=1200))


def test_test_pattern_reaches_the_host():
    small_world("pn9", angle=90.0)
    with open_small("pn9") as cam:
        cam.write_registers(mlx.TEST_PATTERN_ON)
        raw = cam.capture(ambient=False)
    assert list(raw.phases[0].ravel()[:4]) == [4093, 3601, 2469, 3800]   # [DS p.53]


def test_chip_id_check():
    small_world("chip")
    with open_small("chip", extra="&chip_id=0") as cam:
        assert "June 2020" in cam.chip_note
    with pytest.raises(DeviceFault, match="MLX75026"):
        open_small("chip", extra="&chip_id=26")


def test_refused_write_is_a_named_device_fault():
    small_world("refuse")
    with open_small("refuse") as cam:
        cam.start()
        with pytest.raises(DeviceFault, match="STREAMING.*0x0828"):
            cam.write_registers([(0x0828, 0)])


def test_urls():
    with pytest.raises(LimitError, match="unknown parameter"):
        open_sensor("sim://sensor?world=x&colour=red")
    with pytest.raises(DeviceNotFound):
        open_sensor("tcp://camera")
    with pytest.raises(DeviceNotFound):
        open_sensor("usb://1209:0001/NO-SUCH-SERIAL")


# -- fault modes: each ends in a recovery or a typed error within its timeout -------------------
def test_bulk_timeouts_are_ridden_out():
    small_world("f_timeout", angle=90.0)
    with open_small("f_timeout") as cam:
        cam.emulator.inject_timeouts(2)
        t0 = time.monotonic()
        raw = cam.capture()
        assert time.monotonic() - t0 < 2.0 and raw.taps().shape == (4, 120, 160)


@pytest.mark.parametrize("where", ["payload", "header", "truncate"])
def test_corrupt_frame_is_retried(where):
    small_world("f_corrupt", angle=90.0)
    with open_small("f_corrupt") as cam:
        cam.capture()
        cam.emulator.inject_corrupt(1, where)
        raw = cam.capture(ambient=False)
        assert raw.attempts >= 2
        assert np.array_equal(raw.taps(), cam.capture(ambient=False).taps())


def test_dropped_phase_is_retried():
    small_world("f_drop", angle=90.0)
    with open_small("f_drop") as cam:
        cam.capture()
        cam.emulator.inject_drop_phase(1, phase=2)
        raw = cam.capture(ambient=False)
        assert raw.attempts >= 2


def test_persistent_corruption_ends_in_a_device_fault():
    small_world("f_many", angle=90.0)
    with open_small("f_many", retries=2) as cam:
        cam.capture()
        cam.emulator.inject_corrupt(1000)
        t0 = time.monotonic()
        with pytest.raises(DeviceFault, match="3 attempts"):
            cam.capture()
        assert time.monotonic() - t0 < 2.0


def test_silent_device_ends_in_a_timeout():
    small_world("f_silent", angle=90.0)
    with open_small("f_silent") as cam:
        cam.capture()
        cam.emulator.inject_timeouts(10 ** 6)
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout):
            cam.capture(timeout_s=0.5)
        assert time.monotonic() - t0 < 1.5


def test_unplug_mid_stream_and_replug_resumes_in_process():
    small_world("f_unplug", angle=90.0)
    with open_small("f_unplug") as cam:
        cam.capture()
        cam.emulator.schedule_unplug(after_frames=2, replug_after_s=0.3)
        raw = cam.capture()
        assert cam.reconnects == 1 and raw.taps().shape == (4, 120, 160)
        assert "found again" in cam.events[-1][1] and "re-applied" in cam.events[-1][1]
        assert cam.status().streaming
        assert cam.capture().sequence >= 0


def test_unplug_for_good_ends_in_device_disconnected():
    small_world("f_gone", angle=90.0)
    cam = open_small("f_gone", reconnect_timeout_s=0.3)
    cam.capture()
    cam.emulator.schedule_unplug(after_frames=1)
    t0 = time.monotonic()
    with pytest.raises(DeviceDisconnected, match="not found again"):
        cam.capture()
    assert time.monotonic() - t0 < 2.0
    cam.close()
    cam.close()                                  # safe twice, after an unplug


# -- device clock to host clock -------------------------------------------------------------------
def test_clock_mapping_has_no_drift_over_an_hour_with_50ppm_skew():
    rng = np.random.default_rng(7)
    skew = 50e-6                                  # the device clock runs 50 ppm fast
    host0, floor = 5000.0, 800e-6
    cm = ClockMapper()
    dev_us = np.arange(0, 3600e6, 1e6 / 30.0)     # 30 frames/s for one hour
    host_true = host0 + dev_us * 1e-6 / (1 + skew)
    delay = floor + rng.exponential(300e-6, dev_us.size) \
        + (rng.random(dev_us.size) < 0.01) * rng.exponential(20e-3, dev_us.size)
    errs = []
    for k, (d, h, dl) in enumerate(zip(dev_us, host_true, delay)):
        cm.add(d, h + dl)
        if k >= 1800 and k % 997 == 0:           # after one minute, check the running map
            errs.append(cm.to_host_s(d) - h - floor)
    errs = np.array(errs) * 1e6
    assert np.all(np.abs(errs) < 5.0), errs.max()                 # us, whole hour
    assert errs.max() - errs.min() < 5.0
    assert cm.skew_ppm == pytest.approx(1e6 * (1 / (1 + skew) - 1), abs=0.05)
    naive = (dev_us[-1] - dev_us[0]) * 1e-6 - (host_true[-1] - host_true[0])
    assert naive > 0.15                          # without the skew fit: 180 ms off


def test_emulated_clock_skew_is_mapped_out():
    """Frame timestamps of an emulated bridge whose clock runs 50 ppm fast, with 300 us of
    delivery jitter, over five simulated minutes: the map follows the skew and its error
    is the fixed USB latency only, without drift (uncorrected: 15 ms off by the end)."""
    vc = VirtualClock()
    small_world("clock", angle=90.0)
    cam = open_sensor(f"sim://sensor?world=clock&{SMALL}&skew_ppm=50&jitter_s=0.0003",
                      SensorConfig(binning=8, frame_rate_hz=1.0), clock=vc.now, sleep=vc.sleep)
    with cam:
        board = cam.emulator.board
        ts, online = [], []
        for k, raw in zip(range(300), cam.frame_sets()):
            ts.append(raw.device_timestamps_us[0])
            online.append(raw.host_timestamps_s[0] - board.host_at(ts[-1] * 1e-6))
        assert cam.clock.skew_ppm == pytest.approx(1e6 * (1 / 1.00005 - 1), abs=0.1)
        final = np.array([cam.clock.to_host_s(t) - board.host_at(t * 1e-6) for t in ts]) * 1e6
        online = np.array(online) * 1e6
    # host_timestamps_s maps the read-out start; what remains is the USB transfer of one
    # 80x60 frame (48 + 7200 bytes at 350 MB/s) [us]
    latency = 7248 / 350.0
    assert final.max() - final.min() < 5.0                  # us over 5 minutes: no drift
    assert np.all(np.abs(final - latency) < 5.0)
    assert np.all(np.abs(online[-100:] - latency) < 10.0)   # the running map, too
    assert (ts[-1] - ts[0]) * 50e-6 > 14e3                  # what the skew alone would do


def test_core_does_not_import_rospy():
    code = ("import sys, politof_node.devices.mlx_driver, "
            "politof_node.devices.emulators.usb_emulator; assert 'rospy' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(
        __import__("pathlib").Path(__file__).resolve().parent.parent))
