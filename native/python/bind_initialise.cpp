// Bindings of the initial-pose stage: body model, silhouette database,
// per-frame initial pose. Conversions only; the work runs without the GIL.
#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include "bindings.h"
#include "conversions.h"
#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/initialise/silhouette_database.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/pipeline/initial_pose_job.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/take/take_io.h"

namespace py = pybind11;
namespace fs = std::filesystem;
using namespace kagemusha;
using kagemusha::python::json_to_python;
using kagemusha::python::python_to_json;
using kagemusha::python::joints_list;
using kagemusha::python::shape_arg;

namespace {

using MaskArray = py::array_t<uint8_t, py::array::c_style | py::array::forcecast>;

py::dict entry_dict(const SilhouetteDatabase& db, int i) {
  const DatabaseEntry& e = db.entry(static_cast<size_t>(i));
  py::dict d;
  d["index"] = i;
  d["pose_id"] = e.pose_id;
  d["family"] = pose_family_name(e.family);
  d["yaw"] = e.view.yaw;
  d["elevation"] = e.view.elevation;
  d["pose"] = json_to_python(pose_to_json(e.pose));
  return d;
}

py::dict initial_pose_dict(const InitialPose& r, const BodyShape& shape, const CameraModel& camera,
                           const SilhouetteDatabase& db) {
  py::dict d;
  py::list matches;
  for (const DatabaseMatch& m : r.matches) matches.append(py::make_tuple(m.entry, m.distance));
  d["matches"] = matches;
  d["entry"] = entry_dict(db, r.entry);
  d["family"] = pose_family_name(r.family);
  const BodyPose matched_world = pose_camera_to_world(r.matched, camera);
  const BodyPose refined_world = pose_camera_to_world(r.refined, camera);
  d["matched_pose"] = json_to_python(pose_to_json(matched_world));
  d["refined_pose"] = json_to_python(pose_to_json(refined_world));
  d["matched_joints"] = joints_list(shape, matched_world);
  d["refined_joints"] = joints_list(shape, refined_world);
  d["joint_names"] = cmu_joint_names();
  d["has_alternative"] = r.has_alternative;
  d["facing_swapped"] = r.facing_swapped;
  d["keypoint_error"] = r.keypoint_error;
  d["twin_chosen"] = r.twin_chosen;
  d["reading_keypoint_errors"] = r.reading_keypoint_errors;
  d["world_error"] = r.world_error;
  if (r.has_keypoint_pose) {
    const BodyPose lifted_world = pose_camera_to_world(r.keypoint_pose, camera);
    d["keypoint_pose"] = json_to_python(pose_to_json(lifted_world));
    d["keypoint_pose_joints"] = joints_list(shape, lifted_world);
  }
  if (r.has_alternative) {
    const BodyPose alternative_world = pose_camera_to_world(r.alternative, camera);
    d["alternative_pose"] = json_to_python(pose_to_json(alternative_world));
    d["alternative_joints"] = joints_list(shape, alternative_world);
    d["iou_alternative"] = r.iou_alternative;
  }
  py::dict parts;
  for (int i = 0; i < kPartCount; ++i) {
    const PartEstimate& p = r.parts[i];
    py::dict pd;
    pd["observed"] = p.observed;
    pd["confidence"] = p.confidence;
    pd["mahalanobis"] = p.mahalanobis;
    pd["candidate_lines"] = p.candidate_lines;
    if (p.observed) pd["line"] = py::make_tuple(p.line.start.x(), p.line.start.y(), p.line.end.x(), p.line.end.y());
    parts[part_name(static_cast<Part>(i))] = pd;
  }
  d["parts"] = parts;
  d["match_distance"] = r.match_distance;
  d["iou_matched"] = r.iou_matched;
  d["iou_refined"] = r.iou_refined;
  d["confidence"] = r.confidence;
  d["spread_m"] = r.spread_m;
  d["truncated"] = r.truncated;
  d["seconds_match"] = r.seconds_match;
  d["seconds_ekf"] = r.seconds_ekf;
  return d;
}

}  // namespace

