// The driver's decisions between the board's datagrams and the console's measurements and
// commands: stream tracking, clock mapping, velocity filter, the operating-state machine with
// the board's latches, the safety path of every effort, and the COMMANDs it sends. No sockets,
// no clock (times are passed in), no allocation after construction, no exceptions: the
// real-time loop (core.hpp) calls it once per datagram and once per STATE it answers.
//
// Answering (protocol.md, "What the host must do"): at most one COMMAND per STATE received,
// sent when that STATE arrives, with state_seq naming the STATE its set-points were computed
// from: the in-core controller's effort for this STATE, else the newest valid external
// (servo_jf) effort while it is at most max_command_age samples old and fresh within
// command_timeout, else zero current while enabled (it feeds the board's watchdog), else a
// keepalive while disabled.
#pragma once

#include <atomic>
#include <cstdint>
#include <vector>

#include "driver/drivetrain.hpp"
#include "driver/filters.hpp"
#include "driver/operating_state.hpp"
#include "protocol/protocol.hpp"

namespace arash::driver {

enum class CommandKind : uint8_t {
  None = 0,      // no COMMAND for this STATE
  Control,       // a controller's effort after the safety path
  Zero,          // enabled, nobody commanding: zero current
  ZeroRejected,  // a rejected effort: zero current
  ZeroLockstep,  // lock-step: the commanding controller did not answer in time
  Keepalive,     // disabled: ENABLE clear
  Hello,         // no stream yet / link lost: state_seq 0, RESET_FAULT
  Stop,          // amplifiers off now (deactivate, shutdown)
};
constexpr int kCommandKinds = 8;
const char* command_kind_name(CommandKind kind);

enum class Drop : uint8_t {
  Invalid = 0,
  UnknownStamp,
  TooOld,
  Duplicate,
  Superseded,
  WhileInactive,
  DatagramWhileInactive,
  CrtkStamp,
  Count
};
constexpr int kDropReasons = static_cast<int>(Drop::Count);
const char* drop_name(Drop reason);

enum class Fault : uint8_t { Estop = 0, EncoderFault, Watchdog, AmplifiersOff, EnableTimeout, Speed, Link, Count };
constexpr int kFaultReasons = static_cast<int>(Fault::Count);
const char* fault_name(Fault reason);

struct DriverConfig {
  Calibration calibration;                 // counts_per_motor_rev with the encoder scale applied
  int32_t rated_dac_limit[3] = {0, 0, 0};  // |code| cap from console.yaml's rating and calibration
  double effort_limit[3] = {0, 0, 0};      // N m, N m, N (clamp)
  double velocity_limit[3] = {0, 0, 0};    // rad/s, rad/s, m/s (speed guard)
  double joint_lower[3] = {0, 0, 0};
  double joint_upper[3] = {0, 0, 0};
  double guard_margin[3] = {0, 0, 0};
  double period = 0.001;           // s, the board's tick
  double command_timeout = 0.010;  // s (lock-step: ticks)
  int max_command_age = 3;         // samples
  double link_timeout = 0.1;       // s
  double keepalive_period = 0.1;   // s
  double enable_timeout = 0.05;    // s (counted in STATEs)
  double silence_disable = 1.0;    // s after a commanding controller went silent: DISABLED
  // Two hosts on one board while neither holds it (protocol.md, transport and rule 7: STATEs go
  // to the source of the most recent valid COMMAND). Real time only (lock-step is one host):
  //  - a STATE stream that has flowed for at least contention_window is this driver's; when it
  //    pauses for reclaim_after while this driver does not hold the board (not enabled, or
  //    enabled before the board showed its amplifiers on), one keepalive per reclaim_after
  //    takes the STATE destination back (another host's hello took it);
  //  - a younger stream that ends (link_timeout) while not enabled, and did not begin with the
  //    board's first STATE (seq 1: a board that had sent none had no other host), was taken by
  //    a host that had the board first: no FAULT, a hello every contention_backoff instead of
  //    every keepalive_period, and enable refused until a stream has flowed for
  //    contention_window.
  double contention_window = 1.0;   // s
  double reclaim_after = 0.02;      // s
  double contention_backoff = 2.0;  // s
  bool lockstep = false;
  // s (real time): after a STATE, how long to wait for the commanding external controller's
  // effort computed from it before answering with the newest one (0: answer at once). The
  // COMMAND must still reach the board before its next tick.
  double external_wait = 0.0;
  // A CRTK effort (servo_jf without names, servo_cf): no stamp names its STATE, so it is taken by
  // arrival and used for crtk_command_timeout [s] after it arrived (lock-step: as many ticks),
  // when its stamp lies within crtk_stamp_window [s] of the newest sample's (real time; in
  // lock-step the samples' stamps are the board's tick time, not a client's clock). Lock-step
  // paces the board to a CRTK client that commands: each STATE waits (lockstep_wait) for a new
  // CRTK effort while the last one arrived within crtk_command_timeout of wall time.
  double crtk_command_timeout = 0.1;
  double crtk_stamp_window = 1.0;
  double velocity_filter_frequency[3] = {50, 50, 50};  // Hz
  double velocity_filter_damping = 0.7071067811865476;
  double clock_window = 1.0;      // s of board time
  int stamp_history = 256;        // recent stamps kept for external effort stamp -> seq
  double log_throttle = 1.0;      // s per log key
  char board_name[64] = "board";  // "host:port" of the board, for log lines
};

// One valid new STATE as a measurement.
struct Sample {
  uint32_t seq = 0;
  int64_t stamp_ns = 0;  // the tick in ROS time (clock mapping)
  uint64_t tick_us = 0;
  int64_t tick_time_ns = 0;  // board ticks since the stream's first sample, one period each
  int64_t receive_ns = 0;    // kernel receive time (CLOCK_REALTIME)
  double position[3] = {0, 0, 0};
  double velocity[3] = {0, 0, 0};
  double effort[3] = {0, 0, 0};  // in force during this tick (named by cmd_seq; 0 when off)
  int32_t freshness = -1;        // seq - state_seq of the COMMAND in force (-1: none of ours)
  OperatingState op_state = OperatingState::Disabled;
  uint16_t status = 0;
  uint8_t buttons = 0;
};

// A COMMAND built, ready to send.
struct Outgoing {
  protocol::Command command;
  uint8_t bytes[protocol::kCommandSize];
  CommandKind kind = CommandKind::None;
  double effort[3] = {0, 0, 0};  // what the board applies for it (0 with ENABLE clear)
};

// Counters, written by the real-time thread only and read by Python at any time (relaxed
// atomics: each value is exact, a set of them is not a snapshot).
struct Counter {
  std::atomic<uint64_t> value{0};
  void add(uint64_t n = 1) { value.store(value.load(std::memory_order_relaxed) + n, std::memory_order_relaxed); }
  void sub(uint64_t n = 1) { value.store(value.load(std::memory_order_relaxed) - n, std::memory_order_relaxed); }
  uint64_t get() const { return value.load(std::memory_order_relaxed); }
};

constexpr int kFreshnessBins = 64;  // 0..62 exact, 63 = 63 or more

struct Stats {
  Counter datagrams, states, lost, duplicated, reordered, resyncs, foreign, board_rx_errors;
  Counter seq_jumps;                        // STATEs more than the sequence window ahead of the newest: dropped
  Counter invalid[protocol::kReasonCount];  // by protocol::Reason (index 0 unused)
  Counter invalid_seq0;
  Counter watchdog_trips, estop_presses, encoder_faults;
  Counter commands_sent[kCommandKinds];
  Counter commands_dropped[kDropReasons];
  Counter send_errors;
  // The real-time loop's other system calls that failed (each logged, throttled): poll on the
  // board socket and the wake-up eventfd, recvmmsg of STATEs, the eventfds' reads and writes.
  Counter poll_errors, recv_errors, eventfd_errors;
  Counter effort_clamped[3], joint_guard[3], rated_cap[3];
  Counter speed_guard_trips, command_timeouts, timeout_ticks, lockstep_timeouts, silence_disables;
  Counter backlog_skipped;         // new STATEs not answered: a newer one was in the same batch
  Counter external_reused;         // STATEs answered with an external effort already sent once
  Counter external_waits;          // real time: STATEs whose answer waited for the external effort
  Counter external_wait_timeouts;  // ... and it did not come within external_wait
  Counter crtk_efforts;            // CRTK efforts (by arrival) taken
  Counter faults[kFaultReasons];
  Counter reclaims;                   // keepalives that took the STATE destination back (see DriverConfig)
  Counter contention_backoffs;        // young streams lost while not enabled: another host's board
  Counter freshness[kFreshnessBins];  // host view: STATE.seq - state_seq of the COMMAND in force
};

enum class Level : uint8_t { Debug = 0, Info, Warn, Error };

// The real-time loop's system calls besides sendto, for DriverLogic::note_io_error.
enum class IoCall : uint8_t { Poll, Receive, EventFd };

// A log line for Python (throttled per key in the core).
struct LogRecord {
  int64_t mono_ns = 0;
  Level level = Level::Info;
  char key[24] = {0};
  char text[232] = {0};
};

// How long the real-time core may still wait for the external controller's answer to a STATE
// [ns]: external_wait less the STATE's age. The age comes from the wall clock (the kernel's
// receive stamp is CLOCK_REALTIME), so it is clamped to [0, wait]: a step of the wall clock
// (NTP, a virtual machine's clock sync) must never stretch the wait beyond external_wait,
// which would hold the COMMAND back and trip the board's watchdog.
inline int64_t external_wait_budget_ns(int64_t wait_ns, int64_t age_ns) {
  const int64_t age = age_ns < 0 ? 0 : (age_ns > wait_ns ? wait_ns : age_ns);
  return wait_ns - age;
}

class DriverLogic {
 public:
  explicit DriverLogic(const DriverConfig& config);

