"""Closed-loop simulation (qpwbc.sim) against conservation laws and closed forms (docs/theory.md section 6).

Nothing here trusts the code under test for a reference value: momenta are summed body by body
from pinocchio's kinematics on a fresh ``Data``, the mass from ``computeTotalMass``, the free
fall and the reach error from closed forms.

Derived drift bound
-------------------
Without gravity the base wrench is zero, so the total spatial momentum ``h`` about the world
origin is exactly conserved and the CoM moves uniformly, ``c(t) = c(0) + p(0) t / M``, whatever
torques the controller applies. Any drift is integration error. The torques are held over a
control period and the integrator steps tile it, so every step integrates a smooth ODE. For a
one-step method of order ``p`` with step ``h`` the local error is
``<= C (omega h)^(p+1) X`` and the global error on ``[0, T]`` (Lipschitz constant ``omega``)
``<= C (omega h)^p (exp(omega T) - 1) X``, where

- ``omega`` [1/s] is the fastest rate of the closed loop: the reach's damping
  ``kd = 2 sqrt(kp) = 10 1/s`` (poles at -5, twice); the base twist used here (0.62 rad/s) and
  the joint rates are slower;
- ``X`` is the scale of the terms summed into the conserved quantity: for momentum the largest
  ``sum_i |h_i|`` over the bodies, for the CoM the farthest any body's CoM travels;
- ``C = 1`` (RK4's error constant is about 1/120 and the semi-implicit Euler's 1/2).

At ``omega h = 0.02``, ``T = 0.2 s``: RK4 ``<= 1.0e-6 X``, Euler ``<= 0.13 X``. Halving ``h``
divides the error by ``2^p``: ``> 8`` is asserted for RK4 (order >= 3 seen), ``1.6 .. 2.5`` for
Euler (order 1).
"""
from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from conftest import random_state
from qpwbc import QPController, QpwbcError, Robot
from qpwbc.compare import compare, format_compare
from qpwbc.sim import plant_acceleration, simulate
from qpwbc.spec import load_scenario

ROOT = Path(__file__).resolve().parent.parent
REACH = ROOT / "tasks" / "free_space_reach.yaml"

OMEGA = 10.0          # [1/s] fastest closed-loop rate: kd = 2 sqrt(25) of the reach
T_RUN = 0.2           # [s] simulated time of every conservation run
BASE_TWIST = [0.1, -0.05, 0.08, 0.3, -0.2, 0.5]   # [m/s, rad/s] base frame: non-zero momentum
ORDER = {"rk4": 4, "euler": 1}
G = 9.81


def drift_bound(order: int, h: float, scale: float, T: float = T_RUN) -> float:
    """Global error bound ``(omega h)^p (exp(omega T) - 1) X`` of an order-``p`` method (see module doc)."""
    return (OMEGA * h) ** order * np.expm1(OMEGA * T) * scale


def body_momenta(model, q, v):
    """Each body's spatial momentum about the world origin, world axes (6 x nbodies), and each body's CoM."""
    data = model.createData()
    pin.forwardKinematics(model, data, q, v)
    h = np.array([data.oMi[i].act(model.inertias[i] * data.v[i]).vector for i in range(1, model.njoints)])
    c = np.array([data.oMi[i].act(model.inertias[i].lever) for i in range(1, model.njoints)])
    return h, c


@pytest.fixture(scope="module")
def reach():
    return load_scenario(REACH)


@pytest.fixture(scope="module")
def run(reach):
    """Closed loop of the reach (QP) for ``T_RUN``, cached per (case, integrator, substeps)."""

    @lru_cache(maxsize=None)
    def _run(case: str, integrator: str, substeps: int):
        v0 = reach.v0.copy()
        if case == "twist":
            v0[:6] = BASE_TWIST
        ctrl = QPController(reach.robot, reach.stack, reach.constraints)
        log = simulate(reach.robot, ctrl, reach.q0, v0, reach.dt, T_RUN, substeps=substeps,
                       integrator=integrator, progress=False)
        return measure(reach.robot.model, log)

    return _run


