#include "ros/dds.hpp"

#include <geometry_msgs/msg/wrench_stamped.h>
#include <rcl/error_handling.h>
#include <rcl/guard_condition.h>
#include <rcl/node.h>
#include <rcl/publisher.h>
#include <rcl/rcl.h>
#include <rcl/subscription.h>
#include <rcl/wait.h>
#include <rcutils/allocator.h>
#include <rmw/serialized_message.h>
#include <rosidl_runtime_c/message_type_support_struct.h>
#include <sensor_msgs/msg/joint_state.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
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

const rosidl_message_type_support_t* message_type(MessageType type) {
  return type == MessageType::WrenchStamped ? ROSIDL_GET_MSG_TYPE_SUPPORT(geometry_msgs, msg, WrenchStamped)
                                            : joint_state_type();
}

}  // namespace

// ------------------------------------------------------------------------------ Publisher
Publisher::Publisher(uintptr_t node, const std::string& topic, StreamQos qos, MessageType type)
    : node_(reinterpret_cast<rcl_node_t*>(node)),
      publisher_(new rcl_publisher_t(rcl_get_zero_initialized_publisher())) {
  if (node_ == nullptr || !rcl_node_is_valid(node_)) {
    delete publisher_;
    throw std::runtime_error("publisher " + topic + ": the node is not valid");
  }
  rcl_publisher_options_t options = rcl_publisher_get_default_options();
  options.qos = stream_profile(qos);
  if (rcl_publisher_init(publisher_, node_, message_type(type), topic.c_str(), &options) != RCL_RET_OK) {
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
namespace {

// The reader buffer's allocator: malloc/realloc/free (rcutils' default), but a growth past the
// Growth limit is refused (nullptr), so rmw's take fails with RMW_RET_BAD_ALLOC for that one
// message (Fast DDS has already taken it from the reader) and the buffer stays as it was.
void* growth_allocate(size_t size, void* state) {
  auto* growth = static_cast<Subscription::Growth*>(state);
  if (size > growth->limit) {
    growth->refused = true;
    growth->requested = size;
    return nullptr;
  }
  return std::malloc(size);
}
void growth_deallocate(void* pointer, void*) { std::free(pointer); }
void* growth_reallocate(void* pointer, size_t size, void* state) {
  auto* growth = static_cast<Subscription::Growth*>(state);
  if (size > growth->limit) {
    growth->refused = true;
    growth->requested = size;
    return nullptr;
  }
  return std::realloc(pointer, size);
}
void* growth_zero_allocate(size_t count, size_t size, void* state) {
  auto* growth = static_cast<Subscription::Growth*>(state);
  if (size != 0 && count > growth->limit / size) {
    growth->refused = true;
    growth->requested = count * size;
    return nullptr;
  }
  return std::calloc(count, size);
}

}  // namespace

Subscription::Subscription(uintptr_t node, const std::string& topic, StreamQos qos, size_t max_message_bytes)
    : node_(reinterpret_cast<rcl_node_t*>(node)),
      subscription_(new rcl_subscription_t(rcl_get_zero_initialized_subscription())),
      message_(rmw_get_zero_initialized_serialized_message()) {
  growth_.limit = max_message_bytes < 64 ? 64 : max_message_bytes;
  if (node_ == nullptr || !rcl_node_is_valid(node_)) {
    delete subscription_;
    throw std::runtime_error("subscription " + topic + ": the node is not valid");
  }
  rcutils_allocator_t allocator = rcutils_get_zero_initialized_allocator();
  allocator.allocate = growth_allocate;
  allocator.deallocate = growth_deallocate;
  allocator.reallocate = growth_reallocate;
  allocator.zero_allocate = growth_zero_allocate;
  allocator.state = &growth_;
  const size_t initial = kInitialMessageBytes < growth_.limit ? kInitialMessageBytes : growth_.limit;
  if (rmw_serialized_message_init(&message_, initial, &allocator) != RMW_RET_OK) {
    rcl_reset_error();
    delete subscription_;
    throw std::runtime_error("subscription " + topic + ": no memory for its buffer");
  }
  rcl_subscription_options_t options = rcl_subscription_get_default_options();
  options.qos = stream_profile(qos);
  if (rcl_subscription_init(subscription_, node_, joint_state_type(), topic.c_str(), &options) != RCL_RET_OK) {
    const std::string reason = rcl_reason();
    delete subscription_;
    if (rmw_serialized_message_fini(&message_) != RMW_RET_OK) rcl_reset_error();
    throw std::runtime_error("subscription " + topic + ": " + reason);
  }
}

Subscription::~Subscription() { close(); }

void Subscription::close() {
  if (subscription_ == nullptr) return;
  if (rcl_subscription_fini(subscription_, node_) != RCL_RET_OK) rcl_reset_error();
  delete subscription_;
  subscription_ = nullptr;
  if (rmw_serialized_message_fini(&message_) != RMW_RET_OK) rcl_reset_error();
}

Subscription::Taken Subscription::take(const uint8_t*& data, size_t& size, int64_t& source_ns, int64_t& received_ns) {
  if (subscription_ == nullptr) return Taken::None;
  message_.buffer_length = 0;
  growth_.refused = false;
  rmw_message_info_t info = rmw_get_zero_initialized_message_info();
  const rcl_ret_t rc = rcl_take_serialized_message(subscription_, &message_, &info, nullptr);
  if (rc == RCL_RET_SUBSCRIPTION_TAKE_FAILED) return Taken::None;
  if (rc != RCL_RET_OK) {
    rcl_reset_error();
    if (growth_.refused) {  // larger than the limit: taken out of DDS, dropped unread
      oversized_.fetch_add(1, std::memory_order_relaxed);
      data = nullptr;
      size = growth_.requested;
      return Taken::Oversized;
    }
    take_errors_.fetch_add(1, std::memory_order_relaxed);
    return Taken::None;
  }
  data = message_.buffer;
  size = message_.buffer_length;
  source_ns = info.source_timestamp;
  received_ns = info.received_timestamp;
  return Taken::Message;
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
  if (rcl_wait_set_init(wait_set_, subscriptions, 1, 0, 0, 0, 0, rcl_context, rcl_get_default_allocator()) !=
      RCL_RET_OK)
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
    if (s != nullptr && s->handle() != nullptr &&
        rcl_wait_set_add_subscription(wait_set_, s->handle(), nullptr) != RCL_RET_OK)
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
