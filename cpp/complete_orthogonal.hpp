// A rank-revealing complete orthogonal decomposition of a small dense matrix, on workspaces that
// grow on demand only (no allocation once the largest shape has been seen).
//
//   M P = Q [T 0; 0 0] Zr,   V := P Zr^T   so that   M V = Q [T 0; 0 0]
//
// P: column permutation of the Businger-Golub column-pivoted Householder QR (largest remaining
// column first); Q = H_0 ... H_{r-1}: left Householder reflections; T (r x r): upper triangular;
// Zr: right Householder reflections folding the trapezoid [R11 R12] of the QR into [T 0].
// The rank r counts the QR pivots |R_ii| > max(rel |R_00|, floor). The first r columns of V span
// the row space of M, the last cols - r its null space, and M^+ b = V [T^-1 (Q^T b)_{1..r}; 0].
#pragma once

#include <Eigen/Core>
#include <vector>

namespace qpwbc {

class CompleteOrthogonal {
 public:
  /// The writable (rows x cols) block to fill with M before compute(); grows the workspaces if needed.
  Eigen::Block<Eigen::MatrixXd> input(int rows, int cols);
  /// Decompose the matrix written into input(); returns the rank r. Without `pivoting` the columns
  /// keep their order (P = I); without `complete` the factorisation stops at the QR (Zr = I, and
  /// [R11 R12] stays in r_factor()).
  int compute(double rel, double floor, bool pivoting = true, bool complete = true);

  int rows() const { return rows_; }
  int cols() const { return cols_; }
  int rank() const { return rank_; }
  /// |R_ii| of the column-pivoted QR, i < rank (non-increasing up to rounding)
  double pivot(int i) const { return pivots_[i]; }
  /// T, the r x r upper-triangular factor
  auto triangular() const { return qr_.topLeftCorner(rank_, rank_).triangularView<Eigen::Upper>(); }
  /// R(i, j) of the QR (i < rank, i <= j): the upper trapezoid [R11 R12], valid after compute(..., complete = false)
  double r_factor(int i, int j) const { return qr_(i, j); }
  /// the column that went to position j (M P e_j = M e_perm(j))
  int permutation(int j) const { return perm_[j]; }

  /// v <- Q^T v  (v of length rows)
  void apply_qt(Eigen::Ref<Eigen::VectorXd> v) const;
  /// out <- X Q  (X: k x rows; out: k x rows, must not alias X)
  void apply_q_right(const Eigen::Ref<const Eigen::MatrixXd>& X, Eigen::Ref<Eigen::MatrixXd> out);
  /// v <- Q v  (v of length rows)
  void apply_q(Eigen::Ref<Eigen::VectorXd> v) const;
  /// v <- V v  (v of length cols)
  void apply_v(Eigen::Ref<Eigen::VectorXd> v);
  /// out <- X V  (X: k x cols; out: k x cols, must not alias X)
  void apply_v_right(const Eigen::Ref<const Eigen::MatrixXd>& X, Eigen::Ref<Eigen::MatrixXd> out);
  /// out <- M^+ rhs, the minimum-norm least-squares solution at the computed rank (rhs: rows, out: cols)
  void solve_min_norm(const Eigen::Ref<const Eigen::VectorXd>& rhs, Eigen::Ref<Eigen::VectorXd> out);

 private:
  void grow(int rows, int cols);

  Eigen::MatrixXd qr_;
  Eigen::VectorXd hcoeffs_, zcoeffs_, pivots_, squared_norms_, squared_norms_exact_, work_rows_, work_cols_, work_right_;
  std::vector<int> perm_;
  int rows_ = 0, cols_ = 0, rank_ = 0;
};

}  // namespace qpwbc
