"""The singularity-robust inverse (docs/theory.md, section 9): bounded, continuous torques through
singular configurations, the same in every controller and solver inside and outside the damping
band, a level status that does not chatter, and a level's own band.

Measured on the shipped scenarios (printed by the tests):

- ``singular_chest`` (chest level band 0.1): undamped, the run diverges (tests/test_sim.py);
  damped, the torques never exceed the first step's 65 N m, the step across the rank change
  (rank 2 -> 3 at step 1) moves them by 0.62 N m and the largest step in the band is 1.52 N m,
  against 1.31 N m in the smooth stretch after it; the chest's error is back under 1e-3 rad.
- ``through_singularity`` (hand level band 0.1): the hand reaches the farthest point of the arm's
  workspace (rho 1.8e-3), the torques stay within 0.42 of Talos' limits, the largest step is
  0.074 N m in the band against 0.034 N m on the approach and 1.12 N m across the return ramp; the
  hand is back within 1e-3 m 2.27 s after the switch.
- Halving dt halves the largest step over both windows (ratios 0.518, 0.523): the torques have no
  step of their own, only a rate (1.5 and 1.1 kN m/s).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import decomposed_matrices
from test_schedule import largest_step, ramp_steps
from qpwbc import AnalyticController, QPController
from qpwbc.errors import QpwbcError
from qpwbc.stack import Level, Stack
from qpwbc.sim import simulate
from qpwbc.spec import load_scenario


def rel(a, b) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def rho_of(S: np.ndarray) -> float:
    """rho = r / sqrt(tr S tr S^-1), from the matrix the analytic controller decomposed (numpy)."""
    return len(S) / np.sqrt(np.trace(S) * np.trace(np.linalg.inv(S)))


def closed_loops(name: str):
    """The scenario and its whole run under each controller, by controller name."""
    scenario = load_scenario(name)
    runs = {}
    for controller in (QPController(scenario.robot, scenario.stack), AnalyticController(scenario.robot, scenario.stack)):
        runs[controller.name] = simulate(scenario.robot, controller, scenario.q0, scenario.v0, scenario.dt,
                                         scenario.duration, progress=False)
    return scenario, runs


@pytest.fixture(scope="module")
def chest_runs():
    return closed_loops("singular_chest")


def test_the_chest_leaves_its_singular_pose_with_bounded_continuous_torques(chest_runs):
    """From the singular neutral pose (rank 2), through the chest level's band (0.1), to ok: the
    torques never exceed the first step's (the reach's demand from rest; undamped the run diverges),
    no jump across the rank change or the band beyond 2x the smooth stretch's largest step, the
    statuses in order without chatter, the chest's error recovered under 1e-3 rad."""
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
        assert np.isfinite(tau).all() and np.abs(tau[1:]).max() <= np.abs(tau[0]).max()
        assert jumps[0] < 2 * smooth and jumps[1:leave + 5].max() < 2 * smooth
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


def chest_band(scenario) -> float:
    """The chest level's own band (singular_chest.yaml gives it 0.1)."""
    return scenario.stack.levels[2].band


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
    rho, band = rho_of(S), chest_band(chest_scenario)
    inside = rho < band
    print(f"\nangle {angle:g}: rho {rho:.3g}, {'inside' if inside else 'outside'} the band, "
          f"damping {a.levels[2].damping:.3g}, QP vs analytic {rel(c.tau, a.tau):.2e}")
    assert a.levels[2].ratio == pytest.approx(rho, rel=1e-6)
    assert c.levels[2].ratio == pytest.approx(rho, rel=1e-6)
    assert (a.levels[2].status == "near-singular") == inside == (c.levels[2].status == "near-singular")
    expected = np.sqrt(max(0.0, band ** 2 - rho ** 2))     # lambda / sqrt(a)
    assert a.levels[2].damping == pytest.approx(expected, rel=1e-6, abs=1e-15)
    assert c.levels[2].damping == pytest.approx(expected, rel=1e-6, abs=1e-15)
    assert rel(c.tau, a.tau) < (1e-6 if inside else 1e-9)


def test_the_band_covers_the_states_next_to_the_singularity(chest_scenario):
    """The parametrised angles above do visit both sides of the band (so both tolerances are used)."""
    robot, stack = chest_scenario.robot, chest_scenario.stack
    analytic = AnalyticController(robot, stack)
    rhos = [analytic.solve(near_singular_state(robot, x, np.random.default_rng(int(x * 1e7)))).levels[2].ratio
            for x in (1e-6, 0.3)]
    assert rhos[0] < chest_band(chest_scenario) < rhos[1]


