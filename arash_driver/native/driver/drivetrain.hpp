// Drive-train conversions of console.md: encoder counts <-> joints, joint effort <-> DAC codes.
// The numbers come from config/console.yaml through Python; nothing here reads a file.
#pragma once

#include <cmath>
#include <cstdint>

#include "protocol/protocol.hpp"

namespace arash {

struct Calibration {
  double counts_per_motor_rev[3] = {2000, 2000, 2048};  // already multiplied by any encoder scale
  double joint_per_motor_rev[3] = {0, 0, 0};            // rad (phi, psi), m (d)
  double torque_constant[3] = {0, 0, 0};                // N m/A, motor side
  double full_scale_current[3] = {0, 0, 0};             // A at the full-scale code
  int32_t dac_full_scale_code = 32767;
};

class DriveTrain {
 public:
  DriveTrain() = default;
  explicit DriveTrain(const Calibration& cal) : cal_(cal) {
    constexpr double kTwoPi = 6.283185307179586;
    for (int i = 0; i < 3; ++i) {
      joint_per_count_[i] = cal.joint_per_motor_rev[i] / cal.counts_per_motor_rev[i];
      // motor torque = effort * joint_per_motor_rev / (2 pi); current = torque / k_t.
      const double motor_torque_per_effort = cal.joint_per_motor_rev[i] / kTwoPi;
      const double current_per_code = cal.full_scale_current[i] / cal.dac_full_scale_code;
      effort_per_code_[i] = current_per_code * cal.torque_constant[i] / motor_torque_per_effort;
    }
    dac_max_ = cal.dac_full_scale_code;
  }

  const Calibration& calibration() const { return cal_; }
  double joint_per_count(int axis) const { return joint_per_count_[axis]; }
  double effort_per_code(int axis) const { return effort_per_code_[axis]; }
  int32_t dac_max() const { return dac_max_; }
  // Joint effort at full-scale current: the DAC's saturation.
  double max_effort(int axis) const { return effort_per_code_[axis] * dac_max_; }

  double counts_to_joint(int axis, int32_t counts) const { return counts * joint_per_count_[axis]; }
  // What the encoder shows for a true joint position: floor of the motor side (console.md).
  int32_t joint_to_counts(int axis, double q) const {
    return static_cast<int32_t>(std::floor(q / joint_per_count_[axis]));
  }
  // Rounded half to even (std::nearbyint in the default mode, as numpy.rint) and
  // saturated to +-dac_full_scale_code.
  int32_t effort_to_dac(int axis, double effort) const {
    double code = std::nearbyint(effort / effort_per_code_[axis]);
    if (code > dac_max_) code = dac_max_;
    if (code < -dac_max_) code = -dac_max_;
    return static_cast<int32_t>(code);
  }
  // The effort a board applies for a code (-32768 applied as -32767).
  double dac_to_effort(int axis, int32_t code) const {
    const int32_t limit = dac_max_ < protocol::kDacMax ? dac_max_ : protocol::kDacMax;
    if (code > limit) code = limit;
    if (code < -limit) code = -limit;
    return code * effort_per_code_[axis];
  }

 private:
  Calibration cal_{};
  double joint_per_count_[3] = {0, 0, 0};
  double effort_per_code_[3] = {0, 0, 0};
  int32_t dac_max_ = 32767;
};

}  // namespace arash
