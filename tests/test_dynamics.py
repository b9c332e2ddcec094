"""The free-floating reduction (docs/theory.md sections 1-2) against pinocchio, computed independently.

Every reference value comes from pinocchio on a fresh ``Data`` (ABA, RNEA, CRBA, frame and CoM
Jacobians) or from plain linear algebra on the full inertia, never from ``State`` itself.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings, strategies as st

from conftest import FRAMES, ROBOT_NAMES, random_state
from qpwbc import QpwbcError, Robot, load_scenario

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)
PROPERTY = settings(max_examples=10, deadline=None)
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def rel(a, b) -> float:
    """``|a - b| / max(|b|, 1e-12)``."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-12))


def full_inertia(model, q) -> np.ndarray:
    M = pin.crba(model, model.createData(), q)
    return np.triu(M) + np.triu(M, 1).T


def sampled_state(robot, seed, momentum=True):
    """``(robot, rng, q, v, robot.state(q, v))`` for one hypothesis seed; ``rng`` goes on for further draws."""
    rng = np.random.default_rng(seed)
    q, v = random_state(robot, rng, momentum=momentum)
    return robot, rng, q, v, robot.state(q, v)


@pytest.fixture(scope="session")
def gravity_robots():
    """Both robots with gravity on (the reduction must hold for any ``h``)."""
    return {name: Robot.load(name, gravity=True) for name in ROBOT_NAMES}


def pick(robots, gravity_robots, name, gravity):
    return (gravity_robots if gravity else robots)[name]


@pytest.mark.parametrize("gravity", [False, True], ids=["free", "gravity"])
@pytest.mark.parametrize("name", ROBOT_NAMES)
@PROPERTY
@given(seed=SEEDS)
def test_joint_acceleration_matches_aba_and_rnea(robots, gravity_robots, name, gravity, seed):
    """``qdd(Gamma)`` equals ABA with ``tau = S^T Gamma``; RNEA of it gives a zero base wrench and ``Gamma``."""
    robot = pick(robots, gravity_robots, name, gravity)
    rng = np.random.default_rng(seed)
    q, v = random_state(robot, rng)
    gamma = 10.0 * rng.normal(size=robot.n)
    state = robot.state(q, v)
    qdd = state.joint_acceleration(gamma)

    model = robot.model
    qdd_aba = pin.aba(model, model.createData(), q, v, np.concatenate([np.zeros(6), gamma]))
    assert rel(qdd, qdd_aba) < 1e-9

    tau = pin.rnea(model, model.createData(), q, v, qdd)
    scale = np.linalg.norm(gamma) + np.linalg.norm(pin.rnea(model, model.createData(), q, v, np.zeros(model.nv)))
    assert np.linalg.norm(tau[:6]) < 1e-9 * scale
    assert np.linalg.norm(tau[6:] - gamma) < 1e-9 * scale


@pytest.mark.parametrize("name", ROBOT_NAMES)
@PROPERTY
@given(seed=SEEDS)
def test_inertia_and_nonlinear_effects_match_pinocchio(robots, name, seed):
    """``A`` (symmetric) is CRBA, ``h`` is ``rnea(q, v, 0)``; ``A*`` is ``(S A^-1 S^T)^-1``."""
    robot, rng, q, v, state = sampled_state(robots[name], seed)
    model = robot.model
    A = full_inertia(model, q)
    assert rel(state.A, A) < 1e-12
    h = pin.rnea(model, model.createData(), q, v, np.zeros(model.nv))
    assert rel(state.h, h) < 1e-10
    # A* as the inverse of the joint block of A^-1 (a second formula for the Schur complement)
    A_star = np.linalg.inv(np.linalg.inv(A)[6:, 6:])
    assert rel(state.A_star, A_star) < 1e-8
    # h* = Sbar^T h with Sbar = A^-1 S^T A*: the dynamically consistent generalised inverse of S
    S = np.hstack([np.zeros((robot.n, 6)), np.eye(robot.n)])
    Sbar = np.linalg.solve(A, S.T) @ A_star
    assert rel(state.Sbar, Sbar) < 1e-8
    assert rel(state.h_star, Sbar.T @ h) < 1e-8


