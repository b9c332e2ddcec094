"""Sentis and Khatib's nested dynamically consistent null-space controller (docs/theory.md section 3)."""
from __future__ import annotations

import math
import time

import numpy as np
from scipy.linalg import lapack

from .command import Command, LevelReport
from .errors import require_between
from .stack import Stack, checked_stack


def singularity_robust_inverse(L: np.ndarray, eps: float, floor: float):
    """``Lhat = U_r diag(1/s_i) U_r^T`` over the eigenvalues ``s_i > max(eps s_max, floor)`` of symmetric ``L``.

    Reads the upper triangle of ``L`` (LAPACK ``dsyevd``). Returns ``(Lhat, rank, smallest kept
    eigenvalue, condition s_max / s_min_kept)``.
    """
    s, U, info = lapack.dsyevd(L, compute_v=1, lower=0)
    if info:
        raise np.linalg.LinAlgError(f"eigendecomposition failed (LAPACK dsyevd info {info})")
    s_max = s[-1] if s.size else 0.0
    keep = s > max(eps * s_max, floor)
    rank = int(keep.sum())
    if rank == 0:
        return np.zeros_like(L), 0, 0.0, np.inf
    if rank < s.size:
        U, s = U[:, keep], s[keep]
    return (U / s) @ U.T, rank, float(s[0]), float(s_max / s[0])


class AnalyticController:
    """Nested null-space torques: with ``Gamma_0 = 0``, ``N_0 = I``, for each level ``k``

        J_k|p   = J*_k N_{k-1}
        L_k     = J_k|p A*^-1 J_k|p^T,   Lhat_k its singularity-robust inverse
        F_k     = Lhat_k (a_k - d_k - J*_k A*^-1 Gamma_{k-1})
        Gamma_k = Gamma_{k-1} + J_k|p^T F_k
        N_k     = N_{k-1} - A*^-1 J_k|p^T Lhat_k J_k|p

    ``eps`` is the relative eigenvalue threshold of the inverse, ``floor`` the absolute one.
    It imposes no hard constraint; ``constraints`` are only evaluated and reported.
    """

    name = "analytic"

    def __init__(self, robot, stack: Stack, constraints=(), eps: float = 1e-8, floor: float = 1e-12):
        self.robot, self.stack, self.constraints = robot, checked_stack(stack), list(constraints)
        self.eps, self.floor = require_between(eps, "eps", 0.0, 1.0), require_between(floor, "floor", 0.0, math.inf)

    def solve(self, state) -> Command:
        """Torques ``Gamma_N`` for ``state``; ``cmd.levels`` has each level's rank and residual."""
        self.robot.check_state(state)
        start = time.perf_counter_ns()
        timings = dict(state.timings)
        levels = [level.terms(state) for level in self.stack.levels]
        tick = time.perf_counter_ns()
        timings["tasks"] = (tick - start) / 1e3
        A_star_inv, last = state.A_star_inv, len(levels) - 1     # formed on first use: part of the factorisation
        timings["factorisation"] += (time.perf_counter_ns() - tick) / 1e3
        tau, N = np.zeros(self.robot.n), None          # N_0 = I
        ranks = []
        for k, terms in enumerate(levels):
            tick = time.perf_counter_ns()
            J_star = terms.J_star
            Jp = J_star if N is None else N if terms.identity else J_star @ N
            Ainv_JpT = A_star_inv @ Jp.T
            Lhat, rank, s_min, cond = singularity_robust_inverse(Jp @ Ainv_JpT, self.eps, self.floor)
            if k == 0:          # Gamma_0 = 0
                residual = terms.target
            else:
                Ainv_tau = A_star_inv @ tau
                residual = terms.target - (Ainv_tau if terms.identity else J_star @ Ainv_tau)
            force = Lhat @ residual
            tau = tau + Jp.T @ force
            if k < last:
                N = (np.eye(self.robot.n) if N is None else N) - Ainv_JpT @ (Lhat @ Jp)
            ranks.append((rank, s_min, cond))
            timings[f"level[{k}]"] = (time.perf_counter_ns() - tick) / 1e3
        tick = time.perf_counter_ns()
        qdd = state.joint_acceleration(tau)
        timings["output"] = (time.perf_counter_ns() - tick) / 1e3
        timings["total"] = (time.perf_counter_ns() - start) / 1e3 + state.timings["dynamics"]
        return Command(tau, qdd,
                       lambda: [LevelReport(level.name, t.target.size, r, s, c, t.residual(qdd), r == t.target.size)
                                for level, t, (r, s, c) in zip(self.stack.levels, levels, ranks)],
                       timings, lambda: [c.report(state, tau, qdd) for c in self.constraints])
