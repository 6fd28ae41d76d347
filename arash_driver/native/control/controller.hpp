// The console's controller on the 1 kHz path: the port of arash_control.controller.ControllerCore
// .step and everything it calls (modes, bumpless cross-fades, enable fade, the start-up move
// planned from the measured state and checked against the limits, fallback, sample-gap
// restart, follow's rate-limited reference filter with stale -> hold, effort clipping), the
// laws of arash_control.laws (IDC eq. 13 with integral, Slotine-Li, joint-loss feed-forward).
//
// The Python ControllerCore stays as the oracle of the tests and as the non-real-time checker
// of whole trajectories (prepare_trajectory); this class is the one implementation that runs.
//
// Real-time rules: after construction nothing allocates and nothing throws (step() and every
// setter are noexcept and work in fixed-size members; a test counts allocations). Every
// configuration, request and result is a trivially copyable value, so it can travel through an
// SpscRing. Not thread-safe: one thread calls step() and the setters (the core applies queued
// requests between samples); reports are read with pop_report() (SPSC: another thread may).
#pragma once

#include <cstddef>
#include <cstdint>
#include <type_traits>

#include "control/model.hpp"
#include "control/trajectory.hpp"
#include "driver/operating_state.hpp"
#include "rt/ring.hpp"

namespace arash::control {

enum class Mode : uint8_t { Disabled, Gravity, Hold, Track, Follow, Couple };
// "disabled", "gravity", "hold", "track", "follow", "couple"
const char* mode_name(Mode mode);

enum class Law : uint8_t { Idc, SlotineLi };
const char* law_name(Law law);  // "idc", "slotine_li"

// One gain set of config/control.yaml (laws.<law>.gain_sets.<name>). IDC uses kp, kv; Slotine-Li
// kd, lambda; both ki and integral_limit (|z| bound) [SI units of control.yaml].
struct Gains {
  Law law = Law::Idc;
  char gain_set[kNameSize] = {};
  Vec kp{}, kv{}, kd{}, lambda{}, ki{}, integral_limit{};
};

// viscous * qd + coulomb * tanh(qd / velocity_epsilon) + elasticity * q, already scaled by the
// config's factors (Python's JointLossFeedForward).
struct LossFeedForward {
  Vec viscous{}, coulomb{}, elasticity{};
  Vec velocity_epsilon{1.0, 1.0, 1.0};
};
Vec loss_effort(const LossFeedForward& losses, const Vec& q, const Vec& qd);

// The Coulomb level learned at reversals of the desired velocity (Python's CoulombAdaptation,
// friction_feedforward.coulomb_adaptation of control.yaml): in hold, track and follow, with the
// feed-forward on, on the joints with Fc > 0 (track_feedforward) and Ki > 0. `window` s after a
// reversal the integral's change is read as 2 x the Coulomb mismatch; `gain` of it moves from
// the integral into the feed-forward's Fc (bumpless), within +-limit x Fc.
struct CoulombAdaptationConfig {
  bool enabled = false;
  double window = 0.5;      // s
  double gain = 1.0;        // in (0, 2)
  double limit = 0.5;       // fraction of Fc
  double slope_span = 0.1;  // s at the window's end: the integral's trend, taken back to the reversal
  double sign_speed = 3.0;  // |qd_d| >= sign_speed * velocity_epsilon is a sign
};

// Dual-user training (config/training.yaml `coupling`): which console this is, and the coupling
// toward the peer console's latest measured state (docs/training.md):
//   tau = g(q) + (1 - w) Fv qd + Ke q
//         + w * clip(K (r - q) + B (rd - qd) + Fv qd_peer + Fc tanh(qd_peer / eps), +-force_limit)
//   r: the anchor, the peer's q reached at no more than catch_up_speed (rd: its velocity,
//   the peer's qd once caught up)
//   w = 1 - a on the trainer, a on the trainee. Everything the peer's state drives is inside the
//   clip: whatever a peer says, it moves this console's effort by at most w * force_limit.
enum class Role : uint8_t { None, Trainer, Trainee };
const char* role_name(Role role);  // "none", "trainer", "trainee"

struct CouplingConfig {
  Role role = Role::None;      // None: couple mode is refused
  Vec stiffness{};             // K [N m/rad, N m/rad, N/m]
  Vec damping{};               // B [N m s/rad, N m s/rad, N s/m]
  Vec force_limit{};           // |K e + B e_dot| bound [N m, N m, N]
  Vec catch_up_speed{};        // the anchor's speed limit toward the peer [rad/s, rad/s, m/s]
  double peer_timeout = 0.02;  // s of sample time: an older peer state drops the coupling term
  // s: a peer state stamped more than this after the sample it is aged against is from the
  // future (peer_problem): not a state of a console, rejected
  double future_tolerance = 0.005;
  double authority = 1.0;       // a at construction
  double ramp_time = 1.0;       // s: default ramp of an authority change
  LossFeedForward feedforward;  // viscous on (1 - w) qd and w qd_peer, elasticity on q, Coulomb on qd_peer x w
};

// A stamp from the future: stamp_ns lies more than `tolerance` s after reference_ns (any two
// int64 stamps, without overflow). Wherever a stamp ages something (the peer's age, the
// controller loop's newest stamp) such a stamp is invalid: it would look fresh for as long as
// it stays ahead. NaN tolerance: never.
bool stamp_from_future(int64_t stamp_ns, int64_t reference_ns, double tolerance) noexcept;
// (stamp_ns - reference_ns) in seconds, exact for any two int64 stamps (for messages).
double stamp_difference_s(int64_t stamp_ns, int64_t reference_ns) noexcept;

// Why a peer console's state is not one a console can be in (docs/training.md, "the peer"):
// a non-finite entry, a speed beyond the console's rated velocity_limit on some joint (the
// driver's speed guard turns a console off there), or a stamp more than future_tolerance after
// the reference (the sample it is aged against): a future stamp would keep a silent peer fresh.
enum class PeerProblem : uint8_t { None = 0, NonFinite, Speed, Future, Count };
constexpr int kPeerProblems = static_cast<int>(PeerProblem::Count);
const char* peer_problem_name(PeerProblem problem);  // "none", "non_finite", "speed", "future"
// The one rule, used by the controller (aged against its sample) and by the driver's DDS thread
// before the mailbox (aged against the wall clock: an invalid state never replaces a valid one).
PeerProblem peer_problem(const Vec& q, const Vec& qd, int64_t stamp_ns, int64_t reference_ns, const Vec& velocity_limit,
                         double future_tolerance) noexcept;

// Everything ControllerSettings (control.yaml), ConsoleConfig (console.yaml) and the model's
// workspace (mechanism.yaml) give the step. Derived values (follow speed, clamped targets, the
// move's speed limit, the checked effort limit) are computed from these as Python does.
struct ControllerConfig {
  Vec effort_limit{};    // rated |effort| [N m, N m, N]: every command is clipped to it
  Vec velocity_limit{};  // rated |qd| [rad/s, rad/s, m/s]
  Vec lower{}, upper{};  // workspace [rad, rad, m]
  // Added to every measured q (own and peer) before use: half an encoder count where the
  // encoder truncates toward -inf (console.md), so that q is the centre of the count.
  Vec position_offset{};
  double crossfade_time = 0.2;      // s
  double enable_fade_time = 0.01;   // s
  Mode fallback_mode = Mode::Hold;  // where a refused start goes (disabled, gravity or hold)
  double max_sample_gap = 0.1;      // s of the samples' clock
  double move_velocity_fraction = 0.25;
  Vec move_acceleration{};
  double move_min_duration = 1.0;
  Vec hold_deceleration{};
  double hold_min_duration = 0.2;
  double follow_timeout = 0.05;
  double follow_frequency = 10.0;  // Hz
  double follow_velocity_fraction = 0.5;
  Vec follow_acceleration{};
  Vec follow_margin{};
  double check_effort_fraction = 0.8;   // start-up move check: of effort_limit
  LossFeedForward full_losses;          // the identified losses (move check)
  LossFeedForward track_feedforward;    // on the desired state (hold, track, follow)
  LossFeedForward gravity_feedforward;  // on the measured state (gravity mode)
  CoulombAdaptationConfig coulomb_adaptation;
  CouplingConfig coupling;
};

// One measurement (Python's Sample): tick_time_ns drives the trajectory clock (the driver's
// tick-counted time; pass stamp_ns where there is none).
struct Sample {
  int64_t stamp_ns = 0;
  int64_t tick_time_ns = 0;
  Vec q{}, qd{};
  OperatingState state = OperatingState::Disabled;
};

struct StepResult {
  bool commanding = false;  // effort valid (Python: step() returned an effort, not None)
  Vec effort{};             // clipped [N m, N m, N]
  bool has_setpoint = false;
  Point setpoint;  // desired state of the sample (Python's ControllerCore.setpoint)
  SegmentCode segment = SegmentCode::None;
  char segment_name[kNameSize] = {};  // Python's ControllerCore.segment after the step
  // Couple mode: the authority in force and the weighted coupling effort in `effort` (all the
  // peer's state drives, zero in other modes); peer_age: sample time since the peer state used
  // [s] (-1: none); peer_rejected: peer states refused so far (peer_problem), by reason.
  double authority = 1.0;
  Vec coupling_effort{};
  double peer_age = -1.0;
  uint64_t peer_rejected[kPeerProblems] = {};
};

enum class ReportLevel : uint8_t { Info, Warn, Error };
const char* report_level_name(ReportLevel level);  // "info", "warn", "error"

constexpr size_t kReportKeySize = 24;
constexpr size_t kReportTextSize = 241;  // 240 characters; a longer text ends in "..."
// What Python's report(level, key, text) callback gets; `key` groups repeats (throttling).
struct Report {
  ReportLevel level = ReportLevel::Info;
  char key[kReportKeySize] = {};
  char text[kReportTextSize] = {};
};

// One request for the controller, as one value (a request ring carries these; the core applies
// them between samples with Controller::apply). Only the fields of `kind` are read.
enum class RequestKind : uint8_t {
  SetMode,
  SetGains,
  SetTrajectory,
  SetFeedforward,
  SetFollowTarget,
  Stop,
  SetAuthority
};
constexpr size_t kReasonSize = 64;
struct Request {
  RequestKind kind = RequestKind::Stop;
  Mode mode = Mode::Disabled;        // SetMode
  Gains gains;                       // SetGains
  TrajectorySpec trajectory;         // SetTrajectory
  bool feedforward_enabled = false;  // SetFeedforward
  Vec follow_q{}, follow_qd{};       // SetFollowTarget
  int64_t follow_received_ns = 0;
  char reason[kReasonSize] = {};  // Stop
  double authority = 1.0;         // SetAuthority: target in [0, 1]
  double ramp_time = -1.0;        // SetAuthority: s (< 0: the configured ramp_time)
};

constexpr size_t kStatusSize = 128;
constexpr size_t kErrorSize = 1024;  // refusal reasons (a report keeps its first 240 characters)

static_assert(std::is_trivially_copyable<Gains>::value, "requests travel through SpscRing");
static_assert(std::is_trivially_copyable<LossFeedForward>::value, "requests travel through SpscRing");
static_assert(std::is_trivially_copyable<TrajectorySpec>::value, "requests travel through SpscRing");
static_assert(std::is_trivially_copyable<ControllerConfig>::value, "requests travel through SpscRing");
static_assert(std::is_trivially_copyable<Sample>::value, "samples travel through SpscRing");
static_assert(std::is_trivially_copyable<StepResult>::value, "results travel through SpscRing");
static_assert(std::is_trivially_copyable<Report>::value, "reports travel through SpscRing");
static_assert(std::is_trivially_copyable<Request>::value, "requests travel through SpscRing");

// Python's ControllerCore._plan_track: the start-up move from `state` to the trajectory's start
// state (quintic, config.move_*), checked as Python's check_trajectory checks it (25 samples or
// 26: positions in the workspace, speed within velocity_limit, inverse dynamics + full losses
// within check_effort_fraction * effort_limit), then the trajectory, then (if it ends) stop and
// hold. False with Python's TrajectoryRefused text in `error`. No allocation; `model` is used as
// scratch (give a non-real-time caller its own copy).
bool plan_track(Model& model, const ControllerConfig& config, const TrajectorySpec& trajectory, const Point& state,
                Plan& plan, char* error, size_t error_size) noexcept;

class Controller {
 public:
  // Cross-fades that may be in progress at once: each mode/law/trajectory/feed-forward change
  // during a fade nests one more (Python nests without bound; past this depth the oldest fade
  // is ended early, reported as "blend_depth").
  static constexpr int kMaxBlendDepth = 16;
  static constexpr size_t kReportCapacity = 64;  // reports waiting for pop_report (power of two)

