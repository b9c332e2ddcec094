"""A prioritized stack: strict levels, each one or more tasks whose rows are stacked."""
from __future__ import annotations

from . import _core
from .errors import QpwbcError
from .tasks import Task


class Level:
    """Tasks sharing one priority; a task's ``weight`` scales its rows' squared residual.

    At each state the core stacks the rows into ``A qdd_r ~ b`` with ``A = W^1/2 J*`` and
    ``b = W^1/2 (acc - c_r)``, ``c_r = c - J_b A_bb^-1 h_b`` (``qpwbc._core.TaskLevel``).
    """

    def __init__(self, tasks: list[Task], name: str | None = None):
        if not tasks:
            raise QpwbcError("a level needs at least one task", "levels")
        self.tasks = list(tasks)
        self.name = name or "+".join(t.name for t in self.tasks)
        self._core, self._robot = None, None

    def bind(self, robot) -> _core.TaskLevel:
        """The core level over ``robot``'s tasks (built once per robot)."""
        if self._robot is not robot:
            for task in self.tasks:
                if task._robot is not robot:
                    task.bind(robot)
            self._core, self._robot = _core.TaskLevel(self.name, [task.core for task in self.tasks]), robot
        return self._core

    def __repr__(self) -> str:
        return f"Level({self.name!r})"


class Stack:
    """Priority levels, highest first: ``Stack([hand, [left, torso], posture])``.

    Each item is a :class:`Task` (a level of its own), a list of tasks (one level, rows stacked)
    or a :class:`Level`.
    """

    def __init__(self, levels):
        self.levels = [item if isinstance(item, Level) else Level(item if isinstance(item, (list, tuple)) else [item])
                       for item in levels]
        if not self.levels:
            raise QpwbcError("a stack needs at least one level", "levels")

    @property
    def tasks(self) -> list[Task]:
        """Every task, highest level first."""
        return [task for level in self.levels for task in level.tasks]

    def bind(self, robot) -> list[_core.TaskLevel]:
        """The core levels over ``robot``, highest first."""
        return [level.bind(robot) for level in self.levels]

    def prepare(self, state) -> None:
        """Every task ready for ``state``: frames sampled, time-varying targets sent (see :meth:`Task.prepare`)."""
        for task in self.tasks:
            task.prepare(state)

    def __len__(self) -> int:
        return len(self.levels)

    def __repr__(self) -> str:
        return "Stack(" + " / ".join(level.name for level in self.levels) + ")"
