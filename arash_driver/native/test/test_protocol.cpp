// The board codec (protocol/protocol.cpp) against docs/spec/protocol.md: the CRC's check value,
// and every vector of docs/spec/protocol_vectors.json (valid ones decode to their fields and
// encode back to their bytes; invalid ones fail the first check the spec names).
#include <algorithm>
#include <cstdint>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "protocol/protocol.hpp"
#include "test/check.hpp"
#include "test/units.hpp"

namespace {

using namespace arash::protocol;

std::vector<uint8_t> from_hex(const std::string& hex) {
  std::vector<uint8_t> bytes;
  for (size_t i = 0; i + 1 < hex.size(); i += 2)
    bytes.push_back(static_cast<uint8_t>(std::stoul(hex.substr(i, 2), nullptr, 16)));
  return bytes;
}

// One spec vector a line: "state seq tick c0 c1 c2 cmd_seq status buttons rx_errors HEX",
// "command seq state_seq d0 d1 d2 flags HEX", "invalid WHY HEX".
std::vector<std::string> vector_lines() {
  std::vector<std::string> lines;
  std::ifstream file(arash::check::vectors_path());
  std::string line;
  while (std::getline(file, line))
    if (!line.empty()) lines.push_back(line);
  return lines;
}

}  // namespace

TEST(crc32_check_value) {
  // CRC-32/ISO-HDLC's catalogue check value: the CRC of the ASCII digits "123456789".
  const char* digits = "123456789";
  CHECK_EQ(crc32(reinterpret_cast<const uint8_t*>(digits), 9), 0xCBF43926u);
  CHECK_EQ(crc32(nullptr, 0), 0u);
}

TEST(protocol_spec_vectors) {
  const std::vector<std::string> lines = vector_lines();
  CHECK(lines.size() >= 10);  // the spec has 7 valid and 10 invalid ones: a missing file must fail
  int states = 0, commands = 0, invalid = 0;
  for (const std::string& line : lines) {
    std::istringstream in(line);
    std::string kind;
    in >> kind;
    if (kind == "state") {
      State want;
      long long c[3];
      unsigned long long seq, tick, cmd_seq, status, buttons, rx;
      std::string hex;
      in >> seq >> tick >> c[0] >> c[1] >> c[2] >> cmd_seq >> status >> buttons >> rx >> hex;
      want.seq = static_cast<uint32_t>(seq);
      want.tick_us = tick;
      for (int a = 0; a < 3; ++a) want.counts[a] = static_cast<int32_t>(c[a]);
      want.cmd_seq = static_cast<uint32_t>(cmd_seq);
      want.status = static_cast<uint16_t>(status);
      want.buttons = static_cast<uint8_t>(buttons);
      want.rx_errors = static_cast<uint8_t>(rx);
      const std::vector<uint8_t> bytes = from_hex(hex);
      CHECK_EQ(bytes.size(), kStateSize);
      State got;
      CHECK_EQ(decode_state(bytes.data(), bytes.size(), got), Reason::Ok);
      CHECK_EQ(got.seq, want.seq);
      CHECK_EQ(got.tick_us, want.tick_us);
      for (int a = 0; a < 3; ++a) CHECK_EQ(got.counts[a], want.counts[a]);
      CHECK_EQ(got.cmd_seq, want.cmd_seq);
      CHECK_EQ(got.status, want.status);
      CHECK_EQ(got.buttons, want.buttons);
      CHECK_EQ(got.rx_errors, want.rx_errors);
      uint8_t encoded[kStateSize];
      encode_state(want, encoded);
      CHECK(std::vector<uint8_t>(encoded, encoded + kStateSize) == bytes);
      ++states;
    } else if (kind == "command") {
      Command want;
      long long d[3];
      unsigned long long seq, state_seq, flags;
      std::string hex;
      in >> seq >> state_seq >> d[0] >> d[1] >> d[2] >> flags >> hex;
      want.seq = static_cast<uint32_t>(seq);
      want.state_seq = static_cast<uint32_t>(state_seq);
      for (int a = 0; a < 3; ++a) want.dac[a] = static_cast<int16_t>(d[a]);
      want.flags = static_cast<uint16_t>(flags);
      const std::vector<uint8_t> bytes = from_hex(hex);
      CHECK_EQ(bytes.size(), kCommandSize);
      Command got;
      CHECK_EQ(decode_command(bytes.data(), bytes.size(), got), Reason::Ok);
      CHECK_EQ(got.seq, want.seq);
      CHECK_EQ(got.state_seq, want.state_seq);
      for (int a = 0; a < 3; ++a) CHECK_EQ(got.dac[a], want.dac[a]);
      CHECK_EQ(got.flags, want.flags);
      uint8_t encoded[kCommandSize];
      encode_command(want, encoded);
      CHECK(std::vector<uint8_t>(encoded, encoded + kCommandSize) == bytes);
      ++commands;
    } else if (kind == "invalid") {
      std::string why, hex;
      in >> why >> hex;
      const std::vector<uint8_t> bytes = from_hex(hex);
      // The decoder of the datagram's own type (byte 3); a STATE's for any other type.
      Reason reason;
      if (bytes.size() > 3 && bytes[3] == kTypeCommand) {
        Command ignored;
        reason = decode_command(bytes.data(), bytes.size(), ignored);
      } else {
        State ignored;
        reason = decode_state(bytes.data(), bytes.size(), ignored);
      }
      if (why != reason_name(reason))
        arash::check::fail(__FILE__, __LINE__,
                           "invalid " + hex + ": " + reason_name(reason) + ", the spec says " + why);
      ++invalid;
    } else {
      arash::check::fail(__FILE__, __LINE__, "unknown vector line: " + line);
    }
  }
  CHECK(states >= 1);
  CHECK(commands >= 1);
  CHECK(invalid >= 1);
}

