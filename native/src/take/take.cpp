#include "kagemusha/take/take.h"

#include <algorithm>
#include <ctime>

#include "kagemusha/acquire/calibration_io.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/json_fields.h"
#include "kagemusha/version.h"

using nlohmann::json;

namespace kagemusha {
namespace {

json take_camera_to_json(const CameraModel& c) {
  json out = camera_to_json(c);
  out["source"] = c.source;
  return out;
}

CameraModel take_camera_from_json(const JsonReader& node) {
  CameraModel c = camera_from_json(node, DistortionCoefficients::kExactlyFive);
  c.source = node.at("source").string();
  if (c.source != "calibration" && c.source != "default_guess")
    node.at("source").fail("must be \"calibration\" or \"default_guess\"");
  return c;
}

json source_to_json(const TakeSource& s) {
  return {{"path", s.path},
          {"sha256", s.sha256},
          {"size_bytes", s.size_bytes},
          {"frame_count", s.video.frame_count},
          {"fps", s.video.fps},
          {"width", s.video.width},
          {"height", s.video.height},
          {"rotation_degrees", s.video.rotation_degrees},
          {"codec", s.video.codec}};
}

TakeSource source_from_json(const JsonReader& node) {
  TakeSource s;
  s.path = node.at("path").string();
  s.sha256 = node.at("sha256").string();
  if (!s.sha256.empty() && s.sha256.size() != 64) node.at("sha256").fail("expected 64 hex digits or \"\"");
  s.size_bytes = static_cast<long long>(node.at("size_bytes").number());
  s.video.path = s.path;
  s.video.frame_count = node.at("frame_count").integer();
  s.video.fps = node.at("fps").number();
  s.video.width = node.at("width").integer();
  s.video.height = node.at("height").integer();
  s.video.rotation_degrees = node.at("rotation_degrees").integer();
  s.video.codec = node.at("codec").string();
  if (s.video.frame_count <= 0) node.at("frame_count").fail("must be positive");
  if (s.video.width <= 0 || s.video.height <= 0) node.at("width").fail("frame size must be positive");
  return s;
}

json frame_to_json(const TakeFrame& f) {
  json q = {{"person_found", f.quality.person_found},
            {"mask_area", f.quality.mask_area},
            {"mask_confidence", f.quality.mask_confidence},
            {"flags", f.quality.flags}};
  json out = {{"index", f.index}, {"mask", f.mask.empty() ? json(nullptr) : json(f.mask)}, {"quality", q}};
  out["pose"] = f.pose ? *f.pose : json(nullptr);
  if (f.keypoints) out["keypoints"] = keypoints_to_json(*f.keypoints);
  return out;
}

TakeFrame frame_from_json(const JsonReader& node) {
  TakeFrame f;
  f.index = node.at("index").integer();
  const JsonReader mask = node.at("mask");
  if (!mask.raw().is_null()) f.mask = mask.string();
  const JsonReader pose = node.at("pose");
  if (!pose.raw().is_null()) {
    if (!pose.raw().is_object()) pose.fail("expected an object or null");
    try {
      pose_from_json(pose.raw(), "");
      // The initial pose's keypoint pose (also kept under "initial" once tracked): a pose of the same form.
      for (const nlohmann::json* record : {&pose.raw(), pose.raw().contains("initial") ? &pose.raw().at("initial") : nullptr})
        if (record && record->is_object() && record->contains("keypoint_pose"))
          pose_from_json(record->at("keypoint_pose"), "keypoint_pose");
    } catch (const FormatError& e) {
      pose.fail("invalid pose (" + e.field() + "): " + e.problem());
    }
    f.pose = pose.raw();
  }
  if (node.has("keypoints")) {
    const JsonReader keypoints = node.at("keypoints");
    try {
      f.keypoints = keypoints_from_json(keypoints.raw(), "");
    } catch (const FormatError& e) {
      keypoints.fail("invalid keypoints (" + e.field() + "): " + e.problem());
    }
  }
  const JsonReader q = node.at("quality");
  f.quality.person_found = q.at("person_found").boolean();
  f.quality.mask_area = q.at("mask_area").number();
  f.quality.mask_confidence = q.at("mask_confidence").number();
  if (f.quality.mask_area < 0 || f.quality.mask_area > 1) q.at("mask_area").fail("must be within 0..1");
  const JsonReader flags = q.at("flags");
  for (size_t i = 0; i < flags.array_size(); ++i) f.quality.flags.push_back(flags.at(i).string());
  return f;
}

json stage_to_json(const TakeStage& s) {
  return {{"name", s.name},       {"software_version", s.software_version}, {"settings", s.settings},
          {"seconds", s.seconds}, {"finished_utc", s.finished_utc},         {"summary", s.summary}};
}

TakeStage stage_from_json(const JsonReader& node) {
  TakeStage s;
  s.name = node.at("name").string();
  s.software_version = node.at("software_version").string();
  s.settings = node.at("settings").raw();
  s.seconds = node.at("seconds").number();
  s.finished_utc = node.at("finished_utc").string();
  s.summary = node.has("summary") ? node.at("summary").raw() : json::object();
  return s;
}

// The room plate's record (docs/take-format.md): its file inside the take,
// the frames it was made from and the share of it that was never seen.
json room_from_json(const JsonReader& node) {
  if (!node.raw().is_object()) node.fail("expected an object");
  const std::string plate = node.at("plate").string();
  if (plate.empty() || plate.front() == '/' || plate.find("..") != std::string::npos)
    node.at("plate").fail("must be a file name inside the take");
  if (node.at("frames").integer() < 1) node.at("frames").fail("must be 1 or more");
  const double share = node.at("never_free_share").number();
  if (share < 0 || share > 1) node.at("never_free_share").fail("must be within 0..1");
  return node.raw();
}

void check_frames(const Take& take, const JsonReader& frames_node) {
  if (take.frames.size() != static_cast<size_t>(take.frame_range.size()))
    frames_node.fail("holds " + std::to_string(take.frames.size()) + " frames but frame_range spans " +
                     std::to_string(take.frame_range.size()));
  for (size_t i = 0; i < take.frames.size(); ++i) {
    if (take.frames[i].index != take.frame_range.begin + static_cast<int>(i))
      frames_node.at(i).at("index").fail("expected " + std::to_string(take.frame_range.begin + static_cast<int>(i)) +
                                         " (frames must be consecutive within frame_range)");
  }
}

}  // namespace

const TakeStage* Take::stage(const std::string& name) const {
  for (const auto& s : stages)
    if (s.name == name) return &s;
  return nullptr;
}

void Take::drop_warnings(const std::string& prefix) {
  warnings.erase(std::remove_if(warnings.begin(), warnings.end(),
                                [&](const std::string& w) { return w.rfind(prefix, 0) == 0; }),
                 warnings.end());
}

std::string utc_now_iso8601() {
  const std::time_t now = std::time(nullptr);
  std::tm utc{};
  gmtime_r(&now, &utc);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &utc);
  return buf;
}

