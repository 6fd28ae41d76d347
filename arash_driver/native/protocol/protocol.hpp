// Codec of the console board's UDP protocol, version 1 (docs: docs/spec/protocol.md).
// No allocation, no exceptions: safe on the 1 kHz path. Little-endian on the wire.
#pragma once

#include <cstddef>
#include <cstdint>

namespace arash::protocol {

constexpr uint16_t kMagic = 0x5241;
constexpr uint8_t kVersion = 1;
constexpr uint8_t kTypeState = 1;
constexpr uint8_t kTypeCommand = 2;
constexpr size_t kHeaderSize = 8;
constexpr size_t kStateSize = 40;
constexpr size_t kCommandSize = 24;
constexpr int32_t kDacMax = 32767;

// STATE status bits
constexpr uint16_t kStatusEnabled = 1u << 0;
constexpr uint16_t kStatusWatchdog = 1u << 1;
constexpr uint16_t kStatusEstop = 1u << 2;
constexpr uint16_t kStatusEncoderFault = 1u << 3;
// STATE buttons bits
constexpr uint8_t kButtonHandle = 1u << 0;
constexpr uint8_t kButtonPedal = 1u << 1;
// COMMAND flags bits
constexpr uint16_t kFlagEnable = 1u << 0;
constexpr uint16_t kFlagResetFault = 1u << 1;

struct State {
  uint32_t seq = 0;
  uint64_t tick_us = 0;
  int32_t counts[3] = {0, 0, 0};
  uint32_t cmd_seq = 0;
  uint16_t status = 0;
  uint8_t buttons = 0;
  uint8_t rx_errors = 0;
};

struct Command {
  uint32_t seq = 0;
  uint32_t state_seq = 0;
  int16_t dac[3] = {0, 0, 0};
  uint16_t flags = 0;
};

// Validation outcome, in the protocol's validation order (Ok = valid).
enum class Reason : uint8_t { Ok = 0, Short, Magic, Version, Type, Length, Crc };
constexpr int kReasonCount = 7;
// "ok", "short", "magic", "version", "type", "length", "crc" (the spec's names).
const char* reason_name(Reason reason);

uint32_t crc32(const uint8_t* data, size_t size);

void encode_state(const State& state, uint8_t out[kStateSize]);
void encode_command(const Command& command, uint8_t out[kCommandSize]);
// Validate and decode a datagram that must be a STATE (host side) / a COMMAND (board side).
Reason decode_state(const uint8_t* data, size_t size, State& out);
Reason decode_command(const uint8_t* data, size_t size, Command& out);

// Sequence arithmetic modulo 2^32; seq 0 is never sent (the wrap goes 2^32-1 -> 1).
inline uint32_t seq_next(uint32_t seq) { return seq == UINT32_MAX ? 1u : seq + 1u; }
inline bool seq_newer(uint32_t a, uint32_t b) {
  const uint32_t diff = a - b;
  return diff != 0 && diff < (1u << 31);
}
inline int64_t seq_delta(uint32_t a, uint32_t b) {
  const uint32_t diff = a - b;
  return diff >= (1u << 31) ? static_cast<int64_t>(diff) - (int64_t{1} << 32) : static_cast<int64_t>(diff);
}
// Packets sent after `older` up to and including `newer` (the wrap skips 0).
inline int64_t seq_packets_between(uint32_t newer, uint32_t older) {
  const int64_t delta = seq_delta(newer, older);
  if (delta > 0 && newer < older) return delta - 1;
  if (delta < 0 && newer > older) return delta + 1;
  return delta;
}

}  // namespace arash::protocol
