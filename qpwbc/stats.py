"""Timing statistics (median / p95 / max in microseconds) and run summaries."""
from __future__ import annotations

import numpy as np


def timing_stats(samples_us) -> dict:
    """``{"median", "p95", "max"}`` of timings in microseconds (zeros when there are none)."""
    x = np.asarray(samples_us, dtype=float)
    if x.size == 0:
        return {"median": 0.0, "p95": 0.0, "max": 0.0}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "max": float(x.max())}


def summarize_run(log, scenario, controller) -> dict:
    """The machine-readable result of a closed loop (the ``--json`` of ``qpwbc run``).

    Drifts are the largest deviation from the initial value over the run: ``com_drift_m`` [m],
    ``momentum_drift`` (total spatial momentum about the world origin, [kg m/s | kg m^2/s]),
    ``angular_momentum_drift`` [kg m^2/s] (about the world origin).
    """
    momentum, com = log.arrays("momentum"), log.arrays("com")
    violations = [c.violation for step in log.constraints for c in step]
    return {
        "scenario": str(scenario.path),
        "robot": scenario.robot.name,
        "steps": len(log.t),
        "diverged": log.diverged,
        "dt": scenario.dt,
        "controller": controller.name,
        "solver": getattr(controller, "solver", None),
        "com_drift_m": float(np.max(np.linalg.norm(com - com[0], axis=1))),
        "momentum_drift": float(np.max(np.linalg.norm(momentum - momentum[0], axis=1))),
        "angular_momentum_drift": float(np.max(np.linalg.norm(momentum[:, 3:] - momentum[0, 3:], axis=1))),
        "max_base_wrench": float(max(log.base_wrench)),
        "max_constraint_violation": float(max(violations, default=0.0)),
        "imposes_constraints": controller.name != "analytic",
        "constraint_active_steps": _steps_where(log, "active"),
        "constraint_violated_steps": _steps_where(log, "violated"),
        "fallback_solves": int(sum(log.fallbacks)),
        "tasks": {name: {"final_error": errors[-1], "max_error": float(max(errors))}
                  for name, errors in log.task_errors.items()},
        "step_time_us": timing_stats(log.step_time_us),
        "base": base_summary(log, scenario.dt, getattr(controller, "base", None)),
        "contacts": contact_summary(log, scenario.robot, getattr(controller, "contacts", None)),
    }


def contact_summary(log, robot, contacts) -> dict:
    """Per contact (``{}`` without): the largest commanded force and torque [N, N m], how far the
    contact frame moved from where it started (``drift_m``, and ``drift_rad`` for a surface contact),
    and ``plant_gap``, the largest difference between the plant's contact forces and the commanded ones."""
    if contacts is None or not contacts.size or not log.q:
        return {}
    import pinocchio as pin

    model, data = robot.model, robot.model.createData()
    forces, plant = log.arrays("forces"), log.arrays("plant_forces")
    start, drift = {}, {name: [0.0, 0.0] for name in contacts.names}
    normals = {name: [] for name in contacts.names}   # each step's contact normal (world)
    for q in log.q:
        pin.framesForwardKinematics(model, data, q)
        for name, frame_id, item in zip(contacts.names, contacts.frame_ids, contacts.items):
            placement = data.oMf[frame_id]
            start.setdefault(name, pin.SE3(placement))
            moved = start[name].actInv(placement)
            drift[name] = [max(drift[name][0], float(np.linalg.norm(placement.translation - start[name].translation))),
                           max(drift[name][1], float(np.linalg.norm(pin.log3(moved.rotation))))]
            normals[name].append(placement.rotation[:, 2] if item.normal is None else
                                 np.asarray(item.normal) / np.linalg.norm(item.normal))
    result = {}
    for name, item, rows in zip(contacts.names, contacts.items, contacts.rows):
        f = forces[:, rows]
        entry = {"kind": item.kind, "frame": item.frame,
                 "max_force_N": float(np.linalg.norm(f[:, :3], axis=1).max()),
                 "drift_m": drift[name][0],
                 "plant_gap": float(np.abs(plant[:, rows] - f).max()) if plant.size else None}
        if item.kind == "surface":
            entry["max_torque_Nm"] = float(np.linalg.norm(f[:, 3:], axis=1).max())
            entry["drift_rad"] = drift[name][1]
        if item.unilateral and plant.size:   # the plant's forces against the contact (the true cone)
            felt = plant[:, rows][:, :3]
            normal = np.einsum("ij,ij->i", felt, np.array(normals[name]))
            tangential = np.linalg.norm(felt - normal[:, None] * np.array(normals[name]), axis=1)
            entry["plant_min_normal_N"] = float(normal.min())
            if item.mu is not None:
                with np.errstate(divide="ignore", invalid="ignore"):
                    use = np.where(tangential == 0, 0.0, np.where(normal > 0, tangential / (item.mu * normal), np.inf))
                entry["plant_friction_use"] = float(use.max())   # <= 1: inside the cone
        result[name] = entry
    return result


