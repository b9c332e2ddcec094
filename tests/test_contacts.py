"""Rigid contacts (qpwbc.contacts, docs/theory.md section 11): the contact-consistent controllers.

Ground truths, none from the code under test: pinocchio's constrained dynamics
(``constraintDynamics``: the KKT solution of the dynamics with the contact held, its accelerations
and contact forces under the commanded torques), pinocchio's RNEA, frame Jacobians and drifts
from pinocchio's own kinematics, and the momentum theorem (the rate of the total momentum is the
contact wrench) along a closed loop of pinocchio's constrained plant.
"""
from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

from conftest import FRAMES, random_posture, random_state
from qpwbc import (AnalyticController, ComTask, Contact, Contacts, ForceTask, JointTask, OrientationTask,
                   PositionTask, PostureTask, QPController, QpwbcError, Stack, TorqueLimits, WrenchBox, load_scenario)
from qpwbc.sim import ConstrainedDynamics, PinocchioPlant, simulate
from qpwbc.stats import summarize_run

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


def closed_loop(name: str):
    """``(scenario, log)``: the built-in scenario ``name``'s whole run under its QP controller."""
    scenario = load_scenario(name)
    log = simulate(scenario.robot, scenario.controller("qp"), scenario.q0, scenario.v0, scenario.dt,
                   scenario.duration, scenario.substeps, progress=False)
    return scenario, log


@pytest.fixture(scope="module")
def handrail_run():
    return closed_loop("handrail_reach")


def test_handrail_closed_loop_holds_the_rail_and_reaches(handrail_run):
    scenario, log = handrail_run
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
    scenario, log = handrail_run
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
    frames = ("left_sole_link", "right_sole_link", "gripper_left_base_link", "gripper_right_base_link", "torso_2_link")
    with pytest.raises(QpwbcError, match=r"contacts\[4\]: the contacts would have 30 rows: at most 24"):
        Contacts(talos, [Contact(frame) for frame in frames])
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
    ("  - {frame: gripper_left_base_link}\n  - {frame: gripper_left_base_link, kind: point, name: palm}",
     r"contacts\[1\]\.frame: frame 'gripper_left_base_link' already has a contact"),
    ("  - {frame: gripper_left_base_link, unilateral: true, mu: -0.5}", r"contacts\[0\]\.mu: .*greater than or equal to 0"),
    ("  - {frame: gripper_left_base_link, unilateral: true, cop: [0.1, -0.1, -0.05, 0.05]}",
     r"contacts\[0\]\.cop: an empty rectangle"),
])
def test_contact_section_errors_name_file_and_field(tmp_path, entry, message):
    text = (load_scenario("handrail_reach").path.read_text().split("contacts:")[0] + "contacts:\n" + entry + "\n" +
            "levels:" + load_scenario("handrail_reach").path.read_text().split("levels:")[1])
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(QpwbcError, match=str(path).replace(".", r"\.") + ": " + message):
        load_scenario(path)


# --- unilateral contacts, friction and force tasks ------------------------------------------------

WALL = "gripper_right_base_link"


def wall_stack(robot, state, force) -> Stack:
    torso = FRAMES[robot.name][2]
    return Stack([[ForceTask(WALL, force, name="push")], [OrientationTask(torso, state.frame_pose(torso).rotation, kp=10)],
                  [PostureTask(robot.safe_neutral()[7:], kp=4)]])


def wall(mu=0.5, **limits) -> Contact:
    return Contact(WALL, "point", "wall", unilateral=True, mu=mu, normal=(-1.0, 0.0, 0.0), **limits)


@pytest.fixture(scope="module")
def wall_run():
    return closed_loop("wall_push")


