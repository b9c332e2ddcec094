"""examples/benchmark.py runs and writes every field (a smoke test: no timing assertion).

Torque agreement with PlaCo where the solution is unique is in tests/test_placo.py; here the
benchmark's own sanity numbers are checked against what holds by construction: the right hand
is a hard task in PlaCo (residual ~0), PlaCo's base wrench is zero, and the QP and analytic
controllers agree when no limit is active.
"""
import json
import math
from collections import Counter
from statistics import median
from pathlib import Path

import pytest

from conftest import load_example

pytest.importorskip("placo")

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def benchmark():
    return load_example("benchmark")


@pytest.fixture(scope="module")
def result(benchmark, tmp_path_factory):
    path = tmp_path_factory.mktemp("bench") / "bench.json"
    assert benchmark.main(["--steps", "5", "--repeats", "1", "--warmup", "1", "--no-progress",
                           "--json", str(path)]) == 0
    return json.loads(path.read_text())


def positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_fields(result):
    assert result["steps"] == 5 and result["repeats"] == 1
    assert result["nv"] == 38 and len(result["levels"]) == 4
    assert set(result["constraints"]) == {"torque_limits", "joint_velocity_limits", "joint_position_limits"}
    assert set(result["placo"]["limits"]) == set(result["constraints"])
    assert result["placo"]["priorities"]["right_hand"][0] == "hard"
    assert all(p[0] == "soft" for name, p in result["placo"]["priorities"].items() if name != "right_hand")


def test_timings_finite_and_positive(result):
    for name in ("qp", "analytic", "placo"):
        c = result["controllers"][name]
        assert all(positive(c[key]) for key in ("median", "p95", "max", "mean"))
        assert len(c["per_repeat"]) == 1 and all(positive(v) for v in c["per_repeat"][0].values())
        assert len(result["times_us"][name]) == 1 and len(result["times_us"][name][0]) == 5
        assert all(positive(t) for t in result["times_us"][name][0])
    for key in ("qp/placo", "analytic/placo"):
        r = result["ratios"][key]
        numbers = [r["ratio_of_medians"], *r["ci95"], *r["per_step"].values(),
                   r["across_repeats"]["min"], r["across_repeats"]["max"]]
        assert all(positive(x) for x in numbers)
        assert r["ci95"][0] <= r["ratio_of_medians"] <= r["ci95"][1]


def test_sanity(result):
    z = result["sanity"]
    assert z["steps"] == 5 and z["all_torques_finite"]
    assert z["placo_success_steps"] == 5
    assert z["placo_hard_residual_max"] < 1e-8
    assert z["placo_base_torque_max"] < 1e-8
    assert 0 <= z["qp_solve_steps"] <= 5
    assert set(z["constraint_active_steps"]) == set(result["constraints"])
    if z["any_constraint_active_steps"] == 0:  # no limit active: both qpwbc controllers give the same torques
        assert z["tau_qp_vs_analytic_max_rel"] < 1e-6
    assert all(math.isfinite(v) for v in z["final_task_errors"].values())


def test_each_controller_is_timed_right_after_each_other_equally_often(benchmark):
    follows = Counter((order[i - 1], order[i]) for order in benchmark.ORDERS for i in (1, 2))
    assert len(benchmark.ORDERS) == 6 and len(follows) == 6 and set(follows.values()) == {2}


def test_median_after_splits_the_steps_by_what_ran_just_before(result):
    # the five steps run (qp, analytic, placo), (qp, placo, analytic), (analytic, qp, placo),
    # (analytic, placo, qp), (placo, qp, analytic)
    qp, placo = result["times_us"]["qp"][0], result["times_us"]["placo"][0]
    assert result["median_after"]["qp"] == {"first": median(qp[0:2]), "analytic": qp[2], "placo": median(qp[3:5])}
    assert result["median_after"]["placo"] == {"first": placo[4], "qp": median(placo[1:3]), "analytic": median([placo[0], placo[3]])}


def test_step_limit_stops_a_repeat(benchmark, tmp_path):
    path = tmp_path / "stopped.json"
    benchmark.main(["--steps", "5", "--repeats", "2", "--warmup", "0", "--no-progress", "--step-limit", "1e-9",
                    "--json", str(path)])
    result = json.loads(path.read_text())
    assert result["steps_requested"] == 5 and result["steps_per_repeat"] == [1, 1]
    assert all(stop is not None and stop["step"] == 0 and positive(stop["time_us"]) for stop in result["stopped"])


def test_placo_stack_matches_qp_when_the_problems_coincide():
    """One hard level and one soft level, no limits: placo's weighted problem is qpwbc's cascade.

    With the right hand hard and the posture (``J* = I``) the only soft task, both minimise
    ``|qdd_r - a_posture|`` subject to the hand rows (placo's torque cost is made negligible),
    so the torques agree; this checks the task mapping (frames, targets, gains) of ``placo_stack``.
    """
    import numpy as np
    import pinocchio as pin

    from qpwbc import QPController, Stack
    from qpwbc.peers import placo_stack
    from qpwbc.spec import load_scenario

    scn = load_scenario(ROOT / "tasks" / "bench_talos.yaml")
    robot = scn.robot
    hand, left, torso, posture = scn.stack.tasks
    rng = np.random.default_rng(3)
    for stack in (Stack([hand, posture]), Stack([[hand, left, torso], posture])):
        peer, qp = placo_stack(robot, stack, dt=scn.dt, torque_cost=1e-12), QPController(robot, stack)
        for _ in range(3):
            q = scn.q0.copy()
            q[7:] = np.clip(q[7:] + rng.uniform(-0.2, 0.2, robot.n), robot.q_min, robot.q_max)
            q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rng.uniform(-1, 1, 3))).coeffs()
            v = 0.5 * rng.normal(size=robot.nv)
            tau = qp.solve(robot.state(q, v)).tau
            peer.set_state(q, v)
            result = peer.solve()
            assert result.success
            assert np.abs(tau - np.asarray(result.tau)[6:]).max() <= 1e-6 * np.abs(tau).max()


@pytest.mark.parametrize("scenario, feet", [("one_foot_reach", {"left_foot"}), ("stand_reach", {"left_foot", "right_foot"})])
def test_the_contact_rows_run_on_one_foot_and_on_two(benchmark, tmp_path, scenario, feet):
    """``--scenario tasks/one_foot_reach.yaml`` and ``stand_reach``: PlaCo holds the feet with its planar
    contacts (its hard rows met, its base wrench zero), and with no contact row active the two qpwbc
    controllers agree."""
    path = tmp_path / f"{scenario}.json"
    assert benchmark.main(["--scenario", str(ROOT / "tasks" / f"{scenario}.yaml"), "--steps", "5", "--repeats", "1",
                           "--warmup", "1", "--no-progress", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    z = result["sanity"]
    assert z["placo_success_steps"] == 5 and z["all_torques_finite"]
    assert z["placo_hard_residual_max"] < 1e-8 and z["placo_base_torque_max"] < 1e-8
    assert set(z["constraint_active_steps"]) == {f"contact {foot}" for foot in feet}
    assert z["any_constraint_active_steps"] == 0 and z["tau_qp_vs_analytic_max_rel"] < 1e-6
    assert result["placo"]["priorities"]["com"][0] == "hard"
