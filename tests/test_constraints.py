"""Hard constraints of the QP cascade (docs/theory.md sections 5-6), checked without trusting them.

Every bound is checked on quantities the test computes itself: the joint accelerations a torque
produces come from pinocchio's ABA (or RNEA for the converse), the next-step velocity and
position from ``qd + dt qdd`` and ``q + dt qd + dt^2 qdd / 2``, the limits from the model
(``robot.tau_max``, ``qd_max``, ``q_min``, ``q_max``), the reachable joint-acceleration range
under a torque box from ``scipy.optimize.linprog`` on ``A*`` and ``h*`` rebuilt from ``crba``.

Measured (this machine):

- inactive constraints: QP vs analytic torques agree to 2.4e-13 relative (Talos), 4e-14 (sample
  humanoid), with no QP call;
- torque bounds: ``|tau| <= tau_max`` exactly (asserted to ``TORQUE_TOL``, issue 10's 1e-12): the
  cascade puts a torque that rounding left outside its box (up to 1.2e-10 relative before) onto its
  bound and recomputes qdd from the torques sent; base wrench ``|rnea[:6]| <= 2e-12`` when saturated;
- position limit, closed loop (RK4 plant): the elbow stops 1.8e-7 rad inside ``q_max`` and never
  crosses it (largest ``q - q_max`` = -1.4e-7 rad);
- velocity limit, closed loop: ``|qd| - 0.5 <= 4e-13`` rad/s with the semi-implicit Euler plant
  (which realises ``qd + dt qdd`` exactly); with the RK4 plant under zero-order-hold torques the
  joint acceleration varies inside a step and the bound is exceeded by 4.8e-5 rad/s at the step
  where it first becomes active (a modelling gap of the one-step constraint, not a solver error);
- next-step inequalities on 8 random near-limit states per robot: largest excess 3e-12, with
  179 (Talos) / 141 (sample humanoid) velocity and 38 / 30 viability bounds active;
- out-of-limit start (elbow 0.05 rad past ``q_max`` moving out at 1 rad/s, 20 % torques):
  back inside after 10 steps (bang-bang estimate at the LP's deceleration: 8.8 steps);
- least violation: the velocity violation equals the LP optimum to 6e-10 relative.

The BLAS of scipy is limited to one thread for this module: on a 2-core machine shared with
another process, OpenBLAS threads make each ``cho_solve`` of ``State`` take 10-25 ms instead of
0.05 ms (the file takes minutes instead of seconds).
"""
from __future__ import annotations

import ctypes
import re

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import linprog

from conftest import FRAMES, ROBOT_NAMES, position_rows, random_posture, random_state
from qpwbc import (AnalyticController, FrameTask, JointPositionLimits, JointTask, JointVelocityLimits,
                   PositionTask, PostureTask, QPController, Stack, TorqueLimits)
from qpwbc.sim import integrate, simulate


DT = 0.002
ELBOW = "arm_right_4_joint"   # Talos right elbow, range [-2.356, 0] rad, 17.86 N m, 4.58 rad/s
TOL = 1e-6
TORQUE_TOL = 1e-12            # |tau_i| <= tau_max_i (1 + TORQUE_TOL) on every path of the core's cascade
RECOVERY_STEPS = {0.2: 10}    # measured: steps until the elbow is back inside q_max, per torque scale


# --- helpers: everything here uses pinocchio and numpy only ----------------------------------------

def _openblas_thread_controls():
    """``(get, set)`` of every OpenBLAS loaded in this process (numpy's and scipy's wheels)."""
    try:
        with open("/proc/self/maps") as maps:
            paths = sorted(set(re.findall(r"(/\S*openblas\S*\.so\S*)", maps.read())))
    except OSError:
        return []
    controls = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("", "64_"):
            get = getattr(lib, "scipy_openblas_get_num_threads" + suffix, None)
            set_ = getattr(lib, "scipy_openblas_set_num_threads" + suffix, None)
            if get is not None and set_ is not None:
                controls.append((get, set_))
                break
    return controls


@pytest.fixture(scope="module", autouse=True)
def single_threaded_blas():
    """One BLAS thread while this module runs (see the module docstring), restored afterwards."""
    import scipy.linalg  # noqa: F401  (load scipy's OpenBLAS so that it is found)

    controls = _openblas_thread_controls()
    previous = [get() for get, _ in controls]
    for _, set_ in controls:
        set_(1)
    yield
    for (_, set_), count in zip(controls, previous):
        set_(count)


def joints_q(robot, q) -> np.ndarray:
    return q[np.asarray(robot.joint_q_index)]