@pytest.mark.parametrize("name", ROBOT_NAMES)
@PROPERTY
@given(seed=SEEDS)
def test_projection_identities(robots, name, seed):
    """``S Sbar = I``, ``Sbar^T A Sbar = A*`` (with ``A`` from CRBA), ``A*`` symmetric positive definite."""
    robot, rng, q, v, state = sampled_state(robots[name], seed)
    n = robot.n
    S = np.hstack([np.zeros((n, 6)), np.eye(n)])
    assert np.allclose(S @ state.Sbar, np.eye(n), atol=1e-12)
    A = full_inertia(robot.model, q)
    assert rel(state.Sbar.T @ A @ state.Sbar, state.A_star) < 1e-9
    # the base rows of A Sbar vanish: a joint motion along Sbar needs no base wrench
    assert np.linalg.norm((A @ state.Sbar)[:6]) < 1e-9 * np.linalg.norm(A)
    assert np.allclose(state.A_star, state.A_star.T, atol=0)
    assert np.linalg.eigvalsh(state.A_star).min() > 0


@pytest.mark.parametrize("name", ROBOT_NAMES)
@PROPERTY
@given(seed=SEEDS)
def test_generalised_jacobian_velocity(robots, name, seed):
    """``J* qd_r + J_b A_bb^-1 p_b = J v`` for a hand frame Jacobian, any momentum (docs/theory.md section 2)."""
    robot, rng, q, v, state = sampled_state(robots[name], seed)
    model, data = robot.model, robot.model.createData()
    A = full_inertia(model, q)
    p_b = A[:6] @ v
    assert rel(state.base_momentum, p_b) < 1e-12
    assert np.linalg.norm(p_b) > 1e-3  # the helper really gives non-zero momentum
    frame = model.getFrameId(FRAMES[name][0])
    J = pin.computeFrameJacobian(model, data, q, frame, LWA)
    J_star, _ = state.reduce(J, np.zeros(6))
    xd = J_star @ v[6:] + J[:, :6] @ np.linalg.solve(A[:6, :6], state.base_momentum)
    assert rel(xd, J @ v) < 1e-9
    # and the frame velocity pinocchio reports is J v
    pin.forwardKinematics(model, data, q, v)
    assert rel(J @ v, pin.getFrameVelocity(model, data, frame, LWA).vector) < 1e-10


@pytest.mark.parametrize("name", ROBOT_NAMES)
@PROPERTY
@given(seed=SEEDS)
def test_zero_momentum_generalised_jacobian(robots, name, seed):
    """With zero momentum (``momentum=False``) the base term vanishes: ``J* qd_r = J v``."""
    robot, rng, q, v, state = sampled_state(robots[name], seed, momentum=False)
    model, data = robot.model, robot.model.createData()
    assert np.linalg.norm(state.base_momentum) < 1e-10 * np.linalg.norm(state.A) * np.linalg.norm(v)
    pin.computeCentroidalMomentum(model, data, q, v)
    assert np.linalg.norm(data.hg.vector) < 1e-9 * np.linalg.norm(v)
    J = pin.computeFrameJacobian(model, data, q, model.getFrameId(FRAMES[name][0]), LWA)
    J_star, _ = state.reduce(J, np.zeros(6))
    assert rel(J_star @ v[6:], J @ v) < 1e-9


@pytest.mark.parametrize("name", ROBOT_NAMES)
@PROPERTY
@given(seed=SEEDS)
def test_reduced_task_acceleration(robots, name, seed):
    """``xdd = J* A*^-1 Gamma + d`` equals ``J qdd + Jdot v`` with ``qdd`` from ABA."""
    robot, rng, q, v, state = sampled_state(robots[name], seed)
    model, data = robot.model, robot.model.createData()
    frame = model.getFrameId(FRAMES[name][1])
    gamma = 5.0 * rng.normal(size=robot.n)
    qdd = pin.aba(model, data, q, v, np.concatenate([np.zeros(6), gamma]))
    pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
    drift = pin.getFrameClassicalAcceleration(model, data, frame, LWA).vector
    J = pin.computeFrameJacobian(model, data, q, frame, LWA)
    J_star, d = state.reduce(J, drift)
    xdd = J_star @ state.solve_star(gamma) + d
    assert rel(xdd, J @ qdd + drift) < 1e-9


