"""Closed-loop simulation of the plant ``A qdd + h = [w; Gamma]``: base unactuated (``w = 0``) or
actuated by the controller's base wrench ``w`` (:mod:`qpwbc.base`), held in the base frame like the torques;
with contacts (:mod:`qpwbc.contacts`), ``A qdd + h = S^T Gamma + J_c^T f`` with each contact frame held
where it started (:class:`ConstrainedDynamics`).

The controller runs every ``dt`` and holds its torques (zero-order hold) over ``substeps``
integrator steps. A plant is any object with a ``name``, ``describe()`` (one line) and
``step(q, v, tau, h) -> (q, v)``: the state ``h`` [s] later under constant joint torques ``tau``,
in pinocchio's coordinates. The default, :class:`PinocchioPlant`, takes its accelerations from
pinocchio's ABA (or, with contacts, its constrained dynamics) and moves the state on the configuration manifold with ``pinocchio.integrate``;
:class:`qpwbc.mujoco_plant.MujocoPlant` is an independent one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from . import _core
from .errors import QpwbcError
from .schema import MAX_DURATION

INTEGRATORS = ("rk4", "euler")


@dataclass
class Log:
    """What :func:`simulate` records, one entry per control step ``k`` (``log.arrays(name)`` stacks a list).

    - ``t``: time ``k dt`` [s]
    - ``q``, ``v``: the state the controller saw (``q``: nq, base pose then joints; ``v``: nv, base
      twist in the base frame then joint velocities) [m, rad | m/s, rad/s]
    - ``tau``: the joint torques sent, held over the step (n) [N m]
    - ``task_errors``: task name -> list of ``||e||``, the norm of the task's position-level error
      (task units: m, rad), or for a force task ``|f - f_des|`` under the command [N]
    - ``levels``: the step's list of :class:`~qpwbc.command.LevelReport`, one per priority level
    - ``constraints``: the step's list of :class:`~qpwbc.command.ConstraintReport`, one per constraint
    - ``momentum``: total spatial momentum about the world origin, world axes (linear, angular)
      [kg m/s, kg m^2/s]
    - ``com``: centre of mass, world [m]
    - ``base_wrench``: ``||rnea(q, v, qdd)[:6] - w - (J_c^T f)[:6]||`` of the command, the base wrench
      it implies beyond the one it commands and the contacts' (0 up to rounding) [N, N m]
    - ``wrench``: the commanded base wrench ``w`` (6, base frame; zeros when free floating) [N, N m]
    - ``thrust``: the commanded thrusts ``u`` (k; empty without thrusters) [N]
    - ``base_active``: a box or thrust bound was active in the command
    - ``forces``: the commanded contact forces ``f`` (nc; empty without contacts) [N, N m]
    - ``plant_forces``: the plant's contact forces at the step's start under the command (nc) [N, N m]
    - ``step_time_us``: ``cmd.timings["total"]``, the controller's time for the step [us]
    - ``fallbacks``: QP solves the backend failed (or hit its iteration cap) that the fallback took over
    - ``diverged``: why the loop stopped early (``simulate(..., on_divergence="stop")``), else ``None``
    """

    t: list = field(default_factory=list)
    q: list = field(default_factory=list)
    v: list = field(default_factory=list)
    tau: list = field(default_factory=list)
    task_errors: dict = field(default_factory=dict)
    levels: list = field(default_factory=list)
    constraints: list = field(default_factory=list)
    momentum: list = field(default_factory=list)
    com: list = field(default_factory=list)
    base_wrench: list = field(default_factory=list)
    wrench: list = field(default_factory=list)
    thrust: list = field(default_factory=list)
    base_active: list = field(default_factory=list)
    forces: list = field(default_factory=list)
    plant_forces: list = field(default_factory=list)
    step_time_us: list = field(default_factory=list)
    fallbacks: list = field(default_factory=list)
    diverged: str | None = None

    def arrays(self, name: str) -> np.ndarray:
        """A logged list as a numpy array."""
        return np.asarray(getattr(self, name))


class ConstrainedDynamics:
    """A plant's contacts: ``qdd`` and the contact forces ``f`` from pinocchio's constrained dynamics
    (``constraintDynamics``: the KKT system of ``A qdd + h = S^T Gamma + J_c^T f`` and the contacts'
    zero acceleration, no Baumgarte correction), each contact frame held at its world placement at
    ``q`` (a surface contact its placement, a point contact its origin). ``f`` is LOCAL_WORLD_ALIGNED at
    the contact frames, as the controllers' ``cmd.forces``.

    Called in the core (``_core.ConstrainedForwardDynamics``) for the reason :func:`plant_acceleration`
    gives: Python's ``pin.constraintDynamics`` copies the Model at every call."""

    def __init__(self, robot, contacts, q):
        model = robot.model
        data = model.createData()
        pin.framesForwardKinematics(model, data, q)
        placements = [data.oMf[frame_id] for frame_id in contacts.frame_ids]
        self.core = _core.ConstrainedForwardDynamics(
            robot.rigid_body, list(contacts.frame_ids), [rows.stop - rows.start == 6 for rows in contacts.rows],
            [placement.rotation for placement in placements], [placement.translation for placement in placements])
        self.zeros = np.zeros(6)

    def acceleration(self, q, v, tau) -> np.ndarray:
        """``qdd`` under the joint torques ``tau`` with every contact held."""
        return self.core.acceleration(q, v, np.concatenate([self.zeros, tau]))

    def forces(self, q, v, tau) -> np.ndarray:
        """The contact forces ``f`` (nc) under ``tau`` at ``(q, v)``."""
        self.acceleration(q, v, tau)
        return self.core.forces