  const DriverConfig& config() const { return config_; }
  const DriveTrain& drive_train() const { return drive_train_; }
  Stats& stats() { return stats_; }  // the owner's (the core's loop counts into it)
  const Stats& stats() const { return stats_; }
  OperatingState op_state() const { return op_state_; }
  const char* fault_reason() const { return fault_reason_; }
  uint16_t board_status() const { return status_; }
  bool active() const { return active_; }
  bool has_latest() const { return has_latest_; }
  const Sample& latest() const { return latest_; }

  // Lifecycle: streaming allowed or not; activation starts a new stream.
  void set_active(bool active, int64_t mono_ns);

  // One datagram. from_board: its source is the board's address (else `source`, "host:port",
  // names it in the log). Returns true and fills `sample` for a valid new STATE; everything
  // else is counted (never a measurement).
  bool on_datagram(const uint8_t* data, size_t size, bool from_board, const char* source, int64_t receive_ns,
                   int64_t mono_ns, Sample& sample);

  // An external controller's effort [N m, N m, N] computed from the measurement stamped
  // stamp_ns. The stamp-matched path (servo_jf's header.stamp is a measured_js stamp): kept as
  // the newest external effort when it is valid, its stamp known, young enough and newer than
  // the one kept (keep_external). by_arrival (a CRTK client: no names, its own clock's stamp):
  // valid and stamped within crtk_stamp_window of the newest sample, it is kept whatever the
  // effort kept (newest wins) and used for crtk_command_timeout after it arrived. An invalid one
  // (error != nullptr, or non-finite values) is counted and logged, and changes nothing: it never
  // replaces or invalidates the effort kept.
  void offer_effort(int64_t stamp_ns, const double effort[3], const char* error, int64_t mono_ns,
                    bool by_arrival = false);
  // The effort kept is a CRTK one (by arrival).
  bool external_by_arrival() const { return external_valid_ && external_by_arrival_; }
  // The seq of the newest external effort kept (0: none).
  uint32_t external_seq() const { return external_valid_ ? external_seq_ : 0; }
  // A commanding external controller is expected to answer STATE seq: in lock-step, and in
  // real time with external_wait while the amplifiers are on.
  bool awaiting_external(uint32_t seq, int64_t mono_ns) const;
  bool can_answer(uint32_t seq) const;

