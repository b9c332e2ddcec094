"""QP backends behind one interface: ``solve(H, g, C, lo, hi)`` for

    minimise 1/2 x^T H x + g^T x   subject to   lo <= C x <= hi

returning ``x``, or ``None`` when the solver finds no solution. After every call,
``backend.status`` says what happened: ``solved``, ``capped`` (the iteration cap was reached
first), ``infeasible``, ``failed`` (any other solver failure, exceptions included) or
``inconsistent bounds`` (some ``lo > hi``: the solver is not called). A backend never raises on
a numerical problem; the cascade replaces a ``None`` by its fallback (DAQP).

Every backend's work is capped by iterations, never by time: a time limit would make the
torques depend on the machine's load, and the same inputs must give the same outputs.
"""
from __future__ import annotations

import sys
import types
import warnings

import numpy as np

from .errors import QpwbcError

#: ``lo > hi + BOUNDS_TOL (1 + |hi|)`` is an inconsistent row (rounding of equal bounds passes)
BOUNDS_TOL = 1e-12


def inconsistent_bounds(lo, hi) -> bool:
    """Whether some row has ``lo > hi`` beyond rounding: no point satisfies the constraints."""
    return bool(np.any(lo > hi + BOUNDS_TOL * (1 + np.abs(hi))))


def import_portable_proxsuite():
    """``proxsuite.proxqp`` from proxsuite's portable (SSE2) build, and whether that is what was loaded.

    proxsuite's AVX2 and AVX-512 builds, which ``import proxsuite`` picks on a CPU that has them,
    round differently depending on where their work buffers fall in memory (two fresh solvers
    given the same problem return results that differ in the last bits, and in the iteration
    count), so two identical runs of a controller drift apart through its active-set changes.
    The portable build's 16-byte vectors are always aligned by ``malloc``: its results depend
    on the inputs only. proxsuite chooses its build when first imported, for the whole process;
    if something imported it before qpwbc did, the build it chose stays (and the second value
    is ``False``).
    """
    if "proxsuite" not in sys.modules:
        probe = types.ModuleType("proxsuite.instructionset")   # what proxsuite asks to choose its build
        probe.has_AVX512F = probe.has_AVX2 = lambda: False
        sys.modules[probe.__name__] = probe
        try:
            import proxsuite
        finally:
            del sys.modules[probe.__name__]
    import proxsuite

    loaded = getattr(getattr(proxsuite, "_submodule", None), "__name__", "")
    return proxsuite.proxqp, loaded.endswith("proxsuite_pywrap")


#: how far (relative to 1 + |bound|) a backend's point may leave a row's bounds before it is refused:
#: the solvers stop at tolerances of 1e-9 on rows scaled to unit norm, and an ADMM stopped by
#: its residuals can be off by far more (OSQP: 5e-4 relative on a saturated Talos torque row)
ACCEPTED_EXCESS = 1e-8

class Backend:
    """What every backend shares: :meth:`solve` refuses inconsistent bounds, calls ``_solve``
    (which sets ``status`` and returns ``x`` or ``None``), and checks the point it returns."""

    name = ""
    summary = ""
    status = "solved"

    def solve(self, H, g, C, lo, hi, key=None):
        """``argmin 1/2 x^T H x + g^T x`` s.t. ``lo <= C x <= hi``, or ``None`` (see ``status``); ``key``
        names the problem for backends that warm-start per problem. A point that is not finite or
        leaves a row's bounds by more than :data:`ACCEPTED_EXCESS` ``(1 + |bound|)`` is not trusted:
        status ``"inaccurate"``, ``None``, and no warm start from it."""
        if inconsistent_bounds(lo, hi):
            self.status = "inconsistent bounds"
            return None
        x = self._solve(H, g, C, lo, hi, key)
        if x is None:
            return None
        value = C @ x
        if not np.isfinite(x).all() or (value < lo - ACCEPTED_EXCESS * (1 + np.abs(lo))).any() or \
                (value > hi + ACCEPTED_EXCESS * (1 + np.abs(hi))).any():
            self.status = "inaccurate"
            self._forget(key)
            return None
        return x

    def _forget(self, key) -> None:
        """Drop what the backend keeps of problem ``key`` for its next solve (a refused point is no warm start)."""


#: chosen when qpwbc is imported, before qpsolvers (which imports proxsuite) can choose for it
PROXQP, PORTABLE_PROXSUITE = import_portable_proxsuite()


