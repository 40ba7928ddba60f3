"""``sim://`` for both devices: an emulator started in this process, opened by the real driver
through the real transport (a pty for the stage, a pyusb backend for the sensor).

    sim://stage?world=NAME&time_scale=20                   -> K10CR1 on a K10CR1Emulator
    sim://sensor?world=NAME&scene=0&fog=thick&width=640    -> MLX75027Sensor on an
                                                              EmulatedBackend

Both register with the simulated world ``NAME`` (:func:`.simworld.get_world`), so the
emulated stage's angle decides what the emulated sensor sees.  The openers are listed in
:mod:`politof_node.devices.registry`, like the hardware ones.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import usb.core

from .. import mlx75027 as mlx
from .. import usb_protocol as proto
from ..errors import DeviceNotFound, LimitError
from ..mlx75027 import SensorConfig
from ..mlx_driver import MLX75027Sensor, serial_of
from ..stage import K10CR1, StageConfig, config_from_query
from ...sim.geometry import make_scene
from ..urls import query_value
from .simworld import get_world
from .stage_emulator import K10CR1Emulator
from .usb_emulator import EmulatedBackend, VirtualClock

#: sim://stage query key -> (K10CR1Emulator parameter, type); other keys are StageConfig's
STAGE_EMULATOR_KEYS = {
    "serial": ("serial_number", int), "time_scale": ("time_scale", float),
    "homed": ("homed", bool), "power_on_angle": ("power_on_angle_deg", float),
    "home_switch": ("home_switch_deg", float),
    "homed_message_probability": ("homed_message_probability", float),
    "keepalive_limit": ("keepalive_limit", int), "status_period": ("status_period_s", float),
    "garbage_probability": ("garbage_probability", float),
    "replug_keeps_homing": ("replug_keeps_homing", bool), "moving_bits": ("moving_bits", str),
    "lose_home_params": ("lose_home_params", bool), "seed": ("seed", int),
}
#: sim://sensor query keys of the simulated world and of the emulated bridge, with types
#: (``scene``: a chamber scene's index or an open scene's name, checked by the simulator)
SENSOR_WORLD_KEYS = {"scene": str, "fog": str, "width": int, "height": int, "seed": int,
                     "noise": str, "polarizer_zero_deg": float}
SENSOR_EMULATOR_KEYS = {"serial": str, "chip_id": int, "time_scale": float, "skew_ppm": float,
                        "fifo": int, "jitter_s": float, "emu_seed": int}


def _typed(query, keys) -> dict:
    """The ``keys`` (name -> type) present in ``query``, converted; LimitError if one fails."""
    try:
        return {k: query_value(query, k, t) for k, t in keys.items() if k in query}
    except ValueError as e:
        raise LimitError(str(e)) from None


def open_sim_stage(url: str, location: str, query, config: Optional[StageConfig] = None,
                   **overrides) -> K10CR1:
    """Start a :class:`K10CR1Emulator` on a pty, register its angle with the simulated world
    ``world`` and open it with the K10CR1 driver (``stage.emulator`` is the emulator; it
    closes with the stage).  Emulator parameters: :data:`STAGE_EMULATOR_KEYS`; any other
    key is a :class:`StageConfig` field.  The driver's ``time_scale`` follows the
    emulator's unless given as a keyword."""
    if location not in ("", "stage", "k10cr1"):
        raise DeviceNotFound(f"sim:// knows 'stage', not {location!r}")
    query = dict(query)
    world = query.pop("world", "default")
    typed = _typed(query, {key: kind for key, (_, kind) in STAGE_EMULATOR_KEYS.items()})
    emu_kwargs = {STAGE_EMULATOR_KEYS[key][0]: v for key, v in typed.items()}
    for key in STAGE_EMULATOR_KEYS:
        query.pop(key, None)
    cfg = config_from_query(query, config, overrides)
    if "time_scale" not in overrides:
        cfg = dataclasses.replace(cfg, time_scale=emu_kwargs.get("time_scale", 1.0))
    emu = K10CR1Emulator(world=world, **emu_kwargs).start()
    try:
        return K10CR1(port_resolver=lambda: emu.port, config=cfg, emulator=emu,
                      owns_emulator=True, url=url)
    except BaseException:
        emu.close()
        raise


def open_sim_sensor(url: str, location: str, query, config: Optional[SensorConfig] = None,
                    **options) -> MLX75027Sensor:
    """An :class:`EmulatedBackend` on the simulated world ``world`` and the MLX75027 driver
    over it through pyusb.  World parameters: :data:`SENSOR_WORLD_KEYS`; emulator
    parameters: :data:`SENSOR_EMULATOR_KEYS` and ``virtual_time`` (a boolean: the emulator
    and the driver share a :class:`VirtualClock`, unless ``options`` give a ``clock``)."""
    known = set(SENSOR_WORLD_KEYS) | set(SENSOR_EMULATOR_KEYS) | {"world", "virtual_time"}
    unknown = sorted(set(query) - known)
    if unknown:
        raise LimitError(f"unknown parameter(s) {', '.join(unknown)}; known: "
                         f"{', '.join(sorted(known))}")
    wparams = _typed(query, SENSOR_WORLD_KEYS)
    if "scene" in wparams:                    # an index as a number, a name checked now
        try:
            wparams["scene"] = make_scene(wparams["scene"]).index
        except ValueError as e:
            raise LimitError(str(e)) from None
    eparams = _typed(query, SENSOR_EMULATOR_KEYS)
    virtual = _typed(query, {"virtual_time": bool}).get("virtual_time", False)
    world = get_world(query.get("world", "default"), **wparams)
    if virtual and "clock" not in options:
        vc = VirtualClock()
        options["clock"], options["sleep"] = vc.now, vc.sleep
    backend = EmulatedBackend(
        world, serial=eparams.get("serial", "PTOF0001"),
        chip_id=eparams.get("chip_id", mlx.DEVICE_TYPE_MLX75027),
        time_scale=eparams.get("time_scale", 1.0), skew_ppm=eparams.get("skew_ppm", 0.0),
        fifo_capacity=eparams.get("fifo", 16), delivery_jitter_s=eparams.get("jitter_s", 0.0),
        seed=eparams.get("emu_seed", 0), clock=options.get("clock"),
        sleep=options.get("sleep"))
    serial = backend.serial

    def finder():
        return [d for d in usb.core.find(find_all=True, idVendor=proto.VENDOR_ID,
                                         idProduct=proto.PRODUCT_ID, backend=backend)
                if serial_of(d) == serial]

    s = MLX75027Sensor(finder, config, serial=serial, emulator=backend,
                       time_scale=backend.board.time_scale, description=url, url=url,
                       **options)
    return s.open()


#: the emulated transports, by device kind and URL scheme
STAGE_URL_SCHEMES = {"sim": open_sim_stage}
SENSOR_URL_SCHEMES = {"sim": open_sim_sensor}
