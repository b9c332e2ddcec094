"""An independent lexicographic cascade to check ``qpwbc._core.HierarchicalSolver`` against.

It shares no code with the solver. Each level is one QP solved by DAQP (proximal iterations; proxsuite
if DAQP fails), then polished with NumPy. Level ``k`` is held below by moving into the null space of its rows (an SVD basis,
``x = x_k + N z``); the hard rows stay inequalities at every level. The least-violation level is
the QP over ``(x, s)``: minimise ``1/2 ||s||^2`` subject to ``lo <= G_r x - s <= hi`` on relaxable
rows and ``lo <= G_n x <= hi`` on the others, solved by DAQP (an exact dual active-set method).

Polishing: the QP solvers stop at their tolerances (about 1e-9). The oracle takes the rows that
proxsuite leaves at a bound, solves that equality-constrained least squares exactly with
``numpy.linalg.lstsq`` and SVD null spaces, and keeps the result if it is feasible, has
multipliers of the right sign, and is at least as good as the QP solver's point. Otherwise it keeps
the QP solver's point. ``Oracle.polished`` counts the levels where polishing held.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import daqp
import numpy as np
from proxsuite import proxqp

RANK_EPS = 1e-7
RANK_FLOOR = 1e-12


def null_space(M: np.ndarray, scale: float) -> tuple[np.ndarray, int]:
    """Orthonormal basis of ``null(M)`` from the SVD, and the rank: singular values above
    ``max(RANK_EPS s_max, RANK_FLOOR scale)`` count."""
    if M.shape[0] == 0:
        return np.eye(M.shape[1]), 0
    _, S, Vt = np.linalg.svd(M, full_matrices=True)
    rank = int(np.count_nonzero(S > max(RANK_EPS * (S[0] if S.size else 0.0), RANK_FLOOR * scale)))
    return Vt[rank:].T, rank


def _feasible(C, l, u, z, tol=1e-9):
    v = C @ z
    return bool(((v >= l - tol * np.maximum(1.0, np.abs(l))) & (v <= u + tol * np.maximum(1.0, np.abs(u)))).all())


def _qp(H, g, C, l, u):
    """``min 1/2 z^T H z + g^T z  s.t.  l <= C z <= u`` (H positive semidefinite): DAQP with proximal
    iterations (exact for a semidefinite H), then DAQP on ``H + 1e-10 I``, then proxsuite; the first
    feasible answer is taken (the polish then makes it exact) and the oracle refuses an infeasible one."""
    scale = max(1.0, float(np.abs(H).max()) if H.size else 1.0)
    big = 1e20
    sense = np.where(l == u, 5, 0).astype(np.int32)
    eye = np.eye(H.shape[0])
    for name, Hs, options in (("daqp-prox", H / scale, dict(eps_prox=1e-6)),
                              ("daqp", H / scale + 1e-10 * eye, dict()),
                              ("daqp-prox-reg", H / scale + 1e-10 * eye, dict(eps_prox=1e-6))):
        z, _, flag, _ = daqp.solve(Hs, g / scale, C, np.minimum(u, big), np.maximum(l, -big), sense.copy(),
                                   primal_tol=1e-11, iter_limit=100000, **options)
        if flag == 1 and _feasible(C, l, u, np.asarray(z)):
            return np.asarray(z), name
    res = proxqp.dense.solve(H / scale, g / scale, None, None, C, l, u, eps_abs=1e-11, eps_rel=0.0, max_iter=100000,
                             verbose=False)
    z = np.array(res.x)
    if _feasible(C, l, u, z, 1e-10):
        return z, "proxsuite"
    # last resort: the same QP with its bounds widened by 1e-9 (relative) gives DAQP an interior
    wide = 1e-9 * (1 + np.maximum(np.abs(np.where(np.isfinite(l), l, 0)), np.abs(np.where(np.isfinite(u), u, 0))))
    z, _, flag, _ = daqp.solve(H / scale, g / scale, C, np.minimum(u + wide, big), np.maximum(l - wide, -big),
                               np.zeros(l.size, np.int32), primal_tol=1e-11, eps_prox=1e-6, iter_limit=100000)
    z = np.asarray(z)
    assert flag == 1 and _feasible(C, l, u, z, 1e-8), "oracle: DAQP and proxsuite both failed"
    return z, "daqp-widened"


def _polish(M, r, C, l, u, z, tol=1e-7):
    """Exact minimiser of ``||M z - r||`` with the rows of ``C z`` near ``l`` or ``u`` held at them,
    minimum-norm in the free directions; ``None`` if it is not a KKT point."""
    v = C @ z
    scale_l = np.maximum(1.0, np.abs(l))
    scale_u = np.maximum(1.0, np.abs(u))
    at_lo = np.isfinite(l) & (v <= l + tol * scale_l)
    at_hi = np.isfinite(u) & (v >= u - tol * scale_u) & ~at_lo
    rows = np.flatnonzero(at_lo | at_hi)
    d = np.where(at_lo, l, u)[rows]
    D = C[rows]
    # independent subset of the active rows (a duplicate row is held once)
    keep = []
    for i in range(len(rows)):
        trial = D[keep + [i]]
        if np.linalg.matrix_rank(trial, tol=1e-10 * max(1.0, np.abs(trial).max())) == len(keep) + 1:
            keep.append(i)
    D, d, rows = D[keep], d[keep], rows[keep]
    if len(rows):
        zp = np.linalg.lstsq(D, d, rcond=None)[0]
        N, _ = null_space(D, 1.0)
    else:
        zp, N = np.zeros(C.shape[1]), np.eye(C.shape[1])
    if N.shape[1]:
        a = np.linalg.lstsq(M @ N, r - M @ zp, rcond=1e-12)[0]
        z_new = zp + N @ a
    else:
        z_new = zp
    v_new = C @ z_new
    if ((v_new < l - 1e-10 * scale_l) | (v_new > u + 1e-10 * scale_u)).any():
        return None
    if len(rows):
        grad = M.T @ (M @ z_new - r)
        lam = np.linalg.lstsq(D.T, -grad, rcond=None)[0]
        if np.linalg.norm(grad + D.T @ lam) > 1e-8 * (1 + np.linalg.norm(grad)):
            return None   # not stationary in the directions the held rows leave free
        sign = np.where(at_hi[rows], 1.0, -1.0)
        if (sign * lam < -1e-8 * (1 + np.abs(lam).max())).any():
            return None
    if np.linalg.norm(M @ z_new - r) > np.linalg.norm(M @ z - r) + 1e-12 * (1 + np.linalg.norm(r)):
        return None
    return z_new


@dataclass
class Oracle:
    x: np.ndarray
    values: list          # A_k x per level (unique at the lexicographic optimum)
    residuals: list       # ||A_k x - b_k||
    relaxation: np.ndarray
    polished: int = 0
    levels: int = 0
    ranks: list = field(default_factory=list)
    backends: list = field(default_factory=list)
    least_violation_polished: bool = False


def _polish_least_violation(G, lo, hi, relaxable, x, tol=1e-7):
    """Exact least violation on the active sets read off ``x``: relaxed rows (violated by more than
    tol) in the objective at their violated bound, non-relaxable rows within tol of a bound held;
    minimum-norm step from ``x`` in the free directions. ``None`` unless it is a KKT point."""
    g = G @ x
    scale_lo, scale_hi = np.maximum(1.0, np.abs(lo)), np.maximum(1.0, np.abs(hi))
    above = relaxable & (g > hi + tol * scale_hi)
    below = relaxable & (g < lo - tol * scale_lo)
    equal = relaxable & (lo == hi)
    V = above | below | equal
    t = np.where(g > hi, hi, lo)
    at_lo = ~relaxable & np.isfinite(lo) & (g <= lo + tol * scale_lo)
    at_hi = ~relaxable & np.isfinite(hi) & (g >= hi - tol * scale_hi) & ~at_lo
    W = np.flatnonzero(at_lo | at_hi)
    keep = []
    for i in range(len(W)):
        trial = G[W[keep + [i]]]
        if np.linalg.matrix_rank(trial, tol=1e-10 * max(1.0, np.abs(trial).max())) == len(keep) + 1:
            keep.append(i)
    W = W[keep]
    D, c = G[W], np.where(at_lo, lo, hi)[W]
    N, _ = null_space(D, 1.0) if len(W) else (np.eye(G.shape[1]), 0)
    # x_new = x + dp + N a, D x_new = c, minimising ||G_V x_new - t_V||
    dp = np.linalg.lstsq(D, c - D @ x, rcond=None)[0] if len(W) else np.zeros(G.shape[1])
    a = np.linalg.lstsq(G[V] @ N, t[V] - G[V] @ (x + dp), rcond=1e-12)[0] if N.shape[1] and V.any() else np.zeros(N.shape[1])
    x_new = x + dp + N @ a
    g_new = G @ x_new
    loose = 1e-10
    if ((~relaxable) & ((g_new < lo - loose * scale_lo) | (g_new > hi + loose * scale_hi))).any():
        return None
    if (above & (g_new < hi - loose * scale_hi)).any() or (below & (g_new > lo + loose * scale_lo)).any():
        return None
    if ((relaxable & ~V) & ((g_new < lo - loose * scale_lo) | (g_new > hi + loose * scale_hi))).any():
        return None
    if len(W):
        grad = G[V].T @ (g_new[V] - t[V])
        lam = np.linalg.lstsq(D.T, -grad, rcond=None)[0]
        if np.linalg.norm(grad + D.T @ lam) > 1e-8 * (1 + np.linalg.norm(grad)):
            return None   # not stationary in the directions the held rows leave free
        sign = np.where(at_hi[W], 1.0, -1.0)
        if (sign * lam < -1e-8 * (1 + np.abs(lam).max())).any():
            return None
    return x_new


def least_violation(G, lo, hi, relaxable, x_start):
    """``x0`` of the least-violation QP over ``(x, s)``, solved by DAQP (dual active set), then
    polished exactly (``_polish_least_violation``) when that is a KKT point at least as good.

    A weight 1e-10 on ``||x - x_start||^2`` makes the QP strictly convex; it moves ``s`` by rounding only
    (``s`` is unique). Returns ``(x0, polished)``."""
    n, rows = G.shape[1], np.flatnonzero(relaxable)
    k = rows.size
    E = np.zeros((G.shape[0], k))
    E[rows, np.arange(k)] = 1.0
    mu = 1e-10
    H = np.zeros((n + k, n + k))
    H[:n, :n] = mu * np.eye(n)
    H[n:, n:] = np.eye(k)
    f = np.concatenate([-mu * x_start, np.zeros(k)])
    C = np.hstack([G, -E])
    big = 1e20
    sense = np.where(lo == hi, 5, 0).astype(np.int32)
    for options in (dict(primal_tol=1e-12), dict(primal_tol=1e-12, eps_prox=1e-6), dict(primal_tol=1e-10)):
        sol, _, flag, _ = daqp.solve(H, f, C, np.minimum(hi, big), np.maximum(lo, -big), sense.copy(),
                                     iter_limit=100000, **options)
        if flag == 1:
            break
    assert flag == 1, f"DAQP: exit flag {flag}"
    x = np.asarray(sol)[:n]

    def violation(z):
        g = G @ z
        return np.linalg.norm(np.where(relaxable, g - np.clip(g, lo, hi), 0.0))

    x_polished = _polish_least_violation(G, lo, hi, relaxable, x)
    if x_polished is not None and violation(x_polished) <= violation(x) + 1e-12 * (1 + violation(x)):
        return x_polished, True
    return x, False


def cascade(levels, G, lo, hi, relaxable, x_start, tol=1e-9, margin=1e-12) -> Oracle:
    """The lexicographic optimum, level by level; ``levels`` is a list of ``(A, b, identity)``.

    Stated independently of the solver: below the least violation, rows with the same G are merged
    into one with the intersection of their bounds (in the least violation only non-relaxable
    copies are dropped), ``lo = hi`` rows are held by an SVD null space, and after the least
    violation, and after every level, the bounds are widened to contain ``G x`` with a margin
    ``margin (1 + |G x|)``, so that the QP solvers see a feasible set with an interior where the
    relaxed rows meet the torque rows (each level can gain about margin times its multipliers)."""
    n = x_start.size
    m = G.shape[0]
    lo, hi = lo.astype(float).copy(), hi.astype(float).copy()
    gx = G @ x_start
    excess = np.maximum(lo - gx, gx - hi)
    scale = 1 + np.abs(np.where(gx > hi, hi, lo))
    relaxation = np.zeros(m)
    x = x_start.copy()
    out_polished = False
    if (relaxable & (excess > tol * scale)).any():
        # a repeated non-relaxable row is redundant; a repeated relaxable row is not (its violation
        # counts once per copy in ||s||^2)
        _, first = np.unique(np.column_stack([G, lo, hi, relaxable]), axis=0, return_index=True)
        keep = np.zeros(m, bool)
        keep[first] = True
        keep |= relaxable
        x, out_polished = least_violation(G[keep], lo[keep], hi[keep], relaxable[keep], x_start)
        gx = G @ x
        relaxation = np.where(relaxable, gx - np.clip(gx, lo, hi), 0.0)
    gx = G @ x
    lo = np.where(relaxable, np.minimum(lo, gx - margin * (1 + np.abs(gx))), lo)
    hi = np.where(relaxable, np.maximum(hi, gx + margin * (1 + np.abs(gx))), hi)
    # rows that stay equalities below: lo = hi as given (held exactly by the null space)
    equal = (lo == hi)
    # rows with the same G (exact copies, or the two acceleration bounds of a joint) are one row
    # with the intersection of their bounds: the same feasible set, and no parallel constraints
    # for the dual active-set solver
    keys, first, group = np.unique(G, axis=0, return_index=True, return_inverse=True)
    group = group.ravel()
    lo_merged = np.full(len(first), -np.inf)
    hi_merged = np.full(len(first), np.inf)
    np.maximum.at(lo_merged, group, lo)
    np.minimum.at(hi_merged, group, hi)
    lo, hi = lo_merged[group], hi_merged[group]
    equal = equal | (lo == hi)
    inequality = np.zeros(m, bool)
    inequality[first] = True
    inequality &= ~equal & (np.isfinite(lo) | np.isfinite(hi))
    out = Oracle(x=x, values=[], residuals=[], relaxation=relaxation)
    out.least_violation_polished = bool(relaxation.any()) and out_polished
    if equal.any():
        N, _ = null_space(G[equal], np.linalg.norm(G[equal], axis=1).max())
    else:
        N = np.eye(n)
    Gi, loi, hii = G[inequality], lo[inequality], hi[inequality]
    g = Gi @ x
    loi, hii = np.minimum(loi, g - margin * (1 + np.abs(g))), np.maximum(hii, g + margin * (1 + np.abs(g)))
    for A, b, identity in levels:
        A = np.eye(n) if identity else A
        out.levels += 1
        if N.shape[1] == 0:
            out.ranks.append(0)
            continue
        M = A @ N
        N_next, rank = null_space(M, np.linalg.norm(A, axis=1).max())
        out.ranks.append(rank)
        if rank == 0:
            continue
        r = b - A @ x
        C = Gi @ N
        l, u = loi - Gi @ x, hii - Gi @ x
        z, backend = _qp(M.T @ M, -M.T @ r, C, l, u)
        out.backends.append(backend)
        zp = _polish(M, r, C, l, u, z)
        if zp is not None:
            z = zp
            out.polished += 1
        x = x + N @ z
        N = N @ N_next
        # the QP solvers' tolerance stays inside the bounds of the levels below, with a margin that
        # gives the next QP an interior (as the NumPy cascade did)
        g = Gi @ x
        loi, hii = np.minimum(loi, g - margin * (1 + np.abs(g))), np.maximum(hii, g + margin * (1 + np.abs(g)))
    out.x = x
    out.values = [(x if identity else A @ x) for A, b, identity in levels]
    out.residuals = [np.linalg.norm((x if identity else A @ x) - b) for A, b, identity in levels]
    return out
