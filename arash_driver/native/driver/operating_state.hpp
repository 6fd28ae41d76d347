// The console's operating state (CRTK): one type for the driver's state machine, the samples
// it hands on and the controller that commands only while Enabled.
#pragma once

#include <cstdint>

namespace arash {

// Unknown: not known yet (a controller before its first operating_state); the driver's own
// state machine is never Unknown.
enum class OperatingState : uint8_t { Disabled = 0, Enabled = 1, Fault = 2, Unknown = 3 };

// The CRTK strings "DISABLED", "ENABLED", "FAULT", and "UNKNOWN".
inline const char* operating_state_name(OperatingState state) {
  switch (state) {
    case OperatingState::Disabled: return "DISABLED";
    case OperatingState::Enabled: return "ENABLED";
    case OperatingState::Fault: return "FAULT";
    case OperatingState::Unknown: return "UNKNOWN";
  }
  return "UNKNOWN";
}

}  // namespace arash