json take_to_json(const Take& take) {
  json frames = json::array();
  for (const auto& f : take.frames) frames.push_back(frame_to_json(f));
  json stages = json::array();
  for (const auto& s : take.stages) stages.push_back(stage_to_json(s));
  json out = {{"format", kTakeFormatName},
          {"format_version", take.format_version},
          {"software", {{"name", "kagemusha"}, {"version", take.software_version}}},
          {"created_utc", take.created_utc},
          {"source", source_to_json(take.source)},
          {"frame_range", {{"begin", take.frame_range.begin}, {"end", take.frame_range.end}}},
          {"fps", take.fps},
          {"camera", take_camera_to_json(take.camera)},
          {"body_model", take.body_model ? *take.body_model : json(nullptr)},
          {"frames", frames},
          {"stages", stages},
          {"warnings", take.warnings}};
  if (take.room) out["room"] = *take.room;
  return out;
}

Take take_from_json(const json& manifest, const std::string& origin) {
  const JsonReader root(manifest, origin, "");
  if (!manifest.is_object()) root.fail("the manifest must be a JSON object");
  if (root.at("format").string() != kTakeFormatName)
    root.at("format").fail(std::string("expected \"") + kTakeFormatName + "\": this is not a kagemusha take");
  Take take;
  take.format_version = root.at("format_version").integer();
  if (take.format_version > kTakeFormatVersion)
    root.at("format_version").fail("version " + std::to_string(take.format_version) +
                                   " is newer than this kagemusha reads (" + std::to_string(kTakeFormatVersion) +
                                   "): update kagemusha");
  if (take.format_version < 1) root.at("format_version").fail("must be 1 or more");
  take.software_version = root.at("software").at("version").string();
  take.created_utc = root.at("created_utc").string();
  take.source = source_from_json(root.at("source"));
  take.frame_range.begin = root.at("frame_range").at("begin").integer();
  take.frame_range.end = root.at("frame_range").at("end").integer();
  if (take.frame_range.begin < 0 || take.frame_range.end <= take.frame_range.begin ||
      take.frame_range.end > take.source.video.frame_count)
    root.at("frame_range").fail("must satisfy 0 <= begin < end <= source.frame_count");
  take.fps = root.at("fps").number();
  if (take.fps <= 0) root.at("fps").fail("must be positive");
  take.camera = take_camera_from_json(root.at("camera"));
  const JsonReader body = root.at("body_model");
  if (!body.raw().is_null()) {
    if (!body.raw().is_object()) body.fail("expected an object or null");
    try {
      shape_from_json(body.raw(), "");
    } catch (const FormatError& e) {
      body.fail("invalid body model (" + e.field() + "): " + e.problem());
    } catch (const Error& e) {
      body.fail(std::string("invalid body model: ") + e.what());
    }
    take.body_model = body.raw();
  }
  if (root.has("room")) take.room = room_from_json(root.at("room"));
  const JsonReader frames = root.at("frames");
  for (size_t i = 0; i < frames.array_size(); ++i) take.frames.push_back(frame_from_json(frames.at(i)));
  check_frames(take, frames);
  const JsonReader stages = root.at("stages");
  for (size_t i = 0; i < stages.array_size(); ++i) take.stages.push_back(stage_from_json(stages.at(i)));
  const JsonReader warnings = root.at("warnings");
  for (size_t i = 0; i < warnings.array_size(); ++i) take.warnings.push_back(warnings.at(i).string());
  return take;
}

}  // namespace kagemusha
