#include "cascade_controller.hpp"

#include <algorithm>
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

/// The settings of the full solve (`only` false) or of a closed chain's motion alone (true: it stops
/// where a row would have to be held or relaxed, and so always tries the chain). The full
/// solve tries the unconstrained chain only with unilateral contacts. Over the shipped scenarios'
/// closed loops and 30 hard states each, it succeeded on 2,000 of the 2,095 steps with such contacts
/// that started one (a contact row that the centre-of-mass level's step breaks and the levels below
/// take back), and on 1 of the 4,432 without (joint limits, hard states), where each failure costs
/// its levels' unconstrained points (2.9 % of a limit-active bench_talos step).
SolverSettings solver_settings(SolverSettings settings, bool only, bool contact_rows) {
  settings.unconstrained_only = only;
  settings.unconstrained_chain = settings.unconstrained_chain && contact_rows;
  return settings;
}
}  // namespace

CascadeController::CascadeController(int n, std::vector<std::shared_ptr<TaskLevel>> levels,
                                     std::vector<std::shared_ptr<JointLimit>> limits, CascadeSettings settings,
                                     std::shared_ptr<const BaseActuation> base,
                                     std::shared_ptr<const ContactSet> contacts)
    : base_(n, std::move(base), std::move(contacts)),
      n_(base_.variables()),
      levels_(std::move(levels)),
      limits_(std::move(limits)),
      settings_(settings),
      solver_(n_, total_rows(limits_) + base_.rows() + base_.contact_limit_rows(),
              solver_settings(settings.solver, false, base_.contact_limit_rows() > 0)) {
  const int rows = total_rows(limits_) + base_.rows() + base_.contact_limit_rows(), na = base_.system_size(),
            internal = base_.internal();
  if (base_.closes_chain()) {
    motion_solver_.emplace(na, rows, solver_settings(settings.solver, true, base_.contact_limit_rows() > 0));
    motion_views_.reserve(levels_.size() + 1);
    motion_z_.setZero(n_);
    // the full problem is solved on some steps only: sized now, not in the control loop
    int level_rows = n_;  // the joint-basis, final and internal levels have at most n_ rows
    for (const auto& level : levels_) level_rows = std::max(level_rows, level->rows());
    solver_.reserve_for(rows, level_rows, static_cast<int>(levels_.size()) + 2);
  }
  G_.setZero(rows, n_);  // each limit writes its rows whole, the columns on nu included
  system_variables_.setZero(na);
  start_.setZero(n_);
  for (const auto& level : levels_) monitors_.emplace_back(settings.robustness.for_level(level->band()));
  metric_levels_.resize(levels_.size());
  joint_targets_.resize(levels_.size());
  for (std::size_t k = 0; k < levels_.size(); ++k) {
    metric_levels_[k].setZero(levels_[k]->rows(), n_);
    joint_targets_[k].setZero(levels_[k]->rows());
  }
  lo_.resize(rows);
  hi_.resize(rows);
  relaxable_.setConstant(rows, false);  // the base rows are hard
  int at = 0;
  for (const auto& limit : limits_) {
    relaxable_.segment(at, limit->rows()).setConstant(limit->relaxable());
    at += limit->rows();
  }
  relaxable_.tail(base_.contact_limit_rows()).setConstant(true);  // a contact that cannot hold slips
  final_matrix_.setZero(na, n_);
  final_target_.resize(na);
  internal_matrix_.setZero(internal, n_);
  internal_matrix_.rightCols(internal).setIdentity();
  internal_target_.setZero(internal);
  command_ = command_for(n, levels_, base_.actuation());
  base_.size_contacts(command_);
  command_.report.limits.resize(limits_.size());
  for (std::size_t i = 0; i < limits_.size(); ++i)  // a report lists at most every joint of its limit
    command_.report.limits[i].joints.reserve(static_cast<std::size_t>(limits_[i]->rows()));
  command_.pack();  // sizes outputs, once
  views_.reserve(levels_.size() + 2);
}

void CascadeController::reset() {
  solver_.reset();
  if (motion_solver_) motion_solver_->reset();
  for (LevelMonitor& monitor : monitors_) monitor.reset();
}

