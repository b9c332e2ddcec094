// Sentis and Khatib's nested, dynamically consistent null-space controller (docs/theory.md, section
// 3), on the controlled system of the base actuation (base_actuation.hpp, section 10): free floating,
// x = qdd_r, Gamma = A* x + h*; an actuated base, x = (P^T qdd_b, qdd_r) and the generalized forces
// f = (f_b, Gamma) = A_a x + h_a in place of Gamma, A_a in place of A* (for a six-axis base the full
// system: A, h, J). Written for the free-floating case, with Gamma_0 = 0, N_0 = I_n and, per level
// k, its rows A_k qdd_r ~ b_k (task_level.hpp; A_k = W^1/2 J*_k):
//
//   J_k|p   = A_k N_{k-1}
//   L_k     = J_k|p A*^-1 J_k|p^T,            Lhat_k = U_r diag(1/s_i) U_r^T over s_i > max(eps^2 s_max, floor^2)
//   F_k     = Ldamp_k (b_k - A_k qdd_r(Gamma_{k-1})),   qdd_r(Gamma) = A*^-1 (Gamma - h*)
//   Gamma_k = Gamma_{k-1} + J_k|p^T F_k
//   N_k     = N_{k-1} - A*^-1 J_k|p^T Lhat_k J_k|p
//
// Ldamp_k = U_r diag(1/(s_i + lambda_k^2)) U_r^T is the singularity-robust inverse of
// singularity_robust.hpp (lambda_k = 0 outside its band: Ldamp_k = Lhat_k). The projector keeps the
// exact Lhat_k: the level's directions stay locked for the levels below however much it is damped.
//
// Two exact economies:
// - L_k has rank at most d = dim range(N_{k-1}) = n - (sum of the ranks above). When it has more
//   rows than that (a posture under tasks) it is decomposed in an orthonormal basis Q of
//   range(J_k|p) = A_k range(N_{k-1}); the nonzero eigenvalues of Q^T L_k Q are those of L_k. The
//   basis Y of range(N_{k-1}) is the null space of the rows U_r^T A_j kept by the levels above
//   (each level removes exactly those directions), from one QR. For a posture (A_k = I) Q = Y and
//   Q^T L_k Q = G^T A*^-1 G with G = N_{k-1}^T Y.
// - With S = R^T R the matrix to decompose (s x s), s_max <= tr S and s_min >= 1 / tr S^-1. When
//   1 / tr S^-1 > max(eps^2 tr S, floor^2), every eigenvalue is kept and Lhat = Q S^-1 Q^T exactly:
//   the eigendecomposition is skipped, and so it is in the band, where Ldamp = Q (S + lambda^2 I)^-1 Q^T
//   takes one more Cholesky factorisation.
#pragma once

#include <memory>
#include <vector>

#include <Eigen/Eigenvalues>
#include <Eigen/QR>

#include "base_actuation.hpp"
#include "command.hpp"
#include "singularity_robust.hpp"
#include "task_level.hpp"

namespace qpwbc {

struct AnalyticSettings {
  double eps = 1e-7;     ///< relative singular-value threshold: eigenvalues s_i <= eps^2 s_max are dropped
  double floor = 1e-12;  ///< absolute singular-value threshold (eigenvalues s_i <= floor^2 are dropped)
  SingularityRobustness robustness;
};

class AnalyticController {
 public:
  /// For n joints and the base actuation `base` (null: free floating), which it does not bound (a
  /// box or thrust bound is reported in command.base, not imposed).
  AnalyticController(int n, std::vector<std::shared_ptr<TaskLevel>> levels, AnalyticSettings settings,
                     std::shared_ptr<const BaseActuation> base = nullptr);

  /// Torques (and base wrench, thrusts) for `sample`; the levels are assembled at `sample` first.
  const Command& solve(const RobotSample& sample);
  const AnalyticSettings& settings() const { return settings_; }
  /// Forget the level monitors' history (their hysteresis).
  void reset();

 private:
  /// The inverses of S = Q^T L_k Q (Q = I, Y or a basis of range(A_k Y)) as factors: kept_ with
  /// Lhat_k = kept_ kept_^T, and the damped one, Ldamp_k = factor() factor()^T; fills the level's
  /// rank, spectrum and damping. Returns the spectrum of the kept directions.
  LevelSpectrum invert(bool restricted, double band, LevelReport& report);
  /// Ldamp_k's factor: kept_ outside the band.
  const MatrixXd& damped_factor() const { return damped_ ? damped_factor_ : kept_; }

  ActuatedBase base_;
  int n_;  // the controlled system's size: n free floating, r + n with an actuated base
  std::vector<std::shared_ptr<TaskLevel>> levels_;
  AnalyticSettings settings_;
  Command command_;
  VectorXd generalized_force_;  // Gamma_k (f_k with an actuated base)
  // per-step workspaces
  MatrixXd nullspace_;          // N_{k-1} (n x n)
  MatrixXd projected_;          // J_k|p (m x n)
  MatrixXd inertia_inv_jt_;     // A*^-1 J_k|p^T (n x m)
  std::vector<LevelMonitor> monitors_;
  MatrixXd kept_;               // Q U_r diag(s^-1/2) (m x r)
  bool damped_ = false;         // lambda_k > 0 at this level
  MatrixXd damped_factor_;      // Q U_r diag((s + lambda^2)^-1/2), or Q R_lambda^-1 (m x r)
  MatrixXd damped_matrix_;      // S + lambda^2 I
  MatrixXd controlled_;         // rows U_r^T A_j of the levels above, transposed (n x sum r)
  MatrixXd basis_;              // Q (m x d)
  MatrixXd gram_factor_;        // L^-1 G for the posture's restricted matrix (n x d)
  MatrixXd inverse_factor_;     // R^-1 of S = R^T R
  VectorXd joint_acceleration_; // qdd_r(Gamma_{k-1})
  VectorXd residual_;           // b_k - A_k qdd_r(Gamma_{k-1})
  VectorXd force_;              // F_k
  VectorXd weights_;            // kept_^T residual
  Eigen::SelfAdjointEigenSolver<MatrixXd> eigen_;
  Eigen::LLT<MatrixXd> decomposed_llt_;
  Eigen::HouseholderQR<MatrixXd> qr_;
};

}  // namespace qpwbc
