"""The politof USB bridge protocol: pure encoders and decoders, no I/O (docs/USB_BRIDGE.md).

No public USB protocol exists for an MLX75027 bridge, so this project defines its own:

- **Identity**: VID:PID ``1209:0001``, the pid.codes test PID (https://pid.codes/1209/0001/),
  which pid.codes reserves for private testing; a bridge that ships must get its own PID.
  One configuration, one vendor-class interface (0), string descriptors for manufacturer,
  product and serial number (the driver finds a camera by its serial).
- **Control endpoint 0**, vendor requests to the device (``bmRequestType`` 0x40 OUT /
  0xC0 IN, ``wIndex`` 0): register read and write with 16-bit addresses (sequential bursts of
  up to 256 bytes, as the sensor's sequential I2C access [DS p.22-23]), a write list of
  (address, value) triples, stream on/off, illumination on/off, FIFO flush, sensor reset,
  status and info readout. A refused request STALLs (``USBError`` errno EPIPE); the status
  then names the error and the register.
- **Bulk IN endpoint 0x81**: one *phase frame* after another, each a 48-byte header
  (:class:`FrameHeader`) followed by the RAW12 pixel payload (3 bytes per 2 values,
  [DS p.25]). Frames do not respect transfer boundaries: a transfer can end inside a frame
  or hold several; :class:`FrameParser` reassembles them from any split.

All multi-byte protocol fields are little-endian (USB convention); sensor register values
stay big-endian as on the sensor (they are just bytes at consecutive addresses).
"""
from __future__ import annotations

import dataclasses
import enum
import struct
import zlib
from dataclasses import dataclass
from typing import Iterator, List, Optional, Sequence, Tuple

import numpy as np

from .. import kernels
from .errors import ProtocolError

# --------------------------------------------------------------------------------------------
# Identity and endpoints
# --------------------------------------------------------------------------------------------
VENDOR_ID = 0x1209      #: pid.codes
PRODUCT_ID = 0x0001     #: pid.codes test PID: private testing only
INTERFACE = 0
EP_FRAMES = 0x81        #: bulk IN
PROTOCOL_VERSION = 1
BULK_MAX_PACKET = 1024  #: SuperSpeed bulk packet size

REQTYPE_OUT = 0x40      #: vendor, host to device, recipient device
REQTYPE_IN = 0xC0       #: vendor, device to host, recipient device


class Request(enum.IntEnum):
    """Vendor request codes (``bRequest``)."""

    REG_READ = 0x01        #: IN, wValue = first address, wLength = 1..256 registers
    REG_WRITE = 0x02       #: OUT, wValue = first address, data = 1..256 register values
    REG_WRITE_LIST = 0x03  #: OUT, data = 1..256 triples (addr_hi, addr_lo, value)
    STREAM = 0x10          #: OUT, wValue 1 = on (flushes the FIFO, writes 0x1001 = 1), 0 = off
    ILLUMINATION = 0x11    #: OUT, wValue 1 = illumination driver enabled, 0 = held off
    FLUSH = 0x12           #: OUT, drop every frame buffered in the bridge
    SENSOR_RESET = 0x13    #: OUT, pulse RESETB: registers to reset values, sensor standby
    GET_STATUS = 0x20      #: IN, 32 bytes (:class:`Status`); clears the last error
    GET_INFO = 0x21        #: IN, 16 bytes (:class:`Info`)


MAX_BURST = 256            #: registers per REG_READ / REG_WRITE
MAX_WRITE_LIST = 256       #: triples per REG_WRITE_LIST


class BridgeError(enum.IntEnum):
    """Error codes of a refused request (``Status.last_error``)."""

    OK = 0
    REQUEST = 1            #: unknown request or bad wValue
    LENGTH = 2             #: wLength / data length out of range
    STREAMING = 3          #: register may only change in software standby
    SENSOR_STANDBY = 4     #: sensor standby: only the clock block and 0x1000 may be written
    CLOCK_BLOCK = 5        #: clock block written outside sensor standby
    CLOCK_NOT_SET = 6      #: 0x1000 = 0 before the clock block was written
    INIT_INCOMPLETE = 7    #: stream on before the whole initialisation map was written
    T7 = 8                 #: stream on less than 12 ms after standby off
    PROHIBITED = 9         #: a value the datasheet prohibits
    READ_ONLY = 10         #: factory-programmed identifier
    HMAX = 11              #: HMAX does not match output mode and MIPI configuration
    TIMING = 12            #: PLLSETUP / PRETIME / RANDNM0 inconsistent with HMAX
    MODULATION = 13        #: DIVSELPRE / DIVSEL / FMOD / 0x104B are not a valid set
    NOT_STREAMING = 14     #: request needs a running stream
    TRIGGER = 15           #: operating mode has no trigger source on this bridge


