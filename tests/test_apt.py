"""APT codec: byte-exact frames, round trips, units, and the stream unpacker (no I/O)."""
import io
import random
import struct

import pytest

from politof_node.devices import apt
from politof_node.devices.errors import LimitError, ProtocolError


def hx(s: str) -> bytes:
    return bytes.fromhex(s.replace(",", " "))


# ---------------------------------------------------------------------------------------------
# Byte-exact frames
# ---------------------------------------------------------------------------------------------
def test_hardware_md_examples_byte_exact():
    assert apt.move_absolute(apt.deg_to_counts(90.0)) == hx("53 04 06 00 D0 01 01 00 00 80 BB 00")
    assert apt.move_home() == hx("43 04 01 00 50 01")
    assert apt.ack_dcstatusupdate() == hx("92 04 00 00 50 01")


def test_apt_manual_examples_byte_exact():
    # [APT p.21] enable the channel in bay 2
    assert apt.SetChanEnableState(chan=1, enable_state=1).to_bytes(dest=0x22) == hx("10 02 01 01 22 01")
    # [APT p.39] SET_VELPARAMS: accel 0x35B0, max vel 0xCCCCCD, chan 1, to bay 2
    f = hx("13 04 0E 00 A2 01 01 00 00 00 00 00 B0 35 00 00 CD CC CC 00")
    assert apt.SetVelParams(chan=1, min_velocity=0, acceleration=0x35B0,
                            max_velocity=0xCCCCCD).to_bytes(dest=0x22) == f
    assert apt.decode_frame(f) == apt.SetVelParams(1, 0, 0x35B0, 0xCCCCCD)
    # [APT p.50] SET_HOMEPARAMS with home velocity 0x333333
    f = hx("40 04 0E 00 A2 01 01 00 00 00 00 00 33 33 33 00 00 00 00 00")
    assert apt.SetHomeParams(chan=1, home_dir=0, limit_switch=0, home_velocity=0x333333,
                             offset_distance=0).to_bytes(dest=0x22) == f
    # [APT p.58] MOVE_ABSOLUTE to 200000 counts
    f = hx("53 04 06 00 A2 01 01 00 40 0D 03 00")
    assert apt.decode_frame(f) == apt.MoveAbsolute(chan=1, position=200000)
    assert apt.MoveAbsolute(chan=1, position=200000).to_bytes(dest=0x22) == f
    # [APT p.53] MOVE_HOMED from bay 2, [APT p.98] keepalive to bay 1
    assert apt.MoveHomed(chan=1).to_bytes(dest=0x01, src=0x22) == hx("44 04 01 00 01 22")
    assert apt.AckDcStatusUpdate().to_bytes(dest=0x21) == hx("92 04 00 00 21 01")
    # [APT p.26] REQ_INFO to the motherboard
    assert apt.ReqInfo().to_bytes(dest=0x11) == hx("05 00 00 00 11 01")


def test_hw_get_info_manual_example_decodes():
    # [APT p.27]: serial 94000009, model ION001, type 44, firmware bytes 02 01 39 00
    notes = b"Brushless DC Motor ION Drive"
    data = (hx("89 53 9A 05") + b"ION001 \x00" + hx("2C 00") + hx("02 01 39 00")
            + notes + b"\x00" * (48 - len(notes)) + b"\x00" * 12 + hx("01 00 03 00 01 00"))
    frame = hx("06 00 54 00 81 22") + data
    info = apt.decode_frame(frame)
    assert isinstance(info, apt.HwInfo)
    assert info.serial_number == 94000009
    assert info.model == "ION001 "
    assert info.hw_type == 44
    assert info.firmware == (0x39, 0x01, 0x02)  # (major, interim, minor)
    assert struct.unpack("<I", hx("02 01 39 00"))[0] == 3735810  # as the manual prints it
    assert info.notes == notes.decode()
    assert (info.hw_version, info.mod_state, info.n_channels) == (1, 3, 1)
    assert info.to_bytes(dest=0x01, src=0x22) == frame


def test_status_update_layout_20_bytes():
    f = apt.get_status_update(position=-5, status_bits=0x80000410, enc_count=7)
    assert len(f) == 20
    assert f[:6] == hx("81 04 0E 00 81 50")
    assert f[6:] == struct.pack("<HllI", 1, -5, 7, 0x80000410)
    st = apt.decode_frame(f)
    assert isinstance(st, apt.GetStatusUpdate)
    assert (st.position, st.enc_count, st.status_bits) == (-5, 7, 0x80000410)


