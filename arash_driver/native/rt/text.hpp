// Fixed-buffer text for reports and refusal reasons on the 1 kHz path: no allocation, no
// exceptions, no locale. Every text is valid UTF-8 (it crosses into Python as a str): a cut
// never splits a character, bytes from the wire go in through append_utf8, and a buffer
// another function filled (snprintf) is repaired with make_valid_utf8. The numbers are written as the Python controller
// writes them (its texts are the oracle): `repr` of a float (shortest round trip, Python's layout), printf-style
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
  // `text` must be valid UTF-8 (a cut backs off to the start of a character).
  Text& append(const char* text, size_t length);
  // Bytes of any content (a name from the wire): each maximal ill-formed subsequence becomes
  // U+FFFD, as Python's bytes.decode("utf-8", "replace") and rclpy's strings read them.
  Text& append_utf8(const char* bytes, size_t length);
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

// The length of the well-formed UTF-8 sequence at bytes[0 .. length-1] (1..4), or 0 with the
// length of its maximal ill-formed subpart (>= 1) in `bad` (Unicode 15, 3.9, "U+FFFD
// substitution of maximal subparts").
size_t utf8_sequence(const unsigned char* bytes, size_t length, size_t& bad);
// Make a NUL-terminated buffer valid UTF-8 in place (its length never grows): a character cut
// at the end (snprintf's truncation) is dropped, any other ill-formed byte becomes '?'. The
// one repair every producer of a fixed-buffer text calls before the text leaves the core.
void make_valid_utf8(char* buffer);
bool is_valid_utf8(const char* text, size_t length);

}  // namespace arash::text
