// The parts of the Python binding, one file each (module.cpp calls them in order).
#pragma once

#include <nanobind/nanobind.h>

#include <cstdint>
#include <cstring>
#include <string>
#include <utility>

#include "control/controller.hpp"
#include "driver/core.hpp"

namespace arash::bind {

// Every text of the core that crosses into Python becomes a str through this one function,
// whatever its bytes: each ill-formed UTF-8 sequence becomes U+FFFD (bytes.decode("utf-8",
// "replace")), so a text can never raise UnicodeDecodeError in the thread that takes it (one
// cut mid-character killed the driver's events thread). The producers make their texts valid
// already (text.hpp: make_valid_utf8, Text); this is the guard where the texts leave.
inline nanobind::str utf8_str(const char* data, size_t length) {
  PyObject* str = PyUnicode_DecodeUTF8(data, static_cast<Py_ssize_t>(length), "replace");
  if (str == nullptr) throw nanobind::python_error();
  return nanobind::steal<nanobind::str>(str);
}
inline nanobind::str utf8_str(const char* text) { return utf8_str(text, std::strlen(text)); }
inline nanobind::str utf8_str(const std::string& text) { return utf8_str(text.data(), text.size()); }

// A controller request (a control.Request value) sent to whatever runs the controller between
// samples (the real-time core, the controller node's native loop): applied, or only checked,
// with the GIL released while it waits for the reply. (ok, message).
template <class Runner>
nanobind::tuple control_request(Runner& runner, const control::Request& request, bool check_only, double timeout_s) {
  uint8_t payload[sizeof(control::Request)];
  std::memcpy(payload, &request, sizeof request);
  core::Reply reply;
  {
    nanobind::gil_scoped_release release;
    reply = runner.call(check_only ? core::RequestKind::ControllerCheck : core::RequestKind::Controller, payload,
                        sizeof payload, timeout_s);
  }
  return nanobind::make_tuple(reply.ok, utf8_str(reply.message));
}

void core(nanobind::module_& m);        // bind_core.cpp: the console's real-time core
void controller(nanobind::module_& m);  // bind_controller.cpp: the control laws and modes
void emulator(nanobind::module_& m);    // bind_emulator.cpp: the emulated board and plant
void dds(nanobind::module_& m);         // bind_dds.cpp: the 1 kHz topics over rcl, without Python
void eye(nanobind::module_& m);         // bind_eye.cpp: the virtual eye's rendering
}  // namespace arash::bind
