#include "analytic_controller.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include "stopwatch.hpp"

namespace qpwbc {

AnalyticController::AnalyticController(int n, std::vector<std::shared_ptr<TaskLevel>> levels,
                                       AnalyticSettings settings, std::shared_ptr<const BaseActuation> base)
    : base_(n, std::move(base)), n_(base_.system_size()), levels_(std::move(levels)), settings_(settings) {
  command_ = command_for(n, levels_, base_.actuation());
  for (const auto& level : levels_) monitors_.emplace_back(settings.robustness.for_level(level->band()));
  generalized_force_.resize(n_);
  nullspace_.resize(n_, n_);
  controlled_.resize(n_, n_);
  joint_acceleration_.resize(n_);
}

void AnalyticController::reset() {
  for (LevelMonitor& monitor : monitors_) monitor.reset();
}

LevelSpectrum AnalyticController::invert(bool restricted, double band, LevelReport& report) {
  const MatrixXd& S = report.decomposed;
  const int size = int(S.rows());
  const double nan = std::numeric_limits<double>::quiet_NaN();
  LevelSpectrum spectrum;
  double lambda2 = 0.0;
  decomposed_llt_.compute(S);
  bool every_kept = false;
  if (size && decomposed_llt_.info() == Eigen::Success) {
    inverse_factor_.setIdentity(size, size);
    decomposed_llt_.matrixU().solveInPlace(inverse_factor_);  // R^-1, with S^-1 = R^-1 R^-T
    spectrum = LevelSpectrum{size, S.trace(), inverse_factor_.squaredNorm()};
    // s_min >= 1 / tr S^-1 and s_max <= tr S
    every_kept = 1.0 / spectrum.inverse_trace >
                 std::max(settings_.eps * settings_.eps * spectrum.trace, settings_.floor * settings_.floor);
  }
  if (every_kept) {
    report.rank = size;
    report.smallest = report.condition = nan;
    if (restricted) {
      kept_.noalias() = basis_ * inverse_factor_;
    } else {
      kept_ = inverse_factor_;
    }
    lambda2 = spectrum.damping(band);
    if (lambda2 > 0.0) {  // Ldamp = Q (S + lambda^2 I)^-1 Q^T from its Cholesky factor
      damped_matrix_ = S;
      damped_matrix_.diagonal().array() += lambda2;
      decomposed_llt_.compute(damped_matrix_);
      inverse_factor_.setIdentity(size, size);
      decomposed_llt_.matrixU().solveInPlace(inverse_factor_);
      if (restricted) {
        damped_factor_.noalias() = basis_ * inverse_factor_;
      } else {
        damped_factor_ = inverse_factor_;
      }
    }
  } else {
    eigen_.compute(S);
    const auto& s = eigen_.eigenvalues();  // ascending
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
    if (restricted) {
      kept_.noalias() = basis_ * (eigen_.eigenvectors().rightCols(rank) * scale);
    } else {
      kept_.noalias() = eigen_.eigenvectors().rightCols(rank) * scale;
    }
    lambda2 = spectrum.damping(band);
    // Q U_r diag((s + lambda^2)^-1/2) = kept_ diag((s / (s + lambda^2))^1/2)
    if (lambda2 > 0.0) damped_factor_.noalias() = kept_ * (kept.array() / (kept.array() + lambda2)).sqrt().matrix().asDiagonal();
  }
  damped_ = lambda2 > 0.0;
  report.ratio = spectrum.ratio();
  report.damping = spectrum.rank ? std::sqrt(lambda2 / spectrum.mean()) : 0.0;
  return spectrum;
}

const Command& AnalyticController::solve(const RobotSample& sample) {
  Stopwatch watch;
  StageTimes& times = command_.times;
  times.tasks = 0.0;
  const ControlledSystem& system = base_.update(sample);
  const auto& llt = system.actuated_inertia_llt();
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
    LevelReport& report = command_.levels[k];
    const MatrixXd& A = level.matrix();
    const int m = level.rows(), d = n_ - controlled;
    const bool identity = level.identity(n_), restricted = m > d && d > 0;
    if (k == 0) {
      projected_ = A;
    } else if (identity) {
      projected_ = nullspace_;
    } else {
      projected_.noalias() = A * nullspace_;
    }
    const bool needs_inverse = k < last || !(restricted && identity);
    if (needs_inverse) inertia_inv_jt_ = llt.solve(projected_.transpose());
    if (!restricted) {
      report.decomposed.noalias() = projected_ * inertia_inv_jt_;
    } else {
      // Y: null space of the kept rows above, from the QR of their transpose (n x controlled)
      qr_.compute(controlled_.leftCols(controlled));
      basis_.noalias() = qr_.householderQ() * MatrixXd::Identity(n_, n_).rightCols(d);
      if (identity) {  // Q = Y and Q^T L Q = (L^-1 G)^T (L^-1 G), G = N^T Y, A* = L L^T
        gram_factor_.noalias() = nullspace_.transpose() * basis_;
        llt.matrixL().solveInPlace(gram_factor_);
        report.decomposed.noalias() = gram_factor_.transpose() * gram_factor_;
      } else {  // Q: orthonormal basis of range(A Y)
        qr_.compute(A * basis_);
        basis_.noalias() = qr_.householderQ() * MatrixXd::Identity(m, d);
        report.decomposed.noalias() = basis_.transpose() * (projected_ * inertia_inv_jt_) * basis_;
      }
    }
    const LevelSpectrum spectrum = invert(restricted, monitors_[k].band(), report);
    report.status = monitors_[k].update(spectrum, report.rank < std::min(m, d));
    // F_k = Ldamp (b - A qdd_r(Gamma_{k-1})); Gamma_k = Gamma_{k-1} + J|p^T F_k, and qdd_r follows
    residual_ = level.target();
    residual_.noalias() -= A * joint_acceleration_;
    const MatrixXd& factor = damped_factor();
    weights_.noalias() = factor.transpose() * residual_;
    force_.noalias() = factor * weights_;
    tau.noalias() += projected_.transpose() * force_;
    if (needs_inverse) {
      joint_acceleration_.noalias() += inertia_inv_jt_ * force_;
    } else {
      joint_acceleration_.noalias() += llt.solve(projected_.transpose() * force_);
    }
    if (k < last && report.rank > 0) {
      nullspace_.noalias() -= (inertia_inv_jt_ * kept_) * (kept_.transpose() * projected_);
      // the rows this level controls, U_r^T A_k (up to the scale of kept_), for the basis Y
      controlled_.middleCols(controlled, report.rank).noalias() = A.transpose() * kept_;
      controlled += report.rank;
    }
    times.levels[k] = watch.lap();
  }
  system.full_acceleration(joint_acceleration_, command_.acceleration);
  base_.output_force(system, tau, command_);
  for (int k = 0; k <= last; ++k) command_.levels[k].residual = levels_[k]->residual(command_.acceleration);
  times.output = watch.lap();
  return command_;
}

}  // namespace qpwbc
