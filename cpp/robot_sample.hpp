// One state of the robot as the core sees it: q, v, the free-floating reduction, and the frame
// quantities pinocchio computed for the frames the tasks use (all LOCAL_WORLD_ALIGNED).
#pragma once

#include <vector>

#include "floating_base.hpp"

namespace qpwbc {

using Vector6d = Eigen::Matrix<double, 6, 1>;
using Matrix6Xd = Eigen::Matrix<double, 6, Eigen::Dynamic>;

/// A frame at one state: Jacobian J (6 x nv, rows linear then angular, world axes at the frame
/// origin), drift Jdot v (the classical acceleration at qdd = 0), twist J v, and placement.
struct FrameSample {
  Matrix6Xd jacobian;
  Vector6d drift;
  Vector6d velocity;
  Eigen::Matrix3d rotation;
  Eigen::Vector3d translation;
};

/// The centre of mass at one state: position c (world), its Jacobian (3 x nv) and drift.
struct ComSample {
  Eigen::Matrix<double, 3, Eigen::Dynamic> jacobian;
  Eigen::Vector3d drift;
  Eigen::Vector3d position;
};

class RobotSample {
 public:
  RobotSample(int nq, int nv, int nframes);

  /// A new state: q, v, and A, h from pinocchio; forgets the frames of the previous state.
  /// Returns false if A_bb or A* is not positive definite.
  bool update(const ConstVectorRef& q, const ConstVectorRef& v, const ConstMatrixRef& inertia,
              const ConstVectorRef& nonlinear);
  void set_frame(int frame_id, const ConstMatrixRef& jacobian, const ConstVectorRef& drift,
                 const ConstVectorRef& velocity, const ConstMatrixRef& rotation, const ConstVectorRef& translation);
  void set_com(const ConstMatrixRef& jacobian, const ConstVectorRef& drift, const ConstVectorRef& position);

  bool has_frame(int frame_id) const;
  /// The frame's sample; throws std::out_of_range if it was not set for this state.
  const FrameSample& frame(int frame_id) const;
  bool has_com() const { return has_com_; }
  const ComSample& com() const;

  const VectorXd& q() const { return q_; }
  const VectorXd& v() const { return v_; }
  const FloatingBaseDynamics& dynamics() const { return dynamics_; }
  int nv() const { return dynamics_.nv(); }
  int n() const { return dynamics_.n(); }

 private:
  VectorXd q_, v_;
  FloatingBaseDynamics dynamics_;
  std::vector<int> slot_of_frame_;      // frame id -> index into frames_, -1 when not set
  std::vector<int> frame_of_slot_;
  std::vector<FrameSample> frames_;     // grown once per frame ever used, reused across states
  int used_slots_ = 0;
  ComSample com_;
  bool has_com_ = false;
};

}  // namespace qpwbc
