// What the runner (units.cpp) gives the cases.
#pragma once

#include <string>

namespace arash::check {
std::string& vectors_path();  // --vectors FILE ("" when not given)
}  // namespace arash::check
