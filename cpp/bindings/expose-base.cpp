#include <nanobind/eigen/dense.h>
#include <nanobind/stl/vector.h>

#include "base_actuation.hpp"
#include "expose.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

void expose_base(nb::module_& m) {
  nb::enum_<BaseKind>(m, "BaseKind")
      .value("free_floating", BaseKind::free_floating)
      .value("wrench_box", BaseKind::wrench_box)
      .value("thrusters", BaseKind::thrusters);
  nb::class_<Thruster>(m, "Thruster", "thrust u [N] along a unit direction at a position in the base frame")
      .def(nb::init<>())
      .def_rw("position", &Thruster::position)
      .def_rw("direction", &Thruster::direction)
      .def_rw("torque_coefficient", &Thruster::torque_coefficient)
      .def_rw("min_thrust", &Thruster::min_thrust)
      .def_rw("max_thrust", &Thruster::max_thrust);
  nb::class_<BaseActuation>(m, "BaseActuation", "what acts on the floating base: w = 0, a wrench box, or w = B u")
      .def_static("free_floating", &BaseActuation::free_floating)
      .def_static("wrench_box", &BaseActuation::wrench_box, "lower"_a, "upper"_a)
      .def_static("thrusters", &BaseActuation::thrusters, "thrusters"_a)
      .def_prop_ro("kind", &BaseActuation::kind)
      .def_prop_ro("actuated", &BaseActuation::actuated, "r, the wrench directions the base produces")
      .def_prop_ro("actuated_directions", &BaseActuation::actuated_directions, nb::rv_policy::copy, "P (6 x r)")
      .def_prop_ro("unactuated_directions", &BaseActuation::unactuated_directions, nb::rv_policy::copy,
                   "U (6 x (6 - r)): the wrenches the base cannot produce")
      .def_prop_ro("allocation", &BaseActuation::allocation, nb::rv_policy::copy, "B (6 x k)")
      .def_prop_ro("wrench_lower", &BaseActuation::wrench_lower, nb::rv_policy::copy)
      .def_prop_ro("wrench_upper", &BaseActuation::wrench_upper, nb::rv_policy::copy)
      .def_prop_ro("thrust_lower", &BaseActuation::thrust_lower, nb::rv_policy::copy)
      .def_prop_ro("thrust_upper", &BaseActuation::thrust_upper, nb::rv_policy::copy)
      .def(
          "assess",
          [](const BaseActuation& base, const Vector6d& wrench, const VectorXd& thrust) {
            if (thrust.size() != base.thruster_count())
              throw nb::value_error("assess: expected one thrust per thruster");
            BaseCommand command;
            command.wrench = wrench;
            command.thrust = thrust;
            base.assess(command);
            return nb::make_tuple(command.active, command.violation);
          },
          "wrench"_a, "thrust"_a,
          "(active, violation) of a base command: a box or thrust bound within 1e-6 (relative), the largest excess");
}

}  // namespace qpwbc::bindings
