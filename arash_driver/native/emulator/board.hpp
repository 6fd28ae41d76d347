// The console board's behaviour, docs/spec/protocol.md "Board behaviour" rules 1-7, for the
// native emulated board. A port of arash_driver/board.py (which stays as the tests' independent
// oracle: test_board.py runs every rule against both and a randomized differential test compares
// them STATE byte for STATE byte and event for event). No sockets, no clock, no allocation, no
// exceptions: receive() and tick() are safe on the 1 kHz path.
//
// Decisions where protocol.md leaves room (also in board.py and the README):
//  * A COMMAND the tripped watchdog ignores is still a valid COMMAND for transport: it updates the
//    last accepted seq and the STATE destination (a restarted host keeps receiving STATEs that
//    show the trip), but not the set-points, the enable or cmd_seq.
//  * While the watchdog is tripped no COMMAND's set-points are in force: cmd_seq is 0.
//  * During an e-stop (pressed, or released but not yet reset) COMMANDs are applied as usual
//    (cmd_seq names them) but the amplifiers stay off.
//  * RESET_FAULT without ENABLE clears nothing (rules 4 and 5 require both); while no host holds
//    the board it still makes the board forget its last accepted seq (rule 2).
//  * An encoder fault only freezes that axis's count and sets status bit 3; the board does not
//    disable the amplifiers (protocol.md gives it no such rule: the host must react).
//  * Rule 7: the holder is taken when a COMMAND is applied (at the tick), not when it is received:
//    of two hosts whose ENABLE COMMANDs arrive within one tick, the one whose COMMAND the board
//    applies (rule 2's newest; a new source makes the board forget the other's seq) holds it.
//    The holder exists exactly while the amplifiers are on. A dropped foreign COMMAND counts in
//    rx_errors (reason "foreign" in the totals), changes nothing else and is not "stale".
//  * Freshness at the board (for the project's figures, not in the protocol): for every STATE
//    sent, the age seq - state_seq of the COMMAND in force, in packets (1 = computed from the
//    previous STATE); a COMMAND with state_seq 0 (a hello) or none in force counts as "none", one
//    that names a STATE not yet sent as "invalid".
#pragma once

#include <cstddef>
#include <cstdint>

#include "protocol/protocol.hpp"

namespace arash::emu {

// An IPv4 source or destination: address and port in host byte order.
struct Address {
  uint32_t ip = 0;
  uint16_t port = 0;
  bool operator==(const Address& other) const { return ip == other.ip && port == other.port; }
  bool operator!=(const Address& other) const { return !(*this == other); }
};

// The events of board.py (names in event_name()), plus rule 7's.
enum class BoardEventKind : uint8_t {
  FirstCommand,  // source, cmd_seq
  NewSource,     // source, cmd_seq, other = previous source
  StaleCommand,  // cmd_seq, other_seq = last accepted seq
  RxError,       // reason = protocol::Reason
  Enabled,       // cmd_seq
  Disabled,      // cmd_seq, reason = DisableReason
  WatchdogTrip,  // value = ticks since command, other_seq = last cmd_seq
  ResetFault,    // cmd_seq, reason = kClearedWatchdog | kClearedEstop
  EstopPressed,
  EstopReleased,
  EncoderFaultStart,  // value = axis
  EncoderFaultEnd,    // value = axis
  ForeignCommand,     // rule 7 drop: source, other = holder, cmd_seq
  HolderAcquired,     // rule 7: source = the new holder, cmd_seq
  HolderReleased,     // rule 7: source = the former holder, reason = DisableReason
};
constexpr int kBoardEventKinds = 15;
const char* event_name(BoardEventKind kind);

enum class DisableReason : uint8_t { Command = 0, Watchdog = 1, Estop = 2 };
const char* disable_reason_name(DisableReason reason);
constexpr uint8_t kClearedWatchdog = 1u << 0;  // reset_fault "cleared": watchdog first, then estop
constexpr uint8_t kClearedEstop = 1u << 1;

struct BoardEvent {
  BoardEventKind kind = BoardEventKind::FirstCommand;
  uint8_t reason = 0;
  uint32_t seq = 0;      // the last STATE sent, or the STATE of the tick that decided it
  uint64_t tick_us = 0;  // board clock of the last tick
  uint32_t cmd_seq = 0;
  uint32_t other_seq = 0;
  int32_t value = 0;
  Address source{};
  Address other{};
};

class BoardEventSink {
 public:
  virtual ~BoardEventSink() = default;
  // Called on the board's thread; must not block (the emulator pushes to a ring).
  virtual void board_event(const BoardEvent& event) = 0;
};

// Board-side freshness bins: kAgeBins - 1 is "that many packets or more".
constexpr int kAgeBins = 64;

struct BoardCounters {
  uint64_t commands_accepted = 0;
  uint64_t commands_applied = 0;  // = ticks in which a new COMMAND was put in force
  uint64_t stale_dropped = 0;
  uint64_t ignored_while_tripped = 0;
  uint64_t rx_errors = 0;                                  // invalid datagrams + foreign COMMANDs (rule 7)
  uint64_t rx_error_reasons[protocol::kReasonCount] = {};  // by protocol::Reason (Ok unused)
  uint64_t foreign_dropped = 0;
  uint64_t states_sent = 0;
  uint64_t watchdog_trips = 0;
  uint64_t holders = 0;  // times a host took the board (rule 7)
  // For each STATE sent: seq - state_seq of the COMMAND in force (bins 1..kAgeBins-1, the last
  // one also everything older), or none / invalid (see the header comment).
  uint64_t state_age[kAgeBins] = {};
  uint64_t state_age_none = 0;
  uint64_t state_age_invalid = 0;
};

class Board {
 public:
  // watchdog_ticks >= 1 (the binding checks it): trip on that many ticks without a new COMMAND.
  explicit Board(int watchdog_ticks = 20, BoardEventSink* sink = nullptr);

