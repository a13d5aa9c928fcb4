"""The ``ur5`` backend: two UR5 arms through ur_rtde (optional extra) and an OpenCV camera,
with one safety layer every command passes through, recording/replay, the target-shape and
dataset-collection procedures, and a simulated cell behind the same arm/camera interfaces."""

from rodexp.interfaces import InfeasibleCommandError

from .backend import ArmConfig, CameraSourceConfig, SimCellConfig, UR5Backend, UR5Config
from .safety import (
    NonFiniteCommandError,
    PoseOutOfBoundsError,
    RodLostError,
    SafetyError,
    SafetyLayer,
    StaleFrameError,
    TerminatedError,
)

__all__ = [
    "ArmConfig",
    "CameraSourceConfig",
    "InfeasibleCommandError",
    "NonFiniteCommandError",
    "PoseOutOfBoundsError",
    "RodLostError",
    "SafetyError",
    "SafetyLayer",
    "SimCellConfig",
    "StaleFrameError",
    "TerminatedError",
    "UR5Backend",
    "UR5Config",
]