def test_wall_push_holds_the_force_and_momentum_follows_it(wall_run):
    """The plant's contact force is the 20 N asked, inside the cone; the linear momentum falls by 20 N s
    a second (pinocchio's centroidal momentum; the exact momentum theorem is the handrail test's) and
    the hand stays on the wall."""
    scenario, log = wall_run
    robot = scenario.robot
    plant = log.arrays("plant_forces")
    normal = np.array([-1.0, 0.0, 0.0])
    f_n = plant @ normal
    tangential = np.linalg.norm(plant - np.outer(f_n, normal), axis=1)
    assert np.all(np.abs(f_n - 20.0) < 0.01 * 20.0)          # within 1 % of the target, from the first step
    assert np.all(tangential <= 0.5 * f_n)                    # inside the friction cone
    model, data = robot.model, robot.model.createData()
    momentum = []
    for q, v in zip(log.q, log.v):
        pin.computeCentroidalMomentum(model, data, q, v)
        momentum.append(data.hg.linear.copy())
    t = np.array(log.t)
    expected = np.outer(t, 20.0 * normal)   # the commanded force held at each step's start: p(t) = p(0) + f t
    change = np.array(momentum) - momentum[0]
    assert np.abs(change - expected).max() < 0.01 * 20.0 * t[-1]   # 1.3e-3 measured: f drifts within a step
    com = log.arrays("com")
    mass = sum(inertia.mass for inertia in model.inertias)
    assert com[-1] @ normal - com[0] @ normal == pytest.approx(0.5 * 20.0 / mass * t[-1] ** 2, rel=1e-3)
    pin.framesForwardKinematics(model, data, scenario.q0)
    start = data.oMf[model.getFrameId(WALL)].translation.copy()
    pin.framesForwardKinematics(model, data, log.q[-1])
    assert np.linalg.norm(data.oMf[model.getFrameId(WALL)].translation - start) < 1e-7
    summary = summarize_run(log, scenario, scenario.controller("qp"))["contacts"]["wall"]
    assert summary["plant_min_normal_N"] == pytest.approx(f_n.min(), rel=1e-12)
    assert summary["plant_friction_use"] == pytest.approx((tangential / (0.5 * f_n)).max(), abs=1e-12)


def test_a_force_outside_the_cone_gives_way_and_the_contact_says_so(talos):
    """20 N into the wall with 15 N along it, mu = 0.5: the cascade keeps the force inside the cone (on
    the inscribed pyramid's boundary), the force level is limited and ``contact wall`` is active; the
    analytic controller sends what was asked and reports the contact violated by the excess."""
    scenario = load_scenario("wall_push")
    state = talos.state(scenario.q0, scenario.v0)
    stack = wall_stack(talos, state, [-20.0, 15.0, 0.0])
    cmd = QPController(talos, stack, contacts=[wall()]).solve(state)
    normal = np.array([-1.0, 0.0, 0.0])
    f_n = cmd.forces @ normal
    tangential = np.linalg.norm(cmd.forces - f_n * normal)
    assert f_n > 0 and tangential <= 0.5 * f_n * (1 + 1e-9)
    assert tangential >= 0.5 * np.cos(np.pi / 4) * f_n * (1 - 1e-9)   # pushed onto the pyramid
    assert cmd.levels[0].limited and cmd.levels[0].residual > 1.0
    report = {c.name: c for c in cmd.constraints}["contact wall"]
    assert report.active and not report.violated
    analytic = AnalyticController(talos, stack, contacts=[wall()]).solve(state)
    np.testing.assert_allclose(analytic.forces, [-20.0, 15.0, 0.0], atol=1e-9)
    report = {c.name: c for c in analytic.constraints}["contact wall"]
    assert report.violated
    # the worst pyramid row: the tangent along y carries 15 N against mu cos(pi/4) 20 N
    assert report.violation == pytest.approx(15.0 - 0.5 * np.cos(np.pi / 4) * 20.0, rel=1e-6)


def test_unilateral_contact_agreement_when_no_row_is_active(talos):
    """Inside its cone, a unilateral contact changes nothing: cascade and analytic agree along the wall push."""
    scenario = load_scenario("wall_push")
    qp, analytic = scenario.controller("qp"), scenario.controller("analytic")
    plant = scenario.plant()
    q, v = scenario.q0, scenario.v0
    for k in range(100):
        state = talos.state(q, v, k * scenario.dt)
        cmd_qp, cmd_an = qp.solve(state), analytic.solve(state)
        assert not any(c.active for c in cmd_qp.constraints)
        assert rel(cmd_qp.tau, cmd_an.tau) < 1e-6 and rel(cmd_qp.forces, cmd_an.forces) < 1e-6
        q, v = plant.step(q, v, cmd_qp.tau, scenario.dt)


