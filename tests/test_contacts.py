"""Rigid contacts (qpwbc.contacts, docs/theory.md section 11): the contact-consistent controllers.

Ground truths, none from the code under test: pinocchio's constrained dynamics
(``constraintDynamics``: the KKT solution of the dynamics with the contact held, its accelerations
and contact forces under the commanded torques), pinocchio's RNEA, frame Jacobians and drifts
from pinocchio's own kinematics, and the momentum theorem (the rate of the total momentum is the
contact wrench) along a closed loop of pinocchio's constrained plant.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import FRAMES, random_posture, random_state
from qpwbc import (AnalyticController, Contact, Contacts, OrientationTask, PositionTask, PostureTask, QPController,
                   QpwbcError, Stack, TorqueLimits, WrenchBox, load_scenario)
from qpwbc.sim import PinocchioPlant, simulate

KINDS = ("surface", "point")


def rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-300))


def contact_rows(robot, q, v, frame: str, kind: str):
    """``(J_c, Jdot_c v)`` of a contact from pinocchio: the LOCAL_WORLD_ALIGNED frame Jacobian and classical drift."""
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId(frame)
    pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
    pin.updateFramePlacements(model, data)
    J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
    drift = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED).vector
    rows = 6 if kind == "surface" else 3
    return J[:rows], drift[:rows]


def constrained(robot, q, v, tau, frame: str, kind: str):
    """pinocchio's ``(qdd, f)`` under ``tau`` with ``frame`` held where it is at ``q`` (LOCAL_WORLD_ALIGNED forces)."""
    model = robot.model
    fid = model.getFrameId(frame)
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    contact = pin.RigidConstraintModel(pin.ContactType.CONTACT_6D if kind == "surface" else pin.ContactType.CONTACT_3D,
                                       model, model.frames[fid].parentJoint, model.frames[fid].placement, 0,
                                       data.oMf[fid], pin.LOCAL_WORLD_ALIGNED)
    data = model.createData()
    pin.initConstraintDynamics(model, data, [contact])
    qdd = pin.constraintDynamics(model, data, q, v, np.concatenate([np.zeros(6), tau]), [contact],
                                 [contact.createData()], pin.ProximalSettings())
    return qdd, np.array(data.lambda_c)


def held_velocity(J, v):
    """``v`` less its component that moves the contact: ``J v = 0``."""
    return v - np.linalg.pinv(J) @ (J @ v)


def reach_stack(robot, state, rng) -> Stack:
    right, _, torso = FRAMES[robot.name]
    hand = PositionTask.from_state(state, right, offset=rng.normal(scale=0.1, size=3), kp=30)
    chest = OrientationTask(torso, state.frame_pose(torso).rotation @ pin.exp3(rng.normal(scale=0.2, size=3)), kp=20)
    return Stack([[hand], [chest], [PostureTask(random_posture(robot, rng), kp=5)]])


