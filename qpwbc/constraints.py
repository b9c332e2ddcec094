"""Hard constraints as linear inequalities on the joint torques ``Gamma`` (docs/theory.md section 5).

Each constraint turns the state into rows ``lo <= G Gamma <= hi``. Joint accelerations are
linear in ``Gamma``: ``qdd_r = A*^-1 (Gamma - h*)``, so a bound ``a_lo <= qdd_r <= a_hi`` on the
selected joints ``E`` is ``a_lo + E A*^-1 h* <= E A*^-1 Gamma <= a_hi + E A*^-1 h*``.
"""
from __future__ import annotations

from functools import cached_property

import numpy as np

from .command import ConstraintReport
from .errors import QpwbcError, require_finite


class Constraint:
    """Per-joint bounds over the actuated joints, each joint switchable off by name.

    Subclasses give ``bounded`` (per joint: whether the model gives it a finite limit),
    ``bounds_per_joint(state)``, the ``(lo, hi)`` of ``G Gamma`` for every joint
    (``inf`` where unbounded), ``gamma_rows(state)`` (``G``, n x n), ``bounded_value(state, tau,
    qdd)``: the per-joint value the inequality bounds directly (torque or joint acceleration)
    with its bounds, and ``quantity(state, tau, qdd)``: the physical quantity under a command
    with its limits (torque, next-step velocity or position), for the report.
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
        self.enabled.flags.writeable = False   # fixed at construction: the rows below are computed once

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

    @cached_property
    def rows(self) -> np.ndarray:
        """Indices of the enabled joints with a finite limit (``bounded``: fixed by the limits, per joint)."""
        return np.flatnonzero(self.enabled & self.bounded)

    def bounds(self, state):
        """``(G, lo, hi)``: the rows of the enabled, bounded joints."""
        lo, hi = self.bounds_per_joint(state)
        rows = self.rows
        return self.gamma_rows(state)[rows], lo[rows], hi[rows]

    def acceleration_rows(self, state):
        """The same rows on ``qdd_r`` (``Gamma = A* qdd_r + h*``): ``lo - G h* <= G A* qdd_r <= hi - G h*``."""
        G, lo, hi = self.bounds(state)
        offset = G @ state.h_star
        return G @ state.A_star, lo - offset, hi - offset

    def report(self, state, tau, qdd, tol: float = 1e-6) -> ConstraintReport:
        """Active: a bound reached within ``tol`` (relative); violated: the physical quantity past its limit by > ``tol``."""
        value, lo, hi = self.bounded_value(state, tau, qdd)
        bounded = self.enabled & self.bounded
        active = bounded & ((np.abs(value - lo) <= tol * (1 + np.abs(lo))) | (np.abs(value - hi) <= tol * (1 + np.abs(hi))))
        quantity, q_lo, q_hi = self.quantity(state, tau, qdd)
        excess = np.where(self.enabled, np.maximum(q_lo - quantity, quantity - q_hi), -np.inf)
        violated = excess > tol
        return ConstraintReport(self.name, bool(active.any()), bool(violated.any()), float(max(excess.max(), 0.0)),
                                [self.robot.joint_names[i] for i in np.flatnonzero(active | violated)])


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

    def bounds_per_joint(self, state):
        return -self.tau_max, self.tau_max

    def acceleration_rows(self, state):
        """Rows of ``A*`` (``G = I``): ``-tau_max - h* <= A* qdd_r <= tau_max - h*``."""
        rows = self.rows
        offset = state.h_star[rows]
        return state.A_star[rows], -self.tau_max[rows] - offset, self.tau_max[rows] - offset

    def gamma_rows(self, state):
        return np.eye(self.robot.n)

    def quantity(self, state, tau, qdd):
        return tau, -self.tau_max, self.tau_max

    bounded_value = quantity


class AccelerationBounds(Constraint):
    """A constraint that is a bound ``a_lo <= qdd_r <= a_hi`` per joint, turned into rows on ``Gamma``."""

    def __init__(self, robot, dt: float, disabled=(), name=None):
        super().__init__(robot, disabled, name)
        if not (np.isfinite(dt) and dt > 0):
            raise QpwbcError(f"expected a positive control period dt, got {dt}", f"{self.name}.dt")
        self.dt = float(dt)

    def gamma_rows(self, state):
        return state.solve_star(np.eye(self.robot.n))

    def bounds_per_joint(self, state):
        offset = state.free_acceleration
        lo, hi = self.acceleration_limits(state)
        return lo + offset, hi + offset

    def acceleration_limits(self, state):
        """``(a_lo, a_hi)`` of :meth:`acceleration_bounds`, computed once per state."""
        key = ("acceleration_limits", id(self))
        if key not in state.cache:
            state.cache[key] = self.acceleration_bounds(state)
        return state.cache[key]

    def bounded_value(self, state, tau, qdd):
        lo, hi = self.acceleration_limits(state)
        return qdd[6:], lo, hi

    def acceleration_rows(self, state):
        """``a_lo <= qdd_r <= a_hi`` directly: rows of the identity."""
        lo, hi = self.acceleration_limits(state)
        rows = self.rows
        return self._identity_rows, lo[rows], hi[rows]

    @cached_property
    def _identity_rows(self) -> np.ndarray:
        return np.eye(self.robot.n)[self.rows]


class JointVelocityLimits(AccelerationBounds):
    """``|qd + dt qdd| <= qd_max`` [rad/s] over one control step: ``(-qd_max - qd)/dt <= qdd <= (qd_max - qd)/dt``.

    ``qd_max`` is ``scale`` times the model's velocity limits, or per-joint overrides [rad/s]."""

    name = "joint_velocity_limits"

    def __init__(self, robot, dt: float, overrides: dict | None = None, scale: float = 1.0, disabled=(), name=None):
        super().__init__(robot, dt, disabled, name)
        self.qd_max = self._per_joint(self._positive(scale, "scale") * robot.qd_max, overrides, "overrides")
        self.bounded = np.isfinite(self.qd_max)

    def acceleration_bounds(self, state):
        qd = state.v[6:]
        return (-self.qd_max - qd) / self.dt, (self.qd_max - qd) / self.dt

    def quantity(self, state, tau, qdd):
        return state.v[6:] + self.dt * qdd[6:], -self.qd_max, self.qd_max


