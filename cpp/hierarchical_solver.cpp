#include "hierarchical_solver.hpp"

#include "cholesky.hpp"
#include "stopwatch.hpp"
#include "triangular_inverse.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace qpwbc {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
/// a row outside [lo, hi] by more than this (relative to max(1, |bound|)) is not feasible (warm checks)
constexpr double kBoundSlack = 1e-13;
/// a seed row within this (relative) of its bound counts as active at the start point
constexpr double kActiveTol = 1e-9;
/// |G_j dx| below this times ||G_j|| ||dx|| is rounding: the row does not move
constexpr double kMoving = 1e-13;
/// ratio-test steps closer than this are ties (the lowest row wins)
constexpr double kTie = 1e-13;
/// rows the canonical point may take in to stay inside bounds it touches (see solve_level)
constexpr int kRepairPasses = 4;
/// consecutive zero steps after which rows leave by Bland's rule (lowest index)
constexpr int kDegenerateSteps = 3;
/// rounds of a least-violation start (see least_violation), and the first rounds whose correction
/// also lets go held rows with a wrong multiplier (letting go in every round cycled on hard states)
constexpr int kStartRounds = 6;
constexpr int kReleaseRounds = 2;
/// a step below this, relative to the size of the point and of the level, is rounding: the working
/// set's optimum is reached (its direction would be noise for the ratio test)
constexpr double kNullStep = 1e-13;
/// level_meets_held_rows_freely takes the held rows' free parts E_2 only if every pivot of their QR is
/// above this, relative to the largest pivot and to the largest held row (no ill-conditioned E_2^+)
constexpr double kFreeRowsConditioning = 1e-6;
/// least violation, a dropped row's step from the factors before (lv_extend_after_drop): only when a
/// lower bound of the new objective's smallest singular value clears lv_minimise's rank threshold
/// by this factor (so that its decomposition would keep every column)
constexpr double kExtendMargin = 1e3;
/// a level of at most this many rows forms C = A_k Z_{k-1} as inner products of A_k's rows (row-major)
/// with Z's columns: Eigen's general product packs both into panels first, which at a frame task's
/// 3-6 rows costs more than the arithmetic (3 x 32 x 26: 0.37 against 0.6-0.9 us; 6 x 32 x 32: 0.8
/// against 0.9-1.0 us, -march=native); from 8 rows on the general product is faster
constexpr int kInnerProductRows = 6;

double scale_of(double bound) { return std::max(1.0, std::abs(bound)); }

// the message is built only when the check fails: the per-call path allocates nothing
#define QPWBC_REQUIRE(condition, message)                              \
  do {                                                                 \
    if (!(condition)) throw std::invalid_argument(std::string(message)); \
  } while (false)

}  // namespace

HierarchicalSolver::HierarchicalSolver(int n, int max_rows, const SolverSettings& settings)
    : n_(n), settings_(settings) {
  QPWBC_REQUIRE(n > 0, "HierarchicalSolver: n must be positive, got " + std::to_string(n));
  z0_.resize(n, n);
  const int k = n + 1;
  for (auto* v : {&x_, &x_ls_, &beta_, &w_, &w_star_, &dw_, &dx_, &x_trial_, &u_, &lambda_, &grad_, &c_, &tmp_n_,
                  &held_norm_, &x_start_, &lv_optimum_})
    v->resize(k);
  tmp_matrix_.resize(n, n);
  tri_factor_.resize(n, n);
  tri_inverse_.resize(n, n);
  chain_.x.resize(n);
  ws_.reserve(n);
  seed_ws_.reserve(n);
  held_.reserve(n);
  seed_held_.reserve(n);
  seed_held_norm_.resize(n + 1);
  reserve(std::max(max_rows, 0), n, 1);
  solution_.x.setZero(n);
}

void HierarchicalSolver::reserve(int rows, int level_rows, int levels) {
  // every workspace below grows with rows, level_rows and n_ or with levels alone, and never shrinks
  if (rows <= reserved_.rows && level_rows <= reserved_.level_rows && levels <= reserved_.levels) return;
  reserved_ = {std::max(rows, reserved_.rows), std::max(level_rows, reserved_.level_rows),
               std::max(levels, reserved_.levels)};
  if (static_cast<int>(kind_.size()) < rows) {
    lo_.resize(rows);
    hi_.resize(rows);
    lo_scale_.resize(rows);
    hi_scale_.resize(rows);
    row_norm_.resize(rows);
    gx_.resize(rows);
    gd_.resize(rows);
    gtmp_.resize(rows);
    lv_column_.resize(rows);
    lv_residual_.resize(rows);
    kind_.resize(rows);
    position_.assign(rows, -1);
    skip_.assign(rows, 0);
    pinned_.assign(rows, 0);
    weak_tried_.assign(rows, 0);
    seed_side_.assign(rows, 0);
    wanted_side_.assign(rows, 0);
    seed_held_.clear();
    in_objective_.assign(rows, 0);
    crossed_.assign(rows, 0);
    crossed_rows_.reserve(rows);
    crossings_.reserve(2 * rows);
    at_bound_.reserve(rows);
    equality_rows_.reserve(rows);
    seed_.reserve(rows + n_);
    sorted_.reserve(rows + n_);
    final_rows_.reserve(rows + n_);
    previous_level_.reserve(rows + n_);
    start_rows_.reserve(rows + n_);
    lv_objective_.reserve(rows);
    memory_objective_.reserve(rows);
    solution_.relaxation.resize(rows);
    chain_.gx.resize(rows);
    chain_.seed.reserve(rows + n_);
    chain_.rows.reserve(rows);
    rows_buffer_.resize(rows, n_);
    row_cache_.resize(n_, rows);
    row_stamp_.assign(rows, 0);  // coordinates_ counts from 1: nothing is cached
    for (auto& memory : memory_) memory.reserve(rows + n_);
    for (auto& level : solution_.levels) level.active.reserve(rows + n_);
    for (auto& level : spare_levels_) level.active.reserve(rows + n_);
  }
  const int vec = std::max({rows, level_rows, n_}) + 1;
  if (rhs_.size() < vec) rhs_.resize(vec);
  const int cod_rows = std::max({rows, level_rows, n_});
  cod_.reserve(cod_rows, n_);
  cod_small_.reserve(cod_rows, n_);
  const bool grown = static_cast<int>(factors_.size()) < levels + 1;
  if (grown) {
    factors_.resize(levels + 1);
    for (LevelFactors& factors : factors_) {
      factors.triangular.resize(n_, n_);
      factors.damped_factor.resize(n_, n_);
    }
    zt_.resize(levels + 2);
    for (Eigen::MatrixXd& zt : zt_) zt.resize(n_, n_);
  }
  if (factor_rows_ < cod_rows || grown) {  // only when the rows or the levels grow
    factor_rows_ = std::max(factor_rows_, cod_rows);
    for (LevelFactors& factors : factors_) factors.cod.reserve(factor_rows_, n_);
  }
  if (static_cast<int>(memory_.size()) < levels + 1) {
    const int capacity = static_cast<int>(kind_.size()) + n_;
    memory_.resize(levels + 1);
    for (auto& memory : memory_) memory.reserve(capacity);
    solution_.levels.reserve(levels + 1);  // the reports themselves: shape_levels, reserved there
    spare_levels_.reserve(levels + 1);
  }
}

void HierarchicalSolver::reserve_for(int rows, int level_rows, int levels) {
  reserve(rows, level_rows, levels);
  shape_levels(levels + 1);
}

bool HierarchicalSolver::stop_constrained() {
  solution_.status = SolveStatus::constrained;
  solution_.relaxation.setZero();  // nothing was relaxed
  return false;
}

void LevelSolution::clear() {
  rank = available = 0;
  sigma_min = sigma_ratio = 0.0;
  spectrum = LevelSpectrum{};
  damping = 0.0;
  residual = 0.0;
  active.clear();
  iterations = 0;
  limited = capped = finished = false;
  time_us = 0.0;
}

void HierarchicalSolver::shape_levels(int count) {
  // a report let go keeps its reserved `active` aside and comes back first: a call with fewer levels
  // (the cascade's least-violation fallback) and the next with all of them allocate nothing
  while (static_cast<int>(solution_.levels.size()) > count) {
    spare_levels_.push_back(std::move(solution_.levels.back()));
    solution_.levels.pop_back();
  }
  while (static_cast<int>(solution_.levels.size()) < count) {
    if (spare_levels_.empty()) {
      solution_.levels.emplace_back();
      solution_.levels.back().active.reserve(kind_.size() + static_cast<std::size_t>(n_));
    } else {
      solution_.levels.push_back(std::move(spare_levels_.back()));
      spare_levels_.pop_back();
    }
  }
}

void HierarchicalSolver::reset() {
  for (auto& memory : memory_) memory.clear();
  memory_objective_.clear();
}

Eigen::Ref<const Eigen::MatrixXd> HierarchicalSolver::z_block(const NullSpace& z) const {
  return z.basis->block(0, z.offset, n_, z.cols);
}

// ---------------------------------------------------------------------------------------------
// the call

const Solution& HierarchicalSolver::solve(const std::vector<Level>& levels, const Bounds& bounds,
                                          const ConstVectorXdRef& x_start) {
  const int m = static_cast<int>(bounds.G.rows());
  QPWBC_REQUIRE(bounds.G.cols() == n_ || m == 0,
                "bounds.G: expected " + std::to_string(n_) + " columns, got " + std::to_string(bounds.G.cols()));
  QPWBC_REQUIRE(bounds.lo.size() == m && bounds.hi.size() == m && bounds.relaxable.size() == m,
                "bounds: lo, hi and relaxable need one entry per row of G (" + std::to_string(m) + ")");
  QPWBC_REQUIRE(x_start.size() == n_,
                "x_start: expected " + std::to_string(n_) + " entries, got " + std::to_string(x_start.size()));
  int level_rows = 0;
  for (std::size_t k = 0; k < levels.size(); ++k) {
    const Level& level = levels[k];
#define QPWBC_LEVEL "levels[" + std::to_string(k) + "]"
    if (level.identity) {
      QPWBC_REQUIRE(level.b.size() == n_, QPWBC_LEVEL ".b: an identity level needs " + std::to_string(n_) + " entries");
    } else {
      QPWBC_REQUIRE(level.A.cols() == n_, QPWBC_LEVEL ".A: expected " + std::to_string(n_) + " columns, got " +
                                              std::to_string(level.A.cols()));
      QPWBC_REQUIRE(level.A.rows() == level.b.size(), QPWBC_LEVEL ": A has " + std::to_string(level.A.rows()) +
                                                          " rows but b has " + std::to_string(level.b.size()));
      level_rows = std::max(level_rows, static_cast<int>(level.A.rows()));
    }
    // NaN or inf in A or b shows in the level's residual, checked by finish()
#undef QPWBC_LEVEL
  }
  reserve(m, level_rows, static_cast<int>(levels.size()));
  m_ = m;
  const int p = static_cast<int>(levels.size());
  shape_levels(p + 1);
  if (solution_.relaxation.size() != m) solution_.relaxation.resize(m);
  for (int k = 0; k <= p; ++k) solution_.levels[k].clear();
  solution_.status = SolveStatus::ok;
  solution_.capped_level = -1;
  iterations_left_ = settings_.max_iterations;
  degenerate_steps_ = 0;

  try {
    Stopwatch watch;
    prepare(bounds, x_start);
    x_.head(n_) = x_start;  // x_ keeps its size (n + 1): no allocation
    previous_level_.clear();  // least_violation leaves its final rows at a bound there, as the first level's seed
    // unconstrained_only: a start outside a relaxable row, or an equality row (held throughout), stops the call
    const auto rows_end = kind_.begin() + m_;
    const bool stops = settings_.unconstrained_only &&
                       (violated_ || std::find(kind_.begin(), rows_end, kEquality) != rows_end);
    bool running = stops ? stop_constrained() : least_violation(bounds);
    if (running) equality_null_space(bounds, true);
    solution_.levels[0].time_us = watch.lap();
    for (int k = 0; k <= p; ++k) factors_[k].level = -1;
    chain_.allowed = settings_.unconstrained_chain || settings_.unconstrained_only;
    chain_.from = -1;
    chain_.broken = false;
    chain_.again = -1;
    for (int k = 1; k <= p && running; ++k) {
      running = solve_level(k, levels[k - 1], bounds);
      solution_.levels[k].time_us += watch.lap();
    }
    if (chain_.from > 0) end_unconstrained_chain(levels, bounds, watch);
    finish(levels);
  } catch (...) {
    reset();  // the working sets of a failed call are no guess for the next one
    throw;
  }
  return solution_;
}

