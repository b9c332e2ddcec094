"""The compiled hierarchical least-squares solver (``qpwbc._core.HierarchicalSolver``).

Oracles, none of which shares code with the solver:

- closed forms: a box-constrained 1-D least squares is a clamp; an identity level over a box is a
  projection onto the box (also in the null space of a level above);
- ``hierarchy_oracle.cascade``: the lexicographic optimum level by level with DAQP/proxsuite and a
  NumPy polish, each higher level held through an SVD null-space basis, the hard rows as
  inequalities at every level; the least violation as the QP over ``(x, s)``;
- the definitions themselves: bounds held, a level inside the span of a higher one does nothing,
  duplicate rows change nothing, a capped call keeps what it finished.

Measured against the oracle cascade on the random problems below (n = 10..40; levels of 6, 3 and 3
rows, often one in the span of the first, a posture, Gauss's level; duplicate and lo = hi rows;
10 to 121 held rows summed over the levels): level residuals agree to 5e-10 relative and x to 6e-10
relative, bounds hold to 5e-14. The least violation agrees to 12 digits where rows are relaxed;
where the solver finds a feasible point (relaxation exactly 0) the oracle's regularised QP leaves
at most 1.4e-10.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hierarchy_oracle import cascade, least_violation  # noqa: E402
from scipy.optimize import nnls  # noqa: E402
from hierarchy_problems import Problem, problem, shuffled_rows, star_tree_problem, vertex_start_problem  # noqa: E402

from qpwbc._core import Bounds, HierarchicalSolver, Level, SolverSettings, SolveStatus  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BOUND_RTOL = 1e-12


def bounds_of(p):
    return Bounds(p.G, p.lo, p.hi, p.relaxable)


def solve(p, solver=None, **options):
    solver = solver or HierarchicalSolver(p.x_start.size)
    for key, value in options.items():
        setattr(solver.settings, key, value)
    sol = solver.solve(p.levels, bounds_of(p), p.x_start)
    return sol, solver


def bound_violation(p, x, relaxation=None):
    """Largest violation of the (relaxed) bounds, relative to max(1, |bound|)."""
    g = p.G @ x
    lo, hi = p.lo.copy(), p.hi.copy()
    if relaxation is not None:   # the relaxed bounds: lo' = min(lo, G x0), hi' = max(hi, G x0)
        lo = np.where(relaxation < 0, lo + relaxation, lo)
        hi = np.where(relaxation > 0, hi + relaxation, hi)
    over = np.maximum(g - hi, 0.0) / np.maximum(1.0, np.abs(hi))
    under = np.maximum(lo - g, 0.0) / np.maximum(1.0, np.abs(lo))
    return float(np.max(np.concatenate([over, under, [0.0]])))


def rel(a, b) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(1.0, np.abs(b).max()))


# --- closed forms -------------------------------------------------------------------------------

@pytest.mark.parametrize("target, lo, hi, expected, active", [
    (3.0, -1.0, 1.0, 1.0, True),
    (-3.0, -1.0, 1.0, -1.0, True),
    (0.3, -1.0, 1.0, 0.3, False),
    (5.0, 2.0, 2.0, 2.0, False),          # lo = hi: an equality, held by the null space, not a working row
    (5.0, -np.inf, 4.0, 4.0, True),
    (-5.0, -np.inf, 4.0, -5.0, False),
])
def test_box_constrained_1d_is_a_clamp(target, lo, hi, expected, active):
    n = 1
    x_start = np.array([np.clip(0.0, lo, hi)])
    A, b = np.ones((1, 1)), np.array([target])
    sol = HierarchicalSolver(n).solve([(A, b)], Bounds(np.ones((1, 1)), np.array([lo]), np.array([hi]),
                                                     np.zeros(1, bool)), x_start)
    assert sol.x[0] == pytest.approx(expected, abs=1e-15)
    assert sol.status == SolveStatus.ok
    level = sol.levels[1]
    assert level.rank == (0 if lo == hi else 1)
    assert level.active == ([0] if active else [])
    assert level.limited == active   # against the least squares left by the levels above and the equalities
    assert level.residual == pytest.approx(abs(target - expected), abs=1e-15)


@pytest.mark.parametrize("rows, bound, expected, limited", [
    ([[1, 0, 0, 1, 0]], [0.5], [1, 1, 1, -0.5, 0], False),                      # met in a free direction
    ([[1, 0, 0, 1, 0], [0, 1, 0, 0, 1]], [0.5, 0.2], [1, 1, 1, -0.5, -0.8], False),
    ([[1, 0, 0, 0, 0]], [0.5], [0.5, 1, 1, 0, 0], True),                       # only on the level's own
    ([[1, 0, 0, 1, 0], [0, 1, 0, 0, 0]], [0.5, 0.2], [1, 0.2, 1, -0.5, 0], True),
])
def test_held_rows_are_met_in_the_directions_a_level_leaves_free(rows, bound, expected, limited):
    """Level x_0 = x_1 = x_2 = 1 (rank 3 of 5) with rows G x <= bound that its least squares breaks:
    where the rows reach x_3, x_4 the level is met exactly and the minimum-norm point moves those
    only; a row on x_0..x_2 alone gives way in the level (closed forms)."""
    A, b = np.eye(5)[:3], np.ones(3)
    G = np.array(rows, float)
    box = Bounds(G, np.full(len(rows), -np.inf), np.array(bound), np.zeros(len(rows), bool))
    sol = HierarchicalSolver(5).solve([(A, b)], box, np.zeros(5))
    assert np.abs(sol.x - np.array(expected)).max() <= 1e-14
    assert sol.levels[1].active == list(range(len(rows)))
    assert sol.levels[1].limited == limited


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(2, 12), st.integers(0, 2**32 - 1))
def test_identity_level_projects_onto_the_box(n, seed):
    """``min ||x - t||`` over a box is ``clip(t)``; with a level above fixing ``x_0 = c`` (inside the
    box), the posture is the projection of the other coordinates."""
    rng = np.random.default_rng(seed)
    lo = -rng.uniform(0.1, 2.0, n)
    hi = rng.uniform(0.1, 2.0, n)
    t = rng.normal(size=n) * 3
    box = Bounds(np.eye(n), lo, hi, np.zeros(n, bool))
    sol = HierarchicalSolver(n).solve([(None, t, True)], box, np.zeros(n))
    assert np.abs(sol.x - np.clip(t, lo, hi)).max() <= 1e-14
    assert sol.levels[1].active == sorted(np.flatnonzero((t < lo) | (t > hi)).tolist())
    c = rng.uniform(lo[0], hi[0])
    A = np.zeros((1, n))
    A[0, 0] = 1.0
    sol = HierarchicalSolver(n).solve([(A, np.array([c])), Level(None, t, identity=True)], box, np.zeros(n))
    expected = np.clip(t, lo, hi)
    expected[0] = c
    assert np.abs(sol.x - expected).max() <= 1e-14


@pytest.mark.parametrize("target, expected, active, limited", [
    (-1.0, [1.0, -1.0], [[], []], [False, False]),   # the second level takes the row back inside
    (0.0, [1.0, -0.5], [[0], [0]], [False, True]),   # it cannot: the row holds in both levels
])
def test_a_row_that_a_lower_level_takes_back_inside_is_never_held(target, expected, active, limited):
    """Levels x_0 = 1, then x_1 = target, under x_0 + x_1 <= 0.5 from x = 0. The first level's
    least squares (1, 0) breaks the row; with target -1 the last point (1, -1) keeps it, so it is
    the hierarchy's solution and no level holds the row (one iteration a level). With target 0 the
    row gives way in the second level (closed forms)."""
    e = np.eye(2)
    box = Bounds(np.ones((1, 2)), np.array([-np.inf]), np.array([0.5]), np.zeros(1, bool))
    sol = HierarchicalSolver(2).solve([(e[:1], np.ones(1)), (e[1:], np.array([target]))], box, np.zeros(2))
    assert np.abs(sol.x - np.array(expected)).max() <= 1e-15
    assert [sol.levels[k].active for k in (1, 2)] == active
    assert [sol.levels[k].limited for k in (1, 2)] == limited
    if not active[0]:
        assert [sol.levels[k].iterations for k in (1, 2)] == [1, 1]


def test_a_damped_level_below_a_broken_row_starts_from_the_point_the_level_above_solved():
    """Levels x_0 = 1, then (x_1, 0.01 x_2) = (-1, 0) damped in its band, under x_0 + x_1 <= 0.5 from
    x = 0. The first level's point is (1, -0.5, 0) (the row held, met in x_1); the damped level
    min |A y - r|^2 + lambda^2 |y|^2 from there gives x_1 = -0.5 - 0.5 / (1 + lambda^2) (closed form),
    not the -1 / (1 + lambda^2) of a start at the first level's least squares (1, 0, 0)."""
    box = Bounds(np.array([[1.0, 1.0, 0.0]]), np.array([-np.inf]), np.array([0.5]), np.zeros(1, bool))
    levels = [Level(np.array([[1.0, 0.0, 0.0]]), np.ones(1)),
              Level(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.01]]), np.array([-1.0, 0.0]), band=0.1)]
    sol = HierarchicalSolver(3).solve(levels, box, np.zeros(3))
    damping = sol.levels[2].damping
    assert damping > 1e-3   # the level's smaller direction (0.01) lies in the band
    assert np.abs(sol.x - np.array([1.0, -0.5 - 0.5 / (1.0 + damping), 0.0])).max() <= 1e-14
    assert sol.levels[1].active == [0] and sol.levels[2].active == []


