"""Worst-case timing: ``qpwbc profile --hard N``.

A hard state is the scenario's start, perturbed, with three position-limited joints put
``PAST`` rad beyond a limit and moving outward at ``SPEED`` rad/s: every controller step then
starts in least violation with bounds active. Each shipped scenario runs with the model's own
limits (``constraints/model_limits.yaml``). For each controller the first call of a fresh
controller (cold) and every later call are timed (``robot.state`` + ``solve``), and the command
is checked: finite, and the torque bounds held, ``|Gamma_i| <= tau_max_i (1 + 1e-12)``.
"""
from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from .constraints import TorqueLimits
from .robot import quiet_garbage_collector
from .stats import timing_stats

PAST = 0.05           # [rad] beyond the limit
SPEED = 1.0           # [rad/s] outward
LIMITED_JOINTS = 3    # joints put outside per state


def hard_states(scenario, count: int, seed: int = 0) -> list:
    """``count`` states ``(q, v)``: ``q0`` perturbed, three limited joints past a limit, moving out."""
    robot = scenario.robot
    rng = np.random.default_rng(seed)
    limited = np.flatnonzero(np.isfinite(robot.q_min) & np.isfinite(robot.q_max) & (np.array(robot.joint_q_index) >= 0))
    states = []
    q_index = np.array(robot.joint_q_index)[limited]
    for _ in range(count):
        q = pin.integrate(robot.model, scenario.q0, np.concatenate([np.zeros(6), rng.normal(scale=0.05, size=robot.n)]))
        v = np.concatenate([rng.normal(scale=0.1, size=6), rng.normal(scale=0.2, size=robot.n)])
        q[q_index] = np.clip(q[q_index], robot.q_min[limited] + 1e-3, robot.q_max[limited] - 1e-3)
        for joint in rng.choice(limited, size=min(LIMITED_JOINTS, limited.size), replace=False):
            upper = rng.random() < 0.5
            q[robot.joint_q_index[joint]] = robot.q_max[joint] + PAST if upper else robot.q_min[joint] - PAST
            v[6 + joint] = SPEED if upper else -SPEED
        states.append((q, v))
    return states


def torque_excess(constraints, tau) -> float:
    """Largest ``|Gamma_i| / tau_max_i - 1`` over the torque limits (``-inf`` without any)."""
    excess = [float(np.max(np.abs(tau[c.rows]) / c.tau_max[c.rows] - 1.0)) for c in constraints
              if isinstance(c, TorqueLimits) and c.rows.size]
    return max(excess, default=-np.inf)


def step_stats(times_us) -> dict:
    """``cold_us``, the first step of a fresh controller, and ``median_us`` / ``p95_us`` / ``p99_us`` /
    ``max_us`` over the steps after it (over the cold one alone when there is no other)."""
    warm = times_us[1:] or times_us
    return {"cold_us": times_us[0], **{f"{key}_us": value for key, value in timing_stats(warm).items()},
            "p99_us": float(np.percentile(warm, 99))}


def time_controller(make_controller, robot, states, constraints) -> dict:
    """Cold first step of a fresh controller, then every step [us] (:func:`step_stats`); torque-bound
    excess; finiteness."""
    times, excess, finite = [], -np.inf, True
    with quiet_garbage_collector():   # collected before the controller is built: its first step stays its own
        controller = make_controller()
        for q, v in states:
            start = time.perf_counter_ns()
            cmd = controller.solve(robot.state(q, v))
            times.append((time.perf_counter_ns() - start) / 1e3)
            excess = max(excess, torque_excess(constraints, cmd.tau))
            finite &= bool(np.isfinite(cmd.tau).all())
    return {**step_stats(times), "torque_excess": excess, "finite": finite}


def profile_hard(scenarios, count: int, solver: str, seed: int = 0, progress: bool = True) -> dict:
    """Per scenario (with the model's limits), the cold and worst step of the QP and analytic controllers."""
    from .spec import load_constraints

    result = {"states": count, "solver": solver, "past_rad": PAST, "speed_rad_s": SPEED, "scenarios": {}}
    for scenario in tqdm(scenarios, desc="hard states", disable=not progress, leave=False, unit="scenario"):
        robot = scenario.robot
        constraints = load_constraints("model_limits", robot, scenario.dt)
        states = hard_states(scenario, count, seed)
        result["scenarios"][scenario.name] = {
            "robot": robot.name,
            "qp": time_controller(lambda: scenario.controller("qp", solver, constraints), robot, states, constraints),
            "analytic": time_controller(lambda: scenario.controller("analytic", constraints=constraints), robot, states,
                                        constraints),
        }
    return result


def format_hard(result: dict) -> str:
    """The table of :func:`profile_hard`: cold step, and median, p99 and max of the later steps [us], per
    scenario and controller."""
    lines = [f"{result['states']} hard states per scenario (3 joints {result['past_rad']} rad past a limit, "
             f"moving out at {result['speed_rad_s']} rad/s; model limits), QP solver {result['solver']}",
             f"  {'scenario':<24}{'controller':<10}{'cold':>9}{'median':>9}{'p99':>9}{'max':>9}  torque excess"]
    for name, entry in result["scenarios"].items():
        for label in ("qp", "analytic"):
            r = entry[label]
            excess = "-" if not np.isfinite(r["torque_excess"]) else f"{r['torque_excess']:.1e}"
            lines.append(f"  {name:<24}{label:<10}{r['cold_us']:>9.0f}{r['median_us']:>9.0f}{r['p99_us']:>9.0f}"
                         f"{r['max_us']:>9.0f}  {excess}{'' if r['finite'] else '  NON-FINITE'}")
    worst = max(entry["qp"]["max_us"] for entry in result["scenarios"].values())
    cold = max(entry["qp"]["cold_us"] for entry in result["scenarios"].values())
    lines.append(f"  worst QP step {worst:.0f} us, worst cold QP step {cold:.0f} us")
    return "\n".join(lines)