ERROR_TEXT = {
    BridgeError.OK: "no error",
    BridgeError.REQUEST: "unknown request or bad wValue",
    BridgeError.LENGTH: "bad transfer length",
    BridgeError.STREAMING: "register can only change in software standby (stream off) "
                           "[DS p.30-34, 39-40]",
    BridgeError.SENSOR_STANDBY: "sensor standby: write the clock block, then 0x1000 = 0 "
                                "[DS p.26-27]",
    BridgeError.CLOCK_BLOCK: "input clock settings belong to sensor standby [DS p.27]",
    BridgeError.CLOCK_NOT_SET: "standby off before the input clock settings [DS p.27]",
    BridgeError.INIT_INCOMPLETE: "stream on before the initialisation map [DS p.27-29]",
    BridgeError.T7: "stream on less than 12 ms (T7) after standby off [DS p.26]",
    BridgeError.PROHIBITED: "value prohibited by the datasheet",
    BridgeError.READ_ONLY: "read-only identifier register [DS p.55]",
    BridgeError.HMAX: "HMAX does not match output mode and MIPI configuration [DS p.33]",
    BridgeError.TIMING: "PLLSETUP/PRETIME/RANDNM0 inconsistent with HMAX [DS p.34, 39-40]",
    BridgeError.MODULATION: "DIVSELPRE/DIVSEL/FMOD/0x104B not a valid set [DS p.36]",
    BridgeError.NOT_STREAMING: "the stream is off",
    BridgeError.TRIGGER: "hardware trigger mode: TRIGGERB is not wired on this bridge",
}


def error_text(code: int) -> str:
    try:
        c = BridgeError(code)
    except ValueError:
        return f"unknown bridge error {code}"
    return f"{c.name}: {ERROR_TEXT[c]}"


class Fault(enum.IntEnum):
    """Persistent sensor faults (``Status.fault``); frames stop while one is present."""

    NONE = 0
    MODULATION = 1         #: the frame's modulation registers are invalid: PLL does not lock


class State(enum.IntFlag):
    """``Status.state`` bits."""

    SENSOR_STANDBY = 0x01  #: 0x1000 = 1
    STREAMING = 0x02
    ILLUMINATION = 0x04
    PARAM_HOLD = 0x08
    CLOCK_OK = 0x10        #: the clock block was written since reset
    INIT_OK = 0x20         #: the whole initialisation map was written since reset
    TEST_PATTERN = 0x40
    FAULT = 0x80


_STATUS = struct.Struct("<BBBBHHIIIHHQ")
STATUS_SIZE = _STATUS.size      # 32


@dataclass(frozen=True)
class Status:
    """GET_STATUS reply. ``device_time_us``: the bridge's clock [us] (the clock of the frame
    timestamps) when the reply was built; ``frames_sent``/``frames_dropped``: phase frames
    queued / dropped because the FIFO was full, since stream on."""

    version: int
    state: int
    last_error: int
    fault: int
    error_address: int
    error_request: int
    error_count: int
    frames_sent: int
    frames_dropped: int
    fifo_frames: int
    fifo_capacity: int
    device_time_us: int

    def pack(self) -> bytes:
        return _STATUS.pack(self.version, self.state, self.last_error, self.fault,
                            self.error_address, self.error_request, self.error_count,
                            self.frames_sent, self.frames_dropped, self.fifo_frames,
                            self.fifo_capacity, self.device_time_us)

    @classmethod
    def parse(cls, data: bytes) -> "Status":
        if len(data) != STATUS_SIZE:
            raise ProtocolError(f"status: {len(data)} bytes, expected {STATUS_SIZE}")
        return cls(*_STATUS.unpack(bytes(data)))

    @property
    def streaming(self) -> bool:
        return bool(self.state & State.STREAMING)

    def describe_error(self) -> str:
        return (f"{error_text(self.last_error)} (request 0x{self.error_request:02X}, "
                f"register 0x{self.error_address:04X})")


