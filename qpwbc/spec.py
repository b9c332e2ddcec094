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
from .base import FREE_FLOATING, Thruster, Thrusters, WrenchBox
from .contacts import Contact, checked_contacts
from .constraints import JointPositionLimits, JointVelocityLimits, TorqueLimits
from .errors import QpwbcError
from .robot import Robot, suggest
from .sim import control_steps, unstable_gain
from .stack import Level, Stack
from .tasks import (BaseOrientationTask, ComTask, ForceTask, FrameTask, JointTask, OrientationTask, PositionTask,
                    PostureTask, offset_position, offset_rotation)

def data_dir(folder: str) -> Path:
    """Where the built-in ``tasks`` or ``constraints`` files are: the source tree's own folder when
    qpwbc runs from a checkout (an editable install: edits show at once), else the copy a wheel
    installs inside the package, ``qpwbc/data/<folder>``."""
    package = Path(__file__).resolve().parent
    checkout = package.parent
    if (checkout / "pyproject.toml").is_file() and (checkout / folder).is_dir():
        return checkout / folder
    return package / "data" / folder


def builtin_names(folder: str) -> list[str]:
    """The names (file stems) of the built-in files in ``tasks`` or ``constraints``."""
    return sorted(p.stem for p in data_dir(folder).glob("*.yaml"))


DEFAULT_SCENARIO = data_dir("tasks") / "free_space_reach.yaml"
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
    base: object = FREE_FLOATING   # a qpwbc.base.BaseActuation
    contacts: object = None        # a qpwbc.contacts.Contacts (None: no contact)

    @property
    def steps(self) -> int:
        """Control steps in ``duration``."""
        return int(round(self.duration / self.dt))

    def controller(self, name: str, solver: str = "hierarchical", constraints=None):
        """The scenario's ``"qp"`` controller (on ``solver``) or ``"analytic"`` one, with its base and
        contacts and ``constraints`` (default: the scenario's)."""
        from .analytic import AnalyticController
        from .cascade import QPController

        constraints = self.constraints if constraints is None else constraints
        if name == "analytic":
            return AnalyticController(self.robot, self.stack, constraints, base=self.base, contacts=self.contacts)
        return QPController(self.robot, self.stack, constraints, solver=solver, base=self.base, contacts=self.contacts)

    def plant(self, integrator: str = "rk4"):
        """The scenario's pinocchio plant, its contacts held where ``q0`` places them."""
        from .sim import PinocchioPlant

        return PinocchioPlant(self.robot, integrator, self.contacts, self.q0)

    def outside_constraints(self) -> list[str]:
        """Where the initial state breaks the scenario's constraints, one entry per constraint:
        ``"joint_position_limits at arm_right_4_joint (0 > -0.05)"``. Each constraint's quantity is
        read at zero torque and acceleration (the position one step ahead at the initial velocity)."""
        robot = self.robot
        state = robot.state(self.q0, self.v0)
        found = []
        for constraint in self.constraints:
            value, lo, hi = constraint.quantity(state, np.zeros(robot.n), np.zeros(robot.nv))
            tol = 1e-9 * (1 + np.abs(value))
            outside = np.flatnonzero((value < lo - tol) | (value > hi + tol))
            if outside.size:
                found.append(f"{constraint.name} at " + ", ".join(
                    f"{robot.joint_names[constraint.rows[i]]} ({value[i]:.4g} {'<' if value[i] < lo[i] else '>'} "
                    f"{lo[i] if value[i] < lo[i] else hi[i]:.4g})" for i in outside))
        return found


def read_text(path: Path) -> str:
    """The UTF-8 text of a file; located errors for a missing, unreadable, binary or non-UTF-8 file."""
    if path.is_dir():
        raise QpwbcError("is a directory, expected a YAML file", source=str(path))
    if not path.is_file():
        raise QpwbcError("file not found", source=str(path))
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise QpwbcError(f"cannot read the file: {err.strerror}", source=str(path)) from None
    if b"\0" in raw:
        raise QpwbcError("binary file (it holds NUL bytes), expected YAML text", source=str(path))
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise QpwbcError(f"not UTF-8 text (byte 0x{raw[err.start]:02x} at offset {err.start}), expected YAML",
                         source=str(path)) from None


