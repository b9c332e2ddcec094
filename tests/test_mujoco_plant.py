"""MuJoCo as the plant (qpwbc.mujoco_plant) against pinocchio, with MuJoCo's own quantities as oracle.

First the two models are compared where they must agree whatever the state conventions: total
mass, CoM and the joint-space inertia ``M(q)`` at three configurations. ``M`` is compared as a
kinetic energy: with ``qvel = T v`` (``T = diag(R, I_3, P)``, ``R`` the base rotation, ``P`` the
joint permutation, both rebuilt here by joint name from MuJoCo's own model), ``v^T M_pin v =
qvel^T M_mj qvel`` for every ``v`` means ``M_pin = T^T M_mj T``. A model with one hand link 1 %
heavier, or its centre of mass 1 cm off, or a joint 1 cm off, fails these checks.

Then the state maps: round trips are exact, and a mapped state means the same motion (MuJoCo's
body positions and velocities equal pinocchio's frame placements and velocities).

Then the paper's reach on both plants. The momentum is MuJoCo's (``mj_subtreeVel``: linear
momentum ``m v_com``, angular momentum about the CoM plus ``c x p``), the CoM MuJoCo's
``subtree_com``, the hand MuJoCo's ``xpos``. "Conserved to MuJoCo's integration error": the
drift at step ``h`` is what halving the step removes, ``drift(h) ~ C h^p`` with ``p = 4`` for
RK4 (ratio ``drift(h) / drift(h/2) > 8`` asserted, so the drift is truncation error, not a model
or convention error, which would not shrink with ``h``).
"""
from __future__ import annotations

from functools import lru_cache

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from conftest import FRAMES, random_state
from qpwbc import QPController, QpwbcError, load_scenario
from qpwbc.mujoco_plant import MujocoPlant, mujoco_model
from qpwbc.sim import simulate
from qpwbc.spec import data_dir
from test_cli import run_cli

REACH = data_dir("tasks") / "free_space_reach.yaml"
HAND = FRAMES["talos"][0]


@pytest.fixture(scope="module")
def plant(talos):
    return MujocoPlant(talos)


def mj_state(robot, mj_model, q, v=None):
    """``(qpos, qvel)`` from pinocchio's ``(q, v)``, built joint by joint by name (the oracle's own map)."""
    qpos, qvel = np.zeros(mj_model.nq), np.zeros(mj_model.nv)
    qpos[0:3], qpos[3:7] = q[0:3], [q[6], q[3], q[4], q[5]]
    v = np.zeros(robot.nv) if v is None else v
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, qpos[3:7])
    qvel[0:3], qvel[3:6] = rotation.reshape(3, 3) @ v[0:3], v[3:6]
    for joint_id in range(2, robot.model.njoints):
        joint, mj_joint = robot.model.joints[joint_id], mj_model.joint(robot.model.names[joint_id])
        qpos[mj_joint.qposadr[0]], qvel[mj_joint.dofadr[0]] = q[joint.idx_q], v[joint.idx_v]
    return qpos, qvel


def velocity_map(robot, mj_model, q) -> np.ndarray:
    """``T`` with ``qvel = T v`` at ``q``: base rotation from MuJoCo's quaternion, joints by name."""
    T = np.zeros((mj_model.nv, robot.nv))
    for k in range(robot.nv):
        T[:, k] = mj_state(robot, mj_model, q, np.eye(robot.nv)[k])[1]
    return T


def model_gaps(robot, mj_model, q) -> tuple[float, float, float]:
    """|mass difference| [kg], |CoM difference| [m], ``||M_pin - T^T M_mj T|| / ||M_pin||`` at ``q``."""
    data = mujoco.MjData(mj_model)
    data.qpos[:] = mj_state(robot, mj_model, q)[0]
    mujoco.mj_forward(mj_model, data)
    M_mj = np.zeros((mj_model.nv, mj_model.nv))
    mujoco.mj_fullM(mj_model, data, M_mj)
    pin_data = robot.model.createData()
    M_pin = pin.crba(robot.model, pin_data, q)
    M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
    T = velocity_map(robot, mj_model, q)
    mass = abs(pin.computeTotalMass(robot.model) - mj_model.body_subtreemass[0])
    com = np.linalg.norm(pin.centerOfMass(robot.model, pin_data, q) - data.subtree_com[0])
    return mass, com, np.linalg.norm(M_pin - T.T @ M_mj @ T) / np.linalg.norm(M_pin)


def configurations(robot):
    """Neutral, the reach's start, and a random configuration."""
    return [robot.neutral(), load_scenario(REACH).q0, random_state(robot, np.random.default_rng(3))[0]]


def test_models_agree_on_mass_com_and_inertia(talos, plant):
    for q in configurations(talos):
        mass, com, inertia = model_gaps(talos, plant.model, q)
        assert mass < 1e-9 and com < 1e-12 and inertia < 1e-12, (mass, com, inertia)


@pytest.mark.parametrize("change", ["mass", "com", "joint"])
def test_a_model_mismatch_is_caught(talos, change):
    model = mujoco_model(talos)
    body = model.body("arm_right_7_link").id
    if change == "mass":
        model.body_mass[body] *= 1.01
    elif change == "com":
        model.body_ipos[body] += [0.01, 0, 0]
    else:
        model.body_pos[body] += [0.01, 0, 0]
    gaps = [model_gaps(talos, model, q) for q in configurations(talos)]
    mass, com, inertia = np.max(gaps, axis=0)
    assert mass > 1e-3 or com > 1e-5 or inertia > 1e-5, (change, mass, com, inertia)


