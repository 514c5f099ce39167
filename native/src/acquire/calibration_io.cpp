#include "kagemusha/acquire/calibration_io.h"

#include "kagemusha/util/atomic_file.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

Eigen::Matrix<double, 5, 1> read_distortion(const JsonReader& node, DistortionCoefficients coefficients) {
  if (coefficients == DistortionCoefficients::kExactlyFive) return node.matrix<5, 1>();
  const Eigen::VectorXd dist = node.vector();
  // Files carry 4, 5 or 8 coefficients; the model uses k1 k2 p1 p2 k3.
  if (dist.size() < 4) node.fail("expected at least 4 coefficients k1 k2 p1 p2 [k3]");
  if (dist.size() > 5 && dist.tail(dist.size() - 5).cwiseAbs().maxCoeff() > 0)
    node.fail("rational distortion (k4..k6) is not supported; give k1 k2 p1 p2 k3");
  Eigen::Matrix<double, 5, 1> out = Eigen::Matrix<double, 5, 1>::Zero();
  for (Eigen::Index i = 0; i < std::min<Eigen::Index>(5, dist.size()); ++i) out[i] = dist[i];
  return out;
}

}  // namespace

CameraModel camera_from_json(const JsonReader& node, DistortionCoefficients coefficients) {
  CameraModel c;
  c.name = node.at("name").string();
  const JsonReader size = node.at("image_size");
  if (size.array_size() != 2) size.fail("expected [width, height]");
  c.width = size.at(size_t{0}).integer();
  c.height = size.at(size_t{1}).integer();
  c.K = node.at("K").matrix<3, 3>();
  c.dist = read_distortion(node.at("dist"), coefficients);
  c.R = node.at("R").matrix<3, 3>();
  c.t = node.at("t").matrix<3, 1>();
  c.source = "calibration";
  try {
    c.validate();
  } catch (const InputError& e) {
    node.fail(e.what());
  }
  return c;
}

nlohmann::json camera_to_json(const CameraModel& c) {
  return {{"name", c.name}, {"image_size", {c.width, c.height}}, {"K", to_json(c.K)},
          {"dist", to_json(c.dist)}, {"R", to_json(c.R)}, {"t", to_json(c.t)}};
}

std::vector<CameraModel> parse_calibration(const std::string& json_text, const std::string& origin) {
  nlohmann::json doc;
  try {
    doc = nlohmann::json::parse(json_text);
  } catch (const nlohmann::json::parse_error& e) {
    throw FormatError(origin, "", std::string("not valid JSON: ") + e.what());
  }
  const JsonReader root(doc, origin, "");
  const JsonReader list = root.at("cameras");
  std::vector<CameraModel> cameras;
  for (size_t i = 0; i < list.array_size(); ++i)
    cameras.push_back(camera_from_json(list.at(i), DistortionCoefficients::kOpenCvFile));
  if (cameras.empty()) list.fail("holds no camera");
  return cameras;
}

std::vector<CameraModel> read_calibration(const std::filesystem::path& path) {
  return parse_calibration(read_file(path), path.string());
}

CameraModel select_camera(const std::vector<CameraModel>& cameras, const std::string& name,
                          const std::string& origin) {
  std::string names;
  for (const auto& c : cameras) {
    if (c.name == name) return c;
    names += (names.empty() ? "" : ", ") + c.name;
  }
  throw InputError("camera '" + name + "' is not in " + origin + "; it has: " + names);
}

std::string calibration_to_json(const std::vector<CameraModel>& cameras) {
  nlohmann::json list = nlohmann::json::array();
  for (const auto& c : cameras) list.push_back(camera_to_json(c));
  return nlohmann::json{{"cameras", list}}.dump(2);
}

}  // namespace kagemusha
