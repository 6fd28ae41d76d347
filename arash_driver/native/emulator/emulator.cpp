#include "emulator/emulator.hpp"

#include <arpa/inet.h>
#include <dlfcn.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <sys/eventfd.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <climits>
#include <cmath>
#include <cstring>
#include <stdexcept>

#include "rt/unique_fd.hpp"

namespace arash::emu {

namespace proto = arash::protocol;

// ---------------------------------------------------------------------- scenario, histogram
bool Scenario::estop_pressed(int64_t tick, int64_t enabled_tick) const {
  for (const Interval& window : estops)
    if (window.contains(tick, enabled_tick)) return true;
  return false;
}

int Scenario::encoder_fault_axis(int64_t tick, int64_t enabled_tick) const {
  int axis = -1;
  for (const auto& [index, window] : encoder_faults)
    if (window.contains(tick, enabled_tick)) axis = index;
  return axis;
}

uint8_t Scenario::button_bits(int64_t tick, int64_t enabled_tick) const {
  uint8_t bits = 0;
  for (const auto& [bit, window] : buttons)
    if (window.contains(tick, enabled_tick)) bits |= bit;
  return bits;
}

void Hand::target(double t, Vec3& position, Vec3& velocity) const {
  velocity.setZero();
  const size_t rows = targets.size();
  if (rows == 0) {
    position.setZero();
    return;
  }
  const double s = t / sample_period_s;
  if (!(s >= 0.0)) {  // before the start (or a NaN time): the first row, at rest
    position = targets.front();
    return;
  }
  if (s >= static_cast<double>(rows - 1)) {
    position = targets.back();
    return;
  }
  const size_t k = static_cast<size_t>(s);
  const double fraction = s - static_cast<double>(k);
  const Vec3 step = targets[k + 1] - targets[k];
  position = targets[k] + fraction * step;
  velocity = step / sample_period_s;
}

void Histogram::add(int64_t ns) {
  if (ns < 0) ns = 0;
  const int64_t bin = ns / 1000;
  ++bins_[bin >= kBins ? kBins : bin];
  ++count_;
  if (ns > max_ns_) max_ns_ = ns;
}

double Histogram::quantile_us(double q) const {
  if (count_ == 0) return 0.0;
  // Nearest rank: the smallest bin whose cumulative count reaches ceil(q * n).
  uint64_t rank = static_cast<uint64_t>(std::ceil(q * static_cast<double>(count_)));
  if (rank < 1) rank = 1;
  uint64_t seen = 0;
  for (int bin = 0; bin <= kBins; ++bin) {
    seen += bins_[bin];
    if (seen >= rank) return bin == kBins ? max_us() : bin + 0.5;
  }
  return max_us();
}

// ---------------------------------------------------------------------- set-up
namespace {

uint64_t splitmix64(uint64_t& state) {
  uint64_t z = (state += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

size_t power_of_two_at_least(size_t n) {
  size_t out = 2;
  while (out < n) out <<= 1;
  return out;
}

bool probability(double p) { return std::isfinite(p) && p >= 0.0 && p <= 1.0; }

}  // namespace

Emulator::Emulator(const EmulatorOptions& options, const Plant& plant)
    : options_(options),
      plant_(plant),
      board_(options.watchdog_ticks, nullptr),
      truth_(power_of_two_at_least(options.truth_ring_capacity)),
      events_(power_of_two_at_least(options.event_ring_capacity)) {
  if (!(options.period_s > 0.0) || options.period_ns <= 0) throw std::invalid_argument("period must be > 0");
  if (options.watchdog_ticks < 1) throw std::invalid_argument("watchdog_ticks must be >= 1");
  if (!(options.resync_late > 0.0)) throw std::invalid_argument("resync_late must be > 0");
  if (!(options.lockstep_timeout_s >= 0.0)) throw std::invalid_argument("lockstep_timeout must be >= 0 s");
  const WireOptions& wire = options.wire;
  if (!probability(wire.loss) || !probability(wire.duplicate) || !probability(wire.reorder) ||
      !probability(wire.corrupt))
    throw std::invalid_argument("wire fault probabilities must be in [0, 1]");
  if (!(std::isfinite(wire.delay_s) && wire.delay_s >= 0.0)) throw std::invalid_argument("delay must be >= 0 s");
  const Hand& hand = options.hand;
  if (hand.on) {
    if (!(std::isfinite(hand.stiffness) && hand.stiffness >= 0.0))
      throw std::invalid_argument("hand stiffness must be a finite number >= 0 N/m");
    if (!(std::isfinite(hand.damping) && hand.damping >= 0.0))
      throw std::invalid_argument("hand damping must be a finite number >= 0 N s/m");
    if (!(std::isfinite(hand.grip) && hand.grip >= 0.0))
      throw std::invalid_argument("hand grip must be a finite distance >= 0 m");
    if (!(std::isfinite(hand.sample_period_s) && hand.sample_period_s > 0.0))
      throw std::invalid_argument("hand table period must be a finite time > 0 s");
    if (hand.targets.empty()) throw std::invalid_argument("hand table must have at least one row");
    if (hand.epoch_ns < 0) throw std::invalid_argument("hand epoch must be >= 0 ns (0: none)");
    if (hand.epoch_ns > 0 && hand.start_on_request)
      throw std::invalid_argument("a hand clock is an epoch or started on request, not both");
    for (size_t i = 0; i < hand.targets.size(); ++i)
      if (!hand.targets[i].allFinite())
        throw std::invalid_argument("hand table row " + std::to_string(i) + " is not finite");
  }
  board_.set_sink(this);
  wire_active_ = wire.loss > 0.0 || wire.duplicate > 0.0 || wire.reorder > 0.0 || wire.corrupt > 0.0;
  delay_ns_ = static_cast<int64_t>(std::llround(wire.delay_s * 1e9));
  // Up to three datagrams per tick (a STATE, its duplicate, a held-back one) for the delay, with
  // room to spare; a full outbox sends at once and counts it (never blocks, never allocates).
  const double ticks_in_flight = wire.delay_s * 1e9 / static_cast<double>(options.period_ns) + 2.0;
  outbox_capacity_ = power_of_two_at_least(static_cast<size_t>(std::max(256.0, 4.0 * ticks_in_flight)));
  outbox_ = std::unique_ptr<Datagram[]>(new Datagram[outbox_capacity_]());
  uint64_t seed = wire.seed;
  for (uint64_t& word : rng_) word = splitmix64(seed);
  held_at_rest_ = options.scenario.hold_until_enabled;
  stop_fd_ = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
  if (stop_fd_ < 0) throw std::runtime_error(std::string("eventfd: ") + std::strerror(errno));
  const Vec3& q = plant_.q();
  for (int i = 0; i < 3; ++i) progress_.q[i].store(q[i], std::memory_order_relaxed);
}

Emulator::~Emulator() {
  request_stop();
  join();
  if (socket_ >= 0) close(socket_);
  if (stop_fd_ >= 0) close(stop_fd_);
}

int Emulator::bind() {
  if (socket_ >= 0) throw BindError("the emulator's socket is already bound");
  addrinfo hints{};
  hints.ai_family = AF_INET;
  hints.ai_socktype = SOCK_DGRAM;
  addrinfo* found = nullptr;
  const int rc = getaddrinfo(options_.host.c_str(), nullptr, &hints, &found);
  if (rc != 0 || found == nullptr)
    throw BindError("cannot resolve '" + options_.host + "' as an IPv4 address: " + gai_strerror(rc));
  sockaddr_in address = *reinterpret_cast<sockaddr_in*>(found->ai_addr);
  freeaddrinfo(found);
  address.sin_port = htons(static_cast<uint16_t>(options_.port));
  rt::UniqueFd fd(socket(AF_INET, SOCK_DGRAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0));  // closed on any throw below
  if (!fd.valid()) throw BindError(std::string("socket: ") + std::strerror(errno));
  if (::bind(fd.get(), reinterpret_cast<sockaddr*>(&address), sizeof address) != 0) {
    const int error = errno;
    throw BindError("[Errno " + std::to_string(error) + "] " + std::strerror(error));
  }
  socklen_t length = sizeof address;
  if (getsockname(fd.get(), reinterpret_cast<sockaddr*>(&address), &length) != 0)
    throw BindError(std::string("getsockname: ") + std::strerror(errno));
  socket_ = fd.release();
  return ntohs(address.sin_port);
}

void Emulator::start() {
  if (socket_ < 0) throw std::logic_error("bind() the emulator before start()");
  if (thread_.joinable()) throw std::logic_error("the emulator was already started");
  thread_ = std::thread([this] { run(); });
}

std::string Emulator::setup_refused() const { return started() ? setup_refused_ : std::string(); }

void Emulator::request_stop() {
  stop_.store(true, std::memory_order_release);
  if (stop_fd_ >= 0) {
    const uint64_t one = 1;
    const ssize_t written = write(stop_fd_, &one, sizeof one);
    (void)written;  // a full eventfd counter already wakes the loop
  }
}

void Emulator::join() {
  if (thread_.joinable()) thread_.join();
}

// ---------------------------------------------------------------------- the thread
void Emulator::run() {
  // Signals belong to Python's main thread: this one must never run a handler (or get EINTR).
  sigset_t all;
  sigfillset(&all);
  pthread_sigmask(SIG_BLOCK, &all, nullptr);
  setup_refused_ = rt::configure_this_thread(options_.thread);
  // Wake exactly at the deadlines (the default 50 us timer slack of normal threads would be
  // wake-up lateness; SCHED_FIFO threads have none anyway).
  prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL);
  pthread_setname_np(pthread_self(), "arash-emu-tick");  // for ps -L / top -H
  started_.store(true, std::memory_order_release);
  // Test hook: the allocation counter of a preloaded shim (none in production: a null pointer).
  using AllocationCounter = long (*)();
  const auto counter = reinterpret_cast<AllocationCounter>(dlsym(RTLD_DEFAULT, "arash_alloc_count"));
  const long allocations_at_start = counter != nullptr ? counter() : 0;
  if (options_.lockstep)
    run_lockstep();
  else
    run_realtime();
  if (counter != nullptr) stats_.loop_allocations = counter() - allocations_at_start;
  flush_outbox(INT64_MAX);
  if (stats_.end == EndReason::Running) stats_.end = stop_.load() ? EndReason::Stopped : EndReason::Duration;
  stats_.board = board_.counters();
  stats_.truth_rows_dropped = truth_.dropped();
  stats_.events_dropped = events_.dropped();
  finished_.store(true, std::memory_order_release);
}

void Emulator::run_realtime() {
  const int64_t period = options_.period_ns;
  const int64_t boot = rt::monotonic_ns();
  const int64_t stall_after = static_cast<int64_t>(std::llround(options_.resync_late * static_cast<double>(period)));
  int64_t deadline = boot;
  while (!stop_.load(std::memory_order_relaxed) && !done()) {
    wait_until(deadline, WaitFor::Deadline);
    if (stop_.load(std::memory_order_relaxed)) break;
    const int64_t now = rt::monotonic_ns();
    const int64_t late = now - deadline;
    late_.add(late);
    if (late >= stall_after) {
      // The thread did not run on time: the world paused with it (no physics for the missed
      // time; tick_us shows the jump). A tick late by part of a period is a (short) stall too:
      // catching up at once would leave the host far less than a tick to answer this STATE.
      ++stats_.stalls;
      stats_.missed_ticks += static_cast<uint64_t>(late / period);
      progress_.stalls.store(stats_.stalls, std::memory_order_relaxed);
      EmulatorEvent event;
      event.kind = EmulatorEventKind::Stall;
      event.missed_ms = late / 1e6;
      event.missed_ticks = late / period;
      emulator_event(event);
      deadline = now;
    }
    if (!tick(static_cast<uint64_t>((deadline - boot + 500) / 1000))) {
      if (stats_.end == EndReason::Error) return;
    }
    const int64_t finished_at = rt::monotonic_ns();
    compute_.add(finished_at - now);
    deadline += period;
  }
}

void Emulator::run_lockstep() {
  const int64_t period_us = options_.period_ns / 1000;
  const int64_t timeout_ns = static_cast<int64_t>(std::llround(options_.lockstep_timeout_s * 1e9));
  // No world before the first COMMAND: lock-step time is the host's.
  wait_until(INT64_MAX, WaitFor::FirstCommand);
  while (!stop_.load(std::memory_order_relaxed) && !done()) {
    answered_ = false;
    const int64_t started = rt::monotonic_ns();
    const bool sent = tick(static_cast<uint64_t>(period_us) * tick_index_);
    compute_.add(rt::monotonic_ns() - started);
    if (stats_.end == EndReason::Error) return;
    if (!sent) continue;
    wait_until(rt::monotonic_ns() + timeout_ns, WaitFor::Answer);
    if (stop_.load(std::memory_order_relaxed)) break;
    if (!answered_) {
      ++stats_.lockstep_timeouts;
      EmulatorEvent event;
      event.kind = EmulatorEventKind::LockstepTimeout;
      emulator_event(event);
    }
  }
}

void Emulator::wait_until(int64_t deadline_ns, WaitFor what) {
  pollfd fds[2] = {{socket_, POLLIN, 0}, {stop_fd_, POLLIN, 0}};
  while (!stop_.load(std::memory_order_relaxed)) {
    const int64_t now = rt::monotonic_ns();
    flush_outbox(now);
    if (now >= deadline_ns) return;
    if (what == WaitFor::FirstCommand && board_.has_pending()) return;
    if (what == WaitFor::Answer && answered_) return;
    int64_t wake_at = deadline_ns;
    if (outbox_size_ > 0 && outbox_[outbox_head_].release_ns < wake_at) wake_at = outbox_[outbox_head_].release_ns;
    timespec timeout{};
    timespec* timeout_ptr = nullptr;
    if (wake_at != INT64_MAX) {
      const int64_t wait = wake_at - now > 0 ? wake_at - now : 0;
      timeout.tv_sec = wait / 1000000000;
      timeout.tv_nsec = wait % 1000000000;
      timeout_ptr = &timeout;
    }
    const int ready = ppoll(fds, 2, timeout_ptr, nullptr);
    if (ready > 0 && (fds[0].revents & POLLIN) != 0) drain_socket();
  }
}

void Emulator::drain_socket() {
  uint8_t buffer[2048];
  for (;;) {
    sockaddr_in from{};
    socklen_t length = sizeof from;
    const ssize_t size =
        recvfrom(socket_, buffer, sizeof buffer, MSG_DONTWAIT, reinterpret_cast<sockaddr*>(&from), &length);
    if (size < 0) {
      if (errno == ECONNREFUSED || errno == EINTR) continue;  // an ICMP error for an earlier send
      return;                                                 // EAGAIN: nothing more to read
    }
    const Address source{ntohl(from.sin_addr.s_addr), ntohs(from.sin_port)};
    board_.receive(buffer, static_cast<size_t>(size), source);
    if (board_.has_pending() && board_.seq() != 0 && board_.pending().state_seq == board_.seq()) answered_ = true;
  }
}

bool Emulator::tick(uint64_t tick_us) {
  last_tick_us_ = tick_us;
  const int64_t tick = static_cast<int64_t>(tick_index_);
  const Scenario& scenario = options_.scenario;
  // (before the board's tick: a relative window starts at the earliest the tick after the enable)
  const bool pressed = scenario.estop_pressed(tick, enabled_tick_);
  if (pressed && !board_.estop_pressed())
    board_.press_estop();
  else if (!pressed && board_.estop_pressed())
    board_.release_estop();
  board_.set_encoder_fault(scenario.encoder_fault_axis(tick, enabled_tick_));
  const uint8_t buttons = scenario.button_bits(tick, enabled_tick_);
  const Vec3 q = plant_.q(), qd = plant_.qd();
  int32_t counts[3];
  plant_.counts(counts);
  uint8_t state_bytes[proto::kStateSize];
  Address destination;
  const bool sent = board_.tick(counts, buttons, tick_us, state_bytes, destination);
  int32_t dac[3];
  board_.applied_dac(dac);
  const Vec3 effort = plant_.applied_effort(Vec3(dac[0], dac[1], dac[2]));
  if (enabled_tick_ < 0 && board_.enabled()) enabled_tick_ = tick;
  if (held_at_rest_ && board_.enabled()) {
    held_at_rest_ = false;
    EmulatorEvent event;
    event.kind = EmulatorEventKind::Released;
    emulator_event(event);
  }
  Vec3 hand = Vec3::Zero(), hand_target = Vec3::Zero();
  if (options_.hand.on) hand_force(tick, hand, hand_target);
  if (sent) {
    const proto::State& state = board_.last_state();
    if (options_.truth_rows) {
      TruthRow row;
      row.tick_index = tick_index_;
      row.tick_us = state.tick_us;
      row.seq = state.seq;
      row.cmd_seq = state.cmd_seq;
      row.cmd_state_seq = board_.has_in_force() ? board_.in_force().state_seq : 0;
      for (int i = 0; i < 3; ++i) {
        row.counts[i] = state.counts[i];
        row.dac[i] = dac[i];
        row.q[i] = q[i];
        row.qd[i] = qd[i];
        row.effort[i] = effort[i];
        row.hand_force[i] = hand[i];
        row.hand_target[i] = hand_target[i];
      }
      row.status = state.status;
      row.buttons = state.buttons;
      row.rx_errors = state.rx_errors;
      push_waiting_in_lockstep(truth_, row);
    }
    send_state(state_bytes, destination, state.seq);
  }
  if (!held_at_rest_) {
    bool ok;
    const bool constant = scenario.hand_force_on && scenario.hand_force_window.contains(tick, enabled_tick_);
    if (constant || options_.hand.on) {
      Vec3 external = Vec3::Zero();
      if (constant) external += plant_.tip_force_torque(scenario.hand_force);
      if (options_.hand.on) external += plant_.instrument_point_force_torque(options_.hand.grip, hand);
      ok = plant_.step(effort, options_.period_s, &external);
    } else {
      ok = plant_.step(effort, options_.period_s, nullptr);
    }
    if (!ok) {
      stats_.end = EndReason::Error;
      // Built once, on the way out of the loop (the run ends here).
      stats_.failure = "PlantError: the state became non-finite at t=" + std::to_string(plant_.time()) + " s";
      return false;
    }
  }
  ++tick_index_;
  stats_.ticks = tick_index_;
  const BoardCounters& counters = board_.counters();
  progress_.ticks.store(tick_index_, std::memory_order_relaxed);
  progress_.states_sent.store(counters.states_sent, std::memory_order_relaxed);
  progress_.commands_accepted.store(counters.commands_accepted, std::memory_order_relaxed);
  progress_.rx_errors.store(counters.rx_errors, std::memory_order_relaxed);
  progress_.status.store(board_.status(), std::memory_order_relaxed);
  progress_.seq.store(board_.seq(), std::memory_order_relaxed);
  const Vec3& now_q = plant_.q();
  for (int i = 0; i < 3; ++i) progress_.q[i].store(now_q[i], std::memory_order_relaxed);
  return sent;
}

void Emulator::hand_force(int64_t tick, Vec3& force, Vec3& target) {
  const Hand& hand = options_.hand;
  double t;
  if (hand.epoch_ns > 0) {
    t = static_cast<double>(rt::monotonic_ns() - hand.epoch_ns) * 1e-9;
  } else if (hand.start_on_request) {
    if (hand_start_tick_ < 0 && hand_start_requested_.load(std::memory_order_acquire)) {
      hand_start_tick_ = tick;
      EmulatorEvent event;
      event.kind = EmulatorEventKind::HandStarted;
      emulator_event(event);
    }
    t = hand_start_tick_ < 0 ? -1.0 : static_cast<double>(tick - hand_start_tick_) * options_.period_s;
  } else {
    t = enabled_tick_ < 0 ? -1.0 : static_cast<double>(tick - enabled_tick_) * options_.period_s;
  }
  Vec3 target_velocity;
  hand.target(t, target, target_velocity);
  if (held_at_rest_) {  // the mechanism is held: the hand does not act on it yet
    force.setZero();
    return;
  }
  const Vec3 point = plant_.instrument_point(hand.grip);
  const Vec3 point_velocity = plant_.instrument_point_velocity(hand.grip);
  force = hand.stiffness * (target - point) + hand.damping * (target_velocity - point_velocity);
  const double magnitude = force.norm();
  ++stats_.hand_ticks;
  stats_.hand_force_sum_sq += magnitude * magnitude;
  if (magnitude > stats_.hand_force_max) stats_.hand_force_max = magnitude;
}

// ---------------------------------------------------------------------- the wire
double Emulator::random_unit() {
  // xoshiro256** (Blackman & Vigna), 53 random bits.
  const uint64_t result = rotl(rng_[1] * 5, 7) * 9;
  const uint64_t t = rng_[1] << 17;
  rng_[2] ^= rng_[0];
  rng_[3] ^= rng_[1];
  rng_[1] ^= rng_[2];
  rng_[0] ^= rng_[3];
  rng_[2] ^= t;
  rng_[3] = rotl(rng_[3], 45);
  return static_cast<double>(result >> 11) * 0x1.0p-53;
}

uint64_t Emulator::random_below(uint64_t n) {
  return static_cast<uint64_t>(random_unit() * static_cast<double>(n)) % n;
}

void Emulator::send_state(const uint8_t* data, const Address& destination, uint32_t seq) {
  const int64_t release = delay_ns_ > 0 ? rt::monotonic_ns() + delay_ns_ : 0;
  if (!wire_active_) {
    put_on_wire(data, destination, release);
    return;
  }
  const WireOptions& wire = options_.wire;
  EmulatorEvent fault;
  fault.state_seq = seq;
  if (random_unit() < wire.loss) {
    fault.kind = EmulatorEventKind::StateLost;
    emulator_event(fault);
    return;
  }
  uint8_t bytes[proto::kStateSize];
  std::memcpy(bytes, data, sizeof bytes);
  if (random_unit() < wire.corrupt) {
    const uint64_t byte = 8 + random_below(proto::kStateSize - 8);
    bytes[byte] ^= static_cast<uint8_t>(1u << random_below(8));
    fault.kind = EmulatorEventKind::StateCorrupted;
    emulator_event(fault);
  }
  const bool duplicated = random_unit() < wire.duplicate;
  if (duplicated) {
    fault.kind = EmulatorEventKind::StateDuplicated;
    emulator_event(fault);
  }
  if (held_valid_) {
    // The STATE held back goes right after this one (and its duplicate).
    put_on_wire(bytes, destination, release);
    if (duplicated) put_on_wire(bytes, destination, release);
    held_valid_ = false;
    put_on_wire(held_.bytes, held_.destination, release);
    return;
  }
  if (random_unit() < wire.reorder) {
    std::memcpy(held_.bytes, bytes, sizeof bytes);
    held_.destination = destination;
    held_.size = proto::kStateSize;
    held_valid_ = true;
    fault.kind = EmulatorEventKind::StateReordered;
    emulator_event(fault);
    if (duplicated) put_on_wire(bytes, destination, release);  // the copy goes now
    return;
  }
  put_on_wire(bytes, destination, release);
  if (duplicated) put_on_wire(bytes, destination, release);
}

void Emulator::put_on_wire(const uint8_t* data, const Address& destination, int64_t release_ns) {
  Datagram datagram;
  datagram.release_ns = release_ns;
  datagram.destination = destination;
  datagram.size = proto::kStateSize;
  std::memcpy(datagram.bytes, data, proto::kStateSize);
  if (delay_ns_ <= 0) {
    transmit(datagram);
    return;
  }
  if (outbox_size_ == outbox_capacity_) {
    ++stats_.outbox_overflows;
    transmit(datagram);
    return;
  }
  outbox_[(outbox_head_ + outbox_size_) & (outbox_capacity_ - 1)] = datagram;
  ++outbox_size_;
}

void Emulator::flush_outbox(int64_t now_ns) {
  while (outbox_size_ > 0 && outbox_[outbox_head_].release_ns <= now_ns) {
    transmit(outbox_[outbox_head_]);
    outbox_head_ = (outbox_head_ + 1) & (outbox_capacity_ - 1);
    --outbox_size_;
  }
}

void Emulator::transmit(const Datagram& datagram) {
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_addr.s_addr = htonl(datagram.destination.ip);
  to.sin_port = htons(datagram.destination.port);
  const ssize_t sent =
      sendto(socket_, datagram.bytes, datagram.size, MSG_DONTWAIT, reinterpret_cast<sockaddr*>(&to), sizeof to);
  if (sent == static_cast<ssize_t>(datagram.size)) {
    ++stats_.datagrams_sent;
    return;
  }
  ++stats_.send_errors;  // e.g. ICMP port unreachable from a host that went away
  EmulatorEvent event;
  event.kind = EmulatorEventKind::SendError;
  event.error = sent < 0 ? errno : EMSGSIZE;
  event.destination = datagram.destination;
  emulator_event(event);
}

// ---------------------------------------------------------------------- events
void Emulator::board_event(const BoardEvent& event) {
  EmulatorEvent record;
  record.kind = EmulatorEventKind::Board;
  record.board = event;
  record.tick_index = tick_index_;
  push_waiting_in_lockstep(events_, record);
}

void Emulator::emulator_event(EmulatorEvent event) {
  event.tick_index = tick_index_;
  event.seq = board_.seq();
  event.tick_us = last_tick_us_;
  push_waiting_in_lockstep(events_, event);
}

}  // namespace arash::emu
