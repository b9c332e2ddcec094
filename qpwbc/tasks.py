"""Task types: each maps the state to ``J qdd + drift = acc`` rows (docs/theory.md sections 2 and 7).

Every task's desired acceleration is ``acc = acc_ff + Kd (v_des - v) + Kp e`` [task units/s^2],
with ``e`` the position-level error, ``Kp`` [1/s^2] and ``Kd`` [1/s] per task or per axis
(``Kd`` defaults to critical damping, ``2 sqrt(Kp)``). Jacobians are full coordinates
(m x (6+n)), LOCAL_WORLD_ALIGNED unless the task says otherwise.

The rows are computed by the compiled core (``qpwbc._core``); these classes check the
arguments, resolve names against a robot and hand the core its targets.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from . import _core
from .errors import QpwbcError, require_finite


def check_rotation(R, field: str) -> np.ndarray:
    """``R`` if it is a finite 3x3 rotation (``R^T R = I``, ``det R = +1``), else a located error."""
    R = require_finite(R, field)
    if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise QpwbcError("expected a 3x3 rotation matrix (orthonormal, det +1)", field)
    return R


@dataclass
class TaskTerms:
    """One task's rows at one state: ``J qdd + drift = acc`` is what the task asks for."""

    name: str
    J: np.ndarray       # m x nv, full coordinates
    drift: np.ndarray   # Jdot v (m)
    acc: np.ndarray     # desired acceleration (m)
    error: np.ndarray   # position-level error e (m)
    weight: float = 1.0


def offset_position(initial, position=None, offset=None) -> np.ndarray:
    """A position target [m]: ``position`` if given, else ``initial + offset`` (``offset`` defaults to 0)."""
    if position is not None and offset is not None:
        raise QpwbcError("give an absolute position or an offset, not both", "target")
    if position is not None:
        return np.array(position, dtype=float)
    return np.array(initial, dtype=float) + (0.0 if offset is None else np.asarray(offset, dtype=float))


def offset_rotation(initial, rotation=None, rotation_offset=None) -> np.ndarray:
    """A rotation target: ``rotation`` if given, else ``rotation_offset @ initial`` (the offset
    applied in the world; it defaults to the identity)."""
    if rotation is not None and rotation_offset is not None:
        raise QpwbcError("give an absolute orientation or an offset, not both", "target")
    if rotation is not None:
        return np.array(rotation, dtype=float)
    return np.array(initial, dtype=float) if rotation_offset is None else np.asarray(rotation_offset) @ initial


def at_time(value, t: float):
    """A target is a constant or a function of time ``t`` [s]."""
    return value(t) if callable(value) else value


