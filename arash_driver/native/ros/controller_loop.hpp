// The controller node's 1 kHz path without Python (the separate arrangement): one thread waits
// on measured_js (rcl, on the controller's rclpy node), steps the native controller (the same
// InCoreController the driver's core hosts in the combined arrangement) and publishes servo_jf
// and setpoint_js. Python only checks and forwards requests (mode, gains, trajectory, follow
// targets, the console's operating state) and drains the controller's reports; a Python stall
// no longer delays an answer.
#pragma once

#include <atomic>
#include <condition_variable>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "driver/core.hpp"
#include "ros/dds.hpp"
#include "rt/ring.hpp"

namespace arash::core {

struct ControllerLoopConfig {
  uintptr_t node = 0;     // rcl_node_t* (rclpy: node.handle.pointer)
  uintptr_t context = 0;  // rcl_context_t*
  std::string measured_topic = "measured_js";
  // The driver's control stream ("" = none): taken as well, whichever copy of a sample comes
  // first is used (a joining reader that blocks the public writer then delays nothing), and a
  // replay on measured_js alone still drives the controller.
  std::string control_topic;
  std::string servo_topic = "servo_jf";
  std::string setpoint_topic = "setpoint_js";
  size_t history = 1000;           // publishers' depth (STREAM_PUBLISHER_QOS)
  size_t measured_depth = 1;       // the newest sample only: a late controller drops the backlog
  bool measured_reliable = false;  // BEST_EFFORT: no wait for a repair (dds.hpp, StreamQos)
  // A sample stamped more than this after this host's clock on arrival [s] is from the future
  // (control::stamp_from_future): dropped, counted, reported, never the newest stamp.
  double future_tolerance = 0.005;
  // Lock-step: the stamps are the lock-step board's time, which runs ahead of the wall clock
  // whenever the loop is faster than real time: no stamp is judged "from the future" then.
  bool lockstep = false;
  rt::ThreadSetup thread{0, -1, false};
};

// What the loop computed for one sample (the controller log's row).
struct StepRecord {
  int64_t stamp_ns = 0;
  bool commanding = false;
  bool has_setpoint = false;
  uint8_t segment = 0;
  double effort[3] = {0, 0, 0};
  double setpoint_position[3] = {0, 0, 0};
  double setpoint_velocity[3] = {0, 0, 0};
};

class ControllerLoop {
 public:
  ControllerLoop(std::unique_ptr<InCoreController> controller, const ControllerLoopConfig& config);
  ~ControllerLoop();
  ControllerLoop(const ControllerLoop&) = delete;
  ControllerLoop& operator=(const ControllerLoop&) = delete;
  void start();
  void close();  // joins the thread, finalises the entities (before rclpy destroys the node)
  bool running() const { return running_.load(); }

  // Python side (any thread; the binding releases the GIL around call()).
  Reply call(RequestKind kind, const uint8_t* payload, size_t size, double timeout_s);
  bool submit_follow(const FollowRecord& record);
  void set_operating_state(OperatingState state) { op_state_.store(state); }
  bool pop_report(driver::LogRecord& record) { return reports_.pop(record); }
  // Per-sample records for a controller log (off unless enabled before start()).
  void keep_steps(bool enabled) { keep_steps_ = enabled; }
  bool pop_step(StepRecord& record) { return steps_.pop(record); }
  uint64_t steps_dropped() const { return steps_.dropped(); }

  uint64_t samples() const { return samples_.load(std::memory_order_relaxed); }
  uint64_t commands() const { return commands_.load(std::memory_order_relaxed); }
  uint64_t malformed() const { return malformed_.load(std::memory_order_relaxed); }  // oversized ones included
  uint64_t oversized() const;  // measured_js over dds::kMaxMessageBytes, dropped unread
  uint64_t duplicates() const { return duplicates_.load(std::memory_order_relaxed); }
  // Samples stamped from the future (dropped) and those older than the newest handled (dropped).
  uint64_t future_stamps() const { return future_stamps_.load(std::memory_order_relaxed); }
  uint64_t older() const { return older_.load(std::memory_order_relaxed); }
  uint64_t reports_dropped() const { return reports_.dropped(); }
  int64_t last_stamp_ns() const { return last_stamp_ns_.load(std::memory_order_relaxed); }
  bool commanding() const { return commanding_.load(std::memory_order_relaxed); }
  uint8_t segment() const { return segment_.load(std::memory_order_relaxed); }
  // measured_js: DDS source -> received; then received -> servo_jf published [us bins].
  const dds::Histogram& measured_delay() const { return measured_delay_; }
  const dds::Histogram& answer_time() const { return answer_time_; }
  std::string thread_setup_refusals() const;

 private:
  void loop();
  void handle_requests();
  void handle(const uint8_t* data, size_t size, int64_t received_ns);
  // A measured_js that is not a console's state: the controller stops, counted and reported.
  void refuse(const char* error);
  void report(driver::Level level, const char* key, const char* text);

  std::unique_ptr<InCoreController> controller_;
  ControllerLoopConfig config_;
  std::unique_ptr<dds::Subscription> measured_, control_;
  int64_t last_handled_stamp_ = 0;  // a sample's second copy (the other stream) is skipped
  std::atomic<uint64_t> duplicates_{0};
  std::atomic<uint64_t> future_stamps_{0}, older_{0};
  // Throttle of the future-stamp report (monotonic ns of the last one, and how many were not
  // reported since).
  int64_t future_report_ns_ = 0;
  uint64_t future_unreported_ = 0;
  std::unique_ptr<dds::Publisher> servo_, setpoint_;
  std::unique_ptr<dds::Waiter> waiter_;
  MpscRing<Request> requests_;
  MpscRing<FollowRecord> follows_;
  SpscRing<driver::LogRecord> reports_;
  SpscRing<StepRecord> steps_;
  bool keep_steps_ = false;
  std::mutex call_mutex_;  // one request in flight
  std::mutex reply_mutex_;
  std::condition_variable reply_ready_;
  Reply reply_;
  uint64_t next_request_id_ = 1;
  std::thread thread_;
  std::atomic<bool> running_{false}, stop_{false}, setup_done_{false};
  bool closed_ = false;
  mutable std::mutex refusals_mutex_;
  std::string refusals_;
  driver::Sample latest_;
  bool has_latest_ = false;
  std::atomic<OperatingState> op_state_{OperatingState::Disabled};
  std::atomic<uint64_t> samples_{0}, commands_{0}, malformed_{0};
  uint64_t oversized_at_close_ = 0;
  std::atomic<int64_t> last_stamp_ns_{0};
  std::atomic<bool> commanding_{false};
  std::atomic<uint8_t> segment_{0};
  dds::Histogram measured_delay_, answer_time_;
  std::string buffer_;
};

}  // namespace arash::core
