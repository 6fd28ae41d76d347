// Python binding of the emulated board and plant: arash_driver._native.emulator. Conversions only
// (addresses, events and counters to the names and fields of arash_driver/board.py); every rule
// lives in board.cpp, plant.cpp and emulator.cpp.
#include <arpa/inet.h>
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <optional>
#include <vector>

#include "bindings/bindings.hpp"
#include "emulator/board.hpp"
#include "emulator/emulator.hpp"
#include "emulator/plant.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

namespace emu = arash::emu;
namespace proto = arash::protocol;
using arash::Vec3;

constexpr const char* kAxes[3] = {"phi", "psi", "d"};

using PyAddress = std::tuple<std::string, int>;

emu::Address to_address(const PyAddress& address) {
  in_addr parsed{};
  const std::string& host = std::get<0>(address);
  if (inet_pton(AF_INET, host.c_str(), &parsed) != 1)
    throw nb::value_error(("not an IPv4 address: '" + host + "'").c_str());
  const int port = std::get<1>(address);
  if (port < 0 || port > 65535) throw nb::value_error("port must be in 0..65535");
  return emu::Address{ntohl(parsed.s_addr), static_cast<uint16_t>(port)};
}

std::string host_text(const emu::Address& address) {
  in_addr raw{};
  raw.s_addr = htonl(address.ip);
  char text[INET_ADDRSTRLEN] = {};
  inet_ntop(AF_INET, &raw, text, sizeof text);
  return text;
}

PyAddress from_address(const emu::Address& address) { return {host_text(address), address.port}; }
std::string address_text(const emu::Address& address) {
  return host_text(address) + ":" + std::to_string(address.port);
}

// (name, fields) exactly as board.py emits them.
std::pair<std::string, nb::dict> board_event(const emu::BoardEvent& event) {
  nb::dict fields;
  fields["seq"] = event.seq;
  fields["tick_us"] = event.tick_us;
  using K = emu::BoardEventKind;
  switch (event.kind) {
    case K::FirstCommand:
      fields["source"] = address_text(event.source);
      fields["cmd_seq"] = event.cmd_seq;
      break;
    case K::NewSource:
      fields["source"] = address_text(event.source);
      fields["cmd_seq"] = event.cmd_seq;
      fields["previous"] = address_text(event.other);
      break;
    case K::StaleCommand:
      fields["cmd_seq"] = event.cmd_seq;
      fields["last_seq"] = event.other_seq;
      break;
    case K::RxError: fields["reason"] = proto::reason_name(static_cast<proto::Reason>(event.reason)); break;
    case K::Enabled: fields["cmd_seq"] = event.cmd_seq; break;
    case K::Disabled:
      fields["cmd_seq"] = event.cmd_seq;
      fields["reason"] = emu::disable_reason_name(static_cast<emu::DisableReason>(event.reason));
      break;
    case K::WatchdogTrip:
      fields["ticks_since_command"] = event.value;
      fields["last_cmd_seq"] = event.other_seq;
      break;
    case K::ResetFault: {
      nb::list cleared;
      if (event.reason & emu::kClearedWatchdog) cleared.append("watchdog");
      if (event.reason & emu::kClearedEstop) cleared.append("estop");
      fields["cleared"] = cleared;
      fields["cmd_seq"] = event.cmd_seq;
      break;
    }
    case K::EstopPressed:
    case K::EstopReleased: break;
    case K::EncoderFaultStart:
    case K::EncoderFaultEnd: fields["axis"] = kAxes[event.value]; break;
    case K::ForeignCommand:
      fields["source"] = address_text(event.source);
      fields["holder"] = address_text(event.other);
      fields["cmd_seq"] = event.cmd_seq;
      break;
    case K::HolderAcquired:
      fields["source"] = address_text(event.source);
      fields["cmd_seq"] = event.cmd_seq;
      break;
    case K::HolderReleased:
      fields["source"] = address_text(event.source);
      fields["reason"] = emu::disable_reason_name(static_cast<emu::DisableReason>(event.reason));
      break;
  }
  return {emu::event_name(event.kind), fields};
}

