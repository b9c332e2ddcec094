"""YAML scenarios and constraint files (qpwbc.spec), in process.

Targets are recomputed from the YAML text with pinocchio's ``framesForwardKinematics`` on
``q0`` (a fresh ``Data``), limits from the pinocchio model; error messages must read
``file: field.path: reason``.
"""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from qpwbc import JointPositionLimits, JointVelocityLimits, QpwbcError, Robot, TorqueLimits
from qpwbc.spec import load_constraints, load_scenario

ROOT = Path(__file__).resolve().parent.parent
TASK_FILES = sorted((ROOT / "tasks").glob("*.yaml"))
REACH = ROOT / "tasks" / "free_space_reach.yaml"


@pytest.fixture(scope="module")
def scenarios():
    """Every shipped task file, loaded once: name -> (YAML dict, Scenario)."""
    return {p.stem: (yaml.safe_load(p.read_text()), load_scenario(p)) for p in TASK_FILES}


def test_there_are_task_files():
    assert len(TASK_FILES) >= 6
    assert REACH in TASK_FILES


@pytest.mark.parametrize("path", TASK_FILES, ids=lambda p: p.stem)
def test_every_task_file_loads(scenarios, path):
    """``load_scenario`` gives robot, stack, constraints, q0, v0, dt and duration as written."""
    raw, scn = scenarios[path.stem]
    model = scn.robot.model
    assert isinstance(scn.robot, Robot) and scn.robot.name == raw["robot"]
    assert scn.q0.shape == (model.nq,) and scn.v0.shape == (model.nv,)
    assert np.all(np.isfinite(scn.q0)) and np.all(np.isfinite(scn.v0))
    assert abs(np.linalg.norm(scn.q0[3:7]) - 1) < 1e-12
    assert scn.dt == pytest.approx(raw.get("dt", 0.002))
    assert scn.duration == pytest.approx(raw.get("duration", 2.0))
    assert len(scn.stack.levels) == len(raw["levels"])
    assert [len(level.tasks) for level in scn.stack.levels] == [len(level["tasks"]) for level in raw["levels"]]
    assert isinstance(scn.constraints, list)
    assert (len(scn.constraints) > 0) == ("constraints" in raw)
    # initial joints are where the file puts them (independently: the model's own joint indices)
    for name, value in raw.get("initial", {}).get("joints", {}).items():
        assert scn.q0[model.joints[model.getJointId(name)].idx_q] == pytest.approx(value)


def _frame_tasks(raw):
    """World-frame frame/position/orientation tasks of a task file."""
    for level in raw["levels"]:
        for task in level["tasks"]:
            if task["type"] in ("frame", "position", "orientation") and task.get("reference") is None:
                yield task


@pytest.mark.parametrize("path", TASK_FILES, ids=lambda p: p.stem)
def test_offset_target_is_initial_pose_plus_offset(scenarios, path):
    """``target = p_frame(q0) + offset`` (and ``R = rpy(rpy_offset) R_frame(q0)``), from ``framesForwardKinematics``.

    What the target does not give holds its initial value (no offset: the initial pose).
    """
    raw, scn = scenarios[path.stem]
    tasks = list(_frame_tasks(raw))
    model = scn.robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, scn.q0)
    for task_spec in tasks:
        pose0 = data.oMf[model.getFrameId(task_spec["frame"])]
        target = task_spec.get("target", {})
        if "position" in target:
            p_expected = np.array(target["position"])
        else:
            p_expected = pose0.translation + np.array(target.get("offset", [0.0, 0.0, 0.0]))
        if "rpy" in target:
            R_expected = pin.rpy.rpyToMatrix(np.array(target["rpy"]))
        else:
            R_expected = pin.rpy.rpyToMatrix(np.array(target.get("rpy_offset", [0.0, 0.0, 0.0]))) @ pose0.rotation
        task = next(t for t in scn.stack.tasks if t.name == task_spec.get("name", task_spec["frame"]))
        if task_spec["type"] == "position":   # a tumbling target starts there (t = 0)
            target0 = task.target(0.0) if callable(task.target) else task.target
            assert np.allclose(target0, p_expected, rtol=0, atol=1e-12), task.name
        elif task_spec["type"] == "frame":
            assert np.allclose(task.target.translation, p_expected, rtol=0, atol=1e-12), task.name
            assert np.allclose(task.target.rotation, R_expected, rtol=0, atol=1e-12), task.name
        else:
            assert np.allclose(task.target, R_expected, rtol=0, atol=1e-12), task.name


