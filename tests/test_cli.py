"""The ``qpwbc`` console script end to end, through subprocesses (the README's command line).

Every command this module needs is started once, two at a time, by the ``cli`` fixture (an
interpreter start costs ~2 s); the tests read the results. Subprocesses get
``OPENBLAS_NUM_THREADS=1`` unless the caller set it: OpenBLAS's threads only slow these small
factorisations down when the two cores are shared.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
REACH = ROOT / "tasks" / "free_space_reach.yaml"
TIGHT = ROOT / "tasks" / "tight_torque_reach.yaml"
TASK_FILES = sorted((ROOT / "tasks").glob("*.yaml"))
RUN_FIELDS = {"steps", "controller", "solver", "com_drift_m", "momentum_drift", "max_base_wrench",
              "max_constraint_violation", "tasks", "step_time_us"}


def qpwbc_command() -> list[str]:
    """The installed console script next to the interpreter, on PATH, or ``python -m qpwbc.cli``."""
    script = Path(sys.executable).parent / "qpwbc"
    if script.is_file():
        return [str(script)]
    found = shutil.which("qpwbc")
    return [found] if found else [sys.executable, "-m", "qpwbc.cli"]


def run_cli(*args, cwd=ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
    return subprocess.run([*qpwbc_command(), *map(str, args)], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


# --- bad inputs: each file is the reach with one mistake ------------------------------------------

def _edited(**changes):
    """The reach's YAML with ``changes`` applied: ``"a/0/b"`` key paths -> value."""
    def make() -> str:
        spec = yaml.safe_load(REACH.read_text())
        for path, value in changes.items():
            node = spec
            keys = path.split("/")
            for key in keys[:-1]:
                node = node[int(key)] if key.isdigit() else node[key]
            node[keys[-1]] = value
        return yaml.safe_dump(spec, sort_keys=False)
    return make


#: case -> (file text, field the line must name, words it must contain)
BAD = {
    "unknown_frame": (_edited(**{"levels/0/tasks/0/frame": "gripper_right_base_lnk"}),
                      "levels[0].tasks[0].frame", ["unknown frame", "did you mean"]),
    "unknown_joint": (_edited(**{"initial/joints/arm_right_9_joint": 0.1}),
                      "initial.joints.arm_right_9_joint", ["unknown joint"]),
    "unknown_key": (_edited(**{"levels/0/tasks/0/kpp": 25}), "levels[0].tasks[0].kpp", ["unknown key", "'kp'"]),
    "vector_length": (_edited(**{"levels/0/tasks/0/target/offset": [0.1, 0.2]}),
                      "levels[0].tasks[0].target.offset", ["3"]),
    "negative_gain": (_edited(**{"levels/0/tasks/0/kp": -5.0}), "levels[0].tasks[0].kp", ["0"]),
    "nan": (lambda: REACH.read_text().replace("kp: 25", "kp: .nan"), "levels[0].tasks[0].kp", ["finite"]),
    "missing_file": (None, "", ["not found"]),
    "bad_yaml": (lambda: REACH.read_text().replace("kp: 25", "kp: [25"), "", ["line ", "invalid YAML"]),
    "unknown_robot": (_edited(robot="taloss"), "robot", ["unknown robot", "taloss"]),
    "unknown_constraint_file": (_edited(constraints="model_limitz"), "constraints", ["model_limitz"]),
    "unknown_task_type": (_edited(**{"levels/0/tasks/0/type": "positon"}), "levels[0].tasks[0]",
                          ["positon", "type"]),
}
RUN_BAD = ("unknown_frame", "unknown_key")   # also through `qpwbc run`
#: a few rows of test_cli_inputs.py through the console script: exit status 2 and one line at the process level
PROCESS_BAD = {"duration_nan": ("run", "--duration", "nan"), "json_directory": ("run", "--json", ROOT / "tasks"),
               "plot_missing_folder": ("compare", "--plot", "/nonexistent/dir/out.png"),
               "states_negative": ("profile", "--states", "-5")}