// board.py's BoardCounters as a dict (state_age: {age: count}, the last bin "or older").
nb::dict counters_dict(const emu::BoardCounters& c) {
  nb::dict out;
  out["commands_accepted"] = c.commands_accepted;
  out["commands_applied"] = c.commands_applied;
  out["stale_dropped"] = c.stale_dropped;
  out["ignored_while_tripped"] = c.ignored_while_tripped;
  out["rx_errors"] = c.rx_errors;
  nb::dict reasons;
  for (int r = 1; r < proto::kReasonCount; ++r)
    if (c.rx_error_reasons[r] != 0) reasons[proto::reason_name(static_cast<proto::Reason>(r))] = c.rx_error_reasons[r];
  if (c.foreign_dropped != 0) reasons["foreign"] = c.foreign_dropped;
  out["rx_error_reasons"] = reasons;
  out["states_sent"] = c.states_sent;
  out["watchdog_trips"] = c.watchdog_trips;
  out["foreign_dropped"] = c.foreign_dropped;
  out["holders"] = c.holders;
  nb::dict ages;
  for (int age = 1; age < emu::kAgeBins; ++age)
    if (c.state_age[age] != 0) ages[nb::int_(age)] = c.state_age[age];
  out["state_age"] = ages;
  out["state_age_none"] = c.state_age_none;
  out["state_age_invalid"] = c.state_age_invalid;
  return out;
}

std::optional<proto::Command> maybe(bool present, const proto::Command& command) {
  return present ? std::optional<proto::Command>(command) : std::nullopt;
}

Vec3 vec3(const std::tuple<double, double, double>& v) { return Vec3(std::get<0>(v), std::get<1>(v), std::get<2>(v)); }
// Plant arguments as any sequence of three numbers (list, tuple, numpy array), as plant.py takes.
using Triple = std::array<double, 3>;
Vec3 vec3(const Triple& v) { return Vec3(v[0], v[1], v[2]); }

// The native board with its events collected for Python (the tests' adapter reads them).
struct PyBoard : emu::BoardEventSink {
  explicit PyBoard(int watchdog_ticks) : board(watchdog_ticks, this) {}
  void board_event(const emu::BoardEvent& event) override { events.push_back(event); }
  std::vector<emu::BoardEvent> events;
  emu::Board board;
};

double rounded(double value, double scale) { return std::round(value * scale) / scale; }

// (name, fields) of an emulator event, as the Python emulator logged them (with "t").
std::pair<std::string, nb::dict> emulator_event(const emu::Emulator& emulator, const emu::EmulatorEvent& event) {
  const double t = rounded(static_cast<double>(event.tick_index) * emulator.options().period_s, 1e6);
  if (event.kind == emu::EmulatorEventKind::Board) {
    auto named = board_event(event.board);
    named.second["t"] = t;
    return named;
  }
  nb::dict fields;
  fields["seq"] = event.seq;
  fields["tick_us"] = event.tick_us;
  fields["t"] = t;
  const char* name = "unknown";
  using K = emu::EmulatorEventKind;
  switch (event.kind) {
    case K::Board: break;
    case K::Stall:
      name = "stall";
      fields["missed_ms"] = rounded(event.missed_ms, 1e3);
      fields["missed_ticks"] = event.missed_ticks;
      break;
    case K::LockstepTimeout:
      name = "lockstep_timeout";
      fields["timeout_s"] = emulator.options().lockstep_timeout_s;
      break;
    case K::StateLost:
      name = "state_lost";
      fields["state_seq"] = event.state_seq;
      break;
    case K::StateDuplicated:
      name = "state_duplicated";
      fields["state_seq"] = event.state_seq;
      break;
    case K::StateReordered:
      name = "state_reordered";
      fields["state_seq"] = event.state_seq;
      break;
    case K::StateCorrupted:
      name = "state_corrupted";
      fields["state_seq"] = event.state_seq;
      break;
    case K::SendError:
      name = "send_error";
      fields["error"] = "[Errno " + std::to_string(event.error) + "] " + std::strerror(event.error);
      fields["destination"] = address_text(event.destination);
      break;
    case K::Released:
      name = "released";
      fields["reason"] = "amplifiers enabled (--hold-until-enabled)";
      break;
    case K::HandStarted: name = "hand_started"; break;
  }
  return {name, fields};
}

nb::dict timing(const emu::Histogram& histogram) {
  nb::dict out;
  if (histogram.count() == 0) return out;
  out["p50"] = histogram.quantile_us(0.5);
  out["p99"] = histogram.quantile_us(0.99);
  out["max"] = rounded(histogram.max_us(), 10.0);
  out["n"] = histogram.count();
  return out;
}

