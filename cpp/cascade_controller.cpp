#include "cascade_controller.hpp"

#include <cmath>
#include <limits>
#include <utility>

#include "stopwatch.hpp"

namespace qpwbc {

namespace {
int total_rows(const std::vector<std::shared_ptr<JointLimit>>& limits) {
  int rows = 0;
  for (const auto& limit : limits) rows += limit->rows();
  return rows;
}
}  // namespace

CascadeController::CascadeController(int n, std::vector<std::shared_ptr<TaskLevel>> levels,
                                     std::vector<std::shared_ptr<JointLimit>> limits, CascadeSettings settings,
                                     std::shared_ptr<const BaseActuation> base)
    : base_(n, std::move(base)),
      n_(base_.variables()),
      levels_(std::move(levels)),
      limits_(std::move(limits)),
      settings_(settings),
      solver_(n_, total_rows(limits_) + base_.rows(), settings.solver),
      limit_reports_(limits_.size()) {
  const int rows = total_rows(limits_) + base_.rows(), na = base_.system_size(), k = n_ - na;
  G_.setZero(rows, n_);
  lo_.resize(rows);
  hi_.resize(rows);
  relaxable_.setConstant(rows, false);  // the base rows are hard
  int at = 0;
  for (const auto& limit : limits_) {
    relaxable_.segment(at, limit->rows()).setConstant(limit->relaxable());
    at += limit->rows();
  }
  final_matrix_.setZero(na, n_);
  final_target_.resize(na);
  start_.resize(n_);
  if (k > 0) {
    for (const auto& level : levels_) padded_.emplace_back(RowMatrixXd::Zero(level->rows(), n_));
    thrust_matrix_.setZero(k, n_);
    thrust_matrix_.rightCols(k).setIdentity();
    thrust_target_.setZero(k);
  }
  command_ = command_for(n, levels_, base_.actuation());
  views_.reserve(levels_.size() + 2);
}

void CascadeController::assemble(const RobotSample& sample, const ControlledSystem& system) {
  const int na = system.size();
  for (const auto& level : levels_) level->assemble(sample, system);
  int at = 0;
  for (const auto& limit : limits_) {
    const int m = limit->rows();
    limit->bounds(sample, system, G_.middleRows(at, m).leftCols(na), lo_.segment(at, m), hi_.segment(at, m));
    at += m;
  }
  base_.bounds(system, G_.bottomRows(base_.rows()), lo_.tail(base_.rows()), hi_.tail(base_.rows()));
  // A joint past a limit can make a row empty (lo > hi: its two viability sides disagree). Its least
  // violation, min s with lo - s <= G x <= hi + s, is at the midpoint: the row becomes that equality,
  // which level 0 then relaxes by as little as possible.
  for (Eigen::Index i = 0; i < lo_.size(); ++i) {
    if (lo_(i) > hi_(i)) lo_(i) = hi_(i) = 0.5 * (lo_(i) + hi_(i));
  }
  auto final_matrix = final_matrix_.leftCols(na);
  if (settings_.final_level == FinalLevel::inertia) {
    // Gamma^T A*^-1 Gamma = (x - x_0)^T A* (x - x_0) = ||L^T (x - x_0)||^2
    final_matrix = system.actuated_inertia_llt().matrixU();
    final_target_.noalias() = final_matrix * system.zero_force_acceleration();
  } else {  // ||Gamma||^2 = ||A* x + h*||^2
    final_matrix = system.actuated_inertia();
    final_target_ = -system.actuated_bias();
  }
  views_.clear();
  for (std::size_t i = 0; i < levels_.size(); ++i) {
    const TaskLevel& level = *levels_[i];
    if (padded_.empty()) {
      views_.push_back(Level{level.matrix(), level.target(), level.identity(n_)});
    } else {
      padded_[i].leftCols(na) = level.matrix();
      views_.push_back(Level{padded_[i], level.target(), false});
    }
  }
  views_.push_back(Level{final_matrix_, final_target_, false});
  if (!padded_.empty()) views_.push_back(Level{thrust_matrix_, thrust_target_, false});
}

bool CascadeController::holds_hard_rows(const VectorXd& x) const {
  const double tolerance = solver_.settings().feasibility_tol;
  for (Eigen::Index i = 0; i < G_.rows(); ++i) {
    if (relaxable_(i)) continue;
    const double value = G_.row(i).dot(x);
    if (value < lo_(i) - tolerance * (1 + std::abs(lo_(i))) || value > hi_(i) + tolerance * (1 + std::abs(hi_(i))))
      return false;
  }
  return true;
}

const Command& CascadeController::solve(const RobotSample& sample) {
  Stopwatch watch;
  StageTimes& times = command_.times;
  const ControlledSystem& system = base_.update(sample);
  assemble(sample, system);
  base_.start(system, start_);
  times.tasks = watch.lap();
  const Bounds bounds{G_, lo_, hi_, relaxable_};
  const Solution& solution = solver_.solve(views_, bounds, start_);
  // the hard rows are checked, not trusted: if the solver's point breaks one, the least-violation
  // point alone is taken, and failing that Gamma = 0 (inside every torque box)
  command_.fallback = Fallback::none;
  const VectorXd* x = &solution.x;
  if (!holds_hard_rows(solution.x)) {
    views_.clear();
    const Solution& least = solver_.solve(views_, bounds, start_);
    command_.fallback = holds_hard_rows(least.x) ? Fallback::least_violation : Fallback::zero_torque;
    x = command_.fallback == Fallback::least_violation ? &least.x : &start_;
    solver_.reset();  // a failed working set is no guess for the next step
  }
  times.solver = watch.lap();
  base_.output_variables(system, *x, command_);
  // levels[0] of the solution is the least violation; levels[k + 1] the k-th task level
  const bool solved = command_.fallback == Fallback::none;
  for (std::size_t k = 0; k < levels_.size(); ++k) {
    LevelReport& report = command_.levels[k];
    if (!solved) {  // the fallback controls no level on purpose
      report.rank = 0;
      report.smallest = 0.0;
      report.condition = std::numeric_limits<double>::infinity();
      report.residual = levels_[k]->residual(command_.acceleration);
      report.limited = report.bounded = true;
      times.levels[k] = 0.0;
      continue;
    }
    const LevelSolution& outcome = solution.levels[k + 1];
    report.rank = outcome.rank;
    report.smallest = outcome.sigma_min;
    report.condition = outcome.sigma_ratio > 0 ? 1.0 / outcome.sigma_ratio : std::numeric_limits<double>::infinity();
    report.residual = levels_[k]->residual(command_.acceleration);
    report.limited = outcome.limited;
    report.bounded = !outcome.active.empty();
    times.levels[k] = outcome.time_us;
  }
  times.least_violation = solver_.solution().levels[0].time_us;
  for (std::size_t i = 0; i < limits_.size(); ++i)
    limits_[i]->report(sample, command_.torque, command_.acceleration, limit_reports_[i]);
  times.output = watch.lap();
  return command_;
}

}  // namespace qpwbc
