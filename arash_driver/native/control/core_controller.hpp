// The in-core controller: arash::control::Controller as the real-time core's InCoreController.
// Requests carry a control::Request in core::Request::payload; a set_mode(track) (or a new
// trajectory while tracking) is first planned and checked from the newest measurement, on the
// core's thread, so that a refusal is the request's reply and nothing changes.
#pragma once

#include <memory>

#include "control/controller.hpp"
#include "driver/core.hpp"

namespace arash::core {

static_assert(sizeof(control::Request) <= sizeof(Request::payload), "a controller request must fit a core request");

std::unique_ptr<InCoreController> make_in_core_controller(const Model& model, const control::ControllerConfig& config,
                                                          control::Mode mode, const control::Gains& gains,
                                                          bool feedforward, const control::TrajectorySpec* trajectory);

}  // namespace arash::core
