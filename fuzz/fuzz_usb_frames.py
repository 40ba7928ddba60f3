"""Coverage-guided fuzzing of the USB bridge frame parser (atheris, libFuzzer engine).

Arbitrary bytes go into :class:`politof_node.devices.usb_protocol.FrameParser`, fed as bulk
transfers of fuzzer-chosen sizes. A finding is any exception other than ``ProtocolError``, a
``ProtocolError`` that consumes no bytes (the driver would spin), a returned frame whose
payload does not decode, or more buffered bytes than were fed.

The first input byte steers the harness: bit 0 set repairs the header and payload CRC-32 of
every frame-looking segment before parsing, so that mutations of sizes, counts and modes
reach the checks behind the checksums instead of dying at them.

Only the parser modules are instrumented: ``politof_node.kernels`` (numba) is imported first,
since numba cannot compile functions whose bytecode atheris has instrumented (it fails to
type ``atheris._trace_branch``).  The seed corpus is ``fuzz/corpus/usb_frames/`` (written by
``fuzz/make_corpus.py``); without a corpus directory on the command line the script fuzzes
a temporary copy of it, so the committed seeds are not rewritten.

A million inputs (``tools/fuzz.sh`` runs both targets so):

    .venv/bin/python fuzz/fuzz_usb_frames.py -runs=1000000 -max_len=4096

Any libFuzzer flag works (``-jobs``, ``-max_total_time``, a corpus directory, a crash file to
replay).
"""
import os
import shutil
import struct
import sys
import tempfile
import zlib

import atheris

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import politof_node.kernels  # noqa: E402,F401  (numba: never instrumented, see above)

with atheris.instrument_imports(include=["politof_node"], exclude=["politof_node.kernels"]):
    from politof_node.devices import usb_protocol as proto
    from politof_node.devices.errors import ProtocolError

SEEDS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus", "usb_frames")

_HDR_BODY = proto.HEADER_SIZE - 4


def _repair(buf: bytearray) -> None:
    """Give every frame-looking segment valid CRCs (header, and payload if complete)."""
    i = buf.find(proto.MAGIC)
    while 0 <= i and i + proto.HEADER_SIZE <= len(buf):
        size = struct.unpack_from("<I", buf, i + 36)[0]
        end = i + proto.HEADER_SIZE + size
        if size <= proto.MAX_PAYLOAD and end <= len(buf):
            struct.pack_into("<I", buf, i + 40, zlib.crc32(bytes(buf[i + 48:end])))
        struct.pack_into("<I", buf, i + _HDR_BODY, zlib.crc32(bytes(buf[i:i + _HDR_BODY])))
        i = buf.find(proto.MAGIC, i + 1)


def TestOneInput(data: bytes) -> None:
    if not data:
        return
    steer = data[0]
    body = bytearray(data[1:])
    if steer & 1:
        _repair(body)
    fdp = atheris.FuzzedDataProvider(bytes(data[-8:]) if len(data) > 8 else b"")
    ps = proto.FrameParser()
    fed = 0
    pos = 0
    while pos < len(body):
        n = fdp.ConsumeIntInRange(1, 512) if fdp.remaining_bytes() else len(body)
        chunk = bytes(body[pos:pos + n])
        pos += n
        ps.feed(chunk)
        fed += len(chunk)
        for _ in range(len(body) + 8):
            before = ps.buffered
            try:
                frame = ps.next_frame()
            except ProtocolError:
                if ps.buffered >= before:
                    raise RuntimeError("ProtocolError without consuming bytes")
                continue
            if frame is None:
                break
            h = frame.header
            v = frame.values()
            if v.shape != (h.height, h.width):
                raise RuntimeError("decoded frame has the wrong shape")
        else:
            raise RuntimeError("parser made no progress")
        if ps.buffered > fed:
            raise RuntimeError("parser holds more bytes than it was fed")


def _seed_copy() -> str:
    """A temporary copy of the committed seed corpus, for the fuzzer to add to."""
    d = tempfile.mkdtemp(prefix="fuzz_usb_frames_")
    for name in sorted(os.listdir(SEEDS)):
        shutil.copy(os.path.join(SEEDS, name), d)
    return d


def main() -> None:
    args = list(sys.argv)
    if not any(os.path.isdir(a) or os.path.isfile(a) for a in args[1:]
               if not a.startswith("-")):
        args.append(_seed_copy())
    atheris.Setup(args, TestOneInput)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
