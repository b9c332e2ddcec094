"""Analytic nested null-space controller vs QP cascade (docs/theory.md sections 3-4).

The two controllers are two formulas for the same torques: with the inertia-weighted final
level and no active inequality they must agree, also when a lower task conflicts with a higher
one. Where a test needs a ground truth beyond that, it is computed from pinocchio directly (ABA
for the accelerations a torque produces, frame Jacobians and classical accelerations for the
task rows) on a fresh ``Data``.

Measured agreement ``|tau_qp - tau_analytic| / |tau_analytic|``, worst over 120 random states
per robot and per stack (a), (b), (c) below, with ``TorqueLimits(scale=1e3)`` and
``always_qp=True``:

    solver      talos      sample_humanoid
    proxsuite   3e-10      2e-9
    daqp        7e-8       4e-9
    osqp        8e-4       7e-5

(the default least-squares path, no QP call: 2e-12 or better; the "euclidean" regulariser on a
single hand task: at least 0.29 away).

OSQP (ADMM) stops when its residuals fall below 1e-9 (``eps_abs = eps_rel``), but the posture
level's Hessian ``C^T C`` (``C = J* A*^-1`` restricted to the remaining freedom) has a condition
number around 1e7 on Talos, so a 1e-9 stationarity residual still allows a torque error of
order 1e-9 x 1e7; measured up to 8e-4 (median 3e-6). Hence ``OSQP_TOL = 2e-3`` below, ``1e-6``
for the other backends.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings, strategies as st

from conftest import FRAMES, ROBOT_NAMES, position_rows, random_posture, random_state
from qpwbc import (AnalyticController, FrameTask, PositionTask, PostureTask, QPController, Stack,
                   TorqueLimits)


SEEDS = st.integers(min_value=0, max_value=2**32 - 1)
PROPERTY = settings(max_examples=10, deadline=None)
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
TOL = 1e-6
OSQP_TOL = 2e-3
BACKEND_TOL = {"proxsuite": TOL, "daqp": TOL, "osqp": OSQP_TOL}
KP_HAND, KP_POSTURE = 30.0, 5.0


def rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


def placement(robot, q, frame: str) -> pin.SE3:
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId(frame)].copy()


def make_stack(kind: str, robot, q, rng) -> Stack:
    """(a) right-hand pose + left-hand position + posture; (b) the same left-hand frame pulled to
    two targets at levels 0 and 1, then posture; (c) a right-hand position relative to the torso,
    then posture; (one) a single right-hand pose task (freedom remains below it)."""
    right, left, torso = FRAMES[robot.name]
    p_r, p_l = placement(robot, q, right), placement(robot, q, left)
    pose = pin.SE3(pin.exp3(0.3 * rng.normal(size=3)) @ p_r.rotation, p_r.translation + 0.1 * rng.normal(size=3))
    posture = PostureTask(random_posture(robot, rng), kp=KP_POSTURE)
    if kind == "a":
        return Stack([FrameTask(right, pose, kp=KP_HAND),
                      PositionTask(left, p_l.translation + 0.1 * rng.normal(size=3), kp=KP_HAND), posture])
    if kind == "b":
        return Stack([PositionTask(left, p_l.translation + [0.1, 0.0, 0.0], kp=KP_HAND, name="high"),
                      PositionTask(left, p_l.translation + [0.0, 0.1, 0.05], kp=KP_HAND, name="low"), posture])
    if kind == "c":
        relative = placement(robot, q, torso).actInv(p_r).translation
        return Stack([PositionTask(right, relative + 0.1 * rng.normal(size=3), kp=KP_HAND, reference=torso), posture])
    if kind == "one":
        return Stack([FrameTask(right, pose, kp=KP_HAND)])
    raise ValueError(kind)


def aba_qdd(robot, q, v, tau) -> np.ndarray:
    """Accelerations the joint torques produce, from pinocchio's ABA (base unactuated)."""
    model = robot.model
    return pin.aba(model, model.createData(), q, v, np.concatenate([np.zeros(6), tau]))


# --- default controllers: least squares, no QP call ----------------------------------------------

@pytest.mark.parametrize("kind", ["a", "b", "c"])
@pytest.mark.parametrize("name", ROBOT_NAMES)
@PROPERTY
@given(seed=SEEDS)
def test_analytic_and_qp_agree(robots, name, kind, seed):
    robot = robots[name]
    rng = np.random.default_rng(seed)
    q, v = random_state(robot, rng)
    stack = make_stack(kind, robot, q, rng)
    state = robot.state(q, v)
    tau_a = AnalyticController(robot, stack).solve(state).tau
    tau_q = QPController(robot, stack).solve(state).tau
    assert np.all(np.isfinite(tau_a)) and np.linalg.norm(tau_a) > 0
    assert rel(tau_q, tau_a) < TOL


@pytest.mark.parametrize("name", ROBOT_NAMES)
@pytest.mark.parametrize("seed", range(4))
def test_conflicting_levels(robots, name, seed):
    """Level 1 asks the level-0 frame for another acceleration: it gets none of its own.

    Ground truth from pinocchio: the achieved hand acceleration ``J qdd + Jdot v`` with ``qdd``
    from ABA equals level 0's PD law exactly, so level 1's residual is the distance between the
    two desired accelerations.
    """
    robot = robots[name]
    rng = np.random.default_rng(seed)
    q, v = random_state(robot, rng)
    stack = make_stack("b", robot, q, rng)
    high, low = stack.levels[0].tasks[0], stack.levels[1].tasks[0]
    state = robot.state(q, v)
    J, drift, p, xd = position_rows(robot, q, v, high.frame)
    kd = 2.0 * np.sqrt(KP_HAND)
    acc_high = KP_HAND * (high.target - p) - kd * xd
    acc_low = KP_HAND * (low.target - p) - kd * xd
    commands = {"analytic": AnalyticController(robot, stack).solve(state),
                "qp": QPController(robot, stack).solve(state)}
    for label, cmd in commands.items():
        qdd = aba_qdd(robot, q, v, cmd.tau)
        achieved = J @ qdd + drift
        assert rel(achieved, acc_high) < 1e-8, label
        top, second, posture = cmd.levels
        assert top.feasible and top.rank == top.rows == 3, label
        assert not second.feasible and second.rank < second.rows, label
        assert second.rank == 0, label
        assert second.residual == pytest.approx(np.linalg.norm(acc_low - acc_high), rel=1e-6), label
        assert not posture.feasible and posture.rank == robot.n - 3, label
    assert rel(commands["qp"].tau, commands["analytic"].tau) < TOL


