#include <nanobind/eigen/dense.h>

#include "expose.hpp"
#include "floating_base.hpp"

namespace nb = nanobind;

namespace qpwbc::bindings {

void expose_floating_base(nb::module_& m) {
  nb::class_<FloatingBaseDynamics>(m, "FloatingBaseDynamics",
                                   "A* = A_rr - A_br^T A_bb^-1 A_br, h* = h_r - A_br^T A_bb^-1 h_b")
      .def(nb::init<int>(), nb::arg("nv"))
      .def("update", &FloatingBaseDynamics::update, nb::arg("inertia"), nb::arg("nonlinear"))
      .def_prop_ro("joint_inertia", &FloatingBaseDynamics::joint_inertia, nb::rv_policy::reference_internal)
      .def_prop_ro("joint_bias", &FloatingBaseDynamics::joint_bias, nb::rv_policy::reference_internal)
      .def_prop_ro("zero_torque_acceleration", &FloatingBaseDynamics::zero_torque_acceleration,
                   nb::rv_policy::reference_internal);
}

}  // namespace qpwbc::bindings
