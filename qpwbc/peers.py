"""PlaCo (placo 0.10.2) as an independent peer: the same robot in placo's DynamicsSolver.

Used by the cross-check tests and the benchmark; nothing in qpwbc depends on it.
"""
from __future__ import annotations

import re

import numpy as np

from .errors import QpwbcError
from .robot import BUILTIN_URDFS, example_robot_data_dir


def placo_robot(robot):
    """A ``placo.RobotWrapper`` of the qpwbc :class:`~qpwbc.robot.Robot` ``robot``.

    Loaded from the robot's URDF with every ``<visual>`` and ``<collision>`` element removed
    (no mesh is resolved, dynamics only), placo's free-flyer root, and gravity equal to
    ``robot.model.gravity``. Raises :class:`QpwbcError` when ``robot`` is not a built-in URDF
    robot, or when placo's joints (names, order, ``q``/``v`` sizes) differ from ``robot.model``'s.
    """
    import placo

    if robot.name not in BUILTIN_URDFS:
        raise QpwbcError("placo needs a URDF robot", "robot", robot.name)
    path = example_robot_data_dir() / BUILTIN_URDFS[robot.name]
    text = re.sub(r"<(visual|collision)\b.*?</\1>", "", path.read_text(), flags=re.S)
    peer = placo.RobotWrapper(str(path), placo.Flags.ignore_collisions, text)
    model = peer.model
    if (model.nq, model.nv, list(model.names)) != (robot.model.nq, robot.model.nv, list(robot.model.names)):
        raise QpwbcError("placo's joint order differs from the robot model's", "robot", robot.name)
    peer.set_gravity(np.array(robot.model.gravity.linear))
    return peer


def _joint_level_solver(peer, q, v, qdd_r):
    """A placo DynamicsSolver at ``(q, v)`` whose one hard task fixes the actuated accelerations.

    Sets ``peer.state.q``/``.qd`` (``.qdd`` to zero) and updates placo's kinematics; the base
    wrench ``tau[:6]`` is held at zero (``mask_fbase(False)``) and every actuated joint is set by a
    hard joint task with ``kp = kd = 0`` and feed-forward acceleration ``qdd_r`` (n, ``v[6:]``
    order), i.e. ``qdd[6:] = qdd_r`` exactly.
    """
    import placo

    q, v, qdd_r = (np.asarray(x, dtype=float).ravel() for x in (q, v, qdd_r))
    peer.state.q, peer.state.qd, peer.state.qdd = q, v, np.zeros(v.size)
    peer.update_kinematics()
    solver = placo.DynamicsSolver(peer)
    solver.mask_fbase(False)
    joints = solver.add_joints_task()
    joints.kp, joints.kd = 0.0, 0.0
    for name in peer.joint_names():
        iv = peer.get_joint_v_offset(name)
        joints.set_joint(name, q[peer.get_joint_offset(name)], v[iv], qdd_r[iv - 6])
    joints.configure("joints", "hard", 1.0)
    return solver


def _solved(solver):
    """``solver.solve(False)`` (no integration); raises ``RuntimeError`` if placo's QP fails."""
    result = solver.solve(False)
    if not result.success:
        raise RuntimeError("placo DynamicsSolver failed")
    return result


def placo_joint_torques(peer, q, v, qdd_r) -> np.ndarray:
    """Actuated torques ``tau[6:]`` (n) [N m] that placo's DynamicsSolver returns at ``(q, v)``.

    Free-floating base, no contact: the base wrench ``tau[:6]`` is held at zero and every
    actuated joint is set by a hard joint task with ``kp = kd = 0`` and feed-forward
    acceleration ``qdd_r`` (n, in ``v[6:]`` order). This fixes ``qdd`` uniquely, so the result
    is ``rnea(q, v, qdd)[6:]`` with ``qdd = (qdd_b, qdd_r)`` and ``qdd_b`` the base acceleration
    that makes the base wrench zero. Sets ``peer.state.q``/``.qd``; raises ``RuntimeError`` if
    the QP fails.
    """
    solver = _joint_level_solver(peer, q, v, qdd_r)
    return np.array(_solved(solver).tau[6:])