def test_reports_after_a_capped_second_pass_are_those_of_levels_not_reached():
    """The chain of ``x_0 = 1``, ``x_1 = 0`` under x_0 + x_1 <= 0.5 fails, and a cap of one iteration
    stops the second pass in the first level: the second level reports nothing solved (rank 0, no
    iteration), as a level the cap never reached."""
    e = np.eye(2)
    box = Bounds(np.ones((1, 2)), np.array([-np.inf]), np.array([0.5]), np.zeros(1, bool))
    solver = HierarchicalSolver(2)
    solver.settings.max_iterations = 1
    sol = solver.solve([(e[:1], np.ones(1)), (e[1:], np.zeros(1))], box, np.zeros(2))
    assert sol.status == SolveStatus.capped and sol.capped_level == 1
    second = sol.levels[2]
    assert (second.rank, second.available, second.iterations, second.finished) == (0, 0, 0, False)
    assert second.damping == 0.0 and second.ratio == pytest.approx(sol.levels[0].ratio)


def nested_least_squares(levels, x_start):
    """The hierarchy with no rows: x_k = x_{k-1} + (A_k N)^+ (b_k - A_k x_{k-1}), N the projector
    onto the null space of the levels above (pseudo-inverses, a second formula)."""
    x, N = x_start.copy(), np.eye(x_start.size)
    for A, b in levels:
        AN = A @ N
        pinv = np.linalg.pinv(AN, rcond=1e-10)
        x = x + pinv @ (b - A @ x)
        N = N @ (np.eye(x.size) - pinv @ AN)
    return x


