// Python binding of the controller (arash_driver._native.control): the value types the core's
// rings carry (config, gains, feed-forward, trajectory, sample, result, report), the Controller,
// the trajectory primitives for the tests, and two test probes (allocations, step timing).
// Conversions and argument checks only; every rule lives in controller.cpp / trajectory.cpp.
#include <dlfcn.h>
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>
#include <time.h>

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "bindings/bindings.hpp"
#include "control/controller.hpp"
#include "control/model.hpp"
#include "rt/text.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace arash::bind {
namespace {

using namespace arash::control;
using Array3 = Eigen::Vector3d;

template <size_t N>
nb::str get_text(const char (&buffer)[N]) {
  return utf8_str(buffer, strnlen(buffer, N));
}

template <size_t N>
void set_text(char (&buffer)[N], const std::string& value, const char* what) {
  if (value.size() >= N)
    throw nb::value_error(
        (std::string(what) + " must be shorter than " + std::to_string(N) + " characters: " + value).c_str());
  std::memset(buffer, 0, N);
  std::memcpy(buffer, value.data(), value.size());
}

Array3 to_array(const Vec& v) { return Array3(v[0], v[1], v[2]); }
Vec to_vec(const Array3& v) { return Vec{v[0], v[1], v[2]}; }

// {reason: count} of the peer states refused (every reason, zeros included).
nb::dict peer_rejections(const uint64_t* counts) {
  nb::dict out;
  for (int k = 1; k < kPeerProblems; ++k) out[peer_problem_name(static_cast<PeerProblem>(k))] = counts[k];
  return out;
}

nb::tuple point_tuple(const Point& p) { return nb::make_tuple(to_array(p.q), to_array(p.qd), to_array(p.qdd)); }

Point make_point(const Vec& q, const Vec& qd, const Vec& qdd) {
  Point p;
  p.q = q;
  p.qd = qd;
  p.qdd = qdd;
  return p;
}

constexpr Vec kZero{0.0, 0.0, 0.0};

FourierSeries make_fourier(const std::vector<std::vector<double>>& a, const std::vector<std::vector<double>>& b,
                           const Vec& q0, double period, double duration) {
  if (a.size() != 3 || b.size() != 3)
    throw nb::value_error("Fourier coefficients a and b must have 3 rows (phi, psi, d)");
  const size_t harmonics = a[0].size();
  if (harmonics < 1 || harmonics > static_cast<size_t>(kMaxHarmonics))
    throw nb::value_error(
        ("a Fourier series has 1 to " + std::to_string(kMaxHarmonics) + " harmonics, got " + std::to_string(harmonics))
            .c_str());
  FourierSeries f;
  f.harmonics = static_cast<int>(harmonics);
  for (int i = 0; i < 3; ++i) {
    if (a[i].size() != harmonics || b[i].size() != harmonics)
      throw nb::value_error("Fourier coefficients a and b must both have shape (3, harmonics)");
    for (size_t l = 0; l < harmonics; ++l) {
      if (!std::isfinite(a[i][l]) || !std::isfinite(b[i][l]))
        throw nb::value_error("Fourier coefficients must be finite");
      f.a[i][l] = a[i][l];
      f.b[i][l] = b[i][l];
    }
  }
  if (!(std::isfinite(period) && period > 0.0)) throw nb::value_error("Fourier period must be a positive number");
  if (!(duration > 0.0)) throw nb::value_error("duration must be > 0");
  f.q0 = q0;
  f.period = period;
  f.duration = duration;
  return f;
}

std::vector<std::vector<double>> coefficient_rows(const double (&c)[3][kMaxHarmonics], int harmonics) {
  std::vector<std::vector<double>> rows(3);
  for (int i = 0; i < 3; ++i) rows[i].assign(c[i], c[i] + harmonics);
  return rows;
}

const char* plan_segment_name(const Plan& plan, int index) {
  const SegmentCode code = plan.segments[index].code;
  return code == SegmentCode::Trajectory ? plan.trajectory_name : segment_code_name(code);
}

// The allocation probe: a malloc shim preloaded by the test (LD_PRELOAD) exports this counter of
// the calling thread's allocations; without the shim the probe answers -1.
using AllocationCounter = long (*)();
AllocationCounter allocation_counter() {
  return reinterpret_cast<AllocationCounter>(dlsym(RTLD_DEFAULT, "arash_alloc_count"));
}

int64_t monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return int64_t(ts.tv_sec) * 1000000000 + ts.tv_nsec;
}

}  // namespace

