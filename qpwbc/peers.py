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


def placo_joint_torques(peer, q, v, qdd_r) -> np.ndarray:
    """Actuated torques ``tau[6:]`` (n) [N m] that placo's DynamicsSolver returns at ``(q, v)``.

    Free-floating base, no contact: the base wrench ``tau[:6]`` is held at zero and every
    actuated joint is set by a hard joint task with ``kp = kd = 0`` and feed-forward
    acceleration ``qdd_r`` (n, in ``v[6:]`` order). This fixes ``qdd`` uniquely, so the result
    is ``rnea(q, v, qdd)[6:]`` with ``qdd = (qdd_b, qdd_r)`` and ``qdd_b`` the base acceleration
    that makes the base wrench zero. Sets ``peer.state.q``/``.qd``; raises ``RuntimeError`` if
    the QP fails.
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
    result = solver.solve(False)
    if not result.success:
        raise RuntimeError("placo DynamicsSolver failed")
    return np.array(result.tau[6:])
