"""Figures for ``--plot``: a run, a comparison, a profile (matplotlib, written to PNG)."""
from __future__ import annotations

import numpy as np


def _figure(rows: int, height: float = 2.6):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(rows, 1, figsize=(9, height * rows), constrained_layout=True)
    return plt, fig, np.atleast_1d(axes)


def _save(plt, fig, path) -> None:
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_run(log, scenario, path) -> None:
    """:func:`run_figure`, written to ``path``."""
    _save(*run_figure(log, scenario), path)


def plot_compare(result: dict, path) -> None:
    """:func:`compare_figure`, written to ``path``."""
    _save(*compare_figure(result), path)


def plot_profile(result: dict, path) -> None:
    """:func:`profile_figure`, written to ``path``."""
    _save(*profile_figure(result), path)


def run_figure(log, scenario):
    """``(pyplot, figure)``: against time, the task errors; the torque norm; each torque over its
    limit; each level's singularity ratio rho with its damping band (docs/theory.md section 9);
    the momentum and CoM drift; with an actuated base a panel of the thrusts between their
    bounds (thrusters) or the base wrench (a box); with contacts two more: each contact's force,
    commanded and felt by the plant, and the velocity of the centre of mass."""
    from .base import checked_base
    from .constraints import TorqueLimits

    base = checked_base(getattr(scenario, "base", None))
    contacts = getattr(scenario, "contacts", None)
    plt, fig, axes = _figure(5 + (base.kind != "free_floating") + 2 * (contacts is not None), 2.3)
    ax_err, ax_norm, ax_tau, ax_rho, ax_mom = axes[:5]
    t = log.arrays("t")
    for name, errors in log.task_errors.items():
        ax_err.semilogy(t, np.maximum(errors, 1e-12), label=name)
    ax_err.set_ylabel("task error |e|")
    ax_err.legend(fontsize=7, loc="upper right")
    ax_err.set_title(f"{scenario.name}: {scenario.robot.name}")
    tau = log.arrays("tau")
    ax_norm.plot(t, np.linalg.norm(tau, axis=1), lw=0.9)
    ax_norm.set_ylabel("||tau|| [N m]")
    limits = next((c.tau_max for c in scenario.constraints if isinstance(c, TorqueLimits)), scenario.robot.tau_max)
    ax_tau.plot(t, np.abs(tau) / limits, lw=0.7)
    ax_tau.axhline(1.0, color="k", ls="--", lw=1)
    ax_tau.set_ylabel("|tau| / tau_max")
    _level_ratios(ax_rho, t, log, scenario)
    momentum, com = log.arrays("momentum"), log.arrays("com")
    ax_mom.semilogy(t, np.maximum(np.linalg.norm(momentum[:, :3] - momentum[0, :3], axis=1), 1e-16), label="linear momentum drift [kg m/s]")
    ax_mom.semilogy(t, np.maximum(np.linalg.norm(momentum[:, 3:] - momentum[0, 3:], axis=1), 1e-16), label="angular momentum drift [kg m^2/s]")
    ax_mom.semilogy(t, np.maximum(np.linalg.norm(com - com[0], axis=1), 1e-16), label="CoM drift [m]")
    ax_mom.set_xlabel("time [s]")
    ax_mom.set_ylabel("drift from t = 0\n[kg m/s, kg m^2/s, m]")
    ax_mom.legend(fontsize=7)
    if base.kind == "thrusters":
        ax = axes[5]
        thrust = log.arrays("thrust")
        for i, name in enumerate(base.names):
            ax.plot(t, thrust[:, i], lw=0.8, label=name)
        ax.axhline(float(base.max_thrust.max()), color="k", ls="--", lw=1)
        ax.axhline(float(base.min_thrust.min()), color="k", ls=":", lw=1)
        ax.set_ylabel("thrust u [N]\n(bounds dashed)")
        ax.legend(fontsize=6, ncol=6, loc="upper right")
    elif base.kind == "wrench_box":
        ax = axes[5]
        wrench = log.arrays("wrench")
        ax.plot(t, np.linalg.norm(wrench[:, :3], axis=1), label="|force| [N]")
        ax.plot(t, np.linalg.norm(wrench[:, 3:], axis=1), label="|torque| [N m]")
        ax.set_ylabel("base wrench")
        ax.legend(fontsize=7)
    if contacts is not None:
        _contact_panels(axes[-2], axes[-1], t, log, scenario)
    ax_mom.set_xlabel("")
    axes[-1].set_xlabel("time [s]")
    return plt, fig


