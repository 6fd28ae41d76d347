// The runner of the native unit tests (arash_native_units, built by ros_ws/setup.sh and run by
// test/native/test_native_units.py): every TEST of the test_*.cpp files, one line per case,
// "FAIL <case>: <file:line: what>" for each failed check, exit status 1 when any case failed.
//   arash_native_units [--vectors FILE] [CASE ...]   (or --list: the cases' names)
// --vectors: the spec's protocol vectors as text lines (test_native_units.py writes them from
// docs/spec/protocol_vectors.json); CASE: run only the cases so named.
#include "test/units.hpp"

#include <cstring>
#include <exception>
#include <string>
#include <vector>

#include "test/check.hpp"

namespace arash::check {
std::string& vectors_path() {
  static std::string path;
  return path;
}
}  // namespace arash::check

int main(int argc, char** argv) {
  std::vector<std::string> only;
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--list") == 0) {
      for (const auto& test : arash::check::registry()) std::printf("%s\n", test.name);
      return 0;
    }
    if (std::strcmp(argv[i], "--vectors") == 0 && i + 1 < argc) {
      arash::check::vectors_path() = argv[++i];
    } else {
      only.emplace_back(argv[i]);
    }
  }
  int failed = 0, ran = 0;
  for (const auto& test : arash::check::registry()) {
    if (!only.empty()) {
      bool wanted = false;
      for (const auto& name : only) wanted |= name == test.name;
      if (!wanted) continue;
    }
    arash::check::failures().clear();
    try {
      test.body();
    } catch (const std::exception& exc) {
      arash::check::failures().push_back(std::string("threw: ") + exc.what());
    } catch (...) {
      arash::check::failures().push_back("threw a non-std exception");
    }
    ++ran;
    if (arash::check::failures().empty()) {
      std::printf("ok   %s\n", test.name);
    } else {
      ++failed;
      for (const auto& failure : arash::check::failures()) std::printf("FAIL %s: %s\n", test.name, failure.c_str());
    }
  }
  std::printf("%d cases, %d failed\n", ran, failed);
  if (ran == 0) return 2;  // a filter that matched nothing is no pass
  return failed == 0 ? 0 : 1;
}
