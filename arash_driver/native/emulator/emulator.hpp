// The emulated console's loop: a UDP board (board.hpp) in front of the physics (plant.hpp), in a
// std::thread of its own that never touches Python. arash_driver/emulator.py is its face: it
// builds the options from the configuration and the command line, starts the thread, and drains
// the two rings (truth rows, events) into the logs.
//
// Real-time mode: one tick per period on absolute CLOCK_MONOTONIC deadlines. Between ticks the
// thread sleeps in ppoll() on the socket and a stop eventfd (poll with a nanosecond timeout up to
// the next deadline or delayed send: no busy-wait), handing every datagram to the board. At the
// deadline: scenario (e-stop, encoder fault, buttons, hand force), latch the counts, board tick,
// STATE through the wire faults, integrate the plant over the tick with the effort now in force.
// A tick late by >= resync_late x period is a stall: no physics for the missed time, the
// timeline restarts from now (no burst), tick_us jumps by the real time, seq stays consecutive,
// a `stall` event; ticks that did not happen do not count toward the watchdog.
//
// Lock-step mode: the world waits for the first COMMAND; after each STATE the thread waits for
// the COMMAND whose state_seq is that STATE's seq (at most lockstep_timeout of wall time, then a
// `lockstep_timeout` event and the tick runs anyway), tick_us = period x tick number.
//
// The tick loop allocates nothing and blocks only in ppoll, recvfrom and sendto (non-blocking
// calls, MSG_DONTWAIT); everything it reports goes through SpscRings that drop (and count) rather
// than wait; its timing figures are fixed histograms.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "emulator/board.hpp"
#include "emulator/plant.hpp"
#include "rt/realtime.hpp"
#include "rt/ring.hpp"

namespace arash::emu {

// Ticks [start, end) of emulated time; end < 0: to the end of the run. relative: both count from
// the enable tick (the first tick on which the amplifiers were enabled), so a scenario can say
// "1 s after the console is enabled" whatever the ratio of wall to emulated time.
struct Interval {
  int64_t start = 0;
  int64_t end = -1;
  bool relative = false;
  // enabled_tick: the enable tick, -1 while there was none. A relative window is not active on
  // the enable tick or before it: the scenario acts at the start of a tick, before the board
  // applies the COMMAND that enables it (emulator_faults.Interval.contains is the oracle).
  bool contains(int64_t tick, int64_t enabled_tick) const {
    if (relative) {
      if (enabled_tick < 0 || tick <= enabled_tick) return false;
      tick -= enabled_tick;
    }
    return start <= tick && (end < 0 || tick < end);
  }
};

// The scenario's windows, each of the given tick with enabled_tick the enable tick (-1: none yet).
struct Scenario {
  std::vector<Interval> estops;
  std::vector<std::pair<int, Interval>> encoder_faults;  // axis 0..2 (the last window that holds wins)
  std::vector<std::pair<uint8_t, Interval>> buttons;     // button bit
  bool hand_force_on = false;
  Vec3 hand_force = Vec3::Zero();  // [N] at the tip, base frame
  Interval hand_force_window{};
  // Hold the mechanism at rest (no physics) until the amplifiers are first enabled.
  bool hold_until_enabled = false;

  bool estop_pressed(int64_t tick, int64_t enabled_tick) const;
  int encoder_fault_axis(int64_t tick, int64_t enabled_tick) const;  // -1: none
  uint8_t button_bits(int64_t tick, int64_t enabled_tick) const;
};

// The operator's hand: a spring-damper between the instrument, where the hand holds it (`grip` m
// back from the tip along the instrument's axis, outside the RCM; 0: the tip), and a target that
// plays a table (the paths are built in Python: arash_control.training.hands). Each tick, with
// x, xd that point's position and velocity (J_p qd): F = K (x_target - x) + B (xd_target - xd),
// applied as J_p^T F on top of the constant hand force (at the tip). K = 0: a passive damper
// resting on the instrument.
struct Hand {
  bool on = false;
  double stiffness = 0.0;          // K [N/m], isotropic
  double damping = 0.0;            // B [N s/m], isotropic
  double grip = 0.0;               // [m] from the tip back along the instrument (0: the tip)
  std::vector<Vec3> targets;       // target tip positions [m, base frame], one per sample period
  double sample_period_s = 0.001;  // [s] between rows
  // > 0: hand time t = CLOCK_MONOTONIC now - epoch_ns (two emulators given one epoch share one
  // clock); else t = (ticks since the amplifiers were first enabled) x period.
  int64_t epoch_ns = 0;
  // true (epoch_ns 0): hand time t = (ticks since the first tick after Emulator::start_hand())
  // x period, t < 0 until then: two emulators started by one caller at once play their tables
  // together, whenever each console was enabled (the training launcher's shared scenarios).
  bool start_on_request = false;

