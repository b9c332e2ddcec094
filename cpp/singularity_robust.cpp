#include "singularity_robust.hpp"

#include <algorithm>
#include <cmath>

namespace qpwbc {

double LevelSpectrum::ratio() const {
  if (rank == 0) return 1.0;
  return std::sqrt(harmonic_mean() / mean());
}

double LevelSpectrum::damping(double band) const {
  if (rank == 0) return 0.0;
  return std::max(0.0, band * band * mean() - harmonic_mean());
}

LevelStatus LevelMonitor::update(const LevelSpectrum& spectrum, bool lost_direction) {
  const SingularityRobustness& settings = settings_;
  const double rho = spectrum.ratio();
  if (lost_direction) {
    status_ = LevelStatus::singular;
  } else if (rho < settings.band) {
    status_ = LevelStatus::near_singular;
  } else if (status_ != LevelStatus::ok && rho <= settings.band * (1.0 + settings.hysteresis)) {
    status_ = LevelStatus::near_singular;
  } else {
    status_ = LevelStatus::ok;
  }
  return status_;
}

}  // namespace qpwbc