def plant_acceleration(robot, q, v, tau, wrench=None, constrained: ConstrainedDynamics | None = None) -> np.ndarray:
    """``qdd = ABA(q, v, [w; Gamma])``: forward dynamics under the base wrench ``w`` (base frame; zero if ``None``),
    or with contacts held their ``constrained`` dynamics.

    ABA is pinocchio's, called in the core (``robot.forward_dynamics``): Python's ``pin.aba`` is the same
    function but copies the whole Model at every call (pinocchio 3.8's check for mimic joints), which was
    three quarters of its time on Talos."""
    if constrained is not None:
        return constrained.acceleration(q, v, tau)
    return robot.forward_dynamics.acceleration(q, v, np.concatenate([np.zeros(6) if wrench is None else wrench, tau]))


def integrate(robot, q, v, tau, h: float, integrator: str = "rk4", wrench=None,
              constrained: ConstrainedDynamics | None = None):
    """One step of length ``h`` [s] under constant torques (and base wrench ``w``, constant in the base frame),
    with contacts held (``constrained``, a :class:`ConstrainedDynamics`) if given.

    ``euler``: semi-implicit, ``v+ = v + h qdd``, ``q+ = q (+) h v+`` (first order). ``rk4``:
    Runge-Kutta-Munthe-Kaas on ``(q, v)``, stages ``q (+) c h v_i`` (pinocchio's exp map), the
    base increment corrected by ``h^2/12 [v_1, v_4]`` (fourth order).
    """
    model = robot.model
    if integrator == "euler":
        v_next = v + h * plant_acceleration(robot, q, v, tau, wrench, constrained)
        return pin.integrate(model, q, h * v_next), v_next
    a1 = plant_acceleration(robot, q, v, tau, wrench, constrained)
    v2 = v + 0.5 * h * a1
    a2 = plant_acceleration(robot, pin.integrate(model, q, 0.5 * h * v), v2, tau, wrench, constrained)
    v3 = v + 0.5 * h * a2
    a3 = plant_acceleration(robot, pin.integrate(model, q, 0.5 * h * v2), v3, tau, wrench, constrained)
    v4 = v + h * a3
    a4 = plant_acceleration(robot, pin.integrate(model, q, h * v3), v4, tau, wrench, constrained)
    step = h / 6 * (v + 2 * v2 + 2 * v3 + v4)
    # Munthe-Kaas correction on the base's SE(3): without it the scheme is second order there
    step[:6] += h * h / 12 * pin.Motion(v[:6]).cross(pin.Motion(v4[:6])).vector
    return pin.integrate(model, q, step), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