@pytest.mark.parametrize("seed", range(20))
def test_rows_broken_on_the_way_and_kept_at_the_end_leave_the_unconstrained_hierarchy(seed):
    """Random levels (2, 3 and 2 rows of 9 variables, then the identity) and rows whose bounds hold
    the start and the hierarchy's unconstrained solution (with a margin) but not the first level's
    least squares: the solution is the unconstrained one (1e-12), no level holds a row, and each
    level takes one iteration."""
    rng = np.random.default_rng(seed)
    n = 9
    levels = [(rng.normal(size=(rows, n)), rng.normal(size=rows)) for rows in (2, 3, 2)]
    levels.append((np.eye(n), rng.normal(size=n)))
    x_start = np.zeros(n)
    final = nested_least_squares(levels, x_start)
    first = nested_least_squares(levels[:1], x_start)
    G, lo, hi = [], [], []
    while len(G) < 4:   # rows on which the first level's point lies beyond both the start and the end
        g = rng.normal(size=n)
        at_end, at_first = g @ final, g @ first
        low, high = min(at_end, 0.0), max(at_end, 0.0)
        if at_first > high + 0.2:
            bound = (low - 1.0, 0.5 * (high + at_first))
        elif at_first < low - 0.2:
            bound = (0.5 * (low + at_first), high + 1.0)
        else:
            continue
        G.append(g)
        lo.append(bound[0])
        hi.append(bound[1])
    box = Bounds(np.array(G), np.array(lo), np.array(hi), np.zeros(len(G), bool))
    sol = HierarchicalSolver(n).solve([Level(A, b) for A, b in levels[:3]] + [Level(None, levels[3][1], identity=True)],
                                      box, x_start)
    assert rel(sol.x, final) <= 1e-12
    assert all(sol.levels[k].active == [] and not sol.levels[k].limited for k in range(1, 5))
    assert [sol.levels[k].iterations for k in range(1, 5)] == [1, 1, 1, 1]


def test_a_level_in_the_span_of_a_higher_one_does_nothing():
    """A level whose rows lie in the row span of the first, with a conflicting target: rank 0, and
    every x is bit-identical to the hierarchy without it."""
    rng = np.random.default_rng(3)
    p = problem(rng, n=24, push=2.0, span_level=True)
    with_span, _ = solve(p)
    assert with_span.levels[2].rank == 0
    x = with_span.x.copy()
    p.levels.pop(1)
    without, _ = solve(p)
    assert np.array_equal(x, without.x)


# --- against the oracle cascade -----------------------------------------------------------------

def random_problem(seed: int):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(10, 41))
    return problem(rng, n=n, push=float(rng.uniform(0.5, 2.5)), duplicates=int(rng.integers(0, 4)),
                   equalities=int(rng.integers(0, 3)), span_level=bool(rng.random() < 0.5),
                   posture=bool(rng.random() < 0.7))


@pytest.fixture(scope="module")
def oracle_cases():
    cases = []
    for seed in range(14):
        p = random_problem(seed)
        cases.append((p, cascade(p.levels, p.G, p.lo, p.hi, p.relaxable, p.x_start)))
    return cases


def test_matches_the_oracle_cascade(oracle_cases):
    worst_residual = worst_x = worst_bound = 0.0
    active = []
    for p, oracle in oracle_cases:
        sol, _ = solve(p)
        assert sol.status == SolveStatus.ok
        for k, (A, b, identity) in enumerate(p.levels):
            worst_residual = max(worst_residual, abs(sol.levels[k + 1].residual - oracle.residuals[k]) /
                                 (1 + oracle.residuals[k]))
        worst_x = max(worst_x, rel(sol.x, oracle.x))
        worst_bound = max(worst_bound, bound_violation(p, sol.x))
        active.append(sum(len(level.active) for level in sol.levels))
        assert not sol.relaxation.any()
    assert worst_residual < 1e-7
    assert worst_x < 1e-6
    assert worst_bound < BOUND_RTOL
    assert max(active) >= 10 and min(active) >= 1   # the bounds shape these solutions


def test_duplicate_rows_and_row_order_change_nothing(oracle_cases):
    """Duplicated rows (held once) and lo = hi rows (held exactly) give the solution of the problem
    without the copies; permuting the rows moves x by rounding only."""
    for p, oracle in oracle_cases[:6]:
        sol, _ = solve(p)
        x = sol.x.copy()
        _, first = np.unique(np.column_stack([p.G, p.lo, p.hi, p.relaxable]), axis=0, return_index=True)
        keep = np.sort(first)
        unique = type(p)(p.levels, p.G[keep], p.lo[keep], p.hi[keep], p.relaxable[keep], p.x_start)
        assert rel(solve(unique)[0].x, x) < 1e-9
        shuffled = shuffled_rows(np.random.default_rng(0), p)
        assert rel(solve(shuffled)[0].x, x) < 1e-9
        equal = p.lo == p.hi
        if equal.any():
            assert np.abs(p.G[equal] @ x - p.lo[equal]).max() <= BOUND_RTOL * max(1.0, np.abs(p.lo[equal]).max())


