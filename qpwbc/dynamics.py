"""Per-step free-floating dynamics, computed once per control step (docs/theory.md, sections 1-2).

pinocchio computes every rigid-body quantity; the compiled core (``qpwbc._core.RobotSample``)
holds them with the free-floating reduction for the controllers, which read them without a copy.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pinocchio as pin

from . import _core

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass
class Workspace:
    """What a live :class:`State` holds for its lifetime: a pinocchio ``Data`` and the core's sample."""

    data: pin.Data
    sample: _core.RobotSample


class State:
    """The robot's dynamics at ``(q, v)``, with the free-floating reduction.

    With ``A`` the joint-space inertia, ``h = b + g`` the nonlinear effects and the blocks
    ``A_bb`` (6x6), ``A_br`` (6xn), ``A_rr`` (nxn):

    - ``Sbar = [-A_bb^-1 A_br ; I_n]``
    - ``A* = A_rr - A_br^T A_bb^-1 A_br`` (Schur complement), ``h* = h_r - A_br^T A_bb^-1 h_b``
    - ``A* qdd_r + h* = Gamma`` and ``qdd_b = -A_bb^-1 (A_br qdd_r + h_b)``

    The core factors ``A_bb`` and ``A*`` once (Cholesky); no inverse of ``A`` is formed.
    Kinematics are kept in a pinocchio ``Data`` the state holds for its lifetime (borrowed from
    the robot's pool), with zero joint acceleration, so frame accelerations read from it are the
    drifts ``Jdot v``. The frames the controllers use are copied into the core's sample on first
    use (:meth:`sample_frames`). ``timings`` has the stages ``input``, ``crba``, ``nle``,
    ``kinematics``, ``factorisation`` and their sum ``dynamics`` [us].
    """

    def __init__(self, robot, q, v, t: float = 0.0):
        tick = start = time.perf_counter_ns()
        self.robot = robot
        self.q, self.v = q, v = robot.check_configuration(q, v)
        self.t = float(t)
        model = robot.model
        self._workspace = robot.acquire_workspace()
        self.data = data = self._workspace.data
        self.sample = self._workspace.sample
        self.n = robot.n
        self.timings = timings = {}
        #: per-step values other modules compute once from this state (constraint bounds)
        self.cache = {}

        tick = time.perf_counter_ns()
        timings["input"] = (tick - start) / 1e3       # the checks of q and v, a workspace from the pool
        self._M = M = pin.crba(model, data, q)        # upper triangle filled
        now = time.perf_counter_ns()
        timings["crba"], tick = (now - tick) / 1e3, now
        self.h = h = pin.nonLinearEffects(model, data, q, v).copy()
        now = time.perf_counter_ns()
        timings["nle"], tick = (now - tick) / 1e3, now
        # forward kinematics with a = 0, so that frame accelerations are Jdot v
        pin.forwardKinematics(model, data, q, v, robot.zero_velocity)
        pin.computeJointJacobians(model, data)
        pin.updateFramePlacements(model, data)
        now = time.perf_counter_ns()
        timings["kinematics"], tick = (now - tick) / 1e3, now
        if not self.sample.update(q, v, M, h):
            raise np.linalg.LinAlgError("the inertia A_bb or A* is not positive definite")
        now = time.perf_counter_ns()
        timings["factorisation"] = (now - tick) / 1e3
        timings["dynamics"] = (now - start) / 1e3

    def __del__(self):
        workspace = getattr(self, "_workspace", None)
        if workspace is not None:
            self.robot.release_workspace(workspace)

    # --- what the core holds -------------------------------------------------------------------
    def sample_frames(self, frame_ids) -> None:
        """Copy the LOCAL_WORLD_ALIGNED Jacobian, drift, twist and placement of each frame into the
        core's sample (each frame once per state)."""
        model, data, sample = self.robot.model, self.data, self.sample
        for frame_id in frame_ids:
            if not sample.has_frame(frame_id):
                placement = data.oMf[frame_id]
                sample.set_frame(frame_id, pin.getFrameJacobian(model, data, frame_id, LWA),
                                 pin.getFrameClassicalAcceleration(model, data, frame_id, LWA).vector,
                                 pin.getFrameVelocity(model, data, frame_id, LWA).vector,
                                 placement.rotation, placement.translation)

    def sample_com(self) -> None:
        """Copy the CoM Jacobian, drift and position into the core's sample (once per state)."""
        if not self.sample.has_com:
            self.sample.set_com(self.com_jacobian(), self.com_drift, self.com)

    # --- the reduction, as arrays --------------------------------------------------------------
    @cached_property
    def A(self) -> np.ndarray:
        """The joint-space inertia ``A`` ((6+n) x (6+n), symmetric)."""
        return np.triu(self._M) + np.triu(self._M, 1).T

    @cached_property
    def A_star(self) -> np.ndarray:
        """``A*`` (n x n, symmetric), the generalized inertia."""
        return self.sample.dynamics.joint_inertia

    @cached_property
    def h_star(self) -> np.ndarray:
        """``h* = h_r - A_br^T A_bb^-1 h_b`` (n)."""
        return self.sample.dynamics.joint_bias

    @cached_property
    def zero_torque_acceleration(self) -> np.ndarray:
        """``qdd_r`` at zero torque, ``-A*^-1 h*`` [rad/s^2]."""
        return self.sample.dynamics.zero_torque_acceleration

    @cached_property
    def Abb_inv_Abr(self) -> np.ndarray:
        """``A_bb^-1 A_br`` (6 x n)."""
        return self.sample.dynamics.base_coupling

    @cached_property
    def Abb_inv_hb(self) -> np.ndarray:
        """``A_bb^-1 h_b`` (6)."""
        return self.sample.dynamics.base_bias

    @cached_property
    def A_star_inv(self) -> np.ndarray:
        """``A*^-1`` (n x n), from the Cholesky factor of ``A*``."""
        return self.solve_star(np.eye(self.n))

    @cached_property
    def base_momentum(self) -> np.ndarray:
        """Spatial momentum of the whole robot in base coordinates, ``p_b = A_bb v_b + A_br qd_r``."""
        return self.A[:6] @ self.v

    @cached_property
    def _centre_of_mass(self):
        """``(com, Jdot v of the CoM, centroidal momentum)``, computed on first use; the last pass
        (``a = 0``) leaves the kinematics the frame accessors read as they were."""
        model, data, q, v = self.robot.model, self.data, self.q, self.v
        momentum = pin.computeCentroidalMomentum(model, data, q, v).copy()
        com = pin.centerOfMass(model, data, q, v, self.robot.zero_velocity).copy()
        return com, data.acom[0].copy(), momentum

    @property
    def com(self) -> np.ndarray:
        """Centre of mass, world [m]."""
        return self._centre_of_mass[0]

    @property
    def com_drift(self) -> np.ndarray:
        """``Jdot v`` of the CoM Jacobian [m/s^2]."""
        return self._centre_of_mass[1]

    @property
    def centroidal_momentum(self) -> pin.Force:
        """Centroidal momentum (linear; angular about the CoM), world axes [kg m/s, kg m^2/s]."""
        return self._centre_of_mass[2]

    @property
    def Sbar(self) -> np.ndarray:
        """``Sbar = [-A_bb^-1 A_br ; I_n]``, the dynamically consistent inverse of ``S``."""
        return np.vstack([-self.Abb_inv_Abr, np.eye(self.n)])

    def solve_star(self, x: np.ndarray) -> np.ndarray:
        """``A*^-1 x`` (x: n or n x k), from the core's Cholesky factor of ``A*``."""
        return self.sample.dynamics.solve_joint_inertia(np.asarray(x, dtype=float))

    def reduce(self, J: np.ndarray, drift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Task Jacobian and drift in terms of ``Gamma``: ``xdd = J* A*^-1 Gamma + d``.

        ``J* = J_r - J_b A_bb^-1 A_br`` and ``d = c - J_b A_bb^-1 h_b - J* A*^-1 h*``, with
        ``c = Jdot v``.
        """
        J_b = J[:, :6]
        J_star = J[:, 6:] - J_b @ self.Abb_inv_Abr
        d = drift - J_b @ self.Abb_inv_hb + J_star @ self.zero_torque_acceleration
        return J_star, d

    def joint_acceleration(self, tau: np.ndarray) -> np.ndarray:
        """Full ``qdd`` (6+n) produced by joint torques ``Gamma``: ``qdd_r = A*^-1 (Gamma - h*)``."""
        return self.full_acceleration(self.solve_star(tau) + self.zero_torque_acceleration)

    def full_acceleration(self, qdd_r: np.ndarray) -> np.ndarray:
        """``(qdd_b, qdd_r)`` with the base acceleration ``qdd_b = -A_bb^-1 (A_br qdd_r + h_b)`` (zero base wrench)."""
        return np.concatenate([-self.Abb_inv_Abr @ qdd_r - self.Abb_inv_hb, qdd_r])

    # --- kinematics --------------------------------------------------------------------------
    def frame_placement(self, frame_id: int) -> pin.SE3:
        """World placement of a frame."""
        return self.data.oMf[frame_id]

    def frame_pose(self, name: str) -> pin.SE3:
        """World pose of the frame called ``name`` (a copy: ``.translation`` [m], ``.rotation``)."""
        return pin.SE3(self.data.oMf[self.robot.frame_id(name)])

    def frame_jacobian(self, frame_id: int) -> np.ndarray:
        """6 x nv frame Jacobian, LOCAL_WORLD_ALIGNED: rows (linear, angular) in world axes."""
        return pin.getFrameJacobian(self.robot.model, self.data, frame_id, LWA)

    def frame_velocity(self, frame_id: int) -> np.ndarray:
        """Frame twist (linear, angular) in world axes, at the frame origin [m/s, rad/s]."""
        return pin.getFrameVelocity(self.robot.model, self.data, frame_id, LWA).vector

    def frame_drift(self, frame_id: int) -> np.ndarray:
        """``Jdot v`` of :meth:`frame_jacobian`: the classical acceleration at zero ``qdd``."""
        return pin.getFrameClassicalAcceleration(self.robot.model, self.data, frame_id, LWA).vector

    def com_jacobian(self) -> np.ndarray:
        """3 x nv CoM Jacobian (world axes); its drift is ``self.com_drift``."""
        return pin.jacobianCenterOfMass(self.robot.model, self.data, self.q, False)

    def world_momentum(self) -> np.ndarray:
        """Total spatial momentum about the world origin, world axes: ``(p, L_com + c x p)``."""
        linear, angular = self.centroidal_momentum.linear, self.centroidal_momentum.angular
        return np.concatenate([linear, angular + np.cross(self.com, linear)])
