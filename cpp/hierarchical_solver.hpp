// Hierarchical (lexicographic) least squares with inequalities, solved by a primal active-set
// method level after level in the null space of the levels above (HCOD / LexLS in spirit).
//
// Variables x in R^n. Hard rows  lo <= G x <= hi  (G: m x n; rows may repeat; lo = hi allowed;
// +-inf allowed); some are `relaxable`.
//
//   level 0, least violation:  min 1/2 ||s||^2,  s_i = G_i x - clamp(G_i x, lo_i, hi_i) on the
//            relaxable rows, subject to the other rows holding exactly (x_start satisfies them).
//            Afterwards lo' = min(lo, G x0), hi' = max(hi, G x0): every lower level keeps
//            lo' <= G x <= hi' (a relaxed row keeps exactly its least violation).
//   level k = 1..p:  min ||A_k x - b_k||^2  subject to the bounds and to every higher level at
//            its optimum. ||A_k x - b_k||^2 is strictly convex in A_k x, so holding level k is
//            the equality A_k x = A_k x_k*; the bounds stay inequalities.
//
// Each level is solved in x = x_{k-1} + Z_{k-1} y (Z orthonormal; Z_0 spans the null space of the
// lo = hi rows and of the rows level 0 relaxed, which are held exactly from then on). The
// decomposition  A_k Z_{k-1} V = U [T 0; 0 0]  (LevelDecomposition; rank r by the relative pivot
// threshold rank_eps) gives Z_k = Z_{k-1} V_2 and turns the level into a least-distance problem in
// w = (e, f):  x = x_LS + Z_{k-1} V_1 T^-1 e + Z_k f,  objective ||e||^2,  x_LS the level's
// unconstrained minimum-norm solution (an identity level has T = I, V = I: no factorisation).
//
// A level whose unconstrained point x_LS keeps every row ends there, before any seed is tried.
// The first level whose x_LS breaks a row starts the unconstrained chain (when
// SolverSettings::unconstrained_chain allows it): it and every level below end at their x_LS
// untested (unless it is the last level or leaves nothing free; a damped level below ends the
// chain, since its point depends on where it starts). Each x_LS moves in the null
// space of the levels above, so the chain's last point lies in every level's set of unconstrained
// optima; if it keeps every row, it is the hierarchy's solution: each level's optimum within the rows is then its unconstrained one, and the
// point is the unique one under a strictly convex last level (the cascade's), else the minimum-norm
// one of the levels without rows. Otherwise those levels are solved again from the state saved at
// the chain's start, exactly as without it, with the decompositions the chain made: they depend on
// A_k and the null spaces Z_k only, never on the points. (A level's x_LS often breaks a row that the
// levels below take back inside: on a robot standing on one foot, the minimum-norm step of the
// centre-of-mass level alone takes the contact force out of its friction or centre-of-pressure rows,
// and the lower levels bring it back. The chain spares those levels their active-set iterations.)
// A level solved with its rows runs a primal active-set method started from the feasible x_{k-1}:
// the working rows in w coordinates are kept as an updated QR (WorkingSetQr: a Householder append,
// Givens removal); the equality-constrained step is minimum-norm, so a full-rank level needs no
// other factorisation. Each step lies in the null space of the held rows (dw = Q2 u: the held rows
// keep the values they have, so an ill-conditioned working set does not turn the rounding of the
// point into a jump; only seeds and the canonical point put them on their bounds through R^-T).
// Blocking rows enter by the ratio test (ties to the lowest row; a step that a row on its bound
// blocks at once, common at the degenerate vertices of hard states, is found among the rows on a
// bound alone, and at a vertex the null step after it is not taken), rows whose multiplier has the
// wrong sign leave (Bland's rule after repeated zero steps), rows dependent on the working set never
// enter (a step that keeps the held rows moves them by rounding only), and a held row with a zero
// multiplier leaves when the point without it stays feasible (the level's optimum does not need it).
// A row that left by its multiplier and that the next step moves straight back out had a multiplier
// of rounding size (a level met exactly: the step is then the minimum-norm move of the free
// directions): it is held again and pinned, it may not leave by its multiplier until the point moves.
//
// Each row of G is projected into the current coordinates once per level (coordinates_row), and a
// fill keeps the working rows it holds again factorised (those it no longer holds leave by Givens
// rotations; new rows are appended): the warm seed on the cold seed's fill, the refill with the
// active rows after a failed cold seed, the canonical point on the kept cold-seed fill, and level
// 0's later start rounds; a repair pass of the canonical point appends its row. Only
// fills whose working set is a function of the level's inputs, or whose point the canonical point
// recomputes, do so.
//
// Warm start: a level first tries the previous call's working set at that level together with the
// rows the level above held (for the first level: the rows level 0 held, and the relaxable rows it
// left on a bound); if that point is not feasible it starts exactly as a cold call would. (Level 0
// corrects its start instead: see below.) The rows the level above held are factorised first and
// that fill is kept, so the cold start after a failed warm seed costs a copy, not a refactorisation.
// Determinism: the level's final point is recomputed from its final working set in canonical order
// (the rows of the level above it still holds, in their order, then the others ascending) with a
// factorisation that depends on that set and the call's inputs only: the kept fill of the level
// above's rows, less those the set no longer holds (removed by Givens rotations), then the rest
// appended (one step of iterative refinement; a row that this point pushes past a bound it touches
// is held too), minimum-norm in the directions the level leaves free. So equal inputs give bit-identical x
// whatever the solver solved before, as long as each level's optimal working set is unique (with
// many weakly active rows, two paths can stop at two equally optimal working sets, and x then
// agrees to rounding only).
//
// Level 0 is a primal method on the piecewise-quadratic ||s(x)||^2: its objective rows are the
// relaxable rows outside their bounds (rows enter and leave at the breakpoints of the ratio test),
// its working rows the non-relaxable rows at a bound, and a relaxable row that the step moves
// straight back across the breakpoint it just crossed: the least violation has it exactly on its
// bound (||s||^2 is C^1 there), so it is held there and pinned like a row that left by rounding; a
// held relaxable row leaves by either sign of its multiplier, inwards or to be relaxed. Its steps
// start in bulk: ||s||^2 along a step is convex, piecewise quadratic, with a continuous piecewise-
// linear slope, so the step goes straight to its minimiser on the line, across every breakpoint
// before it (the first non-relaxable row it meets still blocks it). Once a row crosses back over the
// bound it crossed at the bulk step before, the path zigzags about a kink where the least violation
// may hold a row exactly on its bound, and level 0 walks from there on, one breakpoint a step.
// (On random hard Talos states the bulk steps save a quarter to a third of level 0's iterations.)
// Level 0 starts from a guess of its final sets: the previous call's (warm start) or none, and the
// rows x_start violates relaxed. The guess's optimum is the start point if it keeps every
// non-relaxable row (its relaxed rows are then the ones it violates); otherwise the guess is
// corrected for a few rounds, the non-relaxable rows that point breaks held too (in the first two
// rounds, the held rows with a wrong multiplier let go), the relaxable rows it moves across a bound
// relaxed or no longer. A guess that never keeps the non-relaxable rows leaves the cold start:
// x_start, nothing held. (On random hard Talos states this takes out 6-36 % of level 0's median
// iterations: the torque rows its steps would otherwise meet one at a time.)
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <utility>
#include <vector>

