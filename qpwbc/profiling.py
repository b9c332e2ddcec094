"""Solve-time profiling: per stage, per cascade level and per QP backend.

A :class:`Profiler` aggregates the ``cmd.timings`` of any loop (stages in microseconds, from
``time.perf_counter_ns``); :func:`profile_scenario` runs a scenario's closed loop (or random
states) once, then times every backend on the same states. ``qpwbc profile`` prints and plots
it; ``examples/benchmark.py`` compares against PlaCo.
"""
from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from .robot import quiet_garbage_collector
from .stats import timing_stats

#: stages that partition a control step (``qp`` and ``fallback`` run inside the levels)
STATE_STAGES = ("input", "crba", "nle", "kinematics", "factorisation")
SOLVE_STAGES = ("tasks", "constraints", "least_violation", "regulariser", "output")
#: entries of ``cmd.timings`` that are counts, not times
COUNTS = ("qp_solves", "fallback_solves", "capped_solves", "warm_starts", "iterations", "capped")


class Profiler:
    """Collects ``cmd.timings`` step by step: ``profiler.add(cmd)``; ``profiler.stats()``.

    Also counts the entries of ``COUNTS`` (QP solves: backend calls; fallback solves: those the
    backend failed on, handed to DAQP; capped solves: those where the backend hit its iteration
    cap; warm starts: bounded levels solved from the previous step's active set, without the
    backend) and active-set changes (the set of joints at a bound changes between consecutive steps).
    """

    def __init__(self):
        self.samples: dict[str, list[float]] = {}
        self.counts = dict.fromkeys(COUNTS, 0)
        self.active_set_changes = 0
        self._active = None
        self.steps = 0

    def add(self, cmd) -> None:
        """Record one step's command."""
        self.steps += 1
        for stage, value in cmd.timings.items():
            if stage in COUNTS:
                continue
            self.samples.setdefault(stage, []).append(value)
        for count in COUNTS:
            self.counts[count] += int(cmd.timings.get(count, 0))
        active = frozenset((c.name, j) for c in cmd.constraints for j in c.joints)
        if self._active is not None and active != self._active:
            self.active_set_changes += 1
        self._active = active

    @property
    def qp_solves(self) -> int:
        return self.counts["qp_solves"]

    @property
    def warm_starts(self) -> int:
        return self.counts["warm_starts"]

    def stages(self) -> list[str]:
        """Stage names in step order: state stages, tasks, constraints, levels, the rest."""
        levels = sorted((s for s in self.samples if s.startswith("level[")), key=lambda s: int(s[6:-1]))
        order = [*STATE_STAGES, "tasks", "constraints", *levels, "qp", "least_violation", "regulariser", "output"]
        return [s for s in order if s in self.samples]

    def stats(self) -> dict:
        """``{stage: {median, p95, max}}`` [us], plus ``total``, the ``COUNTS`` and ``active_set_changes``."""
        out = {stage: timing_stats(self.samples[stage]) for stage in self.stages()}
        out["total"] = timing_stats(self.samples.get("total", []))
        out["unaccounted_median"] = self.unaccounted()
        out["steps"], out["active_set_changes"] = self.steps, self.active_set_changes
        out.update(self.counts)
        out["total_samples"] = list(self.samples.get("total", []))
        return out

    def unaccounted(self) -> float:
        """Median over steps of ``total - sum(partition stages)`` [us]: the time no stage names."""
        partition = [s for s in self.samples if s in STATE_STAGES or s in SOLVE_STAGES or s.startswith("level[")]
        steps = len(self.samples.get("total", []))
        sums = np.zeros(steps)
        for stage in partition:
            values = np.asarray(self.samples[stage])
            sums[: values.size] += values if values.size == steps else 0.0
        return float(np.median(np.asarray(self.samples["total"]) - sums)) if steps else 0.0


