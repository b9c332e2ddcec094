#include <nanobind/eigen/dense.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "expose.hpp"
#include "task_level.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

void expose_tasks(nb::module_& m) {
  nb::class_<RobotSample>(m, "RobotSample",
                          "q, v, pinocchio's rigid-body quantities (own pinocchio Data), the free-floating "
                          "reduction and the sampled frames of one state")
      .def(nb::init<std::shared_ptr<const RigidBodyModel>>(), "model"_a)
      // q and v as they are, with no conversion: a step's state costs no NumPy call (qpwbc.dynamics.State
      // converts anything else itself, on a TypeError)
      .def("update", &RobotSample::update, "q"_a.noconvert(), "v"_a.noconvert(),
           "crba, nonLinearEffects (twists and drifts too), placements, computeJointJacobians, "
           "updateFramePlacements, then A symmetric and A_bb's Cholesky factor; False if A_bb is not positive definite; "
           "TypeError unless q and v are contiguous float64 vectors; "
           "ValueError on wrong sizes, non-finite entries or a quaternion of norm other than 1")
      .def("sample_frame", &RobotSample::sample_frame, "frame_id"_a, nb::rv_policy::reference_internal,
           "the frame's LOCAL_WORLD_ALIGNED Jacobian, drift, twist and placement at this state (sampled once)")
      .def("sample_com", &RobotSample::sample_com, nb::rv_policy::reference_internal,
           "the CoM, its Jacobian, drift and the centroidal momentum at this state (sampled once)")
      .def("has_frame", &RobotSample::has_frame, "frame_id"_a)
      .def("frame", &RobotSample::frame, "frame_id"_a, nb::rv_policy::reference_internal)
      .def_prop_ro("has_com", &RobotSample::has_com)
      .def_prop_ro("nframes", &RobotSample::nframes)
      .def_prop_ro("nonlinear", &RobotSample::nonlinear, nb::rv_policy::copy, "h")
      .def_prop_ro("times", &RobotSample::times, nb::rv_policy::copy)
      .def_prop_ro("inertia", &RobotSample::inertia, nb::rv_policy::copy, "A (symmetric)")
      .def_prop_ro("dynamics", &RobotSample::free_floating, nb::rv_policy::reference_internal,
                   "the free-floating reduction, made on first use; RuntimeError if A* is not positive definite");
  // properties return copies: a State's arrays must not change when its pooled sample is reused
  nb::class_<FrameSample>(m, "FrameSample")
      .def_ro("jacobian", &FrameSample::jacobian, nb::rv_policy::copy)
      .def_ro("drift", &FrameSample::drift, nb::rv_policy::copy)
      .def_ro("velocity", &FrameSample::velocity, nb::rv_policy::copy)
      .def_ro("rotation", &FrameSample::rotation, nb::rv_policy::copy)
      .def_ro("translation", &FrameSample::translation, nb::rv_policy::copy);
  nb::class_<ComSample>(m, "ComSample")
      .def_ro("jacobian", &ComSample::jacobian, nb::rv_policy::copy)
      .def_ro("drift", &ComSample::drift, nb::rv_policy::copy)
      .def_ro("position", &ComSample::position, nb::rv_policy::copy)
      .def_ro("momentum", &ComSample::momentum, nb::rv_policy::copy);
  nb::class_<SampleTimes>(m, "SampleTimes")
      .def_ro("crba", &SampleTimes::crba)
      .def_ro("nle", &SampleTimes::nle)
      .def_ro("kinematics", &SampleTimes::kinematics)
      .def_ro("factorisation", &SampleTimes::factorisation)
      .def_ro("reduction", &SampleTimes::reduction);

  nb::class_<TaskRows>(m, "TaskRows", "J qdd + drift = acc rows of one task (the first `rows` rows)")
      .def(nb::init<>())
      .def_prop_ro("jacobian", [](const TaskRows& r) { return MatrixXd(r.jacobian.topRows(r.rows)); })
      .def_prop_ro("drift", [](const TaskRows& r) { return VectorXd(r.drift.head(r.rows)); })
      .def_prop_ro("acc", [](const TaskRows& r) { return VectorXd(r.acc.head(r.rows)); })
      .def_prop_ro("error", [](const TaskRows& r) { return VectorXd(r.error.head(r.rows)); })
      .def_prop_ro("velocity", [](const TaskRows& r) { return VectorXd(r.velocity.head(r.rows)); });

  nb::class_<TaskSettings>(m, "TaskSettings")
      .def(nb::init<>())
      .def_rw("name", &TaskSettings::name)
      .def_rw("kp", &TaskSettings::kp)
      .def_rw("kd", &TaskSettings::kd)
      .def_rw("axes", &TaskSettings::axes)
      .def_rw("weight", &TaskSettings::weight);

  nb::class_<Task>(m, "Task", "acc = acc_ff + Kd (v_des - J v) + Kp e, masked")
      .def_prop_ro("name", &Task::name)
      .def_prop_ro("rows", &Task::rows)
      .def("set_feedforward", &Task::set_feedforward, "velocity"_a, "acceleration"_a)
      .def("clear_feedforward", &Task::clear_feedforward)
      .def(
          "compute",
          [](const Task& task, RobotSample& sample, TaskRows& rows) {
            task.sample_inputs(sample);
            task.compute(sample, rows);
          },
          "sample"_a, "rows"_a, "the rows at `sample` (sampling the frames or CoM the task reads)");
  nb::class_<FrameTask, Task>(m, "FrameTask")
      .def(nb::init<TaskSettings, int, int, int, int>(), "settings"_a, "frame_id"_a, "reference_id"_a,
           "first_row"_a, "row_count"_a)
      .def("set_target", &FrameTask::set_target, "rotation"_a, "translation"_a);
  nb::class_<JointTask, Task>(m, "JointTask")
      .def(nb::init<TaskSettings, std::vector<int>, std::vector<int>>(), "settings"_a, "columns"_a, "q_indices"_a)
      .def("set_target", &JointTask::set_target, "target"_a)
      .def("identity", &JointTask::identity, "n"_a)
      .def("set_identity_shortcut", &JointTask::set_identity_shortcut, "enabled"_a);
  nb::class_<ComTask, Task>(m, "ComTask")
      .def(nb::init<TaskSettings>(), "settings"_a)
      .def("set_target", &ComTask::set_target, "target"_a);

  nb::class_<TaskLevel>(m, "TaskLevel", "A qdd_r ~ b with A = W^1/2 J*, b = W^1/2 (acc - c_r)")
      .def(nb::init<std::string, std::vector<std::shared_ptr<Task>>, std::optional<double>>(), "name"_a, "tasks"_a,
           "band"_a = nb::none())
      .def_prop_ro("name", &TaskLevel::name)
      .def_prop_ro("band", &TaskLevel::band, "this level's own damping band, or None (the controller's)")
      .def_prop_ro("rows", &TaskLevel::rows)
      .def("identity", &TaskLevel::identity, "n"_a)
      .def(
          "assemble", [](TaskLevel& level, RobotSample& sample) { level.assemble(sample, sample.free_floating()); },
          "sample"_a, "assemble over the free-floating reduction (x = qdd_r)")
      .def_prop_ro("matrix", &TaskLevel::matrix, nb::rv_policy::copy)
      .def_prop_ro("target", &TaskLevel::target, nb::rv_policy::copy)
      .def("residual", &TaskLevel::residual, "acceleration"_a);
  m.def("rotation_log", &rotation_log, "rotation"_a, "w with exp([w]x) = R, |w| <= pi");
}

}  // namespace qpwbc::bindings
