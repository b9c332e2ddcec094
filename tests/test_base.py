"""Free-flying bases (qpwbc.base, docs/theory.md section 10): a base wrench within bounds.

Ground truths, none from the code under test: pinocchio's RNEA (the generalized force the
command's accelerations need), the allocation matrix written out here from the thruster list,
the momentum theorem (rate of the total momentum = external wrenches, in world coordinates)
integrated by pinocchio's ABA, and the free-floating cascade of today for the zero-width box.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import FRAMES, random_posture, random_state
from qpwbc import (AnalyticController, ComTask, JointPositionLimits, OrientationTask, PositionTask, PostureTask,
                   QPController, QpwbcError, Robot, Stack, Thruster, Thrusters, TorqueLimits, WrenchBox,
                   load_scenario)
from qpwbc.base import FREE_FLOATING
from qpwbc.sim import simulate

EE = {"hextilt": "flying_arm_5__gripper", "borinot": "flying_arm_2__ee", "space_manipulator": "arm_ee_link",
      **{name: frames[0] for name, frames in FRAMES.items()}}


def rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-300))


def quad_thrusters(max_thrust=12.0, min_thrust=0.0) -> Thrusters:
    """An X quadrotor (borinot-like): rotors 0.23 m out at 45 deg, all pushing along body z, spins alternating."""
    arm, c = 0.23, 0.016
    return Thrusters([Thruster((arm * np.cos(a), arm * np.sin(a), 0.0), (0, 0, 1), max_thrust, min_thrust,
                               c * (-1) ** i) for i, a in enumerate(np.pi / 4 + np.arange(4) * np.pi / 2)])


def hex_thrusters(max_thrust=8.0, min_thrust=0.2, tilt=0.35) -> Thrusters:
    """A tilted hexarotor: rotors 0.25 m out every 60 deg, tilted +-tilt about their arm (rank 6)."""
    rotors = []
    for i in range(6):
        a = i * np.pi / 3
        radial = np.array([np.cos(a), np.sin(a), 0.0])
        tangent = np.array([-np.sin(a), np.cos(a), 0.0])
        s = (-1) ** i
        direction = np.cos(tilt) * np.array([0, 0, 1.0]) + s * np.sin(tilt) * tangent
        rotors.append(Thruster(0.25 * radial, direction, max_thrust, min_thrust, 0.016 * s))
    return Thrusters(rotors)


@pytest.fixture(scope="module")
def flyers():
    return {name: Robot.load(name, gravity=True) for name in ("hextilt", "borinot")}


def reach_stack(robot, q, v, rng, base_task=True) -> Stack:
    state = robot.state(q, v)
    hand = PositionTask.from_state(state, EE[robot.name], offset=rng.normal(scale=0.1, size=3), kp=30)
    levels = [[hand]]
    if base_task:
        levels.insert(0, [OrientationTask("root_joint", state.frame_pose("root_joint").rotation, kp=16,
                                          name="attitude")])
    levels.append([PostureTask(random_posture(robot, rng), kp=5)])
    return Stack(levels)


def allocation(base: Thrusters) -> np.ndarray:
    """B written out from the thruster list: column [d; p x d + c d]."""
    return np.column_stack([np.concatenate([t.direction, np.cross(t.position, t.direction) +
                                            t.torque_coefficient * t.direction]) for t in base.items])


def cases(robots, flyers):
    return [(robots["talos"], FREE_FLOATING), (robots["talos"], WrenchBox([-300] * 3 + [-100] * 3, [300] * 3 + [100] * 3)),
            (robots["sample_humanoid"], WrenchBox()), (flyers["hextilt"], hex_thrusters()),
            (flyers["borinot"], quad_thrusters())]


def test_allocation_is_the_thruster_list(flyers):
    for base in (quad_thrusters(), hex_thrusters()):
        assert np.array_equal(base.allocation, allocation(base))
    assert quad_thrusters().actuated == 4 and hex_thrusters().actuated == 6
    # the quadrotor's missing directions are the horizontal forces
    U = quad_thrusters().unactuated
    assert np.allclose(U @ U.T, np.diag([1, 1, 0, 0, 0, 0]), atol=1e-12)
    assert quad_thrusters().describe_unactuated() in ("force x, force y", "force y, force x") or U.shape == (6, 2)


@pytest.mark.parametrize("controller", ["qp", "analytic"])
def test_rnea_of_the_command_in_every_mode(robots, flyers, controller):
    """rnea(q, v, cmd.qdd) = [cmd.base_wrench; cmd.tau] to 1e-9 relative, and the wrench of a
    free-floating command is zero. (The scale is the larger of the command and rnea(q, v, 0): a
    step that falls back on zero torque and idle thrust sends a zero command.)"""
    rng = np.random.default_rng(7)
    worst = 0.0
    for robot, base in cases(robots, flyers):
        data = robot.model.createData()
        for _ in range(4):
            q, v = random_state(robot, rng, base_speed=0.5)
            stack = reach_stack(robot, q, v, rng)
            cls = QPController if controller == "qp" else AnalyticController
            cmd = cls(robot, stack, base=base).solve(robot.state(q, v))
            generalized = np.concatenate([cmd.base_wrench, cmd.tau])
            # relative to the larger of the command and the nonlinear effects (a zero-torque fallback sends 0)
            scale = max(np.linalg.norm(generalized), np.linalg.norm(pin.rnea(robot.model, data, q, v, 0 * v)))
            error = np.linalg.norm(pin.rnea(robot.model, data, q, v, cmd.qdd) - generalized) / scale
            worst = max(worst, error)
            if base.kind == "free_floating":
                assert np.array_equal(cmd.base_wrench, np.zeros(6)) and cmd.thrust.size == 0
            if base.kind == "thrusters":
                assert cmd.thrust.shape == (base.thrusters,)
    assert worst < 1e-9, worst


def test_thrust_is_allocated_and_bounded_on_every_path(flyers):
    """base_wrench = B thrust (B from the thruster list) and u_min <= u <= u_max to 1e-12: on
    ordinary states, states that ask for more thrust than the rotors have, and states with
    joints past their limits (least-violation mode)."""
    rng = np.random.default_rng(11)
    active = 0
    for name, base in (("hextilt", hex_thrusters(max_thrust=4.0)), ("borinot", quad_thrusters(max_thrust=9.0))):
        robot = flyers[name]
        B = allocation(base)
        limits = [TorqueLimits(robot), JointPositionLimits(robot, 0.002, margin=0.05)]
        for k in range(12):
            q, v = random_state(robot, rng, base_speed=2.0 if k % 2 else 0.3, joint_speed=3.0)
            if k % 3 == 0:   # a joint 0.1 rad past its upper limit, moving out
                q[7] = robot.q_max[0] + 0.1
                v[6] = 2.0
            stack = reach_stack(robot, q, v, rng)
            cmd = QPController(robot, stack, limits, base=base).solve(robot.state(q, v))
            u = cmd.thrust
            assert np.all(u >= base.min_thrust - 1e-12) and np.all(u <= base.max_thrust + 1e-12)
            assert np.abs(cmd.base_wrench - B @ u).max() <= 1e-14 * (1 + np.abs(B) @ np.abs(u)).max()
            active += cmd.base_active
    assert active >= 3   # the bounds did bind


def test_momentum_rate_is_base_wrench_plus_gravity(flyers):
    """Closed loop, gravity on: d/dt of the total momentum (world origin, world axes) equals the
    base wrench moved to the world plus m g (and c x m g), trapezoid over each step, to within
    the integrator's error."""
    robot = flyers["hextilt"]
    q0 = robot.neutral()
    v0 = np.zeros(robot.nv)
    rng = np.random.default_rng(3)
    stack = reach_stack(robot, q0, v0, rng)
    dt = 0.002
    log = simulate(robot, QPController(robot, stack, base=hex_thrusters()), q0, v0, dt, 0.4, progress=False)
    mass = sum(inertia.mass for inertia in robot.model.inertias)
    g = robot.model.gravity.linear
    data = robot.model.createData()

    def external(q, w, com):
        pin.forwardKinematics(robot.model, data, q)
        world = data.oMi[1].act(pin.Force(w)).vector
        return world + np.concatenate([mass * g, np.cross(com, mass * g)])

    worst, scale = 0.0, 0.0
    for k in range(len(log.t) - 1):
        rate = (log.momentum[k + 1] - log.momentum[k]) / dt
        w = log.wrench[k]   # held in the base frame over step k
        expected = 0.5 * (external(log.q[k], w, log.com[k]) + external(log.q[k + 1], w, log.com[k + 1]))
        worst, scale = max(worst, np.abs(rate - expected).max()), max(scale, np.abs(expected).max())
    assert scale > 1.0 and worst < 1e-4 * scale, (worst, scale)


