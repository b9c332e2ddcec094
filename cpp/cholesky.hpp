// The Cholesky factor  A = L L^T = U^T U  (U = L^T) of a step's symmetric positive definite
// matrices: the controlled system's A_a, the analytic controller's level matrices and the
// solver's damped Gram matrices.
//
// It is Eigen's own algorithm, the unblocked one, at every size: column k is
//
//   L_kk = sqrt(A_kk - ||L_k,0:k||^2),   L_(k+1:),k = (A_(k+1:),k - L_(k+1:),0:k L_k,0:k^T) / L_kk
//
// one matrix-vector product a column. Eigen::LLT switches to its blocked variant from n = 32 on
// (Talos's 32 joints): triangular solves on 8-column panels and rank updates through its
// matrix-product kernels, about 25 KB of code that nothing else in a step runs. A control step
// shares the caches with the rest of its loop, and from a cold cache that code cost more than
// the arithmetic it organises (callgrind's cache model, the benchmark's states, each step right
// after PlaCo's: the unblocked factorisation misses about 400 fewer last-level instruction lines a
// step, of about 6,600 for the whole step, and runs 3 % fewer instructions).
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>

namespace qpwbc {

/// Factorises the lower triangle of the square `matrix` in place: L below and on the diagonal,
/// the strict upper triangle left as it was. False if the matrix is not positive definite.
template <typename Derived>
bool cholesky_in_place(Eigen::MatrixBase<Derived>& matrix) {
  return Eigen::internal::llt_inplace<double, Eigen::Lower>::unblocked(matrix.derived()) < 0;
}

/// A = L L^T, kept: the part of Eigen::LLT's interface the core uses.
class Cholesky {
 public:
  Cholesky() = default;
  explicit Cholesky(Eigen::Index n) : factor_(n, n) {}

  /// Factorises `matrix` (its lower triangle is read).
  template <typename Derived>
  Cholesky& compute(const Eigen::MatrixBase<Derived>& matrix) {
    factor_ = matrix;
    positive_ = cholesky_in_place(factor_);
    return *this;
  }
  Eigen::ComputationInfo info() const { return positive_ ? Eigen::Success : Eigen::NumericalIssue; }
  /// L in the lower triangle (the strict upper one holds the last matrix's entries)
  const Eigen::MatrixXd& matrixLLT() const { return factor_; }
  auto matrixL() const { return factor_.triangularView<Eigen::Lower>(); }
  auto matrixU() const { return factor_.transpose().triangularView<Eigen::Upper>(); }
  /// b <- A^-1 b. Like Eigen's solveInPlace, it takes a writable expression (a block, a Ref) by
  /// const reference.
  template <typename Derived>
  void solveInPlace(const Eigen::MatrixBase<Derived>& b) const {
    auto& x = const_cast<Eigen::MatrixBase<Derived>&>(b);
    matrixL().solveInPlace(x);
    matrixU().solveInPlace(x);
  }
  template <typename Derived>
  typename Derived::PlainObject solve(const Eigen::MatrixBase<Derived>& b) const {
    typename Derived::PlainObject x = b;
    solveInPlace(x);
    return x;
  }

 private:
  Eigen::MatrixXd factor_;
  bool positive_ = false;
};

}  // namespace qpwbc