def talos_home(robot) -> np.ndarray:
    """Talos with bent arms and knees, every joint strictly inside its range (0.26 rad or more)."""
    q = robot.neutral()
    for joint, value in {"arm_right_2_joint": -0.3, "arm_right_4_joint": -1.2, "arm_left_2_joint": 0.3,
                         "arm_left_4_joint": -1.2, "leg_left_4_joint": 0.3, "leg_right_4_joint": 0.3,
                         "gripper_left_joint": -0.5, "gripper_right_joint": -0.5}.items():
        q[robot.joint_q_index[robot.joint_index(joint)]] = value
    qr = joints_q(robot, q)
    assert np.all(qr > robot.q_min + 0.2) and np.all(qr < robot.q_max - 0.2)
    return q


def aba_qdd(robot, q, v, tau) -> np.ndarray:
    """Accelerations the joint torques produce (base unactuated), from pinocchio's ABA."""
    model = robot.model
    return pin.aba(model, model.createData(), q, v, np.concatenate([np.zeros(6), tau]))


def rnea(robot, q, v, qdd) -> np.ndarray:
    model = robot.model
    return pin.rnea(model, model.createData(), q, v, qdd)


def reduced_dynamics(robot, q, v):
    """``(A*, h*)`` from pinocchio's ``crba`` and ``rnea`` (Schur complement of the base block)."""
    model = robot.model
    M = pin.crba(model, model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.rnea(model, model.createData(), q, v, np.zeros(model.nv))
    M_bb, M_br, M_rr = M[:6, :6], M[:6, 6:], M[6:, 6:]
    A_star = M_rr - M_br.T @ np.linalg.solve(M_bb, M_br)
    h_star = h[6:] - M_br.T @ np.linalg.solve(M_bb, h[:6])
    return 0.5 * (A_star + A_star.T), h_star


def reachable_acceleration(robot, q, v, joint: int, tau_max: np.ndarray) -> tuple[float, float, np.ndarray]:
    """``(min, max, argmin tau)`` of joint ``joint``'s ``qdd_r = (A*^-1 (tau - h*))_i`` over ``|tau| <= tau_max``.

    Solved as two LPs (``linprog``, HiGHS) and cross-checked with the closed form of a linear
    function over a box, ``-(A*^-1 h*)_i -+ sum_k |w_k| tau_max_k``.
    """
    A_star, h_star = reduced_dynamics(robot, q, v)
    w = np.linalg.solve(A_star, np.eye(robot.n)[joint])       # row i of A*^-1 (A* symmetric)
    offset = w @ h_star
    box = list(zip(-tau_max, tau_max))
    low = linprog(w, bounds=box, method="highs")
    high = linprog(-w, bounds=box, method="highs")
    assert low.status == 0 and high.status == 0
    a_min, a_max = low.fun - offset, -high.fun - offset
    spread = np.abs(w) @ tau_max
    assert a_min == pytest.approx(-spread - offset, rel=1e-9, abs=1e-9)
    assert a_max == pytest.approx(spread - offset, rel=1e-9, abs=1e-9)
    return a_min, a_max, low.x


def next_step(robot, q, v, qdd, dt):
    """``(q_next, qd_next)`` of the actuated joints under constant ``qdd`` over ``dt``."""
    qr, qd, a = joints_q(robot, q), v[6:], qdd[6:]
    return qr + dt * qd + 0.5 * dt * dt * a, qd + dt * a


def viability_excess(q_next, qd_next, q_min, q_max, qdd_max):
    """``qd_next^2 - 2 qdd_max (q_max - q_next)`` when moving up, mirrored when moving down (<= 0: viable)."""
    up = qd_next ** 2 - 2 * qdd_max * (q_max - q_next)
    down = qd_next ** 2 - 2 * qdd_max * (q_next - q_min)
    return np.where(qd_next > 0, up, np.where(qd_next < 0, down, -np.inf))


def placement(robot, q, frame: str) -> pin.SE3:
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId(frame)].copy()


def report(cmd, name: str):
    (found,) = [c for c in cmd.constraints if c.name == name]
    return found


def rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


# --- 1. inactive constraints change nothing --------------------------------------------------------

