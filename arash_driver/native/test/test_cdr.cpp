// The CDR reader of sensor_msgs/JointState (protocol/cdr_decode.cpp) on messages built here by
// the XCDR1 rules (encapsulation header, then each primitive aligned to its size from the
// payload's start), in both byte orders.
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "protocol/cdr_decode.hpp"
#include "test/check.hpp"

namespace {

class CdrBuilder {
 public:
  explicit CdrBuilder(bool little) : little_(little) {
    bytes_ = {0x00, static_cast<uint8_t>(little ? 0x01 : 0x00), 0x00, 0x00};
  }
  void u32(uint32_t value) {
    align(4);
    put(&value, 4);
  }
  void i32(int32_t value) {
    align(4);
    put(&value, 4);
  }
  void f64(double value) {
    align(8);
    put(&value, 8);
  }
  void str(const std::string& text) {
    u32(static_cast<uint32_t>(text.size() + 1));
    for (char c : text) bytes_.push_back(static_cast<uint8_t>(c));
    bytes_.push_back(0);
  }
  void joint_state(int32_t sec, uint32_t nanosec, const std::vector<std::string>& names,
                   const std::vector<std::vector<double>>& fields) {
    i32(sec);
    u32(nanosec);
    str("base");
    u32(static_cast<uint32_t>(names.size()));
    for (const auto& name : names) str(name);
    for (const auto& values : fields) {
      u32(static_cast<uint32_t>(values.size()));
      for (double x : values) f64(x);
    }
  }
  const std::vector<uint8_t>& bytes() const { return bytes_; }

 private:
  void align(size_t n) {
    while ((bytes_.size() - 4) % n != 0) bytes_.push_back(0);
  }
  void put(const void* value, size_t size) {
    uint8_t raw[8];
    std::memcpy(raw, value, size);  // the host is little-endian (x86-64, aarch64)
    for (size_t i = 0; i < size; ++i) bytes_.push_back(little_ ? raw[i] : raw[size - 1 - i]);
  }
  bool little_;
  std::vector<uint8_t> bytes_;
};

using arash::dds::JointStateFields;

bool decode(const CdrBuilder& message, unsigned required, JointStateFields& out, std::string& error,
            bool allow_unnamed = false) {
  char text[256] = {0};
  const bool ok = arash::dds::decode_joint_state(message.bytes().data(), message.bytes().size(), required, out, text,
                                                 sizeof text, allow_unnamed);
  error = text;
  return ok;
}

}  // namespace

TEST(cdr_joint_state_both_byte_orders_names_in_any_order) {
  for (bool little : {true, false}) {
    CdrBuilder message(little);
    message.joint_state(12, 345, {"d", "phi", "psi"}, {{0.3, 0.1, 0.2}, {3.0, 1.0, 2.0}, {}});
    JointStateFields out;
    std::string error;
    CHECK(decode(message, arash::dds::kPosition | arash::dds::kVelocity, out, error));
    CHECK(error.empty());
    CHECK_EQ(out.stamp_ns, 12000000345LL);
    CHECK(out.has_position && out.has_velocity && !out.has_effort);
    CHECK(out.named);
    CHECK_NEAR(out.position[0], 0.1, 0.0);  // [phi, psi, d] order, bit for bit
    CHECK_NEAR(out.position[1], 0.2, 0.0);
    CHECK_NEAR(out.position[2], 0.3, 0.0);
    CHECK_NEAR(out.velocity[0], 1.0, 0.0);
    CHECK_NEAR(out.velocity[2], 3.0, 0.0);
  }
}

TEST(cdr_joint_state_refusals) {
  JointStateFields out;
  std::string error;
  {
    CdrBuilder message(true);  // an unknown joint name
    message.joint_state(0, 0, {"phi", "psi", "x"}, {{0, 0, 0}, {}, {}});
    CHECK(!decode(message, arash::dds::kPosition, out, error));
    CHECK(!error.empty());
  }
  {
    CdrBuilder message(true);  // a required field missing
    message.joint_state(0, 0, {"phi", "psi", "d"}, {{0, 0, 0}, {}, {}});
    CHECK(!decode(message, arash::dds::kEffort, out, error));
    CHECK(!error.empty());
  }
  {
    CdrBuilder message(true);  // a non-finite entry
    message.joint_state(0, 0, {"phi", "psi", "d"}, {{0, std::nan(""), 0}, {}, {}});
    CHECK(!decode(message, arash::dds::kPosition, out, error));
  }
  {
    CdrBuilder message(true);  // cut short: every prefix of a valid message is refused
    message.joint_state(1, 2, {"phi", "psi", "d"}, {{0.1, 0.2, 0.3}, {}, {}});
    const auto& bytes = message.bytes();
    for (size_t size = 0; size < bytes.size(); ++size) {
      char text[128];
      CHECK(!arash::dds::decode_joint_state(bytes.data(), size, arash::dds::kPosition, out, text, sizeof text));
    }
    CHECK(decode(message, arash::dds::kPosition, out, error));  // and the whole of it is taken
  }
  {
    CdrBuilder message(true);  // no names: refused unless allowed (CRTK), then in [phi, psi, d] order
    message.joint_state(0, 0, {}, {{}, {}, {1.0, 2.0, 3.0}});
    CHECK(!decode(message, arash::dds::kEffort, out, error));
    CHECK(decode(message, arash::dds::kEffort, out, error, true));
    CHECK(!out.named);
    CHECK_NEAR(out.effort[1], 2.0, 0.0);
  }
}
