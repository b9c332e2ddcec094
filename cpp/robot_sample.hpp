// One state of the robot as the core sees it: q, v, pinocchio's rigid-body quantities at (q, v),
// the free-floating reduction (made on first use: a contact or an actuated base has its own system
// and never needs it), and the frame and centre-of-mass quantities the tasks read
// (all LOCAL_WORLD_ALIGNED). The rigid-body quantities come from the sample's own Kinematics
// (rigid_body.hpp: pinocchio's C++ library), so a control step never calls pinocchio from Python.
#pragma once

#include <deque>
#include <memory>
#include <vector>

#include "floating_base.hpp"
#include "rigid_body.hpp"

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

/// The centre of mass at one state: position c (world), its Jacobian (3 x nv), drift Jdot v, and
/// the centroidal momentum (linear, then angular about c; world axes).
struct ComSample {
  Eigen::Matrix<double, 3, Eigen::Dynamic> jacobian;
  Eigen::Vector3d drift;
  Eigen::Vector3d position;
  Vector6d momentum;
};

/// Wall-clock microseconds of the stages of RobotSample::update (`factorisation`: A_bb's Cholesky
/// factor), and of the free-floating reduction once free_floating() has made it (0 until then).
struct SampleTimes {
  double crba = 0.0, nle = 0.0, kinematics = 0.0, factorisation = 0.0, reduction = 0.0;
};

class RobotSample {
 public:
  /// A sample of `model`'s states, with its own pinocchio Data; allocates everything a state needs
  /// (frames: once per frame slot, the first time that many frames are sampled in one state).
  explicit RobotSample(std::shared_ptr<const RigidBodyModel> model);

  /// A new state (q, v): Kinematics::compute (M by CRBA, h by nonLinearEffects with the twists and
  /// drifts of its forward pass, placements, joint Jacobians and frame placements),
  /// then A symmetric and the Cholesky factor of A_bb. Forgets the frames, the CoM and the
  /// free-floating reduction of the previous state. Returns false if A_bb is not positive definite; throws
  /// std::invalid_argument on wrong sizes, a non-finite entry or a base quaternion q[3:7] whose
  /// norm is not 1 within 1e-6 (the state is then left unchanged).
  bool update(const ConstVectorRef& q, const ConstVectorRef& v);
  /// Samples frame `frame_id` at this state (once; later calls return the same sample).
  /// Throws std::out_of_range if the model has no such frame, std::logic_error before update().
  const FrameSample& sample_frame(int frame_id);
  /// Samples the centre of mass at this state (once). Throws std::logic_error before update().
  const ComSample& sample_com();

  bool has_frame(int frame_id) const;
  /// The frame's sample; throws std::out_of_range if it was not sampled for this state.
  const FrameSample& frame(int frame_id) const;
  bool has_com() const { return has_com_; }
  /// Throws std::out_of_range if the CoM was not sampled for this state.
  const ComSample& com() const;

  const VectorXd& q() const { return q_; }
  const VectorXd& v() const { return v_; }
  /// h = C(q, v) v + g(q), the nonlinear effects.
  const VectorXd& nonlinear() const { return nonlinear_; }
  /// A, the joint-space inertia (symmetric)
  const MatrixXd& inertia() const { return dynamics_.inertia(); }
  /// The free-floating reduction at this state (A*, h*, their factors), made on the first call.
  /// Throws std::runtime_error if A* is not positive definite, std::logic_error before update().
  const FloatingBaseDynamics& free_floating();
  const SampleTimes& times() const { return times_; }
  int nq() const { return int(q_.size()); }
  int nv() const { return dynamics_.nv(); }
  int n() const { return dynamics_.n(); }
  int nframes() const { return int(slot_of_frame_.size()); }

 private:
  void require_state(const char* what) const;

  Kinematics kinematics_;
  VectorXd q_, v_, nonlinear_;
  FloatingBaseDynamics dynamics_;
  std::vector<int> slot_of_frame_;      // frame id -> index into frames_, -1 when not sampled
  std::vector<int> frame_of_slot_;
  std::deque<FrameSample> frames_;      // grown once per frame slot ever used, reused across states;
                                        // a deque, so that a returned FrameSample& stays valid
  int used_slots_ = 0;
  ComSample com_;
  bool has_com_ = false;
  bool has_state_ = false;
  enum class Reduction { stale, made, failed } reduction_ = Reduction::stale;
  SampleTimes times_;
};

}  // namespace qpwbc
