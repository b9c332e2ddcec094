"""Runtime task changes: which task is active at which level, and a smooth ramp between two such stacks.

A stack's **configuration** places every declared task at one of the declared levels, or
nowhere (inactive). A **change** (activate, deactivate or move tasks) starts at a time ``t0`` and
ramps over ``T`` seconds. During the ramp a controller solves the old and the new configuration
at the same state and sends their convex blend (docs/theory.md section 8)

    Gamma = (1 - s) Gamma_old + s Gamma_new,   qdd = (1 - s) qdd_old + s qdd_new,
    s = 3 u^2 - 2 u^3,   u = clip((t - t0) / T, 0, 1),

and likewise the base wrench and thrusts of an actuated base (docs/theory.md section 10) and the
contact forces (section 11),
``C^1`` in time with exact ends (``s = 0``: the old command to the bit, ``s = 1``: the new one).
Why the blend keeps the hard constraints: both commands satisfy them at the same state, and the
cascade's hard constraints are convex in ``(Gamma, qdd, w, u)`` (the torque box, linear rows
``lo <= G qdd_r <= hi``, a wrench box or thrust bounds, and the dynamics
``A qdd + h = [w; Gamma]`` with ``w = 0`` or ``w = B u``, affine), so any convex
combination satisfies them; the least-violation relaxation, when the bounds cannot all hold,
does not depend on the tasks and is the same in both solves. The torque jump per step is bounded
by the smooth change of each command plus the ramp's share (``max ds/dt = 1.5 / T``, at ``u = 1/2``):

    max |Gamma(t+dt) - Gamma(t)| <= max(|dGamma_old|, |dGamma_new|) + 1.5 (dt / T) max |Gamma_new - Gamma_old|.

:class:`Timeline` holds the changes (timed ones from a scenario's ``schedule:``, and requests
for the next solve); :class:`Switcher` is what both controllers use: one solver per configuration
met, and the blend.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from time import perf_counter_ns
from typing import Callable

from .base import FREE_FLOATING
from .command import BaseOutput, Command, LevelReport
from .errors import QpwbcError, require_between
from .robot import suggest

ACTIONS = ("activate", "deactivate", "move")


def blend_fraction(t: float, start: float, ramp: float) -> float:
    """``s = 3u^2 - 2u^3`` with ``u = clip((t - start) / ramp, 0, 1)``, ``ramp > 0`` [s] (a ramp of 0 is a step:
    no blend)."""
    u = min(max((t - start) / ramp, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class Request:
    """One task change: ``action`` is ``activate`` (back at its declared level), ``deactivate`` or
    ``move`` (to declared level ``level``)."""

    task: str
    action: str
    level: int | None = None


@dataclass(frozen=True)
class Configuration:
    """Where each declared task sits: ``placement[i]`` is task ``i``'s level index, ``None`` if inactive."""

    names: tuple[str, ...]
    declared: tuple[int, ...]             # each task's declared level
    placement: tuple[int | None, ...]
    levels: int                           # declared levels

    @classmethod
    def start(cls, names, declared, inactive, field: str) -> "Configuration":
        """Every task at its declared level but those named in ``inactive``; at least one must stay active."""
        config = cls(tuple(names), tuple(declared), tuple(declared), max(declared) + 1)
        off = {config.index(name, field) for name in inactive}
        if len(off) == len(config.names):
            raise QpwbcError("every task starts inactive: at least one must start active", field)
        return cls(config.names, config.declared, tuple(None if i in off else k for i, k in enumerate(declared)),
                   config.levels)

    def tasks_at(self, level: int) -> tuple[int, ...]:
        """Indices of the tasks active at ``level``, in declared order."""
        return tuple(i for i, k in enumerate(self.placement) if k == level)

    @cached_property
    def active_levels(self) -> tuple[int, ...]:
        """Declared indices of the levels with at least one active task."""
        return tuple(k for k in range(self.levels) if k in self.placement)

    @cached_property
    def complete(self) -> bool:
        """Whether every declared level has an active task (the engine's levels are the declared ones)."""
        return len(self.active_levels) == self.levels

    def index(self, name: str, field: str) -> int:
        """The index of the task named ``name``, or a located error."""
        found = [i for i, n in enumerate(self.names) if n == name]
        if not found:
            raise QpwbcError(f"unknown task '{name}'{suggest(name, self.names)}; the stack has "
                             f"{', '.join(self.names)}", field)
        if len(found) > 1:
            raise QpwbcError(f"{len(found)} tasks are named '{name}': give them distinct names", field)
        return found[0]

    def apply(self, request: Request, where: str) -> "Configuration":
        """This configuration after ``request``; errors name ``where.<action>`` or ``where.level``."""
        field = f"{where}.{request.action}"
        i = self.index(request.task, field)
        now = self.placement[i]
        if request.action == "activate":
            if now is not None:
                raise QpwbcError(f"task '{request.task}' is already active (level {now})", field)
            level = self.declared[i]
        elif now is None:
            raise QpwbcError(f"task '{request.task}' is already inactive" +
                             ("; activate it before moving it" if request.action == "move" else ""), field)
        elif request.action == "deactivate":
            level = None
        else:
            level = request.level
            if not (isinstance(level, int) and not isinstance(level, bool) and 0 <= level < self.levels):
                raise QpwbcError(f"expected the index of a declared level, 0 to {self.levels - 1}, got {level!r}",
                                 f"{where}.level")
            if level == now:
                raise QpwbcError(f"task '{request.task}' is already at level {level}", f"{where}.level")
        placement = self.placement[:i] + (level,) + self.placement[i + 1:]
        if all(k is None for k in placement):
            raise QpwbcError("leaves the stack with no active task", field)
        return Configuration(self.names, self.declared, placement, self.levels)