void CascadeController::assemble(RobotSample& sample, const ControlledSystem& system) {
  const int na = system.size(), internal = base_.internal(), base_rows = base_.rows(),
            contact_rows = base_.contact_limit_rows(), limit_rows = int(G_.rows()) - base_rows - contact_rows;
  const auto& llt = system.actuated_inertia_llt();  // A_a = L L^T = U^T U
  const auto U = llt.matrixU();
  const RowMatrixXd& U_inverse = system.actuated_inverse_factor();
  for (std::size_t k = 0; k < levels_.size(); ++k) {
    TaskLevel& level = *levels_[k];
    level.assemble(sample, system);
    if (level.is_identity()) continue;  // its matrix in z is U^-1 itself (views_ below)
    if (level.is_joint_basis()) {  // A = P: [P P_perp]^T (P U^-1 z - b) = [U^-1 z - P^T b; -P_perp^T b]
      const JointMap& map = *system.joint_map();
      metric_levels_[k].topLeftCorner(na, na) = U_inverse;  // [U^-1 0; 0 0]: the rows below stay zero
      joint_targets_[k].head(na).noalias() = map.basis->transpose() * level.target();
      joint_targets_[k].tail(internal).noalias() = map.internal->transpose() * level.target();
      continue;
    }
    metric_levels_[k].leftCols(na).noalias() = level.matrix() * U_inverse;  // dense: its lower zeros are stored
  }
  int at = 0;
  for (const auto& limit : limits_) {
    const int m = limit->rows();
    limit->metric_bounds(sample, system, U_inverse, G_.middleRows(at, m), lo_.segment(at, m), hi_.segment(at, m));
    at += m;
  }
  base_.metric_bounds(system, G_.middleRows(limit_rows, base_rows).leftCols(na),
                      G_.middleRows(limit_rows, base_rows).rightCols(internal), lo_.segment(limit_rows, base_rows),
                      hi_.segment(limit_rows, base_rows));
  base_.contact_bounds(U_inverse, G_.bottomRows(contact_rows), lo_.tail(contact_rows), hi_.tail(contact_rows));
  // A joint past a limit can make a row empty (lo > hi: its two viability sides disagree). Its least
  // violation, min s with lo - s <= G x <= hi + s, is at the midpoint: the row becomes that equality,
  // which level 0 then relaxes by as little as possible.
  for (Eigen::Index i = 0; i < lo_.size(); ++i) {
    if (lo_(i) > hi_(i)) lo_(i) = hi_(i) = 0.5 * (lo_(i) + hi_(i));
  }
  base_.start(system, system_variables_, start_.tail(internal));
  start_.head(na).noalias() = U * system_variables_;  // z_0 = U x_0
  views_.clear();
  for (std::size_t k = 0; k < levels_.size(); ++k) {
    const TaskLevel& level = *levels_[k];
    const VectorXd& target = level.is_joint_basis() ? joint_targets_[k] : level.target();
    const ConstRowMatrixRef matrix =
        level.is_identity() ? ConstRowMatrixRef(U_inverse) : ConstRowMatrixRef(metric_levels_[k]);
    views_.push_back(Level{matrix, target, false, monitors_[k].band()});
  }
  if (settings_.final_level == FinalLevel::inertia) {  // f^T A_a^-1 f = ||z - z_0||^2
    if (internal == 0) {
      views_.push_back(Level{final_matrix_, start_, true});
    } else {
      final_matrix_.leftCols(na).setIdentity();
      views_.push_back(Level{final_matrix_, start_.head(na), false});
    }
  } else {  // ||f||^2 = ||U^T z + h_a||^2
    final_matrix_.leftCols(na) = U.transpose();
    final_target_ = -system.actuated_bias();
    views_.push_back(Level{final_matrix_, final_target_, false});
  }
  // min ||nu||^2 (= ||u||^2 less what f_b fixes): the allocation left free by more thrusters than directions
  if (internal > 0) views_.push_back(Level{internal_matrix_, internal_target_, false});
  if (!motion_solver_) return;
  // the motion alone: each level on z (a joint-basis level's U^-1 against P^T b), then min ||z - z_0||^2
  motion_views_.clear();
  for (std::size_t k = 0; k < levels_.size(); ++k) {
    const TaskLevel& level = *levels_[k];  // in a closed chain a posture is joint-basis, never the identity
    const double band = monitors_[k].band();
    if (level.is_joint_basis())
      motion_views_.push_back(Level{U_inverse, joint_targets_[k].head(na), false, band});
    else
      motion_views_.push_back(Level{metric_levels_[k].leftCols(na), level.target(), false, band});
  }
  if (settings_.final_level == FinalLevel::inertia)
    motion_views_.push_back(Level{U_inverse, start_.head(na), true});
  else
    motion_views_.push_back(Level{final_matrix_.leftCols(na), final_target_, false});
}

const Solution* CascadeController::solve_motion() {
  const int na = base_.system_size();
  if (!G_.rightCols(base_.internal()).allFinite()) return nullptr;  // the full solve names the row
  const Bounds bounds{G_.leftCols(na), lo_, hi_, relaxable_};
  const Solution& solution = motion_solver_->solve(motion_views_, bounds, start_.head(na));
  if (solution.status != SolveStatus::ok) return nullptr;  // a row had to be held or relaxed
  motion_z_.head(na) = solution.x;  // the tail, nu, stays 0
  return &solution;
}