#include "complete_orthogonal.hpp"
#include "level_decomposition.hpp"
#include "singularity_robust.hpp"
#include "stopwatch.hpp"
#include "working_set.hpp"

namespace qpwbc {

using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using ConstRowMatrixRef = Eigen::Ref<const RowMatrixXd>;
using ConstBoolArrayRef = Eigen::Ref<const Eigen::Array<bool, Eigen::Dynamic, 1>>;
using ConstVectorXdRef = Eigen::Ref<const Eigen::VectorXd>;

/// Every tolerance and limit of the solver.
struct SolverSettings {
  /// a level's rank: QR pivots |R_ii| <= rank_eps |R_00| count as zero
  double rank_eps = 1e-7;
  /// ... and so do pivots <= rank_floor * (largest row norm of A_k): a level lying in the row span
  /// of the levels above (A_k Z_{k-1} is then rounding noise) has rank 0
  double rank_floor = 1e-12;
  /// ... and so do pivots <= rank_absolute, in the level's own units: a level whose matrix is
  /// rounding noise throughout (a CoM task on a free-floating robot, J_com Sbar = 0) has rank 0
  double rank_absolute = 1e-12;
  /// a row of x_start is violated when it leaves [lo, hi] by more than feasibility_tol (1 + |bound|)
  double feasibility_tol = 1e-9;
  /// a working row leaves when its multiplier has the wrong sign by more than dual_tol, relative
  /// (lambda_j ||E_j|| over the level's gradient scale, the larger of ||gradient|| and its start value)
  double dual_tol = 1e-12;
  /// a row is dependent on the working set when its part orthogonal to the working rows (in the
  /// current null-space coordinates) is at most dependence_eps times the norm of the row before
  /// the projection (||G_j||, in the metric of the level): a row that the levels above fix is
  /// dependent even though its projection, rounding, points anywhere
  double dependence_eps = 1e-12;
  /// active-set iterations (solves of an equality-constrained least squares) over all levels of one call
  int max_iterations = 400;
  /// start each level from its working set of the previous call
  bool warm_start = true;
  /// try the unconstrained chain (header) from the first level whose x_LS breaks a row. It pays where
  /// the levels below take such a row back inside (a contact force that the centre-of-mass level's
  /// step takes out of its cone); where they do not (a joint limit the tasks keep pushing against, a
  /// hard state) it fails and costs its levels' x_LS. unconstrained_only tries it whatever this says.
  bool unconstrained_chain = true;
  /// stop, with status `constrained`, where a row would first have to be held or relaxed (a start
  /// outside a relaxable row, an equality row, a level that would hold a row, an unconstrained chain
  /// whose last point breaks one): a call that ends `ok` solved the hierarchy as if it had no rows,
  /// every level at its unconstrained point, and that point keeps every row
  bool unconstrained_only = false;
};

/// lo <= G x <= hi, a view of the caller's arrays (m rows). Relaxable rows may be violated (level 0).
struct Bounds {
  ConstRowMatrixRef G;
  ConstVectorXdRef lo;
  ConstVectorXdRef hi;
  ConstBoolArrayRef relaxable;
};

/// min ||A x - b||^2, a view of the caller's arrays; `identity` means A = I_n (A is not read).
/// `band` > 0 damps the level where its spectrum enters the band (singularity_robust.hpp): in the
/// level's range it solves  min ||A x - b||^2 + lambda^2 ||x - x_{k-1}||^2  instead, and the levels
/// below still hold A x at the level's (damped) optimum.
struct Level {
  ConstRowMatrixRef A;
  ConstVectorXdRef b;
  bool identity = false;
  double band = 0.0;
};

/// ok: every level finished; capped: the iteration cap stopped the call; constrained: a row had to be
/// held or relaxed under SolverSettings::unconstrained_only (x is then not a solution)
enum class SolveStatus { ok, capped, constrained };

/// What one level of one call did.
struct LevelSolution {
  /// rank of A_k Z_{k-1} (level 0: n minus the rank of the held equalities)
  int rank = 0;
  /// dimension of the null space the levels above left, d (the columns of A_k Z_{k-1})
  int available = 0;
  /// the traces of T^T T and its inverse over the rank kept (singularity_robust.hpp), and the
  /// damping lambda^2 the level's band gave (0 outside it)
  LevelSpectrum spectrum;
  double damping = 0.0;
  /// smallest kept QR pivot |R_ii| (a singular-value estimate) and its ratio to the largest
  double sigma_min = 0.0;
  double sigma_ratio = 0.0;
  /// ||A_k x - b_k|| at the returned x (level 0: ||s||, the least violation)
  double residual = 0.0;
  /// rows of G held at a bound by the level's final working set, ascending
  std::vector<int> active;
  /// active-set iterations spent in this level
  int iterations = 0;
  /// an inequality made the level worse than its least squares in the null space of the levels
  /// above and of the lo = hi rows (level 0: a row was relaxed)
  bool limited = false;
  /// the iteration cap stopped the solver in this level
  bool capped = false;
  /// the level reached its optimum
  bool finished = false;
  /// time spent in the level [us] (level 0 includes the preparation of the bounds)
  double time_us = 0.0;