def measure(model, log) -> dict:
    """Momentum and CoM drifts of a log, against the independent body sums at ``t = 0``."""
    mass = pin.computeTotalMass(model)
    t = log.arrays("t")
    q, v = log.arrays("q"), log.arrays("v")
    per_body = [body_momenta(model, q[k], v[k]) for k in range(len(t))]
    h = np.array([hb.sum(axis=0) for hb, _ in per_body])
    com = np.array([(np.array([model.inertias[i].mass for i in range(1, model.njoints)]) @ cb) / mass
                    for _, cb in per_body])
    com_ref = com[0] + np.outer(t, h[0, :3] / mass)        # uniform motion, p(0) / M
    return {
        "t": t, "h": h, "com": com, "log_momentum": log.arrays("momentum"), "log_com": log.arrays("com"),
        "momentum_drift": float(np.max(np.linalg.norm(h - h[0], axis=1))),
        "com_drift": float(np.max(np.linalg.norm(com - com_ref, axis=1))),
        "momentum_scale": float(max(np.linalg.norm(hb, axis=1).sum() for hb, _ in per_body)),
        "com_scale": float(max(np.linalg.norm(cb - per_body[0][1], axis=1).max() for _, cb in per_body)),
    }


# --- the plant ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def humanoid_with_gravity():
    return Robot(pin.buildSampleModelHumanoid(), "sample_humanoid", gravity=True)


def test_the_cores_forward_dynamics_refuses_arrays_of_the_wrong_size(talos):
    """``robot.forward_dynamics`` names the sizes it expects instead of reading past an array."""
    q, v = talos.neutral(), np.zeros(talos.nv)
    with pytest.raises(ValueError, match=f"sizes {talos.nq}, {talos.nv} and {talos.nv}"):
        talos.forward_dynamics.acceleration(q, v, np.zeros(talos.n))


@pytest.mark.parametrize("name", ["talos", "sample_humanoid", "sample_humanoid_gravity"])
def test_plant_acceleration_is_aba_with_zero_base_wrench(name, talos, sample_humanoid, humanoid_with_gravity):
    """``qdd = ABA(q, v, (0, Gamma))``, ``= A^-1 (S^T Gamma - h)`` and ``rnea(q, v, qdd) = (0, Gamma)``."""
    robot = {"talos": talos, "sample_humanoid": sample_humanoid, "sample_humanoid_gravity": humanoid_with_gravity}[name]
    model = robot.model
    rng = np.random.default_rng(7)
    for _ in range(3):
        q, v = random_state(robot, rng)
        tau = 10.0 * rng.normal(size=robot.n)
        qdd = plant_acceleration(robot, q, v, tau)
        tau_full = np.concatenate([np.zeros(6), tau])
        qdd_aba = pin.aba(model, model.createData(), q, v, tau_full)
        M = pin.crba(model, model.createData(), q)
        M = np.triu(M) + np.triu(M, 1).T
        nle = pin.nonLinearEffects(model, model.createData(), q, v)
        qdd_lin = np.linalg.solve(M, tau_full - nle)
        assert np.allclose(qdd, qdd_aba, rtol=0, atol=1e-12 * (1 + np.abs(qdd_aba).max()))   # the same function
        assert np.allclose(qdd, qdd_lin, rtol=0, atol=1e-7 * (1 + np.abs(qdd_lin).max()))
        wrench = pin.rnea(model, model.createData(), q, v, qdd)
        scale = np.abs(tau).max() + np.abs(nle).max()
        assert np.abs(wrench[:6]).max() < 1e-9 * scale
        assert np.allclose(wrench[6:], tau, rtol=0, atol=1e-9 * scale)


# --- conservation without gravity -----------------------------------------------------------------

@pytest.mark.parametrize("case", ["rest", "twist"])
def test_logged_momentum_and_com_are_the_body_sums(run, case):
    """``log.momentum`` (``state.world_momentum()``) and ``log.com`` equal the body-by-body sums."""
    m = run(case, "rk4", 1)
    scale = m["momentum_scale"]
    assert np.abs(m["log_momentum"] - m["h"]).max() < 1e-10 * scale
    assert np.abs(m["log_com"] - m["com"]).max() < 1e-12
    if case == "rest":
        assert np.abs(m["h"][0]).max() < 1e-12
    else:
        assert np.linalg.norm(m["h"][0, :3]) > 1.0    # kg m/s: the run really carries momentum


