#include <nanobind/eigen/dense.h>

#include "expose.hpp"
#include "floating_base.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

void expose_floating_base(nb::module_& m) {
  // properties return copies: a State's arrays must not change when its pooled sample is reused
  nb::class_<FloatingBaseDynamics>(m, "FloatingBaseDynamics",
                                   "A* = A_rr - A_br^T A_bb^-1 A_br, h* = h_r - A_br^T A_bb^-1 h_b")
      .def(nb::init<int>(), "nv"_a)
      .def("update", &FloatingBaseDynamics::update, "inertia"_a, "A symmetric, A_bb factored; False if A_bb is not positive definite")
      .def("reduce_joints", &FloatingBaseDynamics::reduce_joints, "nonlinear"_a, "A*, h*; False if A* is not positive definite")
      .def_prop_ro("inertia", &FloatingBaseDynamics::inertia, nb::rv_policy::copy, "A (symmetric)")
      .def_prop_ro("joint_inertia", &FloatingBaseDynamics::joint_inertia, nb::rv_policy::copy, "A*")
      .def_prop_ro("joint_bias", &FloatingBaseDynamics::joint_bias, nb::rv_policy::copy, "h*")
      .def_prop_ro("zero_torque_acceleration", &FloatingBaseDynamics::zero_torque_acceleration,
                   nb::rv_policy::copy, "-A*^-1 h*")
      .def_prop_ro("base_coupling", &FloatingBaseDynamics::base_coupling, nb::rv_policy::copy, "A_bb^-1 A_br")
      .def_prop_ro("base_bias", &FloatingBaseDynamics::base_bias, nb::rv_policy::copy, "A_bb^-1 h_b")
      .def(
          "solve_joint_inertia",
          [](const FloatingBaseDynamics& d, const ConstVectorRef& x) { return VectorXd(d.joint_inertia_llt().solve(x)); },
          "x"_a, "A*^-1 x")
      .def(
          "solve_joint_inertia",
          [](const FloatingBaseDynamics& d, const ConstMatrixRef& x) { return MatrixXd(d.joint_inertia_llt().solve(x)); },
          "x"_a, "A*^-1 x");
}

}  // namespace qpwbc::bindings
