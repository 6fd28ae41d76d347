// Binding of the rcl faces of the 1 kHz path: DriverDds (the driver's measured_js publisher and
// servo_jf subscriber) and ControllerLoop (the controller node's measured_js -> servo_jf
// thread), plus the JointState decoder for tests. Handles come from rclpy:
// node.handle.pointer and node.context.handle.pointer.
#include <nanobind/nanobind.h>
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
#include <optional>

#include "bindings/bindings.hpp"
#include "control/core_controller.hpp"
#include "ros/controller_loop.hpp"
#include "ros/dds.hpp"
#include "ros/dds_bridge.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace arash::bind {
namespace {

using Vec = std::array<double, 3>;

nb::dict histograms(const std::pair<const char*, const dds::Histogram*>* items, size_t count) {
  nb::dict out;
  for (size_t i = 0; i < count; ++i) out[items[i].first] = items[i].second->snapshot();
  return out;
}

}  // namespace

void dds(nb::module_& m) {
  nb::module_ d = m.def_submodule("dds", "The 1 kHz topics over rcl from native threads (no GIL).");

  d.def(
      "decode_joint_state",
      [](const nb::bytes& data, unsigned required, bool allow_unnamed, size_t error_size) {
        dds::JointStateFields fields;
        char error[1024] = {0};
        error_size = error_size < 1 ? 1 : (error_size > sizeof error ? sizeof error : error_size);
        const bool ok = dds::decode_joint_state(reinterpret_cast<const uint8_t*>(data.c_str()), data.size(), required,
                                                fields, error, error_size, allow_unnamed);
        if (!ok) return nb::make_tuple(false, utf8_str(error), nb::none());
        nb::dict out;
        out["stamp_ns"] = fields.stamp_ns;
        if (fields.has_position) out["position"] = Vec{fields.position[0], fields.position[1], fields.position[2]};
        if (fields.has_velocity) out["velocity"] = Vec{fields.velocity[0], fields.velocity[1], fields.velocity[2]};
        if (fields.has_effort) out["effort"] = Vec{fields.effort[0], fields.effort[1], fields.effort[2]};
        out["named"] = fields.named;
        return nb::make_tuple(true, std::string(), out);
      },
      "data"_a, "required"_a, "allow_unnamed"_a = false, "error_size"_a = 240,
      "Decode and validate a CDR sensor_msgs/JointState: (ok, error, fields); allow_unnamed: as servo_jf does; "
      "the error in a buffer of error_size bytes (the readers' own are 96 to 200).");
  d.attr("MAX_MESSAGE_BYTES") = dds::kMaxMessageBytes;
  d.attr("POSITION") = static_cast<unsigned>(dds::kPosition);
  d.attr("VELOCITY") = static_cast<unsigned>(dds::kVelocity);
  d.attr("EFFORT") = static_cast<unsigned>(dds::kEffort);

  nb::class_<core::DriverDdsConfig>(d, "DriverDdsConfig")
      .def(nb::init<>())
      .def_rw("node", &core::DriverDdsConfig::node)
      .def_rw("context", &core::DriverDdsConfig::context)
      .def_rw("measured_topic", &core::DriverDdsConfig::measured_topic)
      .def_rw("servo_topic", &core::DriverDdsConfig::servo_topic)
      .def_rw("setpoint_topic", &core::DriverDdsConfig::setpoint_topic)
      .def_rw("frame_id", &core::DriverDdsConfig::frame_id)
      .def_rw("history", &core::DriverDdsConfig::history)
      .def_rw("servo_depth", &core::DriverDdsConfig::servo_depth)
      .def_rw("servo_reliable", &core::DriverDdsConfig::servo_reliable)
      .def_rw("sample_consumer", &core::DriverDdsConfig::sample_consumer)
      .def_rw("subscribe_servo", &core::DriverDdsConfig::subscribe_servo)
      .def_rw("publish_controller", &core::DriverDdsConfig::publish_controller)
      .def_rw("publish_eye", &core::DriverDdsConfig::publish_eye)
      .def_rw("tissue_wrench_topic", &core::DriverDdsConfig::tissue_wrench_topic)
      .def_rw("rendered_wrench_topic", &core::DriverDdsConfig::rendered_wrench_topic)
      .def_rw("eye_frame_id", &core::DriverDdsConfig::eye_frame_id)
      .def_rw("priority", &core::DriverDdsConfig::priority)
      .def_rw("peer_topic", &core::DriverDdsConfig::peer_topic)
      .def_rw("peer_mailbox", &core::DriverDdsConfig::peer_mailbox)
      .def_rw("control_topic", &core::DriverDdsConfig::control_topic)
      .def_rw("control_consumer", &core::DriverDdsConfig::control_consumer);

  nb::class_<core::DriverDds>(d, "DriverDds", "The driver's measured_js publisher and servo_jf subscriber threads.")
      .def(nb::new_([](core::Core& core, const core::DriverDdsConfig& config) {
             return std::make_unique<core::DriverDds>(core, config);
           }),
           "core"_a, "config"_a, nb::keep_alive<1, 2>())
      .def("start", &core::DriverDds::start, nb::call_guard<nb::gil_scoped_release>())
      .def("thread_setup_refusals", [](const core::DriverDds& self) { return utf8_str(self.thread_setup_refusals()); })
      .def("close", &core::DriverDds::close, nb::call_guard<nb::gil_scoped_release>())
      .def("stats",
           [](const core::DriverDds& self) {
             nb::dict out;
             out["measured_published"] = self.measured_published();
             out["publish_errors"] = self.publish_errors();
             out["servo_taken"] = self.servo_taken();
             out["servo_rejected"] = self.servo_rejected();
             out["effort_queue_full"] = self.effort_queue_full();
             out["peer_taken"] = self.peer_taken();
             out["peer_rejected"] = self.peer_rejected();
             out["servo_oversized"] = self.servo_oversized();
             out["peer_oversized"] = self.peer_oversized();
             out["peer_implausible"] = self.peer_implausible();
             return out;
           })
      .def("histograms", [](const core::DriverDds& self) {
        const std::pair<const char*, const dds::Histogram*> items[] = {{"servo_delay", &self.servo_delay()},
                                                                       {"measured_delay", &self.measured_delay()},
                                                                       {"peer_delay", &self.peer_delay()}};
        return histograms(items, 3);
      });

  nb::class_<core::ControllerLoopConfig>(d, "ControllerLoopConfig")
      .def(nb::init<>())
      .def_rw("node", &core::ControllerLoopConfig::node)
      .def_rw("context", &core::ControllerLoopConfig::context)
      .def_rw("measured_topic", &core::ControllerLoopConfig::measured_topic)
      .def_rw("control_topic", &core::ControllerLoopConfig::control_topic)
      .def_rw("servo_topic", &core::ControllerLoopConfig::servo_topic)
      .def_rw("setpoint_topic", &core::ControllerLoopConfig::setpoint_topic)
      .def_rw("history", &core::ControllerLoopConfig::history)
      .def_rw("measured_depth", &core::ControllerLoopConfig::measured_depth)
      .def_rw("measured_reliable", &core::ControllerLoopConfig::measured_reliable)
      .def_rw("future_tolerance", &core::ControllerLoopConfig::future_tolerance)
      .def_rw("lockstep", &core::ControllerLoopConfig::lockstep)
      .def_prop_rw(
          "priority", [](const core::ControllerLoopConfig& c) { return c.thread.priority; },
          [](core::ControllerLoopConfig& c, int value) { c.thread.priority = value; })
      .def_prop_rw(
          "cpu", [](const core::ControllerLoopConfig& c) { return c.thread.cpu; },
          [](core::ControllerLoopConfig& c, int value) { c.thread.cpu = value; });

  nb::class_<core::ControllerLoop>(d, "ControllerLoop", "The controller's measured_js -> servo_jf thread.")
      .def(nb::new_([](const core::ControllerLoopConfig& config, const Model& model,
                       const control::ControllerConfig& controller, control::Mode mode, const control::Gains& gains,
                       bool feedforward, std::optional<control::TrajectorySpec> trajectory) {
             return std::make_unique<core::ControllerLoop>(
                 core::make_in_core_controller(model, controller, mode, gains, feedforward,
                                               trajectory ? &*trajectory : nullptr),
                 config);
           }),
           "config"_a, "model"_a, "controller"_a, "mode"_a, "gains"_a, "feedforward"_a, "trajectory"_a.none())
      .def("start", &core::ControllerLoop::start, nb::call_guard<nb::gil_scoped_release>())
      .def("close", &core::ControllerLoop::close, nb::call_guard<nb::gil_scoped_release>())
      .def_prop_ro("running", &core::ControllerLoop::running)
      .def("control", &control_request<core::ControllerLoop>, "request"_a, "check_only"_a = false, "timeout_s"_a = 2.0)
      .def(
          "submit_follow",
          [](core::ControllerLoop& self, const Vec& position, const Vec& velocity) {
            core::FollowRecord record;
            for (int i = 0; i < 3; ++i) {
              record.position[i] = position[i];
              record.velocity[i] = velocity[i];
            }
            return self.submit_follow(record);
          },
          "position"_a, "velocity"_a)
      .def(
          "set_operating_state",
          [](core::ControllerLoop& self, const std::string& name) {
            self.set_operating_state(name == "ENABLED" ? OperatingState::Enabled
                                     : name == "FAULT" ? OperatingState::Fault
                                                       : OperatingState::Disabled);
          },
          "name"_a)
      .def("take_reports",
           [](core::ControllerLoop& self) {
             nb::list out;
             driver::LogRecord record;
             while (self.pop_report(record)) {
               const char* level = record.level == driver::Level::Error  ? "error"
                                   : record.level == driver::Level::Warn ? "warn"
                                                                         : "info";
               out.append(nb::make_tuple(level, utf8_str(record.key), utf8_str(record.text)));
             }
             return out;
           })
      .def("keep_steps", &core::ControllerLoop::keep_steps, "enabled"_a)
      // (stamp_ns, commanding, has_setpoint, segment, effort, setpoint_position, setpoint_velocity)
      .def("take_steps",
           [](core::ControllerLoop& self) {
             nb::list out;
             core::StepRecord r;
             while (self.pop_step(r)) {
               out.append(nb::make_tuple(r.stamp_ns, r.commanding, r.has_setpoint, r.segment,
                                         Vec{r.effort[0], r.effort[1], r.effort[2]},
                                         Vec{r.setpoint_position[0], r.setpoint_position[1], r.setpoint_position[2]},
                                         Vec{r.setpoint_velocity[0], r.setpoint_velocity[1], r.setpoint_velocity[2]}));
             }
             return out;
           })
      .def("stats",
           [](const core::ControllerLoop& self) {
             nb::dict out;
             out["samples"] = self.samples();
             out["commands"] = self.commands();
             out["malformed"] = self.malformed();
             out["oversized"] = self.oversized();
             out["duplicates"] = self.duplicates();
             out["older"] = self.older();
             out["future_stamps"] = self.future_stamps();
             out["reports_dropped"] = self.reports_dropped();
             out["steps_dropped"] = self.steps_dropped();
             out["last_stamp_ns"] = self.last_stamp_ns();
             out["commanding"] = self.commanding();
             out["segment"] = self.segment();
             return out;
           })
      .def("histograms",
           [](const core::ControllerLoop& self) {
             const std::pair<const char*, const dds::Histogram*> items[] = {{"measured_delay", &self.measured_delay()},
                                                                            {"answer_time", &self.answer_time()}};
             return histograms(items, 2);
           })
      .def("thread_setup_refusals",
           [](const core::ControllerLoop& self) { return utf8_str(self.thread_setup_refusals()); });
}

}  // namespace arash::bind
