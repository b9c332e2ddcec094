#include "task_level.hpp"

#include <cmath>
#include <stdexcept>
#include <utility>

namespace qpwbc {

TaskLevel::TaskLevel(std::string name, std::vector<std::shared_ptr<Task>> tasks, std::optional<double> band)
    : name_(std::move(name)), tasks_(std::move(tasks)), band_(band), task_rows_(tasks_.size()) {
  if (tasks_.empty()) throw std::invalid_argument(name_ + ": a level needs at least one task");
  if (band_ && !(*band_ >= 0.0 && *band_ < 1.0)) throw std::invalid_argument(name_ + ": band must lie in [0, 1)");
  for (const auto& task : tasks_) rows_ += task->rows();
}

bool TaskLevel::identity(int n) const {
  return tasks_.size() == 1 && tasks_.front()->weight() == 1.0 && tasks_.front()->identity(n);
}

void TaskLevel::assemble(RobotSample& sample, const ControlledSystem& system) {
  const int n = system.size();
  if (matrix_.rows() != rows_ || matrix_.cols() != n) {
    matrix_.resize(rows_, n);
    target_.resize(rows_);
    reduced_drift_.resize(rows_);
    residual_rows_.resize(rows_);
    matrix_is_identity_ = false;
  }
  // a posture over every joint: its rows J = [0 I], drift 0. With x = qdd_r (no closed chain) they
  // give A = I and c_a = 0 on every controlled system, so only b = acc changes and I is written once;
  // in a closed chain (qdd_r = P x + q_0) they give A = P and c_a = q_0, the joint map itself
  const JointMap* map = system.joint_map();
  matrix_is_joint_basis_ = false;
  if (identity(map ? int(map->basis->rows()) : n)) {
    TaskRows& rows = task_rows_.front();
    tasks_.front()->sample_inputs(sample);
    tasks_.front()->compute(sample, rows);
    if (map) {
      matrix_ = *map->basis;
      reduced_drift_ = *map->offset;
      target_ = rows.acc.head(rows_) - reduced_drift_;
      matrix_is_identity_ = false;
      matrix_is_joint_basis_ = true;
      return;
    }
    if (!matrix_is_identity_) {
      matrix_.setIdentity();
      reduced_drift_.setZero();
      matrix_is_identity_ = true;
    }
    target_ = rows.acc;
    return;
  }
  matrix_is_identity_ = false;
  int at = 0;
  for (std::size_t i = 0; i < tasks_.size(); ++i) {
    TaskRows& rows = task_rows_[i];
    tasks_[i]->sample_inputs(sample);
    tasks_[i]->compute(sample, rows);
    const int m = rows.rows;
    auto A = matrix_.middleRows(at, m);
    auto c_r = reduced_drift_.segment(at, m);
    system.reduce(rows.jacobian.topRows(m), rows.drift.head(m), A, c_r);
    auto b = target_.segment(at, m);
    b = rows.acc.head(m) - c_r;
    const double weight = tasks_[i]->weight();
    if (weight != 1.0) {
      const double s = std::sqrt(weight);
      A *= s;
      b *= s;
    }
    at += m;
  }
}

double TaskLevel::residual(const ConstVectorRef& acceleration) const {
  if (matrix_is_identity_)  // J = [0 I], drift 0: J qdd is the joints' part of qdd
    return (acceleration.tail(rows_) - task_rows_.front().acc.head(rows_)).norm();
  int at = 0;
  for (const TaskRows& rows : task_rows_) {
    const int m = rows.rows;
    auto e = residual_rows_.segment(at, m);
    e.noalias() = rows.jacobian.topRows(m) * acceleration;
    e += rows.drift.head(m) - rows.acc.head(m);
    at += m;
  }
  return residual_rows_.head(at).norm();
}

Command command_for(int n, const std::vector<std::shared_ptr<TaskLevel>>& levels, const BaseActuation& base) {
  Command command;
  command.torque.setZero(n);
  command.acceleration.setZero(n + 6);
  command.base.thrust.setZero(base.thruster_count());
  command.report.levels.resize(levels.size());
  command.report.times.levels.resize(levels.size());
  for (std::size_t k = 0; k < levels.size(); ++k) {
    command.report.levels[k].name = levels[k]->name();
    command.report.levels[k].rows = levels[k]->rows();
  }
  return command;
}

}  // namespace qpwbc