const char* end_name(emu::EndReason reason) {
  switch (reason) {
    case emu::EndReason::Running: return "running";
    case emu::EndReason::Stopped: return "signal";
    case emu::EndReason::Duration: return "duration";
    case emu::EndReason::Error: return "error";
  }
  return "unknown";
}

void bind_board(nb::module_& m) {
  nb::class_<PyBoard>(m, "Board", "The board's rules 1-7 (native port of arash_driver.board.Board).")
      .def(
          "__init__",
          [](PyBoard* self, int watchdog_ticks) {
            if (watchdog_ticks < 1) throw nb::value_error("watchdog_ticks must be an integer >= 1");
            new (self) PyBoard(watchdog_ticks);
          },
          "watchdog_ticks"_a = 20)
      .def(
          "receive",
          [](PyBoard& self, const nb::bytes& data, const PyAddress& source) {
            self.board.receive(reinterpret_cast<const uint8_t*>(data.c_str()), data.size(), to_address(source));
          },
          "data"_a, "source"_a)
      .def(
          "tick",
          [](PyBoard& self, std::tuple<int32_t, int32_t, int32_t> counts, int buttons,
             uint64_t now_us) -> std::pair<std::optional<nb::bytes>, std::optional<PyAddress>> {
            const int32_t latched[3] = {std::get<0>(counts), std::get<1>(counts), std::get<2>(counts)};
            uint8_t out[proto::kStateSize];
            emu::Address destination;
            if (!self.board.tick(latched, static_cast<uint8_t>(buttons & 0xFF), now_us, out, destination))
              return {std::nullopt, std::nullopt};
            return {nb::bytes(reinterpret_cast<const char*>(out), sizeof out), from_address(destination)};
          },
          "counts"_a, "buttons"_a, "now_us"_a)
      .def("press_estop", [](PyBoard& self) { self.board.press_estop(); })
      .def("release_estop", [](PyBoard& self) { self.board.release_estop(); })
      .def(
          "set_encoder_fault", [](PyBoard& self, int axis) { self.board.set_encoder_fault(axis); }, "axis"_a,
          "Freeze axis 0..2, or clear the fault with -1.")
      .def("pop_events",
           [](PyBoard& self) {
             nb::list out;
             for (const auto& event : self.events) out.append(board_event(event));
             self.events.clear();
             return out;
           })
      .def("set_seq_for_test", [](PyBoard& self, uint32_t seq) { self.board.set_seq_for_test(seq); })
      .def_prop_ro("enabled", [](const PyBoard& self) { return self.board.enabled(); })
      .def_prop_ro("watchdog_tripped", [](const PyBoard& self) { return self.board.watchdog_tripped(); })
      .def_prop_ro("estop_pressed", [](const PyBoard& self) { return self.board.estop_pressed(); })
      .def_prop_ro("status", [](const PyBoard& self) { return self.board.status(); })
      .def_prop_ro("seq", [](const PyBoard& self) { return self.board.seq(); })
      .def_prop_ro("ticks_since_command", [](const PyBoard& self) { return self.board.ticks_since_command(); })
      .def_prop_ro("destination",
                   [](const PyBoard& self) -> std::optional<PyAddress> {
                     if (!self.board.has_destination()) return std::nullopt;
                     return from_address(self.board.destination());
                   })
      .def_prop_ro("holder",
                   [](const PyBoard& self) -> std::optional<PyAddress> {
                     if (!self.board.has_holder()) return std::nullopt;
                     return from_address(self.board.holder());
                   })
      .def_prop_ro("pending_command",
                   [](const PyBoard& self) { return maybe(self.board.has_pending(), self.board.pending()); })
      .def_prop_ro("command_in_force",
                   [](const PyBoard& self) { return maybe(self.board.has_in_force(), self.board.in_force()); })
      .def_prop_ro("applied_dac",
                   [](const PyBoard& self) {
                     int32_t dac[3];
                     self.board.applied_dac(dac);
                     return std::make_tuple(dac[0], dac[1], dac[2]);
                   })
      .def_prop_ro("counters", [](const PyBoard& self) { return counters_dict(self.board.counters()); });
}

