// The only translation unit that includes pinocchio. It is compiled without -march=native, with
// the compile definitions of the wheel's pinocchio::pinocchio_default target, into the shared
// library qpwbc_rigid_body, whose symbols are hidden except the interface of rigid_body.hpp (see
// there why). The algorithms themselves are the wheel's explicit template instantiations, so the
// numbers are the ones Python's pinocchio computes.
#include "rigid_body.hpp"

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/centroidal.hpp>
#include <pinocchio/algorithm/constrained-dynamics.hpp>
#include <pinocchio/algorithm/contact-info.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/proximal.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/serialization/model.hpp>

#include <stdexcept>
#include <utility>

#include "stopwatch.hpp"

namespace qpwbc {

using pinocchio::Data;
using pinocchio::Model;

namespace {

/// A caller's column-major rows x cols array of doubles.
template <int Rows, int Cols = 1>
Eigen::Map<Eigen::Matrix<double, Rows, Cols>> out(double* data, int cols = Cols) {
  return Eigen::Map<Eigen::Matrix<double, Rows, Cols>>(data, Rows, cols);
}

}  // namespace

std::string pinocchio_version() { return PINOCCHIO_VERSION; }

struct RigidBodyModel::Impl {
  Model model;
};

RigidBodyModel::RigidBodyModel(const std::string& archive) : impl_(new Impl) {
  try {
    impl_->model.loadFromString(archive);
  } catch (const std::exception& err) {
    throw std::invalid_argument(std::string("not a pinocchio model archive: ") + err.what());
  }
  const Model& model = impl_->model;
  if (model.njoints < 2 || model.joints[1].shortname() != "JointModelFreeFlyer" || model.nv < 7)
    throw std::invalid_argument("expected a model whose first joint is a free flyer");
}

RigidBodyModel::~RigidBodyModel() = default;

int RigidBodyModel::nq() const { return impl_->model.nq; }
int RigidBodyModel::nv() const { return impl_->model.nv; }
int RigidBodyModel::njoints() const { return impl_->model.njoints; }
int RigidBodyModel::nframes() const { return impl_->model.nframes; }

std::vector<std::string> RigidBodyModel::joint_names() const {
  return {impl_->model.names.begin(), impl_->model.names.end()};
}

std::vector<std::string> RigidBodyModel::frame_names() const {
  std::vector<std::string> names;
  for (const auto& frame : impl_->model.frames) names.push_back(frame.name);
  return names;
}

std::vector<double> RigidBodyModel::inertia_parameters() const {
  std::vector<double> out;
  for (const auto& inertia : impl_->model.inertias) {
    const Eigen::Matrix<double, 10, 1> p = inertia.toDynamicParameters();
    out.insert(out.end(), p.data(), p.data() + 10);
  }
  return out;
}

std::vector<double> RigidBodyModel::gravity() const {
  const Eigen::Matrix<double, 6, 1> g = impl_->model.gravity.toVector();
  return {g.data(), g.data() + 6};
}

std::string RigidBodyModel::archive() const { return impl_->model.saveToString(); }

/// A pinocchio::Data of a RigidBodyModel, with the model kept alive: what each class below computes on.
struct ModelData {
  explicit ModelData(std::shared_ptr<const RigidBodyModel> owner)
      : owner(checked(std::move(owner))), model(this->owner->impl_->model), data(model) {}

  static std::shared_ptr<const RigidBodyModel> checked(std::shared_ptr<const RigidBodyModel> model) {
    if (!model) throw std::invalid_argument("no model");
    return model;
  }

  std::shared_ptr<const RigidBodyModel> owner;  // keeps `model` alive
  const Model& model;
  Data data;
};

struct Kinematics::Impl : ModelData {
  explicit Impl(std::shared_ptr<const RigidBodyModel> owner)
      : ModelData(std::move(owner)), frame_jacobian(Data::Matrix6x::Zero(6, model.nv)) {}

