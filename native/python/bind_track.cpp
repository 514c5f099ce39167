// Bindings of the tracking stage: the frame-to-frame tracker (for benchmarks
// and experiments) and the tracking job over a take. Poses cross the boundary
// in the camera's world frame, as the take stores them.
#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <optional>

#include <opencv2/imgproc.hpp>

#include "bindings.h"
#include "conversions.h"
#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/keypoints/keypoint_detector.h"
#include "kagemusha/silhouette/person_check.h"
#include "kagemusha/model/body_mesh.h"
#include "kagemusha/model/joint_fit.h"
#include "kagemusha/model/pose_prior.h"
#include "kagemusha/pipeline/keypoint_job.h"
#include "kagemusha/pipeline/texture_job.h"
#include "kagemusha/pipeline/tracking_job.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/take/mesh_io.h"
#include "kagemusha/track/flow_tracker.h"
#include "kagemusha/track/shape_refinement.h"
#include "kagemusha/track/surface_fit.h"
#include "kagemusha/util/errors.h"

namespace py = pybind11;
using namespace kagemusha;
using kagemusha::python::json_to_python;
using kagemusha::python::python_to_json;

namespace {

using ImageArray = py::array_t<uint8_t, py::array::c_style | py::array::forcecast>;

// `model`, or the installed keypoint model when it is "" (FileError when there is none).
std::filesystem::path keypoint_model_path(const std::string& model) {
  if (!model.empty()) return model;
  if (const auto found = KeypointDetector::default_model()) return *found;
  throw FileError("no keypoint model: run tools/setup_keypoints.py (or pass model=PATH)");
}

PartPointTarget part_point_target(const py::dict& d) {
  for (const char* key : {"part", "local", "target"})
    if (!d.contains(key)) throw py::value_error(std::string("extra target: missing '") + key + "'");
  PartPointTarget t;
  t.part = part_from_name(d["part"].cast<std::string>());
  t.local = d["local"].cast<Eigen::Vector3d>();
  t.target = d["target"].cast<Eigen::Vector3d>();
  if (d.contains("weight")) t.weight = d["weight"].cast<double>();
  return t;
}

SurfaceFitSettings surface_settings(const py::dict& d, SurfaceFitSettings s = {}) {
  for (const auto& [key, value] : d) {
    const std::string k = key.cast<std::string>();
    if (k == "rounds") s.rounds = value.cast<int>();
    else if (k == "smoothness") s.smoothness = value.cast<double>();
    else if (k == "max_inward") s.max_inward = value.cast<double>();
    else if (k == "max_outward") s.max_outward = value.cast<double>();
    else if (k == "search_px") s.search_px = value.cast<double>();
    else if (k == "rim_facing") s.rim_facing = value.cast<double>();
    else if (k == "min_observations") s.min_observations = value.cast<int>();
    else throw py::key_error("unknown surface-fit setting '" + k + "'");
  }
  return s;
}

// The per-frame surface fit's settings: the clip fit's keys plus temporal_sigma,
// over the preset "masks" names ("computed", the default, or "mattes"). An
// empty dict leaves the choice to the tracking job (by the take's masks).
std::optional<FrameSurfaceSettings> frame_surface_settings(const py::dict& d) {
  if (d.empty()) return std::nullopt;
  FrameSurfaceSettings s;
  if (d.contains("masks")) {
    const std::string masks = d["masks"].cast<std::string>();
    if (masks == "mattes") s = FrameSurfaceSettings::for_mattes();
    else if (masks != "computed") throw py::value_error("frame_surface masks must be 'computed' or 'mattes', not '" + masks + "'");
  }
  py::dict fit;
  for (const auto& [key, value] : d) {
    const std::string k = key.cast<std::string>();
    if (k == "temporal_sigma") s.temporal_sigma = value.cast<double>();
    else if (k != "masks") fit[key] = value;
  }
  s.fit = surface_settings(fit, s.fit);
  return s;
}

py::array_t<float> vectors_array(const std::vector<Eigen::Vector3f>& v) {
  py::array_t<float> out({static_cast<py::ssize_t>(v.size()), py::ssize_t{3}});
  auto o = out.mutable_unchecked<2>();
  for (size_t i = 0; i < v.size(); ++i)
    for (int k = 0; k < 3; ++k) o(i, k) = v[i][k];
  return out;
}

TrackerSettings tracker_settings(const py::dict& d) {
  TrackerSettings s;
  for (const auto& [key, value] : d) {
    const std::string k = key.cast<std::string>();
    if (k == "pyramid_levels") s.pyramid_levels = value.cast<int>();
    else if (k == "iterations_per_level") s.iterations_per_level = value.cast<int>();
    else if (k == "use_silhouette") s.use_silhouette = value.cast<bool>();
    else if (k == "pose_prior_weight") s.pose_prior_weight = value.cast<double>();
    else if (k == "limb_search") s.limb_search = value.cast<bool>();
    else if (k == "reselect_outline") s.reselect_outline = value.cast<bool>();
    else if (k == "silhouette_reach") s.silhouette_reach = value.cast<double>();
    else if (k == "mask_to_model") s.mask_to_model = value.cast<bool>();
    else if (k == "silhouette_weight") s.silhouette_weight = value.cast<double>();
    else if (k == "silhouette_sigma") s.silhouette_sigma = value.cast<double>();
    else if (k == "intensity_sigma") s.intensity_sigma = value.cast<double>();
    else if (k == "huber") s.huber = value.cast<double>();
    else if (k == "sigma_root_position") s.sigma_root_position = value.cast<double>();
    else if (k == "detection_sigma") s.detection_sigma = value.cast<double>();
    else if (k == "detection_gate") s.detection_gate = value.cast<double>();
    else if (k == "predict") s.predict = value.cast<double>();
    else if (k == "sigma_root_depth") s.sigma_root_depth = value.cast<double>();
    else if (k == "sigma_root_rotation") s.sigma_root_rotation = value.cast<double>();
    else if (k == "sigma_joint") s.sigma_joint = value.cast<double>();
    else if (k == "sigma_extremity") s.sigma_extremity = value.cast<double>();
    else if (k == "keypoint_weight") s.keypoint_weight = value.cast<double>();
    else if (k == "keypoint_sigma") s.keypoint_sigma = value.cast<double>();
    else if (k == "keypoint_min_visibility") s.keypoint_min_visibility = value.cast<double>();
    else if (k == "world_keypoint_weight") s.world_keypoint_weight = value.cast<double>();
    else if (k == "world_keypoint_sigma") s.world_keypoint_sigma = value.cast<double>();
    else throw py::key_error("unknown tracker setting '" + k + "'");
  }
  return s;
}

cv::Mat optional_mat(const py::object& a) {
  return a.is_none() ? cv::Mat() : python::array_to_mat(a.cast<ImageArray>());
}

// The tracker with world-frame poses at its Python face.
class PyTracker {
 public:
  PyTracker(const py::object& shape, const CameraModel& camera, double work_scale, const py::dict& settings)
      : shape_(python::shape_arg(shape)), camera_(camera), tracker_(shape_, camera, work_scale, tracker_settings(settings)) {}

