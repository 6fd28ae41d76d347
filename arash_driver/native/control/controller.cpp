#include "control/controller.hpp"

#include <Eigen/LU>
#include <cmath>
#include <cstring>

#include "rt/text.hpp"

namespace arash::control {
namespace {

constexpr double kPi = 3.141592653589793;  // math.pi
constexpr const char* kJointNames[3] = {"phi", "psi", "d"};
constexpr int kCheckSegments = 24;  // the start-up move is checked at duration / 24 steps

Vec3 to_eigen(const Vec& v) { return Vec3(v[0], v[1], v[2]); }

// numpy.clip for floats: minimum(maximum(x, low), high) with numpy's comparisons.
double clip(double x, double low, double high) {
  const double above = x > low ? x : low;
  return above < high ? above : high;
}

// M @ v for a 3x3 matrix, row by row.
Vec matvec(const Mat3& m, const Vec& v) {
  Vec out{};
  for (int i = 0; i < 3; ++i) out[i] = m(i, 0) * v[0] + m(i, 1) * v[1] + m(i, 2) * v[2];
  return out;
}

double smoothstep(double x) {
  x = std::min(std::max(x, 0.0), 1.0);
  return x * x * (3.0 - 2.0 * x);
}

bool all_finite(const Vec& v) { return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]); }

bool any_nonzero(const Vec& v) { return v[0] != 0.0 || v[1] != 0.0 || v[2] != 0.0; }

// The laws of arash_control.laws, in their operation order.
Vec law_effort(const Gains& gains, const Mat3& mass, const Mat3& coriolis, const Vec& gravity, const Vec& q,
               const Vec& qd, const Point& ref, const Vec& integral) {
  Vec out{};
  if (gains.law == Law::Idc) {
    // tau = M (qdd_d + Kv e_dot + Kp e + Ki z) + C qd + g, e = q_d - q
    Vec commanded{};
    for (int i = 0; i < 3; ++i) {
      const double e = ref.q[i] - q[i];
      const double e_dot = ref.qd[i] - qd[i];
      commanded[i] = ref.qdd[i] + gains.kv[i] * e_dot + gains.kp[i] * e + gains.ki[i] * integral[i];
    }
    const Vec m_term = matvec(mass, commanded);
    const Vec c_term = matvec(coriolis, qd);
    for (int i = 0; i < 3; ++i) out[i] = m_term[i] + c_term[i] + gravity[i];
    return out;
  }
  // tau = M qdd_r + C qd_r + g - Kd s + Ki z, e = q - q_d
  Vec qd_r{}, qdd_r{}, s{};
  for (int i = 0; i < 3; ++i) {
    const double e = q[i] - ref.q[i];
    const double e_dot = qd[i] - ref.qd[i];
    qd_r[i] = ref.qd[i] - gains.lambda[i] * e;
    qdd_r[i] = ref.qdd[i] - gains.lambda[i] * e_dot;
    s[i] = e_dot + gains.lambda[i] * e;
  }
  const Vec m_term = matvec(mass, qdd_r);
  const Vec c_term = matvec(coriolis, qd_r);
  for (int i = 0; i < 3; ++i)
    out[i] = m_term[i] + c_term[i] + gravity[i] - gains.kd[i] * s[i] + gains.ki[i] * integral[i];
  return out;
}

// The integral's part of law_effort: IDC M (Ki z), Slotine-Li Ki z (Python's integral_effort).
Vec integral_effort(const Gains& gains, const Mat3& mass, const Vec& integral) {
  Vec scaled{};
  for (int i = 0; i < 3; ++i) scaled[i] = gains.ki[i] * integral[i];
  return gains.law == Law::Idc ? matvec(mass, scaled) : scaled;
}

// The change of z whose integral effort is `effort` (0 where Ki = 0; Python's integral_change).
Vec integral_change(const Gains& gains, const Mat3& mass, const Vec& effort) {
  Vec scaled = effort;
  if (gains.law == Law::Idc) {
    const Vec3 solved = mass.partialPivLu().solve(to_eigen(effort));
    for (int i = 0; i < 3; ++i) scaled[i] = solved[i];
  }
  Vec out{};
  for (int i = 0; i < 3; ++i) out[i] = gains.ki[i] > 0.0 ? scaled[i] / gains.ki[i] : 0.0;
  return out;
}

const char* position_unit(int joint) { return joint == 2 ? "m" : "rad"; }
const char* speed_unit(int joint) { return joint == 2 ? "m/s" : "rad/s"; }
const char* effort_unit(int joint) { return joint == 2 ? "N" : "N m"; }

constexpr int kMaxCheckSamples = kCheckSegments + 2;

// Python's check_trajectory's first_violation: the first sample and joint outside the bounds.
void first_violation(const Vec* values, const double* times, int count, const Vec& low, const Vec& high,
                     const char* quantity, const char* (*unit_of)(int), text::Text& problems, bool& any_problem) {
  for (int k = 0; k < count; ++k) {
    for (int j = 0; j < 3; ++j) {
      if (!(values[k][j] < low[j] || values[k][j] > high[j])) continue;
      double worst = 0.0;
      for (int n = 0; n < count; ++n) worst = std::max(worst, std::fabs(values[n][j]));
      if (any_problem) problems.append("; ");
      problems.appendf("%s of %s = %.6g %s at t = %.3f s is outside [%.6g, %.6g] (peak |value| %.4g)", quantity,
                       kJointNames[j], values[k][j], unit_of(j), times[k], low[j], high[j], worst);
      any_problem = true;
      return;
    }
  }
}

}  // namespace