@pytest.mark.parametrize("case", ["rest", "twist"])
@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_momentum_and_com_conserved_within_derived_bound(run, reach, case, integrator):
    """Drift of ``h`` and of ``c - p(0) t / M`` over 0.2 s at ``h = dt``, below the derived bound."""
    m = run(case, integrator, 1)
    p = ORDER[integrator]
    mom_bound = drift_bound(p, reach.dt, m["momentum_scale"])
    com_bound = drift_bound(p, reach.dt, m["com_scale"])
    print(f"{case} {integrator}: momentum drift {m['momentum_drift']:.3e} <= {mom_bound:.3e}, "
          f"CoM drift {m['com_drift']:.3e} m <= {com_bound:.3e} m")
    assert m["momentum_drift"] <= mom_bound
    assert m["com_drift"] <= com_bound


def _ratios(run, case, integrator):
    coarse, fine = run(case, integrator, 1), run(case, integrator, 2)
    return {q: coarse[q] / fine[q] for q in ("momentum_drift", "com_drift")}


def test_rk4_momentum_drift_is_fourth_order_at_zero_momentum(run):
    """From rest (``h = 0``), halving the step divides the momentum drift by ~16 (observed 16.0).

    A zero momentum is invariant under a rigid displacement of the whole robot, so the error
    the free-flyer update makes on the base placement (see the next test) does not show here.
    """
    r = _ratios(run, "rest", "rk4")
    print(f"rk4 rest: momentum drift ratio {r['momentum_drift']:.2f}")
    assert r["momentum_drift"] > 8


def test_rk4_is_fourth_order_when_the_base_moves(run):
    """RK4 must stay order 4 on the free-flyer's SE(3): drift(h) / drift(h/2) > 8 for every drift.

    Fails today (ratios 4.0, second order): ``sim.integrate`` updates the base with
    ``q (+) h/6 (v1 + 2 v2 + 2 v3 + v4)``, the Euclidean RK4 sum fed to the exponential map.
    The body twist ``v`` is ``q^-1 qdot``, so ``q(h) = q exp(xi)`` with
    ``xi' = v + [xi, v]/2 + ...``, and dropping the bracket costs ``h^3 [v, a] / 12`` per step
    whenever the base accelerates while it moves (a global error ``O(h^2)``). It shows as CoM
    drift from rest, and as momentum drift once the momentum is non-zero (a misplaced base
    rotates ``h``). The Munthe-Kaas correction ``xi = h/6 (...) + h^2/12 [v1, v4]`` restores 16.
    """
    ratios = {case: _ratios(run, case, "rk4") for case in ("rest", "twist")}
    seen = {"rest CoM": ratios["rest"]["com_drift"], "twist momentum": ratios["twist"]["momentum_drift"],
            "twist CoM": ratios["twist"]["com_drift"]}
    print("rk4 drift ratios (h / h/2):", {k: round(x, 2) for k, x in seen.items()})
    assert all(x > 8 for x in seen.values()), f"RK4 drift ratios {seen}: second order, expected ~16"


@pytest.mark.parametrize("case", ["rest", "twist"])
def test_semi_implicit_euler_is_first_order(run, case):
    """Semi-implicit Euler: halving the step halves the drift (observed 2.00)."""
    r = _ratios(run, case, "euler")
    print(f"euler {case}: ratios {r}")
    for name, ratio in r.items():
        assert 1.6 < ratio < 2.5, (name, ratio)


# --- the reach ------------------------------------------------------------------------------------

REACH_THRESHOLD = 1e-3     # [m]
REACH_BY = 1.7             # [s]; the closed form crosses 1e-3 m at 1.624 s


