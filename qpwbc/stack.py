"""A prioritized stack: strict levels, each one or more tasks whose rows are stacked; tasks can be
switched on and off, or moved between levels, during a run (:mod:`qpwbc.schedule`)."""
from __future__ import annotations

from . import _core
from .errors import QpwbcError, require_between
from .schedule import Configuration, Phase, Request, Timeline
from .singularity import MAX_BAND
from .tasks import Task


class Level:
    """Tasks sharing one priority; a task's ``weight`` scales its rows' squared residual.

    At each state the core stacks the rows into ``A qdd_r ~ b`` with ``A = W^1/2 J*`` and
    ``b = W^1/2 (acc - c_r)``, ``c_r = c - J_b A_bb^-1 h_b`` (``qpwbc._core.TaskLevel``).
    ``band``: this level's own damping band (docs/theory.md section 9), for a level that is meant
    to approach a singularity; ``None`` takes the controller's ``band``.
    """

    def __init__(self, tasks: list[Task], name: str | None = None, band: float | None = None):
        if not isinstance(tasks, (list, tuple)):
            raise QpwbcError(f"expected a list of tasks, got {type(tasks).__name__}", "tasks")
        if not tasks:
            raise QpwbcError("a level needs at least one task", "tasks")
        for i, task in enumerate(tasks):
            if not isinstance(task, Task):
                raise QpwbcError(f"expected a Task (PositionTask, PostureTask, ...), got {type(task).__name__} "
                                 f"{task!r}", f"tasks[{i}]")
        self.tasks = list(tasks)
        self.name = name or "+".join(t.name for t in self.tasks)
        self.band = None if band is None else require_between(band, "band", 0.0, MAX_BAND)
        self._core, self._robot = None, None

    def bind(self, robot) -> _core.TaskLevel:
        """The core level over ``robot``'s tasks (built once per robot)."""
        if self._robot is not robot:
            for task in self.tasks:
                if task._robot is not robot:
                    task.bind(robot)
            self._core = _core.TaskLevel(self.name, [task.core for task in self.tasks], self.band)
            self._robot = robot
        return self._core

    def __repr__(self) -> str:
        return f"Level({self.name!r})"


class Stack:
    """Priority levels, highest first: ``Stack([hand, [left, torso], posture])``.

    Each item is a :class:`Task` (a level of its own), a list of tasks (one level, rows stacked)
    or a :class:`Level`. ``inactive``: names of tasks that start switched off. The declared
    levels stay the stack's levels (reports keep one per level); :meth:`activate`,
    :meth:`deactivate` and :meth:`move` change which task is active where, with a ramp.
    """

    def __init__(self, levels, inactive=()):
        if isinstance(levels, (str, bytes, Task, Level)) or not hasattr(levels, "__iter__"):
            raise QpwbcError(f"expected a list of levels, got {type(levels).__name__}", "Stack(levels)")
        self.levels = []
        for i, item in enumerate(levels):
            grouped = isinstance(item, (list, tuple))
            try:
                self.levels.append(item if isinstance(item, Level) else Level(item if grouped else [item]))
            except QpwbcError as err:   # Level names "tasks[j]": here it is item i, task j of it
                raise QpwbcError(err.reason, f"Stack(levels)[{i}]" + (err.field.removeprefix("tasks") if grouped
                                                                      else "")) from None
        if not self.levels:
            raise QpwbcError("a stack needs at least one level", "Stack(levels)")
        if isinstance(inactive, str):
            raise QpwbcError(f"expected a list of task names, got '{inactive}'", "Stack(inactive)")
        self._tasks = tuple(task for level in self.levels for task in level.tasks)   # what prepare() visits
        self._prepared_for, self._task_changes, self._varying = None, -1, ()   # prepare()'s last full visit
        declared = [k for k, level in enumerate(self.levels) for _ in level.tasks]
        self.timeline = Timeline(Configuration.start([task.name for task in self.tasks], declared, inactive,
                                                     "Stack(inactive)"))
        self._fixed: dict[Configuration, Stack] = {}
        self._levels: dict[tuple[int, tuple[int, ...]], Level] = {}

    @property
    def tasks(self) -> list[Task]:
        """Every task, highest level first."""
        return list(self._tasks)

    def bind(self, robot) -> list[_core.TaskLevel]:
        """The core levels over ``robot``, highest first."""
        return [level.bind(robot) for level in self.levels]

    # --- runtime changes (docs/theory.md section 8) ------------------------------------------------
    def activate(self, name: str, ramp: float = 0.2, at: float | None = None) -> None:
        """Switch task ``name`` on at its declared level, ramping over ``ramp`` [s] from the next solve
        (or from time ``at`` [s]): :mod:`qpwbc.schedule`."""
        self.timeline.add(Request(name, "activate"), ramp, at)

    def deactivate(self, name: str, ramp: float = 0.2, at: float | None = None) -> None:
        """Switch task ``name`` off, ramping over ``ramp`` [s] from the next solve (or from time ``at``)."""
        self.timeline.add(Request(name, "deactivate"), ramp, at)

    def move(self, name: str, level: int, ramp: float = 0.2, at: float | None = None) -> None:
        """Move active task ``name`` to declared level ``level`` (its rows join that level's), ramping
        over ``ramp`` [s] from the next solve (or from time ``at``)."""
        self.timeline.add(Request(name, "move", level), ramp, at)

    def phase(self, t: float) -> Phase:
        """The configuration at time ``t`` [s] and, during a ramp, the old one and the blend fraction."""
        return self.timeline.phase(t)

    def fixed(self, config: Configuration) -> "Stack":
        """The stack of ``config``'s active levels with no changes of its own (built once per
        configuration): a level whose tasks are the declared ones is the declared :class:`Level`."""
        if config not in self._fixed:
            levels = []
            for k in config.active_levels:
                tasks = config.tasks_at(k)
                if (k, tasks) not in self._levels:
                    declared = self.levels[k]
                    same = tasks == tuple(i for i, d in enumerate(config.declared) if d == k)
                    self._levels[k, tasks] = declared if same else Level([self.tasks[i] for i in tasks], declared.name,
                                                                             declared.band)
                levels.append(self._levels[k, tasks])
            self._fixed[config] = Stack(levels)
        return self._fixed[config]

    def prepare(self, state) -> None:
        """Every task ready for ``state``: bound to its robot, time-varying targets sent (see :meth:`Task.prepare`).
        While no task changed its robot or time dependence (``Task.changes``) since the last call on
        this robot, only the time-varying tasks are visited: the core has all the others need."""
        robot = state.robot
        if robot is not self._prepared_for or self._task_changes != Task.changes:
            for task in self._tasks:
                if task._robot is not robot:
                    task.bind(robot)
            self._varying = tuple(task for task in self._tasks if task.time_varying)
            self._prepared_for, self._task_changes = robot, Task.changes
        for task in self._varying:
            task.prepare(state)

    def __len__(self) -> int:
        return len(self.levels)

    def __repr__(self) -> str:
        return "Stack(" + " / ".join(level.name for level in self.levels) + ")"


def checked_stack(stack) -> Stack:
    """``stack`` if it is a :class:`Stack`, else a located error (a controller's ``stack`` argument)."""
    if not isinstance(stack, Stack):
        raise QpwbcError(f"expected a Stack, got {type(stack).__name__}; wrap the tasks: Stack([task, ...])", "stack")
    return stack
