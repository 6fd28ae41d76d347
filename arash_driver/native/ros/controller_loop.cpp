#include "ros/controller_loop.hpp"

#include <pthread.h>

#include <chrono>
#include <cstdio>
#include <cstring>

#include "control/controller.hpp"
#include "protocol/cdr.hpp"
#include "rt/realtime.hpp"
#include "rt/text.hpp"

namespace arash::core {

ControllerLoop::ControllerLoop(std::unique_ptr<InCoreController> controller, const ControllerLoopConfig& config)
    : controller_(std::move(controller)),
      config_(config),
      requests_(64),
      follows_(256),
      reports_(1024),
      steps_(1 << 16) {
  measured_ = std::make_unique<dds::Subscription>(config.node, config.measured_topic,
                                                  dds::StreamQos{config.measured_depth, config.measured_reliable});
  servo_ = std::make_unique<dds::Publisher>(config.node, config.servo_topic, dds::StreamQos{config.history});
  setpoint_ = std::make_unique<dds::Publisher>(config.node, config.setpoint_topic, dds::StreamQos{config.history});
  if (!config.control_topic.empty())
    control_ = std::make_unique<dds::Subscription>(config.node, config.control_topic,
                                                   dds::StreamQos{config.measured_depth, config.measured_reliable});
  waiter_ = std::make_unique<dds::Waiter>(config.context, measured_.get(), control_.get());
  buffer_.reserve(512);
}

ControllerLoop::~ControllerLoop() { close(); }

void ControllerLoop::start() {
  if (closed_ || thread_.joinable()) return;
  stop_.store(false);
  running_.store(true);
  setup_done_.store(false);
  thread_ = std::thread([this] { loop(); });
  // Known when start() returns: what the thread set-up was refused.
  const int64_t give_up = rt::monotonic_ns() + 5000000000LL;
  while (!setup_done_.load() && rt::monotonic_ns() < give_up) rt::sleep_until_ns(rt::monotonic_ns() + 1000000);
}

void ControllerLoop::close() {
  if (closed_) return;
  stop_.store(true);
  if (waiter_) waiter_->wake();
  if (thread_.joinable()) thread_.join();
  running_.store(false);
  waiter_.reset();
  oversized_at_close_ = oversized();
  control_.reset();
  setpoint_.reset();
  servo_.reset();
  measured_.reset();
  closed_ = true;
  reply_ready_.notify_all();
}

uint64_t ControllerLoop::oversized() const {
  if (closed_ || !measured_) return oversized_at_close_;
  return measured_->oversized() + (control_ ? control_->oversized() : 0);
}

std::string ControllerLoop::thread_setup_refusals() const {
  std::lock_guard<std::mutex> lock(refusals_mutex_);
  return refusals_;
}

Reply ControllerLoop::call(RequestKind kind, const uint8_t* payload, size_t size, double timeout_s) {
  std::lock_guard<std::mutex> call_lock(call_mutex_);
  Reply reply;
  if (!running_.load()) {
    std::snprintf(reply.message, sizeof reply.message, "the controller loop is not running");
    return reply;
  }
  if (kind != RequestKind::Controller && kind != RequestKind::ControllerCheck) {
    std::snprintf(reply.message, sizeof reply.message, "the controller loop takes controller requests only");
    return reply;
  }
  Request request;
  if (!make_request(next_request_id_++, kind, payload, size, request, reply)) return reply;
  if (!requests_.push(request)) {
    std::snprintf(reply.message, sizeof reply.message, "the controller loop's request queue is full");
    return reply;
  }
  waiter_->wake();
  std::unique_lock<std::mutex> lock(reply_mutex_);
  const bool answered = reply_ready_.wait_for(lock, std::chrono::duration<double>(timeout_s),
                                              [&] { return reply_.id == request.id || !running_.load(); });
  if (answered && reply_.id == request.id) return reply_;
  std::snprintf(reply.message, sizeof reply.message, "the controller loop did not answer within %.1f s", timeout_s);
  return reply;
}

bool ControllerLoop::submit_follow(const FollowRecord& record) {
  const bool ok = follows_.push(record);
  if (ok && waiter_) waiter_->wake();
  return ok;
}

void ControllerLoop::report(driver::Level level, const char* key, const char* text) {
  driver::LogRecord record;
  record.mono_ns = rt::monotonic_ns();
  record.level = level;
  text::copy_truncated(record.key, sizeof record.key, key);
  text::copy_truncated(record.text, sizeof record.text, text);
  reports_.push(record);
}

void ControllerLoop::handle_requests() {
  Request request;
  while (requests_.pop(request)) {
    Reply reply;
    reply.id = request.id;
    reply.ok = controller_->apply(request, has_latest_ ? &latest_ : nullptr, reply.message, sizeof reply.message);
    {
      std::lock_guard<std::mutex> lock(reply_mutex_);
      reply_ = reply;
    }
    reply_ready_.notify_all();
  }
  FollowRecord follow;
  while (follows_.pop(follow)) controller_->follow(follow, has_latest_ ? latest_.stamp_ns : 0);
}

void ControllerLoop::refuse(const char* error) {
  const uint64_t count = malformed_.fetch_add(1, std::memory_order_relaxed) + 1;
  Request stop;
  stop.kind = RequestKind::Controller;
  control::Request value;
  value.kind = control::RequestKind::Stop;
  // The topic's own name, as the Python node words it (test_controller_node.py reads the log).
  const std::string& topic = config_.measured_topic;
  const char* name = topic.c_str() + (topic.rfind('/') == std::string::npos ? 0 : topic.rfind('/') + 1);
  std::snprintf(value.reason, sizeof value.reason, "malformed %s", name);
  text::make_valid_utf8(value.reason);
  std::memcpy(stop.payload, &value, sizeof value);
  char ignored[64];
  controller_->apply(stop, nullptr, ignored, sizeof ignored);
  char text[232];
  std::snprintf(text, sizeof text, "malformed %s (%llu so far): %s; not commanding", name,
                static_cast<unsigned long long>(count), error);
  report(driver::Level::Error, "bad_measured_js", text);
  commanding_.store(false, std::memory_order_relaxed);
}

void ControllerLoop::handle(const uint8_t* data, size_t size, int64_t received_ns) {
  dds::JointStateFields fields;
  char error[200];
  if (!dds::decode_joint_state(data, size, dds::kPosition | dds::kVelocity, fields, error, sizeof error)) {
    refuse(error);
    return;
  }
  // A stamp from the future is never a sample: as the newest stamp it would make every later
  // (true) sample look old and be dropped, silently, for as long as it stays ahead.
  constexpr int64_t kReportPeriodNs = 1000000000;
  if (!config_.lockstep) {
    const int64_t now = received_ns > 0 ? received_ns : rt::realtime_ns();
    if (control::stamp_from_future(fields.stamp_ns, now, config_.future_tolerance)) {
      const uint64_t count = future_stamps_.fetch_add(1, std::memory_order_relaxed) + 1;
      const int64_t mono = rt::monotonic_ns();
      if (future_report_ns_ != 0 && mono - future_report_ns_ < kReportPeriodNs) {
        ++future_unreported_;
        return;
      }
      char text[232];
      std::snprintf(text, sizeof text,
                    "measured_js stamped %.6g s after this host's clock (future_stamp_tolerance %.3g s): dropped, "
                    "never the newest stamp (%llu so far, %llu unreported)",
                    control::stamp_difference_s(fields.stamp_ns, now), config_.future_tolerance,
                    static_cast<unsigned long long>(count), static_cast<unsigned long long>(future_unreported_));
      report(driver::Level::Warn, "future_stamp", text);
      future_report_ns_ = mono;
      future_unreported_ = 0;
      return;
    }
  }
  if (has_latest_ && fields.stamp_ns == last_handled_stamp_) {
    duplicates_.fetch_add(1, std::memory_order_relaxed);  // the other stream's copy: done already
    return;
  }
  if (control_ && has_latest_ && fields.stamp_ns < last_handled_stamp_) {
    // Older than one handled: the other stream's late copy (normal), or a stale publisher.
    older_.fetch_add(1, std::memory_order_relaxed);
    return;
  }
  last_handled_stamp_ = fields.stamp_ns;
  driver::Sample sample;
  sample.stamp_ns = fields.stamp_ns;
  sample.tick_time_ns = fields.stamp_ns;  // the samples' own clock (as the Python node steps)
  std::memcpy(sample.position, fields.position, sizeof sample.position);
  std::memcpy(sample.velocity, fields.velocity, sizeof sample.velocity);
  sample.op_state = op_state_.load(std::memory_order_relaxed);
  latest_ = sample;
  has_latest_ = true;
  ControlOutput out;
  controller_->step(sample, out);
  if (out.commanding) {
    // Counted first, as the Python node counts: a command is never published uncounted.
    commands_.fetch_add(1, std::memory_order_relaxed);
    cdr::joint_state(buffer_, sample.stamp_ns, "", nullptr, nullptr, out.effort);
    servo_->publish(buffer_);
    if (received_ns > 0) answer_time_.add_ns(rt::realtime_ns() - received_ns);
    if (out.has_setpoint) {
      cdr::joint_state(buffer_, sample.stamp_ns, "", out.setpoint_position, out.setpoint_velocity, nullptr);
      setpoint_->publish(buffer_);
    }
  }
  if (keep_steps_) {
    StepRecord step;
    step.stamp_ns = sample.stamp_ns;
    step.commanding = out.commanding;
    step.has_setpoint = out.commanding && out.has_setpoint;
    step.segment = out.segment;
    std::memcpy(step.effort, out.effort, sizeof step.effort);
    std::memcpy(step.setpoint_position, out.setpoint_position, sizeof step.setpoint_position);
    std::memcpy(step.setpoint_velocity, out.setpoint_velocity, sizeof step.setpoint_velocity);
    steps_.push(step);
  }
  samples_.fetch_add(1, std::memory_order_relaxed);
  last_stamp_ns_.store(sample.stamp_ns, std::memory_order_relaxed);
  commanding_.store(out.commanding, std::memory_order_relaxed);
  segment_.store(out.segment, std::memory_order_relaxed);
}

void ControllerLoop::loop() {
  pthread_setname_np(pthread_self(), "arash-ctl-loop");  // for ps -L, top -H and the placement report
  {
    const std::string refused = rt::configure_this_thread(config_.thread);
    std::lock_guard<std::mutex> lock(refusals_mutex_);
    refusals_ = refused;
  }
  setup_done_.store(true);
  using Taken = dds::Subscription::Taken;
  while (!stop_.load()) {
    const bool ready = waiter_->wait(0.1);
    handle_requests();
    if (ready) {
      const uint8_t* data = nullptr;
      size_t size = 0;
      int64_t source_ns = 0, received_ns = 0;
      for (dds::Subscription* stream : {control_.get(), measured_.get()}) {
        Taken taken;
        while (stream != nullptr && !stop_.load() &&
               (taken = stream->take(data, size, source_ns, received_ns)) != Taken::None) {
          if (taken == Taken::Oversized) {
            char error[96];
            std::snprintf(error, sizeof error, "a message of %zu bytes, over the %zu-byte limit", size,
                          dds::kMaxMessageBytes);
            refuse(error);
            continue;
          }
          if (source_ns > 0 && received_ns > 0) measured_delay_.add_ns(received_ns - source_ns);
          handle(data, size, received_ns);
        }
      }
    }
    driver::LogRecord record;
    while (controller_->pop_report(record)) reports_.push(record);
  }
  running_.store(false);
  reply_ready_.notify_all();
}

}  // namespace arash::core
