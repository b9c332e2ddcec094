// The rigid-body computations of one control step, by pinocchio's C++ library (libpinocchio_default
// of the pin / libpinocchio wheel), compiled into their own shared library (qpwbc_rigid_body).
//
// This header is the whole interface of that library and holds no pinocchio and no Eigen type on
// purpose: the wheel's libpinocchio is an SSE2 build whose Eigen uses plain malloc (16-byte
// alignment), while the rest of the core is compiled with -march=native (AVX-512: 64-byte Eigen
// alignment). A pinocchio or Eigen-owning object that crossed this boundary would be allocated
// under one convention and used or freed under the other. Only plain std types and raw pointers
// to column-major double arrays cross it; the library is compiled without -march=native and keeps
// every symbol but this interface hidden, so its Eigen code never merges with the native one.
#pragma once

#include <array>
#include <memory>
#include <string>
#include <vector>

// the library's only exported symbols (it is built with -fvisibility=hidden)
#define QPWBC_RIGID_BODY_API __attribute__((visibility("default")))

namespace qpwbc {

struct ModelData;

/// The version of the pinocchio headers and library this was built with ("3.8.0").
QPWBC_RIGID_BODY_API std::string pinocchio_version();

/// A pinocchio::Model, loaded once per robot from pinocchio's text archive of the very model the
/// Python side uses (Python: `model.saveToString()`), gravity included. Immutable after loading;
/// shared by every `Kinematics` of the robot.
class QPWBC_RIGID_BODY_API RigidBodyModel {
 public:
  /// Throws std::invalid_argument if `archive` is not a pinocchio Model text archive, or if the
  /// model's first joint is not a free flyer (the core assumes v = (v_b, qd_r) with v_b of size 6).
  explicit RigidBodyModel(const std::string& archive);
  ~RigidBodyModel();
  RigidBodyModel(const RigidBodyModel&) = delete;
  RigidBodyModel& operator=(const RigidBodyModel&) = delete;

  int nq() const;
  int nv() const;
  int njoints() const;
  int nframes() const;
  std::vector<std::string> joint_names() const;
  std::vector<std::string> frame_names() const;
  /// Dynamic parameters (m, m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz) of each joint's body, in
  /// joint frame, one row of 10 per joint (pinocchio's Inertia::toDynamicParameters()).
  std::vector<double> inertia_parameters() const;
  /// Spatial gravity (linear, angular), world axes [m/s^2].
  std::vector<double> gravity() const;
  /// The model re-serialized to pinocchio's text archive (equals the input for a faithful load).
  std::string archive() const;

 private:
  friend struct ModelData;  // what every Data of the model holds (rigid_body.cpp)
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Wall-clock microseconds of the stages of `Kinematics::compute`.
struct KinematicsTimes {
  double crba = 0.0;        ///< joint-space inertia
  double nle = 0.0;         ///< nonlinear effects
  double kinematics = 0.0;  ///< forward kinematics (a = 0), joint Jacobians, frame placements
};

/// One pinocchio::Data for a RigidBodyModel and the kinematics of one state (q, v).
///
/// `compute(q, v)` runs, in this order, on pinocchio's default (double) model:
///   crba(q)                           M, the joint-space inertia (upper triangle, LOCAL convention)
///   nonLinearEffects(q, v)            h = C(q, v) v + g(q)
///   forwardKinematics(q, v, a = 0)    joint placements, twists and accelerations, so that an
///                                     acceleration read afterwards is the drift Jdot v
///   computeJointJacobians()           world-frame joint Jacobians at q
///   updateFramePlacements()           oMf of every frame
/// Every frame and centre-of-mass quantity below is read from that state, without recomputing it.
/// No call allocates after construction. Output arrays are column-major, sized by the caller.
class QPWBC_RIGID_BODY_API Kinematics {
 public:
  explicit Kinematics(std::shared_ptr<const RigidBodyModel> model);
  ~Kinematics();
  Kinematics(const Kinematics&) = delete;
  Kinematics& operator=(const Kinematics&) = delete;

  /// The state: q (nq values), v (nv values).
  void compute(const double* q, const double* v);
  /// False until the first compute().
  bool computed() const { return computed_; }
  const KinematicsTimes& times() const { return times_; }

