"""What a controller returns each step: torques, accelerations and the per-level report."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from time import perf_counter_ns
from typing import Callable

import numpy as np

from .errors import QpwbcError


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


class Reports:
    """How a command makes its reports from its ``record`` (what its controller kept of the step), on
    first read: one instance per controller, so that a step allocates nothing for reports it may
    never read. Once a part is made, :meth:`release` returns the record without what only that part
    needed (a state, and with it its pooled workspace, is let go as soon as nothing needs it)."""

    #: the record holds the state (a report is computed from it)
    keeps_state = False

    def levels(self, cmd: "Command") -> list[LevelReport]:  # pragma: no cover - abstract
        raise NotImplementedError

    def constraints(self, cmd: "Command") -> list[ConstraintReport]:  # pragma: no cover - abstract
        raise NotImplementedError

    def timings(self, cmd: "Command") -> dict[str, float]:  # pragma: no cover - abstract
        raise NotImplementedError

    def release(self, record, part: str):
        """``record`` once ``part`` (``"levels"``, ``"constraints"`` or ``"timings"``) is made."""
        return record


class DeferredReports(Reports):
    """Reports given as functions, ``record = (levels, timings, constraints)``: ``levels()`` and
    ``constraints()`` (called once), ``timings`` a dict or a function returning one; each is dropped
    once used (the functions may hold a state)."""

    PARTS = ("levels", "timings", "constraints")

    def levels(self, cmd):
        return cmd._record[0]()

    def constraints(self, cmd):
        return cmd._record[2]()

    def timings(self, cmd):
        timings = cmd._record[1]
        return timings() if callable(timings) else timings

    def release(self, record, part):
        index = self.PARTS.index(part)
        return record[:index] + (None,) + record[index + 1:]


#: the one DeferredReports every command made of functions shares
DEFERRED = DeferredReports()


class CoreEngine:
    """A compiled controller (``qpwbc._core.CascadeController`` or ``AnalyticController``) with a
    view of its packed outputs, made once (``Command::outputs``, cpp/command.hpp: torque,
    acceleration, contact forces, base wrench, thrusts, base bound active, its violation). A step
    is the core's solve, one copy of that array, sliced into the command's arrays, and one copy of
    the core's ``StepReport``, which ``reports`` decodes when the command's reports are read: every
    extra conversion or Python call between the core and the command costs microseconds a step.

    The command's record is ``(report, clock, solved, state)``: the ``StepReport``, the state's
    :class:`~qpwbc.dynamics.DynamicsClock`, when the core's solve returned (``perf_counter_ns``; the
    copies and the command made after it, until ``cmd._built``, are part of the ``output`` stage) and
    the state itself where ``reports.keeps_state`` (a report computed from it), else ``None``. The
    core's ``ValueError`` and ``RuntimeError`` (non-finite rows, a degenerate contact) become a
    :class:`~qpwbc.errors.QpwbcError` located at ``where``. Built, it warms the core on the core
    samples of ``robot`` (:meth:`_size_workspaces`), so that its first step does no setting-up.
    """

    def __init__(self, core, actuated: bool, reports: Reports, where: str, robot):
        self.core, self._reports, self._where = core, reports, where
        self._keeps_state = reports.keeps_state
        command = core.command
        self._outputs = command.outputs   # the core sized it once, for good
        sizes = (command.torque.size, command.acceleration.size, command.contact_force.size, 6, command.base.thrust.size)
        tau_end, qdd_end, forces_end, wrench_end, thrust_end = (int(end) for end in np.cumsum(sizes))
        self._tau, self._qdd, self._forces = slice(tau_end), slice(tau_end, qdd_end), slice(qdd_end, forces_end)
        self._wrench, self._thrust, self._thrust_end = slice(forces_end, wrench_end), slice(wrench_end, thrust_end), thrust_end
        self._contacts, self._actuated = sizes[2] > 0, actuated
        self._size_workspaces(robot)

    def _size_workspaces(self, robot) -> None:
        """A solve at ``robot``'s neutral configuration at rest on each core sample of the robot's
        pool, then the core's ``reset``: the core's workspaces take their sizes (30-77 allocations on
        the shipped scenarios), the samples sample the frames the core reads, and both are written
        for the first time now, when the controller is built, instead of in its first control
        steps; the reset leaves no trace (the first step is a cold one, bit for bit). A stack that
        cannot be solved there (rows not finite before its targets are prepared, a degenerate
        contact) does that in its first step instead: a state the user did not ask for must not
        refuse the controller."""
        pool = robot._workspaces
        taken = [pool.pop() for _ in range(len(pool))] or [robot.acquire_workspace()]   # out of the pool meanwhile
        try:
            for workspace in taken:   # each sample samples the frames this core reads, once
                workspace.sample.update(robot.neutral(), robot.zero_velocity)
                self.core.solve(workspace.sample)
        except (ValueError, RuntimeError):
            pass
        finally:
            self.core.reset()
            pool.extend(taken)

    def solve(self, state) -> "Command":
        """The command at ``state`` (its tasks prepared), copied out of the core."""
        core = self.core
        try:
            core.solve(state.sample)
        except (ValueError, RuntimeError) as err:
            raise QpwbcError(str(err), self._where) from None
        solved = perf_counter_ns()
        out = self._outputs.copy()
        end = self._thrust_end
        base = (BaseOutput(out[self._wrench], out[self._thrust], bool(out[end]), float(out[end + 1]))
                if self._actuated else None)
        cmd = Command(out[self._tau], out[self._qdd], self._reports,
                      (core.report, state.clock, solved, state if self._keeps_state else None),
                      base=base, forces=out[self._forces] if self._contacts else None)
        cmd._built = perf_counter_ns()
        return cmd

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

    The level and constraint reports and the timings are made on first access, by ``reports`` (a
    :class:`Reports`) from ``record``, so a loop that never reads them does not pay for them.
    """

    # Until set, a command has these: a free-floating step's shared read-only zeros, no blend, and no
    # report made yet. A step sets only what it has (a few attribute stores, not fifteen).
    blend, forces, base_wrench, thrust, base_active, base_violation = 1.0, NO_FORCES, NO_WRENCH, NO_THRUST, False, 0.0
    _levels = _constraints = _timings = _own_stages = _built = None

    def __init__(self, tau: np.ndarray, qdd: np.ndarray, reports: Reports, record=None, blend: float = 1.0,
                 base=None, forces=None):
        self.tau, self.qdd, self._reports, self._record = tau, qdd, reports, record
        if blend != 1.0:
            self.blend = blend
        if forces is not None:
            self.forces = forces
        if base is not None:   # a BaseOutput (slices of the copied outputs, or a blend)
            self.base_wrench, self.thrust = base.wrench, base.thrust
            self.base_active, self.base_violation = base.active, base.violation

    @classmethod
    def deferred(cls, tau: np.ndarray, qdd: np.ndarray, levels: Callable[[], list[LevelReport]],
                 timings: dict[str, float] | Callable[[], dict[str, float]],
                 constraints: Callable[[], list[ConstraintReport]] = list, blend: float = 1.0, base=None,
                 forces=None) -> "Command":
        """A command whose reports are functions (:class:`DeferredReports`), each called once."""
        return cls(tau, qdd, DEFERRED, (levels, timings, constraints), blend, base, forces)

    @property
    def timings(self) -> dict[str, float]:
        """Per stage [us], and the counts of :data:`qpwbc.profiling.COUNTS` (a dict, made on first read)."""
        if self._timings is None:
            own = self._own_stages
            self._timings = timings = self._reports.timings(self)
            self._record = self._reports.release(self._record, "timings")
            if own is not None:
                start, prepared, handed, end, clock = own
                timings["tasks"] = timings.get("tasks", 0.0) + (prepared - start) / 1e3
                timings["output"] = timings.get("output", 0.0) + (end - handed) / 1e3
                timings["total"] = (end - start + clock.now - clock.start) / 1e3
        return self._timings

    def add_own_stages(self, start: int, prepared: int, handed: int, end: int, clock) -> None:
        """A switcher's own share of the step, added to the stages when the timings are first read
        (``perf_counter_ns``; the arithmetic waits until then): from ``start`` to ``prepared`` (the
        tasks' targets) to ``tasks``, from ``handed`` (the engines' commands made) to ``end`` (a
        blend, the reports' order) to ``output``; ``total`` is ``start`` to ``end`` and the state's
        own computation (its :class:`~qpwbc.dynamics.DynamicsClock` ``clock``)."""
        self._own_stages = (start, prepared, handed, end, clock)

    @property
    def levels(self) -> list[LevelReport]:
        """One :class:`LevelReport` per priority level, highest first."""
        if self._levels is None:
            self._levels = self._reports.levels(self)
            self._record = self._reports.release(self._record, "levels")
        return self._levels

    @property
    def constraints(self) -> list[ConstraintReport]:
        """One :class:`ConstraintReport` per hard constraint."""
        if self._constraints is None:
            self._constraints = self._reports.constraints(self)
            self._record = self._reports.release(self._record, "constraints")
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