  void reset(const ImageArray& image, const py::object& mask, const py::object& pose) {
    const cv::Mat img = python::array_to_mat(image), m = optional_mat(mask);
    const BodyPose world = pose_from_json(python_to_json(pose), "pose");
    py::gil_scoped_release release;
    tracker_.reset(tracker_.prepare(img, m), pose_world_to_camera(world, camera_));
  }

  void set_shape(const py::object& shape) {
    shape_ = python::shape_arg(shape);
    tracker_.set_shape(shape_);
  }

  py::dict track(const ImageArray& image, const py::object& mask, const py::object& detection, double confidence) {
    const cv::Mat img = python::array_to_mat(image), m = optional_mat(mask);
    std::optional<BodyPose> det;
    if (!detection.is_none())
      det = pose_world_to_camera(pose_from_json(python_to_json(detection), "detection"), camera_);
    TrackStep s;
    {
      py::gil_scoped_release release;
      s = tracker_.track(tracker_.prepare(img, m), det ? &*det : nullptr, confidence);
    }
    const BodyPose world = pose_camera_to_world(s.pose, camera_);
    py::dict d;
    d["pose"] = json_to_python(pose_to_json(world));
    d["joints"] = python::joints_list(shape_, world);
    d["iou"] = s.iou;
    d["flow_points"] = s.flow_points;
    d["outline_points"] = s.outline_points;
    d["flow_residual"] = s.flow_residual;
    d["detection_used"] = s.detection_used;
    return d;
  }

