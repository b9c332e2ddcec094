#include "floating_base.hpp"

namespace qpwbc {

FloatingBaseDynamics::FloatingBaseDynamics(int nv)
    : nv_(nv),
      n_(nv - 6),
      inertia_(nv, nv),
      base_coupling_(6, nv - 6),
      base_bias_(6),
      joint_inertia_(nv - 6, nv - 6),
      joint_inertia_llt_(nv - 6),
      joint_inverse_factor_(RowMatrixXd::Zero(nv - 6, nv - 6)),
      joint_bias_(nv - 6),
      zero_torque_acceleration_(nv - 6),
      solve_work_(nv - 6) {}

bool FloatingBaseDynamics::update(const ConstMatrixRef& inertia) {
  inertia_.triangularView<Eigen::Upper>() = inertia.triangularView<Eigen::Upper>();
  inertia_.triangularView<Eigen::StrictlyLower>() = inertia_.transpose();
  base_llt_.compute(inertia_.topLeftCorner<6, 6>());
  return base_llt_.info() == Eigen::Success;
}

bool FloatingBaseDynamics::reduce_joints(const ConstVectorRef& nonlinear) {
  const auto A_br = inertia_.topRightCorner(6, n_);
  for (int j = 0; j < n_; ++j) {  // column by column: fixed-size solves, inlined (no blocked triangular solve)
    Eigen::Matrix<double, 6, 1> column = A_br.col(j);
    base_llt_.solveInPlace(column);
    base_coupling_.col(j) = column;
  }
  base_bias_ = base_llt_.solve(nonlinear.head<6>());
  joint_inertia_.noalias() = inertia_.bottomRightCorner(n_, n_);
  joint_inertia_.noalias() -= A_br.transpose() * base_coupling_;
  joint_bias_ = nonlinear.tail(n_);
  joint_bias_.noalias() -= A_br.transpose() * base_bias_;
  joint_inertia_llt_.compute(joint_inertia_);
  if (joint_inertia_llt_.info() != Eigen::Success) return false;
  upper_triangular_inverse(joint_inertia_llt_.matrixLLT().transpose(), joint_inverse_factor_);
  zero_torque_acceleration_ = -joint_bias_;
  inverse_factor_solve(joint_inverse_factor_, zero_torque_acceleration_, solve_work_);
  return true;
}

void FloatingBaseDynamics::reduce(const ConstMatrixRef& jacobian, const ConstVectorRef& drift,
                                  Eigen::Ref<RowMatrixXd> generalized_jacobian, VectorRef reduced_drift) const {
  const auto J_b = jacobian.leftCols(6);  // dynamic: see ContactDynamics::update on fixed-size depth
  generalized_jacobian = jacobian.rightCols(n_);
  generalized_jacobian.noalias() -= J_b * base_coupling_;
  reduced_drift = drift;
  reduced_drift.noalias() -= J_b * base_bias_;
}

void FloatingBaseDynamics::torque(const ConstVectorRef& joint_acceleration, VectorRef torque) const {
  torque = joint_bias_;
  torque.noalias() += joint_inertia_ * joint_acceleration;
}

void FloatingBaseDynamics::full_acceleration(const ConstVectorRef& joint_acceleration, VectorRef acceleration) const {
  acceleration.tail(n_) = joint_acceleration;
  acceleration.head<6>() = -base_bias_;
  acceleration.head<6>().noalias() -= base_coupling_ * joint_acceleration;
}

}  // namespace qpwbc
