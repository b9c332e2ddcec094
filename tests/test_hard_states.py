"""The worst case: states with joints past a limit and moving out (``qpwbc profile --hard``).

The cascade's command must stay finite and inside the model's torque box, checked against the
URDF effort limits and against pinocchio's RNEA (the base wrench stays zero), whatever the
solver did (a point that broke a torque row is replaced: see ``CascadeController``).
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from qpwbc import QPController
from qpwbc.hard_states import LIMITED_JOINTS, PAST, hard_states, step_stats
from qpwbc.spec import load_constraints, load_scenario


@pytest.mark.parametrize("name", ["sample_humanoid_reach", "bench_talos", "g1_reach"])
def test_hard_states_keep_the_torque_box(name):
    scenario = load_scenario(name)
    robot = scenario.robot
    limits = load_constraints("model_limits", robot, scenario.dt)
    controller = QPController(robot, scenario.stack, limits)
    bounded = np.isfinite(robot.tau_max)
    on_bound = 0
    for q, v in hard_states(scenario, 8, seed=3):
        joints = q[np.array(robot.joint_q_index)]
        past = np.maximum(robot.q_min - joints, joints - robot.q_max)
        assert np.sum(past > PAST - 1e-9) == LIMITED_JOINTS            # the state is as advertised
        cmd = controller.solve(robot.state(q, v))
        assert np.isfinite(cmd.tau).all() and np.isfinite(cmd.qdd).all()
        assert np.all(np.abs(cmd.tau[bounded]) <= robot.tau_max[bounded] * (1 + 1e-12))
        on_bound += int(np.sum(np.abs(cmd.tau[bounded]) == robot.tau_max[bounded]))
        # qdd is what the torques sent produce (recomputed after a torque went onto its bound): a
        # torque moved by its rounding (1e-10 relative) without it would show here
        wrench = pin.rnea(robot.model, robot.model.createData(), q, v, cmd.qdd)
        np.testing.assert_allclose(wrench[6:], cmd.tau, rtol=0, atol=1e-11 * (1 + np.abs(cmd.tau).max()))
        assert np.abs(wrench[:6]).max() <= 1e-11 * (1 + np.abs(cmd.tau).max())
    assert on_bound > 0   # saturated states: torques sit exactly on their bounds


@pytest.mark.parametrize("name", ["handrail_reach", "stand_reach"])
def test_hard_states_with_contacts_keep_the_torque_box(name):
    """With contacts too: the torque box to 1e-12, and the command is still the contact dynamics
    (rnea(q, v, qdd) = S^T tau + J_c^T f, J_c qdd + Jdot_c v = 0), with the torques moved onto their
    bounds where rounding had left them outside."""
    scenario = load_scenario(name)
    robot = scenario.robot
    limits = load_constraints("model_limits", robot, scenario.dt)
    controller = scenario.controller("qp", "hierarchical", limits)
    bounded = np.isfinite(robot.tau_max)
    on_bound = 0
    for q, v in hard_states(scenario, 8, seed=5):
        state = robot.state(q, v)
        cmd = controller.solve(state)
        assert np.isfinite(cmd.tau).all() and np.isfinite(cmd.qdd).all()
        assert np.all(np.abs(cmd.tau[bounded]) <= robot.tau_max[bounded] * (1 + 1e-12))
        on_bound += int(np.sum(np.abs(cmd.tau[bounded]) == robot.tau_max[bounded]))
        J, drift = scenario.contacts.jacobian(state), scenario.contacts.drift(state)
        generalized = pin.rnea(robot.model, robot.model.createData(), q, v, cmd.qdd)
        expected = np.concatenate([np.zeros(6), cmd.tau]) + J.T @ cmd.forces
        assert np.abs(generalized - expected).max() <= 1e-11 * (1 + np.abs(expected).max())
        assert np.abs(J @ cmd.qdd + drift).max() <= 1e-9
        # qdd is the contact dynamics of the torques sent, solved here in KKT form (A qdd - J^T f =
        # S^T tau - h, J qdd = -drift): 1e-13 relative measured, 1e-12 and more had qdd not followed
        # a torque put onto its bound
        kkt = np.block([[state.A, -J.T], [J, np.zeros((J.shape[0], J.shape[0]))]])
        rhs = np.concatenate([np.concatenate([np.zeros(6), cmd.tau]) - state.h, -drift])
        qdd = np.linalg.solve(kkt, rhs)[:robot.nv]
        assert np.abs(qdd - cmd.qdd).max() <= 5e-13 * (1 + np.abs(cmd.qdd).max())
    assert on_bound > 0


def test_profile_hard_reports_both_controllers(tmp_path):
    out = tmp_path / "hard.json"
    run = subprocess.run([sys.executable, "-m", "qpwbc.cli", "profile", "joint_limit_reach", "--hard", "3",
                          "--json", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    entry = json.loads(out.read_text())["scenarios"]["joint_limit_reach"]
    for label in ("qp", "analytic"):
        assert entry[label]["finite"] and entry[label]["max_us"] >= entry[label]["median_us"] > 0
    assert entry["qp"]["torque_excess"] <= 1e-12


def test_the_cold_step_stays_out_of_the_later_steps_statistics():
    """``profile --hard``'s columns: the cold step apart, the median, p99 and max of the same later
    steps (a p99 that took the cold step in read above their max)."""
    times = [900.0, *np.linspace(100.0, 300.0, 50)]
    stats = step_stats(times)
    assert stats["cold_us"] == 900.0
    assert stats["max_us"] == 300.0
    assert stats["median_us"] == pytest.approx(200.0, rel=1e-15)
    assert stats["p99_us"] == pytest.approx(np.percentile(np.linspace(100.0, 300.0, 50), 99), rel=1e-15)
    assert stats["p99_us"] <= stats["max_us"]
    assert step_stats([5.0]) == {"cold_us": 5.0, "median_us": 5.0, "p95_us": 5.0, "max_us": 5.0, "p99_us": 5.0}
