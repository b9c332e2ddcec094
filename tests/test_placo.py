"""Cross-check against PlaCo's DynamicsSolver where the solution is unique.

A single level of joint tasks on every actuated joint fixes ``qdd_r`` (and, with a zero base
wrench, ``qdd_b``), so every correct free-floating controller must return the same torques.
The desired accelerations are recomputed here from the PD law, independently of qpwbc, and
given to placo as hard joint-task accelerations. With no contact the joint torques do not
depend on gravity (the whole robot falls), so the base acceleration is checked too, against
``qdd_b = -A_bb^-1 (A_br qdd_r + h_b)`` from placo's own ``M`` and ``h``.

With one bilateral contact (placo's fixed or point contact, held by a hard task at zero frame
acceleration) the joint task still fixes ``qdd_r`` and the contact pins the base, so placo's
torques and contact wrench are unique: given qpwbc's ``qdd_r`` they must be qpwbc's.
"""
import numpy as np
import pinocchio as pin
import pytest

pytest.importorskip("placo")

import conftest  # noqa: E402
from qpwbc import (AnalyticController, Contact, JointTask, OrientationTask, PositionTask, PostureTask,  # noqa: E402
                   QPController, QpwbcError, Robot, Stack)
from qpwbc.peers import placo_contact_torques, placo_joint_torques, placo_robot  # noqa: E402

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


def held_state(robot, rng, frame: str, kind: str):
    """``conftest.random_state`` with ``v`` projected so that the contact frame does not move,
    ``v - pinv(J) J v`` (J: pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian, 6 or 3 rows)."""
    q, v = conftest.random_state(robot, rng)
    model, data = robot.model, robot.model.createData()
    J = pin.computeFrameJacobian(model, data, q, model.getFrameId(frame), pin.LOCAL_WORLD_ALIGNED)
    J = J[:6 if kind == "surface" else 3]
    v = v - np.linalg.pinv(J) @ (J @ v)
    assert np.abs(J @ v).max() < 1e-12
    return q, v


@pytest.mark.parametrize("kind", ["surface", "point"])
@pytest.mark.parametrize("controller", [QPController, AnalyticController])
def test_contact_torques_and_forces_match_placo(talos, controller, kind):
    """Ground truth: placo's DynamicsSolver with a bilateral contact at the same frame and qpwbc's
    ``qdd_r`` as a hard joint task. Its hard rows (joints, base wrench, contact) determine
    ``(qdd, tau, f)``, so its torques and contact wrench (converted to LOCAL_WORLD_ALIGNED at the
    frame origin) are qpwbc's; placo's torque regulariser must not move them (checked)."""
    robot, peer = talos
    right, frame, torso = conftest.FRAMES["talos"]
    rng = np.random.default_rng(23)
    worst_tau = worst_f = 0.0
    for _ in range(STATES):
        q, v = held_state(robot, rng, frame, kind)
        state = robot.state(q, v)
        chest = state.frame_pose(torso).rotation @ pin.exp3(rng.normal(scale=0.2, size=3))
        stack = Stack([[PositionTask.from_state(state, right, offset=rng.normal(scale=0.1, size=3), kp=30)],
                       [OrientationTask(torso, chest, kp=20)], [PostureTask(conftest.random_posture(robot, rng), kp=5)]])
        cmd = controller(robot, stack, contacts=[Contact(frame, kind)]).solve(state)

        tau, forces = placo_contact_torques(peer, q, v, cmd.qdd[6:], frame, kind)
        assert forces.shape == cmd.forces.shape
        d_tau, d_f = np.abs(cmd.tau - tau).max(), np.abs(cmd.forces - forces).max()
        worst_tau, worst_f = max(worst_tau, d_tau / np.abs(tau).max()), max(worst_f, d_f / np.abs(forces).max())
        assert d_tau <= RTOL * np.abs(tau).max(), f"max |dtau| = {d_tau:.3e}, max |tau| = {np.abs(tau).max():.3e}"
        assert d_f <= RTOL * np.abs(forces).max(), f"max |df| = {d_f:.3e}, max |f| = {np.abs(forces).max():.3e}"
        # unique: a 1000 times heavier torque cost gives the same answer
        tau_heavy, forces_heavy = placo_contact_torques(peer, q, v, cmd.qdd[6:], frame, kind, torque_cost=1.0)
        assert np.abs(tau_heavy - tau).max() <= 1e-9 * np.abs(tau).max()
        assert np.abs(forces_heavy - forces).max() <= 1e-9 * np.abs(forces).max()
    print(f"{controller.__name__} {kind} gravity={robot.gravity}: worst relative |dtau| = {worst_tau:.2e}, "
          f"|df| = {worst_f:.2e}")


def test_contact_peer_refuses_unknown_kind(talos):
    robot, peer = talos
    with pytest.raises(QpwbcError, match="kind: expected one of"):
        placo_contact_torques(peer, robot.neutral(), np.zeros(robot.nv), np.zeros(robot.n), "gripper_left_base_link",
                              "line")


def test_placo_stack_refuses_what_its_contacts_cannot_mirror():
    """placo's planar contact centres its rectangle on the frame and has no yaw bound: both are located errors."""
    from qpwbc import Contact, Contacts, PostureTask, Robot, Stack
    from qpwbc.peers import placo_stack

    robot = Robot.load("talos", gravity=True)
    stack = Stack([[PostureTask(robot.safe_neutral()[7:])]])
    for contact, message in ((Contact("left_sole_link", unilateral=True, cop=(-0.05, 0.1, -0.05, 0.05)), "centres"),
                             (Contact("left_sole_link", unilateral=True, yaw=0.05), "yaw")):
        with pytest.raises(QpwbcError, match=f"contacts.left_sole_link.*{message}"):
            placo_stack(robot, stack, contacts=Contacts(robot, [contact]))
