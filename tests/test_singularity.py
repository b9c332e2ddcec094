"""The singularity-robust inverse (docs/theory.md, section 9): bounded, continuous torques through
singular configurations, the same in both controllers inside and outside the damping band, and a
level status that does not chatter.

Measured on the shipped scenarios (printed by the tests):

- ``singular_chest``: undamped, the run diverges (tests/test_sim.py); damped, the torques stay
  below 190 N m, the step across the rank change (rank 2 -> 3 at step 1) moves them by 0.69 N m
  against at most 0.48 N m a step in the smooth stretch after the band, and the chest's error is back
  under 1e-3 rad.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import decomposed_matrices
from qpwbc import AnalyticController, QPController
from qpwbc.singularity import DEFAULT_BAND
from qpwbc.sim import simulate
from qpwbc.spec import load_scenario


def rel(a, b) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def rho_of(S: np.ndarray) -> float:
    """rho = r / sqrt(tr S tr S^-1), from the matrix the analytic controller decomposed (numpy)."""
    return len(S) / np.sqrt(np.trace(S) * np.trace(np.linalg.inv(S)))


@pytest.fixture(scope="module")
def chest_runs():
    scenario = load_scenario("singular_chest")
    runs = {}
    for controller in (QPController(scenario.robot, scenario.stack), AnalyticController(scenario.robot, scenario.stack)):
        runs[controller.name] = simulate(scenario.robot, controller, scenario.q0, scenario.v0, scenario.dt,
                                         scenario.duration, progress=False)
    return scenario, runs


def test_the_chest_leaves_its_singular_pose_with_bounded_continuous_torques(chest_runs):
    """From the singular neutral pose (rank 2), through the band, to ok: torques bounded (190 N m,
    where the undamped run diverges), no jump across the rank change beyond 2x the smooth stretch's
    largest step, the statuses in order without chatter, the chest's error recovered."""
    scenario, runs = chest_runs
    for name, log in runs.items():
        tau = log.arrays("tau")
        jumps = np.abs(np.diff(tau, axis=0)).max(axis=1)
        status = [levels[2].status for levels in log.levels]
        rank = [levels[2].rank for levels in log.levels]
        assert status[0] == "singular" and rank[0] == 2 and rank[1] == 3
        # singular -> near-singular -> ok, each entered once: no chatter
        changes = [s for i, s in enumerate(status) if i == 0 or s != status[i - 1]]
        assert changes == ["singular", "near-singular", "ok"], changes
        leave = status.index("ok")
        smooth = jumps[leave + 5:leave + 200].max()
        print(f"\n{name}: max |tau| {np.abs(tau).max():.1f} N m, jump at the rank change {jumps[0]:.3g}, "
              f"largest in the band {jumps[1:leave].max():.3g}, smooth stretch {smooth:.3g} N m/step, "
              f"band left at step {leave}")
        assert np.isfinite(tau).all() and np.abs(tau).max() < 190.0
        assert jumps[0] < 2 * smooth
        assert log.task_errors["chest"][-1] < 1e-3


def test_both_controllers_damp_alike_along_the_run(chest_runs):
    """QP and analytic closed loops agree step by step through the band (1e-6 relative)."""
    _, runs = chest_runs
    qp, analytic = runs["qp"].arrays("tau"), runs["analytic"].arrays("tau")
    worst = max(rel(a, b) for a, b in zip(qp, analytic))
    print(f"\nsingular_chest, QP vs analytic: worst step {worst:.2e}")
    assert worst < 1e-6


@pytest.fixture(scope="module")
def chest_scenario():
    return load_scenario("singular_chest")


def near_singular_state(robot, angle: float, rng):
    """The neutral pose (where the chest level is singular under the hands) moved by ``angle`` [rad]
    along a random unit direction of the joints, with a random base twist (non-zero momentum):
    rho of the chest level goes to 0 with the angle."""
    q = robot.neutral()
    direction = rng.standard_normal(robot.n)
    q[7:] += angle * direction / np.linalg.norm(direction)
    v = np.zeros(robot.nv)
    v[:6] = 0.1 * rng.standard_normal(6)
    return robot.state(q, v)


@pytest.mark.parametrize("angle", [1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 0.3])
def test_agreement_inside_and_outside_the_band(chest_scenario, angle):
    """States next to the chest's singular pose, driven towards it by the angle: rho of the chest
    level (checked against numpy on the decomposed matrix) falls through the band as the angle
    shrinks. Both controllers give the same torques: 1e-6 relative inside the band, 1e-9 outside;
    the damping is zero exactly outside, ``a (band^2 - rho^2)`` inside."""
    robot, stack = chest_scenario.robot, chest_scenario.stack
    state = near_singular_state(robot, angle, np.random.default_rng(int(angle * 1e7)))
    analytic, qp = AnalyticController(robot, stack), QPController(robot, stack)
    a, c = analytic.solve(state), qp.solve(state)
    S = decomposed_matrices(robot, stack, state)[2]
    rho = rho_of(S)
    inside = rho < DEFAULT_BAND
    print(f"\nangle {angle:g}: rho {rho:.3g}, {'inside' if inside else 'outside'} the band, "
          f"damping {a.levels[2].damping:.3g}, QP vs analytic {rel(c.tau, a.tau):.2e}")
    assert a.levels[2].ratio == pytest.approx(rho, rel=1e-6)
    assert c.levels[2].ratio == pytest.approx(rho, rel=1e-6)
    assert (a.levels[2].status == "near-singular") == inside == (c.levels[2].status == "near-singular")
    expected = np.sqrt(max(0.0, DEFAULT_BAND ** 2 - rho ** 2))     # lambda / sqrt(a)
    assert a.levels[2].damping == pytest.approx(expected, rel=1e-6, abs=1e-15)
    assert c.levels[2].damping == pytest.approx(expected, rel=1e-6, abs=1e-15)
    assert rel(c.tau, a.tau) < (1e-6 if inside else 1e-9)


def test_the_band_covers_the_states_next_to_the_singularity(chest_scenario):
    """The parametrised angles above do visit both sides of the band (so both tolerances are used)."""
    robot, stack = chest_scenario.robot, chest_scenario.stack
    analytic = AnalyticController(robot, stack)
    rhos = [analytic.solve(near_singular_state(robot, x, np.random.default_rng(int(x * 1e7)))).levels[2].ratio
            for x in (1e-6, 0.3)]
    assert rhos[0] < DEFAULT_BAND < rhos[1]


def test_hysteresis_keeps_the_status_until_rho_clears_the_margin(chest_scenario):
    """rho just above the band: ok from a fresh controller, but near-singular for one that was inside
    the band the step before (it leaves only above band (1 + hysteresis)); reset() forgets."""
    robot, stack = chest_scenario.robot, chest_scenario.stack

    def state_at(angle):
        return near_singular_state(robot, angle, np.random.default_rng(5))

    probe = AnalyticController(robot, stack)
    angles = np.geomspace(1e-7, 1.0, 300)
    rhos = np.array([probe.solve(state_at(x)).levels[2].ratio for x in angles])
    between = angles[(rhos > DEFAULT_BAND * 1.05) & (rhos < DEFAULT_BAND * 1.2)][0]
    for make in (AnalyticController, QPController):
        fresh, warm = make(robot, stack), make(robot, stack)
        assert fresh.solve(state_at(between)).levels[2].status == "ok"
        assert warm.solve(state_at(1e-5)).levels[2].status == "near-singular"
        assert warm.solve(state_at(between)).levels[2].status == "near-singular"
        warm.reset()
        assert warm.solve(state_at(between)).levels[2].status == "ok"