const char* mode_name(Mode mode) {
  switch (mode) {
    case Mode::Disabled: return "disabled";
    case Mode::Gravity: return "gravity";
    case Mode::Hold: return "hold";
    case Mode::Track: return "track";
    case Mode::Follow: return "follow";
    case Mode::Couple: return "couple";
  }
  return "disabled";
}

const char* role_name(Role role) {
  switch (role) {
    case Role::None: return "none";
    case Role::Trainer: return "trainer";
    case Role::Trainee: return "trainee";
  }
  return "none";
}

const char* law_name(Law law) { return law == Law::Idc ? "idc" : "slotine_li"; }

const char* report_level_name(ReportLevel level) {
  switch (level) {
    case ReportLevel::Info: return "info";
    case ReportLevel::Warn: return "warn";
    case ReportLevel::Error: return "error";
  }
  return "info";
}

const char* peer_problem_name(PeerProblem problem) {
  switch (problem) {
    case PeerProblem::None: return "none";
    case PeerProblem::NonFinite: return "non_finite";
    case PeerProblem::Speed: return "speed";
    case PeerProblem::Future: return "future";
    case PeerProblem::Count: break;
  }
  return "none";
}

double stamp_difference_s(int64_t stamp_ns, int64_t reference_ns) noexcept {
  // In 128 bits: exact for any two int64 stamps (the difference of two may not fit in 64).
  const __int128 difference = static_cast<__int128>(stamp_ns) - static_cast<__int128>(reference_ns);
  return static_cast<double>(difference) * 1e-9;
}

bool stamp_from_future(int64_t stamp_ns, int64_t reference_ns, double tolerance) noexcept {
  if (stamp_ns <= reference_ns) return false;
  return stamp_difference_s(stamp_ns, reference_ns) > tolerance;
}

PeerProblem peer_problem(const Vec& q, const Vec& qd, int64_t stamp_ns, int64_t reference_ns, const Vec& velocity_limit,
                         double future_tolerance) noexcept {
  if (!all_finite(q) || !all_finite(qd)) return PeerProblem::NonFinite;
  for (int i = 0; i < 3; ++i)
    if (!(std::fabs(qd[i]) <= velocity_limit[i])) return PeerProblem::Speed;
  if (stamp_from_future(stamp_ns, reference_ns, future_tolerance)) return PeerProblem::Future;
  return PeerProblem::None;
}

Vec loss_effort(const LossFeedForward& losses, const Vec& q, const Vec& qd) {
  Vec out{};
  for (int i = 0; i < 3; ++i)
    out[i] = losses.viscous[i] * qd[i] + losses.coulomb[i] * std::tanh(qd[i] / losses.velocity_epsilon[i]) +
             losses.elasticity[i] * q[i];
  return out;
}

bool plan_track(Model& model, const ControllerConfig& config, const TrajectorySpec& trajectory, const Point& state,
                Plan& plan, char* error, size_t error_size) noexcept {
  text::Text reason(error, error_size);
  bool outside = false;
  for (int i = 0; i < 3; ++i) outside = outside || state.q[i] < config.lower[i] || state.q[i] > config.upper[i];
  if (outside) {
    reason.append("the console at q = ").append_rounded(state.q, 5).append(" is outside the workspace [");
    reason.append_repr(config.lower).append(", ").append_repr(config.upper);
    reason.append("]: no trajectory starts from there");
    return false;
  }
  const Point start = sample(trajectory, 0.0);
  Vec move_speed{};
  for (int i = 0; i < 3; ++i) move_speed[i] = config.move_velocity_fraction * config.velocity_limit[i];
  Quintic move;
  char move_error[512];
  if (!plan_move(state, start, move_speed, config.move_acceleration, config.move_min_duration, move, move_error,
                 sizeof move_error)) {
    reason.append("no start-up move to trajectory '").append(trajectory.name).append("': ").append(move_error);
    return false;
  }
  // check_trajectory(move, sample_period = T / 24, max_horizon = T): linspace(0, T, count).
  const double horizon = move.duration;
  const double sample_period = move.duration / static_cast<double>(kCheckSegments);
  int count = static_cast<int>(std::ceil(horizon / sample_period)) + 1;
  if (count < 2) count = 2;
  if (count > kMaxCheckSamples) count = kMaxCheckSamples;  // ceil(T / (T / 24)) is 24 or 25
  double times[kMaxCheckSamples];
  Vec positions[kMaxCheckSamples], speeds[kMaxCheckSamples], efforts[kMaxCheckSamples];
  const double step = horizon / static_cast<double>(count - 1);
  for (int k = 0; k < count; ++k) {
    times[k] = k == count - 1 ? horizon : static_cast<double>(k) * step + 0.0;
    const Point p = sample(move, times[k]);
    positions[k] = p.q;
    speeds[k] = p.qd;
    const Vec3 rigid = model.inverse_dynamics(to_eigen(p.q), to_eigen(p.qd), to_eigen(p.qdd));
    const Vec losses = loss_effort(config.full_losses, p.q, p.qd);
    for (int i = 0; i < 3; ++i) efforts[k][i] = rigid[i] + losses[i];
  }
  Vec speed_low{}, effort_limit{}, effort_low{};
  for (int i = 0; i < 3; ++i) {
    speed_low[i] = -config.velocity_limit[i];
    effort_limit[i] = config.check_effort_fraction * config.effort_limit[i];
    effort_low[i] = -effort_limit[i];
  }
  char problems_buffer[kErrorSize];
  text::Text problems(problems_buffer, sizeof problems_buffer);
  bool any_problem = false;
  first_violation(positions, times, count, config.lower, config.upper, "position", position_unit, problems,
                  any_problem);
  first_violation(speeds, times, count, speed_low, config.velocity_limit, "speed", speed_unit, problems, any_problem);
  first_violation(efforts, times, count, effort_low, effort_limit, "effort", effort_unit, problems, any_problem);
  if (any_problem) {
    reason.append("start-up move to trajectory '").append(trajectory.name).append("' refused: ");
    reason.append(problems.c_str());
    return false;
  }
  plan = Plan{};
  plan.append(quintic_segment(move, SegmentCode::Move));
  plan.append(trajectory_segment(trajectory));
  if (std::isfinite(trajectory.duration())) {
    const Point end = sample(trajectory, trajectory.duration());
    plan.append(stop_and_hold_segment(stop_and_hold(end, config.hold_deceleration, config.hold_min_duration),
                                      SegmentCode::StopThenHold));
  }
  text::copy_truncated(plan.trajectory_name, sizeof plan.trajectory_name, trajectory.name);
  return true;
}

