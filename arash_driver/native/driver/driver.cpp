#include "driver/driver.hpp"

#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstring>

#include "rt/text.hpp"

namespace arash::driver {

namespace proto = arash::protocol;

namespace {
constexpr const char* kJointNames[3] = {"phi", "psi", "d"};
constexpr int kSentHistory = 4096;  // COMMANDs remembered (by cmd_seq), ~4 s at 1 kHz

int64_t seconds_ns(double seconds) { return std::llround(seconds * 1e9); }

int ticks_of(double seconds, double period) {
  const long ticks = std::lround(seconds / period);
  return ticks < 1 ? 1 : static_cast<int>(ticks);
}

void copy_text(char* out, size_t size, const char* text) {
  if (size == 0) return;
  std::snprintf(out, size, "%s", text);
  text::make_valid_utf8(out);  // a cut never splits a character
}
}  // namespace

const char* command_kind_name(CommandKind kind) {
  switch (kind) {
    case CommandKind::None: return "none";
    case CommandKind::Control: return "control";
    case CommandKind::Zero: return "zero";
    case CommandKind::ZeroRejected: return "zero_rejected";
    case CommandKind::ZeroLockstep: return "zero_lockstep";
    case CommandKind::Keepalive: return "keepalive";
    case CommandKind::Hello: return "hello";
    case CommandKind::Stop: return "stop";
  }
  return "unknown";
}

const char* drop_name(Drop reason) {
  switch (reason) {
    case Drop::Invalid: return "invalid";
    case Drop::UnknownStamp: return "unknown_stamp";
    case Drop::TooOld: return "too_old";
    case Drop::Duplicate: return "duplicate";
    case Drop::Superseded: return "superseded";
    case Drop::WhileInactive: return "servo_while_inactive";
    case Drop::DatagramWhileInactive: return "datagram_while_inactive";
    case Drop::CrtkStamp: return "crtk_stamp";
    case Drop::Count: break;
  }
  return "unknown";
}

const char* fault_name(Fault reason) {
  switch (reason) {
    case Fault::Estop: return "estop";
    case Fault::EncoderFault: return "encoder_fault";
    case Fault::Watchdog: return "watchdog";
    case Fault::AmplifiersOff: return "amplifiers_off";
    case Fault::EnableTimeout: return "enable_timeout";
    case Fault::Speed: return "speed";
    case Fault::Link: return "link";
    case Fault::Count: break;
  }
  return "unknown";
}

DriverLogic::DriverLogic(const DriverConfig& config)
    : config_(config),
      drive_train_(config.calibration),
      tracker_(),
      clock_(config.clock_window, config.lockstep),
      velocity_filter_(config.velocity_filter_frequency, config.velocity_filter_damping, config.period),
      stamps_(static_cast<size_t>(config.stamp_history > 0 ? config.stamp_history : 1), 0),
      stamp_seqs_(stamps_.size(), 0u),
      sent_(kSentHistory) {
  std::snprintf(board_name_, sizeof board_name_, "%s", config.board_name);
  command_timeout_ticks_ = ticks_of(config.command_timeout, config.period);
  crtk_command_timeout_ticks_ = ticks_of(config.crtk_command_timeout, config.period);
  enable_timeout_ticks_ = ticks_of(config.enable_timeout, config.period);
  silence_disable_ticks_ = ticks_of(config.silence_disable, config.period);
  period_ns_ = std::llround(config.period * 1e9);
}

// ------------------------------------------------------------------ logging
void DriverLogic::log(Level level, const char* key, int64_t mono_ns, const char* format, ...) {
  ThrottleSlot* slot = nullptr;
  for (auto& candidate : throttle_) {
    if (candidate.key[0] == 0 || std::strncmp(candidate.key, key, sizeof candidate.key) == 0) {
      slot = &candidate;
      break;
    }
  }
  const int64_t period_ns = std::llround(config_.log_throttle * 1e9);
  if (slot != nullptr && slot->key[0] != 0 && mono_ns - slot->last_ns < period_ns) {
    ++slot->suppressed;
    return;
  }
  uint64_t skipped = 0;
  if (slot != nullptr) {
    if (slot->key[0] == 0) copy_text(slot->key, sizeof slot->key, key);
    skipped = slot->suppressed;
    slot->suppressed = 0;
    slot->last_ns = mono_ns;
  }
  LogRecord& record = logs_[(log_head_ + log_count_) % kLogRing];
  if (log_count_ == kLogRing) {  // nobody drained: the oldest line goes
    log_head_ = (log_head_ + 1) % kLogRing;
  } else {
    ++log_count_;
  }
  record.mono_ns = mono_ns;
  record.level = level;
  copy_text(record.key, sizeof record.key, key);
  va_list args;
  va_start(args, format);
  int used = std::vsnprintf(record.text, sizeof record.text, format, args);
  va_end(args);
  if (skipped > 0 && used >= 0 && static_cast<size_t>(used) < sizeof record.text)
    std::snprintf(record.text + used, sizeof record.text - static_cast<size_t>(used),
                  " (%llu more since the last report)", static_cast<unsigned long long>(skipped));
  text::make_valid_utf8(record.text);  // it crosses into Python as a str
}

bool DriverLogic::pop_log(LogRecord& record) {
  if (log_count_ == 0) return false;
  record = logs_[log_head_];
  log_head_ = (log_head_ + 1) % kLogRing;
  --log_count_;
  return true;
}

void DriverLogic::set_state(OperatingState state) {
  if (state == op_state_) return;
  op_state_ = state;
  state_changed_ = true;
  flags_dirty_ = true;
  if (state != OperatingState::Enabled) enable_confirmed_ = false;
}

bool DriverLogic::take_state_change(OperatingState& state) {
  if (!state_changed_) return false;
  state_changed_ = false;
  state = op_state_;
  return true;
}

void DriverLogic::fault(Fault reason, int64_t mono_ns, const char* format, ...) {
  if (op_state_ == OperatingState::Fault) return;
  stats_.faults[static_cast<int>(reason)].add();
  va_list args;
  va_start(args, format);
  std::vsnprintf(fault_reason_, sizeof fault_reason_, format, args);
  va_end(args);
  text::make_valid_utf8(fault_reason_);
  set_state(OperatingState::Fault);
  char key[24];
  std::snprintf(key, sizeof key, "fault:%s", fault_name(reason));
  log(Level::Error, key, mono_ns, "FAULT: %s; amplifiers off, zero current", fault_reason_);
}

// ------------------------------------------------------------------ lifecycle
void DriverLogic::set_active(bool active, int64_t mono_ns) {
  if (active && !active_) {
    tracker_.reset();
    clock_.reset();
    velocity_filter_.reset();
    std::fill(stamps_.begin(), stamps_.end(), 0);
    std::fill(stamp_seqs_.begin(), stamp_seqs_.end(), 0u);
    has_tick_time_ = false;
    has_last_state_ = false;
    has_last_answer_ = false;
    link_lost_ = false;
    has_stream_ = false;
    has_latest_ = false;
    external_valid_ = false;
    has_answered_ = false;  // a new stream: its seqs may start anywhere (a restarted board)
  }
  if (!active && op_state_ == OperatingState::Enabled) set_state(OperatingState::Disabled);
  active_ = active;
}

// ------------------------------------------------------------------ STATEs
bool DriverLogic::on_datagram(const uint8_t* data, size_t size, bool from_board, const char* source, int64_t receive_ns,
                              int64_t mono_ns, Sample& sample) {
  stats_.datagrams.add();
  if (!from_board) {
    stats_.foreign.add();
    log(Level::Warn, "foreign", mono_ns, "dropped a datagram from %s: the board is %s", source ? source : "?",
        board_name_);
    return false;
  }
  if (!active_) {
    stats_.commands_dropped[static_cast<int>(Drop::DatagramWhileInactive)].add();
    return false;
  }
  proto::State state;
  const proto::Reason reason = proto::decode_state(data, size, state);
  if (reason != proto::Reason::Ok) {
    stats_.invalid[static_cast<int>(reason)].add();
    char key[24];
    std::snprintf(key, sizeof key, "invalid:%s", proto::reason_name(reason));
    log(Level::Warn, key, mono_ns, "dropped an invalid STATE: invalid packet (%s)", proto::reason_name(reason));
    return false;
  }
  stats_.board_rx_errors.add(state.rx_errors);
  if (state.seq == 0) {
    stats_.invalid_seq0.add();
    log(Level::Warn, "invalid:seq0", mono_ns, "dropped a STATE with seq 0 (never sent)");
    return false;
  }
  const SequenceTracker::Verdict verdict = tracker_.classify(state.seq);
  int64_t lost = 0;
  switch (verdict.kind) {
    case SequenceTracker::Kind::Duplicate:
      stats_.duplicated.add();
      log(Level::Warn, "duplicate", mono_ns, "dropped a duplicated STATE seq %u", state.seq);
      return false;
    case SequenceTracker::Kind::Reordered:
      stats_.reordered.add();
      if (verdict.lost < 0) stats_.lost.sub();  // it had been counted as lost
      log(Level::Warn, "reordered", mono_ns, "dropped a late STATE seq %u (newest %u)", state.seq, tracker_.newest());
      return false;
    case SequenceTracker::Kind::Jump:
      stats_.seq_jumps.add();
      log(Level::Warn, "seq_jump", mono_ns,
          "dropped STATE seq %u: more than %d ahead of the newest (%u), not counted lost (%d in a row restart "
          "the stream)",
          state.seq, tracker_.window(), tracker_.newest(), tracker_.resync_after());
      return false;
    case SequenceTracker::Kind::Resync:
      stats_.resyncs.add();
      clock_.reset();
      velocity_filter_.reset();
      std::fill(stamps_.begin(), stamps_.end(), 0);
      std::fill(stamp_seqs_.begin(), stamp_seqs_.end(), 0u);
      external_valid_ = false;
      has_answered_ = false;
      log(Level::Warn, "resync", mono_ns,
          "STATE seq restarted at %u (%d in a row outside the window): a rebooted board? stream restarted", state.seq,
          tracker_.resync_after());
      break;
    case SequenceTracker::Kind::New:
      lost = verdict.lost;
      if (lost > 0) {
        stats_.lost.add(static_cast<uint64_t>(lost));
        log(Level::Warn, "lost", mono_ns, "%lld STATE(s) lost before seq %u", static_cast<long long>(lost), state.seq);
      }
      break;
  }

  // ---- accept
  stats_.states.add();
  if (link_lost_) {
    link_lost_ = false;
    log(Level::Info, "link", mono_ns, "link restored: STATE seq %u", state.seq);
  }
  if (!has_stream_) {
    has_stream_ = true;
    stream_start_mono_ = mono_ns;
    stream_first_seq_ = state.seq;
  } else if (contended_ && mono_ns - stream_start_mono_ >= seconds_ns(config_.contention_window)) {
    contended_ = false;
    log(Level::Info, "contention", mono_ns,
        "STATEs have flowed for %.1f s: the board %s answers this driver again; enable allowed",
        config_.contention_window, board_name_);
  }
  if (state.rx_errors > 0)
    log(Level::Warn, "board_rx_errors", mono_ns,
        "the board counted %u invalid or foreign datagrams before STATE %u (another host sending it COMMANDs "
        "while this one holds it? protocol.md rule 7)",
        static_cast<unsigned>(state.rx_errors), state.seq);
  has_last_state_ = true;
  last_state_mono_ = mono_ns;
  const bool anchoring = !clock_.anchored();
  sample.seq = state.seq;
  sample.tick_us = state.tick_us;
  sample.receive_ns = receive_ns;
  sample.stamp_ns = clock_.map(state.tick_us, receive_ns);
  if (anchoring)
    log(Level::Info, "clock", mono_ns, "clock: STATE seq %u tick_us %llu -> stamp %lld ns (offset %lld ns, %s)",
        state.seq, static_cast<unsigned long long>(state.tick_us), static_cast<long long>(sample.stamp_ns),
        static_cast<long long>(clock_.offset_ns()), config_.lockstep ? "fixed (lock-step)" : "min over a window");
  // The filter and the trajectory time step by board ticks (seq), not by tick_us: an emulator
  // stall pauses the world while tick_us jumps; a step over the jump would read as a stop.
  const int64_t ticks = 1 + lost;
  const double dt = static_cast<double>(ticks) * config_.period;
  tick_time_ns_ = has_tick_time_ ? tick_time_ns_ + ticks * period_ns_ : sample.stamp_ns;
  has_tick_time_ = true;
  sample.tick_time_ns = tick_time_ns_;
  for (int i = 0; i < 3; ++i) sample.position[i] = drive_train_.counts_to_joint(i, state.counts[i]);
  velocity_filter_.update(sample.position, dt, sample.velocity);
  effort_in_force(state, mono_ns, sample);
  stamps_[static_cast<size_t>(stamp_next_)] = sample.stamp_ns;
  stamp_seqs_[static_cast<size_t>(stamp_next_)] = state.seq;
  stamp_next_ = (stamp_next_ + 1) % static_cast<int>(stamps_.size());
  ticks_since_command_ += 1;
  on_status(state, sample.velocity, mono_ns);
  sample.op_state = op_state_;
  sample.status = state.status;
  sample.buttons = state.buttons;
  latest_ = sample;
  has_latest_ = true;
  return true;
}

void DriverLogic::effort_in_force(const proto::State& state, int64_t mono_ns, Sample& sample) {
  for (double& value : sample.effort) value = 0.0;
  sample.freshness = -1;
  const SentRecord* record = nullptr;
  if (state.cmd_seq != 0) {
    const SentRecord& candidate = sent_[state.cmd_seq % kSentHistory];
    if (candidate.cmd_seq == state.cmd_seq) record = &candidate;
  }
  if (record != nullptr && record->state_seq != 0) {
    const int64_t freshness = proto::seq_packets_between(state.seq, record->state_seq);
    sample.freshness = static_cast<int32_t>(freshness < 0 ? -1 : (freshness > 1000000 ? 1000000 : freshness));
    const int64_t bin = freshness < 0 ? 0 : (freshness >= kFreshnessBins - 1 ? kFreshnessBins - 1 : freshness);
    stats_.freshness[bin].add();
  }
  if (!(state.status & proto::kStatusEnabled) || state.cmd_seq == 0) return;
  if (record == nullptr) {
    log(Level::Warn, "unknown_cmd", mono_ns,
        "STATE seq %u names COMMAND %u, not one of this driver's: effort in force unknown, reported as 0", state.seq,
        state.cmd_seq);
    return;
  }
  for (int i = 0; i < 3; ++i) sample.effort[i] = record->effort[i];
}

void DriverLogic::on_status(const proto::State& state, const double velocity[3], int64_t mono_ns) {
  const uint16_t status = state.status;
  const uint16_t rising = static_cast<uint16_t>(status & ~status_);
  status_ = status;
  acknowledged_ &= status;  // a latch that cleared is no longer acknowledged
  if (rising & proto::kStatusWatchdog) stats_.watchdog_trips.add();
  if (rising & proto::kStatusEstop) stats_.estop_presses.add();
  if (rising & proto::kStatusEncoderFault) stats_.encoder_faults.add();
  if (status & proto::kStatusEstop) {
    fault(Fault::Estop, mono_ns, "e-stop pressed (board status bit 2)");
  } else if (status & proto::kStatusEncoderFault) {
    fault(Fault::EncoderFault, mono_ns, "encoder fault (board status bit 3)");
  } else if (status & proto::kStatusWatchdog & ~acknowledged_) {
    fault(Fault::Watchdog, mono_ns, "board watchdog tripped (status bit 1): no COMMAND for 20 ticks");
  }
  if (op_state_ != OperatingState::Enabled) return;
  if (status & proto::kStatusEnabled) {
    enable_confirmed_ = true;
  } else if (enable_confirmed_) {
    fault(Fault::AmplifiersOff, mono_ns, "the board turned the amplifiers off (status 0x%04x)", status);
    return;
  } else if (++enable_ticks_ > enable_timeout_ticks_) {
    fault(Fault::EnableTimeout, mono_ns, "the board did not enable the amplifiers within %d ticks (status 0x%04x)",
          enable_timeout_ticks_, status);
    return;
  }
  char axes[160] = {0};
  size_t used = 0;
  for (int i = 0; i < 3; ++i) {
    if (std::fabs(velocity[i]) > config_.velocity_limit[i]) {
      const int n = std::snprintf(axes + used, sizeof axes - used, "%s|qd_%s| = %.4g > %.4g", used ? ", " : "",
                                  kJointNames[i], std::fabs(velocity[i]), config_.velocity_limit[i]);
      if (n > 0) used += static_cast<size_t>(n) < sizeof axes - used ? static_cast<size_t>(n) : sizeof axes - used - 1;
    }
  }
  if (used > 0) {
    stats_.speed_guard_trips.add();
    fault(Fault::Speed, mono_ns, "speed guard: %s", axes);
  }
}

// ------------------------------------------------------------------ commands
bool DriverLogic::can_answer(uint32_t seq) const { return !has_answered_ || proto::seq_newer(seq, newest_answered_); }

void DriverLogic::mark_answered(uint32_t seq, int64_t mono_ns) {
  if (!has_answered_ || proto::seq_newer(seq, newest_answered_)) newest_answered_ = seq;
  has_answered_ = true;
  has_last_answer_ = true;
  last_answer_mono_ = mono_ns;
}

void DriverLogic::build(uint32_t state_seq, const double effort[3], CommandKind kind, int64_t mono_ns, bool hello,
                        Outgoing& out) {
  proto::Command& command = out.command;
  if (op_state_ == OperatingState::Enabled && !hello) {
    // RESET_FAULT + ENABLE until the board shows its amplifiers on: clears a latched watchdog
    // trip or released e-stop that reset_fault acknowledged.
    command.flags = static_cast<uint16_t>(proto::kFlagEnable | (enable_confirmed_ ? 0 : proto::kFlagResetFault));
    for (int i = 0; i < 3; ++i) {
      int32_t code = drive_train_.effort_to_dac(i, effort[i]);
      // One code nearer zero where rounding would pass the effort limit.
      if (std::fabs(code * drive_train_.effort_per_code(i)) > config_.effort_limit[i]) code -= (code > 0) - (code < 0);
      // The console's rating, whatever the parameters say (console.yaml's calibration).
      const int32_t cap = config_.rated_dac_limit[i];
      if (code > cap || code < -cap) {
        stats_.rated_cap[i].add();
        code = code > 0 ? cap : -cap;
      }
      command.dac[i] = static_cast<int16_t>(code);
      out.effort[i] = drive_train_.dac_to_effort(i, code);
    }
  } else {
    // A hello carries RESET_FAULT so that a restarted driver on a fixed local port is not
    // locked out by the board's last accepted seq (protocol.md, board behaviour 2).
    command.flags = (hello || reset_pulse_) ? proto::kFlagResetFault : 0;
    reset_pulse_ = false;
    for (int i = 0; i < 3; ++i) {
      command.dac[i] = 0;
      out.effort[i] = 0.0;
    }
  }
  cmd_seq_ = proto::seq_next(cmd_seq_);
  command.seq = cmd_seq_;
  command.state_seq = state_seq;
  SentRecord& record = sent_[cmd_seq_ % kSentHistory];
  record.cmd_seq = cmd_seq_;
  record.state_seq = state_seq;
  for (int i = 0; i < 3; ++i) record.effort[i] = out.effort[i];
  has_last_send_ = true;
  last_send_mono_ = mono_ns;
  flags_dirty_ = false;
  out.kind = kind;
  stats_.commands_sent[static_cast<int>(kind)].add();
  proto::encode_command(command, out.bytes);
}

void DriverLogic::safe_effort(const double requested[3], int64_t mono_ns, double out[3]) {
  if (op_state_ != OperatingState::Enabled) {
    for (int i = 0; i < 3; ++i) out[i] = 0.0;
    return;
  }
  bool clamped = false;
  for (int i = 0; i < 3; ++i) {
    const double limit = config_.effort_limit[i];
    out[i] = requested[i];
    if (std::fabs(out[i]) > limit) {
      stats_.effort_clamped[i].add();
      out[i] = out[i] > 0 ? limit : -limit;
      clamped = true;
    }
  }
  if (clamped)
    log(Level::Warn, "clamp", mono_ns, "effort [%.6g, %.6g, %.6g] clamped to the limits [%.6g, %.6g, %.6g]",
        requested[0], requested[1], requested[2], config_.effort_limit[0], config_.effort_limit[1],
        config_.effort_limit[2]);
  if (!has_latest_) return;
  const double* q = latest_.position;
  char names[32] = {0};
  size_t used = 0;
  for (int i = 0; i < 3; ++i) {
    const bool pushing_out = (q[i] >= config_.joint_upper[i] - config_.guard_margin[i] && out[i] > 0) ||
                             (q[i] <= config_.joint_lower[i] + config_.guard_margin[i] && out[i] < 0);
    if (pushing_out) {
      stats_.joint_guard[i].add();
      out[i] = 0.0;
      const int n = std::snprintf(names + used, sizeof names - used, "%s%s", used ? ", " : "", kJointNames[i]);
      if (n > 0 && static_cast<size_t>(n) < sizeof names - used) used += static_cast<size_t>(n);
    }
  }
  if (used > 0)
    log(Level::Warn, "joint_guard", mono_ns,
        "joint-limit guard: effort on %s pushing out of the travel at q = [%.6g, %.6g, %.6g] set to 0", names, q[0],
        q[1], q[2]);
}

bool DriverLogic::seq_of_stamp(int64_t stamp_ns, uint32_t& seq) const {
  for (size_t i = 0; i < stamps_.size(); ++i) {
    if (stamp_seqs_[i] != 0 && stamps_[i] == stamp_ns) {
      seq = stamp_seqs_[i];
      return true;
    }
  }
  return false;
}

void DriverLogic::note_controller(int64_t mono_ns) {
  has_command_ = true;
  last_command_mono_ = mono_ns;
  ticks_since_command_ = 0;
  controller_was_active_ = true;
  silence_pending_ = false;
}

bool DriverLogic::reject_invalid_effort(const double effort[3], const char* error, int64_t mono_ns) {
  char why[96] = {0};
  if (error != nullptr && error[0] != 0) {
    copy_text(why, sizeof why, error);
  } else if (!(std::isfinite(effort[0]) && std::isfinite(effort[1]) && std::isfinite(effort[2]))) {
    std::snprintf(why, sizeof why, "effort has a non-finite entry: [%g, %g, %g]", effort[0], effort[1], effort[2]);
  }
  if (why[0] == 0) return false;
  // Counted and logged (one line per log_throttle, with how many since), and nothing else: an
  // invalid message names no STATE and may come from anyone on the domain, so it never replaces
  // or invalidates the newest valid effort (a flood beside a real controller must not zero its
  // current); with no valid effort kept the answer is zero current anyway.
  stats_.commands_dropped[static_cast<int>(Drop::Invalid)].add();
  const unsigned long long total = stats_.commands_dropped[static_cast<int>(Drop::Invalid)].get();
  if (external_valid_)
    log(Level::Warn, "invalid_command", mono_ns,
        "rejected servo_jf: %s; the valid effort for STATE %u stays in use (%llu invalid so far)", why, external_seq_,
        total);
  else
    log(Level::Warn, "invalid_command", mono_ns,
        "rejected servo_jf: %s; no valid effort: zero current (%llu invalid so far)", why, total);
  return true;
}

bool DriverLogic::keep_external(uint32_t seq, const double effort[3], int64_t mono_ns) {
  if (has_latest_) {
    // Its age when it can first be sent: at the newest STATE if that is still unanswered
    // (lock-step waits for it), else at the next one.
    const int64_t age = proto::seq_packets_between(latest_.seq, seq) + (can_answer(latest_.seq) ? 0 : 1);
    if (age > config_.max_command_age) {
      stats_.commands_dropped[static_cast<int>(Drop::TooOld)].add();
      log(Level::Warn, "too_old", mono_ns, "dropped servo_jf for STATE %u: %lld samples old > max_command_age %d", seq,
          static_cast<long long>(age), config_.max_command_age);
      return false;
    }
  }
  if (external_valid_ && seq == external_seq_) {
    stats_.commands_dropped[static_cast<int>(Drop::Duplicate)].add();
    log(Level::Warn, "duplicate_command", mono_ns, "dropped servo_jf: an effort for STATE %u was already taken", seq);
    return false;
  }
  if (external_valid_ && !proto::seq_newer(seq, external_seq_)) {
    stats_.commands_dropped[static_cast<int>(Drop::Superseded)].add();
    log(Level::Warn, "superseded", mono_ns, "dropped servo_jf for STATE %u: the effort kept (STATE %u) is newer", seq,
        external_seq_);
    return false;
  }
  external_valid_ = true;
  external_by_arrival_ = false;
  external_seq_ = seq;
  for (int i = 0; i < 3; ++i) external_effort_[i] = effort[i];
  note_controller(mono_ns);
  return true;
}

void DriverLogic::offer_effort(int64_t stamp_ns, const double effort[3], const char* error, int64_t mono_ns,
                               bool by_arrival) {
  if (!active_) {
    stats_.commands_dropped[static_cast<int>(Drop::WhileInactive)].add();
    return;
  }
  if (reject_invalid_effort(effort, error, mono_ns)) return;
  // Lock-step: any well-formed effort means a controller is commanding, even one dropped below
  // (late, duplicate): the driver then waits for its answers, which paces the board to it.
  if (config_.lockstep && !by_arrival) note_controller(mono_ns);
  if (by_arrival) {
    offer_effort_by_arrival(stamp_ns, effort, mono_ns);
    return;
  }
  // The stamp-matched path: the stamp names the measured_js (so the STATE) it was computed from.
  uint32_t seq = 0;
  if (!seq_of_stamp(stamp_ns, seq)) {
    stats_.commands_dropped[static_cast<int>(Drop::UnknownStamp)].add();
    log(Level::Warn, "unknown_stamp", mono_ns,
        "dropped servo_jf: stamp %lld is not one of the last %d measured_js stamps", static_cast<long long>(stamp_ns),
        config_.stamp_history);
    return;
  }
  keep_external(seq, effort, mono_ns);
}

void DriverLogic::offer_effort_by_arrival(int64_t stamp_ns, const double effort[3], int64_t mono_ns) {
  // CRTK: the stamp is the client's clock, naming no STATE; the effort stands for the newest
  // STATE at its arrival and ages from then (external_usable).
  const double skew = has_latest_ ? static_cast<double>(stamp_ns - latest_.stamp_ns) * 1e-9 : 0.0;
  if (!has_latest_ || (!config_.lockstep && std::fabs(skew) > config_.crtk_stamp_window)) {
    stats_.commands_dropped[static_cast<int>(Drop::CrtkStamp)].add();
    log(Level::Warn, "crtk_stamp", mono_ns,
        has_latest_ ? "dropped a CRTK effort (servo_jf without names / servo_cf): its stamp is %.3f s from the "
                      "newest measured_js stamp (crtk_stamp_window %.3f s)"
                    : "dropped a CRTK effort (servo_jf without names / servo_cf): no measurement yet (%.3f s, "
                      "crtk_stamp_window %.3f s)",
        skew, config_.crtk_stamp_window);
    return;
  }
  external_valid_ = true;
  external_by_arrival_ = true;
  crtk_fresh_ = true;
  external_seq_ = latest_.seq;
  for (int i = 0; i < 3; ++i) external_effort_[i] = effort[i];
  stats_.crtk_efforts.add();
  note_controller(mono_ns);
}

bool DriverLogic::external_usable(uint32_t seq, int64_t mono_ns) const {
  if (!external_valid_ || !has_command_) return false;
  if (external_by_arrival_) {
    // Aged by arrival, not in samples: a CRTK client commands at its own rate (200 Hz is 5
    // samples between efforts).
    if (config_.lockstep) return ticks_since_command_ <= crtk_command_timeout_ticks_;
    return static_cast<double>(mono_ns - last_command_mono_) <= config_.crtk_command_timeout * 1e9;
  }
  const int64_t age = proto::seq_packets_between(seq, external_seq_);
  if (age < 0 || age > config_.max_command_age) return false;
  if (config_.lockstep) return ticks_since_command_ <= command_timeout_ticks_;
  return static_cast<double>(mono_ns - last_command_mono_) <= config_.command_timeout * 1e9;
}

bool DriverLogic::awaiting_external(uint32_t seq, int64_t mono_ns) const {
  if (!has_command_ || !can_answer(seq)) return false;
  if (external_valid_ && external_seq_ == seq) return false;  // its answer is here
  if (external_by_arrival()) {
    // Real time: a CRTK client answers no STATE in particular, it is never waited for. Lock-step:
    // the board is paced to a client that commands (wall time), one STATE per CRTK effort.
    return config_.lockstep && !crtk_fresh_ &&
           static_cast<double>(mono_ns - last_command_mono_) <= config_.crtk_command_timeout * 1e9;
  }
  if (config_.lockstep) return ticks_since_command_ <= command_timeout_ticks_;
  // Real time: only a controller that commands the amplifiers now is worth waiting for.
  return config_.external_wait > 0.0 && op_state_ == OperatingState::Enabled &&
         static_cast<double>(mono_ns - last_command_mono_) <= config_.command_timeout * 1e9;
}

bool DriverLogic::answer(const Sample& sample, const double* in_core_effort, bool lockstep_timeout, int64_t mono_ns,
                         Outgoing& out, const double* added_effort) {
  static const double kZero[3] = {0.0, 0.0, 0.0};
  const uint32_t seq = sample.seq;
  if (!can_answer(seq)) return false;
  const bool added_finite =
      added_effort == nullptr ||
      (std::isfinite(added_effort[0]) && std::isfinite(added_effort[1]) && std::isfinite(added_effort[2]));
  if (in_core_effort != nullptr) {
    if (!(std::isfinite(in_core_effort[0]) && std::isfinite(in_core_effort[1]) && std::isfinite(in_core_effort[2])) ||
        !added_finite) {
      stats_.commands_dropped[static_cast<int>(Drop::Invalid)].add();
      log(Level::Error, "invalid_command:core", mono_ns,
          "rejected the in-core controller's effort (or the eye's added to it: non-finite); zero current");
      mark_answered(seq, mono_ns);
      build(seq, kZero, CommandKind::ZeroRejected, mono_ns, false, out);
      return true;
    }
    double requested[3];
    for (int i = 0; i < 3; ++i) requested[i] = in_core_effort[i] + (added_effort ? added_effort[i] : 0.0);
    double safe[3];
    safe_effort(requested, mono_ns, safe);
    mark_answered(seq, mono_ns);
    build(seq, safe, CommandKind::Control, mono_ns, false, out);
    return true;
  }
  if (lockstep_timeout) {
    stats_.lockstep_timeouts.add();
    log(Level::Warn, "lockstep_timeout", mono_ns, "lock-step: no controller answer for STATE %u in time: zero current",
        seq);
    mark_answered(seq, mono_ns);
    build(seq, kZero, CommandKind::ZeroLockstep, mono_ns, false, out);
    return true;
  }
  if (external_usable(seq, mono_ns)) {
    if (!added_finite) {
      stats_.commands_dropped[static_cast<int>(Drop::Invalid)].add();
      log(Level::Error, "invalid_command:eye", mono_ns, "rejected the eye's effort (non-finite); zero current");
      mark_answered(seq, mono_ns);
      build(seq, kZero, CommandKind::ZeroRejected, mono_ns, false, out);
      return true;
    }
    double requested[3];
    for (int i = 0; i < 3; ++i) requested[i] = external_effort_[i] + (added_effort ? added_effort[i] : 0.0);
    double safe[3];
    safe_effort(requested, mono_ns, safe);
    if (external_sent_for_ == external_seq_) stats_.external_reused.add();
    external_sent_for_ = external_seq_;
    crtk_fresh_ = false;
    mark_answered(seq, mono_ns);
    // A CRTK effort names no STATE: it goes out for the newest one at its arrival, except in
    // lock-step, where the board waits for the answer to this very STATE (one effort, one STATE).
    build(external_by_arrival_ && config_.lockstep ? seq : external_seq_, safe, CommandKind::Control, mono_ns, false,
          out);
    return true;
  }
  if (op_state_ == OperatingState::Enabled) {
    if (controller_was_active_) {
      controller_was_active_ = false;
      stats_.command_timeouts.add();
      silence_pending_ = true;
      silence_since_mono_ = mono_ns;
      silence_since_ticks_ = ticks_since_command_;
      if (external_by_arrival_)
        log(Level::Warn, "command_timeout", mono_ns,
            "command timeout: no CRTK effort (servo_jf without names, servo_cf) within crtk_command_timeout %.1f ms "
            "while enabled: zero current",
            config_.crtk_command_timeout * 1e3);
      else
        log(Level::Warn, "command_timeout", mono_ns,
            "command timeout: no usable servo_jf within %.1f ms (max_command_age %d samples) while enabled: zero "
            "current",
            config_.command_timeout * 1e3, config_.max_command_age);
    }
    if (has_command_) stats_.timeout_ticks.add();
    // Lock-step counts the silence in ticks, as command_timeout: a loaded machine's wall time
    // must not decide a lock-step run.
    const bool silent_long_enough =
        config_.lockstep ? ticks_since_command_ - silence_since_ticks_ >= silence_disable_ticks_
                         : static_cast<double>(mono_ns - silence_since_mono_) >= config_.silence_disable * 1e9;
    if (silence_pending_ && silent_long_enough) {
      silence_pending_ = false;
      stats_.silence_disables.add();
      set_state(OperatingState::Disabled);
      log(Level::Warn, "silence_disable", mono_ns,
          "DISABLED: the controller has been silent for %.3f s (silence_disable): amplifiers off; call enable to "
          "turn them on again",
          config_.silence_disable);
      mark_answered(seq, mono_ns);
      build(seq, kZero, CommandKind::Keepalive, mono_ns, false, out);
      return true;
    }
    mark_answered(seq, mono_ns);
    build(seq, kZero, CommandKind::Zero, mono_ns, false, out);
    return true;
  }
  controller_was_active_ = false;
  silence_pending_ = false;
  const bool keepalive_due =
      !has_last_send_ || static_cast<double>(mono_ns - last_send_mono_) >= config_.keepalive_period * 1e9;
  if (config_.lockstep || flags_dirty_ || keepalive_due) {
    mark_answered(seq, mono_ns);
    build(seq, kZero, CommandKind::Keepalive, mono_ns, false, out);
    return true;
  }
  return false;
}

// ------------------------------------------------------------------ timer, requests
int64_t DriverLogic::link_reference() const {
  if (!has_last_state_) return INT64_MIN;
  // Lock-step: the board waits for the driver's answer, so silence counts from the later of
  // the last STATE and the last answer to one.
  if (config_.lockstep && has_last_answer_ && last_answer_mono_ > last_state_mono_) return last_answer_mono_;
  return last_state_mono_;
}

bool DriverLogic::link_up(int64_t mono_ns) const {
  const int64_t reference = link_reference();
  return reference != INT64_MIN && static_cast<double>(mono_ns - reference) <= config_.link_timeout * 1e9;
}

void DriverLogic::on_link_lost(int64_t mono_ns, int64_t reference) {
  link_lost_ = true;
  const bool rule7 = !config_.lockstep;  // lock-step is one host, and its board waits for it
  const int64_t lasted = last_state_mono_ - stream_start_mono_;
  // (A stream that began with the board's first STATE had no host before it.)
  const bool young = has_stream_ && lasted < seconds_ns(config_.contention_window) && stream_first_seq_ != 1;
  has_stream_ = false;
  const bool enabled = op_state_ == OperatingState::Enabled;
  if (rule7 && young && !enabled) {
    // Not this driver's board: another host had it first and took its STATEs back (or the
    // board paused in this stream's first moments). Back off rather than fight over the STATE
    // destination; never enabled on this stream, there is nothing to FAULT.
    contended_ = true;
    stats_.contention_backoffs.add();
    log(Level::Warn, "contention", mono_ns,
        "the board %s stopped sending STATEs %.0f ms after they began, while this driver was not enabled: "
        "another host is using it (protocol.md: STATEs go to the most recent COMMAND's source); backing off: "
        "a hello every %.1f s, enable refused until STATEs flow for %.1f s",
        board_name_, static_cast<double>(lasted) / 1e6, config_.contention_backoff, config_.contention_window);
    return;
  }
  if (rule7 && contended_ && !enabled) return;  // backing off already: the other host's board
  fault(Fault::Link, mono_ns, "link lost: no STATE for %.0f ms (link_timeout %.0f ms)%s",
        static_cast<double>(mono_ns - reference) / 1e6, config_.link_timeout * 1e3,
        rule7 && !enabled ? "; another host may have taken the board" : "");
}

bool DriverLogic::reclaim_stream(int64_t mono_ns, Outgoing& out) {
  static const double kZero[3] = {0.0, 0.0, 0.0};
  // This driver's stream paused while it does not hold the board (DISABLED, FAULT, or enabled
  // before the board showed its amplifiers on: another host's hello may land between the
  // enable and its first COMMAND): that host's COMMAND may have taken the STATE destination
  // (no holder: rule 7 does not stop it). Take it back.
  if (config_.lockstep) return false;
  const bool established =
      has_stream_ && last_state_mono_ - stream_start_mono_ >= seconds_ns(config_.contention_window);
  const bool holding = op_state_ == OperatingState::Enabled && enable_confirmed_;
  const int64_t reclaim_ns = seconds_ns(config_.reclaim_after);
  if (!established || holding || mono_ns - last_state_mono_ < reclaim_ns ||
      (has_last_reclaim_ && mono_ns - last_reclaim_mono_ < reclaim_ns))
    return false;
  has_last_reclaim_ = true;
  last_reclaim_mono_ = mono_ns;
  stats_.reclaims.add();
  log(Level::Warn, "reclaim", mono_ns,
      "no STATE for %.0f ms while not holding the board: another host's COMMAND may have taken its STATE "
      "destination; a keepalive to take it back",
      static_cast<double>(mono_ns - last_state_mono_) / 1e6);
  // At most one COMMAND per STATE: it answers the newest STATE if that is unanswered.
  const uint32_t seq = has_latest_ && can_answer(latest_.seq) ? latest_.seq : 0;
  if (seq != 0) mark_answered(seq, mono_ns);
  // (enabled, unconfirmed: zero current with ENABLE, what the enable sends anyway)
  build(seq, kZero, op_state_ == OperatingState::Enabled ? CommandKind::Zero : CommandKind::Keepalive, mono_ns, false,
        out);
  return true;
}

bool DriverLogic::housekeeping(int64_t mono_ns, Outgoing& out) {
  static const double kZero[3] = {0.0, 0.0, 0.0};
  if (!active_) return false;
  const int64_t reference = link_reference();
  if (reference != INT64_MIN && !link_up(mono_ns) && !link_lost_) on_link_lost(mono_ns, reference);
  if (link_up(mono_ns)) return reclaim_stream(mono_ns, out);
  const double period = !config_.lockstep && contended_ ? config_.contention_backoff : config_.keepalive_period;
  if (!has_last_send_ || static_cast<double>(mono_ns - last_send_mono_) >= period * 1e9) {
    build(0, kZero, CommandKind::Hello, mono_ns, true, out);
    return true;
  }
  return false;
}

bool DriverLogic::stop_command(int64_t mono_ns, Outgoing& out) {
  static const double kZero[3] = {0.0, 0.0, 0.0};
  char ignored[8];
  request_disable(mono_ns, ignored, sizeof ignored);
  if (!has_last_send_) return false;
  const uint32_t seq = has_latest_ && can_answer(latest_.seq) ? latest_.seq : 0;
  if (seq != 0) mark_answered(seq, mono_ns);
  build(seq, kZero, CommandKind::Stop, mono_ns, false, out);
  return true;
}

void DriverLogic::note_send_error(int64_t mono_ns, int error_number) {
  stats_.send_errors.add();
  log(Level::Error, "send", mono_ns, "sending a COMMAND failed: %s", std::strerror(error_number));
}

void DriverLogic::note_io_error(IoCall call, int64_t mono_ns, int error_number) {
  switch (call) {
    case IoCall::Poll:
      stats_.poll_errors.add();
      log(Level::Error, "poll", mono_ns, "waiting for STATEs (poll) failed: %s", std::strerror(error_number));
      break;
    case IoCall::Receive:
      stats_.recv_errors.add();
      log(Level::Error, "recv", mono_ns, "receiving STATEs (recvmmsg) failed: %s", std::strerror(error_number));
      break;
    case IoCall::EventFd:
      stats_.eventfd_errors.add();
      log(Level::Error, "eventfd", mono_ns, "the core's wake-up eventfd failed: %s", std::strerror(error_number));
      break;
  }
}

bool DriverLogic::request_enable(int64_t mono_ns, char* message, size_t size) {
  if (!active_) {
    copy_text(message, size, "driver is not active (lifecycle)");
    return false;
  }
  if (op_state_ == OperatingState::Fault) {
    std::snprintf(message, size, "in FAULT (%s): call reset_fault first", fault_reason_);
    return false;
  }
  if (!link_up(mono_ns)) {
    std::snprintf(message, size,
                  "no STATE from the board %s within link_timeout: not connected (the board is off or "
                  "unreachable, or another host holds it: protocol.md rule 7, one host at a time)",
                  board_name_);
    return false;
  }
  if (contended_ && !config_.lockstep) {
    std::snprintf(message, size,
                  "another host is using the board %s (its STATEs went elsewhere soon after they began): "
                  "enable once STATEs have flowed for %.1f s (contention_window)",
                  board_name_, config_.contention_window);
    return false;
  }
  if (status_ & proto::kStatusEstop) {
    copy_text(message, size, "e-stop pressed");
    return false;
  }
  if (status_ & proto::kStatusEncoderFault) {
    copy_text(message, size, "encoder fault reported by the board");
    return false;
  }
  if (op_state_ == OperatingState::Enabled) {
    copy_text(message, size, "already enabled");
    return true;
  }
  enable_ticks_ = 0;
  enable_confirmed_ = false;
  // A controller silent since before this enable is not "going silent" now.
  controller_was_active_ = false;
  silence_pending_ = false;
  set_state(OperatingState::Enabled);
  log(Level::Info, "enable", mono_ns,
      "enabled on request: amplifiers on (RESET_FAULT+ENABLE until the board confirms)");
  copy_text(message, size, "enabled: amplifiers on");
  return true;
}

bool DriverLogic::request_disable(int64_t mono_ns, char* message, size_t size) {
  if (op_state_ == OperatingState::Enabled) {
    set_state(OperatingState::Disabled);
    log(Level::Info, "disable", mono_ns, "disabled on request: amplifiers off");
    copy_text(message, size, "disabled: amplifiers off");
    return true;
  }
  std::snprintf(message, size, "amplifiers already off (%s)", operating_state_name(op_state_));
  return true;
}

bool DriverLogic::request_reset_fault(int64_t mono_ns, char* message, size_t size) {
  if (op_state_ != OperatingState::Fault) {
    std::snprintf(message, size, "no fault to reset (operating_state %s)", operating_state_name(op_state_));
    return false;
  }
  if (!link_up(mono_ns)) {
    std::snprintf(message, size, "cannot reset (%s): no STATE from the board within link_timeout", fault_reason_);
    return false;
  }
  if (status_ & proto::kStatusEstop) {
    std::snprintf(message, size, "cannot reset (%s): e-stop still pressed", fault_reason_);
    return false;
  }
  if (status_ & proto::kStatusEncoderFault) {
    std::snprintf(message, size, "cannot reset (%s): encoder fault still reported", fault_reason_);
    return false;
  }
  char was[sizeof fault_reason_];
  copy_text(was, sizeof was, fault_reason_);
  acknowledged_ = status_ & proto::kStatusWatchdog;
  fault_reason_[0] = 0;
  reset_pulse_ = true;
  set_state(OperatingState::Disabled);
  log(Level::Info, "reset", mono_ns, "fault reset (%s): DISABLED", was);
  std::snprintf(message, size, "fault reset (was: %s); DISABLED, call enable to turn the amplifiers on", was);
  return true;
}

}  // namespace arash::driver
