// The console's real-time core: one thread that owns the board's UDP socket and the whole
// 1 kHz path (receive, decode, track, filter, safety, the in-core controller, encode, send)
// and never takes the Python GIL. Python talks to it only through rings (ring.hpp):
//   out: samples (one record per valid STATE, with the COMMAND that answered it and the
//        controller's output; one ring per consumer: publisher, recorder, ...), events (log
//        lines, operating-state changes, controller reports), replies;
//   in:  requests (enable, disable, reset_fault, lifecycle, controller changes), external
//        efforts (servo_jf), follow targets.
// Python may stall for as long as a ring holds (seconds); the core keeps answering every STATE.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "driver/driver.hpp"
#include "rt/realtime.hpp"
#include "rt/ring.hpp"
#include "rt/seqlock_text.hpp"
#include "rt/unique_fd.hpp"

namespace arash::core {

struct CoreConfig {
  driver::DriverConfig driver;
  std::string board_host = "127.0.0.1";  // numeric IPv4 (Python resolves names)
  int board_port = 7701;
  std::string local_host = "127.0.0.1";  // the interface that reaches the board
  int local_port = 0;                    // 0: any
  rt::ThreadSetup thread;                // SCHED_FIFO priority, CPU, mlock of the loop thread
  double lockstep_wait = 0.5;            // s (wall): wait for a commanding external controller
  double housekeeping_period = 0.02;     // s: hello and link-loss checks
  size_t event_capacity = 4096;
  // An answer slower than this (STATE in to COMMAND out, the core's own time) is traced with
  // its phases (SlowAnswer); the first slow_answer_capacity of a run are kept.
  double slow_answer_threshold = 0.0005;  // s
  size_t slow_answer_capacity = 4096;
};

// A request from Python; the reply says whether it was done and why not.
enum class RequestKind : uint8_t {
  Enable = 0,
  Disable,
  ResetFault,
  Activate,
  Deactivate,
  Stop,
  Controller,       // payload: a control::Request, applied between samples
  ControllerCheck,  // payload: a control::Request, checked (not applied)
};

struct Request {
  uint64_t id = 0;
  RequestKind kind = RequestKind::Enable;
  // Controller requests carry their value in `payload` (an opaque, trivially copyable blob
  // interpreted by the in-core controller adapter).
  alignas(8) uint8_t payload[1536] = {0};
};

struct Reply {
  uint64_t id = 0;
  bool ok = false;
  char message[240] = {0};
};

// Fills `request` (id, kind, payload) for Core::call and ControllerLoop::call; false, with the
// reason in `reply`, when the payload does not fit.
bool make_request(uint64_t id, RequestKind kind, const uint8_t* payload, size_t size, Request& request, Reply& reply);

struct EffortRecord {
  int64_t stamp_ns = 0;
  double effort[3] = {0, 0, 0};
  char error[96] = {0};     // non-empty: the message was rejected (reason)
  bool by_arrival = false;  // a CRTK effort (no names, the client's stamp): taken by arrival
};

struct FollowRecord {
  double position[3] = {0, 0, 0};
  double velocity[3] = {0, 0, 0};
};

// What the in-core controller produced for a sample (all false/zero without one).
struct ControlOutput {
  bool commanding = false;
  double effort[3] = {0, 0, 0};  // requested (before the driver's safety path)
  bool has_setpoint = false;
  double setpoint_position[3] = {0, 0, 0};
  double setpoint_velocity[3] = {0, 0, 0};
  double setpoint_acceleration[3] = {0, 0, 0};
  uint8_t segment = 0;
  uint8_t mode = 0;
  // Couple mode (dual-user training): the authority in force, the weighted coupling term
  // inside `effort` (setpoint_js carries it as its effort), the age of the peer state used [s]
  // (-1: none).
  bool coupled = false;
  double authority = 1.0;
  double coupling_effort[3] = {0, 0, 0};
  double peer_age = -1.0;
  uint64_t peer_rejected = 0;  // peer states the controller refused so far (control::peer_problem)
};

// The newest measured state of one console, for the other console's coupling: one writer (that
// console's core thread, or the DDS thread that receives it from another process), any number
// of readers; a seqlock of atomics, so neither side ever waits or allocates.
struct PeerState {
  int64_t stamp_ns = 0;  // the sample's time (driver::Sample::stamp_ns, ROS time)
  double position[3] = {0, 0, 0};
  double velocity[3] = {0, 0, 0};
};

class PeerMailbox {
 public:
  void write(const PeerState& state) noexcept;
  // The newest state and its version (it grows with every write); 0, `state` untouched, when
  // none was written yet or a write is in progress (the reader tries again at its next sample:
  // it never waits for the writer).
  uint64_t read(PeerState& state) const noexcept;
  // Test hook: a write that never ends (the state of a writer preempted in the middle).
  void write_open_for_test(const PeerState& state) noexcept;