void HierarchicalSolver::prepare(const Bounds& bounds, const ConstVectorXdRef& x_start) {
  const int m = m_;
  violated_ = false;
  QPWBC_REQUIRE(x_start.allFinite(), "x_start: NaN or inf");
  if (m == 0) return;
  // G x_start and the row norms are finite exactly when G is (x_start is finite): no extra pass over G
  gx_.head(m).noalias() = bounds.G * x_start;
  row_norm_.head(m) = bounds.G.rowwise().norm();
  const double tol = settings_.feasibility_tol;
  for (int j = 0; j < m; ++j) {
    QPWBC_REQUIRE(std::isfinite(row_norm_[j]) && std::isfinite(gx_[j]),
                  "bounds.G: NaN or inf in row " + std::to_string(j));
    const double lo = bounds.lo[j], hi = bounds.hi[j];
    QPWBC_REQUIRE(!std::isnan(lo) && !std::isnan(hi) && lo <= hi && lo < kInf && hi > -kInf,
                  "bounds row " + std::to_string(j) + ": expected lo <= hi with lo < inf and hi > -inf, got [" +
                      std::to_string(lo) + ", " + std::to_string(hi) + "]");
    lo_[j] = lo;
    hi_[j] = hi;
    position_[j] = -1;
    skip_[j] = 0;
    kind_[j] = (lo == -kInf && hi == kInf) ? kFree : (lo == hi ? kEquality : kInequality);
    if (kind_[j] == kFree) continue;
    const double g = gx_[j];
    const double excess = std::max(lo - g, g - hi);
    const double scale = 1.0 + std::abs(g > hi ? hi : lo);
    if (excess > tol * scale) {
      QPWBC_REQUIRE(bounds.relaxable[j], "x_start violates the non-relaxable row " + std::to_string(j) + " by " +
                                             std::to_string(excess) + " (G x = " + std::to_string(g) +
                                             ", bounds [" + std::to_string(lo) + ", " + std::to_string(hi) + "])");
      violated_ = true;  // the least-violation level decides
    } else {
      lo_[j] = std::min(lo_[j], g);  // within tolerance: the start point is feasible exactly
      hi_[j] = std::max(hi_[j], g);
    }
  }
  bound_scales();
}

void HierarchicalSolver::bound_scales() {
  auto scale = [m = m_](const Eigen::VectorXd& bound, Eigen::VectorXd& out) {
    const auto magnitude = bound.head(m).array().abs();
    out.head(m) = (magnitude == kInf).select(1.0, magnitude.max(1.0));
  };
  scale(lo_, lo_scale_);
  scale(hi_, hi_scale_);
}

int HierarchicalSolver::canonical_row(const Bounds& bounds, int j) const {
  // the lowest row that is a bit-identical copy of row j (G row and bounds): holding it instead
  // makes the sorted working set independent of which copy the path met first
  const auto row = bounds.G.row(j);
  for (int i = 0; i < j; ++i) {
    if (kind_[i] != kind_[j] || lo_[i] != lo_[j] || hi_[i] != hi_[j] || bounds.relaxable[i] != bounds.relaxable[j])
      continue;
    if (bounds.G.row(i) == row) return i;
  }
  return j;
}

void HierarchicalSolver::equality_null_space(const Bounds& bounds, bool relaxable_too) {
  equality_rows_.clear();
  for (int j = 0; j < m_; ++j)
    if (kind_[j] == kEquality && (relaxable_too || !bounds.relaxable[j])) equality_rows_.push_back(j);
  z_cur_ = NullSpace{};
  z_cur_.cols = n_;
  if (equality_rows_.empty()) return;
  const int e = static_cast<int>(equality_rows_.size());
  auto C = cod_.input(e, n_);
  double scale = 0.0;
  for (int i = 0; i < e; ++i) {
    C.row(i) = bounds.G.row(equality_rows_[i]);
    scale = std::max(scale, row_norm_[equality_rows_[i]]);
  }
  const int r = cod_.compute(settings_.rank_eps, settings_.rank_floor * scale);
  tmp_matrix_.setIdentity();
  cod_.apply_v_right(tmp_matrix_, z0_);
  z_cur_ = NullSpace{false, &z0_, r, n_ - r};
}

bool HierarchicalSolver::any_outside(const Eigen::Ref<const Eigen::VectorXd>& gx, double slack) const {
  const int m = m_;
  if (m == 0) return false;
  const auto g = gx.head(m).array();
  const auto above = g - (hi_.head(m).array() + slack * hi_scale_.head(m).array());
  const auto below = (lo_.head(m).array() - slack * lo_scale_.head(m).array()) - g;
  return above.max(below).maxCoeff() > 0.0;  // -inf on the rows with no bound: never NaN
}

HierarchicalSolver::Held HierarchicalSolver::most_violated(const Eigen::Ref<const Eigen::VectorXd>& gx) const {
  // a row is violated beyond kBoundSlack only if it lies outside at half of it (see feasible):
  // usually none is
  if (!any_outside(gx, 0.5 * kBoundSlack)) return {-1, 0};
  Held worst{-1, 0};
  double largest = kBoundSlack;
  for (int j = 0; j < m_; ++j) {
    if (kind_[j] != kInequality || position_[j] >= 0) continue;
    const double over = (gx[j] - hi_[j]) / scale_of(hi_[j]), under = (lo_[j] - gx[j]) / scale_of(lo_[j]);
    if (over > largest) {
      largest = over;
      worst = {j, 1};
    } else if (under > largest) {
      largest = under;
      worst = {j, -1};
    }
  }
  return worst;
}

bool HierarchicalSolver::feasible(const Eigen::Ref<const Eigen::VectorXd>& gx, double slack) const {
  // usually every row is inside; otherwise the rows that count decide (a held row or a lo = hi row
  // may sit outside by rounding). The pass tests at half the slack: it may round its thresholds
  // once (a fused multiply-add) where the loop rounds twice, and must miss no row the loop finds
  if (!any_outside(gx, 0.5 * slack)) return true;
  for (int j = 0; j < m_; ++j) {
    if (kind_[j] != kInequality || position_[j] >= 0) continue;
    if (gx[j] > hi_[j] + slack * scale_of(hi_[j]) || gx[j] < lo_[j] - slack * scale_of(lo_[j])) return false;
  }
  return true;
}

int HierarchicalSolver::bound_at(int j, double g) const {
  if (hi_[j] < kInf && std::abs(g - hi_[j]) <= kActiveTol * scale_of(hi_[j])) return 1;
  if (lo_[j] > -kInf && std::abs(g - lo_[j]) <= kActiveTol * scale_of(lo_[j])) return -1;
  return 0;
}

bool HierarchicalSolver::step_to_bound(int j, double gx_j, double gd_j, double dx_norm, double& alpha, int& side) const {
  if (gd_j > kMoving * row_norm_[j] * dx_norm && hi_[j] < kInf) {
    alpha = std::max((hi_[j] - gx_j) / gd_j, 0.0);
    side = 1;
  } else if (gd_j < -kMoving * row_norm_[j] * dx_norm && lo_[j] > -kInf) {
    alpha = std::max((lo_[j] - gx_j) / gd_j, 0.0);
    side = -1;
  } else {
    return false;
  }
  return true;
}

void HierarchicalSolver::Blocking::offer(int j, double a, int s) {
  if (row < 0 ? a < 1.0 : a < alpha - kTie) {  // rows come in ascending order: a tie keeps the lower one
    row = j;
    alpha = a;
    side = s;
  } else if (row >= 0 && a < alpha) {
    alpha = a;  // a near-tie: step to the smaller ratio, hold the lower row
  }
}

int HierarchicalSolver::ratio_test(const Eigen::Ref<const Eigen::VectorXd>& gx, const Eigen::Ref<const Eigen::VectorXd>& gd,
                                   double dx_norm, double& alpha, int& side, const Bounds* hard_only) const {
  Blocking blocking;
  for (int j = 0; j < m_; ++j) {
    if (kind_[j] != kInequality || position_[j] >= 0 || skip_[j] || (hard_only && hard_only->relaxable[j])) continue;
    double a;
    int s;
    if (step_to_bound(j, gx[j], gd[j], dx_norm, a, s)) blocking.offer(j, a, s);
  }
  alpha = blocking.alpha;
  side = blocking.side;
  return blocking.row;
}

// ---------------------------------------------------------------------------------------------
// level 0: least violation of the relaxable rows

void HierarchicalSolver::lv_row(const Bounds& bounds, int j, Eigen::Ref<Eigen::VectorXd> out) {
  if (z_cur_.identity)
    out = bounds.G.row(j).transpose();
  else
    out.noalias() = z_block(z_cur_).transpose() * bounds.G.row(j).transpose();
}

Eigen::Ref<const Eigen::VectorXd> HierarchicalSolver::coordinates_row(const Bounds& bounds, int j) {
  // fills and entering rows ask for the same rows of G again and again within one level: each is
  // computed once per level (a level's coordinates are fixed from new_coordinates() on)
  auto row = row_cache_.col(j).head(coordinates_dim_);
  if (row_stamp_[j] != coordinates_) {
    if (least_violation_)
      lv_row(bounds, j, row);
    else
      level_row(bounds, j, row);
    row_stamp_[j] = coordinates_;
  }
  return row;
}

void HierarchicalSolver::new_coordinates(bool least_violation) {
  least_violation_ = least_violation;
  coordinates_dim_ = least_violation ? z_cur_.cols : lvl_dim_;
  ++coordinates_;
}

void HierarchicalSolver::lv_eqp(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> y) {
  // min || G_V (x_start + Z y) - t_V ||^2  s.t.  G_W (x_start + Z y) = bounds of W,  minimum-norm y
  const int k = static_cast<int>(held_.size());
  const auto x_start = x_start_.head(n_);
  auto c = c_.head(k);
  for (int i = 0; i < k; ++i) {
    const int j = held_[i].row;
    c[i] = bound_of(j, held_[i].side) - bounds.G.row(j).dot(x_start);
  }
  ws_.particular(c, y);
  lv_minimise(bounds, y);
}

void HierarchicalSolver::lv_eqp_through(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> y) {
  // as lv_eqp with the held rows at their values at y: G_W Z y* = G_W Z y, so y* - y lies in Q2
  if (lv_extend_after_drop(bounds, y)) return;
  ws_.project(y, y);
  lv_minimise(bounds, y);
}

void HierarchicalSolver::lv_targets(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> t) const {
  const auto x_start = x_start_.head(n_);
  for (int i = 0; i < t.size(); ++i) {
    const int j = lv_objective_[i].row;
    t[i] = bound_of(j, lv_objective_[i].side) - bounds.G.row(j).dot(x_start);
  }
}

