// The QR factorisation of the working-set rows of an active-set method, kept up to date as rows
// enter and leave instead of being refactorised:
//
//   D^T = Q [R; 0],   D (k x d): the k working rows in the current null-space coordinates,
//   Q = [Q1 Q2] (d x d) orthogonal, R (k x k) upper triangular.
//
// append: one Householder reflection on Q^T v below row k (O(d^2)); remove: Givens rotations that
// restore R's triangle (O(k^2 + d k); the last row: nothing to compute). Q2 spans the
// directions that keep every working row, and D y = c has the minimum-norm solution y = Q1 R^-T c.
//
// An empty working set has Q = I, written only when it is read: a level's fills reset the set and
// usually append a row at once, and the first row's Q is its reflection H = I - tau u u^T itself
// (one pass over Q instead of the identity, Q^T v and the update of Q2).
#pragma once

#include <Eigen/Core>
#include <cstdint>

namespace qpwbc {

class WorkingSetQr {
 public:
  using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

  /// Workspaces for dimension up to d (grows only).
  void reserve(int d);
  /// Empty working set in dimension d (Q = I).
  void reset(int d);
  /// This factorisation becomes `other`'s, bit for bit (no allocation once both are reserved alike).
  void copy_from(const WorkingSetQr& other);
  /// Appends row v (length dim()) unless its part orthogonal to the current rows is at most
  /// `floor` (then nothing changes and false is returned).
  bool append(const Eigen::Ref<const Eigen::VectorXd>& v, double floor);
  /// Removes the row at `position` (0-based, in order of entry). The rotations act on Q1's columns
  /// only: Q2 becomes [q Q2_before], one new first column before the columns it had.
  void remove(int position);

  int size() const { return count_; }
  int dim() const { return dim_; }
  /// Counts the changes (reset, copy_from, an append, a remove): equal counts, the same factorisation.
  std::uint64_t version() const { return version_; }
  /// Q1, d x k: spans the working rows
  auto range() const { return written_q().block(0, 0, dim_, count_); }
  /// Q2, d x (d - k): the directions that keep every working row
  auto null_space() const { return written_q().block(0, count_, dim_, dim_ - count_); }
  /// out = Q1 R^-T c: the minimum-norm y with D y = c (c: length size(), out: length dim())
  void particular(const Eigen::Ref<const Eigen::VectorXd>& c, Eigen::Ref<Eigen::VectorXd> out);
  /// out = Q1 Q1^T v: the minimum-norm y with D y = D v (v, out: length dim(); R is not used, so an
  /// ill-conditioned working set does not amplify the rounding in v)
  void project(const Eigen::Ref<const Eigen::VectorXd>& v, Eigen::Ref<Eigen::VectorXd> out);
  /// out = A Q2 (A: rows x dim(), out: rows x (dim() - size())), and y += Q2 u (u: dim() - size()).
  /// While Q = I (no row appended or removed since the reset) they copy A and add u: no product.
  void times_null_space(const Eigen::Ref<const RowMatrix>& A, Eigen::Ref<Eigen::MatrixXd> out) const;
  void add_null_space_step(const Eigen::Ref<const Eigen::VectorXd>& u, Eigen::Ref<Eigen::VectorXd> y) const;
  /// lambda = -R^-1 Q1^T g: the multipliers of  g + D^T lambda = 0  (g in range(D^T) at an optimum)
  void multipliers(const Eigen::Ref<const Eigen::VectorXd>& g, Eigen::Ref<Eigen::VectorXd> lambda);

 private:
  /// Q_, with the identity written first if the set is empty and Q = I is not written yet
  const Eigen::MatrixXd& written_q() const;

  mutable Eigen::MatrixXd Q_;  // its d x d corner holds Q, or I once written_q() is called (identity_)
  Eigen::MatrixXd R_;
  Eigen::VectorXd t_, work_;
  int dim_ = 0, count_ = 0;
  mutable bool identity_ = false;  // Q = I, not written in Q_ (then count_ == 0)
  bool equals_identity_ = false;   // Q = I, written in Q_ or not (reset, and no append or remove since)
  std::uint64_t version_ = 0;
};

}  // namespace qpwbc
