// A tiny assertion harness for the native unit tests (no framework to download): TEST(name)
// registers a case, CHECK(cond) and CHECK_NEAR(a, b, tol) record a failure with file, line and
// the values, and main() (units.cpp) runs every case, printing one line per case and a summary.
// A case that throws fails with the exception's text.
#pragma once

#include <cmath>
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

namespace arash::check {

struct Case {
  const char* name;
  std::function<void()> body;
};

inline std::vector<Case>& registry() {
  static std::vector<Case> cases;
  return cases;
}

// Failures of the case that runs (reset per case by the runner).
inline std::vector<std::string>& failures() {
  static std::vector<std::string> list;
  return list;
}

struct Registrar {
  Registrar(const char* name, std::function<void()> body) { registry().push_back({name, std::move(body)}); }
};

inline void fail(const char* file, int line, const std::string& what) {
  failures().push_back(std::string(file) + ":" + std::to_string(line) + ": " + what);
}

inline std::string show(double value) {
  char text[64];
  std::snprintf(text, sizeof text, "%.17g", value);
  return text;
}

}  // namespace arash::check

#define ARASH_CHECK_JOIN2(a, b) a##b
#define ARASH_CHECK_JOIN(a, b) ARASH_CHECK_JOIN2(a, b)
#define TEST(name)                                                                         \
  static void name();                                                                      \
  static const ::arash::check::Registrar ARASH_CHECK_JOIN(registrar_, name)(#name, &name); \
  static void name()

#define CHECK(condition)                                                    \
  do {                                                                      \
    if (!(condition)) ::arash::check::fail(__FILE__, __LINE__, #condition); \
  } while (0)

// |actual - expected| <= tolerance (both printed on failure; NaN fails).
#define CHECK_NEAR(actual, expected, tolerance)                                                               \
  do {                                                                                                        \
    const double arash_actual_ = (actual), arash_expected_ = (expected);                                      \
    if (!(std::fabs(arash_actual_ - arash_expected_) <= (tolerance)))                                         \
      ::arash::check::fail(__FILE__, __LINE__,                                                                \
                           std::string(#actual " = ") + ::arash::check::show(arash_actual_) + ", expected " + \
                               ::arash::check::show(arash_expected_) + " within " #tolerance);                \
  } while (0)

#define CHECK_EQ(actual, expected)                                                                \
  do {                                                                                            \
    const auto arash_actual_ = (actual);                                                          \
    const auto arash_expected_ = (expected);                                                      \
    if (!(arash_actual_ == arash_expected_))                                                      \
      ::arash::check::fail(__FILE__, __LINE__,                                                    \
                           std::string(#actual " == " #expected ": ") +                           \
                               std::to_string(static_cast<long long>(arash_actual_)) +            \
                               " != " + std::to_string(static_cast<long long>(arash_expected_))); \
  } while (0)