class ProxsuiteBackend(Backend):
    """proxsuite's dense ProxQP called directly: one solver object per problem shape, warm-started
    from its last result, the portable build (see :func:`import_portable_proxsuite`).

    Its work is capped (``max_iter`` outer times ``max_iter_in`` inner iterations): on the
    degenerate levels of a saturated robot (a rank-3 Hessian in 23 dimensions, bounds active at
    the start) ProxQP otherwise spends seconds (measured: 9-19 s for one solve).
    """

    name = "proxsuite"
    MAX_ITER, MAX_ITER_IN = 30, 10
    summary = f"proxsuite's dense ProxQP called directly: warm-started per level, capped at {MAX_ITER} x {MAX_ITER_IN} iterations"

    def __init__(self, eps_abs: float = 1e-9, max_iter: int = MAX_ITER, max_iter_in: int = MAX_ITER_IN):
        self._proxqp = PROXQP
        if not PORTABLE_PROXSUITE:
            warnings.warn("proxsuite was imported before qpwbc and chose a vectorised build whose results depend "
                          "on memory alignment: runs are not bit-reproducible (import qpwbc first)", RuntimeWarning,
                          stacklevel=3)
        self._solvers = {}
        self.eps_abs, self.max_iter, self.max_iter_in = eps_abs, max_iter, max_iter_in

    def _solve(self, H, g, C, lo, hi, key):
        proxqp = self._proxqp
        shape = (key, H.shape[0], C.shape[0])
        qp = self._solvers.get(shape)
        if qp is None:
            qp = proxqp.dense.QP(H.shape[0], 0, C.shape[0])
            qp.settings.eps_abs, qp.settings.eps_rel = self.eps_abs, 0.0
            qp.settings.max_iter, qp.settings.max_iter_in = self.max_iter, self.max_iter_in
            # the default 1e-4 declares feasible but ill-conditioned levels infeasible
            qp.settings.eps_primal_inf = qp.settings.eps_dual_inf = 1e-10
            qp.settings.verbose = False
            qp.init(H, g, None, None, C, lo, hi)
            qp.solve()
            # warm-start only once there is a previous result (proxsuite crashes otherwise)
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self._solvers[shape] = qp
        else:
            qp.update(H, g, None, None, C, lo, hi)
            qp.solve()
        outcome = qp.results.info.status
        statuses = proxqp.QPSolverOutput
        self.status = {statuses.PROXQP_SOLVED: "solved", statuses.PROXQP_MAX_ITER_REACHED: "capped",
                       statuses.PROXQP_PRIMAL_INFEASIBLE: "infeasible"}.get(outcome, "failed")
        if self.status != "solved":
            del self._solvers[shape]   # do not warm-start the next step from a failure
            return None
        return qp.results.x.copy()

    def _forget(self, key) -> None:
        for shape in [shape for shape in self._solvers if shape[0] == key]:
            del self._solvers[shape]


class OsqpBackend(Backend):
    """OSQP (ADMM, sparse) called directly, tolerances 1e-9, at most ``max_iter`` iterations.

    A first-order method: on the ill-conditioned levels of a saturated robot it does not reach
    1e-9 in any reasonable number of iterations (uncapped, 1.4 s a control step was measured),
    so the cap (about 30 ms of work on Talos) hands such levels to the fallback.
    """

    name = "osqp"
    MAX_ITER = 4000
    summary = f"OSQP (ADMM) called directly, capped at {MAX_ITER} iterations"

    def __init__(self, eps: float = 1e-9, max_iter: int = MAX_ITER):
        import osqp
        from scipy import sparse

        self._osqp, self._sparse, self.eps, self.max_iter = osqp, sparse, eps, max_iter

    def _solve(self, H, g, C, lo, hi, key):
        sparse, statuses = self._sparse, self._osqp.SolverStatus
        if C.shape[0] == 0:  # OSQP needs at least one constraint row
            C, lo, hi = np.zeros((1, H.shape[0])), np.array([-np.inf]), np.array([np.inf])
        solver = self._osqp.OSQP()
        try:
            solver.setup(sparse.csc_matrix(np.triu(H)), g, sparse.csc_matrix(C), lo, hi, verbose=False,
                         eps_abs=self.eps, eps_rel=self.eps, polishing=False, max_iter=self.max_iter)
            result = solver.solve(raise_error=False)   # a status, not an exception (the default will change)
        except (ValueError, self._osqp.OSQPException):   # OSQP raises on data it rejects
            self.status = "failed"
            return None
        outcome = result.info.status_val
        solved = outcome in (statuses.OSQP_SOLVED, statuses.OSQP_SOLVED_INACCURATE) and result.x is not None
        self.status = ("solved" if solved else "capped" if outcome == statuses.OSQP_MAX_ITER_REACHED
                       else "infeasible" if outcome == statuses.OSQP_PRIMAL_INFEASIBLE else "failed")
        return np.asarray(result.x, dtype=float) if solved else None