# --- every backend through the QP path ----------------------------------------------------------

@pytest.mark.parametrize("solver", ["proxsuite", "osqp", "daqp"])
@pytest.mark.parametrize("kind", ["a", "b", "c"])
@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_backends_agree_with_analytic(robots, name, kind, solver):
    """``always_qp=True`` with torque limits far away: each level goes through the backend and the
    torques still equal the analytic ones (to the backend's accuracy, see the module docstring)."""
    robot = robots[name]
    limits = TorqueLimits(robot, scale=1e3)
    worst = 0.0
    for seed in range(3):
        rng = np.random.default_rng(100 + seed)
        q, v = random_state(robot, rng)
        stack = make_stack(kind, robot, q, rng)
        state = robot.state(q, v)
        tau_a = AnalyticController(robot, stack).solve(state).tau
        cmd = QPController(robot, stack, constraints=[limits], solver=solver, always_qp=True).solve(state)
        assert all(level.qp for level in cmd.levels if level.rank > 0)
        assert np.all(np.abs(cmd.tau) <= 1e3 * robot.tau_max)  # far inside the bounds: inactive
        worst = max(worst, rel(cmd.tau, tau_a))
    assert worst < BACKEND_TOL[solver]


# --- the metric of the final level --------------------------------------------------------------

@pytest.mark.parametrize("name", ROBOT_NAMES)
@pytest.mark.parametrize("seed", range(3))
def test_final_level_metric(robots, name, seed):
    """One hand task leaves n - 6 torque directions free. Gauss's principle (``min Gamma^T A*^-1
    Gamma``, the "inertia" regulariser) reproduces the analytic torques; ``||Gamma||^2`` does not.

    Both are checked against closed forms built from pinocchio alone:
    ``C = J A^-1 S^T`` (task acceleration per unit torque), ``r = a - (J aba(q, v, 0) + Jdot v)``,
    ``Gamma_euclid = C^+ r`` and ``Gamma_inertia = W C^T (C W C^T)^-1 r`` with ``W^-1 = S A^-1 S^T``.
    """
    robot = robots[name]
    rng = np.random.default_rng(seed)
    q, v = random_state(robot, rng)
    stack = make_stack("one", robot, q, rng)
    task = stack.levels[0].tasks[0]
    state = robot.state(q, v)
    tau_a = AnalyticController(robot, stack).solve(state).tau
    tau_inertia = QPController(robot, stack).solve(state).tau
    tau_euclid = QPController(robot, stack, regulariser="euclidean").solve(state).tau

    # independent ground truth
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId(task.frame)
    pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
    pin.updateFramePlacements(model, data)
    J = pin.computeFrameJacobian(model, data, q, fid, LWA)
    drift = pin.getFrameClassicalAcceleration(model, data, fid, LWA).vector
    pose = data.oMf[fid]
    error = np.concatenate([task.target.translation - pose.translation,
                            pin.log3(task.target.rotation @ pose.rotation.T)])
    acc = KP_HAND * error - 2.0 * np.sqrt(KP_HAND) * (J @ v)
    M = pin.crba(model, model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    Minv_ST = np.linalg.solve(M, np.vstack([np.zeros((6, robot.n)), np.eye(robot.n)]))
    C = J @ Minv_ST
    r = acc - (J @ aba_qdd(robot, q, v, np.zeros(robot.n)) + drift)
    W = np.linalg.inv(Minv_ST[6:])               # A* = (S A^-1 S^T)^-1
    expected_inertia = W @ C.T @ np.linalg.solve(C @ W @ C.T, r)
    expected_euclid = np.linalg.pinv(C) @ r

    assert rel(tau_a, expected_inertia) < 1e-7
    assert rel(tau_inertia, expected_inertia) < 1e-7
    assert rel(tau_inertia, tau_a) < TOL
    assert rel(tau_euclid, expected_euclid) < 1e-7
    assert rel(tau_euclid, tau_a) > 1e-3
    # both meet the task exactly; each is the smaller one in its own metric
    for tau in (tau_a, tau_euclid):
        assert rel(J @ aba_qdd(robot, q, v, tau) + drift, acc) < 1e-8
    A_star_inv = Minv_ST[6:]
    assert np.linalg.norm(tau_euclid) < np.linalg.norm(tau_a)
    assert tau_a @ A_star_inv @ tau_a < tau_euclid @ A_star_inv @ tau_euclid


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_euclidean_agrees_when_no_freedom_remains(robots, name):
    """With a full posture at the bottom no freedom is left for the regulariser: the metric is moot."""
    robot = robots[name]
    rng = np.random.default_rng(7)
    q, v = random_state(robot, rng)
    stack = make_stack("a", robot, q, rng)
    state = robot.state(q, v)
    tau_a = AnalyticController(robot, stack).solve(state).tau
    tau_e = QPController(robot, stack, regulariser="euclidean").solve(state).tau
    assert rel(tau_e, tau_a) < TOL
