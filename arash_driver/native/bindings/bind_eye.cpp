// Python binding of the virtual eye's native rendering (arash_driver._native.eye): the settings,
// the renderer (for the oracle test against arash_control.eye.forces) and two test probes
// (allocations, render timing). Conversions only; the law lives in control/eye_render.cpp.
#include <dlfcn.h>
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>
#include <time.h>

#include <array>
#include <optional>
#include <vector>

#include "bindings/bindings.hpp"
#include "control/eye_render.hpp"
#include "control/model.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace arash::bind {
namespace {

using control::EyeForces;
using control::EyeRenderer;
using control::EyeSettings;
using Vec = std::array<double, 3>;

Vec get3(const double* values) { return {values[0], values[1], values[2]}; }
void set3(double* out, const Vec& values) {
  for (int i = 0; i < 3; ++i) out[i] = values[i];
}
Vec3 vec3(const Vec& v) { return Vec3(v[0], v[1], v[2]); }

#define EYE_VEC3(name) \
  def_prop_rw(         \
      #name, [](const EyeSettings& c) { return get3(c.name); }, [](EyeSettings& c, const Vec& v) { set3(c.name, v); })

int64_t monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return int64_t(ts.tv_sec) * 1000000000 + ts.tv_nsec;
}

nb::dict forces_dict(const EyeForces& f) {
  nb::dict d;
  d["tip"] = f.tip;
  d["tip_velocity"] = f.tip_velocity;
  d["tissue"] = f.tissue;
  d["retina"] = f.retina;
  d["fixture"] = f.fixture;
  d["rendered"] = f.rendered;
  d["effort"] = f.effort;
  d["clipped"] = f.clipped;
  d["r"] = f.r;
  d["wall_distance"] = f.wall_distance;
  d["normal"] = f.normal;
  d["over_retina"] = f.over_retina;
  d["penetration"] = f.penetration;
  d["radial_rate"] = f.radial_rate;
  d["radial_acceleration"] = f.radial_acceleration;
  d["predicted"] = f.predicted;
  d["lens_distance"] = f.lens_distance;
  d["lens_normal"] = f.lens_normal;
  return d;
}

void check_states(const std::vector<Vec>& q, const std::vector<Vec>& qd) {
  if (q.size() != qd.size()) throw nb::value_error("q and qd must hold as many states");
}

}  // namespace

void eye(nb::module_& m) {
  nb::module_ e = m.def_submodule("eye", "The virtual eye's rendering in the core (docs/eye.md).");
  nb::class_<EyeSettings>(e, "EyeSettings", "config/eye.yaml and a task's fixtures as the core needs them (SI).")
      .def(nb::init<>())
      .EYE_VEC3(centre)
      .def_rw("radius", &EyeSettings::radius)
      .EYE_VEC3(anterior_axis)
      .def_rw("retina_cap_half_angle", &EyeSettings::retina_cap_half_angle)
      .def_rw("retina_stiffness", &EyeSettings::retina_stiffness)
      .def_rw("retina_damping", &EyeSettings::retina_damping)
      .def_rw("lens_radius", &EyeSettings::lens_radius)
      .def_rw("lens_depth", &EyeSettings::lens_depth)
      .def_rw("fixture_stiffness", &EyeSettings::fixture_stiffness)
      .def_rw("fixture_damping", &EyeSettings::fixture_damping)
      .def_rw("no_fly_margin", &EyeSettings::no_fly_margin)
      .def_rw("force_gain", &EyeSettings::force_gain)
      .def_rw("force_clip", &EyeSettings::force_clip)
      .def_rw("prediction_horizon", &EyeSettings::prediction_horizon)
      .def_rw("lens", &EyeSettings::lens)
      .def_rw("no_fly", &EyeSettings::no_fly);
  e.def(
      "settings_problem",
      [](const EyeSettings& settings) {
        char message[160] = {0};
        return control::eye_settings_problem(settings, message, sizeof message) ? std::string(message) : std::string();
      },
      "settings"_a, "Why the core cannot render these settings ('' when it can).");

  nb::class_<EyeRenderer>(e, "EyeRenderer", "The eye's force law on a copy of the model (one thread).")
      .def(nb::init<const Model&, const EyeSettings&>(), "model"_a, "settings"_a)
      .def_prop_ro("settings", &EyeRenderer::settings)
      .def(
          "render",
          [](EyeRenderer& self, const Vec& q, const Vec& qd, std::optional<int64_t> time_ns) {
            EyeForces forces;
            if (!time_ns) self.reset();  // one state alone: no previous STATE, no prediction
            self.render(vec3(q), vec3(qd), time_ns.value_or(0), forces);
            return forces_dict(forces);
          },
          "q"_a, "qd"_a, "time_ns"_a = nb::none(),
          "The rendering of (q, qd) (a dict of tip, the forces, effort, geometry); with time_ns [ns], "
          "one STATE of a sequence (the prediction from the two calls before).")
      .def("reset", &EyeRenderer::reset, "Forget the previous STATE.")
      .def(
          "_time_renders",
          [](EyeRenderer& self, const std::vector<Vec>& q, const std::vector<Vec>& qd) {
            check_states(q, qd);
            std::vector<Vec3> qs(q.size()), qds(q.size());
            for (size_t k = 0; k < q.size(); ++k) {
              qs[k] = vec3(q[k]);
              qds[k] = vec3(qd[k]);
            }
            std::vector<int64_t> durations(q.size());
            EyeForces forces;
            {
              nb::gil_scoped_release release;
              for (size_t k = 0; k < qs.size(); ++k) {
                const int64_t start = monotonic_ns();
                self.render(qs[k], qds[k], static_cast<int64_t>(k) * 1000000, forces);
                durations[k] = monotonic_ns() - start;
              }
            }
            return durations;
          },
          "q"_a, "qd"_a, "Wall time [ns] of each render() (the benchmark's figure).")
      .def(
          "_allocations_during_renders",
          [](EyeRenderer& self, const std::vector<Vec>& q, const std::vector<Vec>& qd, bool self_test) -> long {
            check_states(q, qd);
            using Counter = long (*)();
            const auto counter = reinterpret_cast<Counter>(dlsym(RTLD_DEFAULT, "arash_alloc_count"));
            if (counter == nullptr) return -1;
            std::vector<Vec3> qs(q.size()), qds(q.size());
            for (size_t k = 0; k < q.size(); ++k) {
              qs[k] = vec3(q[k]);
              qds[k] = vec3(qd[k]);
            }
            EyeForces forces;
            const long before = counter();
            for (size_t k = 0; k < qs.size(); ++k)
              self.render(qs[k], qds[k], static_cast<int64_t>(k) * 1000000, forces);
            if (self_test) {
              volatile double* probe = new double[16];  // the probe's own check: one it must see
              probe[0] = 1.0;
              delete[] probe;
            }
            return counter() - before;
          },
          "q"_a, "qd"_a, "self_test"_a = false,
          "Heap allocations counted by the preloaded test shim while rendering (-1: no shim).");
}

}  // namespace arash::bind
