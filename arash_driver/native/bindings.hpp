// The parts of the Python binding, one file each (module.cpp calls them in order).
#pragma once

#include <nanobind/nanobind.h>

namespace arash::bind {
void core(nanobind::module_& m);        // bind_core.cpp: the console's real-time core
void controller(nanobind::module_& m);  // bind_controller.cpp: the control laws and modes
void emulator(nanobind::module_& m);    // bind_emulator.cpp: the emulated board and plant
void dds(nanobind::module_& m);         // bind_dds.cpp: the 1 kHz topics over rcl, without Python
}  // namespace arash::bind
