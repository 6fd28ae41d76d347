#include "protocol/cdr_decode.hpp"

#include <cmath>
#include <cstdio>
#include <cstring>

#include "rt/text.hpp"

namespace arash::dds {
namespace {

// CDR reader of either byte order; alignment counts from after the 4-byte encapsulation.
class Reader {
 public:
  Reader(const uint8_t* data, size_t size) : data_(data), size_(size) {}
  bool align(size_t boundary) {
    const size_t offset = at_ - 4;
    at_ += (boundary - offset % boundary) % boundary;
    return at_ <= size_;
  }
  bool u32(uint32_t& value) {
    if (!align(4) || size_ - at_ < 4) return false;
    value = 0;
    for (int i = 0; i < 4; ++i) value |= static_cast<uint32_t>(data_[at_ + byte(i, 4)]) << (8 * i);
    at_ += 4;
    return true;
  }
  bool f64(double& value) {
    if (!align(8) || size_ - at_ < 8) return false;
    uint64_t bits = 0;
    for (int i = 0; i < 8; ++i) bits |= static_cast<uint64_t>(data_[at_ + byte(i, 8)]) << (8 * i);
    std::memcpy(&value, &bits, sizeof value);
    at_ += 8;
    return true;
  }
  // A string as the platform's reader has it: its declared bytes up to the first NUL among them
  // (a length of 0: empty). `text` views the message.
  bool string(const char*& text, size_t& length) {
    uint32_t declared = 0;
    if (!u32(declared) || size_ - at_ < declared) return false;
    text = reinterpret_cast<const char*>(data_ + at_);
    const void* nul = std::memchr(text, 0, declared);
    length = nul == nullptr ? declared : static_cast<size_t>(static_cast<const char*>(nul) - text);
    at_ += declared;
    return true;
  }
  // CDR_BE (00 00) or CDR_LE (00 01); the options (bytes 2, 3) are ignored, as Fast CDR does.
  bool encapsulation() {
    if (size_ < 4 || data_[0] != 0x00 || data_[1] > 0x01) return false;
    big_endian_ = data_[1] == 0x00;
    at_ = 4;
    return true;
  }

 private:
  // The i-th least significant byte's offset in a primitive of `width` bytes.
  size_t byte(int i, int width) const { return static_cast<size_t>(big_endian_ ? width - 1 - i : i); }

  const uint8_t* data_;
  size_t size_;
  size_t at_ = 0;
  bool big_endian_ = false;
};

constexpr const char* kJoints[3] = {"phi", "psi", "d"};
constexpr uint32_t kMaxEntries = 64;  // more is no console's message (refused unread)

void format_values(const double* values, uint32_t count, char* out, size_t size) {
  size_t used = static_cast<size_t>(std::snprintf(out, size, "["));
  for (uint32_t i = 0; i < count && used < size; ++i)
    used += static_cast<size_t>(std::snprintf(out + used, size - used, "%s%.6g", i ? ", " : "", values[i]));
  if (used < size) std::snprintf(out + used, size - used, "]");
}

}  // namespace

bool decode_joint_state(const uint8_t* data, size_t size, unsigned required, JointStateFields& out, char* error,
                        size_t error_size, bool allow_unnamed) {
  Reader reader(data, size);
  auto malformed = [&](const char* what) {
    std::snprintf(error, error_size, "undecodable JointState (%s)", what);
    return false;
  };
  if (!reader.encapsulation()) return malformed("not CDR: the encapsulation must be CDR_LE or CDR_BE");
  uint32_t sec = 0, nanosec = 0;
  if (!reader.u32(sec) || !reader.u32(nanosec)) return malformed("stamp");
  out.stamp_ns = static_cast<int64_t>(static_cast<int32_t>(sec)) * 1000000000LL + nanosec;
  const char* text = nullptr;
  size_t length = 0;
  if (!reader.string(text, length)) return malformed("frame_id");
  uint32_t names = 0;
  if (!reader.u32(names) || names > kMaxEntries) return malformed("name");
  int order[3] = {-1, -1, -1};  // order[joint] = index of that joint's entries
  bool names_ok = names == 3;
  char listed[160];
  text::Text list(listed, sizeof listed);
  list.append("[");
  for (uint32_t i = 0; i < names; ++i) {
    if (!reader.string(text, length)) return malformed("name");
    list.append(i ? ", '" : "'").append_utf8(text, length).append("'");
    int joint = -1;
    for (int j = 0; j < 3; ++j)
      if (length == std::strlen(kJoints[j]) && std::memcmp(text, kJoints[j], length) == 0) joint = j;
    if (joint < 0 || order[joint] >= 0) {
      names_ok = false;
    } else {
      order[joint] = static_cast<int>(i);
    }
  }
  list.append("]");
  out.named = names != 0;
  if (names == 0 && allow_unnamed) {
    names_ok = true;
    for (int j = 0; j < 3; ++j) order[j] = j;
  }
  if (!names_ok) {
    text::Text reason(error, error_size);
    reason.append("names must be ['phi', 'psi', 'd'], got ").append(list.c_str());
    return false;
  }
  struct Target {
    const char* name;
    unsigned flag;
    double* values;
    bool* present;
  } targets[3] = {{"position", kPosition, out.position, &out.has_position},
                  {"velocity", kVelocity, out.velocity, &out.has_velocity},
                  {"effort", kEffort, out.effort, &out.has_effort}};
  for (const Target& target : targets) {
    uint32_t count = 0;
    if (!reader.u32(count) || count > kMaxEntries) return malformed(target.name);
    double values[kMaxEntries];
    for (uint32_t i = 0; i < count; ++i)
      if (!reader.f64(values[i])) return malformed(target.name);
    *target.present = false;
    if (count == 0) {
      if (required & target.flag) {
        std::snprintf(error, error_size, "%s is required and empty", target.name);
        return false;
      }
      continue;
    }
    if (count != 3) {
      std::snprintf(error, error_size, "%s has %u entries, expected 3", target.name, count);
      return false;
    }
    double ordered[3];
    for (int j = 0; j < 3; ++j) ordered[j] = values[order[j]];
    for (int j = 0; j < 3; ++j) {
      if (!std::isfinite(ordered[j])) {
        char shown[96];
        format_values(ordered, 3, shown, sizeof shown);
        std::snprintf(error, error_size, "%s has a non-finite entry: %s", target.name, shown);
        return false;
      }
    }
    std::memcpy(target.values, ordered, sizeof ordered);
    *target.present = true;
  }
  return true;
}

}  // namespace arash::dds
