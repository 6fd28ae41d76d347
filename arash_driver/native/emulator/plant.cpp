#include "emulator/plant.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

namespace arash::emu {

namespace {

// Projected Gauss-Seidel sweeps for the friction impulse (plant.py: _PGS_SWEEPS, _PGS_TOLERANCE):
// the 2x2 problem converges in a few; the exact solve afterwards removes what is left.
constexpr int kPgsSweeps = 8;
constexpr double kPgsTolerance = 1e-15;

bool finite(const Vec3& v) { return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]); }

// Inverse of a symmetric positive definite 3x3 matrix by cofactors (plant.py's order).
Mat3 inverse_symmetric(const Mat3& a) {
  const double c00 = a(1, 1) * a(2, 2) - a(1, 2) * a(2, 1);
  const double c01 = a(1, 2) * a(2, 0) - a(1, 0) * a(2, 2);
  const double c02 = a(1, 0) * a(2, 1) - a(1, 1) * a(2, 0);
  const double inv_det = 1.0 / (a(0, 0) * c00 + a(0, 1) * c01 + a(0, 2) * c02);
  const double c11 = a(0, 0) * a(2, 2) - a(0, 2) * a(2, 0);
  const double c12 = a(0, 1) * a(2, 0) - a(0, 0) * a(2, 1);
  const double c22 = a(0, 0) * a(1, 1) - a(0, 1) * a(1, 0);
  const double i00 = c00 * inv_det, i01 = c01 * inv_det, i02 = c02 * inv_det;
  const double i11 = c11 * inv_det, i12 = c12 * inv_det, i22 = c22 * inv_det;
  Mat3 out;
  out << i00, i01, i02, i01, i11, i12, i02, i12, i22;
  return out;
}

Calibration scaled(const Calibration& calibration, int encoder_scale) {
  Calibration out = calibration;
  for (int i = 0; i < 3; ++i) out.counts_per_motor_rev[i] = calibration.counts_per_motor_rev[i] * encoder_scale;
  return out;
}

std::string text(const Vec3& v) {
  std::ostringstream out;
  out.precision(17);
  out << "[" << v[0] << ", " << v[1] << ", " << v[2] << "]";
  return out.str();
}

}  // namespace

Plant::Plant(const Model& truth, const PlantParams& params, const PlantOptions& options, const Calibration& calibration,
             const Vec3& initial_pose)
    : model_(truth),
      params_(params),
      options_(options),
      drive_train_(calibration),
      encoder_(scaled(calibration, options.encoder_scale < 1 ? 1 : options.encoder_scale)) {
  if (options.substeps < 1) throw PlantError("PlantOptions.substeps must be an integer >= 1");
  if (options.encoder_scale < 1) throw PlantError("PlantOptions.encoder_scale must be an integer >= 1");
  viscous_ = options.viscous ? params.viscous : Vec3::Zero();
  coulomb_ = options.coulomb ? params.coulomb : Vec3::Zero();
  elasticity_ = options.elasticity ? params.elasticity : Vec3::Zero();
  for (int i = 0; i < 3; ++i)
    if (coulomb_[i] > 0.0) friction_joints_[friction_count_++] = i;
  reset(initial_pose, Vec3::Zero(), 0.0);
}

Vec3 Plant::penetration(const Vec3& q) const {
  Vec3 out;
  for (int i = 0; i < 3; ++i) out[i] = q[i] - std::min(std::max(q[i], params_.stop_lower[i]), params_.stop_upper[i]);
  return out;
}

void Plant::reset(const Vec3& q, const Vec3& qd, double time) {
  if (!finite(q) || !finite(qd) || !std::isfinite(time)) throw PlantError("q, qd and time must be finite");
  if (options_.end_stops && (penetration(q).array() != 0.0).any())
    throw PlantError("pose " + text(q) + " lies past the end stops [" + text(params_.stop_lower) + ", " +
                     text(params_.stop_upper) + "]");
  q_ = q;
  qd_ = qd;
  time_ = time;
}