  /// Back to a level not yet solved (`active` keeps its capacity).
  void clear();
};

/// The result of one call; it lives in the solver and is overwritten by the next call.
struct Solution {
  Eigen::VectorXd x;
  SolveStatus status = SolveStatus::ok;
  /// the level the cap stopped (0 = least violation, k = the k-th given level), -1 if none
  int capped_level = -1;
  /// levels[0]: least violation; levels[k]: the k-th given level
  std::vector<LevelSolution> levels;
  /// the least violation G_i x0 - clamp(G_i x0, lo_i, hi_i) on relaxable rows (x0: the point after
  /// level 0, whose violation every lower level keeps), 0 elsewhere and when nothing was relaxed
  Eigen::VectorXd relaxation;
  /// active-set iterations over all levels
  int iterations = 0;
};

class HierarchicalSolver {
 public:
  /// A solver for n variables; workspaces sized for `max_rows` hard rows and level rows up front
  /// (they grow if a call needs more, and never shrink).
  explicit HierarchicalSolver(int n, int max_rows = 0, const SolverSettings& settings = SolverSettings());

  /// Solve the hierarchy for `levels` under `bounds`, starting from x_start (which must satisfy the
  /// non-relaxable rows). The reference stays valid until the next call.
  /// Throws std::invalid_argument on inconsistent shapes, NaN/inf data, lo > hi, or an x_start
  /// that violates a non-relaxable row by more than feasibility_tol.
  const Solution& solve(const std::vector<Level>& levels, const Bounds& bounds, const ConstVectorXdRef& x_start);

