#include <nanobind/eigen/dense.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "analytic_controller.hpp"
#include "cascade_controller.hpp"
#include "expose.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

namespace {
/// What both controllers' classes share: `solve(sample)` (one step), `command` (its numbers, in the
/// controller's buffers: its packed `outputs` are the one array Python copies a step) and `report`
/// (a copy of the step's report, kept by the Python command).
template <class Controller>
void expose_step(nb::class_<Controller>& cls) {
  cls.def("solve", [](Controller& c, RobotSample& sample) { c.solve(sample); }, "sample"_a,
          "one step: its numbers in `command`, its report in `report`")
      .def_prop_ro("command", &Controller::command, nb::rv_policy::reference_internal)
      .def_prop_ro("report", [](const Controller& c) { return c.command().report; }, "a copy");
}
}  // namespace

void expose_controllers(nb::module_& m) {
  nb::class_<SingularityRobustness>(m, "SingularityRobustness", "the band of the singularity-robust inverse")
      .def(nb::init<>())
      .def_rw("band", &SingularityRobustness::band)
      .def_rw("hysteresis", &SingularityRobustness::hysteresis)
      .def("for_level", &SingularityRobustness::for_level, "level_band"_a.none());
  nb::enum_<LevelStatus>(m, "LevelStatus")
      .value("ok", LevelStatus::ok)
      .value("near_singular", LevelStatus::near_singular)
      .value("singular", LevelStatus::singular);
  nb::class_<LevelSpectrum>(m, "LevelSpectrum", "traces of S and S^-1 over a level's r kept directions")
      .def(
          "__init__",
          [](LevelSpectrum* spectrum, int rank, double trace, double inverse_trace) {
            new (spectrum) LevelSpectrum{rank, trace, inverse_trace};
          },
          "rank"_a, "trace"_a, "inverse_trace"_a)
      .def_ro("rank", &LevelSpectrum::rank)
      .def("ratio", &LevelSpectrum::ratio)
      .def("mean", &LevelSpectrum::mean)
      .def("damping", &LevelSpectrum::damping, "band"_a);
  nb::class_<LevelMonitor>(m, "LevelMonitor", "a level's band and its status with hysteresis")
      .def(nb::init<const SingularityRobustness&>(), "settings"_a)
      .def_prop_ro("band", &LevelMonitor::band)
      .def_prop_ro("status", &LevelMonitor::status)
      .def("update", &LevelMonitor::update, "spectrum"_a, "lost_direction"_a)
      .def("reset", &LevelMonitor::reset);
  nb::class_<LevelReport>(m, "LevelReport")
      .def_ro("name", &LevelReport::name)
      .def_ro("rows", &LevelReport::rows)
      .def_ro("rank", &LevelReport::rank)
      .def_ro("smallest", &LevelReport::smallest)
      .def_ro("condition", &LevelReport::condition)
      .def_ro("ratio", &LevelReport::ratio)
      .def_ro("damping", &LevelReport::damping)
      .def_ro("status", &LevelReport::status)
      .def_ro("decomposed", &LevelReport::decomposed, nb::rv_policy::copy)
      .def_ro("residual", &LevelReport::residual)
      .def_ro("limited", &LevelReport::limited)
      .def_ro("bounded", &LevelReport::bounded);
  nb::class_<StageTimes>(m, "StageTimes")
      .def_ro("reduction", &StageTimes::reduction)
      .def_ro("tasks", &StageTimes::tasks)
      .def_ro("solver", &StageTimes::solver)
      .def_ro("least_violation", &StageTimes::least_violation)
      .def_ro("levels", &StageTimes::levels)
      .def_ro("output", &StageTimes::output);
  nb::class_<BaseCommand>(m, "BaseCommand")
      .def_ro("wrench", &BaseCommand::wrench, nb::rv_policy::copy)
      .def_ro("thrust", &BaseCommand::thrust, nb::rv_policy::copy)
      .def_ro("active", &BaseCommand::active)
      .def_ro("violation", &BaseCommand::violation);
  // a controller's `report` is a copy, so its lists are read from that copy (no second copy)
  nb::class_<StepReport>(m, "StepReport")
      .def_ro("levels", &StepReport::levels)
      .def_ro("times", &StepReport::times)
      .def_ro("sample", &StepReport::sample)
      .def_ro("relaxed", &StepReport::relaxed)
      .def_ro("iterations", &StepReport::iterations)
      .def_ro("capped", &StepReport::capped)
      .def_prop_ro("fallback", [](const StepReport& r) { return int(r.fallback); })
      .def_ro("limits", &StepReport::limits)
      .def_ro("contacts", &StepReport::contacts);
  nb::class_<Command>(m, "Command")
      // views of the controller's buffers, overwritten by its next step: copy what you keep
      .def_ro("torque", &Command::torque, nb::rv_policy::reference_internal)
      .def_ro("acceleration", &Command::acceleration, nb::rv_policy::reference_internal)
      .def_ro("contact_force", &Command::contact_force, nb::rv_policy::reference_internal)
      .def_ro("base", &Command::base)
      .def_ro("outputs", &Command::outputs, nb::rv_policy::reference_internal);

  nb::class_<AnalyticSettings>(m, "AnalyticSettings")
      .def(nb::init<>())
      .def_rw("eps", &AnalyticSettings::eps)
      .def_rw("floor", &AnalyticSettings::floor)
      .def_rw("robustness", &AnalyticSettings::robustness);
  auto analytic = nb::class_<AnalyticController>(m, "AnalyticController", "nested dynamically consistent null-space torques")
      .def(nb::init<int, std::vector<std::shared_ptr<TaskLevel>>, AnalyticSettings, std::shared_ptr<const BaseActuation>,
                    std::shared_ptr<const ContactSet>>(),
           "n"_a, "levels"_a, "settings"_a, "base"_a.none() = nb::none(), "contacts"_a.none() = nb::none())
      .def("assess_contacts", &AnalyticController::assess_contacts, "force"_a)
      .def("reset", &AnalyticController::reset);
  expose_step(analytic);

  nb::enum_<FinalLevel>(m, "FinalLevel").value("inertia", FinalLevel::inertia).value("euclidean", FinalLevel::euclidean);
  nb::class_<CascadeSettings>(m, "CascadeSettings")
      .def(nb::init<>())
      .def_rw("solver", &CascadeSettings::solver)
      .def_rw("final_level", &CascadeSettings::final_level)
      .def_rw("robustness", &CascadeSettings::robustness);
  auto cascade = nb::class_<CascadeController>(m, "CascadeController", "strict-priority cascade over the metric coordinates z = U x (A_a = U^T U; x = qdd_r when free floating) with the hierarchical solver")
      .def(nb::init<int, std::vector<std::shared_ptr<TaskLevel>>, std::vector<std::shared_ptr<JointLimit>>,
                    CascadeSettings, std::shared_ptr<const BaseActuation>, std::shared_ptr<const ContactSet>>(),
           "n"_a, "levels"_a, "limits"_a, "settings"_a, "base"_a.none() = nb::none(), "contacts"_a.none() = nb::none())
      .def("assess_contacts", &CascadeController::assess_contacts, "force"_a)
      .def("reset", &CascadeController::reset);
  expose_step(cascade);
}

}  // namespace qpwbc::bindings