class Task:
    """Base of all tasks: gains, axis mask, weight and the PD law.

    Subclasses build the core task in :meth:`_build` (names resolved against the robot) and hand
    it a checked target in :meth:`_send_target`. ``time_varying``: the target or a feed-forward is a
    function of time, sent to the core every step (kept up to date by their setters; a constant
    reaches the core when it is set).
    """

    size = 0  # rows before masking
    # until set (a subclass may set its target before calling Task.__init__)
    _target = _constant = _target_velocity = _target_acceleration = None
    core = _robot = None
    #: counts the changes of any task's robot or time dependence: a stack whose count is current
    #: knows which of its tasks need preparing (:meth:`qpwbc.stack.Stack.prepare`)
    changes = 0

    def __init__(self, name: str, kp=10.0, kd=None, mask=None, weight: float = 1.0,
                 target_velocity=None, target_acceleration=None):
        self.name = name
        self.kp = self._per_axis(kp, "kp")
        self.kd = 2.0 * np.sqrt(self.kp) if kd is None else self._per_axis(kd, "kd")
        mask = np.ones(self.size, dtype=bool) if mask is None else np.asarray(mask, dtype=bool).ravel()
        if mask.size != self.size:
            raise QpwbcError(f"expected {self.size} mask entries, got {mask.size}", f"{name}.mask")
        if not mask.any():
            raise QpwbcError("the mask selects no axis", f"{name}.mask")
        self.mask, self.mask_all = mask, bool(mask.all())
        if not (np.isfinite(weight) and weight > 0):
            raise QpwbcError(f"expected a positive finite weight, got {weight}", f"{name}.weight")
        self.weight = float(weight)
        self.core = None        # the core's task, built on first use with a robot
        self._robot = None
        self.target_velocity = target_velocity
        self.target_acceleration = target_acceleration
        self._rows = _core.TaskRows()

    def _per_axis(self, gain, field: str) -> np.ndarray:
        gain = require_finite(gain, f"{self.name}.{field}").ravel()
        gain = np.full(self.size, gain[0]) if gain.size == 1 else gain
        if gain.size != self.size or np.any(gain < 0):
            raise QpwbcError(f"expected a non-negative gain or {self.size} of them", f"{self.name}.{field}")
        return gain

    # --- targets -----------------------------------------------------------------------------
    @property
    def target(self):
        """The target: a constant, or a function of time ``t`` [s]; a constant is checked once, when set."""
        return self._target

    @target.setter
    def target(self, value) -> None:
        self._target = value
        self._constant = None if value is None or callable(value) else self.check_target(value)
        self._note_time_dependence()
        if self.core is not None and self._constant is not None:
            self._send_target(self._constant)

    @property
    def target_velocity(self):
        """The feed-forward velocity (``size`` values, one for all, or ``None``): a constant or a function of time."""
        return self._target_velocity

    @target_velocity.setter
    def target_velocity(self, value) -> None:
        self._target_velocity = self._checked_feedforward(value)
        self._feedforward_changed()

    @property
    def target_acceleration(self):
        """The feed-forward acceleration (as :attr:`target_velocity`)."""
        return self._target_acceleration

    @target_acceleration.setter
    def target_acceleration(self, value) -> None:
        self._target_acceleration = self._checked_feedforward(value)
        self._feedforward_changed()

    def _checked_feedforward(self, value):
        """``value``, a constant checked now (a function is checked at each step)."""
        if value is not None and not callable(value):
            self._feedforward(value, 0.0)
        return value

    def _feedforward_changed(self) -> None:
        self._note_time_dependence()
        if self.core is not None and not self.time_varying:   # a constant reaches the core now, not per step
            self._send_feedforward(0.0)

    def _note_time_dependence(self) -> None:
        self.time_varying = self._constant is None or callable(self._target_velocity) or \
            callable(self._target_acceleration)
        Task.changes += 1

    def target_at(self, t: float):
        """The checked target at time ``t`` [s]."""
        if self._constant is not None:
            return self._constant
        if self._target is None:
            raise QpwbcError("no target set", f"{self.name}.target")
        return self.check_target(self._target(t))

    def check_target(self, value):  # pragma: no cover - abstract
        """``value`` in the task's form, or a located error."""
        raise NotImplementedError

    def _send_target(self, value) -> None:  # pragma: no cover - abstract
        """Give the core task a checked target."""
        raise NotImplementedError

    def _feedforward(self, value, t: float) -> np.ndarray:
        if value is None:
            return np.zeros(self.size)
        value = require_finite(np.asarray(at_time(value, t), dtype=float).ravel(), f"{self.name}.target")
        if value.size not in (1, self.size):
            raise QpwbcError(f"expected {self.size} feedforward values, got {value.size}", f"{self.name}.target")
        return np.full(self.size, value[0]) if value.size == 1 else value

    # --- the core task ---------------------------------------------------------------------------
    def _settings(self) -> _core.TaskSettings:
        settings = _core.TaskSettings()
        settings.name, settings.kp, settings.kd = self.name, self.kp, self.kd
        settings.axes, settings.weight = [int(i) for i in np.flatnonzero(self.mask)], self.weight
        return settings

    def bind(self, robot) -> None:
        """Resolve names against ``robot`` and build the core task (done on first use)."""
        self.core = self._build(robot)
        self._robot = robot
        Task.changes += 1
        if self._constant is not None:
            self._send_target(self._constant)
        self._send_feedforward(0.0)

    def _build(self, robot):  # pragma: no cover - abstract
        raise NotImplementedError

    def _send_feedforward(self, t: float) -> None:
        if self.target_velocity is None and self.target_acceleration is None:
            self.core.clear_feedforward()
        else:
            self.core.set_feedforward(self._feedforward(self.target_velocity, t),
                                      self._feedforward(self.target_acceleration, t))

    def prepare(self, state) -> None:
        """Bind to ``state.robot`` if needed and, for a time-varying task, send the core its target at
        ``state.t`` (the core samples the frames a task reads itself)."""
        if self._robot is not state.robot:
            self.bind(state.robot)
        if self.time_varying:
            self._send_target(self.target_at(state.t))
            self._send_feedforward(state.t)

    def logged_error(self, state, cmd) -> float:
        """What a closed loop logs of the task at ``state`` under ``cmd``: ``||e||``, its position-level error."""
        return float(np.linalg.norm(self.compute(state).error))

    def compute(self, state) -> TaskTerms:
        """Rows ``J qdd + drift = acc_ff + Kd (v_des - J v) + Kp e`` at ``state``, masked."""
        self.prepare(state)
        rows = self._rows
        self.core.compute(state.sample, rows)
        return TaskTerms(self.name, rows.jacobian, rows.drift, rows.acc, rows.error, self.weight)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class FrameTask(Task):
    """Pose of ``frame`` (6 rows: linear, angular), in the world or relative to ``reference``.

    World frame: ``J`` is the LOCAL_WORLD_ALIGNED frame Jacobian, ``drift`` the classical
    acceleration at zero ``qdd``, ``e = (p_des - p, log3(R_des R^T))`` [m, rad].

    Relative to frame ``r`` (pose ``(R_r, p_r)``, twist ``(v_r, w_r)``), with
    ``D = p_f - p_r``, all rows in ``r``'s axes:
    ``xd_lin = R_r^T (v_f - v_r - w_r x D)``, ``xd_ang = R_r^T (w_f - w_r)``, target = pose of
    ``frame`` in ``r``; the drifts add the terms from differentiating ``R_r^T`` and ``D``.
    """

    size = 6
    first_row = 0             # rows of (linear, angular) the task keeps
    linear = angular = True   # which parts of a pose its target holds

    def __init__(self, frame: str, target, kp=10.0, kd=None, mask=None, weight: float = 1.0,
                 reference: str | None = None, name: str | None = None, **feedforward):
        self.frame, self.reference = frame, reference
        super().__init__(name or frame, kp, kd, mask, weight, **feedforward)
        self.target = target

    @classmethod
    def from_state(cls, state, frame: str, position=None, offset=None, rotation=None, rotation_offset=None,
                   reference: str | None = None, **options):
        """A task whose target is set against ``frame``'s pose at ``state`` (world, or in ``reference``):
        ``position`` [m] or ``p(state) + offset``; ``rotation`` or ``rotation_offset @ R(state)``.

        What is not given holds the pose at ``state``. ``PositionTask`` takes only the position
        arguments, ``OrientationTask`` only the rotation ones. ``options`` are the constructor's.
        """
        if not cls.linear and (position is not None or offset is not None):
            raise QpwbcError(f"{cls.__name__} has no position target", "position")
        if not cls.angular and (rotation is not None or rotation_offset is not None):
            raise QpwbcError(f"{cls.__name__} has no orientation target", "rotation")
        pose = state.frame_pose(frame)
        if reference is not None:
            pose = state.frame_pose(reference).actInv(pose)
        target = pin.SE3(offset_rotation(pose.rotation, rotation, rotation_offset),
                         offset_position(pose.translation, position, offset))
        return cls(frame, cls.target_of(target), reference=reference, **options)

    @staticmethod
    def target_of(pose: pin.SE3):
        """The part of a pose this task type takes as its target (the whole pose here)."""
        return pose

    def _build(self, robot):
        frame_id = robot.frame_id(self.frame, f"{self.name}.frame")
        ref_id = -1 if self.reference is None else robot.frame_id(self.reference, f"{self.name}.reference")
        return _core.FrameTask(self._settings(), frame_id, ref_id, self.first_row, self.size)

    def check_target(self, target) -> pin.SE3:
        """A target value as an SE3, checked (subclasses accept a position or a rotation)."""
        if not isinstance(target, pin.SE3):
            raise QpwbcError(f"expected a pinocchio.SE3 target, got {type(target).__name__}", f"{self.name}.target")
        check_rotation(target.rotation, f"{self.name}.target")
        require_finite(target.translation, f"{self.name}.target")
        return target

    def _send_target(self, value: pin.SE3) -> None:
        self.core.set_target(value.rotation, value.translation)

    def current_pose(self, state) -> pin.SE3:
        """Pose of ``frame`` in the world, or in ``reference`` when one is given."""
        robot = state.robot
        pose = state.frame_placement(robot.frame_id(self.frame, f"{self.name}.frame"))
        if self.reference is None:
            return pose
        return state.frame_placement(robot.frame_id(self.reference, f"{self.name}.reference")).actInv(pose)


