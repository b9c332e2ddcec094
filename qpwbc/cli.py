"""The ``qpwbc`` command: run, compare, profile and validate scenarios."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .errors import QpwbcError
from .robot import single_threaded_blas


def _controller(scenario, name: str, solver: str):
    from .analytic import AnalyticController
    from .cascade import QPController

    if name == "analytic":
        return AnalyticController(scenario.robot, scenario.stack, scenario.constraints)
    return QPController(scenario.robot, scenario.stack, scenario.constraints, solver=solver)


def _write_json(path, payload) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(payload, indent=2))
        print(f"wrote {path}")


def _report(args, summary: str, result, plot=None) -> int:
    """Print the human summary, then write ``--json`` and ``--plot`` (``plot(path)``) if asked."""
    print(summary)
    _write_json(args.json, result)
    if getattr(args, "plot", None) and plot is not None:
        plot(args.plot)
        print(f"wrote {args.plot}")
    return 0


def _scenario(args):
    from .spec import DEFAULT_SCENARIO, load_scenario

    scenario = load_scenario(args.spec or DEFAULT_SCENARIO)
    if args.duration:
        scenario.duration = args.duration
    return scenario


def _html_path(args):
    """``--html``'s path once it is known to be writable (before any work), or ``None``."""
    if not args.html:
        return None
    from .viz import check_writable

    return check_writable(args.html, "--html")


def _write_html(path, logs, scenario) -> None:
    """``--html``: the animation of ``logs`` (one Log, or label -> Log), with the stack's targets."""
    if path is not None:
        from .viz import write_html

        info = write_html(logs, path, scenario.robot, scenario.stack, title=scenario.name)
        print(f"wrote {path} ({info['bytes'] / 1e6:.1f} MB, {info['frames']} frames at {info['fps']:.1f} fps)")


def cmd_run(args) -> int:
    from .plant_compare import compare_plants, format_plants, make_plant
    from .plots import plot_run
    from .sim import simulate
    from .stats import format_run, summarize_run

    html = _html_path(args)
    scenario = _scenario(args)
    plant = make_plant(args.plant, scenario.robot)
    controller = _controller(scenario, args.controller, args.solver)
    log = simulate(scenario.robot, controller, scenario.q0, scenario.v0, scenario.dt, scenario.duration,
                   scenario.substeps, progress=not args.quiet, plant=plant)
    summary = summarize_run(log, scenario, controller)
    text = format_run(summary)
    if args.plant != "pinocchio":
        summary["plants"] = compare_plants(scenario, lambda: _controller(scenario, args.controller, args.solver),
                                           log, plant, progress=not args.quiet)
        text += "\n" + format_plants(summary["plants"])
    code = _report(args, text, summary, lambda path: plot_run(log, scenario, path))
    _write_html(html, log, scenario)
    return code


def cmd_compare(args) -> int:
    from .compare import compare_runs, format_compare
    from .plant_compare import compare_plants, format_plants, make_plant
    from .plots import plot_compare

    html = _html_path(args)
    scenario = _scenario(args)
    plant = make_plant(args.plant, scenario.robot)
    result, logs = compare_runs(scenario, args.solver, progress=not args.quiet, plant=plant)
    text = format_compare(result)
    if args.plant != "pinocchio":
        result["plants"] = {name: compare_plants(scenario, lambda name=name: _controller(scenario, name, args.solver),
                                                 log, plant, progress=not args.quiet) for name, log in logs.items()}
        text += "".join(f"\n  {name}:\n" + format_plants(table) for name, table in result["plants"].items())
    code = _report(args, text, result, lambda path: plot_compare(result, path))
    _write_html(html, logs, scenario)
    return code


def cmd_profile(args) -> int:
    from .backends import available_solvers
    from .plots import plot_profile
    from .profiling import format_profile, profile_scenario

    scenario = _scenario(args)
    installed = available_solvers()
    solvers = args.solvers.split(",") if args.solvers else installed
    for name in solvers:
        if name not in installed:
            raise QpwbcError(f"unknown or uninstalled solver '{name}'; installed: {', '.join(installed)}", "--solvers")
    result = profile_scenario(scenario, solvers, args.states, progress=not args.quiet)
    return _report(args, format_profile(result), result, lambda path: plot_profile(result, path))


def cmd_validate(args) -> int:
    from .spec import load_scenario

    failed = 0
    results = []
    for path in args.specs:
        try:
            scenario = load_scenario(path)
        except QpwbcError as err:
            failed += 1
            print(str(err), file=sys.stderr)
            results.append({"file": path, "ok": False, "error": str(err)})
            continue
        levels = " / ".join(level.name for level in scenario.stack.levels)
        print(f"{path}: ok ({scenario.robot.name}, {len(scenario.stack.levels)} levels: {levels}; "
              f"{len(scenario.constraints)} constraints)")
        results.append({"file": path, "ok": True})
    _write_json(args.json, {"files": results})
    return 2 if failed else 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qpwbc", description="Whole-body control of free-floating robots.")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, spec_help="task file (default: tasks/free_space_reach.yaml)"):
        sp.add_argument("spec", nargs="?", help=spec_help)
        sp.add_argument("--json", metavar="PATH", help="write the machine-readable result here")
        sp.add_argument("--solver", default="proxsuite", help="QP backend: proxsuite, osqp or a qpsolvers name")
        sp.add_argument("--duration", type=float, help="override the scenario's duration [s]")
        sp.add_argument("--quiet", action="store_true", help="no progress bar")
        return sp

    run = common(sub.add_parser("run", help="closed loop; no SPEC runs the built-in default"))
    run.add_argument("--controller", choices=("qp", "analytic"), default="qp")
    run.add_argument("--plot", metavar="PATH.png", help="task errors, torques against limits, momentum")
    run.set_defaults(func=cmd_run)
    cmp_ = common(sub.add_parser("compare", help="analytic vs QP from the same state, step by step"))
    cmp_.add_argument("--plot", metavar="PATH.png")
    cmp_.set_defaults(func=cmd_compare)
    for sp in (run, cmp_):
        sp.add_argument("--html", metavar="PATH.html", help="3-D animation of the run(s): one self-contained file")
        sp.add_argument("--plant", choices=("pinocchio", "mujoco"), default="pinocchio",
                        help="what integrates the robot: pinocchio ABA + RK4, or MuJoCo (reported next to pinocchio)")
    prof = common(sub.add_parser("profile", help="solve time per stage, per level and per QP backend"))
    prof.add_argument("--solvers", help="comma-separated backends (default: every installed one)")
    prof.add_argument("--states", type=int, help="profile N random states instead of the closed loop")
    prof.add_argument("--plot", metavar="PATH.png")
    prof.set_defaults(func=cmd_profile)
    val = sub.add_parser("validate", help="parse and check task files")
    val.add_argument("specs", nargs="+", metavar="SPEC")
    val.add_argument("--json", metavar="PATH")
    val.set_defaults(func=cmd_validate)
    return p


def main(argv=None) -> int:
    """Entry point: exit 0 on success, 2 with one line per error on bad input."""
    args = parser().parse_args(argv)
    single_threaded_blas()
    try:
        return args.func(args)
    except QpwbcError as err:
        print(str(err), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into a pager or `head` that closed early
        sys.stdout = open(os.devnull, "w")
        return 141


if __name__ == "__main__":
    sys.exit(main())