  // Target position [m] and velocity [m/s] at hand time t [s]: linear between rows (velocity:
  // the row difference / sample period, from t = 0); before t = 0 and from the last row on it
  // holds the first / last row at rest.
  void target(double t, Vec3& position, Vec3& velocity) const;
};

// Seeded faults on the STATEs sent (probabilities in [0, 1]) and a wall-time delay.
struct WireOptions {
  double loss = 0.0;
  double duplicate = 0.0;
  double reorder = 0.0;  // hold a STATE back, send it right after the next one sent
  double corrupt = 0.0;  // flip one random bit in bytes 8..39 (the host rejects it by crc)
  uint64_t seed = 0;
  double delay_s = 0.0;
};

struct EmulatorOptions {
  std::string host = "127.0.0.1";
  int port = 0;                 // 0: any free port
  double period_s = 0.001;      // the tick (physics: dt of each step)
  int64_t period_ns = 1000000;  // the same, for the timeline (round(period_s * 1e9))
  int watchdog_ticks = 20;
  double resync_late = 1.0;  // fraction of a period that makes a late tick a stall
  bool lockstep = false;
  double lockstep_timeout_s = 2.0;
  int64_t max_ticks = -1;    // < 0: run until stopped
  rt::ThreadSetup thread{};  // SCHED_FIFO priority, CPU, mlockall of the tick thread
  WireOptions wire{};
  Scenario scenario{};
  Hand hand{};
  bool truth_rows = false;                // push a TruthRow per STATE (only when a truth log is kept)
  size_t truth_ring_capacity = 1u << 16;  // 65 s of Python stalls at 1 kHz
  size_t event_ring_capacity = 1u << 16;
};

// One row of the truth log per STATE the board produced (emulator.TRUTH_LOG_COLUMNS).
struct TruthRow {
  uint64_t tick_index;  // emulated time = tick_index x period
  uint64_t tick_us;
  uint32_t seq;
  uint32_t cmd_seq;
  uint32_t cmd_state_seq;
  int32_t counts[3];
  int32_t dac[3];
  uint16_t status;
  uint8_t buttons;
  uint8_t rx_errors;
  double q[3];
  double qd[3];
  double effort[3];
  double hand_force[3];   // [N] the hand's spring-damper force this tick (0 with no hand or held)
                          // at the grip point
  double hand_target[3];  // [m] its target (0 with no hand)
};

enum class EmulatorEventKind : uint8_t {
  Board,            // `board` holds it
  Stall,            // missed_ms, missed_ticks
  LockstepTimeout,  // (timeout_s: the options')
  StateLost,        // state_seq
  StateDuplicated,
  StateReordered,
  StateCorrupted,
  SendError,    // error (errno), destination
  Released,     // --hold-until-enabled: the amplifiers were enabled
  HandStarted,  // Hand::start_on_request: the first tick of hand time
};

struct EmulatorEvent {
  EmulatorEventKind kind = EmulatorEventKind::Board;
  BoardEvent board{};       // kind == Board
  uint64_t tick_index = 0;  // ticks run when it happened
  uint32_t seq = 0;         // emulator events: the last STATE sent
  uint64_t tick_us = 0;     // emulator events: board clock of the last tick
  uint32_t state_seq = 0;
  double missed_ms = 0.0;
  int64_t missed_ticks = 0;
  int error = 0;
  Address destination{};
};

// Durations [ns] in 1 us bins up to 20 ms (and an overflow bin), exact max: no allocation.
class Histogram {
 public:
  static constexpr int kBins = 20000;
  void add(int64_t ns);
  uint64_t count() const { return count_; }
  // The q-quantile (0..1) [us], to the bin (1 us); 0 when empty.
  double quantile_us(double q) const;
  double max_us() const { return max_ns_ / 1000.0; }

 private:
  uint64_t bins_[kBins + 1] = {};
  uint64_t count_ = 0;
  int64_t max_ns_ = 0;
};

enum class EndReason : uint8_t { Running, Stopped, Duration, Error };

struct EmulatorStats {
  uint64_t ticks = 0;
  uint64_t stalls = 0;
  uint64_t missed_ticks = 0;  // whole periods lost in stalls
  uint64_t lockstep_timeouts = 0;
  uint64_t send_errors = 0;
  uint64_t datagrams_sent = 0;
  uint64_t outbox_overflows = 0;    // delayed STATEs sent at once because the outbox was full
  uint64_t truth_rows_dropped = 0;  // the rings were full (Python did not drain them)
  uint64_t events_dropped = 0;
  uint64_t hand_ticks = 0;         // ticks the hand acted on the plant
  double hand_force_max = 0.0;     // max |F| of the hand [N]
  double hand_force_sum_sq = 0.0;  // sum of |F|^2 over hand_ticks [N^2]
  // Heap allocations of the tick thread after its set-up, counted by a preloaded test shim
  // (test/alloc_shim.py); -1 without one.
  long loop_allocations = -1;
  BoardCounters board{};
  EndReason end = EndReason::Running;
  std::string failure;  // EndReason::Error: what failed
};

// What the Python face shows while the loop runs (relaxed atomics: a progress line, not a record).
struct Progress {
  std::atomic<uint64_t> ticks{0};
  std::atomic<uint64_t> states_sent{0};
  std::atomic<uint64_t> commands_accepted{0};
  std::atomic<uint64_t> stalls{0};
  std::atomic<uint64_t> rx_errors{0};
  std::atomic<uint32_t> status{0};
  std::atomic<uint32_t> seq{0};
  std::atomic<double> q[3] = {};
};

class Emulator : private BoardEventSink {
 public:
  // Throws std::invalid_argument for bad options (the Python face checks them first).
  Emulator(const EmulatorOptions& options, const Plant& plant);
  ~Emulator() override;
  Emulator(const Emulator&) = delete;
  Emulator& operator=(const Emulator&) = delete;