def viable_acceleration(distance, qd, dt: float, qdd_max):
    """Largest ``qdd`` after which the joint can still stop before a limit ``distance`` ahead [rad].

    With ``qd_next = qd + dt qdd`` and ``q_next = q + dt qd + dt^2 qdd / 2``, viability is
    ``qd_next^2 <= 2 qdd_max (q_max - q_next)``: ``a qdd^2 + b qdd + c <= 0`` with ``a = dt^2``,
    ``b = 2 dt qd + qdd_max a``, ``c = qd^2 - 2 qdd_max w`` and ``w = distance - dt qd``, whose
    discriminant is ``b^2 - 4 a c = qdd_max a (qdd_max a + 4 dt qd + 8 w)``. The bound is the
    upper root ``(-b + sqrt(disc)) / 2a`` (the vertex ``-b / 2a`` when ``disc < 0``: the state
    is no longer viable). Combined with the discrete position bound ``q_next <= q_max``, i.e.
    ``qdd <= 2 w / a``, the tightest is returned.
    """
    a = dt * dt
    w = distance - dt * qd
    qa = qdd_max * a
    disc = qa * (qa + 4 * dt * qd + 8 * w)
    viability = (np.sqrt(np.maximum(disc, 0.0)) - 2 * dt * qd - qa) / (2 * a)
    return np.minimum(viability, w * (2 / a))


class JointPositionLimits(AccelerationBounds):
    """``q_min + margin <= q_next <= q_max - margin`` [rad], plus viability with deceleration ``qdd_max`` [rad/s^2].

    The lower limit mirrors :func:`viable_acceleration`. Joints without finite limits are skipped.
    """

    name = "joint_position_limits"

    def __init__(self, robot, dt: float, margin: float = 0.0, qdd_max=50.0, overrides: dict | None = None,
                 disabled=(), name=None):
        super().__init__(robot, dt, disabled, name)
        if not (np.isfinite(margin) and margin >= 0):
            raise QpwbcError(f"expected a non-negative margin, got {margin}", f"{self.name}.margin")
        self.q_lo, self.q_hi = robot.q_min + margin, robot.q_max - margin
        if np.any(self.q_lo > self.q_hi):
            raise QpwbcError("the margin is larger than half a joint's range", f"{self.name}.margin")
        self.qdd_max = self._per_joint(self._positive(qdd_max, "qdd_max"), overrides, "qdd_max")
        self._q_index = np.maximum(robot.joint_q_index, 0)
        self.bounded = np.isfinite(self.q_lo) & np.isfinite(self.q_hi) & (np.array(robot.joint_q_index) >= 0)
        rows = np.flatnonzero(self.bounded)
        #: per limited joint, both sides stacked: (joints, their q indices, (q_max, -q_min), qdd_max twice)
        self._limited = (rows, self._q_index[rows], np.concatenate([self.q_hi[rows], -self.q_lo[rows]]),
                         np.tile(self.qdd_max[rows], 2))

    def acceleration_bounds(self, state):
        rows, q_index, limits, qdd_max = self._limited
        qd, q = state.v[6:][rows], state.q[q_index]
        # both sides at once: the lower limit is the upper one of the mirrored joint (distance q - q_min, -qd)
        qd_both = np.concatenate([qd, -qd])
        bound = viable_acceleration(limits + np.concatenate([-q, q]), qd_both, self.dt, qdd_max)
        lo, hi = np.full(self.robot.n, -np.inf), np.full(self.robot.n, np.inf)
        lo[rows], hi[rows] = -bound[rows.size:], bound[:rows.size]
        return lo, hi

    def quantity(self, state, tau, qdd):
        """The worse of the current position and the next-step position ``q + dt qd + dt^2 qdd / 2``."""
        q = state.q[self._q_index]
        q_next = q + self.dt * state.v[6:] + 0.5 * self.dt ** 2 * qdd[6:]
        past_hi, past_lo = np.maximum(q, q_next), np.minimum(q, q_next)
        worst = np.where(past_hi - self.q_hi > self.q_lo - past_lo, past_hi, past_lo)
        return worst, self.q_lo, self.q_hi
