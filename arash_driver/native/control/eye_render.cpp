#include "control/eye_render.hpp"

#include <cmath>
#include <cstdio>
#include <stdexcept>

namespace arash::control {

namespace {

// Below this distance [m] from a sphere's centre its normal is undefined: the fallback is used
// (forces.py / geometry.py: _CENTRE_EPSILON).
constexpr double kCentreEpsilon = 1e-12;
constexpr double kUnitTolerance = 1e-9;
// The longest prediction_horizon [s] (eye_config.MAX_PREDICTION_HORIZON): ten ticks; also the
// longest step [ns] between two STATEs the prediction differences (forces.MAX_RATE_GAP_NS).
constexpr double kMaxPredictionHorizon = 0.01;
constexpr int64_t kMaxRateGapNs = 10000000;

bool usable_step(int64_t step_ns) { return step_ns > 0 && step_ns <= kMaxRateGapNs; }

// max(0, k depth + b rate): a unilateral spring-damper's force magnitude [N].
double spring_damper(double stiffness, double damping, double depth, double rate) {
  const double force = stiffness * depth + damping * rate;
  return force > 0.0 ? force : 0.0;
}

bool finite3(const double* v) { return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]); }

}  // namespace

bool eye_settings_problem(const EyeSettings& s, char* message, size_t size) {
  const auto fail = [&](const char* text) {
    std::snprintf(message, size, "eye settings: %s", text);
    return true;
  };
  if (!finite3(s.centre)) return fail("centre is not finite");
  if (!finite3(s.anterior_axis)) return fail("anterior_axis is not finite");
  const double norm = std::sqrt(s.anterior_axis[0] * s.anterior_axis[0] + s.anterior_axis[1] * s.anterior_axis[1] +
                                s.anterior_axis[2] * s.anterior_axis[2]);
  if (!(std::fabs(norm - 1.0) <= kUnitTolerance)) return fail("anterior_axis is not a unit vector");
  if (!(s.radius > 0.0 && std::isfinite(s.radius))) return fail("radius must be > 0");
  if (!(s.retina_cap_half_angle > 0.0 && s.retina_cap_half_angle <= M_PI))
    return fail("retina_cap_half_angle must be in (0, pi]");
  if (!(s.retina_stiffness > 0.0 && std::isfinite(s.retina_stiffness))) return fail("retina_stiffness must be > 0");
  if (!(s.retina_damping >= 0.0 && std::isfinite(s.retina_damping))) return fail("retina_damping must be >= 0");
  if (!(s.lens_radius > 0.0 && std::isfinite(s.lens_radius))) return fail("lens_radius must be > 0");
  if (!(s.lens_depth > 0.0 && std::isfinite(s.lens_depth))) return fail("lens_depth must be > 0");
  if (!(s.fixture_stiffness > 0.0 && std::isfinite(s.fixture_stiffness))) return fail("fixture_stiffness must be > 0");
  if (!(s.fixture_damping >= 0.0 && std::isfinite(s.fixture_damping))) return fail("fixture_damping must be >= 0");
  if (!(s.no_fly_margin > 0.0 && std::isfinite(s.no_fly_margin))) return fail("no_fly_margin must be > 0");
  if (!(s.force_gain > 0.0 && std::isfinite(s.force_gain))) return fail("force_gain must be > 0");
  if (!(s.force_clip > 0.0 && std::isfinite(s.force_clip))) return fail("force_clip must be > 0");
  if (!(s.prediction_horizon >= 0.0 && s.prediction_horizon <= kMaxPredictionHorizon))
    return fail("prediction_horizon must be in [0, 0.01] s");
  return false;
}

EyeRenderer::EyeRenderer(const Model& model, const EyeSettings& settings) : model_(model), settings_(settings) {
  char problem[160];
  if (eye_settings_problem(settings, problem, sizeof problem)) throw std::invalid_argument(problem);
  centre_ = Vec3(settings.centre[0], settings.centre[1], settings.centre[2]);
  anterior_ = Vec3(settings.anterior_axis[0], settings.anterior_axis[1], settings.anterior_axis[2]);
  lens_centre_ = centre_ + (settings.radius - settings.lens_depth) * anterior_;
  cap_cosine_ = std::cos(settings.retina_cap_half_angle);
  jacobian_.setZero();
}

