"""YAML scenario and constraint files -> robot, stack, constraints and initial state.

Files are checked against :mod:`qpwbc.schema` (unknown keys, types, ranges, NaN), then against
the robot (frame and joint names, vector lengths). Every error is a :class:`QpwbcError` whose
message reads ``file: field.path: what was expected``.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import pydantic
import yaml

from . import schema
from .constraints import JointPositionLimits, JointVelocityLimits, TorqueLimits
from .errors import QpwbcError
from .robot import Robot
from .stack import Level, Stack
from .tasks import BaseOrientationTask, ComTask, FrameTask, JointTask, OrientationTask, PositionTask, PostureTask

PROJECT_DIR = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIO = PROJECT_DIR / "tasks" / "free_space_reach.yaml"
FIELD_NAMES = sorted({name for model in vars(schema).values() if isinstance(model, type)
                      and issubclass(model, pydantic.BaseModel) for name in model.model_fields})


@dataclass
class Scenario:
    """A loaded task file: everything a closed loop needs."""

    path: Path
    name: str
    description: str
    robot: Robot
    stack: Stack
    constraints: list
    q0: np.ndarray
    v0: np.ndarray
    dt: float
    duration: float
    substeps: int

    @property
    def steps(self) -> int:
        """Control steps in ``duration``."""
        return int(round(self.duration / self.dt))


def read_yaml(path) -> dict:
    """The mapping at the top of a YAML file; located errors for a missing file or bad YAML."""
    path = Path(path)
    if not path.is_file():
        raise QpwbcError("file not found", source=str(path))
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else ""
        raise QpwbcError(f"invalid YAML: {getattr(err, 'problem', err)}", where, str(path)) from None
    if not isinstance(data, dict):
        raise QpwbcError("expected a mapping at the top level", source=str(path))
    return data


def _field_path(loc) -> str:
    parts: list[str] = []
    for i, item in enumerate(loc):
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif item in schema.TAGS and i and isinstance(loc[i - 1], int):
            continue  # the discriminator pydantic inserts after a list index
        elif "[" in str(item) or "-" in str(item):
            continue  # pydantic's names for union members (constrained-float, list[...], function-...)
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts)


def _reason(error: dict) -> str:
    if error["type"] == "extra_forbidden":
        key = str(error["loc"][-1])
        close = difflib.get_close_matches(key, FIELD_NAMES, n=1)
        return "unknown key" + (f" (did you mean '{close[0]}'?)" if close else "")
    if error["type"] == "missing":
        return "required field is missing"
    value = error.get("input")
    shown = "" if isinstance(value, (dict, list)) and len(str(value)) > 40 else f", got {value!r}"
    return error["msg"][0].lower() + error["msg"][1:] + shown


def validate_file(model, data: dict, source: str):
    """``model.model_validate(data)`` with every error as one ``file: field: reason`` line."""
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as err:
        first = {}  # one line per field: a union reports once per alternative
        for e in err.errors():
            first.setdefault(_field_path(e["loc"]), _reason(e))
        raise QpwbcError("\n".join(str(QpwbcError(reason, field, source)) for field, reason in first.items())) from None


def resolve(name: str, folder: str, relative_to: Path | None) -> Path:
    """A file given by path, or by name in ``folder`` next to the spec, in the cwd or in the project."""
    candidates = [Path(name)]
    if not name.endswith((".yaml", ".yml")):
        bases = [relative_to.parent.parent / folder] if relative_to else []
        candidates += [base / f"{name}.yaml" for base in (*bases, Path.cwd() / folder, PROJECT_DIR / folder)]
    elif relative_to and not Path(name).is_absolute():
        candidates.append(relative_to.parent / name)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return candidates[-1]


def load_constraints(path, robot: Robot, dt: float = 0.002, relative_to: Path | None = None) -> list:
    """The constraint objects of a constraint file (name in ``constraints/`` or path)."""
    path = resolve(str(path), "constraints", relative_to)
    spec = validate_file(schema.ConstraintFileSpec, read_yaml(path), str(path))
    built = []
    for i, c in enumerate(spec.constraints):
        try:
            if c.type == "torque_limits":
                built.append(TorqueLimits(robot, c.overrides, c.scale, c.disabled))
            elif c.type == "joint_velocity_limits":
                built.append(JointVelocityLimits(robot, dt, c.overrides, c.scale, c.disabled))
            else:
                built.append(JointPositionLimits(robot, dt, c.margin, c.qdd_max, c.overrides, c.disabled))
        except QpwbcError as err:
            raise err.located(str(path), f"constraints[{i}]") from None
    return built


def initial_state(robot: Robot, spec: schema.InitialSpec) -> tuple[np.ndarray, np.ndarray]:
    """``q0, v0`` from the ``initial`` section (joints not named start at 0 / at rest)."""
    q, v = robot.neutral(), np.zeros(robot.nv)
    q[:3] = spec.base_position
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(np.array(spec.base_rpy))).coeffs()
    v[:6] = spec.base_velocity
    for name, value in spec.joints.items():
        i = robot.joint_index(name, f"initial.joints.{name}")
        if robot.joint_q_index[i] < 0:
            raise QpwbcError("expected a one-coordinate joint", f"initial.joints.{name}")
        q[robot.joint_q_index[i]] = value
    for name, value in spec.joint_velocities.items():
        v[6 + robot.joint_index(name, f"initial.joint_velocities.{name}")] = value
    return q, v


def _rotation(target: schema.PoseTarget, initial: np.ndarray) -> np.ndarray:
    if target.rpy is not None:
        return pin.rpy.rpyToMatrix(np.array(target.rpy))
    if target.rpy_offset is not None:
        return pin.rpy.rpyToMatrix(np.array(target.rpy_offset)) @ initial
    return initial


def _position(target: schema.PoseTarget, initial: np.ndarray) -> np.ndarray:
    if target.position is not None:
        return np.array(target.position)
    return initial + (np.array(target.offset) if target.offset is not None else 0.0)


def build_task(spec, robot: Robot, state0):
    """One task object from its spec, with targets resolved against the initial state ``state0``."""
    gains = dict(kp=spec.kp, kd=spec.kd, mask=spec.mask, weight=spec.weight)
    if spec.type in ("frame", "position", "orientation"):
        robot.frame_id(spec.frame, "frame")
        if spec.reference is not None:
            robot.frame_id(spec.reference, "reference")
        cls = {"frame": FrameTask, "position": PositionTask, "orientation": OrientationTask}[spec.type]
        task = cls(spec.frame, None, reference=spec.reference, name=spec.name, **gains)
        pose = task.current_pose(state0)
        p, R = _position(spec.target, pose.translation), _rotation(spec.target, pose.rotation)
        task.target = {"frame": pin.SE3(R, p), "position": p, "orientation": R}[spec.type]
        return task
    if spec.type == "base_orientation":
        R0 = state0.frame_placement(robot.frame_id("root_joint")).rotation
        return BaseOrientationTask(_rotation(spec.target, R0), name=spec.name or "base_orientation", **gains)
    if spec.type == "com":
        return ComTask(_position(spec.target, state0.com), name=spec.name or "com", **gains)
    q_r = state0.q[np.maximum(robot.joint_q_index, 0)]
    indices = {name: robot.joint_index(name, f"joints.{name}") for name in spec.joints}
    if spec.type == "joints" and not indices:
        raise QpwbcError("a joints task needs at least one joint", "joints")
    if spec.type == "posture":
        target = q_r.copy()
        for name, i in indices.items():
            target[i] = spec.joints[name] + (q_r[i] if spec.offset else 0.0)
        return PostureTask(target, name=spec.name or "posture", **gains)
    target = [spec.joints[name] + (q_r[i] if spec.offset else 0.0) for name, i in indices.items()]
    return JointTask(list(indices), np.array(target), name=spec.name or "joints", **gains)


def load_scenario(path=DEFAULT_SCENARIO) -> Scenario:
    """Read, validate and build a task file: robot, stack, constraints, ``q0``, ``v0``, ``dt``, duration."""
    path = Path(path)
    spec = validate_file(schema.ScenarioSpec, read_yaml(path), str(path))
    source = str(path)
    try:
        robot = Robot.load(spec.robot, gravity=spec.gravity)
    except QpwbcError as err:
        raise err.located(source) from None
    try:
        q0, v0 = initial_state(robot, spec.initial)
        state0 = robot.state(q0, v0)
    except QpwbcError as err:
        raise err.located(source) from None
    levels, names = [], set()
    for i, level in enumerate(spec.levels):
        tasks = []
        for j, task_spec in enumerate(level.tasks):
            where = f"levels[{i}].tasks[{j}]"
            try:
                task = build_task(task_spec, robot, state0)
            except QpwbcError as err:  # task classes prefix fields with the task's name: drop it
                label = task_spec.name or getattr(task_spec, "frame", None) or task_spec.type
                field = err.field[len(label) + 1:] if err.field.startswith(label + ".") else err.field
                raise QpwbcError(err.reason, f"{where}.{field}", source) from None
            if task.name in names:
                raise QpwbcError(f"duplicate task name '{task.name}' (set 'name')", f"{where}.name", source)
            names.add(task.name)
            tasks.append(task)
        levels.append(Level(tasks, level.name))
    files = [spec.constraints] if isinstance(spec.constraints, str) else (spec.constraints or [])
    constraints = []
    for k, name in enumerate(files):
        target = resolve(name, "constraints", path)
        if not target.is_file():
            raise QpwbcError(f"constraint file '{name}' not found", f"constraints[{k}]" if not isinstance(
                spec.constraints, str) else "constraints", source)
        constraints += load_constraints(target, robot, spec.dt)
    return Scenario(path, path.stem, spec.description, robot, Stack(levels), constraints, q0, v0,
                    spec.dt, spec.duration, spec.substeps)
