#include "bindings.hpp"

namespace arash::bind {
void core(nanobind::module_& m) {}
}  // namespace arash::bind