def _states(scenario, count: int | None, seed: int, progress: bool):
    """``(q, v, t)`` along the scenario's QP closed loop, or ``count`` random states near ``q0``."""
    import pinocchio as pin

    robot = scenario.robot
    if count:
        rng = np.random.default_rng(seed)
        states = []
        for k in range(count):
            q = pin.integrate(robot.model, scenario.q0, rng.normal(scale=0.3, size=robot.nv))
            states.append((q, rng.normal(scale=0.5, size=robot.nv), k * scenario.dt))
        return states
    controller, plant = scenario.controller("qp"), scenario.plant()
    q, v, states = scenario.q0.copy(), scenario.v0.copy(), []
    for k in tqdm(range(scenario.steps), desc="trajectory", disable=not progress, leave=False, unit="step"):
        states.append((q.copy(), v.copy(), k * scenario.dt))
        cmd = controller.solve(robot.state(q, v, k * scenario.dt))
        for _ in range(scenario.substeps):
            q, v = plant.step(q, v, cmd.tau, scenario.dt / scenario.substeps, cmd.base_wrench)
    return states


def profile_controller(controller, robot, states, progress: bool = True, desc: str = "") -> Profiler:
    """Time ``robot.state`` + ``controller.solve`` on every state; the profiler of the run."""
    profiler = Profiler()
    with quiet_garbage_collector():
        for q, v, t in tqdm(states, desc=desc, disable=not progress, leave=False, unit="step"):
            cmd = controller.solve(robot.state(q, v, t))
            tick = time.perf_counter_ns()
            profiler.add(cmd)
            cmd.timings["profiling"] = (time.perf_counter_ns() - tick) / 1e3
    return profiler


def profile_scenario(scenario, solvers, states: int | None = None, seed: int = 0, progress: bool = True) -> dict:
    """Per backend (and the analytic controller): stage statistics on the same states."""
    trajectory = _states(scenario, states, seed, progress)
    result = {"scenario": str(scenario.path), "robot": scenario.robot.name, "nv": scenario.robot.nv,
              "levels": len(scenario.stack.levels), "states": len(trajectory),
              "source": "random" if states else "closed loop", "controllers": {}}
    controllers = [("analytic", scenario.controller("analytic"))]
    if scenario.base.kind != "free_floating":   # the level-by-level backends solve the free-floating cascade only
        solvers = [name for name in solvers if name == "hierarchical"]
        result["skipped_solvers"] = "an actuated base runs on the hierarchical solver only"
    elif scenario.contacts is not None:
        solvers = [name for name in solvers if name == "hierarchical"]
        result["skipped_solvers"] = "contacts run on the hierarchical solver only"
    controllers += [(f"qp/{name}", scenario.controller("qp", name)) for name in solvers]
    for label, controller in controllers:
        profiler = profile_controller(controller, scenario.robot, trajectory, progress, desc=label)
        result["controllers"][label] = profiler.stats()
    return result


def format_profile(result: dict) -> str:
    """The per-stage table (medians, and p95 of the total) of :func:`profile_scenario`."""
    from .cascade import describe

    controllers = result["controllers"]
    stages = []
    for stats in controllers.values():
        stages += [s for s in stats if isinstance(stats[s], dict) and s not in ("total", "qp") and s not in stages]
    stages.append("qp")
    width = max(12, *(len(name) + 2 for name in controllers))
    lines = [f"{result['scenario']}: {result['robot']} (nv={result['nv']}), {result['levels']} levels, "
             f"{result['states']} {result['source']} states; median [us] per stage",
             f"  {'stage':<18}" + "".join(f"{name:>{width}}" for name in controllers)]
    for stage in stages:
        row = [controllers[c][stage]["median"] if isinstance(controllers[c].get(stage), dict) else None
               for c in controllers]
        lines.append(f"  {stage:<18}" + "".join(f"{'-' if x is None else f'{x:.1f}':>{width}}" for x in row))
    for key, label in (("median", "total median"), ("p95", "total p95"), ("max", "total max")):
        lines.append(f"  {label:<18}" + "".join(f"{controllers[c]['total'][key]:>{width}.1f}" for c in controllers))
    lines.append(f"  {'unaccounted':<18}" + "".join(f"{controllers[c]['unaccounted_median']:>{width}.1f}"
                                                   for c in controllers))
    for key, label in (("qp_solves", "QP solves"), ("capped_solves", "capped out"), ("fallback_solves", "DAQP fallback"),
                       ("warm_starts", "warm-started"), ("active_set_changes", "active-set changes")):
        lines.append(f"  {label:<18}" + "".join(f"{controllers[c][key]:>{width}d}" for c in controllers))
    lines += [f"  qp/{name[3:]:<15} {describe(name[3:])}" for name in controllers if name.startswith("qp/")]
    return "\n".join(lines)