@pytest.mark.parametrize("name", ROBOT_NAMES)
@PROPERTY
@given(seed=SEEDS)
def test_com_is_not_controllable(robots, name, seed):
    """``J_com Sbar = 0``: the CoM velocity is the linear momentum over the mass."""
    robot, rng, q, v, state = sampled_state(robots[name], seed)
    model = robot.model
    J_com = pin.jacobianCenterOfMass(model, model.createData(), q)
    assert np.linalg.norm(J_com @ state.Sbar) < 1e-10 * np.linalg.norm(J_com)
    # the state's own CoM Jacobian is the same matrix
    assert rel(state.com_jacobian(), J_com) < 1e-12
    # the CoM velocity is the linear momentum over the mass
    data = model.createData()
    pin.centerOfMass(model, data, q, v)
    mass = sum(inertia.mass for inertia in model.inertias)
    assert rel(J_com @ v, data.vcom[0]) < 1e-10
    assert rel(mass * J_com @ v, state.centroidal_momentum.linear) < 1e-10


@pytest.mark.parametrize("name", ROBOT_NAMES)
@PROPERTY
@given(seed=SEEDS)
def test_gravity_needs_no_joint_torque(gravity_robots, name, seed):
    """In uniform gravity ``h*(q, 0) = 0`` (docs/theory.md section 1): with ``Gamma = 0`` pinocchio's ABA
    gives ``qdd_r = 0`` and a base in free fall (``-9.81`` m/s^2 along world z at every body)."""
    robot = gravity_robots[name]
    rng = np.random.default_rng(seed)
    q, _ = random_state(robot, rng)
    v = np.zeros(robot.nv)
    state = robot.state(q, v)
    assert np.linalg.norm(state.h) > 1.0  # gravity is really on
    assert np.linalg.norm(state.h_star) < 1e-9 * np.linalg.norm(state.h)
    model, data = robot.model, robot.model.createData()
    qdd = pin.aba(model, data, q, v, np.zeros(model.nv))
    assert np.linalg.norm(qdd[6:]) < 1e-9
    assert rel(state.joint_acceleration(np.zeros(robot.n)), qdd) < 1e-9
    pin.centerOfMass(model, data, q, v, qdd)
    assert rel(data.acom[0], np.array([0.0, 0.0, -9.81])) < 1e-9


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_state_survives_a_second_state(robots, name):
    """A ``State`` must keep describing its own ``(q, v)`` after another state of the same robot
    is built: its frame Jacobian, placement and drift must stay pinocchio's at its own ``q``.

    Known bug (fails at the time of writing): ``State`` reads kinematics lazily from the shared
    ``robot.data``, which the next ``robot.state(...)`` overwrites, so the first state silently
    mixes its own ``A, h`` with the second state's Jacobians.
    """
    robot = robots[name]
    rng = np.random.default_rng(11)
    q1, v1 = random_state(robot, rng)
    q2, v2 = random_state(robot, rng)
    model, data = robot.model, robot.model.createData()
    frame = model.getFrameId(FRAMES[name][0])
    J1 = pin.computeFrameJacobian(model, data, q1, frame, LWA)
    pin.forwardKinematics(model, data, q1, v1, np.zeros(model.nv))
    pin.updateFramePlacements(model, data)
    placement1 = data.oMf[frame].copy()
    drift1 = pin.getFrameClassicalAcceleration(model, data, frame, LWA).vector
    state1 = robot.state(q1, v1)
    robot.state(q2, v2)
    assert rel(state1.frame_jacobian(frame), J1) < 1e-12
    assert rel(state1.frame_placement(frame).translation, placement1.translation) < 1e-12
    assert rel(state1.frame_drift(frame), drift1) < 1e-12


def valid_state(robot):
    q, v = random_state(robot, np.random.default_rng(0))
    return q, v


@pytest.mark.parametrize("name", ROBOT_NAMES)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_configuration_raises(robots, name, bad):
    robot = robots[name]
    q, v = valid_state(robot)
    for index in (0, 9):  # a base coordinate and a joint coordinate
        q_bad = q.copy()
        q_bad[index] = bad
        with pytest.raises(QpwbcError):
            robot.state(q_bad, v)
        v_bad = v.copy()
        v_bad[index] = bad
        with pytest.raises(QpwbcError):
            robot.state(q, v_bad)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_unnormalised_quaternion_raises(robots, name):
    robot = robots[name]
    q, v = valid_state(robot)
    for factor in (1.01, 0.5, 0.0):
        q_bad = q.copy()
        q_bad[3:7] *= factor
        with pytest.raises(QpwbcError):
            robot.state(q_bad, v)
    robot.state(q, v)  # the unit quaternion itself is accepted


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_wrong_sizes_raise(robots, name):
    robot = robots[name]
    q, v = valid_state(robot)
    with pytest.raises(QpwbcError):
        robot.state(q[:-1], v)
    with pytest.raises(QpwbcError):
        robot.state(q, np.append(v, 0.0))



