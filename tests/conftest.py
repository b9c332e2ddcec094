"""Shared fixtures: the two test robots (loaded once) and random free-floating states.

``random_state`` never uses the code under test: limits come from the pinocchio model, the
zero-momentum velocity (``momentum=False``) from pinocchio's own ``crba``.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from qpwbc import Robot, single_threaded_blas

#: one BLAS thread for the whole session, as the CLI does (small matrices; see README)
_BLAS_LIMIT = single_threaded_blas()

ROBOT_NAMES = ("talos", "sample_humanoid")

#: hand and torso frames per robot: (right hand, left hand, torso)
FRAMES = {
    "talos": ("gripper_right_base_link", "gripper_left_base_link", "torso_2_link"),
    "sample_humanoid": ("rarm_effector_body", "larm_effector_body", "chest2_body"),
}

BASE_POSITION_BOX = 1.0   # |x_b| <= 1 m per axis
JOINT_BOX = np.pi         # replaces an infinite joint limit


@pytest.fixture(scope="session")
def talos() -> Robot:
    return Robot.load("talos")


@pytest.fixture(scope="session")
def sample_humanoid() -> Robot:
    return Robot.load("sample_humanoid")


@pytest.fixture(scope="session")
def robots(talos, sample_humanoid) -> dict:
    """Both robots by name (session scoped, so usable inside hypothesis ``@given`` tests)."""
    return {"talos": talos, "sample_humanoid": sample_humanoid}


def finite_limits(model: pin.Model) -> tuple[np.ndarray, np.ndarray]:
    """Configuration bounds with every infinite (or huge) bound replaced by a finite box.

    The free-flyer's position gets ``[-1, 1]`` m, its quaternion ``[-1, 1]`` (overwritten
    afterwards by a random unit quaternion), any other unbounded coordinate ``[-pi, pi]``.
    """
    lo = np.array(model.lowerPositionLimit, dtype=float)
    hi = np.array(model.upperPositionLimit, dtype=float)
    lo[:3], hi[:3] = -BASE_POSITION_BOX, BASE_POSITION_BOX
    lo[3:7], hi[3:7] = -1.0, 1.0
    bad = ~np.isfinite(lo) | (np.abs(lo) > 1e10)
    lo[bad] = -JOINT_BOX
    bad = ~np.isfinite(hi) | (np.abs(hi) > 1e10)
    hi[bad] = JOINT_BOX
    return lo, hi


def random_unit_quaternion(rng: np.random.Generator) -> np.ndarray:
    """Uniform on SO(3): a normalised 4D Gaussian, as pinocchio stores it (x, y, z, w)."""
    quat = rng.normal(size=4)
    return quat / np.linalg.norm(quat)


def random_state(robot: Robot, rng: np.random.Generator, momentum: bool = True,
                 base_speed: float = 1.0, joint_speed: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A random ``(q, v)``: joints uniform within the model's limits, random base orientation.

    ``momentum=True``: a random base twist and random joint velocities (non-zero spatial
    momentum). ``momentum=False``: random joint velocities and the base twist that makes the
    total momentum zero, ``v_b = -A_bb^-1 A_br qd_r`` (from pinocchio's ``crba``).
    """
    model = robot.model
    lo, hi = finite_limits(model)
    pin.seed(int(rng.integers(0, 2**31 - 1)))
    q = pin.randomConfiguration(model, lo, hi)
    q[3:7] = random_unit_quaternion(rng)
    assert np.all(np.isfinite(q))
    qd_r = joint_speed * rng.normal(size=model.nv - 6)
    if momentum:
        v_b = base_speed * rng.normal(size=6)
        while np.linalg.norm(v_b) < 0.1 * base_speed:
            v_b = base_speed * rng.normal(size=6)
    else:
        M = pin.crba(model, model.createData(), q)
        M = np.triu(M) + np.triu(M, 1).T
        v_b = -np.linalg.solve(M[:6, :6], M[:6, 6:] @ qd_r)
    return q, np.concatenate([v_b, qd_r])


def random_posture(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    """Random joint targets (n,) within the model's (finite-ised) limits."""
    lo, hi = finite_limits(robot.model)
    idx = [robot.model.joints[j].idx_q for j in range(2, robot.model.njoints)]
    return rng.uniform(lo[idx], hi[idx])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix."""
    quat = random_unit_quaternion(rng)
    return pin.Quaternion(quat[3], quat[0], quat[1], quat[2]).toRotationMatrix()


def position_rows(robot, q, v, frame: str):
    """``(J, Jdot v, p, J v)`` of a frame's origin, world axes, from pinocchio."""
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId(frame)
    pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
    pin.updateFramePlacements(model, data)
    J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    drift = pin.getFrameClassicalAcceleration(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear
    return J, drift, data.oMf[fid].translation.copy(), J @ v


def load_example(name: str):
    """``examples/<name>.py`` imported as a module (the scripts are not part of the package)."""
    path = Path(__file__).resolve().parent.parent / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"qpwbc_example_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def decomposed_matrices(robot, stack, state) -> list:
    """Per level, the matrix S the core's analytic controller decomposes at ``state`` (tasks prepared
    by a controller's solve first): what an independent computation of rho starts from."""
    from qpwbc import _core

    core = _core.AnalyticController(robot.n, stack.bind(robot), _core.AnalyticSettings())
    core.solve(state.sample)
    return [level.decomposed for level in core.report.levels]