Controller::Controller(const Model& model, const ControllerConfig& config, Mode mode, const Gains& gains,
                       bool feedforward_enabled, const TrajectorySpec* trajectory)
    : model_(model),
      config_(config),
      mode_(mode),
      gains_(gains),
      feedforward_enabled_(feedforward_enabled),
      reports_(kReportCapacity) {
  if (config_.fallback_mode == Mode::Track) config_.fallback_mode = Mode::Hold;  // a fallback must not be refusable
  follow_omega_ = 2.0 * kPi * config_.follow_frequency;
  for (int i = 0; i < 3; ++i) {
    follow_speed_[i] = config_.follow_velocity_fraction * config_.velocity_limit[i];
    follow_lower_[i] = config_.lower[i] + config_.follow_margin[i];
    follow_upper_[i] = config_.upper[i] - config_.follow_margin[i];
  }
  authority_ = authority_target_ = clip(config_.coupling.authority, 0.0, 1.0);
  for (int i = 0; i < 3; ++i) {
    coulomb_limit_[i] = config_.coulomb_adaptation.limit * config_.track_feedforward.coulomb[i];
    adapts_[i] = config_.coulomb_adaptation.enabled && config_.track_feedforward.coulomb[i] > 0.0;
    any_adapts_ = any_adapts_ || adapts_[i];
  }
  if (trajectory != nullptr) {
    trajectory_ = *trajectory;
    has_trajectory_ = true;
  }
  if (mode_ == Mode::Track && !has_trajectory_) {
    char text_buffer[kReportTextSize];
    text::Text message(text_buffer, sizeof text_buffer);
    message.append("no trajectory accepted: staying in ").append(mode_name(config_.fallback_mode));
    message.append(" mode instead of track");
    report(ReportLevel::Error, "refused_fallback", message.c_str());
    mode_ = config_.fallback_mode;
  }
  set_status("waiting for the first sample");
}

void Controller::report(ReportLevel level, const char* key, const char* text) noexcept {
  Report record;
  record.level = level;
  text::copy_truncated(record.key, sizeof record.key, key);
  text::copy_truncated(record.text, sizeof record.text, text);
  reports_.push(record);  // a full ring drops it (counted): the loop never waits for a reader
}

void Controller::set_status(const char* text) noexcept { text::copy_truncated(status_, sizeof status_, text); }

bool Controller::set_mode(Mode mode) noexcept {
  if (mode == Mode::Track && !has_trajectory_) return false;
  if (mode == Mode::Couple && config_.coupling.role == Role::None) return false;
  if (mode != mode_) {
    mode_ = mode;
    restart();
  }
  return true;
}

void Controller::set_gains(const Gains& gains) noexcept {
  gains_ = gains;
  if (mode_ == Mode::Hold || mode_ == Mode::Track || mode_ == Mode::Follow) restart();
}

void Controller::set_trajectory(const TrajectorySpec& trajectory) noexcept {
  trajectory_ = trajectory;
  has_trajectory_ = true;
  if (mode_ == Mode::Track) restart();
}

void Controller::set_feedforward(bool enabled) noexcept {
  if (enabled != feedforward_enabled_) {
    feedforward_enabled_ = enabled;
    if (mode_ != Mode::Disabled) restart();
  }
}

bool Controller::set_follow_target(const Vec& q, const Vec& qd, int64_t received_ns) noexcept {
  if (!all_finite(q) || !all_finite(qd)) return false;
  follow_q_ = q;
  follow_qd_ = qd;
  follow_received_ns_ = received_ns;
  has_follow_target_ = true;
  return true;
}

bool Controller::set_peer(const Vec& q, const Vec& qd, int64_t peer_stamp_ns) noexcept {
  // What needs no sample now; the stamp is checked against the next sample (take_pending_peer).
  const PeerProblem problem =
      peer_problem(q, qd, peer_stamp_ns, peer_stamp_ns, config_.velocity_limit, config_.coupling.future_tolerance);
  if (problem != PeerProblem::None) {
    reject_peer(problem, q, qd, peer_stamp_ns, has_last_stamp_ ? last_stamp_ : peer_stamp_ns);
    return false;
  }
  pending_q_ = q;
  pending_qd_ = qd;
  pending_stamp_ns_ = peer_stamp_ns;
  has_pending_peer_ = true;
  return true;
}

