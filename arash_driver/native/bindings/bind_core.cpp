// Binding of the driver logic (for tests: the same decisions, called step by step) and of the
// real-time core (for the driver and console nodes).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/unique_ptr.h>
#include <nanobind/stl/vector.h>

#include <array>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "bindings/bindings.hpp"
#include "control/core_controller.hpp"
#include "control/eye_render.hpp"
#include "control/model.hpp"
#include "driver/core.hpp"
#include "driver/driver.hpp"
#include "protocol/cdr.hpp"
#include "rt/text.hpp"
#include "rt/wakeup_probe.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace arash::bind {
namespace {

using driver::DriverConfig;
using driver::DriverLogic;
using Vec = std::array<double, 3>;

Vec get3(const double* values) { return {values[0], values[1], values[2]}; }
void set3(double* out, const Vec& values) {
  for (int i = 0; i < 3; ++i) out[i] = values[i];
}

core::PeerState peer_state(int64_t stamp_ns, const Vec& position, const Vec& velocity) {
  core::PeerState state;
  state.stamp_ns = stamp_ns;
  set3(state.position, position);
  set3(state.velocity, velocity);
  return state;
}

#define VEC3_FIELD(cls, name) \
  def_prop_rw(#name, [](const cls& c) { return get3(c.name); }, [](cls& c, const Vec& v) { set3(c.name, v); })

nb::bytes to_bytes(const void* data, size_t size) { return nb::bytes(static_cast<const char*>(data), size); }

nb::dict stats_dict(const driver::Stats& s) {
  nb::dict d;
  d["datagrams"] = s.datagrams.get();
  d["states"] = s.states.get();
  d["lost"] = s.lost.get();
  d["duplicated"] = s.duplicated.get();
  d["reordered"] = s.reordered.get();
  d["resyncs"] = s.resyncs.get();
  d["foreign"] = s.foreign.get();
  d["board_rx_errors"] = s.board_rx_errors.get();
  d["seq_jumps"] = s.seq_jumps.get();
  nb::dict invalid;
  for (int r = 1; r < protocol::kReasonCount; ++r)
    if (s.invalid[r].get()) invalid[protocol::reason_name(static_cast<protocol::Reason>(r))] = s.invalid[r].get();
  if (s.invalid_seq0.get()) invalid["seq0"] = s.invalid_seq0.get();
  d["invalid"] = invalid;
  d["watchdog_trips"] = s.watchdog_trips.get();
  d["estop_presses"] = s.estop_presses.get();
  d["encoder_faults"] = s.encoder_faults.get();
  nb::dict sent;
  for (int k = 1; k < driver::kCommandKinds; ++k)
    if (s.commands_sent[k].get())
      sent[driver::command_kind_name(static_cast<driver::CommandKind>(k))] = s.commands_sent[k].get();
  d["commands_sent"] = sent;
  nb::dict dropped;
  for (int k = 0; k < driver::kDropReasons; ++k)
    if (s.commands_dropped[k].get())
      dropped[driver::drop_name(static_cast<driver::Drop>(k))] = s.commands_dropped[k].get();
  d["commands_dropped"] = dropped;
  d["send_errors"] = s.send_errors.get();
  d["poll_errors"] = s.poll_errors.get();
  d["recv_errors"] = s.recv_errors.get();
  d["eventfd_errors"] = s.eventfd_errors.get();
  nb::list clamped, guard, cap;
  for (int i = 0; i < 3; ++i) {
    clamped.append(s.effort_clamped[i].get());
    guard.append(s.joint_guard[i].get());
    cap.append(s.rated_cap[i].get());
  }
  d["effort_clamped"] = clamped;
  d["joint_guard"] = guard;
  d["rated_cap"] = cap;
  d["speed_guard_trips"] = s.speed_guard_trips.get();
  d["command_timeouts"] = s.command_timeouts.get();
  d["timeout_ticks"] = s.timeout_ticks.get();
  d["lockstep_timeouts"] = s.lockstep_timeouts.get();
  d["silence_disables"] = s.silence_disables.get();
  d["backlog_skipped"] = s.backlog_skipped.get();
  d["external_reused"] = s.external_reused.get();
  d["external_waits"] = s.external_waits.get();
  d["external_wait_timeouts"] = s.external_wait_timeouts.get();
  d["crtk_efforts"] = s.crtk_efforts.get();
  d["reclaims"] = s.reclaims.get();
  d["contention_backoffs"] = s.contention_backoffs.get();
  nb::dict faults;
  for (int k = 0; k < driver::kFaultReasons; ++k)
    if (s.faults[k].get()) faults[driver::fault_name(static_cast<driver::Fault>(k))] = s.faults[k].get();
  d["faults"] = faults;
  nb::dict freshness;
  for (int k = 0; k < driver::kFreshnessBins; ++k)
    if (s.freshness[k].get()) freshness[nb::int_(k)] = s.freshness[k].get();
  d["freshness"] = freshness;
  return d;
}

nb::tuple log_tuple(const driver::LogRecord& r) {
  static const char* kLevels[4] = {"debug", "info", "warn", "error"};
  return nb::make_tuple(kLevels[static_cast<int>(r.level) & 3], utf8_str(r.key), utf8_str(r.text));
}

// A Python copy of one driver::Sample (tests of the logic).
nb::dict sample_dict(const driver::Sample& s) {
  nb::dict d;
  d["seq"] = s.seq;
  d["stamp_ns"] = s.stamp_ns;
  d["tick_us"] = s.tick_us;
  d["tick_time_ns"] = s.tick_time_ns;
  d["receive_ns"] = s.receive_ns;
  d["position"] = get3(s.position);
  d["velocity"] = get3(s.velocity);
  d["effort"] = get3(s.effort);
  d["freshness"] = s.freshness;
  d["operating_state"] = std::string(operating_state_name(s.op_state));
  d["status"] = s.status;
  d["buttons"] = s.buttons;
  return d;
}

nb::dict outgoing_dict(const driver::Outgoing& o) {
  nb::dict d;
  d["data"] = to_bytes(o.bytes, sizeof o.bytes);
  d["kind"] = std::string(driver::command_kind_name(o.kind));
  d["seq"] = o.command.seq;
  d["state_seq"] = o.command.state_seq;
  d["dac"] = nb::make_tuple(o.command.dac[0], o.command.dac[1], o.command.dac[2]);
  d["flags"] = o.command.flags;
  d["effort"] = get3(o.effort);
  return d;
}

std::pair<const uint8_t*, size_t> view(const nb::bytes& data) {
  return {reinterpret_cast<const uint8_t*>(data.c_str()), data.size()};
}

// A batch of sample records taken from the core, with numpy views for Python.
struct SampleBatch {
  std::vector<core::SampleRecord> records;
};

template <typename T, typename F>
nb::ndarray<nb::numpy, T> column(const SampleBatch& batch, F get) {
  const size_t n = batch.records.size();
  T* data = new T[n];
  for (size_t i = 0; i < n; ++i) data[i] = get(batch.records[i]);
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return nb::ndarray<nb::numpy, T>(data, {n}, owner);
}

template <typename F>
nb::ndarray<nb::numpy, double> column3(const SampleBatch& batch, F get) {
  const size_t n = batch.records.size();
  double* data = new double[n * 3];
  for (size_t i = 0; i < n; ++i) {
    const double* values = get(batch.records[i]);
    for (int a = 0; a < 3; ++a) data[3 * i + static_cast<size_t>(a)] = values[a];
  }
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  return nb::ndarray<nb::numpy, double>(data, {n, 3}, owner);
}

}  // namespace

void core(nb::module_& m) {
  nb::class_<DriverConfig>(m, "DriverConfig", "Settings of the driver logic (SI units; see config/driver.yaml).")
      .def(nb::init<>())
      .def_prop_rw(
          "counts_per_motor_rev", [](const DriverConfig& c) { return get3(c.calibration.counts_per_motor_rev); },
          [](DriverConfig& c, const Vec& v) { set3(c.calibration.counts_per_motor_rev, v); })
      .def_prop_rw(
          "joint_per_motor_rev", [](const DriverConfig& c) { return get3(c.calibration.joint_per_motor_rev); },
          [](DriverConfig& c, const Vec& v) { set3(c.calibration.joint_per_motor_rev, v); })
      .def_prop_rw(
          "torque_constant", [](const DriverConfig& c) { return get3(c.calibration.torque_constant); },
          [](DriverConfig& c, const Vec& v) { set3(c.calibration.torque_constant, v); })
      .def_prop_rw(
          "full_scale_current", [](const DriverConfig& c) { return get3(c.calibration.full_scale_current); },
          [](DriverConfig& c, const Vec& v) { set3(c.calibration.full_scale_current, v); })
      .def_prop_rw(
          "dac_full_scale_code", [](const DriverConfig& c) { return c.calibration.dac_full_scale_code; },
          [](DriverConfig& c, int32_t v) { c.calibration.dac_full_scale_code = v; })
      .def_prop_rw(
          "rated_dac_limit",
          [](const DriverConfig& c) {
            return std::make_tuple(c.rated_dac_limit[0], c.rated_dac_limit[1], c.rated_dac_limit[2]);
          },
          [](DriverConfig& c, std::tuple<int32_t, int32_t, int32_t> v) {
            c.rated_dac_limit[0] = std::get<0>(v);
            c.rated_dac_limit[1] = std::get<1>(v);
            c.rated_dac_limit[2] = std::get<2>(v);
          })
      .VEC3_FIELD(DriverConfig, effort_limit)
      .VEC3_FIELD(DriverConfig, velocity_limit)
      .VEC3_FIELD(DriverConfig, joint_lower)
      .VEC3_FIELD(DriverConfig, joint_upper)
      .VEC3_FIELD(DriverConfig, guard_margin)
      .VEC3_FIELD(DriverConfig, velocity_filter_frequency)
      .def_rw("period", &DriverConfig::period)
      .def_rw("command_timeout", &DriverConfig::command_timeout)
      .def_rw("max_command_age", &DriverConfig::max_command_age)
      .def_rw("link_timeout", &DriverConfig::link_timeout)
      .def_rw("keepalive_period", &DriverConfig::keepalive_period)
      .def_rw("enable_timeout", &DriverConfig::enable_timeout)
      .def_rw("silence_disable", &DriverConfig::silence_disable)
      .def_rw("contention_window", &DriverConfig::contention_window)
      .def_rw("reclaim_after", &DriverConfig::reclaim_after)
      .def_rw("contention_backoff", &DriverConfig::contention_backoff)
      .def_rw("lockstep", &DriverConfig::lockstep)
      .def_rw("external_wait", &DriverConfig::external_wait)
      .def_rw("crtk_command_timeout", &DriverConfig::crtk_command_timeout)
      .def_rw("crtk_stamp_window", &DriverConfig::crtk_stamp_window)
      .def_rw("velocity_filter_damping", &DriverConfig::velocity_filter_damping)
      .def_rw("clock_window", &DriverConfig::clock_window)
      .def_rw("stamp_history", &DriverConfig::stamp_history)
      .def_rw("log_throttle", &DriverConfig::log_throttle)
      .def_prop_rw(
          "board_name", [](const DriverConfig& c) { return utf8_str(c.board_name); },
          [](DriverConfig& c, const std::string& v) {
            text::copy_truncated(c.board_name, sizeof c.board_name, v.c_str());
          });

  nb::class_<driver::VelocityFilter>(m, "VelocityFilter", "The driver's velocity observer (alpha-beta, 3 axes).")
      .def(
          "__init__",
          [](driver::VelocityFilter* self, const Vec& frequency, double damping, double period) {
            new (self) driver::VelocityFilter(frequency.data(), damping, period);
          },
          "frequency_hz"_a, "damping"_a, "nominal_period"_a)
      .def(
          "gains",
          [](const driver::VelocityFilter& self, int axis, double dt) {
            double alpha, beta;
            self.gains(axis, dt, alpha, beta);
            return std::make_pair(alpha, beta);
          },
          "axis"_a, "dt"_a)
      .def("reset", &driver::VelocityFilter::reset)
      .def_prop_ro("initialised", &driver::VelocityFilter::initialised)
      .def(
          "update",
          [](driver::VelocityFilter& self, const Vec& position, double dt) {
            double velocity[3];
            self.update(position.data(), dt, velocity);
            return get3(velocity);
          },
          "position"_a, "dt"_a);

  nb::class_<DriverLogic>(m, "DriverLogic",
                          "The driver's decisions without sockets or clock (times passed in): for tests.")
      .def(nb::init<const DriverConfig&>(), "config"_a)
      .def("set_active", &DriverLogic::set_active, "active"_a, "mono_ns"_a)
      .def(
          "on_datagram",
          [](DriverLogic& self, const nb::bytes& data, bool from_board, int64_t receive_ns, int64_t mono_ns,
             const std::string& source) -> nb::object {
            auto [ptr, size] = view(data);
            driver::Sample sample;
            if (!self.on_datagram(ptr, size, from_board, source.c_str(), receive_ns, mono_ns, sample))
              return nb::none();
            return sample_dict(sample);
          },
          "data"_a, "from_board"_a, "receive_ns"_a, "mono_ns"_a, "source"_a = "")
      .def(
          "offer_effort",
          [](DriverLogic& self, int64_t stamp_ns, const Vec& effort, const std::string& error, int64_t mono_ns,
             bool by_arrival) {
            self.offer_effort(stamp_ns, effort.data(), error.empty() ? nullptr : error.c_str(), mono_ns, by_arrival);
          },
          "stamp_ns"_a, "effort"_a, "error"_a, "mono_ns"_a, "by_arrival"_a = false)
      .def(
          "answer",
          [](DriverLogic& self, uint32_t seq, std::optional<Vec> in_core, bool lockstep_timeout,
             int64_t mono_ns) -> nb::object {
            if (!self.has_latest() || self.latest().seq != seq)
              throw nb::value_error("answer: seq is not the latest sample's");
            driver::Outgoing out;
            if (!self.answer(self.latest(), in_core ? in_core->data() : nullptr, lockstep_timeout, mono_ns, out))
              return nb::none();
            return outgoing_dict(out);
          },
          "seq"_a, "in_core_effort"_a.none(), "lockstep_timeout"_a, "mono_ns"_a)
      .def("awaiting_external", &DriverLogic::awaiting_external, "seq"_a, "mono_ns"_a)
      .def(
          "housekeeping",
          [](DriverLogic& self, int64_t mono_ns) -> nb::object {
            driver::Outgoing out;
            if (!self.housekeeping(mono_ns, out)) return nb::none();
            return outgoing_dict(out);
          },
          "mono_ns"_a)
      .def(
          "stop_command",
          [](DriverLogic& self, int64_t mono_ns) -> nb::object {
            driver::Outgoing out;
            if (!self.stop_command(mono_ns, out)) return nb::none();
            return outgoing_dict(out);
          },
          "mono_ns"_a)
      .def(
          "request_enable",
          [](DriverLogic& self, int64_t now) {
            char message[240];
            const bool ok = self.request_enable(now, message, sizeof message);
            return nb::make_tuple(ok, utf8_str(message));
          },
          "mono_ns"_a)
      .def(
          "request_disable",
          [](DriverLogic& self, int64_t now) {
            char message[240];
            const bool ok = self.request_disable(now, message, sizeof message);
            return nb::make_tuple(ok, utf8_str(message));
          },
          "mono_ns"_a)
      .def(
          "request_reset_fault",
          [](DriverLogic& self, int64_t now) {
            char message[240];
            const bool ok = self.request_reset_fault(now, message, sizeof message);
            return nb::make_tuple(ok, utf8_str(message));
          },
          "mono_ns"_a)
      .def("link_up", &DriverLogic::link_up, "mono_ns"_a)
      .def_prop_ro("contended", &DriverLogic::contended)
      .def("take_state_change",
           [](DriverLogic& self) -> nb::object {
             OperatingState state;
             if (!self.take_state_change(state)) return nb::none();
             return nb::str(operating_state_name(state));
           })
      .def("drain_logs",
           [](DriverLogic& self) {
             nb::list out;
             driver::LogRecord record;
             while (self.pop_log(record)) out.append(log_tuple(record));
             return out;
           })
      .def("stats", [](const DriverLogic& self) { return stats_dict(self.stats()); })
      .def_prop_ro("operating_state",
                   [](const DriverLogic& self) { return std::string(operating_state_name(self.op_state())); })
      .def_prop_ro("fault_reason", [](const DriverLogic& self) { return utf8_str(self.fault_reason()); })
      .def_prop_ro("board_status", &DriverLogic::board_status)
      .def_prop_ro("active", &DriverLogic::active)
      .def_prop_ro("external_seq", &DriverLogic::external_seq)
      .def("effort_to_dac", [](const DriverLogic& self, int axis,
                               double effort) { return self.drive_train().effort_to_dac(axis, effort); })
      .def("effort_per_code",
           [](const DriverLogic& self, int axis) { return self.drive_train().effort_per_code(axis); });

  // ---------------------------------------------------------------- the real-time core
  nb::class_<core::CoreConfig>(m, "CoreConfig")
      .def(nb::init<>())
      .def_rw("driver", &core::CoreConfig::driver)
      .def_rw("board_host", &core::CoreConfig::board_host)
      .def_rw("board_port", &core::CoreConfig::board_port)
      .def_rw("local_host", &core::CoreConfig::local_host)
      .def_rw("local_port", &core::CoreConfig::local_port)
      .def_prop_rw(
          "priority", [](const core::CoreConfig& c) { return c.thread.priority; },
          [](core::CoreConfig& c, int v) { c.thread.priority = v; })
      .def_prop_rw(
          "cpu", [](const core::CoreConfig& c) { return c.thread.cpu; },
          [](core::CoreConfig& c, int v) { c.thread.cpu = v; })
      .def_prop_rw(
          "lock_memory", [](const core::CoreConfig& c) { return c.thread.lock_memory; },
          [](core::CoreConfig& c, bool v) { c.thread.lock_memory = v; })
      .def_rw("lockstep_wait", &core::CoreConfig::lockstep_wait)
      .def_rw("housekeeping_period", &core::CoreConfig::housekeeping_period)
      .def_rw("slow_answer_threshold", &core::CoreConfig::slow_answer_threshold)
      .def_rw("slow_answer_capacity", &core::CoreConfig::slow_answer_capacity);

  nb::class_<SampleBatch>(m, "SampleBatch", "Sample records taken from the core, as numpy columns.")
      .def("__len__", [](const SampleBatch& b) { return b.records.size(); })
      .def_prop_ro(
          "seq",
          [](const SampleBatch& b) {
            return column<uint32_t>(b, [](const core::SampleRecord& r) { return r.sample.seq; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "stamp_ns",
          [](const SampleBatch& b) {
            return column<int64_t>(b, [](const core::SampleRecord& r) { return r.sample.stamp_ns; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "tick_us",
          [](const SampleBatch& b) {
            return column<uint64_t>(b, [](const core::SampleRecord& r) { return r.sample.tick_us; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "tick_time_ns",
          [](const SampleBatch& b) {
            return column<int64_t>(b, [](const core::SampleRecord& r) { return r.sample.tick_time_ns; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "receive_ns",
          [](const SampleBatch& b) {
            return column<int64_t>(b, [](const core::SampleRecord& r) { return r.sample.receive_ns; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "wake_ns",
          [](const SampleBatch& b) {
            return column<int64_t>(b, [](const core::SampleRecord& r) { return r.wake_ns; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "sent_ns",
          [](const SampleBatch& b) {
            return column<int64_t>(b, [](const core::SampleRecord& r) { return r.sent_ns; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "freshness",
          [](const SampleBatch& b) {
            return column<int32_t>(b, [](const core::SampleRecord& r) { return r.sample.freshness; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "op_state",
          [](const SampleBatch& b) {
            return column<uint8_t>(b,
                                   [](const core::SampleRecord& r) { return static_cast<uint8_t>(r.sample.op_state); });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "status",
          [](const SampleBatch& b) {
            return column<uint16_t>(b, [](const core::SampleRecord& r) { return r.sample.status; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "buttons",
          [](const SampleBatch& b) {
            return column<uint8_t>(b, [](const core::SampleRecord& r) { return r.sample.buttons; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "command_kind",
          [](const SampleBatch& b) {
            return column<uint8_t>(b, [](const core::SampleRecord& r) { return static_cast<uint8_t>(r.command_kind); });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "command_state_seq",
          [](const SampleBatch& b) {
            return column<uint32_t>(b, [](const core::SampleRecord& r) { return r.command_state_seq; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "commanding",
          [](const SampleBatch& b) {
            return column<bool>(b, [](const core::SampleRecord& r) { return r.control.commanding; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "has_setpoint",
          [](const SampleBatch& b) {
            return column<bool>(b, [](const core::SampleRecord& r) { return r.control.has_setpoint; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "segment",
          [](const SampleBatch& b) {
            return column<uint8_t>(b, [](const core::SampleRecord& r) { return r.control.segment; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "mode",
          [](const SampleBatch& b) {
            return column<uint8_t>(b, [](const core::SampleRecord& r) { return r.control.mode; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "position",
          [](const SampleBatch& b) {
            return column3(b, [](const core::SampleRecord& r) { return r.sample.position; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "velocity",
          [](const SampleBatch& b) {
            return column3(b, [](const core::SampleRecord& r) { return r.sample.velocity; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "effort",
          [](const SampleBatch& b) { return column3(b, [](const core::SampleRecord& r) { return r.sample.effort; }); },
          nb::rv_policy::move)
      .def_prop_ro(
          "command_effort",
          [](const SampleBatch& b) { return column3(b, [](const core::SampleRecord& r) { return r.command_effort; }); },
          nb::rv_policy::move)
      .def_prop_ro(
          "requested_effort",
          [](const SampleBatch& b) { return column3(b, [](const core::SampleRecord& r) { return r.control.effort; }); },
          nb::rv_policy::move)
      .def_prop_ro(
          "setpoint_position",
          [](const SampleBatch& b) {
            return column3(b, [](const core::SampleRecord& r) { return r.control.setpoint_position; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "setpoint_velocity",
          [](const SampleBatch& b) {
            return column3(b, [](const core::SampleRecord& r) { return r.control.setpoint_velocity; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "setpoint_acceleration",
          [](const SampleBatch& b) {
            return column3(b, [](const core::SampleRecord& r) { return r.control.setpoint_acceleration; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "coupled",
          [](const SampleBatch& b) {
            return column<bool>(b, [](const core::SampleRecord& r) { return r.control.coupled; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "authority",
          [](const SampleBatch& b) {
            return column<double>(b, [](const core::SampleRecord& r) { return r.control.authority; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "coupling_effort",
          [](const SampleBatch& b) {
            return column3(b, [](const core::SampleRecord& r) { return r.control.coupling_effort; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "peer_age",
          [](const SampleBatch& b) {
            return column<double>(b, [](const core::SampleRecord& r) { return r.control.peer_age; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "peer_rejected",
          [](const SampleBatch& b) {
            return column<uint64_t>(b, [](const core::SampleRecord& r) { return r.control.peer_rejected; });
          },
          nb::rv_policy::move)
      // Pre-serialised sensor_msgs/JointState (CDR) for Publisher.publish(bytes) and bags.
      .def(
          "measured_js_cdr",
          [](const SampleBatch& b, const std::string& frame_id) {
            nb::list out;
            std::string buffer;
            for (const auto& r : b.records) {
              cdr::joint_state(buffer, r.sample.stamp_ns, frame_id.c_str(), r.sample.position, r.sample.velocity,
                               r.sample.effort);
              out.append(to_bytes(buffer.data(), buffer.size()));
            }
            return out;
          },
          "frame_id"_a = "")
      // servo_jf of the in-core controller (None where it did not command): the effort it asked for.
      .def("servo_jf_cdr",
           [](const SampleBatch& b) {
             nb::list out;
             std::string buffer;
             for (const auto& r : b.records) {
               if (!r.control.commanding) {
                 out.append(nb::none());
                 continue;
               }
               cdr::joint_state(buffer, r.sample.stamp_ns, "", nullptr, nullptr, r.control.effort);
               out.append(to_bytes(buffer.data(), buffer.size()));
             }
             return out;
           })
      // The virtual eye (zeros and False without a renderer): SI units, base frame, at the tip.
      .def_prop_ro(
          "eye_rendered",
          [](const SampleBatch& b) {
            return column<bool>(b, [](const core::SampleRecord& r) { return r.eye.rendered; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "eye_clipped",
          [](const SampleBatch& b) {
            return column<bool>(b, [](const core::SampleRecord& r) { return r.eye.clipped; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "tissue_force",
          [](const SampleBatch& b) {
            return column3(b, [](const core::SampleRecord& r) { return r.eye.tissue_force; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "rendered_force",
          [](const SampleBatch& b) {
            return column3(b, [](const core::SampleRecord& r) { return r.eye.rendered_force; });
          },
          nb::rv_policy::move)
      .def_prop_ro(
          "eye_effort",
          [](const SampleBatch& b) { return column3(b, [](const core::SampleRecord& r) { return r.eye.effort; }); },
          nb::rv_policy::move)
      // Pre-serialised geometry_msgs/WrenchStamped of the eye (None where it was not rendered):
      // `which` "tissue" (eye/tissue_wrench) or "rendered" (eye/rendered_wrench).
      .def(
          "eye_wrench_cdr",
          [](const SampleBatch& b, const std::string& which, const std::string& frame_id) {
            const bool tissue = which == "tissue";
            if (!tissue && which != "rendered") throw nb::value_error("which must be 'tissue' or 'rendered'");
            nb::list out;
            std::string buffer;
            for (const auto& r : b.records) {
              if (!r.eye.rendered) {
                out.append(nb::none());
                continue;
              }
              cdr::wrench_stamped(buffer, r.sample.stamp_ns, frame_id.c_str(),
                                  tissue ? r.eye.tissue_force : r.eye.rendered_force, nullptr);
              out.append(to_bytes(buffer.data(), buffer.size()));
            }
            return out;
          },
          "which"_a, "frame_id"_a = "base")
      .def("setpoint_js_cdr", [](const SampleBatch& b) {
        nb::list out;
        std::string buffer;
        for (const auto& r : b.records) {
          if (!(r.control.commanding && r.control.has_setpoint)) {
            out.append(nb::none());
            continue;
          }
          // coupled: the virtual instrument, and the coupling effort applied on this console
          cdr::joint_state(buffer, r.sample.stamp_ns, "", r.control.setpoint_position, r.control.setpoint_velocity,
                           r.control.coupled ? r.control.coupling_effort : nullptr);
          out.append(to_bytes(buffer.data(), buffer.size()));
        }
        return out;
      });

  m.def("external_wait_budget_ns", &driver::external_wait_budget_ns, "wait_ns"_a, "age_ns"_a,
        "How long the core may still wait for an external answer [ns]: wait less the STATE's age "
        "clamped to [0, wait] (a wall-clock step never stretches the wait).");

  m.def(
      "joint_state_cdr",
      [](int64_t stamp_ns, const std::string& frame_id, std::optional<Vec> position, std::optional<Vec> velocity,
         std::optional<Vec> effort) {
        std::string buffer;
        cdr::joint_state(buffer, stamp_ns, frame_id.c_str(), position ? position->data() : nullptr,
                         velocity ? velocity->data() : nullptr, effort ? effort->data() : nullptr);
        return to_bytes(buffer.data(), buffer.size());
      },
      "stamp_ns"_a, "frame_id"_a, "position"_a.none(), "velocity"_a.none(), "effort"_a.none());

  nb::enum_<core::RequestKind>(m, "RequestKind")
      .value("ENABLE", core::RequestKind::Enable)
      .value("DISABLE", core::RequestKind::Disable)
      .value("RESET_FAULT", core::RequestKind::ResetFault)
      .value("ACTIVATE", core::RequestKind::Activate)
      .value("DEACTIVATE", core::RequestKind::Deactivate)
      .value("STOP", core::RequestKind::Stop);

  nb::class_<core::PeerMailbox>(m, "PeerMailbox",
                                "The newest measured state of one console for the other's coupling (lock-free).")
      .def(nb::new_([]() { return std::make_shared<core::PeerMailbox>(); }))
      .def(
          "write",
          [](core::PeerMailbox& self, int64_t stamp_ns, const Vec& position, const Vec& velocity) {
            self.write(peer_state(stamp_ns, position, velocity));
          },
          "stamp_ns"_a, "position"_a, "velocity"_a)
      .def(
          "read",
          [](const core::PeerMailbox& self) -> std::optional<nb::tuple> {
            core::PeerState state;
            const uint64_t version = self.read(state);
            if (version == 0) return std::nullopt;
            return nb::make_tuple(version, state.stamp_ns, Vec{state.position[0], state.position[1], state.position[2]},
                                  Vec{state.velocity[0], state.velocity[1], state.velocity[2]});
          },
          "(version, stamp_ns, position, velocity) of the newest state; None before the first or while "
          "a write is in progress (never waits)")
      .def(
          "_write_open",
          [](core::PeerMailbox& self, int64_t stamp_ns, const Vec& position, const Vec& velocity) {
            self.write_open_for_test(peer_state(stamp_ns, position, velocity));
          },
          "stamp_ns"_a, "position"_a, "velocity"_a, "Test hook: a write left in progress.");

  nb::class_<core::Core>(m, "Core", "The console's real-time core: a thread that owns the 1 kHz path.")
      .def(nb::new_([](const core::CoreConfig& config) { return std::make_unique<core::Core>(config); }), "config"_a)
      // With the in-core controller (the combined arrangement): built from these values.
      .def(nb::new_([](const core::CoreConfig& config, const Model& model, const control::ControllerConfig& controller,
                       control::Mode mode, const control::Gains& gains, bool feedforward,
                       std::optional<control::TrajectorySpec> trajectory) {
             return std::make_unique<core::Core>(
                 config, core::make_in_core_controller(model, controller, mode, gains, feedforward,
                                                       trajectory ? &*trajectory : nullptr));
           }),
           "config"_a, "model"_a, "controller"_a, "mode"_a, "gains"_a, "feedforward"_a, "trajectory"_a.none())
      // A controller request (a control.Request value): applied, or only checked, between samples.
      .def("control", &control_request<core::Core>, "request"_a, "check_only"_a = false, "timeout_s"_a = 2.0)
      .def("add_sample_consumer", &core::Core::add_sample_consumer, "capacity"_a, "before_command"_a = false)
      .def("start", &core::Core::start)
      .def("stop", &core::Core::stop, nb::call_guard<nb::gil_scoped_release>())
      .def_prop_ro("running", &core::Core::running)
      .def_prop_ro("local_port", &core::Core::local_port)
      .def_prop_ro("has_controller", &core::Core::has_controller)
      .def(
          "set_renderer",
          [](core::Core& self, const Model& model, const control::EyeSettings& settings) {
            self.set_renderer(core::make_in_core_renderer(model, settings));
          },
          "model"_a, "settings"_a,
          "The virtual eye, before start(): rendered every answered STATE, its efforts added to the "
          "commanding controller's before the safety path (ValueError: settings it cannot render).")
      .def_prop_ro("has_renderer", &core::Core::has_renderer)
      .def("set_peer_mailboxes", &core::Core::set_peer_mailboxes, "out"_a.none(), "in_"_a.none(),
           "Dual-user training, before start(): write each sample's state into `out`, couple to `in_`.")
      .def("thread_setup_refusals", [](const core::Core& self) { return utf8_str(self.thread_setup_refusals()); })
      .def(
          "call",
          [](core::Core& self, core::RequestKind kind, const nb::bytes& payload, double timeout_s) {
            std::string copy(payload.c_str(), payload.size());
            core::Reply reply;
            {
              nb::gil_scoped_release release;
              reply = self.call(kind, reinterpret_cast<const uint8_t*>(copy.data()), copy.size(), timeout_s);
            }
            return nb::make_tuple(reply.ok, utf8_str(reply.message));
          },
          "kind"_a, "payload"_a = nb::bytes("", 0), "timeout_s"_a = 2.0)
      .def(
          "submit_effort",
          [](core::Core& self, int64_t stamp_ns, const Vec& effort, const std::string& error, bool by_arrival) {
            core::EffortRecord record;
            record.stamp_ns = stamp_ns;
            set3(record.effort, effort);
            std::snprintf(record.error, sizeof record.error, "%s", error.c_str());
            record.by_arrival = by_arrival;
            return self.submit_effort(record);
          },
          "stamp_ns"_a, "effort"_a, "error"_a = "", "by_arrival"_a = false,
          "An external effort into the core's ring; by_arrival: a CRTK effort (no names), taken by arrival.")
      .def(
          "submit_follow",
          [](core::Core& self, const Vec& position, const Vec& velocity) {
            core::FollowRecord record;
            set3(record.position, position);
            set3(record.velocity, velocity);
            return self.submit_follow(record);
          },
          "position"_a, "velocity"_a)
      .def(
          "take_samples",
          [](core::Core& self, int consumer, size_t max_count, double timeout_s) {
            auto batch = std::make_unique<SampleBatch>();
            batch->records.resize(max_count);
            size_t count;
            {
              nb::gil_scoped_release release;
              count = self.take_samples(consumer, batch->records.data(), max_count, timeout_s);
            }
            batch->records.resize(count);
            return batch;
          },
          "consumer"_a, "max_count"_a = 1024, "timeout_s"_a = 0.05)
      .def(
          "take_events",
          [](core::Core& self, size_t max_count, double timeout_s) {
            std::vector<core::EventRecord> records(max_count);
            size_t count;
            {
              nb::gil_scoped_release release;
              count = self.take_events(records.data(), max_count, timeout_s);
            }
            nb::list out;
            for (size_t i = 0; i < count; ++i) {
              const auto& r = records[i];
              if (r.kind == core::EventKind::StateChange) {
                out.append(nb::make_tuple("state", std::string(operating_state_name(r.op_state)), ""));
              } else {
                nb::tuple log = log_tuple(r.log);
                out.append(nb::make_tuple(r.kind == core::EventKind::Log ? "log" : "controller", log[0], log[2]));
              }
            }
            return out;
          },
          "max_count"_a = 256, "timeout_s"_a = 0.05)
      .def("samples_dropped", &core::Core::samples_dropped, "consumer"_a)
      .def_prop_ro("loop_allocations", &core::Core::loop_allocations,
                   "heap allocations of the loop thread after its set-up (test shim; -1 without it)")
      .def("events_dropped", &core::Core::events_dropped)
      .def("stats", [](const core::Core& self) { return stats_dict(self.stats()); })
      .def_prop_ro("operating_state",
                   [](const core::Core& self) { return std::string(operating_state_name(self.op_state())); })
      .def_prop_ro("board_status", &core::Core::board_status)
      .def_prop_ro("link_up", &core::Core::link_up)
      .def_prop_ro("fault_reason", [](const core::Core& self) { return utf8_str(self.fault_reason()); })
      .def("latency_histograms",
           [](const core::Core& self) {
             std::vector<uint64_t> a, b;
             self.latency_histograms(a, b);
             return std::make_pair(a, b);
           })
      .def("awake_to_send_histogram", &core::Core::awake_to_send_histogram,
           "The loop's own work per answer: awake -> COMMAND sent [1 us bins; the last: 2 ms or more].")
      .def(
          "take_slow_answers",
          [](core::Core& self) {
            // Phases in microseconds from the kernel's receive stamp; the answer's own figures.
            nb::list out;
            core::SlowAnswer slow[256];
            size_t count;
            while ((count = self.take_slow_answers(slow, 256)) > 0) {
              for (size_t i = 0; i < count; ++i) {
                const core::SlowAnswer& a = slow[i];
                const auto us = [&](int64_t t) { return static_cast<double>(t - a.receive_ns) * 1e-3; };
                nb::dict d;
                d["seq"] = a.seq;
                d["batch"] = a.batch;
                d["receive_ns"] = a.receive_ns;
                d["wake_us"] = us(a.wake_ns);
                d["poll_return_us"] = us(a.poll_return_ns);
                d["decoded_us"] = us(a.decoded_ns);
                d["computed_us"] = us(a.computed_ns);
                d["sent_us"] = us(a.sent_ns);
                d["waited_us"] = static_cast<double>(a.waited_ns) * 1e-3;
                d["previous_sent_us"] =
                    a.previous_sent_ns != 0 ? nb::object(nb::float_(us(a.previous_sent_ns))) : nb::none();
                d["thread_cpu_us"] = static_cast<double>(a.thread_cpu_ns) * 1e-3;
                d["involuntary_switches"] = a.involuntary_switches;
                out.append(d);
              }
            }
            return out;
          },
          "The slow answers traced since the last call (CoreConfig.slow_answer_threshold), each a dict of its phases.")
      .def_prop_ro("slow_answers_dropped", &core::Core::slow_answers_dropped);

  m.def(
      "wakeup_probe",
      [](double seconds, double period, int sender_cpu, int sender_priority, int receiver_cpu, int receiver_priority,
         bool idle_poll_receiver, bool idle_poll_sender) {
        if (!(seconds > 0) || !(period > 0)) throw nb::value_error("wakeup_probe: seconds and period must be > 0");
        probe::WakeupProbeConfig config;
        config.seconds = seconds;
        config.period = period;
        config.sender = {sender_priority, sender_cpu, false};
        config.receiver = {receiver_priority, receiver_cpu, true};
        config.idle_poll_receiver = idle_poll_receiver;
        config.idle_poll_sender = idle_poll_sender;
        probe::WakeupProbeResult result;
        {
          nb::gil_scoped_release release;
          result = probe::run_wakeup_probe(config);
        }
        nb::dict out;
        out["wakeup_us"] = result.wakeup_us;
        out["sent"] = result.sent;
        out["received"] = result.received;
        out["sender_late"] = result.sender_late;
        out["refusals"] = result.refusals;
        return out;
      },
      "seconds"_a, "period"_a, "sender_cpu"_a, "sender_priority"_a, "receiver_cpu"_a, "receiver_priority"_a,
      "idle_poll_receiver"_a = false, "idle_poll_sender"_a = false,
      "The machine's floor under the core's wake-up: a datagram per period from a sender thread to a receiver "
      "blocked in poll() on loopback, no console; returns the wake-up histogram (1 us bins, the last: >= 2 ms).");
}

}  // namespace arash::bind
