// Bindings of the motion stage: physics re-simulation of a pose sequence
// (changed body mass, a carried load). Poses and shapes cross the boundary in
// their take JSON form.
#include <pybind11/functional.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include "bindings.h"
#include "conversions.h"
#include "kagemusha/motion/physics.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/util/errors.h"

namespace py = pybind11;
using namespace kagemusha;
using kagemusha::python::json_to_python;
using kagemusha::python::python_to_json;

namespace {

// Settings problems are the caller's argument errors: ValueError naming the key.
PhysicsSettings settings_arg(const py::dict& settings) {
  try {
    return physics_settings_from_json(python_to_json(settings));
  } catch (const InputError& e) {
    throw py::value_error(e.what());
  }
}

std::vector<BodyPose> poses_arg(const std::vector<py::object>& poses) {
  std::vector<BodyPose> out;
  out.reserve(poses.size());
  for (size_t k = 0; k < poses.size(); ++k)
    out.push_back(pose_from_json(python_to_json(poses[k]), "poses[" + std::to_string(k) + "]"));
  return out;
}

py::dict masses_dict(const std::array<double, kPartCount>& masses) {
  py::dict d;
  for (int i = 0; i < kPartCount; ++i) d[part_name(static_cast<Part>(i))] = masses[i];
  return d;
}

std::vector<double> scaled(const std::vector<double>& v, double factor) {
  std::vector<double> out(v);
  for (double& x : out) x *= factor;
  return out;
}

std::vector<double> degrees(const std::vector<double>& radians) { return scaled(radians, 180.0 / 3.14159265358979323846); }

py::dict result_dict(const PhysicsResult& r) {
  py::list poses;
  for (const BodyPose& p : r.poses) poses.append(json_to_python(pose_to_json(p)));
  py::dict masses = masses_dict(r.part_mass_kg);
  masses["load"] = r.load_kg;
  py::dict d;
  d["poses"] = poses;
  d["joint_error_mm"] = scaled(r.joint_error_m, 1000.0);
  d["mean_joint_error_mm"] = r.mean_joint_error_m * 1000.0;
  d["max_joint_error_mm"] = r.max_joint_error_m * 1000.0;
  d["mean_assist_force_n"] = r.mean_assist_force_n;
  d["max_assist_force_n"] = r.max_assist_force_n;
  d["mean_assist_torque_nm"] = r.mean_assist_torque_nm;
  d["mean_assist_lift_n"] = r.mean_assist_lift_n;
  d["seconds"] = r.seconds;
  d["simulated_seconds"] = r.simulated_seconds;
  d["steps"] = r.steps;
  d["masses_kg"] = masses;
  d["body_mass_kg"] = r.body_mass_kg;
  d["up"] = std::vector<double>{r.up.x(), r.up.y(), r.up.z()};
  d["floor_height"] = r.floor_height;
  d["floor_normal"] = std::vector<double>{r.floor_normal.x(), r.floor_normal.y(), r.floor_normal.z()};
  d["balance_pitch_deg"] = degrees(r.balance_pitch_rad);
  d["trunk_lean_deg"] = degrees(r.trunk_lean_rad);
  d["reference_trunk_lean_deg"] = degrees(r.reference_trunk_lean_rad);
  d["pelvis_height_m"] = r.pelvis_height_m;
  d["reference_pelvis_height_m"] = r.reference_pelvis_height_m;
  d["support"] = r.support;
  return d;
}

}  // namespace

void bind_motion(py::module_& m) {
  m.def(
      "simulate_motion",
      [](const py::object& shape, const std::vector<py::object>& poses, double fps, const py::dict& settings,
         const py::object& progress) {
        const BodyShape s = python::shape_arg(shape);
        const std::vector<BodyPose> reference = poses_arg(poses);
        const PhysicsSettings physics = settings_arg(settings);
        const PhysicsResult r =
            python::run_without_gil(progress, [&](const ProgressCallback& cb) {
              return simulate_motion(s, reference, fps, physics, cb);
            });
        return result_dict(r);
      },
      py::arg("shape"), py::arg("poses"), py::arg("fps"), py::arg("settings") = py::dict(),
      py::arg("progress") = py::none(),
      "Re-simulate a pose sequence with physics (MuJoCo): the body of `shape` (a take's body_model) follows "
      "`poses` (pose dicts at `fps`) with changed masses or a load as `settings` say. progress(fraction, message) "
      "may return False to cancel. Returns poses, joint_error_mm, masses_kg and diagnostics.");
  m.def(
      "segment_masses",
      [](const py::object& shape, double total_mass_kg) {
        return masses_dict(segment_masses(python::shape_arg(shape), total_mass_kg));
      },
      py::arg("shape") = py::none(), py::arg("total_mass_kg") = 0.0,
      "Part masses (kg) from de Leva's (1996) segment table; total_mass_kg 0: BMI 22 for the shape's height.");
  m.def(
      "physics_setting_names", [] { return physics_setting_names(); },
      "The keys simulate_motion's settings dict accepts.");
}