@pytest.fixture(scope="module")
def cli(tmp_path_factory):
    """Start every command once (two at a time); name -> (CompletedProcess, working folder)."""
    out = tmp_path_factory.mktemp("cli")
    bad = tmp_path_factory.mktemp("bad")
    files = {}
    for case, (text, _, _) in BAD.items():
        files[case] = bad / f"{case}.yaml"
        if text is not None:
            files[case].write_text(text())
    assert not files["missing_file"].exists()
    jobs = {
        "compare_tight": ("compare", TIGHT, "--duration", "0.1", "--json", out / "tight.json", "--quiet"),
        "run_qp": ("run", "tasks/free_space_reach.yaml", "--duration", "0.2", "--json", out / "qp.json",
                   "--plot", out / "qp.png", "--quiet"),
        "run_analytic": ("run", "tasks/free_space_reach.yaml", "--duration", "0.2", "--controller", "analytic",
                         "--json", out / "analytic.json", "--quiet"),
        "compare_free": ("compare", REACH, "--duration", "0.1", "--json", out / "free.json", "--quiet"),
        "run_thrusters": ("run", "space_grasp", "--duration", "0.2", "--json", out / "space.json", "--plot",
                          out / "space.png", "--quiet"),
        "compare_box": ("compare", "jetpack_reach", "--duration", "0.05", "--json", out / "jetpack.json", "--quiet"),
        "profile_thrusters": ("profile", "aerial_reach", "--duration", "0.05", "--json", out / "aerial.json", "--quiet"),
        "run_contact": ("run", "handrail_reach", "--duration", "0.2", "--json", out / "handrail.json", "--quiet"),
        "compare_contact": ("compare", "handrail_reach", "--duration", "0.05", "--json", out / "handrail_compare.json",
                            "--quiet"),
        "run_contact_mujoco": ("run", "handrail_reach", "--plant", "mujoco", "--duration", "0.01", "--quiet"),
        "validate_good": ("validate", *[p.relative_to(ROOT) for p in TASK_FILES]),
        "validate_bad": ("validate", *files.values()),
        **{f"run_{case}": ("run", files[case], "--duration", "0.01", "--quiet") for case in RUN_BAD},
        **{f"process_{name}": args for name, args in PROCESS_BAD.items()},
    }
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {name: pool.submit(run_cli, *args) for name, args in jobs.items()}
        results = {name: f.result() for name, f in futures.items()}
    return {"results": results, "out": out, "files": files}


def ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert proc.returncode == 0, f"exit {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    assert "Traceback" not in proc.stderr
    return proc


# --- run ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("controller", ["qp", "analytic"])
def test_run_writes_the_summary_json(cli, controller):
    ok(cli["results"][f"run_{controller}"])
    summary = json.loads((cli["out"] / f"{controller}.json").read_text())
    assert RUN_FIELDS <= set(summary)
    assert summary["steps"] == 100                      # 0.2 s at dt = 2 ms
    assert summary["controller"] == controller
    assert summary["solver"] == ("hierarchical" if controller == "qp" else None)
    assert set(summary["tasks"]) == {"right_hand", "posture"}
    for name, task in summary["tasks"].items():
        assert set(task) >= {"final_error", "max_error"}
        assert 0 <= task["final_error"] <= task["max_error"]
    # the reach starts at |offset| = |(0.25, -0.1, 0.25)| m and is moving towards it
    assert summary["tasks"]["right_hand"]["max_error"] == pytest.approx(math.hypot(0.25, 0.1, 0.25), abs=1e-9)
    assert summary["tasks"]["right_hand"]["final_error"] < 0.3
    # free space, no limits: momentum and CoM conserved to integrator error, no base wrench
    assert summary["momentum_drift"] < 1e-6 and summary["com_drift_m"] < 1e-6
    assert summary["max_base_wrench"] < 1e-8
    assert summary["max_constraint_violation"] == 0.0
    times = summary["step_time_us"]
    assert 0 < times["median"] <= times["p95"]


def test_run_writes_the_plot(cli):
    png = cli["out"] / "qp.png"
    assert png.is_file() and png.stat().st_size > 1000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_run_prints_a_human_summary(cli):
    stdout = cli["results"]["run_qp"].stdout
    assert "right_hand" in stdout and "momentum drift" in stdout
    assert "wrote" in stdout


