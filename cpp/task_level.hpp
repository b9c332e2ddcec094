// A priority level: tasks sharing one priority, their rows stacked and reduced to the controlled
// system's variables x (controlled_system.hpp; x = qdd_r when free floating). With W = diag(weights)
// the level asks
//
//   W^1/2 (J_a x + c_a) = W^1/2 acc    (free floating: J_a = J*, c_a = c_r = c - J_b A_bb^-1 h_b),
//
// i.e. the least-squares rows  A x ~ b  with A = W^1/2 J_a, b = W^1/2 (acc - c_a).
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "base_actuation.hpp"
#include "command.hpp"
#include "tasks.hpp"

namespace qpwbc {

class TaskLevel {
 public:
  /// `band`: this level's own damping band (singularity_robust.hpp); none: the controller's.
  TaskLevel(std::string name, std::vector<std::shared_ptr<Task>> tasks, std::optional<double> band = std::nullopt);

  const std::string& name() const { return name_; }
  int rows() const { return rows_; }
  const std::optional<double>& band() const { return band_; }
  const std::vector<std::shared_ptr<Task>>& tasks() const { return tasks_; }
  /// Whether A = I_n: one task of weight 1 whose J* is the identity (a posture).
  bool identity(int n) const;

  /// Sample what the tasks read at `sample`, compute every task's rows and the level's A and b
  /// over `system`'s variables.
  void assemble(RobotSample& sample, const ControlledSystem& system);
  const RowMatrixXd& matrix() const { return matrix_; }  ///< A (rows x system size)
  /// After assemble(): A = I and c_a = 0, a posture over every joint on a system whose variables
  /// are the joints (no closed chain: x = qdd_r), decided once here for both controllers.
  bool is_identity() const { return matrix_is_identity_; }
  /// After assemble(): A = P, the joint map's basis (system.joint_map()), for the same posture in
  /// a closed chain (qdd_r = P x + q_0).
  bool is_joint_basis() const { return matrix_is_joint_basis_; }
  const VectorXd& target() const { return target_; }  ///< b (rows)
  /// || J qdd + drift - acc || over the level's rows, unweighted, for the full qdd (nv).
  double residual(const ConstVectorRef& acceleration) const;
  const std::vector<TaskRows>& task_rows() const { return task_rows_; }

 private:
  std::string name_;
  std::vector<std::shared_ptr<Task>> tasks_;
  std::optional<double> band_;
  int rows_ = 0;
  std::vector<TaskRows> task_rows_;
  RowMatrixXd matrix_;
  bool matrix_is_identity_ = false;  // matrix_ = I and reduced_drift_ = 0 (the identity level's, see assemble)
  bool matrix_is_joint_basis_ = false;  // matrix_ = P and reduced_drift_ = q_0
  VectorXd target_;
  VectorXd reduced_drift_;
  mutable VectorXd residual_rows_;  // J qdd + drift - acc, residual()'s workspace
};

/// A command sized for n joints, `levels` and the base's thrusters, each level's report named: what a
/// controller fills per step (ActuatedBase::size_contacts adds the contacts' part).
Command command_for(int n, const std::vector<std::shared_ptr<TaskLevel>>& levels, const BaseActuation& base);

}  // namespace qpwbc
