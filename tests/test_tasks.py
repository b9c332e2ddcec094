"""Task rows and the "every feasible level is met exactly" property, checked by finite differences.

Along the curve ``q(s) = integrate(q, s v + s^2 qdd / 2)`` (velocity ``v`` and acceleration
``qdd`` at ``s = 0``, also for the free-flyer), a task quantity ``x(s)`` has ``x'(0) = J v`` and
``x''(0) = J qdd + Jdot v``. The quantities come from pinocchio's forward kinematics alone:

- frame position: ``oMf.translation`` (world) or ``(oMr^-1 oMf).translation`` (relative);
- orientation: ``log3(R(s) R(0)^T)`` (world axes; for a relative task ``R = R_r^T R_f``, whose
  left-trivialised rate is in the reference's axes);
- joint: the joint coordinate.

Derivatives are central differences with one Richardson step (``h = 5e-4`` and ``2.5e-4``,
smaller for large accelerations): truncation ``O(h^4)``, round-off about ``1e-16 / h^2``.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import FRAMES, ROBOT_NAMES, decomposed_matrices, random_posture, random_rotation, random_state
from qpwbc.singularity import DEFAULT_BAND
from qpwbc import (AnalyticController, BaseOrientationTask, ComTask, FrameTask, JointTask, OrientationTask,
                   PositionTask, PostureTask, QPController, QpwbcError, Stack)

H = 5e-4
FD_TOL = 1e-6          # relative, on first and second derivatives (measured: ~1e-9 or better)
KP = 20.0
JOINT_SUBSETS = {
    "talos": ["arm_left_4_joint", "torso_1_joint", "head_2_joint"],
    "sample_humanoid": ["larm_elbow_joint", "chest1_joint", "head2_joint"],
}
CONTROLLERS = {"analytic": AnalyticController, "qp": QPController}


def rel(a, b, floor: float = 1.0) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), floor))


# --- independent task quantities ------------------------------------------------------------------

class Quantity:
    """A task's quantity from pinocchio FK: ``value(q)`` is a list of parts, each ``("vec", x)`` or
    ``("rot", R)``; ``error(q)`` the position-level error against the task's target."""

    def __init__(self, robot, kind: str, frame: str | None = None, reference: str | None = None,
                 rows: str = "pose", joints=None, target=None):
        self.robot, self.kind, self.rows, self.target = robot, kind, rows, target
        model = robot.model
        self.data = model.createData()
        self.fid = model.getFrameId(frame) if frame else None
        self.rid = model.getFrameId(reference) if reference else None
        if joints is not None:
            self.q_index = [model.joints[model.getJointId(j)].idx_q for j in joints]

    def pose(self, q) -> pin.SE3:
        model, data = self.robot.model, self.data
        pin.framesForwardKinematics(model, data, q)
        pose = data.oMf[self.fid].copy()
        return pose if self.rid is None else data.oMf[self.rid].actInv(pose)

    def value(self, q):
        if self.kind == "joint":
            return [("vec", np.asarray(q)[self.q_index].copy())]
        pose = self.pose(q)
        parts = {"pose": [("vec", pose.translation.copy()), ("rot", pose.rotation.copy())],
                 "position": [("vec", pose.translation.copy())],
                 "orientation": [("rot", pose.rotation.copy())]}
        return parts[self.rows]

    def error(self, q) -> np.ndarray:
        if self.kind == "joint":
            return np.asarray(self.target, dtype=float) - np.asarray(q)[self.q_index]
        pose = self.pose(q)
        target = self.target
        if self.rows == "position":
            return np.asarray(target, dtype=float) - pose.translation
        if self.rows == "orientation":
            return pin.log3(np.asarray(target) @ pose.rotation.T)
        return np.concatenate([target.translation - pose.translation, pin.log3(target.rotation @ pose.rotation.T)])