def test_least_violation_matches_the_oracle():
    """Bounds that x_start violates, some unreachable under the torque limits: the relaxation is the
    oracle's least violation, the torque rows are never relaxed, and the cascade below runs inside
    the relaxed bounds."""
    worst = 0.0
    relaxed = 0
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        p = problem(rng, n=int(rng.integers(10, 33)), push=1.0, joints_past=int(rng.integers(1, 4)),
                    outward=float(seed % 2), duplicates=seed % 3)
        sol, _ = solve(p)
        oracle = cascade(p.levels, p.G, p.lo, p.hi, p.relaxable, p.x_start)
        assert sol.status == SolveStatus.ok
        assert sol.levels[0].finished
        s, s_oracle = sol.relaxation.copy(), oracle.relaxation
        assert np.linalg.norm(s) <= np.linalg.norm(s_oracle) * (1 + 1e-9) + 1e-12
        worst = max(worst, rel(s, s_oracle))
        relaxed += int(np.count_nonzero(np.abs(s) > 1e-9))
        assert not s[~p.relaxable].any()
        assert bound_violation(p, sol.x, s) < BOUND_RTOL                  # relaxed bounds held
        assert bound_violation(type(p)(p.levels, p.G[~p.relaxable], p.lo[~p.relaxable], p.hi[~p.relaxable],
                                       p.relaxable[~p.relaxable], p.x_start), sol.x) < BOUND_RTOL
        assert sol.levels[0].limited == bool(np.any(np.abs(s) > 1e-9))
        for k in range(len(p.levels)):
            assert abs(sol.levels[k + 1].residual - oracle.residuals[k]) <= 1e-6 * (1 + oracle.residuals[k])
    assert worst < 1e-8
    assert relaxed >= 6


def test_feasible_start_is_not_relaxed():
    p = problem(np.random.default_rng(5), n=16, push=1.0)
    sol, _ = solve(p)
    assert sol.levels[0].iterations == 0 and not sol.levels[0].limited
    assert not sol.relaxation.any() and sol.levels[0].residual == 0.0


# --- the iteration cap --------------------------------------------------------------------------

@pytest.mark.parametrize("seed, joints_past", [(0, 0), (1, 0), (2, 2), (3, 3)])
def test_a_capped_call_keeps_the_hard_bounds_and_the_finished_levels(seed, joints_past):
    rng = np.random.default_rng(200 + seed)
    p = problem(rng, n=24, push=2.0, joints_past=joints_past, outward=float(seed == 3))
    full, _ = solve(p)
    assert full.status == SolveStatus.ok
    caps_seen = set()
    for cap in range(0, full.iterations):
        sol, _ = solve(p, max_iterations=cap)
        assert sol.status == SolveStatus.capped
        k = sol.capped_level
        caps_seen.add(k)
        assert sol.levels[k].capped and not sol.levels[k].finished
        assert all(level.finished for level in sol.levels[:k])
        assert not any(level.finished for level in sol.levels[k + 1:])
        assert sol.iterations <= cap
        x = sol.x.copy()
        nonrelaxable = ~p.relaxable
        g = p.G[nonrelaxable] @ x
        lo, hi = p.lo[nonrelaxable], p.hi[nonrelaxable]
        assert np.all(g <= hi + BOUND_RTOL * np.maximum(1, np.abs(hi)))
        assert np.all(g >= lo - BOUND_RTOL * np.maximum(1, np.abs(lo)))
        if k > 0:   # the least violation finished: its relaxation is the optimum, and it holds
            assert rel(sol.relaxation, full.relaxation) < 1e-9
            assert bound_violation(p, x, full.relaxation.copy()) < BOUND_RTOL
        for j in range(1, k):   # finished levels keep their optimum A_j x
            A, b, identity = p.levels[j - 1]
            value = x if identity else A @ x
            reference = full.x if identity else A @ full.x
            assert rel(value, reference) < 1e-8
    assert len(caps_seen) >= 2


# --- unconstrained only ---------------------------------------------------------------------------

LEVEL_SUM = (np.array([[1.0, 1.0, 0.0]]), np.array([2.0]))   # x_0 + x_1 = 2: from 0, x_LS = (1, 1, 0)


@pytest.mark.parametrize("levels, rows, lo, hi, x_start, status, x", [
    # the first level's x_LS breaks x_0 <= 0.5, the second takes it back (x_1 - x_0 = 2): the
    # unconstrained chain's last point keeps the row, so that point is the hierarchy's solution
    ([LEVEL_SUM, (np.array([[-1.0, 1.0, 0.0]]), np.array([2.0]))], [[1, 0, 0]], [-np.inf], [0.5], [0, 0, 0],
     "ok", [0.0, 2.0, 0.0]),
    # the chain's last point (1, 1, 0) breaks it: the hierarchy holds it, x_0 = 0.5
    ([LEVEL_SUM, (np.array([[-1.0, 1.0, 0.0]]), np.array([0.0]))], [[1, 0, 0]], [-np.inf], [0.5], [0, 0, 0],
     "constrained", [0.5, 1.5, 0.0]),
    # the last level's x_LS breaks it: that level holds it
    ([LEVEL_SUM], [[1, 0, 0]], [-np.inf], [0.5], [0, 0, 0], "constrained", [0.5, 1.5, 0.0]),
    # the start is outside a relaxable row: the least violation would run (it finds x_0 = 0.5)
    ([LEVEL_SUM], [[1, 0, 0]], [-np.inf], [0.5], [1, 0, 0], "constrained", [0.5, 1.5, 0.0]),
    # an equality row (lo = hi) is held at every level
    ([LEVEL_SUM], [[0, 1, 0]], [0.0], [0.0], [0, 0, 0], "constrained", [2.0, 0.0, 0.0]),
])
def test_unconstrained_only_solves_as_without_rows_or_says_constrained(levels, rows, lo, hi, x_start, status, x):
    """``unconstrained_only`` ends ``ok`` exactly when every level's unconstrained point, taken in
    turn, ends at a point that keeps every row: x is then the normal call's, bit for bit. Otherwise
    the status is ``constrained``, while the normal call holds or relaxes the row (closed forms)."""
    relaxable = np.ones(len(rows), bool)
    box = Bounds(np.array(rows, float), np.array(lo, float), np.array(hi, float), relaxable)
    start = np.array(x_start, float)
    normal = HierarchicalSolver(3).solve(levels, box, start)
    assert normal.status == SolveStatus.ok
    assert np.abs(normal.x - np.array(x)).max() <= 1e-14
    solver = HierarchicalSolver(3)
    solver.settings.unconstrained_only = True
    only = solver.solve(levels, box, start)
    assert only.status == getattr(SolveStatus, status)
    if status == "ok":
        assert np.array_equal(only.x, normal.x)
        assert only.iterations == len(levels) and all(level.active == [] for level in only.levels)


