// The controlled system: what a controller sees of the dynamics  A qdd + h = S_a f  once the
// unactuated rows are eliminated (docs/theory.md, sections 1 and 10).
//
// f (size() = r + n) are the generalized forces the actuators produce: r along the base's actuated
// wrench directions P (6 x r, orthonormal), then the n joint torques; S_a = blockdiag(P, I_n). The
// controller's variables are x = S_a^T qdd (the base acceleration along P, then qdd_r), with
//
//   f = A_a x + h_a,   A_a = (S_a^T A^-1 S_a)^-1 (SPD),   h_a = A_a S_a^T A^-1 h,
//   J qdd + c = J_a x + c_a  for task rows J (m x nv) with drift c,
//
// and qdd (nv) an affine function of x. Free floating (r = 0): A_a = A*, h_a = h*, J_a = J* = J Sbar
// (floating_base.hpp). Six-axis actuated base (r = 6, P = I): A_a = A, h_a = h, J_a = J, x = qdd.
// Contacts with the world (r = 0, contacts.hpp): A_a = A_c, h_a = h_c, the contact-consistent
// system whose accelerations keep the contacts; x = qdd_r and f = Gamma, or, when the contacts
// close a chain, qdd_r = P x + q_0 and Gamma = P f + P_perp nu (joint_map() below).
#pragma once

#include <Eigen/Core>

#include "cholesky.hpp"
#include "triangular_inverse.hpp"

namespace qpwbc {

using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using ConstRowMatrixRef = Eigen::Ref<const RowMatrixXd>;

/// A closed kinematic chain (contacts.hpp: a contact pinning a base direction twice) moves the
/// joints in a subspace: qdd_r = P x + q_0, with P (n x e) and P_perp (n x (n - e)) orthonormal
/// and complementary, and the joint torques are Gamma = P f + P_perp nu, nu the internal torques,
/// which move nothing (the contacts take them).
struct JointMap {
  const Eigen::MatrixXd* basis = nullptr;     ///< P
  const Eigen::MatrixXd* internal = nullptr;  ///< P_perp
  const Eigen::VectorXd* offset = nullptr;    ///< q_0
};

class ControlledSystem {
 public:
  virtual ~ControlledSystem() = default;

  /// r + n, the number of actuated generalized forces (and of variables x); e < n in a closed chain
  virtual int size() const = 0;
  /// r, how many of them act on the base (0: free floating)
  virtual int base_size() const = 0;
  /// J_a (m x size()) and c_a (m) for task rows J (m x nv) with drift c = Jdot v: J qdd + c = J_a x + c_a.
  virtual void reduce(const Eigen::Ref<const Eigen::MatrixXd>& jacobian, const Eigen::Ref<const Eigen::VectorXd>& drift,
                      Eigen::Ref<RowMatrixXd> reduced_jacobian, Eigen::Ref<Eigen::VectorXd> reduced_drift) const = 0;
  /// f = A_a x + h_a.
  virtual void force(const Eigen::Ref<const Eigen::VectorXd>& x, Eigen::Ref<Eigen::VectorXd> force) const = 0;
  /// qdd (nv) for the variables x.
  virtual void full_acceleration(const Eigen::Ref<const Eigen::VectorXd>& x,
                                 Eigen::Ref<Eigen::VectorXd> acceleration) const = 0;
  virtual const Eigen::MatrixXd& actuated_inertia() const = 0;                ///< A_a, symmetric
  virtual const Cholesky& actuated_inertia_llt() const = 0;  ///< A_a = L L^T
  /// U^-1 for A_a = U^T U (U = L^T; upper triangular, its zeros stored): A_a^-1 = U^-1 U^-T, the
  /// cascade's metric coordinates z = U x, and the analytic controller's solves as products
  virtual const RowMatrixXd& actuated_inverse_factor() const = 0;
  virtual const Eigen::VectorXd& actuated_bias() const = 0;                    ///< h_a
  /// x at f = 0: -A_a^-1 h_a
  virtual const Eigen::VectorXd& zero_force_acceleration() const = 0;
  /// The joints' map, or null when they are the last n of x and f (no closed chain).
  virtual const JointMap* joint_map() const { return nullptr; }
};

/// A controlled system that forms A_a and h_a itself and keeps them with A_a's factor
/// (ActuatedDynamics, ContactDynamics): f = A_a x + h_a.
class FormedSystem : public ControlledSystem {
 public:
  void force(const Eigen::Ref<const Eigen::VectorXd>& x, Eigen::Ref<Eigen::VectorXd> force) const override {
    force = bias_;
    force.noalias() += inertia_ * x;
  }
  const Eigen::MatrixXd& actuated_inertia() const override { return inertia_; }
  const Cholesky& actuated_inertia_llt() const override { return llt_; }
  const RowMatrixXd& actuated_inverse_factor() const override { return inverse_factor_; }
  const Eigen::VectorXd& actuated_bias() const override { return bias_; }
  const Eigen::VectorXd& zero_force_acceleration() const override { return zero_force_acceleration_; }

 protected:
  /// Workspaces for `size` variables.
  explicit FormedSystem(int size)
      : inertia_(Eigen::MatrixXd::Zero(size, size)),
        llt_(size),
        inverse_factor_(RowMatrixXd::Zero(size, size)),
        bias_(Eigen::VectorXd::Zero(size)),
        zero_force_acceleration_(Eigen::VectorXd::Zero(size)),
        solve_work_(Eigen::VectorXd::Zero(size)) {}

  /// Once inertia_ (its lower triangle) and bias_ are formed: A_a made exactly symmetric, its
  /// factor and U^-1, and x at f = 0. False if A_a is not positive definite.
  bool factor() {
    inertia_.triangularView<Eigen::StrictlyUpper>() = inertia_.transpose();
    llt_.compute(inertia_);
    if (llt_.info() != Eigen::Success) return false;
    upper_triangular_inverse(llt_.matrixLLT().transpose(), inverse_factor_);
    zero_force_acceleration_ = -bias_;
    inverse_factor_solve(inverse_factor_, zero_force_acceleration_, solve_work_);
    return true;
  }

  Eigen::MatrixXd inertia_;      // A_a
  Cholesky llt_;
  RowMatrixXd inverse_factor_;   // U^-1
  Eigen::VectorXd bias_;         // h_a
  Eigen::VectorXd zero_force_acceleration_;
  Eigen::VectorXd solve_work_;   // inverse_factor_solve's U^-T x
};

}  // namespace qpwbc