 private:
  uint64_t store(const PeerState& state) noexcept;  // the fields, under an odd sequence; returns the even start
  std::atomic<uint64_t> sequence_{0};               // odd while a write is in progress
  std::atomic<int64_t> stamp_ns_{0};
  std::atomic<double> values_[6] = {};
};

// The virtual eye's rendering for a sample (docs/eye.md, "Rendering in the core"): SI units,
// base frame, at the tool tip; all false/zero without a renderer.
struct EyeRecord {
  bool rendered = false;                 // the renderer ran for this sample
  bool clipped = false;                  // the rendered force's norm reached render.force_clip
  double tissue_force[3] = {0, 0, 0};    // N: what the retina puts on the tool, unscaled
  double rendered_force[3] = {0, 0, 0};  // N: clip(force_gain tissue + fixtures)
  double effort[3] = {0, 0, 0};          // N m, N m, N: J_v^T rendered_force, added before the safety path
};

// The virtual eye as the loop sees it (implemented in control/eye_render.cpp over the model):
// once per answered STATE, from its measured joints. No allocation, no lock, no exception.
class InCoreRenderer {
 public:
  virtual ~InCoreRenderer() = default;
  virtual void render(const driver::Sample& sample, EyeRecord& out) = 0;
};

// One valid STATE, with how it was answered: what every Python consumer gets.
struct SampleRecord {
  driver::Sample sample;
  driver::CommandKind command_kind = driver::CommandKind::None;  // None: not answered
  uint32_t command_state_seq = 0;
  double command_effort[3] = {0, 0, 0};  // what the board applies for that COMMAND
  int64_t wake_ns = 0;                   // CLOCK_REALTIME when the loop took the datagram
  int64_t sent_ns = 0;                   // CLOCK_REALTIME right after the COMMAND's sendto (0: none)
  ControlOutput control;
  EyeRecord eye;
};

// The phases of one slow answer, for finding where its time went (CLOCK_REALTIME stamps [ns]):
// the kernel's receive stamp of the STATE, the loop awake for it (its wake-up; the receive
// stamp itself when the STATE came in while the loop was already awake), the STATE decoded (the
// whole batch), the control law done, the COMMAND sent.
struct SlowAnswer {
  uint32_t seq = 0;
  int32_t batch = 0;  // datagrams taken in that wake-up
  int64_t receive_ns = 0;
  int64_t wake_ns = 0;
  int64_t poll_return_ns = 0;  // the loop's poll() returned (before receive_ns: it was awake)
  int64_t decoded_ns = 0;
  int64_t computed_ns = 0;
  int64_t sent_ns = 0;
  int64_t waited_ns = 0;             // the wait for an external controller (not the core's)
  int64_t previous_sent_ns = 0;      // the answer before it (0: none)
  int64_t thread_cpu_ns = 0;         // the loop thread's CPU time from poll_return_ns to send
  int64_t involuntary_switches = 0;  // preemptions of the loop thread since the answer before
};

enum class EventKind : uint8_t { Log = 0, StateChange, ControllerReport };

struct EventRecord {
  EventKind kind = EventKind::Log;
  OperatingState op_state = OperatingState::Disabled;
  driver::LogRecord log;
};

// The in-core controller as the loop sees it (implemented in core_controller.cpp over
// arash::control::Controller): step once per answered STATE, apply requests, hand reports.
class InCoreController {
 public:
  virtual ~InCoreController() = default;
  virtual void step(const driver::Sample& sample, ControlOutput& out) = 0;
  virtual bool apply(const Request& request, const driver::Sample* latest, char* message, size_t size) = 0;
  virtual void follow(const FollowRecord& target, int64_t received_ns) = 0;
  virtual void peer(const PeerState& state) = 0;
  // Why `state` is not a console's state (control::peer_problem with this controller's limits,
  // aged against reference_ns): its name, or nullptr for a valid one. Any thread (it reads the
  // fixed configuration only).
  virtual const char* peer_problem(const PeerState& state, int64_t reference_ns) const = 0;
  virtual bool pop_report(driver::LogRecord& record) = 0;
};

class Core {
 public:
  // Opens and binds the socket (throws std::runtime_error naming the address on failure).
  Core(const CoreConfig& config, std::unique_ptr<InCoreController> controller = nullptr);
  ~Core();  // stops the loop (amplifiers off first) if it still runs
  Core(const Core&) = delete;
  Core& operator=(const Core&) = delete;