def test_without_the_unconstrained_chain_the_levels_hold_the_row_and_end_at_the_same_point():
    """``unconstrained_chain`` off: the first level's x_LS breaks x_0 <= 0.5 and the level holds it
    (no chain), the second takes it back (x_1 - x_0 = 2): the hierarchy's solution (0, 2, 0) either
    way (closed form), with the row held on the way instead of one x_LS per level. Under
    ``unconstrained_only`` the chain is tried whatever the setting says."""
    box = Bounds(np.array([[1.0, 0.0, 0.0]]), np.array([-np.inf]), np.array([0.5]), np.ones(1, bool))
    levels = [LEVEL_SUM, (np.array([[-1.0, 1.0, 0.0]]), np.array([2.0]))]
    chained = HierarchicalSolver(3).solve(levels, box, np.zeros(3))
    solver = HierarchicalSolver(3)
    solver.settings.unconstrained_chain = False
    plain = solver.solve(levels, box, np.zeros(3))
    for sol in (chained, plain):
        assert sol.status == SolveStatus.ok
        assert np.abs(sol.x - np.array([0.0, 2.0, 0.0])).max() <= 1e-14
    assert chained.iterations == len(levels) and chained.levels[1].active == []
    assert plain.iterations > len(levels) and plain.levels[1].active == [0]
    solver.settings.unconstrained_only = True
    only = solver.solve(levels, box, np.zeros(3))
    assert only.status == SolveStatus.ok and np.array_equal(only.x, chained.x)


def test_unconstrained_only_stops_where_a_chain_cannot_go_on():
    """A damped level ends an unconstrained chain (its point depends on where it starts), and so
    does the iteration cap: under ``unconstrained_only`` either is ``constrained``, never a point the
    normal call would not return."""
    box = Bounds(np.array([[1.0, 0.0, 0.0]]), np.array([-np.inf]), np.array([0.5]), np.ones(1, bool))
    start = np.zeros(3)
    # below the sum, two rows of singular values sqrt(2) and 1e-3 in its null space: rho = 2e-6, so
    # a band of 0.1 damps it (lambda^2 = band^2 a - h > 0)
    damped = Level(np.array([[-1.0, 1.0, 0.0], [0.0, 0.0, 1e-3]]), np.array([2.0, 0.0]), False, 0.1)
    normal = HierarchicalSolver(3).solve([LEVEL_SUM, damped], box, start)
    assert normal.status == SolveStatus.ok and normal.levels[2].damping > 0
    only = HierarchicalSolver(3)
    only.settings.unconstrained_only = True
    assert only.solve([LEVEL_SUM, damped], box, start).status == SolveStatus.constrained
    # undamped, the same chain ends where the normal call does ...
    plain = [LEVEL_SUM, (np.array([[-1.0, 1.0, 0.0]]), np.array([2.0]))]
    ok = only.solve(plain, box, start)
    assert ok.status == SolveStatus.ok and np.array_equal(ok.x, HierarchicalSolver(3).solve(plain, box, start).x)
    # ... unless the cap stops it first
    only.settings.max_iterations = 1
    assert only.solve(plain, box, start).status == SolveStatus.constrained


# --- determinism and warm start -----------------------------------------------------------------

def test_same_inputs_give_bit_identical_x_whatever_was_solved_before():
    rng = np.random.default_rng(11)
    target = problem(rng, n=32, push=2.0)
    cold, _ = solve(target)
    x_cold = cold.x.copy()
    active = sum(len(level.active) for level in cold.levels)
    assert active >= 3
    used = HierarchicalSolver(32)
    for _ in range(5):   # unrelated problems of the same shape
        solve(problem(rng, n=32, push=2.0), used)
    assert np.array_equal(solve(target, used)[0].x, x_cold)
    # a neighbour of the target: its working sets are a good guess, the path is a different one
    neighbour = problem(np.random.default_rng(11), n=32, push=2.0)
    neighbour.levels = [(A, b + 1e-3 * np.random.default_rng(1).normal(size=b.size), identity)
                        for A, b, identity in neighbour.levels]
    solve(neighbour, used)
    again, _ = solve(target, used)
    assert np.array_equal(again.x, x_cold)
    # and a second call on the same solver repeats itself
    assert np.array_equal(solve(target, used)[0].x, x_cold)


