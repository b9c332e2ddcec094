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
constexpr const char* kDegenerateChain = "the contacts constrain the joints twice at this state (a degenerate closed chain)";

/// out = M(rows, cols), an explicit gather (Eigen's indexed views keep a copy of a std::vector of
/// indices: an allocation per view).
template <typename In, typename Out>
void gather(const In& M, const std::vector<int>& rows, const std::vector<int>& cols, Out&& out) {
  for (std::size_t j = 0; j < cols.size(); ++j)
    for (std::size_t i = 0; i < rows.size(); ++i) out(Eigen::Index(i), Eigen::Index(j)) = M(rows[i], cols[j]);
}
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
  if (size_ > kMaxContactRows)
    throw std::invalid_argument("the contacts have " + std::to_string(size_) + " rows: at most " +
                                std::to_string(kMaxContactRows) + " are supported");
}

int ContactSet::base_rank() const {
  int points = 0;
  for (const Contact& contact : contacts_) {
    if (contact.kind == ContactKind::surface) return 6;
    ++points;
  }
  return points == 0 ? 0 : points == 1 ? 3 : points == 2 ? 5 : 6;
}

ContactDynamics::ContactDynamics(int nv, std::shared_ptr<const ContactSet> contacts)
    : FormedSystem(nv - 6 - (contacts->size() - contacts->base_rank())),
      contacts_(std::move(contacts)),
      n_(nv - 6),
      nc_(contacts_->size()),
      rank_(contacts_->base_rank()),
      o_(6 - contacts_->base_rank()),
      nr_(contacts_->size() - contacts_->base_rank()),
      e_(nv - 6 - (contacts_->size() - contacts_->base_rank())) {
  if (e_ < 1) throw std::invalid_argument("the contacts leave the joints no motion");
  jacobian_.setZero(nc_, nv);
  drift_.setZero(nc_);
  base_inertia_.setZero(6, nv);
  base_nonlinear_.setZero();
  base_qr_ = Eigen::ColPivHouseholderQR<ContactBaseBlock>(nc_, 6);
  base_range_.setIdentity(nc_, nc_);
  row_space_.setZero(6, rank_);
  row_qr_ = Eigen::HouseholderQR<Eigen::Matrix<double, 6, Eigen::Dynamic, Eigen::ColMajor, 6, 6>>(6, rank_);
  base_rotation_.setIdentity();
  base_inverse_.setZero(6, nc_);
  scaled_.setZero(6, nc_);
  pinned_.setZero(6, n_);
  pinned_offset_.setZero(6);
  base_rows_.setZero(6, n_);
  base_bias_.setZero();
  free_base_.setZero(6, o_);
  free_inertia_.setZero(o_, o_);
  free_llt_ = Cholesky(o_);
  free_coupling_.setZero(o_, n_);
  free_bias_.setZero(o_);
  free_rows_.setZero(o_, n_);
  x_inertia_.setZero(n_, n_);
  x_bias_.setZero(n_);
  support_.reserve(n_);
  others_.reserve(n_);
  support_jacobian_.setZero(nc_, n_);
  chain_rows_.setZero(nr_, n_);
  chain_drift_.setZero(nr_);
  chain_qr_ = Eigen::HouseholderQR<MatrixXd>(n_, nr_);
  chain_rotation_.setIdentity(n_, n_);
  chain_householder_.setZero(n_);
  joint_basis_.setIdentity(n_, e_);
  internal_basis_.setZero(n_, nr_);
  support_inertia_.setZero(n_, n_);
  joint_offset_.setZero(n_);
  chain_force_.setZero(nc_, nr_);
  restricted_.setZero(n_, n_);
  base_map_.setZero(6, e_);
  base_offset_.setZero(6);
  force_rows_.setZero(nc_, nv);
  force_bias_.setZero(nc_);
  joint_force_.setZero(n_, nv);
  support_bias_.setZero(n_);
  chain_work_.setZero(nr_, nv);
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
  map_ = JointMap{&joint_basis_, &internal_basis_, &joint_offset_};
  internal_torque_.setZero(nr_);
  generalized_.setZero(e_);
}