@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_inactive_constraints_leave_the_analytic_command(robots, name):
    """All three constraint types, wide enough on these states: the QP torques are the analytic ones.

    The states are random (non-zero momentum) with every joint in the middle half of its range
    and joint speeds around 0.1 rad/s; torque and velocity limits are scaled by 100. That the
    analytic command is strictly inside every bound is verified independently first (ABA
    accelerations, next-step position, velocity and viability), then the QP must reproduce it.
    """
    robot = robots[name]
    assert np.all(np.isfinite(robot.q_min)) and np.all(np.isfinite(robot.q_max))   # both robots: finite ranges
    right, left, _ = FRAMES[name]
    q_mid, half = 0.5 * (robot.q_min + robot.q_max), 0.5 * (robot.q_max - robot.q_min)
    qdd_max = 50.0
    worst = 0.0
    for seed in range(6):
        rng = np.random.default_rng(1000 + seed)
        q, v = random_state(robot, rng, momentum=True, joint_speed=0.1, base_speed=0.3)
        idx = np.asarray(robot.joint_q_index)
        q[idx] = q_mid + 0.5 * (q[idx] - q_mid)                      # middle half of each range
        p_r, p_l = placement(robot, q, right), placement(robot, q, left)
        target = pin.SE3(pin.exp3(0.2 * rng.normal(size=3)) @ p_r.rotation, p_r.translation + 0.05 * rng.normal(size=3))
        stack = Stack([FrameTask(right, target, kp=30.0),
                       PositionTask(left, p_l.translation + 0.05 * rng.normal(size=3), kp=30.0),
                       PostureTask(q_mid + 0.5 * half * rng.uniform(-1, 1, robot.n), kp=5.0)])
        constraints = [TorqueLimits(robot, scale=100.0), JointVelocityLimits(robot, DT, scale=100.0),
                       JointPositionLimits(robot, DT, qdd_max=qdd_max)]
        state = robot.state(q, v)
        analytic = AnalyticController(robot, stack, constraints).solve(state)
        cmd = QPController(robot, stack, constraints=constraints).solve(state)

        # independent: the analytic command is strictly inside every bound
        qdd = aba_qdd(robot, q, v, analytic.tau)
        np.testing.assert_allclose(qdd, analytic.qdd, rtol=1e-8, atol=1e-8)
        q_next, qd_next = next_step(robot, q, v, qdd, DT)
        assert np.all(np.abs(analytic.tau) < 0.5 * 100.0 * robot.tau_max)
        assert np.all(np.abs(qd_next) < 0.5 * 100.0 * robot.qd_max)
        assert np.all(q_next > robot.q_min + 0.1 * half) and np.all(q_next < robot.q_max - 0.1 * half)
        assert np.all(viability_excess(q_next, qd_next, robot.q_min, robot.q_max, qdd_max) < 0)

        worst = max(worst, rel(cmd.tau, analytic.tau))
        assert rel(cmd.tau, analytic.tau) < TOL
        assert not any(level.qp or level.limited for level in cmd.levels)
        for c in (*cmd.constraints, *analytic.constraints):
            assert not c.active and not c.violated and c.violation == 0.0 and c.joints == [], c
        assert [c.name for c in cmd.constraints] == ["torque_limits", "joint_velocity_limits",
                                                     "joint_position_limits"]
    print(f"\n{name}: inactive constraints, worst |tau_qp - tau_analytic| / |tau_analytic| = {worst:.2g}")


# --- 2. torque bounds ---------------------------------------------------------------------------

TORQUE_SCALE = 0.1


