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
