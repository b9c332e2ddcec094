"""How a control step's cost grows with the number of priority levels and with the DOF count.

The benchmark's stack (right hand pose / left hand position / torso orientation / posture,
``tasks/bench_talos.yaml``) is built on several robots, truncated to its first 1, 2, 3 and 4
levels, with no hard constraint (the cost of the controllers themselves; the benchmark covers
the limits). Robots: Talos (nv 38) and the same model with joints locked by pinocchio's
``buildReducedModel`` (legs: nv 26; legs, head and grippers: nv 22), Talos with four more arms
(copies of its left arm and gripper in its URDF, 8 joints each, on the torso: nv 70), G1 (nv 35) and pinocchio's sample humanoid (nv 34). For each, a closed loop of ``--steps`` control steps at 1 kHz under
the 4-level QP cascade gives the states, and ``qpwbc.profiling`` times ``robot.state`` +
``solve`` of both controllers on them (one BLAS thread).

Reported: the median per step [us] of the QP cascade (the core's hierarchical solver) and of the analytic
controller, per robot and number of levels, and the median of each level's own stage.

    .venv/bin/python examples/scaling.py [--steps N] [--json PATH]
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pinocchio as pin
from tqdm import tqdm

import qpwbc
from qpwbc import FrameTask, OrientationTask, PositionTask, PostureTask, Robot, Scenario, Stack
from qpwbc.profiling import profile_scenario

#: (right hand, left hand, torso) frames per robot family
FRAMES = {"talos": ("gripper_right_base_link", "gripper_left_base_link", "torso_2_link"),
          "g1": ("right_rubber_hand", "left_rubber_hand", "torso_link"),
          "sample_humanoid": ("rarm_effector_body", "larm_effector_body", "chest2_body")}
#: bent arms and knees per family, as in the shipped scenarios (joints a model lacks are skipped);
#: at its neutral pose the sample humanoid's chest orientation is singular (rank 2 of 3)
INITIAL = {"talos": {"arm_right_2_joint": -0.3, "arm_right_4_joint": -1.2, "arm_left_2_joint": 0.3,
                     "arm_left_4_joint": -1.2, "leg_left_4_joint": 0.3, "leg_right_4_joint": 0.3},
           "g1": {"left_elbow_joint": 0.8, "right_elbow_joint": 0.8, "left_knee_joint": 0.3, "right_knee_joint": 0.3},
           "sample_humanoid": {"rarm_elbow_joint": 0.5, "larm_elbow_joint": 0.5, "chest1_joint": 0.3,
                               "chest2_joint": 0.3, "rleg_elbow_joint": 0.3, "lleg_elbow_joint": 0.3}}
LOCKED = {"talos_no_legs": ("leg_",), "talos_arms_torso": ("leg_", "head_", "gripper_")}
#: where the extra arms of ``talos_extra_arms`` are mounted on torso_2_link [m]
EXTRA_ARMS = ((0.0, 0.3, 0.25), (0.0, -0.3, 0.25), (0.0, 0.45, 0.25), (0.0, -0.45, 0.25))


def robot_variant(name: str) -> tuple[Robot, str]:
    """The robot and its frame family: a built-in, Talos with the joints whose names start as in
    ``LOCKED``, or Talos with the extra arms of ``EXTRA_ARMS`` (``talos_extra_arms``)."""
    if name == "talos_extra_arms":
        return Robot(talos_with_extra_arms(), name), "talos"
    if name not in LOCKED:
        return Robot.load(name), name
    talos = Robot.load("talos").model
    lock = [talos.getJointId(j) for j in talos.names[2:] if j.startswith(LOCKED[name])]
    return Robot(pin.buildReducedModel(talos, lock, pin.neutral(talos)), name), "talos"


def talos_with_extra_arms() -> pin.Model:
    """Talos with a copy of its whole left arm (the URDF subtree below arm_left_1_joint: 7 joints, the
    gripper's and the fixed links, renamed ``extra<k>_...``) on torso_2_link at each ``EXTRA_ARMS``
    mount, parsed by pinocchio (which lumps the fixed links as for the original arm)."""
    import tempfile
    import xml.etree.ElementTree as ET

    from qpwbc.robot import BUILTIN_URDFS, example_robot_data_dir

    tree = ET.parse(example_robot_data_dir() / BUILTIN_URDFS["talos"])
    root = tree.getroot()
    # the subtree below arm_left_1_joint: its joints and the links they carry, whatever their names
    links = {link.get("name"): link for link in root.findall("link")}
    children = defaultdict(list)
    for joint in root.findall("joint"):
        children[joint.find("parent").get("link")].append(joint)
    arm, frontier, names = [], [j for j in root.findall("joint") if j.get("name") == "arm_left_1_joint"], set()
    while frontier:
        joint = frontier.pop()
        child = joint.find("child").get("link")
        arm += [joint, links[child]]
        names.add(child)
        frontier += children[child]
    for k, mount in enumerate(EXTRA_ARMS):
        for element in arm:
            clone = ET.fromstring(ET.tostring(element))
            clone.set("name", f"extra{k}_{clone.get('name')}")
            for end in clone.iter():
                if end.tag in ("parent", "child") and end.get("link") in names:
                    end.set("link", f"extra{k}_{end.get('link')}")
            if clone.tag == "joint" and clone.get("name") == f"extra{k}_arm_left_1_joint":
                clone.find("origin").set("xyz", " ".join(str(x) for x in mount))
            root.append(clone)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "talos_extra_arms.urdf"
        path.write_text(ET.tostring(root, encoding="unicode"))
        return Robot.load(str(path)).model


def initial_state(robot: Robot, family: str) -> tuple[np.ndarray, np.ndarray]:
    q = robot.neutral()
    for joint, value in INITIAL[family].items():
        if joint in robot.joint_names:
            q[robot.joint_q_index[robot.joint_index(joint)]] = value
    return q, np.zeros(robot.nv)


def levels(robot: Robot, family: str, q0: np.ndarray) -> list:
    """The benchmark's four levels, targets relative to the initial poses."""
    state = robot.state(q0, np.zeros(robot.nv))
    right, left, torso = (robot.frame_id(f) for f in FRAMES[family])
    pose = state.frame_placement(right)
    target = pin.SE3(pin.rpy.rpyToMatrix(np.array([0.0, 0.0, 0.3])) @ pose.rotation,
                     pose.translation + np.array([0.2, -0.05, 0.15]))
    return [FrameTask(FRAMES[family][0], target, kp=25.0, name="right_hand"),
            PositionTask(FRAMES[family][1], state.frame_placement(left).translation + 0.1, kp=25.0, name="left_hand"),
            OrientationTask(FRAMES[family][2], state.frame_placement(torso).rotation.copy(), kp=16.0, name="torso"),
            PostureTask(q0[[i for i in robot.joint_q_index]], kp=4.0)]


def measure(name: str, steps: int, progress: bool) -> list[dict]:
    """One row per number of levels: medians [us] of the QP cascade and the analytic controller."""
    robot, family = robot_variant(name)
    q0, v0 = initial_state(robot, family)
    tasks = levels(robot, family, q0)
    rows = []
    for count in range(1, len(tasks) + 1):
        scenario = Scenario(f"{name}, {count} levels", name, "", robot, Stack(tasks[:count]), [], q0, v0, dt=0.001,
                            duration=steps * 0.001, substeps=1)
        result = profile_scenario(scenario, ["hierarchical"], progress=progress)
        qp, analytic = result["controllers"]["qp/hierarchical"], result["controllers"]["analytic"]
        rows.append({"robot": name, "nv": robot.nv, "levels": count,
                     "qp_median_us": qp["total"]["median"], "analytic_median_us": analytic["total"]["median"],
                     "qp_levels_us": [qp[f"level[{k}]"]["median"] for k in range(count)],
                     "analytic_levels_us": [analytic[f"level[{k}]"]["median"] for k in range(count)]})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=300, help="closed-loop states per configuration (default 300)")
    p.add_argument("--robots", default="talos,talos_no_legs,talos_arms_torso,g1,sample_humanoid,talos_extra_arms")
    p.add_argument("--json", metavar="PATH", help="write the rows here")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    qpwbc.single_threaded_blas()
    rows = []
    for name in tqdm(args.robots.split(","), desc="robots", disable=args.no_progress, unit="robot"):
        rows += measure(name, args.steps, not args.no_progress)
    print(f"{'robot':<18}{'nv':>4}{'levels':>8}{'QP us':>9}{'analytic us':>13}   per level, QP / analytic [us]")
    for r in rows:
        per_level = "  ".join(f"{a:.0f}/{b:.0f}" for a, b in zip(r["qp_levels_us"], r["analytic_levels_us"]))
        print(f"{r['robot']:<18}{r['nv']:>4}{r['levels']:>8}{r['qp_median_us']:>9.0f}{r['analytic_median_us']:>13.0f}"
              f"   {per_level}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
