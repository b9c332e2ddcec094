"""The README's Python tour runs as written, from a pose inside the limits (no least-violation step)."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)


def test_the_tour_starts_inside_the_limits_and_runs(capsys):
    namespace = {}
    exec(compile(python_blocks()[0], "README.md (tour)", "exec"), namespace)
    cmd, robot, q = namespace["cmd"], namespace["robot"], namespace["q"]
    index = [robot.model.joints[j].idx_q for j in range(2, robot.model.njoints)]
    model = robot.model
    assert all(model.lowerPositionLimit[i] + 0.05 < q[i] < model.upperPositionLimit[i] - 0.05 for i in index)
    assert "least_violation" not in cmd.timings
    assert not any(c.violated for c in cmd.constraints)
    assert "min piv" in capsys.readouterr().out


def test_the_scenario_snippet_runs(monkeypatch):
    monkeypatch.chdir(ROOT)
    tour, scenario = python_blocks()[:2]
    namespace = {}
    exec(compile(tour, "README.md (tour)", "exec"), namespace)
    short = scenario.replace("scn.dt, scn.duration)", "scn.dt, 0.02, progress=False)")
    assert short != scenario
    exec(compile(short, "README.md (scenario)", "exec"), namespace)
    assert len(namespace["log"].t) == 10
