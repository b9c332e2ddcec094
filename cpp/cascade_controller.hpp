// The strict-priority cascade over the joint torques (docs/theory.md, sections 4, 5 and 9).
//
// The variables are the metric coordinates z = U x of the joint accelerations x = qdd_r, with
// A* = U^T U (U upper triangular): ||dz||^2 = dx^T A* dx = dGamma^T A*^-1 dGamma is the dynamically
// consistent metric, in which the analytic controller measures its levels too, and
// Gamma = U^T z + h* (a bijection). Every level is a least squares  A_k U^-1 z ~ b_k
// (task_level.hpp) and every joint limit a row  lo <= G U^-1 z <= hi  (joint_limits.hpp). The
// hierarchical solver (hierarchical_solver.hpp) solves
//
//   level 0:  the least violation of the relaxable limits (torque limits are never relaxed)
//   level k:  min ||A_k x - b_k||^2 with every higher level at its optimum, within the limits, damped
//             in the band of singularity_robust.hpp
//   final:    min Gamma^T A*^-1 Gamma = ||z - z_0||^2  (Gauss's principle; z_0 = U x_0 and
//             x_0 = -A*^-1 h* the joint accelerations at zero torque), or ||Gamma||^2 = ||U^T z + h*||^2
//
// starting from z_0 (Gamma = 0 is inside every torque box). With no limit active the result is
// the analytic controller's (analytic_controller.hpp), damping included. A relaxable row left empty
// by a state past a limit (lo > hi) is held at its midpoint, where its least violation lies.
#pragma once

#include <memory>
#include <vector>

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
  CascadeController(int n, std::vector<std::shared_ptr<TaskLevel>> levels,
                    std::vector<std::shared_ptr<JointLimit>> limits, CascadeSettings settings);

  /// Torques for `sample`: levels and limits are assembled at `sample`, then solved.
  const Command& solve(const RobotSample& sample);
  /// One report per limit, for the last command.
  const std::vector<LimitReport>& limit_reports() const { return limit_reports_; }
  /// The solver's account of the last call (relaxation, active rows, the cap).
  const Solution& solution() const { return solver_.solution(); }
  /// Forget the warm-start memory and the level monitors' history.
  void reset();
  CascadeSettings& settings() { return settings_; }

 private:
  void assemble(const RobotSample& sample);
  /// Whether z satisfies every non-relaxable row (the torque limits) to the solver's feasibility tolerance.
  bool holds_hard_rows(const VectorXd& z) const;

  int n_;
  std::vector<std::shared_ptr<TaskLevel>> levels_;
  std::vector<std::shared_ptr<JointLimit>> limits_;
  CascadeSettings settings_;
  HierarchicalSolver solver_;
  Command command_;
  std::vector<LimitReport> limit_reports_;
  std::vector<LevelMonitor> monitors_;
  // per-step workspaces
  MatrixXd factor_inverse_;                  // U^-1 (upper triangular)
  RowMatrixXd G_;                            // G U^-1, on z
  std::vector<RowMatrixXd> metric_levels_;   // A_k U^-1
  VectorXd lo_, hi_;
  Eigen::Array<bool, Eigen::Dynamic, 1> relaxable_;
  RowMatrixXd final_matrix_;
  VectorXd final_target_;
  VectorXd start_;                           // z_0
  VectorXd joint_acceleration_;
  std::vector<Level> views_;
};

}  // namespace qpwbc
