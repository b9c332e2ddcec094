"""Solve time of the compiled hierarchical solver on the benchmark shape.

n = 32 joint accelerations; levels of 6, 3 and 3 rows, a posture (identity) level of 32 rows and
Gauss's level (a 32 x 32 upper-triangular factor); 32 dense torque rows (not relaxable) and 64
joint-acceleration bound rows (identity rows, relaxable). The bounds are placed so that 0, 1 or 3
of them are active at the solution.

A step is one ``solve`` on a problem whose targets drift a little from the previous step's, as in a
control loop. "cold" solves with the warm start off (``settings.warm_start = False``); "warm"
starts each level from the previous step's working set. The levels are ``Level`` objects built
once, whose target arrays are updated in place between steps (a ``Level`` views its arrays;
passing fresh ``(A, b, identity)`` tuples instead costs about 1 us per array to convert).

Times are measured around the Python call (``time.perf_counter_ns``), so they include the binding
(the empty-call row shows its floor). Each step is timed ``--repeats`` times (the sequence is
replayed on a fresh solver) and the smallest time kept: that removes the preemption of a shared
machine and keeps every slow step the algorithm makes.

    python examples/hierarchical_solver_timing.py [--steps 2000] [--repeats 3] [--seed 0]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from hierarchy_problems import problem  # noqa: E402

from qpwbc import single_threaded_blas  # noqa: E402
from qpwbc._core import Bounds, HierarchicalSolver, Level, SolverSettings  # noqa: E402

N = 32


def with_active_bounds(rng, count: int):
    """A bench-shaped problem whose solution has `count` joint-acceleration bounds active."""
    while True:
        p = problem(rng, n=N, task_rows=(6, 3, 3), push=0.3, acc_margin=(20.0, 30.0), tau_margin=(30.0, 40.0))
        solver = HierarchicalSolver(N)
        free = solver.solve(p.levels, Bounds(p.G, p.lo, p.hi, p.relaxable), p.x_start)
        if free.levels[-1].active or any(level.active for level in free.levels):
            continue
        x = free.x.copy()
        joints = rng.choice(N, size=count, replace=False)
        for i in joints:   # the velocity-like bound (rows 32..63) cuts the free solution halfway
            row = N + i
            if x[i] > p.x_start[i]:
                p.hi[row] = p.x_start[i] + 0.5 * (x[i] - p.x_start[i])
            else:
                p.lo[row] = p.x_start[i] + 0.5 * (x[i] - p.x_start[i])
        sol = solver.solve(p.levels, Bounds(p.G, p.lo, p.hi, p.relaxable), p.x_start)
        active = set().union(*(set(level.active) for level in sol.levels))
        if len(active) == count:
            return p


def drifting(rng, p, steps: int):
    """`steps` copies of p whose task targets drift by a random walk (1e-3 of their size a step)."""
    out, levels = [], [(A, b.copy(), identity) for A, b, identity in p.levels]
    for _ in range(steps):
        levels = [(A, b + 1e-3 * rng.normal(size=b.size) * (1 + np.abs(b).mean()), identity)
                  for A, b, identity in levels]
        out.append(levels)
    return out


def measure(p, sequence, warm: bool, repeats: int) -> tuple[np.ndarray, float]:
    """Per-step solve times (us, the smallest over `repeats` replays) and mean iterations."""
    settings = SolverSettings()
    settings.warm_start = warm
    bounds = Bounds(p.G, p.lo, p.hi, p.relaxable)
    targets = [b.copy() for _, b, _ in p.levels]
    levels = [Level(A, b, identity) for (A, _, identity), b in zip(p.levels, targets)]
    best = np.full(len(sequence), np.inf)
    iterations = 0
    for _ in range(repeats):
        solver = HierarchicalSolver(N, p.G.shape[0], settings)
        iterations = 0
        for step, step_levels in enumerate(sequence):
            for target, (_, b, _) in zip(targets, step_levels):
                target[:] = b
            tick = time.perf_counter_ns()
            sol = solver.solve(levels, bounds, p.x_start)
            best[step] = min(best[step], time.perf_counter_ns() - tick)
            iterations += sol.iterations
    return best / 1e3, iterations / len(sequence)


def timing(steps: int = 2000, repeats: int = 3, seed: int = 0) -> list[dict]:
    """One row per (active bounds, start): median / p99 / max in us and mean iterations; a last row
    for the empty call (the binding's floor)."""
    rng = np.random.default_rng(seed)
    rows = []
    for count in (0, 1, 3):
        p = with_active_bounds(rng, count)
        sequence = drifting(rng, p, steps)
        for warm in (False, True):
            t, iters = measure(p, sequence, warm, repeats)
            rows.append(dict(active=count, start="warm" if warm else "cold", median=float(np.median(t)),
                             p99=float(np.percentile(t, 99)), max=float(t.max()), iterations=iters))
    solver = HierarchicalSolver(N)
    empty = Bounds(np.zeros((0, N)), np.zeros(0), np.zeros(0), np.zeros(0, bool))
    x0 = np.zeros(N)
    t = []
    for _ in range(steps):
        tick = time.perf_counter_ns()
        solver.solve([], empty, x0)
        t.append(time.perf_counter_ns() - tick)
    t = np.array(t) / 1e3
    rows.append(dict(active=None, start="empty call", median=float(np.median(t)), p99=float(np.percentile(t, 99)),
                     max=float(t.max()), iterations=0.0))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    single_threaded_blas()
    print(f"n = {N}, levels 6, 3, 3, identity 32, upper-triangular 32 x 32; 32 torque + 64 acceleration rows; "
          f"{args.steps} steps, best of {args.repeats}")
    print(f"{'active bounds':>13} {'start':>10} {'median us':>10} {'p99 us':>8} {'max us':>8} {'iterations':>10}")
    for row in timing(args.steps, args.repeats, args.seed):
        active = "" if row["active"] is None else row["active"]
        print(f"{active:>13} {row['start']:>10} {row['median']:>10.1f} {row['p99']:>8.1f} {row['max']:>8.1f} "
              f"{row['iterations']:>10.1f}")


if __name__ == "__main__":
    main()
