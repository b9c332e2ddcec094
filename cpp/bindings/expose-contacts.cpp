#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "contacts.hpp"
#include "expose.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

void expose_contacts(nb::module_& m) {
  nb::enum_<ContactKind>(m, "ContactKind").value("surface", ContactKind::surface).value("point", ContactKind::point);
  nb::class_<Contact>(m, "Contact", "a bilateral rigid contact of a frame with the world (6 rows: surface, 3: point)")
      .def(nb::init<>())
      .def_rw("name", &Contact::name)
      .def_rw("frame", &Contact::frame)
      .def_rw("kind", &Contact::kind)
      .def_prop_ro("size", &Contact::size);
  nb::class_<ContactSet>(m, "ContactSet", "the contacts a controller holds, their rows stacked in order")
      .def(nb::init<std::vector<Contact>>(), "contacts"_a)
      .def_prop_ro("size", &ContactSet::size, "nc, the rows of J_c and f")
      .def("offset", &ContactSet::offset, "i"_a, "the first row of contact i");
}

}  // namespace qpwbc::bindings
