"""Per-step free-floating dynamics, computed once per control step (THEORY.md sections 1-2)."""
from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class State:
    """The robot's dynamics at ``(q, v)``, with the free-floating reduction.

    With ``A`` the joint-space inertia, ``h = b + g`` the nonlinear effects and the blocks
    ``A_bb`` (6x6), ``A_br`` (6xn), ``A_rr`` (nxn):

    - ``Sbar = [-A_bb^-1 A_br ; I_n]``
    - ``A* = A_rr - A_br^T A_bb^-1 A_br`` (Schur complement), ``h* = h_r - A_br^T A_bb^-1 h_b``
    - ``A* qdd_r + h* = Gamma`` and ``qdd_b = -A_bb^-1 (A_br qdd_r + h_b)``

    ``A_bb`` is Cholesky-factored once; ``A*^-1`` (n x n, reused by every level) is the joint
    block of ``A^-1``, from pinocchio's ``computeMinverse``; no dense inverse of ``A`` is formed. Kinematics are kept in a pinocchio
    ``Data`` the state holds for its lifetime (borrowed from the robot's pool), with zero joint
    acceleration, so frame accelerations read from it are the drifts ``Jdot v``.
    ``timings`` has the stages ``crba``, ``nle``, ``kinematics``, ``factorisation`` and their
    sum ``dynamics`` [us].
    """

    def __init__(self, robot, q, v, t: float = 0.0):
        tick = start = time.perf_counter_ns()
        self.robot = robot
        self.q, self.v = robot.check_configuration(q, v)
        self.t = float(t)
        model = robot.model
        self.data = data = robot.acquire_data()
        self.n = n = robot.n
        q, v = self.q, self.v
        self.timings = {}
        #: per-step values other modules compute once from this state (constraint bounds)
        self.cache = {}

        def lap(stage):
            nonlocal tick
            now = time.perf_counter_ns()
            self.timings[stage] = (now - tick) / 1e3
            tick = now

        M = pin.crba(model, data, q)                   # upper triangle filled
        self.A = A = np.where(robot.lower_triangle, M.T, M)
        lap("crba")
        self.h = pin.nonLinearEffects(model, data, q, v).copy()
        lap("nle")
        #: centroidal momentum (linear; angular about the CoM), world axes [kg m/s, kg m^2/s]
        self.centroidal_momentum = pin.computeCentroidalMomentum(model, data, q, v).copy()
        # forward kinematics with a = 0, so that frame accelerations are Jdot v; also the CoM
        self.com = pin.centerOfMass(model, data, q, v, robot.zero_velocity).copy()
        self.com_drift = data.acom[0].copy()
        pin.computeJointJacobians(model, data)
        pin.updateFramePlacements(model, data)
        lap("kinematics")

        A_bb, self.A_br, A_rr = A[:6, :6], A[:6, 6:], A[6:, 6:]
        L_bb_inv = np.linalg.inv(np.linalg.cholesky(A_bb))             # A_bb = L L^T, 6 x 6
        rhs = L_bb_inv.T @ (L_bb_inv @ np.column_stack([self.A_br, self.h[:6]]))
        self.Abb_inv_Abr, self.Abb_inv_hb = rhs[:, :-1], rhs[:, -1]     # A_bb^-1 A_br, A_bb^-1 h_b
        A_star = A_rr - self.A_br.T @ self.Abb_inv_Abr
        self.A_star = 0.5 * (A_star + A_star.T)
        # A*^-1 is the joint block of A^-1 (block inversion), which pinocchio's O(n^2) ABA-based
        # computeMinverse gives without any dense factorisation of A or A*
        M_inv = pin.computeMinverse(model, data, q)[6:, 6:]
        self.A_star_inv = np.where(robot.lower_triangle[6:, 6:], M_inv.T, M_inv)
        self.h_star = self.h[6:] - self.A_br.T @ self.Abb_inv_hb
        #: A*^-1 h*: minus the joint accelerations at zero torque [rad/s^2]
        self.free_acceleration = self.A_star_inv @ self.h_star
        #: spatial momentum of the whole robot in base coordinates, p_b = A_bb v_b + A_br qd_r
        self.base_momentum = A[:6] @ v
        lap("factorisation")
        self.timings["dynamics"] = (tick - start) / 1e3

    def __del__(self):
        data = getattr(self, "data", None)
        if data is not None:
            self.robot.release_data(data)

    @property
    def Sbar(self) -> np.ndarray:
        """``Sbar = [-A_bb^-1 A_br ; I_n]``, the dynamically consistent inverse of ``S``."""
        return np.vstack([-self.Abb_inv_Abr, np.eye(self.n)])

    # --- reduction ---------------------------------------------------------------------------
    def solve_star(self, x: np.ndarray) -> np.ndarray:
        """``A*^-1 x`` (x: n or n x k)."""
        return self.A_star_inv @ x

    def reduce(self, J: np.ndarray, drift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Task Jacobian and drift in terms of ``Gamma``: ``xdd = J* A*^-1 Gamma + d``.

        ``J* = J_r - J_b A_bb^-1 A_br`` and ``d = c - J_b A_bb^-1 h_b - J* A*^-1 h*``, with
        ``c = Jdot v``.
        """
        J_b = J[:, :6]
        J_star = J[:, 6:] - J_b @ self.Abb_inv_Abr
        d = drift - J_b @ self.Abb_inv_hb - J_star @ self.free_acceleration
        return J_star, d

    def joint_acceleration(self, tau: np.ndarray) -> np.ndarray:
        """Full ``qdd`` (6+n) produced by joint torques ``Gamma``: ``qdd_r = A*^-1 (Gamma - h*)``."""
        qdd_r = self.A_star_inv @ tau - self.free_acceleration
        qdd_b = -self.Abb_inv_Abr @ qdd_r - self.Abb_inv_hb
        return np.concatenate([qdd_b, qdd_r])

    # --- kinematics --------------------------------------------------------------------------
    def frame_placement(self, frame_id: int) -> pin.SE3:
        """World placement of a frame."""
        return self.data.oMf[frame_id]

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