void Controller::take_pending_peer(const Sample& sample) noexcept {
  if (!has_pending_peer_) return;
  has_pending_peer_ = false;
  const PeerProblem problem = peer_problem(pending_q_, pending_qd_, pending_stamp_ns_, sample.stamp_ns,
                                           config_.velocity_limit, config_.coupling.future_tolerance);
  if (problem != PeerProblem::None) {
    // Never the peer in use: a future stamp would keep a silent peer fresh (peer_age 0).
    reject_peer(problem, pending_q_, pending_qd_, pending_stamp_ns_, sample.stamp_ns);
    return;
  }
  for (int i = 0; i < 3; ++i) peer_q_[i] = pending_q_[i] + config_.position_offset[i];
  peer_qd_ = pending_qd_;
  peer_stamp_ns_ = pending_stamp_ns_;
  has_peer_ = true;
}

void Controller::reject_peer(PeerProblem problem, const Vec& q, const Vec& qd, int64_t stamp_ns,
                             int64_t reference_ns) noexcept {
  ++peer_rejected_[static_cast<int>(problem)];
  // At most one report per second of sample time (a flood must not fill the report ring).
  constexpr int64_t kReportPeriodNs = 1000000000;
  if (has_peer_report_ && reference_ns >= peer_report_ns_ && reference_ns - peer_report_ns_ < kReportPeriodNs) {
    ++peer_unreported_;
    return;
  }
  uint64_t total = 0;
  for (uint64_t n : peer_rejected_) total += n;
  char buffer[kReportTextSize];
  text::Text message(buffer, sizeof buffer);
  message.append("couple: peer state rejected (").append(peer_problem_name(problem)).append("): ");
  if (problem == PeerProblem::Future) {
    message.appendf("stamped %.6g s after this console's sample (tolerance %.3g s)",
                    stamp_difference_s(stamp_ns, reference_ns), config_.coupling.future_tolerance);
  } else {
    message.append("q ").append_rounded(q, 4).append(", qd ").append_rounded(qd, 4);
    if (problem == PeerProblem::Speed) message.append(" beyond the rated speed ").append_repr(config_.velocity_limit);
  }
  message.appendf("; %llu rejected (%llu unreported); the last valid one stays in use",
                  static_cast<unsigned long long>(total), static_cast<unsigned long long>(peer_unreported_));
  report(ReportLevel::Warn, "peer_rejected", message.c_str());
  has_peer_report_ = true;
  peer_report_ns_ = reference_ns;
  peer_unreported_ = 0;
}

bool Controller::set_authority(double target, double ramp_time) noexcept {
  if (!std::isfinite(target) || target < 0.0 || target > 1.0) return false;
  if (ramp_time < 0.0) ramp_time = config_.coupling.ramp_time;
  if (!std::isfinite(ramp_time) || ramp_time > 600.0) return false;
  authority_target_ = target;
  if (ramp_time <= 0.0) {
    authority_ = target;
    authority_rate_ = 0.0;
  } else {
    authority_rate_ = std::fabs(target - authority_) / ramp_time;
  }
  return true;
}

void Controller::advance_authority(double dt) noexcept {
  if (authority_ == authority_target_) return;
  const double step = authority_rate_ * dt;
  if (std::fabs(authority_target_ - authority_) <= step) {
    authority_ = authority_target_;
  } else {
    authority_ += authority_target_ > authority_ ? step : -step;
  }
}

void Controller::stop(const char* reason) noexcept {
  has_active_ = false;
  base_present_ = false;
  levels_ = 0;
  restart_ = true;
  commanding_ = false;
  has_setpoint_ = false;
  char buffer[kStatusSize];
  text::Text status(buffer, sizeof buffer);
  status.append("not commanding: ").append(reason);
  set_status(status.c_str());
}

bool Controller::apply(const Request& request) noexcept {
  switch (request.kind) {
    case RequestKind::SetMode: return set_mode(request.mode);
    case RequestKind::SetGains: set_gains(request.gains); return true;
    case RequestKind::SetTrajectory: set_trajectory(request.trajectory); return true;
    case RequestKind::SetFeedforward: set_feedforward(request.feedforward_enabled); return true;
    case RequestKind::SetFollowTarget:
      return set_follow_target(request.follow_q, request.follow_qd, request.follow_received_ns);
    case RequestKind::SetAuthority: return set_authority(request.authority, request.ramp_time);
    case RequestKind::Stop: {
      char reason[kReasonSize + 1];
      std::memcpy(reason, request.reason, kReasonSize);
      reason[kReasonSize] = '\0';  // a reason that fills the field is still terminated
      stop(reason);
      return true;
    }
  }
  return false;
}

bool Controller::last_sample(Sample& sample) const noexcept {
  if (!has_last_sample_) return false;
  sample = last_sample_;
  return true;
}

