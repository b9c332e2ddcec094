"""Hard constraints: joint limits as bounds on the joint accelerations (docs/theory.md, section 5).

Each constraint gives rows ``lo <= G qdd_r <= hi`` on the joint accelerations; since
``Gamma = A* qdd_r + h*``, a torque bound is a row of ``A*`` and a joint-acceleration bound a row
of the identity. The rows and the reports are computed by the compiled core
(``qpwbc._core.JointLimit``); these classes check the arguments and pick the bounded joints.
"""
from __future__ import annotations

import numpy as np

from . import _core
from .command import ConstraintReport
from .errors import QpwbcError, require_finite


class Constraint:
    """Per-joint bounds over the actuated joints, each joint switchable off by name.

    ``relaxable``: the least-violation level may widen these bounds when they cannot all hold.
    Subclasses set ``bounded`` (per joint: whether it has a finite limit) and build ``core``.
    """

    name = "constraint"
    relaxable = True

    def __init__(self, robot, disabled=(), name: str | None = None):
        self.robot = robot
        self.name = name or self.name
        self.enabled = np.ones(robot.n, dtype=bool)
        for joint in disabled:
            self.enabled[robot.joint_index(joint, f"{self.name}.disabled")] = False

    def _positive(self, value, field: str):
        """``value`` (a number or one per joint) if every entry is finite and positive, else a located error."""
        checked = require_finite(value, f"{self.name}.{field}")
        if not np.all(checked > 0):
            raise QpwbcError(f"expected a positive {field}, got {value}", f"{self.name}.{field}")
        return value

    def _positive(self, value, field: str):
        """``value`` (a number or one per joint) if every entry is finite and positive, else a located error."""
        checked = require_finite(value, f"{self.name}.{field}")
        if not np.all(checked > 0):
            raise QpwbcError(f"expected a positive {field}, got {value}", f"{self.name}.{field}")
        return value

    def _per_joint(self, base, overrides: dict | None, field: str) -> np.ndarray:
        values = np.array(base, dtype=float) * np.ones(self.robot.n)
        for joint, value in (overrides or {}).items():
            value = float(require_finite(value, f"{self.name}.{field}.{joint}"))
            if value <= 0:
                raise QpwbcError(f"expected a positive value, got {value}", f"{self.name}.{field}.{joint}")
            values[self.robot.joint_index(joint, f"{self.name}.{field}")] = value
        return values

    @property
    def rows(self) -> np.ndarray:
        """Indices of the enabled joints with a finite limit: one bound row each."""
        return np.flatnonzero(self.enabled & self.bounded)

    def acceleration_rows(self, state):
        """``(G, lo, hi)``: the rows ``lo <= G qdd_r <= hi`` at ``state``."""
        return self.core.bounds(state.sample)

    def quantity(self, state, tau, qdd):
        """``(value, lo, hi)`` per row (joint :attr:`rows`): the physical quantity under the command
        ``(tau, qdd)`` (torque, next-step velocity, worse of current and next-step position) and its limits."""
        return self.core.quantity(state.sample, tau, qdd)

    def report(self, state, tau, qdd) -> ConstraintReport:
        """Active: a bound reached within 1e-6 (relative); violated: the physical quantity (torque,
        next-step velocity, worse of current and next-step position) past its limit by > 1e-6."""
        out = _core.LimitReport()
        self.core.report(state.sample, tau, qdd, out)
        return ConstraintReport(self.name, out.active, out.violated, out.violation,
                                [self.robot.joint_names[i] for i in out.joints])


class TorqueLimits(Constraint):
    """``-tau_max <= Gamma <= tau_max`` [N m]: ``scale`` times the model's effort limits, or per-joint overrides [N m].

    Never relaxed: a motor cannot exceed them.
    """

    name = "torque_limits"
    relaxable = False

    def __init__(self, robot, overrides: dict | None = None, scale: float = 1.0, disabled=(), name=None):
        super().__init__(robot, disabled, name)
        self.tau_max = self._per_joint(self._positive(scale, "scale") * robot.tau_max, overrides, "overrides")
        self.bounded = np.isfinite(self.tau_max)
        rows = self.rows
        self.core = _core.TorqueLimit(self.name, rows.tolist(), self.tau_max[rows])


def check_period(dt: float, name: str) -> float:
    """A positive finite control period [s], or a located error."""
    if not (np.isfinite(dt) and dt > 0):
        raise QpwbcError(f"expected a positive control period dt, got {dt}", f"{name}.dt")
    return float(dt)


class JointVelocityLimits(Constraint):
    """``|qd + dt qdd| <= qd_max`` [rad/s] over one control step: ``(-qd_max - qd)/dt <= qdd <= (qd_max - qd)/dt``.

    ``qd_max`` is ``scale`` times the model's velocity limits, or per-joint overrides [rad/s]."""

    name = "joint_velocity_limits"

    def __init__(self, robot, dt: float, overrides: dict | None = None, scale: float = 1.0, disabled=(), name=None):
        super().__init__(robot, disabled, name)
        self.dt = check_period(dt, self.name)
        self.qd_max = self._per_joint(self._positive(scale, "scale") * robot.qd_max, overrides, "overrides")
        self.bounded = np.isfinite(self.qd_max)
        rows = self.rows
        self.core = _core.VelocityLimit(self.name, rows.tolist(), self.dt, self.qd_max[rows])


class JointPositionLimits(Constraint):
    """``q_min + margin <= q_next <= q_max - margin`` [rad], plus viability with deceleration ``qdd_max`` [rad/s^2].

    ``q_next = q + dt qd + dt^2 qdd / 2``; viability keeps ``qd_next^2 <= 2 qdd_max (q_max - q_next)``
    (and its mirror at ``q_min``): the joint can still stop before the limit. Joints without
    finite limits are skipped.
    """

    name = "joint_position_limits"

    def __init__(self, robot, dt: float, margin: float = 0.0, qdd_max=50.0, overrides: dict | None = None,
                 disabled=(), name=None):
        super().__init__(robot, disabled, name)
        self.dt = check_period(dt, self.name)
        if not (np.isfinite(margin) and margin >= 0):
            raise QpwbcError(f"expected a non-negative margin, got {margin}", f"{self.name}.margin")
        self.q_lo, self.q_hi = robot.q_min + margin, robot.q_max - margin
        if np.any(self.q_lo > self.q_hi):
            raise QpwbcError("the margin is larger than half a joint's range", f"{self.name}.margin")
        self.qdd_max = self._per_joint(self._positive(qdd_max, "qdd_max"), overrides, "qdd_max")
        q_index = np.array(robot.joint_q_index)
        self.bounded = np.isfinite(self.q_lo) & np.isfinite(self.q_hi) & (q_index >= 0)
        rows = self.rows
        self.core = _core.PositionLimit(self.name, rows.tolist(), q_index[rows].tolist(), self.dt,
                                        self.q_lo[rows], self.q_hi[rows], self.qdd_max[rows])