  Data::Matrix6x frame_jacobian;    // the type the wheel's getFrameJacobian is instantiated for
};

Kinematics::Kinematics(std::shared_ptr<const RigidBodyModel> model) : impl_(new Impl(std::move(model))) {}

Kinematics::~Kinematics() = default;

int Kinematics::nq() const { return impl_->model.nq; }
int Kinematics::nv() const { return impl_->model.nv; }
int Kinematics::nframes() const { return impl_->model.nframes; }

void Kinematics::compute(const double* q_in, const double* v_in) {
  const Model& model = impl_->model;
  Data& data = impl_->data;
  const Eigen::Map<const Eigen::VectorXd> q(q_in, model.nq), v(v_in, model.nv);
  Stopwatch watch;
  // The local convention: M from the joints' relative placements only, so its rounding does not
  // grow with the distance of the base from the world origin (the world convention's does, ~|p|^2).
  pinocchio::crba(model, data, q);
  times_.crba = watch.lap();
  // Its forward pass leaves the twists data.v and a_gf_i = a_i(v, qdd = 0) + X_i a_gf_0, with
  // a_gf_0 = -g a pure linear acceleration of the world: X_i a_gf_0 = (R_i^T a_gf_0, 0).
  pinocchio::nonLinearEffects(model, data, q, v);
  times_.nle = watch.lap();
  // What forwardKinematics(q, v, 0) would compute again: the placements oMi from the relative ones
  // both passes left, the drift of each joint (the classical accelerations read it) from a_gf.
  const Eigen::Vector3d minus_gravity = data.a_gf[0].linear();
  data.a[0].setZero();
  for (pinocchio::JointIndex i = 1; i < pinocchio::JointIndex(model.njoints); ++i) {
    const pinocchio::JointIndex parent = model.parents[i];
    data.oMi[i] = parent > 0 ? data.oMi[parent] * data.liMi[i] : data.liMi[i];
    data.a[i] = data.a_gf[i];
    data.a[i].linear().noalias() -= data.oMi[i].rotation().transpose() * minus_gravity;
  }
  pinocchio::computeJointJacobians(model, data);  // from oMi and the joint data of the passes above
  pinocchio::updateFramePlacements(model, data);
  times_.kinematics = watch.lap();
  computed_ = true;
}

const double* Kinematics::inertia() const { return impl_->data.M.data(); }
const double* Kinematics::nonlinear() const { return impl_->data.nle.data(); }

void Kinematics::frame(int frame_id, double* jacobian, double* drift, double* velocity, double* rotation,
                       double* translation) {
  const Model& model = impl_->model;
  Data& data = impl_->data;
  if (frame_id < 0 || frame_id >= model.nframes)
    throw std::out_of_range("frame id " + std::to_string(frame_id) + " is not a frame of this model");
  if (!computed_) throw std::logic_error("Kinematics::frame before the first compute()");
  const auto id = pinocchio::FrameIndex(frame_id);
  constexpr auto lwa = pinocchio::LOCAL_WORLD_ALIGNED;
  Data::Matrix6x& J = impl_->frame_jacobian;
  J.setZero();  // getFrameJacobian writes only the columns of the frame's supporting joints
  pinocchio::getFrameJacobian(model, data, id, lwa, J);
  out<6, Eigen::Dynamic>(jacobian, model.nv) = J;
  out<6>(drift) = pinocchio::getFrameClassicalAcceleration(model, data, id, lwa).toVector();
  out<6>(velocity) = pinocchio::getFrameVelocity(model, data, id, lwa).toVector();
  const pinocchio::SE3& placement = data.oMf[id];
  out<3, 3>(rotation) = placement.rotation();
  out<3>(translation) = placement.translation();
}

void Kinematics::com(double* jacobian, double* drift, double* position, double* momentum) {
  const Model& model = impl_->model;
  Data& data = impl_->data;
  if (!computed_) throw std::logic_error("Kinematics::com before the first compute()");
  // all three read the forward kinematics of compute() (placements, twists, a = 0); none of them
  // changes what the frame accessors read
  pinocchio::centerOfMass(model, data, pinocchio::ACCELERATION, false);
  out<3>(drift) = data.acom[0];
  pinocchio::jacobianCenterOfMass(model, data, false);
  out<3, Eigen::Dynamic>(jacobian, model.nv) = data.Jcom;
  pinocchio::computeCentroidalMomentum(model, data);
  out<3>(position) = data.com[0];
  out<6>(momentum) = data.hg.toVector();
}

struct ForwardDynamics::Impl : ModelData {
  using ModelData::ModelData;
};

ForwardDynamics::ForwardDynamics(std::shared_ptr<const RigidBodyModel> model) : impl_(new Impl(std::move(model))) {}

ForwardDynamics::~ForwardDynamics() = default;

int ForwardDynamics::nq() const { return impl_->model.nq; }
int ForwardDynamics::nv() const { return impl_->model.nv; }

void ForwardDynamics::acceleration(const double* q_in, const double* v_in, const double* tau_in, double* qdd) {
  const Model& model = impl_->model;
  // Ref arguments: the wheel's explicit instantiation of aba, the very code Python's pin.aba runs
  const Eigen::Ref<const Eigen::VectorXd> q(Eigen::Map<const Eigen::VectorXd>(q_in, model.nq)),
      v(Eigen::Map<const Eigen::VectorXd>(v_in, model.nv)), tau(Eigen::Map<const Eigen::VectorXd>(tau_in, model.nv));
  Eigen::Map<Eigen::VectorXd>(qdd, model.nv) = pinocchio::aba(model, impl_->data, q, v, tau);
}

struct ConstrainedForwardDynamics::Impl : ModelData {
  Impl(std::shared_ptr<const RigidBodyModel> owner, const std::vector<HeldFrame>& frames)
      : ModelData(std::move(owner)), q(model.nq), v(model.nv), tau(model.nv) {
    for (const HeldFrame& held : frames) {
      if (held.frame_id < 0 || held.frame_id >= model.nframes)
        throw std::out_of_range("frame id " + std::to_string(held.frame_id) + " is not a frame of this model");
      const pinocchio::Frame& frame = model.frames[std::size_t(held.frame_id)];
      const pinocchio::SE3 world(Eigen::Map<const Eigen::Matrix3d>(held.rotation.data()),
                                 Eigen::Map<const Eigen::Vector3d>(held.translation.data()));
      contacts.emplace_back(held.surface ? pinocchio::CONTACT_6D : pinocchio::CONTACT_3D, model, frame.parentJoint,
                            frame.placement, 0, world, pinocchio::LOCAL_WORLD_ALIGNED);
      contact_data.emplace_back(contacts.back());
      force_size += held.surface ? 6 : 3;
    }
    pinocchio::initConstraintDynamics(model, data, contacts);
  }

