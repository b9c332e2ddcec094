#include <nanobind/eigen/dense.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <optional>
#include <string>
#include <vector>

#include "expose.hpp"
#include "hierarchical_solver.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace qpwbc::bindings {

namespace {

// float64 (bool) C-contiguous arrays on the CPU, viewed without a copy; other dtypes or layouts
// are converted by NumPy first
using Matrix2 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Vector1 = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Mask1 = nb::ndarray<const bool, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

/// A level as Python holds it: the arrays stay referenced, the solver reads them in place.
struct PyLevel {
  std::optional<Matrix2> A;
  Vector1 b;
  bool identity = false;
  double band = 0.0;
};

struct PyBounds {
  Matrix2 G;
  Vector1 lo, hi;
  Mask1 relaxable;
};

Eigen::Map<const RowMatrixXd> matrix_view(const Matrix2& a) {
  return {a.data(), static_cast<Eigen::Index>(a.shape(0)), static_cast<Eigen::Index>(a.shape(1))};
}
Eigen::Map<const Eigen::VectorXd> vector_view(const Vector1& a) {
  return {a.data(), static_cast<Eigen::Index>(a.shape(0))};
}

PyLevel level_from(nb::handle item) {
  if (nb::isinstance<PyLevel>(item)) return nb::cast<PyLevel>(item);
  auto t = nb::cast<nb::tuple>(item);
  if (t.size() != 2 && t.size() != 3)
    throw nb::value_error("a level is a Level or a tuple (A, b) or (A, b, identity)");
  PyLevel level;
  level.identity = t.size() == 3 && nb::cast<bool>(t[2]);
  if (!t[0].is_none()) level.A = nb::cast<Matrix2>(t[0]);
  level.b = nb::cast<Vector1>(t[1]);
  return level;
}

}  // namespace

