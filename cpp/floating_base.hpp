// The free-floating reduction of the dynamics  A qdd + h = S^T Gamma  (docs/theory.md, section 1).
//
// With A_bb (6x6), A_br (6xn), A_rr (nxn) the blocks of the joint-space inertia and h = (h_b, h_r):
//
//   A*  = A_rr - A_br^T A_bb^-1 A_br      (Schur complement, the generalized inertia)
//   h*  = h_r  - A_br^T A_bb^-1 h_b
//   A* qdd_r + h* = Gamma,   qdd_b = -A_bb^-1 (A_br qdd_r + h_b)   (zero base wrench)
//
// A task  J qdd + c  becomes  J* qdd_r + c - J_b A_bb^-1 h_b  with the generalized Jacobian
// J* = J Sbar = J_r - J_b A_bb^-1 A_br.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include "controlled_system.hpp"

namespace qpwbc {

using Eigen::MatrixXd;
using Eigen::VectorXd;
using MatrixRef = Eigen::Ref<MatrixXd>;
using VectorRef = Eigen::Ref<VectorXd>;
using ConstMatrixRef = Eigen::Ref<const MatrixXd>;
using ConstVectorRef = Eigen::Ref<const VectorXd>;

/// The free-floating case of ControlledSystem (r = 0): x = qdd_r, f = Gamma, A_a = A*, h_a = h*.
class FloatingBaseDynamics : public ControlledSystem {
 public:
  /// Workspaces for a model with nv = 6 + n velocity coordinates.
  explicit FloatingBaseDynamics(int nv);

  /// A new state: A from pinocchio's CRBA output `inertia` (only its upper triangle is read), made
  /// symmetric, and the Cholesky factor of A_bb. Returns false if A_bb is not positive definite.
  /// The reduction below is then stale until reduce_joints().
  bool update(const ConstMatrixRef& inertia);
  /// The reduction at the state of update(), with `nonlinear` h = b + g: A*, h*, the Cholesky factor
  /// of A* with U^-1, and qdd_r at zero torque. Returns false if A* is not positive definite.
  bool reduce_joints(const ConstVectorRef& nonlinear);

  /// J* = J_r - J_b A_bb^-1 A_br (m x n) and  c_r = c - J_b A_bb^-1 h_b  (the drift of the task
  /// at qdd_r = 0), for task rows J (m x nv) with drift c = Jdot v.
  void reduce(const ConstMatrixRef& jacobian, const ConstVectorRef& drift,
              Eigen::Ref<RowMatrixXd> generalized_jacobian, VectorRef reduced_drift) const override;

  /// Gamma = A* qdd_r + h*.
  void torque(const ConstVectorRef& joint_acceleration, VectorRef torque) const;
  /// The full qdd = (qdd_b, qdd_r) from qdd_r: qdd_b = -A_bb^-1 (A_br qdd_r + h_b).
  void full_acceleration(const ConstVectorRef& joint_acceleration, VectorRef acceleration) const override;

  // ControlledSystem: the joints are the actuated coordinates
  int size() const override { return n_; }
  int base_size() const override { return 0; }
  void force(const ConstVectorRef& x, VectorRef force) const override { torque(x, force); }
  const MatrixXd& actuated_inertia() const override { return joint_inertia_; }
  const Cholesky& actuated_inertia_llt() const override { return joint_inertia_llt_; }
  const RowMatrixXd& actuated_inverse_factor() const override { return joint_inverse_factor_; }
  const VectorXd& actuated_bias() const override { return joint_bias_; }
  const VectorXd& zero_force_acceleration() const override { return zero_torque_acceleration_; }

  int nv() const { return nv_; }
  int n() const { return n_; }
  const MatrixXd& inertia() const { return inertia_; }             ///< A, symmetric
  const MatrixXd& joint_inertia() const { return joint_inertia_; } ///< A*, symmetric
  const Cholesky& joint_inertia_llt() const { return joint_inertia_llt_; }
  const VectorXd& joint_bias() const { return joint_bias_; }       ///< h*
  /// qdd_r at zero torque: -A*^-1 h* [rad/s^2]
  const VectorXd& zero_torque_acceleration() const { return zero_torque_acceleration_; }
  const MatrixXd& base_coupling() const { return base_coupling_; } ///< A_bb^-1 A_br (6 x n)
  const VectorXd& base_bias() const { return base_bias_; }         ///< A_bb^-1 h_b (6)

 private:
  int nv_, n_;
  MatrixXd inertia_;
  Eigen::LLT<Eigen::Matrix<double, 6, 6>> base_llt_;
  MatrixXd base_coupling_;
  VectorXd base_bias_;
  MatrixXd joint_inertia_;
  Cholesky joint_inertia_llt_;
  RowMatrixXd joint_inverse_factor_;  // U^-1, A* = U^T U
  VectorXd joint_bias_;
  VectorXd zero_torque_acceleration_;
  VectorXd solve_work_;               // inverse_factor_solve's U^-T x
};

}  // namespace qpwbc
