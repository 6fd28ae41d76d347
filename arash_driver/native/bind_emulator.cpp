#include "bindings.hpp"

namespace arash::bind {
void emulator(nanobind::module_& m) {}
}  // namespace arash::bind
