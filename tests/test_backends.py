"""Every QP backend on the hard paths: out of the limits, saturated torques, inconsistent bounds,
capped-out solves; and bit-identical repeated runs.

Bounds are checked on quantities computed here: torque limits from the pinocchio model's
``effortLimit``, the accelerations a command produces from pinocchio's ABA, the next-step
velocity ``qd + dt qdd`` against the model's ``velocityLimit``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import random_state
from qpwbc.level_cascade import LevelByLevelCascade
from qpwbc import (JointPositionLimits, JointVelocityLimits, PositionTask, PostureTask, QPController, Stack,
                   TorqueLimits, load_scenario)
from qpwbc.backends import (DIRECT, DaqpBackend, OsqpBackend, ProxsuiteBackend, available_solvers,
                            describe_solver, make_backend)
from qpwbc.sim import simulate


DT = 0.002
SOLVERS = available_solvers()


def model_limits(robot):
    """``(tau_max, qd_max)`` of the actuated joints from the pinocchio model (``inf`` where it has none)."""
    tau, qd = np.array(robot.model.effortLimit[6:]), np.array(robot.model.velocityLimit[6:])
    return np.where(tau > 0, tau, np.inf), np.where(qd > 0, qd, np.inf)


def aba(robot, q, v, tau):
    return pin.aba(robot.model, robot.model.createData(), q, v, np.concatenate([np.zeros(6), tau]))


def reach(robot, q):
    """A hand reach 0.3 m away above a zero posture: far enough to saturate tight torques."""
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    hand = data.oMf[model.getFrameId("gripper_right_base_link")].translation + np.array([0.3, -0.1, 0.3])
    return Stack([PositionTask("gripper_right_base_link", hand, kp=100), PostureTask(np.zeros(robot.n), kp=25)])


def hard_states(robot):
    """name -> (q, v, torque scale): the cases where a backend used to crash or stall."""
    rng = np.random.default_rng(7)
    past = robot.safe_neutral(0.2)
    elbow = robot.joint_index("arm_right_4_joint")
    past[robot.joint_q_index[elbow]] = robot.q_max[elbow] + 0.05       # past the limit...
    v_past = np.zeros(robot.nv)
    v_past[6 + elbow] = 1.0                                             # ...and moving out
    q_random, v_random = random_state(robot, rng)
    return {
        "neutral_on_limits": (robot.neutral(), np.zeros(robot.nv), 1.0),   # 8 joints inside the margin: lo > hi
        "elbow_past_limit": (past, v_past, 0.2),
        "saturated_random": (q_random, 0.3 * v_random, 0.1),              # some joints near or past limits too
        "saturated_inside": (robot.safe_neutral(0.2), 0.1 * v_random, 0.1),   # torques saturate, nothing else
    }


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("case", ["neutral_on_limits", "elbow_past_limit", "saturated_random", "saturated_inside"])
def test_every_backend_on_out_of_limit_and_saturated_states(talos, solver, case):
    """A finite command within the torque box, no exception; inside the limits, the velocity bound holds too.

    Every case saturates the torques (22-31 of 32 at a bound) and all but ``saturated_inside``
    start outside a position bound (the least-violation path)."""
    robot = talos
    q, v, scale = hard_states(robot)[case]
    limits = [TorqueLimits(robot, scale=scale), JointVelocityLimits(robot, DT),
              JointPositionLimits(robot, DT, margin=0.05)]
    controller = QPController(robot, reach(robot, q), limits, solver=solver)
    tau_max, qd_max = model_limits(robot)
    for _ in range(3):   # the first step and two warm-started ones
        cmd = controller.solve(robot.state(q, v))
        assert np.all(np.isfinite(cmd.tau)) and np.all(np.isfinite(cmd.qdd))
        assert np.all(np.abs(cmd.tau) <= scale * tau_max * (1 + 1e-6) + 1e-9)
        qdd = aba(robot, q, v, cmd.tau)
        np.testing.assert_allclose(cmd.qdd, qdd, rtol=1e-6, atol=1e-6 * (1 + np.abs(qdd).max()))
        if case == "saturated_inside":
            assert not any(c.violated for c in cmd.constraints)
            assert np.all(np.abs(v[6:] + DT * qdd[6:]) <= qd_max * (1 + 1e-6))
        q, v = pin.integrate(robot.model, q, DT * v), v + DT * qdd


@pytest.mark.parametrize("solver", SOLVERS)
def test_inconsistent_bounds_are_refused_not_solved(solver):
    """``lo > hi`` in a row: ``None`` and a status, without calling the solver (OSQP used to raise)."""
    backend = make_backend(solver)
    H, g, C = np.eye(2), np.zeros(2), np.eye(2)
    x = backend.solve(H, g, C, np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    assert x is None and backend.status == "inconsistent bounds"
    x = backend.solve(H, g, C, np.array([0.5, -1.0]), np.array([1.0, 1.0]))   # then a sound problem
    np.testing.assert_allclose(x, [0.5, 0.0], atol=1e-6)
    assert backend.status == "solved"


def _two_active_bounds():
    """``min |x - (3, 3, 3)|^2`` s.t. ``x <= 1`` componentwise: three bounds to activate, optimum (1, 1, 1)."""
    return 2 * np.eye(3), -6 * np.ones(3), np.eye(3), np.full(3, -np.inf), np.ones(3)


CAPPED = {"proxsuite": lambda: ProxsuiteBackend(max_iter=1, max_iter_in=1), "osqp": lambda: OsqpBackend(max_iter=1),
          "daqp": lambda: DaqpBackend(iter_limit=1)}


@pytest.mark.parametrize("solver", list(CAPPED))
def test_a_capped_solve_is_reported(solver):
    """One iteration cannot reach the optimum: ``None`` with status ``capped``."""
    backend = CAPPED[solver]()
    assert backend.solve(*_two_active_bounds()) is None
    assert backend.status == "capped"


def test_a_capped_out_backend_is_replaced_by_the_fallback(talos):
    """The cascade counts the capped solve, and DAQP's answer stands: torques within the box."""
    q, v, scale = hard_states(talos)["saturated_inside"]
    stack, state = reach(talos, q), talos.state(q, v)
    controller = LevelByLevelCascade(talos, stack, [TorqueLimits(talos, scale=scale)], solver="osqp")
    controller.backend = OsqpBackend(max_iter=1)      # a backend that always caps out
    controller.warm_start = False
    stack.prepare(state)
    cmd = controller.solve(state)
    assert cmd.timings["capped_solves"] >= 1
    assert cmd.timings["fallback_solves"] == cmd.timings["capped_solves"]
    assert np.all(np.abs(cmd.tau) <= scale * model_limits(talos)[0] * (1 + 1e-6))


