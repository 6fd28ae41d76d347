#include "dds.hpp"

#include <rcl/error_handling.h>
#include <rcl/guard_condition.h>
#include <rcl/node.h>
#include <rcl/publisher.h>
#include <rcl/rcl.h>
#include <rcl/subscription.h>
#include <rcl/wait.h>
#include <rcutils/types/uint8_array.h>
#include <rosidl_runtime_c/message_type_support_struct.h>
#include <sensor_msgs/msg/joint_state.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <stdexcept>

namespace arash::dds {
namespace {

std::string rcl_reason() {
  std::string text = rcl_get_error_string().str;
  rcl_reset_error();
  return text;
}

rmw_qos_profile_t stream_profile(StreamQos qos) {
  rmw_qos_profile_t profile = rmw_qos_profile_default;
  profile.history = RMW_QOS_POLICY_HISTORY_KEEP_LAST;
  profile.depth = qos.depth;
  profile.reliability = qos.reliable ? RMW_QOS_POLICY_RELIABILITY_RELIABLE : RMW_QOS_POLICY_RELIABILITY_BEST_EFFORT;
  profile.durability = RMW_QOS_POLICY_DURABILITY_VOLATILE;
  return profile;
}

const rosidl_message_type_support_t* joint_state_type() {
  return ROSIDL_GET_MSG_TYPE_SUPPORT(sensor_msgs, msg, JointState);
}

// Little-endian CDR reader; alignment counts from after the 4-byte encapsulation.
class Reader {
 public:
  Reader(const uint8_t* data, size_t size) : data_(data), size_(size) {}
  bool align(size_t boundary) {
    const size_t offset = at_ - 4;
    at_ += (boundary - offset % boundary) % boundary;
    return at_ <= size_;
  }
  bool u32(uint32_t& value) {
    if (!align(4) || at_ + 4 > size_) return false;
    value = 0;
    for (int i = 0; i < 4; ++i) value |= static_cast<uint32_t>(data_[at_ + i]) << (8 * i);
    at_ += 4;
    return true;
  }
  bool f64(double& value) {
    if (!align(8) || at_ + 8 > size_) return false;
    uint64_t bits = 0;
    for (int i = 0; i < 8; ++i) bits |= static_cast<uint64_t>(data_[at_ + i]) << (8 * i);
    std::memcpy(&value, &bits, sizeof value);
    at_ += 8;
    return true;
  }
  // A string's bytes (without the terminating NUL) as a view.
  bool string(const char*& text, size_t& length) {
    uint32_t with_nul = 0;
    if (!u32(with_nul) || with_nul == 0 || at_ + with_nul > size_) return false;
    text = reinterpret_cast<const char*>(data_ + at_);
    length = with_nul - 1;
    at_ += with_nul;
    return true;
  }
  bool skip_encapsulation() {
    if (size_ < 4 || data_[0] != 0x00 || data_[1] != 0x01) return false;  // CDR_LE only
    at_ = 4;
    return true;
  }

