#include "ros/dds_bridge.hpp"

#include <pthread.h>

#include <cstdio>
#include <cstring>
#include <vector>

#include "protocol/cdr.hpp"
#include "rt/realtime.hpp"

namespace arash::core {

DriverDds::DriverDds(Core& core, const DriverDdsConfig& config) : core_(core), config_(config) {
  const dds::StreamQos history{config.history};
  measured_ = std::make_unique<dds::Publisher>(config.node, config.measured_topic, history);
  if (config.publish_controller) {
    servo_out_ = std::make_unique<dds::Publisher>(config.node, config.servo_topic, history);
    setpoint_out_ = std::make_unique<dds::Publisher>(config.node, config.setpoint_topic, history);
  }
  if (config.publish_eye) {
    tissue_out_ = std::make_unique<dds::Publisher>(config.node, config.tissue_wrench_topic, history,
                                                   dds::MessageType::WrenchStamped);
    rendered_out_ = std::make_unique<dds::Publisher>(config.node, config.rendered_wrench_topic, history,
                                                     dds::MessageType::WrenchStamped);
  }
  if (config.subscribe_servo) {
    servo_in_ = std::make_unique<dds::Subscription>(config.node, config.servo_topic,
                                                    dds::StreamQos{config.servo_depth, config.servo_reliable});
    waiter_ = std::make_unique<dds::Waiter>(config.context, servo_in_.get());
  }
  if (!config.control_topic.empty()) {
    if (config.control_consumer < 0)
      throw std::runtime_error("control_topic " + config.control_topic + " needs a sample ring");
    control_ = std::make_unique<dds::Publisher>(config.node, config.control_topic, dds::StreamQos{100});
  }
  if (!config.peer_topic.empty()) {
    if (!config.peer_mailbox) throw std::runtime_error("peer_topic " + config.peer_topic + " needs a peer_mailbox");
    // Only the newest state counts for the coupling: depth 1, no wait for a repair.
    peer_in_ = std::make_unique<dds::Subscription>(config.node, config.peer_topic, dds::StreamQos{1, false});
    peer_waiter_ = std::make_unique<dds::Waiter>(config.context, peer_in_.get());
  }
}

DriverDds::~DriverDds() { close(); }

void DriverDds::start() {
  if (closed_ || publisher_thread_.joinable()) return;
  stop_.store(false);
  const int threads = 1 + (servo_in_ ? 1 : 0) + (peer_in_ ? 1 : 0) + (control_ ? 1 : 0);
  publisher_thread_ = std::thread([this] { publish_loop(); });
  if (servo_in_) subscriber_thread_ = std::thread([this] { servo_loop(); });
  if (peer_in_) peer_thread_ = std::thread([this] { peer_loop(); });
  if (control_) control_thread_ = std::thread([this] { control_loop(); });
  // Known when start() returns: what the threads' set-up was refused.
  const int64_t give_up = rt::monotonic_ns() + 5000000000LL;
  while (threads_set_up_.load() < threads && rt::monotonic_ns() < give_up)
    rt::sleep_until_ns(rt::monotonic_ns() + 1000000);
}

void DriverDds::close() {
  if (closed_) return;
  stop_.store(true);
  if (waiter_) waiter_->wake();
  if (peer_waiter_) peer_waiter_->wake();
  if (publisher_thread_.joinable()) publisher_thread_.join();
  if (subscriber_thread_.joinable()) subscriber_thread_.join();
  if (peer_thread_.joinable()) peer_thread_.join();
  if (control_thread_.joinable()) control_thread_.join();
  control_.reset();
  peer_waiter_.reset();
  if (peer_in_) peer_oversized_at_close_ = peer_in_->oversized();
  peer_in_.reset();
  published_at_close_ = measured_published();
  errors_at_close_ = publish_errors();
  waiter_.reset();
  if (servo_in_) servo_oversized_at_close_ = servo_in_->oversized();
  servo_in_.reset();
  setpoint_out_.reset();
  servo_out_.reset();
  rendered_out_.reset();
  tissue_out_.reset();
  measured_.reset();
  closed_ = true;
}

uint64_t DriverDds::servo_oversized() const { return servo_in_ ? servo_in_->oversized() : servo_oversized_at_close_; }

uint64_t DriverDds::peer_oversized() const { return peer_in_ ? peer_in_->oversized() : peer_oversized_at_close_; }

uint64_t DriverDds::measured_published() const { return measured_ ? measured_->published() : published_at_close_; }

uint64_t DriverDds::publish_errors() const {
  if (closed_) return errors_at_close_;
  return (measured_ ? measured_->errors() : 0) + (servo_out_ ? servo_out_->errors() : 0) +
         (setpoint_out_ ? setpoint_out_->errors() : 0) + (tissue_out_ ? tissue_out_->errors() : 0) +
         (rendered_out_ ? rendered_out_->errors() : 0);
}

void DriverDds::set_up_thread(int priority, const char* name) {
  pthread_setname_np(pthread_self(), name);
  const std::string refused = rt::configure_this_thread(rt::ThreadSetup{priority, -1, false});
  if (!refused.empty()) {
    std::lock_guard<std::mutex> lock(refusals_mutex_);
    refusals_ = refused;
  }
  threads_set_up_.fetch_add(1);
}

std::string DriverDds::thread_setup_refusals() const {
  std::lock_guard<std::mutex> lock(refusals_mutex_);
  return refusals_;
}

template <typename Handle>
void DriverDds::drain_ring(int ring, int priority, const char* name, Handle&& handle) {
  set_up_thread(priority, name);
  constexpr size_t kBatch = 64;
  std::vector<SampleRecord> records(kBatch);
  std::string buffer;
  buffer.reserve(512);
  while (true) {
    const size_t count = core_.take_samples(ring, records.data(), kBatch, 0.05);
    if (count == 0) {
      if (stop_.load()) return;
      continue;
    }
    handle(records.data(), count, buffer);
  }
}

void DriverDds::publish_loop() {
  const char* frame = config_.frame_id.c_str();
  drain_ring(
      config_.sample_consumer, 0, "arash-dds-pub",
      [this, frame](const SampleRecord* records, size_t count, std::string& buffer) {
        for (size_t i = 0; i < count; ++i) {
          const SampleRecord& r = records[i];
          cdr::joint_state(buffer, r.sample.stamp_ns, frame, r.sample.position, r.sample.velocity, r.sample.effort);
          measured_->publish(buffer);
          measured_delay_.add_ns(rt::realtime_ns() - r.sample.receive_ns);
          if (servo_out_ && r.control.commanding) {
            cdr::joint_state(buffer, r.sample.stamp_ns, "", nullptr, nullptr, r.control.effort);
            servo_out_->publish(buffer);
            if (r.control.has_setpoint) {
              cdr::joint_state(buffer, r.sample.stamp_ns, "", r.control.setpoint_position, r.control.setpoint_velocity,
                               r.control.coupled ? r.control.coupling_effort : nullptr);
              setpoint_out_->publish(buffer);
            }
          }
          if (tissue_out_ && r.eye.rendered) {
            const char* eye_frame = config_.eye_frame_id.c_str();
            cdr::wrench_stamped(buffer, r.sample.stamp_ns, eye_frame, r.eye.tissue_force, nullptr);
            tissue_out_->publish(buffer);
            cdr::wrench_stamped(buffer, r.sample.stamp_ns, eye_frame, r.eye.rendered_force, nullptr);
            rendered_out_->publish(buffer);
          }
        }
      });
}

void DriverDds::servo_loop() {
  set_up_thread(config_.priority, "arash-dds-servo");
  using Taken = dds::Subscription::Taken;
  while (!stop_.load()) {
    if (!waiter_->wait(0.1)) continue;
    const uint8_t* data = nullptr;
    size_t size = 0;
    int64_t source_ns = 0, received_ns = 0;
    Taken taken;
    while (!stop_.load() && (taken = servo_in_->take(data, size, source_ns, received_ns)) != Taken::None) {
      dds::JointStateFields fields;
      EffortRecord record;
      bool valid = false;
      if (taken == Taken::Oversized) {
        // A malformed servo_jf like any other: rejected, counted, zero current (its stamp is
        // unknown: it was never read).
        std::snprintf(record.error, sizeof record.error, "servo_jf of %zu bytes is over the %zu-byte limit", size,
                      dds::kMaxMessageBytes);
      } else {
        servo_taken_.fetch_add(1, std::memory_order_relaxed);
        if (source_ns > 0 && received_ns > 0) servo_delay_.add_ns(received_ns - source_ns);
        valid = dds::decode_joint_state(data, size, dds::kEffort, fields, record.error, sizeof record.error,
                                        /*allow_unnamed=*/true);
      }
      if (!valid) {
        servo_rejected_.fetch_add(1, std::memory_order_relaxed);
        for (double& value : record.effort) value = 0.0;
      } else {
        std::memcpy(record.effort, fields.effort, sizeof record.effort);
      }
      record.by_arrival = !fields.named;  // a CRTK client's effort: no names
      record.stamp_ns = fields.stamp_ns;
      if (!core_.submit_effort(record)) effort_queue_full_.fetch_add(1, std::memory_order_relaxed);
    }
  }
}

void DriverDds::peer_loop() {
  set_up_thread(config_.priority, "arash-dds-peer");
  using Taken = dds::Subscription::Taken;
  char error[96];
  while (!stop_.load()) {
    if (!peer_waiter_->wait(0.1)) continue;
    const uint8_t* data = nullptr;
    size_t size = 0;
    int64_t source_ns = 0, received_ns = 0;
    Taken taken;
    while (!stop_.load() && (taken = peer_in_->take(data, size, source_ns, received_ns)) != Taken::None) {
      if (taken == Taken::Oversized) {
        peer_rejected_.fetch_add(1, std::memory_order_relaxed);  // not a console's state: ignored
        continue;
      }
      peer_taken_.fetch_add(1, std::memory_order_relaxed);
      if (source_ns > 0 && received_ns > 0) peer_delay_.add_ns(received_ns - source_ns);
      dds::JointStateFields fields;
      if (!dds::decode_joint_state(data, size, dds::kPosition | dds::kVelocity, fields, error, sizeof error)) {
        peer_rejected_.fetch_add(1, std::memory_order_relaxed);  // not a console's state: ignored
        continue;
      }
      PeerState state;
      state.stamp_ns = fields.stamp_ns;
      std::memcpy(state.position, fields.position, sizeof state.position);
      std::memcpy(state.velocity, fields.velocity, sizeof state.velocity);
      // The controller's own rule, aged against this host's clock: a state no console can be in
      // (non-finite, beyond the rated speed, stamped in the future) never replaces a valid one in
      // the mailbox (the controller checks again against its sample, and reports).
      if (core_.peer_problem(state, rt::realtime_ns()) != nullptr) {
        peer_implausible_.fetch_add(1, std::memory_order_relaxed);
        continue;
      }
      config_.peer_mailbox->write(state);
    }
  }
}

void DriverDds::control_loop() {
  const char* frame = config_.frame_id.c_str();
  drain_ring(config_.control_consumer, config_.priority, "arash-dds-ctl",
             [this, frame](const SampleRecord* records, size_t count, std::string& buffer) {
               // Only the newest counts for control: a backlog (this thread was late) is skipped.
               const SampleRecord& r = records[count - 1];
               cdr::joint_state(buffer, r.sample.stamp_ns, frame, r.sample.position, r.sample.velocity,
                                r.sample.effort);
               control_->publish(buffer);
             });
}

}  // namespace arash::core