  /// Size every workspace for calls with up to `rows` hard rows and `levels` levels of up to
  /// `level_rows` rows: such calls then allocate nothing (a call sizes what it needs otherwise).
  void reserve_for(int rows, int level_rows, int levels);

  /// Forget the working sets of the previous call (the next call starts cold).
  void reset();

  int n() const { return n_; }
  SolverSettings& settings() { return settings_; }
  const SolverSettings& settings() const { return settings_; }
  const Solution& solution() const { return solution_; }

 private:
  enum RowKind : std::uint8_t { kFree = 0, kInequality = 1, kEquality = 2 };
  struct Held {  // a working row: its index and the bound it sits on (+1 hi, -1 lo)
    int row;
    int side;
  };
  struct Change {  // a row that changed state at the last iteration, and where the next step should move it
    int row = -1;
    int side = 0;          // the bound it sits on (+1 hi, -1 lo)
    int dir = 0;           // sign of side * G_j dx that the change expects: -1 into the bounds, +1 out (relaxed)
    bool was_held = false; // it left the working set (the point is the optimum of the set with it)
  };
  struct Crossing {  // where a relaxable row meets a bound along a least-violation step
    double alpha;
    int row;
    int side;   // the bound (+1 hi, -1 lo)
    int enter;  // +1: the row leaves its bounds there (joins the objective), -1: it comes back inside
  };
  struct Blocking {  // the ratio test's choice: the first row a step meets, and how far the step goes
    int row = -1;
    double alpha = 1.0;
    int side = 0;  // the bound it meets (+1 hi, -1 lo)
    /// Row j meets its bound `s` at step `a` (rows offered in ascending order): it blocks if it comes
    /// first, a tie within kTie keeps the lower row, and a near-tie shortens the step.
    void offer(int j, double a, int s);
  };
  struct NullSpace {  // Z: identity, or columns [offset, offset + cols) of *basis
    bool identity = true;
    const Eigen::MatrixXd* basis = nullptr;
    int offset = 0, cols = 0;
  };
  /// What a level's decomposition leaves: a function of A_k and Z_{k-1} only, and Z_{k-1} of the
  /// levels above only (never of their points), so a level solved again after a failed unconstrained
  /// chain reuses it (see solve). Its Zt = Z_{k-1} V = [Z_{k-1} V_1 | Z_k] (n x d) is in zt_.
  struct LevelFactors {
    int level = -1;         // the level whose factors these are in this call, -1 if none
    bool identity = false;  // A = I: T = I, V = I, no factorisation
    bool damped = false;    // in the band: T_lambda = L^T replaces T
    int rank = 0;           // r; 0: the level moves nothing
    double sigma_min = 0.0, sigma_ratio = 0.0;  // the report's (LevelSolution), copied on each use
    LevelSpectrum spectrum;
    double damping = 0.0;   // lambda^2
    LevelDecomposition cod; // C = A_k Z_{k-1},  C V = U [T 0; 0 0]
    Eigen::MatrixXd triangular, damped_factor;  // damped only: T, and L with T^T T + lambda^2 I = L L^T
    NullSpace view, next;   // the level's coordinates Zt, and Z_k (the next level's Z)
  };
  /// The unconstrained chain (see solve): from the first level whose unconstrained point x_LS
  /// breaks a row, every level ends at its x_LS untested; if the last point keeps every row, it is
  /// the hierarchy's optimum, otherwise the levels from there are solved again from what was saved.
  struct UnconstrainedChain {
    bool allowed = true;    // false while the levels are solved again
    int from = -1;          // the level it started at, -1 if none
    bool broken = false;    // the iteration cap met the chain: the levels are solved again
    std::vector<int> rows;  // the rows level `from`'s x_LS breaks: the last point is tested on them first
    // the state at level `from`'s start, and its x_LS test (not repeated when the level is solved again)
    NullSpace z;
    int iterations_left = 0;
    Eigen::VectorXd x, gx;
    std::vector<Held> seed;  // previous_level_
    bool within_slack = false;
    int again = -1;         // the level being solved again first, -1 if none
  };

