// The strict-priority cascade over the joint torques (docs/theory.md, sections 4, 5, 9 and 10).
//
// It works on the controlled system of the base actuation (controlled_system.hpp): x = qdd_r and
// f = Gamma = A* x + h* when free floating; x = (P^T qdd_b, qdd_r) and f = (f_b, Gamma) = A_a x + h_a
// with an actuated base (base_actuation.hpp; A_a = A* when free floating); with a contact, x = qdd_r
// and Gamma = A_c x + h_c on the contact-consistent system (contacts.hpp). The variables are the
// metric coordinates z = U x with A_a = U^T U (U upper triangular, the system's own Cholesky
// factor): ||dz||^2 = dx^T A_a dx = df^T A_a^-1 df is the dynamically consistent metric, in which
// the analytic controller measures its levels too, and f = U^T z + h_a (a bijection). For thrusters
// with more thrusters than directions the internal thrusts nu (u = M f_b + N nu, ActuatedBase)
// follow z; they move nothing, so no level sees them. Every level is a least squares
// A_k U^-1 z ~ b_k (task_level.hpp) and every joint limit a row  lo <= G U^-1 z <= hi
// (joint_limits.hpp). The hierarchical solver (hierarchical_solver.hpp) solves
//
//   level 0:  the least violation of the relaxable limits (torque limits are never relaxed)
//   level k:  min ||A_k x - b_k||^2 with every higher level at its optimum, within the limits, damped
//             in the band of singularity_robust.hpp
//   final:    min f^T A_a^-1 f = ||z - z_0||^2  (Gauss's principle; z_0 = U x_0, x_0 the start below),
//             or ||f||^2 = ||U^T z + h_a||^2; then, with internal thrusts, min ||nu||^2 (= ||u||^2 less
//             what f_b fixes), which picks the allocation
//
// starting from z_0: Gamma = 0 (inside every torque box) with the base at its start wrench
// (ActuatedBase::start: zero, clamped into a box, or u = u_min), a point every hard row holds and
// the zero-torque fallback. The base's rows are hard, never relaxed: a box w_lo <= f_b <= w_hi, or
// u_min <= u <= u_max. With no limit active the result is the analytic controller's
// (analytic_controller.hpp), damping included. A relaxable row left empty by a state past a limit
// (lo > hi) is held at its midpoint, where its least violation lies. The torques sent are inside
// their boxes exactly: the solver holds a torque row in z to its feasibility tolerance, and the way
// back through x = U^-1 z adds the rounding of U^-1 (1e-10 relative on hard states); a torque that
// ends outside goes onto its bound, and qdd (and the contact forces) follow the torques sent.
//
// In a closed chain the internal torques nu enter the contact and torque rows only, and the final
// level takes them to 0. So each step first solves the motion alone: the hierarchy over z with
// nu = 0 (its final level min ||z - z_0||^2, an identity level, or ||U^T z + h_a||^2; no internal
// level), on the rows G restricted to z. If every level of it ends at its unconstrained optimum (no
// row held, none relaxed), that point with nu = 0 is the whole hierarchy's solution: no level reads
// nu, so each level's unconstrained optima are those of the motion times every nu, the point keeps
// every row, and min ||nu||^2 is 0 there (docs/theory.md, section 11). Otherwise the whole problem
// is solved. The motion's solver stops at the first row it would have to hold or relax
// (SolverSettings::unconstrained_only): a failed attempt costs the decompositions and unconstrained
// points of the levels down to there, and no active-set iteration.
#pragma once

#include <memory>
#include <optional>
#include <vector>

#include "base_actuation.hpp"
#include "command.hpp"
#include "hierarchical_solver.hpp"
#include "joint_limits.hpp"
#include "task_level.hpp"

namespace qpwbc {

enum class FinalLevel { inertia, euclidean };

struct CascadeSettings {
  SolverSettings solver;
  FinalLevel final_level = FinalLevel::inertia;
  SingularityRobustness robustness;
};

class CascadeController {
 public:
  /// For n joints, the base actuation `base` (null: free floating), `levels`, `limits` and the
  /// `contacts` held (null: none; free floating only).
  CascadeController(int n, std::vector<std::shared_ptr<TaskLevel>> levels,
                    std::vector<std::shared_ptr<JointLimit>> limits, CascadeSettings settings,
                    std::shared_ptr<const BaseActuation> base = nullptr,
                    std::shared_ptr<const ContactSet> contacts = nullptr);

  /// Torques for `sample`: levels and limits are assembled at `sample`, then solved.
  const Command& solve(RobotSample& sample);
  /// The last step's command (its outputs packed, command.hpp).
  const Command& command() const { return command_; }
  /// Forget the warm-start memory and the level monitors' history.
  void reset();
  /// The unilateral contacts' reports for the contact forces f (nc) at the last command's state (a
  /// blend of two commands during a task change).
  std::vector<LimitReport> assess_contacts(const VectorXd& force) const {
    std::vector<LimitReport> reports = command_.report.contacts;
    base_.assess_contacts(force, reports);
    return reports;
  }
  CascadeSettings& settings() { return settings_; }

 private:
  void assemble(RobotSample& sample, const ControlledSystem& system);
  /// Whether z satisfies every non-relaxable row (torque and base limits) to the solver's feasibility tolerance.
  bool holds_hard_rows(const VectorXd& z) const;
  /// The motion alone, nu = 0 (see above): its solution, with (z, 0) in motion_z_, if every level
  /// ended at its unconstrained optimum; else null.
  const Solution* solve_motion();

  ActuatedBase base_;
  int n_;  // the solver's variables: n free floating, r + n (+ k - r internal thrusts) with an actuated base
  std::vector<std::shared_ptr<TaskLevel>> levels_;
  std::vector<std::shared_ptr<JointLimit>> limits_;
  CascadeSettings settings_;
  HierarchicalSolver solver_;
  std::optional<HierarchicalSolver> motion_solver_;  // over z alone, tried first in a closed chain
  Command command_;
  std::vector<LevelMonitor> monitors_;
  // per-step workspaces
  RowMatrixXd G_;                            // [G U^-1, G_nu], on (z, nu)
  std::vector<RowMatrixXd> metric_levels_;   // [A_k U^-1, 0]; [U^-1 0; 0 0] on a joint-basis level
  std::vector<VectorXd> joint_targets_;      // [P^T b_k; P_perp^T b_k], a joint-basis level's target
  VectorXd lo_, hi_;
  Eigen::Array<bool, Eigen::Dynamic, 1> relaxable_;
  RowMatrixXd final_matrix_;
  VectorXd final_target_;
  VectorXd start_;                           // (z_0, nu_0): the start point, and the zero-torque fallback
  VectorXd system_variables_;                // x_0, then x = U^-1 z
  RowMatrixXd internal_matrix_;              // [0 I]: min ||nu||^2 (thrusters with k > r)
  VectorXd internal_target_;
  std::vector<Level> views_;
  std::vector<Level> motion_views_;          // the levels on z alone, nu = 0 (a closed chain)
  VectorXd motion_z_;                        // (z, 0) from the motion alone
};

}  // namespace qpwbc
