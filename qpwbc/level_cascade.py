"""The QP cascade solved level by level with a named QP backend (``QPController(solver="proxsuite")``,
``"osqp"``, ``"daqp"`` or any qpsolvers name; docs/theory.md sections 4-5). The default solver is
the core's hierarchical one (:mod:`qpwbc.cascade`); this driver keeps every external backend
selectable and is their common cross-check.

Level ``k`` minimises ``|| W^1/2 (J*_k A*^-1 Gamma - (a_k - d_k)) ||^2`` with every higher
level held at its optimum and every hard constraint ``lo <= G Gamma <= hi`` satisfied; a final
level minimises ``Gamma^T A*^-1 Gamma`` (Gauss's principle). The base wrench is zero by
construction: ``Gamma`` enters only through ``A* qdd_r + h* = Gamma``.

The levels are solved in the coordinates ``x = qdd_r = A*^-1 (Gamma - h*)``, a bijection
onto ``Gamma``: a level's matrix is then ``J*`` rather than ``J* A*^-1`` (whose squared
condition number stalls QP solvers), joint-acceleration bounds are plain rows of the identity
and only the torque rows carry ``A*``. Levels are held by moving into the null space of the
levels above (``x = x_0 + Z y``, ``Z`` orthonormal), so each level is a small least squares;
the QP backend is called only when that least-squares solution breaks an inequality and the
bounds that were active at the same level on the previous step, held as equalities, are not
the level's optimum (its KKT conditions decide: :meth:`LevelByLevelCascade._on_active_set`). If the
hard constraints cannot all hold, a least-violation level above the tasks relaxes the
relaxable ones (never the torque limits) by as little as possible, and the cascade runs again
inside the relaxed bounds.
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy.linalg import lapack

from .backends import inconsistent_bounds, make_backend
from .command import Command, LevelReport
from .errors import QpwbcError, require_between
from .stack import Stack, checked_stack

REGULARISERS = ("inertia", "euclidean")


def cholesky_upper(matrix: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor ``U`` (``matrix = U^T U``) from the upper triangle of ``matrix``."""
    U, info = lapack.dpotrf(matrix, lower=0)
    if info:
        raise np.linalg.LinAlgError(f"matrix not positive definite (LAPACK dpotrf info {info})")
    return U


class LevelRows:
    """One level's least-squares rows ``A qdd_r ~ b`` at one state, from the core's level."""

    def __init__(self, core_level, state, n: int):
        core_level.assemble(state.sample)
        self.core, self.A, self.b = core_level, core_level.matrix, core_level.target
        self.identity = core_level.identity(n)
        self.rows = self.b.size

    def residual(self, qdd: np.ndarray) -> float:
        """``|| J qdd + drift - acc ||`` over the level's rows, unweighted."""
        return self.core.residual(qdd)


def svd(M: np.ndarray):
    """``U, S, Vt`` of ``M`` (m x r), LAPACK ``dgesdd``: ``Vt`` always square (its last rows span the
    null space), ``U`` thin when ``m >= r``."""
    U, S, Vt, info = lapack.dgesdd(M, compute_uv=1, full_matrices=int(M.shape[0] < M.shape[1]))
    if info:
        raise np.linalg.LinAlgError(f"SVD did not converge (LAPACK dgesdd info {info})")
    return U, S, Vt


def numerical_rank(S: np.ndarray, eps: float) -> int:
    """How many singular values ``S`` (descending) exceed ``eps S[0]``; 0 when ``S[0] <= 1e-14``."""
    return int(np.count_nonzero(S > eps * S[0])) if S.size and S[0] > 1e-14 else 0


def add_time(timings: dict, stage: str, tick: int) -> None:
    """Add the microseconds since ``tick`` (``perf_counter_ns``) to ``timings[stage]``."""
    timings[stage] = timings.get(stage, 0.0) + (time.perf_counter_ns() - tick) / 1e3