  /// Workspaces for `rows` bounds and `levels` levels of up to `level_rows` rows (grow only); a call
  /// within what an earlier one reserved returns at once (the usual call: the shapes of a controller
  /// stay the same from step to step).
  void reserve(int rows, int level_rows, int levels);
  /// unconstrained_only met a row it would have to hold or relax: status `constrained`; false (the
  /// call stops)
  bool stop_constrained();
  /// solution_.levels gets `count` reports, taken first from those a smaller call let go (spare_levels_)
  void shape_levels(int count);
  void prepare(const Bounds& bounds, const ConstVectorXdRef& x_start);
  void equality_null_space(const Bounds& bounds, bool relaxable_too);
  bool least_violation(const Bounds& bounds);
  bool solve_level(int k, const Level& level, const Bounds& bounds);
  void finish(const std::vector<Level>& levels);

  // level helpers (valid during solve_level)
  /// The level's factors (LevelFactors) at Z_{k-1} = z_cur_.
  void decompose(const Level& level, LevelFactors& factors, Eigen::MatrixXd& zt);
  /// Level k's factors, and their rank, pivots and spectrum in its report: those kept from earlier
  /// in the call, or decomposed now (into the chain's own slot k while the chain runs, else into
  /// the slot of the levels solved in turn, with the Zt buffer the level above's Z is not in).
  const LevelFactors& factors_of(int k, const Level& level, LevelSolution& report);
  /// The level's spectrum and, with band > 0, its damping: T_lambda = L^T replaces T (decompose).
  void damp(double band, LevelFactors& factors);
  /// The chain began at level `chain_.from`: its last point is the optimum if it keeps every row,
  /// otherwise those levels are solved again, as if it had not been tried.
  void end_unconstrained_chain(const std::vector<Level>& levels, const Bounds& bounds, Stopwatch& watch);
  /// out = E_j, row j of G in the current level's w coordinates
  void level_row(const Bounds& bounds, int j, Eigen::Ref<Eigen::VectorXd> out);
  void level_point(const Eigen::Ref<const Eigen::VectorXd>& w, Eigen::Ref<Eigen::VectorXd> x);
  void level_direction(const Eigen::Ref<const Eigen::VectorXd>& dw, Eigen::Ref<Eigen::VectorXd> dx);
  /// w <- the working set's optimum with every held row at its bound (seeds, the canonical point)
  void level_eqp(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> w);
  /// w <- the working set's optimum through the point w: the held rows keep their values E_W w, so
  /// the step w* - w lies in the null space of the held rows (the active-set iterations)
  void level_eqp_through(Eigen::Ref<Eigen::VectorXd> w);
  /// w (the particular point of the held rows) <- the minimum-norm minimiser of ||e|| = ||w_{1..r}||
  /// on the held rows' values E_W w
  void level_minimise(Eigen::Ref<Eigen::VectorXd> w);
  /// level_minimise's case e = 0: the held rows met in the directions the level leaves free (with
  /// fewer held rows than the level's rank); false, w unchanged, if those directions do not meet them well
  bool level_meets_held_rows_freely(Eigen::Ref<Eigen::VectorXd> w);
  void refine(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> w, Eigen::Ref<Eigen::VectorXd> x);
  /// fill_working_set afresh (Q = I): the factorisation depends on `rows` only
  bool build_working_set(const Bounds& bounds, const std::vector<Held>& rows, bool only_active);
  /// The working set of level 0 or of the current level (the current coordinates) from `rows`, each
  /// held row independent of those before it; false if none is held. With `keep_held_rows`, the
  /// working rows that `rows` holds too stay factorised, in their order, the others are removed, and
  /// the rows not held yet are appended in the order of `rows`; only for a working set that is a
  /// function of the level's inputs, or whose point the canonical point recomputes, since the
  /// factorisation differs from a fresh fill's by rounding.
  bool fill_working_set(const Bounds& bounds, const std::vector<Held>& rows, bool only_active, bool keep_held_rows);

  /// Row j of G in the current coordinates: level_row, or lv_row in level 0; computed once per level.
  Eigen::Ref<const Eigen::VectorXd> coordinates_row(const Bounds& bounds, int j);
  /// The coordinates changed (level 0's Z, or a level's w): every cached row is stale.
  void new_coordinates(bool least_violation);