bool Controller::enter(Mode mode, const Sample& sample, double t, Activity& out) noexcept {
  if (mode == Mode::Disabled) return false;
  out = Activity{};
  if (mode == Mode::Gravity) {
    out.kind = ActivityKind::Gravity;
    out.segment = SegmentCode::Gravity;
    return true;
  }
  Point state;
  state.q = sample.q;
  state.qd = sample.qd;
  out.gains = gains_;
  out.t0 = t;
  if (mode == Mode::Track) {
    bool planned = false;
    if (has_trajectory_) {
      planned = plan_track(model_, config_, trajectory_, state, out.plan, error_, sizeof error_);
    } else {
      text::copy_truncated(error_, sizeof error_, "no trajectory accepted: set one first");
    }
    if (planned) {
      out.kind = ActivityKind::Planned;
      out.segment = SegmentCode::Move;
      return true;
    }
    char buffer[kErrorSize + 64];
    text::Text message(buffer, sizeof buffer);
    message.append(error_).append("; falling back to ").append(mode_name(config_.fallback_mode));
    report(ReportLevel::Error, "refused", message.c_str());
    mode_ = config_.fallback_mode;
    return enter(mode_, sample, t, out);
  }
  if (mode == Mode::Couple) {
    out.kind = ActivityKind::Couple;
    out.segment = SegmentCode::Couple;
    out.r = state.q;  // the anchor starts here: engaging the coupling exerts no force
    out.holding = false;
    return true;
  }
  if (mode == Mode::Follow) {
    out.kind = ActivityKind::Follow;
    out.segment = SegmentCode::Follow;
    out.r = state.q;
    out.rd = state.qd;
    out.last_t = t;
    out.hold_t0 = t;
    return true;
  }
  out.kind = ActivityKind::Planned;
  out.segment = SegmentCode::Stop;
  out.plan = hold_plan(stop_and_hold(state, config_.hold_deceleration, config_.hold_min_duration));
  return true;
}

void Controller::push_blend(const Activity* entering, double t, double duration) noexcept {
  if (!has_active_) {  // from not commanding: fade in from zero
    has_active_ = true;
    base_present_ = false;
    levels_ = 0;
  }
  if (levels_ == kMaxBlendDepth) {
    // Full: a fade that has finished hides everything below it (its weight is 1), so the
    // newest finished one becomes the base with nothing lost; if none has finished, the
    // oldest is ended early (Python would go on nesting).
    int keep = 0;
    for (int k = levels_; k >= 1 && keep == 0; --k)
      if (t - blends_[k].t0 >= blends_[k].duration) keep = k;
    if (keep == 0) {
      keep = 1;
      report(ReportLevel::Warn, "blend_depth",
             "more cross-fades at once than the controller keeps: the oldest ended early");
    }
    base_present_ = blends_[keep].present;
    if (base_present_) slots_[0] = slots_[keep];
    int next = 1;
    for (int k = keep + 1; k <= levels_; ++k, ++next) {
      blends_[next] = blends_[k];
      if (blends_[k].present) slots_[next] = slots_[k];
    }
    levels_ = next - 1;
  }
  ++levels_;
  blends_[levels_].present = entering != nullptr;
  blends_[levels_].t0 = t;
  blends_[levels_].duration = duration;
  if (entering != nullptr) slots_[levels_] = *entering;
}

Point Controller::reference(Activity& activity, double t, const Sample& sample) noexcept {
  if (activity.kind == ActivityKind::Follow) return follow_reference(activity, t, sample);
  int index = 0;
  const Point ref = activity.plan.sample(t - activity.t0, index);
  activity.segment = activity.plan.segments[index].code;
  return ref;
}

Point Controller::follow_reference(Activity& a, double t, const Sample& sample) noexcept {
  const double dt = std::max(t - a.last_t, 0.0);
  a.last_t = t;
  double age = 0.0;
  bool stale = !has_follow_target_;
  if (!stale) {
    age = static_cast<double>(sample.stamp_ns - follow_received_ns_) * 1e-9;
    stale = age > config_.follow_timeout;
  }
  if (stale) {
    if (!a.holding) {
      Point state;
      state.q = a.r;
      state.qd = a.rd;
      a.hold = stop_and_hold(state, config_.hold_deceleration, config_.hold_min_duration);
      a.hold_t0 = t;
      a.holding = true;
      char buffer[kReportTextSize];
      text::Text message(buffer, sizeof buffer);
      message.append("follow: servo_jp stream ");
      if (!has_follow_target_)
        message.append("missing");
      else
        message.appendf("stale (%.3f s old)", age);
      message.append(": holding");
      report(ReportLevel::Warn, "follow_stale", message.c_str());
    }
    const Point ref = control::sample(a.hold, t - a.hold_t0);
    a.r = ref.q;
    a.rd = ref.qd;
    return ref;
  }
  if (a.holding) {
    a.holding = false;
    report(ReportLevel::Info, "follow_resumed", "follow: servo_jp stream resumed");
  }
  const double w = follow_omega_;
  Point ref;
  for (int i = 0; i < 3; ++i) {
    const double goal = clip(follow_q_[i], follow_lower_[i], follow_upper_[i]);
    const double acc = clip(w * w * (goal - a.r[i]) + 2.0 * w * (follow_qd_[i] - a.rd[i]),
                            -config_.follow_acceleration[i], config_.follow_acceleration[i]);
    a.rd[i] = clip(a.rd[i] + acc * dt, -follow_speed_[i], follow_speed_[i]);
    a.r[i] = a.r[i] + a.rd[i] * dt;
    ref.qdd[i] = acc;
  }
  ref.q = a.r;
  ref.qd = a.rd;
  return ref;
}