# --- compare --------------------------------------------------------------------------------------

def test_compare_tight_torque_analytic_breaks_the_limits_qp_keeps_them(cli):
    ok(cli["results"]["compare_tight"])
    result = json.loads((cli["out"] / "tight.json").read_text())
    same = result["same_states"]
    assert result["steps"] == 50
    assert same["analytic_broken_limits"].get("torque_limits", 0) > 0
    assert same["analytic_max_violation"] > 1.0                      # N m past the box
    qp, analytic = result["closed_loop"]["qp"], result["closed_loop"]["analytic"]
    assert qp["max_constraint_violation"] < 1e-6                     # N m: solver tolerance
    assert analytic["max_constraint_violation"] > 1.0
    assert qp["constraint_active_steps"]["torque_limits"] > 0
    assert qp["max_base_wrench"] < 1e-6


def test_compare_free_space_agrees_to_solver_tolerance(cli):
    """No constraint is active, so the QP cascade is the analytic controller: tau equal to < 1e-5 N m."""
    ok(cli["results"]["compare_free"])
    result = json.loads((cli["out"] / "free.json").read_text())
    same = result["same_states"]
    assert same["steps_with_active_constraint"] == 0
    assert same["analytic_broken_limits"] == {}
    assert same["tau_diff_max_no_active_constraint"] < 1e-5
    qp, analytic = result["closed_loop"]["qp"], result["closed_loop"]["analytic"]
    for name in qp["tasks"]:
        assert qp["tasks"][name]["final_error"] == pytest.approx(analytic["tasks"][name]["final_error"], abs=1e-9)


# --- an actuated base -----------------------------------------------------------------------------

def test_run_reports_peak_and_integrated_thrust(cli):
    """``run space_grasp --json``: the base summary's peak and integrated thrust (sum u dt) are those of
    the same closed loop simulated here in Python, and every thrust is inside the file's bounds."""
    import numpy as np

    from qpwbc import QPController, load_scenario
    from qpwbc.sim import simulate

    ok(cli["results"]["run_thrusters"])
    assert (cli["out"] / "space.png").stat().st_size > 0
    base = json.loads((cli["out"] / "space.json").read_text())["base"]
    scenario = load_scenario("space_grasp")
    log = simulate(scenario.robot, QPController(scenario.robot, scenario.stack, scenario.constraints, base=scenario.base),
                   scenario.q0, scenario.v0, scenario.dt, 0.2, scenario.substeps, progress=False)
    thrust = log.arrays("thrust")
    assert base["kind"] == "thrusters" and base["bound_active_steps"] == sum(log.base_active)
    assert base["peak_thrust_N"] == pytest.approx(thrust.max(), rel=1e-9)
    assert base["integrated_thrust_Ns"] == pytest.approx(thrust.sum() * scenario.dt, rel=1e-9)
    assert min(t.min_thrust for t in scenario.base.items) - 1e-12 <= thrust.min()
    assert thrust.max() <= max(t.max_thrust for t in scenario.base.items) + 1e-12


def test_compare_shows_both_base_wrenches(cli):
    """``compare jetpack_reach``: the QP's and the analytic controller's base wrench step by step, equal
    while the box is not active (the cascade is then the analytic controller)."""
    import numpy as np

    ok(cli["results"]["compare_box"])
    same = json.loads((cli["out"] / "jetpack.json").read_text())["same_states"]
    qp, analytic = np.array(same["base_wrench_qp"]), np.array(same["base_wrench_analytic"])
    assert qp.shape == analytic.shape == (25, 6) and np.abs(qp).max() > 1.0
    assert same["base_wrench_diff_max"] == pytest.approx(np.abs(qp - analytic).max(), abs=1e-15)
    assert same["base_wrench_diff_max"] < 1e-9 * np.abs(qp).max()


