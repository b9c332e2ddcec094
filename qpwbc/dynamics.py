"""Per-step free-floating dynamics, computed once per control step (docs/theory.md, sections 1-2).

Every rigid-body quantity of a step is computed inside the compiled core, by pinocchio's C++
library (``qpwbc._core.RobotSample`` over ``qpwbc._core.RigidBodyModel``, a copy of
``robot.model``): no pinocchio call from Python and no array handed over per step. The core holds
them, and the free-floating reduction once a controller (or a property here) first needs it, for the
controllers, which read them without a copy.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from time import perf_counter_ns
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from . import _core
from .errors import QpwbcError


@dataclass
class Workspace:
    """What a live :class:`State` holds for its lifetime: the core's sample (with its own C++
    pinocchio ``Data``) and, once :attr:`State.data` was read, a Python pinocchio ``Data``."""

    sample: _core.RobotSample
    data: pin.Data | None = None


class DynamicsClock(NamedTuple):
    """When a :class:`State` was computed (``perf_counter_ns``: start, arrays ready, done): what a
    command keeps to report the state's stages without keeping the state (and its pooled workspace)
    alive; the core's stage times come with the command's report (``StepReport.sample``)."""

    start: int
    tick: int
    now: int

    @property
    def dynamics(self) -> float:
        """The whole state's computation [us]."""
        return (self.now - self.start) / 1e3

    def timings(self, stages: _core.SampleTimes, reduction: float = 0.0) -> dict[str, float]:
        """``input`` (a workspace from the pool), the core's ``stages`` ``crba``, ``nle``,
        ``kinematics`` and ``factorisation``, and their sum ``dynamics`` [us]; ``reduction`` [us], the
        free-floating reduction made after the state was computed (by the first controller that
        needed it), is part of ``factorisation``."""
        return {"input": (self.tick - self.start) / 1e3, "crba": stages.crba, "nle": stages.nle,
                "kinematics": stages.kinematics, "factorisation": stages.factorisation + reduction,
                "dynamics": self.dynamics + reduction}


