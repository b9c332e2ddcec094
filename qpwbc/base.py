"""What acts on the floating base (docs/theory.md, section 10).

The dynamics are ``A qdd + h = [w; Gamma]``, ``w`` the base wrench in the base frame (force [N],
then torque about the base origin [N m]), as pinocchio's free-flyer joint takes it:

- :class:`FreeFloating`: ``w = 0``, the default (the paper's case);
- :class:`WrenchBox`: ``lower <= w <= upper`` per axis, an ideal six-axis actuator (``inf`` allowed);
- :class:`Thrusters`: ``w = B u`` with ``u_min <= u <= u_max``; thruster ``i`` at ``p_i`` with unit
  direction ``d_i`` and torque coefficient ``c_i`` [m] (its drag torque ``c_i u_i d_i``, signed by
  the spin) has the column ``B_i = [d_i; p_i x d_i + c_i d_i]`` (as Crocoddyl's
  ``ActuationModelFloatingBaseThrusters`` describes a thruster).

Pass one as ``base=`` to :class:`~qpwbc.analytic.AnalyticController` and
:class:`~qpwbc.cascade.QPController`, or declare it in a task file's ``base:`` section. The
directions ``w`` cannot take are ``unactuated``, ``P_perp`` (6 x (6 - rank B)), e.g. the horizontal forces of
a quadrotor.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _core
from .errors import QpwbcError

KINDS = ("free_floating", "wrench_box", "thrusters")
AXES = ("force x", "force y", "force z", "torque x", "torque y", "torque z")


class BaseActuation:
    """The common part: ``core`` (``qpwbc._core.BaseActuation``), ``kind``, ``thrusters`` (k)."""

    kind = ""
    thrusters = 0

    def __init__(self, core):
        self.core = core

    @property
    def actuated(self) -> int:
        """``r``: how many independent wrench directions the base produces (0, 6, or rank B)."""
        return self.core.actuated

    @property
    def unactuated(self) -> np.ndarray:
        """``P_perp`` (6 x (6 - r)), orthonormal: the base wrenches no command can produce (``P_perp^T w = 0``)."""
        return self.core.unactuated_directions

    def describe_unactuated(self) -> str:
        """The unactuated directions in words: axis names where a direction is one axis, else vectors."""
        U = self.unactuated
        axes = [i for i in range(6) if np.linalg.norm(U[i]) > 1 - 1e-9]   # axes lying in span(U)
        if len(axes) == U.shape[1]:
            return ", ".join(AXES[i] for i in axes)
        return ", ".join(np.array2string(u, precision=3) for u in U.T)

    def describe(self) -> str:
        return self.kind


class FreeFloating(BaseActuation):
    """``w = 0``: nothing acts on the base."""

    kind = "free_floating"

    def __init__(self):
        super().__init__(_core.BaseActuation.free_floating())


def _vector6(value, field: str, fill: float) -> np.ndarray:
    array = np.full(6, fill) if value is None else np.array(value, dtype=float)
    if array.shape != (6,) or np.isnan(array).any():
        raise QpwbcError(f"expected 6 numbers (force x y z [N], torque x y z [N m]), got {value!r}", field)
    return array


class WrenchBox(BaseActuation):
    """``lower <= w <= upper`` per axis (force x y z [N], torque x y z [N m]); ``None`` or ``inf``:
    unbounded. A zero-width box (``lower = upper = 0``) is the free-floating base."""

    kind = "wrench_box"

    def __init__(self, lower=None, upper=None):
        self.lower, self.upper = _vector6(lower, "lower", -np.inf), _vector6(upper, "upper", np.inf)
        for i in np.flatnonzero(self.lower > self.upper):
            raise QpwbcError(f"{AXES[i]}: lower {self.lower[i]:g} > upper {self.upper[i]:g}", f"lower[{i}]")
        super().__init__(_core.BaseActuation.wrench_box(self.lower, self.upper))

    def describe(self) -> str:
        return f"wrench_box [{', '.join(f'{a:g}..{b:g}' for a, b in zip(self.lower, self.upper))}]"


@dataclass
class Thruster:
    """One thruster or rotor in the base frame: thrust ``u`` [N] along ``direction`` (normalised
    here; zero length is an error) at ``position`` [m], drag torque ``torque_coefficient * u`` [m]
    along ``direction`` (positive: counter-clockwise about it), ``min_thrust <= u <= max_thrust`` [N]."""

    position: tuple
    direction: tuple
    max_thrust: float
    min_thrust: float = 0.0
    torque_coefficient: float = 0.0
    name: str = ""


#: a thruster further than this from the robot's frames is a mistake (a unit slip, km for m) [m]
OUTSIDE_MARGIN = 2.0


class Thrusters(BaseActuation):
    """``w = B u``, ``u_min <= u <= u_max``, one column ``B_i = [d_i; p_i x d_i + c_i d_i]`` per thruster."""

    kind = "thrusters"

    def __init__(self, thrusters, source: str = ""):
        thrusters = list(thrusters)
        if not thrusters:
            raise QpwbcError("expected at least one thruster", "thrusters")
        self.items, self.source = [], source
        for i, t in enumerate(thrusters):
            field = f"thrusters[{i}]"
            position, direction = np.array(t.position, dtype=float), np.array(t.direction, dtype=float)
            if position.shape != (3,) or not np.isfinite(position).all():
                raise QpwbcError(f"expected 3 finite numbers [m], got {t.position!r}", f"{field}.position")
            if direction.shape != (3,) or not np.isfinite(direction).all():
                raise QpwbcError(f"expected 3 finite numbers, got {t.direction!r}", f"{field}.direction")
            length = float(np.linalg.norm(direction))
            if length < 1e-9:
                raise QpwbcError(f"a direction of zero length ({length:g}), expected a non-zero vector", f"{field}.direction")
            lo, hi, c = float(t.min_thrust), float(t.max_thrust), float(t.torque_coefficient)
            if not (np.isfinite(lo) and lo >= 0):
                raise QpwbcError(f"expected a thrust >= 0 [N] (a thruster only pushes), got {t.min_thrust!r}", f"{field}.min_thrust")
            if not (np.isfinite(hi) and hi > 0 and hi >= lo):
                raise QpwbcError(f"expected a finite thrust > 0 [N] and >= min_thrust ({lo:g}), got {t.max_thrust!r}",
                                 f"{field}.max_thrust")
            if not np.isfinite(c):
                raise QpwbcError(f"expected a finite number [m], got {t.torque_coefficient!r}", f"{field}.torque_coefficient")
            core = _core.Thruster()
            core.position, core.direction = position, direction / length
            core.torque_coefficient, core.min_thrust, core.max_thrust = c, lo, hi
            self.items.append(core)
        self.names = [t.name or f"thruster_{i}" for i, t in enumerate(thrusters)]
        self.thrusters = len(self.items)
        super().__init__(_core.BaseActuation.thrusters(self.items))

    @property
    def allocation(self) -> np.ndarray:
        """``B`` (6 x k): ``w = B u``."""
        return self.core.allocation

    @property
    def min_thrust(self) -> np.ndarray:
        return self.core.thrust_lower

    @property
    def max_thrust(self) -> np.ndarray:
        return self.core.thrust_upper

    def check_inside(self, robot) -> None:
        """A located error for a thruster further than ``OUTSIDE_MARGIN`` from every frame of the
        robot at its neutral configuration (in the base frame): the number is a mistake."""
        import pinocchio as pin

        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, robot.neutral())
        base = data.oMf[robot.model.getFrameId("root_joint")]
        points = np.array([(base.inverse() * f).translation for f in data.oMf])
        for i, t in enumerate(self.items):
            distance = float(np.min(np.linalg.norm(points - t.position, axis=1)))
            if distance > OUTSIDE_MARGIN:
                raise QpwbcError(f"{distance:.4g} m from the nearest frame of '{robot.name}': outside the robot "
                                 f"(expected within {OUTSIDE_MARGIN:g} m of it; positions are in metres, base frame)",
                                 f"thrusters[{i}].position")

    def describe(self) -> str:
        return f"{self.thrusters} thrusters, rank {self.actuated}"


FREE_FLOATING = FreeFloating()


def checked_base(base) -> BaseActuation:
    """``base`` or the free-floating default; an error for anything else."""
    if base is None:
        return FREE_FLOATING
    if not isinstance(base, BaseActuation):
        raise QpwbcError(f"expected FreeFloating, WrenchBox or Thrusters, got {type(base).__name__}", "base")
    return base