namespace kagemusha::python {

py::list joints_list(const BodyShape& shape, const BodyPose& pose) {
  py::list out;
  for (const Eigen::Vector3d& j : cmu_joints(shape, forward_kinematics(shape, pose))) out.append(py::make_tuple(j.x(), j.y(), j.z()));
  return out;
}

BodyShape shape_arg(const py::object& shape) {
  if (shape.is_none()) return BodyShape::standard_adult();
  if (py::isinstance<py::float_>(shape) || py::isinstance<py::int_>(shape)) return BodyShape::standard_adult(shape.cast<double>());
  return shape_from_json(python_to_json(shape), "body shape");
}

}  // namespace kagemusha::python

void bind_initialise(py::module_& m) {
  m.def("default_database_path", [] { return default_database_path().string(); },
        "Where the silhouette database is cached ($KAGEMUSHA_DATABASE overrides).");
  m.def(
      "load_database",
      [](const std::string& path, const py::object& progress) {
        return python::run_without_gil(progress,
                                       [&](const ProgressCallback& cb) { return load_or_build_database(path, cb); });
      },
      py::arg("path") = "", py::arg("progress") = nullptr,
      "The silhouette database at path (default: the cached one, built on first use).");
  m.def(
      "estimate_take_initial_pose",
      [](const fs::path& take, const fs::path& output, const std::string& database, double height, int stride,
         double confident, bool run_ekf, bool refine_lengths, bool resolve_facing, double pose_prior, bool keypoints,
         bool keypoint_lines, bool keypoint_fit, double keypoint_twin_margin, double keypoint_agreement,
         bool keypoint_lift, double keypoint_lift_threshold, const py::object& progress) {
        InitialPoseJobOptions o;
        o.take = take;
        o.output_take = output;
        o.database = database;
        o.height = height;
        o.stride = stride;
        o.confident = confident;
        o.settings.run_ekf = run_ekf;
        o.clip.refine_lengths = refine_lengths;
        o.clip.resolve_facing = resolve_facing;
        o.settings.prior_weight = pose_prior;
        o.settings.use_keypoints = keypoints;
        o.settings.keypoint_lines = keypoint_lines;
        o.settings.keypoint_fit = keypoint_fit;
        o.settings.keypoint_twin_margin = keypoint_twin_margin;
        o.settings.keypoint_agreement = keypoint_agreement;
        o.settings.keypoint_lift = keypoint_lift;
        o.settings.keypoint_lift_threshold = keypoint_lift_threshold;
        const InitialPoseJobReport report =
            python::run_without_gil(progress, [&](const ProgressCallback& cb) { return run_initial_pose_job(o, cb); });
        return json_to_python(report.to_json());
      },
      py::arg("take"), py::arg("output") = "", py::arg("database") = "", py::arg("height") = 0.0,
      py::arg("stride") = 1, py::arg("confident") = InitialPoseJobOptions{}.confident, py::arg("run_ekf") = true,
      py::arg("refine_lengths") = true, py::arg("resolve_facing") = true,
      py::arg("pose_prior") = InitialPoseSettings{}.prior_weight, py::arg("keypoints") = true,
      py::arg("keypoint_lines") = InitialPoseSettings{}.keypoint_lines,
      py::arg("keypoint_fit") = InitialPoseSettings{}.keypoint_fit,
      py::arg("keypoint_twin_margin") = InitialPoseSettings{}.keypoint_twin_margin,
      py::arg("keypoint_agreement") = InitialPoseSettings{}.keypoint_agreement,
      py::arg("keypoint_lift") = InitialPoseSettings{}.keypoint_lift,
      py::arg("keypoint_lift_threshold") = InitialPoseSettings{}.keypoint_lift_threshold, py::arg("progress") = nullptr,
      "Initial pose of every frame of a take (silhouette database + EKF, the person's height and limb lengths, "
      "front/back by continuity; the frames' keypoints, where the take has them, choose among the readings and "
      "join the EKF's lines, and their 3D guess gives a keypoint pose where the reading disagrees with it); "
      "rewrites the take (or writes output).");
  m.def(
      "set_take_frame_pose",
      [](const fs::path& take, int frame, const py::object& pose) {
        const nlohmann::json j = python_to_json(pose);
        py::gil_scoped_release release;
        set_take_frame_pose(take, frame, j);
      },
      py::arg("take"), py::arg("frame"), py::arg("pose"),
      "Store a hand-made pose (take's world frame) as a frame's initial pose; flags it init_manual.");
  m.def(
      "body_rest_bones",
      [](const py::object& shape) {
        const BodyShape s = shape_arg(shape);
        const Kinematics kin = forward_kinematics(s, BodyPose{});
        py::list out;
        for (int i = 0; i < kPartCount; ++i) {
          const Part p = static_cast<Part>(i);
          py::dict d;
          d["name"] = part_name(p);
          d["parent"] = p == Part::kTorso ? py::object(py::none()) : py::object(py::str(part_name(parent_of(p))));
          d["head"] = py::make_tuple(kin.parts[i].joint.x(), kin.parts[i].joint.y(), kin.parts[i].joint.z());
          d["tail"] = py::make_tuple(kin.parts[i].end.x(), kin.parts[i].end.y(), kin.parts[i].end.z());
          const JointLimits& l = joint_limits(p);
          d["limits"] = py::make_tuple(l.lower, l.upper);
          out.append(d);
        }
        return out;
      },
      py::arg("shape") = py::none(),
      "The model's parts at rest in the body frame (x left, y up, z forward): name, parent, head, tail, limits.");
  m.def("body_shape", [](double height) { return json_to_python(shape_to_json(BodyShape::standard_adult(height))); },
        py::arg("height") = 1.70, "The standard adult body model of this height, as the take stores it.");
  m.def(
      "model_joints",
      [](const py::object& pose, const py::object& shape) {
        return joints_list(shape_arg(shape), pose_from_json(python_to_json(pose), "pose"));
      },
      py::arg("pose"), py::arg("shape") = py::none(), "The 14 CMU-named joints of a pose (its frame).");
  m.def(
      "model_part_ends",
      [](const py::object& pose, const py::object& shape) {
        const BodyShape s = shape_arg(shape);
        const Kinematics kin = forward_kinematics(s, pose_from_json(python_to_json(pose), "pose"));
        py::dict out;
        for (int i = 0; i < kPartCount; ++i) {
          const PartFrame& f = kin.parts[static_cast<size_t>(i)];
          out[part_name(part_from_index(i))] = py::make_tuple(std::vector<double>{f.joint.x(), f.joint.y(), f.joint.z()},
                                                              std::vector<double>{f.end.x(), f.end.y(), f.end.z()});
        }
        return out;
      },
      py::arg("pose"), py::arg("shape") = py::none(),
      "Every part's joint and the far end of its bone, {part name: (joint, end)}, in the pose's frame: which way a "
      "foot, a hand or the head points.");
  m.def("cmu_joint_names", &cmu_joint_names);
  m.def(
      "fit_pose_to_keypoints",
      [](const py::object& pose, const CameraModel& camera, const py::object& keypoints, const py::object& shape,
         double person_height_px, double min_visibility, int iterations) {
        const BodyShape s = shape_arg(shape);
        const BodyPose start = pose_world_to_camera(pose_from_json(python_to_json(pose), "pose"), camera);
        const BodyKeypoints k = keypoints_from_json(python_to_json(keypoints), "keypoints");
        const CameraModel frame = camera_frame_of(camera);
        BodyPose fitted;
        double before = 0, after = 0;
        {
          py::gil_scoped_release release;
          fitted = fit_pose_to_keypoints(s, start, frame, k, person_height_px, min_visibility, iterations);
          before = keypoint_error(s, start, frame, k, person_height_px, min_visibility);
          after = keypoint_error(s, fitted, frame, k, person_height_px, min_visibility);
        }
        py::dict d;
        d["pose"] = json_to_python(pose_to_json(pose_camera_to_world(fitted, camera)));
        d["error_before"] = before;
        d["error_after"] = after;
        return d;
      },
      py::arg("pose"), py::arg("camera"), py::arg("keypoints"), py::arg("shape") = py::none(),
      py::arg("person_height_px") = 0.0, py::arg("min_visibility") = InitialPoseSettings{}.keypoint_min_visibility,
      py::arg("iterations") = 10,
      "A pose (the camera's world frame) fitted onto a frame's keypoints (full-resolution pixels), held near where it "
      "starts; with the keypoint error (share of person_height_px) before and after.");
  m.def(
      "render_model_mask",
      [](const py::object& pose, const CameraModel& camera, const py::object& shape) {
        const BodyShape s = shape_arg(shape);
        const BodyPose p = pose_from_json(python_to_json(pose), "pose");
        cv::Mat mask;
        {
          py::gil_scoped_release release;
          mask = render_model(s, forward_kinematics(s, p), camera).mask();
        }
        return python::mat_to_array(mask);
      },
      py::arg("pose"), py::arg("camera"), py::arg("shape") = py::none(),
      "The body model's silhouette (0/255) for a world-frame pose seen by camera.");
  m.def(
      "render_model_labels",
      [](const py::object& pose, const CameraModel& camera, const py::object& shape) {
        const BodyShape s = shape_arg(shape);
        const BodyPose p = pose_from_json(python_to_json(pose), "pose");
        return python::mat_to_array(render_model(s, forward_kinematics(s, p), camera).labels);
      },
      py::arg("pose"), py::arg("camera"), py::arg("shape") = py::none(),
      "Part index per pixel (255: none) for a world-frame pose seen by camera.");

  py::class_<SilhouetteDatabase>(m, "SilhouetteDatabase",
                                 "Stored silhouettes of the body model with their pose parameters.")
      .def_static(
          "build",
          [](int poses, int yaws, std::vector<double> elevations, uint32_t seed, std::function<void(double)> progress) {
            DatabaseSpec spec;
            spec.poses = poses;
            spec.yaws = yaws;
            spec.elevations_deg = std::move(elevations);
            spec.seed = seed;
            SilhouetteDatabase::Progress callback;
            if (progress)
              callback = [&progress](double f) {
                py::gil_scoped_acquire acquire;
                progress(f);
              };
            py::gil_scoped_release release;
            return SilhouetteDatabase::build(spec, callback);
          },
          py::arg("poses") = DatabaseSpec{}.poses, py::arg("yaws") = DatabaseSpec{}.yaws,
          py::arg("elevations_deg") = DatabaseSpec{}.elevations_deg, py::arg("seed") = DatabaseSpec{}.seed,
          py::arg("progress") = nullptr)
      .def_static("load", &SilhouetteDatabase::load, py::arg("path"), py::call_guard<py::gil_scoped_release>())
      .def("save", &SilhouetteDatabase::save, py::arg("path"), py::call_guard<py::gil_scoped_release>())
      .def("__len__", &SilhouetteDatabase::size)
      .def("entry", [](const SilhouetteDatabase& db, int i) { return entry_dict(db, i); }, py::arg("index"))
      .def(
          "query",
          [](const SilhouetteDatabase& db, const MaskArray& mask, int k, bool exhaustive) {
            const cv::Mat mask_mat = python::array_to_mat(mask);
            std::vector<DatabaseMatch> matches;
            {
              py::gil_scoped_release release;
              const auto d = silhouette_descriptor(normalise_silhouette(mask_mat).mask);
              matches = exhaustive ? db.query_exhaustive(d, k) : db.query(d, k);
            }
            py::list out;
            for (const auto& x : matches) out.append(py::make_tuple(x.entry, x.distance));
            return out;
          },
          py::arg("mask"), py::arg("k") = 5, py::arg("exhaustive") = false,
          "Best k entries for a person mask: list of (entry index, distance in normalised pixels).");

  m.def(
      "estimate_initial_pose",
      [](const MaskArray& mask, const CameraModel& camera, const SilhouetteDatabase& db, const py::object& shape,
         bool run_ekf, int candidates, int work_person_size) {
        const cv::Mat mask_mat = python::array_to_mat(mask);
        const BodyShape s = shape_arg(shape);
        InitialPoseSettings settings;
        settings.run_ekf = run_ekf;
        settings.candidates = candidates;
        settings.work_person_size = work_person_size;
        InitialPose r;
        {
          py::gil_scoped_release release;
          r = estimate_initial_pose(mask_mat, camera, s, db, settings);
        }
        return initial_pose_dict(r, s, camera, db);
      },
      py::arg("mask"), py::arg("camera"), py::arg("database"), py::arg("shape") = py::none(),
      py::arg("run_ekf") = true, py::arg("candidates") = InitialPoseSettings{}.candidates,
      py::arg("work_person_size") = InitialPoseSettings{}.work_person_size,
      "Initial pose of the person in one frame (silhouette match + per-part EKF). Poses and joints are in the "
      "camera's world frame.");
  m.def(
      "initialise_clip",
      [](const std::vector<std::filesystem::path>& masks, const CameraModel& camera, const SilhouetteDatabase& db,
         const std::vector<int>& frames, double height, double confident, bool refine_lengths, bool resolve_facing,
         double pose_prior, const py::object& keypoints, bool keypoint_lines, bool keypoint_fit) {
        if (!frames.empty() && frames.size() != masks.size()) throw py::value_error("one frame number per mask");
        std::vector<int> numbers = frames;
        if (numbers.empty())
          for (size_t i = 0; i < masks.size(); ++i) numbers.push_back(static_cast<int>(i));
        ClipInitialPoseOptions o;
        o.height = height;
        o.confident = confident;
        o.refine_lengths = refine_lengths;
        o.resolve_facing = resolve_facing;
        o.settings.prior_weight = pose_prior;
        o.settings.keypoint_lines = keypoint_lines;
        o.settings.keypoint_fit = keypoint_fit;
        if (!keypoints.is_none()) {
          for (const py::handle& k : keypoints)
            o.keypoints.push_back(k.is_none() ? std::nullopt
                                              : std::optional<BodyKeypoints>(keypoints_from_json(python_to_json(k), "keypoints")));
          if (o.keypoints.size() != masks.size()) throw py::value_error("one keypoint set (or None) per mask");
        }
        ClipInitialPose r;
        {
          py::gil_scoped_release release;
          r = initialise_clip(numbers, [&](size_t k) { return read_mask_png(masks[k]); }, camera, db, o);
        }
        py::dict d;
        d["shape"] = json_to_python(shape_to_json(r.shape));
        d["height_source"] = r.height_source;
        d["length_scale"] = std::vector<double>(r.length_scale.begin(), r.length_scale.end());
        d["length_frames"] = r.length_frames;
        d["first_pass_confident"] = r.first_pass_confident;
        d["facing_swaps"] = r.facing_swaps;
        d["warnings"] = r.warnings;
        py::list estimates;
        for (const InitialPose& e : r.estimates) estimates.append(initial_pose_dict(e, r.shape, camera, db));
        d["estimates"] = estimates;
        return d;
      },
      py::arg("masks"), py::arg("camera"), py::arg("database"), py::arg("frames") = std::vector<int>{},
      py::arg("height") = 0.0, py::arg("confident") = ClipInitialPoseOptions{}.confident,
      py::arg("refine_lengths") = true, py::arg("resolve_facing") = true,
      py::arg("pose_prior") = InitialPoseSettings{}.prior_weight, py::arg("keypoints") = py::none(),
      py::arg("keypoint_lines") = InitialPoseSettings{}.keypoint_lines,
      py::arg("keypoint_fit") = InitialPoseSettings{}.keypoint_fit,
      "Initial poses of a clip's masks (PNG files, time order): per-frame match + EKF, height from the floor, limb "
      "lengths from the silhouettes, front/back by continuity. Poses and joints in the camera's world frame.");
}
