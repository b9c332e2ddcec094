"""MuJoCo as an independent plant: the robot's own URDF compiled by MuJoCo, stepped by MuJoCo.

The model is built with ``mujoco.MjSpec`` from the same URDF file pinocchio read, with

- a free joint on the root link (the floating base), at the link's frame origin;
- the URDF's masses, centres of mass and inertias as MuJoCo parses them (``<inertial>``);
- no geometry (``<visual>``/``<collision>`` removed: no contacts, no mesh files needed) and no
  constraint at all (joint limits, friction loss and contacts disabled), no joint damping,
  friction, armature or springs: the URDF's ``<dynamics>`` values, which pinocchio's ABA
  ignores, are zeroed so that both plants integrate ``A qdd + h = S^T Gamma``;
- one ``motor`` actuator per actuated joint, gear 1, no control or force clamping, in the order
  of ``robot.joint_names``, so ``ctrl = Gamma`` [N m].

State conventions, mapped exactly by :meth:`MujocoPlant.to_mujoco` / :meth:`MujocoPlant.from_mujoco`
(``R`` the base orientation, ``p`` its position):

==================  =============================  ====================================
                    pinocchio ``(q, v)``            MuJoCo ``(qpos, qvel)``
==================  =============================  ====================================
base position       ``q[0:3] = p``                  ``qpos[0:3] = p``
base orientation    ``q[3:7] = (x, y, z, w)``       ``qpos[3:7] = (w, x, y, z)``
base linear         ``v[0:3] = R^T pdot`` (base)    ``qvel[0:3] = pdot`` (world)
base angular        ``v[3:6] = omega`` (base)       ``qvel[3:6] = omega`` (body = base)
joints              pinocchio's order               by name, ``jnt_qposadr``/``jnt_dofadr``
==================  =============================  ====================================

MuJoCo's RK4 (``mjINT_RK4``, the default here) is classical Runge-Kutta on ``(qpos, qvel)``
with the quaternion moved by ``mj_integratePos``; ``implicit`` (``mjINT_IMPLICIT``) is first
order here (no damping to treat implicitly). The step ``h`` is the caller's (the simulator's
``dt / substeps``).
"""
from __future__ import annotations

import xml.etree.ElementTree as ElementTree

import numpy as np
import pinocchio as pin

from .errors import QpwbcError

INTEGRATORS = ("rk4", "implicit")


def urdf_without_geometry(path) -> str:
    """The URDF text of ``path`` with every ``<visual>`` and ``<collision>`` element removed."""
    root = ElementTree.parse(path).getroot()
    for link in root.iter("link"):
        for element in [*link.findall("visual"), *link.findall("collision")]:
            link.remove(element)
    return ElementTree.tostring(root, encoding="unicode")


def mujoco_model(robot):
    """The compiled ``mujoco.MjModel`` of ``robot``'s URDF: free root, motors, no constraint (module doc)."""
    import mujoco

    if robot.urdf is None:
        raise QpwbcError(f"the MuJoCo plant needs a robot loaded from a URDF; '{robot.name}' was built in code",
                         "--plant")
    try:
        spec = mujoco.MjSpec.from_string(urdf_without_geometry(robot.urdf))
    except (ValueError, ElementTree.ParseError) as err:
        raise QpwbcError(f"MuJoCo cannot parse {robot.urdf}: {err}", "--plant") from None
    spec.compiler.fusestatic = False          # keep every link a body, as pinocchio keeps its frames
    root = spec.worldbody.first_body()
    if not any(joint.type == mujoco.mjtJoint.mjJNT_FREE for joint in root.joints):
        root.add_freejoint(name="root_joint")
    for joint in spec.joints:
        joint.damping[:], joint.stiffness[:], joint.frictionloss, joint.armature = 0.0, 0.0, 0.0, 0.0
        joint.limited = joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
    for name in robot.joint_names:
        actuator = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_motor()
        actuator.gear[:] = [1, 0, 0, 0, 0, 0]
        actuator.ctrllimited = actuator.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    spec.option.gravity = robot.model.gravity.linear
    spec.option.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONSTRAINT | mujoco.mjtDisableBit.mjDSBL_SPRING
                                 | mujoco.mjtDisableBit.mjDSBL_DAMPER | mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL)
    return spec.compile()