void HierarchicalSolver::lv_minimise(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> y) {
  // y (on the held rows) <- y + Q2 u,  u the minimum-norm minimiser of || G_V (x_start + Z (y + Q2 u)) - t_V ||
  const int nz = z_cur_.cols, k = static_cast<int>(held_.size());
  const int free = nz - k, v = static_cast<int>(lv_objective_.size());
  lv_rank_ = 0;
  lv_sigma_min_ = lv_sigma_max_ = 0.0;
  lv_factorised_.valid = false;
  if (v == 0) return;
  // rows G_V Z (v x nz), kept for the gradient; then F = G_V Z Q2 (v x free)
  lv_gather_rows(bounds);
  const auto GZ = rows_buffer_.block(0, 0, v, nz);
  double scale = 0.0;
  for (const Held& h : lv_objective_) scale = std::max(scale, row_norm_[h.row]);
  if (free == 0) return;
  auto t = rhs_.head(v);
  lv_targets(bounds, t);
  t.noalias() -= GZ * y;
  auto F = cod_small_.input(v, free);
  ws_.times_null_space(GZ, F);  // F = G_V Z Q2
  lv_rank_floor_ = settings_.rank_floor * scale;
  lv_rank_ = cod_small_.compute(settings_.rank_eps, lv_rank_floor_);
  if (lv_rank_ > 0) {
    lv_sigma_min_ = cod_small_.pivot(lv_rank_ - 1);
    lv_sigma_max_ = cod_small_.pivot(0);
  }
  auto u = u_.head(free);
  cod_small_.solve_min_norm(t, u);
  ws_.add_null_space_step(u, y);
  lv_factorised_ = LvFactorisation{ws_.version(), lv_objective_version_, true};
  lv_optimum_.head(nz) = y;
}

void HierarchicalSolver::lv_gather_rows(const Bounds& bounds) {
  const int nz = z_cur_.cols;
  for (std::size_t i = 0; i < lv_objective_.size(); ++i)
    rows_buffer_.row(Eigen::Index(i)).head(nz) = coordinates_row(bounds, lv_objective_[i].row).transpose();
  lv_rows_objective_ = lv_objective_version_;
}

bool HierarchicalSolver::lv_current(const LvFactorisation& sets) const {
  return sets.valid && sets.working_set == ws_.version() && sets.objective == lv_objective_version_;
}

bool HierarchicalSolver::lv_at_factorised_optimum(const Eigen::Ref<const Eigen::VectorXd>& y) const {
  return lv_current(lv_factorised_) && y == lv_optimum_.head(y.size());
}

bool HierarchicalSolver::lv_extend_after_drop(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> y) {
  // A row dropped at the optimum y of the working set before: Q2 = [q Q2_b] (WorkingSetQr::remove),
  // so F = [f F_b] with f = G_V Z q, and the residual r = t_V - G_V (x_start + Z y) is orthogonal to
  // range(F_b). When lv_minimise would keep every column of F (below), the new optimum is unique:
  //   y* = y + gamma (q - Q2_b F_b^+ f),   gamma = f^T r / ||f_perp||^2,   f_perp = (I - F_b F_b^+) f,
  // from F_b's factors (F_b P = U [R_b; 0]) in O(v (n + nz) + before^3), with no product G_V Z Q2 and no
  // decomposition of F.
  const bool dropped = lv_current(lv_dropped_);
  lv_dropped_.valid = false;
  if (!dropped) return false;
  const int nz = z_cur_.cols, v = static_cast<int>(lv_objective_.size());
  const int before = ws_.dim() - ws_.size() - 1;  // F_b's columns
  if (before < 1 || lv_rank_ != before || v <= before) return false;  // F_b of full column rank, F tall
  const auto GZ = rows_buffer_.block(0, 0, v, nz);  // lv_minimise's, for the same objective rows
  const auto q = ws_.null_space().col(0);
  auto f = lv_column_.head(v);
  f.noalias() = GZ * q;
  auto rotated = rhs_.head(v);  // U^T f = [beta_1; beta_2], ||beta_2|| = ||f_perp||
  rotated = f;
  cod_small_.apply_ut(rotated);
  const double rho = rotated.tail(v - before).norm();
  auto w = u_.head(before);
  cod_small_.solve_min_norm(f, w);  // F_b^+ f = P R_b^-1 beta_1
  // Every pivot of F's decomposition lies between sigma_min(F) and ||F||_F = (||R_b||_F^2 + ||f||^2)^1/2.
  // [R_b beta_1; 0 rho] is U^T [F_b P f] rotated, and its inverse [R_b^-1, -R_b^-1 beta_1 / rho; 0, 1/rho]
  // bounds sigma_min(F) >= 1 / (||R_b^-1||_F + (1 + ||w||) / rho): above the rank threshold, F keeps
  // every column.
  auto R = tri_factor_.topLeftCorner(before, before);
  R = cod_small_.triangular();
  auto inverse = tri_inverse_.topLeftCorner(before, before);
  upper_triangular_inverse(R, inverse);
  const double sigma_min = rho / (rho * inverse.norm() + 1.0 + w.norm());
  const double threshold = std::max(settings_.rank_eps * std::sqrt(R.squaredNorm() + f.squaredNorm()), lv_rank_floor_);
  if (!(sigma_min > kExtendMargin * threshold)) return false;
  auto r = lv_residual_.head(v);
  lv_targets(bounds, r);
  r.noalias() -= GZ * y;
  const double gamma = f.dot(r) / (rho * rho);
  w *= gamma;
  y.noalias() += gamma * q;
  y.noalias() -= ws_.null_space().rightCols(before) * w;
  lv_rank_ = before + 1;
  return true;
}

void HierarchicalSolver::lv_enter_objective(const Held& h) {
  auto by_row = [](const Held& a, const Held& b) { return a.row < b.row; };
  lv_objective_.insert(std::upper_bound(lv_objective_.begin(), lv_objective_.end(), h, by_row), h);
  in_objective_[h.row] = static_cast<std::int8_t>(h.side);
  ++lv_objective_version_;
}

void HierarchicalSolver::lv_leave_objective(int j) {
  lv_objective_.erase(std::find_if(lv_objective_.begin(), lv_objective_.end(), [j](const Held& h) { return h.row == j; }));
  in_objective_[j] = 0;
  ++lv_objective_version_;
}

void HierarchicalSolver::lv_initial_objective(const Bounds& bounds) {
  // relaxable equalities (target lo = hi) and the relaxable inequalities x_start violates
  lv_objective_.clear();
  ++lv_objective_version_;
  const double tol = settings_.feasibility_tol;
  for (int j = 0; j < m_; ++j) {
    in_objective_[j] = 0;
    if (!bounds.relaxable[j] || kind_[j] == kFree) continue;
    const double g = gx_[j];
    int side = 0;
    if (kind_[j] == kEquality)
      side = 2;
    else if (g > hi_[j] + tol * (1.0 + std::abs(hi_[j])))
      side = 1;
    else if (g < lo_[j] - tol * (1.0 + std::abs(lo_[j])))
      side = -1;
    if (side == 0) continue;
    in_objective_[j] = static_cast<std::int8_t>(side);
    lv_objective_.push_back({j, side == 2 ? 0 : side});
  }
}

bool HierarchicalSolver::lv_consistent(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx,
                                       double slack) const {
  // every held-out non-relaxable row inside its bounds, every relaxed row on its violated side.
  // Usually every row lies inside (a relaxed row on its bound at most): then one vectorised pass
  // (at half the slack, as in feasible) and the relaxed rows' sides decide, as the loop would
  auto off_its_side = [&](int j, int side) {  // a row relaxed above hi (side 1) or below lo (-1) came back
    return side == 1 ? gx[j] < hi_[j] - slack * scale_of(hi_[j]) : gx[j] > lo_[j] + slack * scale_of(lo_[j]);
  };
  if (!any_outside(gx, 0.5 * slack)) {
    for (const Held& h : lv_objective_)
      if (kind_[h.row] == kInequality && position_[h.row] < 0 && off_its_side(h.row, h.side)) return false;
    return true;
  }
  for (int j = 0; j < m_; ++j) {
    if (kind_[j] != kInequality || position_[j] >= 0) continue;
    const int side = bounds.relaxable[j] ? in_objective_[j] : 0;
    if ((side == 1 || side == -1) ? off_its_side(j, side)
                                  : (gx[j] > hi_[j] + slack * scale_of(hi_[j]) || gx[j] < lo_[j] - slack * scale_of(lo_[j])))
      return false;
  }
  return true;
}

bool HierarchicalSolver::lv_held_multipliers(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx) {
  const int k = static_cast<int>(held_.size()), v = static_cast<int>(lv_objective_.size()), nz = z_cur_.cols;
  if (k == 0 || v == 0) return false;
  // lv_minimise's rows, unless the objective changed since (a row pinned back leaves it, see pin_at_bound)
  if (lv_rows_objective_ != lv_objective_version_) lv_gather_rows(bounds);
  auto residual = rhs_.head(v);
  for (int i = 0; i < v; ++i) residual[i] = gx[lv_objective_[i].row] - bound_of(lv_objective_[i].row, lv_objective_[i].side);
  auto grad = grad_.head(nz);
  grad.noalias() = rows_buffer_.block(0, 0, v, nz).transpose() * residual;  // G_V Z
  const double grad_norm = grad.norm();
  if (!(grad_norm > 0.0)) return false;
  const double grad_ref = std::max(grad_norm, lv_gradient_scale_);  // see solve_level
  auto mu = lambda_.head(k);
  ws_.multipliers(grad, mu);
  for (int i = 0; i < k; ++i) mu[i] *= held_[i].side * held_norm_[i] / grad_ref;
  return true;
}

bool HierarchicalSolver::lv_breaks_hard_row(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx) const {
  if (!any_outside(gx, 0.5 * kBoundSlack)) return false;  // usually every row is inside (see feasible)
  for (int j = 0; j < m_; ++j) {
    if (kind_[j] != kInequality || position_[j] >= 0 || bounds.relaxable[j]) continue;
    if (gx[j] > hi_[j] + kBoundSlack * scale_of(hi_[j]) || gx[j] < lo_[j] - kBoundSlack * scale_of(lo_[j])) return true;
  }
  return false;
}

bool HierarchicalSolver::lv_correct_start(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx,
                                          bool release) {
  bool changed = false;
  // with `release`, a held hard row whose multiplier points inwards (the objective pulls the point
  // off its bound) is let go
  if (release && lv_held_multipliers(bounds, gx)) {
    const auto mu = lambda_.head(static_cast<Eigen::Index>(held_.size()));
    for (std::size_t i = 0; i < held_.size(); ++i) {
      if (bounds.relaxable[held_[i].row] || mu[Eigen::Index(i)] >= -settings_.dual_tol) continue;
      const int row = held_[i].row;
      const auto at = std::find_if(start_rows_.begin(), start_rows_.end(), [row](const Held& h) { return h.row == row; });
      assert(at != start_rows_.end());  // every held row is one of start_rows_
      start_rows_.erase(at);
      changed = true;
    }
  }
  for (int j = 0; j < m_; ++j) {
    if (kind_[j] != kInequality || position_[j] >= 0) continue;
    const bool above = gx[j] > hi_[j] + kBoundSlack * scale_of(hi_[j]);
    const bool below = gx[j] < lo_[j] - kBoundSlack * scale_of(lo_[j]);
    if (!bounds.relaxable[j]) {  // a hard row it breaks: held on that bound (unless it is already, and dependent)
      if (!above && !below) continue;
      if (std::any_of(start_rows_.begin(), start_rows_.end(), [j](const Held& h) { return h.row == j; })) continue;
      start_rows_.push_back({j, above ? 1 : -1});  // last: the next round's fill keeps the rows before it
      changed = true;
    } else if (in_objective_[j] == 0 && (above || below)) {  // a relaxable row it moves out: relaxed
      lv_enter_objective({j, above ? 1 : -1});
      changed = true;
    } else if ((in_objective_[j] == 1 && !above) || (in_objective_[j] == -1 && !below)) {  // ... or back in
      lv_leave_objective(j);
      changed = true;
    }
  }
  return changed;
}

