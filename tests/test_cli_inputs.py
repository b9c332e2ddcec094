"""Every flag and input file of the ``qpwbc`` command with bad values, table-driven, in process.

Each row must give exit status 2, exactly one line on stderr that says where (the command and
flag, or the file and field) and what was wrong, nothing on stdout, no traceback, and no work
done first: the simulation, comparison and profiling entry points are replaced by functions
that fail the test if called, and rows whose mistake is visible on the command line must not
even load a scenario or a robot. (``test_cli.py`` runs a few of these through the console
script as a separate process.)
"""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

import qpwbc.cli
import qpwbc.robot
import qpwbc.spec

ROOT = Path(__file__).resolve().parent.parent
REACH = ROOT / "tasks" / "free_space_reach.yaml"
#: a file the command line cannot make: only after loading the scenario is this known
LOADED = "loaded"


def _reach_with(**changes) -> str:
    """The reach's YAML with top-level ``changes``, ``levels[0]`` edits (``level_*`` keys) and
    ``levels[0].tasks[0]`` edits (``task_*`` keys)."""
    spec = yaml.safe_load(REACH.read_text())
    for key, value in changes.items():
        if key.startswith("task_"):
            spec["levels"][0]["tasks"][0][key[5:]] = value
        elif key.startswith("level_"):
            spec["levels"][0][key[6:]] = value
        elif key == "joint":
            spec["initial"]["joints"].update(value)
        else:
            spec[key] = value
    return yaml.safe_dump(spec, sort_keys=False)


#: name -> bytes of a file the rows refer to as {name}
FILES = {
    "latin1": b"robot: talos\ndescription: caf\xe9\nlevels: [{tasks: [{type: posture}]}]\n",
    "binary": b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00",
    "random_bytes": bytes(range(128, 256)),
    "utf16": "robot: talos\n".encode("utf-16"),
    "empty": b"",
    "latin1_limits": b"description: l\xedmites\nconstraints: [{type: torque_limits}]\n",
    "binary_limits": b"constraints:\x00\x01\x02",
    "uses_latin1_limits": None,   # written in the fixture: points at latin1_limits
    "huge_gain": _reach_with(task_kp=1e300).encode(),
    "absurd_joint": _reach_with(joint={"arm_right_4_joint": 1e6}).encode(),
    "position_and_offset": _reach_with(task_target={"position": [0.1, 0.2, 0.3], "offset": [0.0, 0.0, 0.1]}).encode(),
    "rpy_on_position": _reach_with(task_target={"rpy": [0.0, 0.0, 0.1]}).encode(),
    "shorter_than_dt": _reach_with(duration=0.001).encode(),
    "wide_band": _reach_with(level_band=0.9).encode(),
    "regular_file": b"not a folder\n",
}