def _contact_panels(ax_force, ax_velocity, t, log, scenario) -> None:
    """Each contact's force components (world axes; solid: commanded, dots: the plant's) and the
    centre of mass's velocity (the linear momentum over the mass)."""
    forces, plant = log.arrays("forces"), log.arrays("plant_forces")
    contacts = scenario.contacts
    for name, rows in zip(contacts.names, contacts.rows):
        for axis, label in zip(range(rows.start, rows.start + 3), "xyz"):
            line, = ax_force.plot(t, forces[:, axis], lw=0.9, label=f"{name} f_{label}")
            if plant.size:
                ax_force.plot(t[::10], plant[::10, axis], ".", ms=2, color=line.get_color())
    ax_force.set_ylabel("contact force [N]\n(dots: plant)")
    ax_force.legend(fontsize=7, ncol=3, loc="upper right")
    mass = sum(inertia.mass for inertia in scenario.robot.model.inertias)
    velocity = log.arrays("momentum")[:, :3] / mass
    for axis, label in enumerate("xyz"):
        ax_velocity.plot(t, velocity[:, axis], lw=0.9, label=f"v_{label}")
    ax_velocity.set_ylabel("CoM velocity [m/s]")
    ax_velocity.legend(fontsize=7, loc="upper right")


def _level_ratios(ax, t, log, scenario) -> None:
    """Each level's rho (while it has a task active) and, dashed in its colour, the band under
    which it is damped: its own, else the default; steps where it was reported near-singular or
    singular are marked."""
    from .singularity import DEFAULT_BAND

    for k, level in enumerate(scenario.stack.levels):
        reports = [levels[k] for levels in log.levels]
        rho = np.array([r.ratio if r.rank else np.nan for r in reports])
        line, = ax.semilogy(t, rho, lw=0.9, label=level.name)
        ax.axhline(level.band if level.band is not None else DEFAULT_BAND, color=line.get_color(), ls="--", lw=0.8)
        flagged = np.array([r.status != "ok" for r in reports])
        if flagged.any():
            ax.plot(t[flagged], rho[flagged], ".", ms=2, color=line.get_color())
    ax.set_ylabel("rho per level\n(dashed: band)")
    ax.legend(fontsize=7, loc="lower right", title="dots: near-singular or singular", title_fontsize=7)


def compare_figure(result: dict):
    """``(pyplot, figure)``: ``max |tau_qp - tau_analytic|`` per step on the same states, active-constraint steps shaded."""
    plt, fig, (ax,) = _figure(1, 3.2)
    s = result["same_states"]
    diff, active = np.array(s["tau_diff"]), np.array(s["active"], dtype=bool)
    steps = np.arange(diff.size)
    ax.semilogy(steps, np.maximum(diff, 1e-16), lw=0.8, label="max |tau_qp - tau_analytic|")
    if active.any():
        ax.fill_between(steps, 1e-16, diff.max() * 10, where=active, color="tab:red", alpha=0.15,
                        label="QP constraint active")
    ax.set_xlabel("control step")
    ax.set_ylabel("max |tau_qp - tau_analytic| [N m]")
    ax.set_title(f"{result['scenario']}: analytic vs QP ({result['solver']})")
    ax.legend(fontsize=8)
    return plt, fig


def profile_figure(result: dict):
    """``(pyplot, figure)``: stacked median stage times per controller, and the distribution of step times per
    backend, both on a log scale (one slow backend would flatten the others' bars)."""
    from .profiling import SOLVE_STAGES, STATE_STAGES

    plt, fig, (ax_bar, ax_box) = _figure(2, 3.4)
    names = list(result["controllers"])
    bottom = np.zeros(len(names))
    stages = [*STATE_STAGES, "tasks", "constraints"]
    stages += sorted({s for c in result["controllers"].values() for s in c if s.startswith("level[")})
    stages += [s for s in SOLVE_STAGES if s not in stages]
    for stage in stages:
        heights = np.array([c.get(stage, {}).get("median", 0.0) if isinstance(c.get(stage), dict) else 0.0
                            for c in result["controllers"].values()])
        if heights.any():
            ax_bar.bar(names, heights, bottom=bottom, label=stage)
            bottom += heights
    ax_bar.set_yscale("log")
    ax_bar.set_ylim(bottom=1.0)   # the first stage starts at 0
    ax_bar.set_ylabel("median time per step [us]")
    ax_bar.legend(fontsize=7, ncol=4)
    ax_bar.set_title(f"{result['scenario']}: {result['robot']} (nv={result['nv']}), {result['states']} states")
    samples = [result["controllers"][n].get("total_samples", []) for n in names]
    ax_box.boxplot(samples, showfliers=False)
    ax_box.set_xticks(range(1, len(names) + 1), names)
    ax_box.set_yscale("log")
    ax_box.set_ylabel("step time [us]")
    return plt, fig
