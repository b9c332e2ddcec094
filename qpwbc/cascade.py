"""The strict-priority QP cascade over the joint torques (docs/theory.md sections 4-5).

Level ``k`` minimises ``|| W^1/2 (J*_k qdd_r + c_r - a_k) ||^2`` with every higher level held at
its optimum and every hard constraint ``lo <= G qdd_r <= hi`` satisfied; a final level minimises
``Gamma^T A*^-1 Gamma`` (Gauss's principle). The base wrench is zero by construction: the
variables are the joint accelerations ``qdd_r``, and ``Gamma = A* qdd_r + h*``. When the hard
constraints cannot all hold, a least-violation level above the tasks relaxes the relaxable ones
(never the torque limits) by as little as possible.

By default the whole step runs in the compiled core (``qpwbc._core.CascadeController``): its
hierarchical solver is a primal active-set method level after level in the null space of the
levels above, warm-started from the previous step's active sets, with a global iteration cap.
``solver=`` any other backend name solves the same cascade level by level with that QP solver
(:mod:`qpwbc.level_cascade`).
"""
from __future__ import annotations

import time

from . import _core
from .base import checked_base
from .command import Command, ConstraintReport, level_reports
from .errors import QpwbcError, require_between
from .level_cascade import REGULARISERS, LevelByLevelCascade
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
    says so); ``always_qp``: level-by-level backends only, call the backend at every level.

    ``base`` (:mod:`qpwbc.base`, default free floating): with an actuated base the variables are
    the controlled system's (docs/theory.md section 8) and, for thrusters, the thrusts ``u``; a
    box ``lower <= w <= upper``, the allocation ``w = B u`` and ``u_min <= u <= u_max`` are hard
    rows, never relaxed; the final level is ``[w; Gamma]^T A^-1 [w; Gamma]`` over what the base
    produces, then ``min ||u||^2``. Only the core's solver (``"hierarchical"``) takes an actuated base.
    """

    name = "qp"

    def __init__(self, robot, stack: Stack, constraints=(), solver: str = HIERARCHICAL, eps: float = 1e-7,
                 regulariser: str = "inertia", always_qp: bool = False, tol: float = 1e-9, warm_start: bool = True,
                 max_iterations: int = 400, base=None):
        self.robot, self.stack, self.constraints = robot, checked_stack(stack), list(constraints)
        self.solver, self.base = solver, checked_base(base)
        if solver != HIERARCHICAL and self.base.kind != "free_floating":
            raise QpwbcError(f"a {self.base.kind} base needs the core's solver ('{HIERARCHICAL}'); the level-by-level "
                             f"backends solve the free-floating cascade only", "solver")
        if solver != HIERARCHICAL:
            self._levelwise = LevelByLevelCascade(robot, stack, constraints, solver, eps, regulariser, always_qp, tol,
                                                  warm_start)
            return
        self._levelwise = None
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
        self.eps, self.regulariser, self.tol, self.warm_start = eps, regulariser, tol, warm_start
        self._core = _core.CascadeController(robot.n, stack.bind(robot), [c.core for c in self.constraints], settings,
                                             self.base.core)

    def reset(self) -> None:
        """Forget the warm-start memory: the next step starts cold."""
        if self._levelwise is None:
            self._core.reset()
        else:
            self._levelwise = LevelByLevelCascade(self.robot, self.stack, self.constraints, self.solver,
                                                  self._levelwise.eps, self._levelwise.regulariser,
                                                  self._levelwise.always_qp, self._levelwise.tol,
                                                  self._levelwise.warm_start)

    def solve(self, state) -> Command:
        """Torques for ``state``; ``cmd.levels`` reports rank, residual, whether a bound was active and
        whether one cost the level accuracy; ``cmd.constraints`` one report per constraint."""
        if self._levelwise is not None:
            return self._levelwise.solve(state)
        self.robot.check_state(state)
        start = time.perf_counter_ns()
        self.stack.prepare(state)
        prepared = time.perf_counter_ns()
        try:
            core = self._core.solve(state.sample)
        except ValueError as err:   # the solver refuses non-finite rows (a gain or target overflowed)
            raise QpwbcError(str(err), "QPController.solve") from None
        tau, qdd, reports, times = core.torque, core.acceleration, core.levels, core.times
        solution = self._core.solution
        limit_reports, names = self._core.limit_reports, self.robot.joint_names   # copies: the core reuses its own
        timings = dict(state.timings)
        timings["tasks"] = (prepared - start) / 1e3 + times.tasks
        # level 0 prepares the bounds; it is a least-violation solve only when a bound had to give way
        timings["least_violation" if solution.levels[0].limited else "constraints"] = times.least_violation
        for k, level_time in enumerate(times.levels):
            timings[f"level[{k}]"] = level_time
        timings["regulariser"] = times.solver - times.least_violation - sum(times.levels)
        timings["output"] = times.output
        timings["iterations"], timings["capped"] = solution.iterations, int(solution.capped_level >= 0)
        timings["fallback_solves"] = int(core.fallback != 0)   # the solver's point broke a torque limit
        timings["total"] = (time.perf_counter_ns() - start) / 1e3 + state.timings["dynamics"]
        return Command(tau, qdd, lambda: level_reports(reports, "QR pivot"), timings,
                       lambda: [ConstraintReport(r.name, r.active, r.violated, r.violation, [names[i] for i in r.joints])
                                for r in limit_reports], core.base)