class PinocchioPlant:
    """The default plant: ``qdd = ABA(q, v, S^T Gamma)`` integrated by :func:`integrate`; with ``contacts``
    (:class:`~qpwbc.contacts.Contacts`) pinocchio's constrained dynamics, each contact frame held where
    it is at ``q0`` (:class:`ConstrainedDynamics`)."""

    name = "pinocchio"

    def __init__(self, robot, integrator: str = "rk4", contacts=None, q0=None):
        if integrator not in INTEGRATORS:
            raise QpwbcError(f"expected one of {INTEGRATORS}, got '{integrator}'", "integrator")
        self.robot, self.integrator = robot, integrator
        self.contacts = contacts if contacts is not None and contacts.size else None
        if self.contacts is not None and q0 is None:
            raise QpwbcError("a plant with contacts needs the configuration that places them", "q0")
        self.constrained = None if self.contacts is None else ConstrainedDynamics(robot, self.contacts, q0)

    #: the plant takes a base wrench (``step(..., wrench=)``)
    base_wrench = True

    def step(self, q, v, tau, h: float, wrench=None):
        """``(q, v)`` after ``h`` [s] under constant joint torques ``tau`` [N m] and base wrench ``wrench``."""
        return integrate(self.robot, q, v, tau, h, self.integrator, wrench, self.constrained)

    def contact_forces(self, q, v, tau) -> np.ndarray:
        """The plant's contact forces (nc) at ``(q, v)`` under ``tau``."""
        return self.constrained.forces(q, v, tau)

    def describe(self) -> str:
        """One line: dynamics and integrator."""
        dynamics = "ABA" if self.contacts is None else f"constrained dynamics ({self.contacts.describe()})"
        return f"pinocchio {dynamics}, {'RK4' if self.integrator == 'rk4' else 'semi-implicit Euler'}"


def control_steps(duration: float, dt: float, field: str = "duration", source: str = "") -> int:
    """``round(duration / dt)``, the control steps in ``duration`` [s]; an error unless it is at least one."""
    if not (isinstance(duration, (int, float, np.number)) and math.isfinite(duration) and 0 < duration <= MAX_DURATION):
        raise QpwbcError(f"expected a duration in (0, {MAX_DURATION:g}] s, got {duration!r}", field, source)
    steps = int(round(duration / dt))
    if steps < 1:
        raise QpwbcError(f"{duration:g} s is shorter than one control period (dt = {dt:g} s)", field, source)
    return steps


def sampled_loop_growth(kp, kd, dt: float) -> np.ndarray:
    """Per axis, the spectral radius of the task error's sampled loop (docs/theory.md section 7): with the acceleration
    ``a = -kp e - kd ed`` held over a control period ``dt`` (what a feasible task gets),

        e+ = e + dt ed + dt^2 a / 2,   ed+ = ed + dt a.

    Above 1 the error grows every step whatever the robot does: the gains are too high for ``dt``
    (with ``kd = 2 sqrt(kp)``, exactly when ``kp dt^2 > 1``). Non-finite gains give ``inf``.
    """
    kp, kd = np.broadcast_arrays(np.asarray(kp, dtype=float), np.asarray(kd, dtype=float))
    with np.errstate(all="ignore"):
        loop = np.array([[1 - kp * dt * dt / 2, dt - kd * dt * dt / 2], [-kp * dt, 1 - kd * dt]])
        loop = np.moveaxis(loop, (0, 1), (-2, -1)).reshape(-1, 2, 2)
        finite = np.isfinite(loop).all(axis=(1, 2))
        growth = np.full(loop.shape[0], np.inf)
        growth[finite] = np.abs(np.linalg.eigvals(loop[finite])).max(axis=1)
    return growth


#: a loop that multiplies a task's error by more than this over the run is called unstable
GROWTH_LIMIT = 10.0


