"""The bus drivers a configuration names: the wiring from :class:`HubotConfig` to drivers.

``hubotd run`` and both experiments build their buses here, so the daemon and the experiments
drive the same drivers with the same settings.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from hubotd.config.schema import HubotConfig
from hubotd.drivers.base import MotorBus
from hubotd.drivers.cansimple import ODriveBus
from hubotd.drivers.dynamixel import DynamixelBus
from hubotd.drivers.errors import ConfigError

if TYPE_CHECKING:  # pybullet prints to stdout on import: the twin loads only where it runs
    from hubotd.sim_backend.robot import EmulatedRobot


def build_buses(config: HubotConfig, robot: EmulatedRobot | None) -> list[MotorBus]:
    """The bus drivers of ``config``; buses marked ``twin`` attach to ``robot``'s links."""
    buses: list[MotorBus] = []
    for name, settings in config.buses.items():
        joints = config.joint_configs(name)
        if settings.twin and robot is None:
            raise ConfigError(
                f"{config.source}: bus {name!r} is on the in-process twin; run with --sim, or "
                "point it at a separate twin with endpoints_file"
            )
        if settings.kind == "dynamixel":
            dxl = config.dynamixel_settings(name)
            port = robot.serial_port if settings.twin and robot is not None else None
            buses.append(DynamixelBus(name, joints, dxl, port=port))
        else:
            kwargs = robot.can_kwargs if settings.twin and robot is not None else None
            # On the lockstep twin's link the ODrives send at simulated times: the driver
            # judges freshness on the same clock (drivers/cansimple.py).
            clock = robot.can_clock if settings.twin and robot is not None else None
            buses.append(
                ODriveBus(
                    name,
                    joints,
                    can_kwargs=kwargs or config.can_kwargs(name),
                    clock=clock or time.monotonic,
                    **config.odrive_settings(name),
                )
            )
    return buses