double HierarchicalSolver::lv_line_search(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& gx,
                                          const Eigen::Ref<const Eigen::VectorXd>& gd, double dx_norm, double alpha_max,
                                          int& crossed) {
  // f(alpha) = 1/2 ||s(x + alpha dx)||^2 is C^1, its slope f' = a + b alpha piecewise linear and
  // nondecreasing: a row violated on side s adds (g_j - bound) gd_j + alpha gd_j^2, and a or b change
  // only where a row meets a bound, where its term is zero (so f' stays continuous)
  double a = 0.0, b = 0.0;
  crossings_.clear();
  for (int j = 0; j < m_; ++j) {
    if (!bounds.relaxable[j] || kind_[j] == kFree || position_[j] >= 0) continue;
    const double g = gx[j], dg = gd[j];
    const int state = in_objective_[j];  // +1 above hi, -1 below lo, 2 a relaxable equality, 0 inside
    if (state != 0) {
      a += (g - (state == 2 ? lo_[j] : bound_of(j, state))) * dg;
      b += dg * dg;
    }
    if (state == 2 || std::abs(dg) <= kMoving * row_norm_[j] * dx_norm) continue;  // no bound to cross
    const int up = dg > 0.0 ? 1 : -1;  // the bound it moves towards
    if (state == -up) crossings_.push_back({std::max(0.0, (bound_of(j, -up) - g) / dg), j, -up, -1});
    if (state != up && std::isfinite(bound_of(j, up)))
      crossings_.push_back({std::max(0.0, (bound_of(j, up) - g) / dg), j, up, 1});
  }
  // the breakpoints in order (alpha, then row), taken from a heap: the walk usually stops long before
  // the last, so only the ones it reaches are ordered; they end up first in crossings_, in order
  auto later = [](const Crossing& p, const Crossing& q) { return q.alpha < p.alpha || (q.alpha == p.alpha && q.row < p.row); };
  std::make_heap(crossings_.begin(), crossings_.end(), later);
  auto unordered = crossings_.end();  // [begin, unordered): the heap; [unordered, end): taken, latest first
  crossed = 0;
  double alpha = 0.0, minimiser = alpha_max;
  bool stopped = false;  // at a breakpoint: the minimiser lies before it, or alpha_max does
  while (!stopped && unordered != crossings_.begin()) {
    std::pop_heap(crossings_.begin(), unordered, later);
    const Crossing& c = *--unordered;
    const double end = std::min(c.alpha, alpha_max);
    if (a + b * end >= 0.0) {
      minimiser = b > 0.0 ? std::max(alpha, -a / b) : alpha;
      stopped = true;
    } else if (c.alpha >= alpha_max) {
      stopped = true;
    } else {
      const double dg = gd[c.row], at_zero = (gx[c.row] - bound_of(c.row, c.side)) * dg;
      a += c.enter * at_zero;
      b += c.enter * dg * dg;
      alpha = c.alpha;
      ++crossed;
    }
  }
  if (!stopped && a + b * alpha_max >= 0.0) minimiser = b > 0.0 ? std::max(alpha, -a / b) : alpha;
  std::reverse(unordered, crossings_.end());  // the breakpoints taken, in order, first
  std::rotate(crossings_.begin(), unordered, crossings_.end());
  return minimiser;
}

bool HierarchicalSolver::lv_cross(int crossed) {
  // a crossing's code: +-2 entering / leaving the violation above hi, +-1 below lo
  auto code = [](const Crossing& c) { return static_cast<std::int8_t>(c.enter * (c.side > 0 ? 2 : 1)); };
  bool steady = true;
  for (int i = 0; i < crossed; ++i) steady = steady && crossed_[crossings_[i].row] != -code(crossings_[i]);
  for (int j : crossed_rows_) crossed_[j] = 0;
  crossed_rows_.clear();
  for (int i = 0; i < crossed; ++i) {
    const Crossing& c = crossings_[i];
    if (c.enter > 0)
      lv_enter_objective({c.row, c.side});
    else
      lv_leave_objective(c.row);
    if (crossed_[c.row] == 0) crossed_rows_.push_back(c.row);
    crossed_[c.row] = code(c);
  }
  return steady;
}

