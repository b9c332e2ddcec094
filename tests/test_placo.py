"""Cross-check against PlaCo's DynamicsSolver where the solution is unique.

A single level of joint tasks on every actuated joint fixes ``qdd_r`` (and, with a zero base
wrench, ``qdd_b``), so every correct free-floating controller must return the same torques.
The desired accelerations are recomputed here from the PD law, independently of qpwbc, and
given to placo as hard joint-task accelerations. With no contact the joint torques do not
depend on gravity (the whole robot falls), so the base acceleration is checked too, against
``qdd_b = -A_bb^-1 (A_br qdd_r + h_b)`` from placo's own ``M`` and ``h``.
"""
import numpy as np
import pytest

pytest.importorskip("placo")

from qpwbc import AnalyticController, JointTask, PostureTask, QPController, QpwbcError, Robot, Stack  # noqa: E402
from qpwbc.peers import placo_joint_torques, placo_robot  # noqa: E402

STATES = 5
RTOL = 1e-6


@pytest.fixture(scope="module", params=[False, True], ids=["no_gravity", "gravity"])
def talos(request):
    robot = Robot.load("talos", gravity=request.param)
    return robot, placo_robot(robot)


def random_state(robot, rng):
    """Joints inside their limits, any base pose, non-zero base and joint velocities."""
    lo, hi = robot.q_min, robot.q_max
    q = robot.neutral()
    q[robot.joint_q_index] = lo + (hi - lo) * rng.uniform(0.05, 0.95, robot.n)
    quat = rng.normal(size=4)
    q[:3], q[3:7] = rng.uniform(-1, 1, 3), quat / np.linalg.norm(quat)
    return q, rng.uniform(-1.5, 1.5, robot.nv)


def make_task(kind, robot, target, kp, kd, rng):
    """All actuated joints; the joint task lists them in a shuffled order (rows permuted)."""
    if kind == "joint":
        order = rng.permutation(robot.n)
        return JointTask([robot.joint_names[i] for i in order], target[order], kp[order], kd[order])
    return PostureTask(target, kp, kd)


def test_peer_robot_matches_model(talos):
    robot, peer = talos
    assert list(peer.joint_names()) == robot.joint_names
    assert np.array_equal(peer.model.gravity.linear, robot.model.gravity.linear)


def test_peer_needs_urdf_robot():
    with pytest.raises(QpwbcError, match="placo needs a URDF robot"):
        placo_robot(Robot.load("sample_humanoid"))


@pytest.mark.parametrize("kind", ["joint", "posture"])
@pytest.mark.parametrize("controller", [QPController, AnalyticController])
def test_joint_level_torques_match_placo(talos, controller, kind):
    robot, peer = talos
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(STATES):
        q, v = random_state(robot, rng)
        q_r, qd_r = q[robot.joint_q_index], v[6:]
        target = robot.q_min + (robot.q_max - robot.q_min) * rng.uniform(0, 1, robot.n)
        kp, kd = rng.uniform(5, 100, robot.n), rng.uniform(1, 20, robot.n)
        cmd = controller(robot, Stack([make_task(kind, robot, target, kp, kd, rng)])).solve(robot.state(q, v))

        qdd_r = kp * (target - q_r) - kd * qd_r
        tau = placo_joint_torques(peer, q, v, qdd_r)
        diff = np.abs(cmd.tau - tau).max()
        worst = max(worst, diff / np.abs(tau).max())
        assert diff <= RTOL * np.abs(tau).max(), f"max |dtau| = {diff:.3e}, max |tau| = {np.abs(tau).max():.3e}"
        # Free fall: joint torques do not depend on a uniform gravity field, the base acceleration does.
        M, h = peer.mass_matrix(), peer.non_linear_effects()
        qdd = np.concatenate([-np.linalg.solve(M[:6, :6], M[:6, 6:] @ qdd_r + h[:6]), qdd_r])
        assert np.abs(cmd.qdd - qdd).max() <= RTOL * np.abs(qdd).max()
    print(f"{controller.__name__} {kind} gravity={robot.gravity}: worst relative |dtau| = {worst:.2e}")