def base_summary(log, dt: float, base) -> dict:
    """What the base actuation did: ``kind``; the largest commanded force and torque [N, N m]; the
    steps on which a box or thrust bound was active; with thrusters, per thruster and in total, the
    peak thrust [N] and the integrated thrust ``sum u dt`` [N s] (a fuel proxy: propellant mass is
    it divided by the exhaust velocity)."""
    kind = base.kind if base is not None else "free_floating"
    wrench = log.arrays("wrench") if log.wrench else np.zeros((0, 6))
    result = {"kind": kind, "max_force_N": float(np.linalg.norm(wrench[:, :3], axis=1).max(initial=0.0)),
              "max_torque_Nm": float(np.linalg.norm(wrench[:, 3:], axis=1).max(initial=0.0)),
              "bound_active_steps": int(sum(log.base_active))}
    if kind == "thrusters" and log.thrust:
        thrust = log.arrays("thrust")
        result.update(peak_thrust_N=float(thrust.max()), integrated_thrust_Ns=float(thrust.sum() * dt),
                      thrusters={name: {"peak_N": float(thrust[:, i].max()), "integrated_Ns": float(thrust[:, i].sum() * dt)}
                                 for i, name in enumerate(base.names)})
    return result


def _steps_where(log, flag: str) -> dict:
    """Per constraint, the number of steps whose report has ``flag`` (``active`` or ``violated``) set."""
    if not log.constraints:
        return {}
    return {c.name: int(sum(getattr(step[i], flag) for step in log.constraints)) for i, c in enumerate(log.constraints[0])}


def format_run(summary: dict) -> str:
    """The human summary table of :func:`summarize_run`."""
    lines = [f"{summary['scenario']}: {summary['robot']}, {summary['steps']} steps of {summary['dt'] * 1e3:g} ms, "
             f"controller {summary['controller']}" + (f" ({summary['solver']})" if summary["solver"] else ""),
             f"  {'task':<28}{'final error':>14}{'max error':>14}"]
    for name, t in summary["tasks"].items():
        lines.append(f"  {name:<28}{t['final_error']:>14.3e}{t['max_error']:>14.3e}")
    s = summary["step_time_us"]
    lines += [f"  CoM drift                 {summary['com_drift_m']:.3e} m",
              f"  momentum drift            {summary['momentum_drift']:.3e} (angular {summary['angular_momentum_drift']:.3e} kg m^2/s)",
              f"  max base wrench           {summary['max_base_wrench']:.3e}",
              f"  max constraint violation  {summary['max_constraint_violation']:.3e}"]
    how = "" if summary["imposes_constraints"] else " (evaluated only: the analytic controller imposes no constraint)"
    for name, active in summary["constraint_active_steps"].items():
        violated = summary["constraint_violated_steps"][name]
        lines.append(f"  {name:<26}active on {active}, violated on {violated} of {summary['steps']} steps{how}")
    if summary["fallback_solves"]:
        lines.append(f"  QP fallback               DAQP solved {summary['fallback_solves']} QPs that the "
                     f"{summary['solver']} backend failed on or capped out")
    base = summary["base"]
    if base["kind"] != "free_floating":
        lines.append(f"  base ({base['kind']})        max force {base['max_force_N']:.4g} N, max torque "
                     f"{base['max_torque_Nm']:.4g} N m, a bound active on {base['bound_active_steps']} of {summary['steps']} steps")
        if "peak_thrust_N" in base:
            lines.append(f"  thrust                    peak {base['peak_thrust_N']:.4g} N, integrated "
                         f"{base['integrated_thrust_Ns']:.4g} N s (all thrusters)")
    for name, c in summary["contacts"].items():
        torque = f", max torque {c['max_torque_Nm']:.4g} N m" if "max_torque_Nm" in c else ""
        moved = f"{c['drift_m']:.2e} m" + (f", {c['drift_rad']:.2e} rad" if "drift_rad" in c else "")
        gap = "" if c["plant_gap"] is None else f"; plant force - command {c['plant_gap']:.2e}"
        if "plant_min_normal_N" in c:
            gap += f"; plant normal force >= {c['plant_min_normal_N']:.4g} N"
        if "plant_friction_use" in c:
            gap += f", friction {c['plant_friction_use']:.3g} of the cone"
        lines.append(f"  contact {name:<17} ({c['kind']}, {c['frame']}) max force {c['max_force_N']:.4g} N{torque}; "
                     f"moved {moved}{gap}")
    lines.append(f"  step time                 median {s['median']:.0f} us, p95 {s['p95']:.0f} us")
    return "\n".join(lines)