def read_yaml(path) -> dict:
    """The mapping at the top of a YAML file; located errors for a missing file or bad YAML."""
    path = Path(path)
    text = read_text(path)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else ""
        problem = " ".join(str(getattr(err, "problem", None) or err).split())   # one line
        raise QpwbcError(f"invalid YAML: {problem}", where, str(path)) from None
    if not isinstance(data, dict):
        raise QpwbcError("expected a mapping at the top level", source=str(path))
    return data


def _field_path(loc) -> str:
    parts: list[str] = []
    for i, item in enumerate(loc):
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif item in schema.TAGS and i and (isinstance(loc[i - 1], int) or loc[i - 1] == "base"):
            continue  # the discriminator pydantic inserts after a list index (or the base section)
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
            if e["type"] == "located":   # a model's own check that names the field (schema.ScenarioSpec)
                first.setdefault(e["ctx"]["field"], e["ctx"]["reason"])
            else:
                first.setdefault(_field_path(e["loc"]), _reason(e))
        raise QpwbcError("\n".join(str(QpwbcError(reason, field, source)) for field, reason in first.items())) from None


def resolve(name: str, folder: str, relative_to: Path | None = None) -> Path:
    """A file given by path, or by name in ``folder`` next to the spec, in the cwd or among the built-in ones."""
    candidates = [Path(name)]
    if not name.endswith((".yaml", ".yml")):
        bases = [relative_to.parent.parent / folder] if relative_to else []
        candidates += [base / f"{name}.yaml" for base in (*bases, Path.cwd() / folder, data_dir(folder))]
    elif relative_to and not Path(name).is_absolute():
        candidates.append(relative_to.parent / name)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return candidates[-1]


def is_constraint_file(data: dict) -> bool:
    """Whether a file's top-level mapping is a constraint file (``constraints:`` a list, no robot or levels)."""
    return isinstance(data.get("constraints"), list) and not {"robot", "levels"} & set(data)


def read_constraint_file(path, relative_to: Path | None = None) -> tuple[Path, schema.ConstraintFileSpec]:
    """The resolved path and validated schema of a constraint file (name in ``constraints/`` or path)."""
    path = resolve(str(path), "constraints", relative_to)
    return path, validate_file(schema.ConstraintFileSpec, read_yaml(path), str(path))


def load_constraints(path, robot: Robot, dt: float = 0.002, relative_to: Path | None = None) -> list:
    """The constraint objects of a constraint file (name in ``constraints/`` or path)."""
    path, spec = read_constraint_file(path, relative_to)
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


#: how far outside its URDF range a joint may start [rad or m]: beyond, the value is a mistake
FAR_OUTSIDE = np.pi


def initial_state(robot: Robot, spec: schema.InitialSpec) -> tuple[np.ndarray, np.ndarray]:
    """``q0, v0`` from the ``initial`` section (joints not named start at 0 / at rest).

    A joint more than ``FAR_OUTSIDE`` (half a turn) outside its URDF limits is an error; one
    outside by less may be a deliberate test of the limits (:func:`outside_constraints` reports it).
    """
    q, v = robot.neutral(), np.zeros(robot.nv)
    q[:3] = spec.base_position
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(np.array(spec.base_rpy))).coeffs()
    v[:6] = spec.base_velocity
    for name, value in spec.joints.items():
        i = robot.joint_index(name, f"initial.joints.{name}")
        if robot.joint_q_index[i] < 0:
            raise QpwbcError("expected a one-coordinate joint", f"initial.joints.{name}")
        lo, hi = robot.q_min[i], robot.q_max[i]
        if not lo - FAR_OUTSIDE <= value <= hi + FAR_OUTSIDE:
            raise QpwbcError(f"{value:g} is more than pi outside the joint's URDF limits [{lo:.4g}, {hi:.4g}]",
                             f"initial.joints.{name}")
        q[robot.joint_q_index[i]] = value
    for name, value in spec.joint_velocities.items():
        v[6 + robot.joint_index(name, f"initial.joint_velocities.{name}")] = value
    return q, v