 private:
  BodyShape shape_;
  CameraModel camera_;
  FlowTracker tracker_;
};

py::dict mesh_dict(const BodyMesh& mesh) {
  const auto rows = [](auto n, auto width) { return py::array_t<float>({static_cast<py::ssize_t>(n), static_cast<py::ssize_t>(width)}); };
  py::array_t<float> positions = rows(mesh.positions.size(), 3), normals = rows(mesh.positions.size(), 3);
  py::array_t<float> weights = rows(mesh.positions.size(), 4), uv = rows(mesh.triangles.size() * 3, 2);
  py::array_t<int32_t> triangles({static_cast<py::ssize_t>(mesh.triangles.size()), py::ssize_t{3}});
  py::array_t<int32_t> weight_parts({static_cast<py::ssize_t>(mesh.positions.size()), py::ssize_t{4}});
  py::array_t<int32_t> triangle_part(static_cast<py::ssize_t>(mesh.triangles.size()));
  auto P = positions.mutable_unchecked<2>(), N = normals.mutable_unchecked<2>(), W = weights.mutable_unchecked<2>();
  auto U = uv.mutable_unchecked<2>();
  auto T = triangles.mutable_unchecked<2>(), WP = weight_parts.mutable_unchecked<2>();
  auto TP = triangle_part.mutable_unchecked<1>();
  for (size_t v = 0; v < mesh.positions.size(); ++v)
    for (int k = 0; k < 4; ++k) {
      if (k < 3) {
        P(v, k) = mesh.positions[v][k];
        N(v, k) = mesh.normals[v][k];
      }
      W(v, k) = mesh.weights[v][k];
      WP(v, k) = mesh.weight_parts[v][k];
    }
  for (size_t t = 0; t < mesh.triangles.size(); ++t) {
    TP(t) = mesh.triangle_part[t];
    for (int c = 0; c < 3; ++c) {
      T(t, c) = mesh.triangles[t][c];
      U(3 * t + c, 0) = mesh.corner_uv[t][c].x();
      U(3 * t + c, 1) = mesh.corner_uv[t][c].y();
    }
  }
  py::dict d;
  d["positions"] = positions;
  d["normals"] = normals;
  d["triangles"] = triangles;
  d["corner_uv"] = uv;
  d["triangle_part"] = triangle_part;
  d["weight_parts"] = weight_parts;
  d["weights"] = weights;
  d["bind_pose"] = json_to_python(pose_to_json(mesh.bind_pose));
  return d;
}

// A shape refinement (widths or lengths) of world-frame poses and their
// masks, without the GIL; `scale` names the refinement's per-part factors.
template <typename Refinement, typename Refine>
py::dict refine_shape(const py::object& shape, const std::vector<py::object>& poses, const std::vector<ImageArray>& masks,
                      const CameraModel& camera, const char* scale_key,
                      std::array<double, kPartCount> Refinement::*scale, Refine refine) {
  if (poses.size() != masks.size()) throw py::value_error("one mask per pose");
  std::vector<ShapeSample> samples;
  for (size_t i = 0; i < poses.size(); ++i)
    samples.push_back({pose_world_to_camera(pose_from_json(python_to_json(poses[i]), "pose"), camera),
                       python::array_to_mat(masks[i])});
  const BodyShape base = python::shape_arg(shape);
  Refinement r;
  {
    py::gil_scoped_release release;
    r = refine(base, samples, camera_frame_of(camera));
  }
  py::dict d;
  d["shape"] = json_to_python(shape_to_json(r.shape));
  d["iou_before"] = r.iou_before;
  d["iou_after"] = r.iou_after;
  d[scale_key] = std::vector<double>((r.*scale).begin(), (r.*scale).end());
  return d;
}

}  // namespace

