"""Task types: each maps the state to ``J qdd + drift = acc`` rows (docs/theory.md sections 2 and 7).

Every task's desired acceleration is ``acc = acc_ff + Kd (v_des - v) + Kp e`` [task units/s^2],
with ``e`` the position-level error, ``Kp`` [1/s^2] and ``Kd`` [1/s] per task or per axis
(``Kd`` defaults to critical damping, ``2 sqrt(Kp)``). Jacobians are full coordinates
(m x (6+n)), LOCAL_WORLD_ALIGNED unless the task says otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass
import numpy as np
import pinocchio as pin

from .errors import QpwbcError, require_finite


def skew(x: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(x) y = x x y``."""
    return np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])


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

    Subclasses implement :meth:`kinematics`, returning the full rows (before the mask):
    ``(J, drift, error, velocity)`` with ``velocity = J v``.
    """

    size = 0  # rows before masking
    identity = False  # whether the reduced Jacobian J* is I_n (set by tasks that know it)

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
        self.target_velocity = target_velocity
        self.target_acceleration = target_acceleration

    def _per_axis(self, gain, field: str) -> np.ndarray:
        gain = require_finite(gain, f"{self.name}.{field}").ravel()
        gain = np.full(self.size, gain[0]) if gain.size == 1 else gain
        if gain.size != self.size or np.any(gain < 0):
            raise QpwbcError(f"expected a non-negative gain or {self.size} of them", f"{self.name}.{field}")
        return gain

    @property
    def target(self):
        """The target: a constant, or a function of time ``t`` [s]; a constant is checked once, when set."""
        return self._target

    @target.setter
    def target(self, value) -> None:
        self._target = value
        self._constant = None if value is None or callable(value) else self.check_target(value)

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

    def kinematics(self, state):  # pragma: no cover - abstract
        raise NotImplementedError

    def _feedforward(self, value, t: float):
        if value is None:
            return 0.0
        value = require_finite(np.asarray(at_time(value, t), dtype=float).ravel(), f"{self.name}.target")
        if value.size not in (1, self.size):
            raise QpwbcError(f"expected {self.size} feedforward values, got {value.size}", f"{self.name}.target")
        return np.full(self.size, value[0]) if value.size == 1 else value

    def compute(self, state) -> TaskTerms:
        """Rows ``J qdd + drift = acc_ff + Kd (v_des - J v) + Kp e`` at ``state``, masked."""
        J, drift, error, velocity = self.kinematics(state)
        if self.target_velocity is None and self.target_acceleration is None:
            acc = self.kp * error - self.kd * velocity
        else:
            v_des = self._feedforward(self.target_velocity, state.t)
            acc = self._feedforward(self.target_acceleration, state.t) + self.kd * (v_des - velocity) + self.kp * error
        if self.mask_all:
            return TaskTerms(self.name, J, drift, acc, error, self.weight)
        m = self.mask
        return TaskTerms(self.name, J[m], drift[m], acc[m], error[m], self.weight)

    def reduce(self, state, terms: TaskTerms) -> tuple[np.ndarray, np.ndarray]:
        """``(J*, d)`` of :meth:`State.reduce` for this task's rows (subclasses may know them in closed form)."""
        return state.reduce(terms.J, terms.drift)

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
    rows = slice(0, 6)
    linear = angular = True   # which halves of the error the rows use

    def __init__(self, frame: str, target, kp=10.0, kd=None, mask=None, weight: float = 1.0,
                 reference: str | None = None, name: str | None = None, **feedforward):
        self.frame, self.reference = frame, reference
        super().__init__(name or frame, kp, kd, mask, weight, **feedforward)
        self.target = target
        self._ids = None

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

    def bind(self, robot) -> None:
        """Resolve frame names against ``robot`` (done on first use)."""
        self._ids = (robot.frame_id(self.frame, f"{self.name}.frame"),
                     None if self.reference is None else robot.frame_id(self.reference, f"{self.name}.reference"))

    def check_target(self, target) -> pin.SE3:
        """A target value as an SE3, checked (subclasses accept a position or a rotation)."""
        if not isinstance(target, pin.SE3):
            raise QpwbcError(f"expected a pinocchio.SE3 target, got {type(target).__name__}", f"{self.name}.target")
        check_rotation(target.rotation, f"{self.name}.target")
        require_finite(target.translation, f"{self.name}.target")
        return target

    def current_pose(self, state) -> pin.SE3:
        """Pose of ``frame`` in the world, or in ``reference`` when one is given."""
        if self._ids is None:
            self.bind(state.robot)
        frame_id, ref_id = self._ids
        pose = state.frame_placement(frame_id)
        return pose if ref_id is None else state.frame_placement(ref_id).actInv(pose)

    def kinematics(self, state):
        if self._ids is None:
            self.bind(state.robot)
        frame_id, ref_id = self._ids
        J_f, c_f, v_f = state.frame_jacobian(frame_id), state.frame_drift(frame_id), state.frame_velocity(frame_id)
        pose_f = state.frame_placement(frame_id)
        if ref_id is None:
            J, drift, velocity, pose = J_f, c_f, v_f, pose_f
        else:
            pose_r = state.frame_placement(ref_id)
            J_r, c_r, v_r = state.frame_jacobian(ref_id), state.frame_drift(ref_id), state.frame_velocity(ref_id)
            R_t, D, w_r = pose_r.rotation.T, pose_f.translation - pose_r.translation, v_r[3:]
            dv, dw = v_f[:3] - v_r[:3], v_f[3:] - w_r
            S_w, S_D = skew(w_r), skew(D)          # w_r x . and D x . (np.cross costs ~25 us a call)
            u = dv - S_w @ D
            J = np.vstack([R_t @ (J_f[:3] - J_r[:3] + S_D @ J_r[3:]), R_t @ (J_f[3:] - J_r[3:])])
            drift = np.concatenate([R_t @ (c_f[:3] - c_r[:3] + S_D @ c_r[3:] - S_w @ (dv + u)),
                                    R_t @ (c_f[3:] - c_r[3:] - S_w @ dw)])
            velocity = np.concatenate([R_t @ u, R_t @ dw])
            pose = pose_r.actInv(pose_f)
        desired = self.target_at(state.t)
        linear = desired.translation - pose.translation if self.linear else None
        angular = pin.log3(desired.rotation @ pose.rotation.T) if self.angular else None
        error = linear if angular is None else angular if linear is None else np.concatenate([linear, angular])
        rows = self.rows
        return J[rows], drift[rows], error, velocity[rows]