_INFO = struct.Struct("<HHHHI4s")
INFO_SIZE = _INFO.size          # 16


@dataclass(frozen=True)
class Info:
    """GET_INFO reply: protocol and firmware versions, FIFO capacity [phase frames], the
    longest register burst and the largest frame payload [bytes]."""

    protocol_version: int
    firmware_version: int
    fifo_capacity: int
    max_burst: int
    max_payload: int

    def pack(self) -> bytes:
        return _INFO.pack(self.protocol_version, self.firmware_version, self.fifo_capacity,
                          self.max_burst, self.max_payload, b"\0" * 4)

    @classmethod
    def parse(cls, data: bytes) -> "Info":
        if len(data) != INFO_SIZE:
            raise ProtocolError(f"info: {len(data)} bytes, expected {INFO_SIZE}")
        return cls(*_INFO.unpack(bytes(data))[:5])


def pack_write_list(writes: Sequence[Tuple[int, int]]) -> bytes:
    """REG_WRITE_LIST payload: (addr_hi, addr_lo, value) per write."""
    out = bytearray()
    for a, v in writes:
        if not (0 <= a <= 0xFFFF and 0 <= v <= 0xFF):
            raise ValueError(f"register write 0x{a:X} = {v}: address or value out of range")
        out += bytes((a >> 8, a & 0xFF, v))
    return bytes(out)


def parse_write_list(data: bytes) -> List[Tuple[int, int]]:
    if len(data) % 3:
        raise ProtocolError(f"write list: {len(data)} bytes is not a multiple of 3")
    b = bytes(data)
    return [((b[i] << 8) | b[i + 1], b[i + 2]) for i in range(0, len(b), 3)]


def chunks(seq: Sequence, n: int) -> Iterator[Sequence]:
    for i in range(0, len(seq), n):
        yield seq[i:i + n]


def contiguous_runs(addresses: Sequence[int], max_len: int = MAX_BURST
                    ) -> List[Tuple[int, int]]:
    """(start, length) runs of consecutive addresses, for burst register reads."""
    runs: List[Tuple[int, int]] = []
    for a in sorted(set(addresses)):
        if runs and a == runs[-1][0] + runs[-1][1] and runs[-1][1] < max_len:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1)
        else:
            runs.append((a, 1))
    return runs


# --------------------------------------------------------------------------------------------
# Frames on the bulk endpoint
# --------------------------------------------------------------------------------------------
MAGIC = b"PTOF"
HEADER_SIZE = 48
BIT_DEPTH = 12
MAX_WIDTH = 1280            #: raw A&B mode, 2 values per pixel [DS p.32]
MAX_HEIGHT = 480
MAX_PAYLOAD = MAX_WIDTH * MAX_HEIGHT * 3 // 2
_HDR = struct.Struct("<4sBBHIBBBBHHBBBBQIII")
_HDR_CRC = struct.Struct("<I")
assert _HDR.size + _HDR_CRC.size == HEADER_SIZE


class Flag(enum.IntFlag):
    """``FrameHeader.flags``."""

    ILLUMINATION = 0x0001   #: the illumination driver was enabled during the phase
    AMBIENT = 0x0002        #: no modulated light in the phase (driver off or static LED)
    LAST_PHASE = 0x0004     #: last phase of its frame
    OVERFLOW = 0x0008       #: frames were dropped (FIFO full) since the previous frame sent
    TEST_PATTERN = 0x0010   #: payload is the PN9 test pattern [DS p.53]
    TEMP_VALID = 0x0020     #: temp_code holds a measured temperature


