"""The core's copy of the model and its rigid-body computations, against Python's pinocchio.

``robot.rigid_body`` (``qpwbc._core.RigidBodyModel``) is ``robot.model`` loaded by pinocchio's C++
library from its text archive; every state's ``A``, ``h``, frame and CoM quantities are computed
on it in the core. Both must equal what Python's pinocchio gives on ``robot.model`` itself, for
every kind of model a :class:`Robot` may hold: parsed from a URDF, built in code, reduced, appended.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import random_state
from qpwbc import QpwbcError, Robot, _core

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def reduced_talos() -> pin.Model:
    talos = Robot.load("talos").model
    lock = [talos.getJointId(j) for j in talos.names[2:] if j.startswith(("leg_", "head_"))]
    return pin.buildReducedModel(talos, lock, pin.neutral(talos))


def appended_humanoid() -> pin.Model:
    """The sample humanoid with pinocchio's sample manipulator bolted to its chest."""
    humanoid, arm = pin.buildSampleModelHumanoid(), pin.buildSampleModelManipulator()
    chest = humanoid.getFrameId("chest2_body")
    return pin.appendModel(humanoid, arm, chest, pin.SE3(np.eye(3), np.array([0.0, 0.1, 0.2])))


MODELS = {
    "talos_urdf": lambda: Robot.load("talos").model,
    "g1_urdf": lambda: Robot.load("g1").model,
    "sample_humanoid": pin.buildSampleModelHumanoid,
    "talos_reduced": reduced_talos,
    "humanoid_appended": appended_humanoid,
}


@pytest.fixture(scope="module", params=[(name, gravity) for name in MODELS for gravity in (False, True)],
                ids=lambda p: f"{p[0]}-{'gravity' if p[1] else 'free'}")
def robot(request) -> Robot:
    name, gravity = request.param
    return Robot(MODELS[name](), name, gravity=gravity)


def test_core_model_is_the_python_model(robot):
    """Sizes, names, inertias and gravity are equal bit for bit; so is the re-serialized model."""
    model, core = robot.model, robot.rigid_body
    assert (core.nq, core.nv, core.njoints, core.nframes) == (model.nq, model.nv, model.njoints, model.nframes)
    assert core.joint_names == list(model.names)
    assert core.frame_names == [frame.name for frame in model.frames]
    parameters = np.concatenate([inertia.toDynamicParameters() for inertia in model.inertias])
    assert np.array_equal(core.inertia_parameters, parameters)
    assert np.array_equal(core.gravity, model.gravity.vector)
    assert core.archive() == model.saveToString()


def rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-12))


def test_state_equals_python_pinocchio(robot):
    """``A``, ``h``, every frame's LWA Jacobian, drift, twist and placement, and the CoM terms equal
    the same pinocchio calls made from Python on ``robot.model`` (the wheel's compiled code: equal to
    rounding)."""
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(3)
    frames = list(range(model.nframes))
    for _ in range(3):
        q, v = random_state(robot, rng)
        state = robot.state(q, v)
        M = pin.crba(model, data, q)
        assert rel(state.A, np.triu(M) + np.triu(M, 1).T) < 1e-14
        assert rel(state.h, pin.nonLinearEffects(model, data, q, v)) < 1e-14
        pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
        pin.computeJointJacobians(model, data)
        pin.updateFramePlacements(model, data)
        for frame in frames:
            assert rel(state.frame_jacobian(frame), pin.getFrameJacobian(model, data, frame, LWA)) < 1e-14
            drift = pin.getFrameClassicalAcceleration(model, data, frame, LWA).vector
            assert np.linalg.norm(state.frame_drift(frame) - drift) <= 1e-14 * max(np.linalg.norm(drift), 1.0)
            velocity = pin.getFrameVelocity(model, data, frame, LWA).vector
            assert np.linalg.norm(state.frame_velocity(frame) - velocity) <= 1e-14 * max(np.linalg.norm(velocity), 1.0)
            placement = state.frame_placement(frame)
            assert rel(placement.homogeneous, data.oMf[frame].homogeneous) < 1e-14
        com = pin.centerOfMass(model, data, q, v, np.zeros(model.nv)).copy()
        assert rel(state.com, com) < 1e-12
        assert np.linalg.norm(state.com_drift - data.acom[0]) <= 1e-12 * max(np.linalg.norm(data.acom[0]), 1.0)
        assert rel(state.com_jacobian(), pin.jacobianCenterOfMass(model, data, q, False)) < 1e-12
        momentum = pin.computeCentroidalMomentum(model, data, q, v).vector
        assert rel(state.centroidal_momentum.vector, momentum) < 1e-12


def test_state_data_is_a_pinocchio_data_at_the_state(robot):
    """``state.data`` is a pinocchio ``Data`` holding the state's kinematics (filled on first read)."""
    rng = np.random.default_rng(5)
    q, v = random_state(robot, rng)
    state = robot.state(q, v)
    model = robot.model
    assert isinstance(state.data, pin.Data)
    frame = model.nframes - 1
    assert rel(pin.getFrameJacobian(model, state.data, frame, LWA), state.frame_jacobian(frame)) < 1e-14
    assert rel(state.data.oMf[frame].translation, state.frame_placement(frame).translation) < 1e-14
    assert rel(state.data.nle, state.h) < 1e-14


def test_frame_ids_outside_the_model_raise(talos):
    state = talos.state(talos.neutral(), np.zeros(talos.nv))
    for bad in (-1, talos.model.nframes):
        with pytest.raises(QpwbcError):
            state.frame_placement(bad)


def test_core_model_rejects_what_is_not_a_floating_model():
    with pytest.raises(ValueError, match="archive"):
        _core.RigidBodyModel("not a pinocchio archive")
    with pytest.raises(ValueError, match="free flyer"):
        _core.RigidBodyModel(pin.buildSampleModelManipulator().saveToString())


def test_a_model_the_core_cannot_load_is_a_located_error():
    class Unloadable:
        def saveToString(self):
            return "22 serialization::archive 20 0 0 truncated"

    with pytest.raises(QpwbcError, match="robot: cannot copy the model into the core"):
        Robot._core_model(Unloadable(), "broken")


def test_core_is_linked_against_the_installed_pinocchio():
    assert _core.pinocchio_version == pin.__version__


def test_inertia_does_not_depend_on_where_the_base_is(robot):
    """``A`` is invariant under a translation of the whole robot (the base's position enters no
    term of the dynamics): 10 km from the world origin it equals ``A`` at the origin to rounding of
    ``A`` itself, i.e. the computation does not lose digits with the distance."""
    rng = np.random.default_rng(11)
    q, v = random_state(robot, rng)
    near = robot.state(q, v).A.copy()
    far = q.copy()
    far[:3] += [1e4, -7e3, 3e3]
    assert rel(robot.state(far, v).A, near) < 1e-14
