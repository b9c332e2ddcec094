"""The cascade's warm start: last step's active bounds, verified by their KKT conditions, replace
the QP backend without changing the torques.

Reference: the same cascade with ``warm_start=False``, which hands every bounded level to
proxsuite. Along the benchmark trajectory (``tasks/bench_talos.yaml``, torso_2_joint held on its
position bound from step ~950) measured here: 2336 warm-started levels and 7 backend solves in
2000 steps where the cold cascade makes 1542; torques agree to 1.2e-7 relative (proxsuite's own
accuracy: its level residuals are the larger ones).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from qpwbc import QPController
from qpwbc.level_cascade import LevelByLevelCascade
from qpwbc.level_cascade import svd
from qpwbc.sim import integrate
from qpwbc.spec import load_scenario


SCENARIO = Path(__file__).resolve().parent.parent / "tasks" / "bench_talos.yaml"
TORSO = "torso_2_joint"
TAU_RTOL = 1e-6


@pytest.fixture(scope="module")
def bench():
    return load_scenario(SCENARIO)


def rel(a, b) -> float:
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


@pytest.fixture(scope="module")
def bounded_states(bench):
    """States of the closed loop (warm cascade) from the first step the torso bound is active, plus 150 more."""
    robot, ctrl = bench.robot, QPController(bench.robot, bench.stack, bench.constraints, solver="proxsuite")
    q, v, states = bench.q0.copy(), bench.v0.copy(), []
    for k in range(1400):
        cmd = ctrl.solve(robot.state(q, v, k * bench.dt))
        if states or any(c.active for c in cmd.constraints):
            states.append((q.copy(), v.copy(), k * bench.dt))
            if len(states) == 150:
                return states
        q, v = integrate(robot, q, v, cmd.tau, bench.dt)
    pytest.fail("the torso bound never became active")


def test_warm_start_matches_the_backend_on_bounded_steps(bench, bounded_states):
    robot = bench.robot
    warm = QPController(robot, bench.stack, bench.constraints, solver="proxsuite")
    cold = QPController(robot, bench.stack, bench.constraints, solver="proxsuite", warm_start=False)
    warm_levels = backend_warm = backend_cold = at_bound = 0
    for q, v, t in bounded_states:
        state = robot.state(q, v, t)
        a, b = warm.solve(state), cold.solve(state)
        assert rel(a.tau, b.tau) < TAU_RTOL
        for la, lb in zip(a.levels, b.levels):   # lexicographically at least as good as the solver's
            assert la.residual <= lb.residual + 1e-6 * (1 + lb.residual)
        assert not any(c.violated for c in a.constraints)
        at_bound += TORSO in sum((c.joints for c in a.constraints if c.active), [])
        warm_levels += a.timings.get("warm_starts", 0)
        backend_warm += a.timings["qp_solves"]
        backend_cold += b.timings["qp_solves"]
    assert at_bound >= 0.8 * len(bounded_states)
    assert backend_cold >= at_bound
    assert warm_levels >= len(bounded_states) - 2       # the first step has no previous solution
    assert backend_warm <= 0.05 * backend_cold


def test_a_stale_active_set_is_rejected(bench, bounded_states):
    """After a step with the torso held at its lower bound (the benchmark's state, 0.05 rad above it),
    a state pushing it into its upper bound: the guess is wrong (primal or multiplier sign) and the
    backend decides; the torques equal the cold cascade's."""
    robot = bench.robot
    warm = QPController(robot, bench.stack, bench.constraints, solver="proxsuite")
    cold = QPController(robot, bench.stack, bench.constraints, solver="proxsuite", warm_start=False)
    q_low, v_low, t = bounded_states[50]
    i = robot.joint_index(TORSO)
    assert q_low[robot.joint_q_index[i]] < robot.q_min[i] + 0.06
    q_up, v_up = q_low.copy(), v_low.copy()
    q_up[robot.joint_q_index[i]] = robot.q_max[i] - 0.06
    v_up[6 + i] = 1.0
    for q, v in ((q_low, v_low), (q_up, v_up), (q_low, v_low)):
        state = robot.state(q, v, t)
        a, b = warm.solve(state), cold.solve(state)
        assert rel(a.tau, b.tau) < TAU_RTOL
        assert not any(c.violated for c in a.constraints)
    upper = robot.state(q_up, v_up, t)
    warm.solve(robot.state(q_low, v_low, t))
    cmd = warm.solve(upper)
    assert cmd.timings["qp_solves"] >= 1       # somewhere the guess failed its check


@pytest.mark.parametrize("rows, side, expected", [
    ([0], [1], [0.5, 1.0]),                    # the true active set: y = (0.5, 1), lambda_0 = 0.5 > 0
    ([0, 1], [1, -1], None),                   # y1 held at its lower bound 0.8: feasible, but lambda_1 = 0.2 pulls inwards
    ([1], [-1], None),                         # y1 at 0.8 alone: y0 = 1 breaks its upper bound 0.5
    ([0], [-1], None),                         # wrong side: y0 at -inf is no bound at all
])
def test_active_set_check_on_a_closed_form_problem(bench, rows, side, expected):
    """``min |y - (1, 1)|^2`` s.t. ``y0 <= 0.5``, ``0.8 <= y1 <= 3``: the optimum is ``(0.5, 1)`` with only
    ``y0``'s upper bound active; a guess is accepted exactly when it is that set."""
    ctrl = LevelByLevelCascade(bench.robot, bench.stack, bench.constraints)
    C, r, G, Z, x = np.eye(2), np.ones(2), np.eye(2), np.eye(2), np.zeros(2)
    lo, hi = np.array([-np.inf, 0.8]), np.array([0.5, 3.0])
    factors = (*svd(C), 2)
    y = ctrl._on_active_set(factors, r, G, Z, lo, hi, ctrl._band(lo, hi), x, np.array(rows), np.array(side))
    if expected is None:
        assert y is None
    else:
        np.testing.assert_allclose(y, expected, atol=1e-14)


@pytest.mark.parametrize("rows, side, expected", [
    ([0], [1], None),                          # y = (0.5, 0): y1 then breaks its lower bound
    ([0, 1], [1, -1], [0.5, 0.8]),             # y1's bound is absorbed by the task's null space (lambda_1 = 0)
    ([1], [-1], None),                         # y1 at 0.8 leaves y0 = 1 past 0.5
])
def test_active_set_check_with_a_null_space(bench, rows, side, expected):
    """``min (y0 - 1)^2`` (rank 1 in two unknowns) s.t. ``y0 <= 0.5``, ``0.8 <= y1 <= 3``: the optimum is
    ``y0 = 0.5`` with any ``y1`` in the bounds; the check accepts the point with both rows held."""
    ctrl = LevelByLevelCascade(bench.robot, bench.stack, bench.constraints)
    C, r, G, Z, x = np.array([[1.0, 0.0]]), np.ones(1), np.eye(2), np.eye(2), np.zeros(2)
    lo, hi = np.array([-np.inf, 0.8]), np.array([0.5, 3.0])
    y = ctrl._on_active_set((*svd(C), 1), r, G, Z, lo, hi, ctrl._band(lo, hi), x, np.array(rows), np.array(side))
    if expected is None:
        assert y is None
    else:
        np.testing.assert_allclose(y, expected, atol=1e-14)



@pytest.mark.parametrize("rows, side, expected", [
    ([0], [0], [1.0, -0.5 / np.sqrt(0.99)]),   # an equality (lo = hi) held once: its multiplier is free (here 0)
    ([0, 0], [1, -1], None),                   # the same row at "both" bounds: dependent rows, rejected
])
def test_equality_rows_and_dependent_guesses(bench, rows, side, expected):
    """``min (y0 - 1)^2`` s.t. ``0.1 y0 + sqrt(0.99) y1 = -0.4``: the optimum is ``y0 = 1``,
    ``y1 = -0.5 / sqrt(0.99)``. Listing the row twice (upper and lower) made ``P^T D_p`` rounding
    noise and gave ``y = (-4, 0)`` before the rank check on ``G_W Z``."""
    ctrl = LevelByLevelCascade(bench.robot, bench.stack, bench.constraints)
    C, r, Z, x = np.array([[1.0, 0.0]]), np.ones(1), np.eye(2), np.zeros(2)
    G, lo, hi = np.array([[0.1, np.sqrt(0.99)]]), np.array([-0.4]), np.array([-0.4])
    y = ctrl._on_active_set((*svd(C), 1), r, G, Z, lo, hi, ctrl._band(lo, hi), x, np.array(rows), np.array(side))
    if expected is None:
        assert y is None
    else:
        np.testing.assert_allclose(y, expected, atol=1e-14)


def test_active_rows_mark_equalities_once(bench):
    """A row with ``lo = hi`` at its bound is one equality (side 0), not an upper and a lower row."""
    G, x = np.eye(3), np.array([0.5, -1.0, 0.2])
    lo, hi = np.array([0.5, -1.0, -1.0]), np.array([0.5, 2.0, 1.0])
    rows, side = LevelByLevelCascade._active_rows(3, G, lo, hi, x)
    assert rows.tolist() == [0, 1] and side.tolist() == [0, -1]
