#include "rt/text.hpp"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

namespace arash::text {
namespace {

constexpr char kEllipsis[] = "...";
constexpr size_t kEllipsisLength = sizeof kEllipsis - 1;

// Power of ten as numpy.round uses it (exact for the small exponents used here).
double power_of_ten(int exponent) {
  double value = 1.0;
  for (int i = 0; i < exponent; ++i) value *= 10.0;
  return value;
}

}  // namespace

Text::Text(char* buffer, size_t capacity) : buffer_(buffer), capacity_(capacity) {
  if (capacity_ > 0) buffer_[0] = '\0';
}

void Text::clear() {
  length_ = 0;
  truncated_ = false;
  if (capacity_ > 0) buffer_[0] = '\0';
}

Text& Text::append(const char* text, size_t length) {
  if (capacity_ == 0 || truncated_) return *this;
  const size_t room = capacity_ - 1 - length_;
  if (length <= room) {
    std::memcpy(buffer_ + length_, text, length);
    length_ += length;
    buffer_[length_] = '\0';
    return *this;
  }
  // Cut: keep what fits, leaving room for the ellipsis at the very end, and never half a
  // character (a UTF-8 continuation byte 10xxxxxx does not start one).
  truncated_ = true;
  const size_t keep_end = capacity_ - 1 > kEllipsisLength ? capacity_ - 1 - kEllipsisLength : 0;
  if (length_ < keep_end) {
    size_t keep = keep_end - length_;
    for (int back = 0; back < 3 && keep > 0 && (static_cast<unsigned char>(text[keep]) & 0xC0) == 0x80; ++back) --keep;
    std::memcpy(buffer_ + length_, text, keep);
    length_ += keep;
  } else {
    length_ = keep_end;
    // the cut is inside what was appended before: back off to a character's start
    for (int back = 0; back < 3 && length_ > 0 && (static_cast<unsigned char>(buffer_[length_]) & 0xC0) == 0x80; ++back)
      --length_;
  }
  const size_t tail = capacity_ - 1 - length_ < kEllipsisLength ? capacity_ - 1 - length_ : kEllipsisLength;
  std::memcpy(buffer_ + length_, kEllipsis, tail);
  length_ += tail;
  buffer_[length_] = '\0';
  return *this;
}

Text& Text::append(const char* text) { return append(text, std::strlen(text)); }

Text& Text::append_utf8(const char* bytes, size_t length) {
  static const char kReplacement[] = "\xEF\xBF\xBD";  // U+FFFD
  const auto* data = reinterpret_cast<const unsigned char*>(bytes);
  size_t start = 0, at = 0;  // [start, at): well-formed bytes not yet appended
  while (at < length && !truncated_) {
    size_t bad = 0;
    const size_t good = utf8_sequence(data + at, length - at, bad);
    if (good > 0) {
      at += good;
      continue;
    }
    append(bytes + start, at - start);
    append(kReplacement, 3);
    at += bad;
    start = at;
  }
  if (!truncated_) append(bytes + start, at - start);
  return *this;
}

Text& Text::appendf(const char* format, ...) {
  char scratch[256];
  va_list args;
  va_start(args, format);
  const int written = std::vsnprintf(scratch, sizeof scratch, format, args);
  va_end(args);
  if (written < 0) return *this;
  const size_t length =
      static_cast<size_t>(written) < sizeof scratch ? static_cast<size_t>(written) : sizeof scratch - 1;
  return append(scratch, length);
}

Text& Text::append_repr(double value) {
  if (std::isnan(value)) return append("nan");
  if (std::isinf(value)) return append(value > 0 ? "inf" : "-inf");
  // Shortest round-trip digits in scientific form "d.ddde+XX", laid out as Python's repr does:
  // positional for 1e-4 <= |x| < 1e16, else "d.ddde+XX" (two exponent digits at least).
  char sci[40];
  const auto result = std::to_chars(sci, sci + sizeof sci, value, std::chars_format::scientific);
  *result.ptr = '\0';
  const char* p = sci;
  bool negative = false;
  if (*p == '-') {
    negative = true;
    ++p;
  }
  char digits[24];
  size_t ndigits = 0;
  for (; *p != 'e' && *p != '\0'; ++p)
    if (*p != '.' && ndigits < sizeof digits) digits[ndigits++] = *p;
  const int exponent = (*p == 'e') ? std::atoi(p + 1) : 0;
  // Python drops trailing zeros of the shortest digits ("1.0" has the one digit "1").
  while (ndigits > 1 && digits[ndigits - 1] == '0') --ndigits;
  if (value == 0.0) ndigits = 1;
  const int decpt = exponent + 1;  // value = 0.d1d2... x 10^decpt
  char out[48];
  size_t n = 0;
  if (negative) out[n++] = '-';
  if (decpt <= -4 || decpt > 16) {
    out[n++] = digits[0];
    if (ndigits > 1) {
      out[n++] = '.';
      for (size_t i = 1; i < ndigits; ++i) out[n++] = digits[i];
    }
    n += static_cast<size_t>(
        std::snprintf(out + n, sizeof out - n, "e%c%02d", exponent < 0 ? '-' : '+', std::abs(exponent)));
  } else if (decpt <= 0) {
    out[n++] = '0';
    out[n++] = '.';
    for (int i = 0; i < -decpt; ++i) out[n++] = '0';
    for (size_t i = 0; i < ndigits; ++i) out[n++] = digits[i];
  } else if (static_cast<size_t>(decpt) >= ndigits) {
    for (size_t i = 0; i < ndigits; ++i) out[n++] = digits[i];
    for (size_t i = ndigits; i < static_cast<size_t>(decpt); ++i) out[n++] = '0';
    out[n++] = '.';
    out[n++] = '0';
  } else {
    for (size_t i = 0; i < static_cast<size_t>(decpt); ++i) out[n++] = digits[i];
    out[n++] = '.';
    for (size_t i = static_cast<size_t>(decpt); i < ndigits; ++i) out[n++] = digits[i];
  }
  return append(out, n);
}

Text& Text::append_repr(const std::array<double, 3>& values) {
  append("[");
  for (size_t i = 0; i < values.size(); ++i) {
    if (i > 0) append(", ");
    append_repr(values[i]);
  }
  return append("]");
}

Text& Text::append_rounded(const std::array<double, 3>& values, int decimals) {
  const double scale = power_of_ten(decimals);
  std::array<double, 3> rounded{};
  for (size_t i = 0; i < values.size(); ++i) rounded[i] = std::nearbyint(values[i] * scale) / scale;
  return append_repr(rounded);
}

void copy_truncated(char* destination, size_t capacity, const char* source) {
  Text text(destination, capacity);
  text.append_utf8(source, std::strlen(source));
}

size_t utf8_sequence(const unsigned char* bytes, size_t length, size_t& bad) {
  bad = 0;
  if (length == 0) return 0;
  const unsigned char lead = bytes[0];
  if (lead < 0x80) return 1;
  size_t need;
  unsigned char low = 0x80, high = 0xBF;  // the second byte's range
  if (lead >= 0xC2 && lead <= 0xDF) {
    need = 2;
  } else if (lead >= 0xE0 && lead <= 0xEF) {
    need = 3;
    if (lead == 0xE0) low = 0xA0;   // no overlong form
    if (lead == 0xED) high = 0x9F;  // no surrogate
  } else if (lead >= 0xF0 && lead <= 0xF4) {
    need = 4;
    if (lead == 0xF0) low = 0x90;   // no overlong form
    if (lead == 0xF4) high = 0x8F;  // nothing past U+10FFFF
  } else {
    bad = 1;  // a continuation byte, C0, C1, F5..FF: never a character's start
    return 0;
  }
  size_t at = 1;
  for (; at < need && at < length; ++at) {
    const unsigned char byte = bytes[at];
    const bool ok = at == 1 ? (byte >= low && byte <= high) : (byte >= 0x80 && byte <= 0xBF);
    if (!ok) break;
  }
  if (at == need) return need;
  bad = at;  // the lead byte and the continuation bytes that fitted it
  return 0;
}

bool is_valid_utf8(const char* text, size_t length) {
  const auto* data = reinterpret_cast<const unsigned char*>(text);
  size_t bad = 0;
  for (size_t at = 0; at < length;) {
    const size_t good = utf8_sequence(data + at, length - at, bad);
    if (good == 0) return false;
    at += good;
  }
  return true;
}

void make_valid_utf8(char* buffer) {
  auto* data = reinterpret_cast<unsigned char*>(buffer);
  const size_t length = std::strlen(buffer);
  size_t bad = 0;
  for (size_t at = 0; at < length;) {
    const size_t good = utf8_sequence(data + at, length - at, bad);
    if (good > 0) {
      at += good;
      continue;
    }
    if (at + bad == length && bad > 0 && data[at] >= 0xC2 && data[at] <= 0xF4) {
      buffer[at] = '\0';  // a character cut at the end: dropped
      return;
    }
    for (size_t i = 0; i < bad; ++i) buffer[at + i] = '?';
    at += bad;
  }
}

}  // namespace arash::text
