#include "robot_sample.hpp"

#include <stdexcept>
#include <string>

namespace qpwbc {

RobotSample::RobotSample(int nq, int nv, int nframes)
    : q_(VectorXd::Zero(nq)), v_(VectorXd::Zero(nv)), dynamics_(nv), slot_of_frame_(nframes, -1) {
  com_.jacobian.resize(3, nv);
}

bool RobotSample::update(const ConstVectorRef& q, const ConstVectorRef& v, const ConstMatrixRef& inertia,
                         const ConstVectorRef& nonlinear) {
  q_ = q;
  v_ = v;
  for (int i = 0; i < used_slots_; ++i) slot_of_frame_[frame_of_slot_[i]] = -1;
  used_slots_ = 0;
  has_com_ = false;
  return dynamics_.update(inertia, nonlinear);
}

void RobotSample::set_frame(int frame_id, const ConstMatrixRef& jacobian, const ConstVectorRef& drift,
                            const ConstVectorRef& velocity, const ConstMatrixRef& rotation,
                            const ConstVectorRef& translation) {
  if (frame_id < 0 || frame_id >= int(slot_of_frame_.size()))
    throw std::out_of_range("frame id " + std::to_string(frame_id) + " is not a frame of this model");
  int slot = slot_of_frame_[frame_id];
  if (slot < 0) {
    slot = used_slots_++;
    if (slot == int(frames_.size())) {  // first time this many frames are used: grow once
      frames_.emplace_back();
      frames_.back().jacobian.resize(6, nv());
      frame_of_slot_.push_back(frame_id);
    }
    frame_of_slot_[slot] = frame_id;
    slot_of_frame_[frame_id] = slot;
  }
  FrameSample& frame = frames_[slot];
  frame.jacobian = jacobian;
  frame.drift = drift;
  frame.velocity = velocity;
  frame.rotation = rotation;
  frame.translation = translation;
}

void RobotSample::set_com(const ConstMatrixRef& jacobian, const ConstVectorRef& drift,
                          const ConstVectorRef& position) {
  com_.jacobian = jacobian;
  com_.drift = drift;
  com_.position = position;
  has_com_ = true;
}

bool RobotSample::has_frame(int frame_id) const {
  return frame_id >= 0 && frame_id < int(slot_of_frame_.size()) && slot_of_frame_[frame_id] >= 0;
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
