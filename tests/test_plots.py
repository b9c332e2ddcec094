"""The figures of --plot: every axis labelled, times on a log scale, each written as a PNG."""
from __future__ import annotations

from pathlib import Path

import pytest

from qpwbc import QPController, load_scenario
from qpwbc.compare import compare
from qpwbc.plots import (compare_figure, plot_compare, plot_profile, plot_run, profile_figure, run_figure)
from qpwbc.profiling import profile_scenario
from qpwbc.sim import simulate

ROOT = Path(__file__).resolve().parent.parent
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def tight():
    scenario = load_scenario(ROOT / "tasks" / "tight_torque_reach.yaml")
    scenario.duration = 0.02
    return scenario


def labelled(fig):
    return all(ax.get_ylabel().strip() for ax in fig.axes)


def test_run_figure(tight, tmp_path):
    log = simulate(tight.robot, QPController(tight.robot, tight.stack, tight.constraints), tight.q0, tight.v0,
                   tight.dt, tight.duration, progress=False)
    plt, fig = run_figure(log, tight)
    assert len(fig.axes) >= 3 and labelled(fig)
    plt.close(fig)
    plot_run(log, tight, tmp_path / "run.png")
    assert (tmp_path / "run.png").read_bytes()[:8] == PNG


def test_compare_figure_labels_its_axis(tight, tmp_path):
    result = compare(tight, "daqp", progress=False)
    plt, fig = compare_figure(result)
    assert labelled(fig) and "tau_qp - tau_analytic" in fig.axes[0].get_ylabel()
    plt.close(fig)
    plot_compare(result, tmp_path / "compare.png")
    assert (tmp_path / "compare.png").read_bytes()[:8] == PNG


def test_profile_figure_is_on_a_log_scale(tight, tmp_path):
    result = profile_scenario(tight, ["daqp"], progress=False)
    plt, fig = profile_figure(result)
    assert labelled(fig) and all(ax.get_yscale() == "log" for ax in fig.axes)
    plt.close(fig)
    plot_profile(result, tmp_path / "profile.png")
    assert (tmp_path / "profile.png").read_bytes()[:8] == PNG


def test_run_figure_shows_each_level_ratio_against_its_band(tmp_path):
    """The rho panel: one curve per level, the rho the controller reported, and a dashed line at each
    level's band (singular_chest: the chest level's own 0.1, the default 0.01 for the hands)."""
    scenario = load_scenario(ROOT / "tasks" / "singular_chest.yaml")
    scenario.duration = 0.05
    log = simulate(scenario.robot, QPController(scenario.robot, scenario.stack), scenario.q0, scenario.v0,
                   scenario.dt, scenario.duration, progress=False)
    plt, fig = run_figure(log, scenario)
    ax = next(ax for ax in fig.axes if "rho" in ax.get_ylabel())
    curves = [line for line in ax.get_lines() if line.get_linestyle() == "-"]
    bands = sorted({line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--"})
    plt.close(fig)
    assert [line.get_label() for line in curves] == [level.name for level in scenario.stack.levels]
    assert bands == [0.01, 0.1]
    chest = [levels[2].ratio for levels in log.levels]
    assert list(curves[2].get_ydata()) == pytest.approx(chest)


def test_run_figure_with_a_contact_plots_its_force_and_the_com_velocity(tmp_path):
    """wall_push: two more panels, the contact force (commanded lines, the plant's dots) and the CoM
    velocity, whose x line is pinocchio's CoM velocity, read back from the figure."""
    import numpy as np
    import pinocchio as pin

    scenario = load_scenario("wall_push")
    log = simulate(scenario.robot, scenario.controller("qp"), scenario.q0, scenario.v0, scenario.dt, 0.05,
                   progress=False)
    plt, fig = run_figure(log, scenario)
    force_ax, velocity_ax = fig.axes[-2], fig.axes[-1]
    assert labelled(fig) and "contact force" in force_ax.get_ylabel() and "CoM velocity" in velocity_ax.get_ylabel()
    fx = force_ax.lines[0].get_ydata()
    np.testing.assert_allclose(fx, log.arrays("forces")[:, 0])
    model = scenario.robot.model
    data = model.createData()
    vcom = []
    for q, v in zip(log.q, log.v):
        pin.centerOfMass(model, data, q, v)
        vcom.append(data.vcom[0][0])
    np.testing.assert_allclose(velocity_ax.lines[0].get_ydata(), vcom, atol=1e-12)
    plt.close(fig)