Vec Controller::couple_effort(Activity& a, double dt, const Sample& sample) noexcept {
  const CouplingConfig& c = config_.coupling;
  const bool trainer = c.role == Role::Trainer;
  const double w = trainer ? 1.0 - authority_ : authority_;
  bool stale = !has_peer_;
  peer_age_ = -1.0;
  if (has_peer_) {
    // A peer sample stamped after ours (the other console ticked first) is fresh, not negative.
    peer_age_ = std::max(0.0, static_cast<double>(sample.stamp_ns - peer_stamp_ns_) * 1e-9);
    stale = peer_age_ > c.peer_timeout;
  }
  if (stale && !peer_stale_reported_) {
    peer_stale_reported_ = true;
    char buffer[kReportTextSize];
    text::Text message(buffer, sizeof buffer);
    if (has_peer_)
      message.appendf("couple: the peer console's state is %.1f ms old (limit %.1f ms): coupling off, gravity only",
                      peer_age_ * 1e3, c.peer_timeout * 1e3);
    else
      message.append("couple: no state of the peer console yet: coupling off, gravity only");
    report(ReportLevel::Warn, "peer_stale", message.c_str());
  } else if (!stale && peer_stale_reported_) {
    peer_stale_reported_ = false;
    report(ReportLevel::Info, "peer_resumed", "couple: the peer console's state is fresh again: coupling on");
  }
  const LossFeedForward& f = c.feedforward;
  Vec term{}, q_v = sample.q, qd_v = sample.qd;
  if (stale) {
    a.holding = true;  // the anchor restarts from this console's own state when the peer is back
  } else {
    if (a.holding) {
      a.r = sample.q;
      a.holding = false;
    }
    // The spring's anchor is the peer's state, reached at no more than catch_up_speed: a large
    // disagreement (engaging, a peer back after a gap) closes at that speed instead of a yank.
    const double own = trainer ? authority_ : 1.0 - authority_;
    for (int i = 0; i < 3; ++i) {
      const double gap = peer_q_[i] - a.r[i];
      const double reach = c.catch_up_speed[i] * dt;
      double anchor_velocity = peer_qd_[i];
      if (std::fabs(gap) <= reach) {
        a.r[i] = peer_q_[i];
      } else {
        a.r[i] += gap > 0.0 ? reach : -reach;
        // (no motion on the entry sample, dt = 0: no damping push either)
        anchor_velocity = dt > 0.0 ? (gap > 0.0 ? c.catch_up_speed[i] : -c.catch_up_speed[i]) : 0.0;
      }
      // Everything the peer's state drives, in one clip: the spring-damper toward the anchor and
      // the follower's friction fed forward on the peer's velocity (viscous and Coulomb). So
      // whatever a peer says, this console's effort moves by at most w * force_limit.
      double driven = c.stiffness[i] * (a.r[i] - sample.q[i]) + c.damping[i] * (anchor_velocity - sample.qd[i]);
      if (feedforward_enabled_)
        driven += f.viscous[i] * peer_qd_[i] + f.coulomb[i] * std::tanh(peer_qd_[i] / f.velocity_epsilon[i]);
      term[i] = w * clip(driven, -c.force_limit[i], c.force_limit[i]);
      // The virtual instrument x_v = a x_trainer + (1 - a) x_trainee.
      q_v[i] = own * sample.q[i] + (1.0 - own) * peer_q_[i];
      qd_v[i] = own * sample.qd[i] + (1.0 - own) * peer_qd_[i];
    }
  }
  coupling_effort_ = term;
  a.has_setpoint = true;
  a.setpoint.q = q_v;
  a.setpoint.qd = qd_v;
  a.setpoint.qdd = Vec{0.0, 0.0, 0.0};
  Vec tau{};
  for (int i = 0; i < 3; ++i) tau[i] = gravity_[i] + term[i];
  if (!feedforward_enabled_) return tau;
  // Viscous friction on qd_v: its own share (1 - w) qd here, the peer's w qd_peer inside the
  // clip above; elasticity on q. Coulomb only on the peer's velocity (inside the clip): on a
  // console's own (filtered) velocity the smooth sign is a steep positive feedback around rest,
  // which excited an 8-12 Hz oscillation of the leading console with its operator's hand.
  const double own_share = stale ? 1.0 : 1.0 - w;
  for (int i = 0; i < 3; ++i) tau[i] += f.viscous[i] * own_share * sample.qd[i] + f.elasticity[i] * sample.q[i];
  return tau;
}

double Controller::learn_coulomb(int joint, double sign, double change) noexcept {
  const CoulombAdaptationConfig& c = config_.coulomb_adaptation;
  const double old = coulomb_correction_[joint];
  const double limit = coulomb_limit_[joint];
  const double updated = std::min(std::max(old + c.gain * sign * change / 2.0, -limit), limit);
  coulomb_correction_[joint] = updated;
  const double base = config_.track_feedforward.coulomb[joint];
  char buffer[kReportTextSize];
  text::Text message(buffer, sizeof buffer);
  message.appendf("Coulomb friction of %s: %.4g %s (%+.1f %% of the model's) after a reversal", kJointNames[joint],
                  base + updated, effort_unit(joint), 100.0 * updated / base);
  report(ReportLevel::Info, "coulomb_learned", message.c_str());
  return updated - old;
}