@dataclass(frozen=True)
class FrameHeader:
    """Header of one phase frame on endpoint 0x81 (48 bytes, little-endian).

    ``sequence``: frame counter since stream on (all phases of one frame share it);
    ``phase_index`` / ``phase_count``: position in the frame; ``output_mode``: OUTPUT_MODE
    [DS p.32]; ``width`` x ``height``: 12-bit values per line and lines of the payload;
    ``temp_code``: TEMP_VALUE of the phase (deg C + 40, metadata E078 [DS p.56]);
    ``shift_code``: Px_PHASE_SHIFT code of the phase (bits 2:0) and MODREF (bit 7);
    ``fmod_mhz``: modulation frequency of the phase [MHz]; ``user_id``: USER_ID [DS p.35];
    ``timestamp_us``: the bridge's clock [us] at the MIPI frame start of the phase (start of
    its read-out, right after the integration); ``tint_ticks``: Px_INTEGRATION of the phase
    [120 MHz ticks]; ``payload_size`` [bytes] and ``payload_crc32`` (zlib CRC-32) of the
    RAW12 payload. A CRC-32 of the first 44 bytes closes the header.
    """

    sequence: int
    phase_index: int
    phase_count: int
    output_mode: int
    width: int
    height: int
    timestamp_us: int
    payload_size: int
    payload_crc32: int
    flags: int = 0
    temp_code: int = 0
    shift_code: int = 0
    fmod_mhz: int = 0
    user_id: int = 0
    tint_ticks: int = 0
    bit_depth: int = BIT_DEPTH
    version: int = PROTOCOL_VERSION

    def pack(self) -> bytes:
        body = _HDR.pack(MAGIC, self.version, HEADER_SIZE, self.flags, self.sequence,
                         self.phase_index, self.phase_count, self.bit_depth, self.output_mode,
                         self.width, self.height, self.temp_code, self.shift_code,
                         self.fmod_mhz, self.user_id, self.timestamp_us, self.tint_ticks,
                         self.payload_size, self.payload_crc32)
        return body + _HDR_CRC.pack(zlib.crc32(body))

    @property
    def illuminated(self) -> bool:
        return bool(self.flags & Flag.ILLUMINATION) and not self.flags & Flag.AMBIENT

    @property
    def ambient(self) -> bool:
        return bool(self.flags & Flag.AMBIENT)

    @property
    def modref(self) -> int:
        return (self.shift_code >> 7) & 1

    @property
    def phase_shift_deg(self) -> int:
        """Programmed Px_PHASE_SHIFT of the phase [deg]."""
        return 45 * (self.shift_code & 0x07)


def expected_payload_size(width: int, height: int) -> int:
    """RAW12 bytes of ``width`` x ``height`` values: 3 bytes per 2 values [DS p.25]."""
    return width * height * 3 // 2


def parse_header(data: bytes) -> FrameHeader:
    """Decode and check a 48-byte header; :class:`ProtocolError` names what is wrong."""
    if len(data) < HEADER_SIZE:
        raise ProtocolError(f"header: {len(data)} bytes, need {HEADER_SIZE}")
    data = bytes(data[:HEADER_SIZE])
    (magic, version, hlen, flags, seq, pidx, pcount, depth, mode, width, height, temp, shift,
     fmod, uid, ts, tint, size, crc) = _HDR.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"header: bad magic {magic!r}")
    (hcrc,) = _HDR_CRC.unpack_from(data, _HDR.size)
    if zlib.crc32(data[:_HDR.size]) != hcrc:
        raise ProtocolError("header: checksum mismatch")
    if version != PROTOCOL_VERSION or hlen != HEADER_SIZE:
        raise ProtocolError(f"header: protocol version {version} / header size {hlen}, "
                            f"expected {PROTOCOL_VERSION} / {HEADER_SIZE}")
    if depth != BIT_DEPTH:
        raise ProtocolError(f"header: bit depth {depth}, only RAW12 is defined")
    if not (1 <= pcount <= 8 and pidx < pcount):
        raise ProtocolError(f"header: phase {pidx} of {pcount}")
    if mode > 4:
        raise ProtocolError(f"header: output mode {mode}")
    if not (2 <= width <= MAX_WIDTH and 1 <= height <= MAX_HEIGHT) or (width * height) % 2:
        raise ProtocolError(f"header: frame size {width}x{height}")
    if size != expected_payload_size(width, height):
        raise ProtocolError(f"header: payload size {size} for {width}x{height} RAW12, "
                            f"expected {expected_payload_size(width, height)}")
    return FrameHeader(sequence=seq, phase_index=pidx, phase_count=pcount, output_mode=mode,
                       width=width, height=height, timestamp_us=ts, payload_size=size,
                       payload_crc32=crc, flags=flags, temp_code=temp, shift_code=shift,
                       fmod_mhz=fmod, user_id=uid, tint_ticks=tint, bit_depth=depth,
                       version=version)


@dataclass(frozen=True)
class Frame:
    """A checked phase frame: header and RAW12 payload."""

    header: FrameHeader
    payload: bytes

    def values(self) -> np.ndarray:
        """(height, width) pixel values: uint16 codes, int16 for the signed A-B mode."""
        h = self.header
        return decode_values(self.payload, h.width, h.height, h.output_mode)


