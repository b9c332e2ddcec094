#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "expose.hpp"
#include "rigid_body.hpp"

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
  m.attr("pinocchio_version") = pinocchio_version();
}

}  // namespace qpwbc::bindings