void EyeRenderer::render(const Vec3& q, const Vec3& qd, int64_t time_ns, EyeForces& out) {
  const EyeSettings& s = settings_;
  model_.tip_kinematics(q, out.tip, jacobian_);
  out.tip_velocity.noalias() = jacobian_ * qd;
  const Vec3& v = out.tip_velocity;

  // The globe: distance, outward normal, the retina's cap, the penetration.
  const Vec3 offset = out.tip - centre_;
  out.r = offset.norm();
  out.wall_distance = s.radius - out.r;
  out.normal = out.r > kCentreEpsilon ? Vec3(offset / out.r) : Vec3(-anterior_);
  // angle(p - c, -a) <= cap  <=>  cos(angle) >= cos(cap) (acos is decreasing on [-1, 1])
  out.over_retina = -out.normal.dot(anterior_) >= cap_cosine_;
  out.penetration = out.over_retina && out.r > s.radius ? out.r - s.radius : 0.0;
  // The distance prediction_horizon ahead: Newton's quadratic through the last three STATEs'
  // distances (forces.radial_prediction). Raw differences, not the filtered velocity: its lag at
  // the contact's 60-100 Hz would turn the prediction into stiffness.
  out.radial_rate = 0.0;
  out.radial_acceleration = 0.0;
  double ahead = 0.0;  // predicted r - r [m]
  const double h = s.prediction_horizon;
  if (previous_count_ >= 1 && usable_step(time_ns - previous_time_ns_[0])) {
    const double dt1 = static_cast<double>(time_ns - previous_time_ns_[0]) * 1e-9;
    out.radial_rate = (out.r - previous_r_[0]) / dt1;
    ahead = h * out.radial_rate;
    if (previous_count_ >= 2 && usable_step(previous_time_ns_[0] - previous_time_ns_[1])) {
      const double dt2 = static_cast<double>(previous_time_ns_[0] - previous_time_ns_[1]) * 1e-9;
      const double second = (out.radial_rate - (previous_r_[0] - previous_r_[1]) / dt2) / (dt1 + dt2);
      out.radial_acceleration = 2.0 * second;
      ahead += h * (h + dt1) * second;
    }
  }
  previous_r_[1] = previous_r_[0];
  previous_time_ns_[1] = previous_time_ns_[0];
  previous_r_[0] = out.r;
  previous_time_ns_[0] = time_ns;
  if (previous_count_ < 2) ++previous_count_;
  const Vec3 to_lens = out.tip - lens_centre_;
  const double lens_r = to_lens.norm();
  out.lens_distance = lens_r - s.lens_radius;
  out.lens_normal = lens_r > kCentreEpsilon ? Vec3(to_lens / lens_r) : anterior_;

  // Tissue: stiff, damped, unilateral, along the inward normal. The retina as rendered: the
  // same law at the penetration predicted prediction_horizon ahead, for the force to match
  // where the tip is when the board applies it (a tick later, held a tick); the contact itself
  // (delta > 0) stays the measured one, and at rest the two are equal.
  out.tissue.setZero();
  out.retina.setZero();
  out.predicted = 0.0;
  if (out.penetration > 0.0) {
    const double rate = v.dot(out.normal);  // d penetration / dt
    out.predicted = out.penetration + ahead;
    out.tissue = -spring_damper(s.retina_stiffness, s.retina_damping, out.penetration, rate) * out.normal;
    out.retina = -spring_damper(s.retina_stiffness, s.retina_damping, out.predicted, rate) * out.normal;
  }
  // Fixtures, each on or off.
  out.fixture.setZero();
  if (s.lens && out.lens_distance < 0.0) {
    const double rate = -v.dot(out.lens_normal);  // moving inward deepens
    out.fixture += spring_damper(s.fixture_stiffness, s.fixture_damping, -out.lens_distance, rate) * out.lens_normal;
  }
  if (s.no_fly && out.over_retina) {
    const double depth = s.no_fly_margin - out.wall_distance;
    if (depth > 0.0) {
      const double rate = v.dot(out.normal);
      out.fixture -= spring_damper(s.fixture_stiffness, s.fixture_damping, depth, rate) * out.normal;
    }
  }
  // Rendered: gain x retina + fixtures, the norm clipped (the direction kept).
  out.rendered = s.force_gain * out.retina + out.fixture;
  const double norm = out.rendered.norm();
  out.clipped = norm > s.force_clip;
  if (out.clipped) out.rendered *= s.force_clip / norm;
  out.effort.noalias() = jacobian_.transpose() * out.rendered;
}

}  // namespace arash::control

namespace arash::core {
namespace {

class RendererAdapter final : public InCoreRenderer {
 public:
  RendererAdapter(const Model& model, const control::EyeSettings& settings) : renderer_(model, settings) {}

  void render(const driver::Sample& sample, EyeRecord& out) override {
    const Vec3 q(sample.position[0], sample.position[1], sample.position[2]);
    const Vec3 qd(sample.velocity[0], sample.velocity[1], sample.velocity[2]);
    renderer_.render(q, qd, sample.tick_time_ns, forces_);
    out.rendered = true;
    out.clipped = forces_.clipped;
    for (int a = 0; a < 3; ++a) {
      out.tissue_force[a] = forces_.tissue[a];
      out.rendered_force[a] = forces_.rendered[a];
      out.effort[a] = forces_.effort[a];
    }
  }

 private:
  control::EyeRenderer renderer_;
  control::EyeForces forces_;
};

}  // namespace

std::unique_ptr<InCoreRenderer> make_in_core_renderer(const Model& model, const control::EyeSettings& settings) {
  return std::make_unique<RendererAdapter>(model, settings);
}

}  // namespace arash::core
