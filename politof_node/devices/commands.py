"""``politof devices``, ``politof stage ...`` and ``politof capture``: the device layer from
the command line, against real or emulated hardware (the URL decides; sim:// is the default).
The driver stack (pyserial, pyusb, the emulators: :mod:`.registry`) is imported by the
commands that open a device, not when ``politof`` starts.

    politof devices
    politof stage status|home|move 45 [--stage URL]
    politof capture --angles 90,0 --out cap.npz [--stage URL] [--sensor URL] [--fmod 80e6]

Every ``sim://`` URL starts its emulator inside this process, so an emulated stage homed by
one command is not homed for the next; hardware keeps its state.
"""
from __future__ import annotations

import sys
from typing import List

import numpy as np

from ..camera_info import load_camera_info
from ..capture import Capture, save_capture
from ..config import load_calibration
from .mlx75027 import SensorConfig
from .sequencer import CaptureSequencer, SequencerConfig, to_capture_file

DEFAULT_STAGE_URL = "sim://stage?world=cli&time_scale=20"
DEFAULT_SENSOR_URL = "sim://sensor?world=cli&scene=0&fog=thick"
#: largest |angle| [deg] ``politof stage move`` takes (one turn either way; finite)
MAX_STAGE_MOVE_DEG = 360.0


