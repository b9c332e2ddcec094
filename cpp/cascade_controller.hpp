// The strict-priority cascade over the joint torques (docs/theory.md, sections 4-5).
//
// In the joint accelerations x = qdd_r (Gamma = A* x + h*, a bijection) every level is a least
// squares  A_k x ~ b_k  (task_level.hpp) and every joint limit a row  lo <= G x <= hi
// (joint_limits.hpp). The hierarchical solver (hierarchical_solver.hpp) solves
//
//   level 0:  the least violation of the relaxable limits (torque limits are never relaxed)
//   level k:  min ||A_k x - b_k||^2 with every higher level at its optimum, within the limits
//   final:    min Gamma^T A*^-1 Gamma = ||L^T (x - x_0)||^2  (Gauss's principle; A* = L L^T and
//             x_0 = -A*^-1 h* the joint accelerations at zero torque), or ||Gamma||^2
//
// starting from x_0 (Gamma = 0 is inside every torque box). With no limit active the result is
// the analytic controller's (analytic_controller.hpp). A relaxable row left empty by a state past a
// limit (lo > hi) is held at its midpoint, where its least violation lies.
//
// With an actuated base (base_actuation.hpp, docs/theory.md section 8) the variables are those of the
// controlled system, x = (P^T qdd_b, qdd_r) with f = (f_b, Gamma) = A_a x + h_a in place of A*, h*,
// followed by the thrusts u for thrusters. The base's rows are hard, never relaxed: a box
// w_lo <= f_b <= w_hi, or the allocation P^T B u = f_b with u_min <= u <= u_max; the final level is
// f^T A_a^-1 f (for a six-axis base [w; Gamma]^T A^-1 [w; Gamma]), and with thrusters a last level
// min ||u||^2 picks the allocation when more thrusters than directions leave it free. The start is
// Gamma = 0 with the base at its start wrench (ActuatedBase::start), the zero-torque fallback too.
#pragma once

#include <memory>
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
};

class CascadeController {
 public:
  /// For n joints, the base actuation `base`, `levels` and `limits`.
  CascadeController(int n, std::vector<std::shared_ptr<TaskLevel>> levels,
                    std::vector<std::shared_ptr<JointLimit>> limits, CascadeSettings settings,
                    std::shared_ptr<const BaseActuation> base);

  /// Torques for `sample`: levels and limits are assembled at `sample`, then solved.
  const Command& solve(const RobotSample& sample);
  /// One report per limit, for the last command.
  const std::vector<LimitReport>& limit_reports() const { return limit_reports_; }
  /// The solver's account of the last call (relaxation, active rows, the cap).
  const Solution& solution() const { return solver_.solution(); }
  /// Forget the warm-start memory.
  void reset() { solver_.reset(); }
  CascadeSettings& settings() { return settings_; }

 private:
  void assemble(const RobotSample& sample, const ControlledSystem& system);
  /// Whether x satisfies every non-relaxable row (the torque limits) to the solver's feasibility tolerance.
  bool holds_hard_rows(const VectorXd& x) const;

  ActuatedBase base_;
  int n_;  // the solver's variables: n free floating, r + n (+ k thrusts) with an actuated base
  std::vector<std::shared_ptr<TaskLevel>> levels_;
  std::vector<std::shared_ptr<JointLimit>> limits_;
  CascadeSettings settings_;
  HierarchicalSolver solver_;
  Command command_;
  std::vector<LimitReport> limit_reports_;
  // per-step workspaces
  RowMatrixXd G_;
  VectorXd lo_, hi_;
  Eigen::Array<bool, Eigen::Dynamic, 1> relaxable_;
  RowMatrixXd final_matrix_;
  VectorXd final_target_;
  VectorXd start_;                    // the start point, and the zero-torque fallback
  std::vector<RowMatrixXd> padded_;   // with thrusters: each level's matrix, zero on u
  RowMatrixXd thrust_matrix_;         // [0 I_k]: min ||u||^2
  VectorXd thrust_target_;
  std::vector<Level> views_;
};

}  // namespace qpwbc
