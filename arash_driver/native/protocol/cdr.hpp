// Serialisation of sensor_msgs/msg/JointState in ROS 2's CDR (little-endian, XCDR1, the
// encapsulation rmw_fastrtps and rosbag2 use): the core's 1 kHz streams are handed to rclpy's
// Publisher.publish(bytes) and to the bag writer pre-serialised, which costs a few
// microseconds here instead of a Python message per sample. test_native_core.py compares the
// bytes with rclpy.serialization.serialize_message.
#pragma once

#include <cstdint>
#include <cstring>
#include <string>

namespace arash::cdr {

class Writer {
 public:
  explicit Writer(std::string& out) : out_(out) {
    out_.clear();
    const uint8_t encapsulation[4] = {0x00, 0x01, 0x00, 0x00};  // CDR_LE
    out_.append(reinterpret_cast<const char*>(encapsulation), 4);
  }
  void align(size_t boundary) {
    const size_t offset = out_.size() - 4;  // alignment counts from after the encapsulation
    const size_t pad = (boundary - offset % boundary) % boundary;
    out_.append(pad, '\0');
  }
  void u32(uint32_t value) {
    align(4);
    char bytes[4];
    for (int i = 0; i < 4; ++i) bytes[i] = static_cast<char>((value >> (8 * i)) & 0xFF);
    out_.append(bytes, 4);
  }
  void i32(int32_t value) { u32(static_cast<uint32_t>(value)); }
  void f64(double value) {
    align(8);
    uint64_t bits;
    std::memcpy(&bits, &value, sizeof bits);
    char bytes[8];
    for (int i = 0; i < 8; ++i) bytes[i] = static_cast<char>((bits >> (8 * i)) & 0xFF);
    out_.append(bytes, 8);
  }
  void string(const char* text) {
    const size_t length = std::strlen(text);
    u32(static_cast<uint32_t>(length + 1));
    out_.append(text, length);
    out_.push_back('\0');
  }
  void doubles(const double* values, uint32_t count) {
    u32(count);
    for (uint32_t i = 0; i < count; ++i) f64(values[i]);
  }

 private:
  std::string& out_;
};

// builtin_interfaces/Time of a stamp [ns] (nanosec in [0, 1e9)).
inline void time(Writer& w, int64_t stamp_ns) {
  int64_t sec = stamp_ns / 1000000000;
  int64_t nanosec = stamp_ns % 1000000000;
  if (nanosec < 0) {
    nanosec += 1000000000;
    sec -= 1;
  }
  w.i32(static_cast<int32_t>(sec));
  w.u32(static_cast<uint32_t>(nanosec));
}

// geometry_msgs/WrenchStamped: force [N] and torque [N m] (null: zero) in frame_id.
inline void wrench_stamped(std::string& out, int64_t stamp_ns, const char* frame_id, const double* force,
                           const double* torque) {
  static const double kZero[3] = {0.0, 0.0, 0.0};
  Writer w(out);
  time(w, stamp_ns);
  w.string(frame_id);
  for (int i = 0; i < 3; ++i) w.f64((force ? force : kZero)[i]);
  for (int i = 0; i < 3; ++i) w.f64((torque ? torque : kZero)[i]);
}

// JointState with names [phi, psi, d]; a null array is an empty field.
inline void joint_state(std::string& out, int64_t stamp_ns, const char* frame_id, const double* position,
                        const double* velocity, const double* effort) {
  static const char* kNames[3] = {"phi", "psi", "d"};
  Writer w(out);
  time(w, stamp_ns);
  w.string(frame_id);
  w.u32(3);
  for (const char* name : kNames) w.string(name);
  w.doubles(position, position ? 3 : 0);
  w.doubles(velocity, velocity ? 3 : 0);
  w.doubles(effort, effort ? 3 : 0);
}

}  // namespace arash::cdr