def placo_contact_torques(peer, q, v, qdd_r, frame: str, kind: str = "surface",
                          torque_cost: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(tau[6:], f)`` that placo's DynamicsSolver returns at ``(q, v)`` with ``frame`` held.

    The joint level of :func:`placo_joint_torques` (hard joint task, ``kp = kd = 0``,
    feed-forward ``qdd_r``, zero base wrench) plus one bilateral contact of the frame ``frame``:
    ``kind="surface"``: ``add_fixed_contact`` on a frame task, ``"point"``: ``add_point_contact``
    on a position task; that task is hard with ``kp = kd = 0`` at the frame's current pose, so
    it is ``J_c qdd + Jdot_c v = 0`` (placo's ``Jdot_c v`` from ``frame_jacobian_time_variation``,
    LOCAL_WORLD_ALIGNED: qpwbc's classical drift, measured equal also while the frame moves).
    placo's equation of motion is ``tau = M qdd + h - J_w^T w``, ``w`` its contact wrench
    (``contact.wrench`` after ``solve``) and ``J_w`` the contact's own Jacobian rows, i.e. with
    ``f`` below

        rnea(q, v, qdd) = [0; tau[6:]] + J_c^T f,    qdd[6:] = qdd_r,    J_c qdd + Jdot_c v = 0,

    the same sign as qpwbc's. placo's wrench frames: a fixed contact uses the frame's LOCAL
    Jacobian, so ``w`` = (force, torque about the frame origin) in the frame's axes; a point
    contact uses the position task's LOCAL_WORLD_ALIGNED rows, so ``w`` is the force in world
    axes. The returned ``f`` (6 or 3) is qpwbc's convention, LOCAL_WORLD_ALIGNED at the frame
    origin, force then torque: ``f = blockdiag(R, R) w`` (``R`` the frame's world rotation) for a
    surface, ``f = w`` for a point.

    placo's contact is bilateral (``unilateral = False``: no ``f_z >= 0``, friction cone or CoP
    bound, so ``mu`` is unused) and its force weights (``weight_forces``, ``weight_moments``,
    ``weight_tangentials``) are zero (placo's defaults, set explicitly). The hard rows (n joints,
    6 base, 6 or 3 contact) are as many as the unknowns ``(qdd, w)`` and independent when the
    contact pins independent base directions (``J_cb`` of full row rank), so the answer is
    unique and placo's soft torque cost
    ``torque_cost |tau[6:]|^2`` (placo's default ``1e-3`` when ``None``) does not bias it. Sets
    ``peer.state.q``/``.qd``; raises :class:`QpwbcError` for an unknown ``kind`` and
    ``RuntimeError`` if the QP fails.
    """
    from .contacts import KINDS, Contact

    if kind not in KINDS:
        raise QpwbcError(f"expected one of {KINDS}, got {kind!r}", "kind")
    solver = _joint_level_solver(peer, q, v, qdd_r)
    if torque_cost is not None:
        solver.torque_cost = float(torque_cost)
    contact = _placo_contact(solver, peer, Contact(frame, kind), "contact")
    result = _solved(solver)
    wrench = np.array(contact.wrench, dtype=float)
    if kind == "surface":
        R = np.asarray(peer.get_T_world_frame(frame))[:3, :3]
        wrench = np.concatenate([R @ wrench[:3], R @ wrench[3:]])
    return np.array(result.tau[6:]), wrench


def _placo_contact(solver, peer, contact, name: str):
    """placo's contact mirroring the qpwbc :class:`~qpwbc.contacts.Contact` ``contact`` (see
    :func:`placo_stack`), held by a hard task with ``kp = kd = 0``; a located error for what placo cannot mirror."""
    where = f"contacts.{name}"
    if contact.min_normal or contact.yaw is not None or contact.normal is not None:
        raise QpwbcError("placo's contacts have no min_normal, yaw bound or given normal", where)
    pose = np.asarray(peer.get_T_world_frame(contact.frame))
    if contact.kind == "surface":
        task = solver.add_frame_task(contact.frame, pose)
        task.configure(f"{name}_contact", "hard", 1.0, 1.0)
        held = [task.position(), task.orientation()]
    else:
        task = solver.add_position_task(contact.frame, pose[:3, 3])
        task.configure(f"{name}_contact", "hard", 1.0)
        held = [task]
    for t in held:
        t.kp, t.kd = 0.0, 0.0
    if contact.kind == "point":
        placo_contact = solver.add_point_contact(task)
    elif not contact.unilateral:
        placo_contact = solver.add_fixed_contact(task)
    else:
        placo_contact = solver.add_planar_contact(task)
        x_min, x_max, y_min, y_max = contact.cop if contact.cop is not None else (-NO_LIMIT, NO_LIMIT, -NO_LIMIT, NO_LIMIT)
        if not (np.isclose(x_min, -x_max) and np.isclose(y_min, -y_max)):
            raise QpwbcError("placo's planar contact centres its rectangle on the frame", f"{where}.cop")
        placo_contact.length, placo_contact.width = float(x_max - x_min), float(y_max - y_min)
    placo_contact.unilateral = bool(contact.unilateral)
    placo_contact.weight_forces = placo_contact.weight_moments = placo_contact.weight_tangentials = 0.0  # placo's defaults
    if contact.mu is not None:
        placo_contact.mu = float(contact.mu)
    return placo_contact


#: Stand-in for "no limit" in placo, which reads limits straight from its model (0 would mean 0).
NO_LIMIT = 1e9
#: Soft weight of qpwbc level ``k >= 1`` in placo: ``SOFT_WEIGHT_RATIO ** (k - 1)`` times the task weight.
SOFT_WEIGHT_RATIO = 0.1


class PlacoStack:
    """A placo ``DynamicsSolver`` mirroring a qpwbc :class:`~qpwbc.stack.Stack` and constraint list.

    Built by :func:`placo_stack`. ``peer`` is the placo robot, ``solver`` the DynamicsSolver,
    ``tasks`` maps each qpwbc task name to its placo tasks, ``priorities`` each task name to
    ``("hard", 1.0)`` or ``("soft", weight)``. One step is :meth:`set_state` then :meth:`solve`
    (``update_kinematics()`` + ``solve(False)``: placo's own model update and QP).
    """

    def __init__(self, peer, solver, tasks: dict, priorities: dict, settings: dict):
        self.peer, self.solver, self.tasks, self.priorities, self.settings = peer, solver, tasks, priorities, settings

    def set_state(self, q, v) -> None:
        """Copy ``(q, v)`` (qpwbc/pinocchio layout, the same as placo's) into ``peer.state``."""
        self.peer.state.q = np.asarray(q, dtype=float)
        self.peer.state.qd = np.asarray(v, dtype=float)

    def solve(self):
        """``update_kinematics()`` then ``solver.solve(False)`` (no integration); placo's Result."""
        self.peer.update_kinematics()
        return self.solver.solve(False)

    def hard_residual(self, qdd) -> float:
        """``max |A qdd - b|`` over the hard tasks' rows [task units/s^2], at the last solve's state."""
        rows = [np.abs(np.asarray(t.A) @ qdd - np.asarray(t.b).ravel()).max()
                for name, (priority, _) in self.priorities.items() if priority == "hard" for t in self.tasks[name]]
        return float(max(rows, default=0.0))


def _uniform(gain, field: str) -> float:
    """placo gains are one scalar per task: the qpwbc per-axis gains must all be equal."""
    gain = np.asarray(gain, dtype=float).ravel()
    if not np.allclose(gain, gain[0]):
        raise QpwbcError("placo needs the same gain on every axis of a frame task", field)
    return float(gain[0])


def _at(value, t: float):
    """A constant or time-dependent target, feedforward or gain evaluated at ``t`` [s]."""
    from .tasks import at_time

    return None if value is None else np.asarray(at_time(value, t), dtype=float)


def placo_stack(robot, stack, constraints=(), dt: float = 0.001, peer=None, t: float = 0.0,
                weight_ratio: float = SOFT_WEIGHT_RATIO, torque_cost: float = 1e-6, contacts=None) -> PlacoStack:
    """A placo ``DynamicsSolver`` with the tasks of ``stack`` and the limits of ``constraints``.

    Priorities: placo has one hard level (equality constraints of its QP) and one weighted
    least-squares soft level, not strict priorities. qpwbc level 0 becomes ``"hard"``; level
    ``k >= 1`` becomes ``"soft"`` with weight ``weight_ratio ** (k - 1) * task.weight`` (placo's
    weight multiplies the squared residual ``|A qdd - b|^2`` [(m/s^2)^2 or (rad/s^2)^2]). The
    soft term ``torque_cost |tau[6:]|^2`` that placo always adds is set well below the lowest
    task weight, as a regulariser. Free-floating base: no contact, ``tau[:6] = 0`` (placo's
    default, ``mask_fbase(False)``); gravity is the robot's; targets are taken at time ``t`` [s].

    Tasks (the PD law ``a = kp e + kd (v_des - v) + a_ff`` is the same as qpwbc's):
    ``FrameTask`` -> ``add_frame_task`` (position and orientation sub-tasks), ``PositionTask`` ->
    ``add_position_task``, ``OrientationTask`` -> ``add_orientation_task``, ``JointTask`` /
    ``PostureTask`` -> ``add_joints_task`` (one per distinct ``(kp, kd)`` pair), ``ComTask`` ->
    ``add_com_task`` (its mask as placo's axes, ``"xy"`` for x and y). Other axis masks, relative
    frames and per-axis gains that differ within a frame task are refused.

    Contacts (:class:`~qpwbc.contacts.Contacts`): each is held by a hard frame (surface) or position
    (point) task with ``kp = kd = 0`` (``J_c qdd + Jdot_c v = 0``, as qpwbc's) and placo's contact on
    it: a bilateral surface ``add_fixed_contact``; a unilateral surface ``add_planar_contact`` with
    ``mu``, and its centre-of-pressure rectangle as placo's ``length`` x ``width`` (placo centres it on
    the frame: an off-centre rectangle, a ``min_normal`` or a yaw bound, which placo has not, are
    refused); a point ``add_point_contact`` (``unilateral`` and ``mu`` as qpwbc's, its normal the
    frame's z: a given ``normal`` is refused). placo's pyramid is its own (qpwbc's is inscribed in
    the cone).

    Constraints: ``TorqueLimits`` -> ``enable_torque_limits`` with ``set_torque_limit``;
    ``JointVelocityLimits`` -> ``enable_velocity_limits`` with the peer's velocity limits
    (``|qd + dt qdd| <= qd_max``, the same bound); ``JointPositionLimits`` ->
    ``enable_joint_limits`` with the peer's position limits shrunk by the margin and
    ``qdd_safe = qdd_max``. placo's position bound is ``qd + dt qdd <= sqrt(2 qdd_safe (q_max - q))``,
    close to but not the same as qpwbc's discrete viability bound. ``dt`` [s] is the solver's.
    """
    import placo

    from .constraints import JointPositionLimits, JointVelocityLimits, TorqueLimits
    from .tasks import ComTask, FrameTask, JointTask, OrientationTask, PositionTask

    peer = placo_robot(robot) if peer is None else peer
    solver = placo.DynamicsSolver(peer)
    solver.dt = float(dt)
    solver.mask_fbase(False)
    solver.torque_cost = float(torque_cost)
    names = robot.joint_names
    tasks, priorities = {}, {}
    for k, level in enumerate(stack.levels):
        for task in level.tasks:
            priority, weight = ("hard", 1.0) if k == 0 else ("soft", weight_ratio ** (k - 1) * task.weight)
            if isinstance(task, ComTask):
                com = solver.add_com_task(np.asarray(_at(task.target, t), dtype=float))
                com.kp, com.kd = _uniform(task.kp, f"{task.name}.kp"), _uniform(task.kd, f"{task.name}.kd")
                com.mask.set_axises("".join(axis for axis, kept in zip("xyz", task.mask) if kept))
                com.configure(task.name, priority, weight)
                tasks[task.name], priorities[task.name] = [com], (priority, weight)
                continue
            if not np.all(task.mask):
                raise QpwbcError("placo_stack does not mirror axis masks", f"{task.name}.mask")
            if getattr(task, "reference", None) is not None:
                raise QpwbcError("placo_stack does not mirror relative frame tasks", f"{task.name}.reference")
            v_ff, a_ff = (None if x is None else np.broadcast_to(x.ravel(), (task.size,))
                          for x in (_at(task.target_velocity, t), _at(task.target_acceleration, t)))
            if isinstance(task, FrameTask):  # also PositionTask, OrientationTask, BaseOrientationTask
                pose = task.target_at(t)
                full = not isinstance(task, (PositionTask, OrientationTask))
                parts = []  # (placo adder, target, rows of the qpwbc task, velocity and acceleration attributes)
                if full or isinstance(task, PositionTask):
                    parts.append((solver.add_position_task, pose.translation, slice(0, 3),
                                  "dtarget_world", "ddtarget_world"))
                if full or isinstance(task, OrientationTask):
                    parts.append((solver.add_orientation_task, pose.rotation, slice(3, 6) if full else slice(0, 3),
                                  "omega_world", "domega_world"))
                made = []
                for add, target, rows, velocity, acceleration in parts:
                    sub = add(task.frame, target)
                    sub.kp, sub.kd = _uniform(task.kp[rows], f"{task.name}.kp"), _uniform(task.kd[rows], f"{task.name}.kd")
                    if v_ff is not None:
                        setattr(sub, velocity, v_ff[rows])
                    if a_ff is not None:
                        setattr(sub, acceleration, a_ff[rows])
                    made.append(sub)
                for j, sub in enumerate(made):
                    sub.configure(task.name + (f"[{j}]" if len(made) > 1 else ""), priority, weight)
            elif isinstance(task, JointTask):
                joints = names if task.joints is None else list(task.joints)
                target = _at(task.target, t).ravel()
                v_ff = np.zeros(len(joints)) if v_ff is None else v_ff
                a_ff = np.zeros(len(joints)) if a_ff is None else a_ff
                groups: dict = {}
                for i, joint in enumerate(joints):
                    groups.setdefault((float(task.kp[i]), float(task.kd[i])), []).append(i)
                made = []
                for (kp, kd), members in groups.items():
                    jt = solver.add_joints_task()
                    jt.kp, jt.kd = kp, kd
                    for i in members:
                        jt.set_joint(joints[i], float(target[i]), float(v_ff[i]), float(a_ff[i]))
                    jt.configure(task.name + (f"[{len(made)}]" if len(groups) > 1 else ""), priority, weight)
                    made.append(jt)
            else:
                raise QpwbcError(f"placo_stack cannot mirror a {type(task).__name__}", task.name)
            tasks[task.name], priorities[task.name] = made, (priority, weight)

    for item, name in zip(contacts.items if contacts is not None else (), contacts.names if contacts is not None else ()):
        _placo_contact(solver, peer, item, name)

    def limit(value, enabled):
        return float(value) if enabled and np.isfinite(value) else NO_LIMIT

    kinds = set()
    for c in constraints:
        if isinstance(c, TorqueLimits):
            solver.enable_torque_limits(True)
            for name, value, on in zip(names, c.tau_max, c.enabled):
                solver.set_torque_limit(name, limit(value, on))
        elif isinstance(c, JointVelocityLimits):
            solver.enable_velocity_limits(True)
            for name, value, on in zip(names, c.qd_max, c.enabled):
                peer.set_velocity_limit(name, limit(value, on))
        elif isinstance(c, JointPositionLimits):
            solver.enable_joint_limits(True)
            for i, name in enumerate(names):
                finite = c.enabled[i] and np.isfinite(c.q_lo[i]) and np.isfinite(c.q_hi[i])
                lo, hi = (c.q_lo[i], c.q_hi[i]) if finite else (-NO_LIMIT, NO_LIMIT)
                peer.set_joint_limits(name, float(lo), float(hi))
                solver.set_qdd_safe(name, float(c.qdd_max[i]))
        else:
            raise QpwbcError(f"placo_stack cannot mirror a {type(c).__name__}", "constraints")
        kinds.add(c.name)
    settings = {"dt": float(dt), "weight_ratio": weight_ratio, "torque_cost": torque_cost,
                "limits": sorted(kinds), "priorities": {k: list(v) for k, v in priorities.items()}}
    return PlacoStack(peer, solver, tasks, priorities, settings)