  // the argument types of the wheel's explicit instantiation of constraintDynamics
  Eigen::VectorXd q, v, tau;
  pinocchio::context::RigidConstraintModelVector contacts;
  pinocchio::context::RigidConstraintDataVector contact_data;
  pinocchio::ProximalSettings settings;  // mu = 0, one iteration: the exact KKT solution
  int force_size = 0;
};

ConstrainedForwardDynamics::ConstrainedForwardDynamics(std::shared_ptr<const RigidBodyModel> model,
                                                       const std::vector<HeldFrame>& frames)
    : impl_(new Impl(std::move(model), frames)) {}

ConstrainedForwardDynamics::~ConstrainedForwardDynamics() = default;

int ConstrainedForwardDynamics::nq() const { return impl_->model.nq; }
int ConstrainedForwardDynamics::nv() const { return impl_->model.nv; }
int ConstrainedForwardDynamics::force_size() const { return impl_->force_size; }
const double* ConstrainedForwardDynamics::forces() const { return impl_->data.lambda_c.data(); }

void ConstrainedForwardDynamics::acceleration(const double* q, const double* v, const double* tau, double* qdd) {
  Impl& d = *impl_;
  d.q = Eigen::Map<const Eigen::VectorXd>(q, d.model.nq);
  d.v = Eigen::Map<const Eigen::VectorXd>(v, d.model.nv);
  d.tau = Eigen::Map<const Eigen::VectorXd>(tau, d.model.nv);
  Eigen::Map<Eigen::VectorXd>(qdd, d.model.nv) =
      pinocchio::constraintDynamics(d.model, d.data, d.q, d.v, d.tau, d.contacts, d.contact_data, d.settings);
}

}  // namespace qpwbc