  // least-violation helpers
  /// out = Z^T G_j^T, row j of G in level 0's null-space coordinates
  void lv_row(const Bounds& bounds, int j, Eigen::Ref<Eigen::VectorXd> out);
  /// y <- level 0's working-set optimum, held rows at their bounds / through the point y (as level_eqp*)
  void lv_eqp(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> y);
  void lv_eqp_through(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> y);
  void lv_minimise(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> y);
  /// t_i = bound_i - G_i x_start for the objective rows V, in their order
  void lv_targets(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> t) const;
  /// rows_buffer_ <- G_V Z, the objective rows in level 0's coordinates, in their order
  void lv_gather_rows(const Bounds& bounds);
  /// The versions of level 0's working set and objective rows that a factorisation was made for
  struct LvFactorisation {
    std::uint64_t working_set = 0, objective = 0;
    bool valid = false;
  };
  /// `sets` are the working set's and the objective's as they are now
  bool lv_current(const LvFactorisation& sets) const;
  /// y is the optimum lv_minimise factorised last, for the sets as they are
  bool lv_at_factorised_optimum(const Eigen::Ref<const Eigen::VectorXd>& y) const;
  /// y <- the optimum once the row dropped at the factorised optimum y leaves the working set, from
  /// that factorisation (see the definition); false, y unchanged, where lv_minimise must decide
  bool lv_extend_after_drop(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> y);
  void lv_initial_objective(const Bounds& bounds);
  /// A relaxable row h joins the objective rows V (violated beyond its bound h.side) / leaves them.
  void lv_enter_objective(const Held& h);
  void lv_leave_objective(int j);
  bool lv_consistent(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx, double slack) const;
  /// A non-relaxable row that is not held leaves its bounds at G x = gx.
  bool lv_breaks_hard_row(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx) const;
  /// lambda_ <- mu_i = side_i lambda_i ||E_i|| / (gradient scale), the held rows' multipliers at G x = gx
  /// for the objective rows V (>= 0 at the optimum: a hard row with mu < 0 should
  /// leave); false if no row is held, no row is relaxed or the gradient is zero.
  bool lv_held_multipliers(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx);
  /// Corrects the start's sets by the rows its point G x = gx breaks (see least_violation), and with
  /// `release` lets go the held rows whose multiplier has the wrong sign: false if none changed.
  bool lv_correct_start(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx, bool release);
  /// The minimiser on [0, alpha_max] of ||s||^2 along the step (G dx = gd from G x = gx), and in
  /// crossings_ the first `crossed` breakpoints before it, in order (see least_violation).
  double lv_line_search(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx,
                        const Eigen::Ref<const Eigen::VectorXd>& gd, double dx_norm, double alpha_max, int& crossed);
  /// The objective rows after crossing the first `crossed` of crossings_; false if a row crossed back
  /// over the bound it crossed at the previous bulk step (the path zigzags about a kink).
  bool lv_cross(int crossed);
  void remove_held(int position);
  /// sorted_ <- the level's final working set in canonical order (the seed fill's rows it holds, in
  /// that order, then the others ascending); returns how many come from the seed.
  std::size_t canonical_order(const Bounds& bounds);
  /// The working set is the level's seed fill (held_ and ws_ just filled afresh): keep it.
  void save_seed_fill();
  /// The working set becomes the saved seed fill again, bit for bit.
  void restore_seed_fill();
  /// Appends row h (v: its row in the working set's coordinates) unless it is dependent on the held
  /// rows (dependence_eps); false then.
  bool hold(const Held& h, const Eigen::Ref<const Eigen::VectorXd>& v);
  /// The row of `change`, which the step dx moves straight back (see pin_at_bound), or -1.
  int moved_back(const Change& change, const Eigen::Ref<const Eigen::VectorXd>& gd, double dx_norm) const;
  /// Whether the step moves the row of `change` straight back (g: its G_j dx); see moved_back.
  bool moves_back(const Change& change, double g, double dx_norm) const;
  /// Holds the row of `change` at its bound and pins it: it may not leave by its multiplier until
  /// the point moves. False if it is dependent on the held rows.
  bool pin_at_bound(const Change& change, const Eigen::Ref<const Eigen::VectorXd>& v);
  /// The point moved: every row may leave by its multiplier again (and the rows on a bound there
  /// are no longer known, see zero_step_row).
  void unpin();
  /// The row a level's step dx (from the point gx_) meets at once, within a step of kTie, as
  /// ratio_test would choose it, found among the rows on a bound at the point only: G_j dx for
  /// those rows instead of G dx for all. -1 if no row blocks that soon, if any row could make
  /// ratio_test choose otherwise (a row off its bounds that moves fast enough, a compared step in
  /// [kTie, 3 kTie], where ties and near-ties would decide), or if the row that just left moves
  /// back (`last`, see moved_back): the full ratio test decides then. Degenerate vertices make
  /// most steps of hard states such zero steps. Valid in solve_level only (each level resets it).
  int zero_step_row(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& dx, double dx_norm,
                    const Change& last, int& side);
  int canonical_row(const Bounds& bounds, int j) const;

