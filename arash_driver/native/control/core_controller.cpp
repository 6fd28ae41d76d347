#include "control/core_controller.hpp"

#include <cstdio>
#include <cstring>

namespace arash::core {
namespace {

class ControllerAdapter final : public InCoreController {
 public:
  ControllerAdapter(const Model& model, const control::ControllerConfig& config, control::Mode mode,
                    const control::Gains& gains, bool feedforward, const control::TrajectorySpec* trajectory)
      : controller_(model, config, mode, gains, feedforward, trajectory), checker_(model) {}

  void step(const driver::Sample& sample, ControlOutput& out) override {
    control::Sample in;
    in.stamp_ns = sample.stamp_ns;
    in.tick_time_ns = sample.tick_time_ns;
    for (int i = 0; i < 3; ++i) {
      in.q[i] = sample.position[i];
      in.qd[i] = sample.velocity[i];
    }
    in.state = sample.op_state;
    const control::StepResult result = controller_.step(in);
    out.commanding = result.commanding;
    out.has_setpoint = result.has_setpoint;
    for (int i = 0; i < 3; ++i) {
      out.effort[i] = result.effort[i];
      out.setpoint_position[i] = result.setpoint.q[i];
      out.setpoint_velocity[i] = result.setpoint.qd[i];
      out.setpoint_acceleration[i] = result.setpoint.qdd[i];
    }
    out.segment = static_cast<uint8_t>(result.segment);
    out.mode = static_cast<uint8_t>(controller_.mode());
    out.coupled = result.segment == control::SegmentCode::Couple;
    out.authority = result.authority;
    out.peer_age = result.peer_age;
    for (int i = 0; i < 3; ++i) out.coupling_effort[i] = result.coupling_effort[i];
    out.peer_rejected = 0;
    for (uint64_t n : result.peer_rejected) out.peer_rejected += n;
  }

  bool apply(const Request& request, const driver::Sample* latest, char* message, size_t size) override {
    control::Request value;
    std::memcpy(&value, request.payload, sizeof value);
    const bool check_only = request.kind == RequestKind::ControllerCheck;
    if (!start_allowed(value, latest, check_only, message, size)) return false;
    if (check_only) {
      std::snprintf(message, size, "accepted");
      return true;
    }
    if (!controller_.apply(value)) {
      // (couple without a role and a bad authority were refused by start_allowed)
      std::snprintf(message, size, "%s",
                    value.kind == control::RequestKind::SetMode ? "no trajectory accepted: set one first"
                                                                : "request refused (non-finite value)");
      return false;
    }
    std::snprintf(message, size, "applied");
    return true;
  }

  void follow(const FollowRecord& target, int64_t received_ns) override {
    control::Vec q{target.position[0], target.position[1], target.position[2]};
    control::Vec qd{target.velocity[0], target.velocity[1], target.velocity[2]};
    controller_.set_follow_target(q, qd, received_ns);
  }

  void peer(const PeerState& state) override {
    control::Vec q{state.position[0], state.position[1], state.position[2]};
    control::Vec qd{state.velocity[0], state.velocity[1], state.velocity[2]};
    controller_.set_peer(q, qd, state.stamp_ns);
  }

  const char* peer_problem(const PeerState& state, int64_t reference_ns) const override {
    const control::Vec q{state.position[0], state.position[1], state.position[2]};
    const control::Vec qd{state.velocity[0], state.velocity[1], state.velocity[2]};
    const control::ControllerConfig& config = controller_.config();  // fixed after construction
    const control::PeerProblem problem = control::peer_problem(q, qd, state.stamp_ns, reference_ns,
                                                               config.velocity_limit, config.coupling.future_tolerance);
    return problem == control::PeerProblem::None ? nullptr : control::peer_problem_name(problem);
  }

  bool pop_report(driver::LogRecord& record) override {
    control::Report report;
    if (!controller_.pop_report(report)) return false;
    record.level = report.level == control::ReportLevel::Error  ? driver::Level::Error
                   : report.level == control::ReportLevel::Warn ? driver::Level::Warn
                                                                : driver::Level::Info;
    std::snprintf(record.key, sizeof record.key, "%s", report.key);
    std::snprintf(record.text, sizeof record.text, "%s", report.text);
    return true;
  }

 private:
  // Python's check_mode: a track start (mode track, or a new trajectory while tracking; a check
  // of a trajectory: as if tracking it) from the newest measurement while the console is
  // enabled must plan and pass the limit check.
  bool start_allowed(const control::Request& value, const driver::Sample* latest, bool check_only, char* message,
                     size_t size) {
    if (value.kind == control::RequestKind::SetMode && value.mode == control::Mode::Couple &&
        controller_.config().coupling.role == control::Role::None) {
      std::snprintf(message, size, "couple mode needs a coupling role (trainer or trainee): this console has none");
      return false;
    }
    if (value.kind == control::RequestKind::SetAuthority &&
        !(value.authority >= 0.0 && value.authority <= 1.0 && value.ramp_time <= 600.0)) {
      std::snprintf(message, size, "authority %g refused: it must be in [0, 1], with a ramp of 0..600 s (%g s asked)",
                    value.authority, value.ramp_time);
      return false;
    }
    const control::TrajectorySpec* trajectory = nullptr;
    if (value.kind == control::RequestKind::SetMode && value.mode == control::Mode::Track) {
      if (!controller_.has_trajectory()) {
        std::snprintf(message, size, "no trajectory accepted: set one first");
        return false;
      }
      trajectory = &controller_.trajectory();
    } else if (value.kind == control::RequestKind::SetTrajectory &&
               (check_only || controller_.mode() == control::Mode::Track)) {
      trajectory = &value.trajectory;
    }
    if (trajectory == nullptr || latest == nullptr || latest->op_state != OperatingState::Enabled) return true;
    control::Point state;
    for (int i = 0; i < 3; ++i) {
      state.q[i] = latest->position[i];
      state.qd[i] = latest->velocity[i];
      state.qdd[i] = 0.0;
    }
    if (control::plan_track(checker_, controller_.config(), *trajectory, state, plan_, error_, sizeof error_))
      return true;
    std::snprintf(message, size, "%s", error_);
    return false;
  }

  control::Controller controller_;
  Model checker_;  // scratch of the start checks (the controller's own model is its step's)
  control::Plan plan_;
  char error_[control::kErrorSize] = {};
};

}  // namespace

std::unique_ptr<InCoreController> make_in_core_controller(const Model& model, const control::ControllerConfig& config,
                                                          control::Mode mode, const control::Gains& gains,
                                                          bool feedforward, const control::TrajectorySpec* trajectory) {
  return std::make_unique<ControllerAdapter>(model, config, mode, gains, feedforward, trajectory);
}

}  // namespace arash::core
