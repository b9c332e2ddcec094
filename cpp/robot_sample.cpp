#include "robot_sample.hpp"

#include <cmath>
#include <stdexcept>
#include <string>

#if defined(__AVX__)
#include <immintrin.h>
#endif

#include "stopwatch.hpp"

namespace qpwbc {

namespace {

/// Clears the upper halves of the vector registers before calling into the SSE2-compiled
/// pinocchio code: after AVX/AVX-512 code, legacy-SSE instructions otherwise pay a
/// state-transition penalty (measured: one Talos step 2x slower without it).
inline void enter_sse_code() {
#if defined(__AVX__)
  _mm256_zeroupper();
#endif
}

}  // namespace

RobotSample::RobotSample(std::shared_ptr<const RigidBodyModel> model)
    : kinematics_(model),
      q_(VectorXd::Zero(model->nq())),
      v_(VectorXd::Zero(model->nv())),
      nonlinear_(VectorXd::Zero(model->nv())),
      dynamics_(model->nv()),
      slot_of_frame_(model->nframes(), -1) {
  com_.jacobian.resize(3, nv());
}

bool RobotSample::update(const ConstVectorRef& q, const ConstVectorRef& v) {
  if (q.size() != q_.size() || v.size() != v_.size())
    throw std::invalid_argument("expected q of size " + std::to_string(q_.size()) + " and v of size " +
                                std::to_string(v_.size()) + ", got " + std::to_string(q.size()) + " and " +
                                std::to_string(v.size()));
  if (!q.allFinite() || !v.allFinite()) throw std::invalid_argument("q and v must be finite");
  if (std::abs(q.segment<4>(3).squaredNorm() - 1.0) > 2e-6)  // |norm - 1| > 1e-6
    throw std::invalid_argument("the base quaternion q[3:7] must have unit norm");
  q_ = q;
  v_ = v;
  for (int i = 0; i < used_slots_; ++i) slot_of_frame_[frame_of_slot_[i]] = -1;
  used_slots_ = 0;
  has_com_ = false;
  has_state_ = false;
  enter_sse_code();
  kinematics_.compute(q_.data(), v_.data());
  const KinematicsTimes& t = kinematics_.times();
  times_.crba = t.crba;
  times_.nle = t.nle;
  times_.kinematics = t.kinematics;
  Stopwatch watch;
  const int nv = this->nv();
  nonlinear_ = Eigen::Map<const VectorXd>(kinematics_.nonlinear(), nv);
  const bool ok = dynamics_.update(Eigen::Map<const MatrixXd>(kinematics_.inertia(), nv, nv));
  reduction_ = ok ? Reduction::stale : Reduction::failed;  // A_bb's factor is the reduction's first step
  times_.factorisation = watch.lap();
  times_.reduction = 0.0;
  has_state_ = true;
  return ok;
}

const FloatingBaseDynamics& RobotSample::free_floating() {
  require_state("free_floating");
  if (reduction_ == Reduction::stale) {
    Stopwatch watch;
    reduction_ = dynamics_.reduce_joints(nonlinear_) ? Reduction::made : Reduction::failed;
    times_.reduction = watch.lap();
  }
  if (reduction_ == Reduction::failed)
    throw std::runtime_error("the inertia A_bb or A* is not positive definite at this state");
  return dynamics_;
}

void RobotSample::require_state(const char* what) const {
  if (!has_state_) throw std::logic_error(std::string(what) + " before the first update()");
}

const FrameSample& RobotSample::sample_frame(int frame_id) {
  if (frame_id < 0 || frame_id >= nframes())
    throw std::out_of_range("frame id " + std::to_string(frame_id) + " is not a frame of this model");
  require_state("sample_frame");
  int slot = slot_of_frame_[frame_id];
  if (slot >= 0) return frames_[slot];
  slot = used_slots_++;
  if (slot == int(frames_.size())) {  // first time this many frames are used: grow once
    frames_.emplace_back();
    frames_.back().jacobian.resize(6, nv());
    frame_of_slot_.push_back(frame_id);
  }
  frame_of_slot_[slot] = frame_id;
  slot_of_frame_[frame_id] = slot;
  FrameSample& frame = frames_[slot];
  enter_sse_code();
  kinematics_.frame(frame_id, frame.jacobian.data(), frame.drift.data(), frame.velocity.data(),
                    frame.rotation.data(), frame.translation.data());
  return frame;
}

const ComSample& RobotSample::sample_com() {
  require_state("sample_com");
  if (!has_com_) {
    enter_sse_code();
    kinematics_.com(com_.jacobian.data(), com_.drift.data(), com_.position.data(), com_.momentum.data());
    has_com_ = true;
  }
  return com_;
}

bool RobotSample::has_frame(int frame_id) const {
  return frame_id >= 0 && frame_id < nframes() && slot_of_frame_[frame_id] >= 0;
}

const FrameSample& RobotSample::frame(int frame_id) const {
  if (!has_frame(frame_id)) throw std::out_of_range("frame " + std::to_string(frame_id) + " was not sampled");
  return frames_[slot_of_frame_[frame_id]];
}

const ComSample& RobotSample::com() const {
  if (!has_com_) throw std::out_of_range("the centre of mass was not sampled");
  return com_;
}

}  // namespace qpwbc
