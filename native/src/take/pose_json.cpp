#include "kagemusha/take/pose_json.h"

#include <cmath>

#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

nlohmann::json vec(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

Eigen::Vector3d vec_from(const nlohmann::json& j, const std::string& origin, const std::string& field) {
  if (!j.is_array() || j.size() != 3 || !j[0].is_number() || !j[1].is_number() || !j[2].is_number())
    throw FormatError(origin, field, "must be a list of 3 numbers");
  return {j[0].get<double>(), j[1].get<double>(), j[2].get<double>()};
}

// The part a JSON key names; a FormatError on `field` when it names none.
Part part_for_key(const std::string& name, const std::string& origin, const std::string& field) {
  try {
    return part_from_name(name);
  } catch (const InputError&) {
    throw FormatError(origin, field, "is not a body part name");
  }
}

}  // namespace

nlohmann::json pose_to_json(const BodyPose& pose) {
  nlohmann::json joints = nlohmann::json::object();
  for (int i = 1; i < kPartCount; ++i) joints[part_name(static_cast<Part>(i))] = vec(pose.joint_rotation[i]);
  return {{"root_position", vec(pose.root_position)}, {"root_rotation", vec(pose.root_rotation)}, {"joints", joints}};
}

BodyPose pose_from_json(const nlohmann::json& j, const std::string& origin) {
  if (!j.is_object()) throw FormatError(origin, "pose", "must be an object");
  BodyPose pose;
  if (!j.contains("root_position")) throw FormatError(origin, "pose.root_position", "is missing");
  if (!j.contains("root_rotation")) throw FormatError(origin, "pose.root_rotation", "is missing");
  pose.root_position = vec_from(j["root_position"], origin, "pose.root_position");
  pose.root_rotation = vec_from(j["root_rotation"], origin, "pose.root_rotation");
  if (j.contains("joints")) {
    if (!j["joints"].is_object()) throw FormatError(origin, "pose.joints", "must be an object");
    for (const auto& [name, value] : j["joints"].items()) {
      const Part p = part_for_key(name, origin, "pose.joints." + name);
      if (p == Part::kTorso) throw FormatError(origin, "pose.joints.torso", "the torso has no joint (use root_rotation)");
      pose.joint_rotation[index(p)] = vec_from(value, origin, "pose.joints." + name);
    }
  }
  return pose;
}

nlohmann::json shape_to_json(const BodyShape& shape) {
  nlohmann::json parts = nlohmann::json::object();
  for (int i = 0; i < kPartCount; ++i) {
    const PartShape& p = shape.parts[i];
    parts[part_name(static_cast<Part>(i))] = {
        {"length", p.length}, {"radius_x", p.radius_x}, {"radius_z", p.radius_z}, {"taper", p.taper}};
  }
  // `stature` is for reading only (the person's height with their limbs);
  // `height` and the parts rebuild the form.
  return {{"height", shape.height}, {"stature", shape.stature()}, {"parts", parts}};
}

BodyShape shape_from_json(const nlohmann::json& j, const std::string& origin) {
  if (!j.is_object() || !j.contains("height") || !j["height"].is_number())
    throw FormatError(origin, "body_model.height", "must be a number (metres)");
  BodyShape shape = BodyShape::standard_adult(j["height"].get<double>());
  if (j.contains("parts")) {
    for (const auto& [name, value] : j["parts"].items()) {
      const Part p = part_for_key(name, origin, "body_model.parts." + name);
      PartShape& ps = shape.parts[index(p)];
      const auto number = [&](const char* key, double& out) {
        if (!value.contains(key)) return;
        if (!value[key].is_number() || value[key].get<double>() <= 0)
          throw FormatError(origin, "body_model.parts." + name + "." + key, "must be a positive number");
        out = value[key].get<double>();
      };
      number("length", ps.length);
      number("radius_x", ps.radius_x);
      number("radius_z", ps.radius_z);
      number("taper", ps.taper);
    }
  }
  shape.attach_joints_to_bones();
  shape.validate();
  return shape;
}

nlohmann::json keypoints_to_json(const BodyKeypoints& keypoints) {
  nlohmann::json points = nlohmann::json::array();
  // Millipixel and thousandth precision: the network is good to a pixel or
  // two, and a take holds a frame's 33 points in about 0.6 kB this way.
  const auto rounded = [](double v, double unit) { return std::round(v / unit) * unit; };
  for (int i = 0; i < BodyKeypoints::kCount; ++i) {
    const auto k = static_cast<size_t>(i);
    points.push_back({rounded(keypoints.pixel[k].x(), 1e-3), rounded(keypoints.pixel[k].y(), 1e-3),
                      rounded(keypoints.visibility[k], 1e-3)});
  }
  nlohmann::json out = {{"presence", rounded(keypoints.presence, 1e-3)}, {"points", points}};
  if (keypoints.has_world) {
    nlohmann::json world = nlohmann::json::array();
    for (const Eigen::Vector3d& p : keypoints.world)
      world.push_back({rounded(p.x(), 1e-4), rounded(p.y(), 1e-4), rounded(p.z(), 1e-4)});
    out["world"] = world;
  }
  return out;
}

BodyKeypoints keypoints_from_json(const nlohmann::json& j, const std::string& origin) {
  if (!j.is_object()) throw FormatError(origin, "keypoints", "expected an object");
  if (!j.contains("presence") || !j["presence"].is_number())
    throw FormatError(origin, "keypoints.presence", "must be a number in 0..1");
  if (!j.contains("points") || !j["points"].is_array() || j["points"].size() != BodyKeypoints::kCount)
    throw FormatError(origin, "keypoints.points", "must be a list of " + std::to_string(BodyKeypoints::kCount) + " [x, y, visibility]");
  BodyKeypoints out;
  out.presence = j["presence"].get<double>();
  for (int i = 0; i < BodyKeypoints::kCount; ++i) {
    const nlohmann::json& p = j["points"][static_cast<size_t>(i)];
    const std::string field = "keypoints.points[" + std::to_string(i) + "]";
    if (!p.is_array() || p.size() != 3 || !p[0].is_number() || !p[1].is_number() || !p[2].is_number())
      throw FormatError(origin, field, "must be [x, y, visibility]");
    const double v = p[2].get<double>();
    if (v < 0 || v > 1) throw FormatError(origin, field, "visibility must be within 0..1");
    out.pixel[static_cast<size_t>(i)] = Eigen::Vector2d(p[0].get<double>(), p[1].get<double>());
    out.visibility[static_cast<size_t>(i)] = v;
  }
  if (j.contains("world")) {
    const nlohmann::json& w = j["world"];
    if (!w.is_array() || w.size() != BodyKeypoints::kCount)
      throw FormatError(origin, "keypoints.world", "must be a list of " + std::to_string(BodyKeypoints::kCount) + " [x, y, z]");
    for (int i = 0; i < BodyKeypoints::kCount; ++i) {
      const nlohmann::json& p = w[static_cast<size_t>(i)];
      if (!p.is_array() || p.size() != 3 || !p[0].is_number() || !p[1].is_number() || !p[2].is_number())
        throw FormatError(origin, "keypoints.world[" + std::to_string(i) + "]", "must be [x, y, z] (metres)");
      out.world[static_cast<size_t>(i)] = Eigen::Vector3d(p[0].get<double>(), p[1].get<double>(), p[2].get<double>());
    }
    out.has_world = true;
  }
  return out;
}

}  // namespace kagemusha
