"""The strict-priority QP cascade over the joint torques (docs/theory.md sections 4-5).

Level ``k`` minimises ``|| W^1/2 (J*_k qdd_r + c_r - a_k) ||^2`` with every higher level held at
its optimum and every hard constraint ``lo <= G qdd_r <= hi`` satisfied; a final level minimises
``Gamma^T A*^-1 Gamma`` (Gauss's principle). The base wrench is zero by construction: the
variables are the joint accelerations ``qdd_r``, and ``Gamma = A* qdd_r + h*`` (an actuated base,
``base=``, replaces them by its controlled system's, docs/theory.md section 10). When the hard
constraints cannot all hold, a least-violation level above the tasks relaxes the relaxable ones
(never the torque limits) by as little as possible.

By default the whole step runs in the compiled core (``qpwbc._core.CascadeController``): its
hierarchical solver is a primal active-set method level after level in the null space of the
levels above, warm-started from the previous step's active sets, with a global iteration cap.
``solver=`` any other backend name solves the same cascade level by level with that QP solver
(:mod:`qpwbc.level_cascade`). Either way there is one solver per stack configuration met, and
while a task change ramps the command is the blend of the old and the new configuration's, which
keeps every hard constraint (:mod:`qpwbc.schedule`).
"""
from __future__ import annotations

from . import _core
from .base import checked_base
from .command import Command, ConstraintReport, CoreEngine, Reports, level_reports
from .contacts import checked_contacts, contact_reports
from .errors import QpwbcError, require_between
from .level_cascade import REGULARISERS, LevelByLevelCascade
from .schedule import Switcher
from .singularity import DEFAULT_BAND, robustness
from .stack import Stack, checked_stack

#: the core's own solver, the default
HIERARCHICAL = "hierarchical"


def solver_names() -> list[str]:
    """Every ``solver=`` a :class:`QPController` accepts here: the core's, then each QP backend."""
    from .backends import available_solvers

    return [HIERARCHICAL, *available_solvers()]


def describe(solver: str) -> str:
    """One line on what ``solver`` is."""
    from .backends import describe_solver

    if solver == HIERARCHICAL:
        return "the core's hierarchical active-set solver (C++), warm-started, one call per step (default)"
    return describe_solver(solver) + ", level by level"


