// The native reader of a serialised sensor_msgs/JointState (CDR, XCDR1, either byte order) and
// its validation as arash_dynamics.ros_common.parse_joint_state validates it: names exactly phi,
// psi, d in any order; each present field three finite entries; required fields present. No
// rcl, no allocation, no exceptions: the 1 kHz readers (dds.cpp) call it per message, and the
// fuzz harness (native/fuzz/) builds it on its own.
//
// It reads every message as the platform's own reader does (rmw_fastrtps's Fast CDR, the rosidl
// C message and rclpy's str of it), so that the native path and the rclpy path give the same
// verdict on any bytes (test_native_fuzz.py checks it): a string is its declared bytes up to the
// first NUL among them (the terminating one, or an earlier one: a rosidl C string ends there; a
// length of 0 is the empty string; "phiU" of length 4 is "phiU", never "phi"), and may be any
// bytes (a name that is not phi, psi or d is refused whatever it holds). The encapsulations taken
// are CDR_BE and CDR_LE (what a ROS 2 writer sends); the others (PL_CDR, XCDR2), which Fast CDR
// also reads, are refused: the native reader takes less than rclpy's, never more.
#pragma once

#include <cstddef>
#include <cstdint>

namespace arash::dds {

// A decoded, validated JointState in [phi, psi, d] order.
struct JointStateFields {
  int64_t stamp_ns = 0;
  bool has_position = false, has_velocity = false, has_effort = false;
  double position[3] = {0, 0, 0};
  double velocity[3] = {0, 0, 0};
  double effort[3] = {0, 0, 0};
  bool named = true;  // false: no names (CRTK), the entries in [phi, psi, d] order
};

enum Field : unsigned { kPosition = 1u, kVelocity = 2u, kEffort = 4u };

// Decode a CDR sensor_msgs/JointState and validate it; false with the reason
// (parse_joint_state's wording) in `error`, always valid UTF-8 (a name's bytes are shown with
// each ill-formed sequence as U+FFFD, and a cut never splits a character). allow_unnamed: a
// message without names (as CRTK clients send commands) has its entries in [phi, psi, d] order
// (out.named false).
bool decode_joint_state(const uint8_t* data, size_t size, unsigned required, JointStateFields& out, char* error,
                        size_t error_size, bool allow_unnamed = false);

}  // namespace arash::dds