def test_reach_converges_like_a_critically_damped_second_order_system(reach):
    """The hand (top priority, feasible) obeys ``e'' = -kd e' - kp e``: ``e(t) = e0 (1 + 5 t) exp(-5 t)``.

    ``e0 = |offset| = |(0.25, -0.1, 0.25)| m`` and ``kp = 25``. Holding the commanded
    acceleration over ``dt`` perturbs this by a relative ``O(omega dt) = 0.02``: the run must
    stay within ``omega dt e0`` of the closed form, fall below 1 mm by 1.7 s and stay there (to 1.74 s).
    """
    ctrl = QPController(reach.robot, reach.stack, reach.constraints)
    log = simulate(reach.robot, ctrl, reach.q0, reach.v0, reach.dt, REACH_BY + 0.04, progress=False)
    t, e = log.arrays("t"), np.array(log.task_errors["right_hand"])
    e0 = np.linalg.norm([0.25, -0.1, 0.25])
    closed_form = e0 * (1 + 5 * t) * np.exp(-5 * t)
    crossing = t[np.argmax(e < REACH_THRESHOLD)]
    print(f"reach: e(0) = {e[0]:.4f} m, |e - closed form| <= {np.abs(e - closed_form).max():.2e} m, "
          f"below {REACH_THRESHOLD:g} m at {crossing:.3f} s, final {e[-1]:.2e} m at {t[-1]:.3f} s")
    assert abs(e[0] - e0) < 1e-12
    assert np.abs(e - closed_form).max() < OMEGA * reach.dt * e0
    assert np.all(e[t >= REACH_BY] < REACH_THRESHOLD)


# --- free fall ------------------------------------------------------------------------------------

def test_com_falls_freely_under_gravity(tmp_path):
    """With gravity the CoM obeys ``c(t) = c(0) - g t^2 / 2 e_z`` (from rest), whatever the torques.

    Linear momentum ``-M g t e_z``; angular momentum about the CoM stays zero. Bound: the
    derived RK4 bound with ``X`` the farthest a body's CoM travels relative to the fall.
    Observed 1.7e-7 m against 3.1e-7 m; nearly all of it is the free-flyer update defect of
    ``test_rk4_is_fourth_order_when_the_base_moves`` (with the bracket correction: 2.2e-11 m).
    """
    spec = yaml.safe_load(REACH.read_text())
    spec["gravity"] = True
    path = tmp_path / "fall.yaml"
    path.write_text(yaml.safe_dump(spec))
    scn = load_scenario(path)
    model = scn.robot.model
    assert np.allclose(model.gravity.linear, [0, 0, -G])
    ctrl = QPController(scn.robot, scn.stack, scn.constraints)
    log = simulate(scn.robot, ctrl, scn.q0, scn.v0, scn.dt, T_RUN, progress=False)
    t = log.arrays("t")
    mass = pin.computeTotalMass(model)
    masses = np.array([model.inertias[i].mass for i in range(1, model.njoints)])
    com, h, travel = [], [], 0.0
    for k, (q, v) in enumerate(zip(log.q, log.v)):
        hb, cb = body_momenta(model, q, v)
        com.append(masses @ cb / mass)
        h.append(hb.sum(axis=0))
        if k == 0:
            cb0 = cb
        fall = np.array([0, 0, -0.5 * G * t[k] ** 2])
        travel = max(travel, np.linalg.norm(cb - cb0 - fall, axis=1).max())
    com, h = np.array(com), np.array(h)
    expected = com[0] + np.outer(-0.5 * G * t ** 2, [0, 0, 1])
    err = np.linalg.norm(com - expected, axis=1).max()
    L_com = h[:, 3:] - np.cross(com, h[:, :3])
    bound = drift_bound(4, scn.dt, travel)
    print(f"free fall: com_z(0.2 s) - com_z(0) = {com[-1, 2] - com[0, 2]:.6f} m "
          f"(closed form {-0.5 * G * t[-1] ** 2:.6f}), max error {err:.3e} m <= {bound:.3e} m")
    assert com[-1, 2] - com[0, 2] < -0.15            # it really falls: 0.19 m by t = 0.198 s
    assert err <= bound
    assert np.abs(h[:, :3] - np.outer(t, [0, 0, -mass * G])).max() <= drift_bound(4, scn.dt, mass * G * T_RUN)
    assert np.abs(L_com).max() <= drift_bound(4, scn.dt, np.abs(h).max())
    assert np.allclose(log.arrays("com"), com, rtol=0, atol=1e-12)