def _rpy(angles) -> np.ndarray | None:
    """The rotation of roll-pitch-yaw ``angles`` [rad], or ``None``."""
    return None if angles is None else pin.rpy.rpyToMatrix(np.array(angles))


def _targets(target) -> dict:
    """A file's target as :meth:`FrameTask.from_state` arguments (those its type has)."""
    found = {"position": getattr(target, "position", None), "offset": getattr(target, "offset", None),
             "rotation": _rpy(getattr(target, "rpy", None)), "rotation_offset": _rpy(getattr(target, "rpy_offset", None))}
    return {key: value for key, value in found.items() if value is not None}


FRAME_TASKS = {"frame": FrameTask, "position": PositionTask, "orientation": OrientationTask}


def build_task(spec, robot: Robot, state0, contacts):
    """One task object from its spec, with targets resolved against the initial state ``state0``
    (a force task checked against ``contacts``)."""
    if spec.type == "force":
        task = ForceTask(spec.frame, spec.force, mask=spec.mask, weight=spec.weight, name=spec.name)
        contacts.check_force_task(task, "frame")
        return task
    gains = dict(kp=spec.kp, kd=spec.kd, mask=spec.mask, weight=spec.weight)
    if spec.type in FRAME_TASKS:
        robot.frame_id(spec.frame, "frame")
        if spec.reference is not None:
            robot.frame_id(spec.reference, "reference")
        task = FRAME_TASKS[spec.type].from_state(state0, spec.frame, reference=spec.reference, name=spec.name,
                                                 **_targets(spec.target), **gains)
        tumble = getattr(spec.target, "tumble", None)
        if tumble is not None:
            if spec.type != "position":
                raise QpwbcError("only a position task's target can tumble", "target.tumble")
            tumbling(task, tumble)
        return task
    if spec.type == "base_orientation":
        R0 = state0.frame_pose("root_joint").rotation
        rotation = offset_rotation(R0, _rpy(spec.target.rpy), _rpy(spec.target.rpy_offset))
        return BaseOrientationTask(rotation, name=spec.name or "base_orientation", **gains)
    if spec.type == "com":
        position = offset_position(state0.com, spec.target.position, spec.target.offset)
        return ComTask(position, name=spec.name or "com", **gains)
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


def build_base(spec, robot: Robot):
    """The :mod:`qpwbc.base` object of a ``base:`` section (fields located under ``base``)."""
    try:
        if spec.kind == "wrench_box":
            unbounded = lambda values, fill: [fill if v is None else v for v in values]  # noqa: E731
            return WrenchBox(unbounded(spec.lower, -np.inf), unbounded(spec.upper, np.inf))
        if spec.kind == "thrusters":
            base = Thrusters([Thruster(t.position, t.direction, t.max_thrust, t.min_thrust, t.torque_coefficient,
                                       t.name or "") for t in spec.thrusters], spec.geometry)
            base.check_inside(robot)
            return base
    except QpwbcError as err:
        raise err.located(prefix="base") from None
    return FREE_FLOATING


def contact_of(spec) -> Contact:
    """The :class:`~qpwbc.contacts.Contact` of a ``contacts:`` entry."""
    vector = lambda value: None if value is None else tuple(value)   # noqa: E731
    return Contact(spec.frame, spec.kind, spec.name or "", spec.unilateral, spec.mu, spec.facets, spec.min_normal,
                   vector(spec.normal), vector(spec.cop), spec.yaw)