  // A sample ring for one consumer (call before start()); returns its index. A consumer
  // before_command (the measured_js publisher: an external controller computes from what it
  // publishes) gets each batch before the core waits for that controller's answer; the others
  // get it after the COMMAND went out, with the COMMAND in the record.
  int add_sample_consumer(size_t capacity, bool before_command = false);
  void start();
  // Amplifiers off (a COMMAND with ENABLE clear), then the loop ends. Idempotent.
  void stop();
  bool running() const { return running_.load(); }
  int local_port() const { return local_port_; }
  const CoreConfig& config() const { return config_; }
  // Refusals of the thread set-up ("" = all granted), known when start() returns.
  std::string thread_setup_refusals() const;
  bool has_controller() const { return controller_ != nullptr; }
  // The virtual eye (before start()): rendered for every answered STATE, its efforts added to
  // the commanding controller's (in-core or external) before the driver's safety path.
  void set_renderer(std::unique_ptr<InCoreRenderer> renderer);
  bool has_renderer() const { return renderer_ != nullptr; }
  // Dual-user training (before start()): the core writes each sample's state into `out` and
  // hands the newest state of `in` to its controller before each step (either may be null).
  void set_peer_mailboxes(std::shared_ptr<PeerMailbox> out, std::shared_ptr<PeerMailbox> in);
  // The in-core controller's rule for a peer state (any thread): the problem's name, nullptr for
  // a valid state (and always without a controller).
  const char* peer_problem(const PeerState& state, int64_t reference_ns) const {
    return controller_ != nullptr ? controller_->peer_problem(state, reference_ns) : nullptr;
  }

  // ---- Python side (any thread)
  // Sends a request and waits for its reply (the caller releases the GIL around it).
  Reply call(RequestKind kind, const uint8_t* payload, size_t size, double timeout_s);
  bool submit_effort(const EffortRecord& record);
  bool submit_follow(const FollowRecord& record);
  // Consumer side of a sample ring / the event ring: waits up to timeout_s for one.
  size_t take_samples(int consumer, SampleRecord* out, size_t max_count, double timeout_s);
  size_t take_events(EventRecord* out, size_t max_count, double timeout_s);
  uint64_t samples_dropped(int consumer) const;
  uint64_t events_dropped() const { return events_.dropped(); }

  // The driver's counters, read-only (each an atomic the loop writes).
  const driver::Stats& stats() const { return logic_.stats(); }
  // Latest view for diagnostics (written by the loop, read racily but per-field atomically).
  OperatingState op_state() const { return published_state_.load(); }
  uint16_t board_status() const { return published_status_.load(); }
  bool link_up() const { return published_link_up_.load(); }
  std::string fault_reason() const;
  // Heap allocations the loop thread made after its set-up, as counted by a preloaded test
  // shim (symbol arash_alloc_count, test_native_core_realtime.py); -1 without the shim.
  int64_t loop_allocations() const { return loop_allocations_.load(); }
  // Histograms of the loop's own timing [us buckets]: receive -> send, wake-up lateness.
  void latency_histograms(std::vector<uint64_t>& receive_to_send, std::vector<uint64_t>& wakeup) const;
  // The loop's own work per answer [us buckets]: awake for the STATE (poll returned, or the STATE
  // arrived, whichever is later) -> COMMAND sent, without the wait for an external controller.
  std::vector<uint64_t> awake_to_send_histogram() const;
  // The slow answers traced so far (consumer side; one consumer) and how many did not fit.
  size_t take_slow_answers(SlowAnswer* out, size_t max_count);
  uint64_t slow_answers_dropped() const { return slow_answers_.dropped(); }

