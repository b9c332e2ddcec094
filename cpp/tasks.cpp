#include "tasks.hpp"

#include <Eigen/Geometry>
#include <stdexcept>
#include <utility>

namespace qpwbc {

namespace {

Eigen::Matrix3d skew(const Eigen::Vector3d& x) {
  Eigen::Matrix3d S;
  S << 0, -x.z(), x.y(), x.z(), 0, -x.x(), -x.y(), x.x(), 0;
  return S;
}

}  // namespace

Eigen::Vector3d rotation_log(const Eigen::Matrix3d& rotation) {
  const Eigen::AngleAxisd angle_axis(Eigen::Quaterniond(rotation).normalized());
  return angle_axis.angle() * angle_axis.axis();
}

void TaskRows::resize(int size, int nv) {
  jacobian.setZero(size, nv);
  drift.setZero(size);
  acc.setZero(size);
  error.setZero(size);
  velocity.setZero(size);
  rows = size;
  constant = false;
}

Task::Task(TaskSettings settings, int size) : settings_(std::move(settings)), size_(size) {
  if (settings_.kp.size() != size || settings_.kd.size() != size)
    throw std::invalid_argument(settings_.name + ": expected " + std::to_string(size) + " gains per axis");
  if (settings_.axes.empty()) throw std::invalid_argument(settings_.name + ": the mask selects no axis");
  velocity_target_.setZero(size);
  acceleration_target_.setZero(size);
}

void Task::set_feedforward(const ConstVectorRef& velocity, const ConstVectorRef& acceleration) {
  velocity_target_ = velocity;
  acceleration_target_ = acceleration;
  has_feedforward_ = true;
}

void Task::compute(const RobotSample& sample, TaskRows& rows) const {
  if (rows.jacobian.rows() != size_ || rows.jacobian.cols() != sample.nv()) rows.resize(size_, sample.nv());
  kinematics(sample, rows);
  rows.acc = settings_.kp.cwiseProduct(rows.error) - settings_.kd.cwiseProduct(rows.velocity);
  if (has_feedforward_)
    rows.acc += acceleration_target_ + settings_.kd.cwiseProduct(velocity_target_);
  const auto& axes = settings_.axes;
  rows.rows = int(axes.size());
  if (rows.rows == size_) return;
  for (int i = 0; i < rows.rows; ++i) {  // axes ascend, so row axes[i] >= i: compact in place
    const int a = axes[i];
    rows.jacobian.row(i) = rows.jacobian.row(a);
    rows.drift(i) = rows.drift(a);
    rows.acc(i) = rows.acc(a);
    rows.error(i) = rows.error(a);
    rows.velocity(i) = rows.velocity(a);
  }
}

FrameTask::FrameTask(TaskSettings settings, int frame_id, int reference_id, int first_row, int row_count)
    : Task(std::move(settings), row_count),
      frame_id_(frame_id),
      reference_id_(reference_id),
      first_row_(first_row),
      row_count_(row_count) {}

void FrameTask::copy_rows(const Vector6d& drift, const Vector6d& velocity, TaskRows& rows) const {
  for (int k = 0; k < row_count_; ++k) {  // element-wise: a dynamic segment of a 6-vector trips g++ 12's
    rows.drift(k) = drift(first_row_ + k);  // -Wstringop-overread on Eigen's AVX-512 packets
    rows.velocity(k) = velocity(first_row_ + k);
  }
}

void FrameTask::set_target(const ConstMatrixRef& rotation, const ConstVectorRef& translation) {
  target_rotation_ = rotation;
  target_translation_ = translation;
}

void FrameTask::sample_inputs(RobotSample& sample) const {
  sample.sample_frame(frame_id_);
  if (reference_id_ >= 0) sample.sample_frame(reference_id_);
}

void FrameTask::kinematics(const RobotSample& sample, TaskRows& rows) const {
  const FrameSample& f = sample.frame(frame_id_);
  Eigen::Matrix3d rotation;
  Eigen::Vector3d translation;
  if (reference_id_ < 0) {
    rows.jacobian = f.jacobian.middleRows(first_row_, row_count_);
    copy_rows(f.drift, f.velocity, rows);
    rotation = f.rotation;
    translation = f.translation;
  } else {
    const FrameSample& r = sample.frame(reference_id_);
    const Eigen::Matrix3d Rt = r.rotation.transpose();
    const Eigen::Vector3d D = f.translation - r.translation;
    const Eigen::Vector3d w_r = r.velocity.tail<3>();
    const Eigen::Vector3d dv = f.velocity.head<3>() - r.velocity.head<3>();
    const Eigen::Vector3d dw = f.velocity.tail<3>() - w_r;
    const Eigen::Matrix3d S_w = skew(w_r), S_D = skew(D);
    const Eigen::Vector3d u = dv - S_w * D;
    Vector6d drift, velocity;
    drift.head<3>() = Rt * (f.drift.head<3>() - r.drift.head<3>() + S_D * r.drift.tail<3>() - S_w * (dv + u));
    drift.tail<3>() = Rt * (f.drift.tail<3>() - r.drift.tail<3>() - S_w * dw);
    velocity.head<3>() = Rt * u;
    velocity.tail<3>() = Rt * dw;
    // J = R_r^T [J_f,lin - J_r,lin + [D]x J_r,ang; J_f,ang - J_r,ang], in workspaces (no temporaries)
    relative_.resize(6, f.jacobian.cols());
    rotated_.resize(6, f.jacobian.cols());
    relative_.topRows<3>() = f.jacobian.topRows<3>() - r.jacobian.topRows<3>();
    relative_.topRows<3>().noalias() += S_D * r.jacobian.bottomRows<3>();
    relative_.bottomRows<3>() = f.jacobian.bottomRows<3>() - r.jacobian.bottomRows<3>();
    rotated_.topRows<3>().noalias() = Rt * relative_.topRows<3>();
    rotated_.bottomRows<3>().noalias() = Rt * relative_.bottomRows<3>();
    rows.jacobian = rotated_.middleRows(first_row_, row_count_);
    copy_rows(drift, velocity, rows);
    rotation = Rt * f.rotation;
    translation = Rt * D;
  }
  const bool linear = first_row_ < 3, angular = first_row_ + row_count_ > 3;
  int at = 0;
  if (linear) rows.error.segment<3>(at) = target_translation_ - translation, at += 3;
  if (angular) rows.error.segment<3>(at) = rotation_log(target_rotation_ * rotation.transpose());
}

JointTask::JointTask(TaskSettings settings, std::vector<int> columns, std::vector<int> q_indices)
    : Task(std::move(settings), int(columns.size())), columns_(std::move(columns)), q_indices_(std::move(q_indices)) {
  if (q_indices_.size() != columns_.size()) throw std::invalid_argument(name() + ": one q index per column");
  target_.setZero(size());
}

void JointTask::set_target(const ConstVectorRef& target) { target_ = target; }

bool JointTask::identity(int n) const {
  if (!identity_shortcut_ || rows() != size() || size() != n) return false;
  for (int i = 0; i < n; ++i)
    if (columns_[i] != 6 + i) return false;
  return true;
}

void JointTask::kinematics(const RobotSample& sample, TaskRows& rows) const {
  // J = [0 E] and drift = 0 are constant: written once, unless a mask compacts them in place each step
  if (!rows.constant) {
    rows.jacobian.setZero();
    rows.drift.setZero();
    for (int i = 0; i < size(); ++i) rows.jacobian(i, columns_[i]) = 1.0;
    rows.constant = Task::rows() == size();  // unmasked
  }
  for (int i = 0; i < size(); ++i) {
    rows.error(i) = target_(i) - sample.q()(q_indices_[i]);
    rows.velocity(i) = sample.v()(columns_[i]);
  }
}

ComTask::ComTask(TaskSettings settings) : Task(std::move(settings), 3) {}

void ComTask::set_target(const ConstVectorRef& target) { target_ = target; }

void ComTask::kinematics(const RobotSample& sample, TaskRows& rows) const {
  const ComSample& com = sample.com();
  rows.jacobian = com.jacobian;
  rows.drift = com.drift;
  rows.error = target_ - com.position;
  rows.velocity = com.jacobian * sample.v();
}

}  // namespace qpwbc
