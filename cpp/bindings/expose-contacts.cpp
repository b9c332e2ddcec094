#include <nanobind/eigen/dense.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/vector.h>

#include "contacts.hpp"
#include "expose.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

void expose_contacts(nb::module_& m) {
  nb::enum_<ContactKind>(m, "ContactKind").value("surface", ContactKind::surface).value("point", ContactKind::point);
  nb::class_<ContactLimits>(m, "ContactLimits", "what a unilateral contact may transmit: rows C f <= d")
      .def(nb::init<>())
      .def_rw("unilateral", &ContactLimits::unilateral)
      .def_rw("min_normal", &ContactLimits::min_normal)
      .def_rw("mu", &ContactLimits::mu)
      .def_rw("facets", &ContactLimits::facets)
      .def_rw("has_normal", &ContactLimits::has_normal)
      .def_rw("normal", &ContactLimits::normal)
      .def_rw("has_cop", &ContactLimits::has_cop)
      .def_rw("cop_x_min", &ContactLimits::cop_x_min)
      .def_rw("cop_x_max", &ContactLimits::cop_x_max)
      .def_rw("cop_y_min", &ContactLimits::cop_y_min)
      .def_rw("cop_y_max", &ContactLimits::cop_y_max)
      .def_rw("yaw", &ContactLimits::yaw)
      .def("rows", &ContactLimits::rows, "size"_a);
  nb::class_<Contact>(m, "Contact", "a rigid contact of a frame with the world (6 rows: surface, 3: point)")
      .def(nb::init<>())
      .def_rw("name", &Contact::name)
      .def_rw("frame", &Contact::frame)
      .def_rw("kind", &Contact::kind)
      .def_rw("limits", &Contact::limits)
      .def_prop_ro("size", &Contact::size);
  nb::class_<ContactSet>(m, "ContactSet", "the contacts a controller holds, their rows stacked in order")
      .def(nb::init<std::vector<Contact>>(), "contacts"_a)
      .def_prop_ro("size", &ContactSet::size, "nc, the rows of J_c and f")
      .def_prop_ro("limit_rows", &ContactSet::limit_rows, "the rows C f <= d of the unilateral contacts")
      .def("offset", &ContactSet::offset, "i"_a, "the first row of contact i");
  nb::class_<ContactForceTask, Task>(m, "ContactForceTask", "f = f_des at a contact (rows J qdd + drift = f - f_des)")
      .def(nb::init<TaskSettings, int, ContactKind>(), "settings"_a, "frame_id"_a, "kind"_a)
      .def("set_target", &ContactForceTask::set_target, "force"_a)
      .def_prop_ro("frame_id", &ContactForceTask::frame_id);
}

}  // namespace qpwbc::bindings