@pytest.mark.parametrize("rank_eps", [1e-7, 1e-3])
def test_a_row_dropped_where_the_objective_loses_rank_steps_as_a_fresh_solver(rank_eps):
    # Two relaxable rows x1 +- delta x2 <= bound, nearly parallel: in the objective their x2 column
    # is delta / |x1 column| ~ 1e-9 (or 5e-4, against rank_eps 1e-3), below the rank threshold, so the
    # least violation leaves x2 where it is (minimum norm). The first problem pushes x1 onto its hard
    # bound 1; the second, warm-started from it, drops that row at once. Its step must come out as a
    # fresh solver's: a step from the old factors alone would take x2's column as independent.
    delta = 1e-9 if rank_eps < 1e-6 else 5e-4
    rows = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, delta], [1.0, -delta]])
    relaxable = np.array([False, False, True, True])

    def least_violation_problem(sign, his):
        G = rows * np.array([1.0, 1.0, sign, sign])[:, None]
        lo, hi = np.array([-10.0, -10.0, -np.inf, -np.inf]), np.array([1.0, 10.0, *his])
        return Problem([(None, np.zeros(2), True)], G, lo, hi, relaxable, np.zeros(2))

    first = least_violation_problem(-1.0, [-5.0, -5.0])   # x1 >= 5: held at x1 = 1
    second = least_violation_problem(1.0, [-0.5, -0.5 - 2.0 * delta])
    warm = HierarchicalSolver(2)
    sol, _ = solve(first, warm, rank_eps=rank_eps)
    assert sol.levels[0].active == [0]
    fresh, _ = solve(second, rank_eps=rank_eps)
    again, _ = solve(second, warm, rank_eps=rank_eps)
    # closed form: both rows can hold, and the identity level projects 0 onto the tighter one,
    # a^T x <= c with a = (1, -delta), c = -0.5 - 2 delta (the other holds there)
    a, c = np.array([1.0, -delta]), -0.5 - 2.0 * delta
    assert fresh.x == pytest.approx(c * a / (a @ a), abs=1e-12)
    assert np.all(fresh.relaxation == 0.0)
    assert np.array_equal(again.x, fresh.x)
    assert np.array_equal(again.relaxation, fresh.relaxation)
    assert again.levels[0].rank == fresh.levels[0].rank


def test_reset_forgets_the_working_sets():
    rng = np.random.default_rng(12)
    p = problem(rng, n=20, push=2.0)
    fresh, _ = solve(p)
    x, iterations = fresh.x.copy(), [level.iterations for level in fresh.levels]
    solver = HierarchicalSolver(20)
    solve(p, solver)
    warm = solve(p, solver)[0]
    assert sum(level.iterations for level in warm.levels) < sum(iterations)   # the warm start helps
    solver.reset()
    again = solve(p, solver)[0]
    assert [level.iterations for level in again.levels] == iterations
    assert np.array_equal(again.x, x)


def test_warm_start_stays_within_1e_9_of_cold_along_a_drifting_sequence():
    rng = np.random.default_rng(13)
    p = problem(rng, n=32, push=2.0)
    warm, cold = HierarchicalSolver(32), HierarchicalSolver(32)
    cold.settings.warm_start = False
    bounds = bounds_of(p)
    worst, warm_iterations, cold_iterations = 0.0, 0, 0
    levels = p.levels
    for _ in range(150):
        levels = [(A, b + 2e-2 * rng.normal(size=b.size), identity) for A, b, identity in levels]
        a, b = warm.solve(levels, bounds, p.x_start), cold.solve(levels, bounds, p.x_start)
        worst = max(worst, rel(a.x, b.x))
        warm_iterations += a.iterations
        cold_iterations += b.iterations
        assert bound_violation(p, a.x) < BOUND_RTOL
    assert worst < 1e-9
    assert warm_iterations < cold_iterations


# --- reports and inputs -------------------------------------------------------------------------

def test_reports_rank_conditioning_and_residuals():
    rng = np.random.default_rng(14)
    n = 10
    A = rng.normal(size=(3, n))
    A = np.vstack([A, A[0] + A[1]])            # 4 rows of rank 3
    b = rng.normal(size=4)
    posture = rng.normal(size=n)
    empty = Bounds(np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0, bool))
    sol = HierarchicalSolver(n).solve([(A, b), (None, posture, True)], empty, np.zeros(n))
    assert sol.levels[1].rank == 3 and sol.levels[2].rank == n - 3
    s = np.linalg.svd(A, compute_uv=False)
    assert s[2] * 0.1 < sol.levels[1].sigma_min < s[0]
    assert 0 < sol.levels[1].sigma_ratio <= 1
    x = sol.x.copy()
    assert sol.levels[1].residual == pytest.approx(np.linalg.norm(A @ x - b), rel=1e-12)
    # the least-squares solution of the rank-3 level, then the posture in its null space
    x_ls = np.linalg.lstsq(A, b, rcond=None)[0]
    assert np.linalg.norm(A @ x - b) == pytest.approx(np.linalg.norm(A @ x_ls - b), rel=1e-12)
    N = np.linalg.svd(A)[2][3:].T
    expected = x_ls + N @ (N.T @ (posture - x_ls))
    assert np.abs(x - expected).max() < 1e-12


def test_invalid_inputs_raise_value_errors():
    n = 3
    ok = Bounds(np.eye(n), -np.ones(n), np.ones(n), np.zeros(n, bool))
    solver = HierarchicalSolver(n)
    with pytest.raises(ValueError, match="columns"):
        solver.solve([(np.ones((1, 2)), np.ones(1))], ok, np.zeros(n))
    with pytest.raises(ValueError, match="rows but b has"):
        solver.solve([(np.ones((2, n)), np.ones(1))], ok, np.zeros(n))
    with pytest.raises(ValueError, match="NaN or inf"):
        solver.solve([(np.full((1, n), np.nan), np.ones(1))], ok, np.zeros(n))
    with pytest.raises(ValueError, match="NaN or inf"):
        solver.solve([], Bounds(np.full((n, n), np.inf), -np.ones(n), np.ones(n), np.zeros(n, bool)), np.zeros(n))
    with pytest.raises(ValueError, match="lo <= hi"):
        solver.solve([], Bounds(np.eye(n), np.ones(n), -np.ones(n), np.zeros(n, bool)), np.zeros(n))
    with pytest.raises(ValueError, match="non-relaxable row 1"):
        solver.solve([], ok, np.array([0.0, 2.0, 0.0]))
    with pytest.raises(ValueError, match="identity"):
        solver.solve([(None, np.ones(n - 1), True)], ok, np.zeros(n))
    with pytest.raises(ValueError):
        Level(None, np.ones(n))           # A is required unless identity
    # the solver still works after the errors
    assert solver.solve([(None, np.full(n, 5.0), True)], ok, np.zeros(n)).x.tolist() == [1.0, 1.0, 1.0]


