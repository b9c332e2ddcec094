"""qpwbc: whole-body control of free-floating robots.

Two controllers over the joint torques of a free-floating robot: Sentis and Khatib's nested
dynamically consistent null-space controller (:class:`AnalyticController`) and a hierarchical QP
cascade that also enforces hard limits (:class:`QPController`).
"""
# pinocchio first: its Python module loads libpinocchio_default, the library qpwbc._core is linked
# against, so the core finds that very copy (and its version is checked against the build's).
import pinocchio as _pinocchio

try:
    from . import _core
except ImportError as _err:
    raise ImportError(f"qpwbc's compiled core cannot be loaded ({_err}); it links pinocchio's C++ library "
                      f"and must be rebuilt after pin changes (installed: {_pinocchio.__version__}): "
                      "pip install -e .") from _err

if _core.pinocchio_version != _pinocchio.__version__:
    raise ImportError(f"qpwbc's core was built against pinocchio {_core.pinocchio_version} but pinocchio "
                      f"{_pinocchio.__version__} is installed: reinstall qpwbc (pip install -e .)")
from .analytic import AnalyticController
from .base import FreeFloating, Thruster, Thrusters, WrenchBox
from .cascade import QPController
from .command import Command, ConstraintReport, LevelReport
from .contacts import Contact, Contacts
from .constraints import JointPositionLimits, JointVelocityLimits, TorqueLimits
from .errors import QpwbcError
from .robot import Robot, quiet_garbage_collector, single_threaded_blas
from .spec import Scenario, load_constraints, load_scenario
from .stack import Level, Stack
from .tasks import (BaseOrientationTask, ComTask, ForceTask, FrameTask, JointTask, OrientationTask, PositionTask,
                    PostureTask, Task, TaskTerms)

__all__ = [
    "AnalyticController", "QPController", "Command", "ConstraintReport", "LevelReport", "TorqueLimits", "JointPositionLimits", "JointVelocityLimits",
    "QpwbcError", "Robot", "Scenario", "load_constraints", "load_scenario", "single_threaded_blas", "quiet_garbage_collector", "Level", "Stack", "BaseOrientationTask", "ComTask", "FrameTask", "JointTask",
    "OrientationTask", "PositionTask", "PostureTask", "Task", "TaskTerms", "FreeFloating", "WrenchBox", "Thrusters",
    "Thruster", "Contact", "Contacts", "ForceTask",
]