void ContactDynamics::update(RobotSample& sample) {
  const MatrixXd& A = sample.inertia();  // symmetric
  const VectorXd& h = sample.nonlinear();
  for (std::size_t i = 0; i < contacts_->contacts().size(); ++i) {
    const Contact& contact = contacts_->contacts()[i];
    const FrameSample& frame = sample.sample_frame(contact.frame);
    const int at = contacts_->offset(int(i)), rows = contact.size();
    jacobian_.middleRows(at, rows) = frame.jacobian.topRows(rows);
    drift_.segment(at, rows) = frame.drift.head(rows);
    if (!contact.limits.has_normal) axes_[i] = frame.rotation;
  }
  base_inertia_ = A.topRows(6);
  base_nonlinear_ = h.head<6>();
  // J_cb = U_1 T^T V_1^T: V_1 the pinned base directions, V_2 the free ones, U_2 the contact rows
  // that pin a base direction twice (a closed chain); the pivots |R_ii| estimate its singular values
  base_block_ = jacobian_.leftCols(6);
  base_qr_.compute(base_block_);
  const auto& R = base_qr_.matrixQR();
  auto pivot = [&R](int i) { return std::abs(R(i, i)); };
  const bool lost = rank_ > 0 && !(pivot(rank_ - 1) > kRankTolerance * pivot(0));      // a direction it should pin
  const bool extra = rank_ < std::min(nc_, 6) && pivot(rank_) > kRankTolerance * pivot(0);  // more than the kinds say
  if (lost || extra)
    throw std::runtime_error("the contacts do not pin " + std::to_string(rank_) +
                             " independent base directions at this state (J_cb is degenerate)");
  base_range_ = base_qr_.householderQ();
  const auto U_1 = base_range_.leftCols(rank_), U_2 = base_range_.rightCols(nr_);
  const auto V_2 = base_rotation_.rightCols(o_);
  // J_cb^+ = V_1 T^-T U_1^T;  K = -J_cb^+ J_cr, k_0 = -J_cb^+ c_c
  scaled_.topRows(rank_) = U_1.transpose();
  if (o_ == 0) {  // rank 6: J_cb = U_1 R_1 Pi^T is already the form, with V = Pi and T = R_1^T
    R.topLeftCorner(6, 6).triangularView<Eigen::Upper>().solveInPlace(scaled_);
    base_inverse_.noalias() = base_qr_.colsPermutation() * scaled_;
  } else {
    row_space_ = R.topRows(rank_).transpose().triangularView<Eigen::Lower>();  // R_1^T, then Pi R_1^T
    row_space_ = base_qr_.colsPermutation() * row_space_;
    row_qr_.compute(row_space_);
    base_rotation_ = row_qr_.householderQ();
    row_qr_.matrixQR().topLeftCorner(rank_, rank_).triangularView<Eigen::Upper>().transpose().solveInPlace(
        scaled_.topRows(rank_));
    base_inverse_.noalias() = base_rotation_.leftCols(rank_) * scaled_.topRows(rank_);
  }
  pinned_.noalias() = -base_inverse_ * jacobian_.rightCols(n_);
  pinned_offset_.noalias() = -base_inverse_ * drift_;
  // A_b N_x = A_bb K + A_br and A_b qdd_0 + h_b = A_bb k_0 + h_b, then A'_xx and h'_x over x = qdd_r
  const auto A_bb = A.topLeftCorner(6, 6);  // dynamic: Eigen multiplies a fixed 6 x 6 block coefficient by coefficient, unvectorised (4 us more)
  const auto A_br = A.topRightCorner(6, n_);
  base_rows_ = A_br;
  base_rows_.noalias() += A_bb * pinned_;
  base_bias_ = base_nonlinear_;
  base_bias_.noalias() += A_bb * pinned_offset_;
  x_inertia_ = A.bottomRightCorner(n_, n_);
  x_inertia_.noalias() += pinned_.transpose() * base_rows_;
  x_inertia_.noalias() += A_br.transpose() * pinned_;
  x_bias_ = h.tail(n_);
  x_bias_.noalias() += pinned_.transpose() * base_bias_;
  x_bias_.noalias() += A_br.transpose() * pinned_offset_;
  if (o_ > 0) {  // eliminate the free base directions y
    free_base_.noalias() = A_bb * V_2;
    free_inertia_.noalias() = V_2.transpose() * free_base_;
    free_llt_.compute(free_inertia_);
    if (free_llt_.info() != Eigen::Success)
      throw std::runtime_error("the inertia of the base directions the contacts leave free is not positive definite");
    free_rows_.noalias() = V_2.transpose() * base_rows_;  // A'_yx
    free_coupling_ = free_rows_;
    free_llt_.solveInPlace(free_coupling_);
    free_bias_.noalias() = V_2.transpose() * base_bias_;  // h'_y
    free_llt_.solveInPlace(free_bias_);
    x_inertia_.noalias() -= free_rows_.transpose() * free_coupling_;
    x_bias_.noalias() -= free_rows_.transpose() * free_bias_;
    pinned_.noalias() -= V_2 * free_coupling_;       // B
    pinned_offset_.noalias() -= V_2 * free_bias_;    // b_0
  }
  x_inertia_.triangularView<Eigen::StrictlyUpper>() = x_inertia_.transpose();
  // the closed chain: U_2^T (J_cr qdd_r + c_c) = 0, i.e. qdd_r = P w + q_0 with P spanning null(C_r).
  // C_r is zero outside the joints that move a contact (its support S, the columns of J_cr that are
  // not zero), so with the QR of its S columns C_S^T = Q [T; 0], Q = [Q_perp Q_b] (s x s), the bases
  // are P = [Q_b 0; 0 I] and P_perp = [Q_perp; 0] (written with the rows S first; stored in joint
  // order, the rows of S scattered): w = (w_S, qdd_O), and A_w = P^T A_x P = [Q_b^T A_SS Q_b, Q_b^T A_SO; A_OS Q_b, A_OO]
  if (nr_ > 0) {
    support_.clear();
    others_.clear();
    for (int j = 0; j < n_; ++j) {
      if ((jacobian_.col(6 + j).array() == 0.0).all()) {
        others_.push_back(j);
      } else {
        support_jacobian_.col(int(support_.size())) = jacobian_.col(6 + j);
        support_.push_back(j);
      }
    }
    const int s = int(support_.size()), k = s - nr_, rest = n_ - s;
    if (k < 0) throw std::runtime_error(kDegenerateChain);
    const auto J_cS = support_jacobian_.leftCols(s);
    auto C_S = chain_rows_.leftCols(s);
    C_S.noalias() = U_2.transpose() * J_cS;                             // C_r on S
    chain_drift_.noalias() = U_2.transpose() * drift_;                  // c_r
    chain_qr_.compute(C_S.transpose());                                 // C_S^T = Q [T; 0]
    const auto T = chain_qr_.matrixQR().topLeftCorner(nr_, nr_).triangularView<Eigen::Upper>();
    const auto pivots = chain_qr_.matrixQR().diagonal().cwiseAbs();
    if (!(pivots.minCoeff() > kRankTolerance * pivots.maxCoeff()))
      throw std::runtime_error(kDegenerateChain);
    auto Q = chain_rotation_.topLeftCorner(s, s);
    Q.setIdentity();
    chain_qr_.householderQ().applyThisOnTheLeft(Q, chain_householder_);
    const auto Q_b = Q.rightCols(k);
    internal_basis_.setZero();
    joint_basis_.setZero();
    for (int i = 0; i < s; ++i) {
      internal_basis_.row(support_[i]) = Q.row(i).head(nr_);
      joint_basis_.row(support_[i]).head(k) = Q_b.row(i);
    }
    for (int i = 0; i < rest; ++i) joint_basis_(others_[i], k + i) = 1.0;
    T.transpose().solveInPlace(chain_drift_);
    joint_offset_.noalias() = -internal_basis_ * chain_drift_;          // q_0 = -P_perp T^-T c_r
    chain_force_ = U_2;                                                 // U_2 T^-1
    T.solveInPlace<Eigen::OnTheRight>(chain_force_);
    // A_w, h_w = P^T (A_x q_0 + h_x) and qdd_b = B P w + (B q_0 + b_0), by blocks
    auto A_SS = support_inertia_.topLeftCorner(s, s);
    auto A_SO = support_inertia_.topRightCorner(s, rest);
    gather(x_inertia_, support_, support_, A_SS);
    gather(x_inertia_, support_, others_, A_SO);
    auto A_SS_Q_b = restricted_.topLeftCorner(s, k);
    A_SS_Q_b.noalias() = A_SS * Q_b;
    inertia_.topLeftCorner(k, k).noalias() = Q_b.transpose() * A_SS_Q_b;
    inertia_.topRightCorner(k, rest).noalias() = Q_b.transpose() * A_SO;
    inertia_.bottomLeftCorner(rest, k) = inertia_.topRightCorner(k, rest).transpose();
    gather(x_inertia_, others_, others_, inertia_.bottomRightCorner(rest, rest));
    x_bias_.noalias() += x_inertia_ * joint_offset_;
    auto h_S = support_bias_.head(s);
    for (int i = 0; i < s; ++i) h_S(i) = x_bias_(support_[i]);
    bias_.head(k).noalias() = Q_b.transpose() * h_S;
    for (int i = 0; i < rest; ++i) bias_(k + i) = x_bias_(others_[i]);
    base_map_.leftCols(k).noalias() = pinned_ * joint_basis_.leftCols(k);  // B [Q_b; 0]
    for (int i = 0; i < rest; ++i) base_map_.col(k + i) = pinned_.col(others_[i]);
    base_offset_ = pinned_offset_;
    base_offset_.noalias() += pinned_ * joint_offset_;
  } else {
    inertia_ = x_inertia_;
    bias_ = x_bias_;
    base_map_ = pinned_;
    base_offset_ = pinned_offset_;
  }
  if (!factor()) throw std::runtime_error("the contact-consistent inertia A_c is not positive definite at this state");
  // f = M qdd + m_0 - U_2 T^-1 P_perp^T Gamma, M = W A_b + U_2 T^-1 P_perp^T (A_r - J_cr^T W A_b), W = J_cb^+T
  force_rows_.noalias() = base_inverse_.transpose() * base_inertia_;
  force_bias_.noalias() = base_inverse_.transpose() * base_nonlinear_;
  if (nr_ > 0) {  // P_perp^T (A_r - J_cr^T W A_b) = Q_perp^T (A_S - J_cS^T W A_b): its rows on S only
    const int s = int(support_.size());
    const auto J_cS = support_jacobian_.leftCols(s);
    const auto Q_perp = chain_rotation_.topLeftCorner(s, nr_);
    auto F_S = joint_force_.topRows(s);
    auto h_S = support_bias_.head(s);
    for (int i = 0; i < s; ++i) {
      F_S.row(i) = A.col(6 + support_[i]).transpose();  // A's row, read as its (contiguous) column
      h_S(i) = h(6 + support_[i]);
    }
    F_S.noalias() -= J_cS.transpose() * force_rows_;
    chain_work_.noalias() = Q_perp.transpose() * F_S;
    force_rows_.noalias() += chain_force_ * chain_work_;
    h_S.noalias() -= J_cS.transpose() * force_bias_;
    chain_drift_.noalias() = Q_perp.transpose() * h_S;
    force_bias_.noalias() += chain_force_ * chain_drift_;
  }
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

void ContactDynamics::contact_force(const ConstVectorRef& acceleration, const ConstVectorRef& torque,
                                    VectorRef force) const {
  force = force_bias_;
  force.noalias() += force_rows_ * acceleration;
  if (nr_ == 0) return;
  internal_torque_.noalias() = internal_basis_.transpose() * torque;  // nu = P_perp^T Gamma
  force.noalias() -= chain_force_ * internal_torque_;
}

void ContactDynamics::reduce(const ConstMatrixRef& jacobian, const ConstVectorRef& drift,
                             Eigen::Ref<RowMatrixXd> reduced_jacobian, VectorRef reduced_drift) const {
  // J qdd + c = J_b (B_w w + b_w) + J_r (P w + q_0) + c
  const auto J_b = jacobian.leftCols(6);  // dynamic: see update() on fixed-size depth
  const auto J_r = jacobian.rightCols(n_);
  reduced_drift = drift;
  reduced_drift.noalias() += J_b * base_offset_;
  if (nr_ == 0) {
    reduced_jacobian = J_r;
  } else {  // J_r P = [J_r [Q_b; 0], J_O] (see update)
    const int k = int(support_.size()) - nr_;
    reduced_jacobian.leftCols(k).noalias() = J_r * joint_basis_.leftCols(k);
    for (int i = 0; i < e_ - k; ++i) reduced_jacobian.col(k + i) = J_r.col(others_[i]);
    reduced_drift.noalias() += J_r * joint_offset_;
  }
  reduced_jacobian.noalias() += J_b * base_map_;
}

void ContactDynamics::full_acceleration(const ConstVectorRef& x, VectorRef acceleration) const {
  acceleration.head<6>() = base_offset_;
  acceleration.head<6>().noalias() += base_map_ * x;
  if (nr_ == 0) {
    acceleration.tail(n_) = x;
  } else {
    acceleration.tail(n_) = joint_offset_;
    acceleration.tail(n_).noalias() += joint_basis_ * x;
  }
}

void ContactDynamics::torque(const ConstVectorRef& x, const ConstVectorRef& internal, VectorRef torque) const {
  force(x, generalized_);  // phi = A_w w + h_w
  if (nr_ == 0) {
    torque = generalized_;
    return;
  }
  torque.noalias() = joint_basis_ * generalized_;
  torque.noalias() += internal_basis_ * internal;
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
  rows.jacobian.noalias() = force_rows_ * sample.inertia().topRows(6);
  rows.drift = -target_;
  rows.drift.noalias() += force_rows_ * sample.nonlinear().head<6>();
  rows.error.setZero();
  rows.velocity.setZero();
}

}  // namespace qpwbc
