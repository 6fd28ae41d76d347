// The 1 kHz topics over DDS without Python: rcl publishers and subscriptions of
// sensor_msgs/JointState, created on an rclpy node (its rcl_node_t, from node.handle.pointer)
// and used from native threads that never take the GIL. Messages travel pre-serialised (CDR,
// cdr.hpp) both ways, so no rosidl message is built; a received JointState is decoded and
// validated (cdr_decode.hpp) as arash_dynamics.ros_common.parse_joint_state validates it.
//
// Thread rules: the entities are created and finalised on the caller's thread (the node's
// Python thread, before rclpy destroys the node); publish() and take() may be called from one
// other thread each (rmw publishers and subscriptions are thread-safe per entity).
#pragma once

#include <rcl/types.h>

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <string>

#include "protocol/cdr_decode.hpp"
#include "rt/realtime.hpp"

struct rcl_node_s;
struct rcl_context_s;
struct rcl_publisher_s;
struct rcl_subscription_s;
struct rcl_guard_condition_s;
struct rcl_wait_set_s;

namespace arash::dds {

// The largest serialised JointState a reader takes [bytes of CDR, encapsulation included]: one
// UDP datagram's worth (an RTPS message unfragmented), some 300 times a console's JointState
// (about 200 bytes with a short frame_id). A larger message is taken out of DDS and dropped
// unread, counted in Subscription::oversized(); its bytes are never copied.
constexpr size_t kMaxMessageBytes = 64 * 1024;
// What a reader's buffer holds before its first larger message (allocated at construction, off
// the real-time threads); it grows once per new largest size, up to kMaxMessageBytes.
constexpr size_t kInitialMessageBytes = 4096;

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

// The message type a Publisher writes (its CDR comes pre-serialised: protocol/cdr.hpp).
enum class MessageType : uint8_t { JointState = 0, WrenchStamped };

class Publisher {
 public:
  // Throws std::runtime_error naming the topic and rcl's reason.
  Publisher(uintptr_t node, const std::string& topic, StreamQos qos, MessageType type = MessageType::JointState);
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
  // Throws std::runtime_error naming the topic and rcl's reason (also when the first buffer
  // cannot be allocated).
  Subscription(uintptr_t node, const std::string& topic, StreamQos qos, size_t max_message_bytes = kMaxMessageBytes);
  ~Subscription();
  Subscription(const Subscription&) = delete;
  Subscription& operator=(const Subscription&) = delete;
  enum class Taken : uint8_t {
    None,       // nothing to take (or rcl failed: take_errors())
    Message,    // a view of its CDR in `data`, `size` (valid until the next take() or close(); one
                // thread takes), its DDS times in source_ns, received_ns
    Oversized,  // a message over max_message_bytes, taken out of DDS and dropped unread; its size
                // in `size`; counted in oversized()
  };
  Taken take(const uint8_t*& data, size_t& size, int64_t& source_ns, int64_t& received_ns);
  void close();
  rcl_subscription_s* handle() { return subscription_; }
  uint64_t take_errors() const { return take_errors_.load(std::memory_order_relaxed); }
  uint64_t oversized() const { return oversized_.load(std::memory_order_relaxed); }
  size_t capacity() const { return message_.buffer_capacity; }  // the buffer's size now [bytes]

  // The state of the buffer's allocator (rcutils): rmw grows the buffer with it
  // (rmw_serialized_message_resize), which refuses past `limit`.
  struct Growth {
    size_t limit = kMaxMessageBytes;
    bool refused = false;  // the last reallocation was past the limit
    size_t requested = 0;  // ... of this size [bytes]
  };

 private:
  rcl_node_s* node_;
  rcl_subscription_s* subscription_;
  Growth growth_;
  // Owned: initialised with the bounded allocator, grown by rmw in place of the old block
  // (realloc), finalised with it. Never a view of memory another owner frees.
  rcl_serialized_message_t message_;
  std::atomic<uint64_t> take_errors_{0}, oversized_{0};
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
