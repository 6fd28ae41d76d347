// The driver's estimators (driver/filters.cpp): the velocity observer against its pole placement
// (docs/driver.md: poles at exp(s dt) of s^2 + 2 zeta w s + w^2), and the board-clock mapping on
// hand-computed stamps (the least-delayed sample of the window sets the offset).
#include <cmath>
#include <cstdint>

#include "driver/filters.hpp"
#include "test/check.hpp"

using arash::driver::ClockMapper;
using arash::driver::VelocityFilter;

namespace {
constexpr double kTwoPi = 6.283185307179586;
}

TEST(velocity_filter_first_steps_by_hand) {
  const double frequency[3] = {10.0, 20.0, 40.0};
  const double dt = 0.001;
  VelocityFilter filter(frequency, 1.0, dt);  // critically damped: a double pole at exp(-w dt)
  double velocity[3] = {9, 9, 9};
  const double start[3] = {0.5, -0.25, 0.01};
  filter.update(start, dt, velocity);  // the first sample starts the filter at rest
  for (double v : velocity) CHECK_NEAR(v, 0.0, 0.0);
  const double step = 1e-3;
  const double moved[3] = {start[0] + step, start[1] + step, start[2] + step};
  filter.update(moved, dt, velocity);
  for (int a = 0; a < 3; ++a) {
    // predicted = start (at rest), error = step, v = beta / dt * step with beta = (1 - e^-x)^2
    const double x = kTwoPi * frequency[a] * dt;
    const double beta = (1.0 - std::exp(-x)) * (1.0 - std::exp(-x));
    CHECK_NEAR(velocity[a], beta / dt * step, 1e-12);
  }
}

TEST(velocity_filter_dynamics_have_the_placed_poles) {
  // Underdamped, off-nominal step: after the start, a constant position makes the velocity
  // estimate obey v[k+2] = (p1 + p2) v[k+1] - p1 p2 v[k] with p = exp(s dt).
  const double frequency[3] = {15.0, 15.0, 15.0};
  const double zeta = 0.7, dt = 0.002;
  VelocityFilter filter(frequency, zeta, 0.001);
  const double w = kTwoPi * 15.0;
  const double sum = 2.0 * std::exp(-zeta * w * dt) * std::cos(std::sqrt(1 - zeta * zeta) * w * dt);
  const double product = std::exp(-2.0 * zeta * w * dt);
  double v[3], history[40];
  const double zero[3] = {0, 0, 0}, one[3] = {1e-3, 1e-3, 1e-3};
  filter.update(zero, dt, v);
  for (double& h : history) {
    filter.update(one, dt, v);
    h = v[0];
  }
  for (int k = 0; k + 2 < 40; ++k) CHECK_NEAR(history[k + 2], sum * history[k + 1] - product * history[k], 1e-12);
  double alpha, beta;
  filter.gains(0, dt, alpha, beta);
  CHECK_NEAR(1.0 - alpha, product, 1e-15);  // the error dynamics' z^2 - (2 - a - b) z + (1 - a)
  CHECK_NEAR(2.0 - alpha - beta, sum, 1e-15);
}

TEST(velocity_filter_tracks_a_ramp_without_error) {
  const double frequency[3] = {10.0, 10.0, 10.0};
  VelocityFilter filter(frequency, 1.0, 0.001);
  const double speed[3] = {0.3, -1.2, 0.05};
  double v[3];
  for (int k = 0; k < 3000; ++k) {
    const double t = k * 0.001;
    const double q[3] = {speed[0] * t, speed[1] * t, speed[2] * t};
    filter.update(q, 0.001, v);
  }
  for (int a = 0; a < 3; ++a) CHECK_NEAR(v[a], speed[a], 1e-9);
}

TEST(clock_mapping_by_hand) {
  const int64_t base = 1000000000000000LL;  // receive time of tick 0 without delay [ns]
  ClockMapper mapper(1.0, false);
  // ticks 1, 2, 3, 4 ms delayed 50, 10, 30, 80 us: the 10 us one sets the offset once seen.
  CHECK_EQ(mapper.map(1000, base + 1000000 + 50000), base + 1000000 + 50000);
  CHECK_EQ(mapper.map(2000, base + 2000000 + 10000), base + 2000000 + 10000);
  CHECK_EQ(mapper.map(3000, base + 3000000 + 30000), base + 3000000 + 10000);
  CHECK_EQ(mapper.map(4000, base + 4000000 + 80000), base + 4000000 + 10000);
  CHECK_EQ(mapper.offset_ns(), base + 10000);
  // 2 s later the window (1 s) holds only the new sample: its own 40 us delay is the offset.
  CHECK_EQ(mapper.map(2002000, base + 2002000000LL + 40000), base + 2002000000LL + 40000);
  CHECK_EQ(mapper.restarts(), 0u);
  mapper.map(500, base);  // a tick going back: a restart
  CHECK_EQ(mapper.restarts(), 1u);

  ClockMapper fixed(1.0, true);  // lock-step: the first offset is kept
  CHECK_EQ(fixed.map(1000, base + 1000000 + 50000), base + 1000000 + 50000);
  CHECK_EQ(fixed.map(2000, base + 2000000 + 10000), base + 2000000 + 50000);
}

TEST(clock_mapping_stamps_strictly_increase) {
  ClockMapper mapper(1.0, false);
  int64_t last = INT64_MIN;
  // The same tick twice and a receive time going back: stamps still increase by >= 1 ns.
  const int64_t stamps[4] = {mapper.map(1000, 5000000), mapper.map(1000, 5000000), mapper.map(1001, 4000000),
                             mapper.map(1002, 4000000)};
  for (int64_t stamp : stamps) {
    CHECK(stamp > last);
    last = stamp;
  }
}
