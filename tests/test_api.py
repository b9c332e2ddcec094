"""The Python API on wrong arguments (one located ``QpwbcError`` each) and its discovery helpers
(``safe_neutral``, ``state.frame_pose``, ``describe``), checked against pinocchio directly."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from qpwbc import (AnalyticController, JointPositionLimits, JointVelocityLimits, PositionTask, PostureTask,
                   QPController, QpwbcError, Robot, Stack, TorqueLimits)

HAND = "gripper_right_base_link"


@pytest.fixture(scope="module")
def g1() -> Robot:
    return Robot.load("g1")


def urdf_limits(robot):
    """``(idx_q, lower, upper)`` of the one-coordinate joints with finite limits, from the pinocchio model."""
    model = robot.model
    rows = [(model.joints[j].idx_q, model.lowerPositionLimit[model.joints[j].idx_q],
             model.upperPositionLimit[model.joints[j].idx_q]) for j in range(2, model.njoints) if model.joints[j].nq == 1]
    rows = [(i, lo, hi) for i, lo, hi in rows if np.isfinite(lo) and np.isfinite(hi) and abs(lo) < 1e10 and lo < hi]
    return tuple(np.array(column) for column in zip(*rows))


def world_pose(robot, q, frame):
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId(frame)]


# --- wrong arguments: one located QpwbcError each -----------------------------------------------------

def posture(robot):
    return PostureTask(np.zeros(robot.n))


CASES = {
    "stack of a string": (lambda r, g: Stack(["hand"]), "Stack(levels)[0]", "got str"),
    "stack of a string, grouped": (lambda r, g: Stack([[posture(r), "hand"]]), "Stack(levels)[0][1]", "got str"),
    "stack from a string": (lambda r, g: Stack("hand"), "Stack(levels)", "list of levels"),
    "empty level": (lambda r, g: Stack([[]]), "Stack(levels)[0]", "at least one task"),
    "controller given a list": (lambda r, g: QPController(r, [posture(r)]), "stack", "expected a Stack"),
    "analytic eps < 0": (lambda r, g: AnalyticController(r, Stack([posture(r)]), eps=-1), "eps", "[0, 1]"),
    "analytic floor nan": (lambda r, g: AnalyticController(r, Stack([posture(r)]), floor=float("nan")), "floor", "got nan"),
    "qp eps > 1": (lambda r, g: QPController(r, Stack([posture(r)]), eps=2.0), "eps", "[0, 1]"),
    "qp tol < 0": (lambda r, g: QPController(r, Stack([posture(r)]), tol=-1e-9), "tol", "[0, 1]"),
    "2-D q": (lambda r, g: r.state(r.neutral()[None, :], np.zeros(r.nv)), "q", "1-D"),
    "q of another size": (lambda r, g: r.state(np.zeros(5), np.zeros(r.nv)), "q", "39"),
    "2-D v": (lambda r, g: r.state(r.neutral(), np.zeros((r.nv, 1))), "v", "1-D"),
    "time nan": (lambda r, g: r.state(r.neutral(), np.zeros(r.nv), float("nan")), "t", "finite"),
    "state of another robot, qp": (
        lambda r, g: QPController(r, Stack([PositionTask(HAND, np.zeros(3))])).solve(g.state(g.neutral(), np.zeros(g.nv))),
        "state", "'g1'"),
    "state of another robot, analytic": (
        lambda r, g: AnalyticController(r, Stack([posture(r)])).solve(g.state(g.neutral(), np.zeros(g.nv))),
        "state", "built for 'talos'"),
    "velocity scale < 0": (lambda r, g: JointVelocityLimits(r, 0.002, scale=-1), "joint_velocity_limits.scale",
                           "positive"),
    "qdd_max < 0": (lambda r, g: JointPositionLimits(r, 0.002, qdd_max=-50), "joint_position_limits.qdd_max",
                    "positive"),
    "torque scale 0": (lambda r, g: TorqueLimits(r, scale=0), "torque_limits.scale", "positive"),
    "safe_neutral margin < 0": (lambda r, g: r.safe_neutral(-0.1), "margin", "non-negative"),
    "position task given a rotation": (
        lambda r, g: PositionTask.from_state(r.state(r.neutral(), np.zeros(r.nv)), HAND, rotation=np.eye(3)),
        "rotation", "no orientation"),
    "position and offset": (
        lambda r, g: PositionTask.from_state(r.state(r.neutral(), np.zeros(r.nv)), HAND, position=np.zeros(3),
                                             offset=np.ones(3)), "target", "not both"),
    "unknown frame pose": (lambda r, g: r.state(r.neutral(), np.zeros(r.nv)).frame_pose("gripper_rigth_base_link"),
                           "frame", "did you mean"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_wrong_argument_is_one_located_error(talos, g1, case):
    make, field, words = CASES[case]
    with pytest.raises(QpwbcError) as info:
        make(talos, g1)
    assert info.value.field == field, str(info.value)
    assert words in str(info.value)
    assert "\n" not in str(info.value)


def test_a_second_copy_of_the_same_model_is_accepted(talos):
    """Two ``Robot.load("talos")`` hold the same model: a state of one suits a controller of the other."""
    other = Robot.load("talos")
    cmd = AnalyticController(talos, Stack([posture(talos)])).solve(other.state(other.safe_neutral(), np.zeros(other.nv)))
    assert np.all(np.isfinite(cmd.tau))


# --- discovery helpers -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["talos", "g1", "sample_humanoid"])
@pytest.mark.parametrize("margin", [0.0, 0.1])
def test_safe_neutral_is_inside_the_urdf_limits(name, margin):
    """Every limited joint at least ``margin`` inside (or mid-range), the rest at pinocchio's neutral."""
    robot = Robot.load(name)
    q = robot.safe_neutral(margin)
    index, lower, upper = urdf_limits(robot)
    inner = np.minimum(margin, (upper - lower) / 2)
    assert np.all(q[index] >= lower + inner - 1e-12) and np.all(q[index] <= upper - inner + 1e-12)
    rest = np.setdiff1d(np.arange(robot.nq), index)
    np.testing.assert_array_equal(q[rest], pin.neutral(robot.model)[rest])
    # where 0 was already inside, the joint stays at 0
    inside = (lower + inner <= 0) & (0 <= upper - inner)
    assert np.all(q[index[inside]] == 0)