def test_the_solver_list_names_each_backend_once_and_says_what_it_is():
    assert len(SOLVERS) == len(set(SOLVERS))
    assert SOLVERS[:len(DIRECT)] == list(DIRECT)
    assert {"proxsuite", "osqp", "daqp"} <= set(SOLVERS)
    for name in SOLVERS:
        assert describe_solver(name)
    if "proxqp" in SOLVERS:
        assert "proxsuite through qpsolvers" in describe_solver("proxqp")


@pytest.mark.parametrize("controller", ["qp", "analytic"])
def test_two_fresh_controllers_give_bit_identical_torques(controller):
    """Same scenario, same simulate call: the same bits (tight_torque_reach: 1 s, saturated, ~300 QP
    solves and active-set changes). proxsuite's vectorised builds broke this; the portable one does not."""
    from qpwbc import AnalyticController

    scenario = load_scenario(Path(__file__).resolve().parent.parent / "tasks" / "tight_torque_reach.yaml")
    cls = QPController if controller == "qp" else AnalyticController
    runs = [np.array(simulate(scenario.robot, cls(scenario.robot, scenario.stack, scenario.constraints), scenario.q0,
                              scenario.v0, scenario.dt, 1.0, progress=False).tau) for _ in range(2)]
    assert runs[0].shape == (500, scenario.robot.n)
    assert np.array_equal(runs[0], runs[1])


def test_a_backend_point_outside_the_bounds_is_refused():
    """A backend's point is checked against the rows, not trusted: one that leaves a bound by more
    than ACCEPTED_EXCESS (1 + |bound|) is refused (status "inaccurate"), one inside it is returned."""
    from qpwbc.backends import ACCEPTED_EXCESS, Backend

    class Returns(Backend):
        def __init__(self, x):
            self.x = np.asarray(x, dtype=float)

        def _solve(self, H, g, C, lo, hi, key):
            self.status = "solved"
            return self.x

    H, g, C = np.eye(2), np.zeros(2), np.array([[1.0, 0.0], [0.0, 1.0]])
    lo, hi = np.array([-1.0, -np.inf]), np.array([2.0, 3.0])
    inside = Returns([2.0 + ACCEPTED_EXCESS, 0.0])   # 1e-8 past 2.0: within 1e-8 (1 + 2)
    assert inside.solve(H, g, C, lo, hi) is not None and inside.status == "solved"
    outside = Returns([0.0, 3.0 + 5 * ACCEPTED_EXCESS * (1 + 3.0)])
    assert outside.solve(H, g, C, lo, hi) is None and outside.status == "inaccurate"