@pytest.mark.parametrize("name", ROBOT_NAMES)
@pytest.mark.parametrize("kind", ["list", "float32", "strided", "read-only", "2-D"])
def test_a_configuration_that_is_not_two_float64_vectors_is_converted_or_refused(robots, name, kind):
    """Float64 vectors go to the core as they are; anything else is converted first (to the same
    state: CRBA and RNEA of pinocchio on the float64 values), and a wrong shape still gets the
    located error."""
    robot = robots[name]
    q, v = valid_state(robot)
    if kind == "float32":   # q stays float64: a float32 quaternion is not of unit norm to 1e-6
        q_in, v_in = q, v.astype(np.float32)
        v = v_in.astype(float)
    elif kind == "list":
        q_in, v_in = list(q), list(v)
    elif kind == "strided":   # views with a stride of two elements
        q_in, v_in = np.repeat(q, 2)[::2], np.repeat(v, 2)[::2]
    elif kind == "read-only":
        q_in, v_in = q.copy(), v.copy()
        q_in.flags.writeable = v_in.flags.writeable = False
    else:
        with pytest.raises(QpwbcError, match="q: expected a 1-D array"):
            robot.state(q.reshape(-1, 1), v)
        return
    state = robot.state(q_in, v_in)
    assert isinstance(state.q, np.ndarray) and state.q.dtype == np.float64 and state.v.dtype == np.float64
    assert np.array_equal(state.q, q) and np.array_equal(state.v, v)
    model = robot.model
    assert rel(state.A, full_inertia(model, q)) < 1e-12
    assert rel(state.h, pin.rnea(model, model.createData(), q, v, np.zeros(model.nv))) < 1e-10

def test_a_free_floating_step_counts_the_reduction_in_the_states_factorisation():
    """Without contacts the controller that first needs the reduction makes it; its command reports it
    in the state's factorisation stage (not in its tasks); a second controller finds it made, and its
    command counts only the state's own stages."""
    scenario = load_scenario("bench_talos")
    state = scenario.robot.state(scenario.q0, scenario.v0)
    state_only = state.timings["factorisation"]   # no reduction made yet
    first = scenario.controller("qp").solve(state)
    made = state.timings["factorisation"]
    assert made > state_only
    assert first.timings["factorisation"] == pytest.approx(made, rel=1e-12)
    second = scenario.controller("analytic").solve(state)
    assert second.timings["factorisation"] == pytest.approx(state_only, rel=1e-12)
    assert first.timings["dynamics"] - state.clock.dynamics == pytest.approx(made - state_only, rel=1e-9)


@pytest.mark.parametrize("controller, ramp", [("analytic", False), ("qp", False), ("daqp", False),
                                              ("analytic", True), ("qp", True)])
def test_a_command_lets_go_of_its_state_once_its_reports_are_read(sample_humanoid, controller, ramp):
    """A state holds a pooled workspace (its own pinocchio Data): a command kept after its reports
    were read must not keep it, whichever controller, backend or ramp made the command."""
    import gc
    import weakref

    from qpwbc import AnalyticController, JointPositionLimits, PositionTask, PostureTask, QPController, Stack

    robot = sample_humanoid
    q, v = random_state(robot, np.random.default_rng(5))
    hand = PositionTask(FRAMES["sample_humanoid"][0], robot.state(q, v).frame_placement(
        robot.frame_id(FRAMES["sample_humanoid"][0])).translation + 0.05)
    stack = Stack([hand, PostureTask(np.zeros(robot.n))])
    limits = [JointPositionLimits(robot, dt=1e-3)]
    make = {"analytic": lambda: AnalyticController(robot, stack, limits),
            "qp": lambda: QPController(robot, stack, limits),
            "daqp": lambda: QPController(robot, stack, limits, solver="daqp")}[controller]
    ctrl = make()
    ctrl.solve(robot.state(q, v, 0.0))
    if ramp:
        stack.deactivate(hand.name, ramp=0.2)
        ctrl.solve(robot.state(q, v, 0.0))   # the ramp starts here
    state = robot.state(q, v, 0.1)
    cmd = ctrl.solve(state)
    assert cmd.blend == (0.5 if ramp else 1.0)
    alive = weakref.ref(state)
    cmd.levels, cmd.constraints, cmd.timings
    del state
    gc.collect()
    assert alive() is None
