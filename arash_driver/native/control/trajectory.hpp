// Joint-space reference trajectories of the 1 kHz path: the port of arash_control.trajectories
// (Sinusoid, FourierSeries, Quintic, Hold, Sequence, plan_move, stop_and_hold) as fixed-size,
// trivially copyable values. No allocation, no exceptions, no virtual calls: they are copied
// into the controller's activities and can travel through an SpscRing. Every formula follows the
// Python expression operation by operation (the Python module is the oracle of the tests).
// Joint order [phi, psi, d], SI units (rad, m, per s, per s^2).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <limits>

namespace arash::control {

using Vec = std::array<double, 3>;

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr int kMaxHarmonics = 8;     // FourierSeries: harmonics per joint
constexpr size_t kNameSize = 32;     // trajectory and gain-set names, NUL included
constexpr int kMoveSamples = 200;    // plan_move: samples of each candidate move
constexpr int kMoveIterations = 60;  // plan_move: candidate durations (10 % apart)

// Desired joint state at one instant (Python's TrajectorySample).
struct Point {
  Vec q{};
  Vec qd{};
  Vec qdd{};
};

// q_i(t) = offset_i + amplitude_i sin(omega_i t + phase_i); past `duration` its final state.
struct Sinusoid {
  Vec amplitude{};
  Vec omega{};
  Vec phase{};
  Vec offset{};
  double duration = kInf;
};
Point sample(const Sinusoid& trajectory, double t);

// q_i(t) = q0_i + sum_l (a_il/(l wf)) sin(l wf t) - (b_il/(l wf)) cos(l wf t), wf = 2 pi / period.
struct FourierSeries {
  int harmonics = 0;  // 1..kMaxHarmonics
  double a[3][kMaxHarmonics] = {};
  double b[3][kMaxHarmonics] = {};
  Vec q0{};
  double period = 1.0;
  double duration = kInf;
};
Point sample(const FourierSeries& trajectory, double t);

// Quintic polynomial per joint between two full states in `duration` s; outside [0, duration]
// the boundary state.
struct Quintic {
  double coefficients[6][3] = {};  // q(t) = sum_k c_k t^k
  double duration = 0.0;
};
// False (and `out` untouched) unless duration is a positive finite number.
bool make_quintic(const Point& start, const Point& end, double duration, Quintic& out);
Point sample(const Quintic& move, double t);

// Python's stop_and_hold: brake to rest (a quintic named "stop") then hold the pose reached.
struct StopAndHold {
  Quintic stop;
  Vec goal{};
};
StopAndHold stop_and_hold(const Point& state, const Vec& deceleration, double min_duration);
Point sample(const StopAndHold& plan, double t);  // as Python's two-segment Sequence

// What a reference is playing: Python's `segment` strings (ControllerCore.segment).
enum class SegmentCode : uint8_t {
  None,          // ""            (nothing commanded yet)
  Gravity,       // "gravity"
  Follow,        // "follow"
  Move,          // "move"        (start-up move of track)
  Trajectory,    // the trajectory's own name, e.g. "tracking"
  StopThenHold,  // "stop then hold" (track, after a trajectory that ends)
  Stop,          // "stop"        (hold: braking)
  Hold,          // "hold"        (hold: holding)
  FadeToZero,    // "fade to zero" (disabled: fading out)
  Couple,        // "couple"      (dual-user training)
};
// The fixed names; "" for None and for Trajectory (whose name the plan carries).
const char* segment_code_name(SegmentCode code);

enum class TrajectoryKind : uint8_t { Sinusoid, Fourier };

// A named reference trajectory of config/trajectories.yaml, already checked against the limits
// by Python's prepare_trajectory (the full-trajectory check is not real-time work).
struct TrajectorySpec {
  TrajectoryKind kind = TrajectoryKind::Sinusoid;
  char name[kNameSize] = {};
  Sinusoid sinusoid;      // kind == Sinusoid
  FourierSeries fourier;  // kind == Fourier
  double period = kInf;   // common period (informative: what the check sampled)
  double duration() const;
};
Point sample(const TrajectorySpec& trajectory, double t);

// One segment of a Sequence.
enum class SegmentKind : uint8_t { Sinusoid, Fourier, Quintic, Hold, StopAndHold };
struct Segment {
  SegmentKind kind = SegmentKind::Hold;
  SegmentCode code = SegmentCode::Hold;
  double duration = kInf;
  Sinusoid sinusoid;
  FourierSeries fourier;
  Quintic quintic;  // Quintic, and the braking part of StopAndHold
  Vec hold{};       // Hold, and the pose StopAndHold holds
};
Segment quintic_segment(const Quintic& move, SegmentCode code);
Segment hold_segment(const Vec& q, SegmentCode code);
Segment trajectory_segment(const TrajectorySpec& trajectory);
Segment stop_and_hold_segment(const StopAndHold& plan, SegmentCode code);
Point sample(const Segment& segment, double t);

// Python's Sequence: segments one after the other (every one but the last ends).
constexpr int kMaxSegments = 3;  // track: move, trajectory, stop then hold
struct Plan {
  int count = 0;
  Segment segments[kMaxSegments];
  double starts[kMaxSegments] = {};
  char trajectory_name[kNameSize] = {};  // what a Trajectory segment reports

  // False when full. Starts accumulate as numpy.cumsum does.
  bool append(const Segment& segment);
  // The segment playing at t (numpy.searchsorted(starts, t, "right") - 1, at least 0) and the
  // time within it.
  int segment_at(double t, double& local) const;
  Point sample(double t, int& index) const;
};
Plan hold_plan(const StopAndHold& plan);  // Python's stop_and_hold Sequence: "stop", "hold"

// The quickest quintic (on a 10 % grid of durations) from `start` to `target` within the speed
// and acceleration limits (Python's plan_move, 200 samples, 60 durations). False with Python's
// TrajectoryError text in `error` when none satisfies them.
bool plan_move(const Point& start, const Point& target, const Vec& velocity_limit, const Vec& acceleration_limit,
               double min_duration, Quintic& out, char* error, size_t error_size);

}  // namespace arash::control