bool HierarchicalSolver::least_violation(const Bounds& bounds) {
  LevelSolution& report = solution_.levels[0];
  const int m = m_;
  if (m > 0) solution_.relaxation.setZero();
  if (!violated_) {
    report.finished = true;
    memory_[0].clear();
    memory_objective_.clear();
    return true;
  }
  // search space: x = x_start + Z y, Z the null space of the non-relaxable equalities
  equality_null_space(bounds, false);
  const int nz = z_cur_.cols;
  row_scale_ = 1.0;  // rows Z^T G_j, Z orthonormal
  new_coordinates(true);
  x_start_.head(n_) = x_.head(n_);
  report.rank = nz;
  lv_initial_objective(bounds);
  std::fill(skip_.begin(), skip_.begin() + m, 0);
  std::fill(pinned_.begin(), pinned_.begin() + m, 0);
  pins_ = 0;
  for (int j : crossed_rows_) crossed_[j] = 0;
  crossed_rows_.clear();
  bool bulk = true;  // bulk steps until the path zigzags (see below)
  last_ = Change{};
  degenerate_steps_ = 0;
  // the gradient scale the multipliers are measured against: sum_V |violation at x_start| ||G_i||
  lv_gradient_scale_ = 0.0;
  for (const Held& h : lv_objective_)
    lv_gradient_scale_ += std::abs(gx_[h.row] - bound_of(h.row, h.side)) * row_norm_[h.row];
  auto y = w_.head(nz), y_star = w_star_.head(nz), dy = dw_.head(nz);
  auto x = x_.head(n_), dx = dx_.head(n_), x_trial = x_trial_.head(n_);
  const auto x_start = x_start_.head(n_);
  auto gx = gx_.head(m), gd = gd_.head(m), gtrial = gtmp_.head(m);
  auto to_x = [&](const Eigen::Ref<const Eigen::VectorXd>& yy, Eigen::Ref<Eigen::VectorXd> out) {
    if (z_cur_.identity)
      out = yy;
    else
      out.noalias() = z_block(z_cur_) * yy;
  };
  auto by_row = [](const Held& a, const Held& b) { return a.row < b.row; };
  y.setZero();
  for (const Held& h : held_) position_[h.row] = -1;
  held_.clear();
  ws_.reset(nz);
  bool at_optimum_of_working_set = false;
  // y is the first round's point, lv_eqp of its sets factorised afresh in ascending order (the warm
  // start's, or none held), and nothing changed since: the canonical point below would compute it again
  bool fresh_point = false;

  // the start: last call's held and relaxed rows (warm start), or none held and the rows x_start
  // violates relaxed. The optimum of its working set is the start point if it keeps the
  // non-relaxable rows: the method goes on from the optimum of that set if the point also keeps the
  // relaxed rows' sides, otherwise it steps from there with the rows the point violates relaxed.
  // A start whose point breaks a non-relaxable row is corrected, for a few rounds (lv_correct_start,
  // a primal-dual active-set guess: the non-relaxable rows its point breaks are held too, in the
  // first rounds the held rows with a wrong multiplier are let go, and the relaxable rows it moves
  // across a bound join or leave the objective). Failing that it starts cold: at x_start, nothing held.
  start_rows_.clear();
  bool started = false;
  const bool warm = settings_.warm_start && (!memory_[0].empty() || !memory_objective_.empty());
  if (warm) {
    for (const Held& h : memory_objective_) {
      const int j = h.row;
      if (j >= m || !bounds.relaxable[j] || kind_[j] != kInequality || in_objective_[j]) continue;
      if (!std::isfinite(bound_of(j, h.side))) continue;
      lv_objective_.push_back(h);
      in_objective_[j] = static_cast<std::int8_t>(h.side);
    }
    std::sort(lv_objective_.begin(), lv_objective_.end(), by_row);
    ++lv_objective_version_;
    start_rows_ = memory_[0];
    std::sort(start_rows_.begin(), start_rows_.end(), by_row);
  }
  for (int round = 0; round < kStartRounds && iterations_left_ > 0; ++round) {
    // a later round keeps the rows of the round before that it still holds, factorised, and appends
    // the rows it adds (the canonical point below is factorised afresh, so this leaves no trace in x)
    fill_working_set(bounds, start_rows_, false, round > 0);
    --iterations_left_;
    ++report.iterations;
    lv_eqp(bounds, y_star);
    to_x(y_star, dx);
    x_trial = x_start + dx;
    gtrial.noalias() = bounds.G * x_trial;
    if (!lv_breaks_hard_row(bounds, gtrial)) {
      const bool consistent = lv_consistent(bounds, gtrial, kBoundSlack);
      y = y_star;
      x = x_trial;
      gx = gtrial;
      started = true;
      at_optimum_of_working_set = consistent;
      fresh_point = consistent && round == 0;
      if (!consistent) lv_initial_objective(bounds);  // the rows this point violates
      break;
    }
    if (round + 1 == kStartRounds || !lv_correct_start(bounds, gtrial, round < kReleaseRounds)) break;
  }
  if (!started) {  // the cold start
    lv_initial_objective(bounds);
    for (const Held& h : held_) position_[h.row] = -1;
    held_.clear();
    ws_.reset(nz);
  }
  bool converged = false;
  while (true) {
    if (!at_optimum_of_working_set) {
      if (iterations_left_ <= 0) break;
      --iterations_left_;
      ++report.iterations;
      fresh_point = false;
      y_star = y;
      lv_eqp_through(bounds, y_star);  // a step in the null space of the held rows
      dy = y_star - y;
      to_x(dy, dx);
      const double dx_norm = dx.norm();
      const Change last = last_;
      last_ = Change{};
      if (dx_norm <= kNullStep * (1.0 + x.norm() + x_start.norm())) {
        at_optimum_of_working_set = true;  // already there (up to rounding)
        continue;
      }
      gd.noalias() = bounds.G * dx;
      if (const int j = moved_back(last, gd, dx_norm); j >= 0) {  // see pin_at_bound
        const auto v = coordinates_row(bounds, j);
        if (pin_at_bound(last, v)) {
          if (in_objective_[j]) lv_leave_objective(j);
          // back to the working set and point of before a drop; after a change of the objective, a new step
          at_optimum_of_working_set = last.was_held;
          continue;
        }
      }
      // a bulk step: to the minimiser of ||s||^2 along the line, across every breakpoint before it
      // at once, unless a non-relaxable row blocks it first. Once a row crosses back over the bound
      // it crossed at the step before (the path zigzags about a kink of ||s||^2, where the least
      // violation may hold it exactly), the walk below takes over: one breakpoint a step, a row
      // moved straight back held on its bound
      if (bulk) {
        double alpha_hard = 1.0;
        int blocking_side = 0;
        const int blocking = ratio_test(gx, gd, dx_norm, alpha_hard, blocking_side, &bounds);
        int crossed = 0;
        const double alpha = lv_line_search(bounds, gx, gd, dx_norm, alpha_hard, crossed);
        if (crossed > 0) {  // otherwise no breakpoint comes first: the walk's step is the same
          y += alpha * dy;
          x += alpha * dx;
          gx += alpha * gd;
          degenerate_steps_ = alpha > 0.0 ? 0 : degenerate_steps_ + 1;
          if (alpha > 0.0) unpin();
          bulk = lv_cross(crossed);
          if (blocking >= 0 && alpha >= alpha_hard) {
            const auto v = coordinates_row(bounds, blocking);
            if (!hold({blocking, blocking_side}, v)) {
              skip_[blocking] = 1;
              continue;
            }
          }
          for (int i = 0; i < m; ++i) skip_[i] = 0;
          continue;
        }
      }
      // ratio test: non-relaxable rows block; relaxable rows enter the objective when they leave
      // their bounds and leave it when they come back inside (breakpoints of ||s||^2)
      int best = -1, best_side = 0;
      double alpha = 1.0;
      for (int j = 0; j < m; ++j) {
        if (kind_[j] != kInequality || position_[j] >= 0 || skip_[j]) continue;
        const double g = gd[j], threshold = kMoving * row_norm_[j] * dx_norm;
        const int relaxed = bounds.relaxable[j] ? in_objective_[j] : 0;
        double a;
        int s;
        if (relaxed == 1 && g < -threshold) {
          a = (hi_[j] - gx[j]) / g;
          s = 0;
          if (a >= 1.0 - kTie) continue;  // meets its bound only at the optimum: it stays (residual 0)
        } else if (relaxed == -1 && g > threshold) {
          a = (lo_[j] - gx[j]) / g;
          s = 0;
          if (a >= 1.0 - kTie) continue;
        } else if (relaxed != 0) {
          continue;
        } else if (g > threshold && hi_[j] < kInf) {
          a = (hi_[j] - gx[j]) / g;
          s = 1;
        } else if (g < -threshold && lo_[j] > -kInf) {
          a = (lo_[j] - gx[j]) / g;
          s = -1;
        } else {
          continue;
        }
        a = std::max(a, 0.0);
        if (best < 0 ? a < 1.0 : a < alpha - kTie) {
          best = j;
          alpha = a;
          best_side = s;
        } else if (best >= 0 && a < alpha) {
          alpha = a;
        }
      }
      if (best >= 0) {
        y += alpha * dy;
        x += alpha * dx;
        gx += alpha * gd;
        degenerate_steps_ = alpha > 0.0 ? 0 : degenerate_steps_ + 1;
        if (alpha > 0.0) unpin();
        const int j = best;
        if (bounds.relaxable[j]) {
          if (best_side == 0) {  // back inside its bounds: out of the objective, and it should stay inside
            last_ = Change{j, in_objective_[j], -1, false};
            lv_leave_objective(j);
          } else {  // leaves its bounds: its violation joins the objective, and it should move on out
            last_ = Change{j, best_side, 1, false};
            lv_enter_objective({j, best_side});
          }
        } else {
          const auto v = coordinates_row(bounds, j);
          if (!hold({j, best_side}, v)) {
            skip_[j] = 1;  // dependent on the working rows: a step that keeps them moves it by rounding only
            continue;
          }
        }
        for (int i = 0; i < m; ++i) skip_[i] = 0;
        continue;
      }
      y = y_star;
      to_x(y, dx);
      x = x_start + dx;
      gx.noalias() = bounds.G * x;
      unpin();
      at_optimum_of_working_set = true;
    }
    // at the working set's optimum: a held row whose multiplier points inwards leaves
    const int k = static_cast<int>(held_.size());
    int drop = -1;
    bool outward = false;
    if (lv_held_multipliers(bounds, gx)) {
      const auto mu = lambda_.head(k);
      const bool bland = degenerate_steps_ >= kDegenerateSteps;
      double worst = 0.0;
      for (int i = 0; i < k; ++i) {
        if (pinned_[held_[i].row]) continue;
        // a relaxable row held on its bound (pin_at_bound) leaves either way: mu > 0 to be relaxed
        const bool relaxable = bounds.relaxable[held_[i].row];
        const double wrong = relaxable ? -std::abs(mu[i]) : mu[i];
        if (wrong < -settings_.dual_tol && (drop < 0 || (bland ? held_[i].row < held_[drop].row : wrong < worst))) {
          drop = i;
          worst = wrong;
          outward = relaxable && mu[i] > 0.0;
        }
      }
    }
    if (drop < 0) {
      converged = true;
      break;
    }
    const Held leaving = held_[drop];
    last_ = Change{leaving.row, leaving.side, outward ? 1 : -1, true};
    const bool extends = !outward && lv_at_factorised_optimum(y);  // the next step's optimum from its factors
    remove_held(drop);
    if (outward) lv_enter_objective(leaving);
    lv_dropped_ = LvFactorisation{ws_.version(), lv_objective_version_, extends};
    at_optimum_of_working_set = false;
  }

  if (converged) {
    // canonical point: the final sets in ascending order, the working rows factorised afresh
    sorted_.clear();
    for (const Held& h : held_) sorted_.push_back({canonical_row(bounds, h.row), h.side});
    std::sort(sorted_.begin(), sorted_.end(), by_row);
    bool same = fresh_point && sorted_.size() == held_.size();
    for (std::size_t i = 0; same && i < sorted_.size(); ++i) same = sorted_[i].row == held_[i].row;
    if (same) {  // the first round factorised these sets afresh, in this order: its point is the canonical one
      y_star = y;
    } else {
      build_working_set(bounds, sorted_, false);
      lv_eqp(bounds, y_star);
    }
    // one step of iterative refinement of the held rows (see refine)
    auto lv_refine = [&]() {
      to_x(y_star, dx);
      x_trial = x_start + dx;
      const int k = static_cast<int>(held_.size());
      if (k == 0) return;
      auto c = c_.head(k);
      for (int i = 0; i < k; ++i) c[i] = bound_of(held_[i].row, held_[i].side) - bounds.G.row(held_[i].row).dot(x_trial);
      ws_.particular(c, dy);
      y_star += dy;
      to_x(y_star, dx);
      x_trial = x_start + dx;
    };
    lv_refine();
    gtrial.noalias() = bounds.G * x_trial;
    for (int pass = 0; pass < kRepairPasses; ++pass) {  // as in solve_level, for the non-relaxable rows
      Held out{-1, 0};
      double largest = kBoundSlack;
      for (int j = 0; j < m; ++j) {
        if (kind_[j] != kInequality || bounds.relaxable[j] || position_[j] >= 0) continue;
        const double over = (gtrial[j] - hi_[j]) / scale_of(hi_[j]), under = (lo_[j] - gtrial[j]) / scale_of(lo_[j]);
        if (over > largest) {
          largest = over;
          out = {j, 1};
        } else if (under > largest) {
          largest = under;
          out = {j, -1};
        }
      }
      if (out.row < 0 || !hold(out, coordinates_row(bounds, out.row))) break;  // unless dependent: its violation is rounding
      lv_eqp(bounds, y_star);
      lv_refine();
      gtrial.noalias() = bounds.G * x_trial;
    }
    if (lv_consistent(bounds, gtrial, 1e3 * kBoundSlack)) {
      y = y_star;
      x = x_trial;
      gx = gtrial;
    }
    report.finished = true;
    report.rank = lv_rank_;
    report.sigma_min = lv_sigma_min_;
    report.sigma_ratio = lv_sigma_max_ > 0.0 ? lv_sigma_min_ / lv_sigma_max_ : 0.0;
  } else {
    report.capped = true;
    solution_.status = SolveStatus::capped;
    solution_.capped_level = 0;
  }
  for (const Held& h : held_) report.active.push_back(h.row);
  std::sort(report.active.begin(), report.active.end());
  if (settings_.warm_start) {
    memory_[0] = held_;
    std::sort(memory_[0].begin(), memory_[0].end(), by_row);
    memory_objective_.clear();
    for (const Held& h : lv_objective_)
      if (h.side != 0) memory_objective_.push_back(h);
  }
  // relax: every relaxable row keeps its (least) violation; a violated one is pinned to it
  for (int j = 0; j < m; ++j) {
    if (!bounds.relaxable[j] || kind_[j] == kFree) continue;
    const double g = gx[j];
    const double s = g - std::min(std::max(g, bounds.lo[j]), bounds.hi[j]);
    solution_.relaxation[j] = s;
    if (std::abs(s) > settings_.feasibility_tol * (1.0 + std::abs(s > 0 ? bounds.hi[j] : bounds.lo[j]))) {
      kind_[j] = kEquality;  // every point of the relaxed bounds has exactly this violation
      report.limited = true;
    }
    lo_[j] = std::min(lo_[j], g);
    hi_[j] = std::max(hi_[j], g);
  }
  bound_scales();
  // the first level's seed, as a level passes its working set down: the rows held at their bound,
  // and the other relaxable rows that sit on a (finite) bound at the least-violation point
  previous_level_ = held_;
  for (int j = 0; j < m; ++j) {
    if (!bounds.relaxable[j] || kind_[j] != kInequality || position_[j] >= 0) continue;
    if (const int side = bound_at(j, gx[j]); side != 0) previous_level_.push_back({j, side});
  }
  for (const Held& h : held_) position_[h.row] = -1;
  held_.clear();
  for (int j = 0; j < m; ++j) in_objective_[j] = 0;
  return converged;
}

void HierarchicalSolver::remove_held(int position) {
  const int k = static_cast<int>(held_.size());
  ws_.remove(position);
  position_[held_[position].row] = -1;
  held_.erase(held_.begin() + position);
  for (int i = position; i < k - 1; ++i) {
    position_[held_[i].row] = i;
    held_norm_[i] = held_norm_[i + 1];
  }
  held_fresh_fill_ = false;
  for (int i = 0; i < m_; ++i) skip_[i] = 0;
}

// ---------------------------------------------------------------------------------------------
// levels 1..p

void HierarchicalSolver::damp(double band, LevelFactors& factors) {
  // the level's spectrum from T (T^T T has the eigenvalues of the level in its metric), then, in the
  // band, ||T a - beta||^2 + lambda^2 ||a||^2 = ||T_lambda a - beta_lambda||^2 + const with
  // T_lambda^T T_lambda = T^T T + lambda^2 I (= L L^T) and beta_lambda = L^-1 T^T beta (solve_level)
  const int r = factors.rank;
  auto T = tri_factor_.topLeftCorner(r, r);
  T = factors.cod.triangular();
  auto inverse = tri_inverse_.topLeftCorner(r, r);
  upper_triangular_inverse(T, inverse);
  factors.spectrum = LevelSpectrum{r, T.squaredNorm(), inverse.squaredNorm()};
  factors.damping = band > 0.0 ? factors.spectrum.damping(band) : 0.0;
  factors.damped = factors.damping > 0.0;
  if (!factors.damped) return;
  factors.triangular.topLeftCorner(r, r) = T;
  auto gram = factors.damped_factor.topLeftCorner(r, r);
  gram.noalias() = T.transpose() * T;
  gram.diagonal().array() += factors.damping;
  cholesky_in_place(gram);  // L in the lower triangle
}

void HierarchicalSolver::level_row(const Bounds& bounds, int j, Eigen::Ref<Eigen::VectorXd> out) {
  // E_j = [T^-T (Z V_1)^T G_j^T ; Z_k^T G_j^T]  (T_lambda = L^T when damped: T_lambda^-T = L^-1)
  const LevelFactors& level = *lvl_;
  if (level.view.identity)
    out = bounds.G.row(j).transpose();
  else
    out.noalias() = z_block(level.view).transpose() * bounds.G.row(j).transpose();
  const int r = level.rank;
  if (level.identity || r == 0) return;
  if (level.damped)
    level.damped_factor.topLeftCorner(r, r).triangularView<Eigen::Lower>().solveInPlace(out.head(r));
  else
    level.cod.triangular().adjoint().solveInPlace(out.head(r));
}

void HierarchicalSolver::level_direction(const Eigen::Ref<const Eigen::VectorXd>& dw, Eigen::Ref<Eigen::VectorXd> dx) {
  // dx = Zt [T^-1 de; df]
  const LevelFactors& level = *lvl_;
  const int r = level.rank;
  auto t = tmp_n_.head(lvl_dim_);
  t = dw;
  if (!level.identity && r > 0) {
    if (level.damped)
      level.damped_factor.topLeftCorner(r, r).triangularView<Eigen::Lower>().adjoint().solveInPlace(t.head(r));
    else
      level.cod.triangular().solveInPlace(t.head(r));
  }
  if (level.view.identity)
    dx = t;
  else
    dx.noalias() = z_block(level.view) * t;
}

