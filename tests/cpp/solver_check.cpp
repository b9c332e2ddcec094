// A stand-alone check of the compiled solver, built by tests/test_hierarchical_solver.py with the
// system compiler: counts heap allocations inside repeated solves (operator new and malloc are
// wrapped at link time: -Wl,--wrap=malloc,...) and times solves without the Python binding.
//
//   solver_check [steps]   prints: "allocations <count over the timed solves>" and timing lines
#include <Eigen/Cholesky>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <new>
#include <random>
#include <vector>

#include "hierarchical_solver.hpp"

static long g_allocations = 0;
static bool g_counting = false;

extern "C" {
void* __real_malloc(std::size_t size);
void* __wrap_malloc(std::size_t size) {
  if (g_counting) ++g_allocations;
  return __real_malloc(size);
}
void* __real_calloc(std::size_t n, std::size_t size);
void* __wrap_calloc(std::size_t n, std::size_t size) {
  if (g_counting) ++g_allocations;
  return __real_calloc(n, size);
}
void* __real_realloc(void* p, std::size_t size);
void* __wrap_realloc(void* p, std::size_t size) {
  if (g_counting) ++g_allocations;
  return __real_realloc(p, size);
}
int __real_posix_memalign(void** p, std::size_t alignment, std::size_t size);
int __wrap_posix_memalign(void** p, std::size_t alignment, std::size_t size) {
  if (g_counting) ++g_allocations;
  return __real_posix_memalign(p, alignment, size);
}
}

void* operator new(std::size_t size) {
  if (g_counting) ++g_allocations;
  if (void* p = __real_malloc(size ? size : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

using namespace qpwbc;

int main(int argc, char** argv) {
  const int steps = argc > 1 ? std::atoi(argv[1]) : 2000;
  const int n = 32;
  std::mt19937 gen(7);
  std::normal_distribution<double> normal;
  auto random = [&](int r, int c) {
    RowMatrixXd M(r, c);
    for (int i = 0; i < r; ++i)
      for (int j = 0; j < c; ++j) M(i, j) = normal(gen);
    return M;
  };
  // inertia-like SPD matrix, torque rows, joint-acceleration rows (two identity sets)
  RowMatrixXd B = random(n, n);
  Eigen::MatrixXd M = B.transpose() * B / n + Eigen::MatrixXd::Identity(n, n);
  Eigen::VectorXd h = 5.0 * Eigen::VectorXd::NullaryExpr(n, [&]() { return normal(gen); });
  Eigen::VectorXd x_start = -M.llt().solve(h);
  const int m = 3 * n;
  RowMatrixXd G(m, n);
  Eigen::VectorXd lo(m), hi(m);
  Eigen::Array<bool, Eigen::Dynamic, 1> relaxable(m);
  for (int i = 0; i < n; ++i) {
    const double norm = M.row(i).norm(), tau = std::abs(h[i]) + 50.0;
    G.row(i) = M.row(i) / norm;
    lo[i] = (-tau - h[i]) / norm;
    hi[i] = (tau - h[i]) / norm;
    relaxable[i] = false;
  }
  G.bottomRows(2 * n).setZero();
  for (int i = 0; i < n; ++i) {
    G(n + i, i) = G(2 * n + i, i) = 1.0;
    lo[n + i] = x_start[i] - 1.0;
    hi[n + i] = x_start[i] + 1.0;
    lo[2 * n + i] = x_start[i] - 20.0;
    hi[2 * n + i] = x_start[i] + 20.0;
    relaxable[n + i] = relaxable[2 * n + i] = true;
  }
  RowMatrixXd A1 = random(6, n), A2 = random(3, n), A3 = random(3, n);
  Eigen::MatrixXd U = M.llt().matrixU();
  RowMatrixXd Ur = U;
  Eigen::VectorXd b1 = A1 * x_start + 2.0 * Eigen::VectorXd::Random(6), b2 = A2 * x_start + Eigen::VectorXd::Random(3),
                  b3 = A3 * x_start + Eigen::VectorXd::Random(3), bp = x_start + 0.5 * Eigen::VectorXd::Random(n),
                  bg = Ur * x_start;
  const RowMatrixXd none(0, n);
  std::vector<Level> levels{{A1, b1, false}, {A2, b2, false}, {A3, b3, false}, {none, bp, true}, {Ur, bg, false}};
  const Bounds bounds{G, lo, hi, relaxable};
  HierarchicalSolver solver(n, m);
  // three scenarios of the same shape: no bound active; three joints' bounds tight (active sets,
  // warm starts, zero-multiplier rows); x_start outside two relaxable bounds (least violation)
  const Eigen::VectorXd lo_free = lo, hi_free = hi;
  for (int scenario = 0; scenario < 3; ++scenario) {
    lo = lo_free;
    hi = hi_free;
    if (scenario >= 1)
      for (int i = 0; i < 3; ++i) {
        lo[n + i] = x_start[i] - 0.01;
        hi[n + i] = x_start[i] + 0.01;
      }
    if (scenario == 2) {
      lo[2 * n + 3] = x_start[3] + 0.5;
      lo[2 * n + 4] = x_start[4] + 80.0;  // beyond what the torque rows allow
      hi[2 * n + 4] = x_start[4] + 90.0;
    }
    for (int warm = 0; warm < 2; ++warm) {
      solver.settings().warm_start = warm == 1;
      solver.solve(levels, bounds, x_start);  // the first call with this shape may size workspaces
      solver.solve(levels, bounds, x_start);
      std::vector<double> times;
      times.reserve(steps);
      g_counting = true;
      long iterations = 0;
      for (int s = 0; s < steps; ++s) {
        b1[s % 6] += 1e-4 * ((s % 3) - 1.0);
        bp[s % n] += 1e-3 * ((s % 5) - 2.0);
        const auto tick = std::chrono::steady_clock::now();
        const Solution& sol = solver.solve(levels, bounds, x_start);
        const auto tock = std::chrono::steady_clock::now();
        iterations += sol.iterations;
        times.push_back(std::chrono::duration<double, std::micro>(tock - tick).count());
      }
      g_counting = false;
      std::sort(times.begin(), times.end());
      int active = 0;
      for (const auto& level : solver.solution().levels) active += static_cast<int>(level.active.size());
      std::printf("scenario %d %s: median %.2f us, p99 %.2f us, iterations %.2f, active rows %d, relaxed %.3g\n",
                  scenario, warm ? "warm" : "cold", times[times.size() / 2], times[times.size() * 99 / 100],
                  double(iterations) / steps, active, solver.solution().relaxation.norm());
    }
  }
  std::printf("allocations %ld\n", g_allocations);
  return 0;
}