def test_centre_of_pressure_and_yaw_bounds_hold(talos):
    """A surface contact asked for a wrench whose centre of pressure lies outside its rectangle and whose
    yaw torque is too large: the cascade keeps both (CoP and yaw read from the forces in the frame's
    axes, from pinocchio), the analytic controller reports the contact violated."""
    rng = np.random.default_rng(2)
    q, v = random_state(talos, rng)
    state = talos.state(q, v)
    frame = FRAMES["talos"][1]
    cop, yaw = (-0.05, 0.08, -0.03, 0.04), 0.02
    contact = Contact(frame, "surface", "palm", unilateral=True, mu=0.8, cop=cop, yaw=yaw, min_normal=5.0)
    R = state.frame_pose(frame).rotation
    asked = np.concatenate([R @ [0.0, 0.0, 30.0], R @ [3.0, 4.0, 2.0]])   # CoP (-0.13, 0.1), yaw 2 N m
    stack = Stack([[ForceTask(frame, asked)], [PostureTask(random_posture(talos, rng))]])
    cmd = QPController(talos, stack, contacts=[contact]).solve(state)
    force, torque = R.T @ cmd.forces[:3], R.T @ cmd.forces[3:]
    tol = 1e-9 * np.linalg.norm(cmd.forces)
    assert force[2] >= 5.0 - tol
    assert np.linalg.norm(force[:2]) <= 0.8 * force[2] + tol
    px, py = -torque[1] / force[2], torque[0] / force[2]
    assert cop[0] - 1e-9 <= px <= cop[1] + 1e-9 and cop[2] - 1e-9 <= py <= cop[3] + 1e-9
    assert abs(torque[2]) <= yaw * force[2] + tol
    assert {c.name: c for c in cmd.constraints}["contact palm"].active
    analytic = AnalyticController(talos, stack, contacts=[contact]).solve(state)
    assert {c.name: c for c in analytic.constraints}["contact palm"].violated


@pytest.mark.parametrize("contact, field, message", [
    (dict(unilateral=True, mu=-0.1), "contacts[0].mu", "expected a number in"),
    (dict(unilateral=True, cop=(0.1, 0.05, -0.1, 0.1)), "contacts[0].cop", "an empty rectangle"),
    (dict(unilateral=True, facets=2), "contacts[0].facets", "3"),
    (dict(mu=0.5), "contacts[0].mu", "a bilateral contact"),
    (dict(kind="point", unilateral=True, cop=(-0.1, 0.1, -0.1, 0.1)), "contacts[0].cop", "a point contact"),
    (dict(unilateral=True, normal=(0, 0, 1)), "contacts[0].normal", "surface contact's normal"),
])
def test_contact_limit_errors_are_located(talos, contact, field, message):
    with pytest.raises(QpwbcError, match=re.escape(field) + ": .*" + message):
        Contacts(talos, [Contact("gripper_left_base_link", **contact)])


def test_a_frame_of_the_world_cannot_be_a_contact(talos):
    with pytest.raises(QpwbcError, match=r"contacts\[0\]\.frame: frame 'universe' is fixed to the world"):
        Contacts(talos, [Contact("universe")])


def test_a_force_task_needs_its_contact(talos):
    stack = Stack([[ForceTask("gripper_left_base_link", [0.0, 0.0, 10.0])]])
    with pytest.raises(QpwbcError, match=r"gripper_left_base_link_force\.frame: a force task on frame 'gripper_left_base_link', "
                                         r"which has no contact"):
        QPController(talos, stack)
    with pytest.raises(QpwbcError, match=r"\.frame: 3 force values ask for a point contact"):
        AnalyticController(talos, stack, contacts=[Contact("gripper_left_base_link")])


def test_a_force_task_without_contact_in_a_file_is_located(tmp_path):
    text = load_scenario("wall_push").path.read_text().replace("frame: gripper_right_base_link\n        force",
                                                               "frame: gripper_left_base_link\n        force")
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(QpwbcError, match=re.escape(f"{path}: levels[0].tasks[0].frame: a force task on frame "
                                                   "'gripper_left_base_link', which has no contact")):
        load_scenario(path)