void HierarchicalSolver::level_point(const Eigen::Ref<const Eigen::VectorXd>& w, Eigen::Ref<Eigen::VectorXd> x) {
  level_direction(w, x);
  x += x_ls_.head(n_);
}

void HierarchicalSolver::level_eqp(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> w) {
  // min ||e||^2  s.t.  E_W w = c_W,  minimum-norm w;  c_j = bound_j - G_j x_LS
  const int k = static_cast<int>(held_.size());
  if (k == 0) {
    w.setZero();
    return;
  }
  auto c = c_.head(k);
  for (int i = 0; i < k; ++i) {
    const int j = held_[i].row;
    c[i] = bound_of(j, held_[i].side) - bounds.G.row(j).dot(x_ls_.head(n_));
  }
  ws_.particular(c, w);
  level_minimise(w);
}

void HierarchicalSolver::level_eqp_through(Eigen::Ref<Eigen::VectorXd> w) {
  // as level_eqp with c_W = E_W w, the held rows' values at the point w: w* - w lies in Q2
  if (held_.empty()) {
    w.setZero();
    return;
  }
  ws_.project(w, w);
  level_minimise(w);
}

void HierarchicalSolver::level_minimise(Eigen::Ref<Eigen::VectorXd> w) {
  // w (on the held rows) <- w + Q2 u,  u the minimum-norm minimiser of ||(w + Q2 u)_{1..r}|| = ||e||
  const int d = lvl_dim_, r = lvl_->rank, k = static_cast<int>(held_.size());
  const int free = d - k;
  if (r == d || free == 0) return;  // full-rank level: the particular solution is the minimiser
  if (level_meets_held_rows_freely(w)) return;
  // w = w_p + Q2 u: min || w_p[:r] + Q2[:r, :] u ||, minimum-norm u
  auto B = cod_small_.input(r, free);
  B = ws_.null_space().topRows(r);
  cod_small_.compute(settings_.rank_eps, settings_.rank_eps);
  auto t = rhs_.head(r);
  t = -w.head(r);
  auto u = u_.head(free);
  cod_small_.solve_min_norm(t, u);
  w.noalias() += ws_.null_space() * u;
}

bool HierarchicalSolver::level_meets_held_rows_freely(Eigen::Ref<Eigen::VectorXd> w) {
  // E_W = [E_1 E_2]: the held rows on the level's r directions and on the d - r it leaves free. If
  // E_2 has full row rank k, the rows are met at e = w_{1..r} = 0, and the minimum-norm such w is
  // [0; E_2^+ c] with c = E_W w: a k x (d - r) decomposition instead of one of Q2's r x (d - k)
  // top rows. Only a well-conditioned E_2 takes this path; the general one decides the rest.
  const int d = lvl_dim_, r = lvl_->rank, k = static_cast<int>(held_.size());
  if (k >= r || k > d - r) return false;  // the general path is no larger, or E_2 (d - r columns) cannot have rank k
  auto E2 = cod_small_.input(k, d - r);
  auto c = rhs_.head(k);  // level_minimise's scratch (level_eqp's c_ stays as it was)
  double scale = 0.0;
  for (int i = 0; i < k; ++i) {
    assert(row_stamp_[held_[i].row] == coordinates_);  // every held row entered in these coordinates
    const auto row = row_cache_.col(held_[i].row).head(d);  // E_j
    E2.row(i) = row.tail(d - r).transpose();
    c[i] = row.dot(w);
    scale = std::max(scale, held_norm_[i]);
  }
  if (cod_small_.compute(kFreeRowsConditioning, kFreeRowsConditioning * scale) < k) return false;
  w.head(r).setZero();
  cod_small_.solve_min_norm(c, w.tail(d - r));
  return true;
}

void HierarchicalSolver::refine(const Bounds& bounds, Eigen::Ref<Eigen::VectorXd> w, Eigen::Ref<Eigen::VectorXd> x) {
  // one step of iterative refinement of the held rows: E_W dw = bound_W - G_W x (in x, afresh)
  const int k = static_cast<int>(held_.size());
  if (k == 0) return;
  auto c = c_.head(k);
  for (int i = 0; i < k; ++i) {
    const int j = held_[i].row;
    c[i] = bound_of(j, held_[i].side) - bounds.G.row(j).dot(x);
  }
  auto correction = dw_.head(lvl_dim_);
  ws_.particular(c, correction);
  w += correction;
  level_point(w, x);
}

bool HierarchicalSolver::build_working_set(const Bounds& bounds, const std::vector<Held>& rows, bool only_active) {
  return fill_working_set(bounds, rows, only_active, false);
}

bool HierarchicalSolver::fill_working_set(const Bounds& bounds, const std::vector<Held>& rows, bool only_active,
                                          bool keep_held_rows) {
  // level 0 holds only the rows it may not relax, in the coordinates of its null space; level k
  // holds any inequality row, in the level's w coordinates
  auto wanted = [&](const Held& h) {
    const int j = h.row;
    if (j >= m_ || kind_[j] != kInequality) return false;
    if (least_violation_ && in_objective_[j]) return false;  // a relaxed row is an objective row, not a working row
    const double bound = bound_of(j, h.side);
    if (!std::isfinite(bound)) return false;
    return !only_active || std::abs(gx_[j] - bound) <= kActiveTol * scale_of(bound);
  };
  if (keep_held_rows && held_coordinates_ == coordinates_ && !held_.empty()) {
    // the held rows that `rows` wants on the same side stay, in their order; the others leave by
    // Givens rotations (last first), which cost less than appending the rows after them again
    for (const Held& h : rows)
      if (wanted(h)) wanted_side_[h.row] = static_cast<std::int8_t>(h.side);
    for (int i = static_cast<int>(held_.size()) - 1; i >= 0; --i)
      if (wanted_side_[held_[i].row] != held_[i].side) remove_held(i);
    for (const Held& h : rows) wanted_side_[h.row] = 0;
  } else {
    for (const Held& h : held_) position_[h.row] = -1;
    held_.clear();
  }
  if (held_.empty()) {  // afresh (a fill that keeps no row is one too: no direction of before in Q2)
    ws_.reset(coordinates_dim_);
    held_coordinates_ = coordinates_;
    held_fresh_fill_ = true;
  }
  for (const Held& h : rows)
    if (position_[h.row] < 0 && wanted(h)) hold(h, coordinates_row(bounds, h.row));
  return !held_.empty();
}

std::size_t HierarchicalSolver::canonical_order(const Bounds& bounds) {
  auto by_row = [](const Held& a, const Held& b) { return a.row < b.row; };
  final_rows_.clear();
  for (const Held& h : held_) final_rows_.push_back({canonical_row(bounds, h.row), h.side});
  std::sort(final_rows_.begin(), final_rows_.end(), by_row);
  sorted_.clear();
  for (const Held& h : seed_held_) {
    const auto at = std::lower_bound(final_rows_.begin(), final_rows_.end(), h, by_row);
    if (at != final_rows_.end() && at->row == h.row && at->side == h.side) sorted_.push_back(h);
  }
  const std::size_t from_seed = sorted_.size();
  for (const Held& h : final_rows_)
    if (seed_side_[h.row] != h.side) sorted_.push_back(h);
  return from_seed;
}

void HierarchicalSolver::save_seed_fill() {
  for (const Held& h : seed_held_) seed_side_[h.row] = 0;
  seed_held_ = held_;
  const int k = static_cast<int>(held_.size());
  for (const Held& h : seed_held_) seed_side_[h.row] = static_cast<std::int8_t>(h.side);
  seed_held_norm_.head(k) = held_norm_.head(k);
  seed_ws_.copy_from(ws_);
}

void HierarchicalSolver::restore_seed_fill() {
  for (const Held& h : held_) position_[h.row] = -1;
  held_ = seed_held_;
  const int k = static_cast<int>(held_.size());
  for (int i = 0; i < k; ++i) position_[held_[i].row] = i;
  held_norm_.head(k) = seed_held_norm_.head(k);
  ws_.copy_from(seed_ws_);
  held_coordinates_ = coordinates_;
  held_fresh_fill_ = true;
}

bool HierarchicalSolver::hold(const Held& h, const Eigen::Ref<const Eigen::VectorXd>& v) {
  // dependent when the part of v orthogonal to the held rows is at most dependence_eps times the
  // size v has for a row of norm ||G_j|| (row_scale_ ||G_j|| bounds ||v||): a row that the levels
  // above fix, whose v is rounding, is dependent, whatever direction its rounding points in
  const double size = std::max(v.norm(), row_scale_ * row_norm_[h.row]);
  if (!ws_.append(v, settings_.dependence_eps * size)) return false;
  held_norm_[static_cast<int>(held_.size())] = v.norm();
  position_[h.row] = static_cast<int>(held_.size());
  held_.push_back(h);
  return true;
}

bool HierarchicalSolver::moves_back(const Change& change, double g, double dx_norm) const {
  return change.dir * change.side * g < -kMoving * row_norm_[change.row] * dx_norm;
}

int HierarchicalSolver::moved_back(const Change& change, const Eigen::Ref<const Eigen::VectorXd>& gd,
                                   double dx_norm) const {
  return change.row >= 0 && moves_back(change, gd[change.row], dx_norm) ? change.row : -1;
}

bool HierarchicalSolver::pin_at_bound(const Change& change, const Eigen::Ref<const Eigen::VectorXd>& v) {
  // A row that leaves the working set with a multiplier of the wrong sign, lambda_j < 0, makes the
  // objective decrease along the next step, and by convexity  grad . dx = -lambda_j E_j dx < 0: the
  // step moves it into its bounds. If it moves straight out again, lambda_j was rounding (a level
  // met exactly, e = 0, where the step is the minimum-norm move of the free directions); without
  // this rule drop and re-entry at a zero step repeat forever (Bland's rule cannot help: the row is
  // the only candidate). Likewise at level 0 a relaxable row on its bound that the objective's step
  // moves out once it is inside, and back in once it is relaxed: the least violation has it exactly
  // on its bound. Either way the row is held at its bound and may not leave by its multiplier until
  // the point moves.
  if (!hold({change.row, change.side}, v)) return false;
  held_fresh_fill_ = false;
  pinned_[change.row] = 1;
  ++pins_;
  return true;
}

int HierarchicalSolver::zero_step_row(const Bounds& bounds, const Eigen::Ref<const Eigen::VectorXd>& dx,
                                      double dx_norm, const Change& last, int& side) {
  if (last.row >= 0 && moves_back(last, bounds.G.row(last.row).dot(dx), dx_norm)) return -1;  // the full path pins it
  if (!at_bound_known_) {
    at_bound_.clear();
    off_bound_ = kInf;
    for (int j = 0; j < m_; ++j) {
      if (kind_[j] != kInequality) continue;
      if (bound_at(j, gx_[j]) != 0)
        at_bound_.push_back(j);
      else if (row_norm_[j] > 0.0)
        off_bound_ = std::min(off_bound_, std::min(hi_[j] - gx_[j], gx_[j] - lo_[j]) / row_norm_[j]);
    }
    at_bound_known_ = true;
  }
  // ratio_test's choice is the one among these rows if every step it compares lies below kTie or
  // above 3 kTie: a row with a step above 3 kTie that comes first gives way to the first below
  // kTie (below its step less kTie), and after it changes nothing (no tie, no near-tie). Every
  // other row meets a bound only after a step of at least off_bound_ / ||dx|| (|G_j dx| <= ||G_j||
  // ||dx||, with a margin for its rounding)
  if (at_bound_.empty() || !(off_bound_ > 3.03 * kTie * dx_norm)) return -1;
  Blocking blocking;  // ratio_test on these rows, in the same order
  for (const int j : at_bound_) {
    if (position_[j] >= 0 || skip_[j]) continue;
    double a;
    int s;
    if (!step_to_bound(j, gx_[j], bounds.G.row(j).dot(dx), dx_norm, a, s)) continue;
    if (a >= kTie && a <= 3.0 * kTie) return -1;
    blocking.offer(j, a, s);
  }
  side = blocking.side;
  return blocking.alpha < kTie ? blocking.row : -1;
}

