// Hard joint limits as bounds on the controlled system's variables x (docs/theory.md, section 5;
// controlled_system.hpp): rows  lo <= G x <= hi, with x = (x_b, qdd_r), x_b the r actuated base
// directions (none when free floating: x = qdd_r), and f = (f_b, Gamma) = A_a x + h_a.
//
//   torque:    -tau_max <= Gamma <= tau_max        G = rows r + j of A_a,  lo/hi = -+tau_max - h_a   (never relaxed)
//   velocity:  |qd + dt qdd| <= qd_max             G = rows r + j of I,   (-+qd_max - qd) / dt
//   position:  q_min + margin <= q + dt qd + dt^2 qdd / 2 <= q_max - margin, plus viability: the
//              next state can still stop before the limit with deceleration qdd_max
//              (viable_acceleration below); G = rows r + j of I.
//
// In the cascade's metric coordinates z = U x (A_a = U^T U) a row becomes G U^-1, read off the
// factor: row r + j of L = U^T (torque), row r + j of U^-1 (velocity, position).
#pragma once

#include <string>
#include <vector>

#include "controlled_system.hpp"
#include "robot_sample.hpp"

namespace qpwbc {

/// How one limit fared at one step: active (a bound reached within 1e-6 relative), violated (the
/// physical quantity past its limit by more than 1e-6) and by how much, the joints at or past a bound.
struct LimitReport {
  std::string name;
  bool active = false;
  bool violated = false;
  double violation = 0.0;
  std::vector<int> joints;  ///< indices of actuated joints, ascending
};

/// Bounds on x; `rows` of them, one per bounded joint, in `joints` order.
class JointLimit {
 public:
  JointLimit(std::string name, std::vector<int> joints, bool relaxable);
  virtual ~JointLimit() = default;

  const std::string& name() const { return name_; }
  int rows() const { return int(joints_.size()); }
  const std::vector<int>& joints() const { return joints_; }
  /// Whether the least-violation level may widen these bounds when they cannot all hold.
  bool relaxable() const { return relaxable_; }

  /// The rows lo <= G x <= hi at `sample` over `system`'s variables (G: rows() x system.size()).
  virtual void bounds(const RobotSample& sample, const ControlledSystem& system, Eigen::Ref<RowMatrixXd> G,
                      VectorRef lo, VectorRef hi) const = 0;
  /// The same rows in `system`'s metric coordinates z = U x (A_a = U^T U, `U_inverse` = U^-1; free
  /// floating: A* and x = qdd_r): the bounds are unchanged, a row becomes G U^-1, read off the
  /// factor with no product. G has system.size() columns, then one per internal variable (zero
  /// but for a closed chain's torque rows, Gamma = P f + P_perp nu: controlled_system.hpp).
  virtual void metric_bounds(const RobotSample& sample, const ControlledSystem& system,
                             const ConstRowMatrixRef& U_inverse, Eigen::Ref<RowMatrixXd> G, VectorRef lo,
                             VectorRef hi) const = 0;
  /// Per row, the value the rows bound directly under the command (Gamma, qdd), with its bounds:
  /// the torque, or the joint acceleration.
  virtual void bounded_value(const RobotSample& sample, const ConstVectorRef& torque,
                             const ConstVectorRef& acceleration, VectorRef value, VectorRef lo, VectorRef hi) const = 0;
  /// Per row, the physical quantity the limit is about under the command (Gamma, qdd), with its
  /// limits: the torque, the next-step velocity, the worse of the position and the next one.
  virtual void quantity(const RobotSample& sample, const ConstVectorRef& torque, const ConstVectorRef& acceleration,
                        VectorRef value, VectorRef lo, VectorRef hi) const = 0;
  /// Puts the command's joint torques (n) back inside a torque box that rounding left them outside
  /// of; true if one moved. The cascade holds its hard rows to the solver's feasibility tolerance
  /// (a larger excess falls back); only TorqueLimit has torques to move.
  virtual bool hold_torques(VectorRef /*torque*/) const { return false; }
  /// Active: a bounded value within 1e-6 (relative) of a bound; violated: the quantity past a
  /// limit by more than 1e-6.
  void report(const RobotSample& sample, const ConstVectorRef& torque, const ConstVectorRef& acceleration,
              LimitReport& report) const;

