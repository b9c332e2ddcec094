"""The QP cascade solved level by level with a named QP backend (``QPController(solver="proxsuite")``,
``"osqp"``, ``"daqp"`` or any qpsolvers name; docs/theory.md sections 4-5). The default solver is
the core's hierarchical one (:mod:`qpwbc.cascade`); this driver keeps every external backend
selectable and is their common cross-check.

Level ``k`` minimises ``|| W^1/2 (J*_k A*^-1 Gamma - (a_k - d_k)) ||^2`` with every higher
level held at its optimum and every hard constraint ``lo <= G Gamma <= hi`` satisfied; a final
level minimises ``Gamma^T A*^-1 Gamma`` (Gauss's principle). The base wrench is zero by
construction: ``Gamma`` enters only through ``A* qdd_r + h* = Gamma``.

The levels are solved in the metric coordinates ``z = U qdd_r`` (``A* = U^T U``, ``U`` the upper
Cholesky factor), a bijection onto ``Gamma = U^T z + h*``: a level's matrix is ``J* U^-1``, the
inertia regulariser ``Gamma^T A*^-1 Gamma`` is ``||z - z_0||^2`` (``z_0`` the zero-torque point),
and a level's singular values are those of the dynamically consistent metric, as in the core's
solver: so it is measured, and damped near a singularity, exactly as the other controllers are
(``rho`` below its band: the level's least squares gains ``lambda^2 ||y||^2`` over its range,
docs/theory.md section 9). Levels are held by moving into the null space of the levels above
(``z = z_k + Z y``, ``Z`` orthonormal), so each level is a small least squares; the QP backend is
called only when that least-squares solution breaks an inequality and the bounds that were active
at the same level on the previous step, held as equalities, are not the level's optimum (its KKT
conditions decide: :meth:`LevelByLevelCascade._on_active_set`). If the hard constraints cannot all
hold, a least-violation level above the tasks relaxes the relaxable ones (never the torque limits)
by as little as possible, and the cascade runs again inside the relaxed bounds.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from . import _core
from .backends import inconsistent_bounds, make_backend
from .command import STATUS_NAMES, Command, LevelReport
from .errors import QpwbcError, require_between
from .singularity import DEFAULT_BAND, robustness
from .stack import Stack, checked_stack

REGULARISERS = ("inertia", "euclidean")


def cholesky_upper(matrix: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor ``U`` (``matrix = U^T U``) from the upper triangle of ``matrix``."""
    U, info = lapack.dpotrf(matrix, lower=0)
    if info:
        raise np.linalg.LinAlgError(f"matrix not positive definite (LAPACK dpotrf info {info})")
    return U


class LevelRows:
    """One level's least-squares rows ``A qdd_r ~ b`` at one state, from the core's level, as
    ``(A U^-1) z ~ b`` in the metric coordinates (``U_inverse``)."""

    def __init__(self, core_level, state, U_inverse: np.ndarray):
        core_level.assemble(state.sample)
        self.core, self.b = core_level, core_level.target
        self.A = core_level.matrix @ U_inverse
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


