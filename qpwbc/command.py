"""What a controller returns each step: torques, accelerations and the per-level report."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np


@dataclass
class LevelReport:
    """How one priority level fared.

    ``rank``/``rows``: directions the level controls out of those it asks for;
    ``min_kept``/``condition``: the smallest value above the rank threshold and its ratio to the
    largest, of the spectrum ``spectrum`` names: the eigenvalues of ``L = J|p A*^-1 J|p^T``
    (``"eigenvalue"``, analytic), the pivots ``|R_ii|`` of the column-pivoted QR of the level's
    matrix ``J* Z`` in the null space of the levels above (``"QR pivot"``, the default cascade:
    rank-revealing estimates of its singular values), or those singular values themselves
    (``"singular value"``, the level-by-level backends); ``residual``:
    ``|| J qdd + drift - acc ||`` achieved [task units/s^2]; ``feasible``: every row
    controllable (``rank == rows``); ``limited``: a hard constraint cost this level accuracy;
    ``qp``: the level needed a QP solve; ``active``: the level has an active task (a level whose
    tasks are all deactivated or moved away reports rank 0, rows 0, NaN spectrum; see
    :mod:`qpwbc.schedule`).

    ``status`` is ``"ok"``, ``"near-singular"`` (``ratio`` below the controller's ``band``: the
    level is damped) or ``"singular"`` (it lost a direction it could control), with hysteresis;
    ``ratio`` is ``rho = r / (||R||_F ||R^-1||_F)`` of the level's matrix in the dynamically
    consistent metric (1: isotropic, 0: singular) and ``damping`` ``lambda / sqrt(a)``, the
    relative damping it got (0 outside the band; docs/theory.md, section 9).
    """

    name: str
    rows: int
    rank: int
    min_kept: float
    condition: float
    residual: float
    feasible: bool
    limited: bool = False
    qp: bool = False
    spectrum: str = "eigenvalue"
    status: str = "ok"
    ratio: float = 1.0
    damping: float = 0.0
    active: bool = True

    @property
    def min_eigenvalue(self) -> float:
        """The old name of :attr:`min_kept` (a QR pivot or a singular value for the cascade's levels)."""
        return self.min_kept

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class ConstraintReport:
    """One hard constraint at one step: active (a bound holds with equality), violated and by how much."""

    name: str
    active: bool
    violated: bool
    violation: float           # largest bound excess, in the constraint's units (>= 0)
    joints: list[str] = field(default_factory=list)  # joints at (or past) a bound

    def as_dict(self) -> dict:
        return dict(self.__dict__)


#: the core's LevelStatus as LevelReport.status says it
STATUS_NAMES = {"ok": "ok", "near_singular": "near-singular", "singular": "singular"}


def level_reports(core_reports, spectrum: str = "eigenvalue") -> list[LevelReport]:
    """:class:`LevelReport` of each of the core's level reports. Where the core proved every
    eigenvalue kept without decomposing (``smallest`` is NaN), the extreme eigenvalues of the
    matrix it inverted (``decomposed``) are computed here, on first read."""
    reports = []
    for r in core_reports:
        smallest, condition = r.smallest, r.condition
        if math.isnan(smallest):
            s = np.linalg.eigvalsh(r.decomposed)
            smallest, condition = float(s[0]), float(s[-1] / s[0])
        reports.append(LevelReport(r.name, r.rows, r.rank, smallest, condition, r.residual, r.rank == r.rows,
                                   r.limited, r.bounded, spectrum, STATUS_NAMES[r.status.name], r.ratio, r.damping))
    return reports


#: the base wrench and thrusts of a free-floating command, and the forces of one without contacts (read-only)
NO_WRENCH, NO_THRUST, NO_FORCES = np.zeros(6), np.zeros(0), np.zeros(0)
for _empty in (NO_WRENCH, NO_THRUST, NO_FORCES):
    _empty.setflags(write=False)


@dataclass
class BaseOutput:
    """What a command asks of the base, as the core's ``BaseCommand`` holds it: ``wrench`` (6) in the
    base frame [N, N m], ``thrust`` (k) [N], a base bound ``active`` (within 1e-6), ``violation``."""

    wrench: np.ndarray
    thrust: np.ndarray
    active: bool = False
    violation: float = 0.0


class CoreStep(NamedTuple):
    """One step of a compiled controller, copied out of it: ``tau`` (n), ``qdd`` (nv), ``forces``
    (nc; ``None`` without contacts), ``base`` (a :class:`BaseOutput`; ``None`` free floating) and
    ``report``, its ``qpwbc._core.StepReport`` (levels, stage times, the solver's outcome, limit and
    contact reports); ``solved``: ``perf_counter_ns`` when the core's solve returned (what follows,
    the copies and the command, is part of the ``output`` stage)."""

    tau: np.ndarray
    qdd: np.ndarray
    forces: np.ndarray | None
    base: BaseOutput | None
    report: object
    solved: int


class CoreEngine:
    """A compiled controller (``qpwbc._core.CascadeController`` or ``AnalyticController``) with a
    view of its packed outputs, made once (``Command::outputs``, cpp/command.hpp: torque,
    acceleration, contact forces, base wrench, thrusts, base bound active, its violation). A step
    is the core's solve, one copy of that array, sliced into the command's arrays, and one copy of
    the report: every extra conversion between Python and the core costs microseconds a step."""

    def __init__(self, core, actuated: bool):
        self.core = core
        command = core.command
        self._outputs = command.outputs   # the core sized it once, for good
        sizes = (command.torque.size, command.acceleration.size, command.contact_force.size, 6, command.base.thrust.size)
        self._ends = tuple(int(end) for end in np.cumsum(sizes))
        self._contacts, self._actuated = sizes[2] > 0, actuated

    def solve(self, sample) -> CoreStep:
        """The core's step at ``sample``, copied out (the core's errors propagate)."""
        self.core.solve(sample)
        solved = time.perf_counter_ns()
        out = self._outputs.copy()
        tau_end, qdd_end, forces_end, wrench_end, thrust_end = self._ends
        forces = out[qdd_end:forces_end] if self._contacts else None
        base = (BaseOutput(out[forces_end:wrench_end], out[wrench_end:thrust_end], bool(out[thrust_end]),
                           float(out[thrust_end + 1])) if self._actuated else None)
        return CoreStep(out[:tau_end], out[tau_end:qdd_end], forces, base, self.core.report, solved)

    def assess_contacts(self, forces):
        """The core's unilateral-contact reports for the contact forces ``forces`` at its last state."""
        return self.core.assess_contacts(forces)


class Command:
    """``tau`` (n) joint torques [N m], ``qdd`` (6+n) the accelerations they produce [m/s^2, rad/s^2]
    (``rnea(q, v, qdd) = [base_wrench; tau]``), ``base_wrench`` (6) the base wrench in the base frame
    [N, N m] (zero when free floating), ``thrust`` (k) the thrusts [N] with ``base_wrench = B thrust``,
    ``base_active`` / ``base_violation``: a box or thrust bound active (within 1e-6) / exceeded by,
    ``forces`` (nc) the contact forces (:mod:`qpwbc.contacts`; empty without contacts), with
    ``rnea(q, v, qdd) = [base_wrench; tau] + J_c^T forces``,
    ``levels`` one :class:`LevelReport` per declared priority level, ``constraints`` one
    :class:`ConstraintReport` per hard constraint, ``timings`` per stage [us], ``blend`` the
    fraction ``s`` of the new configuration during a task change's ramp (1 outside one;
    :mod:`qpwbc.schedule`).

    The level and constraint reports and the timings are computed on first access (``levels``,
    ``report`` and, when it is not a dict, ``timings`` are functions called once), so a loop that
    never reads them does not pay for them.
    """

    __slots__ = ("tau", "qdd", "_timings", "blend", "forces", "base_wrench", "thrust", "base_active",
                 "base_violation", "_level_reports", "_levels", "_report", "_constraints", "_own_stages")

    def __init__(self, tau: np.ndarray, qdd: np.ndarray, levels: Callable[[], list[LevelReport]],
                 timings: dict[str, float] | Callable[[], dict[str, float]],
                 report: Callable[[], list[ConstraintReport]] = list, blend: float = 1.0, base=None, forces=None):
        self.tau, self.qdd, self._timings, self.blend = tau, qdd, timings, blend
        self.forces = NO_FORCES if forces is None else forces
        if base is None:   # free floating: shared read-only zeros (no allocation per step)
            self.base_wrench, self.thrust, self.base_active, self.base_violation = NO_WRENCH, NO_THRUST, False, 0.0
        else:   # a BaseOutput (slices of the copied outputs, or a blend)
            self.base_wrench, self.thrust = base.wrench, base.thrust
            self.base_active, self.base_violation = base.active, base.violation
        self._level_reports, self._levels = levels, None
        self._report, self._constraints = report, None
        self._own_stages = None

    @property
    def timings(self) -> dict[str, float]:
        """Per stage [us], and the counts of :data:`qpwbc.profiling.COUNTS` (a dict, built on first read)."""
        if callable(self._timings):
            self._timings = self._timings()
        if self._own_stages is not None:
            prepared, bookkeeping, total = self._own_stages
            self._own_stages = None
            timings = self._timings
            timings["tasks"] = timings.get("tasks", 0.0) + prepared
            timings["output"] = timings.get("output", 0.0) + bookkeeping
            timings["total"] = total
        return self._timings

    def add_own_stages(self, prepared: float, bookkeeping: float, total: float) -> None:
        """A wrapper's own time [us], added when the timings are first read: ``prepared`` (the tasks'
        targets) to ``tasks``, ``bookkeeping`` (a blend, the reports' order) to ``output``; ``total`` is
        the whole step, the state's dynamics included."""
        self._own_stages = (prepared, bookkeeping, total)

    @property
    def levels(self) -> list[LevelReport]:
        """One :class:`LevelReport` per priority level, highest first."""
        if self._levels is None:
            self._levels, self._level_reports = self._level_reports(), None
        return self._levels

    @property
    def constraints(self) -> list[ConstraintReport]:
        """One :class:`ConstraintReport` per hard constraint."""
        if self._constraints is None:
            self._constraints, self._report = self._report(), None   # and let go of the state
        return self._constraints

    def dump_status(self) -> str:
        """A table of each level's rank, conditioning and residual (and the constraint report)."""
        kinds = {lv.spectrum for lv in self.levels}
        column = {frozenset({"eigenvalue"}): "min eig", frozenset({"singular value"}): "min sv",
                  frozenset({"QR pivot"}): "min piv"}.get(frozenset(kinds), "min kept")
        lines = [f"{'level':<28}{'rows':>5}{'rank':>5}{column:>11}{'cond':>11}{'rho':>9}{'residual':>11}  status"]
        for i, lv in enumerate(self.levels):
            status = ("inactive" if not lv.active else "ok" if lv.feasible else f"partial ({lv.rank}/{lv.rows} directions)" if lv.rank
                      else "INFEASIBLE") + (" limited" if lv.limited else "")
            if lv.status != "ok":
                status += f" {lv.status} (damping {lv.damping:.2g})"
            lines.append(f"{i}:{lv.name[:26]:<26}{lv.rows:>5}{lv.rank:>5}{lv.min_kept:>11.3g}"
                         f"{lv.condition:>11.3g}{lv.ratio:>9.3g}{lv.residual:>11.3g}  {status}")
        for c in self.constraints:
            state = "VIOLATED" if c.violated else ("active" if c.active else "inactive")
            lines.append(f"  constraint {c.name}: {state} {c.violation:.3g} {' '.join(c.joints[:6])}")
        return "\n".join(lines)