class PositionTask(FrameTask):
    """Position of ``frame``'s origin (3 rows) [m]; ``target`` a 3-vector (world or ``reference``)."""

    size = 3
    angular = False

    @staticmethod
    def target_of(pose: pin.SE3) -> np.ndarray:
        return pose.translation.copy()

    def check_target(self, target) -> pin.SE3:
        position = require_finite(np.asarray(target, dtype=float).ravel(), f"{self.name}.target")
        if position.size != 3:
            raise QpwbcError(f"expected a 3-vector position, got {position.size} values", f"{self.name}.target")
        return pin.SE3(np.eye(3), position)


class OrientationTask(FrameTask):
    """Orientation of ``frame`` (3 rows, angular) [rad]; ``target`` a 3x3 rotation matrix."""

    size = 3
    first_row = 3
    linear = False

    @staticmethod
    def target_of(pose: pin.SE3) -> np.ndarray:
        return pose.rotation.copy()

    def check_target(self, target) -> pin.SE3:
        rotation = np.asarray(target, dtype=float)
        return pin.SE3(check_rotation(rotation, f"{self.name}.target"), np.zeros(3))


class BaseOrientationTask(OrientationTask):
    """Orientation of the floating base (the ``root_joint`` frame) in the world."""

    def __init__(self, target, kp=10.0, kd=None, mask=None, weight: float = 1.0, name: str = "base_orientation",
                 **feedforward):
        super().__init__("root_joint", target, kp, kd, mask, weight, name=name, **feedforward)


