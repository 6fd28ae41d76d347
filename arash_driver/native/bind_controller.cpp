#include "bindings.hpp"

namespace arash::bind {
void controller(nanobind::module_& m) {}
}  // namespace arash::bind
