"""Analytic vs QP cascade: from the same initial state, and on the same states along one trajectory."""
from __future__ import annotations

import numpy as np
from tqdm import tqdm

from .sim import apply_command, base_is_actuated, plant_holds_contacts, simulate
from .stats import summarize_run


def compare(scenario, solver: str = "proxsuite", progress: bool = True, plant=None) -> dict:
    """Both controllers on ``scenario``.

    ``same_states``: along the QP's closed-loop trajectory, both commands at every state:
    ``|tau_qp - tau_analytic|`` split by whether a QP constraint was active, and which limits
    the analytic command breaks (it imposes none). ``closed_loop``: each controller's own run
    from the same initial state (its task errors and constraint violations; a run that diverges
    stops there and says why in ``closed_loop[name]["diverged"]``). ``plant`` moves both (default:
    the pinocchio plant).
    """
    return compare_runs(scenario, solver, progress, plant)[0]


def compare_runs(scenario, solver: str = "proxsuite", progress: bool = True, plant=None) -> tuple[dict, dict]:
    """:func:`compare`'s result and the closed-loop logs it summarises, ``{"qp": Log, "analytic": Log}``."""
    robot = scenario.robot
    plant = plant or scenario.plant()
    qp, analytic = scenario.controller("qp", solver), scenario.controller("analytic")
    q, v = scenario.q0.copy(), scenario.v0.copy()
    actuated = base_is_actuated(plant, scenario.base)
    plant_holds_contacts(plant, scenario.contacts)
    diff, active, broken, violation, wrenches = [], [], {}, 0.0, []
    for k in tqdm(range(scenario.steps), desc="same states", disable=not progress, leave=False, unit="step"):
        state = robot.state(q, v, k * scenario.dt)
        cmd_qp, cmd_an = qp.solve(state), analytic.solve(state)
        diff.append(float(np.max(np.abs(cmd_qp.tau - cmd_an.tau))))
        wrenches.append((cmd_qp.base_wrench, cmd_an.base_wrench))
        active.append(any(c.active for c in cmd_qp.constraints) or any(lv.qp for lv in cmd_qp.levels)
                      or cmd_qp.base_active)
        for c in cmd_an.constraints:
            if c.violated:
                broken[c.name] = broken.get(c.name, 0) + 1
                violation = max(violation, c.violation)
        for _ in range(scenario.substeps):
            q, v = apply_command(plant, q, v, cmd_qp, scenario.dt / scenario.substeps, actuated)
    diff, active, wrenches = np.array(diff), np.array(active), np.array(wrenches)
    runs, logs = {}, {}
    for ctrl in (qp, analytic):
        logs[ctrl.name] = simulate(robot, ctrl, scenario.q0, scenario.v0, scenario.dt, scenario.duration,
                                   scenario.substeps, progress=progress, desc=f"closed loop {ctrl.name}", plant=plant,
                                   on_divergence="stop")
        runs[ctrl.name] = summarize_run(logs[ctrl.name], scenario, ctrl)
    inactive = diff[~active]
    return {
        "scenario": str(scenario.path),
        "steps": int(diff.size),
        "solver": solver,
        "base": scenario.base.kind,
        "same_states": {
            "tau_diff_max": float(diff.max()),
            "tau_diff_median": float(np.median(diff)),
            "tau_diff_max_no_active_constraint": float(inactive.max()) if inactive.size else 0.0,
            "tau_diff_max_active_constraint": float(diff[active].max()) if active.any() else 0.0,
            "steps_with_active_constraint": int(active.sum()),
            "analytic_broken_limits": broken,
            "analytic_max_violation": violation,
            "tau_diff": diff.tolist(),
            "active": active.tolist(),
            # the base wrench (base frame) of each controller, step by step: [qp (6), analytic (6)]
            "base_wrench_qp": wrenches[:, 0].tolist(),
            "base_wrench_analytic": wrenches[:, 1].tolist(),
            "base_wrench_diff_max": float(np.abs(wrenches[:, 0] - wrenches[:, 1]).max()),
        },
        "closed_loop": runs,
    }, logs


def format_compare(result: dict) -> str:
    """Human summary of :func:`compare`."""
    s = result["same_states"]
    lines = [f"{result['scenario']}: analytic vs QP ({result['solver']}), {result['steps']} steps",
             "  on the same states (the QP's trajectory): max |tau_qp - tau_analytic| [N m]",
             f"    steps with no active constraint   {s['tau_diff_max_no_active_constraint']:.3e}"
             f"  ({result['steps'] - s['steps_with_active_constraint']} steps)",
             f"    steps with an active constraint   {s['tau_diff_max_active_constraint']:.3e}"
             f"  ({s['steps_with_active_constraint']} steps)"]
    if s["analytic_broken_limits"]:
        broken = ", ".join(f"{name} on {n} steps" for name, n in s["analytic_broken_limits"].items())
        lines.append(f"  the analytic command breaks: {broken} (worst excess {s['analytic_max_violation']:.3e})")
    else:
        lines.append("  the analytic command breaks no limit")
    if result["base"] != "free_floating":
        qp_w, an_w = np.array(s["base_wrench_qp"]), np.array(s["base_wrench_analytic"])
        lines.append(f"  base wrench ({result['base']}), same states: {'':<9}{'qp':>11}{'analytic':>16}")
        for label, part in (("max |force| [N]", slice(0, 3)), ("max |torque| [N m]", slice(3, 6))):
            lines.append(f"  {'':<41}{label:<22}{np.linalg.norm(qp_w[:, part], axis=1).max():>11.4g}"
                         f"{np.linalg.norm(an_w[:, part], axis=1).max():>16.4g}")
        lines.append(f"  {'':<41}{'max |w_qp - w_an|':<22}{s['base_wrench_diff_max']:>11.3e}")
    lines.append(f"  closed loop from the same initial state:  {'task':<22}{'qp final':>11}{'analytic final':>16}")
    qp, an = result["closed_loop"]["qp"], result["closed_loop"]["analytic"]
    for name in qp["tasks"]:
        lines.append(f"  {'':<41}{name:<22}{qp['tasks'][name]['final_error']:>11.3e}"
                     f"{an['tasks'][name]['final_error']:>16.3e}")
    lines.append(f"  {'':<41}{'max limit violation':<22}{qp['max_constraint_violation']:>11.3e}"
                 f"{an['max_constraint_violation']:>16.3e}")
    for name, run in result["closed_loop"].items():
        if run["diverged"]:
            lines.append(f"  the {name} closed loop stopped after {run['steps']} steps (its final errors are there): "
                         f"{run['diverged']}")
    return "\n".join(lines)