class JointTask(Task):
    """Positions of the named joints (one row each): ``J = [0 E]``, ``drift = 0``, ``e = q_des - q``.

    ``joints=None`` means every actuated joint, in ``robot.joint_names`` order (a posture).
    ``target`` is one position per joint [rad or m].
    """

    def __init__(self, joints, target, kp=10.0, kd=None, mask=None, weight: float = 1.0,
                 name: str = "joints", **feedforward):
        self.joints, self.name = joints, name
        self.size = len(joints) if joints is not None else np.asarray(at_time(target, 0.0)).size
        self.core = None
        self.target = target
        super().__init__(name, kp, kd, mask, weight, **feedforward)

    def check_target(self, value) -> np.ndarray:
        """One finite position per joint."""
        target = require_finite(np.asarray(value, dtype=float).ravel(), f"{self.name}.target")
        if target.size != self.size:
            raise QpwbcError(f"expected {self.size} target values, got {target.size}", f"{self.name}.target")
        return target

    def _send_target(self, value: np.ndarray) -> None:
        self.core.set_target(value)

    def _build(self, robot):
        names = robot.joint_names if self.joints is None else self.joints
        if len(names) != self.size:
            raise QpwbcError(f"expected {len(names)} target values, got {self.size}", f"{self.name}.target")
        indices = [robot.joint_index(j, f"{self.name}.joints") for j in names]
        q_index = [robot.joint_q_index[i] for i in indices]
        if min(q_index) < 0:
            raise QpwbcError("joint tasks need one-coordinate joints", f"{self.name}.joints")
        return _core.JointTask(self._settings(), [6 + i for i in indices], q_index)

    @property
    def identity(self) -> bool:
        """Whether ``J* = I_n`` (every actuated joint, in order, unmasked): the controllers then skip
        products with it. Setting it ``False`` forces their general path."""
        return self.core is not None and self.core.identity(self._robot.n)

    @identity.setter
    def identity(self, enabled: bool) -> None:
        self.core.set_identity_shortcut(bool(enabled))