def test_hysteresis_keeps_the_status_until_rho_clears_the_margin(chest_scenario):
    """rho just above the band: ok from a fresh controller, but near-singular for one that was inside
    the band the step before (it leaves only above band (1 + hysteresis)); reset() forgets."""
    robot, stack = chest_scenario.robot, chest_scenario.stack

    def state_at(angle):
        return near_singular_state(robot, angle, np.random.default_rng(5))

    probe = AnalyticController(robot, stack)
    angles = np.geomspace(1e-7, 1.0, 300)
    rhos = np.array([probe.solve(state_at(x)).levels[2].ratio for x in angles])
    band = chest_band(chest_scenario)
    between = angles[(rhos > band * 1.05) & (rhos < band * 1.2)][0]
    for make in (AnalyticController, QPController):
        fresh, warm = make(robot, stack), make(robot, stack)
        assert fresh.solve(state_at(between)).levels[2].status == "ok"
        assert warm.solve(state_at(1e-5)).levels[2].status == "near-singular"
        assert warm.solve(state_at(between)).levels[2].status == "near-singular"
        warm.reset()
        assert warm.solve(state_at(between)).levels[2].status == "ok"


# --- an arm driven to full stretch and back (tasks/through_singularity.yaml) -------------------------
STRETCH_END = 3.0   # the schedule's switch from the stretch target to the way back [s]


@pytest.fixture(scope="module")
def stretch_runs():
    return closed_loops("through_singularity")


def test_the_arm_reaches_full_stretch_and_comes_back(stretch_runs):
    """The hand reaches the farthest point of its workspace (error < 1e-3 m), where its level falls
    deep into the band (rho < 5e-3, against 0.8 at the start); the torques stay inside the model's
    limits though none is imposed; through the band no step exceeds 3x the smooth approach's largest
    (the ramp's steps are bounded in tests/test_schedule.py, and both are O(dt): below); once the target is back inside the workspace the hand gets there (recovery, < 1e-3 m), and
    the level's status goes ok -> near-singular -> ok, each once."""
    scenario, runs = stretch_runs
    switch = int(round(STRETCH_END / scenario.dt))
    for name, log in runs.items():
        tau = log.arrays("tau")
        jumps = np.abs(np.diff(tau, axis=0)).max(axis=1)
        rho = np.array([levels[0].ratio for levels in log.levels])
        status = [levels[0].status for levels in log.levels]
        changes = [(i, s) for i, s in enumerate(status) if i == 0 or s != status[i - 1]]
        stretch, back = np.array(log.task_errors["stretch"]), np.array(log.task_errors["back"])
        recovered = switch + int(np.argmax(back[switch:] < 1e-3))
        enter = changes[1][0]
        print(f"\n{name}: rho min {rho.min():.2g} at {rho.argmin() * scenario.dt:.3f} s, stretch error "
              f"{stretch[switch - 1]:.2g} m, statuses {changes}, max |tau| / tau_max "
              f"{(np.abs(tau) / scenario.robot.tau_max).max():.2f}, largest step: approach "
              f"{jumps[100:enter].max():.3g}, band {jumps[enter:switch].max():.3g}, ramp and band exit "
              f"{jumps[switch:switch + 300].max():.3g} N m; back under 1e-3 m {(recovered - switch) * scenario.dt:.2f} s "
              f"after the switch")
        assert np.isfinite(tau).all() and (np.abs(tau) <= scenario.robot.tau_max).all()
        assert stretch[switch - 1] < 1e-3 and rho.min() < 5e-3 and rho[0] > 0.5
        assert [s for _, s in changes] == ["ok", "near-singular", "ok"]
        assert jumps[enter - 50:switch].max() < 3 * jumps[100:enter].max()
        assert back[recovered] < 1e-3 and (back[recovered:] < 1e-3).all()


def test_both_controllers_agree_through_the_stretch(stretch_runs):
    """QP and analytic closed loops agree step by step, in and out of the band (1e-6 relative)."""
    _, runs = stretch_runs
    worst = max(rel(a, b) for a, b in zip(runs["qp"].arrays("tau"), runs["analytic"].arrays("tau")))
    print(f"\nthrough_singularity, QP vs analytic: worst step {worst:.2e}")
    assert worst < 1e-6


@pytest.mark.parametrize("name, window, level", [("singular_chest", (0.0, 0.2), 2),
                                                 ("through_singularity", (2.9, 3.4), 0)])
def test_halving_dt_halves_the_largest_step(name, window, level):
    """The guarantee behind "continuous": the torques are a continuous function of the state and of
    time (lambda^2 is continuous in rho, the ramp's blend is C^1), so the largest per-step change over
    a window holding a rank change, a band edge or a switch shrinks in proportion to dt. A
    discontinuity (an undamped rank switch, a step in the stack) would keep its size."""
    scenario = load_scenario(name)
    largest = []
    for dt in (scenario.dt, scenario.dt / 2):
        log = simulate(scenario.robot, AnalyticController(scenario.robot, scenario.stack), scenario.q0, scenario.v0,
                       dt, window[1], progress=False)
        t, tau = log.arrays("t"), log.arrays("tau")
        inside = t[:-1] >= window[0]
        largest.append(np.abs(np.diff(tau, axis=0)).max(axis=1)[inside].max())
        statuses = {levels[level].status for levels in log.levels}
        assert "near-singular" in statuses and "ok" in statuses   # the window crosses the band's edge
    print(f"\n{name}: largest step {largest[0]:.3g} N m at dt, {largest[1]:.3g} at dt/2 "
          f"(ratio {largest[1] / largest[0]:.3f}); torque rate {largest[0] / scenario.dt:.0f} N m/s")
    assert 0.4 < largest[1] / largest[0] < 0.6