#: (command line, where the line starts, words it contains, whether loading a scenario/robot is allowed)
ROWS = [
    # --duration
    ("run --duration -1", "qpwbc run: --duration:", ["(0, 600] s", "-1"], False),
    ("run --duration nan", "qpwbc run: --duration:", ["(0, 600] s", "nan"], False),
    ("run --duration inf", "qpwbc run: --duration:", ["inf"], False),
    ("run --duration=-inf", "qpwbc run: --duration:", ["-inf"], False),
    ("run --duration 0", "qpwbc run: --duration:", ["(0, 600] s"], False),
    ("run --duration 1e9", "qpwbc run: --duration:", ["1e9"], False),
    ("run --duration 600.5", "qpwbc run: --duration:", ["600.5"], False),
    ("run --duration abc", "qpwbc run: --duration:", ["number of seconds", "'abc'"], False),
    ("run --duration", "qpwbc run: --duration:", ["expected one argument"], False),
    ("run --duration 0.001", "qpwbc run: --duration:", ["shorter than one control period", "dt = 0.002"], LOADED),
    ("compare --duration -1", "qpwbc compare: --duration:", ["(0, 600] s"], False),
    ("compare --duration nan", "qpwbc compare: --duration:", ["nan"], False),
    # --solver, --controller
    ("run --solver foo", "qpwbc run: --solver:", ["unknown or uninstalled solver 'foo'", "installed: hierarchical, proxsuite"], False),
    ("run --solver=", "qpwbc run: --solver:", ["solver ''"], False),
    ("compare --solver quadprogg", "qpwbc compare: --solver:", ["'quadprogg'"], False),
    ("run --controller foo", "qpwbc run: --controller:", ["invalid choice", "'qp', 'analytic'"], False),
    ("run --controller analytic --solver daqp", "qpwbc run: --solver:", ["no effect with --controller analytic"], False),
    # --states, --solvers (profile)
    ("profile --states 0", "qpwbc profile: --states:", ["between 1 and 100000", "got 0"], False),
    ("profile --states -5", "qpwbc profile: --states:", ["got -5"], False),
    ("profile --states 2.5", "qpwbc profile: --states:", ["whole number", "'2.5'"], False),
    ("profile --states 1e9", "qpwbc profile: --states:", ["'1e9'"], False),
    ("profile --states 100001", "qpwbc profile: --states:", ["got 100001"], False),
    ("profile --states abc", "qpwbc profile: --states:", ["'abc'"], False),
    ("profile --solvers=", "qpwbc profile: --solvers:", ["comma-separated", "''"], False),
    ("profile --solvers ,", "qpwbc profile: --solvers:", ["comma-separated"], False),
    ("profile --solvers daqp,", "qpwbc profile: --solvers:", ["'daqp,'"], False),
    ("profile --solvers daqp,daqp", "qpwbc profile: --solvers:", ["listed twice"], False),
    ("profile --solvers daqp,foo", "qpwbc profile: --solvers:", ["'foo'"], False),
    ("profile --states 3 --duration 1", "qpwbc profile: --duration:", ["no effect with --states"], False),
    ("profile --solver daqp", "qpwbc profile: --solver:", ["is for --hard"], False),
    # output paths
    ("run --plot /nonexistent/dir/out.png", "qpwbc run: --plot:", ["cannot write", "No such file or directory"], False),
    ("run --plot {tmp}/figure.png", "qpwbc run: --plot:", ["is a directory"], False),
    ("run --plot {tmp}/out.xyz", "qpwbc run: --plot:", ["expected a file ending in one of", ".png", "out.xyz"], False),
    ("run --plot {regular_file}/out.png", "qpwbc run: --plot:", ["cannot write", "Not a directory"], False),
    ("run --json {tmp}", "qpwbc run: --json:", ["is a directory"], False),
    ("run --json /nonexistent/dir/run.json", "qpwbc run: --json:", ["cannot write", "No such file"], False),
    ("run --json {regular_file}/run.json", "qpwbc run: --json:", ["Not a directory"], False),
    ("run --json /proc/qpwbc.json", "qpwbc run: --json:", ["cannot write"], False),
    ("run --json {tmp}/same.png --plot {tmp}/same.png", "qpwbc run: --plot:", ["same file as --json"], False),
    ("run {regular_file} --json {regular_file}", "qpwbc run: --json:", ["would overwrite the input file"], False),
    ("validate {latin1} {regular_file} --json {regular_file}", "qpwbc validate: --json:", ["would overwrite"], False),
    ("compare --plot /nonexistent/dir/out.png", "qpwbc compare: --plot:", ["cannot write"], False),
    ("compare --json {tmp}", "qpwbc compare: --json:", ["is a directory"], False),
    ("profile --plot {tmp}/figure.png", "qpwbc profile: --plot:", ["is a directory"], False),
    ("profile --json /nonexistent/dir/p.json", "qpwbc profile: --json:", ["cannot write"], False),
    ("validate {latin1} --json {tmp}", "qpwbc validate: --json:", ["is a directory"], False),
    ("info talos --json /nonexistent/dir/i.json", "qpwbc info: --json:", ["cannot write"], False),
    # commands and arguments
    ("", "qpwbc:", ["required: command"], False),
    ("frobnicate", "qpwbc: command:", ["invalid choice: 'frobnicate'"], False),
    ("run a.yaml b.yaml", "qpwbc:", ["unrecognized arguments: b.yaml"], False),
    ("run --frobnicate", "qpwbc:", ["unrecognized arguments: --frobnicate"], False),
    ("validate", "qpwbc validate:", ["required: FILE"], False),
    ("info", "qpwbc info:", ["required: robot"], False),
    ("info taloss", "robot:", ["unknown robot 'taloss'", "did you mean 'talos'"], LOADED),
    ("validate constraints/model_limits.yaml --robot taloss", "robot:", ["unknown robot 'taloss'"], LOADED),
    # input files
    ("run {latin1}", "{latin1}:", ["not UTF-8 text", "0xe9"], LOADED),
    ("run {binary}", "{binary}:", ["binary file"], LOADED),
    ("run {random_bytes}", "{random_bytes}:", ["not UTF-8 text", "0x80"], LOADED),
    ("run {utf16}", "{utf16}:", ["binary file"], LOADED),
    ("run {empty}", "{empty}:", ["expected a mapping"], LOADED),
    ("run {tmp}", "{tmp}:", ["is a directory"], LOADED),
    ("run {tmp}/missing.yaml", "{tmp}/missing.yaml:", ["file not found"], LOADED),
    ("run free_spce_reach", "free_spce_reach:", ["built-in scenario", "did you mean 'free_space_reach'"], LOADED),
    ("run {uses_latin1_limits}", "{latin1_limits}:", ["not UTF-8 text", "0xed"], LOADED),
    ("validate {latin1_limits}", "{latin1_limits}:", ["not UTF-8 text"], LOADED),
    ("validate {binary_limits}", "{binary_limits}:", ["binary file"], LOADED),
    ("run {huge_gain}", "{huge_gain}: levels[0].tasks[0].kp:", ["kp = 1e+300", "unstable at dt = 0.002 s"], LOADED),
    ("validate {absurd_joint}", "{absurd_joint}: initial.joints.arm_right_4_joint:", ["1e+06", "URDF limits"], LOADED),
    ("validate {position_and_offset}", "{position_and_offset}: levels[0].tasks[0].target:", ["not both"], LOADED),
    ("validate {rpy_on_position}", "{rpy_on_position}: levels[0].tasks[0].target.rpy:", ["unknown key"], LOADED),
    ("validate {shorter_than_dt}", "{shorter_than_dt}: duration:", ["shorter than one control period"], LOADED),
    ("validate {wide_band}", "{wide_band}: levels[0].band:", ["0.5", "0.9"], LOADED),
]