def test_a_task_change_blends_the_contact_forces_and_reports_them(talos):
    """During a ramp the command's contact forces are the blend of the two configurations' (each checked
    against pinocchio's constrained dynamics under its own torques), and the blended command's contact
    report is that of the blended forces."""
    scenario = load_scenario("wall_push")
    state = talos.state(scenario.q0, scenario.v0, 0.0)
    stack = wall_stack(talos, state, [-20.0, 15.0, 0.0])   # 15 N along the wall: outside the pyramid (7.07 N)
    controller = AnalyticController(talos, stack, contacts=[wall()])
    before = controller.solve(state)
    stack.deactivate("push", ramp=0.1)
    controller.solve(talos.state(scenario.q0, scenario.v0, 0.0))   # the ramp starts here
    middle = talos.state(scenario.q0, scenario.v0, 0.05)
    cmd = controller.solve(middle)
    assert 0.0 < cmd.blend < 1.0
    after = AnalyticController(talos, Stack([stack.levels[1].tasks, stack.levels[2].tasks]), contacts=[wall()]).solve(middle)
    np.testing.assert_allclose(cmd.forces, (1 - cmd.blend) * before.forces + cmd.blend * after.forces, atol=1e-9)
    qdd, forces = constrained(talos, scenario.q0, scenario.v0, cmd.tau, WALL, "point")
    np.testing.assert_allclose(cmd.forces, forces, atol=1e-9 * np.abs(forces).max())
    # the pyramid's facets for the normal -x: the tangents are y and z (Eigen's unitOrthogonal), 4 facets
    normal, excess = -cmd.forces[0], np.abs(cmd.forces[1:]).max() - 0.5 * np.cos(np.pi / 4) * (-cmd.forces[0])
    report = {c.name: c for c in cmd.constraints}["contact wall"]
    assert report.violation == pytest.approx(max(excess, -normal, 0.0), abs=1e-9)
    for other in (before, after):   # the blend's own forces, not either configuration's report
        assert report.violation != pytest.approx({c.name: c for c in other.constraints}["contact wall"].violation, abs=1e-3)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ("talos", "sample_humanoid"))
def test_analytic_and_cascade_agree_with_a_unilateral_contact_inside_its_limits(robots, name, kind):
    """Random states with momentum, a unilateral contact whose rows are all inactive (a wide cone, a loose
    CoP rectangle, a normal force bound far below): the cascade is the analytic controller, and its
    contact report is inactive."""
    robot, frame = robots[name], FRAMES[name][1]
    rng = np.random.default_rng(23)
    agreed = 0
    for _ in range(6):
        q, v = random_state(robot, rng)
        state = robot.state(q, v)
        stack = reach_stack(robot, state, rng)
        limits = dict(unilateral=True, mu=1e3)
        if kind == "surface":
            limits.update(cop=(-1e3, 1e3, -1e3, 1e3), yaw=1e3)
        contact = Contact(frame, kind, **limits)
        analytic = AnalyticController(robot, stack, contacts=[contact]).solve(state)
        # keep the states whose analytic force lies inside every row (the frame's z is the normal):
        # n.f > 0 and |f| < 500 n.f, below the pyramid's 1e3 cos(pi/4) n.f and the CoP and yaw bounds 1e3 n.f
        f_n = analytic.forces[:3] @ state.frame_pose(frame).rotation[:, 2]
        if not (0 < 500 * f_n and np.linalg.norm(analytic.forces) < 500 * f_n):
            continue
        cmd = QPController(robot, stack, contacts=[contact]).solve(state)
        assert not {c.name: c for c in analytic.constraints}[f"contact {frame}"].violated
        assert rel(cmd.tau, analytic.tau) < 1e-6 and rel(cmd.forces, analytic.forces) < 1e-6
        agreed += 1
    assert agreed >= 2


# --- standing on one foot under gravity -------------------------------------------------------------

SOLE = "left_sole_link"
SOLE_COP = (-0.1, 0.1, -0.06, 0.06)


def sole_wrench(robot, q, force):
    """A LOCAL_WORLD_ALIGNED wrench at the sole in the sole's own axes, from pinocchio's placement."""
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    R = data.oMf[model.getFrameId(SOLE)].rotation
    return R.T @ force[:3], R.T @ force[3:]


@pytest.fixture(scope="module")
def one_foot_run():
    return closed_loop("one_foot_reach")


def test_one_foot_balance_keeps_the_centre_of_pressure_in_the_sole(one_foot_run):
    """Under gravity on one foot: the plant's centre of pressure stays in the sole's rectangle, the
    normal force positive and the force in the cone at every step; the CoM stays over the foot
    while the right hand reaches (both from pinocchio's kinematics); the linear momentum changes by the
    impulse of the contact force and the weight."""
    scenario, log = one_foot_run
    robot = scenario.robot
    for q, force in zip(log.q, log.plant_forces):
        f, tau = sole_wrench(robot, q, force)
        assert f[2] > 0.0 and np.linalg.norm(f[:2]) <= 0.8 * f[2]
        px, py = -tau[1] / f[2], tau[0] / f[2]
        assert SOLE_COP[0] <= px <= SOLE_COP[1] and SOLE_COP[2] <= py <= SOLE_COP[3]
    check_balance_and_momentum(scenario, log, lambda f: f[:3])   # 9.9e-5 measured on the momentum