def test_a_level_band_overrides_the_controller_band(chest_scenario):
    """The chest level's own band (0.1) damps it whatever the controller's ``band`` (0 here: never
    damp), in both controllers alike; the levels without a band of their own take the controller's."""
    robot, stack = chest_scenario.robot, chest_scenario.stack
    state = near_singular_state(robot, 1e-3, np.random.default_rng(3))
    for make in (AnalyticController, QPController):
        levels = make(robot, stack, band=0.0).solve(state).levels
        assert levels[2].status == "near-singular" and levels[2].damping > 0.09
        assert levels[0].damping == levels[1].damping == 0.0
    a = AnalyticController(robot, stack, band=0.0).solve(state)
    c = QPController(robot, stack, band=0.0).solve(state)
    assert rel(c.tau, a.tau) < 1e-6


@pytest.mark.parametrize("band", [-0.1, 0.9, float("nan"), "wide"])
def test_a_level_band_outside_its_range_is_refused(chest_scenario, band):
    with pytest.raises(QpwbcError, match=r"band: expected a number in \[0, 0.5\]"):
        Level(chest_scenario.stack.levels[0].tasks, band=band)
    assert Stack([Level(chest_scenario.stack.levels[0].tasks, band=0.2)]).levels[0].band == 0.2


@pytest.mark.parametrize("solver", ["proxsuite", "daqp"])
@pytest.mark.parametrize("angle", [1e-5, 1e-3, 0.3])
def test_the_level_by_level_backends_damp_alike(chest_scenario, solver, angle):
    """The level-by-level backends measure and damp each level as the other controllers do (the same
    rho, damping and status, from the core's definition): equal torques inside the band (1e-6) and
    outside it (1e-9)."""
    robot, stack = chest_scenario.robot, chest_scenario.stack
    state = near_singular_state(robot, angle, np.random.default_rng(int(angle * 1e7)))
    a = AnalyticController(robot, stack).solve(state)
    b = QPController(robot, stack, solver=solver).solve(state)
    inside = a.levels[2].ratio < chest_band(chest_scenario)
    for x, y in zip(a.levels, b.levels):
        assert (x.rank, x.status) == (y.rank, y.status)
        assert y.ratio == pytest.approx(x.ratio, rel=1e-6) and y.damping == pytest.approx(x.damping, rel=1e-6, abs=1e-12)
    print(f"\n{solver}, angle {angle:g}: rho {a.levels[2].ratio:.3g}, vs analytic {rel(b.tau, a.tau):.2e}")
    assert rel(b.tau, a.tau) < (1e-6 if inside else 1e-9)


def test_a_level_by_level_backend_leaves_the_singular_chest_like_the_core(chest_runs):
    """proxsuite level by level through singular_chest's band: the same closed loop as the
    hierarchical solver's (1e-6 relative per step)."""
    scenario, runs = chest_runs
    log = simulate(scenario.robot, QPController(scenario.robot, scenario.stack, solver="proxsuite"), scenario.q0,
                   scenario.v0, scenario.dt, 0.3, progress=False)
    reference = runs["qp"].arrays("tau")
    worst = max(rel(a, b) for a, b in zip(log.arrays("tau"), reference))
    print(f"\nsingular_chest, proxsuite level by level vs hierarchical: worst step {worst:.2e}")
    assert worst < 1e-6


def test_the_return_ramp_keeps_the_stated_switch_bound(stretch_runs):
    """Across the ramp that swaps the stretch target for the way back (the hand leaving its band
    inside it), the largest per-step change stays under section 8's bound: each configuration's own
    largest step plus 1.5 dt / T max |Gamma_back - Gamma_stretch|, both solved on the run's states."""
    scenario, runs = stretch_runs
    stretch, back, posture = scenario.stack.tasks
    hand = scenario.stack.levels[0]
    statics = {name: Stack([Level([task], hand.name, hand.band), posture]) for name, task in
               (("stretch", stretch), ("back", back))}
    (at, ramp), = ((change.start, change.ramp) for change in scenario.stack.timeline.changes)
    for name, log in runs.items():
        t, tau = log.arrays("t"), log.arrays("tau")
        steps = ramp_steps(t, at, ramp)
        window = range(steps.start, steps.stop + 1)
        make = QPController if name == "qp" else AnalyticController
        commands = {key: np.array([controller.solve(scenario.robot.state(log.q[k], log.v[k], t[k])).tau for k in window])
                    for key, controller in ((key, make(scenario.robot, stack)) for key, stack in statics.items())}
        smooth = max(np.abs(np.diff(c, axis=0)).max() for c in commands.values())
        gap = float(np.abs(commands["back"] - commands["stretch"]).max())
        bound = smooth + 1.5 * scenario.dt / ramp * gap
        jump = largest_step(tau, steps)
        print(f"\n{name}: ramp at {at:g} s over {ramp:g} s: largest step {jump:.3g} N m, bound {bound:.3g} "
              f"(own steps {smooth:.3g}, gap {gap:.3g} N m)")
        assert jump <= bound * (1 + 1e-9) + 1e-9
