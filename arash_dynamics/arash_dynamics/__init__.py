"""arash_dynamics: kinematics and Pinocchio dynamics of the ARASH:ASiST console (no rclpy)."""

from .config import (
    BODY_NAMES,
    JOINT_NAMES,
    ConfigError,
    ConsoleConfig,
    MechanismConfig,
    ParameterSet,
    ParameterSetError,
    config_dir,
    save_parameter_set,
)
from .model import ConsoleModel, ModelInputError, SingularityDistance, WorkspaceError, joint_vector

__all__ = [
    "BODY_NAMES",
    "JOINT_NAMES",
    "ConfigError",
    "ConsoleConfig",
    "ConsoleModel",
    "MechanismConfig",
    "ModelInputError",
    "ParameterSet",
    "ParameterSetError",
    "SingularityDistance",
    "WorkspaceError",
    "config_dir",
    "joint_vector",
    "save_parameter_set",
]