// Python's _Activity._adapt_coulomb: a reversal of the desired velocity opens a window; at its
// end the integral's change is 2 x the Coulomb mismatch, and what learn_coulomb takes of it
// leaves the integral (the effort is the same before and after: no cross-fade may be running).
void Controller::adapt_coulomb(Activity& a, double t, const Point& ref) noexcept {
  const CoulombAdaptationConfig& c = config_.coulomb_adaptation;
  const bool alone = levels_ == 0;
  Vec u_int = integral_effort(a.gains, mass_, a.integral);
  for (int j = 0; j < 3; ++j) {
    if (!(adapts_[j] && a.gains.ki[j] > 0.0)) continue;
    const double threshold = c.sign_speed * config_.track_feedforward.velocity_epsilon[j];
    const double v = ref.qd[j];
    const double sign = v >= threshold ? 1.0 : (v <= -threshold ? -1.0 : 0.0);
    if (sign == 0.0) {
      a.window_open[j] = false;  // back inside the band: not one clean reversal
      continue;
    }
    if (a.reversal_sign[j] != 0.0 && sign != a.reversal_sign[j]) {
      a.window_open[j] = true;
      a.slope_open[j] = false;
      a.window_start[j] = t;
      a.window_effort[j] = a.reversal_effort[j];
    } else if (a.window_open[j] && t - a.window_start[j] >= c.window) {
      a.window_open[j] = false;
      if (alone && a.slope_open[j] && t > a.slope_start[j]) {
        // The integral's line over the window's end, back at the reversal, less its value
        // there: the step (a slow term's trend is not read as the step).
        const double slope = (u_int[j] - a.slope_effort[j]) / (t - a.slope_start[j]);
        const double at_reversal = u_int[j] - slope * (t - a.window_start[j]);
        const double moved = learn_coulomb(j, sign, at_reversal - a.window_effort[j]);
        Vec change{};
        change[j] = -sign * moved;
        const Vec dz = integral_change(a.gains, mass_, change);
        for (int i = 0; i < 3; ++i)
          a.integral[i] = clip(a.integral[i] + dz[i], -a.gains.integral_limit[i], a.gains.integral_limit[i]);
        u_int = integral_effort(a.gains, mass_, a.integral);
      }
    } else if (a.window_open[j] && !a.slope_open[j] && t - a.window_start[j] >= c.window - c.slope_span) {
      a.slope_open[j] = true;
      a.slope_start[j] = t;
      a.slope_effort[j] = u_int[j];
    }
    a.reversal_sign[j] = sign;
    a.reversal_effort[j] = u_int[j];
  }
}

Vec Controller::activity_effort(Activity& a, double t, double dt, const Sample& sample) noexcept {
  if (a.kind == ActivityKind::Couple) return couple_effort(a, dt, sample);
  if (a.kind == ActivityKind::Gravity) {
    a.has_setpoint = false;
    if (!feedforward_enabled_) return gravity_;
    const Vec ff = loss_effort(config_.gravity_feedforward, sample.q, sample.qd);
    Vec out{};
    for (int i = 0; i < 3; ++i) out[i] = gravity_[i] + ff[i];
    return out;
  }
  const Point ref = reference(a, t, sample);
  a.setpoint = ref;
  a.has_setpoint = true;
  if (dt > 0.0 && any_nonzero(a.gains.ki)) {
    for (int i = 0; i < 3; ++i)
      a.integral[i] =
          clip(a.integral[i] + (ref.q[i] - sample.q[i]) * dt, -a.gains.integral_limit[i], a.gains.integral_limit[i]);
  }
  if (feedforward_enabled_ && any_adapts_) adapt_coulomb(a, t, ref);
  Vec tau = law_effort(a.gains, mass_, coriolis_, gravity_, sample.q, sample.qd, ref, a.integral);
  if (!feedforward_enabled_) return tau;
  const LossFeedForward& f = config_.track_feedforward;
  const Vec ff = loss_effort(f, ref.q, ref.qd);
  for (int i = 0; i < 3; ++i) tau[i] = tau[i] + ff[i];
  for (int i = 0; i < 3; ++i) tau[i] = tau[i] + coulomb_correction_[i] * std::tanh(ref.qd[i] / f.velocity_epsilon[i]);
  return tau;
}