void expose_hierarchical_solver(nb::module_& m) {
  nb::class_<SolverSettings>(m, "SolverSettings", "Tolerances and limits of HierarchicalSolver")
      .def(nb::init<>())
      .def_rw("rank_eps", &SolverSettings::rank_eps, "QR pivots <= rank_eps |R_00| count as zero (a level's rank)")
      .def_rw("rank_floor", &SolverSettings::rank_floor,
              "pivots <= rank_floor * max row norm of A_k count as zero (a level in the span of higher ones)")
      .def_rw("rank_absolute", &SolverSettings::rank_absolute, "pivots <= rank_absolute count as zero (absolute)")
      .def_rw("feasibility_tol", &SolverSettings::feasibility_tol,
              "x_start violates a row when it leaves [lo, hi] by more than feasibility_tol (1 + |bound|)")
      .def_rw("dual_tol", &SolverSettings::dual_tol, "relative wrong-sign multiplier that drops a working row")
      .def_rw("dependence_eps", &SolverSettings::dependence_eps,
              "relative size of a row's part orthogonal to the working rows below which it is dependent")
      .def_rw("max_iterations", &SolverSettings::max_iterations, "active-set iterations over all levels of one call")
      .def_rw("warm_start", &SolverSettings::warm_start, "start each level from its working set of the previous call")
      .def_rw("unconstrained_chain", &SolverSettings::unconstrained_chain,
              "try the unconstrained chain from the first level whose least squares breaks a row")
      .def_rw("unconstrained_only", &SolverSettings::unconstrained_only,
              "stop with status `constrained` where a row would first have to be held or relaxed");

  nb::enum_<SolveStatus>(m, "SolveStatus")
      .value("ok", SolveStatus::ok)
      .value("capped", SolveStatus::capped)
      .value("constrained", SolveStatus::constrained);

  nb::class_<LevelSolution>(m, "LevelSolution", "What one level of one call did")
      .def_ro("rank", &LevelSolution::rank)
      .def_ro("sigma_min", &LevelSolution::sigma_min, "smallest kept |R_ii| of the level's rank-revealing QR")
      .def_ro("sigma_ratio", &LevelSolution::sigma_ratio, "sigma_min over the largest |R_ii|")
      .def_ro("available", &LevelSolution::available, "dimension left free by the levels above")
      .def_prop_ro("ratio", [](const LevelSolution& r) { return r.spectrum.ratio(); },
                   "rho = r / (||T||_F ||T^-1||_F), the level's distance from singularity (singularity_robust.hpp)")
      .def_ro("damping", &LevelSolution::damping, "lambda^2 of the level's damping (0 outside the band)")
      .def_ro("residual", &LevelSolution::residual, "||A x - b|| at the returned x (level 0: ||relaxation||)")
      .def_ro("active", &LevelSolution::active, "rows of G held at a bound by the final working set, ascending")
      .def_ro("iterations", &LevelSolution::iterations)
      .def_ro("limited", &LevelSolution::limited, "a bound made the level worse than its unconstrained least squares")
      .def_ro("capped", &LevelSolution::capped, "the iteration cap stopped the solver in this level")
      .def_ro("finished", &LevelSolution::finished, "the level reached its optimum")
      .def("__repr__", [](const LevelSolution& r) {
        return "LevelSolution(rank=" + std::to_string(r.rank) + ", residual=" + std::to_string(r.residual) +
               ", active=" + std::to_string(r.active.size()) + " rows, iterations=" + std::to_string(r.iterations) +
               (r.limited ? ", limited" : "") + (r.capped ? ", capped" : "") + (r.finished ? "" : ", unfinished") + ")";
      });

  nb::class_<Solution>(m, "Solution", "The result of one solve; overwritten by the solver's next call")
      .def_ro("x", &Solution::x, nb::rv_policy::reference_internal)
      .def_ro("status", &Solution::status)
      .def_ro("capped_level", &Solution::capped_level, "0 = least violation, k = the k-th level given, -1 = none")
      .def_ro("levels", &Solution::levels, "[0] least violation, [k] the k-th level given")
      .def_ro("relaxation", &Solution::relaxation, nb::rv_policy::reference_internal,
              "G x - clamp(G x, lo, hi) on relaxable rows, 0 elsewhere")
      .def_ro("iterations", &Solution::iterations)
      .def_prop_ro(
          "relaxed", [](const Solution& s) { return !s.levels.empty() && s.levels[0].limited; },
          "the least-violation level relaxed a bound (levels[0].limited, without copying the levels)");

  nb::class_<PyLevel>(m, "Level",
                      "min ||A x - b||^2; identity=True means A = I (A may be None); band > 0 damps the level in the "
                      "band of the singularity-robust inverse. The Level views its "
                      "(float64, C-contiguous) arrays: update them in place between solves; a plain "
                      "(A, b, identity) tuple is converted at every call instead")
      .def(
          "__init__",
          [](PyLevel* self, std::optional<Matrix2> A, Vector1 b, bool identity, double band) {
            if (!identity && !A) throw nb::value_error("Level: A is required unless identity=True");
            new (self) PyLevel{std::move(A), std::move(b), identity, band};
          },
          "A"_a.none(), "b"_a, "identity"_a = false, "band"_a = 0.0)
      .def_prop_ro("identity", [](const PyLevel& l) { return l.identity; });

  nb::class_<PyBounds>(m, "Bounds", "lo <= G x <= hi; relaxable rows may be violated (least violation)")
      .def(nb::init<Matrix2, Vector1, Vector1, Mask1>(), "G"_a, "lo"_a, "hi"_a, "relaxable"_a)
      .def_prop_ro("rows", [](const PyBounds& b) { return b.G.shape(0); });

  nb::class_<HierarchicalSolver>(m, "HierarchicalSolver",
                                 "Lexicographic least squares with inequalities: a primal active-set method level "
                                 "by level in the null space of the levels above")
      .def(nb::init<int, int, const SolverSettings&>(), "n"_a, "max_rows"_a = 0, "settings"_a = SolverSettings())
      .def(
          "solve",
          [](HierarchicalSolver& solver, nb::sequence levels, const PyBounds& bounds,
             nb::DRef<const Eigen::VectorXd> x_start) -> const Solution& {
            thread_local std::vector<PyLevel> held;
            thread_local std::vector<Level> views;
            held.clear();
            for (nb::handle item : levels) held.push_back(level_from(item));
            const int n = solver.n();
            const Eigen::Map<const RowMatrixXd> none(nullptr, 0, n);
            views.clear();
            views.reserve(held.size());
            for (const PyLevel& l : held)
              views.push_back(Level{l.A ? matrix_view(*l.A) : none, vector_view(l.b), l.identity, l.band});
            const auto G = bounds.G.shape(0) == 0 ? Eigen::Map<const RowMatrixXd>(nullptr, 0, n) : matrix_view(bounds.G);
            if (bounds.relaxable.shape(0) != bounds.lo.shape(0))
              throw nb::value_error("Bounds: relaxable needs one entry per row");
            const Eigen::Map<const Eigen::Array<bool, Eigen::Dynamic, 1>> relaxable(
                bounds.relaxable.data(), static_cast<Eigen::Index>(bounds.relaxable.shape(0)));
            const Bounds view{G, vector_view(bounds.lo), vector_view(bounds.hi), relaxable};
            nb::gil_scoped_release release;
            return solver.solve(views, view, x_start);
          },
          "levels"_a, "bounds"_a, "x_start"_a, nb::rv_policy::reference_internal,
          "Solve the hierarchy; the returned Solution lives in the solver until its next call")
      .def("reset", &HierarchicalSolver::reset, "Forget the working sets of the previous call")
      .def_prop_rw(
          "settings", [](HierarchicalSolver& s) -> SolverSettings& { return s.settings(); },
          [](HierarchicalSolver& s, const SolverSettings& v) { s.settings() = v; }, nb::rv_policy::reference_internal)
      .def_prop_ro("n", &HierarchicalSolver::n)
      .def_prop_ro("solution", &HierarchicalSolver::solution, nb::rv_policy::reference_internal);
}

}  // namespace qpwbc::bindings