bool Plant::step(const Vec3& effort, double dt, const Vec3* external) {
  if (!finite(effort) || (external != nullptr && !finite(*external)) || !std::isfinite(dt) || !(dt > 0.0)) return false;
  Vec3 tau = effort;
  if (external != nullptr) tau = effort + *external;
  const double h = dt / options_.substeps;
  Vec3 q = q_, v = qd_;
  for (int k = 0; k < options_.substeps; ++k) substep(q, v, tau, h);
  if (!finite(q) || !finite(v)) return false;
  q_ = q;
  qd_ = v;
  time_ += dt;
  return true;
}

void Plant::substep(Vec3& q, Vec3& v, const Vec3& tau, double h) {
  const Mat3 m = model_.mass_matrix(q);
  const Vec3 bias = model_.nonlinear_effects(q, v);  // C(q, v) v + g(q)
  double damping[3] = {viscous_[0], viscous_[1], viscous_[2]};
  double force[3];
  for (int i = 0; i < 3; ++i) force[i] = tau[i] - bias[i] - elasticity_[i] * q[i];
  if (options_.end_stops) {
    for (int i = 0; i < 3; ++i) {
      const double past = q[i] > params_.stop_upper[i]   ? q[i] - params_.stop_upper[i]
                          : q[i] < params_.stop_lower[i] ? q[i] - params_.stop_lower[i]
                                                         : 0.0;
      if (past != 0.0) {
        damping[i] += params_.stop_damping[i];
        force[i] -= params_.stop_stiffness[i] * past;
      }
    }
  }
  Mat3 a = m;
  for (int i = 0; i < 3; ++i) a(i, i) += h * damping[i];
  const Mat3 w = inverse_symmetric(a);
  double rhs[3];
  for (int i = 0; i < 3; ++i) rhs[i] = m(i, 0) * v[0] + m(i, 1) * v[1] + m(i, 2) * v[2] + h * force[i];
  Vec3 velocity;
  for (int i = 0; i < 3; ++i) velocity[i] = w(i, 0) * rhs[0] + w(i, 1) * rhs[1] + w(i, 2) * rhs[2];
  if (friction_count_ > 0) friction_impulse(velocity, w, h);
  q = Vec3(q[0] + h * velocity[0], q[1] + h * velocity[1], q[2] + h * velocity[2]);
  v = velocity;
}

void Plant::friction_impulse(Vec3& v, const Mat3& w, double h) const {
  double bound[3], lam[3] = {0.0, 0.0, 0.0};
  for (int i = 0; i < 3; ++i) bound[i] = coulomb_[i] * h;
  for (int sweep = 0; sweep < kPgsSweeps; ++sweep) {
    double largest = 0.0;
    for (int n = 0; n < friction_count_; ++n) {
      const int i = friction_joints_[n];
      const double fresh = std::min(bound[i], std::max(-bound[i], lam[i] - v[i] / w(i, i)));
      const double change = fresh - lam[i];
      if (change != 0.0) {
        lam[i] = fresh;
        v[0] += w(0, i) * change;
        v[1] += w(1, i) * change;
        v[2] += w(2, i) * change;
        largest = std::max(largest, std::abs(change));
      }
    }
    if (largest <= kPgsTolerance) break;
  }
  // Exact solve on the sticking joints (impulse inside its bound): their velocity is 0.
  int stuck[3];
  int count = 0;
  for (int n = 0; n < friction_count_; ++n) {
    const int i = friction_joints_[n];
    if (std::abs(lam[i]) < bound[i] * (1.0 - 1e-9)) stuck[count++] = i;
  }
  double change[3] = {0.0, 0.0, 0.0};
  if (count == 0) return;
  if (count == 1) {
    const int i = stuck[0];
    change[0] = -v[i] / w(i, i);
  } else if (count == 2) {
    const int i = stuck[0], j = stuck[1];
    const double det = w(i, i) * w(j, j) - w(i, j) * w(j, i);
    change[0] = (-v[i] * w(j, j) + v[j] * w(i, j)) / det;
    change[1] = (-v[j] * w(i, i) + v[i] * w(j, i)) / det;
  } else {
    // All three stick (only with Coulomb friction on every joint): W's own inverse. plant.py
    // solves this case with LAPACK; the result agrees to rounding.
    const Mat3 inverse = inverse_symmetric(w);
    for (int r = 0; r < 3; ++r) change[r] = -(inverse(r, 0) * v[0] + inverse(r, 1) * v[1] + inverse(r, 2) * v[2]);
  }
  for (int n = 0; n < count; ++n)
    if (!(std::abs(lam[stuck[n]] + change[n]) <= bound[stuck[n]])) return;
  for (int n = 0; n < count; ++n) {
    const int i = stuck[n];
    v[0] += w(0, i) * change[n];
    v[1] += w(1, i) * change[n];
    v[2] += w(2, i) * change[n];
  }
  for (int n = 0; n < count; ++n) v[stuck[n]] = 0.0;
}

