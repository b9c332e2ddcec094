"""Every built-in robot loads with a free-flyer root, URDF limits, and an exact reduction."""
import numpy as np
import pinocchio as pin
import pytest

from qpwbc import QpwbcError, Robot
from qpwbc.robot import BUILTIN_NAMES


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_builtin_robot_loads_and_reduces_exactly(name):
    robot = Robot.load(name)
    model = robot.model
    assert model.joints[1].shortname() == "JointModelFreeFlyer" and robot.n == model.nv - 6
    assert np.allclose(model.gravity.linear, 0.0)
    assert np.isfinite(robot.tau_max).sum() > 0 and np.all(robot.q_min[np.isfinite(robot.q_min)] <
                                                          robot.q_max[np.isfinite(robot.q_min)])
    rng = np.random.default_rng(1)
    q = pin.integrate(model, robot.neutral(), rng.normal(scale=0.3, size=model.nv))
    v, tau = rng.normal(size=model.nv), rng.normal(size=robot.n)
    qdd = robot.state(q, v).joint_acceleration(tau)
    assert np.allclose(qdd, pin.aba(model, model.createData(), q, v, np.concatenate([np.zeros(6), tau])), atol=1e-8)


def test_gravity_on_and_unknown_robot():
    assert np.allclose(Robot.load("sample_humanoid", gravity=True).model.gravity.linear, [0, 0, -9.81])
    with pytest.raises(QpwbcError, match="did you mean 'talos'"):
        Robot.load("talso")
    with pytest.raises(QpwbcError, match="not found"):
        Robot.load("/nonexistent/robot.urdf")
