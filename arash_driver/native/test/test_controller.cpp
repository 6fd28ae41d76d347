// The controller (control/controller.cpp) on a URDF simple enough to compute by hand: a point
// mass m at radius r = r0 + d on an arm pitched by psi about y, yawed by phi about the vertical z.
// Its height is z = -r sin(psi), so V = m g z and gravity mode must command
//   g(q) = dV/dq = (0, -m g r cos(psi), -m g sin(psi)).
// The loss feed-forward law is checked the same way (viscous qd + coulomb tanh(qd/eps) + k q).
#include <cmath>
#include <string>

#include "control/controller.hpp"
#include "control/model.hpp"
#include "test/check.hpp"

using namespace arash::control;

namespace {

constexpr double kMass = 2.0, kRadius = 0.3, kGravity = 9.81;

std::string arm_urdf() {
  const std::string limit = "<limit lower=\"-3\" upper=\"3\" effort=\"100\" velocity=\"10\"/>";
  return "<robot name=\"arm\">"
         "<link name=\"base\"/><link name=\"yaw\"/><link name=\"pitch\"/>"
         "<link name=\"tip\"><inertial><origin xyz=\"0 0 0\"/><mass value=\"" +
         std::to_string(kMass) +
         "\"/><inertia ixx=\"0\" ixy=\"0\" ixz=\"0\" iyy=\"0\" iyz=\"0\" izz=\"0\"/></inertial></link>"
         "<joint name=\"phi\" type=\"revolute\"><parent link=\"base\"/><child link=\"yaw\"/>"
         "<axis xyz=\"0 0 1\"/>" +
         limit +
         "</joint>"
         "<joint name=\"psi\" type=\"revolute\"><parent link=\"yaw\"/><child link=\"pitch\"/>"
         "<axis xyz=\"0 1 0\"/>" +
         limit +
         "</joint>"
         "<joint name=\"d\" type=\"prismatic\"><parent link=\"pitch\"/><child link=\"tip\"/>"
         "<origin xyz=\"" +
         std::to_string(kRadius) + " 0 0\"/><axis xyz=\"1 0 0\"/>" + limit +
         "</joint>"
         "</robot>";
}

}  // namespace

TEST(controller_gravity_step_by_hand) {
  const arash::Model model(arm_urdf(), kGravity, "tip", "base");
  ControllerConfig config;
  config.effort_limit = {100.0, 100.0, 100.0};
  config.velocity_limit = {10.0, 10.0, 10.0};
  config.lower = {-3.0, -3.0, -1.0};
  config.upper = {3.0, 3.0, 1.0};
  config.follow_margin = {0.0, 0.0, 0.0};
  Gains gains;
  Controller controller(model, config, Mode::Gravity, gains, false, nullptr);
  const double phi = 0.4, psi = 0.5, d = 0.05;
  const double r = kRadius + d;
  const Vec expected = {0.0, -kMass * kGravity * r * std::cos(psi), -kMass * kGravity * std::sin(psi)};
  StepResult result;
  Sample sample;
  sample.q = {phi, psi, d};
  sample.qd = {0.0, 0.0, 0.0};
  sample.state = arash::OperatingState::Enabled;
  // Past the enable fade (enable_fade_time), every step commands exactly g(q).
  for (int k = 1; k <= 100; ++k) {
    sample.stamp_ns = sample.tick_time_ns = k * 1000000LL;
    result = controller.step(sample);
  }
  CHECK(result.commanding);
  for (int a = 0; a < 3; ++a) CHECK_NEAR(result.effort[a], expected[a], 1e-9);
  // Disabled: no effort.
  sample.state = arash::OperatingState::Disabled;
  sample.stamp_ns = sample.tick_time_ns = 101 * 1000000LL;
  CHECK(!controller.step(sample).commanding);
}

TEST(loss_feedforward_by_hand) {
  LossFeedForward losses;
  losses.viscous = {0.1, 0.2, 3.0};
  losses.coulomb = {0.05, 0.0, 1.5};
  losses.elasticity = {0.0, 0.7, 0.0};
  losses.velocity_epsilon = {0.01, 0.01, 0.002};
  const Vec q = {0.3, -0.2, 0.04}, qd = {0.02, -1.0, -0.001};
  const Vec tau = loss_effort(losses, q, qd);
  CHECK_NEAR(tau[0], 0.1 * 0.02 + 0.05 * std::tanh(2.0), 1e-15);
  CHECK_NEAR(tau[1], 0.2 * -1.0 + 0.7 * -0.2, 1e-15);
  CHECK_NEAR(tau[2], 3.0 * -0.001 + 1.5 * std::tanh(-0.5), 1e-15);
}
