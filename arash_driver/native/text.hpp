// Fixed-buffer text for reports and refusal reasons on the 1 kHz path: no allocation, no
// exceptions, no locale. The numbers are written as the Python controller writes them (its
// texts are the oracle): `repr` of a float (shortest round trip, Python's layout), printf-style
// "%.6g"/"%.3f" (what Python's format specs give), lists as "[a, b, c]".
#pragma once

#include <array>
#include <cstdarg>
#include <cstddef>

namespace arash::text {

class Text {
 public:
  // Writes into buffer[0 .. capacity-1] (always NUL-terminated); a longer text is cut and ends
  // in "..." (truncated() says so).
  Text(char* buffer, size_t capacity);

  void clear();
  Text& append(const char* text);
  Text& append(const char* text, size_t length);
  // printf-style (vsnprintf: no allocation for the formats used here).
  Text& appendf(const char* format, ...) __attribute__((format(printf, 2, 3)));
  // Python's repr(float): "0.1", "1.0", "1e-05", "-0.0", "inf", "nan".
  Text& append_repr(double value);
  // Python's list(...) of floats: "[0.1, 1.0, -0.027]".
  Text& append_repr(const std::array<double, 3>& values);
  // numpy.round(values, decimals).tolist(): rint(x * 10^d) / 10^d, then repr.
  Text& append_rounded(const std::array<double, 3>& values, int decimals);

  const char* c_str() const { return buffer_; }
  size_t size() const { return length_; }
  bool truncated() const { return truncated_; }

 private:
  char* buffer_;
  size_t capacity_;
  size_t length_ = 0;
  bool truncated_ = false;
};

// Copy `source` into destination[capacity] (NUL-terminated); a longer one is cut with "...".
void copy_truncated(char* destination, size_t capacity, const char* source);

}  // namespace arash::text