def test_neutral_of_talos_sits_on_limits_and_safe_neutral_does_not(talos):
    index, lower, upper = urdf_limits(talos)
    neutral = pin.neutral(talos.model)[index]
    assert np.count_nonzero((neutral == lower) | (neutral == upper)) == 8
    q = talos.safe_neutral(0.05)[index]
    assert np.all((q > lower) & (q < upper))


def test_frame_pose_is_pinocchios_placement(talos):
    q = pin.integrate(talos.model, talos.safe_neutral(), np.random.default_rng(3).normal(scale=0.3, size=talos.nv))
    state = talos.state(q, np.zeros(talos.nv))
    pose, expected = state.frame_pose(HAND), world_pose(talos, q, HAND)
    np.testing.assert_allclose(pose.homogeneous, expected.homogeneous, atol=1e-12)
    pose.translation[:] = 0.0                          # a copy: the state is not changed
    np.testing.assert_allclose(state.frame_pose(HAND).translation, expected.translation, atol=1e-12)


def test_position_targets_absolute_and_as_offsets(talos):
    """``from_state``: offset from the frame's position at the state, or absolute; relative to a reference too."""
    q = talos.safe_neutral()
    state = talos.state(q, np.zeros(talos.nv))
    start = world_pose(talos, q, HAND).translation
    shifted = PositionTask.from_state(state, HAND, offset=[0.25, -0.1, 0.25], kp=25)
    np.testing.assert_allclose(shifted.target, start + [0.25, -0.1, 0.25], atol=1e-12)
    absolute = PositionTask.from_state(state, HAND, position=[0.4, -0.3, 0.2])
    np.testing.assert_allclose(absolute.target, [0.4, -0.3, 0.2])
    held = PositionTask.from_state(state, HAND)
    np.testing.assert_allclose(held.target, start, atol=1e-12)
    in_torso = PositionTask.from_state(state, HAND, reference="torso_2_link", offset=[0.0, 0.0, 0.1])
    torso = world_pose(talos, q, "torso_2_link")
    np.testing.assert_allclose(in_torso.target, torso.actInv(world_pose(talos, q, HAND)).translation + [0, 0, 0.1],
                               atol=1e-12)
    assert shifted.kp[0] == 25 and in_torso.reference == "torso_2_link"


def test_describe_lists_joints_limits_and_frames(talos):
    info = talos.describe()
    model = talos.model
    assert (info["nq"], info["nv"], info["actuated"]) == (model.nq, model.nv, model.nv - 6)
    assert info["mass_kg"] == pytest.approx(sum(inertia.mass for inertia in model.inertias))
    assert [j["name"] for j in info["joints"]] == [model.names[j] for j in range(2, model.njoints)]
    elbow = next(j for j in info["joints"] if j["name"] == "arm_right_4_joint")
    iq = model.joints[model.getJointId("arm_right_4_joint")].idx_q
    assert (elbow["q_min"], elbow["q_max"]) == (model.lowerPositionLimit[iq], model.upperPositionLimit[iq])
    assert elbow["tau_max"] == model.effortLimit[model.joints[model.getJointId("arm_right_4_joint")].idx_v]
    assert [f["name"] for f in info["frames"]] == [f.name for f in model.frames]
    hand = next(f for f in info["frames"] if f["name"] == HAND)
    assert hand["type"] == "BODY" and hand["joint"] == model.names[model.frames[model.getFrameId(HAND)].parentJoint]


@pytest.mark.parametrize("controller", ["qp", "analytic"])
def test_a_command_keeps_its_own_reports_after_the_next_step(controller):
    """The level and constraint reports and the timings are built when first read: read after the
    controller solved the next state, they are still those of their own step (the same numbers a
    fresh controller reports at that state), not the next step's."""
    from qpwbc import AnalyticController, QPController, load_scenario

    scenario = load_scenario("tight_torque_reach")
    cls = QPController if controller == "qp" else AnalyticController
    make = lambda: cls(scenario.robot, scenario.stack, scenario.constraints)   # noqa: E731
    robot, rng = scenario.robot, np.random.default_rng(3)
    first = robot.state(scenario.q0, scenario.v0)
    second = robot.state(scenario.q0, scenario.v0 + rng.normal(scale=0.5, size=robot.nv))
    running = make()
    cmd = running.solve(first)
    running.solve(second)   # overwrites the core's reports
    fresh = make().solve(first)
    assert [lv.residual for lv in cmd.levels] == [lv.residual for lv in fresh.levels]
    assert [(c.active, c.violation, c.joints) for c in cmd.constraints] == \
        [(c.active, c.violation, c.joints) for c in fresh.constraints]
    assert cmd.timings.keys() == fresh.timings.keys()
    assert [lv.residual for lv in cmd.levels] != [lv.residual for lv in running.solve(second).levels]