TEST(state_round_trip_and_single_bit_errors) {
  State state;
  state.seq = 0x01020304u;
  state.tick_us = 0x0A0B0C0D0E0F1011ull;
  state.counts[0] = -1;
  state.counts[1] = 123456;
  state.counts[2] = INT32_MIN;
  state.cmd_seq = 7;
  state.status = kStatusEnabled | kStatusEstop;
  state.buttons = kButtonPedal;
  state.rx_errors = 9;
  uint8_t bytes[kStateSize];
  encode_state(state, bytes);
  // Little-endian header: magic 0x5241 as 41 52, version, type.
  CHECK_EQ(bytes[0], 0x41);
  CHECK_EQ(bytes[1], 0x52);
  CHECK_EQ(bytes[2], kVersion);
  CHECK_EQ(bytes[3], kTypeState);
  const uint32_t crc = crc32(bytes, kStateSize - 4);
  CHECK_EQ(bytes[36] | bytes[37] << 8 | bytes[38] << 16 | uint32_t(bytes[39]) << 24, crc);
  // Any single flipped bit of the body is caught by the CRC (or an earlier check).
  for (size_t bit = 0; bit < 8 * kStateSize; ++bit) {
    uint8_t copy[kStateSize];
    std::copy(bytes, bytes + kStateSize, copy);
    copy[bit / 8] ^= static_cast<uint8_t>(1u << (bit % 8));
    State ignored;
    CHECK(decode_state(copy, kStateSize, ignored) != Reason::Ok);
  }
}

TEST(sequence_arithmetic_wraps_past_zero) {
  CHECK_EQ(seq_next(UINT32_MAX), 1u);
  CHECK_EQ(seq_next(1), 2u);
  CHECK(seq_newer(1, UINT32_MAX));
  CHECK(!seq_newer(UINT32_MAX, 1));
  CHECK_EQ(seq_delta(1, UINT32_MAX), 2);
  CHECK_EQ(seq_packets_between(1, UINT32_MAX), 1);  // the wrap skips seq 0
}
