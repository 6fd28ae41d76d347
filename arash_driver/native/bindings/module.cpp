// Python binding of the native core: arash_driver._native. Thin on purpose: conversions and
// argument checks only; every rule lives in the C++ classes it exposes.
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>

#include "bindings/bindings.hpp"
#include "control/model.hpp"
#include "protocol/protocol.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

namespace proto = arash::protocol;

nb::bytes to_bytes(const uint8_t* data, size_t size) { return nb::bytes(reinterpret_cast<const char*>(data), size); }

std::pair<const uint8_t*, size_t> view(const nb::bytes& data) {
  return {reinterpret_cast<const uint8_t*>(data.c_str()), data.size()};
}

void bind_protocol(nb::module_& m) {
  nb::module_ p = m.def_submodule("protocol", "The board's UDP protocol v1 (codec, seq arithmetic).");
  nb::class_<proto::State>(p, "State")
      .def(nb::init<>())
      .def_rw("seq", &proto::State::seq)
      .def_rw("tick_us", &proto::State::tick_us)
      .def_prop_rw(
          "counts", [](const proto::State& s) { return std::make_tuple(s.counts[0], s.counts[1], s.counts[2]); },
          [](proto::State& s, std::tuple<int32_t, int32_t, int32_t> c) {
            s.counts[0] = std::get<0>(c);
            s.counts[1] = std::get<1>(c);
            s.counts[2] = std::get<2>(c);
          })
      .def_rw("cmd_seq", &proto::State::cmd_seq)
      .def_rw("status", &proto::State::status)
      .def_rw("buttons", &proto::State::buttons)
      .def_rw("rx_errors", &proto::State::rx_errors);
  nb::class_<proto::Command>(p, "Command")
      .def(nb::init<>())
      .def_rw("seq", &proto::Command::seq)
      .def_rw("state_seq", &proto::Command::state_seq)
      .def_prop_rw(
          "dac", [](const proto::Command& c) { return std::make_tuple(c.dac[0], c.dac[1], c.dac[2]); },
          [](proto::Command& c, std::tuple<int16_t, int16_t, int16_t> d) {
            c.dac[0] = std::get<0>(d);
            c.dac[1] = std::get<1>(d);
            c.dac[2] = std::get<2>(d);
          })
      .def_rw("flags", &proto::Command::flags);
  p.def("crc32", [](const nb::bytes& data) {
    auto [ptr, size] = view(data);
    return proto::crc32(ptr, size);
  });
  p.def("encode_state", [](const proto::State& s) {
    uint8_t out[proto::kStateSize];
    proto::encode_state(s, out);
    return to_bytes(out, sizeof out);
  });
  p.def("encode_command", [](const proto::Command& c) {
    uint8_t out[proto::kCommandSize];
    proto::encode_command(c, out);
    return to_bytes(out, sizeof out);
  });
  // (reason, State or None): reason "ok" for a valid STATE.
  p.def("decode_state", [](const nb::bytes& data) {
    auto [ptr, size] = view(data);
    proto::State s;
    const auto reason = proto::decode_state(ptr, size, s);
    return std::make_pair(std::string(proto::reason_name(reason)),
                          reason == proto::Reason::Ok ? std::optional<proto::State>(s) : std::nullopt);
  });
  p.def("decode_command", [](const nb::bytes& data) {
    auto [ptr, size] = view(data);
    proto::Command c;
    const auto reason = proto::decode_command(ptr, size, c);
    return std::make_pair(std::string(proto::reason_name(reason)),
                          reason == proto::Reason::Ok ? std::optional<proto::Command>(c) : std::nullopt);
  });
  p.def("seq_next", &proto::seq_next);
  p.def("seq_newer", &proto::seq_newer);
  p.def("seq_packets_between", &proto::seq_packets_between);
}

void bind_model(nb::module_& m) {
  nb::register_exception_translator([](const std::exception_ptr& p, void*) {
    try {
      std::rethrow_exception(p);
    } catch (const arash::ModelError& exc) {
      PyErr_SetString(PyExc_ValueError, exc.what());
    }
  });
  nb::class_<arash::Model>(m, "Model", "Pinocchio model of the console (expanded tree, q_tree = G q).")
      .def(nb::init<const std::string&, double, const std::string&, const std::string&>(), "urdf_xml"_a, "gravity"_a,
           "tip_frame"_a, "base_frame"_a)
      .def("copy", [](const arash::Model& self) { return arash::Model(self); })
      .def(
          "dynamics_terms",
          [](arash::Model& self, const arash::Vec3& q, const arash::Vec3& qd) {
            arash::Mat3 mass, coriolis;
            arash::Vec3 gravity;
            self.dynamics_terms(q, qd, mass, coriolis, gravity);
            return std::make_tuple(mass, coriolis, gravity);
          },
          "q"_a, "qd"_a)
      .def("mass_matrix", &arash::Model::mass_matrix, "q"_a)
      .def("gravity", &arash::Model::gravity, "q"_a)
      .def("nonlinear_effects", &arash::Model::nonlinear_effects, "q"_a, "qd"_a)
      .def("inverse_dynamics", &arash::Model::inverse_dynamics, "q"_a, "qd"_a, "qdd"_a)
      .def("tip_position", &arash::Model::tip_position, "q"_a)
      .def("tip_force_torque", &arash::Model::tip_force_torque, "q"_a, "force"_a)
      .def("potential_energy", &arash::Model::potential_energy, "q"_a)
      .def_prop_ro("tree_dofs", &arash::Model::tree_dofs);
}

}  // namespace

NB_MODULE(_native, m) {
  // Nodes keep native objects until the interpreter ends; nanobind's leak report at exit would
  // list them (they are freed with the process) and bury the node's own last log lines.
  nb::set_leak_warnings(false);
  m.doc() = "Native real-time core of the ARASH:ASiST console (C++17): protocol, model, core, emulator.";
  bind_protocol(m);
  bind_model(m);
  arash::bind::core(m);
  arash::bind::controller(m);
  arash::bind::emulator(m);
  arash::bind::dds(m);
  arash::bind::eye(m);
}