SINGULAR_CHEST = """
robot: sample_humanoid
dt: 0.001
duration: 0.3
levels:
  - tasks:
      - {type: frame, name: right_effector, frame: rarm_effector_body, target: {offset: [0.2, -0.05, 0.15], rpy_offset: [0, 0, 0.3]}, kp: 25}
  - tasks:
      - {type: position, name: left_effector, frame: larm_effector_body, target: {offset: [0.1, 0.1, 0.1]}, kp: 25}
  - tasks:
      - {type: orientation, name: chest, frame: chest2_body, kp: 16}
"""


def test_divergence_near_a_singular_level_is_reported(tmp_path):
    """At its neutral pose the sample humanoid's chest orientation has rank 2 of 3; one step later it
    is rank 3 at condition ~5e5. Without damping (``band=0``) the exact inverse drives the state to
    inf within ~10 steps, and ``simulate`` says so, naming the level, instead of failing on a NaN
    ``q``. (Damped, the same run stays bounded: tests/test_singularity.py, with the chest level's band.)"""
    path = tmp_path / "singular.yaml"
    path.write_text(SINGULAR_CHEST)
    scenario = load_scenario(path)
    controller = QPController(scenario.robot, scenario.stack, band=0.0)
    assert controller.solve(scenario.robot.state(scenario.q0, scenario.v0)).levels[2].rank == 2
    with pytest.raises(QpwbcError, match=r"diverged at step \d+ .* level 'chest' reached condition"):
        simulate(scenario.robot, controller, scenario.q0, scenario.v0, scenario.dt, scenario.duration, progress=False)


def test_a_diverging_loop_can_stop_and_say_why(tmp_path):
    """``on_divergence="stop"``: the undamped singular chest returns the steps it recorded, every one
    finite, with the same reason the default raises; an unknown choice is a located error."""
    path = tmp_path / "singular.yaml"
    path.write_text(SINGULAR_CHEST)
    scenario = load_scenario(path)
    controller = QPController(scenario.robot, scenario.stack, band=0.0)
    log = simulate(scenario.robot, controller, scenario.q0, scenario.v0, scenario.dt, scenario.duration,
                   progress=False, on_divergence="stop")
    assert 0 < len(log.t) < scenario.steps and np.isfinite(log.arrays("q")).all()
    assert re.search(r"diverged at step \d+ .* level 'chest' reached condition", log.diverged)
    assert int(re.search(r"step (\d+)", log.diverged).group(1)) == len(log.t) - 1
    with pytest.raises(QpwbcError, match="on_divergence: expected one of"):
        simulate(scenario.robot, controller, scenario.q0, scenario.v0, scenario.dt, scenario.duration,
                 progress=False, on_divergence="ignore")


def test_compare_reports_a_closed_loop_that_diverges(tmp_path):
    """aerial_reach with its gripper target moved out of the arm's reach (forward and down, below
    what the joint limits allow): the analytic controller imposes no thrust or joint bound and its
    closed loop diverges; the comparison still runs, the QP's loop complete, the analytic one's
    stopped with its reason, and the summary says so."""
    spec = yaml.safe_load((ROOT / "tasks" / "aerial_reach.yaml").read_text())
    gripper = spec["levels"][1]["tasks"][0]
    gripper["target"], gripper["kp"] = {"offset": [0.08, 0.0, -0.05]}, 16
    path = tmp_path / "aerial_out_of_reach.yaml"
    path.write_text(yaml.safe_dump(spec))
    scenario = load_scenario(path)
    result = compare(scenario, "hierarchical", progress=False)
    qp, analytic = result["closed_loop"]["qp"], result["closed_loop"]["analytic"]
    assert qp["diverged"] is None and qp["steps"] == scenario.steps
    assert analytic["diverged"].startswith("the closed loop diverged at step") and analytic["steps"] < scenario.steps
    assert "the analytic closed loop stopped after" in format_compare(result)
