#include <nanobind/eigen/dense.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "expose.hpp"
#include "rigid_body.hpp"

#include <new>
#include <stdexcept>
#include <string>

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

namespace {

using ConstVector = Eigen::Ref<const Eigen::VectorXd>;

/// q (nq), v and tau (nv) of a forward-dynamics call, or std::invalid_argument naming the sizes.
void check_sizes(int nq, int nv, const ConstVector& q, const ConstVector& v, const ConstVector& tau) {
  if (q.size() != nq || v.size() != nv || tau.size() != nv)
    throw std::invalid_argument("expected q, v and tau of sizes " + std::to_string(nq) + ", " + std::to_string(nv) +
                                " and " + std::to_string(nv) + ", got " + std::to_string(q.size()) + ", " +
                                std::to_string(v.size()) + " and " + std::to_string(tau.size()));
}

/// qdd of a forward dynamics (ForwardDynamics, ConstrainedForwardDynamics) at q, v under tau.
template <class Dynamics>
Eigen::VectorXd acceleration(Dynamics& dynamics, const ConstVector& q, const ConstVector& v, const ConstVector& tau) {
  check_sizes(dynamics.nq(), dynamics.nv(), q, v, tau);
  Eigen::VectorXd qdd(dynamics.nv());
  dynamics.acceleration(q.data(), v.data(), tau.data(), qdd.data());
  return qdd;
}

}  // namespace

void expose_rigid_body(nb::module_& m) {
  nb::class_<RigidBodyModel>(m, "RigidBodyModel",
                             "pinocchio's C++ Model, loaded from the text archive of a Python pinocchio.Model "
                             "(model.saveToString()); shared by the RobotSamples of a robot")
      .def(nb::init<const std::string&>(), "archive"_a)
      .def_prop_ro("nq", &RigidBodyModel::nq)
      .def_prop_ro("nv", &RigidBodyModel::nv)
      .def_prop_ro("njoints", &RigidBodyModel::njoints)
      .def_prop_ro("nframes", &RigidBodyModel::nframes)
      .def_prop_ro("joint_names", &RigidBodyModel::joint_names)
      .def_prop_ro("frame_names", &RigidBodyModel::frame_names)
      .def_prop_ro("inertia_parameters", &RigidBodyModel::inertia_parameters,
                   "10 dynamic parameters per joint body, flattened (Inertia.toDynamicParameters())")
      .def_prop_ro("gravity", &RigidBodyModel::gravity, "spatial gravity (linear, angular)")
      .def("archive", &RigidBodyModel::archive, "the model re-serialized (pinocchio text archive)");
  nb::class_<ForwardDynamics>(m, "ForwardDynamics",
                              "pinocchio's ABA on a Data of its own, qdd = ABA(q, v, tau): a plant's forward dynamics")
      .def(nb::init<std::shared_ptr<const RigidBodyModel>>(), "model"_a)
      .def("acceleration", &acceleration<ForwardDynamics>, "q"_a, "v"_a, "tau"_a,
           "qdd (nv) under the generalised force tau (nv: base wrench in the base frame, joint torques)");
  nb::class_<ConstrainedForwardDynamics>(m, "ConstrainedForwardDynamics",
                                         "pinocchio's constraintDynamics on a Data of its own, frames held at world "
                                         "placements: a plant's forward dynamics with contacts")
      .def(
          "__init__",
          [](ConstrainedForwardDynamics* self, std::shared_ptr<const RigidBodyModel> model, const std::vector<int>& frame_ids,
             const std::vector<bool>& surfaces, const std::vector<Eigen::Matrix3d>& rotations,
             const std::vector<Eigen::Vector3d>& translations) {
            if (surfaces.size() != frame_ids.size() || rotations.size() != frame_ids.size() ||
                translations.size() != frame_ids.size())
              throw std::invalid_argument("expected one surface flag, rotation and translation per frame id");
            std::vector<HeldFrame> frames(frame_ids.size());
            for (std::size_t i = 0; i < frames.size(); ++i) {
              frames[i].frame_id = frame_ids[i];
              frames[i].surface = surfaces[i];
              Eigen::Map<Eigen::Matrix3d>(frames[i].rotation.data()) = rotations[i];
              Eigen::Map<Eigen::Vector3d>(frames[i].translation.data()) = translations[i];
            }
            new (self) ConstrainedForwardDynamics(std::move(model), frames);
          },
          "model"_a, "frame_ids"_a, "surfaces"_a, "rotations"_a, "translations"_a)
      .def("acceleration", &acceleration<ConstrainedForwardDynamics>, "q"_a, "v"_a, "tau"_a,
           "qdd (nv) under tau (nv: zero base wrench, joint torques) with every frame held")
      .def_prop_ro(
          "forces",
          [](const ConstrainedForwardDynamics& dynamics) {
            return Eigen::VectorXd(Eigen::Map<const Eigen::VectorXd>(dynamics.forces(), dynamics.force_size()));
          },
          "the contact forces of the last acceleration() (6 per surface, 3 per point, world axes)");
  m.attr("pinocchio_version") = pinocchio_version();
}

}  // namespace qpwbc::bindings