@pytest.fixture
def files(tmp_path):
    """Write every file of ``FILES``; returns name -> path (and ``tmp``, the folder)."""
    paths = {"tmp": tmp_path}
    for name, content in FILES.items():
        paths[name] = tmp_path / f"{name}.yaml"
        if content is not None:
            paths[name].write_bytes(content)
    (tmp_path / "figure.png").mkdir()
    paths["uses_latin1_limits"].write_text(_reach_with(constraints=str(paths["latin1_limits"])))
    return paths


@pytest.fixture
def work(monkeypatch):
    """What the command did: ``loaded`` if it read a scenario or a robot; running a simulation, a
    comparison or a profile fails the test."""
    done = []

    def forbidden(name):
        def call(*args, **kwargs):
            raise AssertionError(f"{name} ran before the input was rejected")
        return call

    def counted(function):
        def call(*args, **kwargs):
            done.append(LOADED)
            return function(*args, **kwargs)
        return call

    monkeypatch.setattr("qpwbc.sim.simulate", forbidden("simulate"))
    monkeypatch.setattr("qpwbc.compare.compare", forbidden("compare"))
    monkeypatch.setattr("qpwbc.profiling.profile_scenario", forbidden("profile_scenario"))
    monkeypatch.setattr(qpwbc.spec, "load_scenario", counted(qpwbc.spec.load_scenario))
    monkeypatch.setattr(qpwbc.spec, "read_yaml", counted(qpwbc.spec.read_yaml))
    monkeypatch.setattr(qpwbc.robot.Robot, "load", classmethod(counted(qpwbc.robot.Robot.load.__func__)))
    return done


@pytest.mark.parametrize("line, where, words, may_load", ROWS, ids=[row[0] or "(nothing)" for row in ROWS])
def test_bad_input_exits_2_with_one_line_and_no_work(files, work, capsys, monkeypatch, line, where, words, may_load):
    monkeypatch.chdir(ROOT)
    argv = [part.format(**files) for part in line.split()]
    status = qpwbc.cli.main(argv)
    out, err = capsys.readouterr()
    assert status == 2, err
    assert out == ""
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(where.format(**files)), lines[0]
    for word in words:
        assert word in lines[0], lines[0]
    if not may_load:
        assert work == [], "a scenario or robot was loaded before the command line was checked"


def test_an_output_path_check_leaves_no_file_behind(files, work, capsys, monkeypatch):
    """Checking --json writable creates nothing when the run is then rejected."""
    monkeypatch.chdir(ROOT)
    target = files["tmp"] / "result.json"
    assert qpwbc.cli.main(["run", "--json", str(target), "--duration", "0.001"]) == 2
    assert not target.exists()
