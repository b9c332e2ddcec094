// The singularity-robust inverse both controllers use, defined once (docs/theory.md, section 9).
//
// A level k with r controlled directions has, in the dynamically consistent metric, the r x r
// matrix  S = Q^T (J_k|p A*^-1 J_k|p^T) Q  (analytic: Q a basis of the level's range) or S = T^T T
// with T the triangular factor of the level's matrix A_k U^-1 Z in the cascade's metric
// coordinates z = U qdd_r (A* = U^T U; with an actuated base z = U_a x and A_a = U_a^T U_a, and
// A_a^-1 in place of A*^-1). The two are orthogonally similar: same eigenvalues s_i,
// the squared singular values of the level. From any triangular factor R of S (S = R^T R):
//
//   a = tr S / r = ||R||_F^2 / r                   the arithmetic mean of the s_i (scale)
//   h = r / tr S^-1 = r / ||R^-1||_F^2             their harmonic mean, s_min <= h <= r s_min
//   rho = sqrt(h / a) = r / (||R||_F ||R^-1||_F)   in (0, 1]: 1 iff every s_i is equal,
//                                                  -> 0 as the smallest singular value does
//
// The level is near-singular when rho < band, and its inverse S^-1 is then damped:
//
//   lambda^2 = max(0, band^2 a - h),    S^-1  ->  (S + lambda^2 I)^-1,
//
// i.e. damped least squares  min ||J_k|p qdd - e||^2 + lambda^2 ||qdd||_A*^2  in the level's
// range (Nakamura and Hanafusa; Chiaverini's damping that grows as sigma_min crosses a band).
// lambda^2 is a continuous function of the state (rho and a are), zero outside the band (the
// exact inverse: nothing changes away from singularities) and band^2 a at a singularity, so each
// direction's gain sigma_i / (s_i + lambda^2) stays below sqrt(2 r) / (band sqrt(a)). Both
// controllers compute rho from their own factor: no eigendecomposition on the hot path, and the
// same number in both metrics.
#pragma once

#include <optional>

namespace qpwbc {

struct SingularityRobustness {
  /// rho below which a level is damped (and reported near-singular)
  double band = 1e-2;
  /// a near-singular level is reported ok again only once rho > band (1 + hysteresis)
  double hysteresis = 0.25;

  /// These settings with a level's own band, where it has one.
  SingularityRobustness for_level(const std::optional<double>& level_band) const {
    SingularityRobustness settings = *this;
    if (level_band) settings.band = *level_band;
    return settings;
  }
};

/// What the damping needs to know of a level: the traces of S and S^-1 over its r kept directions.
struct LevelSpectrum {
  int rank = 0;
  double trace = 0.0;          ///< tr S = ||R||_F^2
  double inverse_trace = 0.0;  ///< tr S^-1 = ||R^-1||_F^2

  double mean() const { return trace / rank; }                  ///< a
  double harmonic_mean() const { return rank / inverse_trace; } ///< h
  double ratio() const;                                         ///< rho
  /// lambda^2 = max(0, band^2 a - h)
  double damping(double band) const;
};

enum class LevelStatus { ok, near_singular, singular };

/// One level's singularity settings and its status over successive steps: singular when it lost a
/// direction it could control (rank below min(rows, free dimensions)), near-singular while
/// rho < band, ok again once rho > band (1 + hysteresis): the report does not chatter at the band's edge.
class LevelMonitor {
 public:
  LevelMonitor() = default;
  explicit LevelMonitor(const SingularityRobustness& settings) : settings_(settings) {}

  double band() const { return settings_.band; }
  LevelStatus update(const LevelSpectrum& spectrum, bool lost_direction);
  LevelStatus status() const { return status_; }
  void reset() { status_ = LevelStatus::ok; }

 private:
  SingularityRobustness settings_;
  LevelStatus status_ = LevelStatus::ok;
};

}  // namespace qpwbc
