"""Configuration: the wiring of the whole program, one TOML file read into frozen, typed objects.

It sits above every part it configures (behaviours, perception, planning, knowledge, drivers,
Zenoh) and below only the command lines and the experiments, so nothing low ever needs it.
:mod:`~hubotd.config.schema` is what a configuration holds (the settings dataclasses, their
defaults, the constants), :mod:`~hubotd.config.validation` the generic machinery that checks
TOML values and words every problem, :mod:`~hubotd.config.loader` the reading of one file into
the schema with that machinery, :mod:`~hubotd.config.buses` builds the drivers it names (and the
twin's layout of them), :mod:`~hubotd.config.motors` gives the motor tools its serial motor bus,
its family and its joints (``hubotd motors setup``, ``calibrate``), and
:mod:`~hubotd.config.describe` puts the resolved robot in words (``hubotd check-config``).
"""

from hubotd.config.loader import ConfigFileError, apply_endpoints, load_config, read_endpoints
from hubotd.config.schema import (
    CAN_INTERFACES,
    CONFIG_DIR,
    DEFAULT_ACCELERATION_MAX,
    DYNAMIXEL_BAUDRATES,
    TWIN,
    BaseSettings,
    BusSettings,
    CANSimpleBusSettings,
    ControlSettings,
    DynamixelBusSettings,
    FeetechBusSettings,
    HubotConfig,
    JointSettings,
    LearningSettings,
    ODriveSettings,
    StopPolicy,
    ZenohSettings,
    default_database_path,
    sim_config_path,
)

__all__ = [
    "CAN_INTERFACES",
    "CONFIG_DIR",
    "DEFAULT_ACCELERATION_MAX",
    "DYNAMIXEL_BAUDRATES",
    "TWIN",
    "BaseSettings",
    "BusSettings",
    "CANSimpleBusSettings",
    "ConfigFileError",
    "ControlSettings",
    "DynamixelBusSettings",
    "FeetechBusSettings",
    "HubotConfig",
    "JointSettings",
    "LearningSettings",
    "ODriveSettings",
    "StopPolicy",
    "ZenohSettings",
    "apply_endpoints",
    "default_database_path",
    "load_config",
    "read_endpoints",
    "sim_config_path",
]