void HierarchicalSolver::unpin() {
  at_bound_known_ = false;
  if (pins_ == 0) return;
  std::fill(pinned_.begin(), pinned_.begin() + m_, 0);
  pins_ = 0;
}

const HierarchicalSolver::LevelFactors& HierarchicalSolver::factors_of(int k, const Level& level,
                                                                       LevelSolution& report) {
  LevelFactors* factors = factors_[k].level == k ? &factors_[k] : factors_[0].level == k ? &factors_[0] : nullptr;
  if (factors == nullptr) {
    const bool chained = chain_.from > 0;
    factors = &factors_[chained ? k : 0];
    Eigen::MatrixXd& zt = chained ? zt_[k + 1] : zt_[z_cur_.basis == &zt_[0] ? 1 : 0];
    decompose(level, *factors, zt);
    factors->level = k;
  }
  report.rank = factors->rank;
  report.sigma_min = factors->sigma_min;
  report.sigma_ratio = factors->sigma_ratio;
  report.spectrum = factors->spectrum;
  report.damping = factors->damping;
  return *factors;
}

void HierarchicalSolver::decompose(const Level& level, LevelFactors& factors, Eigen::MatrixXd& zt) {
  const int d = z_cur_.cols;
  factors.next = z_cur_;
  factors.damped = false;
  factors.damping = 0.0;
  if (level.identity) {  // T = I, V = I: the level takes every direction left
    factors.identity = true;
    factors.rank = d;
    factors.sigma_min = factors.sigma_ratio = 1.0;
    factors.spectrum = LevelSpectrum{d, double(d), double(d)};
    factors.view = z_cur_;
    factors.next.identity = false;
    factors.next.cols = 0;
    return;
  }
  factors.identity = false;
  factors.sigma_min = factors.sigma_ratio = 0.0;
  factors.spectrum = LevelSpectrum{};
  const int rows = static_cast<int>(level.A.rows());
  auto C = factors.cod.input(rows, d);
  if (z_cur_.identity)
    C = level.A;
  else if (rows <= kInnerProductRows)
    C.noalias() = level.A.lazyProduct(z_block(z_cur_));
  else
    C.noalias() = level.A * z_block(z_cur_);
  const double scale = rows > 0 ? level.A.rowwise().norm().maxCoeff() : 0.0;
  const double floor = std::max(settings_.rank_floor * scale, settings_.rank_absolute);
  const int r = rows > 0 ? factors.cod.compute(settings_.rank_eps, floor) : 0;
  factors.rank = r;
  if (r == 0) return;
  factors.sigma_min = factors.cod.pivot(r - 1);
  factors.sigma_ratio = factors.cod.pivot(r - 1) / factors.cod.pivot(0);
  damp(level.band, factors);
  if (z_cur_.identity) {
    tmp_matrix_.setIdentity();
    factors.cod.apply_v_right(tmp_matrix_, zt);
  } else {
    tmp_matrix_.leftCols(d) = z_block(z_cur_);
    factors.cod.apply_v_right(tmp_matrix_.leftCols(d), zt.leftCols(d));
  }
  factors.view = NullSpace{false, &zt, 0, d};
  factors.next = NullSpace{false, &zt, r, d - r};
}

void HierarchicalSolver::end_unconstrained_chain(const std::vector<Level>& levels, const Bounds& bounds,
                                                 Stopwatch& watch) {
  // Every level from `from` on ended at its x_LS: the last point, if it keeps every row, is the
  // hierarchy's solution with no row held (the header's argument).
  const int from = chain_.from, p = static_cast<int>(levels.size()), n = n_, m = m_;
  chain_.from = -1;
  auto gx = gx_.head(m);
  if (!chain_.broken) {
    // usually a row the chain's first step broke is still broken: those rows first, then all of them
    const auto x = x_.head(n);
    bool optimal = true;
    for (int j : chain_.rows) {
      const double g = bounds.G.row(j).dot(x);
      optimal = optimal && g <= hi_[j] && g >= lo_[j];
    }
    if (optimal) {
      gx.noalias() = bounds.G * x;
      optimal = feasible(gx, 0.0);
    }
    solution_.levels[p].time_us += watch.lap();
    if (optimal) {
      for (int k = from; k <= p; ++k) memory_[k].clear();
      return;
    }
  }
  if (settings_.unconstrained_only) {  // the levels would hold a row
    stop_constrained();
    return;
  }
  // solved again from level `from`, as if the chain had not been tried (the factors are kept)
  chain_.allowed = false;
  chain_.broken = false;
  chain_.again = from;
  x_.head(n) = chain_.x.head(n);
  gx = chain_.gx.head(m);
  z_cur_ = chain_.z;
  iterations_left_ = chain_.iterations_left;
  previous_level_ = chain_.seed;
  for (int k = from; k <= p; ++k) {  // as not yet solved; the time the chain spent stays
    LevelSolution& report = solution_.levels[k];
    const double spent = report.time_us;
    report.clear();
    report.time_us = spent;
  }
  bool running = true;
  for (int k = from; k <= p && running; ++k) {
    running = solve_level(k, levels[k - 1], bounds);
    solution_.levels[k].time_us += watch.lap();
  }
}