@dataclass
class LevelOutcome:
    """What one level's solve reports: its rank and smallest kept singular value (and their
    condition), whether a hard constraint cost it accuracy, whether it needed the backend, and
    its singularity figures (``rho``, ``lambda / sqrt(a)``, the monitor's status)."""

    rank: int = 0
    smallest: float = 0.0
    condition: float = math.inf
    limited: bool = False
    qp: bool = False
    ratio: float = 1.0
    damping: float = 0.0
    status: str = "ok"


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
    :meth:`_on_active_set`) and call the backend only when that guess is no longer optimal;
    ``band``: the damping band of the levels without one of their own (docs/theory.md section 9).
    """

    name = "qp"

    def __init__(self, robot, stack: Stack, constraints=(), solver: str = "proxsuite", eps: float = 1e-7,
                 regulariser: str = "inertia", always_qp: bool = False, tol: float = 1e-9, warm_start: bool = True,
                 band: float = DEFAULT_BAND):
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
        settings = robustness(band)
        #: per level, its band and its status with hysteresis (the core's definition)
        self._monitors = [_core.LevelMonitor(settings.for_level(level.band)) for level in stack.levels]
        self._relaxable = (None, None)   # (rows per constraint, relaxable per row) of the last step
        #: per bounded level (and "final"), the last step's solution ``(G, lo, hi, z)``: its active rows are the guess
        self._active: dict = {}

    # --- assembly ----------------------------------------------------------------------------
    def inequalities(self, state, U_inverse: np.ndarray):
        """Hard constraints as ``lo <= G z <= hi`` in the metric coordinates, rows scaled to unit
        norm, and which may be relaxed."""
        if not self.constraints:
            n = self.robot.n
            return np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
        blocks = [c.acceleration_rows(state) for c in self.constraints]
        G = np.vstack([b[0] for b in blocks]) @ U_inverse
        norms = np.sqrt(np.einsum("ij,ij->i", G, G))
        norms[norms == 0] = 1.0
        sizes = tuple(b[1].size for b in blocks)
        if self._relaxable[0] != sizes:
            self._relaxable = (sizes, np.concatenate([np.full(k, c.relaxable) for k, c in zip(sizes, self.constraints)]))
        return (G / norms[:, None], np.concatenate([b[1] for b in blocks]) / norms,
                np.concatenate([b[2] for b in blocks]) / norms, self._relaxable[1])

    def final_level(self, state, U: np.ndarray, z_0: np.ndarray):
        """The regulariser as least squares ``C z ~ d`` (``C = None``: the identity): ``inertia``,
        ``Gamma^T A*^-1 Gamma = ||z - z_0||^2``; ``euclidean``, ``||Gamma||^2 = ||U^T z + h*||^2``."""
        return (None, z_0) if self.regulariser == "inertia" else (U.T, -state.h_star)

    # --- solving -----------------------------------------------------------------------------
    def solve(self, state) -> Command:
        """Torques for ``state``, whose tasks are prepared (``stack.prepare(state)``: :class:`qpwbc.QPController`
        does it once for every configuration it solves); ``cmd.levels`` reports rank, residual, QP use,
        limits and the singularity status per level."""
        start = time.perf_counter_ns()
        reduced = state.sample.times.reduction
        U = cholesky_upper(state.A_star)
        stages = state.sample.times
        made = stages.reduction - reduced   # the state's reduction, if made here: part of its factorisation
        timings = state.clock.timings(stages, made)
        U_inverse = lapack.dtrtri(U, lower=0)[0]
        z_0 = U @ state.zero_torque_acceleration
        levels = [LevelRows(level, state, U_inverse) for level in self._levels]
        tick = time.perf_counter_ns()
        timings["tasks"] = (tick - start) / 1e3 - made
        G, lo, hi, relaxable = self.inequalities(state, U_inverse)
        timings["constraints"] = (time.perf_counter_ns() - tick) / 1e3
        timings["qp"], timings["qp_solves"] = 0.0, 0
        final = self.final_level(state, U, z_0)
        # a row with lo > hi (a joint already past a limit) cannot hold: no backend is handed it
        outcome = None if inconsistent_bounds(lo, hi) else self._cascade(levels, final, z_0, G, lo, hi, timings)
        if outcome is None:  # the hard constraints cannot all hold: least violation first
            tick = time.perf_counter_ns()
            z_least, lo, hi = self._least_violation(z_0, G, lo, hi, relaxable, timings)
            timings["least_violation"] = (time.perf_counter_ns() - tick) / 1e3
            # inside the relaxed bounds the cascade is feasible (z_least is a point of them); should
            # the solvers still fail, the least-violation point itself is a safe command
            outcome = self._cascade(levels, final, z_0, G, lo, hi, timings) or (
                z_least, [LevelOutcome(limited=True, qp=True) for _ in levels])
        tick = time.perf_counter_ns()
        z, info = outcome
        qdd_r = U_inverse @ z
        tau = state.A_star @ qdd_r + state.h_star
        qdd = state.full_acceleration(qdd_r)
        timings["output"] = (time.perf_counter_ns() - tick) / 1e3
        return Command.deferred(tau, qdd,
                                lambda: [LevelReport(level.name, t.rows, o.rank, o.smallest, o.condition, t.residual(qdd),
                                                     o.rank == t.rows, o.limited, o.qp, "singular value", o.status,
                                                     o.ratio, o.damping)
                                         for level, t, o in zip(self.stack.levels, levels, info)],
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

    def _qp(self, factors, r, G, Z, lo, hi, x, key, timings):
        """``min |C y - r|^2`` s.t. ``lo <= G (x + Z y) <= hi`` handed to the backend in the level's
        own scaled coordinates ``w = diag(S_p, 1) V^T y`` (``C = U S V^T``, rank ``p``): its Hessian is
        then ``diag(1, 0)``, however ill-conditioned ``C`` is, and the conditioning moves into the
        constraint rows (scaled back to unit norm), where the solvers tolerate it."""
        U, S, Vt, p = factors
        scale = np.ones(Vt.shape[0])
        scale[:p] = S[:p]
        T = Vt.T / scale                          # y = T w
        H = np.zeros((scale.size, scale.size))
        H[np.arange(p), np.arange(p)] = 1.0
        g = np.zeros(scale.size)
        g[:p] = -(U[:, :p].T @ r)
        rows = G @ (Z @ T)
        norms = np.sqrt(np.einsum("ij,ij->i", rows, rows))
        norms[norms == 0] = 1.0
        value = G @ x
        w = self._solve_qp(H, g, rows / norms[:, None], (lo - value) / norms, (hi - value) / norms, key, timings)
        return None if w is None else T @ w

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
        return self._qp(factors, r, G, Z, lo, hi, x, key, timings)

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

    def _cascade(self, levels, final, z_0, G, lo, hi, timings):
        """``(z, [LevelOutcome per level])``, or ``None`` if the inequalities are infeasible. The levels
        start from the zero-torque point ``z_0``, as the other controllers' do: an exact level's
        solution does not depend on the start, a damped one's step is measured from it."""
        z, Z = z_0.copy(), np.eye(z_0.size)
        info, first_qp = [], True
        band = self._band(lo, hi) if G.shape[0] else None
        for k, terms in enumerate(levels):
            tick = time.perf_counter_ns()
            if Z.shape[1] == 0:
                info.append(LevelOutcome(status=STATUS_NAMES[self._monitors[k].status.name]))
                add_time(timings, f"level[{k}]", tick)
                continue
            z, Z, outcome, first_qp = self._level(terms.A, terms.b, z, Z, G, lo, hi, band, k, first_qp, timings,
                                                  self._monitors[k])
            if outcome is None:
                return None
            if outcome.qp and band is not None:  # keep what was achieved feasible for the levels below (solver tolerance)
                lo, hi = np.minimum(lo, G @ z), np.maximum(hi, G @ z)
                band = self._band(lo, hi)
            info.append(outcome)
            add_time(timings, f"level[{k}]", tick)
        if Z.shape[1]:
            tick = time.perf_counter_ns()
            z, Z, outcome, _ = self._level(*final, z, Z, G, lo, hi, band, len(levels), first_qp, timings)
            if outcome is None:
                return None
            add_time(timings, "regulariser", tick)
        if band is not None:
            self._active["final"] = (G, lo, hi, z)
        return z, info

    def _level(self, C, d, z, Z, G, lo, hi, band, key, first_qp, timings, monitor=None):
        """One level ``min ||C (z + Z y) - d||`` (``C = None``: the identity) over the null space ``Z``
        of the levels above, within the bounds: ``(z, Z, outcome, first_qp)`` after it, ``outcome``
        ``None`` if its QP failed while nothing was yet held (the bounds are then infeasible).

        With a ``monitor`` (task levels) and ``rho`` of its kept singular values below the monitor's
        band, the level is damped: its rows gain ``lambda V_r^T`` (target 0), i.e.
        ``+ lambda^2 ||y||^2`` over its range, which leaves its null space to the levels below."""
        if C is None:   # CZ = Z has orthonormal columns: its SVD is (Z, 1, I)
            CZ, r = Z, d - z
            U, S, Vt = Z, np.ones(Z.shape[1]), np.eye(Z.shape[1])
        else:
            CZ, r = C @ Z, d - C @ z
            U, S, Vt = svd(CZ)
        rank = numerical_rank(S, self.eps)
        outcome = LevelOutcome(rank, float(S[rank - 1]) if rank else 0.0, float(S[0] / S[rank - 1]) if rank else math.inf)
        if monitor is not None:
            kept = S[:rank] ** 2
            spectrum = _core.LevelSpectrum(rank, float(kept.sum()), float((1.0 / kept).sum()))
            lambda2 = spectrum.damping(monitor.band) if rank else 0.0
            outcome.ratio = spectrum.ratio()
            outcome.damping = math.sqrt(lambda2 / spectrum.mean()) if rank else 0.0
            outcome.status = STATUS_NAMES[monitor.update(spectrum, rank < min(C.shape[0], Z.shape[1])).name]
            if lambda2 > 0.0:
                CZ = np.vstack([CZ, math.sqrt(lambda2) * Vt[:rank]])
                r = np.concatenate([r, np.zeros(rank)])
                U, S, Vt = svd(CZ)
        y = Vt[:rank].T @ ((U[:, :rank].T @ r) / S[:rank])
        if rank and (self.always_qp or (band is not None and self._violates(G, band, z + Z @ y))):
            outcome.qp = True
            y_qp = self._bounded_level(CZ, r, (U, S, Vt, rank), G, Z, lo, hi, band, z, key, timings)
            if y_qp is None and first_qp:
                return z, Z, None, first_qp
            y_ls, y = y, (np.zeros(Z.shape[1]) if y_qp is None else y_qp)
            e, e_ls = CZ @ y - r, CZ @ y_ls - r
            outcome.limited = math.sqrt(e @ e) > math.sqrt(e_ls @ e_ls) + 1e-6 * (1 + math.sqrt(r @ r))
            first_qp = False
            self._active[key] = (G, lo, hi, z + Z @ y)   # its active rows are found if a next step needs them
        return z + Z @ y, Z @ Vt[rank:].T, outcome, first_qp

    def _least_violation(self, z_0, G, lo, hi, relaxable, timings):
        """Bounds relaxed by the least squared violation: over ``(z, s)``, ``s >= 0`` on relaxable rows,

            minimise 1/2 ||s||^2 + 1/2 mu ||z||^2          (||z||^2 = qdd_r^T A* qdd_r)
            subject to lo - s <= G z <= hi + s   (s = 0 on torque limits)

        and returns ``z*`` with the bounds ``(min(lo, G z*), max(hi, G z*))`` (relaxable rows only).
        """
        n, rows = self.robot.n, np.flatnonzero(relaxable)
        k = rows.size
        E = np.zeros((G.shape[0], k))
        E[rows, np.arange(k)] = 1.0
        mu = 1e-6
        H = np.zeros((n + k, n + k))
        H[:n, :n] = mu * np.eye(n)
        H[n:, n:] = np.eye(k)
        C = np.block([[G, E], [G, -E], [np.zeros((k, n)), np.eye(k)]])
        inf = np.full(G.shape[0], np.inf)
        C_lo = np.concatenate([lo, -inf, np.zeros(k)])
        C_hi = np.concatenate([inf, hi, np.full(k, np.inf)])
        solution = self._solve_qp(H, np.zeros(n + k), C, C_lo, C_hi, "least_violation", timings)
        if solution is None:  # cannot happen with a torque box around zero; keep Gamma = 0 inside it
            solution = np.concatenate([z_0, np.zeros(k)])
        z = solution[:n]
        value = G @ z
        margin = 1e-9 * (1 + np.abs(value))
        return (z, np.where(relaxable, np.minimum(lo, value - margin), lo),
                np.where(relaxable, np.maximum(hi, value + margin), hi))