def test_state_round_trips_are_exact(talos, plant):
    rng = np.random.default_rng(0)
    for _ in range(50):
        q, v = random_state(talos, rng, momentum=True, base_speed=2.0)
        assert np.linalg.norm(v[:6]) > 0.1
        q2, v2 = plant.from_mujoco(*plant.to_mujoco(q, v))
        assert np.abs(q2 - q).max() < 1e-12 and np.abs(v2 - v).max() < 1e-12
        qpos, qvel = plant.to_mujoco(q, v)
        qpos2, qvel2 = plant.to_mujoco(*plant.from_mujoco(qpos, qvel))
        assert np.abs(qpos2 - qpos).max() < 1e-12 and np.abs(qvel2 - qvel).max() < 1e-12


def test_a_mapped_state_is_the_same_motion(talos, plant):
    """MuJoCo's body pose and velocity at ``to_mujoco(q, v)`` = pinocchio's frame at ``(q, v)``."""
    model, data = plant.model, mujoco.MjData(plant.model)
    pin_data = talos.model.createData()
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, v = random_state(talos, rng, momentum=True, base_speed=2.0)
        data.qpos[:], data.qvel[:] = plant.to_mujoco(q, v)
        mujoco.mj_forward(model, data)
        pin.forwardKinematics(talos.model, pin_data, q, v)
        pin.updateFramePlacements(talos.model, pin_data)
        for frame in (HAND, "base_link", "leg_left_6_link"):
            fid, body = talos.model.getFrameId(frame), model.body(frame).id
            placement = pin_data.oMf[fid]
            velocity = pin.getFrameVelocity(talos.model, pin_data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            twist = np.zeros(6)   # MuJoCo: (angular, linear) at the body frame origin (XBODY), world axes
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, body, twist, 0)
            assert np.abs(data.xpos[body] - placement.translation).max() < 1e-12
            assert np.abs(data.xmat[body].reshape(3, 3) - placement.rotation).max() < 1e-12
            assert np.abs(twist[3:] - velocity.linear).max() < 1e-10
            assert np.abs(twist[:3] - velocity.angular).max() < 1e-10


@lru_cache(maxsize=None)
def reach_run(plant_name: str, substeps: int = 1):
    """The reach's closed loop on a plant, with MuJoCo's hand position, CoM and momentum along it."""
    scn = load_scenario(REACH)
    robot = scn.robot
    mj = MujocoPlant(robot)
    log = simulate(robot, QPController(robot, scn.stack, scn.constraints), scn.q0, scn.v0, scn.dt, scn.duration,
                   substeps, progress=False, plant=mj if plant_name == "mujoco" else None)
    data, body = mujoco.MjData(mj.model), mj.model.body(HAND).id
    hand, com, momentum = [], [], []
    mass = mj.model.body_subtreemass[0]
    for q, v in zip(log.q, log.v):
        data.qpos[:], data.qvel[:] = mj_state(robot, mj.model, q, v)
        mujoco.mj_forward(mj.model, data)
        mujoco.mj_subtreeVel(mj.model, data)
        c, p = data.subtree_com[0].copy(), mass * data.subtree_linvel[0]
        hand.append(data.xpos[body].copy())
        com.append(c)
        momentum.append(np.concatenate([p, data.subtree_angmom[0] + np.cross(c, p)]))
    return np.array(hand), np.array(com), np.array(momentum)


def drift(series: np.ndarray) -> float:
    return float(np.linalg.norm(series - series[0], axis=1).max())


def test_reach_hand_trajectories_agree_between_plants():
    hand_mj, hand_pin = reach_run("mujoco")[0], reach_run("pinocchio")[0]
    assert np.linalg.norm(hand_mj - hand_pin, axis=1).max() < 1e-4
    assert np.linalg.norm(hand_mj[-1] - hand_mj[0]) > 0.3      # the hand did move 0.37 m


def test_reach_com_drift_on_mujoco_plant():
    assert drift(reach_run("mujoco")[1]) < 1e-6


def test_reach_momentum_conserved_to_mujocos_integration_error():
    coarse, fine = drift(reach_run("mujoco", 1)[2]), drift(reach_run("mujoco", 2)[2])
    assert coarse < 1e-6
    assert coarse / fine > 8            # RK4: drift ~ h^4, so it is truncation error
    assert coarse < 2 * (coarse - fine)  # the drift is what a smaller step removes


def test_plant_needs_a_urdf(sample_humanoid):
    with pytest.raises(QpwbcError, match="URDF"):
        MujocoPlant(sample_humanoid)


def test_cli_run_reports_both_plants(tmp_path):
    proc = run_cli("run", REACH, "--plant", "mujoco", "--duration", "0.2", "--quiet", "--json", tmp_path / "r.json")
    assert proc.returncode == 0, proc.stderr
    assert "MuJoCo" in proc.stdout and "largest difference along the run" in proc.stdout
    import json
    plants = json.loads((tmp_path / "r.json").read_text())["plants"]
    assert set(plants["columns"]) == {"pinocchio", "mujoco"}
    assert plants["max_difference"]["joints_rad"] < 1e-8