bool HierarchicalSolver::solve_level(int k, const Level& level, const Bounds& bounds) {
  if (chain_.broken) return true;  // the cap met the unconstrained chain: this level waits for its solve again
  LevelSolution& report = solution_.levels[k];
  const int n = n_, m = m_;
  const int d = z_cur_.cols;
  std::vector<Held>& memory = memory_[k];
  if (d == 0) {  // the levels above leave nothing free
    report.finished = true;
    memory.clear();
    return true;
  }
  auto x = x_.head(n);
  report.available = d;
  // --- the level's decomposition: Zt = Z V = [Z V_1 | Z_k], T
  const LevelFactors& factors = factors_of(k, level, report);
  const int r = factors.rank;
  if (r == 0) {  // nothing this level can move: x and Z stay
    report.finished = true;
    memory.clear();
    return true;
  }
  lvl_ = &factors;
  lvl_dim_ = d;
  const NullSpace next = factors.next;
  // beta = (U^T (b - A x))_{1..r}, and beta_lambda = L^-1 T^T beta when damped (an identity level: Z^T (b - x))
  auto beta = beta_.head(r);
  if (factors.identity) {
    if (z_cur_.identity) {
      beta = level.b - x;
    } else {
      auto difference = tmp_n_.head(n);
      difference = level.b - x;
      beta.noalias() = z_block(z_cur_).transpose() * difference;
    }
  } else {
    auto residual = rhs_.head(level.A.rows());
    residual = level.b;
    residual.noalias() -= level.A * x;
    factors.cod.apply_ut(residual);
    beta = residual.head(r);
    if (factors.damped) {
      auto projected = rhs_.head(r);
      projected.noalias() = factors.triangular.topLeftCorner(r, r).transpose() * beta;
      factors.damped_factor.topLeftCorner(r, r).triangularView<Eigen::Lower>().solveInPlace(projected);
      beta = projected;
    }
  }
  new_coordinates(false);
  at_bound_known_ = false;  // level 0 relaxed and widened bounds, and a seed moves the point
  // ||E_j|| = ||[T^-T (Z V_1)^T G_j; Z_k^T G_j]|| <= (1 + ||T^-1||) ||G_j||  (identity level: T = I, not applied)
  row_scale_ = factors.identity ? 1.0 : 1.0 + std::sqrt(factors.spectrum.inverse_trace);
  const double beta_norm = beta_.head(r).norm();
  // unconstrained minimum-norm solution: x_LS = x + Z V_1 T^-1 beta, i.e. w = 0
  auto w = w_.head(d), w_star = w_star_.head(d), dw = dw_.head(d);
  auto dx = dx_.head(n), x_trial = x_trial_.head(n);
  auto gx = gx_.head(m), gd = gd_.head(m), gtrial = gtmp_.head(m);
  w.setZero();
  w.head(r) = beta_.head(r);
  level_direction(w, dx);
  x_ls_.head(n) = x + dx;
  w.head(r) = -beta_.head(r);  // the start point x_{k-1}: e = -beta, f = 0
  for (const Held& h : held_) position_[h.row] = -1;  // the level above's rows are no longer held
  held_.clear();

  // the level ends at x_LS (one iteration, no row held): the level above's rows go, x and Z move on
  auto end_at_unconstrained_point = [&]() {
    --iterations_left_;
    ++report.iterations;
    w.setZero();
    x = x_ls_.head(n);
    report.finished = true;
    previous_level_.clear();
    z_cur_ = next;
    return true;
  };
  // in the unconstrained chain x_LS is taken untested, and the memory kept for a solve again; a
  // damped level ends the chain: its point depends on where it starts (lambda^2 ||x - x_{k-1}||^2),
  // and the chain's x_{k-1} is not the point the level above would solve to
  if (chain_.from > 0) {
    if (iterations_left_ <= 0 || factors.damped) chain_.broken = true;
    return chain_.broken || end_at_unconstrained_point();
  }
  // the unconstrained point, when it keeps every row, is the level's optimum whatever the seeds:
  // the minimum-norm least squares in the null space of the levels above (one iteration, no row
  // held). The seeded loop below would end there too, after holding and dropping its seeds.
  lvl_ls_within_slack_ = true;
  if (k == chain_.again) {  // solved again after the chain: its start tested this x_LS, which breaks a row
    chain_.again = -1;
    lvl_ls_within_slack_ = chain_.within_slack;
  } else if (iterations_left_ > 0) {
    gtrial.noalias() = bounds.G * x_ls_.head(n);
    lvl_ls_within_slack_ = feasible(gtrial, kBoundSlack);
    if (lvl_ls_within_slack_ && feasible(gtrial, 0.0)) {
      gx = gtrial;
      memory.clear();
      return end_at_unconstrained_point();
    }
    // the chain starts here, unless this x_LS would be its last point (no level below, or none can
    // move: Z_k is empty); what a solve again of this level starts from
    if (chain_.allowed && k + 1 < static_cast<int>(solution_.levels.size()) && next.cols > 0) {
      chain_.from = k;
      chain_.broken = false;
      chain_.rows.clear();
      for (int j = 0; j < m; ++j)  // feasible's rows (none is held here)
        if (kind_[j] == kInequality && (gtrial[j] > hi_[j] || gtrial[j] < lo_[j])) chain_.rows.push_back(j);
      chain_.z = z_cur_;
      chain_.iterations_left = iterations_left_;
      chain_.x.head(n) = x;
      chain_.gx.head(m) = gx;
      chain_.seed = previous_level_;
      chain_.within_slack = lvl_ls_within_slack_;
      return end_at_unconstrained_point();
    }
  }
  if (settings_.unconstrained_only) return stop_constrained();  // the level would hold a row
  // nothing of the level above may steer this one: per-level marks start clean
  std::fill(weak_tried_.begin(), weak_tried_.begin() + m, 0);
  std::fill(skip_.begin(), skip_.begin() + m, 0);
  std::fill(pinned_.begin(), pinned_.begin() + m, 0);
  pins_ = 0;
  last_ = Change{};
  degenerate_steps_ = 0;
  bool at_optimum_of_working_set = false;
  // w is level_eqp's point of the working set as built (in canonical order, afresh), and nothing
  // moved since: then it is the canonical point below, bit for bit
  bool eqp_point = false;
  // --- the seeds. The cold seed: the rows the level above held, factorised afresh (and kept). The
  // warm seed: those rows, then the rows of last call's working set at this level that they lack,
  // ascending. A seed's equality-constrained optimum, if feasible, is the start point.
  build_working_set(bounds, previous_level_, false);
  save_seed_fill();
  seed_.clear();
  if (settings_.warm_start) {
    seed_ = seed_held_;
    for (const Held& h : memory)
      if (h.row < m && position_[h.row] < 0) seed_.push_back(h);
    std::sort(seed_.begin() + static_cast<std::ptrdiff_t>(seed_held_.size()), seed_.end(),
              [](const Held& a, const Held& b) { return a.row < b.row; });
  }
  auto try_seed = [&]() {
    if (held_.empty() || iterations_left_ <= 0) return false;
    --iterations_left_;
    ++report.iterations;
    level_eqp(bounds, w_star);
    level_point(w_star, x_trial);
    gtrial.noalias() = bounds.G * x_trial;
    if (!feasible(gtrial, kBoundSlack)) return false;
    w = w_star;
    x = x_trial;
    gx = gtrial;
    eqp_point = true;
    at_bound_known_ = false;
    return true;
  };
  // the warm seed first (its own rows appended to the cold seed's fill); when it fails, exactly the
  // cold start (so that a failed guess leaves no trace in the path): the cold seed's fill again,
  // then those of its rows still active
  if (seed_.size() > seed_held_.size()) {
    fill_working_set(bounds, seed_, false, true);
    // a warm seed that holds no row more (its rows dependent, or the set full) is the cold seed
    if (held_.size() > seed_held_.size()) {
      at_optimum_of_working_set = try_seed();
      if (!at_optimum_of_working_set) restore_seed_fill();
    }
  }
  if (!at_optimum_of_working_set) {
    at_optimum_of_working_set = try_seed();
    // the active ones of the rows just factorised (all of them, usually): they stay factorised
    if (!at_optimum_of_working_set) fill_working_set(bounds, previous_level_, true, true);
  }

  bool converged = false;
  while (true) {
    if (!at_optimum_of_working_set) {
      if (iterations_left_ <= 0) break;
      --iterations_left_;
      ++report.iterations;
      eqp_point = false;
      w_star = w;
      level_eqp_through(w_star);  // a step in the null space of the held rows
      dw = w_star - w;
      level_direction(dw, dx);
      const double dx_norm = dx.norm();
      const Change last = last_;
      last_ = Change{};
      if (dx_norm <= kNullStep * (1.0 + x.norm() + x_ls_.head(n).norm())) {
        at_optimum_of_working_set = true;  // already there (up to rounding)
        continue;
      }
      // a step of length zero, at a degenerate point: the blocking row is held and the point stays
      // (a step below kTie too: it is rounding, and a zero step for Bland's rule and the pins);
      // with every direction held (a vertex) the next step is null, so the set's optimum is here
      if (int side = 0, j = zero_step_row(bounds, dx, dx_norm, last, side); j >= 0) {
        ++degenerate_steps_;
        if (hold({j, side}, coordinates_row(bounds, j))) {
          held_fresh_fill_ = false;
          for (int i = 0; i < m; ++i) skip_[i] = 0;
          at_optimum_of_working_set = static_cast<int>(held_.size()) == d;
        } else {
          skip_[j] = 1;
        }
        continue;
      }
      gd.noalias() = bounds.G * dx;
      if (moved_back(last, gd, dx_norm) >= 0) {  // the row that just left: its multiplier was rounding
        const auto v = coordinates_row(bounds, last.row);
        if (pin_at_bound(last, v)) {
          at_optimum_of_working_set = true;  // the working set and the point of before the drop
          continue;
        }
      }
      double alpha = 1.0;
      int side = 0;
      const int j = ratio_test(gx, gd, dx_norm, alpha, side);
      if (j >= 0) {
        w += alpha * dw;
        x += alpha * dx;
        gx += alpha * gd;
        degenerate_steps_ = alpha > 0.0 ? 0 : degenerate_steps_ + 1;
        if (alpha > 0.0) unpin();
        const auto v = coordinates_row(bounds, j);
        if (hold({j, side}, v)) {
          held_fresh_fill_ = false;
          for (int i = 0; i < m; ++i) skip_[i] = 0;
        } else {
          skip_[j] = 1;  // dependent on the working rows: a step that keeps them moves it by rounding only
        }
        continue;
      }
      w = w_star;
      level_point(w, x);
      gx += gd;  // G x up to rounding; the canonical point and finish() take fresh products
      unpin();
      at_optimum_of_working_set = true;
    }
    const int held = static_cast<int>(held_.size());
    if (held == 0) {
      converged = true;
      break;
    }
    // multipliers of  grad + E_W^T lambda = 0,  grad = [e; 0]
    auto grad = grad_.head(d);
    grad.setZero();
    grad.head(r) = w.head(r);
    const double grad_norm = grad.norm();
    // multipliers are measured against the level's own gradient scale ||e_0|| = ||beta||: when the
    // level is met exactly (e = 0 up to rounding) they are rounding too and nothing leaves
    const double grad_ref = std::max(grad_norm, beta_norm);
    int drop = -1;
    double worst = 0.0;
    lambda_.head(held).setZero();
    if (grad_norm > 0.0 && grad_ref > 0.0) {
      auto lambda = lambda_.head(held);
      ws_.multipliers(grad, lambda);
      const bool bland = degenerate_steps_ >= kDegenerateSteps;
      for (int i = 0; i < held; ++i) {
        const double mu = held_[i].side * lambda[i] * held_norm_[i] / grad_ref;  // >= 0 at the optimum
        if (pinned_[held_[i].row]) continue;
        if (mu < -settings_.dual_tol && (drop < 0 || (bland ? held_[i].row < held_[drop].row : mu < worst))) {
          drop = i;
          worst = mu;
        }
      }
    }
    if (drop < 0) {
      // a held row with a zero multiplier is not needed by the level's optimum: it goes if the
      // point without it is feasible (minimum-norm again in the free directions), so the working
      // set does not depend on whether the path met the row; each row is tried once per level
      int weak = -1;
      for (int i = 0; i < held; ++i) {
        const int row = held_[i].row;
        if (weak_tried_[row]) continue;
        const double mu = grad_ref > 0.0 ? held_[i].side * lambda_[i] * held_norm_[i] / grad_ref : 0.0;
        if (std::abs(mu) <= settings_.dual_tol && (weak < 0 || row < held_[weak].row)) weak = i;
      }
      if (weak < 0 || iterations_left_ <= 0) {
        converged = true;
        break;
      }
      if (held == 1 && !lvl_ls_within_slack_) {  // without it the point is x_LS, which breaks a row
        weak_tried_[held_[weak].row] = 1;
        continue;
      }
      --iterations_left_;
      ++report.iterations;
      const Held kept = held_[weak];
      weak_tried_[kept.row] = 1;
      remove_held(weak);
      w_star = w;
      level_eqp_through(w_star);
      level_point(w_star, x_trial);
      // usually the row that left is what the minimum-norm point violates: test it first
      const double g_kept = bounds.G.row(kept.row).dot(x_trial), bound_kept = bound_of(kept.row, kept.side);
      bool ok = kept.side > 0 ? g_kept <= bound_kept + kBoundSlack * scale_of(bound_kept)
                              : g_kept >= bound_kept - kBoundSlack * scale_of(bound_kept);
      if (ok) {
        gtrial.noalias() = bounds.G * x_trial;
        ok = feasible(gtrial, kBoundSlack);
      }
      if (ok) {
        w = w_star;
        x = x_trial;
        gx = gtrial;
        eqp_point = false;
        unpin();
      } else {  // it is needed after all: hold it again
        const auto v = coordinates_row(bounds, kept.row);
        hold(kept, v);
      }
      continue;  // at the optimum of the (possibly smaller) working set: multipliers again
    }
    last_ = Change{held_[drop].row, held_[drop].side, -1, true};
    remove_held(drop);
    at_optimum_of_working_set = false;
  }

  if (!converged) {  // capped: x is feasible and keeps every level above; this one is unfinished
    report.capped = true;
    solution_.status = SolveStatus::capped;
    solution_.capped_level = k;
    for (const Held& h : held_) report.active.push_back(h.row);
    std::sort(report.active.begin(), report.active.end());
    if (settings_.warm_start) {
      memory = held_;
      std::sort(memory.begin(), memory.end(), [](const Held& a, const Held& b) { return a.row < b.row; });
    }
    return false;
  }
  // canonical point: the final working set in canonical order (the cold seed's rows it holds, in
  // the seed's order, then the others ascending), factorised from the cold seed's fill (a function
  // of this call's inputs) less the seed rows the set lacks: the path that found the set leaves no
  // trace in x
  const std::size_t from_seed = canonical_order(bounds);
  bool same = eqp_point && held_fresh_fill_ && sorted_.size() == held_.size();
  for (std::size_t i = 0; same && i < sorted_.size(); ++i) same = sorted_[i].row == held_[i].row;
  if (same) {  // the path factorised these rows afresh, in this order, and took their level_eqp point
    w_star = w;
    x_trial = x;
  } else {
    if (from_seed > 0) {
      restore_seed_fill();
      fill_working_set(bounds, sorted_, false, true);  // the seed rows it holds stay: the others are appended
    } else {
      build_working_set(bounds, sorted_, false);
    }
    level_eqp(bounds, w_star);
    level_point(w_star, x_trial);
  }
  refine(bounds, w_star, x_trial);
  gtrial.noalias() = bounds.G * x_trial;
  // a fresh factorisation moves x by rounding, and G x was updated incrementally: a row that sat
  // exactly at its bound without being held can end up outside it; hold it too (this depends on the
  // canonical point only, not on the path)
  for (int pass = 0; pass < kRepairPasses; ++pass) {
    const Held out = most_violated(gtrial);
    if (out.row < 0 || !hold(out, coordinates_row(bounds, out.row))) break;  // unless dependent: its violation is rounding
    level_eqp(bounds, w_star);
    level_point(w_star, x_trial);
    refine(bounds, w_star, x_trial);
    gtrial.noalias() = bounds.G * x_trial;
  }
  if (feasible(gtrial, 1e3 * kBoundSlack)) {
    w = w_star;
    x = x_trial;
    gx = gtrial;
  }
  report.finished = true;
  const double e = w.head(r).norm();
  report.limited = e > settings_.feasibility_tol * (1.0 + beta_norm);
  for (const Held& h : held_) report.active.push_back(h.row);
  std::sort(report.active.begin(), report.active.end());
  previous_level_ = held_;
  if (settings_.warm_start) memory = held_;
  z_cur_ = next;
  return true;
}

// ---------------------------------------------------------------------------------------------

void HierarchicalSolver::finish(const std::vector<Level>& levels) {
  const int n = n_, m = m_;
  auto x = x_.head(n);
  solution_.x = x;
  for (std::size_t k = 0; k < levels.size(); ++k) {
    const Level& level = levels[k];
    if (level.identity) {
      solution_.levels[k + 1].residual = (x - level.b).norm();
    } else {
      auto residual = rhs_.head(level.b.size());
      residual = level.b;
      residual.noalias() -= level.A * x;
      solution_.levels[k + 1].residual = residual.norm();
    }
    QPWBC_REQUIRE(std::isfinite(solution_.levels[k + 1].residual),
                  "levels[" + std::to_string(k) + "]: NaN or inf in A or b");
  }
  solution_.levels[0].residual = m > 0 ? solution_.relaxation.norm() : 0.0;
  int total = 0;
  for (std::size_t k = 0; k <= levels.size(); ++k) total += solution_.levels[k].iterations;
  solution_.iterations = total;
}

}  // namespace qpwbc
