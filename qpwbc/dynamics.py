"""Per-step free-floating dynamics, computed once per control step (docs/theory.md sections 1-2)."""
from __future__ import annotations

import time
from functools import cached_property

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def cholesky_upper(matrix: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor ``U`` (``matrix = U^T U``) from the upper triangle of ``matrix``."""
    U, info = lapack.dpotrf(matrix, lower=0)
    if info:
        raise np.linalg.LinAlgError(f"matrix not positive definite (LAPACK dpotrf info {info})")
    return U


class State:
    """The robot's dynamics at ``(q, v)``, with the free-floating reduction.

    With ``A`` the joint-space inertia, ``h = b + g`` the nonlinear effects and the blocks
    ``A_bb`` (6x6), ``A_br`` (6xn), ``A_rr`` (nxn):

    - ``Sbar = [-A_bb^-1 A_br ; I_n]``
    - ``A* = A_rr - A_br^T A_bb^-1 A_br`` (Schur complement), ``h* = h_r - A_br^T A_bb^-1 h_b``
    - ``A* qdd_r + h* = Gamma`` and ``qdd_b = -A_bb^-1 (A_br qdd_r + h_b)``

    ``A_bb`` and ``A*`` are Cholesky-factored once (LAPACK, straight from the upper triangle
    pinocchio's CRBA fills); ``A*^-1`` is formed from that factor only when first read (the
    analytic controller reads it, the cascade never does); no inverse of ``A`` is formed.
    Kinematics are kept in a pinocchio ``Data`` the state holds for its lifetime (borrowed from
    the robot's pool), with zero joint acceleration, so frame accelerations read from it are the
    drifts ``Jdot v``. ``timings`` has the stages ``input``, ``crba``, ``nle``, ``kinematics``,
    ``factorisation`` and their sum ``dynamics`` [us].
    """

    def __init__(self, robot, q, v, t: float = 0.0):
        tick = start = time.perf_counter_ns()
        self.robot = robot
        self.q, self.v = q, v = robot.check_configuration(q, v)
        self.t = float(t)
        model = robot.model
        self.data = data = robot.acquire_data()
        self.n = robot.n
        self.timings = timings = {}
        #: per-step values other modules compute once from this state (constraint bounds)
        self.cache = {}

        tick = time.perf_counter_ns()
        timings["input"] = (tick - start) / 1e3       # the checks of q and v, a Data from the pool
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

        self.A_br = A_br = M[:6, 6:]
        X = lapack.dpotrs(cholesky_upper(M[:6, :6]), np.column_stack([A_br, h[:6]]), lower=0)[0]
        self.Abb_inv_Abr, self.Abb_inv_hb = X[:, :-1], X[:, -1]          # A_bb^-1 A_br, A_bb^-1 h_b
        A_star = M[6:, 6:] - A_br.T @ self.Abb_inv_Abr                   # upper triangle valid
        self.A_star = np.where(robot.lower_triangle[6:, 6:], A_star.T, A_star)
        self._U_star = cholesky_upper(self.A_star)                      # A* = U^T U
        self.h_star = h[6:] - A_br.T @ self.Abb_inv_hb
        #: A*^-1 h*: minus the joint accelerations at zero torque [rad/s^2]
        self.free_acceleration = self.solve_star(self.h_star)
        now = time.perf_counter_ns()
        timings["factorisation"] = (now - tick) / 1e3
        timings["dynamics"] = (now - start) / 1e3

    def __del__(self):
        data = getattr(self, "data", None)
        if data is not None:
            self.robot.release_data(data)

    @cached_property
    def A(self) -> np.ndarray:
        """The joint-space inertia ``A`` ((6+n) x (6+n), symmetric)."""
        return np.where(self.robot.lower_triangle, self._M.T, self._M)

    @cached_property
    def A_star_inv(self) -> np.ndarray:
        """``A*^-1`` (n x n), from the Cholesky factor of ``A*``."""
        inverse = lapack.dpotri(self._U_star, lower=0)[0]              # upper triangle
        return np.where(self.robot.lower_triangle[6:, 6:], inverse.T, inverse)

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

    # --- reduction ---------------------------------------------------------------------------
    def solve_star(self, x: np.ndarray) -> np.ndarray:
        """``A*^-1 x`` (x: n or n x k), by two triangular solves with the Cholesky factor."""
        return lapack.dpotrs(self._U_star, x, lower=0)[0]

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
        return self.full_acceleration(self.solve_star(tau) - self.free_acceleration)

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