 private:
  std::string name_;
  std::vector<int> joints_;
  bool relaxable_;
  mutable VectorXd value_, lo_, hi_, quantity_, q_lo_, q_hi_;  // report workspaces
};

/// -tau_max <= Gamma <= tau_max [N m] on `joints`.
class TorqueLimit : public JointLimit {
 public:
  TorqueLimit(std::string name, std::vector<int> joints, VectorXd tau_max);
  void bounds(const RobotSample& sample, const ControlledSystem& system, Eigen::Ref<RowMatrixXd> G, VectorRef lo,
              VectorRef hi) const override;
  /// Gamma_j = (U^T z)_{r+j} + h_a,r+j: the row is row r + j of U^T, i.e. of the Cholesky factor L = U^T.
  void metric_bounds(const RobotSample& sample, const ControlledSystem& system, const ConstRowMatrixRef& U_inverse,
                     Eigen::Ref<RowMatrixXd> G, VectorRef lo, VectorRef hi) const override;
  void bounded_value(const RobotSample& sample, const ConstVectorRef& torque, const ConstVectorRef& acceleration,
                     VectorRef value, VectorRef lo, VectorRef hi) const override;
  void quantity(const RobotSample& sample, const ConstVectorRef& torque, const ConstVectorRef& acceleration,
                VectorRef value, VectorRef lo, VectorRef hi) const override;
  /// Gamma_j <- clamp(Gamma_j, -tau_max, tau_max): a torque held on its bound in the metric coordinates
  /// z comes back through x = U^-1 z with the rounding of U^-1 (1e-10 relative on hard states).
  bool hold_torques(VectorRef torque) const override;

 private:
  /// -tau_max - h_a,r+j <= (A_a x)_{r+j} <= tau_max - h_a,r+j  (free floating: h*_j, A* qdd_r)
  void torque_bounds(const ControlledSystem& system, VectorRef lo, VectorRef hi) const;
  VectorXd tau_max_;  // per row
};

/// a_lo <= qdd_j <= a_hi per joint (rows of the identity); subclasses give the bounds.
class AccelerationLimit : public JointLimit {
 public:
  AccelerationLimit(std::string name, std::vector<int> joints, double dt);
  void bounds(const RobotSample& sample, const ControlledSystem& system, Eigen::Ref<RowMatrixXd> G, VectorRef lo,
              VectorRef hi) const override;
  /// qdd_j = (U^-1 z)_{r+j}: the row is row r + j of U^-1.
  void metric_bounds(const RobotSample& sample, const ControlledSystem& system, const ConstRowMatrixRef& U_inverse,
                     Eigen::Ref<RowMatrixXd> G, VectorRef lo, VectorRef hi) const override;
  void bounded_value(const RobotSample& sample, const ConstVectorRef& torque, const ConstVectorRef& acceleration,
                     VectorRef value, VectorRef lo, VectorRef hi) const override;

 protected:
  /// (a_lo, a_hi) per row at `sample`.
  virtual void acceleration_bounds(const RobotSample& sample, VectorRef lo, VectorRef hi) const = 0;
  double dt_;
};

/// |qd + dt qdd| <= qd_max [rad/s].
class VelocityLimit : public AccelerationLimit {
 public:
  VelocityLimit(std::string name, std::vector<int> joints, double dt, VectorXd qd_max);

 protected:
  void acceleration_bounds(const RobotSample& sample, VectorRef lo, VectorRef hi) const override;
  void quantity(const RobotSample& sample, const ConstVectorRef& torque, const ConstVectorRef& acceleration,
                VectorRef value, VectorRef lo, VectorRef hi) const override;

 private:
  VectorXd qd_max_;
};

/// q_lo <= q_next <= q_hi [rad] with viability under deceleration qdd_max [rad/s^2]; `q_indices`
/// are the joints' configuration indices. The report's quantity is the worse of q and q_next.
class PositionLimit : public AccelerationLimit {
 public:
  PositionLimit(std::string name, std::vector<int> joints, std::vector<int> q_indices, double dt, VectorXd q_lo,
                VectorXd q_hi, VectorXd qdd_max);

 protected:
  void acceleration_bounds(const RobotSample& sample, VectorRef lo, VectorRef hi) const override;
  void quantity(const RobotSample& sample, const ConstVectorRef& torque, const ConstVectorRef& acceleration,
                VectorRef value, VectorRef lo, VectorRef hi) const override;

 private:
  std::vector<int> q_indices_;
  VectorXd q_lo_, q_hi_, qdd_max_;
};

/// Largest qdd after which a joint at `distance` [rad] before its limit, moving towards it at `qd`,
/// can still stop with deceleration qdd_max. With qd+ = qd + dt qdd and q+ = q + dt qd + dt^2 qdd/2,
/// viability qd+^2 <= 2 qdd_max (q_max - q+) is  a qdd^2 + b qdd + c <= 0,  a = dt^2,
/// b = 2 dt qd + qdd_max a, c = qd^2 - 2 qdd_max w, w = distance - dt qd, with discriminant
/// qdd_max a (qdd_max a + 4 dt qd + 8 w); the bound is the upper root (the vertex -b/2a when the
/// state is no longer viable), and at most 2 w / a (q+ <= q_max).
double viable_acceleration(double distance, double qd, double dt, double qdd_max);

}  // namespace qpwbc
