"""A prioritized stack: strict levels, each one or more tasks whose rows are stacked."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import QpwbcError
from .tasks import Task, TaskTerms


@dataclass
class LevelTerms:
    """One level's rows at one state, weighted and reduced to joint torques.

    With ``W = diag(weights)`` the level asks ``W^1/2 (J* A*^-1 Gamma + d) = W^1/2 acc``;
    ``J_star`` and ``target = acc - d`` are already multiplied by ``W^1/2``.
    """

    tasks: list[TaskTerms]
    J_star: np.ndarray
    target: np.ndarray
    sqrt_w: np.ndarray | None   # None: every weight is 1
    identity: bool = False      # J_star is I_n (a posture over every joint): products with it can be skipped

    def residual(self, qdd: np.ndarray) -> float:
        """``|| J qdd + drift - acc ||`` over the level's rows, unweighted."""
        return math.sqrt(sum(float(e @ e) for e in (t.J @ qdd + t.drift - t.acc for t in self.tasks)))


class Level:
    """Tasks sharing one priority; a task's ``weight`` scales its rows' squared residual."""

    def __init__(self, tasks: list[Task], name: str | None = None):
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

    def terms(self, state) -> LevelTerms:
        """Task rows at ``state``, reduced: ``J* = J Sbar``, ``d = c - J_b A_bb^-1 h_b - J* A*^-1 h*``."""
        terms = [task.compute(state) for task in self.tasks]
        if len(terms) == 1 and terms[0].weight == 1.0:  # the common case: nothing to stack or weight
            task = self.tasks[0]
            J_star, d = task.reduce(state, terms[0])
            return LevelTerms(terms, J_star, terms[0].acc - d, None, task.identity)
        J = np.vstack([t.J for t in terms])
        drift = np.concatenate([t.drift for t in terms])
        acc = np.concatenate([t.acc for t in terms])
        sqrt_w = np.concatenate([np.full(t.acc.size, np.sqrt(t.weight)) for t in terms])
        J_star, d = state.reduce(J, drift)
        return LevelTerms(terms, sqrt_w[:, None] * J_star, sqrt_w * (acc - d), sqrt_w)

    def __repr__(self) -> str:
        return f"Level({self.name!r})"


class Stack:
    """Priority levels, highest first: ``Stack([hand, [left, torso], posture])``.

    Each item is a :class:`Task` (a level of its own), a list of tasks (one level, rows stacked)
    or a :class:`Level`.
    """

    def __init__(self, levels):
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

    @property
    def tasks(self) -> list[Task]:
        """Every task, highest level first."""
        return [task for level in self.levels for task in level.tasks]

    def __len__(self) -> int:
        return len(self.levels)

    def __repr__(self) -> str:
        return "Stack(" + " / ".join(level.name for level in self.levels) + ")"


def checked_stack(stack) -> Stack:
    """``stack`` if it is a :class:`Stack`, else a located error (a controller's ``stack`` argument)."""
    if not isinstance(stack, Stack):
        raise QpwbcError(f"expected a Stack, got {type(stack).__name__}; wrap the tasks: Stack([task, ...])", "stack")
    return stack