class PositionTask(FrameTask):
    """Position of ``frame``'s origin (3 rows) [m]; ``target`` a 3-vector (world or ``reference``)."""

    size = 3
    rows = slice(0, 3)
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
    rows = slice(3, 6)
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
        self.target = target
        super().__init__(name, kp, kd, mask, weight, **feedforward)
        self._columns = None

    def check_target(self, value) -> np.ndarray:
        """One finite position per joint."""
        target = require_finite(np.asarray(value, dtype=float).ravel(), f"{self.name}.target")
        if target.size != self.size:
            raise QpwbcError(f"expected {self.size} target values, got {target.size}", f"{self.name}.target")
        return target

    def bind(self, robot) -> None:
        """Resolve joint names against ``robot``; ``J = [0 E]`` is the same at every state."""
        names = robot.joint_names if self.joints is None else self.joints
        if len(names) != self.size:
            raise QpwbcError(f"expected {len(names)} target values, got {self.size}", f"{self.name}.target")
        indices = [robot.joint_index(j, f"{self.name}.joints") for j in names]
        q_index = [robot.joint_q_index[i] for i in indices]
        if min(q_index) < 0:
            raise QpwbcError("joint tasks need one-coordinate joints", f"{self.name}.joints")
        self._columns, self._q_index = np.array(indices) + 6, np.array(q_index)
        self._J = np.zeros((self.size, robot.nv))
        self._J[np.arange(self.size), self._columns] = 1.0
        self._drift = np.zeros(self.size)
        self.identity = self.mask_all and np.array_equal(self._columns, np.arange(6, robot.nv))

    def kinematics(self, state):
        if self._columns is None:
            self.bind(state.robot)
        target = self.target_at(state.t)
        return self._J, self._drift, target - state.q[self._q_index], state.v[self._columns]

    def reduce(self, state, terms: TaskTerms) -> tuple[np.ndarray, np.ndarray]:
        """``J_b = 0`` and ``drift = 0``: ``J* = J_r`` and ``d = -J_r A*^-1 h*``."""
        J_r = terms.J[:, 6:]
        return J_r, -(J_r @ state.free_acceleration)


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

    def kinematics(self, state):
        J = state.com_jacobian()
        return J, state.com_drift, self.target_at(state.t) - state.com, J @ state.v