@pytest.mark.parametrize("name", ["talos", "sample_humanoid"])
def test_zero_width_box_is_free_floating(robots, name):
    """w bounded to zero: the cascade gives today's free-floating torques, to 1e-10, with and
    without torque limits."""
    robot = robots[name]
    rng = np.random.default_rng(5)
    worst = 0.0
    zero = WrenchBox(np.zeros(6), np.zeros(6))
    for k in range(6):
        q, v = random_state(robot, rng)
        stack = reach_stack(robot, q, v, rng, base_task=False)
        limits = [TorqueLimits(robot)] if k % 2 else []
        free = QPController(robot, stack, limits).solve(robot.state(q, v))
        boxed = QPController(robot, stack, limits, base=zero).solve(robot.state(q, v))
        worst = max(worst, rel(boxed.tau, free.tau))
        assert np.abs(boxed.base_wrench).max() == 0.0
    assert worst < 1e-10, worst


@pytest.mark.parametrize("name", ["talos", "hextilt"])
def test_unbounded_box_cascade_equals_analytic(robots, flyers, name):
    """Unbounded six-axis base, no constraint active: the cascade's torques and base wrench equal
    the analytic reference's on the full system, to 1e-6 relative, on random states with momentum."""
    robot = robots[name] if name in robots else flyers[name]
    rng = np.random.default_rng(17)
    box = WrenchBox()
    worst = 0.0
    for _ in range(8):
        q, v = random_state(robot, rng)
        stack = reach_stack(robot, q, v, rng)
        qp = QPController(robot, stack, base=box).solve(robot.state(q, v))
        an = AnalyticController(robot, stack, base=box).solve(robot.state(q, v))
        worst = max(worst, rel(np.concatenate([qp.base_wrench, qp.tau]), np.concatenate([an.base_wrench, an.tau])))
    assert worst < 1e-6, worst