  // The COMMAND answering STATE `sample`: with `in_core_effort` (the in-core controller's
  // effort for it, nullptr when it does not command) or the external effort, else zero or
  // keepalive. `lockstep_timeout`: the commanding controller did not answer in time.
  // `added_effort` (nullptr: none; the virtual eye's J^T F) is added to the controller's effort,
  // in-core or external, before the safety path: the limits and guards bound the sum. It rides
  // on a commanding controller only: zero current stays zero (nobody commands, a timeout).
  // False when nothing is sent for it.
  bool answer(const Sample& sample, const double* in_core_effort, bool lockstep_timeout, int64_t mono_ns, Outgoing& out,
              const double* added_effort = nullptr);
  // From a timer (>= 10 Hz): link-loss FAULT, hello while there is no stream.
  bool housekeeping(int64_t mono_ns, Outgoing& out);
  // Amplifiers off now: DISABLED (FAULT stays) and a COMMAND with ENABLE clear for the newest
  // STATE if unanswered, else state_seq 0. False if nothing was ever sent.
  bool stop_command(int64_t mono_ns, Outgoing& out);

  // Requests (services): the result and a message saying why.
  bool request_enable(int64_t mono_ns, char* message, size_t size);
  bool request_disable(int64_t mono_ns, char* message, size_t size);
  bool request_reset_fault(int64_t mono_ns, char* message, size_t size);