  // Copies the model (its buffers become this controller's). `trajectory` may be null (none
  // accepted: track is refused until set_trajectory). Allocates; may throw std::bad_alloc.
  Controller(const Model& model, const ControllerConfig& config, Mode mode, const Gains& gains,
             bool feedforward_enabled, const TrajectorySpec* trajectory);
  Controller(const Controller&) = delete;
  Controller& operator=(const Controller&) = delete;

  // Requests (applied at the next sample, bumpless), as ControllerCore's setters after their
  // checks: set_mode is false (and changes nothing) only for track with no trajectory set;
  // set_follow_target is false (ignored) for a non-finite target.
  bool set_mode(Mode mode) noexcept;
  void set_gains(const Gains& gains) noexcept;
  void set_trajectory(const TrajectorySpec& trajectory) noexcept;
  void set_feedforward(bool enabled) noexcept;
  bool set_follow_target(const Vec& q, const Vec& qd, int64_t received_ns) noexcept;
  // The peer console's latest measured state, stamped with its sample time (the same clock as
  // Sample::stamp_ns). It is checked (peer_problem) at the next step, against that sample's
  // stamp: an invalid one is counted, reported (at most once per second of sample time with
  // the count) and dropped, and the valid peer state kept before it stays in use. False (and
  // counted) at once for a non-finite state or one beyond the rated speed.
  bool set_peer(const Vec& q, const Vec& qd, int64_t peer_stamp_ns) noexcept;
  const uint64_t* peer_rejected() const noexcept { return peer_rejected_; }
  // A linear ramp of the authority from its value now to `target` over `ramp_time` s (< 0: the
  // configured one; 0: a step). False, changing nothing, for a target outside [0, 1] or a
  // non-finite or too long ramp (> 600 s).
  bool set_authority(double target, double ramp_time) noexcept;
  // Stop commanding now; restart from the state at the next good sample.
  void stop(const char* reason) noexcept;
  // The setter `request.kind` names; false where that setter is false.
  bool apply(const Request& request) noexcept;