def test_k10cr2_34_byte_status_accepted():
    data = struct.pack("<HllI", 1, 1234, 0, 0x400) + b"\x00" * 14
    f = apt.encode_long(apt.MOT_GET_STATUSUPDATE, data, dest=apt.HOST, src=apt.USB_UNIT)
    assert len(f) == 34
    st = apt.decode_frame(f)
    assert st.position == 1234 and st.status_bits == 0x400


# ---------------------------------------------------------------------------------------------
# Round trips of every encoder / decoder
# ---------------------------------------------------------------------------------------------
SAMPLES = [
    apt.HwDisconnect(), apt.ReqInfo(),
    apt.HwInfo(serial_number=55000123, model="K10CR1", hw_type=16, firmware=(3, 1, 7),
               notes="notes here", hw_version=2, mod_state=5, n_channels=1),
    apt.StartUpdateMsgs(rate=10), apt.StopUpdateMsgs(), apt.HwResponse(code=0x1234),
    apt.HwRichResponse(msg_ident=0x0453, code=9, notes="Hardware Time Out Error"),
    apt.SetChanEnableState(chan=1, enable_state=2), apt.ReqChanEnableState(chan=1),
    apt.GetChanEnableState(chan=1, enable_state=1), apt.Identify(chan=1),
    apt.SetVelParams(chan=1, min_velocity=0, acceleration=15020, max_velocity=73291090),
    apt.ReqVelParams(chan=1),
    apt.GetVelParams(chan=1, min_velocity=0, acceleration=-1, max_velocity=2 ** 31 - 1),
    apt.ReqStatusBits(chan=1), apt.GetStatusBits(chan=1, status_bits=0xFFFFFFFF),
    apt.SetHomeParams(chan=1, home_dir=2, limit_switch=1, home_velocity=36645545,
                      offset_distance=-546133),
    apt.ReqHomeParams(chan=1),
    apt.GetHomeParams(chan=1, home_dir=1, limit_switch=4, home_velocity=1, offset_distance=2),
    apt.MoveHome(chan=1), apt.MoveHomed(chan=1),
    apt.MoveAbsolute(chan=1, position=-(2 ** 31)), apt.MoveAbsolute(chan=1, position=None),
    apt.MoveCompleted(chan=1, position=12288000, enc_count=0, status_bits=0x80000400),
    apt.MoveStop(chan=1, stop_mode=1),
    apt.MoveStopped(chan=1, position=-12288000, enc_count=3, status_bits=0x80002400),
    apt.SuspendEndOfMoveMsgs(), apt.ResumeEndOfMoveMsgs(), apt.ReqStatusUpdate(chan=1),
    apt.GetStatusUpdate(chan=1, position=1, enc_count=-1, status_bits=0x4000),
    apt.ReqDcStatusUpdate(chan=1),
    apt.GetDcStatusUpdate(chan=1, position=-7, velocity=205, status_bits=0x2000),
    apt.AckDcStatusUpdate(),
    apt.SetPosCounter(chan=1, position=-3), apt.ReqPosCounter(chan=1),
    apt.GetPosCounter(chan=1, position=2 ** 31 - 1),
    apt.SetEncCounter(chan=1, enc_count=5), apt.ReqEncCounter(chan=1),
    apt.GetEncCounter(chan=1, enc_count=-(2 ** 31)),
    apt.SetGenMoveParams(chan=1, backlash=136533), apt.ReqGenMoveParams(chan=1),
    apt.GetGenMoveParams(chan=1, backlash=-1),
    apt.SetMoveRelParams(chan=1, distance=-409600), apt.ReqMoveRelParams(chan=1),
    apt.GetMoveRelParams(chan=1, distance=7),
    apt.SetMoveAbsParams(chan=1, position=6144000), apt.ReqMoveAbsParams(chan=1),
    apt.GetMoveAbsParams(chan=1, position=-8),
    apt.SetJogParams(chan=1, jog_mode=2, step_size=682667, min_velocity=0,
                     acceleration=15020, max_velocity=73291090, stop_mode=2),
    apt.ReqJogParams(chan=1),
    apt.GetJogParams(chan=1, jog_mode=1, step_size=-1, min_velocity=0, acceleration=1,
                     max_velocity=2, stop_mode=1),
    apt.SetPowerParams(chan=1, rest_factor=10, move_factor=100), apt.ReqPowerParams(chan=1),
    apt.GetPowerParams(chan=1, rest_factor=5, move_factor=30),
    apt.SetLimSwitchParams(chan=1, cw_hard_limit=1, ccw_hard_limit=4, cw_soft_limit=0xFFFFFFFF,
                           ccw_soft_limit=0, soft_limit_mode=0x81),
    apt.ReqLimSwitchParams(chan=1),
    apt.GetLimSwitchParams(chan=1, cw_hard_limit=2, ccw_hard_limit=2, cw_soft_limit=1,
                           ccw_soft_limit=2, soft_limit_mode=3),
    apt.MoveRelative(chan=1, distance=-(2 ** 31)), apt.MoveRelative(chan=1, distance=None),
    apt.MoveJog(chan=1, direction=2), apt.MoveVelocity(chan=1, direction=1),
    apt.SetEepromParams(chan=1, msg_ident=0x0416),
]


