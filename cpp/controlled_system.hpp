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
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>

namespace qpwbc {

using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using ConstRowMatrixRef = Eigen::Ref<const RowMatrixXd>;

class ControlledSystem {
 public:
  virtual ~ControlledSystem() = default;

  /// r + n, the number of actuated generalized forces (and of variables x)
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
  virtual const Eigen::LLT<Eigen::MatrixXd>& actuated_inertia_llt() const = 0;  ///< A_a = L L^T
  virtual const Eigen::VectorXd& actuated_bias() const = 0;                    ///< h_a
  /// x at f = 0: -A_a^-1 h_a
  virtual const Eigen::VectorXd& zero_force_acceleration() const = 0;
};

}  // namespace qpwbc