void bind_plant(nb::module_& m) {
  nb::class_<emu::PlantOptions>(m, "PlantOptions")
      .def(nb::init<>())
      .def_rw("viscous", &emu::PlantOptions::viscous)
      .def_rw("coulomb", &emu::PlantOptions::coulomb)
      .def_rw("elasticity", &emu::PlantOptions::elasticity)
      .def_rw("end_stops", &emu::PlantOptions::end_stops)
      .def_rw("count_quantisation", &emu::PlantOptions::count_quantisation)
      .def_rw("dac_quantisation", &emu::PlantOptions::dac_quantisation)
      .def_rw("substeps", &emu::PlantOptions::substeps)
      .def_rw("encoder_scale", &emu::PlantOptions::encoder_scale);
  nb::class_<emu::PlantParams>(m, "PlantParams", "Joint losses and end stops [SI], axes phi, psi, d.")
      .def(nb::init<>())
      .def_rw("viscous", &emu::PlantParams::viscous)
      .def_rw("coulomb", &emu::PlantParams::coulomb)
      .def_rw("elasticity", &emu::PlantParams::elasticity)
      .def_rw("stop_lower", &emu::PlantParams::stop_lower)
      .def_rw("stop_upper", &emu::PlantParams::stop_upper)
      .def_rw("stop_stiffness", &emu::PlantParams::stop_stiffness)
      .def_rw("stop_damping", &emu::PlantParams::stop_damping);
  nb::class_<arash::Calibration>(m, "Calibration", "Drive-train calibration of console.yaml.")
      .def(
          "__init__",
          [](arash::Calibration* self, std::tuple<double, double, double> counts_per_motor_rev,
             std::tuple<double, double, double> joint_per_motor_rev, std::tuple<double, double, double> torque_constant,
             std::tuple<double, double, double> full_scale_current, int dac_full_scale_code) {
            new (self) arash::Calibration();
            const Vec3 c = vec3(counts_per_motor_rev), j = vec3(joint_per_motor_rev), k = vec3(torque_constant),
                       f = vec3(full_scale_current);
            for (int i = 0; i < 3; ++i) {
              if (!(c[i] > 0 && j[i] > 0 && k[i] > 0 && f[i] > 0))
                throw nb::value_error("calibration values must be > 0");
              self->counts_per_motor_rev[i] = c[i];
              self->joint_per_motor_rev[i] = j[i];
              self->torque_constant[i] = k[i];
              self->full_scale_current[i] = f[i];
            }
            if (dac_full_scale_code < 1) throw nb::value_error("dac_full_scale_code must be >= 1");
            self->dac_full_scale_code = dac_full_scale_code;
          },
          "counts_per_motor_rev"_a, "joint_per_motor_rev"_a, "torque_constant"_a, "full_scale_current"_a,
          "dac_full_scale_code"_a);

  auto finite_or_raise = [](const Vec3& v, const char* name) {
    if (!(std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2])))
      throw nb::value_error((std::string(name) + " must be finite").c_str());
  };
  nb::class_<emu::Plant>(m, "Plant", "Native port of arash_driver.plant.ConsolePlant (see plant.hpp).")
      .def(nb::init<const arash::Model&, const emu::PlantParams&, const emu::PlantOptions&, const arash::Calibration&,
                    const Vec3&>(),
           "truth"_a, "params"_a, "options"_a, "calibration"_a, "initial_pose"_a)
      .def("copy", [](const emu::Plant& self) { return emu::Plant(self); })
      .def_prop_ro("q", [](const emu::Plant& self) { return Vec3(self.q()); })
      .def_prop_ro("qd", [](const emu::Plant& self) { return Vec3(self.qd()); })
      .def_prop_ro("time", &emu::Plant::time)
      .def(
          "reset",
          [](emu::Plant& self, const Triple& q, std::optional<Triple> qd, double time) {
            self.reset(vec3(q), qd ? vec3(*qd) : Vec3::Zero(), time);
          },
          "q"_a, "qd"_a = nb::none(), "time"_a = 0.0)
      .def(
          "step",
          [finite_or_raise](emu::Plant& self, const Triple& effort, double dt, std::optional<Triple> external) {
            const Vec3 tau = vec3(effort);
            finite_or_raise(tau, "effort");
            Vec3 outside = Vec3::Zero();
            if (external) {
              outside = vec3(*external);
              finite_or_raise(outside, "external");
            }
            if (!(std::isfinite(dt) && dt > 0.0)) throw nb::value_error("dt must be a finite time > 0 s");
            if (!self.step(tau, dt, external ? &outside : nullptr))
              throw nb::value_error("the state became non-finite (left as it was)");
          },
          "effort"_a, "dt"_a = 0.001, "external"_a = nb::none())
      .def("counts",
           [](const emu::Plant& self) {
             int32_t c[3];
             self.counts(c);
             return std::make_tuple(c[0], c[1], c[2]);
           })
      .def("measured_position", &emu::Plant::measured_position)
      .def(
          "applied_effort", [](const emu::Plant& self, const Triple& dac) { return self.applied_effort(vec3(dac)); },
          "dac"_a)
      .def(
          "realised_effort",
          [](const emu::Plant& self, const Triple& effort) { return self.realised_effort(vec3(effort)); }, "effort"_a)
      .def(
          "tip_force_torque", [](emu::Plant& self, const Triple& force) { return self.tip_force_torque(vec3(force)); },
          "force"_a)
      .def("energy", &emu::Plant::energy)
      .def(
          "loss_torque",
          [](const emu::Plant& self, const Triple& q, const Triple& qd) { return self.loss_torque(vec3(q), vec3(qd)); },
          "q"_a, "qd"_a)
      .def("penetration", [](const emu::Plant& self, const Triple& q) { return self.penetration(vec3(q)); }, "q"_a);
}