  // One control cycle (Python's ControllerCore.step).
  StepResult step(const Sample& sample) noexcept;

  // Oldest waiting report; false when none.
  bool pop_report(Report& report) noexcept { return reports_.pop(report); }
  uint64_t reports_dropped() const noexcept { return reports_.dropped(); }

  Mode mode() const noexcept { return mode_; }
  const Gains& gains() const noexcept { return gains_; }
  bool feedforward_enabled() const noexcept { return feedforward_enabled_; }
  bool has_trajectory() const noexcept { return has_trajectory_; }
  const TrajectorySpec& trajectory() const noexcept { return trajectory_; }
  const ControllerConfig& config() const noexcept { return config_; }
  bool commanding() const noexcept { return commanding_; }
  const char* status() const noexcept { return status_; }
  bool has_setpoint() const noexcept { return has_setpoint_; }
  const Point& setpoint() const noexcept { return setpoint_; }
  SegmentCode segment() const noexcept { return segment_; }
  const char* segment_name() const noexcept { return segment_name_; }
  uint64_t saturations() const noexcept { return saturations_; }
  double authority() const noexcept { return authority_; }
  double authority_target() const noexcept { return authority_target_; }
  // The last sample step() used (finite, newer than the one before); false before any.
  bool last_sample(Sample& sample) const noexcept;
  int blend_depth() const noexcept { return has_active_ ? levels_ : 0; }
  // The learned Coulomb correction [N m, N m, N] added to the track feed-forward's Fc.
  const Vec& coulomb_correction() const noexcept { return coulomb_correction_; }

