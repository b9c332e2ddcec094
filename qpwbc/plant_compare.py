"""One closed loop on two plants: qpwbc's pinocchio ABA + RK4, and another (MuJoCo).

Both runs start from the scenario's state with a fresh controller each; the controller sees
pinocchio states either way. Reported next to each other: the final task errors, the CoM and
momentum drifts (as :func:`qpwbc.stats.summarize_run` defines them), and the largest
differences along the run, step by step: ``pinocchio.difference(q_ref, q)`` split into base
position [m], base orientation [rad] and joints [rad], and the position [m] of every frame a
task controls.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from .errors import QpwbcError
from .sim import simulate
from .stats import summarize_run
from .tasks import FrameTask

PLANTS = ("pinocchio", "mujoco")


def make_plant(name: str, scenario, source: str = ""):
    """The plant called ``name`` (``pinocchio`` or ``mujoco``) for ``scenario``, built now (errors before any run,
    attributed to ``source``, the command)."""
    if name == "pinocchio":
        return scenario.plant()
    if name == "mujoco":
        from .mujoco_plant import MujocoPlant

        if scenario.contacts is not None:
            raise QpwbcError(f"the MuJoCo plant holds no contact ({scenario.contacts.describe()}): use the pinocchio "
                             "plant", "--plant", source)
        return MujocoPlant(scenario.robot)
    raise QpwbcError(f"expected one of {', '.join(PLANTS)}, got '{name}'", "--plant")


def _measures(summary: dict) -> dict:
    return {"tasks": {name: task["final_error"] for name, task in summary["tasks"].items()},
            **{key: summary[key] for key in ("com_drift_m", "momentum_drift", "angular_momentum_drift")}}


def compare_plants(scenario, make_controller, log, plant, progress: bool = True) -> dict:
    """``log`` (``make_controller()``'s run on ``plant``) against the same loop on the pinocchio plant."""
    robot = scenario.robot
    reference = scenario.plant()
    ref_controller = make_controller()
    ref_log = simulate(robot, ref_controller, scenario.q0, scenario.v0, scenario.dt, scenario.duration,
                       scenario.substeps, progress=progress, desc="pinocchio plant", plant=reference)
    model, data_ref, data = robot.model, robot.model.createData(), robot.model.createData()
    frames = {task.frame: model.getFrameId(task.frame) for task in scenario.stack.tasks if isinstance(task, FrameTask)}
    dq = np.array([pin.difference(model, a, b) for a, b in zip(ref_log.q, log.q)])
    frame_diff = dict.fromkeys(frames, 0.0)
    for q_ref, q in zip(ref_log.q, log.q):
        pin.framesForwardKinematics(model, data_ref, q_ref)
        pin.framesForwardKinematics(model, data, q)
        for name, fid in frames.items():
            gap = float(np.linalg.norm(data.oMf[fid].translation - data_ref.oMf[fid].translation))
            frame_diff[name] = max(frame_diff[name], gap)
    return {
        "reference": reference.describe(), "plant": plant.describe(), "step_s": scenario.dt / scenario.substeps,
        "steps": len(log.t),
        "columns": {"pinocchio": _measures(summarize_run(ref_log, scenario, ref_controller)),
                    plant.name: _measures(summarize_run(log, scenario, ref_controller))},
        "max_difference": {"base_position_m": float(np.abs(dq[:, :3]).max()),
                           "base_orientation_rad": float(np.linalg.norm(dq[:, 3:6], axis=1).max()),
                           "joints_rad": float(np.abs(dq[:, 6:]).max()) if dq.shape[1] > 6 else 0.0,
                           "frames_m": frame_diff},
    }


def format_plants(result: dict) -> str:
    """The human table of :func:`compare_plants`: one column per plant, then the largest differences."""
    (ref_name, ref), (name, other) = result["columns"].items()
    lines = [f"  plants, {result['steps']} steps of {result['step_s'] * 1e3:g} ms: {result['reference']} vs {result['plant']}",
             f"    {'':<34}{ref_name:>12}{name:>12}"]
    for task in ref["tasks"]:
        lines.append(f"    {task + ' final error':<34}{ref['tasks'][task]:>12.3e}{other['tasks'][task]:>12.3e}")
    for key, label in (("com_drift_m", "CoM drift [m]"), ("momentum_drift", "momentum drift"),
                       ("angular_momentum_drift", "angular momentum drift [kg m^2/s]")):
        lines.append(f"    {label:<34}{ref[key]:>12.3e}{other[key]:>12.3e}")
    d = result["max_difference"]
    lines.append(f"    largest difference along the run: joints {d['joints_rad']:.3e} rad, base position "
                 f"{d['base_position_m']:.3e} m, base orientation {d['base_orientation_rad']:.3e} rad")
    lines += [f"    {frame + ' position':<34}{gap:>12.3e} m" for frame, gap in d["frames_m"].items()]
    return "\n".join(lines)