 private:
  // The loop (core.cpp): receive, decide, send; tracing beside it. Loop thread only.
  struct Batch;  // one wake-up's datagrams, samples and records
  struct Wake {  // when the loop woke up
    int64_t mono_ns = 0;
    int64_t realtime_ns = 0;
    int64_t cpu_ns = 0;  // the loop thread's CPU time
  };
  struct ExternalWait {  // the wait for an external controller's answer (none: all zero)
    bool lockstep_timeout = false;
    int64_t waited_ns = 0;
  };
  void loop();
  void begin_loop();
  Wake await_work();
  void receive(Batch& batch, const Wake& wake);
  void answer_newest(Batch& batch, const Wake& wake);
  ExternalWait await_external(Batch& batch, const driver::Sample& sample, int64_t& now);
  void exchange_peer_states(const driver::Sample& sample);
  void trace_answer(const Batch& batch, const Wake& wake, const driver::Sample& sample, int64_t sent_ns,
                    int64_t sent_cpu_ns, int64_t computed_realtime_ns, int64_t waited_ns);
  void end_cycle();
  void end_loop();
  void handle_requests(int64_t mono_ns);
  void drain_inputs(int64_t mono_ns);
  void send(const driver::Outgoing& out, int64_t mono_ns);
  // To the rings fed before the wait for an external answer (before_command), after it, or all.
  enum class Rings : uint8_t { All, BeforeCommand, AfterCommand };
  void push_records(const SampleRecord* records, int count, Rings rings);
  void publish_events();
  void push_event(const EventRecord& record);
  void finish_deactivate(int64_t mono_ns, bool answered);
  // Posts a wake-up to an eventfd from the loop's thread (a failure counted, logged).
  void wake(int fd);
  // poll(2) on one eventfd for up to timeout_s, then drains it; errno set on a failure. Any
  // thread; the loop's passes the result to note_wait (counted, logged).
  enum class Wait : uint8_t { Ready, TimedOut, PollFailed, ReadFailed };
  static Wait wait_fd(int fd, double timeout_s);
  void note_wait(Wait result, int64_t mono_ns);

  CoreConfig config_;
  driver::DriverLogic logic_;
  std::unique_ptr<InCoreController> controller_;
  std::unique_ptr<InCoreRenderer> renderer_;
  std::shared_ptr<PeerMailbox> peer_out_, peer_in_;
  uint64_t peer_version_ = 0;
  rt::UniqueFd socket_;
  int local_port_ = 0;
  uint32_t board_ip_ = 0;    // network order
  uint16_t board_port_ = 0;  // network order

  // rings and their wake-ups (eventfds)
  MpscRing<Request> requests_;
  SpscRing<Reply> replies_;
  MpscRing<EffortRecord> efforts_;
  MpscRing<FollowRecord> follows_;
  SpscRing<EventRecord> events_;
  SpscRing<SlowAnswer> slow_answers_;
  std::mutex slow_answers_consumer_;
  std::vector<std::unique_ptr<SpscRing<SampleRecord>>> sample_rings_;
  std::vector<rt::UniqueFd> sample_fds_;
  std::vector<char> sample_before_command_;  // per ring: fed before the wait (see add_sample_consumer)
  rt::UniqueFd wake_fd_;                     // Python -> loop
  rt::UniqueFd reply_fd_;                    // loop -> Python (replies)
  rt::UniqueFd event_fd_;                    // loop -> Python (events)
  std::mutex call_mutex_;                    // one request in flight (Python side only)
  std::mutex events_consumer_;
  std::vector<std::unique_ptr<std::mutex>> sample_consumers_;
  uint64_t next_request_id_ = 1;

  std::thread thread_;
  std::atomic<bool> running_{false};
  std::atomic<bool> stop_{false};
  std::atomic<bool> setup_done_{false};
  std::string refusals_;  // written by the loop thread before setup_done_ (release), read after it

  // the loop's own state (loop thread only)
  int64_t housekeeping_ns_ = 0;
  int64_t next_housekeeping_ = 0;
  using AllocationCounter = long (*)();
  AllocationCounter allocation_counter_ = nullptr;  // test hook (a preloaded shim's counter)
  long allocations_at_start_ = 0;
  struct AnswerTrace {    // what trace_answer keeps between answers
    int64_t slow_ns = 0;  // the slow-answer threshold
    int64_t previous_sent_ns = 0;
    int64_t involuntary_before = 0;
  } trace_;

  // deactivation hand-shake (loop thread only)
  bool deactivate_pending_ = false;
  uint64_t deactivate_request_ = 0;
  int64_t deactivate_deadline_ = 0;

  // published for Python (atomics)
  std::atomic<OperatingState> published_state_{OperatingState::Disabled};
  std::atomic<uint16_t> published_status_{0};
  std::atomic<bool> published_link_up_{false};
  std::atomic<int64_t> loop_allocations_{-1};
  rt::SeqlockText<200> published_fault_;  // the loop writes, Python reads: no lock on either side
  rt::LatencyHistogram receive_to_send_us_, wakeup_us_, awake_to_send_us_;
};

}  // namespace arash::core
