"""The hierarchical QP cascade over joint torques (THEORY.md sections 4-5).

Level ``k`` minimises ``|| W^1/2 (J*_k A*^-1 Gamma - (a_k - d_k)) ||^2`` with every higher
level held at its optimum and every hard constraint ``lo <= G Gamma <= hi`` satisfied; a final
level minimises ``Gamma^T A*^-1 Gamma`` (Gauss's principle). The base wrench is zero by
construction: ``Gamma`` enters only through ``A* qdd_r + h* = Gamma``.

Levels are held by moving into the null space of the levels above (``Gamma = Gamma_0 + Z y``,
``Z`` orthonormal), so each level is a small least squares; the QP backend is called only when
that least-squares solution breaks an inequality. If the hard constraints cannot all hold,
a least-violation level above the tasks relaxes the relaxable ones (never the torque limits)
by as little as possible, and the cascade runs again inside the relaxed bounds.
"""
from __future__ import annotations

import time

import numpy as np

from .backends import make_backend
from .command import Command, LevelReport
from .errors import QpwbcError
from .stack import Stack

REGULARISERS = ("inertia", "euclidean")


class QPController:
    """Strict-priority cascade of least squares / QPs over ``Gamma``.

    ``eps``: relative singular-value threshold deciding a level's rank; ``regulariser``:
    ``"inertia"`` (``Gamma^T A*^-1 Gamma``, equal to the analytic controller) or
    ``"euclidean"`` (``||Gamma||^2``, what TSID-style solvers do; differs whenever freedom
    remains); ``always_qp``: call the backend at every level even when no inequality is
    violated (to exercise and compare backends); ``tol``: inequality tolerance.
    """

    name = "qp"

    def __init__(self, robot, stack: Stack, constraints=(), solver: str = "proxsuite", eps: float = 1e-7,
                 regulariser: str = "inertia", always_qp: bool = False, tol: float = 1e-9):
        if regulariser not in REGULARISERS:
            raise QpwbcError(f"expected one of {REGULARISERS}, got '{regulariser}'", "regulariser")
        self.robot, self.stack, self.constraints = robot, stack, list(constraints)
        self.solver, self.backend = solver, make_backend(solver)
        self.eps, self.regulariser, self.always_qp, self.tol = eps, regulariser, always_qp, tol

    # --- assembly ----------------------------------------------------------------------------
    def inequalities(self, state):
        """Stacked hard constraints ``lo <= G Gamma <= hi`` and which rows may be relaxed."""
        n = self.robot.n
        blocks = [(c.bounds(state), c.relaxable) for c in self.constraints]
        if not blocks:
            return np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
        G = np.vstack([b[0] for b, _ in blocks])
        lo = np.concatenate([b[1] for b, _ in blocks])
        hi = np.concatenate([b[2] for b, _ in blocks])
        relaxable = np.concatenate([np.full(b[1].size, r) for b, r in blocks])
        return G, lo, hi, relaxable

    # --- solving -----------------------------------------------------------------------------
    def solve(self, state) -> Command:
        """Torques for ``state``; ``cmd.levels`` reports rank, residual, QP use and limits per level."""
        start = time.perf_counter_ns()
        timings = dict(state.timings)
        levels = [level.terms(state) for level in self.stack.levels]
        tick = time.perf_counter_ns()
        timings["tasks"] = (tick - start) / 1e3
        G, lo, hi, relaxable = self.inequalities(state)
        timings["constraints"] = (time.perf_counter_ns() - tick) / 1e3
        timings["qp"], timings["qp_solves"] = 0.0, 0
        outcome = self._cascade(state, levels, G, lo, hi, timings)
        if outcome is None:  # the hard constraints cannot all hold: least violation first
            tick = time.perf_counter_ns()
            lo, hi = self._least_violation(state, G, lo, hi, relaxable, timings)
            timings["least_violation"] = (time.perf_counter_ns() - tick) / 1e3
            outcome = self._cascade(state, levels, G, lo, hi, timings)
            if outcome is None:
                raise RuntimeError("QP cascade failed inside the least-violation bounds")
        tau, info = outcome
        qdd = state.joint_acceleration(tau)
        reports = [LevelReport(level.name, t.target.size, rank, s_min, cond,
                               float(np.linalg.norm(t.achieved(qdd))), rank == t.target.size, limited, qp)
                   for level, t, (rank, s_min, cond, limited, qp) in zip(self.stack.levels, levels, info)]
        constraint_reports = [c.report(state, tau, qdd) for c in self.constraints]
        timings["total"] = (time.perf_counter_ns() - start) / 1e3 + state.timings["dynamics"]
        return Command(tau, qdd, reports, timings, constraint_reports)

    def _violates(self, G, lo, hi, tau) -> bool:
        if G.shape[0] == 0:
            return False
        value = G @ tau
        return bool(np.any(value < lo - self.tol * (1 + np.abs(lo))) or np.any(value > hi + self.tol * (1 + np.abs(hi))))

    def _qp(self, H, g, G, Z, lo, hi, tau, key, timings):
        tick = time.perf_counter_ns()
        y = self.backend.solve(H, g, G @ Z, lo - G @ tau, hi - G @ tau, key=key)
        timings["qp"] += (time.perf_counter_ns() - tick) / 1e3
        timings["qp_solves"] += 1
        return y

    def _cascade(self, state, levels, G, lo, hi, timings):
        """``(tau, [(rank, s_min, cond, limited, qp) per level])``, or ``None`` if the inequalities are infeasible."""
        n = self.robot.n
        tau, Z = np.zeros(n), np.eye(n)
        info, first_qp = [], True
        for k, terms in enumerate(levels):
            tick = time.perf_counter_ns()
            C = state.solve_star(terms.J_star.T).T              # W^1/2 J* A*^-1
            CZ, r = C @ Z, terms.target - C @ tau
            if Z.shape[1] == 0:
                info.append((0, 0.0, np.inf, False, False))
                timings[f"level[{k}]"] = (time.perf_counter_ns() - tick) / 1e3
                continue
            U, S, Vt = np.linalg.svd(CZ, full_matrices=True)
            rank = int(np.sum(S > self.eps * S[0])) if S.size and S[0] > 1e-14 else 0
            y = Vt[:rank].T @ ((U[:, :rank].T @ r) / S[:rank])
            limited = qp = False
            if rank and (self.always_qp or self._violates(G, lo, hi, tau + Z @ y)):
                qp = True
                y_qp = self._qp(CZ.T @ CZ, -CZ.T @ r, G, Z, lo, hi, tau, k, timings)
                if y_qp is None and first_qp:
                    return None
                y_ls, y = y, (np.zeros(Z.shape[1]) if y_qp is None else y_qp)
                limited = np.linalg.norm(CZ @ y - r) > np.linalg.norm(CZ @ y_ls - r) + 1e-6 * (1 + np.linalg.norm(r))
                first_qp = False
            tau = tau + Z @ y
            Z = Z @ Vt[rank:].T
            info.append((rank, float(S[rank - 1]) if rank else 0.0, float(S[0] / S[rank - 1]) if rank else np.inf,
                         bool(limited), qp))
            timings[f"level[{k}]"] = (time.perf_counter_ns() - tick) / 1e3
        if Z.shape[1]:
            tick = time.perf_counter_ns()
            tau = self._regularise(state, tau, Z, G, lo, hi, timings, first_qp)
            if tau is None:
                return None
            timings["regulariser"] = (time.perf_counter_ns() - tick) / 1e3
        return tau, info

    def _regularise(self, state, tau, Z, G, lo, hi, timings, first_qp):
        """Final level over the remaining freedom: ``min Gamma^T A*^-1 Gamma`` (or ``||Gamma||^2``)."""
        MZ = state.solve_star(Z) if self.regulariser == "inertia" else Z
        H, g = Z.T @ MZ, MZ.T @ tau
        y = -np.linalg.solve(H, g)
        if self.always_qp or self._violates(G, lo, hi, tau + Z @ y):
            y_qp = self._qp(H, g, G, Z, lo, hi, tau, len(self.stack.levels), timings)
            if y_qp is None and first_qp:
                return None
            y = np.zeros(Z.shape[1]) if y_qp is None else y_qp
        return tau + Z @ y

    def _least_violation(self, state, G, lo, hi, relaxable, timings):
        """Bounds relaxed by the least squared violation: over ``(Gamma, s)``, ``s >= 0`` on relaxable rows,

            minimise 1/2 ||s||^2 + 1/2 mu Gamma^T A*^-1 Gamma
            subject to lo - s <= G Gamma <= hi + s   (s = 0 on torque limits)

        and returns ``(min(lo, G Gamma*), max(hi, G Gamma*))``.
        """
        n, rows = self.robot.n, np.flatnonzero(relaxable)
        k = rows.size
        E = np.zeros((G.shape[0], k))
        E[rows, np.arange(k)] = 1.0
        mu = 1e-8
        H = np.zeros((n + k, n + k))
        H[:n, :n] = mu * state.solve_star(np.eye(n))
        H[n:, n:] = np.eye(k)
        C = np.block([[G, E], [G, -E], [np.zeros((k, n)), np.eye(k)]])
        inf = np.full(G.shape[0], np.inf)
        C_lo = np.concatenate([lo, -inf, np.zeros(k)])
        C_hi = np.concatenate([inf, hi, np.full(k, np.inf)])
        tick = time.perf_counter_ns()
        x = self.backend.solve(H, np.zeros(n + k), C, C_lo, C_hi, key="least_violation")
        timings["qp"] += (time.perf_counter_ns() - tick) / 1e3
        timings["qp_solves"] += 1
        if x is None:
            raise RuntimeError("least-violation QP failed: the torque limits alone are infeasible")
        value = G @ x[:n]
        margin = 10 * self.tol * (1 + np.abs(value))
        return np.minimum(lo, value - margin), np.maximum(hi, value + margin)
