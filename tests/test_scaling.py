"""examples/scaling.py runs and writes its rows (a smoke test: no timing assertion), on models it
reduces correctly: locking Talos's 12 leg joints leaves nv 26, also locking the head (2) and the
grippers (2) leaves nv 22, and the reduced models keep the free flyer and the benchmark's frames.
"""
import json
import math
import pytest

from conftest import load_example

@pytest.fixture(scope="module")
def scaling():
    return load_example("scaling")


@pytest.mark.parametrize("name, nv", [("talos_no_legs", 38 - 12), ("talos_arms_torso", 38 - 12 - 2 - 2)])
def test_locked_talos_variants(scaling, talos, name, nv):
    robot, family = scaling.robot_variant(name)
    assert family == "talos" and robot.nv == nv
    assert not any(j.startswith(scaling.LOCKED[name]) for j in robot.joint_names)
    assert set(robot.joint_names) < set(talos.joint_names)
    for frame in scaling.FRAMES["talos"]:
        robot.frame_id(frame)


def test_rows(scaling, tmp_path):
    path = tmp_path / "scaling.json"
    assert scaling.main(["--steps", "3", "--robots", "sample_humanoid", "--no-progress", "--json", str(path)]) == 0
    rows = json.loads(path.read_text())
    assert [r["levels"] for r in rows] == [1, 2, 3, 4]
    for r in rows:
        assert r["robot"] == "sample_humanoid" and r["nv"] == 34
        assert len(r["qp_levels_us"]) == len(r["analytic_levels_us"]) == r["levels"]
        values = [r["qp_median_us"], r["analytic_median_us"], *r["qp_levels_us"], *r["analytic_levels_us"]]
        assert all(math.isfinite(x) and x > 0 for x in values)


def test_talos_with_extra_arms(scaling, talos):
    """Four copies of Talos's left arm and gripper (8 joints each) on its torso: nv 38 + 32 = 70, the
    added mass four times the arm's own (the bodies of the original's arm joints), a positive definite
    mass matrix, and the benchmark's frames kept."""
    import numpy as np
    import pinocchio as pin

    robot, family = scaling.robot_variant("talos_extra_arms")
    model = talos.model
    arm = list(model.subtrees[model.getJointId("arm_left_1_joint")])
    assert family == "talos" and robot.nv == talos.nv + 4 * len(arm) == 70
    arm_mass = sum(talos.model.inertias[j].mass for j in arm)
    assert pin.computeTotalMass(robot.model) == pytest.approx(pin.computeTotalMass(talos.model) + 4 * arm_mass,
                                                             rel=1e-12)
    state = robot.state(robot.neutral(), np.zeros(robot.nv))
    assert np.linalg.eigvalsh(state.A_star).min() > 0
    for frame in scaling.FRAMES["talos"]:
        robot.frame_id(frame)