bool CascadeController::holds_hard_rows(const VectorXd& z) const {
  const double tolerance = solver_.settings().feasibility_tol;
  for (Eigen::Index i = 0; i < G_.rows(); ++i) {
    if (relaxable_(i)) continue;
    const double value = G_.row(i).dot(z);
    if (value < lo_(i) - tolerance * (1 + std::abs(lo_(i))) || value > hi_(i) + tolerance * (1 + std::abs(hi_(i))))
      return false;
  }
  return true;
}

const Command& CascadeController::solve(RobotSample& sample) {
  Stopwatch watch;
  StepReport& step = command_.report;
  StageTimes& times = step.times;
  step.sample = sample.times();
  const double reduced = sample.times().reduction;
  const ControlledSystem& system = base_.update(sample);
  times.reduction = sample.times().reduction - reduced;  // free floating, on the state's first use
  assemble(sample, system);
  times.tasks = watch.lap() - times.reduction;
  const Bounds bounds{G_, lo_, hi_, relaxable_};
  // a closed chain's motion alone first (see the header); it frees no internal direction to a level
  const Solution* motion = motion_solver_ ? solve_motion() : nullptr;
  const Solution* solution = motion ? motion : &solver_.solve(views_, bounds, start_);
  const int internal_free = motion ? 0 : base_.internal();
  // the hard rows are checked, not trusted: if the solver's point breaks one, the least-violation
  // point alone is taken, and failing that Gamma = 0 (inside every torque box)
  step.fallback = Fallback::none;
  const VectorXd* z = motion ? &motion_z_ : &solution->x;
  if (!holds_hard_rows(*z)) {
    views_.clear();
    solution = &solver_.solve(views_, bounds, start_);
    step.fallback = holds_hard_rows(solution->x) ? Fallback::least_violation : Fallback::zero_torque;
    z = step.fallback == Fallback::least_violation ? &solution->x : &start_;
    solver_.reset();  // a failed working set is no guess for the next step
  }
  times.solver = watch.lap();
  const int na = system.size();
  system_variables_.noalias() = system.actuated_inverse_factor() * z->head(na);  // x = U^-1 z
  base_.output_variables(system, system_variables_, z->tail(base_.internal()), command_);
  // the torque box exactly: what rounding left outside it goes onto the bound, and qdd follows
  bool moved = false;
  for (const auto& limit : limits_) moved = limit->hold_torques(command_.torque) || moved;
  if (moved) base_.resend(system, command_);
  // levels[0] of the solution is the least violation; levels[k + 1] the k-th task level
  const bool solved = step.fallback == Fallback::none;
  for (std::size_t k = 0; k < levels_.size(); ++k) {
    LevelReport& report = step.levels[k];
    if (!solved) {  // the fallback controls no level on purpose
      report.rank = 0;
      report.smallest = 0.0;
      report.condition = std::numeric_limits<double>::infinity();
      report.ratio = 1.0;
      report.damping = 0.0;
      report.status = monitors_[k].status();
      report.residual = levels_[k]->residual(command_.acceleration);
      report.limited = report.bounded = true;
      times.levels[k] = 0.0;
      continue;
    }
    const LevelSolution& outcome = solution->levels[k + 1];
    report.rank = outcome.rank;
    report.smallest = outcome.sigma_min;
    report.condition = outcome.sigma_ratio > 0 ? 1.0 / outcome.sigma_ratio : std::numeric_limits<double>::infinity();
    report.residual = levels_[k]->residual(command_.acceleration);
    report.ratio = outcome.spectrum.ratio();
    report.damping = outcome.spectrum.rank ? std::sqrt(outcome.damping / outcome.spectrum.mean()) : 0.0;
    // the internal torques nu are free at every task level (no task row reads them), so a level can
    // control at most the available directions less theirs
    const int reachable = std::max(0, std::min(report.rows, outcome.available - internal_free));
    report.status = monitors_[k].update(outcome.spectrum, outcome.rank < reachable);
    report.limited = outcome.limited;
    report.bounded = !outcome.active.empty();
    times.levels[k] = outcome.time_us;
  }
  times.least_violation = solution->levels[0].time_us;  // the least-violation solve's after a fallback
  step.relaxed = solution->levels[0].limited;
  step.iterations = solution->iterations;
  step.capped = solution->capped_level >= 0;
  for (std::size_t i = 0; i < limits_.size(); ++i)
    limits_[i]->report(sample, command_.torque, command_.acceleration, step.limits[i]);
  command_.pack();
  times.output = watch.lap();
  return command_;
}

}  // namespace qpwbc
