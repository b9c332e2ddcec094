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
    }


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
    lines.append(f"  step time                 median {s['median']:.0f} us, p95 {s['p95']:.0f} us")
    return "\n".join(lines)
