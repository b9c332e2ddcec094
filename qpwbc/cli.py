"""The ``qpwbc`` command: run, compare, profile, validate scenarios and describe robots.

Every flag is checked when the command line is parsed, and every output path is checked
writable, before any scenario is loaded or simulated: bad input costs no work and reads as one
line ``where: what was wrong`` on stderr, exit status 2.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from .errors import QpwbcError
from .robot import single_threaded_blas
from .schema import MAX_DURATION

#: the QP backend when --solver is not given
DEFAULT_SOLVER = "hierarchical"
#: the most random states ``profile --states`` takes (each is one solve per controller)
MAX_STATES = 100_000


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose usage errors are a :class:`QpwbcError` (one line, exit 2) instead of usage + message,
    and which takes no abbreviated flag (``--solver`` is not ``--solvers``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, allow_abbrev=False, **kwargs)

    def error(self, message):
        raise QpwbcError(message.replace("argument ", "", 1), source=self.prog)


# --- flag types: each returns the checked value or raises argparse.ArgumentTypeError -------------

def duration(text: str) -> float:
    """``--duration``: seconds in (0, MAX_DURATION] (the schema's cap for a file's ``duration``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got '{text}'") from None
    if not (math.isfinite(value) and 0 < value <= MAX_DURATION):
        raise argparse.ArgumentTypeError(f"expected a duration in (0, {MAX_DURATION:g}] s, got {text}")
    return value


def state_count(text: str) -> int:
    """``--states``: a whole number in [1, MAX_STATES]."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of states, got '{text}'") from None
    if not 1 <= value <= MAX_STATES:
        raise argparse.ArgumentTypeError(f"expected between 1 and {MAX_STATES} states, got {value}")
    return value


def solver_name(text: str) -> str:
    """``--solver``: the core's solver or an installed backend (:func:`qpwbc.cascade.solver_names`)."""
    from .cascade import solver_names

    installed = solver_names()
    if text not in installed:
        raise argparse.ArgumentTypeError(f"unknown or uninstalled solver '{text}'; installed: {', '.join(installed)}")
    return text


def solver_list(text: str) -> list[str]:
    """``--solvers``: comma-separated installed backends, at least one, each once."""
    names = text.split(",")
    if not text.strip() or any(not name.strip() for name in names):
        raise argparse.ArgumentTypeError(f"expected comma-separated solver names, got '{text}'")
    names = [solver_name(name.strip()) for name in names]
    if len(set(names)) < len(names):
        raise argparse.ArgumentTypeError(f"a solver is listed twice in '{text}'")
    return names


def output_path(text: str) -> Path:
    """An output file that can be written now: its folder exists, it is not a folder, and opening it
    for appending works (a file this creates is removed again; an existing one is left as it was)."""
    path = Path(text)
    if not text or path.is_dir():
        raise argparse.ArgumentTypeError(f"'{text}' is a directory, expected a file path")
    existed = path.exists()
    try:
        with open(path, "a"):
            pass
    except OSError as err:
        raise argparse.ArgumentTypeError(f"cannot write '{text}': {err.strerror}") from None
    if not existed:
        path.unlink()
    return path


def html_path(text: str) -> Path:
    """``--html``: a writable file ending in ``.html``."""
    if Path(text).suffix.lower() not in (".html", ".htm"):
        raise argparse.ArgumentTypeError(f"expected a file ending in .html, got '{text}'")
    return output_path(text)


def plot_path(text: str) -> Path:
    """``--plot``: a writable file whose extension matplotlib can write (``.png``, ``.pdf``, ``.svg``, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    extension = Path(text).suffix.lstrip(".").lower()
    if extension not in formats:
        raise argparse.ArgumentTypeError(f"expected a file ending in one of .{', .'.join(sorted(formats))}, "
                                         f"got '{text}'")
    return output_path(text)


# --- commands --------------------------------------------------------------------------------------



def _write_json(path, payload) -> None:
    if path:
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


def _check_outputs(args) -> None:
    """``--json`` and ``--plot`` may name neither the same file nor an input file (each was checked
    writable when parsed), and ``--solver`` must mean something."""
    source = f"qpwbc {args.command}"
    inputs = [getattr(args, "spec", None), getattr(args, "robot", None), *getattr(args, "specs", [])]
    inputs = {Path(name).resolve(): name for name in inputs if name and Path(name).is_file()}
    outputs = {flag: getattr(args, flag[2:], None) for flag in ("--json", "--plot", "--html")}
    seen = {}
    for flag, path in outputs.items():
        if path is None:
            continue
        if path.resolve() in inputs:
            raise QpwbcError(f"would overwrite the input file '{inputs[path.resolve()]}'", flag, source)
        if path.resolve() in seen:
            raise QpwbcError(f"names the same file as {seen[path.resolve()]}, '{path}'", flag, source)
        seen[path.resolve()] = flag
    if getattr(args, "controller", None) == "analytic" and getattr(args, "solver", None) is not None:
        raise QpwbcError("has no effect with --controller analytic (it solves no QP)", "--solver", source)


def _scenario(args):
    """The scenario of ``args.spec`` (the default one without it), ``--duration`` applied; a warning
    on stderr when its initial state is outside its constraints."""
    from .sim import control_steps
    from .spec import DEFAULT_SCENARIO, load_scenario

    _check_outputs(args)
    scenario = load_scenario(args.spec or DEFAULT_SCENARIO)
    if getattr(args, "duration", None) is not None:
        control_steps(args.duration, scenario.dt, "--duration", f"qpwbc {args.command}")
        scenario.duration = args.duration
    _warn_outside(scenario)
    return scenario


def _warn_outside(scenario) -> list[str]:
    """Print (stderr) one line naming where the initial state breaks the constraints; returns them."""
    outside = scenario.outside_constraints()
    if outside:
        print(f"{scenario.path}: initial: warning: the initial state is outside {'; '.join(outside)} "
              "(a QP controller starts in its least-violation mode)", file=sys.stderr)
    return outside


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

    scenario = _scenario(args)
    plant = make_plant(args.plant, scenario, f"qpwbc {args.command}")
    solver = args.solver or DEFAULT_SOLVER
    controller = scenario.controller(args.controller, solver)
    log = simulate(scenario.robot, controller, scenario.q0, scenario.v0, scenario.dt, scenario.duration,
                   scenario.substeps, progress=not args.quiet, plant=plant)
    summary = summarize_run(log, scenario, controller)
    text = format_run(summary)
    if args.plant != "pinocchio":
        summary["plants"] = compare_plants(scenario, lambda: scenario.controller(args.controller, solver),
                                           log, plant, progress=not args.quiet)
        text += "\n" + format_plants(summary["plants"])
    code = _report(args, text, summary, lambda path: plot_run(log, scenario, path))
    _write_html(args.html, log, scenario)
    return code


def cmd_compare(args) -> int:
    from .compare import compare_runs, format_compare
    from .plant_compare import compare_plants, format_plants, make_plant
    from .plots import plot_compare

    scenario = _scenario(args)
    plant = make_plant(args.plant, scenario, f"qpwbc {args.command}")
    solver = args.solver or DEFAULT_SOLVER
    result, logs = compare_runs(scenario, solver, progress=not args.quiet, plant=plant)
    text = format_compare(result)
    if args.plant != "pinocchio":
        result["plants"] = {name: compare_plants(scenario, lambda name=name: scenario.controller(name, solver),
                                                 log, plant, progress=not args.quiet) for name, log in logs.items()}
        text += "".join(f"\n  {name}:\n" + format_plants(table) for name, table in result["plants"].items())
    code = _report(args, text, result, lambda path: plot_compare(result, path))
    _write_html(args.html, logs, scenario)
    return code


def cmd_profile(args) -> int:
    from .cascade import solver_names
    from .plots import plot_profile
    from .profiling import format_profile, profile_scenario

    if args.states is not None and args.duration is not None:
        raise QpwbcError("has no effect with --states (random states are not a trajectory)", "--duration",
                         "qpwbc profile")
    if args.hard is not None:
        return _profile_hard(args)
    if args.solver is not None:
        raise QpwbcError("is for --hard; profile compares backends with --solvers", "--solver", "qpwbc profile")
    scenario = _scenario(args)
    result = profile_scenario(scenario, args.solvers or solver_names(), args.states, progress=not args.quiet)
    return _report(args, format_profile(result), result, lambda path: plot_profile(result, path))


def _profile_hard(args) -> int:
    """``profile --hard N``: worst and cold steps on hard states of SPEC, or of every shipped scenario."""
    from .hard_states import format_hard, profile_hard
    from .spec import builtin_names, load_scenario

    for flag in ("states", "duration", "plot", "solvers"):
        if getattr(args, flag) is not None:
            raise QpwbcError("has no effect with --hard", f"--{flag}", "qpwbc profile")
    _check_outputs(args)
    scenarios = [load_scenario(args.spec)] if args.spec else [load_scenario(name) for name in builtin_names("tasks")]
    result = profile_hard(scenarios, args.hard, args.solver or DEFAULT_SOLVER, progress=not args.quiet)
    return _report(args, format_hard(result), result)


def _validate_one(path: str, robot) -> dict:
    """Check one task or constraint file: ``{"file", "ok", "kind", "summary", "warnings"}``; raises QpwbcError."""
    from .spec import is_constraint_file, load_constraints, load_scenario, read_constraint_file, read_yaml, scenario_path

    if is_constraint_file(read_yaml(scenario_path(path))):
        resolved, spec = read_constraint_file(path)
        if robot is not None:
            load_constraints(resolved, robot)
        checked = f"; joint names checked on {robot.name}" if robot is not None else ""
        summary = f"constraint file: {', '.join(c.type for c in spec.constraints) or 'no constraints'}{checked}"
        return {"file": path, "ok": True, "kind": "constraints", "summary": summary, "warnings": []}
    scenario = load_scenario(path)
    levels = " / ".join(level.name for level in scenario.stack.levels)
    summary = f"{scenario.robot.name}, {len(scenario.stack.levels)} levels: {levels}; {len(scenario.constraints)} constraints"
    changes = len(scenario.stack.timeline.changes)
    summary += f"; {changes} task changes scheduled" if changes else ""
    return {"file": path, "ok": True, "kind": "scenario", "summary": summary, "warnings": _warn_outside(scenario)}


def cmd_validate(args) -> int:
    from .robot import Robot

    _check_outputs(args)
    robot = Robot.load(args.robot) if args.robot else None
    failed, results = 0, []
    for path in args.specs:
        try:
            result = _validate_one(path, robot)
        except QpwbcError as err:
            failed += 1
            print(str(err), file=sys.stderr)
            results.append({"file": path, "ok": False, "error": str(err)})
            continue
        print(f"{path}: ok ({result['summary']})")
        results.append(result)
    _write_json(args.json, {"files": results})
    return 2 if failed else 0


def format_info(info: dict) -> str:
    """The human form of :meth:`qpwbc.robot.Robot.describe`."""
    def limit(value):
        return "-" if value is None else f"{value:.4g}"

    lines = [f"{info['robot']}: nq={info['nq']}, nv={info['nv']} ({info['actuated']} actuated joints), "
             f"mass {info['mass_kg']:.3f} kg",
             f"  {'#':>3}  {'joint':<28}{'q_min [rad]':>12}{'q_max [rad]':>12}{'qd_max [rad/s]':>15}{'tau_max [N m]':>14}"]
    lines += [f"  {j['index']:>3}  {j['name']:<28}{limit(j['q_min']):>12}{limit(j['q_max']):>12}"
              f"{limit(j['qd_max']):>15}{limit(j['tau_max']):>14}" for j in info["joints"]]
    lines.append(f"  frames ({len(info['frames'])}): name, type, parent joint")
    lines += [f"    {f['name']:<40}{f['type']:<13}{f['joint']}" for f in info["frames"]]
    return "\n".join(lines)


def cmd_info(args) -> int:
    from .robot import Robot

    _check_outputs(args)
    info = Robot.load(args.robot).describe()
    print(format_info(info))
    _write_json(args.json, info)
    return 0


def parser() -> argparse.ArgumentParser:
    from .spec import builtin_names

    scenarios = ", ".join(builtin_names("tasks"))
    p = ArgumentParser(prog="qpwbc", description="Whole-body control of free-floating robots.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)

    def common(sp, solver=True):
        sp.add_argument("spec", nargs="?", help=f"task file, or a built-in scenario ({scenarios}); "
                                                "default: free_space_reach")
        sp.add_argument("--json", metavar="PATH", type=output_path, help="write the machine-readable result here")
        sp.add_argument("--plot", metavar="PATH.png", type=plot_path, help="write a figure here")
        if solver:
            sp.add_argument("--solver", type=solver_name,
                            help="hierarchical (the core's, default), or a QP backend solved level by level: proxsuite, osqp, daqp or another qpsolvers name")
        sp.add_argument("--duration", type=duration, help=f"override the scenario's duration, (0, {MAX_DURATION:g}] s")
        sp.add_argument("--quiet", action="store_true", help="no progress bar")
        return sp

    run = common(sub.add_parser("run", help="closed loop; no SPEC runs the built-in default"))
    run.add_argument("--controller", choices=("qp", "analytic"), default="qp")
    run.set_defaults(func=cmd_run)
    cmp_ = common(sub.add_parser("compare", help="analytic vs QP from the same state, step by step"))
    cmp_.set_defaults(func=cmd_compare)
    for sp in (run, cmp_):
        sp.add_argument("--html", metavar="PATH.html", type=html_path,
                        help="3-D animation of the run(s): one self-contained file")
        sp.add_argument("--plant", choices=("pinocchio", "mujoco"), default="pinocchio",
                        help="what integrates the robot: pinocchio ABA + RK4, or MuJoCo (reported next to pinocchio)")
    prof = common(sub.add_parser("profile", help="solve time per stage, per level and per QP backend"), solver=False)
    prof.add_argument("--solvers", type=solver_list, help="comma-separated backends (default: every installed one)")
    prof.add_argument("--states", type=state_count, help=f"profile N random states (1 to {MAX_STATES}) "
                                                         "instead of the closed loop")
    prof.add_argument("--hard", type=state_count, metavar="N",
                      help="worst case: N random states with three joints past a limit and moving out, on SPEC or on "
                           "every shipped scenario, with the model's limits; cold and worst step per controller")
    prof.add_argument("--solver", type=solver_name, help="with --hard: the QP controller's backend")
    prof.set_defaults(func=cmd_profile)
    val = sub.add_parser("validate", help="check task files and constraint files")
    val.add_argument("specs", nargs="+", metavar="FILE")
    val.add_argument("--robot", help="check constraint files' joint names against this robot")
    val.add_argument("--json", metavar="PATH", type=output_path)
    val.set_defaults(func=cmd_validate)
    info = sub.add_parser("info", help="a robot's joints with their limits, and its frames")
    info.add_argument("robot", help="talos, g1, icub, romeo, sample_humanoid or a URDF path")
    info.add_argument("--json", metavar="PATH", type=output_path)
    info.set_defaults(func=cmd_info)
    return p


def main(argv=None) -> int:
    """Entry point: exit 0 on success, 2 with one line per error on bad input."""
    try:
        args = parser().parse_args(argv)
        single_threaded_blas()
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
