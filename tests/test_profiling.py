"""Profiler: stage times partition the measured step; JSON fields; every backend agrees with proxsuite."""
import gc
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qpwbc import QPController, TorqueLimits, load_scenario, quiet_garbage_collector
from qpwbc.backends import available_solvers
from qpwbc.profiling import Profiler, profile_scenario

ROOT = Path(__file__).resolve().parent.parent
#: documented torque tolerance of each backend relative to proxsuite (README, "exactly when they agree")
TOLERANCE = {"osqp": 2e-3}


@pytest.fixture(scope="module")
def bench():
    scenario = load_scenario(ROOT / "tasks" / "bench_talos.yaml")
    scenario.duration = 0.03
    return scenario


def test_stage_times_add_up_to_the_total(bench):
    """The partition stages (state, tasks, constraints, levels, regulariser, reports) leave less than
    10 % of a step's measured total (perf_counter_ns around the whole solve) unaccounted for."""
    result = profile_scenario(bench, ["proxsuite"], progress=False)
    for name, stats in result["controllers"].items():
        assert stats["steps"] == 30
        assert 0 <= stats["unaccounted_median"] < 0.1 * stats["total"]["median"], name
        for stage in ("crba", "nle", "kinematics", "factorisation", "tasks", "level[0]", "level[3]", "output"):
            assert stats[stage]["median"] > 0
            assert stats[stage]["median"] <= stats[stage]["p95"] <= stats[stage]["max"]


def test_profiler_counts_qp_solves_and_active_set_changes(bench):
    """Two commands whose active joints differ count one change; qp solves add up."""
    controller = QPController(bench.robot, bench.stack, [TorqueLimits(bench.robot, scale=0.01)], solver="proxsuite")
    profiler = Profiler()
    state = bench.robot.state(bench.q0, bench.v0)
    cmd = controller.solve(state)
    profiler.add(cmd)
    assert profiler.qp_solves == cmd.timings["qp_solves"] > 0
    again = controller.solve(state)          # the same state: bounded levels start from last step's active set
    assert again.timings.get("warm_starts", 0) > 0
    assert again.timings["qp_solves"] + again.timings["warm_starts"] == cmd.timings["qp_solves"]
    np.testing.assert_allclose(again.tau, cmd.tau, rtol=0, atol=1e-6 * np.abs(cmd.tau).max())
    profiler.add(again)
    assert profiler.warm_starts == again.timings["warm_starts"]
    relaxed = QPController(bench.robot, bench.stack, [TorqueLimits(bench.robot, scale=1e3)]).solve(state)
    profiler.add(relaxed)
    assert profiler.active_set_changes == 1 and profiler.steps == 3


@pytest.mark.parametrize("solver", [s for s in available_solvers() if s != "proxsuite"])
def test_every_backend_matches_proxsuite(talos, solver):
    """Constraints present but inactive, the backend forced at every level: same torques."""
    scenario = load_scenario(ROOT / "tasks" / "free_space_reach.yaml")
    state = talos.state(scenario.q0, scenario.v0)
    limits = [TorqueLimits(talos, scale=1e3)]
    reference = QPController(talos, scenario.stack, limits, solver="proxsuite", always_qp=True).solve(state).tau
    tau = QPController(talos, scenario.stack, limits, solver=solver, always_qp=True).solve(state).tau
    assert np.linalg.norm(tau - reference) <= TOLERANCE.get(solver, 1e-6) * np.linalg.norm(reference)


def test_profile_command_json(tmp_path):
    out = tmp_path / "profile.json"
    run = subprocess.run([sys.executable, "-m", "qpwbc.cli", "profile", str(ROOT / "tasks" / "bench_talos.yaml"),
                          "--duration", "0.01", "--solvers", "proxsuite,daqp", "--json", str(out), "--quiet"],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert run.returncode == 0, run.stderr
    result = json.loads(out.read_text())
    assert set(result["controllers"]) == {"analytic", "qp/proxsuite", "qp/daqp"}
    for stats in result["controllers"].values():
        assert {"total", "qp_solves", "warm_starts", "active_set_changes", "steps", "tasks"} <= set(stats)
        assert set(stats["total"]) == {"median", "p95", "max"}
    assert "level[0]" in run.stdout and "total median" in run.stdout


def test_quiet_garbage_collector_freezes_what_lives_and_collects_what_the_loop_makes():
    """Inside the context every object alive at entry sits in the permanent generation (a collection
    walks none of them), a cycle the loop makes is still collected, and the objects go back after."""
    before = gc.get_freeze_count()
    with quiet_garbage_collector():
        frozen = gc.get_freeze_count()
        assert frozen - before > 1000   # the interpreter's, pinocchio's and qpwbc's objects
        assert len(gc.get_objects()) < frozen   # none of them is left for a collection to walk
        cycle = []
        cycle.append(cycle)
        del cycle
        assert gc.collect() >= 1   # the loop's own garbage is found
        # and the collection moved none of the frozen objects into the generations it walks (their
        # count may still drop by a few: another thread can free one by reference counting)
        assert len(gc.get_objects()) < frozen - before
    assert gc.get_freeze_count() == before