def test_reach_offset_target_by_hand(scenarios):
    """The documented reach: the right gripper goes to its initial position + (0.25, -0.1, 0.25) m."""
    _, scn = scenarios["free_space_reach"]
    model = scn.robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, scn.q0)
    p0 = data.oMf[model.getFrameId("gripper_right_base_link")].translation
    hand = next(t for t in scn.stack.tasks if t.name == "right_hand")
    assert np.allclose(hand.target - p0, [0.25, -0.1, 0.25], rtol=0, atol=1e-12)
    assert np.allclose(scn.v0, 0) and not scn.robot.gravity and scn.constraints == []


def test_base_rpy_offset_target(scenarios):
    """``base_orientation`` with ``rpy_offset: [0, 0, 0.3]``: ``R = Rz(0.3) R_base(q0)``."""
    _, scn = scenarios["base_reorientation"]
    task = next(t for t in scn.stack.tasks if t.name == "base_yaw")
    R0 = pin.Quaternion(scn.q0[6], *scn.q0[3:6]).toRotationMatrix()
    Rz = np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]])
    assert np.allclose(task.target, Rz @ R0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("how", ["path", "name"])
def test_load_constraints_model_limits(talos, how):
    """``model_limits.yaml``: torque, velocity and position limits, with the URDF's values (and the file's margin)."""
    where = str(ROOT / "constraints" / "model_limits.yaml") if how == "path" else "model_limits"
    built = load_constraints(where, talos)
    assert [type(c) for c in built] == [TorqueLimits, JointVelocityLimits, JointPositionLimits]
    model = talos.model
    effort, velocity = np.array(model.effortLimit[6:]), np.array(model.velocityLimit[6:])
    finite = (effort > 0) & (effort < 1e10)
    assert finite.any()
    assert np.allclose(built[0].tau_max[finite], effort[finite])
    finite = (velocity > 0) & (velocity < 1e10)
    assert np.allclose(built[1].qd_max[finite], velocity[finite])
    iq = [model.joints[j].idx_q for j in range(2, model.njoints)]
    lo, hi = np.array(model.lowerPositionLimit)[iq], np.array(model.upperPositionLimit)[iq]
    position = yaml.safe_load((ROOT / "constraints" / "model_limits.yaml").read_text())["constraints"][2]
    margin = position.get("margin", 0.0)
    assert np.allclose(built[2].q_lo, lo + margin) and np.allclose(built[2].q_hi, hi - margin)
    assert np.allclose(built[2].qdd_max, position.get("qdd_max", 50.0))


def test_tight_torque_scales_the_urdf_limits(talos):
    raw = yaml.safe_load((ROOT / "constraints" / "tight_torque.yaml").read_text())
    scale = raw["constraints"][0]["scale"]
    torque, velocity = load_constraints("tight_torque", talos)
    assert isinstance(velocity, JointVelocityLimits)
    effort = np.array(talos.model.effortLimit[6:])
    finite = (effort > 0) & (effort < 1e10)
    assert isinstance(torque, TorqueLimits)
    assert np.allclose(torque.tau_max[finite], scale * effort[finite])


# --- located errors ------------------------------------------------------------------------------

def _edit_reach(fn):
    def apply():
        spec = yaml.safe_load(REACH.read_text())
        fn(spec)
        return yaml.safe_dump(spec)
    return apply


def _set(path, value):
    def fn(spec):
        node = spec
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return fn


BAD = {
    # case: (text of the file, field the message must name, words it must contain)
    "unknown_frame": (_edit_reach(_set(["levels", 0, "tasks", 0, "frame"], "gripper_right_base_lnk")),
                      "levels[0].tasks[0].frame", ["did you mean 'gripper_right_base_link'"]),
    "unknown_key": (_edit_reach(_set(["levels", 0, "tasks", 0, "kpp"], 25)),
                    "levels[0].tasks[0].kpp", ["unknown key", "did you mean 'kp'"]),
    "vector_length": (_edit_reach(_set(["levels", 0, "tasks", 0, "target", "offset"], [0.1, 0.2])),
                      "levels[0].tasks[0].target.offset", ["3"]),
    "negative_gain": (_edit_reach(_set(["levels", 0, "tasks", 0, "kp"], -5.0)),
                      "levels[0].tasks[0].kp", ["greater than or equal to 0"]),
    "nan_gain": (lambda: REACH.read_text().replace("kp: 25", "kp: .nan"), "levels[0].tasks[0].kp", ["finite"]),
    "initial_joint": (_edit_reach(_set(["initial", "joints", "arm_right_9_joint"], 0.1)),
                      "initial.joints.arm_right_9_joint", ["unknown joint"]),
    "joint_in_task": (_edit_reach(_set(["levels", 1, "tasks", 0, "joints"], {"arm_rigth_4_joint": 0.2})),
                      "levels[1].tasks[0].joints.arm_rigth_4_joint", ["unknown joint", "did you mean 'arm_right_4_joint'"]),
    "unknown_robot": (_edit_reach(_set(["robot"], "taloss")), "robot", ["unknown robot", "did you mean 'talos'"]),
    "constraint_file": (_edit_reach(_set(["constraints"], "model_limitz")), "constraints", ["model_limitz"]),
    "task_type": (_edit_reach(_set(["levels", 0, "tasks", 0, "type"], "positon")), "levels[0].tasks[0]",
                  ["positon", "position"]),
    "negative_dt": (_edit_reach(_set(["dt"], -0.002)), "dt", ["greater than 0"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_raises_located_qpwbc_error(tmp_path, case):
    """One ``QpwbcError`` (a ``ValueError``) reading ``file: field: reason``."""
    text, field, words = BAD[case]
    path = tmp_path / f"{case}.yaml"
    path.write_text(text())
    with pytest.raises(QpwbcError) as info:
        load_scenario(path)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert message.startswith(f"{path}: {field}:") or message.startswith(f"{path}: {field} "), message
    for word in words:
        assert word in message, message


def test_missing_file_and_bad_yaml_are_located(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(QpwbcError, match="not found") as info:
        load_scenario(missing)
    assert str(info.value).startswith(str(missing))
    broken = tmp_path / "broken.yaml"
    broken.write_text(REACH.read_text().replace("kp: 25", "kp: [25"))
    with pytest.raises(QpwbcError, match="invalid YAML") as info:
        load_scenario(broken)
    assert str(info.value).startswith(f"{broken}: line ")


def test_bad_constraint_file_is_located(tmp_path, talos):
    """A typo inside a constraint file names that file and the field."""
    path = tmp_path / "limits.yaml"
    path.write_text(yaml.safe_dump({"constraints": [{"type": "torque_limits", "scal": 0.5}]}))
    with pytest.raises(QpwbcError) as info:
        load_constraints(path, talos)
    assert str(info.value).startswith(f"{path}: constraints[0].scal: unknown key"), str(info.value)


# --- built-in scenarios, constraint files on their own, the initial state against the constraints ----

def test_builtin_scenarios_by_name(scenarios):
    """A bare name is the file of that name among the built-in tasks (the source tree's, in a checkout)."""
    from qpwbc.spec import builtin_names, data_dir

    assert data_dir("tasks") == ROOT / "tasks" and data_dir("constraints") == ROOT / "constraints"
    assert builtin_names("tasks") == sorted(p.stem for p in TASK_FILES)
    by_name = load_scenario("tight_torque_reach")
    assert by_name.path == ROOT / "tasks" / "tight_torque_reach.yaml"
    np.testing.assert_array_equal(by_name.q0, scenarios["tight_torque_reach"][1].q0)


def _model_bounds(robot, margin):
    """Per actuated one-coordinate joint: (name, q_min + margin, q_max - margin), from the pinocchio model."""
    model = robot.model
    for j in range(2, model.njoints):
        iq = model.joints[j].idx_q
        lo, hi = model.lowerPositionLimit[iq], model.upperPositionLimit[iq]
        if model.joints[j].nq == 1 and np.isfinite(lo) and np.isfinite(hi) and abs(lo) < 1e10 and lo < hi:
            yield model.names[j], lo + margin, hi - margin


NEUTRAL = """
robot: talos
constraints: model_limits
levels:
  - tasks:
      - {type: posture, kp: 4}
"""


def test_an_initial_state_outside_the_constraints_is_reported_by_joint(tmp_path, talos):
    """Talos at pinocchio's neutral with model_limits' 0.05 rad margin: exactly the joints whose margin
    excludes 0 (computed from the model here) are named."""
    path = tmp_path / "neutral.yaml"
    path.write_text(NEUTRAL)
    (report,) = load_scenario(path).outside_constraints()
    margin = yaml.safe_load((ROOT / "constraints" / "model_limits.yaml").read_text())["constraints"][2]["margin"]
    outside = {name for name, lo, hi in _model_bounds(talos, margin) if not lo <= 0.0 <= hi}
    assert len(outside) == 8
    assert report.startswith("joint_position_limits at ")
    named = {part.split(" (")[0] for part in report[len("joint_position_limits at "):].split(", ")}
    assert named == outside


def test_validate_and_run_warn_about_the_initial_state(tmp_path, capsys, monkeypatch):
    """One warning line on stderr, the file still valid (exit 0)."""
    from qpwbc.cli import main

    path = tmp_path / "neutral.yaml"
    path.write_text(NEUTRAL)
    assert main(["validate", str(path)]) == 0
    out, err = capsys.readouterr()
    assert out.startswith(f"{path}: ok (talos")
    (line,) = err.splitlines()
    assert line.startswith(f"{path}: initial: warning: the initial state is outside joint_position_limits")
    assert "arm_right_4_joint (0 > -0.05)" in line and "leg_left_4_joint (0 < 0.05)" in line
    monkeypatch.setattr("qpwbc.sim.simulate", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    assert main(["run", str(path), "--quiet"]) == 130          # the warning comes before the simulation
    assert capsys.readouterr().err.splitlines() == [line]


def test_shipped_scenarios_start_inside_their_constraints(scenarios):
    for name, (_, scenario) in scenarios.items():
        assert scenario.outside_constraints() == [], name


def test_constraint_files_validate_on_their_own(tmp_path, capsys):
    """One clean line per file (no pydantic noise), a typo located, joint names checked with --robot."""
    from qpwbc.cli import main

    shipped = sorted((ROOT / "constraints").glob("*.yaml"))
    assert main(["validate", *map(str, shipped)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    for path, line in zip(shipped, out.splitlines(), strict=True):
        kinds = ", ".join(c["type"] for c in yaml.safe_load(path.read_text())["constraints"])
        assert line == f"{path}: ok (constraint file: {kinds})"
    typo = tmp_path / "typo.yaml"
    typo.write_text(yaml.safe_dump({"constraints": [{"type": "torque_limits", "scal": 0.5}]}))
    unknown = tmp_path / "unknown_joint.yaml"
    unknown.write_text(yaml.safe_dump({"constraints": [{"type": "torque_limits", "overrides": {"arm_rigth_4_joint": 5}}]}))
    assert main(["validate", str(typo)]) == 2
    assert capsys.readouterr().err.splitlines() == [f"{typo}: constraints[0].scal: unknown key (did you mean 'scale'?)"]
    assert main(["validate", str(unknown)]) == 0                       # no robot: the names cannot be checked
    capsys.readouterr()
    assert main(["validate", str(unknown), "--robot", "talos"]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"{unknown}: constraints[0].torque_limits.overrides: unknown joint 'arm_rigth_4_joint'")


def test_info_lists_joints_limits_and_frames(tmp_path, capsys, talos):
    import json

    from qpwbc.cli import main

    out_json = tmp_path / "info.json"
    assert main(["info", "talos", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    info = json.loads(out_json.read_text())
    model = talos.model
    assert [j["name"] for j in info["joints"]] == [model.names[j] for j in range(2, model.njoints)]
    assert [f["name"] for f in info["frames"]] == [f.name for f in model.frames]
    for name in ("arm_right_4_joint", "gripper_right_base_link", "torso_2_link"):
        assert name in out
    assert out.startswith(f"talos: nq={model.nq}, nv={model.nv}")