def test_levels_view_their_arrays():
    """A Level reads its arrays in place: updating b between calls needs no new Level."""
    n = 4
    b = np.zeros(n)
    level = Level(None, b, identity=True)
    box = Bounds(np.eye(n), -np.ones(n), np.ones(n), np.zeros(n, bool))
    solver = HierarchicalSolver(n)
    assert solver.solve([level], box, np.zeros(n)).x.tolist() == [0.0] * n
    b[:] = [0.5, 3.0, -3.0, 0.0]
    assert solver.solve([level], box, np.zeros(n)).x.tolist() == [0.5, 1.0, -1.0, 0.0]


# --- no allocation in the per-call path ---------------------------------------------------------

def test_no_heap_allocation_in_repeated_solves(tmp_path):
    """tests/cpp/solver_check.cpp wraps malloc and operator new and counts the allocations of 4000
    solves after the first call; it links the static library the package build left in build/."""
    compiler = shutil.which("g++") or shutil.which("c++")
    libraries = sorted(ROOT.glob("build/*/libqpwbc_numerics.a"), key=lambda p: p.stat().st_mtime)
    if compiler is None or not libraries:
        pytest.skip("needs a C++ compiler and the static library of an editable build")
    import cmeel
    eigen = Path(cmeel.__file__).resolve().parent.parent / "cmeel.prefix" / "include" / "eigen3"
    binary = tmp_path / "solver_check"
    subprocess.run([compiler, "-std=c++17", "-O1", "-march=native", "-DEIGEN_NO_DEBUG", "-isystem", str(eigen),
                    "-I", str(ROOT / "cpp"), str(ROOT / "tests" / "cpp" / "solver_check.cpp"), str(libraries[-1]),
                    "-o", str(binary), "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=posix_memalign"],
                   check=True, capture_output=True)
    out = subprocess.run([str(binary), "2000"], check=True, capture_output=True, text=True).stdout
    assert "allocations 0" in out, out


def test_timing_example_runs():
    """examples/hierarchical_solver_timing.py runs (a smoke test: no timing assertion)."""
    from conftest import load_example
    rows = load_example("hierarchical_solver_timing").timing(steps=20, repeats=1)
    assert [(row["active"], row["start"]) for row in rows[:-1]] == [(c, s) for c in (0, 1, 3) for s in ("cold", "warm")]
    assert all(row["median"] > 0 and row["iterations"] >= 0 for row in rows)


# --- saved states that broke the solver, kept as regression cases --------------------------------

def test_hard_state_keeps_the_torque_rows():
    """The cascade of ``qpwbc profile base_reorientation --hard`` state 5, as the controller hands it to the
    solver (the torso/arm levels, the posture, the Gauss level; torque rows not relaxable): every
    non-relaxable row must hold to the solver's feasibility tolerance.

    It broke a torque row by 2.7e-5 relative: the posture level's cold working set (6 of the 9 rows
    the level above held) was nearly singular, and a step that put the held rows back on their
    bounds moved x by 0.34 and crossed the rows skipped as dependent. Steps now keep the held rows
    where they are (the null space of the working set)."""
    data = np.load(ROOT / "tests" / "data" / "hard_state_torque_row.npz")
    count = data["identity"].size
    levels = [(data[f"A{k}"], data[f"b{k}"], bool(data["identity"][k])) for k in range(count)]
    G, lo, hi, relaxable = data["G"], data["lo"], data["hi"], data["relaxable"]
    solution = HierarchicalSolver(G.shape[1]).solve(levels, Bounds(G, lo, hi, relaxable), data["x0"])
    value, hard = G @ solution.x, ~relaxable
    excess = np.maximum(lo[hard] - value[hard], value[hard] - hi[hard]) / (1 + np.abs(hi[hard]))
    assert excess.max() <= 1e-9


def test_thrust_bounded_state_does_not_cycle():
    """The cascade the controller hands the solver at a state of tests/test_base.py's hextilt ramp
    (attitude, gripper, Gauss level over z = U x, the six thrust rows M L_b z of u_min <= u <= u_max):
    every level must finish within the iteration cap.

    The gripper level cycled (393 of 400 iterations, 19993 of 20000 with a larger cap): met exactly,
    it gave a thrust row a multiplier of rounding size, the row left, the minimum-norm step pushed
    it straight out again and it re-entered at a zero step. A row that the step after its drop
    pushes out is now held again and pinned until the point moves."""
    data = np.load(ROOT / "tests" / "data" / "thrust_bounds_cycling.npz")
    count = data["identity"].size
    levels = [(data[f"A{k}"], data[f"b{k}"], bool(data["identity"][k])) for k in range(count)]
    G, lo, hi, relaxable = data["G"], data["lo"], data["hi"], data["relaxable"]
    solution = HierarchicalSolver(G.shape[1]).solve(levels, Bounds(G, lo, hi, relaxable), data["x0"])
    assert solution.capped_level < 0 and all(level.finished for level in solution.levels)


# --- degenerate vertices: many rows active at once ----------------------------------------------

def hard_row_excess(p, x):
    """Largest violation of the non-relaxable rows, relative to 1 + |bound|."""
    g, hard = p.G @ x, ~p.relaxable
    excess = np.maximum(p.lo - g, g - p.hi) / (1 + np.abs(np.where(g > p.hi, p.hi, p.lo)))
    return float(excess[hard].max(initial=0.0))