void bind_track(py::module_& m) {
  py::class_<PyTracker>(m, "FlowTracker",
                        "Model-based optical-flow tracker (claim 1's motion estimation); poses in the camera's world frame.")
      .def(py::init<const py::object&, const CameraModel&, double, const py::dict&>(), py::arg("shape"),
           py::arg("camera"), py::arg("work_scale") = 1.0, py::arg("settings") = py::dict())
      .def("reset", &PyTracker::reset, py::arg("image"), py::arg("mask"), py::arg("pose"),
           "Start on a frame (BGR or grey, full size) whose pose is known.")
      .def("set_shape", &PyTracker::set_shape, py::arg("shape"), "Go on with another body shape (a take's body_model).")
      .def("track", &PyTracker::track, py::arg("image"), py::arg("mask") = py::none(),
           py::arg("detection") = py::none(), py::arg("confidence") = 1.0,
           "Follow the body into the next frame: dict with pose, joints, iou, flow_points, outline_points.");
  m.def(
      "fit_pose_to_joints",
      [](const std::vector<Eigen::Vector3d>& joints, const py::object& shape, const py::object& start,
         const std::vector<double>& weights, const std::vector<py::dict>& extra, int iterations) {
        const BodyShape s = shape.is_none() ? shape_fitted_to_joints(joints) : python::shape_arg(shape);
        BodyPose start_pose;
        if (!start.is_none()) start_pose = pose_from_json(python_to_json(start), "start pose");
        JointFitOptions options;
        options.joint_weights = weights;
        options.iterations = iterations;
        for (const py::dict& e : extra) options.extra_targets.push_back(part_point_target(e));
        JointFit fit;
        {
          py::gil_scoped_release release;
          fit = fit_pose_to_joints(s, joints, start.is_none() ? nullptr : &start_pose, options);
        }
        py::dict d;
        d["pose"] = json_to_python(pose_to_json(fit.pose));
        d["shape"] = json_to_python(shape_to_json(s));
        d["rms_m"] = fit.rms_m;
        d["joints"] = python::joints_list(s, fit.pose);
        return d;
      },
      py::arg("joints"), py::arg("shape") = py::none(), py::arg("start") = py::none(),
      py::arg("weights") = std::vector<double>{}, py::arg("extra") = std::vector<py::dict>{},
      py::arg("iterations") = 40,
      "Body-model pose whose 14 CMU joints fit the given ones (shape: None = scaled to them). weights: 14 "
      "per-joint weights; extra: [{'part', 'local' [3] in the part's frame, 'target' [3], 'weight'}].");
  m.def(
      "pose_prior_cost",
      [](const py::object& pose) { return pose_prior_term(pose_from_json(python_to_json(pose), "pose"), false).cost; },
      py::arg("pose"),
      "The learned joint-angle prior's cost of a pose (-log density less that of the highest component's peak; see "
      "tools/build_pose_prior.py).");
  m.def(
      "pose_limit_violation",
      [](const py::object& pose) { return limit_violation(pose_from_json(python_to_json(pose), "pose")); },
      py::arg("pose"), "Largest amount (radians) by which any joint of the pose exceeds its anatomical limits.");
  m.def(
      "clamp_pose_to_limits",
      [](const py::object& pose) {
        const py::dict in = pose.cast<py::dict>();
        py::dict out = json_to_python(pose_to_json(clamp_to_limits(pose_from_json(python_to_json(pose), "pose"))));
        for (const auto& [key, value] : in)  // keep confidence, source, ... as they were
          if (!out.contains(key)) out[key] = value;
        return out;
      },
      py::arg("pose"), "The pose with every joint clamped into its anatomical limits.");
  m.def(
      "refine_part_widths",
      [](const py::object& shape, const std::vector<py::object>& poses, const std::vector<ImageArray>& masks,
         const CameraModel& camera) {
        return refine_shape(shape, poses, masks, camera, "width_scale", &WidthRefinement::width_scale,
                            [](const BodyShape& b, const std::vector<ShapeSample>& s, const CameraModel& c) {
                              return refine_part_widths(b, s, c);
                            });
      },
      py::arg("shape"), py::arg("poses"), py::arg("masks"), py::arg("camera"),
      "Scale the parts' cross-sections so the model's silhouettes (world-frame poses) fit the masks.");
  m.def(
      "refine_part_lengths",
      [](const py::object& shape, const std::vector<py::object>& poses, const std::vector<ImageArray>& masks,
         const CameraModel& camera) {
        return refine_shape(shape, poses, masks, camera, "length_scale", &LengthRefinement::length_scale,
                            [](const BodyShape& b, const std::vector<ShapeSample>& s, const CameraModel& c) {
                              return refine_part_lengths(b, s, c);
                            });
      },
      py::arg("shape"), py::arg("poses"), py::arg("masks"), py::arg("camera"),
      "Scale the limbs' bone lengths so the model's silhouettes (world-frame poses) fit the masks.");
  m.def(
      "build_body_mesh",
      [](const py::object& shape, double cell) {
        const BodyShape s = python::shape_arg(shape);
        BodyMeshSpec spec;
        spec.cell = cell;
        BodyMesh mesh;
        {
          py::gil_scoped_release release;
          mesh = build_body_mesh(s, spec);
        }
        return mesh_dict(mesh);
      },
      py::arg("shape") = py::none(), py::arg("cell") = 0.012,
      "The body surface both halves share (bind pose, body frame): positions, normals, triangles, per-corner "
      "atlas UVs, per-triangle part, four skin weights per vertex.");
  m.def(
      "read_body_mesh", [](const std::filesystem::path& path) { return mesh_dict(read_body_mesh(path)); },
      py::arg("path"), "A take's body mesh file (body_mesh.kgmesh), as build_body_mesh returns it.");
  m.def(
      "pose_body_mesh",
      [](const std::filesystem::path& path, const py::object& shape, const py::object& pose,
         const std::optional<std::vector<float>>& offsets) {
        const BodyMesh mesh = read_body_mesh(path);
        const BodyShape s = python::shape_arg(shape);
        const BodyPose p = pose_from_json(python_to_json(pose), "pose");
        std::vector<Eigen::Vector3f> positions, normals;
        {
          py::gil_scoped_release release;
          if (offsets) pose_body_mesh(s, mesh, p, *offsets, positions, normals);
          else pose_body_mesh(s, mesh, p, positions, normals);
        }
        return py::make_tuple(vectors_array(positions), vectors_array(normals));
      },
      py::arg("path"), py::arg("shape"), py::arg("pose"), py::arg("offsets") = py::none(),
      "The mesh skinned to a pose (the take's world frame when the pose is a take's): (positions, normals); "
      "offsets: metres along each vertex's normal first (one frame's surface, read_frame_surfaces).");
  m.def(
      "read_frame_surfaces",
      [](const std::filesystem::path& path) {
        const FrameSurfaceOffsets s = read_frame_surfaces(path);
        const size_t vertices = s.offsets.empty() ? 0 : s.offsets.front().size();
        py::array_t<float> out({static_cast<py::ssize_t>(s.offsets.size()), static_cast<py::ssize_t>(vertices)});
        auto o = out.mutable_unchecked<2>();
        for (size_t f = 0; f < s.offsets.size(); ++f)
          for (size_t v = 0; v < vertices; ++v) o(f, v) = s.offsets[f][v];
        return py::make_tuple(s.first_frame, out);
      },
      py::arg("path"),
      "A take's per-frame surfaces (surface_frames.kgsurf): (first source frame, offsets frames x vertices, "
      "metres along the body mesh's normals).");
  m.def(
      "write_frame_surfaces",
      [](const std::filesystem::path& path, int first_frame, const py::array_t<float, py::array::c_style | py::array::forcecast>& offsets) {
        if (offsets.ndim() != 2) throw py::value_error("offsets must be frames x vertices");
        FrameSurfaceOffsets s;
        s.first_frame = first_frame;
        auto o = offsets.unchecked<2>();
        s.offsets.assign(static_cast<size_t>(o.shape(0)), std::vector<float>(static_cast<size_t>(o.shape(1))));
        for (py::ssize_t f = 0; f < o.shape(0); ++f)
          for (py::ssize_t v = 0; v < o.shape(1); ++v) s.offsets[static_cast<size_t>(f)][static_cast<size_t>(v)] = o(f, v);
        write_frame_surfaces(path, s);
      },
      py::arg("path"), py::arg("first_frame"), py::arg("offsets"),
      "Write per-frame surfaces (frames x vertices, metres) as read_frame_surfaces reads them, atomically.");
  m.def(
      "render_mesh_mask",
      [](const std::filesystem::path& path, const py::object& shape, const py::object& pose, const CameraModel& camera,
         const std::optional<std::vector<float>>& offsets) {
        const BodyMesh mesh = read_body_mesh(path);
        const BodyShape s = python::shape_arg(shape);
        const BodyPose p = pose_from_json(python_to_json(pose), "pose");
        cv::Mat mask;
        {
          py::gil_scoped_release release;
          mask = body_mesh_silhouette(s, mesh, pose_world_to_camera(p, camera), camera_frame_of(camera),
                                      offsets ? &*offsets : nullptr);
        }
        return python::mat_to_array(mask);
      },
      py::arg("path"), py::arg("shape"), py::arg("pose"), py::arg("camera"), py::arg("offsets") = py::none(),
      "The body mesh's silhouette (0/255) for a world-frame pose seen by camera (the double's outline).");
  m.def(
      "texture_take",
      [](const std::filesystem::path& take, const std::string& output, int size, int stride, int hold_out_every,
         double robust_scale, double sharpness_floor, double room_scale, double min_facing, int frame_window,
         int frame_texture_size, double frame_prior, bool room_plate, int room_plate_frames,
         bool person_beyond_outline, double frame_min_facing, const py::object& progress) {
        TextureJobOptions o;
        o.take = take;
        o.output_take = output;
        o.texture.size = size;
        o.texture.robust_scale = robust_scale;
        o.texture.sharpness_floor = sharpness_floor;
        o.texture.room_scale = room_scale;
        o.texture.min_facing = min_facing;
        o.texture.person_beyond_outline = person_beyond_outline;
        o.stride = stride;
        o.hold_out_every = hold_out_every;
        o.frame_window = frame_window;
        o.frame_texture_size = frame_texture_size;
        o.frame_prior = frame_prior;
        o.frame_min_facing = frame_min_facing;
        o.room_plate = room_plate;
        o.room_plate_frames = room_plate_frames;
        const TextureJobReport r =
            python::run_without_gil(progress, [&](const ProgressCallback& cb) { return run_texture_job(o, cb); });
        return json_to_python(r.to_json());
      },
      py::arg("take"), py::arg("output") = "", py::arg("size") = 1024, py::arg("stride") = 1,
      py::arg("hold_out_every") = 0, py::arg("robust_scale") = TextureSettings{}.robust_scale,
      py::arg("sharpness_floor") = TextureSettings{}.sharpness_floor,
      py::arg("room_scale") = TextureSettings{}.room_scale,
      py::arg("min_facing") = TextureSettings{}.min_facing,
      py::arg("frame_window") = TextureJobOptions{}.frame_window,
      py::arg("frame_texture_size") = TextureJobOptions{}.frame_texture_size,
      py::arg("frame_prior") = TextureJobOptions{}.frame_prior,
      py::arg("room_plate") = TextureJobOptions{}.room_plate,
      py::arg("room_plate_frames") = TextureJobOptions{}.room_plate_frames,
      py::arg("person_beyond_outline") = TextureSettings{}.person_beyond_outline,
      py::arg("frame_min_facing") = TextureJobOptions{}.frame_min_facing, py::arg("progress") = nullptr,
      "Gather the body mesh's texture atlas from a tracked take (texture.exr/.png, texture_confidence.png), "
      "with frame_window > 0 a texture per frame from the frames around it (texture_frames/), and with "
      "room_plate the room without the person (room_plate.png, the manifest's room).");
  m.def(
      "detect_take_keypoints",
      [](const std::filesystem::path& take, const std::string& output, const std::string& model,
         const py::object& progress) {
        KeypointJobOptions o;
        o.take = take;
        o.output_take = output;
        o.model = keypoint_model_path(model);
        const KeypointJobReport r =
            python::run_without_gil(progress, [&](const ProgressCallback& cb) { return run_keypoint_job(o, cb); });
        return json_to_python(r.to_json());
      },
      py::arg("take"), py::arg("output") = "", py::arg("model") = "", py::arg("progress") = nullptr,
      "Find the person's 2D keypoints in every masked frame of a take (frames[i].keypoints).");
  m.def(
      "keypoint_model",
      []() -> py::object {
        const auto p = KeypointDetector::default_model();
        return p ? py::object(py::str(p->string())) : py::object(py::none());
      },
      "The installed keypoint model's path (tools/setup_keypoints.py), or None.");
  m.def(
      "detect_keypoints",
      [](const ImageArray& image, const std::vector<int>& box, const std::string& model) {
        if (box.size() != 4) throw py::value_error("box must be [x, y, width, height]");
        const cv::Mat img = python::array_to_mat(image);
        const std::filesystem::path path = keypoint_model_path(model);
        BodyKeypoints k;
        {
          py::gil_scoped_release release;
          k = KeypointDetector(path).detect(img, cv::Rect(box[0], box[1], box[2], box[3]));
        }
        return json_to_python(keypoints_to_json(k));
      },
      py::arg("image"), py::arg("box"), py::arg("model") = "",
      "2D keypoints of the person inside box [x, y, w, h] of a BGR frame: {presence, points: 33 x [x, y, visibility]}.");
  m.def(
      "person_segmentation",
      [](const ImageArray& image, const std::vector<int>& box, const std::string& model) -> py::object {
        if (box.size() != 4) throw py::value_error("box must be [x, y, width, height]");
        const cv::Mat img = python::array_to_mat(image);
        const std::filesystem::path path = keypoint_model_path(model);
        cv::Mat logits;
        {
          py::gil_scoped_release release;
          logits = KeypointDetector(path).person_logits(img, cv::Rect(box[0], box[1], box[2], box[3]));
        }
        if (logits.empty()) return py::none();
        return python::float_mat_to_array(logits);
      },
      py::arg("image"), py::arg("box"), py::arg("model") = "",
      "The keypoint network's person segmentation for the person inside box [x, y, w, h] of a BGR frame: float32 "
      "logits of the frame's size (person where positive; -100 outside the network's crop), or None when it sees "
      "no person there.");
  m.def(
      "check_person",
      [](const ImageArray& mask, const py::array_t<float, py::array::c_style | py::array::forcecast>& logits,
         int radius) {
        const cv::Mat m8 = python::array_to_mat(mask);
        if (logits.ndim() != 2 || logits.shape(0) != m8.rows || logits.shape(1) != m8.cols)
          throw py::value_error("logits must be HxW, the mask's size");
        const cv::Mat l(m8.rows, m8.cols, CV_32F, const_cast<float*>(logits.data()));
        PersonCheck c;
        {
          py::gil_scoped_release release;
          const cv::Rect box = cv::boundingRect(m8);
          c = check_person(m8, l.clone(), radius > 0 ? radius : person_check_radius(std::max(box.width, box.height)));
        }
        py::dict out;
        out["mask"] = python::mat_to_array(c.mask);
        out["added_pixels"] = c.added_pixels;
        return out;
      },
      py::arg("mask"), py::arg("logits"), py::arg("radius") = 0,
      "Mode quality's check of a mask against person_segmentation's logits (docs/silhouettes.md): thick regions "
      "the network calls person that the mask lacks are added. radius 0: 1.5 % of the mask box's longer side. "
      "Returns {mask, added_pixels}.");
  m.def("keypoint_names", []() {
    const auto& n = keypoint_names();
    return std::vector<std::string>(n.begin(), n.end());
  });
  m.def("tracking_work_scale", &tracking_work_scale, py::arg("person_pixels"), py::arg("target_pixels") = 320.0);
  m.def(
      "track_take",
      [](const std::filesystem::path& take, const std::string& output, double smoothing, bool recovery,
         double lost_iou, const py::dict& settings, double work_person_size, bool refine_widths, bool use_detections,
         bool use_keypoint_poses, double keypoint_pose_confidence, bool fit_surface, const py::dict& surface,
         int surface_samples, bool fit_frame_surfaces, const py::dict& frame_surface, int keypoint_outvote,
         double key_reach, const py::object& progress) {
        TrackingJobOptions o;
        o.take = take;
        o.output_take = output;
        o.smoothing = smoothing;
        o.recovery = recovery;
        o.lost_iou = lost_iou;
        o.tracker = tracker_settings(settings);
        o.work_person_size = work_person_size;
        o.refine_widths = refine_widths;
        o.use_detections = use_detections;
        o.use_keypoint_poses = use_keypoint_poses;
        o.keypoint_pose_confidence = keypoint_pose_confidence;
        o.keypoint_outvote_frames = keypoint_outvote;
        o.key_reach = key_reach;
        o.fit_surface = fit_surface;
        o.surface = surface_settings(surface);
        o.surface_samples = surface_samples;
        o.fit_frame_surfaces = fit_frame_surfaces;
        o.frame_surface = frame_surface_settings(frame_surface);
        const TrackingJobReport r =
            python::run_without_gil(progress, [&](const ProgressCallback& cb) { return run_tracking_job(o, cb); });
        return json_to_python(r.to_json());
      },
      py::arg("take"), py::arg("output") = "", py::arg("smoothing") = -1.0,
      py::arg("recovery") = true, py::arg("lost_iou") = 0.5, py::arg("settings") = py::dict(),
      py::arg("work_person_size") = 320.0, py::arg("refine_widths") = true, py::arg("use_detections") = true,
      py::arg("use_keypoint_poses") = true, py::arg("keypoint_pose_confidence") = TrackingJobOptions{}.keypoint_pose_confidence,
      py::arg("fit_surface") = true, py::arg("surface") = py::dict(),
      py::arg("surface_samples") = TrackingJobOptions{}.surface_samples, py::arg("fit_frame_surfaces") = true,
      py::arg("frame_surface") = py::dict(), py::arg("keypoint_outvote") = TrackingJobOptions{}.keypoint_outvote_frames,
      py::arg("key_reach") = TrackingJobOptions{}.key_reach, py::arg("progress") = nullptr,
      "Track a take from its confident initial poses; rewrites it (or writes output) and returns the summary.");
}
