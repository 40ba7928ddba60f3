"""Coverage-guided fuzz target for the APT stream unpacker (atheris / libFuzzer).

Arbitrary bytes are fed to :class:`politof_node.devices.apt.Unpacker` in chunks whose
sizes the fuzzer also chooses, in strict and lenient mode and in both directions; every
decoded message is re-encoded and decoded again.  Any exception other than ProtocolError is
a finding (libFuzzer stops and writes the input to ``crash-*``).

Only the project's modules are instrumented.  The seed corpus is ``fuzz/corpus/apt/``
(written by ``fuzz/make_corpus.py``); without a corpus directory on the command line the
script fuzzes a temporary copy of it, so the committed seeds are not rewritten.

A million inputs (from the repository root; ``tools/fuzz.sh`` runs both targets so)::

    .venv/bin/python fuzz/fuzz_apt.py -runs=1000000
"""
import os
import shutil
import sys
import tempfile

import atheris

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

with atheris.instrument_imports(include=["politof_node"]):
    from politof_node.devices import apt
    from politof_node.devices.errors import ProtocolError

SEEDS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus", "apt")


def _drain(u):
    while True:
        try:
            msg = u.next_message()
        except ProtocolError:
            continue
        if msg is None:
            return
        if not isinstance(msg, apt.Message):
            raise AssertionError(f"unpacker yielded {msg!r}")
        # whatever was accepted must survive a round trip through the codec
        frame = msg.to_bytes()
        again = apt.decode_frame(frame)
        if again != msg:
            raise AssertionError(f"round trip changed {msg!r} into {again!r}")


# Valid frames of every kind, both directions: random bytes alone rarely hit the exact
# addresses and lengths, so half of the inputs are built from these, spliced with
# fuzzer-chosen garbage and byte changes (structure-aware mode).
_SEEDS = [
    apt.req_info(), apt.move_home(), apt.ack_dcstatusupdate(), apt.move_absolute(12288000),
    apt.move_stop(), apt.start_update_msgs(), apt.stop_update_msgs(),
    apt.set_vel_params(15020, 73291090), apt.set_home_params(36645545, 0),
    apt.set_chan_enable_state(True), apt.req_status_update(), apt.req_status_bits(),
    apt.get_info(55000123, firmware=(3, 0, 10), notes="K10CR1"),
    apt.get_status_update(-5, 0x80000410), apt.move_completed(12288000, 0x80000400),
    apt.move_stopped(1, 0x80002400), apt.move_homed(), apt.get_status_bits(0x400),
    apt.hw_rich_response(3, "fault"), apt.HwResponse(code=7).to_bytes(),
    apt.GetVelParams(1, 0, 1, 2).to_bytes(), apt.GetHomeParams(1, 2, 1, 3, 4).to_bytes(),
    apt.GetDcStatusUpdate(1, 2, 3, 4).to_bytes(), apt.GetChanEnableState(1, 1).to_bytes(),
    apt.encode_long(0x0999, b"xyz", dest=apt.HOST, src=apt.USB_UNIT),
    apt.ReqPosCounter().to_bytes(), apt.GetPosCounter(1, -3).to_bytes(),
    apt.ReqJogParams().to_bytes(), apt.GetJogParams(1, 2, 5, 0, 1, 2, 2).to_bytes(),
    apt.SetJogParams(1, 1, 5, 0, 1, 2, 1).to_bytes(), apt.GetLimSwitchParams(1, 1, 4).to_bytes(),
    apt.MoveRelative(1, -7).to_bytes(), apt.MoveJog(1, 2).to_bytes(),
    apt.SetEepromParams(1, 0x0416).to_bytes(),
]


def _structured(fdp) -> bytes:
    out = bytearray()
    for _ in range(fdp.ConsumeIntInRange(1, 6)):
        frame = bytearray(_SEEDS[fdp.ConsumeIntInRange(0, len(_SEEDS) - 1)])
        for _ in range(fdp.ConsumeIntInRange(0, 2)):
            if frame:
                frame[fdp.ConsumeIntInRange(0, len(frame) - 1)] = fdp.ConsumeIntInRange(0, 255)
        cut = fdp.ConsumeIntInRange(0, len(frame))
        out += frame[:cut] if fdp.ConsumeBool() else frame
        out += fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 12))
    return bytes(out)


def TestOneInput(data: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(data)
    mode = fdp.ConsumeIntInRange(0, 7)
    strict = bool(mode & 1)
    if mode & 2:
        u = apt.Unpacker(strict=strict)
    else:
        u = apt.Unpacker(strict=strict, dests=(apt.USB_UNIT,), sources=(apt.HOST,))
    stream = _structured(fdp) if mode & 4 else b""
    pos = 0
    while pos < len(stream) or fdp.remaining_bytes():
        n = fdp.ConsumeIntInRange(1, 64)
        if pos < len(stream):
            chunk, pos = stream[pos:pos + n], pos + n
        else:
            chunk = fdp.ConsumeBytes(n)
        try:
            u.feed(chunk)
        except ProtocolError:
            pass
        _drain(u)
    # decode_frame on the raw input must also fail only with ProtocolError
    try:
        apt.decode_frame(data)
    except ProtocolError:
        pass


def _seed_copy() -> str:
    """A temporary copy of the committed seed corpus, for the fuzzer to add to."""
    d = tempfile.mkdtemp(prefix="fuzz_apt_")
    for name in sorted(os.listdir(SEEDS)):
        shutil.copy(os.path.join(SEEDS, name), d)
    return d


def main():
    args = list(sys.argv)
    if not any(os.path.isdir(a) or os.path.isfile(a) for a in args[1:]
               if not a.startswith("-")):
        args.append(_seed_copy())
    atheris.Setup(args, TestOneInput)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