class MujocoPlant:
    """MuJoCo steps the robot: ``step(q, v, tau, h)`` maps the state in, runs ``mj_step`` once, maps it out.

    The plant keeps no state between steps: each step starts from the ``(q, v)`` it is given.
    """

    name = "mujoco"

    def __init__(self, robot, integrator: str = "rk4"):
        import mujoco

        if integrator not in INTEGRATORS:
            raise QpwbcError(f"expected one of {INTEGRATORS}, got '{integrator}'", "integrator")
        self.robot, self.integrator = robot, integrator
        self.model = model = mujoco_model(robot)
        model.opt.integrator = (mujoco.mjtIntegrator.mjINT_RK4 if integrator == "rk4"
                                else mujoco.mjtIntegrator.mjINT_IMPLICIT)
        self.data = mujoco.MjData(model)
        self._mj_step = mujoco.mj_step
        pin_q, pin_v, mj_q, mj_v = [], [], [], []
        for joint_id in range(2, robot.model.njoints):
            joint, name = robot.model.joints[joint_id], robot.model.names[joint_id]
            mj_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if joint.nq != 1 or joint.nv != 1 or mj_id < 0:
                raise QpwbcError(f"joint '{name}' is not a one-coordinate joint MuJoCo also has", "--plant")
            pin_q.append(joint.idx_q)
            pin_v.append(joint.idx_v)
            mj_q.append(model.jnt_qposadr[mj_id])
            mj_v.append(model.jnt_dofadr[mj_id])
        if model.nq != robot.nq or model.nv != robot.nv or model.nu != robot.n:
            raise QpwbcError(f"MuJoCo's model has nq={model.nq}, nv={model.nv}, nu={model.nu}; pinocchio's "
                             f"nq={robot.nq}, nv={robot.nv}, n={robot.n}", "--plant")
        self._pin_q, self._pin_v = np.array(pin_q), np.array(pin_v)
        self._mj_q, self._mj_v = np.array(mj_q), np.array(mj_v)

    def describe(self) -> str:
        """One line: engine version, integrator."""
        import mujoco

        return f"MuJoCo {mujoco.__version__}, {'RK4' if self.integrator == 'rk4' else 'implicit Euler'}"

    @staticmethod
    def _rotation(quaternion_xyzw) -> np.ndarray:
        x, y, z, w = quaternion_xyzw
        return pin.Quaternion(w, x, y, z).toRotationMatrix()

    def to_mujoco(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """``(qpos, qvel)`` of pinocchio's ``(q, v)``: table in the module docstring."""
        qpos, qvel = np.empty(self.model.nq), np.empty(self.model.nv)
        qpos[0:3], qpos[3], qpos[4:7] = q[0:3], q[6], q[3:6]
        qvel[0:3], qvel[3:6] = self._rotation(q[3:7]) @ v[0:3], v[3:6]
        qpos[self._mj_q], qvel[self._mj_v] = q[self._pin_q], v[self._pin_v]
        return qpos, qvel

    def from_mujoco(self, qpos, qvel) -> tuple[np.ndarray, np.ndarray]:
        """pinocchio's ``(q, v)`` of MuJoCo's ``(qpos, qvel)``: the inverse of :meth:`to_mujoco`."""
        q, v = np.empty(self.robot.nq), np.empty(self.robot.nv)
        q[0:3], q[3:6], q[6] = qpos[0:3], qpos[4:7], qpos[3]
        v[0:3], v[3:6] = self._rotation(q[3:7]).T @ qvel[0:3], qvel[3:6]
        q[self._pin_q], v[self._pin_v] = qpos[self._mj_q], qvel[self._mj_v]
        return q, v

    def step(self, q, v, tau, h: float):
        """``(q, v)`` after one MuJoCo step of ``h`` [s] with ``ctrl = tau`` [N m] (held constant)."""
        data = self.data
        self.model.opt.timestep = h
        data.qpos[:], data.qvel[:] = self.to_mujoco(q, v)
        data.ctrl[:] = tau
        self._mj_step(self.model, data)
        return self.from_mujoco(data.qpos, data.qvel)
