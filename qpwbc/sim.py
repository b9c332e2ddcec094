"""Closed-loop simulation of the free-floating plant: ``A qdd + h = S^T Gamma``, base unactuated.

The controller runs every ``dt`` and holds its torques (zero-order hold) over ``substeps``
integrator steps. A plant is any object with a ``name``, ``describe()`` (one line) and
``step(q, v, tau, h) -> (q, v)``: the state ``h`` [s] later under constant joint torques ``tau``,
in pinocchio's coordinates. The default, :class:`PinocchioPlant`, takes its accelerations from
pinocchio's ABA and moves the state on the configuration manifold with ``pinocchio.integrate``;
:class:`qpwbc.mujoco_plant.MujocoPlant` is an independent one.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from .errors import QpwbcError

INTEGRATORS = ("rk4", "euler")


@dataclass
class Log:
    """Per control step: time [s], state, command, task errors, momentum, CoM, reports, timings."""

    t: list = field(default_factory=list)
    q: list = field(default_factory=list)
    v: list = field(default_factory=list)
    tau: list = field(default_factory=list)
    task_errors: dict = field(default_factory=dict)      # task name -> [||e||]
    levels: list = field(default_factory=list)           # [LevelReport per level]
    constraints: list = field(default_factory=list)      # [ConstraintReport per constraint]
    momentum: list = field(default_factory=list)         # spatial momentum about the world origin (6)
    com: list = field(default_factory=list)
    base_wrench: list = field(default_factory=list)      # ||rnea(q, v, qdd)[:6]|| of the command
    step_time_us: list = field(default_factory=list)

    def arrays(self, name: str) -> np.ndarray:
        """A logged list as a numpy array."""
        return np.asarray(getattr(self, name))


def plant_acceleration(robot, q, v, tau) -> np.ndarray:
    """``qdd = ABA(q, v, S^T Gamma)``: forward dynamics with a zero base wrench."""
    return pin.aba(robot.model, robot.data, q, v, np.concatenate([np.zeros(6), tau]))


def integrate(robot, q, v, tau, h: float, integrator: str = "rk4"):
    """One step of length ``h`` [s] under constant torques.

    ``euler``: semi-implicit, ``v+ = v + h qdd``, ``q+ = q (+) h v+`` (first order). ``rk4``:
    Runge-Kutta-Munthe-Kaas on ``(q, v)``, stages ``q (+) c h v_i`` (pinocchio's exp map), the
    base increment corrected by ``h^2/12 [v_1, v_4]`` (fourth order).
    """
    model = robot.model
    if integrator == "euler":
        v_next = v + h * plant_acceleration(robot, q, v, tau)
        return pin.integrate(model, q, h * v_next), v_next
    a1 = plant_acceleration(robot, q, v, tau)
    v2 = v + 0.5 * h * a1
    a2 = plant_acceleration(robot, pin.integrate(model, q, 0.5 * h * v), v2, tau)
    v3 = v + 0.5 * h * a2
    a3 = plant_acceleration(robot, pin.integrate(model, q, 0.5 * h * v2), v3, tau)
    v4 = v + h * a3
    a4 = plant_acceleration(robot, pin.integrate(model, q, h * v3), v4, tau)
    step = h / 6 * (v + 2 * v2 + 2 * v3 + v4)
    # Munthe-Kaas correction on the base's SE(3): without it the scheme is second order there
    step[:6] += h * h / 12 * pin.Motion(v[:6]).cross(pin.Motion(v4[:6])).vector
    return pin.integrate(model, q, step), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


class PinocchioPlant:
    """The default plant: ``qdd = ABA(q, v, S^T Gamma)`` integrated by :func:`integrate`."""

    name = "pinocchio"

    def __init__(self, robot, integrator: str = "rk4"):
        if integrator not in INTEGRATORS:
            raise QpwbcError(f"expected one of {INTEGRATORS}, got '{integrator}'", "integrator")
        self.robot, self.integrator = robot, integrator

    def step(self, q, v, tau, h: float):
        """``(q, v)`` after ``h`` [s] under constant joint torques ``tau`` [N m]."""
        return integrate(self.robot, q, v, tau, h, self.integrator)

    def describe(self) -> str:
        """One line: dynamics and integrator."""
        return f"pinocchio ABA, {'RK4' if self.integrator == 'rk4' else 'semi-implicit Euler'}"


def simulate(robot, controller, q0, v0, dt: float, duration: float, substeps: int = 1,
             integrator: str = "rk4", progress: bool = True, desc: str = "simulating", plant=None) -> Log:
    """Run ``controller`` in closed loop for ``duration`` [s] at period ``dt`` [s]; returns the :class:`Log`.

    ``plant`` integrates each of the ``substeps`` steps of a period (default: ``PinocchioPlant(robot,
    integrator)``); the controller always sees pinocchio states.
    """
    plant = plant or PinocchioPlant(robot, integrator)
    q, v = np.array(q0, dtype=float), np.array(v0, dtype=float)
    log = Log()
    steps = int(round(duration / dt))
    worst = ("", 0.0, 0)   # the worst-conditioned level so far: (name, condition, step)
    for k in tqdm(range(steps), desc=desc, disable=not progress, leave=False, unit="step"):
        state = robot.state(q, v, k * dt)
        cmd = controller.solve(state)
        record(log, robot, state, controller, cmd)
        for level in cmd.levels:
            if np.isfinite(level.condition) and level.condition > worst[1]:
                worst = (level.name, level.condition, k)
        for _ in range(substeps):
            q, v = plant.step(q, v, cmd.tau, dt / substeps)
        if not (np.isfinite(q).all() and np.isfinite(v).all()):
            raise QpwbcError(
                f"the closed loop diverged at step {k} (t = {state.t:.4g} s) under torques up to "
                f"{np.abs(cmd.tau).max():.3g} N m; level '{worst[0]}' reached condition {worst[1]:.3g} at step "
                f"{worst[2]}: a near-singular task: start away from the singularity or raise the controller's eps (Python API)",
                "simulate")
    return log


def record(log: Log, robot, state, controller, cmd) -> None:
    """Append one control step to ``log``."""
    log.t.append(state.t)
    log.q.append(state.q.copy())
    log.v.append(state.v.copy())
    log.tau.append(cmd.tau.copy())
    for task in controller.stack.tasks:
        log.task_errors.setdefault(task.name, []).append(float(np.linalg.norm(task.compute(state).error)))
    log.levels.append(cmd.levels)
    log.constraints.append(cmd.constraints)
    log.momentum.append(state.world_momentum())
    log.com.append(state.com.copy())
    wrench = pin.rnea(robot.model, robot.data, state.q, state.v, cmd.qdd)[:6]
    log.base_wrench.append(float(np.linalg.norm(wrench)))
    log.step_time_us.append(cmd.timings["total"])