def curve_values(quantity: Quantity, q, v, qdd, s: float) -> np.ndarray:
    """``x(q(s))`` flattened; rotations as ``log3(R(s) R(0)^T)``."""
    model = quantity.robot.model
    q_s = pin.integrate(model, q, s * v + 0.5 * s * s * qdd)
    base = quantity.value(q)
    out = []
    for (kind, value), (_, value0) in zip(quantity.value(q_s), base):
        out.append(value - value0 if kind == "vec" else pin.log3(value @ value0.T))
    return np.concatenate(out)


def fd_derivatives(quantity: Quantity, q, v, qdd, h: float = H):
    """``(x'(0), x''(0))`` along ``q(s)``, central differences with one Richardson step.

    The step shrinks with large accelerations (``s^2 qdd`` is the curve's scale), so the
    truncation error stays below the round-off one.
    """
    h = h / max(1.0, np.sqrt(np.abs(qdd).max() / 100.0))
    def central(step):
        plus, minus = curve_values(quantity, q, v, qdd, step), curve_values(quantity, q, v, qdd, -step)
        zero = curve_values(quantity, q, v, qdd, 0.0)
        return (plus - minus) / (2 * step), (plus - 2 * zero + minus) / step**2
    d1_h, d2_h = central(h)
    d1_h2, d2_h2 = central(h / 2)
    return (4 * d1_h2 - d1_h) / 3, (4 * d2_h2 - d2_h) / 3


def aba_qdd(robot, q, v, tau) -> np.ndarray:
    model = robot.model
    return pin.aba(model, model.createData(), q, v, np.concatenate([np.zeros(6), tau]))


# --- the task cases -------------------------------------------------------------------------------

CASES = ["frame_world", "frame_relative", "position", "orientation", "base_orientation", "joint_subset",
         "posture"]


def make_case(case: str, robot, q, rng):
    """``(task, quantity, companion)``: the task under test, its independent quantity, and a second
    feasible task (a hand position) for the level below it (``None`` for the posture case)."""
    right, left, torso = FRAMES[robot.name]
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    oMf = lambda name: data.oMf[robot.model.getFrameId(name)]
    perturb = lambda pose: pin.SE3(pin.exp3(0.3 * rng.normal(size=3)) @ pose.rotation,
                                   pose.translation + 0.1 * rng.normal(size=3))
    left_position = PositionTask(left, oMf(left).translation + 0.1 * rng.normal(size=3), kp=KP, name="left")
    right_position = PositionTask(right, oMf(right).translation + 0.1 * rng.normal(size=3), kp=KP, name="right")
    if case == "frame_world":
        target = perturb(oMf(right))
        kp = KP * np.array([1.0, 2.0, 0.5, 1.0, 3.0, 1.5])      # per-axis gains
        return (FrameTask(right, target, kp=kp), Quantity(robot, "frame", right, target=target), left_position)
    if case == "frame_relative":
        target = perturb(oMf(torso).actInv(oMf(right)))
        return (FrameTask(right, target, kp=KP, reference=torso),
                Quantity(robot, "frame", right, torso, target=target), left_position)
    if case == "position":
        target = oMf(right).translation + 0.1 * rng.normal(size=3)
        return (PositionTask(right, target, kp=KP, kd=3.0), Quantity(robot, "frame", right, rows="position",
                                                                      target=target), left_position)
    if case == "orientation":
        target = pin.exp3(0.4 * rng.normal(size=3)) @ oMf(right).rotation
        return (OrientationTask(right, target, kp=KP), Quantity(robot, "frame", right, rows="orientation",
                                                                 target=target), left_position)
    if case == "base_orientation":
        target = random_rotation(rng)
        return (BaseOrientationTask(target, kp=KP), Quantity(robot, "frame", "root_joint", rows="orientation",
                                                              target=target), right_position)
    if case == "joint_subset":
        joints = JOINT_SUBSETS[robot.name]
        index = [robot.model.joints[robot.model.getJointId(j)].idx_q for j in joints]
        target = q[index] + 0.2 * rng.normal(size=len(joints))
        return (JointTask(joints, target, kp=KP), Quantity(robot, "joint", joints=joints, target=target),
                right_position)
    if case == "posture":
        target = random_posture(robot, rng)
        names = robot.joint_names
        return (PostureTask(target, kp=KP), Quantity(robot, "joint", joints=names, target=target), None)
    raise ValueError(case)


