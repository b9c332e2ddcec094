"""Hard constraints as linear inequalities on the joint torques ``Gamma`` (THEORY.md section 5).

Each constraint turns the state into rows ``lo <= G Gamma <= hi``. Joint accelerations are
linear in ``Gamma``: ``qdd_r = A*^-1 (Gamma - h*)``, so a bound ``a_lo <= qdd_r <= a_hi`` on the
selected joints ``E`` is ``a_lo + E A*^-1 h* <= E A*^-1 Gamma <= a_hi + E A*^-1 h*``.
"""
from __future__ import annotations

import numpy as np

from .command import ConstraintReport
from .errors import QpwbcError, require_finite


class Constraint:
    """Per-joint bounds over the robot's actuated joints, each switchable off by name.

    Subclasses give ``limits(state)``: the bounded quantity's ``(lo, hi)`` per joint, and
    ``quantity(state, tau, qdd)``: its value under a command, both in natural units.
    ``relaxable``: the least-violation level may widen these bounds when they cannot all hold.
    """

    name = "constraint"
    relaxable = True

    def __init__(self, robot, disabled=(), name: str | None = None):
        self.robot = robot
        self.name = name or self.name
        self.enabled = np.ones(robot.n, dtype=bool)
        for joint in disabled:
            self.enabled[robot.joint_index(joint, f"{self.name}.disabled")] = False

    def _per_joint(self, base: np.ndarray, overrides: dict | None, field: str) -> np.ndarray:
        values = np.array(base, dtype=float)
        for joint, value in (overrides or {}).items():
            value = float(require_finite(value, f"{self.name}.{field}.{joint}"))
            if value <= 0:
                raise QpwbcError(f"expected a positive limit, got {value}", f"{self.name}.{field}.{joint}")
            values[self.robot.joint_index(joint, f"{self.name}.{field}")] = value
        return values

    def rows(self, state) -> np.ndarray:
        """Joints this constraint bounds: enabled ones with a finite limit."""
        lo, hi = self.limits(state)
        return np.flatnonzero(self.enabled & (np.isfinite(lo) | np.isfinite(hi)))

    def bounds(self, state):
        """``(G, lo, hi)`` over ``Gamma`` (default: the quantity is a joint acceleration)."""
        rows = self.rows(state)
        lo, hi = self.limits(state)
        offset = state.solve_star(state.h_star)[rows]
        G = state.solve_star(np.eye(self.robot.n))[rows]
        return G, lo[rows] + offset, hi[rows] + offset

    def report(self, state, tau, qdd, tol: float = 1e-6) -> ConstraintReport:
        """Active (a bound reached within ``tol``) and violated (exceeded by more than ``tol``)."""
        rows = self.rows(state)
        lo, hi = self.limits(state)
        value = self.quantity(state, tau, qdd)
        excess = np.maximum(lo - value, value - hi)[rows] if rows.size else np.zeros(0)
        scale = tol * (1 + np.abs(value[rows]))
        names = [self.robot.joint_names[i] for i in rows[excess > -scale]]
        worst = float(max(excess.max(), 0.0)) if excess.size else 0.0
        return ConstraintReport(self.name, bool(np.any(excess > -scale)), bool(np.any(excess > scale)), worst, names)


class TorqueLimits(Constraint):
    """``-tau_max <= Gamma <= tau_max`` [N m]: the model's effort limits, per-joint overrides, times ``scale``.

    Never relaxed: a motor cannot exceed them.
    """

    name = "torque_limits"
    relaxable = False

    def __init__(self, robot, overrides: dict | None = None, scale: float = 1.0, disabled=(), name=None):
        super().__init__(robot, disabled, name)
        if not (np.isfinite(scale) and scale > 0):
            raise QpwbcError(f"expected a positive scale, got {scale}", f"{self.name}.scale")
        self.tau_max = scale * self._per_joint(robot.tau_max, overrides, "limits")

    def limits(self, state):
        return -self.tau_max, self.tau_max

    def bounds(self, state):
        rows = self.rows(state)
        return np.eye(self.robot.n)[rows], -self.tau_max[rows], self.tau_max[rows]

    def quantity(self, state, tau, qdd):
        return tau