def test_one_foot_levels_hold_no_row_that_the_levels_below_take_back(one_foot_run):
    """On one foot, the balance and reach levels' least squares alone take the contact force out of
    its sole's rows, and the levels below bring it back: on the closed loop's states no level holds a
    row, each takes one iteration, and the torques are the analytic controller's (1e-9 relative)."""
    scenario, log = one_foot_run
    robot = scenario.robot
    qp, analytic = scenario.controller("qp"), scenario.controller("analytic")
    for q, v in zip(log.q[::25], log.v[::25]):
        cmd = qp.solve(robot.state(q, v))
        assert not any(level.qp for level in cmd.levels)
        assert cmd.timings["iterations"] == len(cmd.levels)
        assert rel(cmd.tau, analytic.solve(robot.state(q, v)).tau) <= 1e-9


def check_balance_and_momentum(scenario, log, feet_force) -> None:
    """Shared by the standing runs: the CoM stays over the feet in x, y (1e-4 m) and the right hand
    reaches (1e-3 m), both from pinocchio's kinematics; the linear momentum changes by the impulse of the
    feet's force (``feet_force`` of a step's contact forces) and the weight, each step by the trapezoid
    under its own held torques (1e-3 relative)."""
    model, dt = scenario.robot.model, scenario.dt
    data = model.createData()
    com = np.array([pin.centerOfMass(model, data, q).copy() for q in log.q])
    assert np.abs(com[:, :2] - com[0, :2]).max() < 1e-4
    hand = scenario.stack.tasks[1]
    pin.framesForwardKinematics(model, data, log.q[-1])
    assert np.linalg.norm(data.oMf[model.getFrameId(hand.frame)].translation - hand.target) < 1e-3
    plant, weight = scenario.plant(), sum(i.mass for i in model.inertias) * model.gravity.linear
    momentum = []
    for q, v in zip(log.q, log.v):
        pin.computeCentroidalMomentum(model, data, q, v)
        momentum.append(data.hg.linear.copy())
    end = [feet_force(plant.contact_forces(log.q[k + 1], log.v[k + 1], log.tau[k])) for k in range(len(log.q) - 1)]
    start = [feet_force(f) for f in log.plant_forces[:-1]]
    impulse = np.cumsum(0.5 * dt * (np.array(start) + np.array(end)) + dt * weight, axis=0)
    change = np.array(momentum[1:]) - momentum[0]
    assert np.abs(change).max() > 1.0
    assert np.abs(change - impulse).max() < 1e-3 * np.abs(change).max()


def test_a_centre_of_mass_off_the_foot_gives_way_to_the_sole():
    """A CoM target 0.3 m in front of the foot asks to accelerate the CoM forward, which needs the centre of
    pressure behind it, beyond the heel (as the inverted pendulum says: xdd = g / h (x - p)): the cascade
    keeps it on the sole's back edge, the CoM level is limited and ``contact left_foot`` active; the
    analytic controller follows the CoM task and reports the contact violated."""
    scenario = load_scenario("one_foot_reach")
    robot = scenario.robot
    state = robot.state(scenario.q0, scenario.v0)
    com = ComTask(state.com + [0.3, 0.0, 0.0], kp=25)   # its height held too: the normal force is the weight
    stack = Stack([[com], [PostureTask(scenario.q0[7:], kp=4)]])
    contact = scenario.contacts.items
    cmd = QPController(robot, stack, contacts=contact).solve(state)
    f, tau = sole_wrench(robot, scenario.q0, cmd.forces)
    px = -tau[1] / f[2]
    assert px == pytest.approx(SOLE_COP[0], abs=1e-9)   # on the sole's back edge
    assert cmd.levels[0].limited and cmd.levels[0].residual > 1.0
    assert {c.name: c for c in cmd.constraints}["contact left_foot"].active
    analytic = AnalyticController(robot, stack, contacts=contact).solve(state)
    f, tau = sole_wrench(robot, scenario.q0, analytic.forces)
    assert -tau[1] / f[2] < SOLE_COP[0]
    assert {c.name: c for c in analytic.constraints}["contact left_foot"].violated


# --- several contacts: a closed chain and internal forces -------------------------------------------