  bool link_up(int64_t mono_ns) const;
  // Another host took this driver's young STATE stream: backing off (see DriverConfig).
  bool contended() const { return contended_; }
  // The operating state if it changed since the last call.
  bool take_state_change(OperatingState& state);
  bool pop_log(LogRecord& record);
  // A COMMAND that could not be sent (the loop's sendto failed).
  void note_send_error(int64_t mono_ns, int error_number);
  // Another system call of the real-time loop that failed: counted and logged; the loop goes
  // on (a lost STATE is the link watchdog's to judge, as any other).
  void note_io_error(IoCall call, int64_t mono_ns, int error_number);

 private:
  struct SentRecord {
    uint32_t cmd_seq = 0;
    uint32_t state_seq = 0;
    double effort[3] = {0, 0, 0};
  };

  void log(Level level, const char* key, int64_t mono_ns, const char* format, ...)
      __attribute__((format(printf, 5, 6)));
  void set_state(OperatingState state);
  void fault(Fault reason, int64_t mono_ns, const char* format, ...) __attribute__((format(printf, 4, 5)));
  void on_status(const protocol::State& state, const double velocity[3], int64_t mono_ns);
  void effort_in_force(const protocol::State& state, int64_t mono_ns, Sample& sample);
  void build(uint32_t state_seq, const double effort[3], CommandKind kind, int64_t mono_ns, bool hello, Outgoing& out);
  void safe_effort(const double requested[3], int64_t mono_ns, double out[3]);
  bool seq_of_stamp(int64_t stamp_ns, uint32_t& seq) const;
  // The steps of every external effort path, whatever names its STATE: an invalid effort is
  // rejected (true: counted, logged, nothing else changes); a valid one for STATE `seq` is kept
  // if young enough and newer than the one kept (true), else dropped and counted.
  bool reject_invalid_effort(const double effort[3], const char* error, int64_t mono_ns);
  bool keep_external(uint32_t seq, const double effort[3], int64_t mono_ns);
  void offer_effort_by_arrival(int64_t stamp_ns, const double effort[3], int64_t mono_ns);
  bool external_usable(uint32_t seq, int64_t mono_ns) const;
  void note_controller(int64_t mono_ns);
  int64_t link_reference() const;
  // Two hosts on one board (DriverConfig, contention_window): the link lost (contention back-off
  // or FAULT), and the keepalive that takes a paused established stream back.
  void on_link_lost(int64_t mono_ns, int64_t reference);
  bool reclaim_stream(int64_t mono_ns, Outgoing& out);
  void mark_answered(uint32_t seq, int64_t mono_ns);