def tumbling(task, spec) -> None:
    """Turn ``task``'s constant target ``p0`` into ``p(t) = c + R(w t) (p0 - c)``, ``c = p0 + centre_offset``,
    ``w = rate * axis``, with the feed-forwards ``w x (p - c)`` and ``w x (w x (p - c))``."""
    axis = np.array(spec.axis, dtype=float)
    if np.linalg.norm(axis) < 1e-9:
        raise QpwbcError("a rotation axis of zero length, expected a non-zero vector", "target.tumble.axis")
    omega = spec.rate * axis / np.linalg.norm(axis)
    p0 = np.array(task.target, dtype=float)
    centre = p0 + np.array(spec.centre_offset, dtype=float)
    arm = lambda t: pin.exp3(omega * t) @ (p0 - centre)   # noqa: E731
    task.target = lambda t: centre + arm(t)
    task.target_velocity = lambda t: np.cross(omega, arm(t))
    task.target_acceleration = lambda t: np.cross(omega, np.cross(omega, arm(t)))


def scenario_path(path) -> Path:
    """A task file's path: as given, or a built-in scenario's name (``tight_torque_reach``)."""
    given = Path(path)
    if given.suffix or given.exists() or len(given.parts) != 1:
        return given
    found = data_dir("tasks") / f"{given}.yaml"
    if not found.is_file():
        raise QpwbcError(f"no such file, nor a built-in scenario ({', '.join(builtin_names('tasks'))})"
                         f"{suggest(str(given), builtin_names('tasks'))}", source=str(given))
    return found


def load_scenario(path=DEFAULT_SCENARIO) -> Scenario:
    """Read, validate and build a task file (a path, or a built-in scenario's name): robot, stack
    (with its tasks' ``active`` flags and the ``schedule:`` of task changes), constraints, ``q0``,
    ``v0``, ``dt``, duration. Tasks whose gains are unstable at ``dt``
    (:func:`qpwbc.sim.unstable_gain`) are errors."""
    path = scenario_path(path)
    source = str(path)
    spec = validate_file(schema.ScenarioSpec, read_yaml(path), source)
    steps = control_steps(spec.duration, spec.dt, "duration", source)
    try:
        robot = Robot.load(spec.robot, gravity=spec.gravity)
    except QpwbcError as err:
        raise err.located(source) from None
    try:
        q0, v0 = initial_state(robot, spec.initial)
        state0 = robot.state(q0, v0)
    except QpwbcError as err:
        raise err.located(source) from None
    try:
        base = build_base(spec.base, robot)
        contacts = checked_contacts([contact_of(c) for c in spec.contacts], robot, base)
    except QpwbcError as err:
        raise err.located(source) from None
    levels, names = [], set()
    for i, level in enumerate(spec.levels):
        tasks = []
        for j, task_spec in enumerate(level.tasks):
            where = f"levels[{i}].tasks[{j}]"
            try:
                task = build_task(task_spec, robot, state0, contacts)
            except QpwbcError as err:  # task classes prefix fields with the task's name: drop it
                label = task_spec.label
                field = err.field[len(label) + 1:] if err.field.startswith(label + ".") else err.field
                raise QpwbcError(err.reason, f"{where}.{field}", source) from None
            if task.name in names:
                raise QpwbcError(f"duplicate task name '{task.name}' (set 'name')", f"{where}.name", source)
            unstable = unstable_gain(task, spec.dt, steps)
            if unstable:
                raise QpwbcError(unstable, f"{where}.kp", source)
            names.add(task.name)
            tasks.append(task)
        levels.append(Level(tasks, level.name, level.band))
    files = [spec.constraints] if isinstance(spec.constraints, str) else (spec.constraints or [])
    constraints = []
    for k, name in enumerate(files):
        target = resolve(name, "constraints", path)
        if not target.is_file():
            raise QpwbcError(f"constraint file '{name}' not found", f"constraints[{k}]" if not isinstance(
                spec.constraints, str) else "constraints", source)
        constraints += load_constraints(target, robot, spec.dt)
    stack = Stack(levels, inactive=[task.label for level in spec.levels for task in level.tasks if not task.active])
    for i, entry in enumerate(spec.schedule):   # checked by the schema: this cannot fail
        stack.timeline.add(entry.request, entry.ramp, entry.at, f"schedule[{i}]")
    return Scenario(path, path.stem, spec.description, robot, stack, constraints, q0, v0,
                    spec.dt, spec.duration, spec.substeps, base, contacts if contacts.size else None)
