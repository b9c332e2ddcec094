// One expose_* function per concept of the core, each in its own expose-*.cpp.
#pragma once

#include <nanobind/nanobind.h>

namespace qpwbc::bindings {

void expose_floating_base(nanobind::module_& m);
void expose_base(nanobind::module_& m);
void expose_contacts(nanobind::module_& m);
void expose_rigid_body(nanobind::module_& m);
void expose_tasks(nanobind::module_& m);
void expose_limits(nanobind::module_& m);
void expose_controllers(nanobind::module_& m);
void expose_hierarchical_solver(nanobind::module_& m);

}  // namespace qpwbc::bindings