  void set_sink(BoardEventSink* sink) { sink_ = sink; }

  // One datagram from `source`: validate, rule 7, drop stale, keep the newest (rule 2).
  void receive(const uint8_t* data, size_t size, const Address& source);
  // One tick: latch, apply the newest COMMAND, watchdog, build the STATE (rule 1). Returns false
  // (nothing written) before the first valid COMMAND: the board sends nothing and uses no seq.
  bool tick(const int32_t counts[3], uint8_t buttons, uint64_t now_us, uint8_t out[protocol::kStateSize],
            Address& destination);
  void press_estop();
  void release_estop();
  // Freeze one axis's count (0..2), or clear the fault (-1). Other values are ignored.
  void set_encoder_fault(int axis);

  bool enabled() const { return enabled_; }
  bool watchdog_tripped() const { return tripped_; }
  bool estop_pressed() const { return estop_pressed_; }
  uint16_t status() const;
  uint32_t seq() const { return seq_; }
  uint64_t tick_us() const { return tick_us_; }
  int ticks_since_command() const { return ticks_since_command_; }
  int encoder_fault_axis() const { return fault_axis_; }
  bool has_destination() const { return has_destination_; }
  const Address& destination() const { return destination_; }
  bool has_holder() const { return has_holder_; }
  const Address& holder() const { return holder_; }
  bool has_pending() const { return has_pending_; }
  const protocol::Command& pending() const { return pending_; }
  bool has_in_force() const { return has_in_force_; }
  const protocol::Command& in_force() const { return in_force_; }
  const protocol::State& last_state() const { return last_state_; }
  // DAC codes in force: the command's (-32768 as -32767), zero when the amplifiers are off.
  void applied_dac(int32_t out[3]) const;
  const BoardCounters& counters() const { return counters_; }
  int watchdog_ticks() const { return watchdog_ticks_; }

  // Tests only: fast-forward the STATE counter (board.py's tests set board._seq).
  void set_seq_for_test(uint32_t seq) { seq_ = seq; }

 private:
  void apply(const protocol::Command& command, const Address& source, uint32_t seq);
  void trip(uint32_t seq);
  void set_enabled(bool enabled, DisableReason reason, uint32_t seq, uint32_t cmd_seq, const Address* source);
  void count_age(uint32_t state_seq_sent);
  void emit(BoardEvent event);
  BoardEvent make(BoardEventKind kind) const;

  int watchdog_ticks_;
  BoardEventSink* sink_;
  BoardCounters counters_{};
  bool has_source_ = false;  // source of the last valid COMMAND
  Address source_{};
  bool has_last_seq_ = false;  // last accepted seq (false: forgotten)
  uint32_t last_seq_ = 0;
  bool has_destination_ = false;  // where STATEs go
  Address destination_{};
  bool has_holder_ = false;  // rule 7: the host that has the amplifiers on
  Address holder_{};
  bool has_pending_ = false;  // newest accepted COMMAND since the last tick
  protocol::Command pending_{};
  Address pending_source_{};
  bool has_in_force_ = false;  // set-points in force
  protocol::Command in_force_{};
  bool enabled_ = false;
  bool tripped_ = false;
  bool estop_pressed_ = false;
  bool estop_latched_ = false;  // pressed at some time, not yet reset
  int ticks_since_command_ = 0;
  uint32_t rx_errors_ = 0;  // since the previous STATE
  int fault_axis_ = -1;
  bool fault_count_latched_ = false;
  int32_t fault_count_ = 0;
  uint32_t seq_ = 0;  // last STATE seq sent (0: none yet)
  uint64_t tick_us_ = 0;
  protocol::State last_state_{};
};

}  // namespace arash::emu
