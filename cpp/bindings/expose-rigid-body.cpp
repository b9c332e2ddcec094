#include <nanobind/eigen/dense.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "expose.hpp"
#include "rigid_body.hpp"

#include <stdexcept>
#include <string>

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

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
  using ConstVector = Eigen::Ref<const Eigen::VectorXd>;
  nb::class_<ForwardDynamics>(m, "ForwardDynamics",
                              "pinocchio's ABA on a Data of its own, qdd = ABA(q, v, tau): a plant's forward dynamics")
      .def(nb::init<std::shared_ptr<const RigidBodyModel>>(), "model"_a)
      .def(
          "acceleration",
          [](ForwardDynamics& dynamics, const ConstVector& q, const ConstVector& v, const ConstVector& tau) {
            if (q.size() != dynamics.nq() || v.size() != dynamics.nv() || tau.size() != dynamics.nv())
              throw std::invalid_argument("expected q, v and tau of sizes " + std::to_string(dynamics.nq()) + ", " +
                                          std::to_string(dynamics.nv()) + " and " + std::to_string(dynamics.nv()) +
                                          ", got " + std::to_string(q.size()) + ", " + std::to_string(v.size()) +
                                          " and " + std::to_string(tau.size()));
            Eigen::VectorXd qdd(dynamics.nv());
            dynamics.acceleration(q.data(), v.data(), tau.data(), qdd.data());
            return qdd;
          },
          "q"_a, "v"_a, "tau"_a, "qdd (nv) under the generalised force tau (nv: base wrench in the base frame, joint torques)");
  m.attr("pinocchio_version") = pinocchio_version();
}

}  // namespace qpwbc::bindings