PAIRS = {"talos": (("left_sole_link", "surface"), ("right_sole_link", "surface")),
         "sample_humanoid": (("lleg_effector_body", "surface"), ("rleg_effector_body", "surface"))}
MIXES = (("surface", "surface"), ("point", "point"), ("surface", "point"))


def constrained_several(robot, q, v, tau, contacts):
    """pinocchio's ``(qdd, f)`` under ``tau`` with every ``(frame, kind)`` of ``contacts`` held."""
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    models = []
    for frame, kind in contacts:
        fid = model.getFrameId(frame)
        models.append(pin.RigidConstraintModel(pin.ContactType.CONTACT_6D if kind == "surface" else pin.ContactType.CONTACT_3D,
                                               model, model.frames[fid].parentJoint, model.frames[fid].placement, 0,
                                               data.oMf[fid], pin.LOCAL_WORLD_ALIGNED))
    data = model.createData()
    pin.initConstraintDynamics(model, data, models)
    qdd = pin.constraintDynamics(model, data, q, v, np.concatenate([np.zeros(6), tau]), models,
                                 [m.createData() for m in models], pin.ProximalSettings())
    return qdd, np.array(data.lambda_c)


@pytest.mark.parametrize("mix", MIXES, ids="-".join)
def test_the_plants_constrained_dynamics_are_pythons_pinocchio(robots, mix):
    """The plant's ``ConstrainedDynamics`` (pinocchio's C++ ``constraintDynamics`` in the core) gives the
    ``qdd`` and ``f`` of Python's ``pin.constraintDynamics`` on the same contacts, to rounding."""
    robot, rng = robots["talos"], np.random.default_rng(37)
    held = [(frame, kind) for (frame, _), kind in zip(PAIRS["talos"], mix)]
    contacts = Contacts(robot, [Contact(frame, kind) for frame, kind in held])
    for _ in range(3):
        q, v = random_state(robot, rng)
        tau = 20.0 * rng.normal(size=robot.n)
        plant = ConstrainedDynamics(robot, contacts, q)
        qdd_py, f_py = constrained_several(robot, q, v, tau, held)
        assert np.allclose(plant.acceleration(q, v, tau), qdd_py, rtol=0, atol=1e-12 * (1 + np.abs(qdd_py).max()))
        assert np.allclose(plant.forces(q, v, tau), f_py, rtol=0, atol=1e-12 * (1 + np.abs(f_py).max()))


def held_state(robot, contacts, rng):
    """``(q, v, state)``: a random state whose velocity keeps every contact frame still (``J_c v = 0``)."""
    q, v = random_state(robot, rng)
    J = contacts.jacobian(robot.state(q, v))
    v = v - np.linalg.pinv(J) @ (J @ v)
    return q, v, robot.state(q, v)


@pytest.mark.parametrize("mix", MIXES, ids="-".join)
@pytest.mark.parametrize("name", ("talos", "sample_humanoid"))
def test_two_contacts_are_pinocchios_constrained_dynamics_and_both_controllers_agree(robots, name, mix):
    """Two feet (surfaces), two points, a surface and a point: the base is pinned twice, the legs form a
    closed chain and the forces have an internal part. Both commands are pinocchio's constrained
    dynamics under their torques (qdd and f), RNEA holds with both contact wrenches, every contact's
    acceleration is zero, and the cascade is the analytic controller (ranks too)."""
    robot, rng = robots[name], np.random.default_rng(31)
    held = [(frame, kind) for (frame, _), kind in zip(PAIRS[name], mix)]
    contacts = Contacts(robot, [Contact(frame, kind) for frame, kind in held])
    for _ in range(4):
        q, v, state = held_state(robot, contacts, rng)
        J, drift = contacts.jacobian(state), contacts.drift(state)
        stack = reach_stack(robot, state, rng)
        cmd_qp = QPController(robot, stack, contacts=contacts).solve(state)
        cmd_an = AnalyticController(robot, stack, contacts=contacts).solve(state)
        for cmd in (cmd_qp, cmd_an):
            qdd, forces = constrained_several(robot, q, v, cmd.tau, held)
            assert rel(cmd.qdd, qdd) < 1e-9 and rel(cmd.forces, forces) < 1e-9
            generalized = pin.rnea(robot.model, robot.model.createData(), q, v, cmd.qdd)
            assert rel(generalized, np.concatenate([np.zeros(6), cmd.tau]) + J.T @ cmd.forces) < 1e-9
            assert np.abs(J @ cmd.qdd + drift).max() < 1e-9
        assert rel(cmd_qp.tau, cmd_an.tau) < 1e-6
        assert [lv.rank for lv in cmd_qp.levels] == [lv.rank for lv in cmd_an.levels]