class QPController:
    """Strict-priority cascade over ``Gamma``.

    ``solver``: ``"hierarchical"`` (the core's solver, default) or a QP backend name of
    ``qpwbc.backends.available_solvers()``, solved level by level; ``eps``: relative threshold on a
    level's rank-revealing QR of ``J* Z`` (its pivots ``|R_ii|``); ``regulariser``:
    ``"inertia"`` (``Gamma^T A*^-1 Gamma``, equal to the analytic controller) or ``"euclidean"``
    (``||Gamma||^2``, what TSID-style solvers do; differs whenever freedom remains); ``tol``:
    inequality tolerance; ``warm_start``: start from the previous step's active sets;
    ``max_iterations``: the hierarchical solver's cap on active-set iterations per step (a capped
    step still satisfies the hard constraints and every level it finished; ``cmd.timings["capped"]``
    says so); ``always_qp``: level-by-level backends only, call the backend at every level;
    ``band``: every solver damps a level whose ``rho`` falls below it (or below the level's own
    ``band``), exactly as the analytic controller does (docs/theory.md, section 9; 0 turns the
    damping off).

    ``base`` (:mod:`qpwbc.base`, default free floating): with an actuated base the variables are
    the metric coordinates ``z = U x`` of the controlled system's ``x = (P^T qdd_b, qdd_r)``
    (``A_a = U^T U``, docs/theory.md section 10) and, for more thrusters than wrench directions,
    the internal thrusts that produce no wrench; a box ``lower <= w <= upper`` and
    ``u_min <= u <= u_max`` are hard rows, never relaxed; the final level is
    ``[w; Gamma]^T A^-1 [w; Gamma]`` over what the base produces, then ``min ||u||^2``. Only the
    core's solver (``"hierarchical"``) takes an actuated base.

    ``contacts`` (:mod:`qpwbc.contacts`, default none): the variables are the metric coordinates
    of the contact-consistent system ``Gamma = A_c qdd_r + h_c`` (docs/theory.md section 11), whose
    accelerations keep every contact still; ``cmd.forces`` are the contact forces. Only the core's
    solver takes contacts.
    """

    name = "qp"

    def __init__(self, robot, stack: Stack, constraints=(), solver: str = HIERARCHICAL, eps: float = 1e-7,
                 regulariser: str = "inertia", always_qp: bool = False, tol: float = 1e-9, warm_start: bool = True,
                 max_iterations: int = 400, band: float = DEFAULT_BAND, base=None, contacts=None):
        self.robot, self.stack, self.constraints = robot, checked_stack(stack), list(constraints)
        self.solver, self.base = solver, checked_base(base)
        self.contacts = checked_contacts(contacts, robot, self.base)
        self.contacts.check_stack(self.stack)
        if solver != HIERARCHICAL and self.base.kind != "free_floating":
            raise QpwbcError(f"a {self.base.kind} base needs the core's solver ('{HIERARCHICAL}'); the level-by-level "
                             f"backends solve the free-floating cascade only", "solver")
        if solver != HIERARCHICAL and self.contacts.size:
            raise QpwbcError(f"contacts need the core's solver ('{HIERARCHICAL}'); the level-by-level backends solve "
                             "the cascade without contacts only", "solver")
        if solver != HIERARCHICAL:
            def build(fixed):
                return LevelByLevelCascade(robot, fixed, constraints, solver, eps, regulariser, always_qp, tol, warm_start,
                                           band)
            self._switch = Switcher(self.stack, self.constraints, build)
            return
        if regulariser not in REGULARISERS:
            raise QpwbcError(f"expected one of {REGULARISERS}, got '{regulariser}'", "regulariser")
        if always_qp:
            raise QpwbcError("calls a QP backend at every level: only with a level-by-level solver (solver='proxsuite', ...)",
                             "always_qp")
        if not (isinstance(max_iterations, int) and max_iterations >= 1):
            raise QpwbcError(f"expected a positive whole number, got {max_iterations!r}", "max_iterations")
        settings = _core.CascadeSettings()
        solver_settings = settings.solver
        solver_settings.rank_eps = require_between(eps, "eps", 0.0, 1.0)
        solver_settings.feasibility_tol = require_between(tol, "tol", 0.0, 1.0)
        solver_settings.warm_start, solver_settings.max_iterations = bool(warm_start), max_iterations
        settings.solver = solver_settings
        settings.final_level = getattr(_core.FinalLevel, regulariser)
        settings.robustness = robustness(band)
        self.band = band
        self.eps, self.regulariser, self.tol, self.warm_start = eps, regulariser, tol, warm_start
        limits, core_base, core_contacts = [c.core for c in self.constraints], self.base.core, self.contacts.core
        actuated = self.base.kind != "free_floating"
        reports = CascadeReports(robot.joint_names, self.contacts.limited)
        self._switch = Switcher(self.stack, self.constraints,
                                lambda fixed: CoreEngine(_core.CascadeController(robot.n, fixed.bind(robot), limits, settings,
                                                                                 core_base, core_contacts), actuated,
                                                         reports, "QPController.solve", robot),
                                self.base, self.contacts)

    def reset(self) -> None:
        """Forget the warm-start memory of every configuration's solver: the next step starts cold."""
        self._switch.reset()

    def solve(self, state) -> Command:
        """Torques for ``state``; ``cmd.levels`` reports rank, residual, whether a bound was active and
        whether one cost the level accuracy; ``cmd.constraints`` one report per constraint."""
        if state.robot is not self.robot:
            self.robot.check_state(state)
        return self._switch.solve(state)


class CascadeReports(Reports):
    """The reports of a core cascade's command, from its record ``(report, clock, solved, None)``
    (:class:`~qpwbc.command.CoreEngine`): the core's ``StepReport`` holds them all. ``names``: the
    robot's joint names; ``limited``: the unilateral contacts' names."""

    def __init__(self, names: list[str], limited: list[str]):
        self.names, self.limited = names, limited

    def levels(self, cmd):
        return level_reports(cmd._record[0].levels, "QR pivot")

    def constraints(self, cmd):
        report, names = cmd._record[0], self.names
        return [ConstraintReport(r.name, r.active, r.violated, r.violation, [names[i] for i in r.joints])
                for r in report.limits] + contact_reports(report.contacts, self.limited)

    def timings(self, cmd):
        report, clock, solved, _ = cmd._record
        copied = (cmd._built - solved) / 1e3
        return cascade_timings(clock.timings(report.sample, report.times.reduction), report, copied)


def cascade_timings(dynamics: dict, report, copied: float) -> dict:
    """``cmd.timings`` of a core cascade step: the state's stages ``dynamics``, then the core's
    ``report`` (its ``StepReport``): the step's stage times and what its solver did; ``copied`` [us],
    copying the command out of the core and building it, is part of ``output``."""
    timings, times = dynamics, report.times
    timings["tasks"] = times.tasks
    # level 0 prepares the bounds; it is a least-violation solve only when a bound had to give way
    timings["least_violation" if report.relaxed else "constraints"] = times.least_violation
    for k, level_time in enumerate(times.levels):
        timings[f"level[{k}]"] = level_time
    timings["regulariser"] = times.solver - times.least_violation - sum(times.levels)
    timings["output"] = times.output + copied
    timings["iterations"], timings["capped"] = report.iterations, int(report.capped)
    timings["fallback_solves"] = int(report.fallback != 0)   # the solver's point broke a torque limit
    return timings
