// The virtual eye's force law in the real-time core (issue 24, docs/eye.md "Rendering in the
// core"): every answered STATE, from the measured joints, the tool tip by the model's forward
// kinematics, the retina's tissue force and the virtual fixtures' force, the rendered force
// clip(force_gain retina + fixtures) and its joint efforts J_v^T F, which the core adds to the
// commanding controller's effort before the driver's safety path. `retina` is the tissue law at
// the penetration predicted prediction_horizon ahead through the last three STATEs' distances
// (the board's known delay compensated: docs/eye.md "Stability"); those are the one state the
// renderer keeps. The Python twin, arash_control.eye.forces.render, is its oracle
// (test/eye/test_eye_native_render.py).
//
// No ROS, no allocation after construction (the model's buffers are its own), no lock, no
// exception on the real-time path. One renderer per thread (the model is not thread-safe).
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>

#include "control/model.hpp"
#include "driver/core.hpp"

namespace arash::control {

// config/eye.yaml as the core needs it (Python loads and checks it: arash_control.eye.config,
// then arash_control.eye.native.eye_settings), plus the task's fixture switches (tasks.yaml).
// SI units, base frame.
struct EyeSettings {
  double centre[3] = {0, 0, 0};                       // globe.centre [m]
  double radius = 0.012;                              // globe.radius [m]
  double anterior_axis[3] = {1, 0, 0};                // globe.anterior_axis (unit, centre -> cornea)
  double retina_cap_half_angle = 1.5707963267948966;  // rad from the posterior pole
  double retina_stiffness = 50.0;                     // N/m
  double retina_damping = 0.02;                       // N s/m
  double lens_radius = 0.0045;                        // m
  double lens_depth = 0.0055;                         // m behind the anterior pole
  double fixture_stiffness = 2000.0;                  // N/m
  double fixture_damping = 2.0;                       // N s/m
  double no_fly_margin = 0.0005;                      // m above the retina
  double force_gain = 100.0;                          // render.force_gain [-]
  double force_clip = 2.0;                            // render.force_clip [N]
  double prediction_horizon = 0.001;                  // render.prediction_horizon [s], in [0, 0.01]
  bool lens = true;                                   // the lens fixture on
  bool no_fly = false;                                // the no-fly margin on
};

// Why `settings` cannot be rendered (a non-finite or out-of-range value; an axis that is not a
// unit vector), written into `message`; false for valid settings.
bool eye_settings_problem(const EyeSettings& settings, char* message, size_t size);

// One state's rendering (SI units, base frame, at the tool tip): docs/eye.md, "The force law".
struct EyeForces {
  Vec3 tip = Vec3::Zero();           // m
  Vec3 tip_velocity = Vec3::Zero();  // m/s
  Vec3 tissue = Vec3::Zero();        // N: the retina's force on the tool, unscaled
  Vec3 retina = Vec3::Zero();        // N: the tissue law at the predicted penetration, unscaled
  Vec3 fixture = Vec3::Zero();       // N: the fixtures' force (at the console's scale)
  Vec3 rendered = Vec3::Zero();      // N: clip(force_gain retina + fixture, force_clip)
  Vec3 effort = Vec3::Zero();        // N m, N m, N: J_v^T rendered
  bool clipped = false;
  double r = 0.0;              // |p - c| [m]
  double wall_distance = 0.0;  // R - r [m] (> 0 inside the globe)
  Vec3 normal = Vec3::Zero();  // the globe's outward normal at the tip's direction
  bool over_retina = false;
  double penetration = 0.0;          // m into the retina
  double radial_rate = 0.0;          // m/s: (r - r_1) / dt_1 from the previous STATE (0: none)
  double radial_acceleration = 0.0;  // m/s^2: twice the second divided difference (0: fewer than 3)
  double predicted = 0.0;            // m: the penetration prediction_horizon ahead (0 off contact)
  double lens_distance = 0.0;        // |p - c_L| - r_L [m] (< 0 inside the lens)
  Vec3 lens_normal = Vec3::Zero();
};

class EyeRenderer {
 public:
  // Throws std::invalid_argument naming the problem (eye_settings_problem).
  EyeRenderer(const Model& model, const EyeSettings& settings);
  const EyeSettings& settings() const { return settings_; }
  // The rendering of the joint state (q, qd) [rad, rad, m; rad/s, rad/s, m/s] measured at
  // `time_ns` (the board's tick time): the prediction extrapolates the distances of this call
  // and the two before, each step 0 < dt <= 10 ms (fewer: a lower order, none alone).
  void render(const Vec3& q, const Vec3& qd, int64_t time_ns, EyeForces& out);
  // Forget the previous STATEs (the next render predicts nothing).
  void reset() { previous_count_ = 0; }

 private:
  Model model_;
  EyeSettings settings_;
  Vec3 centre_, anterior_, lens_centre_;
  double cap_cosine_;  // over the retina: cos(angle from the posterior pole) >= this
  Mat3 jacobian_;
  // The two STATEs before (index 0 the newest): their distance r [m] and tick time [ns].
  int previous_count_ = 0;
  double previous_r_[2] = {0.0, 0.0};
  int64_t previous_time_ns_[2] = {0, 0};
};

}  // namespace arash::control

namespace arash::core {

// The renderer as the core's InCoreRenderer (a copy of `model` of its own).
std::unique_ptr<InCoreRenderer> make_in_core_renderer(const Model& model, const control::EyeSettings& settings);

}  // namespace arash::core