  /// M of the last compute() (nv x nv; only the upper triangle is written by CRBA).
  const double* inertia() const;
  /// h of the last compute() (nv).
  const double* nonlinear() const;

  /// Frame `frame_id` at the last compute(), all LOCAL_WORLD_ALIGNED (world axes at the frame
  /// origin; 6-vectors are (linear, angular)): `jacobian` (6 x nv, getFrameJacobian), `drift`
  /// (6, getFrameClassicalAcceleration: Jdot v, since a = 0), `velocity` (6, getFrameVelocity:
  /// J v), `rotation` (3 x 3) and `translation` (3) of oMf. Throws std::out_of_range for an id
  /// that is not a frame of the model, std::logic_error before the first compute().
  void frame(int frame_id, double* jacobian, double* drift, double* velocity, double* rotation,
             double* translation);
  /// The centre of mass at the last compute(): `jacobian` (3 x nv, world axes, from the joint
  /// Jacobians), `drift` (3, its acceleration at a = 0: Jdot v), `position` (3, world) and
  /// `momentum` (6, the centroidal momentum: linear, then angular about the CoM, world axes).
  void com(double* jacobian, double* drift, double* position, double* momentum);

  int nq() const;
  int nv() const;
  int nframes() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  KinematicsTimes times_;
  bool computed_ = false;
};

/// The forward dynamics of a RigidBodyModel on a pinocchio::Data of its own: what a simulated plant
/// integrates, apart from every controller's state.
///
///   qdd = ABA(q, v, tau),  i.e.  A(q) qdd + h(q, v) = tau
///
/// by pinocchio's articulated-body algorithm (LOCAL convention), tau the generalised force (nv: the
/// base wrench in the base frame, then the joint torques). The same function as Python's `pin.aba`,
/// without its per-call copy of the Model (pinocchio 3.8's Python check for mimic joints copies it:
/// about 15 of its 21 us on Talos). No call allocates after construction.
class QPWBC_RIGID_BODY_API ForwardDynamics {
 public:
  explicit ForwardDynamics(std::shared_ptr<const RigidBodyModel> model);
  ~ForwardDynamics();
  ForwardDynamics(const ForwardDynamics&) = delete;
  ForwardDynamics& operator=(const ForwardDynamics&) = delete;

  /// qdd (nv values) at q (nq values), v (nv values) under tau (nv values).
  void acceleration(const double* q, const double* v, const double* tau, double* qdd);

  int nq() const;
  int nv() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// A frame that ConstrainedForwardDynamics holds still: at its world placement (`rotation`, 3 x 3
/// column-major, and `translation`), as a surface (all 6 directions) or as a point (3).
struct HeldFrame {
  int frame_id = 0;
  bool surface = true;
  std::array<double, 9> rotation{};
  std::array<double, 3> translation{};
};

/// The forward dynamics of a RigidBodyModel with frames held still, on a pinocchio::Data of its own:
///
///   A qdd + h = tau + J_c^T f,   J_c qdd + Jdot_c v = 0
///
/// by pinocchio's constraintDynamics (the KKT system, proximal settings mu = 0: its exact solution,
/// no Baumgarte correction), each frame a RigidConstraintModel against its world placement,
/// LOCAL_WORLD_ALIGNED; f stacks 6 values per surface and 3 per point, at the frames, world axes.
/// The same functions as Python's `pin.constraintDynamics`, without its per-call copy of the Model.
class QPWBC_RIGID_BODY_API ConstrainedForwardDynamics {
 public:
  /// Throws std::out_of_range for a frame id that is not a frame of the model.
  ConstrainedForwardDynamics(std::shared_ptr<const RigidBodyModel> model, const std::vector<HeldFrame>& frames);
  ~ConstrainedForwardDynamics();
  ConstrainedForwardDynamics(const ConstrainedForwardDynamics&) = delete;
  ConstrainedForwardDynamics& operator=(const ConstrainedForwardDynamics&) = delete;

  /// qdd (nv values) at q (nq values), v (nv values) under tau (nv values); forces() then holds f.
  void acceleration(const double* q, const double* v, const double* tau, double* qdd);
  /// f of the last acceleration() (force_size() values).
  const double* forces() const;

  int nq() const;
  int nv() const;
  int force_size() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace qpwbc