def _floats(text: str) -> List[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def _check_angles(angles) -> List[float]:
    """``angles`` [deg] as floats, each finite and within +-:data:`MAX_STAGE_MOVE_DEG`, checked
    before any device is opened (LimitError names the bad one)."""
    from .stage import check_move_angle
    return [check_move_angle(x, MAX_STAGE_MOVE_DEG) for x in angles]


def cmd_devices(a) -> int:
    """List attached stages (FTDI serial ports) and sensor bridges (USB), and the emulators."""
    import usb.core
    from serial.tools import list_ports
    from . import usb_protocol as proto
    from .mlx_driver import serial_of
    from .stage import USB_PRODUCT_ID, USB_VENDOR_ID
    print("rotation stages (serial ports with an FTDI/Thorlabs USB id):")
    n = 0
    for p in list_ports.comports():
        maker = (p.manufacturer or "").lower()
        if p.vid == USB_VENDOR_ID or maker.startswith(("thorlabs", "ftdi")):
            apt = "  (Thorlabs APT)" if p.pid == USB_PRODUCT_ID else ""
            print(f"  serial://{p.serial_number or p.device}   {p.device}  {p.description}{apt}")
            n += 1
    if not n:
        print("  none attached")
    print("ToF sensor bridges (USB):")
    try:
        devs = list(usb.core.find(find_all=True, idVendor=proto.VENDOR_ID,
                                  idProduct=proto.PRODUCT_ID))
    except (usb.core.NoBackendError, usb.core.USBError) as e:   # no libusb on this machine
        devs = []
        print(f"  (USB not available: {e})")
    for d in devs:
        serial = serial_of(d) or "?"         # unreadable (permissions): the id still helps
        print(f"  usb://{proto.VENDOR_ID:04x}:{proto.PRODUCT_ID:04x}/{serial}   bus {d.bus} "
              f"address {d.address}")
    if not devs:
        print("  none attached")
    print("emulated (always available):")
    print(f"  {DEFAULT_STAGE_URL}")
    print(f"  {DEFAULT_SENSOR_URL}")
    return 0


def cmd_stage(a) -> int:
    from .registry import open_stage
    if a.action == "move" and a.angle is None:
        raise ValueError("stage move: give the angle in degrees")
    angle = _check_angles([a.angle])[0] if a.action == "move" else None
    with open_stage(a.stage) as st:
        info = st.info
        print(f"{info.model} serial {info.serial}, firmware {info.firmware}")
        if a.action == "home":
            st.home()
        elif a.action == "move":
            if not st.status().homed:
                st.home()
            measured = st.move_to(angle)
            print(f"moved to {measured:.3f} deg")
        s = st.status()
        print(f"position {s.position_deg:.3f} deg, homed {s.homed}, moving {s.moving}, "
              f"enabled {s.enabled}, motion error {s.motion_error}, bits 0x{s.bits:08x}")
    return 0


def cmd_capture(a) -> int:
    from .registry import open_sensor, open_stage
    cal = load_calibration(a.config)
    freqs = a.fmod
    _check_angles(a.angles)
    seq_cfg = SequencerConfig(mode="list", angles_deg=a.angles, settle_s=a.settle,
                              polarizer_zero_deg=cal.polarizer_zero_deg)
    caps = []
    def sensor_config(f):
        return SensorConfig(fmod_hz=f, tint_us=a.tint_us, binning=a.binning)

    with open_stage(a.stage) as stage, open_sensor(a.sensor, sensor_config(freqs[0])) as sensor:
        if not stage.status().homed:
            print("homing the stage ...", file=sys.stderr)
            stage.home()
        seq = CaptureSequencer(stage, sensor, seq_cfg)
        try:
            for f in freqs:
                sensor.configure(sensor_config(f))
                got = seq.capture_set(a.angles)
                for c in got:
                    print(f"  {f / 1e6:.0f} MHz, polarizer {c.commanded_angle_deg:7.2f} deg "
                          f"(measured {c.measured_angle_deg:7.3f}), sequence {c.raw.sequence}, "
                          f"{c.raw.temperature_c} C", file=sys.stderr)
                caps.append(got)
        finally:
            seq.park()
        H, W = caps[0][0].taps.shape[-2:]
        intr = load_camera_info(a.camera_info, W, H)
        gt = sensor.ground_truth_depth()
        constants = sensor.sensor_constants()
    per_f = [to_capture_file(c, intr.K, cal.light_offset_m, intr.dist, gt) for c in caps]
    if len(per_f) == 1:
        cap = per_f[0]
    else:
        c0 = per_f[0]
        cap = Capture(taps=np.stack([c.taps for c in per_f]),
                      ambient=np.stack([c.ambient for c in per_f]),
                      angles_deg=c0.angles_deg, fmod_hz=np.asarray(freqs, float), K=c0.K,
                      light_offset_m=c0.light_offset_m, dist=c0.dist, depth_gt=gt,
                      meta={"per_frequency": [c.meta for c in per_f]})
    cap.meta.update(stage_url=a.stage, sensor_url=a.sensor)
    if constants is not None:
        cap.meta["sensor_constants"] = constants
    p = save_capture(a.out, cap)
    print(f"wrote {p}: {cap.taps.shape} taps at {a.angles} deg, "
          f"{'with' if gt is not None else 'without'} depth_gt")
    return 0


def add_commands(sub) -> None:
    """Register the device subcommands on the ``politof`` parser."""
    p = sub.add_parser("devices", help="list attached stages and sensor bridges")
    p.set_defaults(fn=cmd_devices)

    p = sub.add_parser("stage", help="home, move or query the polarizer rotation stage")
    p.add_argument("action", choices=["status", "home", "move"])
    p.add_argument("angle", nargs="?",
                   help=f"stage angle [deg] for move, within +-{MAX_STAGE_MOVE_DEG:g}")
    p.add_argument("--stage", default=DEFAULT_STAGE_URL, help="stage URL (sim://, serial://)")
    p.set_defaults(fn=cmd_stage)

    p = sub.add_parser("capture", help="capture taps + ambient at polarizer angles into a file")
    p.add_argument("--angles", type=_floats, default=[90.0, 0.0],
                   help="polarizer angles relative to the source polarizer [deg], within "
                        f"+-{MAX_STAGE_MOVE_DEG:g}")
    p.add_argument("--out", required=True)
    p.add_argument("--stage", default=DEFAULT_STAGE_URL)
    p.add_argument("--sensor", default=DEFAULT_SENSOR_URL)
    p.add_argument("--fmod", type=_floats, default=[80e6],
                   help="modulation frequency [Hz]; a comma list captures each in turn")
    p.add_argument("--tint-us", type=float, default=300.0, help="integration time per phase [us]")
    p.add_argument("--binning", type=int, default=1, choices=[1, 2, 4, 8],
                   help="sensor binning (2: 320x240 frames)")
    p.add_argument("--settle", type=float, default=0.05, help="wait after each move [s]")
    p.add_argument("--camera-info", default=None, help="camera_info YAML (default config/)")
    p.add_argument("--config", default=None, help="calibration YAML (default config/)")
    p.set_defaults(fn=cmd_capture)
