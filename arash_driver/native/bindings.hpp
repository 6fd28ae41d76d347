// The parts of the Python binding, one file each (module.cpp calls them in order).
#pragma once

#include <nanobind/nanobind.h>

#include <cstdint>
#include <cstring>
#include <string>
#include <utility>

#include "controller.hpp"
#include "core.hpp"

namespace arash::bind {

// A controller request (a control.Request value) sent to whatever runs the controller between
// samples (the real-time core, the controller node's native loop): applied, or only checked,
// with the GIL released while it waits for the reply. (ok, message).
template <class Runner>
std::pair<bool, std::string> control_request(Runner& runner, const control::Request& request, bool check_only,
                                             double timeout_s) {
  uint8_t payload[sizeof(control::Request)];
  std::memcpy(payload, &request, sizeof request);
  core::Reply reply;
  {
    nanobind::gil_scoped_release release;
    reply = runner.call(check_only ? core::RequestKind::ControllerCheck : core::RequestKind::Controller, payload,
                        sizeof payload, timeout_s);
  }
  return {reply.ok, std::string(reply.message)};
}

void core(nanobind::module_& m);        // bind_core.cpp: the console's real-time core
void controller(nanobind::module_& m);  // bind_controller.cpp: the control laws and modes
void emulator(nanobind::module_& m);    // bind_emulator.cpp: the emulated board and plant
void dds(nanobind::module_& m);         // bind_dds.cpp: the 1 kHz topics over rcl, without Python
}  // namespace arash::bind
