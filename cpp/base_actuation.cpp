#include "base_actuation.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include <Eigen/Geometry>
#include <Eigen/SVD>

namespace qpwbc {

namespace {
constexpr double kRankTolerance = 1e-9;    // singular values of B below this times the largest are zero
constexpr double kReportTolerance = 1e-6;  // a bound within this (relative) is active, as for joint limits

/// How far `value` is past [lo, hi] (0 inside); `active` when it is within kReportTolerance of a bound.
double excess(const ConstVectorRef& value, const ConstVectorRef& lo, const ConstVectorRef& hi, bool& active) {
  double worst = 0.0;
  for (Eigen::Index i = 0; i < value.size(); ++i) {
    worst = std::max({worst, lo(i) - value(i), value(i) - hi(i)});
    active |= std::abs(value(i) - lo(i)) <= kReportTolerance * (1 + std::abs(lo(i))) ||
              std::abs(value(i) - hi(i)) <= kReportTolerance * (1 + std::abs(hi(i)));
  }
  return worst;
}
}  // namespace

BaseActuation::BaseActuation(BaseKind kind) : kind_(kind), actuated_(6, 0), unactuated_(Matrix6Xd::Identity(6, 6)),
                                              allocation_(6, 0) {}

BaseActuation BaseActuation::free_floating() { return BaseActuation(BaseKind::free_floating); }

BaseActuation BaseActuation::wrench_box(const Vector6d& lower, const Vector6d& upper) {
  for (int i = 0; i < 6; ++i) {
    if (std::isnan(lower(i)) || std::isnan(upper(i)) || lower(i) > upper(i))
      throw std::invalid_argument("wrench_box: axis " + std::to_string(i) + " needs lower <= upper, got " +
                                  std::to_string(lower(i)) + " > " + std::to_string(upper(i)));
  }
  BaseActuation base(BaseKind::wrench_box);
  base.wrench_lower_ = lower;
  base.wrench_upper_ = upper;
  base.set_directions(Matrix6Xd::Identity(6, 6));
  return base;
}

BaseActuation BaseActuation::thrusters(const std::vector<Thruster>& thrusters) {
  if (thrusters.empty()) throw std::invalid_argument("thrusters: expected at least one thruster");
  BaseActuation base(BaseKind::thrusters);
  const int k = int(thrusters.size());
  base.allocation_.resize(6, k);
  base.thrust_lower_.resize(k);
  base.thrust_upper_.resize(k);
  for (int i = 0; i < k; ++i) {
    const Thruster& t = thrusters[i];
    const std::string where = "thrusters[" + std::to_string(i) + "]: ";
    if (!t.position.allFinite() || !t.direction.allFinite() || !std::isfinite(t.torque_coefficient) ||
        std::isnan(t.min_thrust) || std::isnan(t.max_thrust))
      throw std::invalid_argument(where + "non-finite data");
    if (std::abs(t.direction.norm() - 1.0) > 1e-9) throw std::invalid_argument(where + "direction must be a unit vector");
    if (!(0.0 <= t.min_thrust && t.min_thrust <= t.max_thrust))
      throw std::invalid_argument(where + "expected 0 <= min_thrust <= max_thrust");
    base.allocation_.col(i).head<3>() = t.direction;
    base.allocation_.col(i).tail<3>() = t.position.cross(t.direction) + t.torque_coefficient * t.direction;
    base.thrust_lower_(i) = t.min_thrust;
    base.thrust_upper_(i) = t.max_thrust;
  }
  base.set_directions(base.allocation_);
  return base;
}

void BaseActuation::set_directions(const Matrix6Xd& wrenches) {
  const Eigen::JacobiSVD<MatrixXd> svd(wrenches, Eigen::ComputeFullU);
  const auto& s = svd.singularValues();
  int rank = 0;
  while (rank < s.size() && s(rank) > kRankTolerance * s(0)) ++rank;
  if (rank == 6) {  // every wrench: any orthonormal basis, and the identity keeps A_a = A exactly
    actuated_ = Matrix6Xd::Identity(6, 6);
    unactuated_.resize(6, 0);
  } else {
    actuated_ = svd.matrixU().leftCols(rank);
    unactuated_ = svd.matrixU().rightCols(6 - rank);
  }
}

void BaseActuation::assess(BaseCommand& base) const {
  base.active = false;
  base.violation = 0.0;
  if (kind_ == BaseKind::thrusters) {
    base.violation = excess(base.thrust, thrust_lower_, thrust_upper_, base.active);
  } else if (kind_ == BaseKind::wrench_box) {
    base.violation = excess(base.wrench, wrench_lower_, wrench_upper_, base.active);
  }
}

ActuatedDynamics::ActuatedDynamics(int nv, const BaseActuation& base)
    : FormedSystem(base.actuated() + nv - 6), n_(nv - 6), r_(base.actuated()), o_(6 - base.actuated()) {
  if (r_ < 1) throw std::invalid_argument("ActuatedDynamics needs at least one actuated base direction");
  const int na = r_ + n_;
  rotation_.leftCols(o_) = base.unactuated_directions();
  rotation_.rightCols(r_) = base.actuated_directions();
  actuated_directions_ = base.actuated_directions();
  rotated_.setZero(nv, nv);
  rotated_bias_.setZero(nv);
  unactuated_llt_ = Cholesky(o_);
  coupling_.setZero(o_, na);
  coupling_bias_.setZero(o_);
  base_coupling_.setZero(6, na);
  base_bias_.setZero();
}

bool ActuatedDynamics::update(const ConstMatrixRef& inertia, const ConstVectorRef& nonlinear) {
  const int na = r_ + n_;
  if (o_ == 0) {  // P = I: the full system
    inertia_ = inertia;
    bias_ = nonlinear;
  } else {
    // A' = T_nv^T A T_nv, h' = T_nv^T h with T_nv = blockdiag(T, I_n)
    rotated_.topLeftCorner<6, 6>().noalias() = rotation_.transpose() * (inertia.topLeftCorner<6, 6>() * rotation_);
    rotated_.topRightCorner(6, n_).noalias() = rotation_.transpose() * inertia.topRightCorner(6, n_);
    rotated_.bottomLeftCorner(n_, 6) = rotated_.topRightCorner(6, n_).transpose();
    rotated_.bottomRightCorner(n_, n_) = inertia.bottomRightCorner(n_, n_);
    rotated_bias_.head<6>().noalias() = rotation_.transpose() * nonlinear.head<6>();
    rotated_bias_.tail(n_) = nonlinear.tail(n_);
    unactuated_llt_.compute(rotated_.topLeftCorner(o_, o_));
    if (unactuated_llt_.info() != Eigen::Success) return false;
    coupling_ = rotated_.topRightCorner(o_, na);
    unactuated_llt_.solveInPlace(coupling_);
    coupling_bias_ = rotated_bias_.head(o_);
    unactuated_llt_.solveInPlace(coupling_bias_);
    inertia_ = rotated_.bottomRightCorner(na, na);
    inertia_.noalias() -= rotated_.bottomLeftCorner(na, o_) * coupling_;
    bias_ = rotated_bias_.tail(na);
    bias_.noalias() -= rotated_.bottomLeftCorner(na, o_) * coupling_bias_;
    base_coupling_.noalias() = rotation_.leftCols(o_) * coupling_;
    base_bias_.noalias() = rotation_.leftCols(o_) * coupling_bias_;
  }
  return factor();
}

void ActuatedDynamics::reduce(const ConstMatrixRef& jacobian, const ConstVectorRef& drift,
                              Eigen::Ref<RowMatrixXd> reduced_jacobian, VectorRef reduced_drift) const {
  reduced_drift = drift;
  if (o_ == 0) {
    reduced_jacobian = jacobian;
    return;
  }
  // J_a = [J_b P, J_r] - J_b (P_perp C),  c_a = c - J_b (P_perp e)
  const auto J_b = jacobian.leftCols(6);  // dynamic: see ContactDynamics::update on fixed-size depth
  reduced_jacobian.leftCols(r_).noalias() = J_b * actuated_directions_;
  reduced_jacobian.rightCols(n_) = jacobian.rightCols(n_);
  reduced_jacobian.noalias() -= J_b * base_coupling_;
  reduced_drift.noalias() -= J_b * base_bias_;
}

void ActuatedDynamics::full_acceleration(const ConstVectorRef& x, VectorRef acceleration) const {
  if (o_ == 0) {
    acceleration = x;
    return;
  }
  // qdd_b = P_perp qdd'_o + P x_b = P x_b - (P_perp C) x - P_perp e,  qdd_r = x_r
  acceleration.head<6>() = -base_bias_;
  acceleration.head<6>().noalias() -= base_coupling_ * x;
  acceleration.head<6>().noalias() += actuated_directions_ * x.head(r_);
  acceleration.tail(n_) = x.tail(n_);
}

ActuatedBase::ActuatedBase(int n, std::shared_ptr<const BaseActuation> base, std::shared_ptr<const ContactSet> contacts)
    : n_(n),
      base_(base ? std::move(base) : std::make_shared<const BaseActuation>(BaseActuation::free_floating())),
      internal_directions_(0, 0) {
  if (contacts && contacts->size() > 0) {
    if (base_->kind() != BaseKind::free_floating)
      throw std::invalid_argument("contacts are supported on a free-floating base only");
    const int rows = contacts->limit_rows(), nc = contacts->size();
    contact_ = std::make_unique<ContactDynamics>(n + 6, std::move(contacts));
    limit_matrix_.setZero(rows, nc);
    force_map_.setZero(nc, contact_->size());
    metric_force_.setZero(nc, contact_->size());
    force_offset_.setZero(nc);
    limit_bound_.setZero(rows);
  }
  if (base_->kind() != BaseKind::free_floating) actuated_ = std::make_unique<ActuatedDynamics>(n + 6, *base_);
  if (base_->kind() == BaseKind::thrusters) {
    const int r = base_->actuated(), k = base_->thruster_count();
    allocation_inverse_ = base_->allocation().completeOrthogonalDecomposition().pseudoInverse();
    reduced_allocation_ = base_->actuated_directions().transpose() * base_->allocation();
    // P^T B = W diag(s) V^T has rank r (P spans range B): M = V_r diag(1/s) W^T, N = V_{r+1..k}
    const Eigen::JacobiSVD<MatrixXd> svd(reduced_allocation_, Eigen::ComputeFullU | Eigen::ComputeFullV);
    thrust_map_ = svd.matrixV().leftCols(r) * svd.singularValues().cwiseInverse().asDiagonal() *
                  svd.matrixU().transpose();
    internal_directions_ = svd.matrixV().rightCols(k - r);
  }
  force_.setZero(system_size());
  x_.setZero(system_size());
}

void ActuatedBase::size_contacts(Command& command) const {
  command.contact_force.setZero(contact_ ? contact_->contacts().size() : 0);
  command.report.contacts.clear();
  if (!contact_) return;
  for (const Contact& contact : contact_->contacts().contacts()) {
    if (contact.limits.rows(contact.size()) == 0) continue;
    LimitReport report;
    report.name = contact.name;
    command.report.contacts.push_back(report);
  }
}

void ActuatedBase::contact_bounds(const ConstRowMatrixRef& U_inverse, Eigen::Ref<RowMatrixXd> G, VectorRef lo,
                                  VectorRef hi) {
  if (!contact_ || limit_matrix_.rows() == 0) return;  // bilateral contacts only: no row
  contact_->limit_rows(limit_matrix_, limit_bound_);
  contact_->force_map(force_map_, force_offset_);
  // C (F U^-1): the nc rows of F meet U^-1, not the more rows of C
  metric_force_.noalias() = force_map_ * U_inverse;  // dense: its lower zeros are stored
  G.leftCols(metric_force_.cols()).noalias() = limit_matrix_ * metric_force_;
  G.rightCols(contact_->internal()).noalias() = -limit_matrix_ * contact_->internal_force_map();
  hi = limit_bound_;
  hi.noalias() -= limit_matrix_ * force_offset_;
  lo.setConstant(-std::numeric_limits<double>::infinity());
}

int ActuatedBase::rows() const {
  switch (base_->kind()) {
    case BaseKind::wrench_box: return 6;
    case BaseKind::thrusters: return base_->thruster_count();
    case BaseKind::free_floating: break;
  }
  return 0;
}

const ControlledSystem& ActuatedBase::update(RobotSample& sample) {
  if (contact_) {
    contact_->update(sample);
    return *contact_;
  }
  if (!actuated_) return sample.free_floating();
  if (!actuated_->update(sample.inertia(), sample.nonlinear()))
    throw std::runtime_error("the actuated-base inertia is not positive definite at this state");
  return *actuated_;
}

void ActuatedBase::start(const ControlledSystem& system, VectorRef x, VectorRef nu) const {
  const int r = base_->actuated();
  switch (base_->kind()) {
    case BaseKind::free_floating:
      x = system.zero_force_acceleration();
      nu.setZero();  // contacts' internal torques: Gamma = 0
      return;
    case BaseKind::wrench_box:
      x.head(r) = Vector6d::Zero().cwiseMax(base_->wrench_lower()).cwiseMin(base_->wrench_upper());
      break;
    case BaseKind::thrusters:
      x.head(r).noalias() = reduced_allocation_ * base_->thrust_lower();
      nu.noalias() = internal_directions_.transpose() * base_->thrust_lower();
      break;
  }
  x.segment(r, n_).setZero();
  x -= system.actuated_bias();
  system.actuated_inertia_llt().solveInPlace(x);
}

void ActuatedBase::metric_bounds(const ControlledSystem& system, Eigen::Ref<RowMatrixXd> G_z,
                                 Eigen::Ref<RowMatrixXd> G_nu, VectorRef lo, VectorRef hi) const {
  const int r = base_->actuated();
  const MatrixXd& factor = system.actuated_inertia_llt().matrixLLT();  // L in its lower triangle
  const VectorXd& h_a = system.actuated_bias();
  if (base_->kind() == BaseKind::wrench_box) {
    for (int i = 0; i < 6; ++i) {
      G_z.row(i).head(i + 1) = factor.row(i).head(i + 1);
      G_z.row(i).tail(G_z.cols() - i - 1).setZero();
    }
    lo = base_->wrench_lower() - h_a.head<6>();
    hi = base_->wrench_upper() - h_a.head<6>();
  } else if (base_->kind() == BaseKind::thrusters) {
    G_z.rightCols(G_z.cols() - r).setZero();
    G_z.leftCols(r).noalias() = thrust_map_ * factor.topLeftCorner(r, r).triangularView<Eigen::Lower>();
    G_nu = internal_directions_;
    lo.noalias() = -thrust_map_ * h_a.head(r);
    hi = lo;
    lo += base_->thrust_lower();
    hi += base_->thrust_upper();
  }
}

void ActuatedBase::output_force(const ControlledSystem& system, const ConstVectorRef& force, Command& command) {
  const int r = base_->actuated();
  const JointMap* map = system.joint_map();
  if (map) {
    command.torque.noalias() = *map->basis * force;  // Gamma = P f, no internal torque
  } else {
    command.torque = force.tail(n_);
  }
  output_contacts(command);
  if (!actuated_) return;
  command.base.wrench.noalias() = base_->actuated_directions() * force.head(r);
  if (base_->kind() == BaseKind::thrusters) command.base.thrust.noalias() = allocation_inverse_ * command.base.wrench;
  finish(system, command);
}

void ActuatedBase::output_variables(const ControlledSystem& system, const ConstVectorRef& x, const ConstVectorRef& nu,
                                    Command& command) {
  if (!actuated_) {
    if (contact_) {
      contact_->torque(x, nu, command.torque);
    } else {
      system.force(x, command.torque);
    }
    system.full_acceleration(x, command.acceleration);
    output_contacts(command);
    return;
  }
  system.force(x, force_);
  command.torque = force_.tail(n_);
  if (base_->kind() == BaseKind::wrench_box) {
    command.base.wrench = force_.head<6>().cwiseMax(base_->wrench_lower()).cwiseMin(base_->wrench_upper());
  } else {
    BaseCommand& base = command.base;
    base.thrust.noalias() = thrust_map_ * force_.head(base_->actuated());
    base.thrust.noalias() += internal_directions_ * nu;
    base.thrust = base.thrust.cwiseMax(base_->thrust_lower()).cwiseMin(base_->thrust_upper());
  }
  finish(system, command);
}

void ActuatedBase::resend(const ControlledSystem& system, Command& command) {
  if (actuated_) {
    finish(system, command);
    return;
  }
  const JointMap* map = system.joint_map();
  if (map) {
    x_.noalias() = map->basis->transpose() * command.torque;
  } else {
    x_ = command.torque;
  }
  x_ -= system.actuated_bias();
  system.actuated_inertia_llt().solveInPlace(x_);
  system.full_acceleration(x_, command.acceleration);
  output_contacts(command);
}

void ActuatedBase::output_contacts(Command& command) const {
  if (!contact_) return;
  contact_->contact_force(command.acceleration, command.torque, command.contact_force);
  assess_contacts(command.contact_force, command.report.contacts);
}

void ActuatedBase::assess_contacts(const ConstVectorRef& force, std::vector<LimitReport>& reports) const {
  if (contact_) contact_->assess(force, reports);
}

void ActuatedBase::finish(const ControlledSystem& system, Command& command) {
  const int r = base_->actuated();
  BaseCommand& base = command.base;
  if (base_->kind() == BaseKind::thrusters) base.wrench.noalias() = base_->allocation() * base.thrust;
  base_->assess(base);
  // qdd from what is sent: x = A_a^-1 ([P^T w; Gamma] - h_a)
  x_.head(r).noalias() = base_->actuated_directions().transpose() * base.wrench;
  x_.tail(n_) = command.torque;
  x_ -= system.actuated_bias();
  system.actuated_inertia_llt().solveInPlace(x_);
  system.full_acceleration(x_, command.acceleration);
}

}  // namespace qpwbc