def test_quadrotor_unreachable_axis_is_reported_and_harmless(flyers):
    """Borinot (four parallel rotors, rank B = 4): the horizontal acceleration of the centre of mass
    is out of reach when it is level (the only external forces are gravity and the thrust along body z). A CoM task
    on x and y above the stack is reported rank 0 of 2, and the levels below get the very command
    they get without it."""
    robot = flyers["borinot"]
    base = quad_thrusters()
    assert base.describe_unactuated() == "force x, force y"
    rng = np.random.default_rng(23)
    for cls in (QPController, AnalyticController):
        for _ in range(3):
            q, v = random_state(robot, rng, base_speed=0.3)
            q[3:7] = [0, 0, 0, 1]   # level: world x, y are the body's (tilted, the thrust has a horizontal part)
            state = robot.state(q, v)
            lower = reach_stack(robot, q, v, rng)
            com = ComTask(state.com + [0.2, -0.1, 0.0], mask=[True, True, False], kp=10, name="com_xy")
            with_com = Stack([[com], *[level.tasks for level in lower.levels]])
            cmd = cls(robot, with_com, base=base).solve(state)
            ref = cls(robot, lower, base=base).solve(robot.state(q, v))
            assert cmd.levels[0].rank == 0 and cmd.levels[0].rows == 2 and not cmd.levels[0].feasible
            assert rel(np.concatenate([cmd.thrust, cmd.tau]), np.concatenate([ref.thrust, ref.tau])) < 1e-9
            assert [lv.rank for lv in cmd.levels[1:]] == [lv.rank for lv in ref.levels]


