// The 1 kHz topics over DDS without Python: rcl publishers and subscriptions of
// sensor_msgs/JointState, created on an rclpy node (its rcl_node_t, from node.handle.pointer)
// and used from native threads that never take the GIL. Messages travel pre-serialised (CDR,
// cdr.hpp) both ways, so no rosidl message is built; a received JointState is decoded and
// validated here as arash_dynamics.ros_common.parse_joint_state validates it (names exactly
// phi, psi, d in any order; each present field three finite entries; required fields present).
//
// Thread rules: the entities are created and finalised on the caller's thread (the node's
// Python thread, before rclpy destroys the node); publish() and take() may be called from one
// other thread each (rmw publishers and subscriptions are thread-safe per entity).
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "realtime.hpp"

struct rcl_node_s;
struct rcl_context_s;
struct rcl_publisher_s;
struct rcl_subscription_s;
struct rcl_guard_condition_s;
struct rcl_wait_set_s;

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

// Decode a CDR (little-endian) sensor_msgs/JointState and validate it; false with the reason
// (parse_joint_state's wording) in `error`. allow_unnamed: a message without names (as CRTK
// clients send commands) has its entries in [phi, psi, d] order (out.named false).
bool decode_joint_state(const uint8_t* data, size_t size, unsigned required, JointStateFields& out, char* error,
                        size_t error_size, bool allow_unnamed = false);

// The QoS of the project's stream topics (ros_common.STREAM_QOS with a history of `depth`):
// KEEP_LAST, RELIABLE, VOLATILE. A control path's reader takes BEST_EFFORT (reliable = false;
// it matches a reliable writer): a reliable reader holds every later sample back until a lost
// one is repaired, which stalls the loop for a repair round trip (measured: 10 ms gaps), while
// for control only the newest sample matters.
struct StreamQos {
  size_t depth = 100;
  bool reliable = true;
};

using Histogram = rt::LatencyHistogram;

class Publisher {
 public:
  // Throws std::runtime_error naming the topic and rcl's reason.
  Publisher(uintptr_t node, const std::string& topic, StreamQos qos);
  ~Publisher();
  Publisher(const Publisher&) = delete;
  Publisher& operator=(const Publisher&) = delete;
  bool publish(const std::string& cdr);  // false: rcl refused (counted in errors())
  void close();                          // finalise now (idempotent); the node must still exist
  uint64_t published() const { return published_.load(std::memory_order_relaxed); }
  uint64_t errors() const { return errors_.load(std::memory_order_relaxed); }
  std::string topic() const;  // the fully qualified name ("" once closed)

 private:
  rcl_node_s* node_;
  rcl_publisher_s* publisher_;
  std::atomic<uint64_t> published_{0}, errors_{0};
};

class Subscription {
 public:
  Subscription(uintptr_t node, const std::string& topic, StreamQos qos);
  ~Subscription();
  Subscription(const Subscription&) = delete;
  Subscription& operator=(const Subscription&) = delete;
  // One message if there is one: its CDR in `buffer` (size in `size`), and its DDS times.
  bool take(std::vector<uint8_t>& buffer, size_t& size, int64_t& source_ns, int64_t& received_ns);
  void close();
  rcl_subscription_s* handle() { return subscription_; }
  uint64_t take_errors() const { return take_errors_.load(std::memory_order_relaxed); }

 private:
  rcl_node_s* node_;
  rcl_subscription_s* subscription_;
  std::atomic<uint64_t> take_errors_{0};
};

// A wait set over one subscription (optional) and a guard condition that wake() triggers.
class Waiter {
 public:
  // `second` (may be null): a second subscription in the same wait set.
  Waiter(uintptr_t context, Subscription* subscription, Subscription* second = nullptr);
  ~Waiter();
  Waiter(const Waiter&) = delete;
  Waiter& operator=(const Waiter&) = delete;
  // Blocks until a message may be ready, wake() was called or `timeout_s` passed; true if a
  // subscription is ready.
  bool wait(double timeout_s);
  void wake();  // any thread
  void close();

 private:
  Subscription* subscription_;
  Subscription* second_;
  rcl_guard_condition_s* guard_;
  rcl_wait_set_s* wait_set_;
};

}  // namespace arash::dds
