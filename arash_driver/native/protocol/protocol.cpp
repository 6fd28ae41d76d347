#include "protocol/protocol.hpp"

#include <cstring>

namespace arash::protocol {
namespace {

struct CrcTable {
  uint32_t entries[256];
  constexpr CrcTable() : entries{} {
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t value = i;
      for (int bit = 0; bit < 8; ++bit) value = (value & 1u) ? (value >> 1) ^ 0xEDB88320u : value >> 1;
      entries[i] = value;
    }
  }
};
constexpr CrcTable kCrcTable{};

inline void put_u16(uint8_t* p, uint16_t v) {
  p[0] = uint8_t(v);
  p[1] = uint8_t(v >> 8);
}
inline void put_u32(uint8_t* p, uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = uint8_t(v >> (8 * i));
}
inline void put_u64(uint8_t* p, uint64_t v) {
  for (int i = 0; i < 8; ++i) p[i] = uint8_t(v >> (8 * i));
}
inline uint16_t get_u16(const uint8_t* p) { return uint16_t(p[0] | (p[1] << 8)); }
inline uint32_t get_u32(const uint8_t* p) {
  return uint32_t(p[0]) | (uint32_t(p[1]) << 8) | (uint32_t(p[2]) << 16) | (uint32_t(p[3]) << 24);
}
inline uint64_t get_u64(const uint8_t* p) { return uint64_t(get_u32(p)) | (uint64_t(get_u32(p + 4)) << 32); }

void put_header(uint8_t* p, uint8_t type, uint32_t seq) {
  put_u16(p, kMagic);
  p[2] = kVersion;
  p[3] = type;
  put_u32(p + 4, seq);
}

// The checks of the spec's validation order, for a receiver that knows only `type`.
Reason validate(const uint8_t* data, size_t size, uint8_t type, size_t expected) {
  if (size < kHeaderSize) return Reason::Short;
  if (get_u16(data) != kMagic) return Reason::Magic;
  if (data[2] != kVersion) return Reason::Version;
  if (data[3] != type) return Reason::Type;
  if (size != expected) return Reason::Length;
  if (get_u32(data + size - 4) != crc32(data, size - 4)) return Reason::Crc;
  return Reason::Ok;
}

}  // namespace

const char* reason_name(Reason reason) {
  switch (reason) {
    case Reason::Ok: return "ok";
    case Reason::Short: return "short";
    case Reason::Magic: return "magic";
    case Reason::Version: return "version";
    case Reason::Type: return "type";
    case Reason::Length: return "length";
    case Reason::Crc: return "crc";
  }
  return "unknown";
}

uint32_t crc32(const uint8_t* data, size_t size) {
  uint32_t crc = 0xFFFFFFFFu;
  for (size_t i = 0; i < size; ++i) crc = kCrcTable.entries[(crc ^ data[i]) & 0xFFu] ^ (crc >> 8);
  return crc ^ 0xFFFFFFFFu;
}

void encode_state(const State& s, uint8_t out[kStateSize]) {
  put_header(out, kTypeState, s.seq);
  put_u64(out + 8, s.tick_us);
  for (int i = 0; i < 3; ++i) put_u32(out + 16 + 4 * i, static_cast<uint32_t>(s.counts[i]));
  put_u32(out + 28, s.cmd_seq);
  put_u16(out + 32, s.status);
  out[34] = s.buttons;
  out[35] = s.rx_errors;
  put_u32(out + 36, crc32(out, 36));
}

void encode_command(const Command& c, uint8_t out[kCommandSize]) {
  put_header(out, kTypeCommand, c.seq);
  put_u32(out + 8, c.state_seq);
  for (int i = 0; i < 3; ++i) put_u16(out + 12 + 2 * i, static_cast<uint16_t>(c.dac[i]));
  put_u16(out + 18, c.flags);
  put_u32(out + 20, crc32(out, 20));
}

Reason decode_state(const uint8_t* data, size_t size, State& s) {
  const Reason reason = validate(data, size, kTypeState, kStateSize);
  if (reason != Reason::Ok) return reason;
  s.seq = get_u32(data + 4);
  s.tick_us = get_u64(data + 8);
  for (int i = 0; i < 3; ++i) s.counts[i] = static_cast<int32_t>(get_u32(data + 16 + 4 * i));
  s.cmd_seq = get_u32(data + 28);
  s.status = get_u16(data + 32);
  s.buttons = data[34];
  s.rx_errors = data[35];
  return Reason::Ok;
}

Reason decode_command(const uint8_t* data, size_t size, Command& c) {
  const Reason reason = validate(data, size, kTypeCommand, kCommandSize);
  if (reason != Reason::Ok) return reason;
  c.seq = get_u32(data + 4);
  c.state_seq = get_u32(data + 8);
  for (int i = 0; i < 3; ++i) c.dac[i] = static_cast<int16_t>(get_u16(data + 12 + 2 * i));
  c.flags = get_u16(data + 18);
  return Reason::Ok;
}

}  // namespace arash::protocol
