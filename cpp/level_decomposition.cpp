#include "level_decomposition.hpp"

#include <algorithm>

namespace qpwbc {

void LevelDecomposition::reserve(int rows, int cols) {
  direct_.input(std::max(rows, cols), cols);
  transposed_.input(cols, rows);
  small_.input(rows, std::min(rows, cols));
  grow_wide_input(rows, cols);  // a wide input of up to rows x cols, whichever way reserve's own shape is
  input(rows, cols);
  if (work_.size() < rows) work_.resize(rows);
}

void LevelDecomposition::grow_wide_input(int rows, int cols) {
  if (input_.rows() < rows || input_.cols() < cols)
    input_.resize(std::max<int>(rows, static_cast<int>(input_.rows())), std::max<int>(cols, static_cast<int>(input_.cols())));
}

Eigen::Block<Eigen::MatrixXd> LevelDecomposition::input(int rows, int cols) {
  rows_ = rows;
  cols_ = cols;
  rank_ = 0;
  wide_ = rows < cols;
  if (!wide_) return direct_.input(rows, cols);
  grow_wide_input(rows, cols);
  return input_.block(0, 0, rows, cols);
}

int LevelDecomposition::compute(double rel, double floor) {
  const int m = rows_, d = cols_;
  if (!wide_) {
    rank_ = direct_.compute(rel, floor);
    return rank_;
  }
  transposed_.input(d, m) = input_.block(0, 0, m, d).transpose();
  const int r = transposed_.compute(rel, floor, true, false);
  rank_ = r;
  if (r == 0) return 0;
  // C V_1 = P R_{1..r}^T (m x r): row perm(j) holds column j of the trapezoid [R11 R12]
  auto K = small_.input(m, r);
  for (int j = 0; j < m; ++j) {
    const int row = transposed_.permutation(j);
    const int top = std::min(j, r - 1);
    for (int i = 0; i <= top; ++i) K(row, i) = transposed_.r_factor(i, j);
    for (int i = top + 1; i < r; ++i) K(row, i) = 0.0;
  }
  small_.compute(0.0, 0.0, false, false);  // full column rank by construction: keep every column
  return rank_;
}

void LevelDecomposition::apply_ut(Eigen::Ref<Eigen::VectorXd> v) const {
  if (rank_ == 0) return;  // no reflection (and the wide way's small QR was not computed: stale)
  if (wide_)
    small_.apply_qt(v);
  else
    direct_.apply_qt(v);
}

void LevelDecomposition::apply_v_right(const Eigen::Ref<const Eigen::MatrixXd>& X, Eigen::Ref<Eigen::MatrixXd> out) {
  if (wide_)
    transposed_.apply_q_right(X, out);
  else
    direct_.apply_v_right(X, out);
}

}  // namespace qpwbc

namespace qpwbc {

void LevelDecomposition::solve_min_norm(const Eigen::Ref<const Eigen::VectorXd>& rhs, Eigen::Ref<Eigen::VectorXd> out) {
  const int r = rank_;
  if (work_.size() < rows_) work_.resize(rows_);
  out.setZero();
  if (r == 0) return;
  auto t = work_.head(rows_);
  t = rhs;
  apply_ut(t);
  out.head(r) = t.head(r);
  triangular().solveInPlace(out.head(r));
  if (wide_)
    transposed_.apply_q(out);
  else
    direct_.apply_v(out);
}

}  // namespace qpwbc