void controller(nb::module_& m) {
  nb::module_ c = m.def_submodule(
      "control", "The console's controller on the 1 kHz path (C++ port of arash_control.controller.ControllerCore).");

  nb::enum_<Mode>(c, "Mode")
      .value("disabled", Mode::Disabled)
      .value("gravity", Mode::Gravity)
      .value("hold", Mode::Hold)
      .value("track", Mode::Track)
      .value("follow", Mode::Follow)
      .value("couple", Mode::Couple);
  nb::enum_<Role>(c, "Role").value("none", Role::None).value("trainer", Role::Trainer).value("trainee", Role::Trainee);
  nb::enum_<Law>(c, "Law").value("idc", Law::Idc).value("slotine_li", Law::SlotineLi);
  nb::enum_<OperatingState>(c, "OperatingState")
      .value("DISABLED", OperatingState::Disabled)
      .value("ENABLED", OperatingState::Enabled)
      .value("FAULT", OperatingState::Fault)
      .value("UNKNOWN", OperatingState::Unknown);
  nb::enum_<ReportLevel>(c, "ReportLevel")
      .value("info", ReportLevel::Info)
      .value("warn", ReportLevel::Warn)
      .value("error", ReportLevel::Error);
  nb::enum_<SegmentCode>(c, "SegmentCode")
      .value("none", SegmentCode::None)
      .value("gravity", SegmentCode::Gravity)
      .value("follow", SegmentCode::Follow)
      .value("move", SegmentCode::Move)
      .value("trajectory", SegmentCode::Trajectory)
      .value("stop_then_hold", SegmentCode::StopThenHold)
      .value("stop", SegmentCode::Stop)
      .value("hold", SegmentCode::Hold)
      .value("fade_to_zero", SegmentCode::FadeToZero)
      .value("couple", SegmentCode::Couple);
  nb::enum_<TrajectoryKind>(c, "TrajectoryKind")
      .value("sinusoid", TrajectoryKind::Sinusoid)
      .value("fourier", TrajectoryKind::Fourier);

  nb::class_<Gains>(c, "Gains", "One gain set (IDC: kp, kv; Slotine-Li: kd, lambda_; both: ki, integral_limit).")
      .def(nb::init<>())
      .def_rw("law", &Gains::law)
      .def_prop_rw(
          "gain_set", [](const Gains& g) { return get_text(g.gain_set); },
          [](Gains& g, const std::string& v) { set_text(g.gain_set, v, "gain set name"); })
      .def_rw("kp", &Gains::kp)
      .def_rw("kv", &Gains::kv)
      .def_rw("kd", &Gains::kd)
      .def_rw("lambda_", &Gains::lambda)
      .def_rw("ki", &Gains::ki)
      .def_rw("integral_limit", &Gains::integral_limit);

  nb::class_<LossFeedForward>(c, "LossFeedForward",
                              "viscous * qd + coulomb * tanh(qd / velocity_epsilon) + elasticity * q (scaled).")
      .def(nb::init<>())
      .def_rw("viscous", &LossFeedForward::viscous)
      .def_rw("coulomb", &LossFeedForward::coulomb)
      .def_rw("elasticity", &LossFeedForward::elasticity)
      .def_rw("velocity_epsilon", &LossFeedForward::velocity_epsilon)
      .def(
          "effort",
          [](const LossFeedForward& f, const Vec& q, const Vec& qd) { return to_array(loss_effort(f, q, qd)); }, "q"_a,
          "qd"_a);

  nb::class_<CoulombAdaptationConfig>(c, "CoulombAdaptationConfig",
                                      "The Coulomb level learned at reversals (control.yaml coulomb_adaptation).")
      .def(nb::init<>())
      .def_rw("enabled", &CoulombAdaptationConfig::enabled)
      .def_rw("window", &CoulombAdaptationConfig::window)
      .def_rw("gain", &CoulombAdaptationConfig::gain)
      .def_rw("limit", &CoulombAdaptationConfig::limit)
      .def_rw("slope_span", &CoulombAdaptationConfig::slope_span)
      .def_rw("sign_speed", &CoulombAdaptationConfig::sign_speed);

  nb::class_<Sinusoid>(c, "Sinusoid", "offset + amplitude sin(omega t + phase) per joint.")
      .def(
          "__init__",
          [](Sinusoid* s, const Vec& amplitude, const Vec& omega, const Vec& phase, const Vec& offset,
             double duration) {
            if (!(duration > 0.0)) throw nb::value_error("duration must be > 0");
            new (s) Sinusoid{amplitude, omega, phase, offset, duration};
          },
          "amplitude"_a, "omega"_a, "phase"_a, "offset"_a, "duration"_a = kInf)
      .def_ro("amplitude", &Sinusoid::amplitude)
      .def_ro("omega", &Sinusoid::omega)
      .def_ro("phase", &Sinusoid::phase)
      .def_ro("offset", &Sinusoid::offset)
      .def_ro("duration", &Sinusoid::duration)
      .def("sample", [](const Sinusoid& s, double t) { return point_tuple(sample(s, t)); }, "t"_a);

  nb::class_<FourierSeries>(c, "FourierSeries", "The spec's finite Fourier series per joint (up to 8 harmonics).")
      .def(
          "__init__",
          [](FourierSeries* f, const std::vector<std::vector<double>>& a, const std::vector<std::vector<double>>& b,
             const Vec& q0, double period,
             double duration) { new (f) FourierSeries(make_fourier(a, b, q0, period, duration)); },
          "a"_a, "b"_a, "q0"_a, "period"_a, "duration"_a = kInf)
      .def_ro("harmonics", &FourierSeries::harmonics)
      .def_ro("q0", &FourierSeries::q0)
      .def_ro("period", &FourierSeries::period)
      .def_ro("duration", &FourierSeries::duration)
      .def_prop_ro("a", [](const FourierSeries& f) { return coefficient_rows(f.a, f.harmonics); })
      .def_prop_ro("b", [](const FourierSeries& f) { return coefficient_rows(f.b, f.harmonics); })
      .def("sample", [](const FourierSeries& f, double t) { return point_tuple(sample(f, t)); }, "t"_a);

  nb::class_<TrajectorySpec>(c, "TrajectorySpec", "A named, already checked reference trajectory.")
      .def_static(
          "from_sinusoid",
          [](const std::string& name, const Sinusoid& s, double period) {
            TrajectorySpec spec;
            spec.kind = TrajectoryKind::Sinusoid;
            set_text(spec.name, name, "trajectory name");
            spec.sinusoid = s;
            spec.period = period;
            return spec;
          },
          "name"_a, "sinusoid"_a, "period"_a)
      .def_static(
          "from_fourier",
          [](const std::string& name, const FourierSeries& f) {
            TrajectorySpec spec;
            spec.kind = TrajectoryKind::Fourier;
            set_text(spec.name, name, "trajectory name");
            spec.fourier = f;
            spec.period = f.period;
            return spec;
          },
          "name"_a, "fourier"_a)
      .def_ro("kind", &TrajectorySpec::kind)
      .def_prop_ro("name", [](const TrajectorySpec& s) { return get_text(s.name); })
      .def_ro("sinusoid", &TrajectorySpec::sinusoid)
      .def_ro("fourier", &TrajectorySpec::fourier)
      .def_ro("period", &TrajectorySpec::period)
      .def_prop_ro("duration", &TrajectorySpec::duration)
      .def("sample", [](const TrajectorySpec& s, double t) { return point_tuple(sample(s, t)); }, "t"_a);

  nb::class_<Quintic>(c, "Quintic", "Quintic per joint between two full states (boundary state outside [0, T]).")
      .def(
          "__init__",
          [](Quintic* self, const Vec& q0, const Vec& q1, double duration, const Vec& qd0, const Vec& qdd0,
             const Vec& qd1, const Vec& qdd1) {
            Quintic move;
            if (!make_quintic(make_point(q0, qd0, qdd0), make_point(q1, qd1, qdd1), duration, move))
              throw nb::value_error("move duration must be a positive number");
            new (self) Quintic(move);
          },
          "q0"_a, "q1"_a, "duration"_a, "qd0"_a = kZero, "qdd0"_a = kZero, "qd1"_a = kZero, "qdd1"_a = kZero)
      .def_ro("duration", &Quintic::duration)
      .def_prop_ro("coefficients",
                   [](const Quintic& q) {
                     Eigen::Matrix<double, 6, 3> out;
                     for (int k = 0; k < 6; ++k)
                       for (int i = 0; i < 3; ++i) out(k, i) = q.coefficients[k][i];
                     return out;
                   })
      .def("sample", [](const Quintic& q, double t) { return point_tuple(sample(q, t)); }, "t"_a);

  nb::class_<Plan>(c, "Plan", "A sequence of segments (Python's Sequence) as the controller plays it.")
      .def_ro("count", &Plan::count)
      .def_prop_ro("starts", [](const Plan& p) { return std::vector<double>(p.starts, p.starts + p.count); })
      .def_prop_ro("segment_names",
                   [](const Plan& p) {
                     std::vector<std::string> names;
                     for (int i = 0; i < p.count; ++i) names.emplace_back(plan_segment_name(p, i));
                     return names;
                   })
      .def_prop_ro(
          "move",
          [](const Plan& p) -> std::optional<Quintic> {
            if (p.count > 0 && p.segments[0].kind == SegmentKind::Quintic) return p.segments[0].quintic;
            return std::nullopt;
          },
          "The first segment when it is a quintic (the start-up move of track, the stop of hold).")
      .def(
          "sample",
          [](const Plan& p, double t) {
            int index = 0;
            const Point point = p.sample(t, index);
            return nb::make_tuple(std::string(plan_segment_name(p, index)), to_array(point.q), to_array(point.qd),
                                  to_array(point.qdd));
          },
          "t"_a, "(segment name, q, qd, qdd) at t [s] from the plan's start.");

  c.def(
      "plan_move",
      [](const Vec& start_q, const Vec& start_qd, const Vec& start_qdd, const Vec& target_q, const Vec& target_qd,
         const Vec& target_qdd, const Vec& velocity_limit, const Vec& acceleration_limit, double min_duration) {
        Quintic move;
        char error[kErrorSize];
        if (!plan_move(make_point(start_q, start_qd, start_qdd), make_point(target_q, target_qd, target_qdd),
                       velocity_limit, acceleration_limit, min_duration, move, error, sizeof error))
          throw nb::value_error(error);
        return move;
      },
      "start_q"_a, "start_qd"_a, "start_qdd"_a, "target_q"_a, "target_qd"_a, "target_qdd"_a, "velocity_limit"_a,
      "acceleration_limit"_a, "min_duration"_a,
      "The quickest quintic within the limits (Python's plan_move); ValueError with its reason.");
  c.def(
      "stop_and_hold",
      [](const Vec& q, const Vec& qd, const Vec& qdd, const Vec& deceleration, double min_duration) {
        return hold_plan(stop_and_hold(make_point(q, qd, qdd), deceleration, min_duration));
      },
      "q"_a, "qd"_a, "qdd"_a, "deceleration"_a, "min_duration"_a,
      "Brake to rest and hold (Python's stop_and_hold): a Plan of 'stop' then 'hold'.");
  c.def("segment_code_name", [](SegmentCode code) { return std::string(segment_code_name(code)); }, "code"_a);

  nb::class_<CouplingConfig>(c, "CouplingConfig", "Dual-user coupling (config/training.yaml `coupling`, `authority`).")
      .def(nb::init<>())
      .def_rw("role", &CouplingConfig::role)
      .def_rw("stiffness", &CouplingConfig::stiffness)
      .def_rw("damping", &CouplingConfig::damping)
      .def_rw("force_limit", &CouplingConfig::force_limit)
      .def_rw("peer_timeout", &CouplingConfig::peer_timeout)
      .def_rw("catch_up_speed", &CouplingConfig::catch_up_speed)
      .def_rw("future_tolerance", &CouplingConfig::future_tolerance)
      .def_rw("authority", &CouplingConfig::authority)
      .def_rw("ramp_time", &CouplingConfig::ramp_time)
      .def_rw("feedforward", &CouplingConfig::feedforward);

  nb::class_<ControllerConfig>(c, "ControllerConfig",
                               "What control.yaml, console.yaml and the workspace give the step.")
      .def(nb::init<>())
      .def_rw("effort_limit", &ControllerConfig::effort_limit)
      .def_rw("velocity_limit", &ControllerConfig::velocity_limit)
      .def_rw("lower", &ControllerConfig::lower)
      .def_rw("upper", &ControllerConfig::upper)
      .def_rw("crossfade_time", &ControllerConfig::crossfade_time)
      .def_rw("enable_fade_time", &ControllerConfig::enable_fade_time)
      .def_rw("fallback_mode", &ControllerConfig::fallback_mode)
      .def_rw("max_sample_gap", &ControllerConfig::max_sample_gap)
      .def_rw("move_velocity_fraction", &ControllerConfig::move_velocity_fraction)
      .def_rw("move_acceleration", &ControllerConfig::move_acceleration)
      .def_rw("move_min_duration", &ControllerConfig::move_min_duration)
      .def_rw("hold_deceleration", &ControllerConfig::hold_deceleration)
      .def_rw("hold_min_duration", &ControllerConfig::hold_min_duration)
      .def_rw("follow_timeout", &ControllerConfig::follow_timeout)
      .def_rw("follow_frequency", &ControllerConfig::follow_frequency)
      .def_rw("follow_velocity_fraction", &ControllerConfig::follow_velocity_fraction)
      .def_rw("follow_acceleration", &ControllerConfig::follow_acceleration)
      .def_rw("follow_margin", &ControllerConfig::follow_margin)
      .def_rw("check_effort_fraction", &ControllerConfig::check_effort_fraction)
      .def_rw("full_losses", &ControllerConfig::full_losses)
      .def_rw("position_offset", &ControllerConfig::position_offset)
      .def_rw("track_feedforward", &ControllerConfig::track_feedforward)
      .def_rw("gravity_feedforward", &ControllerConfig::gravity_feedforward)
      .def_rw("coulomb_adaptation", &ControllerConfig::coulomb_adaptation)
      .def_rw("coupling", &ControllerConfig::coupling);

  nb::class_<Sample>(c, "Sample", "One measurement: stamps [ns], q, qd, the driver's operating state.")
      .def(
          "__init__",
          [](Sample* s, int64_t stamp_ns, int64_t tick_time_ns, const Vec& q, const Vec& qd, OperatingState state) {
            new (s) Sample{stamp_ns, tick_time_ns, q, qd, state};
          },
          "stamp_ns"_a, "tick_time_ns"_a, "q"_a, "qd"_a, "state"_a)
      .def_rw("stamp_ns", &Sample::stamp_ns)
      .def_rw("tick_time_ns", &Sample::tick_time_ns)
      .def_rw("q", &Sample::q)
      .def_rw("qd", &Sample::qd)
      .def_rw("state", &Sample::state);

  nb::class_<StepResult>(c, "StepResult", "One cycle's outcome: the effort (if commanding), setpoint and segment.")
      .def_ro("commanding", &StepResult::commanding)
      .def_prop_ro("effort", [](const StepResult& r) { return to_array(r.effort); })
      .def_ro("has_setpoint", &StepResult::has_setpoint)
      .def_prop_ro("setpoint_q", [](const StepResult& r) { return to_array(r.setpoint.q); })
      .def_prop_ro("setpoint_qd", [](const StepResult& r) { return to_array(r.setpoint.qd); })
      .def_prop_ro("setpoint_qdd", [](const StepResult& r) { return to_array(r.setpoint.qdd); })
      .def_ro("segment", &StepResult::segment)
      .def_prop_ro("segment_name", [](const StepResult& r) { return get_text(r.segment_name); })
      .def_ro("authority", &StepResult::authority)
      .def_prop_ro("coupling_effort", [](const StepResult& r) { return to_array(r.coupling_effort); })
      .def_ro("peer_age", &StepResult::peer_age)
      .def_prop_ro(
          "peer_rejected", [](const StepResult& r) { return peer_rejections(r.peer_rejected); },
          "Peer states refused so far, by reason (peer_problem_name): {reason: count}.");

  nb::class_<Report>(c, "Report", "A report: level, key (groups repeats), text (at most 240 characters).")
      .def_ro("level", &Report::level)
      .def_prop_ro("key", [](const Report& r) { return get_text(r.key); })
      .def_prop_ro("text", [](const Report& r) { return get_text(r.text); });

  nb::enum_<RequestKind>(c, "RequestKind")
      .value("set_mode", RequestKind::SetMode)
      .value("set_gains", RequestKind::SetGains)
      .value("set_trajectory", RequestKind::SetTrajectory)
      .value("set_feedforward", RequestKind::SetFeedforward)
      .value("set_follow_target", RequestKind::SetFollowTarget)
      .value("stop", RequestKind::Stop)
      .value("set_authority", RequestKind::SetAuthority);
  nb::class_<Request>(c, "Request",
                      "One request as a value (what a request ring carries); build it with the "
                      "static constructors.")
      .def_static(
          "set_mode",
          [](Mode mode) {
            Request r;
            r.kind = RequestKind::SetMode;
            r.mode = mode;
            return r;
          },
          "mode"_a)
      .def_static(
          "set_gains",
          [](const Gains& gains) {
            Request r;
            r.kind = RequestKind::SetGains;
            r.gains = gains;
            return r;
          },
          "gains"_a)
      .def_static(
          "set_trajectory",
          [](const TrajectorySpec& trajectory) {
            Request r;
            r.kind = RequestKind::SetTrajectory;
            r.trajectory = trajectory;
            return r;
          },
          "trajectory"_a)
      .def_static(
          "set_feedforward",
          [](bool enabled) {
            Request r;
            r.kind = RequestKind::SetFeedforward;
            r.feedforward_enabled = enabled;
            return r;
          },
          "enabled"_a)
      .def_static(
          "set_follow_target",
          [](const Vec& q, const Vec& qd, int64_t received_ns) {
            Request r;
            r.kind = RequestKind::SetFollowTarget;
            r.follow_q = q;
            r.follow_qd = qd;
            r.follow_received_ns = received_ns;
            return r;
          },
          "q"_a, "qd"_a, "received_ns"_a)
      .def_static(
          "set_authority",
          [](double authority, double ramp_time) {
            Request r;
            r.kind = RequestKind::SetAuthority;
            r.authority = authority;
            r.ramp_time = ramp_time;
            return r;
          },
          "authority"_a, "ramp_time"_a = -1.0,
          "Ramp the authority to `authority` over `ramp_time` s (< 0: the configured ramp_time).")
      .def_static(
          "stop",
          [](const std::string& reason) {
            Request r;
            r.kind = RequestKind::Stop;
            text::copy_truncated(r.reason, kReasonSize, reason.c_str());  // cut at 64 bytes, on a character
            return r;
          },
          "reason"_a)
      .def_ro("kind", &Request::kind);

  c.def(
      "plan_track",
      [](Model& model, const ControllerConfig& config, const TrajectorySpec& trajectory, const Vec& q, const Vec& qd) {
        Plan plan;
        std::vector<char> error(kErrorSize);
        Point state = make_point(q, qd, kZero);
        const bool ok = plan_track(model, config, trajectory, state, plan, error.data(), error.size());
        return ok ? nb::make_tuple(plan, nb::none()) : nb::make_tuple(nb::none(), utf8_str(error.data()));
      },
      "model"_a, "config"_a, "trajectory"_a, "q"_a, "qd"_a,
      "The start-up move from (q, qd) to the trajectory and its checks: (Plan, None) or (None, reason).");

  c.def("stamp_from_future", &stamp_from_future, "stamp_ns"_a, "reference_ns"_a, "tolerance"_a,
        "True when stamp_ns lies more than tolerance s after reference_ns (a stamp from the future).");
  c.def(
      "peer_problem",
      [](const Array3& q, const Array3& qd, int64_t stamp_ns, int64_t reference_ns, const Array3& velocity_limit,
         double future_tolerance) {
        return std::string(peer_problem_name(
            peer_problem(to_vec(q), to_vec(qd), stamp_ns, reference_ns, to_vec(velocity_limit), future_tolerance)));
      },
      "q"_a, "qd"_a, "stamp_ns"_a, "reference_ns"_a, "velocity_limit"_a, "future_tolerance"_a,
      "Why a peer state is not one a console can be in: 'none', 'non_finite', 'speed' or 'future'.");

  nb::class_<Controller>(c, "Controller", "The controller of the 1 kHz path (see controller.hpp).")
      .def(nb::init<const Model&, const ControllerConfig&, Mode, const Gains&, bool, const TrajectorySpec*>(),
           "model"_a, "config"_a, "mode"_a, "gains"_a, "feedforward_enabled"_a, "trajectory"_a.none())
      .def("set_mode", &Controller::set_mode, "mode"_a)
      .def("set_gains", &Controller::set_gains, "gains"_a)
      .def("set_trajectory", &Controller::set_trajectory, "trajectory"_a)
      .def("set_feedforward", &Controller::set_feedforward, "enabled"_a)
      .def("set_follow_target", &Controller::set_follow_target, "q"_a, "qd"_a, "received_ns"_a)
      .def("set_peer", &Controller::set_peer, "q"_a, "qd"_a, "peer_stamp_ns"_a)
      .def_prop_ro("peer_rejected", [](const Controller& self) { return peer_rejections(self.peer_rejected()); })
      .def("set_authority", &Controller::set_authority, "target"_a, "ramp_time"_a = -1.0)
      .def_prop_ro("authority", &Controller::authority)
      .def_prop_ro("authority_target", &Controller::authority_target)
      .def(
          "stop", [](Controller& self, const std::string& reason) { self.stop(reason.c_str()); }, "reason"_a)
      .def("apply", &Controller::apply, "request"_a, "The setter the request names (False where it is).")
      .def("step", &Controller::step, "sample"_a)
      .def(
          "step_values",
          [](Controller& self, int64_t stamp_ns, int64_t tick_time_ns, const Array3& q, const Array3& qd,
             OperatingState state) { return self.step(Sample{stamp_ns, tick_time_ns, to_vec(q), to_vec(qd), state}); },
          "stamp_ns"_a, "tick_time_ns"_a, "q"_a, "qd"_a, "state"_a,
          "step() without building a Sample object first (the wrapper's per-sample path).")
      .def("pop_report",
           [](Controller& self) -> std::optional<Report> {
             Report report;
             if (self.pop_report(report)) return report;
             return std::nullopt;
           })
      .def(
          "pop_reports",
          [](Controller& self) {
            nb::list out;
            Report report;
            while (self.pop_report(report))
              out.append(nb::make_tuple(report_level_name(report.level), get_text(report.key), get_text(report.text)));
            return out;
          },
          "Every waiting report as (level, key, text), oldest first.")
      .def_prop_ro("mode", &Controller::mode)
      .def_prop_ro("gains", &Controller::gains)
      .def_prop_ro("feedforward_enabled", &Controller::feedforward_enabled)
      .def_prop_ro("trajectory",
                   [](const Controller& self) -> std::optional<TrajectorySpec> {
                     if (self.has_trajectory()) return self.trajectory();
                     return std::nullopt;
                   })
      .def_prop_ro("config", &Controller::config)
      .def_prop_ro("commanding", &Controller::commanding)
      .def_prop_ro("status", [](const Controller& self) { return utf8_str(self.status()); })
      .def_prop_ro("setpoint",
                   [](const Controller& self) -> std::optional<nb::tuple> {
                     if (!self.has_setpoint()) return std::nullopt;
                     return point_tuple(self.setpoint());
                   })
      .def_prop_ro("segment", &Controller::segment)
      .def_prop_ro("segment_name", [](const Controller& self) { return std::string(self.segment_name()); })
      .def_prop_ro("saturations", &Controller::saturations)
      .def_prop_ro("reports_dropped", &Controller::reports_dropped)
      .def_prop_ro("blend_depth", &Controller::blend_depth)
      .def_prop_ro("coulomb_correction", [](const Controller& self) { return to_array(self.coulomb_correction()); })
      .def_prop_ro("last_sample", [](const Controller& self) -> std::optional<Sample> {
        Sample s;
        if (self.last_sample(s)) return s;
        return std::nullopt;
      });

  // ---- test probes
  c.def(
      "_allocations_during_steps",
      [](Controller& self, const std::vector<Sample>& samples, bool self_test) -> long {
        const AllocationCounter counter = allocation_counter();
        if (counter == nullptr) return -1;
        Report report;
        const long before = counter();
        for (const Sample& s : samples) {
          self.step(s);
          while (self.pop_report(report)) {
          }
        }
        if (self_test) {
          // The probe's own check: one allocation it must see.
          volatile double* probe = new double[16];
          probe[0] = 1.0;
          delete[] probe;
        }
        return counter() - before;
      },
      "controller"_a, "samples"_a, "self_test"_a = false,
      "Heap allocations counted by the preloaded test shim while stepping (-1: no shim).");
  c.def(
      "_allocations_during_requests",
      [](Controller& self, Mode mode, const Gains& gains, std::optional<TrajectorySpec> trajectory, bool feedforward,
         const Vec& q, const Vec& qd, int64_t received_ns) -> long {
        const AllocationCounter counter = allocation_counter();
        if (counter == nullptr) return -1;
        const TrajectorySpec spec = trajectory.value_or(TrajectorySpec{});
        const bool has_spec = trajectory.has_value();
        Request requests[5];
        requests[0].kind = RequestKind::SetTrajectory;
        requests[0].trajectory = spec;
        requests[1].kind = RequestKind::SetGains;
        requests[1].gains = gains;
        requests[2].kind = RequestKind::SetFeedforward;
        requests[2].feedforward_enabled = feedforward;
        requests[3].kind = RequestKind::SetFollowTarget;
        requests[3].follow_q = q;
        requests[3].follow_qd = qd;
        requests[3].follow_received_ns = received_ns;
        requests[4].kind = RequestKind::SetMode;
        requests[4].mode = mode;
        const long before = counter();
        for (int i = has_spec ? 0 : 1; i < 5; ++i) self.apply(requests[i]);
        return counter() - before;
      },
      "controller"_a, "mode"_a, "gains"_a, "trajectory"_a.none(), "feedforward"_a, "q"_a, "qd"_a, "received_ns"_a,
      "Heap allocations counted by the preloaded test shim in the setters (-1: no shim).");
  c.def(
      "_time_steps",
      [](Controller& self, const std::vector<Sample>& samples) {
        std::vector<int64_t> durations(samples.size());
        Report report;
        for (size_t k = 0; k < samples.size(); ++k) {
          const int64_t start = monotonic_ns();
          self.step(samples[k]);
          durations[k] = monotonic_ns() - start;
          while (self.pop_report(report)) {
          }
        }
        return durations;
      },
      "controller"_a, "samples"_a, "Wall time [ns] of each step() (reports drained outside the timing).");
}

}  // namespace arash::bind