def test_profile_runs_with_thrusters_on_the_core_solver(cli):
    """``profile aerial_reach``: both controllers are timed; the level-by-level backends, which solve the
    free-floating cascade only, are skipped, and the result says why."""
    ok(cli["results"]["profile_thrusters"])
    result = json.loads((cli["out"] / "aerial.json").read_text())
    assert set(result["controllers"]) == {"analytic", "qp/hierarchical"}
    assert "hierarchical solver only" in result["skipped_solvers"]
    for timing in result["controllers"].values():
        assert timing["total"]["median"] > 0


def test_run_reports_the_contact(cli):
    """``run handrail_reach --json``: the contact's largest force is the one of the same closed loop
    simulated here, the rail frame stays put and the plant's forces are the commanded ones."""
    import numpy as np

    from qpwbc import load_scenario
    from qpwbc.sim import simulate

    ok(cli["results"]["run_contact"])
    contact = json.loads((cli["out"] / "handrail.json").read_text())["contacts"]["handrail"]
    scenario = load_scenario("handrail_reach")
    log = simulate(scenario.robot, scenario.controller("qp"), scenario.q0, scenario.v0, scenario.dt, 0.2,
                   scenario.substeps, progress=False)
    forces = log.arrays("forces")
    assert contact["kind"] == "surface" and contact["frame"] == "gripper_left_base_link"
    assert contact["max_force_N"] == pytest.approx(np.linalg.norm(forces[:, :3], axis=1).max(), rel=1e-9)
    assert contact["max_force_N"] > 10.0
    assert contact["drift_m"] < 1e-8 and contact["drift_rad"] < 1e-8
    assert contact["plant_gap"] < 1e-9 * contact["max_force_N"]


def test_compare_agrees_with_a_contact(cli):
    ok(cli["results"]["compare_contact"])
    same = json.loads((cli["out"] / "handrail_compare.json").read_text())["same_states"]
    assert same["steps_with_active_constraint"] == 0
    assert same["tau_diff_max"] < 1e-9


def test_mujoco_plant_refuses_a_contact_in_one_line(cli):
    proc = cli["results"]["run_contact_mujoco"]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == ("qpwbc run: --plant: the MuJoCo plant holds no contact (handrail (surface, "
                                   "gripper_left_base_link)): use the pinocchio plant")


# --- validate -------------------------------------------------------------------------------------

def test_validate_every_shipped_task_file(cli):
    proc = ok(cli["results"]["validate_good"])
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == len(TASK_FILES)
    for path, line in zip(TASK_FILES, lines):
        assert line.startswith(f"{path.relative_to(ROOT)}: ok"), line
    assert proc.stderr.strip() == ""


def test_validate_bad_files_exits_2_without_traceback(cli):
    proc = cli["results"]["validate_bad"]
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout.strip() == ""
    # every line of stderr belongs to one of the files
    files = [str(p) for p in cli["files"].values()]
    for line in proc.stderr.strip().splitlines():
        assert any(line.startswith(f"{f}:") for f in files), line


@pytest.mark.parametrize("case", list(BAD))
def test_validate_bad_input_one_located_line(cli, case):
    """Exactly one stderr line for the file, naming the file and the field, and the reason."""
    path = str(cli["files"][case])
    _, field, words = BAD[case]
    lines = [line for line in cli["results"]["validate_bad"].stderr.splitlines() if line.startswith(f"{path}:")]
    assert len(lines) == 1, f"{len(lines)} lines for {case}:\n" + "\n".join(lines)
    line = lines[0]
    if field:
        assert line.startswith(f"{path}: {field}:") or line.startswith(f"{path}: {field} "), line
    for word in words:
        assert word in line, line


@pytest.mark.parametrize("case", RUN_BAD)
def test_run_bad_input_exits_2_with_one_line(cli, case):
    proc = cli["results"][f"run_{case}"]
    path = str(cli["files"][case])
    _, field, words = BAD[case]
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"{path}: {field}:"), lines[0]
    for word in words:
        assert word in lines[0]


@pytest.mark.parametrize("name", list(PROCESS_BAD))
def test_bad_flag_through_the_console_script(cli, name):
    proc = cli["results"][f"process_{name}"]
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert len(proc.stderr.splitlines()) == 1 and proc.stderr.startswith("qpwbc "), proc.stderr