class State:
    """The robot's dynamics at ``(q, v)``, with the free-floating reduction (made on first use).

    With ``A`` the joint-space inertia, ``h = b + g`` the nonlinear effects and the blocks
    ``A_bb`` (6x6), ``A_br`` (6xn), ``A_rr`` (nxn):

    - ``Sbar = [-A_bb^-1 A_br ; I_n]``
    - ``A* = A_rr - A_br^T A_bb^-1 A_br`` (Schur complement), ``h* = h_r - A_br^T A_bb^-1 h_b``
    - ``A* qdd_r + h* = Gamma`` and ``qdd_b = -A_bb^-1 (A_br qdd_r + h_b)``

    One call into the core computes, with pinocchio's C++ library on the state's own ``Data``:
    ``crba`` (``A``), ``nonLinearEffects`` (``h``; its forward pass leaves the twists and, less the
    gravity field ``R_i^T g``, the joint accelerations at ``qdd = 0``, so ``forwardKinematics`` is not
    called: the world placements are composed from the relative ones), ``computeJointJacobians`` and
    ``updateFramePlacements``, then factors ``A_bb`` (Cholesky; no inverse of ``A`` is formed). The
    reduction (``A*``, ``h*`` and the Cholesky factor of ``A*``) is made once, on first use: by a
    free-floating controller, or by a property below; a controller with contacts or an actuated base
    reduces the dynamics its own way and never needs it. Because the joint
    acceleration is zero, frame accelerations are the drifts ``Jdot v``. A frame's LOCAL_WORLD_ALIGNED Jacobian, drift, twist
    and placement (:meth:`frame_jacobian` and its siblings) and the centre-of-mass quantities
    (:attr:`com` and its siblings) are computed from that state in the core on first use; a
    controller's core samples the frames its tasks and contacts read itself. The workspace (core sample) is borrowed
    from the robot's pool for the state's lifetime, so a later state does not change this one.
    ``timings`` has the stages ``input``, ``crba``, ``nle``, ``kinematics``, ``factorisation`` (the
    reduction included once it is made) and their sum ``dynamics`` [us].
    """

    _workspace = None   # until the pool gives one

    def __init__(self, robot, q, v, t: float = 0.0):
        start = perf_counter_ns()
        self.robot, self.t, self.n = robot, float(t), robot.n
        pool = robot._workspaces   # Robot.acquire_workspace, without its call when the pool has one
        self._workspace = workspace = pool.pop() if pool else robot.acquire_workspace()
        self.sample = sample = workspace.sample
        tick = perf_counter_ns()   # a workspace from the pool: the stage "input"
        try:
            try:   # float64 vectors, the usual case, go in as they are: no NumPy call (10 k instructions) a step
                positive_definite = sample.update(q, v)   # checks their values too (finite, unit quaternion)
            except TypeError:   # anything else as float arrays (or the located error on its shape)
                q, v = robot.configuration_arrays(q, v)
                positive_definite = sample.update(np.ascontiguousarray(q), np.ascontiguousarray(v))
        except ValueError as err:
            robot.check_configuration(q, v)   # names the field and what was wrong
            raise QpwbcError(str(err), "q, v") from None   # refused within rounding of Python's check
        self.q, self.v = q, v
        # DynamicsClock(start, tick, now), without the Python-level __new__ of a NamedTuple
        self.clock = tuple.__new__(DynamicsClock, (start, tick, perf_counter_ns()))
        if not positive_definite:
            raise np.linalg.LinAlgError("the inertia A_bb is not positive definite")

    @property
    def timings(self) -> dict[str, float]:
        """The stages of this state's computation [us] (:meth:`DynamicsClock.timings`), the reduction
        included once it is made."""
        stages = self.sample.times
        return self.clock.timings(stages, stages.reduction)

    def __del__(self):
        workspace = self._workspace
        if workspace is not None:
            self.robot._workspaces.append(workspace)   # back in the robot's pool

    # --- what the core holds -------------------------------------------------------------------
    def _frame(self, frame_id: int):
        """The core's sample of a frame (``jacobian``, ``drift``, ``velocity``, ``rotation``,
        ``translation``), computed on first use."""
        try:
            return self.sample.sample_frame(frame_id)
        except (IndexError, TypeError):
            raise QpwbcError(f"{frame_id!r} is not a frame id of this model (0 to {self.sample.nframes - 1})",
                             "frame", self.robot.name) from None

    @cached_property
    def data(self) -> pin.Data:
        """A Python pinocchio ``Data`` at this state, with what the core's holds: ``crba``,
        ``nonLinearEffects``, ``forwardKinematics(q, v, 0)``, ``computeJointJacobians``,
        ``updateFramePlacements``.

        Computed by Python's pinocchio when first read (a control step never reads it), on a
        ``Data`` the state's workspace keeps.
        """
        workspace, model, q, v = self._workspace, self.robot.model, self.q, self.v
        if workspace.data is None:
            workspace.data = model.createData()
        data = workspace.data
        pin.crba(model, data, q)
        pin.nonLinearEffects(model, data, q, v)
        pin.forwardKinematics(model, data, q, v, self.robot.zero_velocity)
        pin.computeJointJacobians(model, data)
        pin.updateFramePlacements(model, data)
        return data

    # --- the reduction, as arrays --------------------------------------------------------------
    @cached_property
    def A(self) -> np.ndarray:
        """The joint-space inertia ``A`` ((6+n) x (6+n), symmetric)."""
        return self.sample.inertia

    @cached_property
    def _reduction(self):
        """The core's free-floating reduction at this state, made on first use."""
        try:
            return self.sample.dynamics
        except RuntimeError as err:   # A* is not positive definite
            raise np.linalg.LinAlgError(str(err)) from None

    @cached_property
    def h(self) -> np.ndarray:
        """The nonlinear effects ``h = C(q, v) v + g(q)`` (6+n)."""
        return self.sample.nonlinear

    @cached_property
    def A_star(self) -> np.ndarray:
        """``A*`` (n x n, symmetric), the generalized inertia."""
        return self._reduction.joint_inertia

    @cached_property
    def h_star(self) -> np.ndarray:
        """``h* = h_r - A_br^T A_bb^-1 h_b`` (n)."""
        return self._reduction.joint_bias

    @cached_property
    def zero_torque_acceleration(self) -> np.ndarray:
        """``qdd_r`` at zero torque, ``-A*^-1 h*`` [rad/s^2]."""
        return self._reduction.zero_torque_acceleration

    @cached_property
    def Abb_inv_Abr(self) -> np.ndarray:
        """``A_bb^-1 A_br`` (6 x n)."""
        return self._reduction.base_coupling

    @cached_property
    def Abb_inv_hb(self) -> np.ndarray:
        """``A_bb^-1 h_b`` (6)."""
        return self._reduction.base_bias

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
        """``(com, Jdot v of the CoM, centroidal momentum)``, computed in the core on first use."""
        com = self.sample.sample_com()
        return com.position, com.drift, pin.Force(com.momentum)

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
        return self._reduction.solve_joint_inertia(np.asarray(x, dtype=float))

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
        frame = self._frame(frame_id)
        return pin.SE3(frame.rotation, frame.translation)

    def frame_pose(self, name: str) -> pin.SE3:
        """World pose of the frame called ``name`` (a copy: ``.translation`` [m], ``.rotation``)."""
        return pin.SE3(self.data.oMf[self.robot.frame_id(name)])

    def frame_jacobian(self, frame_id: int) -> np.ndarray:
        """6 x nv frame Jacobian, LOCAL_WORLD_ALIGNED: rows (linear, angular) in world axes."""
        return self._frame(frame_id).jacobian

    def frame_velocity(self, frame_id: int) -> np.ndarray:
        """Frame twist (linear, angular) in world axes, at the frame origin [m/s, rad/s]."""
        return self._frame(frame_id).velocity

    def frame_drift(self, frame_id: int) -> np.ndarray:
        """``Jdot v`` of :meth:`frame_jacobian`: the classical acceleration at zero ``qdd``."""
        return self._frame(frame_id).drift

    def com_jacobian(self) -> np.ndarray:
        """3 x nv CoM Jacobian (world axes); its drift is ``self.com_drift``."""
        return self.sample.sample_com().jacobian

    def world_momentum(self) -> np.ndarray:
        """Total spatial momentum about the world origin, world axes: ``(p, L_com + c x p)``."""
        linear, angular = self.centroidal_momentum.linear, self.centroidal_momentum.angular
        return np.concatenate([linear, angular + np.cross(self.com, linear)])