def test_two_feet_use_their_internal_forces_to_keep_torque_limits(talos):
    """With tight torque limits on two feet the cascade keeps them (moving the internal forces, which the
    analytic controller leaves at the least torque) and its command is still pinocchio's constrained dynamics."""
    rng = np.random.default_rng(4)
    held = PAIRS["talos"]
    contacts = Contacts(talos, [Contact(frame, kind) for frame, kind in held])
    limits, bounded = [TorqueLimits(talos, scale=0.05)], 0
    for _ in range(4):
        q, v, state = held_state(talos, contacts, rng)
        cmd = QPController(talos, reach_stack(talos, state, rng), limits, contacts=contacts).solve(state)
        assert np.all(np.abs(cmd.tau) <= 0.05 * talos.tau_max * (1 + 1e-9))   # 3.5e-10 measured: dense rows P L
        bounded += cmd.constraints[0].active
        qdd, forces = constrained_several(talos, q, v, cmd.tau, held)
        assert rel(cmd.qdd, qdd) < 1e-9 and rel(cmd.forces, forces) < 1e-9
    assert bounded


@pytest.fixture(scope="module")
def stand_run():
    return closed_loop("stand_reach")


def test_standing_on_two_feet_keeps_both_centres_of_pressure_in_their_soles(stand_run):
    """stand_reach under gravity: at every step both plant centres of pressure lie in their soles, the
    normal forces are positive and inside the cone; the CoM stays over the feet while the hand
    reaches; the linear momentum changes by the impulse of both contact forces and the weight."""
    scenario, log = stand_run
    model = scenario.robot.model
    data = model.createData()
    for q, force in zip(log.q, log.plant_forces):
        pin.framesForwardKinematics(model, data, q)
        for k, frame in enumerate(("left_sole_link", "right_sole_link")):
            R = data.oMf[model.getFrameId(frame)].rotation
            f, tau = R.T @ force[6 * k:6 * k + 3], R.T @ force[6 * k + 3:6 * k + 6]
            assert f[2] > 0.0 and np.linalg.norm(f[:2]) <= 0.8 * f[2]
            assert -0.1 <= -tau[1] / f[2] <= 0.1 and -0.06 <= tau[0] / f[2] <= 0.06
    check_balance_and_momentum(scenario, log, lambda f: f[:3] + f[6:9])   # 4.2e-5 measured on the momentum


def test_a_force_task_with_two_contacts_is_refused(talos):
    contacts = [Contact("left_sole_link"), Contact("right_sole_link")]
    stack = Stack([[ForceTask("left_sole_link", [0, 0, 400.0, 0, 0, 0])]])
    with pytest.raises(QpwbcError, match=r"a force task needs its contact to be the only one"):
        QPController(talos, stack, contacts=contacts)


def test_a_joint_task_over_as_many_joints_as_the_chain_moves_is_not_the_identity(talos):
    """Two feet leave e = 26 joint motions: a JointTask over 26 joints has e rows, but its matrix in the
    chain's coordinates is E P, not I. Both controllers take the general path: they agree, and the
    commands are pinocchio's constrained dynamics."""
    rng = np.random.default_rng(12)
    contacts = Contacts(talos, [Contact(frame, kind) for frame, kind in PAIRS["talos"]])
    q, v, state = held_state(talos, contacts, rng)
    names = talos.joint_names[:26]
    hand = PositionTask.from_state(state, FRAMES["talos"][0], offset=[0.1, 0.0, 0.1], kp=30)
    stack = Stack([[hand], [JointTask(names, random_posture(talos, rng)[:26], kp=5)]])
    cmd_qp = QPController(talos, stack, contacts=contacts).solve(state)
    cmd_an = AnalyticController(talos, stack, contacts=contacts).solve(state)
    assert rel(cmd_qp.tau, cmd_an.tau) < 1e-6
    for cmd in (cmd_qp, cmd_an):
        qdd, forces = constrained_several(talos, q, v, cmd.tau, PAIRS["talos"])
        assert rel(cmd.qdd, qdd) < 1e-9 and rel(cmd.forces, forces) < 1e-9