 private:
  enum class ActivityKind : uint8_t { Gravity, Planned, Follow, Couple };
  // One running mode: its reference, its law and its integral state (Python's _Activity).
  struct Activity {
    ActivityKind kind = ActivityKind::Gravity;
    Gains gains;  // the law is bound at entry (the feed-forward is read at each cycle)
    Vec integral{};
    // Coulomb adaptation per joint: the desired velocity's last sign (0: none yet) and the
    // integral's effort at that sample; the window after a reversal (open, start, that effort).
    Vec reversal_sign{}, reversal_effort{};
    bool window_open[3] = {false, false, false};
    Vec window_start{}, window_effort{};
    bool slope_open[3] = {false, false, false};  // the window's last slope_span s: its start
    Vec slope_start{}, slope_effort{};
    bool has_setpoint = false;
    Point setpoint;
    SegmentCode segment = SegmentCode::None;
    double t0 = 0.0;
    Plan plan;  // Planned
    // Follow: the reference filter state, and the hold it plays while the stream is stale.
    Vec r{}, rd{};
    double last_t = 0.0;
    bool holding = false;
    StopAndHold hold;
    double hold_t0 = 0.0;
  };
  // A fade into `activity` (slot index; absent = fade to zero) from everything below it.
  struct BlendLevel {
    bool present = false;
    double t0 = 0.0;
    double duration = 0.0;
  };

