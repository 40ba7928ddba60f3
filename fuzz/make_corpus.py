"""Write the seed corpora of the two fuzz targets from the project's real encoders.

    .venv/bin/python fuzz/make_corpus.py      # rewrites fuzz/corpus/apt/ and fuzz/corpus/usb_frames/

Deterministic (fixed seeds), so re-running it reproduces the committed files.  Each corpus
holds valid inputs and near-valid ones (truncated, one byte changed, a CRC or length
broken, garbage in front), laid out the way each harness reads its input:

- ``fuzz_apt.py``: atheris' FuzzedDataProvider takes integers from the *end* of the input
  and bytes from the front, so an input is the byte stream, then the chunk sizes in reverse
  order, then the mode byte last (bit 0 strict, bit 1 host-bound stream, bit 2 structured);
- ``fuzz_usb_frames.py``: a steering byte (bit 0: repair CRCs), the frame bytes, and 8
  bytes at the end from which the bulk-transfer sizes are drawn.
"""
import os
import random
import shutil
import struct
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from politof_node.devices import apt                       # noqa: E402
from politof_node.devices import usb_protocol as proto     # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
APT_DIR = os.path.join(HERE, "corpus", "apt")
USB_DIR = os.path.join(HERE, "corpus", "usb_frames")


# ---------------------------------------------------------------------------------------------
# APT
# ---------------------------------------------------------------------------------------------
def apt_frames():
    """(to_host, frame) for the default message of every decoder-table entry, both forms
    where an id has two, plus an unknown id."""
    out = []
    for spec in apt.DECODERS.values():
        msg = spec.cls()
        out.append((bool(spec.cls.TO_HOST), msg.to_bytes()))
    out.append((False, apt.move_absolute(apt.deg_to_counts(90.0))))
    out.append((False, apt.MoveRelative(distance=-apt.deg_to_counts(15.0)).to_bytes()))
    out.append((True, apt.get_info(55000123, firmware=(3, 0, 10), notes="K10CR1")))
    out.append((True, apt.get_status_update(apt.deg_to_counts(45.0), 0x80000510)))
    out.append((True, apt.encode_long(0x0999, b"xyz", dest=apt.HOST, src=apt.USB_UNIT)))
    return out


def apt_input(stream: bytes, to_host: bool, strict: bool, rng: random.Random) -> bytes:
    """``stream`` fed in random chunks of 1-64 bytes, in the harness' raw mode."""
    sizes = []
    left = len(stream)
    while left:
        n = min(rng.randint(1, 64), left)
        sizes.append(n)
        left -= n
    mode = (1 if strict else 0) | (2 if to_host else 0)
    return stream + bytes(n - 1 for n in reversed(sizes)) + bytes([mode])


def write_apt(directory: str) -> int:
    rng = random.Random(1)
    frames = apt_frames()
    inputs = []
    for k, (to_host, frame) in enumerate(frames):
        inputs.append(apt_input(frame, to_host, k % 2 == 1, rng))
    for k in range(12):  # near-valid: several frames one way, one of them damaged
        to_host = k % 2 == 0
        group = [f for h, f in frames if h == to_host]
        stream = bytearray(b"".join(rng.sample(group, 3)))
        damage = k % 4
        if damage == 0:
            stream[rng.randrange(len(stream))] ^= 1 << rng.randrange(8)
        elif damage == 1:
            del stream[rng.randrange(len(stream)):]
        elif damage == 2:
            stream[:0] = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 9)))
        else:
            long_at = stream.find(bytes([apt.HOST | apt.LONG_FLAG if to_host
                                         else apt.USB_UNIT | apt.LONG_FLAG]))
            if long_at >= 4:
                stream[long_at - 2] = 0xFF       # a data length no message has
        if stream:
            inputs.append(apt_input(bytes(stream), to_host, False, rng))
    return _write(directory, "apt", inputs)


# ---------------------------------------------------------------------------------------------
# USB bridge frames
# ---------------------------------------------------------------------------------------------
def usb_stream(rng: np.random.Generator, k: int) -> bytes:
    frames = []
    for s in range(int(rng.integers(1, 4))):
        w, h = int(rng.integers(1, 9)) * 2, int(rng.integers(1, 5))
        hdr = proto.FrameHeader(sequence=k * 10 + s, phase_index=s % 4, phase_count=4,
                                output_mode=int(rng.integers(0, 5)), width=w, height=h,
                                timestamp_us=int(rng.integers(0, 2 ** 40)), payload_size=0,
                                payload_crc32=0, flags=int(rng.integers(0, 64)),
                                temp_code=65, shift_code=int(rng.integers(0, 8)) | 0x80,
                                fmod_mhz=80, tint_ticks=36088)
        payload = proto.pack_raw12(rng.integers(0, 4096, size=w * h))
        frames.append(proto.build_frame(hdr, payload))
    return b"".join(frames)


def write_usb(directory: str) -> int:
    rng = np.random.default_rng(0)
    inputs = []
    for k in range(24):
        inputs.append(bytes([k % 2]) + usb_stream(rng, k) + rng.bytes(8))
    for k in range(12):  # near-valid: damaged, without CRC repair (steering bit 0 clear)
        body = bytearray(usb_stream(rng, 100 + k))
        damage = k % 4
        if damage == 0:
            body[int(rng.integers(0, len(body)))] ^= 0x10
        elif damage == 1:
            del body[int(rng.integers(proto.HEADER_SIZE, len(body))):]
        elif damage == 2:
            struct.pack_into("<I", body, 36, proto.MAX_PAYLOAD + 1)   # payload size
        else:
            body[:0] = rng.bytes(int(rng.integers(1, 40)))
        inputs.append(bytes([2 * (k % 2)]) + bytes(body) + rng.bytes(8))
    return _write(directory, "usb", inputs)


def _write(directory: str, prefix: str, inputs) -> int:
    shutil.rmtree(directory, ignore_errors=True)
    os.makedirs(directory)
    for k, data in enumerate(inputs):
        with open(os.path.join(directory, f"{prefix}_{k:03d}"), "wb") as fh:
            fh.write(data)
    return len(inputs)


def main() -> None:
    print(f"{APT_DIR}: {write_apt(APT_DIR)} inputs")
    print(f"{USB_DIR}: {write_usb(USB_DIR)} inputs")


if __name__ == "__main__":
    main()