class DaqpBackend(Backend):
    """DAQP (a dual active-set method, dense) called directly, at most ``iter_limit`` active-set changes.

    Exact on the active set it ends with, and the cascade's fallback for the other backends.
    """

    name = "daqp"
    ITER_LIMIT = 2000
    summary = f"DAQP (dual active set) called directly, capped at {ITER_LIMIT} iterations; the cascade's fallback"
    #: DAQP's exit flags: 1 optimal, 2 soft optimal, -1 infeasible, -4 iteration limit (others: failures)
    STATUSES = {1: "solved", 2: "solved", -1: "infeasible", -4: "capped"}

    def __init__(self, iter_limit: int = ITER_LIMIT):
        import daqp

        self._daqp, self.iter_limit = daqp, iter_limit

    def _solve(self, H, g, C, lo, hi, key):
        # DAQP reads infinite bounds as unbounded only up to its own 1e30
        x, _, exitflag, _ = self._daqp.solve(np.ascontiguousarray(H), np.ascontiguousarray(g),
                                             np.ascontiguousarray(C), np.minimum(hi, 1e30), np.maximum(lo, -1e30),
                                             np.zeros(C.shape[0], dtype=np.intc), iter_limit=self.iter_limit)
        self.status = self.STATUSES.get(exitflag, "failed")
        return np.array(x, dtype=float) if self.status == "solved" else None


class QpsolversBackend(Backend):
    """Any other solver name ``qpsolvers`` knows (``proxqp``, ``quadprog``, ``clarabel``, ...), at tight
    tolerances and, where qpsolvers lets us set it, an iteration cap.

    ``proxqp`` is proxsuite through qpsolvers: a fresh solver at every call (no warm start), the
    build proxsuite chose; the ``proxsuite`` backend is the one to use, ``proxqp`` is there to
    compare against it.
    """

    #: qpsolvers' defaults stop iterative solvers around 1e-5; these match the direct backends
    SETTINGS = {"proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0, "max_iter": 300},
                "clarabel": {"tol_gap_abs": 1e-10, "tol_feas": 1e-10, "max_iter": 200},
                "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 20000},
                "piqp": {"max_iter": 250}, "cvxopt": {"maxiters": 100}, "ecos": {"max_iters": 100},
                "qpalm": {"maxiter": 10000}}

    def __init__(self, name: str):
        import qpsolvers

        if name not in qpsolvers.available_solvers:
            raise QpwbcError(f"QP solver '{name}' is not installed; available: {', '.join(available_solvers())}",
                             "solver")
        self._qpsolvers, self.name = qpsolvers, name

    def _solve(self, H, g, C, lo, hi, key):
        upper, lower = np.isfinite(hi), np.isfinite(lo)
        G = np.vstack([C[upper], -C[lower]])
        h = np.concatenate([hi[upper], -lo[lower]])
        try:
            x = self._qpsolvers.solve_qp(H, g, G if h.size else None, h if h.size else None, solver=self.name,
                                         **self.SETTINGS.get(self.name, {}))
        except Exception:   # noqa: BLE001 - a third-party solver's failure is a failed solve, reported by status
            x = None
        self.status = "solved" if x is not None else "failed"
        return None if x is None else np.asarray(x, dtype=float)


#: the backends called directly, by name, with what they are
DIRECT = {"proxsuite": ProxsuiteBackend, "osqp": OsqpBackend, "daqp": DaqpBackend}


def make_backend(solver: str):
    """The backend for ``solver``: ``proxsuite`` (default), ``osqp``, ``daqp``, or another qpsolvers name."""
    if not isinstance(solver, str) or not solver:
        raise QpwbcError(f"expected a solver name ({', '.join(available_solvers())}), got {solver!r}", "solver")
    backend = DIRECT.get(solver)
    return backend() if backend is not None else QpsolversBackend(solver)


def available_solvers() -> list[str]:
    """Every backend name :func:`make_backend` accepts on this machine, each once: the backends
    called directly (proxsuite, osqp, daqp), then every other solver qpsolvers has installed."""
    import qpsolvers

    return [*DIRECT, *[s for s in qpsolvers.available_solvers if s not in DIRECT]]


def describe_solver(name: str) -> str:
    """One line on what backend ``name`` is (for ``qpwbc profile`` and error messages)."""
    if name in DIRECT:
        return DIRECT[name].summary
    if name == "proxqp":
        return "proxsuite through qpsolvers: a fresh solver at every call, no warm start (compare with 'proxsuite')"
    return f"{name} through qpsolvers"