BASE_ERRORS = [
    ("{kind: hover}", "base", "does not match"),
    ("{kind: thrusters, thrusters: [{position: [0, 0, 0], direction: [0, 0, 1], min_thrust: -1, max_thrust: 5}]}",
     "base.thrusters[0].min_thrust", "greater than or equal to 0"),
    ("{kind: thrusters, thrusters: [{position: [0, 0, 0], direction: [0, 0, 1], max_thrust: 5},"
     " {position: [0.1, 0, 0], direction: [0, 0, 0], max_thrust: 5}]}", "base.thrusters[1].direction", "zero length"),
    ("{kind: thrusters, thrusters: [{position: [3000, 0, 0], direction: [0, 0, 1], max_thrust: 5}]}",
     "base.thrusters[0].position", "outside the robot"),
    ("{kind: wrench_box, lower: [0, 0, 10, 0, 0, 0], upper: [0, 0, 5, 0, 0, 0]}", "base.lower[2]", "lower 10 > upper 5"),
    ("{kind: wrench_box, lower: [0, 0, 0]}", "base.lower", "at least 6"),
]


@pytest.mark.parametrize("section, field, reason", BASE_ERRORS)
def test_bad_base_sections_are_located_errors(tmp_path, section, field, reason):
    path = tmp_path / "scenario.yaml"
    path.write_text(f"robot: borinot\ngravity: true\nbase: {section}\nlevels:\n  - tasks: [{{type: posture}}]\n")
    with pytest.raises(QpwbcError) as err:
        load_scenario(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {field}") and reason in message, message


# --- the metric coordinates of the actuated system (docs/theory.md section 10) ----------------------

def rho_of(L: np.ndarray) -> float:
    """rho = r / sqrt(tr L tr L^-1) (docs/theory.md section 9), from numpy."""
    return len(L) / np.sqrt(np.trace(L) * np.trace(np.linalg.inv(L)))


def actuated_metric(robot, q, J, base) -> np.ndarray:
    """L = J_a A_a^-1 J_a^T of task rows J (m x nv) on the controlled system, from pinocchio's CRBA
    alone: S_a = blockdiag(P, I_n) with P an orthonormal basis of the wrenches the base produces
    (numpy's SVD of B; I for a box; none free floating), A_a = (S_a^T A^-1 S_a)^-1 and
    J_a = J A^-1 S_a A_a, so L = J A^-1 S_a A_a S_a^T A^-1 J^T."""
    A = pin.crba(robot.model, robot.model.createData(), q)
    A = np.triu(A) + np.triu(A, 1).T
    if base.kind == "free_floating":
        P = np.zeros((6, 0))
    elif base.kind == "wrench_box":
        P = np.eye(6)
    else:
        W, s, _ = np.linalg.svd(allocation(base))
        P = W[:, : int(np.sum(s > 1e-9 * s[0]))]
    n = robot.nv - 6
    S_a = np.zeros((robot.nv, P.shape[1] + n))
    S_a[:6, : P.shape[1]], S_a[6:, P.shape[1]:] = P, np.eye(n)
    Ainv_S = np.linalg.solve(A, S_a)
    A_a = np.linalg.inv(S_a.T @ Ainv_S)
    JAS = J @ Ainv_S
    return JAS @ A_a @ JAS.T


def metric_cases(robots, flyers):
    space = Robot.load("space_manipulator")
    return [*cases(robots, flyers), (space, load_scenario("space_grasp").base)]


def test_both_controllers_measure_a_level_in_the_actuated_metric(robots, flyers):
    """rho of the top level (a hand position task) is that of J_a A_a^-1 J_a^T, computed here from
    pinocchio alone, in both controllers and in every mode: the cascade solves in z = U_a x with
    A_a = U_a^T U_a, the controlled system's own Cholesky factor (also with twelve thrusters of rank
    6, whose internal thrusts must not enter the level's metric)."""
    rng = np.random.default_rng(29)
    worst = 0.0
    for robot, base in metric_cases(robots, flyers):
        data = robot.model.createData()
        for _ in range(3):
            q, v = random_state(robot, rng, base_speed=0.5)
            state = robot.state(q, v)
            frame = EE[robot.name]
            hand = PositionTask.from_state(state, frame, offset=rng.normal(scale=0.1, size=3), kp=30)
            stack = Stack([[hand], [PostureTask(random_posture(robot, rng), kp=5)]])
            pin.computeJointJacobians(robot.model, data, q)
            pin.updateFramePlacements(robot.model, data)
            J = pin.getFrameJacobian(robot.model, data, robot.model.getFrameId(frame),
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
            expected = rho_of(actuated_metric(robot, q, J, base))
            for cls in (QPController, AnalyticController):
                level = cls(robot, stack, base=base).solve(state).levels[0]
                assert level.rank == 3
                worst = max(worst, abs(level.ratio - expected) / expected)
    print(f"\nrho of the top level vs J_a A_a^-1 J_a^T (numpy), every mode: worst {worst:.2e} relative")
    assert worst < 1e-6, worst


@pytest.mark.parametrize("name", ["talos", "hextilt"])
def test_unbounded_box_agrees_with_analytic_inside_the_damping_band(robots, flyers, name):
    """A band of 0.5 (the largest allowed) puts most levels inside it (damped): with an unbounded six-axis base the cascade,
    damped in the full system's metric coordinates, still equals the analytic reference, damped in
    the metric A^-1, to 1e-6 relative, on random states with momentum."""
    robot = robots[name] if name in robots else flyers[name]
    rng = np.random.default_rng(31)
    box = WrenchBox()
    worst, damped = 0.0, 0
    for _ in range(6):
        q, v = random_state(robot, rng)
        stack = reach_stack(robot, q, v, rng)
        qp = QPController(robot, stack, base=box, band=0.5).solve(robot.state(q, v))
        an = AnalyticController(robot, stack, base=box, band=0.5).solve(robot.state(q, v))
        damped += sum(level.damping > 0 for level in an.levels)
        for a, c in zip(an.levels, qp.levels):
            assert c.ratio == pytest.approx(a.ratio, rel=1e-6) and c.damping == pytest.approx(a.damping, rel=1e-6, abs=1e-12)
        worst = max(worst, rel(np.concatenate([qp.base_wrench, qp.tau]), np.concatenate([an.base_wrench, an.tau])))
    print(f"\n{name}, band 0.5: {damped} damped levels, cascade vs analytic {worst:.2e} relative")
    assert damped >= 6 and worst < 1e-6, (damped, worst)


def test_redundant_thrusters_take_the_least_norm_allocation_within_bounds():
    """Twelve thrusters of rank 6 (space_grasp): the cascade's thrusts are, for the wrench it sends,
    the solution of  min ||u||^2  s.t.  B u = w,  u_min <= u <= u_max  (solved here by an independent
    QP, B from the thruster list), to 1e-6 relative; the bounds hold to 1e-12 and the command's
    RNEA is [B u; Gamma]."""
    import qpsolvers

    scenario = load_scenario("space_grasp")
    robot, base = scenario.robot, scenario.base
    B = allocation(base)
    data = robot.model.createData()
    rng = np.random.default_rng(37)
    worst, active = 0.0, 0
    for k in range(5):
        q, v = random_state(robot, rng, base_speed=0.2, joint_speed=0.5)
        stack = reach_stack(robot, q, v, rng)
        cmd = QPController(robot, stack, base=base).solve(robot.state(q, v))
        u = cmd.thrust
        assert np.all(u >= base.min_thrust - 1e-12) and np.all(u <= base.max_thrust + 1e-12)
        generalized = np.concatenate([cmd.base_wrench, cmd.tau])
        assert rel(pin.rnea(robot.model, data, q, v, cmd.qdd), generalized) < 1e-9
        # DAQP, an exact dual active-set method (a dependency of qpwbc's level-by-level backends, not of the core)
        oracle = qpsolvers.solve_qp(np.eye(len(u)), np.zeros(len(u)), A=B, b=cmd.base_wrench, lb=base.min_thrust,
                                    ub=base.max_thrust, solver="daqp")
        worst = max(worst, rel(u, oracle))
        active += cmd.base_active
    print(f"\nspace_grasp thrusters: {active} of 5 states on a bound, thrust vs least-norm QP {worst:.2e} relative")
    assert active >= 1 and worst < 1e-6, (active, worst)


def test_a_task_change_blends_the_base_command_within_its_bounds(flyers):
    """Hextilt with thrusters, the attitude level switched off over a 0.1 s ramp: during the ramp
    (0 < cmd.blend < 1) the sent thrusts stay inside their bounds (QP), the base wrench is B thrust,
    and rnea(q, v, qdd) is [w; Gamma] (the blend is convex and the dynamics affine), for both
    controllers, on the states of the analytic controller's closed loop through the ramp (the
    states need not be the QP's own: the claim holds at any state)."""
    from qpwbc.sim import integrate

    robot = flyers["hextilt"]
    base = hex_thrusters()
    B = allocation(base)
    data = robot.model.createData()
    dt = 0.005

    def scheduled_stack():
        stack = reach_stack(robot, robot.neutral(), np.zeros(robot.nv), np.random.default_rng(41))
        stack.deactivate("attitude", ramp=0.1, at=0.02)
        return stack

    driver = AnalyticController(robot, scheduled_stack(), base=base)
    q, v, states = robot.neutral(), np.zeros(robot.nv), []
    for k in range(40):
        states.append((q, v, k * dt))
        cmd = driver.solve(robot.state(q, v, k * dt))
        q, v = integrate(robot, q, v, cmd.tau, dt, wrench=cmd.base_wrench)
    for cls in (QPController, AnalyticController):
        controller = cls(robot, scheduled_stack(), base=base)
        blended = 0
        for q, v, t in states:
            cmd = controller.solve(robot.state(q, v, t))
            u, w = cmd.thrust, cmd.base_wrench
            blended += 0.0 < cmd.blend < 1.0
            if cls is QPController:
                assert np.all(u >= base.min_thrust - 1e-12) and np.all(u <= base.max_thrust + 1e-12)
            assert np.abs(w - B @ u).max() <= 1e-12 * (1 + np.abs(B) @ np.abs(u)).max()
            generalized = np.concatenate([w, cmd.tau])
            scale = max(np.linalg.norm(generalized), np.linalg.norm(pin.rnea(robot.model, data, q, v, 0 * v)))
            assert np.linalg.norm(pin.rnea(robot.model, data, q, v, cmd.qdd) - generalized) < 1e-9 * scale
        assert blended >= 15, blended


def test_aerial_reach_hovers_then_reaches_with_the_thrust_bounds_active_on_part_of_the_run():
    """tasks/aerial_reach.yaml closed loop (QP, RK4 plant): the gripper ends on its target (the pose
    pinocchio's forward kinematics gives at the final state against the initial pose plus the offset),
    the base holds its pose, every thrust stays in [u_min, u_max] to 1e-12 with w = B u (B written out
    from the file's thruster list), and a thrust bound is active on part of the run only: none while
    hovering, some at the start of the reach."""
    scenario = load_scenario("aerial_reach")
    robot, base = scenario.robot, scenario.base
    controller = QPController(robot, scenario.stack, scenario.constraints, base=base)
    log = simulate(robot, controller, scenario.q0, scenario.v0, scenario.dt, scenario.duration, progress=False,
                   substeps=scenario.substeps)
    model, data = robot.model, robot.model.createData()
    frame, base_frame = model.getFrameId(EE["hextilt"]), model.getFrameId("hextilt__base_link")
    pin.framesForwardKinematics(model, data, scenario.q0)
    target = data.oMf[frame].translation + np.array([0.15, 0.0, 0.15])
    base_start = data.oMf[base_frame].copy()
    pin.framesForwardKinematics(model, data, log.q[-1])
    assert np.linalg.norm(data.oMf[frame].translation - target) < 1e-4
    assert np.linalg.norm(pin.log6(base_start.inverse() * data.oMf[base_frame]).vector) < 1e-4
    thrust, wrench, active = log.arrays("thrust"), log.arrays("wrench"), np.asarray(log.base_active)
    assert np.all(thrust >= base.min_thrust - 1e-12) and np.all(thrust <= base.max_thrust + 1e-12)
    assert np.abs(wrench - thrust @ allocation(base).T).max() < 1e-12 * max(1.0, np.abs(wrench).max())
    hover = np.asarray(log.t) < 0.5
    assert not active[hover].any() and 0 < active[~hover].sum() < 0.2 * (~hover).sum(), active.sum()