def unstable_gain(task, dt: float, steps: int) -> str | None:
    """Why ``task``'s gains diverge at ``dt``, or ``None``: its sampled loop
    (:func:`sampled_loop_growth`) alone multiplies the error by more than ``GROWTH_LIMIT`` over ``steps``."""
    growth = sampled_loop_growth(task.kp, task.kd, dt)
    worst = int(np.argmax(growth))
    with np.errstate(all="ignore"):
        if steps * np.log(growth[worst]) <= np.log(GROWTH_LIMIT):
            return None
    return (f"kp = {task.kp[worst]:.3g} [1/s^2] with kd = {task.kd[worst]:.3g} [1/s] is unstable at dt = {dt:g} s: "
            f"the sampled loop multiplies the error by {growth[worst]:.3g} a step (with kd = 2 sqrt(kp), kp must "
            f"stay below 1/dt^2 = {1 / dt ** 2:.3g})")


#: what :func:`simulate` does when the state stops being finite
ON_DIVERGENCE = ("raise", "stop")


def check_loop(dt: float, duration: float, substeps: int, integrator: str) -> int:
    """The number of control steps of a closed loop, after checking its arguments (located errors)."""
    if integrator not in INTEGRATORS:
        raise QpwbcError(f"expected one of {INTEGRATORS}, got '{integrator}'", "integrator")
    if not (isinstance(dt, (int, float, np.number)) and math.isfinite(dt) and dt > 0):
        raise QpwbcError(f"expected a positive control period [s], got {dt!r}", "dt")
    if not (isinstance(substeps, (int, np.integer)) and substeps >= 1):
        raise QpwbcError(f"expected a positive whole number of integrator steps, got {substeps!r}", "substeps")
    return control_steps(duration, dt)


def simulate(robot, controller, q0, v0, dt: float, duration: float, substeps: int = 1,
             integrator: str = "rk4", progress: bool = True, desc: str = "simulating", plant=None,
             on_divergence: str = "raise") -> Log:
    """Run ``controller`` in closed loop for ``duration`` [s] at period ``dt`` [s]; returns the :class:`Log`.

    ``plant`` integrates each of the ``substeps`` steps of a period (default: ``PinocchioPlant(robot,
    integrator)``); the controller always sees pinocchio states. A loop that diverges raises a
    :class:`QpwbcError` naming the likely cause: a task whose gains are unstable at ``dt``
    (:func:`unstable_gain`), else the worst-conditioned level; with ``on_divergence="stop"`` it
    returns the steps it recorded instead, the reason in ``log.diverged`` (a comparison of two
    controllers reports one that diverges).
    """
    if on_divergence not in ON_DIVERGENCE:
        raise QpwbcError(f"expected one of {ON_DIVERGENCE}, got {on_divergence!r}", "on_divergence")
    steps = check_loop(dt, duration, substeps, integrator)
    q, v = robot.check_configuration(q0, v0)
    contacts = getattr(controller, "contacts", None)
    plant = plant or PinocchioPlant(robot, integrator, contacts, q)
    actuated = base_is_actuated(plant, getattr(controller, "base", None))
    held = plant_holds_contacts(plant, contacts)
    log = Log()
    worst = ("", 0.0, 0)   # the worst-conditioned level so far: (name, condition, step)
    for k in tqdm(range(steps), desc=desc, disable=not progress, leave=False, unit="step"):
        state = robot.state(q, v, k * dt)
        try:
            cmd = controller.solve(state)
        except QpwbcError as err:   # e.g. rows no longer finite: say which gain drove them there
            unstable = unstable_task(controller, dt, steps)
            if unstable is None:
                raise
            raise QpwbcError(f"step {k} (t = {state.t:.4g} s): {err}; {unstable}", "simulate") from None
        record(log, robot, state, controller, cmd)
        log.plant_forces.append(plant.contact_forces(q, v, cmd.tau) if held else np.zeros(0))
        for level in cmd.levels:
            if np.isfinite(level.condition) and level.condition > worst[1]:
                worst = (level.name, level.condition, k)
        for _ in range(substeps):
            q, v = apply_command(plant, q, v, cmd, dt / substeps, actuated)
        if not (np.isfinite(q).all() and np.isfinite(v).all()):
            reason = divergence(controller, dt, steps, k, state.t, cmd.tau, worst)
            if on_divergence == "raise":
                raise QpwbcError(reason, "simulate")
            log.diverged = reason
            break
    return log