 private:
  const uint8_t* data_;
  size_t size_;
  size_t at_ = 0;
};

constexpr const char* kJoints[3] = {"phi", "psi", "d"};

void format_values(const double* values, uint32_t count, char* out, size_t size) {
  size_t used = static_cast<size_t>(std::snprintf(out, size, "["));
  for (uint32_t i = 0; i < count && used < size; ++i)
    used += static_cast<size_t>(std::snprintf(out + used, size - used, "%s%.6g", i ? ", " : "", values[i]));
  if (used < size) std::snprintf(out + used, size - used, "]");
}

}  // namespace

bool decode_joint_state(const uint8_t* data, size_t size, unsigned required, JointStateFields& out, char* error,
                        size_t error_size, bool allow_unnamed) {
  Reader reader(data, size);
  auto malformed = [&](const char* what) {
    std::snprintf(error, error_size, "undecodable JointState (%s)", what);
    return false;
  };
  if (!reader.skip_encapsulation()) return malformed("not little-endian CDR");
  uint32_t sec = 0, nanosec = 0;
  if (!reader.u32(sec) || !reader.u32(nanosec)) return malformed("stamp");
  out.stamp_ns = static_cast<int64_t>(static_cast<int32_t>(sec)) * 1000000000LL + nanosec;
  const char* text = nullptr;
  size_t length = 0;
  if (!reader.string(text, length)) return malformed("frame_id");
  uint32_t names = 0;
  if (!reader.u32(names) || names > 64) return malformed("name");
  int order[3] = {-1, -1, -1};  // order[joint] = index of that joint's entries
  bool names_ok = names == 3;
  char listed[160];
  size_t used = static_cast<size_t>(std::snprintf(listed, sizeof listed, "["));
  for (uint32_t i = 0; i < names; ++i) {
    if (!reader.string(text, length)) return malformed("name");
    if (used < sizeof listed)
      used += static_cast<size_t>(std::snprintf(listed + used, sizeof listed - used, "%s'%.*s'", i ? ", " : "",
                                                static_cast<int>(length), text));
    int joint = -1;
    for (int j = 0; j < 3; ++j)
      if (length == std::strlen(kJoints[j]) && std::memcmp(text, kJoints[j], length) == 0) joint = j;
    if (joint < 0 || order[joint] >= 0) {
      names_ok = false;
    } else {
      order[joint] = static_cast<int>(i);
    }
  }
  if (used < sizeof listed) std::snprintf(listed + used, sizeof listed - used, "]");
  out.named = names != 0;
  if (names == 0 && allow_unnamed) {
    names_ok = true;
    for (int j = 0; j < 3; ++j) order[j] = j;
  }
  if (!names_ok) {
    std::snprintf(error, error_size, "names must be ['phi', 'psi', 'd'], got %s", listed);
    return false;
  }
  struct Target {
    const char* name;
    unsigned flag;
    double* values;
    bool* present;
  } targets[3] = {{"position", kPosition, out.position, &out.has_position},
                  {"velocity", kVelocity, out.velocity, &out.has_velocity},
                  {"effort", kEffort, out.effort, &out.has_effort}};
  for (const Target& target : targets) {
    uint32_t count = 0;
    if (!reader.u32(count) || count > 64) return malformed(target.name);
    double values[64];
    for (uint32_t i = 0; i < count; ++i)
      if (!reader.f64(values[i])) return malformed(target.name);
    *target.present = false;
    if (count == 0) {
      if (required & target.flag) {
        std::snprintf(error, error_size, "%s is required and empty", target.name);
        return false;
      }
      continue;
    }
    if (count != 3) {
      std::snprintf(error, error_size, "%s has %u entries, expected 3", target.name, count);
      return false;
    }
    double ordered[3];
    for (int j = 0; j < 3; ++j) ordered[j] = values[order[j]];
    for (int j = 0; j < 3; ++j) {
      if (!std::isfinite(ordered[j])) {
        char shown[96];
        format_values(ordered, 3, shown, sizeof shown);
        std::snprintf(error, error_size, "%s has a non-finite entry: %s", target.name, shown);
        return false;
      }
    }
    std::memcpy(target.values, ordered, sizeof ordered);
    *target.present = true;
  }
  return true;
}

// ------------------------------------------------------------------------------ Publisher
Publisher::Publisher(uintptr_t node, const std::string& topic, StreamQos qos)
    : node_(reinterpret_cast<rcl_node_t*>(node)), publisher_(new rcl_publisher_t(rcl_get_zero_initialized_publisher())) {
  if (node_ == nullptr || !rcl_node_is_valid(node_)) {
    delete publisher_;
    throw std::runtime_error("publisher " + topic + ": the node is not valid");
  }
  rcl_publisher_options_t options = rcl_publisher_get_default_options();
  options.qos = stream_profile(qos);
  if (rcl_publisher_init(publisher_, node_, joint_state_type(), topic.c_str(), &options) != RCL_RET_OK) {
    delete publisher_;
    throw std::runtime_error("publisher " + topic + ": " + rcl_reason());
  }
}

Publisher::~Publisher() { close(); }

void Publisher::close() {
  if (publisher_ == nullptr) return;
  if (rcl_publisher_fini(publisher_, node_) != RCL_RET_OK) rcl_reset_error();
  delete publisher_;
  publisher_ = nullptr;
}

std::string Publisher::topic() const {
  if (publisher_ == nullptr) return "";
  const char* name = rcl_publisher_get_topic_name(publisher_);
  return name == nullptr ? "" : name;
}

bool Publisher::publish(const std::string& cdr) {
  rcl_serialized_message_t message = rmw_get_zero_initialized_serialized_message();
  // A view of the caller's bytes: rmw only reads them.
  message.buffer = reinterpret_cast<uint8_t*>(const_cast<char*>(cdr.data()));
  message.buffer_length = cdr.size();
  message.buffer_capacity = cdr.size();
  message.allocator = rcutils_get_default_allocator();
  if (publisher_ == nullptr || rcl_publish_serialized_message(publisher_, &message, nullptr) != RCL_RET_OK) {
    rcl_reset_error();
    errors_.fetch_add(1, std::memory_order_relaxed);
    return false;
  }
  published_.fetch_add(1, std::memory_order_relaxed);
  return true;
}

// ------------------------------------------------------------------------------ Subscription
Subscription::Subscription(uintptr_t node, const std::string& topic, StreamQos qos)
    : node_(reinterpret_cast<rcl_node_t*>(node)),
      subscription_(new rcl_subscription_t(rcl_get_zero_initialized_subscription())) {
  if (node_ == nullptr || !rcl_node_is_valid(node_)) {
    delete subscription_;
    throw std::runtime_error("subscription " + topic + ": the node is not valid");
  }
  rcl_subscription_options_t options = rcl_subscription_get_default_options();
  options.qos = stream_profile(qos);
  if (rcl_subscription_init(subscription_, node_, joint_state_type(), topic.c_str(), &options) != RCL_RET_OK) {
    delete subscription_;
    throw std::runtime_error("subscription " + topic + ": " + rcl_reason());
  }
}

Subscription::~Subscription() { close(); }

void Subscription::close() {
  if (subscription_ == nullptr) return;
  if (rcl_subscription_fini(subscription_, node_) != RCL_RET_OK) rcl_reset_error();
  delete subscription_;
  subscription_ = nullptr;
}

bool Subscription::take(std::vector<uint8_t>& buffer, size_t& size, int64_t& source_ns, int64_t& received_ns) {
  if (subscription_ == nullptr) return false;
  if (buffer.size() < 1024) buffer.resize(1024);
  rcl_serialized_message_t message = rmw_get_zero_initialized_serialized_message();
  message.buffer = buffer.data();
  message.buffer_length = 0;
  message.buffer_capacity = buffer.size();
  // rmw grows a too-small buffer with this allocator; then the bytes are copied back below.
  message.allocator = rcutils_get_default_allocator();
  rmw_message_info_t info = rmw_get_zero_initialized_message_info();
  const rcl_ret_t rc = rcl_take_serialized_message(subscription_, &message, &info, nullptr);
  if (rc == RCL_RET_SUBSCRIPTION_TAKE_FAILED) {
    if (message.buffer != buffer.data()) message.allocator.deallocate(message.buffer, message.allocator.state);
    return false;
  }
  if (rc != RCL_RET_OK) {
    rcl_reset_error();
    take_errors_.fetch_add(1, std::memory_order_relaxed);
    if (message.buffer != buffer.data()) message.allocator.deallocate(message.buffer, message.allocator.state);
    return false;
  }
  if (message.buffer != buffer.data()) {  // grown by rmw: keep the larger buffer from now on
    std::vector<uint8_t> larger(message.buffer, message.buffer + message.buffer_length);
    larger.resize(message.buffer_capacity);
    message.allocator.deallocate(message.buffer, message.allocator.state);
    buffer.swap(larger);
  }
  size = message.buffer_length;
  source_ns = info.source_timestamp;
  received_ns = info.received_timestamp;
  return true;
}

// ------------------------------------------------------------------------------ Waiter
Waiter::Waiter(uintptr_t context, Subscription* subscription, Subscription* second)
    : subscription_(subscription),
      second_(second),
      guard_(new rcl_guard_condition_t(rcl_get_zero_initialized_guard_condition())),
      wait_set_(new rcl_wait_set_t(rcl_get_zero_initialized_wait_set())) {
  auto* rcl_context = reinterpret_cast<rcl_context_t*>(context);
  auto fail = [&](const std::string& what) {
    const std::string reason = rcl_reason();
    close();
    throw std::runtime_error(what + ": " + reason);
  };
  if (rcl_context == nullptr) {
    delete guard_;
    delete wait_set_;
    guard_ = nullptr;
    wait_set_ = nullptr;
    throw std::runtime_error("wait set: no rcl context");
  }
  if (rcl_guard_condition_init(guard_, rcl_context, rcl_guard_condition_get_default_options()) != RCL_RET_OK)
    fail("guard condition");
  const size_t subscriptions = (subscription_ != nullptr ? 1 : 0) + (second_ != nullptr ? 1 : 0);
  if (rcl_wait_set_init(wait_set_, subscriptions, 1, 0, 0, 0, 0, rcl_context,
                        rcl_get_default_allocator()) != RCL_RET_OK)
    fail("wait set");
}

Waiter::~Waiter() { close(); }

void Waiter::close() {
  if (wait_set_ != nullptr) {
    if (rcl_wait_set_is_valid(wait_set_) && rcl_wait_set_fini(wait_set_) != RCL_RET_OK) rcl_reset_error();
    delete wait_set_;
    wait_set_ = nullptr;
  }
  if (guard_ != nullptr) {
    if (rcl_guard_condition_fini(guard_) != RCL_RET_OK) rcl_reset_error();
    delete guard_;
    guard_ = nullptr;
  }
}

bool Waiter::wait(double timeout_s) {
  if (wait_set_ == nullptr) return false;
  if (rcl_wait_set_clear(wait_set_) != RCL_RET_OK) {
    rcl_reset_error();
    return false;
  }
  for (Subscription* s : {subscription_, second_})
    if (s != nullptr && s->handle() != nullptr && rcl_wait_set_add_subscription(wait_set_, s->handle(), nullptr) != RCL_RET_OK)
      rcl_reset_error();
  if (rcl_wait_set_add_guard_condition(wait_set_, guard_, nullptr) != RCL_RET_OK) rcl_reset_error();
  const rcl_ret_t rc = rcl_wait(wait_set_, static_cast<int64_t>(timeout_s * 1e9));
  if (rc == RCL_RET_TIMEOUT) return false;
  if (rc != RCL_RET_OK) {
    rcl_reset_error();
    return false;
  }
  for (size_t i = 0; i < wait_set_->size_of_subscriptions; ++i)
    if (wait_set_->subscriptions[i] != nullptr) return true;
  return false;
}

void Waiter::wake() {
  if (guard_ != nullptr && rcl_trigger_guard_condition(guard_) != RCL_RET_OK) rcl_reset_error();
}

}  // namespace arash::dds