def check_saturated_command(robot, q, v, cmd, tau_max):
    """Bounds hold, some bound is reached, and the command is a free-floating motion (RNEA, ABA)."""
    ratio = np.abs(cmd.tau) / tau_max
    assert np.all(np.isfinite(cmd.tau)) and np.all(np.isfinite(cmd.qdd))
    assert np.all(ratio <= 1 + TORQUE_TOL), ratio.max()
    assert ratio.max() >= 1 - TOL
    wrench = rnea(robot, q, v, cmd.qdd)
    scale = 1.0 + np.abs(wrench).max()
    assert np.abs(wrench[:6]).max() <= 1e-9 * scale                      # base wrench zero when saturated
    np.testing.assert_allclose(wrench[6:], cmd.tau, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(aba_qdd(robot, q, v, cmd.tau), cmd.qdd, rtol=0, atol=1e-8 * (1 + np.abs(cmd.qdd).max()))
    return float(ratio.max() - 1), float(np.abs(wrench[:6]).max())


def test_torque_limits_hold_on_a_far_reach(talos):
    """A far, stiff reach at 10 % of the effort limits: the analytic torques break the box, the QP's stay in it."""
    robot = talos
    rng = np.random.default_rng(3)
    q = talos_home(robot)
    v = np.concatenate([0.2 * rng.normal(size=6), 0.2 * rng.normal(size=robot.n)])
    right = FRAMES["talos"][0]
    p = placement(robot, q, right).translation
    stack = Stack([PositionTask(right, p + [0.6, -0.3, 0.6], kp=400.0), PostureTask(joints_q(robot, q), kp=10.0)])
    limits = TorqueLimits(robot, scale=TORQUE_SCALE)
    tau_max = TORQUE_SCALE * robot.tau_max
    state = robot.state(q, v)
    cmd = QPController(robot, stack, constraints=[limits]).solve(state)
    analytic = AnalyticController(robot, stack, constraints=[limits]).solve(state)

    excess, wrench = check_saturated_command(robot, q, v, cmd, tau_max)
    over = np.abs(analytic.tau) - tau_max
    assert over.max() > 0.5 * tau_max.max()                               # the analytic command is far outside
    a_report, q_report = report(analytic, "torque_limits"), report(cmd, "torque_limits")
    assert a_report.violated and a_report.violation == pytest.approx(over.max(), rel=1e-9)
    assert a_report.joints == [robot.joint_names[i] for i in np.flatnonzero(over > TOL)]
    assert q_report.active and not q_report.violated and q_report.violation <= TOL * tau_max.min()
    saturated = np.flatnonzero(np.abs(cmd.tau) >= tau_max * (1 - 1e-6))
    assert set(robot.joint_names[i] for i in saturated) <= set(q_report.joints)
    assert cmd.levels[0].qp and cmd.levels[0].limited
    print(f"\nfar reach: largest |tau| / tau_max - 1 = {excess:.2g}, |rnea[:6]| = {wrench:.2g}, "
          f"analytic up to {np.max(np.abs(analytic.tau) / tau_max):.3g} x tau_max")


def test_top_task_exact_while_posture_saturates(talos):
    """A mild hand task above a very stiff posture: the posture saturates the torques (limited), the
    hand task is met exactly, checked as ``J qdd + Jdot v = kp e - kd J v`` from pinocchio."""
    robot = talos
    rng = np.random.default_rng(11)
    q = talos_home(robot)
    v = np.concatenate([0.1 * rng.normal(size=6), 0.1 * rng.normal(size=robot.n)])
    right = FRAMES["talos"][0]
    kp = 1.0
    J, drift, p, xd = position_rows(robot, q, v, right)
    target = p + [0.02, 0.0, 0.01]
    stack = Stack([PositionTask(right, target, kp=kp), PostureTask(random_posture(robot, rng), kp=1000.0)])
    tau_max = TORQUE_SCALE * robot.tau_max
    constraints = [TorqueLimits(robot, scale=TORQUE_SCALE)]
    state = robot.state(q, v)
    cmd = QPController(robot, stack, constraints=constraints).solve(state)
    analytic = AnalyticController(robot, stack, constraints=constraints).solve(state)

    excess, wrench = check_saturated_command(robot, q, v, cmd, tau_max)
    assert report(analytic, "torque_limits").violated
    acc = kp * (target - p) - 2.0 * np.sqrt(kp) * xd
    achieved = J @ aba_qdd(robot, q, v, cmd.tau) + drift
    assert np.linalg.norm(achieved - acc) <= 1e-8 * (1 + np.linalg.norm(acc))
    hand, posture = cmd.levels
    assert hand.feasible and not hand.limited and hand.residual < 1e-8
    assert posture.qp and posture.limited and posture.residual > 1.0
    # the analytic command meets the posture better, but only by breaking the box
    assert analytic.levels[1].residual < posture.residual
    print(f"\nsaturated posture: largest |tau| / tau_max - 1 = {excess:.2g}, |rnea[:6]| = {wrench:.2g}, "
          f"hand residual {hand.residual:.2g}, posture residual {posture.residual:.3g}")


# --- 3. position and velocity limits in closed loop ---------------------------------------------------

def elbow_start(robot):
    q = talos_home(robot)
    q[robot.joint_q_index[robot.joint_index(ELBOW)]] = -0.6
    return q


def test_position_limit_stops_the_elbow_in_closed_loop(talos):
    """A stiff joint task drives the elbow towards +0.5 rad, past ``q_max = 0``; 300 steps of 2 ms (RK4)."""
    robot = talos
    i = robot.joint_index(ELBOW)
    iq = robot.joint_q_index[i]
    q0 = elbow_start(robot)
    stack = Stack([JointTask([ELBOW], [0.5], kp=400.0), PostureTask(joints_q(robot, q0), kp=10.0)])
    ctrl = QPController(robot, stack, constraints=[JointPositionLimits(robot, DT), TorqueLimits(robot)])
    log = simulate(robot, ctrl, q0, np.zeros(robot.nv), DT, 300 * DT, progress=False)
    elbow = log.arrays("q")[:, iq]
    tau = log.arrays("tau")
    excess = elbow - robot.q_max[i]
    assert np.all(np.isfinite(tau))
    assert excess.max() <= TOL, excess.max()
    assert -excess[-1] < 1e-4                                           # it ends at the limit
    assert np.all(np.abs(tau) <= robot.tau_max * (1 + TORQUE_TOL))
    assert log.arrays("v")[:, 6 + i].max() > 2.0                       # it did come in fast
    assert any(report_step[0].active for report_step in log.constraints)
    assert not any(report_step[0].violated for report_step in log.constraints)
    print(f"\nposition limit: largest q - q_max = {excess.max():.2g} rad, final {excess[-1]:.2g} rad, "
          f"largest |tau| / tau_max - 1 = {np.max(np.abs(tau) / robot.tau_max) - 1:.2g}")


def test_velocity_limit_holds_in_closed_loop(talos):
    """The same push with a 0.5 rad/s limit on the elbow (plus position and torque limits).

    Stepped by hand with the semi-implicit Euler plant, whose ``qd_next = qd + dt qdd`` is the
    constraint's own model: ``|qd| <= 0.5`` to 1e-6 at every one of 300 steps. With the RK4 plant
    (zero-order-hold torques, the acceleration drifts inside a step) the excess is bounded by
    1e-4 rad/s (measured 4.8e-5, at the step where the bound first becomes active).
    """
    robot = talos
    i = robot.joint_index(ELBOW)
    limit = 0.5
    q0 = elbow_start(robot)
    stack = Stack([JointTask([ELBOW], [0.5], kp=100.0), PostureTask(joints_q(robot, q0), kp=10.0)])
    constraints = [JointVelocityLimits(robot, DT, overrides={ELBOW: limit}), JointPositionLimits(robot, DT),
                   TorqueLimits(robot)]
    worst = {}
    for integrator, steps in (("euler", 300), ("rk4", 60)):
        ctrl = QPController(robot, stack, constraints=constraints)
        q, v = q0.copy(), np.zeros(robot.nv)
        speeds = []
        for _ in range(steps):
            cmd = ctrl.solve(robot.state(q, v))
            assert np.all(np.isfinite(cmd.tau)) and np.all(np.abs(cmd.tau) <= robot.tau_max * (1 + TORQUE_TOL))
            q, v = integrate(robot, q, v, cmd.tau, DT, integrator)
            speeds.append(v[6 + i])
        speeds = np.abs(speeds)
        worst[integrator] = speeds.max() - limit
        assert speeds.max() > limit - 1e-3                               # the limit is reached
        assert speeds[-1] == pytest.approx(limit, abs=1e-3)              # and held
    assert worst["euler"] <= TOL, worst
    assert worst["rk4"] <= 1e-4, worst
    print(f"\nvelocity limit: largest |qd| - 0.5 = {worst['euler']:.2g} (euler), {worst['rk4']:.2g} (rk4) rad/s")


# --- 4. starting outside a position limit -------------------------------------------------------------

@pytest.mark.parametrize("scale", [0.2, 0.05])
def test_recovery_from_outside_a_position_limit(talos, scale):
    """Elbow 0.05 rad past ``q_max`` moving out at 1 rad/s, torques at ``scale`` of the model's.

    Stopping in one step would need ``-500 rad/s^2``; the LP over the torque box shows that less
    is reachable (``a_min = -439`` at 20 %, ``-110`` at 5 %). Every command must be finite (docs/theory.md
    section 5: never an infeasible QP), the constraint reports the elbow violated while it is
    outside, the first command decelerates it as hard as the box allows, and it is back inside
    within the time of a bang-bang return at ``|a_min|`` (stop, then come back) plus 50 %, and
    stays inside. The posture even asks to stay out.

    Measured: back inside after RECOVERY_STEPS[0.2] = 10 steps (estimate 8.8). At 5 % the
    controller raises ``RuntimeError`` mid-recovery (library bug, see the report of this file:
    proxsuite declares the least-violation QP, or the cascade inside its relaxed bounds,
    infeasible).
    """
    robot = talos
    i = robot.joint_index(ELBOW)
    iq = robot.joint_q_index[i]
    outside, speed = 0.05, 1.0
    q0 = talos_home(robot)
    q0[iq] = robot.q_max[i] + outside
    v0 = np.zeros(robot.nv)
    v0[6 + i] = speed
    posture = joints_q(robot, q0)                                        # wants the elbow outside
    right = FRAMES["talos"][0]
    stack = Stack([PositionTask(right, placement(robot, q0, right).translation, kp=10.0),
                   PostureTask(posture, kp=10.0)])
    ctrl = QPController(robot, stack, constraints=[JointPositionLimits(robot, DT), TorqueLimits(robot, scale=scale)])
    tau_max = scale * robot.tau_max

    a_min, _, _ = reachable_acceleration(robot, q0, v0, i, tau_max)
    assert speed + DT * a_min > 0.1                                      # cannot stop in one step
    a = -a_min
    estimate = (speed / a + np.sqrt(2 * (outside + speed ** 2 / (2 * a)) / a)) / DT   # steps, bang-bang

    q, v = q0.copy(), v0.copy()
    first_inside, worst = None, -np.inf
    for k in range(60):
        cmd = ctrl.solve(robot.state(q, v))
        assert np.all(np.isfinite(cmd.tau)) and np.all(np.isfinite(cmd.qdd))
        worst = max(worst, float(np.max(np.abs(cmd.tau) / tau_max - 1)))
        assert np.all(np.abs(cmd.tau) <= tau_max * (1 + TORQUE_TOL))
        position = report(cmd, "joint_position_limits")
        is_outside = q[iq] > robot.q_max[i] + TOL
        if is_outside:
            assert position.violated and ELBOW in position.joints
            assert position.violation >= q[iq] - robot.q_max[i] - 1e-12
        if k == 0:
            # least violation: the hardest deceleration the torque box allows
            assert cmd.qdd[6 + i] == pytest.approx(a_min, rel=1e-6)
            assert position.violation == pytest.approx(outside + DT * speed + 0.5 * DT ** 2 * a_min, rel=1e-9)
        if first_inside is None and not is_outside:
            first_inside = k
        if first_inside is not None:
            assert q[iq] <= robot.q_max[i] + TOL                           # and it stays inside
        q, v = integrate(robot, q, v, cmd.tau, DT)
    print(f"\nout-of-limit start, torques x {scale}: inside after {first_inside} steps "
          f"(bang-bang estimate {estimate:.1f}), a_min = {a_min:.4g} rad/s^2, largest |tau|/tau_max - 1 = {worst:.2g}")
    assert first_inside is not None and first_inside <= 1.5 * estimate + 1
    if scale in RECOVERY_STEPS:
        assert first_inside <= RECOVERY_STEPS[scale]


# --- 5. infeasible set: least violation ---------------------------------------------------------------

@pytest.mark.parametrize("scale, speed", [(0.05, 3.0), (0.002, 1.0), (0.01, 1.0)])
def test_least_violation_of_an_infeasible_velocity_limit(talos, scale, speed):
    """Elbow at ``speed`` rad/s, velocity limit 0.1 rad/s on it alone, torques at ``scale``: one step
    cannot get there. Torque limits still hold; the reported violation is the least possible one, the
    distance from the reachable next-step velocity interval (LP over the torque box) to the limit.

    Measured: equal to the LP optimum to 2e-9 relative. ``(0.01, 1.0)`` raises ``RuntimeError``
    ("QP cascade failed inside the least-violation bounds"): library bug, see the report.
    """
    robot = talos
    i = robot.joint_index(ELBOW)
    limit = 0.1
    rng = np.random.default_rng(5)
    q = talos_home(robot)
    v = np.concatenate([0.1 * rng.normal(size=6), 0.1 * rng.normal(size=robot.n)])
    v[6 + i] = speed
    others = [j for j in robot.joint_names if j != ELBOW]
    velocity = JointVelocityLimits(robot, DT, overrides={ELBOW: limit}, disabled=others)
    tau_max = scale * robot.tau_max
    right = FRAMES["talos"][0]
    stack = Stack([PositionTask(right, placement(robot, q, right).translation + [0.1, 0, 0], kp=30.0),
                   PostureTask(joints_q(robot, q), kp=10.0)])

    a_min, a_max, tau_best = reachable_acceleration(robot, q, v, i, tau_max)
    best_speed = speed + DT * np.clip(-speed / DT, a_min, a_max)       # closest reachable to 0: a_min
    least = max(abs(best_speed) - limit, 0.0)
    assert least > 0.5                                                   # clearly infeasible

    cmd = QPController(robot, stack, constraints=[velocity, TorqueLimits(robot, scale=scale)]).solve(robot.state(q, v))
    assert np.all(np.isfinite(cmd.tau))
    ratio = np.abs(cmd.tau) / tau_max
    assert ratio.max() <= 1 + TOL                                        # never relaxed
    qdd = aba_qdd(robot, q, v, cmd.tau)
    achieved = abs(v[6 + i] + DT * qdd[6 + i]) - limit
    vel = report(cmd, "joint_velocity_limits")
    assert vel.violated and vel.joints == [ELBOW]
    assert achieved == pytest.approx(least, rel=1e-6)
    assert vel.violation == pytest.approx(least, rel=1e-6)
    # the least-violation torques are the LP's vertex on the joints that matter (the slack hardly
    # depends on joints whose coupling to the elbow is tiny, e.g. the legs)
    A_star, _ = reduced_dynamics(robot, q, v)
    influence = np.abs(np.linalg.solve(A_star, np.eye(robot.n)[i])) * tau_max
    matters = influence > 1e-3 * influence.max()
    np.testing.assert_allclose(cmd.tau[matters], tau_best[matters], rtol=1e-4)
    assert not report(cmd, "torque_limits").violated
    print(f"\nleast violation x {scale}, {speed} rad/s: reported {vel.violation:.10g}, achieved {achieved:.10g}, "
          f"LP {least:.10g} rad/s (rel. diff {abs(vel.violation - least) / least:.2g}); "
          f"largest |tau| / tau_max - 1 = {ratio.max() - 1:.2g}")


# --- 6. every inequality against the next-step state ---------------------------------------------------

def feasible_random_state(robot, rng, dt, qd_limit):
    """A random state in which stopping every joint in one step (``qdd = -qd / dt``) meets all the
    bounds, so the inequalities are feasible: ``|qd| < qd_limit`` and ``q + dt qd / 2`` strictly inside
    the range. A third of the joints sit near a limit moving towards it (viability is active)."""
    q, v = random_state(robot, rng, momentum=True, joint_speed=1.5)
    n = robot.n
    idx = np.asarray(robot.joint_q_index)
    qd = np.clip(v[6:], -0.9 * qd_limit, 0.9 * qd_limit)
    qr = q[idx]
    near = rng.random(n) < 0.35
    up = rng.random(n) < 0.5
    gap = 0.5 * dt * np.abs(qd) + rng.uniform(1e-3, 0.05, n)
    qr = np.where(near & up, robot.q_max - gap, np.where(near, robot.q_min + gap, qr))
    qd = np.where(near & up, np.abs(qd), np.where(near, -np.abs(qd), qd))
    q[idx], v[6:] = qr, qd
    assert np.all(np.abs(qd) < qd_limit)
    stop = qr + 0.5 * dt * qd
    assert np.all(stop > robot.q_min) and np.all(stop < robot.q_max)
    return q, v


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_inequalities_hold_at_the_next_step(robots, name):
    """Position (with viability) and velocity limits on states near the limits, a stiff posture pushing
    every joint out of its range: ``qd + dt qdd``, ``q + dt qd + dt^2 qdd / 2`` and the viability
    condition, with ``qdd`` from ABA of the command, hold to 1e-6, and many bounds are active."""
    robot = robots[name]
    dt, qdd_max, vel_scale = 0.01, 50.0, 0.5
    qd_limit = vel_scale * robot.qd_max
    right = FRAMES[name][0]
    worst = {"velocity": -np.inf, "position": -np.inf, "viability": -np.inf}
    active = {"velocity": 0, "position": 0, "viability": 0}
    for seed in range(8):
        rng = np.random.default_rng(2000 + seed)
        q, v = feasible_random_state(robot, rng, dt, qd_limit)
        outward = np.where(rng.random(robot.n) < 0.5, robot.q_max + 0.3, robot.q_min - 0.3)
        stack = Stack([PositionTask(right, placement(robot, q, right).translation + 0.05 * rng.normal(size=3), kp=30.0),
                       PostureTask(outward, kp=400.0)])
        constraints = [JointPositionLimits(robot, dt, qdd_max=qdd_max), JointVelocityLimits(robot, dt, scale=vel_scale)]
        cmd = QPController(robot, stack, constraints=constraints).solve(robot.state(q, v))
        qdd = aba_qdd(robot, q, v, cmd.tau)
        np.testing.assert_allclose(qdd, cmd.qdd, rtol=0, atol=1e-8 * (1 + np.abs(qdd).max()))
        q_next, qd_next = next_step(robot, q, v, qdd, dt)
        velocity = np.abs(qd_next) - qd_limit
        position = np.maximum(q_next - robot.q_max, robot.q_min - q_next)
        viability = viability_excess(q_next, qd_next, robot.q_min, robot.q_max, qdd_max)
        for key, value in (("velocity", velocity), ("position", position), ("viability", viability)):
            worst[key] = max(worst[key], float(value.max()))
            active[key] += int(np.sum(value > -1e-6))
        assert velocity.max() <= TOL and position.max() <= TOL and viability.max() <= TOL, worst
        for c in cmd.constraints:
            assert not c.violated, c
    print(f"\n{name}: largest excess {worst}, active bounds {active} (of {8 * robot.n} joint-states)")
    assert active["velocity"] > 0 and active["viability"] > 0


# --- 7. disabled joints ---------------------------------------------------------------------------------

def test_disabled_joint_has_no_bound_rows(talos):
    """``disabled=[elbow]`` removes exactly the elbow's rows, for all three constraint types."""
    robot = talos
    i = robot.joint_index(ELBOW)
    q = talos_home(robot)
    state = robot.state(q, np.zeros(robot.nv))
    kinds = {"torque": lambda **kw: TorqueLimits(robot, **kw),
             "velocity": lambda **kw: JointVelocityLimits(robot, DT, **kw),
             "position": lambda **kw: JointPositionLimits(robot, DT, **kw)}
    for label, make in kinds.items():
        for disabled in ((), (ELBOW,)):
            c = make(disabled=disabled)
            G, lo, hi = c.acceleration_rows(state)                        # rows on qdd_r
            if label == "torque":   # rows of A*: Gamma = A* qdd_r + h*, so G = A*[joints] and bounds -+tau_max - h*
                selected = list(c.rows)
                assert np.allclose(G, state.A_star[selected], rtol=0, atol=1e-12)
                assert np.allclose(hi - lo, 2 * c.tau_max[selected])
            else:                   # identity rows: the joint bounded
                selected = [int(np.argmax(np.abs(row))) for row in G]
                assert np.allclose(np.abs(G).max(axis=1), 1.0) and np.allclose(np.abs(G).sum(axis=1), 1.0)
            expected = [j for j in range(robot.n) if not (disabled and j == i)]
            assert selected == expected, (label, disabled)
            assert G.shape[0] == lo.size == hi.size == robot.n - len(disabled)


def test_disabled_joint_is_not_bounded(talos):
    """One step from the elbow 2 mrad below ``q_max`` moving out at 0.3 rad/s, a stiff task pushing it
    out. With the elbow disabled, the position and velocity (0.5 rad/s) limits let it cross both, and
    a 1 % torque limit lets its torque exceed the box (the other joints stay bounded); enabled, the
    QP keeps it inside each."""
    robot = talos
    i = robot.joint_index(ELBOW)
    iq = robot.joint_q_index[i]
    others = np.arange(robot.n) != i
    q = talos_home(robot)
    q[iq] = robot.q_max[i] - 2e-3
    v = np.zeros(robot.nv)
    v[6 + i] = 0.3
    assert v[6 + i] ** 2 < 2 * 50.0 * (robot.q_max[i] - q[iq])              # viable: the limits can hold
    stack = Stack([JointTask([ELBOW], [robot.q_max[i] + 1.0], kp=1e4), PostureTask(joints_q(robot, q), kp=1.0)])
    state = robot.state(q, v)

    def kinematic(disabled):
        return [JointVelocityLimits(robot, DT, overrides={ELBOW: 0.5}, disabled=disabled),
                JointPositionLimits(robot, DT, disabled=disabled)]

    for disabled in ((ELBOW,), ()):
        cmd = QPController(robot, stack, constraints=kinematic(disabled)).solve(state)
        q_next, qd_next = next_step(robot, q, v, aba_qdd(robot, q, v, cmd.tau), DT)
        if disabled:
            assert q_next[i] > robot.q_max[i] + 1e-3 and qd_next[i] > 0.5 + 1.0
            for c in cmd.constraints:
                assert ELBOW not in c.joints and not c.violated, c
        else:
            assert q_next[i] <= robot.q_max[i] + 1e-9 and abs(qd_next[i]) <= 0.5 + 1e-9
            assert any(ELBOW in c.joints for c in cmd.constraints)

    tau_max = 0.01 * robot.tau_max
    for disabled in ((ELBOW,), ()):
        limits = TorqueLimits(robot, scale=0.01, disabled=disabled)
        cmd = QPController(robot, stack, constraints=[limits]).solve(state)
        assert np.all(np.abs(cmd.tau[others]) <= tau_max[others] * (1 + TORQUE_TOL))
        torque = report(cmd, "torque_limits")
        if disabled:
            assert abs(cmd.tau[i]) > 2 * tau_max[i]
            assert ELBOW not in torque.joints and not torque.violated
        else:
            assert abs(cmd.tau[i]) <= tau_max[i] * (1 + TORQUE_TOL) and ELBOW in torque.joints
