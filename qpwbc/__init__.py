"""qpwbc: whole-body control of free-floating robots.

Two controllers over the joint torques of a free-floating robot: Sentis and Khatib's nested
dynamically consistent null-space controller (:class:`AnalyticController`) and a hierarchical QP
cascade that also enforces hard limits (:class:`QPController`).
"""
from .analytic import AnalyticController
from .cascade import QPController
from .command import Command, ConstraintReport, LevelReport
from .constraints import JointPositionLimits, JointVelocityLimits, TorqueLimits
from .errors import QpwbcError
from .robot import Robot, single_threaded_blas
from .spec import Scenario, load_constraints, load_scenario
from .stack import Level, Stack
from .tasks import (BaseOrientationTask, ComTask, FrameTask, JointTask, OrientationTask, PositionTask,
                    PostureTask, Task, TaskTerms)

__all__ = [
    "AnalyticController", "QPController", "Command", "ConstraintReport", "LevelReport", "TorqueLimits", "JointPositionLimits", "JointVelocityLimits",
    "QpwbcError", "Robot", "Scenario", "load_constraints", "load_scenario", "single_threaded_blas", "Level", "Stack", "BaseOrientationTask", "ComTask", "FrameTask", "JointTask",
    "OrientationTask", "PositionTask", "PostureTask", "Task", "TaskTerms",
]
