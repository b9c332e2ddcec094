#include "working_set.hpp"

#include <Eigen/Householder>
#include <Eigen/Jacobi>
#include <algorithm>

namespace qpwbc {

void WorkingSetQr::reserve(int d) {
  if (Q_.rows() < d) {
    Q_.resize(d, d);
    R_.resize(d, d);
    t_.resize(d);
    work_.resize(d);
  }
}

void WorkingSetQr::reset(int d) {
  reserve(d);
  dim_ = d;
  count_ = 0;
  ++version_;
  identity_ = equals_identity_ = true;
}

const Eigen::MatrixXd& WorkingSetQr::written_q() const {
  if (identity_) {
    Q_.topLeftCorner(dim_, dim_).setIdentity();
    identity_ = false;
  }
  return Q_;
}

void WorkingSetQr::copy_from(const WorkingSetQr& other) {
  const int d = other.dim_, k = other.count_;
  reserve(d);
  dim_ = d;
  count_ = k;
  ++version_;
  identity_ = other.identity_;
  equals_identity_ = other.equals_identity_;
  if (!identity_) Q_.topLeftCorner(d, d) = other.Q_.topLeftCorner(d, d);
  R_.topLeftCorner(k, k).triangularView<Eigen::Upper>() = other.R_.topLeftCorner(k, k);  // R's only part read
}

bool WorkingSetQr::append(const Eigen::Ref<const Eigen::VectorXd>& v, double floor) {
  const int d = dim_, k = count_;
  if (k >= d) return false;
  auto t = t_.head(d);
  if (identity_)
    t = v;
  else
    t.noalias() = Q_.topLeftCorner(d, d).transpose() * v;
  const int rest = d - k;
  const double orthogonal = t.tail(rest).norm();
  if (!(orthogonal > floor)) return false;
  double tau = 0.0, beta = 0.0;
  t.tail(rest).makeHouseholderInPlace(tau, beta);
  if (identity_) {  // Q = I H = H = I - tau u u^T, u = [1; essential] (k = 0: t[0] is not read below)
    auto Q = Q_.topLeftCorner(d, d);
    if (tau == 0.0) {
      Q.setIdentity();
    } else {
      t[0] = 1.0;
      auto scaled = work_.head(d);
      scaled = -tau * t;  // the outer product of plain blocks needs no temporary
      Q.noalias() = scaled * t.transpose();
      Q.diagonal().array() += 1.0;
    }
    identity_ = false;
  } else if (tau != 0.0) {
    // Q2 <- Q2 H, H = I - tau u u^T, u = [1; essential]
    auto Q2 = Q_.block(0, k, d, rest);
    auto w = work_.head(d);
    w = Q2.col(0);
    if (rest > 1) w.noalias() += Q2.rightCols(rest - 1) * t.tail(rest - 1);
    w *= tau;  // scaled in place: the outer product of plain blocks needs no temporary
    Q2.col(0) -= w;
    if (rest > 1) Q2.rightCols(rest - 1).noalias() -= w * t.tail(rest - 1).transpose();
  }
  R_.col(k).head(k) = t.head(k);
  R_(k, k) = beta;
  equals_identity_ = false;
  count_ = k + 1;
  ++version_;
  return true;
}

void WorkingSetQr::remove(int position) {
  const int d = dim_, k = count_;
  for (int j = position; j + 1 < k; ++j) R_.col(j).head(j + 2) = R_.col(j + 1).head(j + 2);
  // R is now upper Hessenberg from column `position` on: rotate rows (i, i+1) back to a triangle
  for (int i = position; i + 1 < k; ++i) {
    Eigen::JacobiRotation<double> G;
    G.makeGivens(R_(i, i), R_(i + 1, i), &R_(i, i));
    R_(i + 1, i) = 0.0;
    if (i + 1 < k - 1) R_.block(0, i + 1, k, k - 2 - i).applyOnTheLeft(i, i + 1, G.adjoint());
    Q_.block(0, 0, d, d).applyOnTheRight(i, i + 1, G);
  }
  equals_identity_ = false;
  count_ = k - 1;
  ++version_;
}

void WorkingSetQr::particular(const Eigen::Ref<const Eigen::VectorXd>& c, Eigen::Ref<Eigen::VectorXd> out) {
  const int k = count_;
  if (k == 0) {
    out.setZero();
    return;
  }
  auto z = work_.head(k);
  z = c;
  R_.topLeftCorner(k, k).triangularView<Eigen::Upper>().transpose().solveInPlace(z);
  out.noalias() = Q_.block(0, 0, dim_, k) * z;
}

void WorkingSetQr::project(const Eigen::Ref<const Eigen::VectorXd>& v, Eigen::Ref<Eigen::VectorXd> out) {
  const int k = count_;
  if (k == 0) {
    out.setZero();
    return;
  }
  auto z = work_.head(k);
  z.noalias() = Q_.block(0, 0, dim_, k).transpose() * v;
  out.noalias() = Q_.block(0, 0, dim_, k) * z;
}

void WorkingSetQr::times_null_space(const Eigen::Ref<const RowMatrix>& A, Eigen::Ref<Eigen::MatrixXd> out) const {
  if (equals_identity_)
    out = A;
  else
    out.noalias() = A * null_space();
}

void WorkingSetQr::add_null_space_step(const Eigen::Ref<const Eigen::VectorXd>& u, Eigen::Ref<Eigen::VectorXd> y) const {
  if (equals_identity_)
    y += u;
  else
    y.noalias() += null_space() * u;
}

void WorkingSetQr::multipliers(const Eigen::Ref<const Eigen::VectorXd>& g, Eigen::Ref<Eigen::VectorXd> lambda) {
  const int k = count_;
  if (k == 0) return;
  lambda.noalias() = Q_.block(0, 0, dim_, k).transpose() * g;
  R_.topLeftCorner(k, k).triangularView<Eigen::Upper>().solveInPlace(lambda);
  lambda = -lambda;
}

}  // namespace qpwbc