  DriverConfig config_;
  DriveTrain drive_train_;
  Stats stats_;
  SequenceTracker tracker_;
  ClockMapper clock_;
  VelocityFilter velocity_filter_;
  int command_timeout_ticks_ = 10;
  int crtk_command_timeout_ticks_ = 100;
  int enable_timeout_ticks_ = 50;
  int64_t period_ns_ = 1000000;

  OperatingState op_state_ = OperatingState::Disabled;
  char board_name_[64] = {0};
  char fault_reason_[200] = {0};
  bool active_ = false;
  bool has_latest_ = false;
  Sample latest_{};
  bool state_changed_ = true;  // publish the initial state

  // stamp -> seq of the recent samples (ring)
  std::vector<int64_t> stamps_;
  std::vector<uint32_t> stamp_seqs_;
  int stamp_next_ = 0;
  // COMMANDs sent, by cmd_seq modulo the ring's size
  std::vector<SentRecord> sent_;

  uint32_t cmd_seq_ = 0;
  uint16_t status_ = 0;
  uint16_t acknowledged_ = 0;
  bool has_tick_time_ = false;
  int64_t tick_time_ns_ = 0;
  bool has_last_state_ = false;
  int64_t last_state_mono_ = 0;
  bool has_last_send_ = false;
  int64_t last_send_mono_ = 0;
  bool has_last_answer_ = false;
  int64_t last_answer_mono_ = 0;
  bool has_answered_ = false;
  uint32_t newest_answered_ = 0;
  bool link_lost_ = false;
  // The current STATE stream (since the first STATE after activation or a link loss).
  bool has_stream_ = false;
  int64_t stream_start_mono_ = 0;
  uint32_t stream_first_seq_ = 0;
  bool contended_ = false;
  bool has_last_reclaim_ = false;
  int64_t last_reclaim_mono_ = 0;
  bool flags_dirty_ = false;
  bool reset_pulse_ = false;
  bool enable_confirmed_ = false;
  int enable_ticks_ = 0;
  bool has_command_ = false;  // an external effort was ever accepted
  int64_t last_command_mono_ = 0;
  int64_t ticks_since_command_ = 0;
  bool controller_was_active_ = false;
  bool silence_pending_ = false;  // a command timeout began; silence_disable counts from it
  int64_t silence_since_mono_ = 0;
  int64_t silence_since_ticks_ = 0;  // lock-step: ticks_since_command_ when it began
  int64_t silence_disable_ticks_ = 1000;
  bool external_valid_ = false;
  bool external_by_arrival_ = false;  // the effort kept came by arrival (CRTK)
  bool crtk_fresh_ = false;           // ... and no STATE was answered with it yet
  uint32_t external_seq_ = 0;
  double external_effort_[3] = {0, 0, 0};
  uint32_t external_sent_for_ = 0;  // the external effort's seq last sent

  // log throttle: per-key slots
  struct ThrottleSlot {
    char key[24] = {0};
    int64_t last_ns = 0;
    uint64_t suppressed = 0;
  };
  static constexpr int kThrottleSlots = 48;
  ThrottleSlot throttle_[kThrottleSlots];
  static constexpr int kLogRing = 256;
  LogRecord logs_[kLogRing];
  int log_head_ = 0;
  int log_count_ = 0;
};

}  // namespace arash::driver
