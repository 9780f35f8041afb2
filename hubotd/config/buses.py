"""The bus drivers a configuration names, and the twin that stands in for them.

``hubotd run`` and both experiments build their buses here, so the daemon and the experiments
drive the same drivers with the same settings; :func:`twin_layout` is the same configuration as
the twin emulates it (``hubotd run --sim``, ``hubotd twin --config``), so a robot wired
differently (its arms on Feetech servos) gets a twin wired the same way.
"""

from __future__ import annotations

import time
import types
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Final

from hubotd.config.schema import CANSimpleBusSettings, HubotConfig
from hubotd.drivers.base import MotorBus
from hubotd.drivers.cansimple import ODriveBus
from hubotd.drivers.dynamixel import DynamixelBus
from hubotd.drivers.errors import ConfigError
from hubotd.drivers.feetech import FeetechBus
from hubotd.sim_backend.layout import EMULATED_KINDS, TwinBus

if TYPE_CHECKING:  # pybullet prints to stdout on import: the twin loads only where it runs
    from hubotd.sim_backend.robot import EmulatedRobot


def _dynamixel(config: HubotConfig, name: str, robot: EmulatedRobot | None) -> MotorBus:
    port = robot.serial_port_of(name) if config.buses[name].twin and robot is not None else None
    return DynamixelBus(
        name, config.joint_configs(name), config.dynamixel_settings(name), port=port
    )


def _feetech(config: HubotConfig, name: str, robot: EmulatedRobot | None) -> MotorBus:
    port = robot.serial_port_of(name) if config.buses[name].twin and robot is not None else None
    return FeetechBus(name, config.joint_configs(name), config.feetech_settings(name), port=port)


def _cansimple(config: HubotConfig, name: str, robot: EmulatedRobot | None) -> MotorBus:
    twin = config.buses[name].twin and robot is not None
    kwargs = robot.can_kwargs_of(name) if twin and robot is not None else None
    # On the lockstep twin's link the ODrives send at simulated times: the driver judges
    # freshness on the same clock (drivers/cansimple.py).
    clock = robot.can_clock if twin and robot is not None else None
    return ODriveBus(
        name,
        config.joint_configs(name),
        can_kwargs=kwargs or config.can_kwargs(name),
        clock=clock or time.monotonic,
        **config.odrive_settings(name),
    )


#: The driver of each bus kind (the configuration's ``kind``; its settings are parsed by
#: hubotd.config.loader.BUS_KINDS): what a bus of that kind is built as.
BUILDERS: Final[Mapping[str, Callable[[HubotConfig, str, EmulatedRobot | None], MotorBus]]] = (
    types.MappingProxyType({"dynamixel": _dynamixel, "cansimple": _cansimple, "feetech": _feetech})
)


def build_buses(config: HubotConfig, robot: EmulatedRobot | None) -> list[MotorBus]:
    """The bus drivers of ``config``; buses marked ``twin`` attach to ``robot``'s links."""
    buses: list[MotorBus] = []
    for name, settings in config.buses.items():
        if settings.twin and robot is None:
            raise ConfigError(
                f"{config.source}: bus {name!r} is on the in-process twin; run with --sim, or "
                "point it at a separate twin with endpoints_file"
            )
        build = BUILDERS.get(settings.kind)
        if build is None:
            raise ConfigError(
                f"{config.source}: bus {name!r} is of kind {settings.kind!r}, which no driver "
                f"provides (expected one of {', '.join(BUILDERS)})"
            )
        buses.append(build(config, name, robot))
    return buses


def twin_layout(config: HubotConfig, *, every_bus: bool = False) -> tuple[TwinBus, ...]:
    """What the twin emulates for ``config``: each bus on the in-process twin (``port`` or
    ``interface`` = ``"twin"``), or with ``every_bus`` each bus of the configuration whatever
    its link (a separate twin, ``hubotd twin --config``), with its joints' ids and its rate.
    ConfigError when a bus is of a kind the twin has no emulator for."""
    layout: list[TwinBus] = []
    for name, settings in config.buses.items():
        if not (every_bus or settings.twin):
            continue
        if settings.kind not in EMULATED_KINDS:
            raise ConfigError(
                f"{config.source}: bus {name!r} is of kind {settings.kind!r}, which the twin "
                f"does not emulate (it emulates {', '.join(sorted(EMULATED_KINDS))})"
            )
        devices = {j.name: j.config.device_id for j in config.joints.values() if j.bus == name}
        if isinstance(settings, CANSimpleBusSettings):
            rate = settings.bitrate or 1_000_000
        else:
            rate = settings.config.baudrate
        layout.append(TwinBus(name, settings.kind, devices, rate))
    return tuple(layout)
