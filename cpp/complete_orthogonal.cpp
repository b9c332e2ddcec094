#include "complete_orthogonal.hpp"

#include <Eigen/Householder>

#include <algorithm>
#include <cmath>
#include <limits>

namespace qpwbc {

void CompleteOrthogonal::grow(int rows, int cols) {
  const int r = std::max<int>(rows, static_cast<int>(qr_.rows()));
  const int c = std::max<int>(cols, static_cast<int>(qr_.cols()));
  if (r > qr_.rows() || c > qr_.cols()) qr_.resize(r, c);
  const int k = std::max(r, c);
  if (hcoeffs_.size() < k) {
    hcoeffs_.resize(k);
    zcoeffs_.resize(k);
    pivots_.resize(k);
    squared_norms_.resize(k);
    squared_norms_exact_.resize(k);
    work_rows_.resize(k + 1);
    work_cols_.resize(k + 1);
    work_right_.resize(k);  // X Q and X V for X of up to k rows (apply_q_right, apply_v_right)
    perm_.resize(k);
  }
}

Eigen::Block<Eigen::MatrixXd> CompleteOrthogonal::input(int rows, int cols) {
  grow(rows, cols);
  rows_ = rows;
  cols_ = cols;
  rank_ = 0;
  return qr_.block(0, 0, rows, cols);
}

int CompleteOrthogonal::compute(double rel, double floor, bool pivoting, bool complete) {
  const int m = rows_, n = cols_, k = std::min(m, n);
  auto A = qr_.block(0, 0, m, n);
  for (int j = 0; j < n; ++j) {
    perm_[j] = j;
    squared_norms_[j] = squared_norms_exact_[j] = A.col(j).squaredNorm();
  }
  rank_ = 0;
  double max_pivot = 0.0;
  const double tol3z = std::sqrt(std::numeric_limits<double>::epsilon());
  for (int i = 0; i < k; ++i) {
    Eigen::Index p = 0;
    if (pivoting) squared_norms_.segment(i, n - i).maxCoeff(&p);
    p += i;
    if (p != i) {
      A.col(i).swap(A.col(p));
      std::swap(squared_norms_[i], squared_norms_[p]);
      std::swap(squared_norms_exact_[i], squared_norms_exact_[p]);
      std::swap(perm_[i], perm_[p]);
    }
    const double column_norm = A.col(i).tail(m - i).norm();
    if (i == 0) max_pivot = column_norm;
    if (!(column_norm > std::max(rel * max_pivot, floor))) break;  // also stops on NaN
    double tau = 0.0, beta = 0.0;
    A.col(i).tail(m - i).makeHouseholderInPlace(tau, beta);
    A(i, i) = beta;
    hcoeffs_[i] = tau;
    pivots_[i] = std::abs(beta);
    rank_ = i + 1;
    // H = I - tau u u^T, u = [1; essential], applied to each later column in one pass, with no
    // product kernel to call at these sizes. The column's squared partial norm is downdated as
    // LAPACK's dlaqp2 downdates the norm, ||a_j||^2 - a_ij^2, and recomputed when cancellation has
    // taken it to tol3z of its last exact value: the same test, with no division or square root.
    const int below = m - i - 1;
    const auto essential = A.col(i).tail(below);
    for (int j = i + 1; j < n; ++j) {
      auto column = A.col(j).tail(m - i);
      if (tau != 0.0) {
        const double s = tau * (column[0] + essential.dot(column.tail(below)));
        column[0] -= s;
        column.tail(below) -= s * essential;
      }
      if (!pivoting || squared_norms_[j] == 0.0) continue;
      const double downdated = squared_norms_[j] - column[0] * column[0];
      if (downdated <= tol3z * squared_norms_exact_[j]) {
        squared_norms_[j] = below > 0 ? column.tail(below).squaredNorm() : 0.0;
        squared_norms_exact_[j] = squared_norms_[j];
      } else {
        squared_norms_[j] = downdated;
      }
    }
  }
  // complete orthogonal step: [R11 R12] Zr^T = [T 0] by right reflections, last row first
  const int r = rank_;
  if (complete && r > 0 && r < n) {
    const int tail = n - r;
    for (int i = r - 1; i >= 0; --i) {
      auto u = work_cols_.head(tail + 1);
      u[0] = A(i, i);
      u.tail(tail) = A.row(i).segment(r, tail).transpose();
      double tau = 0.0, beta = 0.0;
      u.makeHouseholderInPlace(tau, beta);
      A(i, i) = beta;
      A.row(i).segment(r, tail) = u.tail(tail).transpose();
      zcoeffs_[i] = tau;
      if (i > 0 && tau != 0.0) {
        auto ess = A.row(i).segment(r, tail).transpose();
        auto t = work_rows_.head(i);
        t = A.col(i).head(i);
        t.noalias() += A.block(0, r, i, tail) * ess;
        t *= tau;
        A.col(i).head(i) -= t;
        A.block(0, r, i, tail).noalias() -= t * ess.transpose();
      }
    }
  } else {
    for (int i = 0; i < r; ++i) zcoeffs_[i] = 0.0;
  }
  return rank_;
}

void CompleteOrthogonal::apply_qt(Eigen::Ref<Eigen::VectorXd> v) const {
  const int m = rows_;
  for (int i = 0; i < rank_; ++i) {
    const double tau = hcoeffs_[i];
    if (tau == 0.0) continue;
    const int below = m - i - 1;
    double s = v[i];
    if (below > 0) s += qr_.col(i).segment(i + 1, below).dot(v.tail(below));
    v[i] -= tau * s;
    if (below > 0) v.tail(below) -= (tau * s) * qr_.col(i).segment(i + 1, below);
  }
}

void CompleteOrthogonal::apply_q(Eigen::Ref<Eigen::VectorXd> v) const {
  const int m = rows_;
  for (int i = rank_ - 1; i >= 0; --i) {  // Q v = H_0 (H_1 (... H_{r-1} v))
    const double tau = hcoeffs_[i];
    if (tau == 0.0) continue;
    const int below = m - i - 1;
    double s = v[i];
    if (below > 0) s += qr_.col(i).segment(i + 1, below).dot(v.tail(below));
    v[i] -= tau * s;
    if (below > 0) v.tail(below) -= (tau * s) * qr_.col(i).segment(i + 1, below);
  }
}

void CompleteOrthogonal::apply_q_right(const Eigen::Ref<const Eigen::MatrixXd>& X, Eigen::Ref<Eigen::MatrixXd> out) {
  const int m = rows_;
  const int k = static_cast<int>(X.rows());
  if (work_right_.size() < k) work_right_.resize(k);
  out = X;
  for (int i = 0; i < rank_; ++i) {  // X Q = ((X H_0) H_1) ... H_{r-1}
    const double tau = hcoeffs_[i];
    if (tau == 0.0) continue;
    const int below = m - i - 1;
    auto t = work_right_.head(k);
    t = out.col(i);
    if (below > 0) t.noalias() += out.rightCols(below) * qr_.col(i).segment(i + 1, below);
    t *= tau;
    out.col(i) -= t;
    if (below > 0) out.rightCols(below).noalias() -= t * qr_.col(i).segment(i + 1, below).transpose();
  }
}

void CompleteOrthogonal::apply_v(Eigen::Ref<Eigen::VectorXd> v) {
  const int n = cols_, r = rank_, tail = n - r;
  if (tail > 0) {
    for (int i = 0; i < r; ++i) {  // H'_0 first: V = P H'_{r-1} ... H'_0
      const double tau = zcoeffs_[i];
      if (tau == 0.0) continue;
      const auto ess = qr_.row(i).segment(r, tail);
      const double s = v[i] + ess.dot(v.tail(tail).transpose());
      v[i] -= tau * s;
      v.tail(tail) -= (tau * s) * ess.transpose();
    }
  }
  auto tmp = work_cols_.head(n);
  tmp = v;
  for (int j = 0; j < n; ++j) v[perm_[j]] = tmp[j];
}

void CompleteOrthogonal::apply_v_right(const Eigen::Ref<const Eigen::MatrixXd>& X, Eigen::Ref<Eigen::MatrixXd> out) {
  const int n = cols_, r = rank_, tail = n - r;
  const int k = static_cast<int>(X.rows());
  if (work_right_.size() < k) work_right_.resize(k);
  for (int j = 0; j < n; ++j) out.col(j) = X.col(perm_[j]);
  if (tail == 0) return;
  for (int i = r - 1; i >= 0; --i) {  // X V = ((X P) H'_{r-1}) ... H'_0
    const double tau = zcoeffs_[i];
    if (tau == 0.0) continue;
    const auto ess = qr_.row(i).segment(r, tail);
    auto t = work_right_.head(k);
    t = out.col(i);
    t.noalias() += out.rightCols(tail) * ess.transpose();
    t *= tau;
    out.col(i) -= t;
    out.rightCols(tail).noalias() -= t * ess;
  }
}

void CompleteOrthogonal::solve_min_norm(const Eigen::Ref<const Eigen::VectorXd>& rhs, Eigen::Ref<Eigen::VectorXd> out) {
  const int m = rows_, r = rank_;
  auto t = work_rows_.head(m);
  t = rhs;
  apply_qt(t);
  out.setZero();
  if (r == 0) return;
  out.head(r) = t.head(r);
  triangular().solveInPlace(out.head(r));
  apply_v(out);
}

}  // namespace qpwbc