void bind_loop(nb::module_& m) {
  using Options = emu::EmulatorOptions;
  nb::class_<Options>(m, "EmulatorOptions", "Settings of one emulator run (see emulator.hpp).")
      .def(nb::init<>())
      .def_rw("host", &Options::host)
      .def_rw("port", &Options::port)
      .def_prop_rw(
          "period_s", [](const Options& o) { return o.period_s; },
          [](Options& o, double period) {
            if (!(std::isfinite(period) && period > 0.0)) throw nb::value_error("period must be > 0 s");
            o.period_s = period;
            o.period_ns = static_cast<int64_t>(std::llround(period * 1e9));
          })
      .def_rw("watchdog_ticks", &Options::watchdog_ticks)
      .def_rw("resync_late", &Options::resync_late)
      .def_rw("lockstep", &Options::lockstep)
      .def_rw("lockstep_timeout_s", &Options::lockstep_timeout_s)
      .def_rw("max_ticks", &Options::max_ticks)
      .def_prop_rw(
          "priority", [](const Options& o) { return o.thread.priority; },
          [](Options& o, int priority) { o.thread.priority = priority; })
      .def_prop_rw(
          "cpu", [](const Options& o) { return o.thread.cpu; }, [](Options& o, int cpu) { o.thread.cpu = cpu; })
      .def_prop_rw(
          "lock_memory", [](const Options& o) { return o.thread.lock_memory; },
          [](Options& o, bool lock) { o.thread.lock_memory = lock; })
      .def_prop_rw(
          "loss", [](const Options& o) { return o.wire.loss; }, [](Options& o, double p) { o.wire.loss = p; })
      .def_prop_rw(
          "duplicate", [](const Options& o) { return o.wire.duplicate; },
          [](Options& o, double p) { o.wire.duplicate = p; })
      .def_prop_rw(
          "reorder", [](const Options& o) { return o.wire.reorder; }, [](Options& o, double p) { o.wire.reorder = p; })
      .def_prop_rw(
          "corrupt", [](const Options& o) { return o.wire.corrupt; }, [](Options& o, double p) { o.wire.corrupt = p; })
      .def_prop_rw(
          "seed", [](const Options& o) { return o.wire.seed; }, [](Options& o, uint64_t s) { o.wire.seed = s; })
      .def_prop_rw(
          "delay_s", [](const Options& o) { return o.wire.delay_s; }, [](Options& o, double d) { o.wire.delay_s = d; })
      .def_rw("truth_rows", &Options::truth_rows)
      .def_rw("truth_ring_capacity", &Options::truth_ring_capacity)
      .def_rw("event_ring_capacity", &Options::event_ring_capacity)
      .def_prop_rw(
          "hold_until_enabled", [](const Options& o) { return o.scenario.hold_until_enabled; },
          [](Options& o, bool hold) { o.scenario.hold_until_enabled = hold; })
      // Scenario windows [start_tick, end_tick) (-1: open); relative: counted from the enable
      // tick, the first tick on which the amplifiers were enabled (emulator.hpp, Interval).
      .def(
          "add_estop",
          [](Options& o, int64_t start, int64_t end, bool relative) {
            o.scenario.estops.push_back(emu::Interval{start, end, relative});
          },
          "start_tick"_a, "end_tick"_a = -1, "relative"_a = false)
      .def(
          "add_encoder_fault",
          [](Options& o, int axis, int64_t start, int64_t end, bool relative) {
            if (axis < 0 || axis > 2) throw nb::value_error("encoder fault axis must be 0..2");
            o.scenario.encoder_faults.emplace_back(axis, emu::Interval{start, end, relative});
          },
          "axis"_a, "start_tick"_a, "end_tick"_a = -1, "relative"_a = false)
      .def(
          "add_button",
          [](Options& o, int bit, int64_t start, int64_t end, bool relative) {
            o.scenario.buttons.emplace_back(static_cast<uint8_t>(bit), emu::Interval{start, end, relative});
          },
          "bit"_a, "start_tick"_a, "end_tick"_a = -1, "relative"_a = false)
      .def(
          "set_hand_force",
          [](Options& o, const Vec3& force, int64_t start, int64_t end, bool relative) {
            o.scenario.hand_force_on = true;
            o.scenario.hand_force = force;
            o.scenario.hand_force_window = emu::Interval{start, end, relative};
          },
          "force"_a, "start_tick"_a = 0, "end_tick"_a = -1, "relative"_a = false)
      .def(
          "set_hand",
          [](Options& o, double stiffness, double damping,
             nb::ndarray<const double, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu> targets, double sample_period_s,
             int64_t epoch_ns, double grip, bool start_on_request) {
            if (!(std::isfinite(stiffness) && stiffness >= 0.0))
              throw nb::value_error("hand stiffness must be a finite number >= 0 N/m");
            if (!(std::isfinite(damping) && damping >= 0.0))
              throw nb::value_error("hand damping must be a finite number >= 0 N s/m");
            if (!(std::isfinite(sample_period_s) && sample_period_s > 0.0))
              throw nb::value_error("hand table period must be a finite time > 0 s");
            if (targets.shape(0) == 0) throw nb::value_error("hand table must have at least one row");
            if (epoch_ns < 0) throw nb::value_error("hand epoch must be >= 0 ns (0: none)");
            if (epoch_ns > 0 && start_on_request)
              throw nb::value_error("a hand clock is an epoch or started on request, not both");
            if (!(std::isfinite(grip) && grip >= 0.0))
              throw nb::value_error("hand grip must be a finite distance >= 0 m");
            emu::Hand hand;
            hand.grip = grip;
            hand.on = true;
            hand.stiffness = stiffness;
            hand.damping = damping;
            hand.sample_period_s = sample_period_s;
            hand.epoch_ns = epoch_ns;
            hand.start_on_request = start_on_request;
            const size_t rows = targets.shape(0);
            const double* data = targets.data();
            hand.targets.reserve(rows);
            for (size_t i = 0; i < rows; ++i) {
              const Vec3 row(data[3 * i], data[3 * i + 1], data[3 * i + 2]);
              if (!row.allFinite())
                throw nb::value_error(("hand table row " + std::to_string(i) + " is not finite").c_str());
              hand.targets.push_back(row);
            }
            o.hand = std::move(hand);
          },
          "stiffness"_a, "damping"_a, "targets"_a, "sample_period_s"_a, "epoch_ns"_a = 0, "grip"_a = 0.0,
          "start_on_request"_a = false,
          "The operator's hand: K [N/m], B [N s/m], an N x 3 table of targets [m, base frame] of the "
          "instrument's point grip m back from the tip (0: the tip) every sample_period_s; "
          "epoch_ns > 0: hand time from CLOCK_MONOTONIC - epoch_ns; start_on_request: from the first "
          "tick after Emulator.start_hand(); else from the first enabled tick. ValueError for a bad "
          "value.")
      .def_prop_ro("hand_on", [](const Options& o) { return o.hand.on; })
      .def_prop_ro("hand_rows", [](const Options& o) { return o.hand.targets.size(); });

  nb::class_<emu::Emulator>(m, "Emulator", "The emulated console's tick thread (see emulator.hpp).")
      .def(nb::init<const Options&, const emu::Plant&>(), "options"_a, "plant"_a)
      .def("bind", &emu::Emulator::bind, "Bind the UDP socket; returns the port (OSError if it cannot).")
      .def("start", &emu::Emulator::start)
      .def_prop_ro("started", &emu::Emulator::started)
      .def_prop_ro("setup_refused", &emu::Emulator::setup_refused)
      .def("request_stop", &emu::Emulator::request_stop)
      .def("start_hand", &emu::Emulator::start_hand,
           "Hand time starts on the next tick (a hand set with start_on_request; once).")
      .def_prop_ro("finished", &emu::Emulator::finished)
      .def("join", &emu::Emulator::join, nb::call_guard<nb::gil_scoped_release>())
      .def(
          "pop_truth",
          [](emu::Emulator& self, size_t max_rows) {
            nb::list out;
            emu::TruthRow r;
            for (size_t n = 0; n < max_rows && self.pop_truth(r); ++n)
              out.append(nb::make_tuple(r.seq, r.tick_us, r.tick_index, r.q[0], r.q[1], r.q[2], r.qd[0], r.qd[1],
                                        r.qd[2], r.counts[0], r.counts[1], r.counts[2], r.effort[0], r.effort[1],
                                        r.effort[2], r.dac[0], r.dac[1], r.dac[2], r.cmd_seq, r.cmd_state_seq, r.status,
                                        r.buttons, r.rx_errors, r.hand_force[0], r.hand_force[1], r.hand_force[2],
                                        r.hand_target[0], r.hand_target[1], r.hand_target[2]));
            return out;
          },
          "max_rows"_a = 4096,
          "Truth rows (seq, tick_us, tick_index, q x3, qd x3, counts x3, effort x3, dac x3, cmd_seq, "
          "cmd_state_seq, status, buttons, rx_errors, hand_force x3, hand_target x3), oldest first.")
      .def(
          "pop_events",
          [](emu::Emulator& self, size_t max_events) {
            nb::list out;
            emu::EmulatorEvent event;
            for (size_t n = 0; n < max_events && self.pop_event(event); ++n) out.append(emulator_event(self, event));
            return out;
          },
          "max_events"_a = 4096, "(name, fields) of board and emulator events, oldest first.")
      .def("progress",
           [](const emu::Emulator& self) {
             const emu::Progress& p = self.progress();
             nb::dict out;
             out["ticks"] = p.ticks.load();
             out["states_sent"] = p.states_sent.load();
             out["commands_accepted"] = p.commands_accepted.load();
             out["stalls"] = p.stalls.load();
             out["rx_errors"] = p.rx_errors.load();
             out["status"] = p.status.load();
             out["seq"] = p.seq.load();
             out["q"] = nb::make_tuple(p.q[0].load(), p.q[1].load(), p.q[2].load());
             return out;
           })
      .def(
          "stats",
          [](const emu::Emulator& self) {
            if (!self.finished()) throw nb::value_error("stats() are complete only once the emulator has finished");
            const emu::EmulatorStats& s = self.stats();
            nb::dict out;
            out["ticks"] = s.ticks;
            out["stalls"] = s.stalls;
            out["missed_ticks"] = s.missed_ticks;
            out["lockstep_timeouts"] = s.lockstep_timeouts;
            out["send_errors"] = s.send_errors;
            out["datagrams_sent"] = s.datagrams_sent;
            out["outbox_overflows"] = s.outbox_overflows;
            out["truth_rows_dropped"] = s.truth_rows_dropped;
            out["events_dropped"] = s.events_dropped;
            nb::dict hand;
            hand["ticks"] = s.hand_ticks;
            hand["max_n"] = s.hand_force_max;
            hand["rms_n"] = s.hand_ticks ? std::sqrt(s.hand_force_sum_sq / static_cast<double>(s.hand_ticks)) : 0.0;
            out["hand"] = hand;
            out["loop_allocations"] = s.loop_allocations;
            out["board"] = counters_dict(s.board);
            out["end"] = end_name(s.end);
            out["failure"] = s.failure;
            out["tick_compute_us"] = timing(self.tick_compute());
            out["wake_late_us"] = timing(self.wake_late());
            out["last_seq"] = self.board().seq();
            out["last_tick_us"] = self.board().tick_us();
            return out;
          },
          "Totals, board counters and timing (after the run).");
}

}  // namespace

namespace arash::bind {
void emulator(nanobind::module_& m) {
  nb::module_ e = m.def_submodule("emulator", "The emulated console: board rules 1-7, plant, tick thread.");
  nb::register_exception_translator([](const std::exception_ptr& p, void*) {
    try {
      std::rethrow_exception(p);
    } catch (const emu::BindError& exc) {
      PyErr_SetString(PyExc_OSError, exc.what());
    }
  });
  bind_board(e);
  bind_plant(e);
  bind_loop(e);
}
}  // namespace arash::bind
