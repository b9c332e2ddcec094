#include "contacts.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>

#include <Eigen/Geometry>

namespace qpwbc {

namespace {
constexpr double kRankTolerance = 1e-9;  // |R_ii| below this times the largest: J_cb is rank deficient
constexpr double kPi = 3.141592653589793;
}  // namespace

int ContactLimits::rows(int size) const {
  if (!unilateral) return 0;
  int rows = 1;
  if (std::isfinite(mu)) rows += facets;
  if (size == 6 && has_cop) rows += 4;
  if (size == 6 && std::isfinite(yaw)) rows += 2;
  return rows;
}

namespace {
/// Why `contact`'s limits are out of range, or an empty string.
std::string limits_error(const Contact& contact) {
  const ContactLimits& l = contact.limits;
  const bool point = contact.kind == ContactKind::point;
  if (!l.unilateral)
    return (std::isfinite(l.mu) || l.min_normal != 0.0 || l.has_cop || std::isfinite(l.yaw) || l.has_normal)
               ? "a bilateral contact takes no limit"
               : "";
  if (!(l.mu >= 0.0)) return "mu must be >= 0";
  if (!(l.min_normal >= 0.0 && std::isfinite(l.min_normal))) return "min_normal must be finite and >= 0";
  if (l.facets < 3) return "a friction pyramid needs at least 3 facets";
  if (!(l.yaw >= 0.0)) return "yaw must be >= 0";
  if (point && (l.has_cop || std::isfinite(l.yaw))) return "a point contact has no centre of pressure or yaw torque";
  if (l.has_cop && !(l.cop_x_min < l.cop_x_max && l.cop_y_min < l.cop_y_max))
    return "the centre-of-pressure rectangle is empty";
  if (l.has_normal && (!point || std::abs(l.normal.norm() - 1.0) > 1e-9)) return "a normal is a unit vector, on a point contact";
  return "";
}
}  // namespace

ContactSet::ContactSet(std::vector<Contact> contacts) : contacts_(std::move(contacts)) {
  for (const Contact& contact : contacts_) {
    if (contact.frame < 0)
      throw std::invalid_argument("contact '" + contact.name + "': expected a frame id >= 0, got " +
                                  std::to_string(contact.frame));
    const std::string error = limits_error(contact);
    if (!error.empty()) throw std::invalid_argument("contact '" + contact.name + "': " + error);
    offsets_.push_back(size_);
    size_ += contact.size();
    limit_rows_ += contact.limits.rows(contact.size());
  }
  if (size_ > 6)
    throw std::invalid_argument("the contacts have " + std::to_string(size_) +
                                " rows: at most 6, the base's directions, can be pinned");
}

ContactDynamics::ContactDynamics(int nv, std::shared_ptr<const ContactSet> contacts)
    : FormedSystem(nv - 6),
      contacts_(std::move(contacts)),
      n_(nv - 6),
      nc_(contacts_->size()),
      o_(6 - contacts_->size()) {
  jacobian_.setZero(nc_, nv);
  drift_.setZero(nc_);
  base_inertia_.setZero(6, nv);
  base_nonlinear_.setZero();
  base_qr_ = Eigen::HouseholderQR<MatrixXd>(6, nc_);
  rotation_.setIdentity(6, 6);
  householder_.setZero(6);
  pinned_rows_.setZero(nc_, n_);
  pinned_drift_.setZero(nc_);
  pinned_.setZero(6, n_);
  pinned_offset_.setZero(6);
  base_rows_.setZero(6, n_);
  base_bias_.setZero();
  free_base_.setZero(6, o_);
  free_inertia_.setZero(o_, o_);
  free_llt_ = Eigen::LLT<MatrixXd>(o_);
  free_coupling_.setZero(o_, n_);
  free_bias_.setZero(o_);
  free_rows_.setZero(o_, n_);
  force_map_.setZero(nc_, n_);
  force_offset_.setZero(nc_);
  axes_.resize(contacts_->contacts().size(), Eigen::Matrix3d::Identity());
  for (std::size_t i = 0; i < axes_.size(); ++i) {  // a given normal: fixed axes, tangents completing it
    const ContactLimits& limits = contacts_->contacts()[i].limits;
    if (!limits.has_normal) continue;
    const Eigen::Vector3d& n = limits.normal;
    const Eigen::Vector3d t_1 = n.unitOrthogonal();
    axes_[i] << t_1, n.cross(t_1), n;
  }
  limit_matrix_.setZero(contacts_->limit_rows(), nc_);
  limit_bound_.setZero(contacts_->limit_rows());
  limit_value_.setZero(contacts_->limit_rows());
}

void ContactDynamics::update(const RobotSample& sample) {
  const MatrixXd& A = sample.dynamics().inertia();  // symmetric
  const VectorXd& h = sample.nonlinear();
  for (std::size_t i = 0; i < contacts_->contacts().size(); ++i) {
    const Contact& contact = contacts_->contacts()[i];
    const FrameSample& frame = sample.frame(contact.frame);
    const int at = contacts_->offset(int(i)), rows = contact.size();
    jacobian_.middleRows(at, rows) = frame.jacobian.topRows(rows);
    drift_.segment(at, rows) = frame.drift.head(rows);
    if (!contact.limits.has_normal) axes_[i] = frame.rotation;
  }
  base_inertia_ = A.topRows<6>();
  base_nonlinear_ = h.head<6>();
  // J_cb^T = [Q_1 Q_2] [R; 0]
  base_qr_.compute(jacobian_.leftCols<6>().transpose());
  const auto R = base_qr_.matrixQR().topLeftCorner(nc_, nc_).triangularView<Eigen::Upper>();
  const auto pivots = base_qr_.matrixQR().diagonal().head(nc_).cwiseAbs();
  if (nc_ > 0 && !(pivots.minCoeff() > kRankTolerance * pivots.maxCoeff()))
    throw std::runtime_error("the contacts do not pin " + std::to_string(nc_) +
                             " independent base directions at this state (J_cb is rank deficient)");
  rotation_.setIdentity();
  base_qr_.householderQ().applyThisOnTheLeft(rotation_, householder_);
  const auto Q_1 = rotation_.leftCols(nc_);
  const auto Q_2 = rotation_.rightCols(o_);
  // K = -Q_1 R^-T J_cr, k_0 = -Q_1 R^-T c_c
  pinned_rows_ = jacobian_.rightCols(n_);
  R.transpose().solveInPlace(pinned_rows_);
  pinned_drift_ = drift_;
  R.transpose().solveInPlace(pinned_drift_);
  pinned_.noalias() = -Q_1 * pinned_rows_;
  pinned_offset_.noalias() = -Q_1 * pinned_drift_;
  // A_b N_x = A_bb K + A_br and A_b qdd_0 + h_b = A_bb k_0 + h_b, then A'_xx and h'_x
  const auto A_bb = A.topLeftCorner(6, 6);  // dynamic: Eigen multiplies a fixed 6 x 6 block coefficient by coefficient, unvectorised (4 us more)
  const auto A_br = A.topRightCorner(6, n_);
  base_rows_ = A_br;
  base_rows_.noalias() += A_bb * pinned_;
  base_bias_ = base_nonlinear_;
  base_bias_.noalias() += A_bb * pinned_offset_;
  inertia_ = A.bottomRightCorner(n_, n_);
  inertia_.noalias() += pinned_.transpose() * base_rows_;
  inertia_.noalias() += A_br.transpose() * pinned_;
  bias_ = h.tail(n_);
  bias_.noalias() += pinned_.transpose() * base_bias_;
  bias_.noalias() += A_br.transpose() * pinned_offset_;
  if (o_ > 0) {  // eliminate the free base directions y
    free_base_.noalias() = A_bb * Q_2;
    free_inertia_.noalias() = Q_2.transpose() * free_base_;
    free_llt_.compute(free_inertia_);
    if (free_llt_.info() != Eigen::Success)
      throw std::runtime_error("the inertia of the base directions the contacts leave free is not positive definite");
    free_rows_.noalias() = Q_2.transpose() * base_rows_;  // A'_yx
    free_coupling_ = free_rows_;
    free_llt_.solveInPlace(free_coupling_);
    free_bias_.noalias() = Q_2.transpose() * base_bias_;  // h'_y
    free_llt_.solveInPlace(free_bias_);
    inertia_.noalias() -= free_rows_.transpose() * free_coupling_;
    bias_.noalias() -= free_rows_.transpose() * free_bias_;
    pinned_.noalias() -= Q_2 * free_coupling_;       // B
    pinned_offset_.noalias() -= Q_2 * free_bias_;    // b_0
  }
  if (!factor()) throw std::runtime_error("the contact-consistent inertia A_c is not positive definite at this state");
  // F = R^-1 Q_1^T (A_bb B + A_br), f_0 = R^-1 Q_1^T (A_bb b_0 + h_b)
  base_rows_ = A_br;
  base_rows_.noalias() += A_bb * pinned_;
  force_map_.noalias() = Q_1.transpose() * base_rows_;
  R.solveInPlace(force_map_);
  base_bias_ = base_nonlinear_;
  base_bias_.noalias() += A_bb * pinned_offset_;
  force_offset_.noalias() = Q_1.transpose() * base_bias_;
  R.solveInPlace(force_offset_);
}

void ContactDynamics::limit_rows(Eigen::Ref<RowMatrixXd> C, VectorRef d) const {
  C.setZero();
  d.setZero();
  int row = 0;
  for (std::size_t i = 0; i < contacts_->contacts().size(); ++i) {
    const Contact& contact = contacts_->contacts()[i];
    const ContactLimits& l = contact.limits;
    if (!l.unilateral) continue;
    const int at = contacts_->offset(int(i));
    const auto t_1 = axes_[i].col(0), t_2 = axes_[i].col(1), n = axes_[i].col(2);
    // -n.f_lin <= -min_normal
    C.row(row).segment<3>(at) = -n.transpose();
    d(row++) = -l.min_normal;
    if (std::isfinite(l.mu)) {
      const double slope = l.mu * std::cos(kPi / l.facets);
      for (int k = 0; k < l.facets; ++k) {
        const double a = 2.0 * kPi * k / l.facets;
        C.row(row++).segment<3>(at) = (std::cos(a) * t_1 + std::sin(a) * t_2 - slope * n).transpose();
      }
    }
    if (contact.kind != ContactKind::surface) continue;
    const auto torque = [&](const Eigen::Vector3d& axis, double sign, double bound) {  // sign tau.axis <= bound n.f_lin
      C.row(row).segment<3>(at) = -bound * n.transpose();
      C.row(row++).segment<3>(at + 3) = sign * axis.transpose();
    };
    if (l.has_cop) {
      torque(t_2, -1.0, l.cop_x_max);  // -tau.t_2 <= x_max n.f
      torque(t_2, 1.0, -l.cop_x_min);  //  tau.t_2 <= -x_min n.f
      torque(t_1, 1.0, l.cop_y_max);   //  tau.t_1 <= y_max n.f
      torque(t_1, -1.0, -l.cop_y_min); // -tau.t_1 <= -y_min n.f
    }
    if (std::isfinite(l.yaw)) {
      torque(n, 1.0, l.yaw);
      torque(n, -1.0, l.yaw);
    }
  }
}

void ContactDynamics::assess(const ConstVectorRef& force, std::vector<LimitReport>& reports) const {
  limit_rows(limit_matrix_, limit_bound_);
  limit_value_.noalias() = limit_matrix_ * force;
  int row = 0, report = 0;
  for (std::size_t i = 0; i < contacts_->contacts().size(); ++i) {
    const Contact& contact = contacts_->contacts()[i];
    const int rows = contact.limits.rows(contact.size());
    if (rows == 0) continue;
    LimitReport& r = reports[report++];
    const auto own = force.segment(contacts_->offset(int(i)), contact.size());
    const auto excess = limit_value_.segment(row, rows) - limit_bound_.segment(row, rows);
    row += rows;
    if (!own.allFinite()) {  // no finite bound holds a non-finite force
      r.violation = std::numeric_limits<double>::infinity();
      r.violated = true;
      r.active = false;
      continue;
    }
    const double tolerance = 1e-6 * (1.0 + own.norm());
    r.violation = std::max(0.0, excess.maxCoeff());
    r.violated = !(r.violation <= tolerance);
    r.active = (excess.array().abs() <= tolerance).any();
  }
}

void ContactDynamics::contact_force(const ConstVectorRef& acceleration, VectorRef force) const {
  Vector6d rows = base_nonlinear_;
  rows.noalias() += base_inertia_ * acceleration;
  force.noalias() = rotation_.leftCols(nc_).transpose() * rows;
  base_qr_.matrixQR().topLeftCorner(nc_, nc_).triangularView<Eigen::Upper>().solveInPlace(force);
}

void ContactDynamics::reduce(const ConstMatrixRef& jacobian, const ConstVectorRef& drift,
                             Eigen::Ref<RowMatrixXd> reduced_jacobian, VectorRef reduced_drift) const {
  const auto J_b = jacobian.leftCols(6);  // dynamic: see ContactDynamics::update on fixed-size depth
  reduced_jacobian = jacobian.rightCols(n_);
  reduced_jacobian.noalias() += J_b * pinned_;
  reduced_drift = drift;
  reduced_drift.noalias() += J_b * pinned_offset_;
}

void ContactDynamics::full_acceleration(const ConstVectorRef& x, VectorRef acceleration) const {
  acceleration.head<6>() = pinned_offset_;
  acceleration.head<6>().noalias() += pinned_ * x;
  acceleration.tail(n_) = x;
}

ContactForceTask::ContactForceTask(TaskSettings settings, int frame_id, ContactKind kind)
    : Task(std::move(settings), kind == ContactKind::surface ? 6 : 3),
      frame_id_(frame_id),
      target_(VectorXd::Zero(size())),
      qr_(6, size()),
      rotation_(MatrixXd::Identity(6, 6)),
      force_rows_(MatrixXd::Zero(size(), 6)),
      householder_(VectorXd::Zero(6)) {}

void ContactForceTask::set_target(const ConstVectorRef& force) {
  if (force.size() != size()) throw std::invalid_argument(name() + ": expected " + std::to_string(size()) + " values");
  target_ = force;
}

void ContactForceTask::kinematics(const RobotSample& sample, TaskRows& rows) const {
  const int m = size();
  qr_.compute(sample.frame(frame_id_).jacobian.topRows(m).leftCols<6>().transpose());
  rotation_.setIdentity();
  qr_.householderQ().applyThisOnTheLeft(rotation_, householder_);
  force_rows_ = rotation_.leftCols(m).transpose();
  qr_.matrixQR().topLeftCorner(m, m).triangularView<Eigen::Upper>().solveInPlace(force_rows_);  // W
  rows.jacobian.noalias() = force_rows_ * sample.dynamics().inertia().topRows(6);
  rows.drift = -target_;
  rows.drift.noalias() += force_rows_ * sample.nonlinear().head<6>();
  rows.error.setZero();
  rows.velocity.setZero();
}

}  // namespace qpwbc
