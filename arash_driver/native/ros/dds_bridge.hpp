// The driver's 1 kHz topics without Python (the separate arrangement's path): a publisher
// thread that takes the core's before_command sample ring and publishes measured_js (and, with
// an in-core controller, its servo_jf and setpoint_js), and a subscriber thread that takes
// servo_jf, validates it and puts it into the core's effort ring. Neither takes the GIL, so a
// stalled Python (GC, a slow callback) no longer delays the external controller's answer.
// The entities live on the driver's rclpy node (its rcl_node_t): remapping and namespaces are
// the node's, and `ros2 topic info` shows them as the node's own.
#pragma once

#include <atomic>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "driver/core.hpp"
#include "ros/dds.hpp"

namespace arash::core {

struct DriverDdsConfig {
  uintptr_t node = 0;     // rcl_node_t* (rclpy: node.handle.pointer)
  uintptr_t context = 0;  // rcl_context_t* (rclpy: node.context.handle.pointer)
  std::string measured_topic = "measured_js";
  std::string servo_topic = "servo_jf";
  std::string setpoint_topic = "setpoint_js";
  // The virtual eye (a core with a renderer): eye/tissue_wrench and eye/rendered_wrench
  // (geometry_msgs/WrenchStamped, frame eye_frame_id, at the tool tip), every rendered sample.
  bool publish_eye = false;
  std::string tissue_wrench_topic = "eye/tissue_wrench";
  std::string rendered_wrench_topic = "eye/rendered_wrench";
  std::string eye_frame_id = "base";
  std::string frame_id;
  size_t history = 1000;            // publishers' KEEP_LAST depth (STREAM_PUBLISHER_QOS)
  size_t servo_depth = 100;         // servo_jf subscription depth (STREAM_QOS)
  bool servo_reliable = false;      // servo_jf reader: BEST_EFFORT (dds.hpp, StreamQos)
  int sample_consumer = -1;         // the core's before_command sample ring
  bool subscribe_servo = true;      // false with an in-core controller
  bool publish_controller = false;  // the in-core controller's servo_jf and setpoint_js
  // SCHED_FIFO of the control path's threads: servo_jf in, the control stream, the peer (0:
  // normal). The publisher thread always runs at normal scheduling: after a stall it works
  // through a backlog of samples for every reader, and at real-time priority that holds off
  // the CPU's softirq thread, which the core's own sends then wait for (design/realtime.md).
  int priority = 0;
  // Dual-user training across processes: the peer console's measured_js (e.g.
  // "/trainee/measured_js"; "" = none), newest sample only, BEST_EFFORT, written into
  // `peer_mailbox` (the core couples its controller to it).
  std::string peer_topic;
  std::shared_ptr<PeerMailbox> peer_mailbox;
  // The external controller's own copy of measured_js (e.g. "control/measured_js"; "" = none):
  // a writer of its own in a thread of its own, fed by `control_consumer` (a before_command
  // ring). A DDS writer blocks while a new reader joins it (tens to hundreds of ms, Fast DDS);
  // readers join measured_js at any time (`ros2 topic echo`, a recorder), the control stream
  // has the controller alone.
  std::string control_topic;
  int control_consumer = -1;
};

class DriverDds {
 public:
  // Creates the entities (throws std::runtime_error naming the topic); start() runs the threads.
  DriverDds(Core& core, const DriverDdsConfig& config);
  ~DriverDds();
  DriverDds(const DriverDds&) = delete;
  DriverDds& operator=(const DriverDds&) = delete;
  void start();
  // Joins the threads and finalises the entities (idempotent): call before rclpy destroys the node.
  void close();

  uint64_t measured_published() const;
  uint64_t publish_errors() const;
  uint64_t servo_taken() const { return servo_taken_.load(std::memory_order_relaxed); }
  uint64_t servo_rejected() const { return servo_rejected_.load(std::memory_order_relaxed); }
  uint64_t effort_queue_full() const { return effort_queue_full_.load(std::memory_order_relaxed); }
  uint64_t peer_taken() const { return peer_taken_.load(std::memory_order_relaxed); }
  uint64_t peer_rejected() const { return peer_rejected_.load(std::memory_order_relaxed); }
  // Messages over dds::kMaxMessageBytes, dropped unread (each also counted rejected).
  uint64_t servo_oversized() const;
  uint64_t peer_oversized() const;
  // Well-formed peer states no console can be in (Core::peer_problem), kept out of the mailbox.
  uint64_t peer_implausible() const { return peer_implausible_.load(std::memory_order_relaxed); }
  // The peer's measured_js: DDS source -> received [us bins] (the transport's share of the
  // delay the coupling sees).
  const dds::Histogram& peer_delay() const { return peer_delay_; }
  // servo_jf: DDS source -> received [us bins]; measured_js: STATE received -> published.
  const dds::Histogram& servo_delay() const { return servo_delay_; }
  const dds::Histogram& measured_delay() const { return measured_delay_; }
  std::string thread_setup_refusals() const;

 private:
  void publish_loop();
  void servo_loop();
  void peer_loop();
  void control_loop();
  // A thread's loop over one of the core's sample rings: handle(records, count, buffer) per batch.
  template <typename Handle>
  void drain_ring(int ring, int priority, const char* name, Handle&& handle);

  Core& core_;
  DriverDdsConfig config_;
  std::unique_ptr<dds::Publisher> measured_, servo_out_, setpoint_out_, tissue_out_, rendered_out_;
  std::unique_ptr<dds::Subscription> servo_in_;
  std::unique_ptr<dds::Waiter> waiter_;
  std::unique_ptr<dds::Subscription> peer_in_;
  std::unique_ptr<dds::Waiter> peer_waiter_;
  std::unique_ptr<dds::Publisher> control_;
  std::thread publisher_thread_, subscriber_thread_, peer_thread_, control_thread_;
  std::atomic<bool> stop_{false};
  std::atomic<int> threads_set_up_{0};
  bool closed_ = false;
  uint64_t published_at_close_ = 0, errors_at_close_ = 0;
  uint64_t servo_oversized_at_close_ = 0, peer_oversized_at_close_ = 0;
  std::atomic<uint64_t> servo_taken_{0}, servo_rejected_{0}, effort_queue_full_{0};
  std::atomic<uint64_t> peer_taken_{0}, peer_rejected_{0}, peer_implausible_{0};
  dds::Histogram servo_delay_, measured_delay_, peer_delay_;
  // Names the thread (`ps -L`, top -H: "arash-dds-*") and sets its scheduling.
  void set_up_thread(int priority, const char* name);
  mutable std::mutex refusals_mutex_;
  std::string refusals_;
};

}  // namespace arash::core
