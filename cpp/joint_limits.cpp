#include "joint_limits.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <utility>

namespace qpwbc {

namespace {
constexpr double kReportTolerance = 1e-6;
}

double viable_acceleration(double distance, double qd, double dt, double qdd_max) {
  const double a = dt * dt, w = distance - dt * qd, qa = qdd_max * a;
  const double disc = qa * (qa + 4 * dt * qd + 8 * w);
  const double viability = (std::sqrt(std::max(disc, 0.0)) - 2 * dt * qd - qa) / (2 * a);
  return std::min(viability, w * (2 / a));
}

JointLimit::JointLimit(std::string name, std::vector<int> joints, bool relaxable)
    : name_(std::move(name)), joints_(std::move(joints)), relaxable_(relaxable) {}

void JointLimit::report(const RobotSample& sample, const ConstVectorRef& torque, const ConstVectorRef& acceleration,
                        LimitReport& report) const {
  const int m = rows();
  for (VectorXd* w : {&value_, &lo_, &hi_, &quantity_, &q_lo_, &q_hi_}) w->resize(m);
  bounded_value(sample, torque, acceleration, value_, lo_, hi_);
  quantity(sample, torque, acceleration, quantity_, q_lo_, q_hi_);
  report.name = name_;
  report.active = report.violated = false;
  report.violation = 0.0;
  report.joints.clear();
  for (int i = 0; i < m; ++i) {
    const bool active = std::abs(value_(i) - lo_(i)) <= kReportTolerance * (1 + std::abs(lo_(i))) ||
                        std::abs(value_(i) - hi_(i)) <= kReportTolerance * (1 + std::abs(hi_(i)));
    const double excess = std::max(q_lo_(i) - quantity_(i), quantity_(i) - q_hi_(i));
    const bool violated = excess > kReportTolerance;
    report.active |= active;
    report.violated |= violated;
    report.violation = std::max(report.violation, excess);
    if (active || violated) report.joints.push_back(joints_[i]);
  }
}

TorqueLimit::TorqueLimit(std::string name, std::vector<int> joints, VectorXd tau_max)
    : JointLimit(std::move(name), std::move(joints), false), tau_max_(std::move(tau_max)) {
  if (tau_max_.size() != rows()) throw std::invalid_argument("one torque limit per joint");
}

void TorqueLimit::torque_bounds(const ControlledSystem& system, VectorRef lo, VectorRef hi) const {
  const VectorXd& bias = system.actuated_bias();
  const JointMap* map = system.joint_map();
  const int r = system.base_size();
  for (int i = 0; i < rows(); ++i) {
    const double b = map ? map->basis->row(joints()[i]).dot(bias) : bias(r + joints()[i]);
    lo(i) = -tau_max_(i) - b;
    hi(i) = tau_max_(i) - b;
  }
}

void TorqueLimit::bounds(const RobotSample&, const ControlledSystem& system, Eigen::Ref<RowMatrixXd> G, VectorRef lo,
                         VectorRef hi) const {
  const MatrixXd& inertia = system.actuated_inertia();
  const int r = system.base_size();
  for (int i = 0; i < rows(); ++i) G.row(i) = inertia.row(r + joints()[i]);
  torque_bounds(system, lo, hi);
}

void TorqueLimit::metric_bounds(const RobotSample&, const ControlledSystem& system, const ConstRowMatrixRef&,
                                Eigen::Ref<RowMatrixXd> G, VectorRef lo, VectorRef hi) const {
  const MatrixXd& factor = system.actuated_inertia_llt().matrixLLT();  // L in its lower triangle
  const JointMap* map = system.joint_map();
  const int r = system.base_size(), na = system.size();
  for (int i = 0; i < rows(); ++i) {
    if (map) {  // Gamma_j = P_j (L z + h_a) + P_perp,j nu
      G.row(i).head(na).noalias() = map->basis->row(joints()[i]) * factor.triangularView<Eigen::Lower>();
      G.row(i).tail(G.cols() - na) = map->internal->row(joints()[i]);
      continue;
    }
    const int j = r + joints()[i];
    G.row(i).head(j + 1) = factor.row(j).head(j + 1);
    G.row(i).tail(G.cols() - j - 1).setZero();
  }
  torque_bounds(system, lo, hi);
}

void TorqueLimit::bounded_value(const RobotSample&, const ConstVectorRef& torque, const ConstVectorRef&,
                                VectorRef value, VectorRef lo, VectorRef hi) const {
  for (int i = 0; i < rows(); ++i) value(i) = torque(joints()[i]);
  lo.noalias() = -tau_max_;
  hi = tau_max_;
}

bool TorqueLimit::hold_torques(VectorRef torque) const {
  bool moved = false;
  for (int i = 0; i < rows(); ++i) {
    double& value = torque(joints()[i]);
    const double held = std::min(std::max(value, -tau_max_(i)), tau_max_(i));
    moved = moved || held != value;
    value = held;
  }
  return moved;
}

void TorqueLimit::quantity(const RobotSample& sample, const ConstVectorRef& torque, const ConstVectorRef& acceleration,
                           VectorRef value, VectorRef lo, VectorRef hi) const {
  bounded_value(sample, torque, acceleration, value, lo, hi);
}

AccelerationLimit::AccelerationLimit(std::string name, std::vector<int> joints, double dt)
    : JointLimit(std::move(name), std::move(joints), true), dt_(dt) {
  if (!(dt > 0 && std::isfinite(dt))) throw std::invalid_argument("the control period dt must be positive");
}

void AccelerationLimit::bounds(const RobotSample& sample, const ControlledSystem& system, Eigen::Ref<RowMatrixXd> G,
                               VectorRef lo, VectorRef hi) const {
  G.setZero();
  for (int i = 0; i < rows(); ++i) G(i, system.base_size() + joints()[i]) = 1.0;
  acceleration_bounds(sample, lo, hi);
}

void AccelerationLimit::metric_bounds(const RobotSample& sample, const ControlledSystem& system,
                                      const ConstRowMatrixRef& U_inverse, Eigen::Ref<RowMatrixXd> G, VectorRef lo,
                                      VectorRef hi) const {
  const JointMap* map = system.joint_map();
  const int na = system.size();
  G.rightCols(G.cols() - na).setZero();
  acceleration_bounds(sample, lo, hi);
  for (int i = 0; i < rows(); ++i) {
    if (!map) {
      G.row(i).head(na) = U_inverse.row(system.base_size() + joints()[i]);
      continue;
    }
    // qdd_j = P_j U^-1 z + q_0,j
    G.row(i).head(na).noalias() = map->basis->row(joints()[i]) * U_inverse.triangularView<Eigen::Upper>();
    lo(i) -= (*map->offset)(joints()[i]);
    hi(i) -= (*map->offset)(joints()[i]);
  }
}

void AccelerationLimit::bounded_value(const RobotSample& sample, const ConstVectorRef&,
                                      const ConstVectorRef& acceleration, VectorRef value, VectorRef lo,
                                      VectorRef hi) const {
  for (int i = 0; i < rows(); ++i) value(i) = acceleration(6 + joints()[i]);
  acceleration_bounds(sample, lo, hi);
}

VelocityLimit::VelocityLimit(std::string name, std::vector<int> joints, double dt, VectorXd qd_max)
    : AccelerationLimit(std::move(name), std::move(joints), dt), qd_max_(std::move(qd_max)) {
  if (qd_max_.size() != rows()) throw std::invalid_argument("one velocity limit per joint");
}

void VelocityLimit::acceleration_bounds(const RobotSample& sample, VectorRef lo, VectorRef hi) const {
  for (int i = 0; i < rows(); ++i) {
    const double qd = sample.v()(6 + joints()[i]);
    lo(i) = (-qd_max_(i) - qd) / dt_;
    hi(i) = (qd_max_(i) - qd) / dt_;
  }
}

void VelocityLimit::quantity(const RobotSample& sample, const ConstVectorRef&, const ConstVectorRef& acceleration,
                             VectorRef value, VectorRef lo, VectorRef hi) const {
  for (int i = 0; i < rows(); ++i) {
    const int j = 6 + joints()[i];
    value(i) = sample.v()(j) + dt_ * acceleration(j);
  }
  lo.noalias() = -qd_max_;
  hi = qd_max_;
}

PositionLimit::PositionLimit(std::string name, std::vector<int> joints, std::vector<int> q_indices, double dt,
                             VectorXd q_lo, VectorXd q_hi, VectorXd qdd_max)
    : AccelerationLimit(std::move(name), std::move(joints), dt),
      q_indices_(std::move(q_indices)),
      q_lo_(std::move(q_lo)),
      q_hi_(std::move(q_hi)),
      qdd_max_(std::move(qdd_max)) {
  const auto m = std::size_t(rows());
  if (q_indices_.size() != m || std::size_t(q_lo_.size()) != m || std::size_t(q_hi_.size()) != m ||
      std::size_t(qdd_max_.size()) != m)
    throw std::invalid_argument("one q index, limit pair and qdd_max per joint");
}

void PositionLimit::acceleration_bounds(const RobotSample& sample, VectorRef lo, VectorRef hi) const {
  for (int i = 0; i < rows(); ++i) {
    const double q = sample.q()(q_indices_[i]), qd = sample.v()(6 + joints()[i]);
    // the lower limit is the upper one of the mirrored joint (distance q - q_lo, velocity -qd)
    hi(i) = viable_acceleration(q_hi_(i) - q, qd, dt_, qdd_max_(i));
    lo(i) = -viable_acceleration(q - q_lo_(i), -qd, dt_, qdd_max_(i));
  }
}

void PositionLimit::quantity(const RobotSample& sample, const ConstVectorRef&, const ConstVectorRef& acceleration,
                             VectorRef value, VectorRef lo, VectorRef hi) const {
  for (int i = 0; i < rows(); ++i) {
    const int j = 6 + joints()[i];
    const double q = sample.q()(q_indices_[i]), qd = sample.v()(j);
    const double q_next = q + dt_ * qd + 0.5 * dt_ * dt_ * acceleration(j);
    const double past_hi = std::max(q, q_next), past_lo = std::min(q, q_next);
    value(i) = past_hi - q_hi_(i) > q_lo_(i) - past_lo ? past_hi : past_lo;
  }
  lo = q_lo_;
  hi = q_hi_;
}

}  // namespace qpwbc