def base_is_actuated(plant, base) -> bool:
    """Whether the controller's ``base`` (``None``: free floating) commands a wrench; a located error if
    ``plant`` cannot take one."""
    actuated = base is not None and base.kind != "free_floating"
    if actuated and not getattr(plant, "base_wrench", False):
        raise QpwbcError(f"the {plant.name} plant takes no base wrench: a {base.kind} base runs on the "
                         "pinocchio plant", "plant")
    return actuated


def plant_holds_contacts(plant, contacts) -> bool:
    """Whether the controller has ``contacts`` (``None`` or empty: none); a located error unless
    ``plant`` holds the same ones (a plant that let them go would float while the controller pushes)."""
    if contacts is None or not contacts.size:
        return False
    held = getattr(plant, "contacts", None)
    if held is None or (held.names, held.frame_ids, held.rows) != (contacts.names, contacts.frame_ids, contacts.rows):
        raise QpwbcError(f"the controller holds contacts ({contacts.describe()}) that the {plant.name} plant does not: "
                         "build it with the same contacts (PinocchioPlant(robot, contacts=..., q0=...))", "plant")
    return True


def apply_command(plant, q, v, cmd, h: float, actuated: bool):
    """``(q, v)`` after ``h`` [s] of ``plant`` under ``cmd``'s torques and, with an actuated base, its base wrench."""
    return plant.step(q, v, cmd.tau, h, cmd.base_wrench) if actuated else plant.step(q, v, cmd.tau, h)


def unstable_task(controller, dt: float, steps: int) -> str | None:
    """``"task 'name': why"`` for the first task whose gains are unstable at ``dt`` (:func:`unstable_gain`), or ``None``."""
    for task in controller.stack.tasks:
        reason = unstable_gain(task, dt, steps)
        if reason:
            return f"task '{task.name}': {reason}"
    return None


def divergence(controller, dt: float, steps: int, step: int, t: float, tau, worst) -> str:
    """Why a closed loop diverged at ``step``: an unstable gain if a task has one, else the level that
    reached the worst condition (``worst = (name, condition, step)``)."""
    torques = np.abs(tau)
    start = (f"the closed loop diverged at step {step} (t = {t:.4g} s) under torques up to "
             f"{torques[np.isfinite(torques)].max(initial=0.0):.3g} N m" + ("" if np.isfinite(tau).all() else " and NaN/inf"))
    unstable = unstable_task(controller, dt, steps)
    if unstable:
        return f"{start}; {unstable}"
    return (f"{start}; level '{worst[0]}' reached condition {worst[1]:.3g} at step {worst[2]}: a near-singular task: "
            "start away from the singularity or widen the controller's band (Python API)")


def record(log: Log, robot, state, controller, cmd) -> None:
    """Append one control step to ``log``."""
    log.t.append(state.t)
    log.q.append(state.q.copy())
    log.v.append(state.v.copy())
    log.tau.append(cmd.tau.copy())
    for task in controller.stack.tasks:
        log.task_errors.setdefault(task.name, []).append(task.logged_error(state, cmd))
    log.levels.append(cmd.levels)
    log.constraints.append(cmd.constraints)
    log.momentum.append(state.world_momentum())
    log.com.append(state.com.copy())
    wrench = pin.rnea(robot.model, robot.data, state.q, state.v, cmd.qdd)[:6]
    contacts = getattr(controller, "contacts", None)
    if contacts is not None and contacts.size:
        wrench = wrench - contacts.jacobian(state)[:, :6].T @ cmd.forces
    log.base_wrench.append(float(np.linalg.norm(wrench - cmd.base_wrench)))
    log.wrench.append(np.array(cmd.base_wrench))
    log.thrust.append(np.array(cmd.thrust))
    log.base_active.append(bool(cmd.base_active))
    log.forces.append(np.array(cmd.forces))
    log.step_time_us.append(cmd.timings["total"])
    log.fallbacks.append(int(cmd.timings.get("fallback_solves", 0)))