@dataclass
class Change:
    """Requests that ramp together from ``start`` [s] (``None``: the next solve) over ``ramp`` [s]."""

    start: float | None
    ramp: float
    requests: list[tuple[Request, str]]   # each with where its errors point
    before: Configuration | None = None
    after: Configuration | None = None
    settled: "Phase | None" = None        # the phase once the ramp is over

    @property
    def end(self) -> float:
        return self.start + self.ramp


@dataclass(frozen=True)
class Phase:
    """The stack at one time: configuration ``new``, and during a ramp ``old`` and the fraction ``s`` of ``new``."""

    new: Configuration
    old: Configuration | None = None
    s: float = 1.0


class Timeline:
    """A stack's changes in time order, and the phase at any time: a function of ``t`` once every
    change has a start, so controllers sharing a stack, and reruns from ``t = 0``, see the same stack."""

    def __init__(self, initial: Configuration):
        self.initial = initial
        self.changes: list[Change] = []    # started or timed, in time order, ramps not overlapping
        self.pending: Change | None = None
        self._now = -math.inf              # the time of the last solve
        self._initial_phase = Phase(initial)

    def add(self, request: Request, ramp, at=None, where: str = "stack") -> None:
        """Queue ``request`` at ``at`` [s], or at the next solve (``at=None``), ramping over ``ramp`` [s].
        Requests with the same start and ramp form one change; timed changes come in time order and
        do not overlap (located errors name ``where.at``, ``where.ramp`` or the request's field)."""
        ramp = require_between(ramp, f"{where}.ramp", 0.0, math.inf)
        if at is None:
            change = self.pending or Change(None, ramp, [])
            if ramp != change.ramp:
                raise QpwbcError(f"expected the ramp of the change already requested for the next solve, "
                                 f"{change.ramp:g} s, got {ramp:g} s", f"{where}.ramp")
            self._compile(self._order(change), change, (request, where))
            self.pending = change
            return
        at = require_between(at, f"{where}.at", 0.0, math.inf)
        if at < self._now:
            raise QpwbcError(f"{at:g} s is in the past (the last solve was at t = {self._now:g} s)", f"{where}.at")
        last = self.changes[-1] if self.changes else None
        if last is not None and at == last.start:
            if ramp != last.ramp:
                raise QpwbcError(f"expected the ramp of the change at the same time, {last.ramp:g} s, got {ramp:g} s",
                                 f"{where}.ramp")
            self._compile(self._order(self.pending), last, (request, where))
            return
        if last is not None and at < last.start:
            raise QpwbcError(f"expected changes in time order: {at:g} s comes after {last.start:g} s", f"{where}.at")
        if last is not None and at < last.end:
            raise QpwbcError(f"starts during the ramp of the change at {last.start:g} s (until {last.end:g} s)",
                             f"{where}.at")
        change = Change(at, ramp, [])
        self._compile(self._order(self.pending) + [change], change, (request, where))
        self.changes.append(change)

    def _order(self, pending: Change | None) -> list[Change]:
        """The changes in the order they will apply: ``pending`` after those started by the last solve."""
        if pending is None:
            return list(self.changes)
        started = sum(c.start <= self._now for c in self.changes)
        return self.changes[:started] + [pending] + self.changes[started:]

    def _compile(self, changes: list[Change], target: Change, added=None) -> None:
        """Replay ``changes`` from the initial configuration with ``added`` (a request and where its
        errors point) joining ``target``, and set each change's ``before`` and ``after``. Nothing is
        changed when a request does not apply (its located error is raised)."""
        config, found = self.initial, []
        for change in changes:
            before = config
            for request, where in change.requests + ([added] if change is target and added else []):
                config = config.apply(request, where)
            found.append((before, config))
        if added:
            target.requests.append(added)
        for change, (before, after) in zip(changes, found):
            change.before, change.after, change.settled = before, after, Phase(after)

    def configurations(self) -> list[Configuration]:
        """The initial configuration and the one after each change, each once."""
        return list(dict.fromkeys([self.initial] + [c.after for c in self.changes]))

    def phase(self, t: float) -> Phase:
        """The stack at time ``t`` [s]; a change requested for the next solve starts at ``t`` (or when
        the ramp in progress ends)."""
        self._now = t
        if self.pending is not None:
            change, self.pending = self.pending, None   # dropped if it cannot start now
            started = [c for c in self.changes if c.start <= t]
            change.start = max(t, started[-1].end) if started else t
            later = self.changes[len(started):]
            if later and change.end > later[0].start:
                raise QpwbcError(f"the change requested at t = {t:g} s would ramp into the scheduled change at "
                                 f"{later[0].start:g} s", "stack.ramp")
            changes = started + [change] + later
            self._compile(changes, change)
            self.changes = changes
        current = None
        for change in self.changes:
            if change.start > t:
                break
            current = change
        if current is None:
            return self._initial_phase
        if t < current.end:
            return Phase(current.after, current.before, blend_fraction(t, current.start, current.ramp))
        return current.settled


