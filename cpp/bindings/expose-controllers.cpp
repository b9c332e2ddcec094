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
  nb::class_<Command>(m, "Command")
      .def_ro("base", &Command::base)
      // views of the controller's buffers, overwritten by its next step: copy what you keep (a view
      // and its copy cost about half of a copied conversion)
      .def_ro("torque", &Command::torque, nb::rv_policy::reference_internal)
      .def_ro("acceleration", &Command::acceleration, nb::rv_policy::reference_internal)
      .def_ro("contact_force", &Command::contact_force, nb::rv_policy::copy)
      .def_ro("contact_reports", &Command::contact_reports, nb::rv_policy::copy)
      // copies: a command's reports and times are read after the next step overwrote the core's
      .def_ro("levels", &Command::levels, nb::rv_policy::copy)
      .def_ro("times", &Command::times, nb::rv_policy::copy)
      .def_prop_ro("fallback", [](const Command& c) { return int(c.fallback); });

  nb::class_<AnalyticSettings>(m, "AnalyticSettings")
      .def(nb::init<>())
      .def_rw("eps", &AnalyticSettings::eps)
      .def_rw("floor", &AnalyticSettings::floor)
      .def_rw("robustness", &AnalyticSettings::robustness);
  nb::class_<AnalyticController>(m, "AnalyticController", "nested dynamically consistent null-space torques")
      .def(nb::init<int, std::vector<std::shared_ptr<TaskLevel>>, AnalyticSettings, std::shared_ptr<const BaseActuation>,
                    std::shared_ptr<const ContactSet>>(),
           "n"_a, "levels"_a, "settings"_a, "base"_a.none() = nb::none(), "contacts"_a.none() = nb::none())
      .def("solve", &AnalyticController::solve, "sample"_a, nb::rv_policy::reference_internal)
      .def("assess_contacts", &AnalyticController::assess_contacts, "force"_a)
      .def("reset", &AnalyticController::reset);

  nb::enum_<FinalLevel>(m, "FinalLevel").value("inertia", FinalLevel::inertia).value("euclidean", FinalLevel::euclidean);
  nb::class_<CascadeSettings>(m, "CascadeSettings")
      .def(nb::init<>())
      .def_rw("solver", &CascadeSettings::solver)
      .def_rw("final_level", &CascadeSettings::final_level)
      .def_rw("robustness", &CascadeSettings::robustness);
  nb::class_<CascadeController>(m, "CascadeController", "strict-priority cascade over the metric coordinates z = U x (A_a = U^T U; x = qdd_r when free floating) with the hierarchical solver")
      .def(nb::init<int, std::vector<std::shared_ptr<TaskLevel>>, std::vector<std::shared_ptr<JointLimit>>,
                    CascadeSettings, std::shared_ptr<const BaseActuation>, std::shared_ptr<const ContactSet>>(),
           "n"_a, "levels"_a, "limits"_a, "settings"_a, "base"_a.none() = nb::none(), "contacts"_a.none() = nb::none())
      .def("solve", &CascadeController::solve, "sample"_a, nb::rv_policy::reference_internal)
      .def("assess_contacts", &CascadeController::assess_contacts, "force"_a)
      .def_prop_ro("limit_reports", &CascadeController::limit_reports, nb::rv_policy::copy)
      .def_prop_ro("solution", &CascadeController::solution, nb::rv_policy::reference_internal)
      .def("reset", &CascadeController::reset);
}

}  // namespace qpwbc::bindings
