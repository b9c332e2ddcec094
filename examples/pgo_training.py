"""The workload `make install` takes the compiled core's profile on (profile-guided optimisation).

With the instrumented core (``QPWBC_PGO=generate``) installed, this runs both controllers the way
a control loop does and the way the worst case does, on the shipped scenarios except the
benchmark's own (``bench_talos``: the benchmark then measures states the profile never saw):

- a closed loop from the scenario's start, ``--steps`` steps of ``robot.state`` + ``solve``
  under the QP's torques (and base wrench) on the scenario's plant (holding its contacts);
- ``--hard`` random states past the model's limits (``qpwbc profile --hard``'s states).

The instrumented core writes its counts when this process exits; ``QPWBC_PGO=use`` then builds
the core with them (see CMakeLists.txt).

    .venv/bin/python examples/pgo_training.py [--steps N] [--hard N]
"""
from __future__ import annotations

import argparse

from tqdm import tqdm

from qpwbc import single_threaded_blas
from qpwbc.hard_states import hard_states
from qpwbc.spec import builtin_names, load_constraints, load_scenario

#: the benchmark's scenarios stay out of the training
HELD_OUT = {"bench_talos"}


def closed_loop(scenario, steps: int) -> None:
    """Both controllers at each state of a closed loop under the QP's torques."""
    robot, plant = scenario.robot, scenario.plant()
    qp, analytic = scenario.controller("qp"), scenario.controller("analytic")
    q, v = scenario.q0, scenario.v0
    for k in range(steps):
        state = robot.state(q, v, k * scenario.dt)
        cmd = qp.solve(state)
        analytic.solve(state)
        q, v = plant.step(q, v, cmd.tau, scenario.dt, cmd.base_wrench)


def hard(scenario, count: int) -> None:
    """Both controllers, with the model's limits, on random states past them."""
    robot = scenario.robot
    constraints = load_constraints("model_limits", robot, scenario.dt)
    qp = scenario.controller("qp", "hierarchical", constraints)
    analytic = scenario.controller("analytic", constraints=constraints)
    for q, v in hard_states(scenario, count, seed=1):
        state = robot.state(q, v)
        qp.solve(state)
        analytic.solve(state)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600, help="closed-loop steps per scenario")
    parser.add_argument("--hard", type=int, default=40, help="hard states per scenario")
    args = parser.parse_args()
    single_threaded_blas()
    names = [name for name in builtin_names("tasks") if name not in HELD_OUT]
    for name in tqdm(names, desc="pgo training", unit="scenario"):
        scenario = load_scenario(name)
        closed_loop(scenario, args.steps)
        hard(scenario, args.hard)
    print(f"profiled {', '.join(names)}; left out {', '.join(sorted(HELD_OUT))}")


if __name__ == "__main__":
    main()
