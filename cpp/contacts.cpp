#include "contacts.hpp"

#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>

namespace qpwbc {

namespace {
constexpr double kRankTolerance = 1e-9;  // |R_ii| below this times the largest: J_cb is rank deficient
}  // namespace

ContactSet::ContactSet(std::vector<Contact> contacts) : contacts_(std::move(contacts)) {
  for (const Contact& contact : contacts_) {
    if (contact.frame < 0)
      throw std::invalid_argument("contact '" + contact.name + "': expected a frame id >= 0, got " +
                                  std::to_string(contact.frame));
    offsets_.push_back(size_);
    size_ += contact.size();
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
  free_inertia_.setZero(o_, o_);
  free_llt_ = Eigen::LLT<MatrixXd>(o_);
  free_coupling_.setZero(o_, n_);
  free_bias_.setZero(o_);
  free_rows_.setZero(o_, n_);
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
  const auto A_bb = A.topLeftCorner<6, 6>();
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
    free_inertia_.noalias() = Q_2.transpose() * (A_bb * Q_2);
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
}

void ContactDynamics::contact_force(const ConstVectorRef& acceleration, VectorRef force) const {
  Vector6d rows = base_nonlinear_;
  rows.noalias() += base_inertia_ * acceleration;
  force.noalias() = rotation_.leftCols(nc_).transpose() * rows;
  base_qr_.matrixQR().topLeftCorner(nc_, nc_).triangularView<Eigen::Upper>().solveInPlace(force);
}

void ContactDynamics::reduce(const ConstMatrixRef& jacobian, const ConstVectorRef& drift,
                             Eigen::Ref<RowMatrixXd> reduced_jacobian, VectorRef reduced_drift) const {
  const auto J_b = jacobian.leftCols<6>();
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

}  // namespace qpwbc
