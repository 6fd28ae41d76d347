// Physics of the emulated console: a port of arash_driver/plant.py's ConsolePlant (which stays as
// the tests' oracle: test_plant.py runs both on the same effort sequences). Same integrator, per
// sub-step of length h (semi-implicit Euler with a friction impulse):
//  1. A = M + h D, D the viscous (and active end-stop) damping: implicit damping keeps the stiff
//     d axis stable at any sub-step;
//  2. v_free = A^-1 (M v + h (tau - C v - g - Ke q - K_stop penetration)): springs explicit
//     (symplectic Euler does not damp the cables' oscillation numerically);
//  3. Coulomb friction as a velocity impulse |lambda_i| <= Fc_i h: projected Gauss-Seidel on
//     W = A^-1, then an exact solve on the joints that stick (they stop at exactly zero velocity);
//  4. q += h v.
// The operations follow plant.py's order; the rigid-body terms come from arash::Model
// (Pinocchio C++), whose rounding differs from the Python bindings' path in the last bits.
// Built once (allocates); step() and everything else allocate nothing: safe on the 1 kHz path.
// Not thread-safe (one Model per plant).
#pragma once

#include <stdexcept>

#include "control/model.hpp"
#include "driver/drivetrain.hpp"

namespace arash::emu {

class PlantError : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

// What the plant models (plant.py PlantOptions; every term on by default).
struct PlantOptions {
  bool viscous = true;
  bool coulomb = true;
  bool elasticity = true;
  bool end_stops = true;
  bool count_quantisation = true;  // false: measured_position() is exact (counts stay integers)
  bool dac_quantisation = true;    // false: fractional DAC codes are applied as given
  int substeps = 10;               // >= 1 (the emulator asks for >= 10: console.md)
  int encoder_scale = 1;           // K: counts = floor(K x motor position in counts)
};

// Joint losses (mechanism.yaml) and end stops (console.yaml), SI units, axes [phi, psi, d].
struct PlantParams {
  Vec3 viscous = Vec3::Zero();     // Fv [N m s/rad, N m s/rad, N s/m]
  Vec3 coulomb = Vec3::Zero();     // Fc [N m, N m, N]
  Vec3 elasticity = Vec3::Zero();  // Ke [N m/rad, N m/rad, N/m]
  Vec3 stop_lower = Vec3::Zero();  // end-stop positions [rad, rad, m]
  Vec3 stop_upper = Vec3::Zero();
  Vec3 stop_stiffness = Vec3::Zero();
  Vec3 stop_damping = Vec3::Zero();
};

class Plant {
 public:
  // Throws PlantError for bad options or an initial pose past the end stops.
  Plant(const Model& truth, const PlantParams& params, const PlantOptions& options, const Calibration& calibration,
        const Vec3& initial_pose);
  Plant(const Plant& other) = default;
  Plant& operator=(const Plant&) = delete;

  const PlantOptions& options() const { return options_; }
  const PlantParams& params() const { return params_; }
  const Vec3& q() const { return q_; }
  const Vec3& qd() const { return qd_; }
  double time() const { return time_; }

  // Put the plant at q with velocity qd and set its clock [s]. Throws PlantError for a
  // non-finite state or q past an end stop (when modelled).
  void reset(const Vec3& q, const Vec3& qd, double time);

  // Integrate dt seconds with `effort` (+ `external`, may be null) held constant. Returns false,
  // leaving the state as it was, when an input or the resulting state is not finite or dt <= 0.
  bool step(const Vec3& effort, double dt, const Vec3* external = nullptr);

  // Encoder counts of the true position: floor of the motor side, encoder_scale x.
  void counts(int32_t out[3]) const;
  Vec3 measured_position() const;
  // Joint efforts the amplifiers apply for DAC codes (rounded unless dac_quantisation is off,
  // saturated at full scale, -32768 as -32767).
  Vec3 applied_effort(const Vec3& dac) const;
  // The effort the console applies when a host asks for `effort` (through the DAC and back).
  Vec3 realised_effort(const Vec3& effort) const;
  // J_v(q)^T F of a force F [N] at the tip, in the base frame.
  Vec3 tip_force_torque(const Vec3& force);
  // A point of the instrument `back` m from the tip along its axis, away from the tip (0: the
  // tip; the emulated hand holds the instrument there): its position [m], its velocity
  // J_p(q) qd [m/s] and the joint torques J_p(q)^T F of a force F [N] there, in the base frame.
  // The tip sits at d along the axis from the RCM, so the point is the tip of
  // q - back e_d, and J_p(q) = J_v(q - back e_d).
  Vec3 instrument_point(double back);
  Vec3 instrument_point_velocity(double back);
  Vec3 instrument_point_force_torque(double back, const Vec3& force);
  // Kinetic + gravitational + elastic (cables, compressed end-stop springs) energy [J].
  double energy();
  Vec3 loss_torque(const Vec3& q, const Vec3& qd) const;
  Vec3 penetration(const Vec3& q) const;
  const DriveTrain& drive_train() const { return drive_train_; }
  const DriveTrain& encoder() const { return encoder_; }

 private:
  void substep(Vec3& q, Vec3& v, const Vec3& tau, double h);
  void friction_impulse(Vec3& v, const Mat3& w, double h) const;

  Model model_;
  PlantParams params_;
  PlantOptions options_;
  DriveTrain drive_train_;               // the console's (host view)
  DriveTrain encoder_;                   // the emulated encoder: encoder_scale x the resolution
  Vec3 viscous_, coulomb_, elasticity_;  // the modelled terms (zero where switched off)
  int friction_joints_[3] = {0, 0, 0};
  int friction_count_ = 0;
  Vec3 q_ = Vec3::Zero();
  Vec3 qd_ = Vec3::Zero();
  double time_ = 0.0;
};

}  // namespace arash::emu
