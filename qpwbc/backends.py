"""QP backends behind one interface: ``solve(H, g, C, lo, hi)`` for

    minimise 1/2 x^T H x + g^T x   subject to   lo <= C x <= hi

returning ``x``, or ``None`` when the solver reports the problem infeasible or fails.
"""
from __future__ import annotations

import numpy as np

from .errors import QpwbcError


class ProxsuiteBackend:
    """proxsuite's dense ProxQP, one solver object per problem shape, warm-started from its last result.

    Its work is capped (``max_iter`` outer times ``max_iter_in`` inner iterations): on the
    degenerate levels of a saturated robot (a rank-3 Hessian in 23 dimensions, bounds active at
    the start) ProxQP otherwise spends seconds (measured: 9-19 s for one solve); a capped-out
    solve returns ``None`` and the cascade's active-set fallback (DAQP) takes over.
    """

    name = "proxsuite"

    def __init__(self, eps_abs: float = 1e-9, max_iter: int = 30, max_iter_in: int = 10):
        from proxsuite import proxqp

        self._proxqp, self._solvers = proxqp, {}
        self.eps_abs, self.max_iter, self.max_iter_in = eps_abs, max_iter, max_iter_in

    def solve(self, H, g, C, lo, hi, key=None):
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
        if qp.results.info.status != proxqp.QPSolverOutput.PROXQP_SOLVED:
            del self._solvers[shape]   # do not warm-start the next step from a failure
            return None
        return qp.results.x.copy()


class OsqpBackend:
    """OSQP (ADMM, sparse), tolerances 1e-9; looser than proxsuite (about 1e-5 relative on torques)."""

    name = "osqp"

    def __init__(self, eps: float = 1e-9):
        import osqp
        from scipy import sparse

        self._osqp, self._sparse, self.eps = osqp, sparse, eps

    def solve(self, H, g, C, lo, hi, key=None):
        sparse = self._sparse
        if C.shape[0] == 0:  # OSQP needs at least one constraint row
            C, lo, hi = np.zeros((1, H.shape[0])), np.array([-np.inf]), np.array([np.inf])
        solver = self._osqp.OSQP()
        solver.setup(sparse.csc_matrix(np.triu(H)), g, sparse.csc_matrix(C), lo, hi, verbose=False,
                     eps_abs=self.eps, eps_rel=self.eps, polishing=False, max_iter=200000)
        result = solver.solve()
        if result.info.status not in ("solved", "solved inaccurate") or result.x is None:
            return None
        return np.asarray(result.x, dtype=float)


class QpsolversBackend:
    """Any solver name ``qpsolvers`` knows (``daqp``, ``proxqp``, ``quadprog``, ...), at tight tolerances."""

    #: qpsolvers' defaults stop iterative solvers around 1e-5; these match the direct backends
    SETTINGS = {"proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0}, "clarabel": {"tol_gap_abs": 1e-10, "tol_feas": 1e-10},
                "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9}}

    def __init__(self, name: str):
        import qpsolvers

        if name not in qpsolvers.available_solvers:
            raise QpwbcError(f"QP solver '{name}' is not installed; available: "
                             f"proxsuite, osqp, {', '.join(qpsolvers.available_solvers)}", "solver")
        self._qpsolvers, self.name = qpsolvers, name

    def solve(self, H, g, C, lo, hi, key=None):
        upper, lower = np.isfinite(hi), np.isfinite(lo)
        G = np.vstack([C[upper], -C[lower]])
        h = np.concatenate([hi[upper], -lo[lower]])
        x = self._qpsolvers.solve_qp(H, g, G if h.size else None, h if h.size else None, solver=self.name,
                                     **self.SETTINGS.get(self.name, {}))
        return None if x is None else np.asarray(x, dtype=float)


def make_backend(solver: str):
    """The backend for ``solver``: ``proxsuite`` (default), ``osqp``, or a qpsolvers name."""
    if solver == "proxsuite":
        return ProxsuiteBackend()
    if solver == "osqp":
        return OsqpBackend()
    return QpsolversBackend(solver)


def available_solvers() -> list[str]:
    """Every backend name that :func:`make_backend` accepts on this machine: proxsuite and OSQP
    used directly, and every solver qpsolvers has installed (``proxqp`` is proxsuite through qpsolvers)."""
    import qpsolvers

    return ["proxsuite", "osqp", *[s for s in qpsolvers.available_solvers if s != "osqp"]]