  // Bind the UDP socket (before start). Returns the bound port; throws BindError.
  int bind();
  // Start the tick thread (once). Returns at once; `started()` tells when it is configured.
  void start();
  bool started() const { return started_.load(std::memory_order_acquire); }
  // What the real-time set-up refused ("" = all granted); valid once started().
  std::string setup_refused() const;
  void request_stop();
  // Hand::start_on_request: hand time starts on the tick thread's next tick (any thread, once;
  // later calls change nothing).
  void start_hand() { hand_start_requested_.store(true, std::memory_order_release); }
  bool finished() const { return finished_.load(std::memory_order_acquire); }
  void join();

  // Consumer side of the rings (one consumer thread: the Python drain loop).
  bool pop_truth(TruthRow& row) { return truth_.pop(row); }
  bool pop_event(EmulatorEvent& event) { return events_.pop(event); }

  const Progress& progress() const { return progress_; }
  // Totals and timing: complete after join() (read while running they are not consistent).
  const EmulatorStats& stats() const { return stats_; }
  const Histogram& tick_compute() const { return compute_; }
  const Histogram& wake_late() const { return late_; }
  const EmulatorOptions& options() const { return options_; }
  const Plant& plant() const { return plant_; }
  const Board& board() const { return board_; }

 private:
  struct Datagram {
    int64_t release_ns;
    Address destination;
    uint8_t size;
    uint8_t bytes[protocol::kStateSize];
  };
  enum class WaitFor : uint8_t { Deadline, FirstCommand, Answer };

  void run();
  void run_realtime();
  void run_lockstep();
  // Sleep until deadline_ns (INT64_MAX: no deadline), receiving and sending delayed STATEs;
  // returns early on stop or once `what` holds.
  void wait_until(int64_t deadline_ns, WaitFor what);
  void drain_socket();
  bool tick(uint64_t tick_us);  // true if a STATE was sent
  // The hand's force [N] on the current state (zero when it does not act), its target [m].
  void hand_force(int64_t tick, Vec3& force, Vec3& target);
  void send_state(const uint8_t* data, const Address& destination, uint32_t seq);
  void put_on_wire(const uint8_t* data, const Address& destination, int64_t release_ns);
  void flush_outbox(int64_t now_ns);
  void transmit(const Datagram& datagram);
  void board_event(const BoardEvent& event) override;
  void emulator_event(EmulatorEvent event);
  double random_unit();  // [0, 1), the wire faults' seeded generator
  uint64_t random_below(uint64_t n);
  bool done() const { return options_.max_ticks >= 0 && static_cast<int64_t>(tick_index_) >= options_.max_ticks; }

  EmulatorOptions options_;
  Plant plant_;
  Board board_;
  SpscRing<TruthRow> truth_;
  SpscRing<EmulatorEvent> events_;
  std::unique_ptr<Datagram[]> outbox_;  // FIFO of delayed datagrams (release times ascend)
  size_t outbox_capacity_ = 0;
  size_t outbox_head_ = 0;
  size_t outbox_size_ = 0;
  bool held_valid_ = false;  // the STATE held back by a reordering
  Datagram held_{};
  uint64_t rng_[4] = {0, 0, 0, 0};  // xoshiro256** state
  int socket_ = -1;
  int stop_fd_ = -1;
  std::thread thread_;
  // Lock-step has no deadline and promises every truth row and event to Python: a full ring
  // makes the tick thread wait for room; in real time a full ring drops (counted).
  template <typename T>
  void push_waiting_in_lockstep(SpscRing<T>& ring, const T& record) {
    while (options_.lockstep && ring.full() && !stop_.load(std::memory_order_relaxed))
      rt::sleep_until_ns(rt::monotonic_ns() + 200000);
    ring.push(record);
  }

  std::atomic<bool> stop_{false};
  std::atomic<bool> hand_start_requested_{false};
  std::atomic<bool> started_{false};
  std::atomic<bool> finished_{false};
  std::string setup_refused_;
  uint64_t tick_index_ = 0;
  uint64_t last_tick_us_ = 0;
  bool held_at_rest_ = false;  // hold_until_enabled, still holding
  // The enable tick: the first with the amplifiers enabled (-1: none yet), the origin of the
  // scenario's relative windows and of hand time.
  int64_t enabled_tick_ = -1;
  int64_t hand_start_tick_ = -1;  // Hand::start_on_request: the first tick of hand time
  bool answered_ = false;         // lock-step: the answer to the last STATE arrived
  bool wire_active_ = false;
  int64_t delay_ns_ = 0;
  EmulatorStats stats_{};
  Histogram compute_;
  Histogram late_;
  Progress progress_;
};

class BindError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace arash::emu