def commands(robot, frame: str, kind: str, seed: int, held: bool, count: int = 4):
    """``(q, v, J_c, Jdot_c v, qp command, analytic command)`` on ``count`` random states with a contact
    at ``frame`` (``held``: ``v`` projected so that the contact frame does not move)."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q, v = random_state(robot, rng)
        if held:
            v = held_velocity(contact_rows(robot, q, v, frame, kind)[0], v)
        J, drift = contact_rows(robot, q, v, frame, kind)
        state = robot.state(q, v)
        stack = reach_stack(robot, state, rng)
        qp = QPController(robot, stack, contacts=[Contact(frame, kind)]).solve(state)
        analytic = AnalyticController(robot, stack, contacts=[Contact(frame, kind)]).solve(state)
        yield q, v, J, drift, qp, analytic


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ("talos", "sample_humanoid"))
def test_commands_are_what_pinocchio_constrained_dynamics_produces(robots, name, kind):
    """Under the commanded torques, pinocchio's constrained dynamics give the command's qdd and contact forces."""
    robot, frame = robots[name], FRAMES[name][1]
    for q, v, _, _, *both in commands(robot, frame, kind, seed=11, held=True):
        for cmd in both:
            qdd, forces = constrained(robot, q, v, cmd.tau, frame, kind)
            assert rel(cmd.qdd, qdd) < 1e-9
            assert rel(cmd.forces, forces) < 1e-9
            assert cmd.forces.shape == (6 if kind == "surface" else 3,)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ("talos", "sample_humanoid"))
def test_rnea_and_contact_acceleration(robots, name, kind):
    """rnea(q, v, qdd) = S^T tau + J_c^T f, and J_c qdd + Jdot_c v = 0, also while the contact frame moves."""
    robot, frame = robots[name], FRAMES[name][1]
    for q, v, J, drift, *both in commands(robot, frame, kind, seed=5, held=False):
        for cmd in both:
            generalized = pin.rnea(robot.model, robot.model.createData(), q, v, cmd.qdd)
            expected = np.concatenate([np.zeros(6), cmd.tau]) + J.T @ cmd.forces
            assert rel(generalized, expected) < 1e-9
            assert np.abs(J @ cmd.qdd + drift).max() < 1e-9


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ("talos", "sample_humanoid"))
def test_analytic_and_cascade_agree_with_a_contact(robots, name, kind):
    """With no limit, the contact-consistent cascade is the contact-consistent analytic controller, states with momentum."""
    robot, frame = robots[name], FRAMES[name][1]
    for *_, cmd_qp, cmd_an in commands(robot, frame, kind, seed=17, held=False, count=5):
        assert rel(cmd_qp.tau, cmd_an.tau) < 1e-6
        assert rel(cmd_qp.forces, cmd_an.forces) < 1e-6
        assert [lv.rank for lv in cmd_qp.levels] == [lv.rank for lv in cmd_an.levels]


def test_a_held_frame_cannot_be_moved_by_a_task(talos):
    """A task on the contact frame asks for what the contact forbids: rank 0, and the contact still holds."""
    rng = np.random.default_rng(3)
    q, v = random_state(talos, rng)
    state = talos.state(q, v)
    frame = FRAMES["talos"][1]
    stack = Stack([[PositionTask.from_state(state, frame, offset=[0.1, 0, 0], kp=10)], [PostureTask(random_posture(talos, rng))]])
    for controller in (QPController(talos, stack, contacts=[Contact(frame)]), AnalyticController(talos, stack, contacts=[Contact(frame)])):
        cmd = controller.solve(state)
        J, drift = contact_rows(talos, q, v, frame, "surface")
        assert cmd.levels[0].rank == 0
        assert np.abs(J @ cmd.qdd + drift).max() < 1e-9


def test_torque_limits_hold_with_a_contact(talos):
    """The cascade keeps tight torque limits with a contact, and its command is still the plant's."""
    rng = np.random.default_rng(8)
    frame = FRAMES["talos"][1]
    limits = [TorqueLimits(talos, scale=0.05)]
    bounded = 0
    for _ in range(4):
        q, v = random_state(talos, rng)
        J, _ = contact_rows(talos, q, v, frame, "surface")
        v = held_velocity(J, v)
        state = talos.state(q, v)
        cmd = QPController(talos, reach_stack(talos, state, rng), limits, contacts=[Contact(frame)]).solve(state)
        tau_max = 0.05 * talos.tau_max
        assert np.all(np.abs(cmd.tau) <= tau_max * (1 + 1e-10))   # 1.4e-12 measured (0.2 N m of head_2)
        bounded += cmd.constraints[0].active
        qdd, forces = constrained(talos, q, v, cmd.tau, frame, "surface")
        assert rel(cmd.qdd, qdd) < 1e-9 and rel(cmd.forces, forces) < 1e-9
    assert bounded   # the limits were tight enough to matter


@pytest.fixture(scope="module")
def handrail_run():
    scenario = load_scenario("handrail_reach")
    controller = scenario.controller("qp")
    log = simulate(scenario.robot, controller, scenario.q0, scenario.v0, scenario.dt, scenario.duration,
                   scenario.substeps, progress=False)
    return scenario, controller, log


def test_handrail_closed_loop_holds_the_rail_and_reaches(handrail_run):
    scenario, controller, log = handrail_run
    robot = scenario.robot
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId("gripper_left_base_link")
    pin.framesForwardKinematics(model, data, scenario.q0)
    rail = pin.SE3(data.oMf[fid])
    for q in log.q:
        pin.framesForwardKinematics(model, data, q)
        assert np.linalg.norm(pin.log6(rail.actInv(data.oMf[fid])).vector) < 1e-7   # integrator error only
    # the plant's contact forces are the commanded ones, at every step
    forces, plant = log.arrays("forces"), log.arrays("plant_forces")
    assert np.abs(plant - forces).max() < 1e-9 * np.abs(forces).max()
    # the right hand reaches its target (0.4 m away), checked with pinocchio's kinematics
    hand = scenario.stack.tasks[0]
    pin.framesForwardKinematics(model, data, log.q[-1])
    assert np.linalg.norm(scenario.q0[:3] - log.q[-1][:3]) > 0.05     # the rail moved the base
    assert np.linalg.norm(data.oMf[model.getFrameId(hand.frame)].translation - hand.target) < 1e-3


