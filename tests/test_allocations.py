"""No heap allocation in a control step: both compiled controllers, whole steps (task assembly, the
reduction, the levels, the reports), on the shipped scenarios' closed loops.

tests/cpp/malloc_count.c is preloaded (LD_PRELOAD) into a child Python, where it counts every call
of the malloc family between two markers; every C++ allocation (operator new, Eigen's aligned
malloc) ends there. Each controller's core solves the 300 states of the QP's closed loop: the first
step is counted on its own (a controller sizes its workspaces when it is built, with one solve at
the neutral configuration per sample of the robot's pool), then steps 50 to 299. Measured: zero on
every scenario below, including the cascade's steps after a fallback (the solver's level list
shrinks and grows again: tight_torque_reach, joint_limit_reach, aerial_reach), the least-violation
steps whose objective is wider than it is tall (wall_push) and a stack that switches configuration
(switch_reach). The first step allocates in the analytic controller on two scenarios, named below.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ["free_space_reach", "bench_talos", "base_reorientation", "g1_reach", "sample_humanoid_reach",
             "singular_chest", "through_singularity", "jetpack_reach", "space_grasp", "handrail_reach", "stand_reach",
             "wall_push", "tight_torque_reach", "joint_limit_reach", "aerial_reach", "switch_reach", "one_foot_reach"]

CHILD = r"""
import ctypes, sys
from qpwbc.spec import load_scenario
counter = ctypes.CDLL(None)
counter.qpwbc_count_stop.restype = ctypes.c_long
for name in sys.argv[1:]:
    s = load_scenario(name)
    controllers = {key: s.controller(key) for key in ("qp", "analytic")}
    plant = s.plant()
    counts, first = dict.fromkeys(controllers, 0), dict.fromkeys(controllers, 0)
    q, v = s.q0.copy(), s.v0.copy()
    for k in range(300):
        state = s.robot.state(q, v, k * s.dt)
        phase = s.stack.phase(state.t)
        s.stack.prepare(state)
        for key, controller in controllers.items():
            core = controller._switch.engine(phase.new).core
            counter.qpwbc_count_start()
            core.solve(state.sample)
            allocations = counter.qpwbc_count_stop()
            counts[key] += allocations if k >= 50 else 0
            first[key] += allocations if k == 0 else 0
        cmd = controllers["qp"].solve(state)
        q, v = plant.step(q, v, cmd.tau, s.dt, cmd.base_wrench)
    print(name, counts["qp"], counts["analytic"], first["qp"], first["analytic"])
"""


@pytest.fixture(scope="module")
def counter(tmp_path_factory):
    """The counting library, built here: run a Python snippet under it, return its output."""
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        pytest.skip("needs a C compiler")
    library = tmp_path_factory.mktemp("malloc") / "malloc_count.so"
    subprocess.run([compiler, "-O2", "-shared", "-fPIC", str(ROOT / "tests" / "cpp" / "malloc_count.c"), "-o",
                    str(library)], check=True, capture_output=True)

    def run(code: str, *args: str) -> str:
        return subprocess.run([sys.executable, "-c", code, *args], check=True, capture_output=True, text=True,
                              cwd=ROOT, env={**os.environ, "LD_PRELOAD": str(library)}).stdout
    return run


@pytest.fixture(scope="module")
def counts(counter):
    out = counter(CHILD, *SCENARIOS)
    return {name: tuple(int(count) for count in rest) for name, *rest in (line.split() for line in out.splitlines())}


def test_the_counter_counts(counter):
    """The preloaded counter sees an allocation made in the child (a NumPy array of 1 MB)."""
    probe = ("import ctypes, numpy; c = ctypes.CDLL(None); c.qpwbc_count_stop.restype = ctypes.c_long; "
             "c.qpwbc_count_start(); a = numpy.empty(1 << 17); print(c.qpwbc_count_stop())")
    assert int(counter(probe)) >= 1


@pytest.mark.parametrize("name", SCENARIOS)
def test_a_control_step_allocates_nothing(counts, name):
    qp, analytic, _, _ = counts[name]
    print(f"\n{name}: allocations in 250 steps: qp {qp}, analytic {analytic}")
    assert (qp, analytic) == (0, 0)


#: scenarios whose first step allocates in the analytic controller: its restricted levels size their
#: workspaces by the dimension the levels above leave, which differs at the start from the neutral
#: configuration's (measured: singular_chest 3 allocations, stand_reach 18; the cascade's: 0)
FIRST_STEP_SIZED = ["singular_chest", "stand_reach"]


@pytest.mark.parametrize("name", [name for name in SCENARIOS if name not in FIRST_STEP_SIZED])
def test_the_first_step_allocates_nothing(counts, name):
    """A controller's engine sizes its core's workspaces when it is built (``CoreEngine``: one
    solve at the neutral configuration, then reset), so the first solve of a fresh controller, at
    the scenario's start, allocates nothing either (it allocated 30-77 times before)."""
    _, _, qp, analytic = counts[name]
    print(f"\n{name}: allocations in the first step: qp {qp}, analytic {analytic}")
    assert (qp, analytic) == (0, 0)


FULL_AFTER_MOTION = r"""
import ctypes
from qpwbc.hard_states import hard_states
from qpwbc.spec import load_constraints, load_scenario
counter = ctypes.CDLL(None)
counter.qpwbc_count_stop.restype = ctypes.c_long
s = load_scenario("stand_reach")
q0 = s.q0.copy()
type(s.robot).neutral = lambda self: q0   # a warm-up that binds no row: it takes the motion path
controller = s.controller("qp", "hierarchical", load_constraints("model_limits", s.robot, s.dt))
core = controller._switch.engine(s.stack.phase(0.0).new).core
for q, v in [(s.q0, s.v0)] * 2 + hard_states(s, 3, seed=5):
    state = s.robot.state(q, v)
    s.stack.prepare(state)
    counter.qpwbc_count_start()
    core.solve(state.sample)
    print(counter.qpwbc_count_stop(), core.report.iterations)
"""


def test_a_closed_chains_full_problem_is_sized_before_its_first_solve(counter):
    """Two feet: the cascade solves the motion alone while no row binds, and the full problem
    otherwise. Its first full solve, on hard states after steps on the motion path only (the
    controller's warm-up too), allocates nothing: the full problem's solver is sized when the
    controller is built (193 allocations before)."""
    lines = [line.split() for line in counter(FULL_AFTER_MOTION).splitlines()]
    allocations, iterations = [int(a) for a, _ in lines], [int(i) for _, i in lines]
    assert max(iterations[:2]) <= 5 < min(iterations[2:])   # the motion path, then the full problem
    assert allocations == [0] * len(lines)