  void report(ReportLevel level, const char* key, const char* text) noexcept;
  void set_status(const char* text) noexcept;
  void restart() noexcept { restart_ = true; }
  // Python's _enter: the activity for `mode` from the sample into `out`; false for disabled.
  // A refused track start reports and enters the fallback mode instead (mode_ changes).
  bool enter(Mode mode, const Sample& sample, double t, Activity& out) noexcept;
  void push_blend(const Activity* entering, double t, double duration) noexcept;
  Vec activity_effort(Activity& activity, double t, double dt, const Sample& sample) noexcept;
  Point reference(Activity& activity, double t, const Sample& sample) noexcept;
  Point follow_reference(Activity& activity, double t, const Sample& sample) noexcept;
  Vec couple_effort(Activity& activity, double dt, const Sample& sample) noexcept;
  void adapt_coulomb(Activity& activity, double t, const Point& ref) noexcept;
  double learn_coulomb(int joint, double sign, double integral_change) noexcept;
  // The pending peer state against this sample: adopted, or rejected (counted, reported).
  void take_pending_peer(const Sample& sample) noexcept;
  void reject_peer(PeerProblem problem, const Vec& q, const Vec& qd, int64_t stamp_ns, int64_t reference_ns) noexcept;
  void advance_authority(double dt) noexcept;

  Model model_;
  ControllerConfig config_;
  // M, C, g at the measured state, once per cycle (Python: one dynamics_terms call).
  Mat3 mass_ = Mat3::Zero();
  Mat3 coriolis_ = Mat3::Zero();
  Vec3 gravity_eigen_ = Vec3::Zero();
  Vec gravity_{};
  // Derived as ControllerCore.__init__ derives them.
  double follow_omega_ = 0.0;
  Vec follow_speed_{}, follow_lower_{}, follow_upper_{};
  // Coulomb adaptation: the learned correction, its bound, the joints that learn.
  Vec coulomb_correction_{};
  Vec coulomb_limit_{};
  bool adapts_[3] = {false, false, false};
  bool any_adapts_ = false;

  Mode mode_;
  Gains gains_;
  bool feedforward_enabled_;
  bool has_trajectory_ = false;
  TrajectorySpec trajectory_;
  bool has_follow_target_ = false;
  Vec follow_q_{}, follow_qd_{};
  int64_t follow_received_ns_ = 0;
  // Couple mode: the peer's state, the authority ramp, the stale-peer report latch.
  bool has_peer_ = false;
  Vec peer_q_{}, peer_qd_{};
  int64_t peer_stamp_ns_ = 0;
  bool has_pending_peer_ = false;  // set_peer's, checked against the next sample
  Vec pending_q_{}, pending_qd_{};
  int64_t pending_stamp_ns_ = 0;
  uint64_t peer_rejected_[kPeerProblems] = {};
  bool has_peer_report_ = false;  // the rejection report's throttle (sample time)
  int64_t peer_report_ns_ = 0;
  uint64_t peer_unreported_ = 0;
  double authority_ = 1.0, authority_target_ = 1.0, authority_rate_ = 0.0;  // rate: per s
  bool peer_stale_reported_ = false;
  Vec coupling_effort_{};
  double peer_age_ = -1.0;

  // The active chain: slots_[0] is the base (absent: fading in from zero), slots_[k] the
  // activity level k fades into (levels_[k].present false: fading to zero). Python's nested
  // _Blend(_Blend(base, new_1), new_2)...
  bool has_active_ = false;
  bool base_present_ = false;
  int levels_ = 0;
  Activity slots_[kMaxBlendDepth + 1];
  BlendLevel blends_[kMaxBlendDepth + 1];
  Activity entering_;  // scratch for the activity being entered
  Vec level_efforts_[kMaxBlendDepth + 1];

  bool restart_ = true;
  bool has_last_stamp_ = false;
  int64_t last_stamp_ = 0;
  bool has_epoch_ = false;
  int64_t epoch_ = 0;
  bool has_last_clock_ = false;
  int64_t last_clock_ = 0;
  bool has_last_sample_ = false;
  Sample last_sample_;

  bool commanding_ = false;
  bool has_setpoint_ = false;
  Point setpoint_;
  SegmentCode segment_ = SegmentCode::None;
  char segment_name_[kNameSize] = {};
  char status_[kStatusSize] = {};
  uint64_t saturations_ = 0;
  char error_[kErrorSize] = {};  // scratch for refusal reasons

  SpscRing<Report> reports_;
};

}  // namespace arash::control