def test_contact_controllers_leave_the_free_floating_reduction_unmade():
    """A contact has its own contact-consistent system: neither controller makes the state's free-floating
    reduction (its factorisation stage stays the state's own), which a property read makes later, then
    equal to the Schur complement A_rr - A_br^T A_bb^-1 A_br of pinocchio's CRBA and counted in that stage."""
    scenario = load_scenario("stand_reach")
    robot = scenario.robot
    state = robot.state(scenario.q0, scenario.v0)
    state_only = state.timings["factorisation"]
    for kind in ("qp", "analytic"):
        cmd = scenario.controller(kind).solve(state)
        assert cmd.timings["factorisation"] == state.timings["factorisation"] == state_only
    A = pin.crba(robot.model, robot.model.createData(), scenario.q0)
    A = np.triu(A) + np.triu(A, 1).T
    schur = A[6:, 6:] - A[6:, :6] @ np.linalg.solve(A[:6, :6], A[:6, 6:])
    assert rel(state.A_star, schur) < 1e-12
    assert state.timings["factorisation"] > state_only


def test_a_posture_over_a_closed_chain_is_decomposed_as_an_isometry():
    """Two feet: the posture is J = P in the chain's coordinates (P^T P = I), which the analytic controller
    decomposes like the identity posture. Forced onto its general path (a QR of J Y, the task-space
    products), it gives the same torques and the same spectrum."""
    scenario = load_scenario("stand_reach")
    robot, rng = scenario.robot, np.random.default_rng(8)
    posture = scenario.stack.levels[-1].tasks[0]
    assert isinstance(posture, PostureTask)
    fast, general = scenario.controller("analytic"), scenario.controller("analytic")
    for _ in range(4):
        q = pin.integrate(robot.model, scenario.q0, 0.02 * rng.normal(size=robot.nv))
        state = robot.state(q, np.zeros(robot.nv))
        posture.identity = True
        cmd = fast.solve(state)
        posture.identity = False
        reference = general.solve(state)
        assert rel(cmd.tau, reference.tau) < 1e-12
        for a, b in zip(cmd.levels, reference.levels):
            assert a.rank == b.rank
            assert a.min_kept == pytest.approx(b.min_kept, rel=1e-9)
            assert a.condition == pytest.approx(b.condition, rel=1e-9)
    posture.identity = True


@pytest.mark.parametrize("above", (("balance", "reach", "torso"), ("balance",), ()), ids=("full", "com", "alone"))
def test_a_posture_over_a_closed_chain_is_solved_in_the_chains_coordinates(above):
    """Two feet: the cascade solves the posture J = P as U^-1 z ~ P^T b (P^T P = I, with P_perp^T b as
    rows that no torque moves). Forced onto its general path (the 32 rows of P U^-1), it gives the same
    torques and level reports, whether the levels above leave it fewer free directions than the chain's
    26 coordinates or more; its status is the analytic controller's."""
    scenario = load_scenario("stand_reach")
    robot, rng = scenario.robot, np.random.default_rng(9)
    levels = [level for level in scenario.stack.levels if level.name in above] + [scenario.stack.levels[-1]]
    stack = Stack(levels)
    posture = levels[-1].tasks[0]
    assert isinstance(posture, PostureTask)
    fast = QPController(robot, stack, contacts=scenario.contacts)
    general = QPController(robot, stack, contacts=scenario.contacts)
    analytic = AnalyticController(robot, stack, contacts=scenario.contacts)
    try:
        for _ in range(4):
            q = pin.integrate(robot.model, scenario.q0, 0.005 * rng.normal(size=robot.nv))
            state = robot.state(q, np.zeros(robot.nv))
            posture.identity = True
            cmd, reference_an = fast.solve(state), analytic.solve(state)
            posture.identity = False
            reference = general.solve(state)
            assert not any(c.active for c in cmd.constraints)  # so the analytic controller is the same command
            assert rel(cmd.tau, reference.tau) < 1e-12
            assert rel(cmd.tau, reference_an.tau) < 1e-9
            for a, b, c in zip(cmd.levels, reference.levels, reference_an.levels):
                assert (a.rank, a.limited, a.status) == (b.rank, b.limited, b.status)
                assert a.min_kept == pytest.approx(b.min_kept, rel=1e-9)
                assert a.condition == pytest.approx(b.condition, rel=1e-9)
                assert a.residual == pytest.approx(b.residual, rel=1e-9, abs=1e-12)
                assert (a.rank, a.status) == (c.rank, c.status)
    finally:
        posture.identity = True
