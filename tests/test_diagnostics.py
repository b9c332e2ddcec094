"""What the reports say: the cause of a divergence, the spectrum a level's column holds, what an
analytic run breaks, and the closed loop's arguments. Reference values are computed here: the
sampled PD loop by iterating its recurrence, limit violations from the pinocchio model."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import scipy.linalg
import pytest

from qpwbc import AnalyticController, PositionTask, PostureTask, QPController, QpwbcError, Stack, load_scenario
from qpwbc.sim import Log, sampled_loop_growth, simulate
from qpwbc.stats import format_run, summarize_run

ROOT = Path(__file__).resolve().parent.parent
HAND = "gripper_right_base_link"


def iterated_growth(kp: float, kd: float, dt: float, steps: int = 4000) -> float:
    """The error's growth per step, measured by running ``e+ = e + dt ed + dt^2 a / 2``, ``ed+ = ed + dt a``
    with ``a = -kp e - kd ed`` from ``(1, 0)`` and ``(0, 1)``: the largest ``|x_N|^(1/N)``."""
    rates = []
    for e, ed in ((1.0, 0.0), (0.0, 1.0)):
        log_norm = 0.0
        for _ in range(steps):
            a = -kp * e - kd * ed
            e, ed = e + dt * ed + dt * dt * a / 2, ed + dt * a
            norm = np.hypot(e, ed)
            log_norm += np.log(norm)
            e, ed = e / norm, ed / norm
        rates.append(np.exp(log_norm / steps))
    return max(rates)


@pytest.mark.parametrize("kp, kd", [(25.0, 10.0), (1e5, 632.0), (2.6e5, 1020.0), (4.0, 0.0), (1e6, 2e3), (400.0, 1e3)])
def test_sampled_loop_growth_matches_the_iterated_recurrence(kp, kd):
    dt = 0.002
    assert sampled_loop_growth(kp, kd, dt)[0] == pytest.approx(iterated_growth(kp, kd, dt), rel=2e-3)


def test_critically_damped_gains_turn_unstable_at_kp_dt2_1():
    dt = 0.002
    for factor, stable in ((0.98, True), (1.02, False)):
        kp = factor / dt ** 2
        assert (sampled_loop_growth(kp, 2 * np.sqrt(kp), dt)[0] <= 1) == stable
    assert np.isinf(sampled_loop_growth(np.inf, 1.0, dt)[0])


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")   # the divergence itself
def test_a_divergence_from_a_huge_gain_names_the_gain(talos):
    """kp = 1e300 used to be blamed on 'a near-singular task'."""
    q = talos.safe_neutral()
    state = talos.state(q, np.zeros(talos.nv))
    hand = PositionTask.from_state(state, HAND, offset=[0.1, 0.0, 0.1], kp=1e300, name="right_hand")
    controller = QPController(talos, Stack([hand, PostureTask(np.zeros(talos.n))]))
    with pytest.raises(QpwbcError) as info:
        simulate(talos, controller, q, np.zeros(talos.nv), 0.002, 0.1, progress=False)
    message = str(info.value)
    assert "task 'right_hand': kp = 1e+300" in message and "unstable at dt = 0.002" in message
    assert "singular" not in message


@pytest.mark.parametrize("arguments, field", [
    (dict(duration=float("nan")), "duration"), (dict(duration=0.0), "duration"), (dict(duration=-1.0), "duration"),
    (dict(duration=1e9), "duration"), (dict(duration=0.0005), "duration"), (dict(dt=0.0), "dt"),
    (dict(dt=float("inf")), "dt"), (dict(substeps=0), "substeps"), (dict(substeps=1.5), "substeps"),
    (dict(integrator="rk5"), "integrator"),
])
def test_simulate_checks_its_arguments(talos, arguments, field):
    controller = AnalyticController(talos, Stack([PostureTask(np.zeros(talos.n))]))
    call = dict(dt=0.002, duration=0.01, substeps=1, integrator="rk4") | arguments
    with pytest.raises(QpwbcError) as info:
        simulate(talos, controller, talos.safe_neutral(), np.zeros(talos.nv), call.pop("dt"), call.pop("duration"),
                 progress=False, **call)
    assert info.value.field == field


def test_the_level_column_is_named_for_what_it_holds(talos):
    """The cascade's levels hold the QR pivots of J* Z, the analytic controller's eigenvalues of L."""
    state = talos.state(talos.safe_neutral(), np.zeros(talos.nv))
    stack = Stack([PositionTask.from_state(state, HAND, offset=[0.1, 0, 0]), PostureTask(np.zeros(talos.n))])
    qp, analytic = QPController(talos, stack).solve(state), AnalyticController(talos, stack).solve(state)
    assert {lv.spectrum for lv in qp.levels} == {"QR pivot"}
    assert {lv.spectrum for lv in analytic.levels} == {"eigenvalue"}
    assert qp.dump_status().splitlines()[0].split()[3:5] == ["min", "piv"]
    assert analytic.dump_status().splitlines()[0].split()[3:5] == ["min", "eig"]
    # the hand level (3 x n, Z = I) in the cascade's metric coordinates z = U qdd_r (A* = U^T U): the
    # smallest pivot of the column-pivoted QR of (J* U^-1)^T (LAPACK's dgeqp3), which brackets the
    # smallest dynamically consistent singular value (sqrt of the smallest eigenvalue of
    # J* A*^-1 J*^T, the analytic controller's) within a factor sqrt(3) (r = 3 rows)
    J_star, _ = state.reduce(state.frame_jacobian(talos.frame_id(HAND))[:3], np.zeros(3))
    U = np.linalg.cholesky(state.A_star).T
    metric = scipy.linalg.solve_triangular(U, J_star.T, trans="T")   # (J* U^-1)^T = U^-T J*^T
    pivots = np.abs(np.diag(scipy.linalg.qr(metric, mode="r", pivoting=True)[0]))
    assert qp.levels[0].min_kept == pytest.approx(pivots[-1], rel=1e-9)
    sigma = np.sqrt(np.linalg.eigvalsh(J_star @ np.linalg.solve(state.A_star, J_star.T))[0])
    assert sigma == pytest.approx(np.sqrt(analytic.levels[0].min_kept), rel=1e-9)
    assert sigma <= qp.levels[0].min_kept * (1 + 1e-12) <= np.sqrt(3) * sigma


@pytest.fixture(scope="module")
def analytic_tight_run():
    scenario = load_scenario(ROOT / "tasks" / "tight_torque_reach.yaml")
    controller = AnalyticController(scenario.robot, scenario.stack, scenario.constraints)
    log = simulate(scenario.robot, controller, scenario.q0, scenario.v0, scenario.dt, 0.2, progress=False)
    return scenario, controller, log


def test_an_analytic_run_that_breaks_the_limits_says_so(analytic_tight_run):
    """The steps where |tau| exceeds 10 % of the URDF effort limits, counted from the model here."""
    scenario, controller, log = analytic_tight_run
    effort = np.array(scenario.robot.model.effortLimit[6:])
    tau_max = 0.1 * np.where(effort > 0, effort, np.inf)
    expected = int(np.sum(np.any(np.abs(log.arrays("tau")) > tau_max * (1 + 1e-6), axis=1)))
    assert expected > 0
    summary = summarize_run(log, scenario, controller)
    assert summary["constraint_violated_steps"]["torque_limits"] == expected
    assert summary["imposes_constraints"] is False
    text = format_run(summary)
    assert f"violated on {expected} of {summary['steps']} steps" in text
    assert "imposes no constraint" in text


def test_every_log_field_is_documented():
    doc = Log.__doc__
    for field in dataclasses.fields(Log):
        assert f"``{field.name}``" in doc, field.name
