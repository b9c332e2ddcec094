// A priority level: tasks sharing one priority, their rows stacked and reduced to the joint
// accelerations qdd_r. With W = diag(weights) and the reduction of floating_base.hpp the level asks
//
//   W^1/2 (J* qdd_r + c_r) = W^1/2 acc,   c_r = c - J_b A_bb^-1 h_b,
//
// i.e. the least-squares rows  A qdd_r ~ b  with A = W^1/2 J*, b = W^1/2 (acc - c_r).
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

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

  /// Compute every task's rows at `sample` and the level's A and b.
  void assemble(const RobotSample& sample);
  const RowMatrixXd& matrix() const { return matrix_; }  ///< A (rows x n)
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
  VectorXd target_;
  VectorXd reduced_drift_;
};

/// A command sized for n joints and `levels`, each level's report named: what a controller fills per step.
Command command_for(int n, const std::vector<std::shared_ptr<TaskLevel>>& levels);

}  // namespace qpwbc