class PostureTask(JointTask):
    """All actuated joints (``J = [0 I_n]``, so ``J* = I_n``): the usual lowest level."""

    def __init__(self, target, kp=10.0, kd=None, mask=None, weight: float = 1.0, name: str = "posture",
                 **feedforward):
        super().__init__(None, target, kp, kd, mask, weight, name, **feedforward)


class ComTask(Task):
    """Centre of mass position (3 rows, world) [m].

    Declarable but never feasible on a free-floating robot: ``J_com Sbar = 0`` (the CoM moves
    only with the linear momentum), so controllers report it infeasible and leave it.
    """

    size = 3

    def __init__(self, target, kp=10.0, kd=None, mask=None, weight: float = 1.0, name: str = "com", **feedforward):
        super().__init__(name, kp, kd, mask, weight, **feedforward)
        self.target = target

    def check_target(self, value) -> np.ndarray:
        """A finite 3-vector [m]."""
        target = require_finite(np.asarray(value, dtype=float).ravel(), f"{self.name}.target")
        if target.size != 3:
            raise QpwbcError(f"expected a 3-vector position, got {target.size} values", f"{self.name}.target")
        return target

    def _send_target(self, value: np.ndarray) -> None:
        self.core.set_target(value)

    def _build(self, robot):
        return _core.ComTask(self._settings())


class ForceTask(Task):
    """A desired contact force at ``frame``, a level of the stack like any motion task: hybrid
    position/force control (docs/theory.md section 11).

    ``force`` [N] is 3 values (a point contact's force) or 6 (a surface contact's force, then torque
    about the frame origin [N m]), world axes at the frame; ``mask`` keeps some of them (e.g. the
    normal force only). The frame must be the controller's contact, of the kind the size says. The
    rows are ``f = force`` with ``f`` read from the base rows of the dynamics (no gain: the force is
    commanded, not regulated), so the level's residual, and :meth:`logged_error`, is ``|f - force|``.
    """

    def __init__(self, frame: str, force, mask=None, weight: float = 1.0, name: str | None = None):
        name = name or f"{frame}_force"
        values = require_finite(np.asarray(force, dtype=float).ravel(), f"{name}.force")
        if values.size not in (3, 6):
            raise QpwbcError(f"expected 3 values (a point contact's force) or 6 (a surface contact's force and "
                             f"torque), got {values.size}", f"{name}.force")
        self.size, self.frame = int(values.size), frame
        super().__init__(name, 0.0, 0.0, mask, weight)
        self.target = values

    @property
    def kind(self) -> str:
        """The contact kind the task's size asks for: ``"surface"`` (6) or ``"point"`` (3)."""
        return "surface" if self.size == 6 else "point"

    def check_target(self, value) -> np.ndarray:
        """Finite, of the task's size [N, N m]."""
        target = require_finite(np.asarray(value, dtype=float).ravel(), f"{self.name}.force")
        if target.size != self.size:
            raise QpwbcError(f"expected {self.size} values, got {target.size}", f"{self.name}.force")
        return target

    def _send_target(self, value: np.ndarray) -> None:
        self.core.set_target(value)

    def _build(self, robot):
        frame_id = robot.frame_id(self.frame, f"{self.name}.frame")
        return _core.ContactForceTask(self._settings(), frame_id, getattr(_core.ContactKind, self.kind))

    def logged_error(self, state, cmd) -> float:
        """``|f - force|`` over the kept axes under ``cmd`` [N]."""
        terms = self.compute(state)
        return float(np.linalg.norm(terms.J @ cmd.qdd + terms.drift))