def test_every_table_entry_has_a_round_trip_sample():
    assert {type(m).msg_id for m in SAMPLES} == set(apt.DECODERS)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    frame = msg.to_bytes()
    assert apt.decode_frame(frame) == msg
    # and through the unpacker in the direction it travels
    if type(msg).TO_HOST:
        u = apt.Unpacker()
    else:
        u = apt.Unpacker(dests=(apt.USB_UNIT,), sources=(apt.HOST,))
    u.feed(frame)
    assert list(u) == [msg]
    assert u.skipped_bytes == 0


def test_encoder_functions_match_dataclasses():
    assert apt.set_vel_params(acceleration=5, max_velocity=6) == apt.SetVelParams(1, 0, 5, 6).to_bytes()
    assert apt.set_home_params(home_velocity=7, offset_distance=8) == \
        apt.SetHomeParams(1, 2, 1, 7, 8).to_bytes()
    assert apt.move_stop() == hx("65 04 01 02 50 01")
    assert apt.move_stop(immediate=True) == hx("65 04 01 01 50 01")
    assert apt.set_chan_enable_state(False) == hx("10 02 01 02 50 01")
    assert apt.start_update_msgs() == hx("11 00 00 00 50 01")
    assert apt.stop_update_msgs() == hx("12 00 00 00 50 01")
    assert apt.req_status_update() == hx("80 04 01 00 50 01")
    assert apt.req_status_bits() == hx("29 04 01 00 50 01")
    assert apt.req_info() == hx("05 00 00 00 50 01")
    assert apt.move_homed() == hx("44 04 01 00 01 50")


def test_encoders_refuse_out_of_range_fields():
    with pytest.raises(LimitError):
        apt.move_absolute(2 ** 31)
    with pytest.raises(LimitError):
        apt.encode_long(0x1234, b"x" * 256)
    with pytest.raises(LimitError):
        apt.encode_short(0x0443, 256, 0)
    with pytest.raises(TypeError):
        apt.move_absolute(1.5)


# ---------------------------------------------------------------------------------------------
# Units
# ---------------------------------------------------------------------------------------------
def test_units():
    assert apt.deg_to_counts(90.0) == 12288000
    assert apt.deg_to_counts(1.0) == 136533
    assert apt.deg_to_counts(-3.0) == -409600
    assert apt.counts_to_deg(409600) == pytest.approx(3.0, abs=1e-12)
    assert apt.deg_s_to_apt_velocity(10.0) == 73291090
    assert apt.apt_velocity_to_deg_s(7329109) == pytest.approx(1.0)
    assert apt.deg_s2_to_apt_acceleration(10.0) == 15020
    assert apt.apt_acceleration_to_deg_s2(1502) == pytest.approx(1.0)
    for deg in (0.0, 0.1, 45.0, 359.99, -720.5):
        assert apt.counts_to_deg(apt.deg_to_counts(deg)) == pytest.approx(deg, abs=0.5 / apt.COUNTS_PER_DEG)


# ---------------------------------------------------------------------------------------------
# Unpacker
# ---------------------------------------------------------------------------------------------
def _device_stream():
    return [
        apt.GetStatusUpdate(position=100, status_bits=0x80000010),
        apt.HwInfo(serial_number=55000123, model="K10CR1", firmware=(3, 0, 10)),
        apt.GetStatusUpdate(position=200, status_bits=0x80000010),
        apt.MoveCompleted(position=300, status_bits=0x80000400),
        apt.HwRichResponse(code=3, notes="overcurrent"),
        apt.MoveHomed(),
        apt.GetStatusBits(status_bits=0x80000400),
    ]


def test_unpacker_byte_by_byte_keeps_order_with_interleaved_status():
    msgs = _device_stream()
    data = b"".join(m.to_bytes() for m in msgs)
    u = apt.Unpacker()
    out = []
    for b in data:
        u.feed(bytes([b]))
        out.extend(u)
    assert out == msgs
    assert u.skipped_bytes == 0 and not u.errors