def inactive_report(name: str, spectrum: str) -> LevelReport:
    """The report of a declared level with no active task: nothing asked, rank 0."""
    return LevelReport(name, 0, 0, math.nan, math.nan, 0.0, True, spectrum=spectrum, active=False)


class Switcher:
    """What both controllers share: one solver ("engine") per configuration met, and the blend.

    ``build(stack)`` makes an engine over a fixed stack (the configuration's active levels, see
    :meth:`qpwbc.stack.Stack.fixed`), whose ``solve(state)`` returns its :class:`Command` at a
    state whose tasks are prepared (a :class:`~qpwbc.command.CoreEngine`, or a level-by-level
    cascade). Engines of the configurations the stack's timeline already knows are built here,
    others when first needed, never per step. ``base`` (:mod:`qpwbc.base`) reports the bounds of a
    blended base command.
    """

    def __init__(self, stack, constraints, build: Callable, base=FREE_FLOATING, contacts=None):
        self.stack, self.constraints, self._build, self.base = stack, constraints, build, base
        self.contacts = contacts   # qpwbc.contacts.Contacts: a blend's contact forces are assessed by the engine
        self._timeline = stack.timeline
        self._engines: dict[Configuration, object] = {}
        self._last: tuple = (None, None)    # the configuration of the last step and its engine
        for config in stack.timeline.configurations():
            self.engine(config)

    def engine(self, config: Configuration):
        """The engine of ``config`` (built on first use)."""
        if config is not self._last[0]:   # a step in the same configuration skips hashing it
            if config not in self._engines:
                self._engines[config] = self._build(self.stack.fixed(config))
            self._last = (config, self._engines[config])
        return self._last[1]

    def reset(self) -> None:
        """Rebuild every engine met so far: no solver memory (warm start) is left."""
        self._engines = {config: self._build(self.stack.fixed(config)) for config in self._engines}
        self._last = (None, None)

    def solve(self, state) -> Command:
        """The command at ``state``: the current configuration's, or during a ramp the blend
        ``(1 - s) cmd_old + s cmd_new`` (torques, accelerations, base wrench and thrusts) with the new configuration's level
        reports; ``cmd.levels`` has one report per declared level, ``cmd.blend`` is ``s``."""
        start = perf_counter_ns()
        phase = self._timeline.phase(state.t)
        self.stack.prepare(state)
        prepared = perf_counter_ns()
        last_config, engine = self._last
        new = (engine if phase.new is last_config else self.engine(phase.new)).solve(state)
        if phase.old is None and phase.new.complete:   # the usual step: the engine's command as it is
            handed = perf_counter_ns()
            new.add_own_stages(start, prepared, handed, handed, state.clock)
            return new
        old = None if phase.old is None else self.engine(phase.old).solve(state)
        handed = perf_counter_ns()   # after both solves (their stages are their commands')
        cmd = self._declared(old, new, phase, state)
        cmd.add_own_stages(start, prepared, handed, perf_counter_ns(), state.clock)
        return cmd

    def _declared(self, old: Command | None, new: Command, phase: Phase, state) -> Command:
        """``new`` (blended with ``old`` during a ramp) with its levels and stage times at their declared
        indices; during a ramp the stage times add up both solves and the constraints are reported for
        the blended command."""
        tau, qdd, forces, timings = new.tau, new.qdd, new.forces, self._declared_timings(new.timings, phase.new)
        base = BaseOutput(new.base_wrench, new.thrust, new.base_active, new.base_violation)
        report = lambda: new.constraints   # noqa: E731
        if old is not None:
            s = phase.s
            tau, qdd = (1.0 - s) * old.tau + s * new.tau, (1.0 - s) * old.qdd + s * new.qdd
            forces = (1.0 - s) * old.forces + s * new.forces   # affine in (Gamma, qdd): the blend's own
            if self.base.kind != "free_floating":   # both inside the (convex) base bounds, and so the blend
                base = BaseOutput((1.0 - s) * old.base_wrench + s * new.base_wrench, (1.0 - s) * old.thrust + s * new.thrust)
                base.active, base.violation = self.base.core.assess(base.wrench, base.thrust)
            state_stages = state.timings
            for stage, value in self._declared_timings(old.timings, phase.old).items():
                if stage not in state_stages:
                    timings[stage] = timings.get(stage, 0) + value
            report = lambda: self._blend_reports(self.engine(phase.new), state, tau, qdd, forces)   # noqa: E731
        return Command.deferred(tau, qdd, lambda: self._declared_levels(new.levels, phase.new), timings, report, phase.s,
                                base=base, forces=forces)

    def _blend_reports(self, engine, state, tau, qdd, forces) -> list:
        """The constraint reports of a blended command: each limit's, then each unilateral contact's."""
        from .contacts import contact_reports

        reports = [c.report(state, tau, qdd) for c in self.constraints]
        if self.contacts is not None and self.contacts.limited:
            reports += contact_reports(engine.assess_contacts(forces), self.contacts.limited)
        return reports

    def _declared_levels(self, reports: list[LevelReport], config: Configuration) -> list[LevelReport]:
        """One report per declared level, in declared order: ``reports`` (of the active levels) in place."""
        by_level = dict(zip(config.active_levels, reports))
        spectrum = reports[0].spectrum
        return [by_level.get(k) or inactive_report(level.name, spectrum) for k, level in enumerate(self.stack.levels)]

    @staticmethod
    def _declared_timings(timings: dict, config: Configuration) -> dict:
        """``timings`` with ``level[j]`` (the engine's j-th level) renamed ``level[k]``, its declared index."""
        levels = config.active_levels
        return {f"level[{levels[int(stage[6:-1])]}]" if stage.startswith("level[") else stage: value
                for stage, value in timings.items() if stage != "total"}

