"""Benchmark of GitHub issue 5: qpwbc's two controllers against PlaCo's DynamicsSolver.

In one process, step by step on the same states of one closed-loop trajectory, this times

- ``qpwbc QP``: ``robot.state(q, v, t)`` + ``QPController.solve`` (proxsuite, or ``--solver``),
- ``qpwbc analytic``: ``robot.state(q, v, t)`` + ``AnalyticController.solve`` (it enforces no
  limit, only evaluates and reports them, so its torques differ from the QP's once one is active),
- ``PlaCo``: ``update_kinematics()`` + ``DynamicsSolver.solve(False)`` (placo 0.10.2),

each including its own model update, with the same tasks, limits and contacts (``tasks/bench_talos.yaml``:
Talos, 38 velocity DOF, gravity off; right hand pose / left hand position / torso orientation /
posture; torque, velocity and joint position limits). The trajectory is closed by integrating
the plant under the QP's torques (``scenario.plant()``). At every state the three are timed
one after the other, step ``k`` in the ``k mod 6``-th of the six orders (``ORDERS``), so that drift
and noise spread evenly and each controller runs right after each other one equally often: what
ran just before changes a step's time through the caches (qpwbc's QP step is 10-20 us slower
after PlaCo's than after the analytic controller's), and the three rotations of one order would
have the QP follow PlaCo on two steps in three and PlaCo never follow the QP. The whole
trajectory is measured ``--repeats`` times. A repeat stops after a step on which a controller
took longer than ``--step-limit`` seconds (reported, and the numbers then cover the steps
measured), so that a pathological solve cannot hang the benchmark.

``--scenario tasks/one_foot_reach.yaml`` is the contact row: Talos under gravity on one foot (a
unilateral planar contact with friction and its centre of pressure in the sole, PlaCo's
``add_planar_contact`` of the same rectangle), its CoM held over the foot while the right hand
reaches; the trajectory then runs on the plant that holds the foot (``scenario.plant()``).

PlaCo has one hard level plus one weighted soft level, not strict priorities: qpwbc's level 0
becomes PlaCo's hard tasks and level ``k >= 1`` a soft task of weight ``0.1 ** (k - 1)``
(``qpwbc.peers.placo_stack`` documents the mapping). The two therefore solve close but not
identical problems; the right hand (hard in both) is met exactly by both.

Reported: median and p95 per step [us] for each; ratios of medians qpwbc / PlaCo, with a
paired bootstrap 95% interval over steps, the median and IQR of the per-step ratios
``t_qpwbc[k] / t_placo[k]``, the min / max of the median ratio across repeats, and each
controller's median by what ran just before it (``median after``). Timings use
``time.perf_counter_ns`` with one BLAS thread (``qpwbc.single_threaded_blas``).

    .venv/bin/python examples/benchmark.py [--steps N] [--repeats R] [--json PATH]
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np
from tqdm import tqdm

import qpwbc
from qpwbc.peers import placo_stack
from qpwbc.spec import load_scenario

SCENARIO = Path(__file__).resolve().parent.parent / "tasks" / "bench_talos.yaml"
NAMES = ("qp", "analytic", "placo")
#: the orders in which the controllers are timed at a state, one after the other
ORDERS = tuple(itertools.permutations(NAMES))
LABELS = {"qp": "qpwbc QP", "analytic": "qpwbc analytic", "placo": "PlaCo DynamicsSolver"}
BOOTSTRAP = 2000


def stats(times_us) -> dict:
    """Median, p95, max and mean of per-step times [us]."""
    x = np.asarray(times_us, dtype=float)
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "max": float(x.max()),
            "mean": float(x.mean())}


def ratio_stats(num, den, rng) -> dict:
    """Ratio of medians ``median(num) / median(den)`` and its spread, for paired per-step times.

    ``ci95``: 2.5 and 97.5 percentiles of the ratio of medians over a paired bootstrap
    (``BOOTSTRAP`` resamples of the steps); ``per_step``: median, p25 and p75 of ``num[k] / den[k]``.
    """
    num, den = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    idx = rng.integers(0, num.size, size=(BOOTSTRAP, num.size))
    boot = np.median(num[idx], axis=1) / np.median(den[idx], axis=1)
    per_step = num / den
    return {"ratio_of_medians": float(np.median(num) / np.median(den)),
            "ci95": [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))],
            "per_step": {"median": float(np.median(per_step)), "p25": float(np.percentile(per_step, 25)),
                         "p75": float(np.percentile(per_step, 75))}}


class Bench:
    """The three controllers on one scenario, with one placo solver kept across steps."""

    def __init__(self, scn, solver: str = "hierarchical"):
        self.scn, self.robot = scn, scn.robot
        self.qp, self.analytic = scn.controller("qp", solver), scn.controller("analytic")
        self.placo = placo_stack(scn.robot, scn.stack, scn.constraints, dt=scn.dt, contacts=scn.contacts)
        self.plant = scn.plant()

    def step(self, name: str, q, v, t: float):
        """One timed step of controller ``name`` at ``(q, v, t)``: ``(time_us, result)``."""
        if name == "placo":
            self.placo.set_state(q, v)   # a copy into placo's state: not part of the step
            start = time.perf_counter_ns()
            result = self.placo.solve()
            return (time.perf_counter_ns() - start) / 1e3, result
        ctrl = self.qp if name == "qp" else self.analytic
        start = time.perf_counter_ns()
        state = self.robot.state(q, v, t)
        cmd = ctrl.solve(state)
        return (time.perf_counter_ns() - start) / 1e3, cmd

    def limit_names(self) -> list[str]:
        """The names of the QP command's constraint reports: each limit's, then each unilateral contact's."""
        return [c.name for c in self.qp.constraints] + [f"contact {name}" for name in self.qp.contacts.limited]

    def warm_up(self, steps: int) -> None:
        """Untimed solves at the initial state (first-call allocations, caches)."""
        for _ in range(steps):
            for name in NAMES:
                self.step(name, self.scn.q0, self.scn.v0, 0.0)

    def trajectory(self, steps: int, offset: int = 0, progress: bool = True, desc: str = "benchmark",
                   step_limit_us: float = np.inf) -> dict:
        """Time the three controllers on each state of one closed loop of ``steps`` control steps.

        Stops after the first step on which a controller took longer than ``step_limit_us``
        (that step is kept): ``stopped`` then names the controller, the step and its time.
        """
        scn, robot = self.scn, self.robot
        q, v = np.array(scn.q0, dtype=float), np.array(scn.v0, dtype=float)
        times = {name: np.zeros(steps) for name in NAMES}
        rec = {"qp_solves": np.zeros(steps, dtype=int), "fallback_solves": np.zeros(steps, dtype=int),
               "active": {name: np.zeros(steps, dtype=bool) for name in self.limit_names()},
               "placo_success": np.zeros(steps, dtype=bool), "placo_hard_residual": np.zeros(steps),
               "placo_base_torque": np.zeros(steps), "finite": np.zeros(steps, dtype=bool),
               "tau_diff_placo": np.zeros(steps), "tau_diff_analytic": np.zeros(steps),
               "tau_scale": np.zeros(steps), "order": np.zeros(steps, dtype=int)}
        stopped = None
        for k in tqdm(range(steps), desc=desc, disable=not progress, unit="step", leave=False):
            t = k * scn.dt
            out = {}
            rec["order"][k] = (k + offset) % len(ORDERS)
            for name in ORDERS[rec["order"][k]]:
                times[name][k], out[name] = self.step(name, q, v, t)
            cmd, ana, res = out["qp"], out["analytic"], out["placo"]
            rec["qp_solves"][k] = cmd.timings.get("qp_solves", 0)
            rec["fallback_solves"][k] = cmd.timings.get("fallback_solves", 0)
            for c in cmd.constraints:
                rec["active"][c.name][k] = c.active
            rec["placo_success"][k] = res.success
            tau_p = np.asarray(res.tau)
            rec["placo_hard_residual"][k] = self.placo.hard_residual(np.asarray(res.qdd))
            rec["placo_base_torque"][k] = np.abs(tau_p[:6]).max()
            rec["finite"][k] = all(np.all(np.isfinite(x)) for x in (cmd.tau, ana.tau, tau_p))
            rec["tau_diff_placo"][k] = np.abs(cmd.tau - tau_p[6:]).max()
            rec["tau_diff_analytic"][k] = np.abs(cmd.tau - ana.tau).max()
            rec["tau_scale"][k] = np.abs(cmd.tau).max()
            slow = max(NAMES, key=lambda name: times[name][k])
            if times[slow][k] > step_limit_us:
                stopped = {"controller": slow, "step": k, "time_us": float(times[slow][k])}
                steps = k + 1
                break
            for _ in range(scn.substeps):
                q, v = self.plant.step(q, v, cmd.tau, scn.dt / scn.substeps)
        if stopped is not None:  # keep the steps measured
            times = {name: x[:steps] for name, x in times.items()}
            rec = {key: ({n: a[:steps] for n, a in x.items()} if isinstance(x, dict) else x[:steps])
                   for key, x in rec.items()}
        rec["final_errors"] = {task.name: float(np.linalg.norm(task.compute(robot.state(q, v, steps * scn.dt)).error))
                               for task in scn.stack.tasks}
        return {"times": times, "record": rec, "stopped": stopped}