def position_quantity(robot, task: PositionTask) -> Quantity:
    return Quantity(robot, "frame", task.frame, rows="position", target=task.target)


# --- task rows: J, drift and error against finite differences ---------------------------------------

@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_task_rows_match_finite_differences(robots, name, case, seed):
    """``J v = x'``, ``J qdd + drift = x''`` for a random ``qdd``, and the error is the target's."""
    robot = robots[name]
    rng = np.random.default_rng(seed)
    q, v = random_state(robot, rng)
    task, quantity, _ = make_case(case, robot, q, rng)
    terms = task.compute(robot.state(q, v))
    qdd = rng.normal(size=robot.nv)
    xd, xdd = fd_derivatives(quantity, q, v, qdd)
    assert terms.J.shape == (xd.size, robot.nv)
    assert rel(terms.J @ v, xd) < FD_TOL
    assert rel(terms.J @ qdd + terms.drift, xdd) < FD_TOL
    assert rel(terms.error, quantity.error(q), floor=1e-3) < 1e-9
    # the desired acceleration is the PD law, with Kd = 2 sqrt(Kp) unless given
    kp, kd = task.kp, task.kd
    assert np.allclose(kd, 3.0 if case == "position" else 2.0 * np.sqrt(kp))
    assert rel(terms.acc, kp * quantity.error(q) - kd * xd) < FD_TOL


# --- every feasible level is met exactly ------------------------------------------------------------

@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_feasible_levels_met_exactly(robots, name, case, seed, controller):
    """Stack ``[task, hand position, posture]``: the command's ``qdd`` (checked against ABA) makes
    both feasible levels' finite-difference accelerations equal their PD laws, ``Kp e - Kd x'``."""
    robot = robots[name]
    rng = np.random.default_rng(10 + seed)
    q, v = random_state(robot, rng)
    task, quantity, companion = make_case(case, robot, q, rng)
    levels = [task] if companion is None else [task, companion, PostureTask(random_posture(robot, rng), kp=5.0)]
    stack, state = Stack(levels), robot.state(q, v)
    cmd = CONTROLLERS[controller](robot, stack).solve(state)
    if any(lv.status != "ok" for lv in cmd.levels):
        # a near-singular level is damped by design (docs/theory.md, section 6): its rho is below the
        # band (checked against the analytic controller's decomposed matrix), and the undamped
        # controller (band = 0) still meets it exactly
        for lv, S in zip(cmd.levels, decomposed_matrices(robot, stack, state)):
            rho = len(S) / np.sqrt(np.trace(S) * np.trace(np.linalg.inv(S)))
            assert (lv.status == "near-singular") == (rho < DEFAULT_BAND) and lv.ratio == pytest.approx(rho, rel=1e-6)
        cmd = CONTROLLERS[controller](robot, stack, band=0.0).solve(state)
    assert np.all(np.isfinite(cmd.tau))
    qdd = aba_qdd(robot, q, v, cmd.tau)
    assert rel(cmd.qdd, qdd) < 1e-9
    checks = [(task, quantity)]
    if companion is not None:
        checks.append((companion, position_quantity(robot, companion)))
    for k, (level_task, level_quantity) in enumerate(checks):
        xd, xdd = fd_derivatives(level_quantity, q, v, qdd)
        acc = level_task.kp * level_quantity.error(q) - level_task.kd * xd
        assert rel(xdd, acc) < FD_TOL, f"level {k}"
        report = cmd.levels[k]
        assert report.feasible and report.rank == report.rows == xd.size, f"level {k}"
    if companion is not None:  # the posture below cannot be met: it only gets what is left
        assert not cmd.levels[2].feasible and cmd.levels[2].rank < robot.n


