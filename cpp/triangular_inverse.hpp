// The inverse of an upper-triangular matrix, row by row from the bottom:
//
//   X = U^-1 (upper triangular),  X_ii = 1 / U_ii,  X_i,(i+1:) = -X_ii U_i,(i+1:) X_(i+1:),(i+1:)
//
// (row i of U X = I past the diagonal). Each row is one vector-matrix product with the rows of X
// already formed, contiguous in a row-major X: at n ~ 20-32 this takes a third of the time of a
// blocked triangular solve on the identity (1.3 against 4.0 us at n = 32, 0.6 against 1.4 at 20).
//
// With X = U^-1 of A = U^T U formed, A^-1 b = X (X^T b) is two matrix-vector products: a quarter of
// the time of the two triangular solves (0.2 against 0.9 us at n = 26-32).
#pragma once

#include <Eigen/Core>
#include <type_traits>

namespace qpwbc {

/// X <- U^-1 for the upper triangle of the square `upper` (its strict lower triangle is not read);
/// X (row-major, n x n) gets zeros below its diagonal.
template <typename Upper, typename RowMajorOut>
void upper_triangular_inverse(const Upper& upper, RowMajorOut&& X) {
  static_assert(std::decay_t<RowMajorOut>::IsRowMajor, "the rows of X are read as contiguous vectors");
  const Eigen::Index n = upper.rows();
  for (Eigen::Index i = n - 1; i >= 0; --i) {
    const double inverse_pivot = 1.0 / upper(i, i);
    X.row(i).head(i).setZero();
    X(i, i) = inverse_pivot;
    const Eigen::Index rest = n - 1 - i;
    if (rest > 0)
      X.row(i).tail(rest).noalias() = -inverse_pivot * (upper.row(i).tail(rest) * X.bottomRightCorner(rest, rest));
  }
}

/// x <- A^-1 x = X (X^T x) for A = U^T U and X = U^-1 (upper_triangular_inverse's output);
/// `work` is a vector of x's size.
template <typename RowMajorInverse, typename Vector, typename Work>
void inverse_factor_solve(const RowMajorInverse& X, Vector&& x, Work&& work) {
  work.noalias() = X.transpose() * x;
  x.noalias() = X * work;
}

}  // namespace qpwbc
