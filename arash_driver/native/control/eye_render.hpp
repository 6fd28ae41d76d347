// The virtual eye's force law in the real-time core (issue 24, docs/eye.md "Rendering in the
// core"): every answered STATE, from the measured joints, the tool tip by the model's forward
// kinematics, the retina's tissue force and the virtual fixtures' force, the rendered force
// clip(force_gain tissue + fixtures) and its joint efforts J_v^T F, which the core adds to the
// commanding controller's effort before the driver's safety path. The Python twin,
// arash_control.eye.forces.render, is its oracle (test/eye/test_native_render.py).
//
// No ROS, no allocation after construction (the model's buffers are its own), no lock, no
// exception on the real-time path. One renderer per thread (the model is not thread-safe).
#pragma once

#include <cstddef>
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
  Vec3 fixture = Vec3::Zero();       // N: the fixtures' force (at the console's scale)
  Vec3 rendered = Vec3::Zero();      // N: clip(force_gain tissue + fixture, force_clip)
  Vec3 effort = Vec3::Zero();        // N m, N m, N: J_v^T rendered
  bool clipped = false;
  double r = 0.0;              // |p - c| [m]
  double wall_distance = 0.0;  // R - r [m] (> 0 inside the globe)
  Vec3 normal = Vec3::Zero();  // the globe's outward normal at the tip's direction
  bool over_retina = false;
  double penetration = 0.0;    // m into the retina
  double lens_distance = 0.0;  // |p - c_L| - r_L [m] (< 0 inside the lens)
  Vec3 lens_normal = Vec3::Zero();
};

class EyeRenderer {
 public:
  // Throws std::invalid_argument naming the problem (eye_settings_problem).
  EyeRenderer(const Model& model, const EyeSettings& settings);
  const EyeSettings& settings() const { return settings_; }
  // The rendering of the joint state (q, qd) [rad, rad, m; rad/s, rad/s, m/s].
  void render(const Vec3& q, const Vec3& qd, EyeForces& out);

 private:
  Model model_;
  EyeSettings settings_;
  Vec3 centre_, anterior_, lens_centre_;
  double cap_cosine_;  // over the retina: cos(angle from the posterior pole) >= this
  Mat3 jacobian_;
};

}  // namespace arash::control

namespace arash::core {

// The renderer as the core's InCoreRenderer (a copy of `model` of its own).
std::unique_ptr<InCoreRenderer> make_in_core_renderer(const Model& model, const control::EyeSettings& settings);

}  // namespace arash::core