  // shared
  double bound_of(int j, int side) const { return side > 0 ? hi_[j] : lo_[j]; }
  bool feasible(const Eigen::Ref<const Eigen::VectorXd>& gx, double slack) const;
  /// Some row, whatever its kind or state, lies beyond lo - slack scale_of(lo) or hi + slack scale_of(hi)
  /// at G x = gx (one vectorised pass: the fast path of feasible and most_violated).
  bool any_outside(const Eigen::Ref<const Eigen::VectorXd>& gx, double slack) const;
  /// lo_scale_, hi_scale_ from the working bounds.
  void bound_scales();
  Held most_violated(const Eigen::Ref<const Eigen::VectorXd>& gx) const;  // {-1, 0} if none beyond the slack
  /// The step (alpha >= 0, in units of dx) at which row j, at G_j x = gx_j and moving by gd_j = G_j dx,
  /// meets the finite bound it moves towards (side); false if it does not move (kMoving) or that bound is infinite.
  bool step_to_bound(int j, double gx_j, double gd_j, double dx_norm, double& alpha, int& side) const;
  /// The bound row j sits on at G_j x = g, within kActiveTol max(1, |bound|): +1 hi, -1 lo, 0 neither.
  int bound_at(int j, double g) const;
  /// The first row the step meets (ties to the lowest) and its step length alpha <= 1; with
  /// `hard_only`, among the rows its bounds may not relax.
  int ratio_test(const Eigen::Ref<const Eigen::VectorXd>& gx, const Eigen::Ref<const Eigen::VectorXd>& gd, double dx_norm,
                 double& alpha, int& side, const Bounds* hard_only = nullptr) const;
  Eigen::Ref<const Eigen::MatrixXd> z_block(const NullSpace& z) const;

  int n_;
  SolverSettings settings_;
  Solution solution_;

  // per call
  int m_ = 0;               // hard rows
  int iterations_left_ = 0;
  int degenerate_steps_ = 0;           // consecutive zero steps (Bland's rule from kDegenerateSteps on)
  bool violated_ = false;              // x_start violates a relaxable row
  Eigen::VectorXd lo_, hi_;            // working bounds (widened to the start point, then relaxed)
  Eigen::VectorXd lo_scale_, hi_scale_;  // scale_of each working bound, 1 for an infinite one (slack * scale stays finite)
  Eigen::VectorXd row_norm_;           // ||G_j||
  Eigen::VectorXd gx_, gd_, gtmp_;     // G x, G dx, scratch (m)
  std::vector<std::uint8_t> kind_;     // RowKind per row
  std::vector<int> position_;          // position in the working set, -1 if not held
  std::vector<std::uint8_t> skip_;     // rows excluded from one ratio test (numerically dependent)
  std::vector<std::uint8_t> pinned_;   // held rows that may not leave by their multiplier (pin_at_bound)
  int pins_ = 0;                       // rows pinned since the point last moved
  std::vector<int> at_bound_;          // zero_step_row: the rows on a bound at the point, ascending
  double off_bound_ = 0.0;             // ... and min over the other rows of (distance to a bound) / ||G_j||
  bool at_bound_known_ = false;        // ... computed since the point last moved
  double row_scale_ = 1.0;             // a bound of ||v|| / ||G_j|| for the current coordinates (see hold)
  Change last_;                        // the row that changed state before this step, if any
  std::vector<std::uint8_t> weak_tried_;  // rows with a zero multiplier already tried out of this level
  std::vector<int> equality_rows_;

  // null spaces: z0_ = Z_0 of the equalities (n x n), then each level's in its factors
  Eigen::MatrixXd z0_;
  NullSpace z_cur_;
  LevelDecomposition cod_;             // the equalities' rows
  // the levels' factors and Zt: factors_[0] and zt_[0] or zt_[1] for the levels solved in turn (a
  // level needs only the Z of the one above), factors_[k] and zt_[k + 1] for level k in the chain
  // (k > 1: the chain's first level is decomposed before it starts)
  std::vector<LevelFactors> factors_;
  std::vector<Eigen::MatrixXd> zt_;
  int factor_rows_ = 0;                // the rows each factors_[k].cod is reserved for
  struct Reserved {                    // what reserve() has reserved for, componentwise
    int rows = -1, level_rows = -1, levels = -1;
  } reserved_;
  const LevelFactors* lvl_ = nullptr;  // the current level's
  UnconstrainedChain chain_;
  LevelDecomposition cod_small_;       // the small least squares inside an equality-constrained step
  RowMatrixXd rows_buffer_;            // gathered rows (m x n)
  Eigen::MatrixXd tmp_matrix_;         // scratch (max(m, level rows) x n)

