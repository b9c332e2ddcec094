"""Runtime task changes (``qpwbc.schedule``, docs/theory.md section 8).

Oracles: fresh controllers on the static stacks of each configuration (no schedule, no blend), the
blend fraction ``s = 3u^2 - 2u^3`` written out here, the model's own torque limits, and the
continuity bound computed from the static commands along the same closed-loop states.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import qpwbc.cli
from qpwbc import AnalyticController, PositionTask, PostureTask, QPController, Stack, load_constraints, load_scenario
from qpwbc.sim import simulate

from conftest import random_state

ROOT = Path(__file__).resolve().parent.parent
SWITCH = ROOT / "tasks" / "switch_reach.yaml"
CONTROLLERS = {"qp": QPController, "analytic": AnalyticController}


def smoothstep(t: float, start: float, ramp: float) -> float:
    u = np.clip((t - start) / ramp, 0.0, 1.0)
    return float(3 * u ** 2 - 2 * u ** 3)


def rel(a, b) -> float:
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


# --- (a) the ends of a ramp are the static stacks' commands, the middle their blend ---------------

def talos_tasks(robot, state):
    hand = PositionTask.from_state(state, "gripper_right_base_link", offset=[0.1, -0.05, 0.1], kp=25, name="hand")
    left = PositionTask.from_state(state, "gripper_left_base_link", offset=[0.05, 0.05, 0.0], kp=25, name="left")
    posture = PostureTask(state.q[7:] + 0.1, kp=4)
    return hand, left, posture


#: change -> (what it does to the stack of hand / left / posture, the static stacks before and after)
CHANGES = {
    "deactivate": (lambda s: s.deactivate("left", ramp=0.2, at=1.0),
                   lambda h, l, p: [h, l, p], lambda h, l, p: [h, p]),
    "move": (lambda s: s.move("left", level=2, ramp=0.2, at=1.0),
             lambda h, l, p: [h, l, p], lambda h, l, p: [h, [l, p]]),
    "move_up": (lambda s: s.move("posture", level=0, ramp=0.2, at=1.0),
                lambda h, l, p: [h, l, p], lambda h, l, p: [[h, p], l]),
}


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("change", CHANGES)
def test_ramp_ends_are_the_static_stacks_and_the_middle_their_blend(talos, controller, change):
    rng = np.random.default_rng(7)
    q, v = random_state(talos, rng)
    hand, left, posture = talos_tasks(talos, talos.state(q, v))
    request, before, after = CHANGES[change]
    stack = Stack([hand, left, posture])
    request(stack)
    ctrl = CONTROLLERS[controller](talos, stack)
    static = {name: CONTROLLERS[controller](talos, Stack(levels(hand, left, posture)))
              for name, levels in (("before", before), ("after", after))}
    for t in (0.9, 1.0, 1.05, 1.1, 1.15, 1.2, 1.3):
        state = talos.state(q, v, t)
        cmd = ctrl.solve(state)
        old, new = static["before"].solve(state), static["after"].solve(state)
        s = smoothstep(t, 1.0, 0.2)     # 0 before the change: the old stack
        assert cmd.blend == pytest.approx(s if 1.0 <= t < 1.2 else 1.0, abs=1e-15)
        expected = (1 - s) * old.tau + s * new.tau
        assert rel(cmd.tau, expected) < 1e-12, (t, s)
        assert rel(cmd.qdd, (1 - s) * old.qdd + s * new.qdd) < 1e-12
        reports = cmd.levels
        assert [lv.name for lv in reports] == [lv.name for lv in stack.levels]
        # during the ramp and after it, the levels of the new configuration
        active = [lv.active for lv in reports]
        if t < 1.0:
            assert all(active)
        elif change == "deactivate":
            assert active == [True, False, True] and reports[1].rank == 0 and reports[1].rows == 0
        elif change == "move":
            assert active == [True, False, True] and reports[2].rows == 3 + talos.n
        else:
            assert active == [True, True, False] and reports[0].rows == 3 + talos.n


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_a_request_starts_at_the_next_solve_and_an_inactive_task_can_be_activated(talos, controller):
    rng = np.random.default_rng(8)
    q, v = random_state(talos, rng)
    hand, left, posture = talos_tasks(talos, talos.state(q, v))
    stack = Stack([hand, left, posture], inactive=["left"])
    ctrl = CONTROLLERS[controller](talos, stack)
    off, on = CONTROLLERS[controller](talos, Stack([hand, posture])), CONTROLLERS[controller](talos, Stack([hand, left, posture]))
    state = talos.state(q, v, 0.4)
    assert rel(ctrl.solve(state).tau, off.solve(state).tau) < 1e-12
    assert ctrl.solve(state).levels[1].active is False
    stack.activate("left", ramp=0.1)
    for t in (0.5, 0.55, 0.6, 0.7):
        state = talos.state(q, v, t)
        s = smoothstep(t, 0.5, 0.1)
        expected = (1 - s) * off.solve(state).tau + s * on.solve(state).tau
        cmd = ctrl.solve(state)
        assert cmd.blend == pytest.approx(s, abs=1e-15)
        assert rel(cmd.tau, expected) < 1e-12


# --- (b) continuity in closed loop: the bound, a smooth stretch, and no ramp --------------------------

@pytest.fixture(scope="module")
def switch():
    return load_scenario(SWITCH)


def ramps_of(path: Path) -> list[tuple[float, float]]:
    return [(entry["at"], entry["ramp"]) for entry in yaml.safe_load(path.read_text())["schedule"]]


def static_stacks(scenario) -> dict:
    """The two configurations of switch_reach as plain stacks: left hand on, and off."""
    right, left, posture = scenario.stack.tasks
    return {"on": [right, left, posture], "off": [right, posture]}


def largest_step(tau: np.ndarray, steps: range) -> float:
    """``max |tau[k+1] - tau[k]|`` over ``k`` in ``steps``."""
    return float(max(np.abs(tau[k + 1] - tau[k]).max() for k in steps))


def ramp_steps(t: np.ndarray, at: float, ramp: float) -> range:
    """Transitions ``k -> k+1`` that touch the ramp ``[at, at + ramp]``: from the last step before it."""
    first = int(np.searchsorted(t, at - 1e-9)) - 1
    last = int(np.searchsorted(t, at + ramp - 1e-9))
    return range(first, last + 1)


@pytest.fixture(scope="module", params=list(CONTROLLERS))
def continuity(request, switch, tmp_path_factory):
    """Per ramp of switch_reach's closed loop: the largest per-step jump, the bound from the static
    commands at the same states, and the jump of the same run without ramps (``ramp: 0``); printed
    with the same figure over smooth stretches of the run."""
    name, scenario = request.param, switch
    cls, robot, dt = CONTROLLERS[name], switch.robot, switch.dt
    log = simulate(robot, cls(robot, scenario.stack, scenario.constraints), scenario.q0, scenario.v0, dt,
                   scenario.duration, progress=False)
    t, tau = log.arrays("t"), log.arrays("tau")
    statics = {key: cls(robot, Stack(levels)) for key, levels in static_stacks(scenario).items()}
    raw = yaml.safe_load(SWITCH.read_text())
    for entry in raw["schedule"]:
        entry["ramp"] = 0.0
    stepped_path = tmp_path_factory.mktemp("stepped") / "switch_step.yaml"
    stepped_path.write_text(yaml.safe_dump(raw))
    stepped = load_scenario(stepped_path)
    stepped_tau = simulate(robot, cls(robot, stepped.stack), stepped.q0, stepped.v0, dt, stepped.duration,
                           progress=False).arrays("tau")
    rows = []
    for at, ramp in ramps_of(SWITCH):
        steps = ramp_steps(t, at, ramp)
        window = range(steps.start, steps.stop + 1)
        commands = {key: np.array([ctrl.solve(robot.state(log.q[k], log.v[k], t[k])).tau for k in window])
                    for key, ctrl in statics.items()}
        smooth = max(np.abs(np.diff(c, axis=0)).max() for c in commands.values())
        gap = float(np.abs(commands["on"] - commands["off"]).max())
        rows.append({"at": at, "ramp": ramp, "jump": largest_step(tau, steps), "smooth": smooth, "gap": gap,
                     "bound": smooth + 1.5 * dt / ramp * gap, "stepped": largest_step(stepped_tau, steps)})
    # smooth stretches as long as the longest ramp: early in the reach, and after the last change
    quiet = {stretch: largest_step(tau, range(int(round(stretch[0] / dt)), int(round(stretch[1] / dt))))
             for stretch in ((0.05, 0.25), (1.6, 1.8))}
    print("\n" + "; ".join(f"{name}: smooth stretch {a:g}-{b:g} s: max per-step jump {jump:.4g} N m"
                           for (a, b), jump in quiet.items()))
    for r in rows:
        print(f"{name}: ramp at {r['at']:g} s over {r['ramp']:g} s: jump {r['jump']:.4g} N m, bound {r['bound']:.4g} "
              f"(smooth {r['smooth']:.4g} + 1.5 dt/T x gap {r['gap']:.4g}), without a ramp {r['stepped']:.4g} N m")
    return rows


def test_every_ramp_keeps_the_per_step_jump_under_the_stated_bound(continuity):
    rows = continuity
    for r in rows:
        assert r["jump"] <= r["bound"] * (1 + 1e-9) + 1e-9, r
        assert r["gap"] > 1.0, r          # the two stacks' torques differ: the ramp has work to do


def test_without_a_ramp_the_switch_jumps_far_more(continuity):
    rows = continuity
    for r in rows:
        assert r["stepped"] > 5 * r["jump"], r
        assert r["stepped"] > 0.5 * r["gap"], r     # a step change sends (nearly) the whole gap in one step


# --- (c) torque limits hold during a blend --------------------------------------------------------------

def test_torque_limits_hold_during_a_blend(switch):
    robot, dt = switch.robot, switch.dt
    limits = load_constraints("tight_torque", robot, dt)
    scale = yaml.safe_load((ROOT / "constraints" / "tight_torque.yaml").read_text())["constraints"][0]["scale"]
    tau_max = scale * robot.model.effortLimit[6:]
    ctrl = QPController(robot, switch.stack, limits)
    log = simulate(robot, ctrl, switch.q0, switch.v0, dt, 1.0, progress=False)
    t, tau = log.arrays("t"), log.arrays("tau")
    in_ramp = np.zeros(t.size, dtype=bool)
    for at, ramp in ramps_of(SWITCH):
        in_ramp |= (t >= at) & (t < at + ramp)
    assert in_ramp.sum() >= 150
    excess = (np.abs(tau[in_ramp]) - tau_max).max() / tau_max.max()
    assert excess < 1e-9
    at_bound = (np.abs(tau[in_ramp]) >= tau_max * (1 - 1e-6)).any(axis=1)
    assert at_bound.sum() >= 20, "no torque reached its bound during a blend: the test shows nothing"


# --- (d) the two controllers agree during a ramp -------------------------------------------------------------

def test_the_controllers_agree_during_a_ramp(switch):
    robot = switch.robot
    qp, analytic = QPController(robot, switch.stack), AnalyticController(robot, switch.stack)
    log = simulate(robot, qp, switch.q0, switch.v0, switch.dt, 0.55, progress=False)
    worst, blends = 0.0, []
    for q, v, t in zip(log.q, log.v, log.t):
        if t < 0.3:
            continue
        state = robot.state(q, v, t)
        a, b = qp.solve(state), analytic.solve(state)
        worst = max(worst, rel(a.tau, b.tau))
        blends.append(a.blend)
    assert 0.0 in blends and min(b for b in blends if b > 0) < 0.01 and max(blends) == 1.0
    assert sum(0.1 < b < 0.9 for b in blends) >= 50
    assert worst < 1e-6


# --- (e) schedule errors in a file: exit 2, one located line -------------------------------------------

def switch_with(schedule=None, **task_changes) -> str:
    spec = yaml.safe_load(SWITCH.read_text())
    if schedule is not None:
        spec["schedule"] = schedule
    for key, value in task_changes.items():   # "<level>_<task>_<field>": value
        level, task, field = key.split("_", 2)
        spec["levels"][int(level[1:])]["tasks"][int(task[1:])][field] = value
    return yaml.safe_dump(spec, sort_keys=False)


OFF = {"at": 0.3, "deactivate": "left_hand"}
BAD = [
    ("unknown_task", switch_with([{"at": 0.3, "deactivate": "left_hnd"}]), "schedule[0].deactivate:",
     ["unknown task 'left_hnd'", "did you mean 'left_hand'"]),
    ("negative_ramp", switch_with([{**OFF, "ramp": -0.1}]), "schedule[0].ramp:", ["greater than or equal to 0"]),
    ("nan_ramp", switch_with([{**OFF, "ramp": float("nan")}]), "schedule[0].ramp:", ["finite number"]),
    ("negative_time", switch_with([{**OFF, "at": -1.0}]), "schedule[0].at:", ["greater than or equal to 0"]),
    ("nan_time", switch_with([{**OFF, "at": float("nan")}]), "schedule[0].at:", ["finite number"]),
    ("out_of_order", switch_with([{**OFF, "at": 1.0}, {"at": 0.5, "activate": "left_hand"}]), "schedule[1].at:",
     ["time order", "0.5 s comes after 1 s"]),
    ("overlapping", switch_with([OFF, {"at": 0.4, "activate": "left_hand"}]), "schedule[1].at:",
     ["during the ramp of the change at 0.3 s", "until 0.5 s"]),
    ("level_out_of_range", switch_with([{"at": 0.3, "move": "left_hand", "level": 3}]), "schedule[0].level:",
     ["0 to 2", "got 3"]),
    ("negative_level", switch_with([{"at": 0.3, "move": "left_hand", "level": -1}]), "schedule[0].level:",
     ["0 to 2", "got -1"]),
    ("two_actions", switch_with([{**OFF, "activate": "left_hand"}]), "schedule[0]:",
     ["exactly one of activate, deactivate, move", "activate and deactivate"]),
    ("no_action", switch_with([{"at": 0.3}]), "schedule[0]:", ["exactly one of", "got none"]),
    ("move_without_level", switch_with([{"at": 0.3, "move": "left_hand"}]), "schedule[0]:", ["'level' with 'move'"]),
    ("already_active", switch_with([{"at": 0.3, "activate": "left_hand"}]), "schedule[0].activate:",
     ["already active"]),
    ("emptied", switch_with([{"at": 0.1, "deactivate": "right_hand"}, {"at": 0.4, "deactivate": "posture"},
                             {"at": 0.7, "deactivate": "left_hand"}]), "schedule[2].deactivate:", ["no active task"]),
    ("none_active", switch_with(schedule=[], l0_t0_active=False, l1_t0_active=False, l2_t0_active=False), "levels:",
     ["every task starts inactive"]),
    ("misspelt_key", switch_with([{"at": 0.3, "deactivat": "left_hand"}]), "schedule[0].deactivat:",
     ["unknown key", "did you mean 'deactivate'"]),
    ("ramps_differ_at_one_time", switch_with([OFF, {"at": 0.3, "deactivate": "right_hand", "ramp": 0.1}]),
     "schedule[1].ramp:", ["the ramp of the change at the same time, 0.2 s"]),
]


@pytest.mark.parametrize("name, text, where, words", BAD, ids=[row[0] for row in BAD])
def test_a_bad_schedule_is_one_located_line_and_exit_2(tmp_path, capsys, name, text, where, words):
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    status = qpwbc.cli.main(["validate", str(path)])
    out, err = capsys.readouterr()
    assert status == 2, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{path}: {where}"), lines[0]
    for word in words:
        assert word in lines[0], lines[0]


def test_the_python_api_locates_its_errors_too(talos):
    from qpwbc import QpwbcError

    state = talos.state(talos.safe_neutral(), np.zeros(talos.nv))
    stack = Stack(list(talos_tasks(talos, state)))
    for call, message in ((lambda: stack.deactivate("lft"), "stack.deactivate: unknown task 'lft' (did you mean 'left'?)"),
                          (lambda: stack.move("left", level=5), "stack.level: expected the index of a declared level"),
                          (lambda: stack.activate("left", ramp=-1), "stack.ramp: expected a number in [0, inf]"),
                          (lambda: Stack(list(talos_tasks(talos, state)), inactive=["hand", "left", "posture"]),
                           "Stack(inactive): every task starts inactive")):
        with pytest.raises(QpwbcError) as err:
            call()
        assert str(err.value).startswith(message), str(err.value)


# --- (f) reset and reruns -------------------------------------------------------------------------------------

def test_reset_and_reruns_are_bit_identical_with_a_schedule(switch):
    robot = switch.robot
    limits = load_constraints("tight_torque", robot, switch.dt)

    def run(ctrl):
        return simulate(robot, ctrl, switch.q0, switch.v0, switch.dt, 1.0, progress=False).arrays("tau")

    first = QPController(robot, switch.stack, limits)
    a = run(first)
    b = run(QPController(robot, switch.stack, limits))
    first.reset()
    c = run(first)
    assert np.array_equal(a, b)
    assert np.array_equal(a, c)
    analytic = [run(AnalyticController(robot, switch.stack)) for _ in range(2)]
    assert np.array_equal(*analytic)