void Plant::counts(int32_t out[3]) const {
  for (int i = 0; i < 3; ++i) out[i] = encoder_.joint_to_counts(i, q_[i]);
}

Vec3 Plant::measured_position() const {
  if (!options_.count_quantisation) return q_;
  int32_t c[3];
  counts(c);
  Vec3 out;
  for (int i = 0; i < 3; ++i) out[i] = c[i] * encoder_.joint_per_count(i);
  return out;
}

Vec3 Plant::applied_effort(const Vec3& dac) const {
  const double limit = std::min<double>(drive_train_.dac_max(), protocol::kDacMax);
  Vec3 out;
  for (int i = 0; i < 3; ++i) {
    double code = options_.dac_quantisation ? std::nearbyint(dac[i]) : dac[i];
    code = std::min(std::max(code, -limit), limit);
    out[i] = code * drive_train_.effort_per_code(i);
  }
  return out;
}

Vec3 Plant::realised_effort(const Vec3& effort) const {
  Vec3 out;
  for (int i = 0; i < 3; ++i) {
    if (options_.dac_quantisation) {
      out[i] = drive_train_.dac_to_effort(i, drive_train_.effort_to_dac(i, effort[i]));
    } else {
      const double limit = drive_train_.max_effort(i);
      out[i] = std::min(std::max(effort[i], -limit), limit);
    }
  }
  return out;
}

Vec3 Plant::tip_force_torque(const Vec3& force) { return model_.tip_force_torque(q_, force); }

Vec3 Plant::instrument_point(double back) { return model_.tip_position(q_ - back * Vec3::UnitZ()); }

Vec3 Plant::instrument_point_velocity(double back) {
  // Row k of J_p is (J_p^T e_k)^T: three transposed products give J_p qd exactly, with the
  // model's preallocated buffers (no allocation, no change to Model's interface).
  const Vec3 shifted = q_ - back * Vec3::UnitZ();
  Vec3 out;
  for (int k = 0; k < 3; ++k) out[k] = model_.tip_force_torque(shifted, Vec3::Unit(k)).dot(qd_);
  return out;
}

Vec3 Plant::instrument_point_force_torque(double back, const Vec3& force) {
  return model_.tip_force_torque(q_ - back * Vec3::UnitZ(), force);
}

double Plant::energy() {
  const Mat3 m = model_.mass_matrix(q_);
  double total = 0.5 * qd_.dot(m * qd_) + model_.potential_energy(q_);
  total += 0.5 * elasticity_.dot(q_.cwiseProduct(q_));
  if (options_.end_stops) {
    const Vec3 past = penetration(q_);
    total += 0.5 * params_.stop_stiffness.dot(past.cwiseProduct(past));
  }
  return total;
}

Vec3 Plant::loss_torque(const Vec3& q, const Vec3& qd) const {
  Vec3 out;
  for (int i = 0; i < 3; ++i) {
    const double sign = qd[i] > 0.0 ? 1.0 : (qd[i] < 0.0 ? -1.0 : 0.0);
    out[i] = viscous_[i] * qd[i] + coulomb_[i] * sign + elasticity_[i] * q[i];
  }
  return out;
}

}  // namespace arash::emu
