// libFuzzer target of the native decoders that take bytes from outside the process: the board's
// STATE and COMMAND codec (protocol.cpp) and the CDR JointState reader (cdr_decode.cpp), with the
// text helpers they use (text.cpp). Optional, coverage-guided, with AddressSanitizer and
// UndefinedBehaviorSanitizer: build.sh beside this file (clang; docs/testing.md). The suite's
// own seeded run of the same decoders against their twins is test/test_native_fuzz.py.
//
// Each input goes through every decoder; it aborts (a finding) on a crash or sanitizer report,
// and on a broken property:
//  - a datagram decoded as valid re-encodes to the same bytes;
//  - a JointState accepted has finite values in every present field and no other, for every
//    set of required fields; a refusal's text is valid UTF-8 and fits its buffer, whatever the
//    buffer's size (1 to 240 bytes).
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include "protocol/cdr_decode.hpp"
#include "protocol/protocol.hpp"
#include "rt/text.hpp"

namespace {

void check(bool condition) {
  if (!condition) std::abort();
}

void datagrams(const uint8_t* data, size_t size) {
  namespace proto = arash::protocol;
  proto::State state;
  if (proto::decode_state(data, size, state) == proto::Reason::Ok) {
    uint8_t out[proto::kStateSize];
    proto::encode_state(state, out);
    check(size == sizeof out && std::memcmp(out, data, size) == 0);
  }
  proto::Command command;
  if (proto::decode_command(data, size, command) == proto::Reason::Ok) {
    uint8_t out[proto::kCommandSize];
    proto::encode_command(command, out);
    check(size == sizeof out && std::memcmp(out, data, size) == 0);
  }
}

void joint_state(const uint8_t* data, size_t size) {
  namespace dds = arash::dds;
  static const size_t kErrorSizes[] = {1, 2, 7, 33, 96, 97, 98, 200, 240};
  for (unsigned required = 0; required < 8; ++required) {
    for (size_t error_size : kErrorSizes) {
      char error[256];
      std::memset(error, 0x55, sizeof error);
      dds::JointStateFields fields;
      const bool ok = dds::decode_joint_state(data, size, required, fields, error, error_size);
      if (!ok) {
        const size_t length = strnlen(error, error_size);
        check(length < error_size);        // NUL-terminated inside its buffer
        check(error[error_size] == 0x55);  // nothing written past it
        check(arash::text::is_valid_utf8(error, length));
        continue;
      }
      const bool present[3] = {fields.has_position, fields.has_velocity, fields.has_effort};
      const double* values[3] = {fields.position, fields.velocity, fields.effort};
      for (int f = 0; f < 3; ++f) {
        if (required & (1u << f)) check(present[f]);
        if (present[f])
          for (int i = 0; i < 3; ++i) check(std::isfinite(values[f][i]));
      }
    }
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  datagrams(data, size);
  joint_state(data, size);
  return 0;
}
