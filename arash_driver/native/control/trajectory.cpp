#include "control/trajectory.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "rt/text.hpp"

namespace arash::control {
namespace {

constexpr double kPi = 3.141592653589793;  // math.pi

// numpy's sum of a short contiguous row: sequential below 8 terms (from -0.0), an 8-way
// pairwise tree at 8 (numpy's pairwise_sum), so the Fourier series sums as numpy does.
double numpy_sum(const double* x, int n) {
  if (n < 8) {
    double sum = -0.0;
    for (int i = 0; i < n; ++i) sum += x[i];
    return sum;
  }
  return ((x[0] + x[1]) + (x[2] + x[3])) + ((x[4] + x[5]) + (x[6] + x[7]));
}

}  // namespace

Point sample(const Sinusoid& s, double t) {
  t = std::min(t, s.duration);
  Point out;
  for (int i = 0; i < 3; ++i) {
    const double angle = s.omega[i] * t + s.phase[i];
    const double sine = std::sin(angle);
    const double aw = s.amplitude[i] * s.omega[i];
    out.q[i] = s.offset[i] + s.amplitude[i] * sine;
    out.qd[i] = aw * std::cos(angle);
    out.qdd[i] = -aw * s.omega[i] * sine;
  }
  return out;
}

Point sample(const FourierSeries& f, double t) {
  t = std::min(t, f.duration);
  const double wf = 2.0 * kPi / f.period;
  const int n = std::max(0, std::min(f.harmonics, kMaxHarmonics));
  Point out;
  for (int i = 0; i < 3; ++i) {
    double q_terms[kMaxHarmonics], qd_terms[kMaxHarmonics], qdd_terms[kMaxHarmonics];
    for (int l = 0; l < n; ++l) {
      const double lw = static_cast<double>(l + 1) * wf;
      const double angle = lw * t;
      const double s = std::sin(angle);
      const double c = std::cos(angle);
      const double a = f.a[i][l];
      const double b = f.b[i][l];
      q_terms[l] = (a * s - b * c) / lw;
      qd_terms[l] = a * c + b * s;
      qdd_terms[l] = (-a * s + b * c) * lw;
    }
    out.q[i] = f.q0[i] + numpy_sum(q_terms, n);
    out.qd[i] = numpy_sum(qd_terms, n);
    out.qdd[i] = numpy_sum(qdd_terms, n);
  }
  return out;
}

bool make_quintic(const Point& start, const Point& end, double duration, Quintic& out) {
  if (!(std::isfinite(duration) && duration > 0.0)) return false;
  const double T = duration;
  const double T2 = std::pow(T, 2.0);
  const double T3 = std::pow(T, 3.0);
  const double T4 = std::pow(T, 4.0);
  const double T5 = std::pow(T, 5.0);
  out.duration = T;
  for (int i = 0; i < 3; ++i) {
    const double h = end.q[i] - start.q[i] - start.qd[i] * T - 0.5 * start.qdd[i] * T2;
    const double v = end.qd[i] - start.qd[i] - start.qdd[i] * T;
    const double a = end.qdd[i] - start.qdd[i];
    out.coefficients[0][i] = start.q[i];
    out.coefficients[1][i] = start.qd[i];
    out.coefficients[2][i] = 0.5 * start.qdd[i];
    out.coefficients[3][i] = (10.0 * h - 4.0 * v * T + 0.5 * a * T2) / T3;
    out.coefficients[4][i] = (-15.0 * h + 7.0 * v * T - a * T2) / T4;
    out.coefficients[5][i] = (6.0 * h - 3.0 * v * T + 0.5 * a * T2) / T5;
  }
  return true;
}

Point sample(const Quintic& m, double t) {
  t = std::min(std::max(t, 0.0), m.duration);
  const auto& c = m.coefficients;
  Point out;
  for (int i = 0; i < 3; ++i) {
    out.q[i] = c[0][i] + t * (c[1][i] + t * (c[2][i] + t * (c[3][i] + t * (c[4][i] + t * c[5][i]))));
    out.qd[i] = c[1][i] + t * (2.0 * c[2][i] + t * (3.0 * c[3][i] + t * (4.0 * c[4][i] + t * 5.0 * c[5][i])));
    out.qdd[i] = 2.0 * c[2][i] + t * (6.0 * c[3][i] + t * (12.0 * c[4][i] + t * 20.0 * c[5][i]));
  }
  return out;
}

StopAndHold stop_and_hold(const Point& state, const Vec& deceleration, double min_duration) {
  // Python: max(min_duration, max_i 1.875 |qd_i| / deceleration_i); goal q + qd T / 2.
  double braking = 1.875 * std::fabs(state.qd[0]) / deceleration[0];
  for (int i = 1; i < 3; ++i) braking = std::max(braking, 1.875 * std::fabs(state.qd[i]) / deceleration[i]);
  const double duration = braking > min_duration ? braking : min_duration;
  StopAndHold plan;
  Point end;
  for (int i = 0; i < 3; ++i) plan.goal[i] = state.q[i] + 0.5 * state.qd[i] * duration;
  end.q = plan.goal;
  make_quintic(state, end, duration, plan.stop);
  return plan;
}

Point sample(const StopAndHold& plan, double t) {
  // Sequence([stop, Hold(goal)]): starts [0, T].
  if (t >= plan.stop.duration) {
    Point out;
    out.q = plan.goal;
    return out;
  }
  return sample(plan.stop, t);
}

const char* segment_code_name(SegmentCode code) {
  switch (code) {
    case SegmentCode::None: return "";
    case SegmentCode::Gravity: return "gravity";
    case SegmentCode::Follow: return "follow";
    case SegmentCode::Move: return "move";
    case SegmentCode::Trajectory: return "";
    case SegmentCode::StopThenHold: return "stop then hold";
    case SegmentCode::Stop: return "stop";
    case SegmentCode::Hold: return "hold";
    case SegmentCode::FadeToZero: return "fade to zero";
    case SegmentCode::Couple: return "couple";
  }
  return "";
}

double TrajectorySpec::duration() const {
  return kind == TrajectoryKind::Sinusoid ? sinusoid.duration : fourier.duration;
}

Point sample(const TrajectorySpec& trajectory, double t) {
  return trajectory.kind == TrajectoryKind::Sinusoid ? sample(trajectory.sinusoid, t) : sample(trajectory.fourier, t);
}

Segment quintic_segment(const Quintic& move, SegmentCode code) {
  Segment segment;
  segment.kind = SegmentKind::Quintic;
  segment.code = code;
  segment.duration = move.duration;
  segment.quintic = move;
  return segment;
}

Segment hold_segment(const Vec& q, SegmentCode code) {
  Segment segment;
  segment.kind = SegmentKind::Hold;
  segment.code = code;
  segment.duration = kInf;
  segment.hold = q;
  return segment;
}

Segment trajectory_segment(const TrajectorySpec& trajectory) {
  Segment segment;
  segment.code = SegmentCode::Trajectory;
  segment.duration = trajectory.duration();
  if (trajectory.kind == TrajectoryKind::Sinusoid) {
    segment.kind = SegmentKind::Sinusoid;
    segment.sinusoid = trajectory.sinusoid;
  } else {
    segment.kind = SegmentKind::Fourier;
    segment.fourier = trajectory.fourier;
  }
  return segment;
}

Segment stop_and_hold_segment(const StopAndHold& plan, SegmentCode code) {
  Segment segment;
  segment.kind = SegmentKind::StopAndHold;
  segment.code = code;
  segment.duration = kInf;  // T + inf: it holds for ever
  segment.quintic = plan.stop;
  segment.hold = plan.goal;
  return segment;
}

Point sample(const Segment& segment, double t) {
  switch (segment.kind) {
    case SegmentKind::Sinusoid: return sample(segment.sinusoid, t);
    case SegmentKind::Fourier: return sample(segment.fourier, t);
    case SegmentKind::Quintic: return sample(segment.quintic, t);
    case SegmentKind::StopAndHold: {
      StopAndHold plan;
      plan.stop = segment.quintic;
      plan.goal = segment.hold;
      return sample(plan, t);
    }
    case SegmentKind::Hold: break;
  }
  Point out;
  out.q = segment.hold;
  return out;
}

bool Plan::append(const Segment& segment) {
  if (count >= kMaxSegments) return false;
  starts[count] = count == 0 ? 0.0 : starts[count - 1] + segments[count - 1].duration;
  segments[count] = segment;
  ++count;
  return true;
}

int Plan::segment_at(double t, double& local) const {
  int index = 0;
  while (index < count && starts[index] <= t) ++index;
  index = std::max(index - 1, 0);
  local = t - starts[index];
  return index;
}

Point Plan::sample(double t, int& index) const {
  double local = 0.0;
  index = segment_at(t, local);
  return control::sample(segments[index], local);
}

Plan hold_plan(const StopAndHold& plan) {
  Plan out;
  out.append(quintic_segment(plan.stop, SegmentCode::Stop));
  out.append(hold_segment(plan.goal, SegmentCode::Hold));
  return out;
}

bool plan_move(const Point& start, const Point& target, const Vec& velocity_limit, const Vec& acceleration_limit,
               double min_duration, Quintic& out, char* error, size_t error_size) {
  text::Text reason(error, error_size);
  for (int i = 0; i < 3; ++i) {
    if (!(velocity_limit[i] > 0.0) || !(acceleration_limit[i] > 0.0)) {
      reason.append("velocity and acceleration limits must be > 0");
      return false;
    }
  }
  const Point* states[2] = {&start, &target};
  const char* labels[2] = {"start", "target"};
  for (int k = 0; k < 2; ++k) {
    const Point& state = *states[k];
    bool exceeds = false;
    for (int i = 0; i < 3; ++i)
      exceeds =
          exceeds || std::fabs(state.qd[i]) > velocity_limit[i] || std::fabs(state.qdd[i]) > acceleration_limit[i];
    if (exceeds) {
      reason.append("the move's ").append(labels[k]).append(" state already exceeds the limits: qd=");
      reason.append_rounded(state.qd, 6).append(", qdd=").append_rounded(state.qdd, 6);
      return false;
    }
  }
  // Python: max(max_i 1.875 d_i / v_i, max_i sqrt(5.7735 d_i / a_i), min_duration).
  double by_speed = 0.0, by_acceleration = 0.0;
  for (int i = 0; i < 3; ++i) {
    const double distance = std::fabs(target.q[i] - start.q[i]);
    const double speed_time = 1.875 * distance / velocity_limit[i];
    const double acceleration_time = std::sqrt(5.7735 * distance / acceleration_limit[i]);
    by_speed = i == 0 ? speed_time : std::max(by_speed, speed_time);
    by_acceleration = i == 0 ? acceleration_time : std::max(by_acceleration, acceleration_time);
  }
  double duration = by_speed;
  if (by_acceleration > duration) duration = by_acceleration;
  if (min_duration > duration) duration = min_duration;
  // numpy.linspace(0, 1, 200): i * (1 / 199), the last exactly 1.
  const double step = 1.0 / static_cast<double>(kMoveSamples - 1);
  for (int iteration = 0; iteration < kMoveIterations; ++iteration) {
    Quintic move;
    if (!make_quintic(start, target, duration, move)) break;
    bool within = true;
    for (int k = 0; k < kMoveSamples && within; ++k) {
      const double ratio = k == kMoveSamples - 1 ? 1.0 : static_cast<double>(k) * step;
      const Point p = sample(move, ratio * duration);
      for (int i = 0; i < 3; ++i)
        within = within && std::fabs(p.qd[i]) <= velocity_limit[i] && std::fabs(p.qdd[i]) <= acceleration_limit[i];
    }
    if (within) {
      out = move;
      return true;
    }
    duration *= 1.1;
  }
  reason.append("no move from q=").append_rounded(start.q, 6).append(" to q=").append_rounded(target.q, 6);
  reason.append(" within the speed and acceleration limits");
  return false;
}

}  // namespace arash::control