@pytest.mark.parametrize("generator, count", [(star_tree_problem, 2000), (vertex_start_problem, 3000)])
def test_degenerate_vertices_finish_and_keep_every_bound(generator, count):
    """Hierarchies that end their levels on degenerate vertices (more rows active than directions
    left, nearly dependent subsets, levels met exactly): every level finishes in a few iterations
    per row, every non-relaxable row holds to 1e-9, the relaxed bounds to 1e-9.

    Before the fixes of the saved cases above, 4 of the 2000 star trees hit the iteration cap
    (level 0 and level 2 cycling) and 163 broke a bound (153 a torque row, by up to 5.5e8
    relative); 10 of the 3000 vertex starts hit the cap."""
    worst_hard = worst_relaxed = 0.0
    for seed in range(count):
        p = generator(np.random.default_rng(seed))
        sol, solver = solve(p)
        assert sol.status == SolveStatus.ok and all(level.finished for level in sol.levels), seed
        m, n = p.G.shape
        assert max(level.iterations for level in sol.levels) <= 3 * (m + n), seed
        x = sol.x.copy()
        worst_hard = max(worst_hard, hard_row_excess(p, x))
        worst_relaxed = max(worst_relaxed, bound_violation(p, x, sol.relaxation.copy()))
    assert worst_hard <= 1e-9 and worst_relaxed <= 1e-9


def first_order_gap(p, k, x, relaxation, x_above):
    """How far ``x`` is from a KKT point of level ``k`` (1-based) with the levels above held:
    ``min_{l >= 0} || N^T (grad + sum_j side_j l_j G_j) ||`` over the rows at a bound (1e-9), by
    NNLS, ``N`` an SVD null-space basis of the levels above, the ``lo = hi`` and the relaxed rows;
    relative to the level's gradient at the point the level started from, ``x_above``, in ``N``
    (or 1e-9 of it whole, when the levels above left it only rounding in ``N``: a ratio of two
    rounding errors measures nothing)."""
    n = x.size
    relaxed = np.abs(relaxation) > 1e-9 * (1 + np.abs(np.where(relaxation > 0, p.hi, p.lo)))
    lo, hi = np.where(relaxation < 0, p.lo + relaxation, p.lo), np.where(relaxation > 0, p.hi + relaxation, p.hi)
    equal = relaxed | (p.lo == p.hi)
    held = np.vstack([np.eye(n) if identity else A for A, b, identity in p.levels[:k - 1]] + [p.G[equal]])
    if held.shape[0]:
        _, S, Vt = np.linalg.svd(held)
        N = Vt[int(np.count_nonzero(S > 1e-9 * S[0])):].T
    else:
        N = np.eye(n)
    A, b, identity = p.levels[k - 1]
    A = np.eye(n) if identity else A
    gradient = N.T @ (A.T @ (A @ x - b))
    full = A.T @ (A @ x_above - b)
    start = max(np.linalg.norm(N.T @ full), 1e-9 * np.linalg.norm(full))
    g = p.G @ x
    at_hi = ~equal & (g >= hi - 1e-9 * (1 + np.abs(hi)))
    at_lo = ~equal & (g <= lo + 1e-9 * (1 + np.abs(lo))) & ~at_hi
    normals = N.T @ np.vstack([p.G[at_hi], -p.G[at_lo]]).T
    gap = nnls(normals, -gradient)[1] if normals.size else np.linalg.norm(gradient)
    return gap / max(start, 1e-300), N.shape[1]


@pytest.mark.parametrize("generator, count", [(star_tree_problem, 2000), (vertex_start_problem, 3000)])
def test_degenerate_vertices_are_optimal(generator, count):
    """On the same hierarchies, each task level (up to the posture) is a KKT point of its own
    problem with nonnegative multipliers, to 1e-6 of its starting gradient (the oracle cascade
    would be the wrong reference here: it widens the bounds by 1e-12 after each level, and on these
    vertices multipliers of 1e9 turn that into percent); the null space it leaves has the
    dimension the solver reports; the least violation is DAQP's.

    Measured: first-order gaps up to 1.5e-12 (star trees) and 1.2e-7 (vertex starts, whose rows are
    dependent to 1e-8) relative on an AVX-512 build; 4.8e-9 and 4.1e-7 on an AVX2 build (AMD EPYC),
    where one star tree's second level starts with only rounding left in its null space (2e-15 of
    gradient: relative to that, its 3e-17 gap read 0.014); ||s|| within 4.7e-10 of DAQP's
    (bit-identical to the least violation before the fixes on that state). Rows that the levels
    above fix, held with their rounding as a direction, left 15 of the 2000 star trees with gaps of
    up to 0.9."""
    worst_gap = worst_s = 0.0
    for seed in range(count):
        p = generator(np.random.default_rng(seed))
        solver = HierarchicalSolver(p.x_start.size)
        bounds = bounds_of(p)
        above = solver.solve([], bounds, p.x_start)
        x_above, relaxation = above.x.copy(), above.relaxation.copy()
        if p.relaxable.any():
            x0, _ = least_violation(p.G, p.lo, p.hi, p.relaxable, p.x_start)
            g = p.G @ x0
            s_oracle = np.linalg.norm(np.where(p.relaxable, g - np.clip(g, p.lo, p.hi), 0.0))
            worst_s = max(worst_s, (np.linalg.norm(relaxation) - s_oracle) / (1 + s_oracle))
        tasks = next((k for k, level in enumerate(p.levels) if level[2]), len(p.levels))
        for k in range(1, tasks + 1):
            sol = solver.solve(p.levels[:k], bounds, p.x_start)
            x = sol.x.copy()
            gap, dimension = first_order_gap(p, k, x, sol.relaxation.copy(), x_above)
            assert dimension == sol.levels[k].available, (seed, k)
            worst_gap = max(worst_gap, gap)
            x_above = x
    assert worst_gap <= 1e-6
    assert worst_s <= 1e-9
