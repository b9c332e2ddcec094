// Sentis and Khatib's nested, dynamically consistent null-space controller (docs/theory.md, section
// 3), on the controlled system of the base actuation (base_actuation.hpp, section 10): free floating,
// x = qdd_r, Gamma = A* x + h*; an actuated base, x = (P^T qdd_b, qdd_r) and the generalized forces
// f = (f_b, Gamma) = A_a x + h_a in place of Gamma, A_a in place of A* (for a six-axis base the full
// system: A, h, J); with a contact, the contact-consistent system of contacts.hpp (A_c, h_c, J_c*:
// Sentis and Khatib's support-consistent controller). Written for the free-floating case, with
// Gamma_0 = 0, N_0 = I_n and, per level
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
//   Q^T L_k Q = G^T A*^-1 G with G = N_{k-1}^T Y; so it is for any isometry A_k (A_k^T A_k = I: a
//   posture over a closed chain, A_k = P) with Q = A_k Y.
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
#include "cholesky.hpp"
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
  /// For n joints, the base actuation `base` (null: free floating), which it does not bound (a
  /// box or thrust bound is reported in command.base, not imposed), and the `contacts` held (null:
  /// none; free floating only).
  AnalyticController(int n, std::vector<std::shared_ptr<TaskLevel>> levels, AnalyticSettings settings,
                     std::shared_ptr<const BaseActuation> base = nullptr,
                     std::shared_ptr<const ContactSet> contacts = nullptr);

  /// Torques (and base wrench, thrusts) for `sample`; the levels are assembled at `sample` first.
  const Command& solve(RobotSample& sample);
  /// The last step's command (its outputs packed, command.hpp).
  const Command& command() const { return command_; }
  const AnalyticSettings& settings() const { return settings_; }
  /// Forget the level monitors' history (their hysteresis).
  void reset();
  /// The unilateral contacts' reports for the contact forces f (nc) at the last command's state (a
  /// blend of two commands during a task change).
  std::vector<LimitReport> assess_contacts(const VectorXd& force) const {
    std::vector<LimitReport> reports = command_.report.contacts;
    base_.assess_contacts(force, reports);
    return reports;
  }

 private:
  /// One level's workspaces. Each level keeps its own, so their sizes settle after the first step
  /// and a step allocates nothing; a level reallocates only when its rank or restriction changes.
  struct LevelWork {
    MatrixXd projected;          // J_k|p (m x n)
    RowMatrixXd metric_rows;     // J_k|p U^-1 (m x n), A* = U^T U
    MatrixXd inertia_inv_jt;     // A*^-1 J_k|p^T = U^-1 (J_k|p U^-1)^T (n x m)
    MatrixXd task_inertia;       // L_k = J_k|p A*^-1 J_k|p^T (m x m), restricted tasks
    MatrixXd null_basis;         // Y (n x d), restricted levels
    MatrixXd range_rows;         // A_k Y (m x d)
    MatrixXd range_basis;        // Q (m x d), restricted tasks
    MatrixXd range_projection;   // Q^T L_k (d x m)
    MatrixXd null_rows;          // G = N^T Y for the posture's restricted matrix (n x d)
    MatrixXd gram_factor;        // L^-1 G = U^-T G (n x d)
    RowMatrixXd inverse_factor;  // R^-1 of S = R^T R
    MatrixXd kept;               // Q U_r diag(s^-1/2) (m x r)
    MatrixXd damped_factor;      // Q U_r diag((s + lambda^2)^-1/2), or Q R_lambda^-1 (m x r)
    MatrixXd damped_matrix;      // S + lambda^2 I
    MatrixXd lock_left;          // A*^-1 J_k|p^T kept (n x r)
    MatrixXd lock_right;         // kept^T J_k|p (r x n)
    VectorXd residual;           // b_k - A_k qdd_r(Gamma_{k-1})
    VectorXd weights;            // factor^T residual
    VectorXd force;              // F_k
    VectorXd step;               // J_k|p^T F_k (its torque), solved in place into its acceleration when
                                 // inertia_inv_jt is not formed
    VectorXd householder;        // workspace applying Y's reflectors
    bool damped = false;         // lambda_k > 0 at this level
    Eigen::SelfAdjointEigenSolver<MatrixXd> eigen;
    Cholesky decomposed_llt;
    Eigen::HouseholderQR<MatrixXd> controlled_qr;  // of the kept rows above, for Y
    Eigen::HouseholderQR<MatrixXd> range_qr;       // of A_k Y, for Q

    /// Ldamp_k's factor: kept outside the band.
    const MatrixXd& factor() const { return damped ? damped_factor : kept; }
  };

  /// The inverses of S = Q^T L_k Q (Q = I, Y or a basis of range(A_k Y)) as factors: work.kept with
  /// Lhat_k = kept kept^T, and the damped one, Ldamp_k = factor() factor()^T; fills the level's
  /// rank, spectrum and damping. `basis` is Q when the level is restricted. Returns the spectrum of
  /// the kept directions.
  LevelSpectrum invert(const MatrixXd* basis, double band, LevelWork& work, LevelReport& report) const;

  ActuatedBase base_;
  int n_;  // the controlled system's size: n free floating, r + n with an actuated base
  std::vector<std::shared_ptr<TaskLevel>> levels_;
  AnalyticSettings settings_;
  Command command_;
  VectorXd generalized_force_;  // Gamma_k (f_k with an actuated base)
  std::vector<LevelMonitor> monitors_;
  std::vector<LevelWork> work_;
  MatrixXd nullspace_;          // N_{k-1} (n x n)
  MatrixXd controlled_;         // rows U_r^T A_j of the levels above, transposed (n x sum r)
  VectorXd joint_acceleration_; // qdd_r(Gamma_{k-1})
  VectorXd metric_step_;        // inverse_factor_solve's workspace (a last level with no A*^-1 J|p^T)
};

}  // namespace qpwbc
