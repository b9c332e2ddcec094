"""Random hierarchies shaped like a control step of qpwbc, for the solver tests and the timing example.

Variables ``x = qdd_r`` (n). Hard rows:

- torque rows ``-tau <= M x + h <= tau`` (M symmetric positive definite, dense; not relaxable),
  row-normalised; ``x_start = -M^-1 h`` (zero torque) satisfies them;
- joint-acceleration rows ``lo_a <= x <= hi_a`` (identity rows, two sets: a velocity-like and a
  position-like bound per joint; relaxable).

Levels: task levels of the given sizes, then a posture (identity) level, then Gauss's level
(``A = U``, the upper Cholesky factor of M, ``b = U x_free``), as the cascade passes them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Problem:
    levels: list          # [(A, b, identity)]
    G: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    relaxable: np.ndarray
    x_start: np.ndarray


def put_past(lo_p, hi_p, x_start, i: int, gap: float, rng) -> None:
    """Move row ``i``'s position-like bound [lo_p, hi_p] (width 1) ``gap`` past ``x_start``, on a random side:
    ``x_start`` is then outside it."""
    if rng.random() < 0.5:
        lo_p[i] = x_start[i] + gap
        hi_p[i] = lo_p[i] + 1.0
    else:
        hi_p[i] = x_start[i] - gap
        lo_p[i] = hi_p[i] - 1.0


def spd(rng, n, cond=50.0):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (Q * np.geomspace(1.0, cond, n)) @ Q.T


def problem(rng, n=32, task_rows=(6, 3, 3), posture=True, gauss=True, acc_margin=(0.5, 3.0), tau_margin=(0.3, 2.0),
            push=3.0, joints_past=0, duplicates=0, equalities=0, span_level=False, outward=0.0) -> Problem:
    """A random hierarchy.

    ``push`` scales the task targets (larger: more bounds active); ``joints_past`` acceleration
    bounds exclude ``x_start`` (the least-violation level relaxes them; ``outward`` > 0 makes
    some of them unreachable under the torque limits); ``duplicates`` rows are repeated exactly;
    ``equalities`` non-relaxable ``lo = hi`` rows pass through ``x_start``; ``span_level`` adds a
    level inside the row span of the first one with a conflicting target.
    """
    M = spd(rng, n)
    h = rng.normal(size=n) * 5.0
    x_start = -np.linalg.solve(M, h)
    tau = np.abs(h) + rng.uniform(*tau_margin, size=n) * 10.0
    norms = np.linalg.norm(M, axis=1)
    G_t, lo_t, hi_t = M / norms[:, None], (-tau - h) / norms, (tau - h) / norms
    lo_a = x_start - rng.uniform(*acc_margin, size=n)
    hi_a = x_start + rng.uniform(*acc_margin, size=n)
    lo_p = x_start - rng.uniform(*acc_margin, size=n) * 1.5
    hi_p = x_start + rng.uniform(*acc_margin, size=n) * 1.5
    for i in rng.choice(n, size=joints_past, replace=False):
        put_past(lo_p, hi_p, x_start, i, rng.uniform(0.1, 1.0) + outward * 100.0, rng)
    G = np.vstack([G_t, np.eye(n), np.eye(n)])
    lo = np.concatenate([lo_t, lo_a, lo_p])
    hi = np.concatenate([hi_t, hi_a, hi_p])
    relaxable = np.concatenate([np.zeros(n, bool), np.ones(2 * n, bool)])
    if equalities:
        E = rng.normal(size=(equalities, n))
        G = np.vstack([G, E])
        lo = np.concatenate([lo, E @ x_start])
        hi = np.concatenate([hi, E @ x_start])
        relaxable = np.concatenate([relaxable, np.zeros(equalities, bool)])
    if duplicates:
        pick = rng.choice(G.shape[0], size=duplicates, replace=False)
        G = np.vstack([G, G[pick]])
        lo, hi = np.concatenate([lo, lo[pick]]), np.concatenate([hi, hi[pick]])
        relaxable = np.concatenate([relaxable, relaxable[pick]])
    levels = []
    for m in task_rows:
        A = rng.normal(size=(m, n))
        b = A @ x_start + push * rng.normal(size=m) * np.linalg.norm(A, axis=1)
        levels.append((A, b, False))
    if span_level and task_rows:
        A1 = levels[0][0]
        A = rng.normal(size=(2, A1.shape[0])) @ A1
        levels.insert(1, (A, A @ x_start + push * rng.normal(size=2) * 10.0, False))
    if posture:
        levels.append((None, x_start + push * rng.normal(size=n) * 0.3, True))
    if gauss:
        U = np.linalg.cholesky(M).T
        levels.append((U, U @ x_start, False))
    return Problem(levels, G, lo, hi, relaxable, x_start)


def shuffled_rows(rng, p: Problem) -> Problem:
    """The same problem with its hard rows in another order."""
    order = rng.permutation(p.G.shape[0])
    return Problem(p.levels, p.G[order], p.lo[order], p.hi[order], p.relaxable[order], p.x_start)


def star_tree_problem(rng) -> Problem:
    """A :func:`problem`-shaped hierarchy whose mass matrix is that of a star tree: a base and 2 to 5
    limbs coupled only through it (``M = L L^T``, ``L`` lower by blocks with the base last), so that
    the torque rows of one limb span few directions; tight torque limits and targets that push,
    tasks that move a few limbs, 0 to 3 joints past a bound. The levels then end on degenerate
    vertices: more torque rows active than the next level has directions, in nearly dependent
    subsets (the shape of a humanoid's hard states)."""
    limbs, size, base = int(rng.integers(2, 6)), int(rng.integers(2, 8)), int(rng.integers(0, 7))
    n = limbs * size + base
    L = np.zeros((n, n))
    for i in range(limbs):
        block = slice(i * size, (i + 1) * size)
        L[block, block] = np.tril(rng.normal(size=(size, size))) + 3.0 * np.eye(size)
    if base:
        L[limbs * size:, :] = rng.normal(size=(base, n)) * rng.uniform(0.05, 1.0)
        L[limbs * size:, limbs * size:] = np.tril(rng.normal(size=(base, base))) + 3.0 * np.eye(base)
    M = L @ L.T
    h = rng.normal(size=n) * 5.0
    x_start = -np.linalg.solve(M, h)
    tau = np.abs(h) + rng.uniform(0.05, 0.6, size=n) * 10.0
    norms = np.linalg.norm(M, axis=1)
    lo_a, hi_a = x_start - rng.uniform(0.5, 3.0, n), x_start + rng.uniform(0.5, 3.0, n)
    lo_p, hi_p = x_start - rng.uniform(0.5, 3.0, n) * 1.5, x_start + rng.uniform(0.5, 3.0, n) * 1.5
    for i in rng.choice(n, size=int(rng.integers(0, 4)), replace=False):
        put_past(lo_p, hi_p, x_start, i, rng.uniform(0.1, 1.0) + (100.0 if rng.random() < 0.3 else 0.0), rng)
    G = np.vstack([M / norms[:, None], np.eye(n), np.eye(n)])
    lo = np.concatenate([(-tau - h) / norms, lo_a, lo_p])
    hi = np.concatenate([(tau - h) / norms, hi_a, hi_p])
    relaxable = np.concatenate([np.zeros(n, bool), np.ones(2 * n, bool)])
    push = rng.uniform(2.0, 8.0)
    levels = []
    for rows in (6, 3):
        A = rng.normal(size=(rows, n))
        A[:, rng.random(n) < 0.5] = 0.0
        levels.append((A, A @ x_start + push * rng.normal(size=rows) * (np.linalg.norm(A, axis=1) + 1e-3), False))
    levels.append((None, x_start + push * rng.normal(size=n) * 0.3, True))
    U = np.linalg.cholesky(M).T
    levels.append((U, U @ x_start, False))
    return Problem(levels, G, lo, hi, relaxable, x_start)


def vertex_start_problem(rng) -> Problem:
    """``x_start`` on a degenerate vertex: 6 to 16 variables, up to twice as many unit rows (not
    relaxable) drawn from a few directions plus a little noise (1e-8 to 1e-3), 30 to 100 % of them
    at a bound at ``x_start``; 1 to 3 task levels of 1 to 4 rows that it can often meet exactly,
    then often a posture and a Gauss level (the shape of a hexarotor's thrust rows)."""
    n = int(rng.integers(6, 17))
    m = int(rng.integers(n // 2, 2 * n + 1))
    x_start = rng.normal(size=n)
    k = int(rng.integers(2, n))
    G = rng.normal(size=(m, k)) @ rng.normal(size=(k, n)) + 10.0 ** rng.uniform(-8, -3) * rng.normal(size=(m, n))
    G /= np.linalg.norm(G, axis=1)[:, None]
    g = G @ x_start
    lo, hi = g - rng.uniform(0.05, 2.0, m), g + rng.uniform(0.05, 2.0, m)
    at_bound = rng.random(m) < rng.uniform(0.3, 1.0)
    upper = rng.random(m) < 0.5
    hi = np.where(at_bound & upper, g, hi)
    lo = np.where(at_bound & ~upper, g, lo)
    levels = []
    for _ in range(int(rng.integers(1, 4))):
        rows = int(rng.integers(1, 5))
        A = rng.normal(size=(rows, n))
        levels.append((A, A @ x_start + rng.uniform(0.5, 5.0) * rng.normal(size=rows), False))
    if rng.random() < 0.7:
        levels.append((None, x_start + rng.normal(size=n), True))
    if rng.random() < 0.7:
        M = rng.normal(size=(n, n))
        U = np.linalg.cholesky(M @ M.T + n * np.eye(n)).T
        levels.append((U, U @ (x_start + rng.normal(size=n)), False))
    return Problem(levels, G, lo, hi, np.zeros(m, bool), x_start)