def build_frame(header: FrameHeader, payload: bytes) -> bytes:
    """Header (with size and CRC filled in from ``payload``) + payload."""
    hdr = dataclasses.replace(header, payload_size=len(payload),
                              payload_crc32=zlib.crc32(payload))
    return hdr.pack() + payload


# --------------------------------------------------------------------------------------------
# RAW12 [DS p.25] and the 12-bit codes of the output modes [DS p.32, 50]
# --------------------------------------------------------------------------------------------
def pack_raw12(values) -> bytes:
    """RAW12 bytes of an even number of 12-bit codes (any shape, row-major): per pair
    ``P1[11:4], P2[11:4], P2[3:0] << 4 | P1[3:0]`` [DS p.25, checked on the PN9 example
    of DS p.53: codes 0xFFD, 0xE11 pack to FF E1 1D]."""
    v = np.asarray(values)
    if v.size % 2:
        raise ValueError(f"RAW12 packs pairs of values; got {v.size}")
    if v.size and (v.min() < 0 or v.max() > 0xFFF):
        raise ValueError("RAW12 values must lie in 0..4095")
    v = v.astype(np.uint16, copy=False).reshape(-1, 2)
    out = np.empty((v.shape[0], 3), dtype=np.uint8)
    out[:, 0] = v[:, 0] >> 4
    out[:, 1] = v[:, 1] >> 4
    out[:, 2] = (v[:, 0] & 0x0F) | ((v[:, 1] & 0x0F) << 4)
    return out.tobytes()


