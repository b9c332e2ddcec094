// qpwbc._core: the compiled per-step numerics of qpwbc.
#include "expose.hpp"

NB_MODULE(_core, m) {
  m.doc() = "qpwbc's compiled core: pinocchio's rigid-body computations (linked), free-floating reduction, task terms, both controllers";
  m.attr("native_build") = bool(QPWBC_NATIVE_BUILD);
  qpwbc::bindings::expose_floating_base(m);
  qpwbc::bindings::expose_base(m);
  qpwbc::bindings::expose_rigid_body(m);
  qpwbc::bindings::expose_tasks(m);
  qpwbc::bindings::expose_contacts(m);
  qpwbc::bindings::expose_limits(m);
  qpwbc::bindings::expose_controllers(m);
  qpwbc::bindings::expose_hierarchical_solver(m);
}
