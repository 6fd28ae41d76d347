#include "emulator/board.hpp"

namespace arash::emu {

namespace proto = arash::protocol;

const char* event_name(BoardEventKind kind) {
  switch (kind) {
    case BoardEventKind::FirstCommand: return "first_command";
    case BoardEventKind::NewSource: return "new_source";
    case BoardEventKind::StaleCommand: return "stale_command";
    case BoardEventKind::RxError: return "rx_error";
    case BoardEventKind::Enabled: return "enabled";
    case BoardEventKind::Disabled: return "disabled";
    case BoardEventKind::WatchdogTrip: return "watchdog_trip";
    case BoardEventKind::ResetFault: return "reset_fault";
    case BoardEventKind::EstopPressed: return "estop_pressed";
    case BoardEventKind::EstopReleased: return "estop_released";
    case BoardEventKind::EncoderFaultStart: return "encoder_fault_start";
    case BoardEventKind::EncoderFaultEnd: return "encoder_fault_end";
    case BoardEventKind::ForeignCommand: return "foreign_command";
    case BoardEventKind::HolderAcquired: return "holder_acquired";
    case BoardEventKind::HolderReleased: return "holder_released";
  }
  return "unknown";
}

const char* disable_reason_name(DisableReason reason) {
  switch (reason) {
    case DisableReason::Command: return "command";
    case DisableReason::Watchdog: return "watchdog";
    case DisableReason::Estop: return "estop";
  }
  return "unknown";
}

Board::Board(int watchdog_ticks, BoardEventSink* sink)
    : watchdog_ticks_(watchdog_ticks < 1 ? 1 : watchdog_ticks), sink_(sink) {}

uint16_t Board::status() const {
  uint16_t status = 0;
  if (enabled_) status |= proto::kStatusEnabled;
  if (tripped_) status |= proto::kStatusWatchdog;
  if (estop_pressed_) status |= proto::kStatusEstop;
  if (fault_axis_ >= 0) status |= proto::kStatusEncoderFault;
  return status;
}

void Board::applied_dac(int32_t out[3]) const {
  for (int i = 0; i < 3; ++i) {
    if (!enabled_ || !has_in_force_) {
      out[i] = 0;
    } else {
      const int32_t code = in_force_.dac[i];
      out[i] = code < -proto::kDacMax ? -proto::kDacMax : code;
    }
  }
}

BoardEvent Board::make(BoardEventKind kind) const {
  BoardEvent event;
  event.kind = kind;
  event.seq = seq_;
  event.tick_us = tick_us_;
  return event;
}

void Board::emit(BoardEvent event) {
  if (sink_ != nullptr) sink_->board_event(event);
}

void Board::receive(const uint8_t* data, size_t size, const Address& source) {
  proto::Command command;
  const proto::Reason reason = proto::decode_command(data, size, command);
  if (reason != proto::Reason::Ok) {
    ++rx_errors_;
    ++counters_.rx_errors;
    ++counters_.rx_error_reasons[static_cast<int>(reason)];
    BoardEvent event = make(BoardEventKind::RxError);
    event.reason = static_cast<uint8_t>(reason);
    emit(event);
    return;
  }
  // Rule 7: while a host holds the board, a COMMAND from anyone else changes nothing.
  if (has_holder_ && source != holder_) {
    ++rx_errors_;
    ++counters_.rx_errors;
    ++counters_.foreign_dropped;
    BoardEvent event = make(BoardEventKind::ForeignCommand);
    event.source = source;
    event.other = holder_;
    event.cmd_seq = command.seq;
    emit(event);
    return;
  }
  if (!has_source_) {
    BoardEvent event = make(BoardEventKind::FirstCommand);
    event.source = source;
    event.cmd_seq = command.seq;
    emit(event);
  } else if (source != source_) {
    BoardEvent event = make(BoardEventKind::NewSource);
    event.source = source;
    event.other = source_;
    event.cmd_seq = command.seq;
    emit(event);
    has_last_seq_ = false;  // rule 2: a restarted host is never locked out (no holder here)
  }
  has_source_ = true;
  source_ = source;
  if ((command.flags & proto::kFlagResetFault) != 0 && !has_holder_) has_last_seq_ = false;
  if (has_last_seq_ && !proto::seq_newer(command.seq, last_seq_)) {
    ++counters_.stale_dropped;
    BoardEvent event = make(BoardEventKind::StaleCommand);
    event.cmd_seq = command.seq;
    event.other_seq = last_seq_;
    emit(event);
    return;
  }
  has_last_seq_ = true;
  last_seq_ = command.seq;
  has_destination_ = true;
  destination_ = source;
  has_pending_ = true;
  pending_ = command;
  pending_source_ = source;
  ++counters_.commands_accepted;
}

void Board::press_estop() {
  if (estop_pressed_) return;
  estop_pressed_ = true;
  estop_latched_ = true;
  emit(make(BoardEventKind::EstopPressed));
  set_enabled(false, DisableReason::Estop, seq_, 0, nullptr);
}

void Board::release_estop() {
  if (!estop_pressed_) return;
  estop_pressed_ = false;
  emit(make(BoardEventKind::EstopReleased));
}

void Board::set_encoder_fault(int axis) {
  if (axis < 0) {
    if (fault_axis_ >= 0) {
      BoardEvent event = make(BoardEventKind::EncoderFaultEnd);
      event.value = fault_axis_;
      emit(event);
    }
    fault_axis_ = -1;
    fault_count_latched_ = false;
    return;
  }
  if (axis > 2) return;
  if (fault_axis_ >= 0 && fault_axis_ != axis) set_encoder_fault(-1);
  if (fault_axis_ < 0) {
    fault_axis_ = axis;
    fault_count_latched_ = false;  // frozen at the next latch
    BoardEvent event = make(BoardEventKind::EncoderFaultStart);
    event.value = axis;
    emit(event);
  }
}

bool Board::tick(const int32_t counts[3], uint8_t buttons, uint64_t now_us, uint8_t out[proto::kStateSize],
                 Address& destination) {
  tick_us_ = now_us;
  int32_t latched[3] = {counts[0], counts[1], counts[2]};
  if (fault_axis_ >= 0) {
    if (!fault_count_latched_) {
      fault_count_ = latched[fault_axis_];
      fault_count_latched_ = true;
    }
    latched[fault_axis_] = fault_count_;
  }
  const bool sending = has_destination_;
  const uint32_t next_seq = sending ? proto::seq_next(seq_) : seq_;
  if (has_pending_) {
    has_pending_ = false;
    ticks_since_command_ = 0;
    apply(pending_, pending_source_, next_seq);
  } else {
    ++ticks_since_command_;
    if (enabled_ && ticks_since_command_ >= watchdog_ticks_) trip(next_seq);
  }
  if (!sending) return false;
  proto::State state;
  state.seq = next_seq;
  state.tick_us = tick_us_;
  for (int i = 0; i < 3; ++i) state.counts[i] = latched[i];
  state.cmd_seq = has_in_force_ ? in_force_.seq : 0;
  state.status = status();
  state.buttons = buttons;
  state.rx_errors = static_cast<uint8_t>(rx_errors_ > 255 ? 255 : rx_errors_);
  rx_errors_ = 0;
  seq_ = next_seq;
  last_state_ = state;
  ++counters_.states_sent;
  count_age(next_seq);
  proto::encode_state(state, out);
  destination = destination_;
  return true;
}

void Board::count_age(uint32_t state_seq_sent) {
  if (!has_in_force_ || in_force_.state_seq == 0) {
    ++counters_.state_age_none;
    return;
  }
  const int64_t age = proto::seq_packets_between(state_seq_sent, in_force_.state_seq);
  if (age <= 0) {
    ++counters_.state_age_invalid;
    return;
  }
  ++counters_.state_age[age >= kAgeBins - 1 ? kAgeBins - 1 : age];
}

void Board::apply(const proto::Command& command, const Address& source, uint32_t seq) {
  const bool enable = (command.flags & proto::kFlagEnable) != 0;
  const bool reset = enable && (command.flags & proto::kFlagResetFault) != 0;
  if (tripped_ && !reset) {
    ++counters_.ignored_while_tripped;
    return;
  }
  if (reset) {
    uint8_t cleared = 0;
    if (tripped_) {
      tripped_ = false;
      cleared |= kClearedWatchdog;
    }
    if (estop_latched_ && !estop_pressed_) {
      estop_latched_ = false;
      cleared |= kClearedEstop;
    }
    BoardEvent event = make(BoardEventKind::ResetFault);
    event.seq = seq;
    event.reason = cleared;
    event.cmd_seq = command.seq;
    emit(event);
  }
  has_in_force_ = true;
  in_force_ = command;
  ++counters_.commands_applied;
  const bool allowed = !(tripped_ || estop_pressed_ || estop_latched_);
  set_enabled(enable && allowed, DisableReason::Command, seq, command.seq, &source);
}

void Board::trip(uint32_t seq) {
  tripped_ = true;
  ++counters_.watchdog_trips;
  const uint32_t last = has_in_force_ ? in_force_.seq : 0;
  BoardEvent event = make(BoardEventKind::WatchdogTrip);
  event.seq = seq;
  event.value = ticks_since_command_;
  event.other_seq = last;
  emit(event);
  has_in_force_ = false;
  set_enabled(false, DisableReason::Watchdog, seq, last, nullptr);
}

void Board::set_enabled(bool enabled, DisableReason reason, uint32_t seq, uint32_t cmd_seq, const Address* source) {
  if (enabled == enabled_) return;
  enabled_ = enabled;
  if (enabled) {
    BoardEvent event = make(BoardEventKind::Enabled);
    event.seq = seq;
    event.cmd_seq = cmd_seq;
    emit(event);
    // Rule 7: the COMMAND that turned the amplifiers on makes its source the holder.
    has_holder_ = true;
    holder_ = *source;
    ++counters_.holders;
    BoardEvent taken = make(BoardEventKind::HolderAcquired);
    taken.seq = seq;
    taken.source = holder_;
    taken.cmd_seq = cmd_seq;
    emit(taken);
    return;
  }
  BoardEvent event = make(BoardEventKind::Disabled);
  event.seq = seq;
  event.cmd_seq = cmd_seq;
  event.reason = static_cast<uint8_t>(reason);
  emit(event);
  if (has_holder_) {  // rule 7: amplifiers off releases the board
    has_holder_ = false;
    BoardEvent released = make(BoardEventKind::HolderReleased);
    released.seq = seq;
    released.source = holder_;
    released.reason = static_cast<uint8_t>(reason);
    emit(released);
  }
}

}  // namespace arash::emu