def unpack_raw12(data, count: Optional[int] = None) -> np.ndarray:
    """(N,) uint16 codes from RAW12 bytes (inverse of :func:`pack_raw12`)."""
    b = np.frombuffer(data, dtype=np.uint8)
    if b.size % 3:
        raise ProtocolError(f"RAW12: {b.size} bytes is not a multiple of 3")
    if count is not None and count * 3 != b.size * 2:
        raise ProtocolError(f"RAW12: {b.size} bytes hold {b.size // 3 * 2} values, "
                            f"expected {count}")
    if kernels.ENABLED:
        out = np.empty(b.size // 3 * 2, dtype=np.uint16)
        kernels.decode_raw12(b, out)
        return out
    t = b.reshape(-1, 3).astype(np.uint16)
    out = np.empty((t.shape[0], 2), dtype=np.uint16)
    out[:, 0] = (t[:, 0] << 4) | (t[:, 2] & 0x0F)
    out[:, 1] = (t[:, 1] << 4) | (t[:, 2] >> 4)
    return out.reshape(-1)


def encode_values(values: np.ndarray, output_mode: int) -> np.ndarray:
    """12-bit codes (uint16) of pixel values [DN] in ``output_mode``: rounded and clipped to
    0..2047 in raw A/B/A&B (11-bit data, bit 11 = 0 with statistics off, Table 28 [DS p.50]),
    0..4095 in A+B, -2048..2047 as two's complement in A-B [DS p.32]."""
    v = np.rint(np.asarray(values, dtype=np.float32))
    if output_mode == 0:
        v = np.clip(v, -2048, 2047).astype(np.int16)
        return (v.astype(np.int32) & 0x0FFF).astype(np.uint16)
    hi = 4095 if output_mode == 1 else 2047
    return np.clip(v, 0, hi).astype(np.uint16)


def encode_raw12(values, output_mode: int) -> bytes:
    """RAW12 bytes of pixel values [DN] in ``output_mode``: ``pack_raw12(encode_values(values,
    output_mode))``, in one pass when the kernels are on (``kernels.encode_raw12``)."""
    v = np.ascontiguousarray(values, dtype=np.float32).reshape(-1)
    if not kernels.ENABLED:
        return pack_raw12(encode_values(v, output_mode))
    if v.size % 2:
        raise ValueError(f"RAW12 packs pairs of values; got {v.size}")
    lo, hi = (-2048, 2047) if output_mode == 0 else (0, 4095 if output_mode == 1 else 2047)
    out = np.empty(v.size // 2 * 3, dtype=np.uint8)
    kernels.encode_raw12(v, np.float32(lo), np.float32(hi), out)
    return out.tobytes()


def decode_values(payload, width: int, height: int, output_mode: int) -> np.ndarray:
    """(height, width) values from a RAW12 payload: uint16, or int16 for A-B (signed)."""
    codes = unpack_raw12(payload, width * height).reshape(height, width)
    if output_mode == 0:
        return ((codes.astype(np.int16) << 4) >> 4).astype(np.int16)
    return codes


def pn9_bytes(n: int) -> bytes:
    """The PN9 test pattern [DS p.53]: a 9-stage shift register preset to ones, input
    x4 XOR x9, output x9, bits gathered least significant first into bytes; these bytes are
    sent as RAW12 data. The first six, FF E1 1D 9A ED 85, are the datasheet's example
    (pixels 0xFFD, 0xE11, 0x9A5, 0xED8). The sequence repeats every 511 bits."""
    period_bits = 511
    reg = [1] * 9
    bits = np.empty(period_bits * 8, dtype=np.uint8)   # 8 periods: a whole number of bytes
    for i in range(bits.size):
        bits[i] = reg[8]
        reg = [reg[3] ^ reg[8]] + reg[:8]
    one = np.packbits(bits, bitorder="little").tobytes()  # 511 bytes, one byte-aligned period
    reps = -(-n // len(one))
    return (one * reps)[:n]


# --------------------------------------------------------------------------------------------
# Reassembly of frames from bulk transfers
# --------------------------------------------------------------------------------------------
class FrameParser:
    """Reassembles :class:`Frame` objects from bulk transfers split or joined anywhere.

    ``feed(data)`` appends bytes; ``next_frame()`` returns the next complete, checked frame,
    None if more bytes are needed, or raises :class:`ProtocolError` for bad bytes *after*
    dropping them, so that the next call carries on (garbage before a magic, a header that
    fails its checks, a payload that fails its CRC). After a payload CRC failure only the
    header is dropped: if the frame was truncated, the next frame's header lies inside what
    looked like its payload and is found again. ``last_bad_header`` holds the header of the
    last frame whose payload failed (None otherwise), so a caller knows which frame set it
    lost. No other exception escapes for any input (fuzz/fuzz_usb_frames.py).
    """

    def __init__(self):
        self._buf = bytearray()
        self.last_bad_header: Optional[FrameHeader] = None
        self.frames_ok = 0
        self.errors = 0
        self.bytes_dropped = 0

    @property
    def buffered(self) -> int:
        """Bytes waiting for the rest of their frame."""
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()
        self.last_bad_header = None

    def feed(self, data) -> None:
        self._buf += data

    def _drop(self, n: int, msg: str):
        del self._buf[:n]
        self.errors += 1
        self.bytes_dropped += n
        raise ProtocolError(msg)

    def next_frame(self) -> Optional[Frame]:
        buf = self._buf
        if len(buf) < len(MAGIC):
            return None
        if buf[:4] != MAGIC:
            i = buf.find(MAGIC, 1)
            if i < 0:
                # keep a tail that may be the start of a magic split across transfers
                self._drop(len(buf) - (len(MAGIC) - 1),
                           f"frame stream: bad magic, skipped {len(buf) - 3} bytes")
            self._drop(i, f"frame stream: bad magic, skipped {i} bytes")
        if len(buf) < HEADER_SIZE:
            return None
        try:
            hdr = parse_header(buf[:HEADER_SIZE])
        except ProtocolError as e:
            self._drop(1, str(e))
        total = HEADER_SIZE + hdr.payload_size
        if len(buf) < total:
            return None
        payload = bytes(buf[HEADER_SIZE:total])
        if zlib.crc32(payload) != hdr.payload_crc32:
            self.last_bad_header = hdr
            self._drop(HEADER_SIZE, f"frame {hdr.sequence}.{hdr.phase_index}: payload "
                                    f"checksum mismatch")
        del buf[:total]
        self.last_bad_header = None
        self.frames_ok += 1
        return Frame(hdr, payload)

    def frames(self) -> Iterator[Frame]:
        """Complete frames in the buffer; a bad one raises ProtocolError (call again to go
        on past it)."""
        while True:
            f = self.next_frame()
            if f is None:
                return
            yield f

    def drain(self) -> Tuple[List[Frame], List[ProtocolError]]:
        """Every complete frame now in the buffer, and the errors met on the way."""
        frames: List[Frame] = []
        errors: List[ProtocolError] = []
        while True:
            try:
                f = self.next_frame()
            except ProtocolError as e:
                errors.append(e)
                continue
            if f is None:
                return frames, errors
            frames.append(f)