def test_handrail_momentum_changes_by_the_contact_impulse(handrail_run):
    """Momentum theorem: h(t) - h(0) = integral of the rail's wrench about the world origin."""
    scenario, controller, log = handrail_run
    robot, dt = scenario.robot, scenario.dt
    plant = scenario.plant()
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, scenario.q0)
    p = data.oMf[model.getFrameId("gripper_left_base_link")].translation

    def about_origin(f):
        return np.concatenate([f[:3], f[3:] + np.cross(p, f[:3])])

    momentum = []
    for q, v in zip(log.q, log.v):
        pin.computeCentroidalMomentum(model, data, q, v)
        com = data.com[0]
        h = data.hg
        momentum.append(np.concatenate([h.linear, h.angular + np.cross(com, h.linear)]))
    momentum = np.array(momentum)
    # each step's impulse by the trapezoid between its start and its end, under its own (held) torques
    start = [about_origin(f) for f in log.plant_forces[:-1]]
    end = [about_origin(plant.contact_forces(log.q[k + 1], log.v[k + 1], log.tau[k])) for k in range(len(log.q) - 1)]
    impulse = np.cumsum(0.5 * dt * (np.array(start) + np.array(end)), axis=0)
    change = momentum[1:] - momentum[0]
    assert np.abs(change).max() > 10.0   # the rail did push
    assert np.abs(change - impulse).max() < 1e-4 * np.abs(change).max()


def test_contact_errors_are_located(talos):
    stack = Stack([[PostureTask(np.zeros(talos.n))]])
    with pytest.raises(QpwbcError, match=r"contacts\[0\]\.frame: unknown frame 'gripper_left_bse_link' \(did you mean"):
        Contacts(talos, [Contact("gripper_left_bse_link")])
    with pytest.raises(QpwbcError, match=r"contacts\[0\]\.kind: expected one of"):
        Contacts(talos, [Contact("gripper_left_base_link", "line")])
    with pytest.raises(QpwbcError, match=r"contacts\[1\]: a second contact"):
        Contacts(talos, [Contact("gripper_left_base_link"), Contact("gripper_right_base_link", "point")])
    with pytest.raises(QpwbcError, match=r"contacts: contacts need a free-floating base, got a wrench_box base"):
        QPController(talos, stack, base=WrenchBox(), contacts=[Contact("gripper_left_base_link")])
    with pytest.raises(QpwbcError, match=r"solver: contacts need the core's solver"):
        QPController(talos, stack, solver="proxsuite", contacts=[Contact("gripper_left_base_link")])
    controller = AnalyticController(talos, stack, contacts=[Contact("gripper_left_base_link")])
    with pytest.raises(QpwbcError, match=r"plant: the controller holds contacts"):
        simulate(talos, controller, talos.safe_neutral(), np.zeros(talos.nv), 0.01, 0.02, plant=PinocchioPlant(talos),
                 progress=False)


@pytest.mark.parametrize("entry, message", [
    ("  - {frame: gripper_left_bse_link}", r"contacts\[0\]\.frame: unknown frame"),
    ("  - {frame: gripper_left_base_link, kind: line}", r"contacts\[0\]\.kind"),
    ("  - {frame: gripper_left_base_link, mu: 0.5}", r"contacts\[0\]\.mu"),
    ("  - {frame: gripper_left_base_link}\n  - {frame: gripper_right_base_link}", r"contacts\[1\]: a second contact"),
])
def test_contact_section_errors_name_file_and_field(tmp_path, entry, message):
    text = (load_scenario("handrail_reach").path.read_text().split("contacts:")[0] + "contacts:\n" + entry + "\n" +
            "levels:" + load_scenario("handrail_reach").path.read_text().split("levels:")[1])
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(QpwbcError, match=str(path).replace(".", r"\.") + ": " + message):
        load_scenario(path)
