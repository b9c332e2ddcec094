#include "analytic_controller.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include "stopwatch.hpp"
#include "triangular_inverse.hpp"

namespace qpwbc {

AnalyticController::AnalyticController(int n, std::vector<std::shared_ptr<TaskLevel>> levels,
                                       AnalyticSettings settings, std::shared_ptr<const BaseActuation> base,
                                       std::shared_ptr<const ContactSet> contacts)
    : base_(n, std::move(base), std::move(contacts)),
      n_(base_.system_size()),
      levels_(std::move(levels)),
      settings_(settings) {
  command_ = command_for(n, levels_, base_.actuation());
  base_.size_contacts(command_);
  command_.pack();  // sizes outputs, once
  for (const auto& level : levels_) monitors_.emplace_back(settings.robustness.for_level(level->band()));
  work_.resize(levels_.size());
  generalized_force_.resize(n_);
  nullspace_.resize(n_, n_);
  controlled_.resize(n_, n_);
  joint_acceleration_.resize(n_);
  metric_step_.resize(n_);
}

void AnalyticController::reset() {
  for (LevelMonitor& monitor : monitors_) monitor.reset();
}

namespace {
/// Q F (`basis` = Q), or F itself when the level is not restricted (`basis` null).
void in_basis(const MatrixXd* basis, const RowMatrixXd& factor, MatrixXd& out) {
  if (basis) {
    out.noalias() = *basis * factor;
  } else {
    out = factor;
  }
}
}  // namespace

LevelSpectrum AnalyticController::invert(const MatrixXd* basis, double band, LevelWork& work,
                                         LevelReport& report) const {
  const MatrixXd& S = report.decomposed;
  const int size = int(S.rows());
  const double nan = std::numeric_limits<double>::quiet_NaN();
  LevelSpectrum spectrum;
  double lambda2 = 0.0;
  work.decomposed_llt.compute(S);
  bool every_kept = false;
  if (size && work.decomposed_llt.info() == Eigen::Success) {
    work.inverse_factor.resize(size, size);
    upper_triangular_inverse(work.decomposed_llt.matrixLLT().transpose(), work.inverse_factor);  // R^-1: S^-1 = R^-1 R^-T
    spectrum = LevelSpectrum{size, S.trace(), work.inverse_factor.squaredNorm()};
    // s_min >= 1 / tr S^-1 and s_max <= tr S
    every_kept = 1.0 / spectrum.inverse_trace >
                 std::max(settings_.eps * settings_.eps * spectrum.trace, settings_.floor * settings_.floor);
  }
  if (every_kept) {
    report.rank = size;
    report.smallest = report.condition = nan;
    in_basis(basis, work.inverse_factor, work.kept);
    lambda2 = spectrum.damping(band);
    if (lambda2 > 0.0) {  // Ldamp = Q (S + lambda^2 I)^-1 Q^T from its Cholesky factor
      work.damped_matrix = S;
      work.damped_matrix.diagonal().array() += lambda2;
      work.decomposed_llt.compute(work.damped_matrix);
      upper_triangular_inverse(work.decomposed_llt.matrixLLT().transpose(), work.inverse_factor);
      in_basis(basis, work.inverse_factor, work.damped_factor);
    }
  } else {
    work.eigen.compute(S);
    const auto& s = work.eigen.eigenvalues();  // ascending
    const double s_max = size ? std::max(s(size - 1), 0.0) : 0.0;
    const double threshold = std::max(settings_.eps * settings_.eps * s_max, settings_.floor * settings_.floor);
    int first = size;
    while (first > 0 && s(first - 1) > threshold) --first;
    const int rank = size - first;
    report.rank = rank;
    report.smallest = rank ? s(first) : 0.0;
    report.condition = rank ? s_max / s(first) : std::numeric_limits<double>::infinity();
    const auto kept = s.tail(rank);
    spectrum = LevelSpectrum{rank, kept.sum(), kept.cwiseInverse().sum()};
    const auto scale = kept.cwiseSqrt().cwiseInverse().asDiagonal();
    // U_r diag(s^-1/2) in inverse_factor, then Q times it
    work.inverse_factor.noalias() = work.eigen.eigenvectors().rightCols(rank) * scale;
    in_basis(basis, work.inverse_factor, work.kept);
    lambda2 = spectrum.damping(band);
    // Q U_r diag((s + lambda^2)^-1/2) = kept diag((s / (s + lambda^2))^1/2)
    if (lambda2 > 0.0)
      work.damped_factor.noalias() = work.kept * (kept.array() / (kept.array() + lambda2)).sqrt().matrix().asDiagonal();
  }
  work.damped = lambda2 > 0.0;
  report.ratio = spectrum.ratio();
  report.damping = spectrum.rank ? std::sqrt(lambda2 / spectrum.mean()) : 0.0;
  return spectrum;
}

const Command& AnalyticController::solve(RobotSample& sample) {
  Stopwatch watch;
  StepReport& step = command_.report;
  StageTimes& times = step.times;
  step.sample = sample.times();
  const double reduced = sample.times().reduction;
  const ControlledSystem& system = base_.update(sample);
  times.reduction = sample.times().reduction - reduced;  // free floating, on the state's first use
  times.tasks = 0.0;
  const RowMatrixXd& U_inverse = system.actuated_inverse_factor();  // A* = U^T U
  VectorXd& tau = generalized_force_;
  tau.setZero();
  nullspace_.setIdentity();
  joint_acceleration_ = system.zero_force_acceleration();  // qdd_r(Gamma_0 = 0)
  int controlled = 0;
  const int last = int(levels_.size()) - 1;
  for (int k = 0; k <= last; ++k) {
    TaskLevel& level = *levels_[k];
    level.assemble(sample, system);
    times.tasks += watch.lap();
    LevelReport& report = step.levels[k];
    LevelWork& w = work_[k];
    const RowMatrixXd& A = level.matrix();
    const int m = level.rows(), d = n_ - controlled;
    // the identity in x only for joints that are x; with a closed chain (qdd_r = P x + q_0) a posture
    // over every joint is A = P, an isometry (A^T A = I)
    const bool identity = level.is_identity(), restricted = m > d && d > 0;
    const bool isometry = level.is_joint_basis();
    if (k == 0) {
      w.projected = A;
    } else if (identity) {
      w.projected = nullspace_;
    } else {
      w.projected.noalias() = A * nullspace_;
    }
    const bool needs_inverse = k < last || !(restricted && (identity || isometry));
    if (needs_inverse) {  // two products with the system's U^-1 rather than two triangular solves
      w.metric_rows.noalias() = w.projected * U_inverse;
      w.inertia_inv_jt.noalias() = U_inverse * w.metric_rows.transpose();
    }
    const MatrixXd* basis = nullptr;
    if (!restricted) {
      report.decomposed.noalias() = w.projected * w.inertia_inv_jt;
    } else {
      // Y: null space of the kept rows above, the last d columns of the Q of their transpose's QR
      w.controlled_qr.compute(controlled_.leftCols(controlled));
      w.null_basis.setZero(n_, d);
      w.null_basis.bottomRows(d).setIdentity();
      w.controlled_qr.householderQ().applyThisOnTheLeft(w.null_basis, w.householder);
      if (identity || isometry) {  // Q = A Y and Q^T L Q = (L^-1 G)^T (L^-1 G), G = N^T Y, A* = L L^T
        w.null_rows.noalias() = nullspace_.transpose() * w.null_basis;
        w.gram_factor.noalias() = U_inverse.transpose() * w.null_rows;
        report.decomposed.noalias() = w.gram_factor.transpose() * w.gram_factor;
        if (identity) {
          basis = &w.null_basis;
        } else {  // A^T A = I: Q = A Y is orthonormal, and Y^T A^T (A N A*^-1 N^T A^T) A Y is the same G^T A*^-1 G
          w.range_basis.noalias() = A * w.null_basis;
          basis = &w.range_basis;
        }
      } else {  // Q: orthonormal basis of range(A Y)
        w.range_rows.noalias() = A * w.null_basis;
        w.range_qr.compute(w.range_rows);
        w.range_basis.setZero(m, d);
        w.range_basis.topRows(d).setIdentity();
        w.range_qr.householderQ().applyThisOnTheLeft(w.range_basis, w.householder);
        w.task_inertia.noalias() = w.projected * w.inertia_inv_jt;
        w.range_projection.noalias() = w.range_basis.transpose() * w.task_inertia;
        report.decomposed.noalias() = w.range_projection * w.range_basis;
        basis = &w.range_basis;
      }
    }
    const LevelSpectrum spectrum = invert(basis, monitors_[k].band(), w, report);
    report.status = monitors_[k].update(spectrum, report.rank < std::min(m, d));
    // F_k = Ldamp (b - A qdd_r(Gamma_{k-1})); Gamma_k = Gamma_{k-1} + J|p^T F_k, and qdd_r follows
    w.residual = level.target();
    if (identity)
      w.residual -= joint_acceleration_;  // A = I
    else
      w.residual.noalias() -= A * joint_acceleration_;
    const MatrixXd& factor = w.factor();
    w.weights.noalias() = factor.transpose() * w.residual;
    w.force.noalias() = factor * w.weights;
    w.step.noalias() = w.projected.transpose() * w.force;  // J|p^T F_k
    tau += w.step;
    if (needs_inverse) {
      joint_acceleration_.noalias() += w.inertia_inv_jt * w.force;
    } else {  // qdd_r += A*^-1 J|p^T F_k
      inverse_factor_solve(U_inverse, w.step, metric_step_);
      joint_acceleration_ += w.step;
    }
    if (k < last && report.rank > 0) {
      w.lock_left.noalias() = w.inertia_inv_jt * w.kept;
      w.lock_right.noalias() = w.kept.transpose() * w.projected;
      nullspace_.noalias() -= w.lock_left * w.lock_right;
      // the rows this level controls, U_r^T A_k (up to the scale of kept), for the basis Y
      controlled_.middleCols(controlled, report.rank).noalias() = A.transpose() * w.kept;
      controlled += report.rank;
    }
    times.levels[k] = watch.lap();
  }
  times.tasks -= times.reduction;  // the first lap holds it: it is the state's factorisation stage
  system.full_acceleration(joint_acceleration_, command_.acceleration);
  base_.output_force(system, tau, command_);
  for (int k = 0; k <= last; ++k) step.levels[k].residual = levels_[k]->residual(command_.acceleration);
  command_.pack();
  times.output = watch.lap();
  return command_;
}

}  // namespace qpwbc
