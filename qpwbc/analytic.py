"""Sentis and Khatib's nested dynamically consistent null-space controller (docs/theory.md, section 3)."""
from __future__ import annotations

import math

from . import _core
from .base import checked_base
from .command import Command, CoreEngine, Reports, level_reports
from .contacts import checked_contacts, contact_reports
from .errors import require_between
from .schedule import Switcher
from .singularity import DEFAULT_BAND, robustness
from .stack import Stack, checked_stack


class AnalyticController:
    """Nested null-space torques: with ``Gamma_0 = 0``, ``N_0 = I``, for each level ``k``

        J_k|p   = J*_k N_{k-1}
        L_k     = J_k|p A*^-1 J_k|p^T,   Lhat_k its singularity-robust inverse
        F_k     = Lhat_k (a_k - d_k - J*_k A*^-1 Gamma_{k-1})
        Gamma_k = Gamma_{k-1} + J_k|p^T F_k
        N_k     = N_{k-1} - A*^-1 J_k|p^T Lhat_k J_k|p

    ``Lhat_k`` inverts the eigenvalues ``s_i > max(eps^2 s_max, floor^2)`` of ``L_k`` (``eps`` a
    relative and ``floor`` an absolute singular value, as the QP controller's rank thresholds).
    Where the level is near singular (``rho < band``, docs/theory.md section 9) ``F_k`` uses the damped
    ``(L_k + lambda^2 I)^-1`` instead, ``lambda^2 = max(0, band^2 a - h)``; the projector keeps
    ``Lhat_k``. It imposes no hard constraint; ``constraints`` are only evaluated and reported.
    The recursion runs in the compiled core (``qpwbc._core.AnalyticController``), one per stack
    configuration met; while a task change ramps, the torques are the blend of the old and the new
    configuration's (:mod:`qpwbc.schedule`).

    ``base`` (:mod:`qpwbc.base`, default free floating): with an actuated base the same recursion
    runs on the controlled system (docs/theory.md section 10): ``x = (P^T qdd_b, qdd_r)``, the
    generalized forces ``f = (f_b, Gamma) = A_a x + h_a`` in place of ``Gamma`` and ``A_a`` in place
    of ``A*`` (its metric ``A_a^-1`` in the damping too); for a six-axis base the full system (``J``,
    ``A``, ``h``). Box and thrust bounds are reported (``cmd.base_active``, ``cmd.base_violation``),
    not imposed; thrusters get the minimum-norm allocation ``u = B^+ w``.

    ``contacts`` (:mod:`qpwbc.contacts`, default none): the recursion runs on the contact-consistent
    system (docs/theory.md section 11), ``Gamma = A_c qdd_r + h_c`` with the contact-consistent
    Jacobians ``J_c* = J_r + J_b B``; ``cmd.forces`` are the contact forces the torques imply.
    """

    name = "analytic"

    def __init__(self, robot, stack: Stack, constraints=(), eps: float = 1e-7, floor: float = 1e-12,
                 band: float = DEFAULT_BAND, base=None, contacts=None):
        self.robot, self.stack, self.constraints = robot, checked_stack(stack), list(constraints)
        self.base = checked_base(base)
        self.contacts = checked_contacts(contacts, robot, self.base)
        self.contacts.check_stack(self.stack)
        self.eps, self.floor = require_between(eps, "eps", 0.0, 1.0), require_between(floor, "floor", 0.0, math.inf)
        settings = _core.AnalyticSettings()
        settings.eps, settings.floor = self.eps, self.floor
        self.band = band
        settings.robustness = robustness(band)
        core_base, core_contacts = self.base.core, self.contacts.core
        actuated = self.base.kind != "free_floating"
        reports = AnalyticReports(self.constraints, self.contacts.limited)
        self._switch = Switcher(self.stack, self.constraints,
                                lambda fixed: CoreEngine(_core.AnalyticController(robot.n, fixed.bind(robot), settings,
                                                                                  core_base, core_contacts), actuated,
                                                         reports, "AnalyticController.solve", robot),
                                self.base, self.contacts)

    def reset(self) -> None:
        """Forget the level monitors' history (the hysteresis of ``cmd.levels[k].status``)."""
        self._switch.reset()

    def solve(self, state) -> Command:
        """Torques ``Gamma_N`` for ``state``; ``cmd.levels`` has each level's rank and residual."""
        if state.robot is not self.robot:
            self.robot.check_state(state)
        return self._switch.solve(state)


class AnalyticReports(Reports):
    """The reports of a core analytic command, from its record ``(report, clock, solved, state)``
    (:class:`~qpwbc.command.CoreEngine`): levels and stage times from the core's ``StepReport``; the
    constraints, which the controller only evaluates, from ``constraints`` at the state; ``limited``:
    the unilateral contacts' names."""

    keeps_state = True

    def __init__(self, constraints: list, limited: list[str]):
        self._constraints, self.limited = constraints, limited

    def levels(self, cmd):
        return level_reports(cmd._record[0].levels)

    def constraints(self, cmd):
        report, _, _, state = cmd._record
        return [c.report(state, cmd.tau, cmd.qdd) for c in self._constraints] + \
            contact_reports(report.contacts, self.limited)

    def timings(self, cmd):
        report, clock, solved, _ = cmd._record
        copied = (cmd._built - solved) / 1e3
        return analytic_timings(clock.timings(report.sample, report.times.reduction), report.times, copied)

    def release(self, record, part):
        return record[:3] + (None,) if part == "constraints" else record   # the state served the constraints only


def analytic_timings(dynamics: dict, times, copied: float) -> dict:
    """``cmd.timings`` of a core analytic step: the state's stages ``dynamics``, the core's ``times``
    (its ``StageTimes``), and ``copied`` [us], copying the command out of the core and building it
    (part of ``output``)."""
    timings = dynamics
    timings["tasks"] = times.tasks
    for k, level_time in enumerate(times.levels):
        timings[f"level[{k}]"] = level_time
    timings["output"] = times.output + copied
    return timings
