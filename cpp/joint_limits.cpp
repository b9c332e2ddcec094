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

void JointLimit::fill_report(const ConstVectorRef& value, const ConstVectorRef& lo, const ConstVectorRef& hi,
                             const ConstVectorRef& quantity, const ConstVectorRef& q_lo, const ConstVectorRef& q_hi,
                             LimitReport& report) const {
  report.name = name_;
  report.active = report.violated = false;
  report.violation = 0.0;
  report.joints.clear();
  for (int i = 0; i < rows(); ++i) {
    const bool active = std::abs(value(i) - lo(i)) <= kReportTolerance * (1 + std::abs(lo(i))) ||
                        std::abs(value(i) - hi(i)) <= kReportTolerance * (1 + std::abs(hi(i)));
    const double excess = std::max(q_lo(i) - quantity(i), quantity(i) - q_hi(i));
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
  tau_min_ = -tau_max_;
  value_.resize(rows());
}

void TorqueLimit::bounds(const RobotSample& sample, Eigen::Ref<RowMatrixXd> G, VectorRef lo, VectorRef hi) const {
  const auto& dynamics = sample.dynamics();
  for (int i = 0; i < rows(); ++i) {
    const int j = joints()[i];
    G.row(i) = dynamics.joint_inertia().row(j);
    lo(i) = -tau_max_(i) - dynamics.joint_bias()(j);
    hi(i) = tau_max_(i) - dynamics.joint_bias()(j);
  }
}

void TorqueLimit::report(const RobotSample&, const ConstVectorRef& torque, const ConstVectorRef&,
                         LimitReport& report) const {
  for (int i = 0; i < rows(); ++i) value_(i) = torque(joints()[i]);
  fill_report(value_, tau_min_, tau_max_, value_, tau_min_, tau_max_, report);
}

AccelerationLimit::AccelerationLimit(std::string name, std::vector<int> joints, double dt)
    : JointLimit(std::move(name), std::move(joints), true), dt_(dt) {
  if (!(dt > 0 && std::isfinite(dt))) throw std::invalid_argument("the control period dt must be positive");
}

void AccelerationLimit::bounds(const RobotSample& sample, Eigen::Ref<RowMatrixXd> G, VectorRef lo,
                               VectorRef hi) const {
  G.setZero();
  for (int i = 0; i < rows(); ++i) G(i, joints()[i]) = 1.0;
  acceleration_bounds(sample, lo, hi);
}

void AccelerationLimit::report(const RobotSample& sample, const ConstVectorRef&, const ConstVectorRef& acceleration,
                               LimitReport& report) const {
  const int m = rows();
  a_lo_.resize(m), a_hi_.resize(m), value_.resize(m), q_value_.resize(m), q_lo_.resize(m), q_hi_.resize(m);
  acceleration_bounds(sample, a_lo_, a_hi_);
  for (int i = 0; i < m; ++i) value_(i) = acceleration(6 + joints()[i]);
  quantity(sample, value_, q_value_, q_lo_, q_hi_);
  fill_report(value_, a_lo_, a_hi_, q_value_, q_lo_, q_hi_, report);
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

void VelocityLimit::quantity(const RobotSample& sample, const ConstVectorRef& acceleration, VectorRef value,
                             VectorRef lo, VectorRef hi) const {
  for (int i = 0; i < rows(); ++i) value(i) = sample.v()(6 + joints()[i]) + dt_ * acceleration(i);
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

void PositionLimit::quantity(const RobotSample& sample, const ConstVectorRef& acceleration, VectorRef value,
                             VectorRef lo, VectorRef hi) const {
  for (int i = 0; i < rows(); ++i) {
    const double q = sample.q()(q_indices_[i]), qd = sample.v()(6 + joints()[i]);
    const double q_next = q + dt_ * qd + 0.5 * dt_ * dt_ * acceleration(i);
    const double past_hi = std::max(q, q_next), past_lo = std::min(q, q_next);
    value(i) = past_hi - q_hi_(i) > q_lo_(i) - past_lo ? past_hi : past_lo;
  }
  lo = q_lo_;
  hi = q_hi_;
}

}  // namespace qpwbc