# --- the centre of mass ---------------------------------------------------------------------------

@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_com_task_is_reported_infeasible(robots, name, controller):
    """A CoM task gives finite torques, rank 0 and ``feasible == False``; the levels below behave as
    if it were absent, and the CoM acceleration stays the free-fall one (zero without gravity)."""
    robot = robots[name]
    rng = np.random.default_rng(3)
    q, v = random_state(robot, rng)
    model, data = robot.model, robot.model.createData()
    com = pin.centerOfMass(model, data, q)
    right = FRAMES[name][0]
    pin.framesForwardKinematics(model, data, q)
    hand = PositionTask(right, data.oMf[model.getFrameId(right)].translation + [0.05, 0.0, 0.0], kp=KP)
    posture = PostureTask(random_posture(robot, rng), kp=5.0)
    com_task = ComTask(com + [0.1, -0.2, 0.3], kp=KP)
    state = robot.state(q, v)
    cmd = CONTROLLERS[controller](robot, Stack([com_task, hand, posture])).solve(state)
    assert np.all(np.isfinite(cmd.tau)) and np.all(np.isfinite(cmd.qdd))
    report = cmd.levels[0]
    assert report.feasible == False  # noqa: E712
    assert report.rank == 0 and report.rows == 3
    assert cmd.levels[1].feasible
    without = AnalyticController(robot, Stack([hand, posture])).solve(robot.state(q, v))
    assert rel(cmd.tau, without.tau) < 1e-8
    # CoM acceleration from pinocchio with the command's qdd: zero (no external force, no gravity)
    qdd = aba_qdd(robot, q, v, cmd.tau)
    pin.centerOfMass(model, data, q, v, qdd)
    assert np.linalg.norm(data.acom[0]) < 1e-9 * (1 + np.linalg.norm(qdd))


