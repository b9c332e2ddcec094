// What a controller returns each step: torques, the accelerations they produce, and how each
// priority level fared.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>

#include "joint_limits.hpp"
#include "singularity_robust.hpp"

namespace qpwbc {

/// One level at one step. `rank` of `rows` directions controlled; `smallest` is the smallest kept
/// eigenvalue of L = J|p A*^-1 J|p^T (analytic) or QR pivot of the level's matrix in the null space
/// of the levels above, in the metric coordinates z = U qdd_r (cascade); `condition` the largest
/// over it; `ratio` is rho and `damping` lambda / sqrt(a) of singularity_robust.hpp (0 outside the
/// band), `status` the level's LevelMonitor verdict; `residual` is
/// || J qdd + drift - acc || achieved [task units/s^2]; `limited`: a hard bound cost the level
/// accuracy; `bounded`: the level's solve had to respect an active bound.
///
/// The analytic controller skips its eigendecomposition when a Cholesky bound proves every
/// eigenvalue is kept; `smallest` and `condition` are then NaN, and `decomposed` holds the
/// decomposed matrix (L_k, or its restriction to the level's range) for the caller to compute them.
struct LevelReport {
  std::string name;
  int rows = 0;
  int rank = 0;
  double smallest = 0.0;
  double condition = 0.0;
  double ratio = 1.0;
  double damping = 0.0;
  LevelStatus status = LevelStatus::ok;
  Eigen::MatrixXd decomposed;
  double residual = 0.0;
  bool limited = false;
  bool bounded = false;
};

/// Where a step's time went [us]: the free-floating reduction when this step made it (the state's
/// factorisation stage, RobotSample::free_floating), assembling the task and limit rows (the
/// reduction not included), the solver (the cascade's: its least-violation level, each task level,
/// the final level is the rest), each level, and the output with the reports.
struct StageTimes {
  double reduction = 0.0;
  double tasks = 0.0;
  double solver = 0.0;
  double least_violation = 0.0;
  std::vector<double> levels;
  double output = 0.0;
};

/// What a cascade step fell back on when its solver's point broke a hard row: nothing, the
/// least-violation point alone, or zero torque.
enum class Fallback { none, least_violation, zero_torque };

/// What the command asks of the base (base_actuation.hpp): the wrench w in the base frame
/// (force [N], torque [N m]; zero when free floating), the thrusts u (k) [N] with w = B u, and
/// whether a base bound (box axis or thrust) is active (within 1e-6 relative) or violated, by how much.
struct BaseCommand {
  Eigen::Matrix<double, 6, 1> wrench = Eigen::Matrix<double, 6, 1>::Zero();
  Eigen::VectorXd thrust;
  bool active = false;
  double violation = 0.0;
};

/// What a step reports besides its numbers: each level, where the time went (the state's own
/// stages as they stood when the step began, `sample`), what the cascade's solver did (the
/// least-violation level relaxed a bound, its active-set iterations, whether the cap stopped it,
/// what the step fell back on), one report per joint limit (cascade) and per unilateral contact.
/// The Python layer copies it once per step, so a command read later still has its own.
struct StepReport {
  std::vector<LevelReport> levels;
  StageTimes times;
  SampleTimes sample;
  bool relaxed = false;
  int iterations = 0;
  bool capped = false;
  Fallback fallback = Fallback::none;
  std::vector<LimitReport> limits;
  std::vector<LimitReport> contacts;
};

struct Command {
  Eigen::VectorXd torque;        ///< Gamma (n) [N m]
  Eigen::VectorXd acceleration;  ///< qdd (nv): A qdd + h = [base.wrench; torque] + J_c^T contact_force
  /// f (nc): each contact's force [N] (and torque about its frame origin [N m]), world axes (contacts.hpp)
  Eigen::VectorXd contact_force;
  BaseCommand base;
  StepReport report;
  /// (torque, acceleration, contact_force, base.wrench, base.thrust, base.active, base.violation)
  /// end to end, written by pack(): the one array the Python layer copies per step. Its size is
  /// fixed once the command is sized, so a view of it stays valid.
  Eigen::VectorXd outputs;

  void pack() {
    const Eigen::Index n = torque.size(), nv = acceleration.size(), nc = contact_force.size(), k = base.thrust.size();
    outputs.resize(n + nv + nc + 6 + k + 2);
    outputs.head(n) = torque;
    outputs.segment(n, nv) = acceleration;
    outputs.segment(n + nv, nc) = contact_force;
    outputs.segment<6>(n + nv + nc) = base.wrench;
    outputs.segment(n + nv + nc + 6, k) = base.thrust;
    outputs(n + nv + nc + 6 + k) = double(base.active);
    outputs(n + nv + nc + 7 + k) = base.violation;
  }
};

}  // namespace qpwbc