  // the current level (its factors in lvl_): x_LS, beta
  bool lvl_ls_within_slack_ = true;    // x_LS keeps every row to kBoundSlack (tested before the seeds)
  Eigen::MatrixXd tri_factor_;         // decompose's scratch: T, dense upper (n x n buffer)
  RowMatrixXd tri_inverse_;            // ... and T^-1 (n x n buffer)
  int lvl_dim_ = 0;
  Eigen::VectorXd x_, x_ls_, beta_, w_, w_star_, dw_, dx_, x_trial_, rhs_, u_, lambda_, grad_, c_, tmp_n_;
  // coordinates_row: column j holds row j in the coordinates numbered coordinates_ if row_stamp_[j] says so
  Eigen::MatrixXd row_cache_;          // n x m
  std::vector<std::uint64_t> row_stamp_;
  std::uint64_t coordinates_ = 0;
  int coordinates_dim_ = 0;            // their dimension (level 0: z_cur_.cols; a level: lvl_dim_)
  bool least_violation_ = false;       // the current coordinates are level 0's
  Eigen::VectorXd held_norm_;          // ||E_j|| per working position
  WorkingSetQr ws_;
  std::vector<Held> held_;             // working rows, in order of entry
  bool held_fresh_fill_ = false;       // held_ is one fill afresh (in the order given), unchanged since
  std::uint64_t held_coordinates_ = 0; // the coordinates (coordinates_) the working set's rows are in
  std::vector<Held> seed_, sorted_, previous_level_;
  std::vector<Held> final_rows_;       // canonical_order: the final working set, ascending
  // the level's seed (the rows the level above held) as its fresh fill held them, with that fill's
  // factorisation: the warm seed's failure and the canonical point start from it again
  WorkingSetQr seed_ws_;
  std::vector<Held> seed_held_;
  Eigen::VectorXd seed_held_norm_;
  std::vector<std::int8_t> seed_side_;  // per row: its side in seed_held_, 0 if none
  std::vector<Held> start_rows_;       // the least violation's start: the rows it tries to hold (last call's
                                       // ascending, then the rows each correction round adds)
  std::vector<std::int8_t> wanted_side_;  // per row, during a fill that keeps held rows: its side in the rows wanted, 0 if none

  // least violation: objective rows V and their targets
  std::vector<Held> lv_objective_;     // ascending rows; side 0 for an equality (target lo = hi)
  std::vector<std::int8_t> in_objective_;  // per row: +1 above hi, -1 below lo, 2 equality, 0 not relaxed
  std::vector<Crossing> crossings_;    // the breakpoints along the current step, sorted
  std::vector<std::int8_t> crossed_;   // per row: side * enter of its crossing at the last bulk step, 0 if none
  std::vector<int> crossed_rows_;      // the rows whose crossed_ is set
  int lv_rank_ = 0;
  // lv_minimise's factorisation of F = G_V Z Q2 (cod_small_; G_V Z in rows_buffer_) is the sets' of
  // these versions, its optimum lv_optimum_; lv_dropped_: the versions just after a row left the
  // working set at that optimum (see lv_extend_after_drop)
  LvFactorisation lv_factorised_, lv_dropped_;
  std::uint64_t lv_objective_version_ = 0;  // counts the changes of lv_objective_
  double lv_rank_floor_ = 0.0;              // lv_minimise's absolute rank floor, rank_floor * max ||G_j||
  std::uint64_t lv_rows_objective_ = 0;     // the objective version rows_buffer_ holds the rows of
  Eigen::VectorXd lv_optimum_, lv_column_, lv_residual_;
  double lv_gradient_scale_ = 0.0;
  double lv_sigma_min_ = 0.0, lv_sigma_max_ = 0.0;
  Eigen::VectorXd x_start_;

  // warm start: per level, last call's final working set (index 0: least violation)
  std::vector<std::vector<Held>> memory_;
  std::vector<LevelSolution> spare_levels_;  // reports a call with fewer levels let go (see shape_levels)
  std::vector<Held> memory_objective_;
};

}  // namespace qpwbc
