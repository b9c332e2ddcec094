// The decomposition that turns one level into a least-distance problem: for C = A_k Z_{k-1}
// (m x d) of rank r,
//
//   C V = U [T 0; 0 0],   V (d x d) and U (m x m) orthogonal, T (r x r) upper triangular,
//
// so  ||C y - b||^2 = ||T a - beta||^2 + const  with  y = V [a; f],  beta = (U^T b)_{1..r}, and the
// last d - r columns of V span null(C). Two ways to the same factors, by shape:
//
//   tall (m >= d): column-pivoted QR of C then the complete orthogonal step (CompleteOrthogonal);
//   wide (m < d):  column-pivoted QR of C^T = V R P^T, then the small QR  P R_{1..r}^T = U T.
//
// The wide way works on m columns instead of d: a task level (6 x 32) costs a few reflections of
// length d. The rank counts the pivots |R_ii| > max(rel |R_00|, floor) of the pivoted QR.
#pragma once

#include <Eigen/Core>

#include "complete_orthogonal.hpp"

namespace qpwbc {

class LevelDecomposition {
 public:
  /// Workspaces for any C up to rows x cols (grow only).
  void reserve(int rows, int cols);
  /// The writable (rows x cols) block to fill with C before compute().
  Eigen::Block<Eigen::MatrixXd> input(int rows, int cols);
  /// Decompose C; returns the rank r.
  int compute(double rel, double floor);

  int rank() const { return rank_; }
  /// |R_ii| of the rank-revealing QR, i < rank: singular-value estimates, non-increasing
  double pivot(int i) const { return wide_ ? transposed_.pivot(i) : direct_.pivot(i); }
  /// T, r x r upper triangular
  auto triangular() const { return wide_ ? small_.triangular() : direct_.triangular(); }
  /// v <- U^T v (length rows); the first r entries are then beta
  void apply_ut(Eigen::Ref<Eigen::VectorXd> v) const;
  /// out <- X V (X: k x cols)
  void apply_v_right(const Eigen::Ref<const Eigen::MatrixXd>& X, Eigen::Ref<Eigen::MatrixXd> out);
  /// out <- C^+ rhs = V [T^-1 (U^T rhs)_{1..r}; 0], the minimum-norm least-squares solution at rank r
  void solve_min_norm(const Eigen::Ref<const Eigen::VectorXd>& rhs, Eigen::Ref<Eigen::VectorXd> out);

 private:
  /// input_ holds at least rows x cols (grow only)
  void grow_wide_input(int rows, int cols);

  CompleteOrthogonal direct_;      // tall: C P = Q [T 0; 0 0] Zr
  CompleteOrthogonal transposed_;  // wide: C^T P = V R
  CompleteOrthogonal small_;       // wide: P R_{1..r}^T = U T
  Eigen::MatrixXd input_;          // wide: C, transposed into transposed_ by compute()
  Eigen::VectorXd work_;
  bool wide_ = false;
  int rows_ = 0, cols_ = 0, rank_ = 0;
};

}  // namespace qpwbc