def predecessors(name: str, orders: np.ndarray) -> dict:
    """Masks over steps (``orders``: each step's index in ``ORDERS``) by what ran just before ``name``
    at the same state: another controller's name, or ``"first"`` (the plant's integration and the
    previous state's checks)."""
    before = np.array([order[order.index(name) - 1] if order.index(name) else "first" for order in ORDERS])[orders]
    return {other: before == other for other in ("first", *NAMES) if other != name}


def versions() -> dict:
    out = {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
           "processor": platform.processor()}
    for dist in ("qpwbc", "placo", "pin", "proxsuite", "numpy", "scipy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def summarize(runs: list, bench: Bench, args, seed: int = 0) -> dict:
    """All numbers of the benchmark (the ``--json`` payload)."""
    rng = np.random.default_rng(seed)
    scn = bench.scn
    pooled = {name: np.concatenate([r["times"][name] for r in runs]) for name in NAMES}
    per_repeat = [{name: stats(r["times"][name]) for name in NAMES} for r in runs]
    ratios = {}
    for name in ("qp", "analytic"):
        entry = ratio_stats(pooled[name], pooled["placo"], rng)
        across = [stats(r["times"][name])["median"] / stats(r["times"]["placo"])["median"] for r in runs]
        entry["across_repeats"] = {"min": float(min(across)), "max": float(max(across)), "values": across}
        ratios[f"{name}/placo"] = entry
    rec = runs[0]["record"]   # the states are the same in every repeat
    steps = len(rec["qp_solves"])
    qp_steps = np.concatenate([r["record"]["qp_solves"] > 0 for r in runs])
    limited = np.concatenate([np.any([np.zeros(len(r["times"]["qp"]), dtype=bool), *r["record"]["active"].values()], axis=0)
                              for r in runs])   # a limit active on the QP's command
    # "steps" counts step samples over all repeats
    split = {part: {"steps": int(mask.sum()), **{name: float(np.median(pooled[name][mask])) if mask.any() else None
                                                 for name in NAMES}}
             for part, mask in (("no_limit_active", ~limited), ("limit_active", limited),
                                ("without_qp_solve", ~qp_steps), ("with_qp_solve", qp_steps))}
    orders = np.concatenate([r["record"]["order"] for r in runs])
    after = {name: {before: float(np.median(pooled[name][mask]))
                    for before, mask in predecessors(name, orders).items() if mask.any()}
             for name in NAMES}
    scale = np.maximum(rec["tau_scale"], 1e-12)
    sanity = {
        "steps": steps,
        "qp_solve_steps": int(np.sum(rec["qp_solves"] > 0)),
        "qp_solves_total": int(np.sum(rec["qp_solves"])),
        "fallback_solves_total": int(np.sum(rec["fallback_solves"])),
        "constraint_active_steps": {name: int(a.sum()) for name, a in rec["active"].items()},
        "any_constraint_active_steps": int(np.any(np.array(list(rec["active"].values())), axis=0).sum())
        if rec["active"] else 0,
        "placo_success_steps": int(rec["placo_success"].sum()),
        "placo_hard_residual_max": float(rec["placo_hard_residual"].max()),
        "placo_base_torque_max": float(rec["placo_base_torque"].max()),
        "all_torques_finite": bool(rec["finite"].all()),
        "tau_qp_vs_analytic_max_rel": float(np.max(rec["tau_diff_analytic"] / scale)),
        "tau_qp_vs_placo_median_rel": float(np.median(rec["tau_diff_placo"] / scale)),
        "tau_qp_vs_placo_max_rel": float(np.max(rec["tau_diff_placo"] / scale)),
        "final_task_errors": rec["final_errors"],
    }
    return {
        "scenario": str(scn.path), "robot": scn.robot.name, "nv": scn.robot.nv, "dt": scn.dt,
        "levels": [level.name for level in scn.stack.levels],
        "constraints": [c.name for c in scn.constraints],
        "steps": steps, "steps_requested": args.steps_requested, "repeats": len(runs),
        "steps_per_repeat": [len(r["times"]["qp"]) for r in runs], "stopped": [r["stopped"] for r in runs],
        "step_limit_s": args.step_limit, "warmup": args.warmup, "qp_solver": args.solver,
        "placo": bench.placo.settings, "versions": versions(),
        "controllers": {name: {"label": LABELS[name] + (f" ({args.solver})" if name == "qp" else ""),
                               **stats(pooled[name]), "per_repeat": [p[name] for p in per_repeat]}
                        for name in NAMES},
        "ratios": ratios, "median_by_step_kind": split, "median_after": after, "sanity": sanity,
        "times_us": {name: [r["times"][name].tolist() for r in runs] for name in NAMES},
    }


def format_table(s: dict) -> str:
    """The human summary of :func:`summarize`."""
    label = {name: c["label"] for name, c in s["controllers"].items()}
    lines = [f"{Path(s['scenario']).name}: {s['robot']} (nv={s['nv']}), {len(s['levels'])} levels "
             f"({' / '.join(s['levels'])}), limits: {', '.join(s['constraints'])}",
             f"{'/'.join(str(n) for n in sorted(set(s['steps_per_repeat']), reverse=True))} closed-loop steps "
             f"x {s['repeats']} repeats at dt = {s['dt'] * 1e3:g} ms, one BLAS thread, "
             f"interleaved in all six orders; each step includes its own model update"]
    for r, stop in enumerate(s["stopped"]):
        if stop is not None:
            lines.append(f"STOPPED repeat {r + 1} after step {stop['step']} of {s['steps_requested']}: "
                         f"{label[stop['controller']]} took {stop['time_us'] / 1e6:.3g} s on it "
                         f"(> --step-limit {s['step_limit_s']:g} s); the numbers below cover the steps measured")
    lines += ["",
             f"{'controller':<24}{'median us':>11}{'p95 us':>10}{'max us':>10}   median per repeat (min..max)"]
    for name in NAMES:
        c = s["controllers"][name]
        meds = [p["median"] for p in c["per_repeat"]]
        lines.append(f"{label[name]:<24}{c['median']:>11.1f}{c['p95']:>10.1f}{c['max']:>10.0f}   "
                     f"{min(meds):.1f}..{max(meds):.1f}")
    lines += ["", f"{'ratio':<18}{'of medians':>11}{'bootstrap 95%':>17}{'per-step median [IQR]':>26}"
                  f"{'across repeats':>18}"]
    for key, r in s["ratios"].items():
        p, a = r["per_step"], r["across_repeats"]
        ci = f"[{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}]"
        per_step = f"{p['median']:.2f} [{p['p25']:.2f}, {p['p75']:.2f}]"
        across = f"{a['min']:.2f}..{a['max']:.2f}"
        lines.append(f"{key:<18}{r['ratio_of_medians']:>11.2f}{ci:>17}{per_step:>26}{across:>18}")
    lines.append("")
    for part, m in s["median_by_step_kind"].items():
        if m["steps"]:
            lines.append(f"median on steps {part.replace('_', ' ') + ':':<22}{m['steps']:>6} samples  "
                         + "  ".join(f"{name} {m[name]:.0f} us" for name in NAMES)
                         + f"  (qp/placo {m['qp'] / m['placo']:.1f}, analytic/placo {m['analytic'] / m['placo']:.1f})")
    lines.append("median after [us]: " + "; ".join(
        f"{name} " + ", ".join(f"{before} {t:.0f}" for before, t in s["median_after"][name].items()) for name in NAMES))
    z = s["sanity"]
    active = ", ".join(f"{k} {v}" for k, v in z["constraint_active_steps"].items())
    lines += ["",
              f"qpwbc QP: {z['qp_solve_steps']} of {z['steps']} steps needed a QP solve "
              f"({z['qp_solves_total']} solves, {z['fallback_solves_total']} fallbacks); "
              f"a limit was active on {z['any_constraint_active_steps']} steps ({active})",
              f"PlaCo: solved {z['placo_success_steps']} of {z['steps']} steps, hard-task (right hand) residual "
              f"max {z['placo_hard_residual_max']:.1e}, |tau_base| max {z['placo_base_torque_max']:.1e}",
              f"torques finite: {'yes' if z['all_torques_finite'] else 'NO'}; max |tau_qp - tau_analytic| / max|tau_qp| = "
              f"{z['tau_qp_vs_analytic_max_rel']:.1e}; |tau_qp - tau_placo| / max|tau_qp|: median "
              f"{z['tau_qp_vs_placo_median_rel']:.2f}, max {z['tau_qp_vs_placo_max_rel']:.2f} "
              f"(soft weights vs strict priorities)",
              "final task errors: " + ", ".join(f"{k} {v:.1e}" for k, v in z["final_task_errors"].items())]
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default=str(SCENARIO), help="task file (default: tasks/bench_talos.yaml)")
    p.add_argument("--steps", type=int, default=None, help="control steps (default: the scenario's, 2000)")
    p.add_argument("--repeats", type=int, default=3, help="times the whole trajectory is measured (default 3)")
    p.add_argument("--warmup", type=int, default=20, help="untimed solves per controller first (default 20)")
    p.add_argument("--solver", default="hierarchical", help="QP controller solver (default: the core's hierarchical one)")
    p.add_argument("--step-limit", type=float, default=5.0, metavar="S",
                   help="stop a repeat after a step on which a controller took more than S seconds (default 5; 0: never)")
    p.add_argument("--json", metavar="PATH", help="write every number (and the raw per-step times) here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def run(argv=None) -> dict:
    """Parse ``argv``, run the benchmark and return the summary (see :func:`summarize`)."""
    args = parser().parse_args(argv)
    qpwbc.single_threaded_blas()
    scn = load_scenario(args.scenario)
    steps = scn.steps if args.steps is None else args.steps
    if steps < 1 or args.repeats < 1:
        raise SystemExit("--steps and --repeats must be at least 1")
    args.steps_requested = steps
    limit_us = args.step_limit * 1e6 if args.step_limit > 0 else np.inf
    bench = Bench(scn, args.solver)
    bench.warm_up(args.warmup)
    runs = []
    with qpwbc.quiet_garbage_collector():   # a full collection inside a step would walk every object loaded
        for r in range(args.repeats):   # a stopped repeat shortens the ones after it (same states)
            runs.append(bench.trajectory(steps, offset=r, progress=not args.no_progress,
                                         desc=f"repeat {r + 1}/{args.repeats}", step_limit_us=limit_us))
            steps = len(runs[-1]["times"]["qp"])
    summary = summarize(runs, bench, args)
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    return summary


def main(argv=None) -> int:
    summary = run(argv)
    print(format_table(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
