#pragma once
// The take: everything kagemusha knows about one captured clip, carried between
// the C++ stages and the Blender add-on. On disk a take is a folder with a JSON
// manifest (take.json) and image files; docs/take-format.md is the reference.
// This header is the in-memory form; take_io.h reads and writes it.
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/acquire/video_source.h"
#include "kagemusha/keypoints/body_keypoints.h"

namespace kagemusha {

inline constexpr const char* kTakeFormatName = "kagemusha-take";
inline constexpr const char* kTakeManifestName = "take.json";

struct TakeSource {
  std::string path;        // as given by the user (absolute)
  std::string sha256;      // of the whole file; "" for image-sequence sources
  long long size_bytes = 0;
  VideoInfo video;
};

struct FrameQuality {
  bool person_found = false;
  double mask_area = 0.0;        // fraction of the frame
  double mask_confidence = 0.0;  // 0..1
  std::vector<std::string> flags;  // e.g. "second_person", "no_person", "reinitialised"
};

struct TakeFrame {
  int index = 0;                 // source frame number
  std::string mask;              // path relative to the take folder, "" if none
  std::optional<nlohmann::json> pose;  // pose parameters; schema in docs/take-format.md
  std::optional<BodyKeypoints> keypoints;  // the keypoint stage's 2D joints (optional field)
  FrameQuality quality;
};

struct TakeStage {
  std::string name;              // "silhouettes", "initial_pose", "tracking", ...
  std::string software_version;
  nlohmann::json settings = nlohmann::json::object();
  double seconds = 0.0;
  std::string finished_utc;
  nlohmann::json summary = nlohmann::json::object();
};

struct Take {
  int format_version = 1;
  std::string software_version;
  std::string created_utc;
  TakeSource source;
  FrameRange frame_range;        // resolved: begin..end (exclusive)
  double fps = 0.0;
  CameraModel camera;
  std::optional<nlohmann::json> body_model;  // part dimensions; schema in docs/take-format.md
  std::optional<nlohmann::json> room;        // the room without the person (texture stage); optional field
  std::vector<TakeFrame> frames;
  std::vector<TakeStage> stages;
  std::vector<std::string> warnings;

  const TakeStage* stage(const std::string& name) const;
  // Drops the warnings that start with `prefix`: a stage run again replaces its own.
  void drop_warnings(const std::string& prefix);
};

// The manifest as JSON, and back. `origin` names the file in error messages.
nlohmann::json take_to_json(const Take& take);
Take take_from_json(const nlohmann::json& manifest, const std::string& origin);

// Current UTC time as ISO 8601 ("2026-12-14T05:00:00Z").
std::string utc_now_iso8601();

}  // namespace kagemusha