# --- masks ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_mask_selects_rows(robots, name):
    robot = robots[name]
    q, v = random_state(robot, np.random.default_rng(5))
    right = FRAMES[name][0]
    mask = [1, 1, 1, 0, 0, 1]
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    target = data.oMf[model.getFrameId(right)]
    task = FrameTask(right, pin.SE3(target.rotation, target.translation + 0.1), kp=KP, mask=mask)
    terms = task.compute(robot.state(q, v))
    assert terms.J.shape == (4, robot.nv) and terms.drift.shape == (4,) and terms.acc.shape == (4,)
    J = pin.computeFrameJacobian(model, data, q, model.getFrameId(right), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    assert rel(terms.J, J[np.array(mask, dtype=bool)]) < 1e-12
    cmd = AnalyticController(robot, Stack([task])).solve(robot.state(q, v))
    assert cmd.levels[0].rows == 4 and cmd.levels[0].rank == 4


# --- bad input -------------------------------------------------------------------------------------

def solve_one(robot, task):
    q, v = random_state(robot, np.random.default_rng(0))
    return AnalyticController(robot, Stack([task])).solve(robot.state(q, v))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_gains_raise(sample_humanoid, bad):
    frame = FRAMES["sample_humanoid"][0]
    for kwargs in ({"kp": bad}, {"kd": bad}, {"kp": [1.0, bad, 1.0]}):
        with pytest.raises(QpwbcError):
            solve_one(sample_humanoid, PositionTask(frame, np.zeros(3), **kwargs))
    with pytest.raises(QpwbcError):
        solve_one(sample_humanoid, PostureTask(np.zeros(sample_humanoid.n), kp=bad))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_targets_raise(sample_humanoid, bad):
    robot = sample_humanoid
    frame = FRAMES["sample_humanoid"][0]
    rotation = np.eye(3)
    rotation[0, 0] = bad
    posture = np.zeros(robot.n)
    posture[3] = bad
    makers = [
        lambda: PositionTask(frame, [0.0, bad, 0.0]),
        lambda: FrameTask(frame, pin.SE3(np.eye(3), np.array([bad, 0.0, 0.0]))),
        lambda: OrientationTask(frame, rotation),
        lambda: JointTask(JOINT_SUBSETS["sample_humanoid"][:1], [bad]),
        lambda: PostureTask(posture),
        lambda: ComTask([0.0, 0.0, bad]),
    ]
    for make in makers:
        with pytest.raises(QpwbcError):
            solve_one(robot, make())


def test_negative_gain_raises(sample_humanoid):
    frame = FRAMES["sample_humanoid"][0]
    with pytest.raises(QpwbcError):
        PositionTask(frame, np.zeros(3), kp=-1.0)
    with pytest.raises(QpwbcError):
        FrameTask(frame, pin.SE3.Identity(), kp=[1.0, 1.0, 1.0, -1.0, 1.0, 1.0])
    with pytest.raises(QpwbcError):
        PostureTask(np.zeros(sample_humanoid.n), kd=-2.0)


def test_wrong_number_of_gains_raises(sample_humanoid):
    """A gain vector of the wrong length is bad input, so a ``QpwbcError``.

    Known bug (fails at the time of writing): ``Task._per_axis`` multiplies by ``np.ones(size)``
    before its size check, so a non-broadcastable length raises numpy's plain ``ValueError``.
    """
    frame = FRAMES["sample_humanoid"][0]
    with pytest.raises(QpwbcError):
        PositionTask(frame, np.zeros(3), kp=[1.0, 2.0])
    with pytest.raises(QpwbcError):
        FrameTask(frame, pin.SE3.Identity(), kd=[1.0, 2.0, 3.0])
    with pytest.raises(QpwbcError):
        JointTask(JOINT_SUBSETS["sample_humanoid"], np.zeros(3), kp=np.ones(4))


REFLECTIONS = [-np.eye(3), np.diag([1.0, 1.0, -1.0])]   # orthogonal, det -1: not rotations


@pytest.mark.parametrize("reflection", REFLECTIONS, ids=["minus_identity", "mirror_z"])
def test_orientation_target_must_be_a_rotation(sample_humanoid, reflection):
    """An orthogonal matrix with determinant -1 is not a rotation: ``log3`` of it is meaningless.

    ``OrientationTask.check_target`` checks ``det R = +1`` as well as ``R^T R = I``.
    """
    frame = FRAMES["sample_humanoid"][0]
    with pytest.raises(QpwbcError):  # not orthogonal: already rejected
        solve_one(sample_humanoid, OrientationTask(frame, 2.0 * np.eye(3)))
    with pytest.raises(QpwbcError):
        solve_one(sample_humanoid, OrientationTask(frame, reflection))


@pytest.mark.parametrize("reflection", REFLECTIONS, ids=["minus_identity", "mirror_z"])
def test_frame_target_rotation_must_be_a_rotation(sample_humanoid, reflection):
    """The same for a ``FrameTask``'s ``SE3`` target.

    ``FrameTask.check_target`` checks the ``SE3``'s rotation, not only its type.
    """
    frame = FRAMES["sample_humanoid"][0]
    with pytest.raises(QpwbcError):
        solve_one(sample_humanoid, FrameTask(frame, pin.SE3(reflection, np.zeros(3))))


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_unknown_frame_suggests(robots, name):
    robot = robots[name]
    right = FRAMES[name][0]
    typo = right[:-2] + right[-1]   # drop one letter
    with pytest.raises(QpwbcError, match="did you mean") as info:
        solve_one(robot, PositionTask(typo, np.zeros(3)))
    assert right in str(info.value)
    with pytest.raises(QpwbcError, match="did you mean"):
        solve_one(robot, PositionTask(right, np.zeros(3), reference=FRAMES[name][2] + "x"))


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_posture_shortcut_changes_nothing(robots, name, controller):
    """A posture over every joint in order has ``J* = I_n``, and the controllers skip products with it
    (the cascade also the SVD of ``Z``); forcing the general path gives the same torques. A joint
    task over the same joints in another order, or a masked posture, is not the identity."""
    robot = robots[name]
    rng = np.random.default_rng(7)
    q, v = random_state(robot, rng)
    posture = PostureTask(random_posture(robot, rng), kp=5.0)
    hand = PositionTask(FRAMES[name][0], np.zeros(3) + 0.1, kp=KP)
    ctrl = CONTROLLERS[controller](robot, Stack([hand, posture]))
    state = robot.state(q, v)
    fast = ctrl.solve(state)
    assert posture.identity
    posture.identity = False
    general = ctrl.solve(state)
    assert rel(fast.tau, general.tau) < 1e-10
    shuffled = JointTask(robot.joint_names[::-1], np.zeros(robot.n))
    masked = PostureTask(np.zeros(robot.n), mask=np.arange(robot.n) > 0)
    for task in (shuffled, masked):
        task.compute(state)
        assert not task.identity


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_a_target_made_a_function_after_binding_is_sent_every_step(robots, controller):
    """A stack visits only its time-varying tasks while no task changed: a constant target turned
    into a function of time on a bound task reaches the core at every later step, and back to a
    constant it stays. Each command equals a fresh controller's whose target is the constant f(t)."""
    robot = robots[ROBOT_NAMES[0]]
    rng = np.random.default_rng(5)
    q, v = random_state(robot, rng)
    frame, start = FRAMES[ROBOT_NAMES[0]][0], np.array([0.3, -0.1, 0.2])
    path = lambda t: start + np.array([0.1, 0.2, -0.1]) * t   # noqa: E731

    def controller_of(hand):
        return CONTROLLERS[controller](robot, Stack([hand, PostureTask(np.zeros(robot.n), kp=5.0)]))

    def fresh(target, t):
        return controller_of(PositionTask(frame, target, kp=KP)).solve(robot.state(q, v, t)).tau

    hand = PositionTask(frame, start, kp=KP)
    ctrl = controller_of(hand)
    assert rel(ctrl.solve(robot.state(q, v, 0.0)).tau, fresh(start, 0.0)) < 1e-12
    hand.target = path
    for t in (0.25, 0.5):
        assert rel(ctrl.solve(robot.state(q, v, t)).tau, fresh(path(t), t)) < 1e-12
    hand.target = path(0.5) + 0.05
    assert rel(ctrl.solve(robot.state(q, v, 0.75)).tau, fresh(path(0.5) + 0.05, 0.75)) < 1e-12


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_feedforward_set_after_binding_reaches_the_core(robots, name):
    """A constant feed-forward set on a bound task is in its next rows: ``acc = a_ff + Kd (v_ff - J v)
    + Kp e``, so the rows move by ``a_ff + Kd v_ff`` (the PD law, per joint of a posture task)."""
    robot = robots[name]
    rng = np.random.default_rng(3)
    q, v = random_state(robot, rng)
    state = robot.state(q, v)
    task = PostureTask(random_posture(robot, rng), kp=KP)
    QPController(robot, Stack([task])).solve(state)   # binds the task
    before = task.compute(state).acc.copy()
    velocity, acceleration = rng.normal(size=robot.n), rng.normal(size=robot.n)
    task.target_velocity, task.target_acceleration = velocity, acceleration
    assert not task.time_varying   # constants: sent once, not every step
    moved = task.compute(state).acc - before
    assert rel(moved, acceleration + task.kd * velocity) < 1e-12
    task.target_velocity = lambda t: velocity * (1.0 + t)
    assert task.time_varying
    later = robot.state(q, v, 0.5)
    assert rel(task.compute(later).acc - before, acceleration + task.kd * velocity * 1.5) < 1e-12