def test_unpacker_resyncs_after_garbage():
    msgs = _device_stream()
    rng = random.Random(1)
    data = bytearray()
    garbage_total = 0
    for m in msgs:
        junk = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 40)))
        # keep the junk from containing a frame start by accident (it must be garbage)
        junk = junk.replace(b"\x81\x50", b"\x00\x00").replace(b"\x01\x50", b"\x00\x00")
        data += junk + m.to_bytes()
        garbage_total += len(junk)
    reported = []
    u = apt.Unpacker(on_error=reported.append)
    u.feed(bytes(data))
    assert list(u) == msgs
    assert u.skipped_bytes == garbage_total
    assert len(reported) == len(msgs)      # one report per garbage run
    assert all(isinstance(e, ProtocolError) for e in reported)


def test_unpacker_rejects_impossible_headers_and_recovers():
    good = apt.MoveHomed().to_bytes()
    bad = [
        hx("44 04 01 00 01 51"),                        # wrong source
        hx("44 04 01 00 02 50"),                        # wrong destination
        hx("81 04 10 00 81 50") + b"\x00" * 16,          # status with impossible length
        hx("34 12 2C 01 81 50"),                        # unknown id, absurd length 300
        hx("64 04 01 00 01 50"),                        # MOVE_COMPLETED without its data
        hx("43 04 01 00 01 50"),                        # MOVE_HOME travelling to the host
    ]
    for frame in bad:
        u = apt.Unpacker()
        u.feed(frame + good)
        assert list(u) == [apt.MoveHomed()], frame.hex()
        assert u.skipped_bytes == len(frame)
        assert u.errors and isinstance(u.errors[0], ProtocolError)


def test_unknown_but_well_formed_messages_pass_through():
    u = apt.Unpacker()
    u.feed(hx("99 09 05 06 01 50") + apt.encode_long(0x0999, b"abc", dest=1, src=0x50))
    out = list(u)
    assert out == [apt.UnknownMessage(raw_id=0x0999, param1=5, param2=6),
                   apt.UnknownMessage(raw_id=0x0999, data=b"abc")]
    assert out[0].msg_id == 0x0999


def test_unpacker_strict_raises_then_continues():
    u = apt.Unpacker(strict=True)
    u.feed(b"\xff" + apt.MoveHomed().to_bytes())
    with pytest.raises(ProtocolError):
        list(u)
    assert list(u) == [apt.MoveHomed()]


def test_unpacker_reads_from_a_stream():
    msgs = _device_stream()
    stream = io.BytesIO(b"\x00\x13" + b"".join(m.to_bytes() for m in msgs))
    assert list(apt.Unpacker().unpack(stream)) == msgs


def test_unpacker_waits_for_a_split_long_frame():
    f = apt.HwInfo(serial_number=1, model="K10CR1").to_bytes()
    u = apt.Unpacker()
    u.feed(f[:40])
    assert list(u) == []
    assert u.buffered == 40
    u.feed(f[40:])
    assert [type(m) for m in u] == [apt.HwInfo]


def test_random_bytes_smoke_only_protocol_errors():
    """~20k seeded random byte strings, raw and mixed with real frames: the unpacker only
    ever yields messages or ProtocolError, in both modes and both directions."""
    rng = random.Random(20240601)
    frames = [m.to_bytes() for m in SAMPLES]
    decoded = 0
    for i in range(20000):
        n = rng.randint(0, 64)
        data = bytes(rng.getrandbits(8) for _ in range(n))
        if i % 3 == 0:  # splice real frames into the noise
            parts = [data]
            for _ in range(rng.randint(1, 3)):
                parts.append(rng.choice(frames))
                parts.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 8))))
            data = b"".join(parts)
        u = apt.Unpacker(strict=(i % 2 == 0),
                         dests=(apt.HOST, apt.USB_UNIT), sources=(apt.HOST, apt.USB_UNIT),
                         direction=None)
        pos = 0
        while pos < len(data):
            k = rng.randint(1, 16)
            u.feed(data[pos:pos + k])
            pos += k
            while True:
                try:
                    msg = u.next_message()
                except ProtocolError:
                    continue
                if msg is None:
                    break
                assert isinstance(msg, apt.Message)
                decoded += 1
    assert decoded > 5000  # the spliced frames were found


def test_codec_does_no_io():
    # (that the core leaves rospy out is checked in a fresh interpreter: tests/test_core.py)
    src = open(apt.__file__).read()
    assert "import serial" not in src and "import os" not in src