StepResult Controller::step(const Sample& measured) noexcept {
  StepResult result;
  auto finish = [this, &result]() -> StepResult {
    result.has_setpoint = has_setpoint_;
    if (has_setpoint_) result.setpoint = setpoint_;
    result.segment = segment_;
    std::memcpy(result.segment_name, segment_name_, sizeof result.segment_name);
    result.authority = authority_;
    result.coupling_effort = coupling_effort_;
    result.peer_age = peer_age_;
    std::memcpy(result.peer_rejected, peer_rejected_, sizeof result.peer_rejected);
    return result;
  };
  if (!all_finite(measured.q) || !all_finite(measured.qd)) {
    stop("non-finite or malformed measurement");
    char buffer[kReportTextSize];
    text::Text message(buffer, sizeof buffer);
    message.append("measurement not usable (position ").append_repr(measured.q).append(", velocity ");
    message.append_repr(measured.qd).append("): not commanding");
    report(ReportLevel::Error, "bad_sample", message.c_str());
    return finish();
  }
  Sample sample = measured;  // the centre of the count (config_.position_offset)
  for (int i = 0; i < 3; ++i) sample.q[i] += config_.position_offset[i];
  if (has_last_stamp_ && sample.stamp_ns <= last_stamp_) {
    char buffer[kReportTextSize];
    text::Text message(buffer, sizeof buffer);
    message.appendf("measurement stamp %lld is not newer than %lld: skipped", static_cast<long long>(sample.stamp_ns),
                    static_cast<long long>(last_stamp_));
    report(ReportLevel::Warn, "stale_sample", message.c_str());
    return finish();
  }
  const double gap = has_last_stamp_ ? static_cast<double>(sample.stamp_ns - last_stamp_) * 1e-9 : 0.0;
  last_stamp_ = sample.stamp_ns;
  has_last_stamp_ = true;
  last_sample_ = sample;
  has_last_sample_ = true;
  take_pending_peer(sample);  // aged against this sample's stamp
  // Trajectory time: the board's tick count (the caller passes the stamp where there is none).
  const int64_t clock = sample.tick_time_ns;
  if (!has_epoch_) {
    epoch_ = clock;
    has_epoch_ = true;
  }
  double dt = has_last_clock_ ? std::max(0.0, static_cast<double>(clock - last_clock_) * 1e-9) : 0.0;
  last_clock_ = clock;
  has_last_clock_ = true;
  advance_authority(dt);  // on the tick clock, in every state: both consoles ramp alike
  coupling_effort_ = Vec{0.0, 0.0, 0.0};
  peer_age_ = -1.0;
  const double t = static_cast<double>(clock - epoch_) * 1e-9;
  if (sample.state != OperatingState::Enabled) {
    char buffer[kReportTextSize];
    text::Text message(buffer, sizeof buffer);
    if (commanding_ || has_active_) {
      message.append("console ").append(operating_state_name(sample.state)).append(": not commanding");
      report(ReportLevel::Info, "not_enabled", message.c_str());
    }
    message.clear();
    message.append("console ").append(operating_state_name(sample.state));
    stop(message.c_str());
    return finish();
  }
  if (gap > config_.max_sample_gap) {
    char buffer[kReportTextSize];
    text::Text message(buffer, sizeof buffer);
    message.appendf("%.3f s without a measurement: restarting %s from the console's state", gap, mode_name(mode_));
    report(ReportLevel::Warn, "gap", message.c_str());
    stop("measurement gap");
  }
  if (restart_) {
    restart_ = false;
    const bool entered = enter(mode_, sample, t, entering_);
    if (!has_active_ && !entered) {
      commanding_ = false;
      has_setpoint_ = false;
      set_status("disabled");
      return finish();
    }
    // From not commanding the fade-in is short (the instrument must not drop while the
    // effort builds up); between two commanding activities it is the long cross-fade.
    const double fade = has_active_ ? config_.crossfade_time : config_.enable_fade_time;
    push_blend(entered ? &entering_ : nullptr, t, fade);
    char buffer[kStatusSize];
    text::Text status(buffer, sizeof buffer);
    status.append(mode_name(mode_)).append(": entering");
    set_status(status.c_str());
    dt = 0.0;
  }
  if (!has_active_) return finish();
  model_.dynamics_terms(to_eigen(sample.q), to_eigen(sample.qd), mass_, coriolis_, gravity_eigen_);
  for (int i = 0; i < 3; ++i) gravity_[i] = gravity_eigen_[i];
  // Python's nested _Blend evaluates the newest activity first, then the older ones.
  for (int k = levels_; k >= 1; --k)
    level_efforts_[k] = blends_[k].present ? activity_effort(slots_[k], t, dt, sample) : Vec{0.0, 0.0, 0.0};
  Vec effort = base_present_ ? activity_effort(slots_[0], t, dt, sample) : Vec{0.0, 0.0, 0.0};
  for (int k = 1; k <= levels_; ++k) {
    const double a = smoothstep((t - blends_[k].t0) / blends_[k].duration);
    for (int i = 0; i < 3; ++i) effort[i] = a * level_efforts_[k][i] + (1.0 - a) * effort[i];
  }
  if (levels_ > 0 && t - blends_[levels_].t0 >= blends_[levels_].duration) {
    set_status(mode_name(mode_));
    if (!blends_[levels_].present) {  // faded to zero
      has_active_ = false;
      levels_ = 0;
      base_present_ = false;
      commanding_ = false;
      has_setpoint_ = false;
      return finish();
    }
    slots_[0] = slots_[levels_];
    base_present_ = true;
    levels_ = 0;
  }
  const bool top_present = levels_ == 0 ? base_present_ : blends_[levels_].present;
  const Activity& top = slots_[levels_];
  has_setpoint_ = top_present && top.has_setpoint;
  if (has_setpoint_) setpoint_ = top.setpoint;
  segment_ = top_present ? top.segment : SegmentCode::FadeToZero;
  text::copy_truncated(segment_name_, sizeof segment_name_,
                       segment_ == SegmentCode::Trajectory ? top.plan.trajectory_name : segment_code_name(segment_));
  bool over = false;
  for (int i = 0; i < 3; ++i) over = over || std::fabs(effort[i]) > config_.effort_limit[i];
  if (over) {
    ++saturations_;
    char buffer[kReportTextSize];
    text::Text message(buffer, sizeof buffer);
    message.append("effort ").append_rounded(effort, 4).append(" clipped to the limits ");
    message.append_repr(config_.effort_limit);
    report(ReportLevel::Warn, "saturated", message.c_str());
    for (int i = 0; i < 3; ++i) effort[i] = clip(effort[i], -config_.effort_limit[i], config_.effort_limit[i]);
  }
  commanding_ = true;
  result.commanding = true;
  result.effort = effort;
  return finish();
}

}  // namespace arash::control