class LevelByLevelCascade:
    """Strict-priority cascade of least squares / QPs over ``Gamma``, one backend QP per bounded level.

    ``eps``: relative singular-value threshold deciding a level's rank; ``regulariser``:
    ``"inertia"`` (``Gamma^T A*^-1 Gamma``, equal to the analytic controller) or
    ``"euclidean"`` (``||Gamma||^2``, what TSID-style solvers do; differs whenever freedom
    remains); ``always_qp``: call the backend at every level even when no inequality is
    violated (to exercise and compare backends); ``tol``: inequality tolerance; ``warm_start``:
    first try the bounds that were active at the same level on the previous step (see
    :meth:`_on_active_set`) and call the backend only when that guess is no longer optimal.
    """

    name = "qp"

    def __init__(self, robot, stack: Stack, constraints=(), solver: str = "proxsuite", eps: float = 1e-7,
                 regulariser: str = "inertia", always_qp: bool = False, tol: float = 1e-9, warm_start: bool = True):
        if regulariser not in REGULARISERS:
            raise QpwbcError(f"expected one of {REGULARISERS}, got '{regulariser}'", "regulariser")
        self.robot, self.stack, self.constraints = robot, checked_stack(stack), list(constraints)
        eps, tol = require_between(eps, "eps", 0.0, 1.0), require_between(tol, "tol", 0.0, 1.0)
        self.solver, self.backend = solver, make_backend(solver)
        #: dense active-set solver tried when the backend fails on a degenerate level
        self.fallback = None if solver == "daqp" else make_backend("daqp")
        self.eps, self.regulariser, self.always_qp, self.tol = eps, regulariser, always_qp, tol
        self.warm_start = warm_start
        self._levels = stack.bind(robot)
        self._relaxable = (None, None)   # (rows per constraint, relaxable per row) of the last step
        #: per bounded level (and "final"), the last step's solution ``(G, lo, hi, x)``: its active rows are the guess
        self._active: dict = {}

    # --- assembly ----------------------------------------------------------------------------
    def inequalities(self, state):
        """Hard constraints as ``lo <= G qdd_r <= hi``, rows scaled to unit norm, and which may be relaxed."""
        if not self.constraints:
            n = self.robot.n
            return np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
        blocks = [c.acceleration_rows(state) for c in self.constraints]
        G = np.vstack([b[0] for b in blocks])
        norms = np.sqrt(np.einsum("ij,ij->i", G, G))
        norms[norms == 0] = 1.0
        sizes = tuple(b[1].size for b in blocks)
        if self._relaxable[0] != sizes:
            self._relaxable = (sizes, np.concatenate([np.full(k, c.relaxable) for k, c in zip(sizes, self.constraints)]))
        return (G / norms[:, None], np.concatenate([b[1] for b in blocks]) / norms,
                np.concatenate([b[2] for b in blocks]) / norms, self._relaxable[1])

    # --- solving -----------------------------------------------------------------------------
    def solve(self, state) -> Command:
        """Torques for ``state``, whose tasks are prepared (``stack.prepare(state)``: :class:`qpwbc.QPController`
        does it once for every configuration it solves); ``cmd.levels`` reports rank, residual, QP use
        and limits per level."""
        start = time.perf_counter_ns()
        timings = dict(state.timings)
        levels = [LevelRows(level, state, self.robot.n) for level in self._levels]
        tick = time.perf_counter_ns()
        timings["tasks"] = (tick - start) / 1e3
        G, lo, hi, relaxable = self.inequalities(state)
        timings["constraints"] = (time.perf_counter_ns() - tick) / 1e3
        timings["qp"], timings["qp_solves"] = 0.0, 0
        # a row with lo > hi (a joint already past a limit) cannot hold: no backend is handed it
        outcome = None if inconsistent_bounds(lo, hi) else self._cascade(state, levels, G, lo, hi, timings)
        if outcome is None:  # the hard constraints cannot all hold: least violation first
            tick = time.perf_counter_ns()
            x_least, lo, hi = self._least_violation(state, G, lo, hi, relaxable, timings)
            timings["least_violation"] = (time.perf_counter_ns() - tick) / 1e3
            # inside the relaxed bounds the cascade is feasible (x_least is a point of them); should
            # the solvers still fail, the least-violation point itself is a safe command
            outcome = self._cascade(state, levels, G, lo, hi, timings) or (
                x_least, [(0, 0.0, np.inf, True, True)] * len(levels))
        tick = time.perf_counter_ns()
        qdd_r, info = outcome
        tau = state.A_star @ qdd_r + state.h_star
        qdd = state.full_acceleration(qdd_r)
        timings["output"] = (time.perf_counter_ns() - tick) / 1e3
        return Command(tau, qdd,
                       lambda: [LevelReport(level.name, t.rows, rank, s_min, cond, t.residual(qdd),
                                            rank == t.rows, limited, qp, "singular value")
                                for level, t, (rank, s_min, cond, limited, qp) in zip(self.stack.levels, levels, info)],
                       timings, lambda: [c.report(state, tau, qdd) for c in self.constraints])

    def _band(self, lo, hi):
        """The bounds widened by the tolerance: ``lo - tol (1 + |lo|)``, ``hi + tol (1 + |hi|)``."""
        return lo - self.tol * (1 + np.abs(lo)), hi + self.tol * (1 + np.abs(hi))

    @staticmethod
    def _violates(G, band, x) -> bool:
        """Whether ``G x`` leaves ``band`` (from :meth:`_band`)."""
        value = G @ x
        return bool((value < band[0]).any() or (value > band[1]).any())

    def _solve_qp(self, H, g, C, lo, hi, key, timings):
        """The backend's solution, objective scaled to unit size; if it fails (``capped_solves`` counts the
        solves that hit the backend's iteration cap), the active-set fallback's."""
        tick = time.perf_counter_ns()
        scale = max(1.0, float(np.abs(H).max()))
        y = self.backend.solve(H / scale, g / scale, C, lo, hi, key=key)
        timings["qp_solves"] += 1
        if y is None and self.backend.status == "capped":
            timings["capped_solves"] = timings.get("capped_solves", 0) + 1
        if y is None and self.fallback is not None:
            y = self.fallback.solve(H / scale, g / scale, C, lo, hi)
            timings["fallback_solves"] = timings.get("fallback_solves", 0) + 1
        timings["qp"] += (time.perf_counter_ns() - tick) / 1e3
        return y

    def _qp(self, H, g, G, Z, lo, hi, x, key, timings):
        """``min 1/2 y^T H y + g^T y`` s.t. ``lo <= G (x + Z y) <= hi``."""
        return self._solve_qp(H, g, G @ Z, lo - G @ x, hi - G @ x, key, timings)

    def _bounded_level(self, C, r, factors, G, Z, lo, hi, band, x, key, timings):
        """``min |C y - r|^2`` s.t. ``lo <= G (x + Z y) <= hi``, ``factors = (U, S, Vt, rank)`` the SVD of ``C``:
        from the previous step's active set when it is still optimal (``warm_start``), else from the
        backend; ``None`` if that fails."""
        if self.warm_start and not self.always_qp:
            # this level's active rows last step; failing that (a level whose optimum is inside the
            # bounds has none), the rows active in last step's final solution
            for solution in (self._active.get(key), self._active.get("final")):
                guess = None if solution is None else self._active_rows(G.shape[0], *solution)
                if guess is not None and guess[0].size:
                    y = self._on_active_set(factors, r, G, Z, lo, hi, band, x, *guess)
                    if y is not None:
                        timings["warm_starts"] = timings.get("warm_starts", 0) + 1
                        return y
        return self._qp(C.T @ C, -C.T @ r, G, Z, lo, hi, x, key, timings)

    @staticmethod
    def _active_rows(size, G, lo, hi, x, rtol: float = 1e-8):
        """``(rows, side)``: the rows of a solution's ``G x`` within ``rtol`` (relative) of a bound, with
        ``side`` +1 at the upper bound, -1 at the lower one, 0 at both (``lo = hi``: an equality);
        ``None`` if that solution had other rows than ``size`` (the constraints changed)."""
        if G.shape[0] != size:
            return None
        value = G @ x
        margin = rtol * (1 + np.abs(value))
        at_hi, at_lo = value >= hi - margin, value <= lo + margin
        rows = np.flatnonzero(at_hi | at_lo)
        return rows, at_hi[rows].astype(int) - at_lo[rows].astype(int)

    def _on_active_set(self, factors, r, G, Z, lo, hi, band, x, rows, side):
        """The level's QP solved with the given bounds held as equalities, if that is its optimum.

        With ``C = U_p S_p V_p^T`` (rank ``p``), ``y = V a`` splits into the task directions
        ``a_p`` and ``C``'s null space ``a_n``; the active rows read ``D_p a_p + D_n a_n = c``
        (``D = G_W Z V``, ``c = b_W - G_W x``). ``a_n`` absorbs what ``D_n`` reaches; on the rest
        (``P`` spans ``range(D_n)``'s complement, ``E = P^T D_p S_p^-1``) the task gives way by the
        least amount: with ``b = S_p a_p`` and ``beta = U_p^T r``,

            b = beta + E^+ (P^T c - E beta),   lambda = -P (E E^T)^-1 (P^T c - E beta).

        That ``y`` is the QP's optimum exactly when the KKT conditions hold: every other row stays
        inside the bounds (``band``) and the multipliers of ``C^T (C y - r) + (G_W Z)^T lambda = 0``
        push outwards (``lambda >= 0`` at an upper bound, ``side = +1``; ``<= 0`` at a lower one,
        ``side = -1``; free on an equality, ``side = 0``). Returns ``None`` otherwise, or when the
        held rows are dependent in ``Z`` (``G_W Z`` loses rank: the multipliers are not unique).
        """
        U, S, Vt, p = factors
        k, free = rows.size, Z.shape[1]
        if k == 0 or k > free or p == 0:
            return None
        G_W = G[rows]
        c = np.where(side < 0, lo[rows], hi[rows]) - G_W @ x
        if not np.isfinite(c).all():   # a side without a bound
            return None
        D = (G_W @ Z) @ Vt.T
        if numerical_rank(lapack.dgesdd(D, compute_uv=0)[1], self.eps) < k:
            return None
        D_p, D_n, S_p = D[:, :p], D[:, p:], S[:p]
        beta = U[:, :p].T @ r
        if D_n.shape[1]:
            U_n, S_n, Vt_n, info = lapack.dgesdd(D_n, compute_uv=1, full_matrices=1)   # U_n square
            if info:
                return None
            t = numerical_rank(S_n, self.eps)
        else:
            U_n, t = np.eye(k), 0
        P = U_n[:, t:]
        b, multipliers = beta, np.zeros(k)
        if P.shape[1]:
            E = (P.T @ D_p) / S_p
            U_e, S_e, Vt_e = svd(E)
            if S_e.size < P.shape[1] or not S_e[-1] > self.eps * S_e[0]:
                return None
            w = (U_e.T @ (P.T @ c - E @ beta)) / S_e
            b = beta + Vt_e[:S_e.size].T @ w
            multipliers = -(P @ (U_e @ (w / S_e)))
        a_p = b / S_p
        a_n = Vt_n[:t].T @ ((U_n[:, :t].T @ (c - D_p @ a_p)) / S_n[:t]) if t else np.zeros(free - p)
        y = Vt.T @ np.concatenate([a_p, a_n])
        if self._violates(G, band, x + Z @ y):
            return None
        tol = 1e-9 * (1 + np.abs(S_p).max(initial=0.0) * (1 + np.abs(r).max()))
        if (multipliers[side > 0] < -tol).any() or (multipliers[side < 0] > tol).any():
            return None
        return y

    def _cascade(self, state, levels, G, lo, hi, timings):
        """``(qdd_r, [(rank, s_min, cond, limited, qp) per level])``, or ``None`` if the inequalities are infeasible."""
        n = self.robot.n
        x, Z = np.zeros(n), np.eye(n)
        info, first_qp = [], True
        band = self._band(lo, hi) if G.shape[0] else None
        for k, terms in enumerate(levels):
            tick = time.perf_counter_ns()
            if Z.shape[1] == 0:
                info.append((0, 0.0, np.inf, False, False))
                add_time(timings, f"level[{k}]", tick)
                continue
            # the level's residual A (x + Z y) - b = CZ y - r
            if terms.identity:   # A = I: CZ = Z has orthonormal columns, its SVD is (Z, 1, I)
                CZ, r = Z, terms.b - x
                U, S, Vt = Z, np.ones(Z.shape[1]), np.eye(Z.shape[1])
            else:
                CZ, r = terms.A @ Z, terms.b - terms.A @ x
                U, S, Vt = svd(CZ)
            rank = numerical_rank(S, self.eps)
            y = Vt[:rank].T @ ((U[:, :rank].T @ r) / S[:rank])
            limited = qp = False
            if rank and (self.always_qp or (band is not None and self._violates(G, band, x + Z @ y))):
                qp = True
                y_qp = self._bounded_level(CZ, r, (U, S, Vt, rank), G, Z, lo, hi, band, x, k, timings)
                if y_qp is None and first_qp:
                    return None
                y_ls, y = y, (np.zeros(Z.shape[1]) if y_qp is None else y_qp)
                e, e_ls = CZ @ y - r, CZ @ y_ls - r
                limited = math.sqrt(e @ e) > math.sqrt(e_ls @ e_ls) + 1e-6 * (1 + math.sqrt(r @ r))
                first_qp = False
            x = x + Z @ y
            if qp and band is not None:  # keep what was achieved feasible for the levels below (solver tolerance)
                self._active[k] = (G, lo, hi, x)   # its active rows are found if a next step needs them
                lo, hi = np.minimum(lo, G @ x), np.maximum(hi, G @ x)
                band = self._band(lo, hi)
            Z = Z @ Vt[rank:].T
            info.append((rank, float(S[rank - 1]) if rank else 0.0, float(S[0] / S[rank - 1]) if rank else np.inf,
                         bool(limited), qp))
            add_time(timings, f"level[{k}]", tick)
        if Z.shape[1]:
            tick = time.perf_counter_ns()
            x = self._regularise(state, x, Z, G, lo, hi, band, timings, first_qp)
            if x is None:
                return None
            add_time(timings, "regulariser", tick)
        if band is not None:
            self._active["final"] = (G, lo, hi, x)
        return x, info

    def _regularise(self, state, x, Z, G, lo, hi, band, timings, first_qp):
        """Final level over the remaining freedom, with ``Gamma = A* x + h*``:

        ``inertia``: ``min Gamma^T A*^-1 Gamma``, i.e. ``H = Z^T A* Z``, ``g = Z^T Gamma_0``;
        ``euclidean``: ``min ||Gamma||^2``, i.e. ``H = Z^T A*^2 Z``, ``g = Z^T A* Gamma_0``.
        """
        AZ = state.A_star @ Z
        tau = state.A_star @ x + state.h_star
        H, g = (Z.T @ AZ, Z.T @ tau) if self.regulariser == "inertia" else (AZ.T @ AZ, AZ.T @ tau)
        R = cholesky_upper(H)                                   # H = R^T R
        r = -lapack.dtrtrs(R, g, lower=0, trans=1)[0]           # 1/2 y^T H y + g^T y = 1/2 |R y - r|^2 + const
        y = lapack.dtrtrs(R, r, lower=0)[0]
        if self.always_qp or (band is not None and self._violates(G, band, x + Z @ y)):
            key = len(self.stack.levels)
            y_qp = self._bounded_level(R, r, (*svd(R), Z.shape[1]), G, Z, lo, hi, band, x, key, timings)
            if y_qp is None and first_qp:
                return None
            y = np.zeros(Z.shape[1]) if y_qp is None else y_qp
            self._active[key] = (G, lo, hi, x + Z @ y)
        return x + Z @ y

    def _least_violation(self, state, G, lo, hi, relaxable, timings):
        """Bounds relaxed by the least squared violation: over ``(x, s)``, ``s >= 0`` on relaxable rows,

            minimise 1/2 ||s||^2 + 1/2 mu x^T A* x
            subject to lo - s <= G x <= hi + s   (s = 0 on torque limits)

        and returns ``x*`` with the bounds ``(min(lo, G x*), max(hi, G x*))`` (relaxable rows only).
        """
        n, rows = self.robot.n, np.flatnonzero(relaxable)
        k = rows.size
        E = np.zeros((G.shape[0], k))
        E[rows, np.arange(k)] = 1.0
        mu = 1e-6
        H = np.zeros((n + k, n + k))
        H[:n, :n] = mu * state.A_star / max(1.0, float(np.abs(state.A_star).max()))
        H[n:, n:] = np.eye(k)
        C = np.block([[G, E], [G, -E], [np.zeros((k, n)), np.eye(k)]])
        inf = np.full(G.shape[0], np.inf)
        C_lo = np.concatenate([lo, -inf, np.zeros(k)])
        C_hi = np.concatenate([inf, hi, np.full(k, np.inf)])
        solution = self._solve_qp(H, np.zeros(n + k), C, C_lo, C_hi, "least_violation", timings)
        if solution is None:  # cannot happen with a torque box around zero; keep Gamma = 0 inside it
            solution = np.concatenate([state.zero_torque_acceleration, np.zeros(k)])
        x = solution[:n]
        value = G @ x
        margin = 1e-9 * (1 + np.abs(value))
        return (x, np.where(relaxable, np.minimum(lo, value - margin), lo),
                np.where(relaxable, np.maximum(hi, value + margin), hi))
