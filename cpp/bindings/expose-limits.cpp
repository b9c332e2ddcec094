#include <nanobind/eigen/dense.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "expose.hpp"
#include "joint_limits.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

void expose_limits(nb::module_& m) {
  nb::class_<LimitReport>(m, "LimitReport")
      .def(nb::init<>())
      .def_ro("name", &LimitReport::name)
      .def_ro("active", &LimitReport::active)
      .def_ro("violated", &LimitReport::violated)
      .def_ro("violation", &LimitReport::violation)
      .def_ro("joints", &LimitReport::joints);
  nb::class_<JointLimit>(m, "JointLimit", "bounds lo <= G qdd_r <= hi, one row per bounded joint")
      .def_prop_ro("name", &JointLimit::name)
      .def_prop_ro("rows", &JointLimit::rows)
      .def_prop_ro("joints", &JointLimit::joints)
      .def_prop_ro("relaxable", &JointLimit::relaxable)
      .def(
          "bounds",
          [](const JointLimit& limit, RobotSample& sample) {
            RowMatrixXd G(limit.rows(), sample.n());
            VectorXd lo(limit.rows()), hi(limit.rows());
            limit.bounds(sample, sample.free_floating(), G, lo, hi);
            return nb::make_tuple(G, lo, hi);
          },
          "sample"_a, "(G, lo, hi) on qdd_r at `sample`")
      .def(
          "quantity",
          [](const JointLimit& limit, const RobotSample& sample, const ConstVectorRef& torque,
             const ConstVectorRef& acceleration) {
            VectorXd value(limit.rows()), lo(limit.rows()), hi(limit.rows());
            limit.quantity(sample, torque, acceleration, value, lo, hi);
            return nb::make_tuple(value, lo, hi);
          },
          "sample"_a, "torque"_a, "acceleration"_a, "(value, lo, hi): the limited quantity per row under a command")
      .def("report", &JointLimit::report, "sample"_a, "torque"_a, "acceleration"_a, "report"_a);
  nb::class_<TorqueLimit, JointLimit>(m, "TorqueLimit")
      .def(nb::init<std::string, std::vector<int>, VectorXd>(), "name"_a, "joints"_a, "tau_max"_a);
  nb::class_<AccelerationLimit, JointLimit>(m, "AccelerationLimit");
  nb::class_<VelocityLimit, AccelerationLimit>(m, "VelocityLimit")
      .def(nb::init<std::string, std::vector<int>, double, VectorXd>(), "name"_a, "joints"_a, "dt"_a, "qd_max"_a);
  nb::class_<PositionLimit, AccelerationLimit>(m, "PositionLimit")
      .def(nb::init<std::string, std::vector<int>, std::vector<int>, double, VectorXd, VectorXd, VectorXd>(),
           "name"_a, "joints"_a, "q_indices"_a, "dt"_a, "q_lo"_a, "q_hi"_a, "qdd_max"_a);
  m.def("viable_acceleration", &viable_acceleration, "distance"_a, "qd"_a, "dt"_a, "qdd_max"_a);
}

}  // namespace qpwbc::bindings
