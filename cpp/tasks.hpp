// Task types: each maps a RobotSample to rows  J qdd + drift = acc  (docs/theory.md, section 2).
//
// The desired acceleration is the PD law  acc = acc_ff + Kd (v_des - J v) + Kp e  per axis, with e
// the position-level error (SO(3) log for orientations), Kp [1/s^2], Kd [1/s]. A mask keeps a
// subset of the axes. Jacobians are full coordinates (m x nv), LOCAL_WORLD_ALIGNED.
#pragma once

#include <string>
#include <vector>

#include "robot_sample.hpp"

namespace qpwbc {

/// One task's rows at one state; only the first `rows` rows are used (the mask compacts them).
struct TaskRows {
  MatrixXd jacobian;  ///< J (rows x nv)
  VectorXd drift;     ///< Jdot v
  VectorXd acc;       ///< desired acceleration
  VectorXd error;     ///< position-level error e
  VectorXd velocity;  ///< J v
  int rows = 0;
  /// jacobian and drift already hold the task's constant rows (an unmasked JointTask): not rewritten
  bool constant = false;

  void resize(int size, int nv);
};

/// Gains, mask, weight and feed-forward of a task; `size` is the number of rows before the mask.
struct TaskSettings {
  std::string name;
  VectorXd kp, kd;               ///< per axis (size)
  std::vector<int> axes;         ///< kept axes, ascending
  double weight = 1.0;
};

class Task {
 public:
  Task(TaskSettings settings, int size);
  virtual ~Task() = default;

  const std::string& name() const { return settings_.name; }
  int size() const { return size_; }
  int rows() const { return int(settings_.axes.size()); }
  double weight() const { return settings_.weight; }
  /// Whether the generalized Jacobian J* is I_n (a posture over every joint, in order, unmasked).
  virtual bool identity(int /*n*/) const { return false; }

  /// v_des and acc_ff (size each); without them the law is  acc = Kp e - Kd J v.
  void set_feedforward(const ConstVectorRef& velocity, const ConstVectorRef& acceleration);
  void clear_feedforward() { has_feedforward_ = false; }

  /// Samples at `sample` what compute() reads: its frames or the CoM (RobotSample keeps each once
  /// per state, so tasks sharing a frame sample it once).
  virtual void sample_inputs(RobotSample& /*sample*/) const {}
  /// The masked rows at `sample`, whose inputs are sampled, into `rows` (resized on first use).
  void compute(const RobotSample& sample, TaskRows& rows) const;

 protected:
  /// The unmasked rows (size of them): J, drift, e and J v into `rows`.
  virtual void kinematics(const RobotSample& sample, TaskRows& rows) const = 0;

 private:
  TaskSettings settings_;
  int size_;
  bool has_feedforward_ = false;
  VectorXd velocity_target_, acceleration_target_;
};

/// Pose rows of a frame, in the world or relative to a reference frame r.
///
/// World: J and drift are the frame's, e = (p_des - p, log3(R_des R^T)).
/// Relative to r (pose (R_r, p_r), twist (v_r, w_r)), D = p_f - p_r, rows in r's axes:
///   xd_lin = R_r^T (v_f - v_r - w_r x D),  xd_ang = R_r^T (w_f - w_r),
/// target = the frame's pose in r; the drifts add the terms of differentiating R_r^T and D.
/// `first_row`/`row_count` pick linear (0, 3), angular (3, 3) or both (0, 6).
class FrameTask : public Task {
 public:
  FrameTask(TaskSettings settings, int frame_id, int reference_id, int first_row, int row_count);

  void set_target(const ConstMatrixRef& rotation, const ConstVectorRef& translation);
  int frame_id() const { return frame_id_; }
  int reference_id() const { return reference_id_; }
  void sample_inputs(RobotSample& sample) const override;

 protected:
  void kinematics(const RobotSample& sample, TaskRows& rows) const override;

 private:
  /// The kept rows of 6-row drift and velocity into `rows`.
  void copy_rows(const Vector6d& drift, const Vector6d& velocity, TaskRows& rows) const;

  int frame_id_, reference_id_, first_row_, row_count_;
  Eigen::Matrix3d target_rotation_ = Eigen::Matrix3d::Identity();
  Eigen::Vector3d target_translation_ = Eigen::Vector3d::Zero();
  // relative to a reference frame: the rows before (relative_) and after (rotated_) R_r^T
  mutable Matrix6Xd relative_, rotated_;
};

/// Joint coordinates: J = [0 E] (E selects the columns), drift = 0, e = q_des - q.
class JointTask : public Task {
 public:
  /// `columns`: velocity indices (6 + joint index); `q_indices`: configuration indices.
  JointTask(TaskSettings settings, std::vector<int> columns, std::vector<int> q_indices);

  void set_target(const ConstVectorRef& target);
  bool identity(int n) const override;
  /// Off: never report J* = I_n, so the controllers take their general path (a test's lever).
  void set_identity_shortcut(bool enabled) { identity_shortcut_ = enabled; }

 protected:
  void kinematics(const RobotSample& sample, TaskRows& rows) const override;

 private:
  std::vector<int> columns_, q_indices_;
  bool identity_shortcut_ = true;
  VectorXd target_;
};

/// Centre-of-mass position (world): J_com, its drift, e = c_des - c. Never controllable by joint
/// torques on a free-floating robot (J_com Sbar = 0): the controllers report it infeasible.
class ComTask : public Task {
 public:
  explicit ComTask(TaskSettings settings);

  void set_target(const ConstVectorRef& target);
  void sample_inputs(RobotSample& sample) const override { sample.sample_com(); }

 protected:
  void kinematics(const RobotSample& sample, TaskRows& rows) const override;

 private:
  Eigen::Vector3d target_ = Eigen::Vector3d::Zero();
};

/// log of a rotation: the rotation vector w with exp([w]x) = R, |w| <= pi.
Eigen::Vector3d rotation_log(const Eigen::Matrix3d& rotation);

}  // namespace qpwbc
