#pragma once
// The initial-pose stage over a take: every frame with a person is matched
// against the silhouette database and refined by the per-part EKF; frames
// whose estimate is confident are marked (the patent: only frames fit for
// processing need be used), the person's height is estimated from the floor
// when the camera is calibrated, and the take is rewritten with poses,
// per-part confidences and the body model.
#include <filesystem>
#include <string>

#include <nlohmann/json.hpp>

#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/pipeline/progress.h"

namespace kagemusha {

struct InitialPoseJobOptions {
  std::filesystem::path take;           // input take (with masks)
  std::filesystem::path output_take;    // "" = replace the input take
  std::filesystem::path database;       // "" = default_database_path(), built if missing
  double height = 0.0;                  // person's height in metres; 0 = estimate (else 1.70)
  int stride = 1;                       // every Nth frame with a person
  double confident = 0.5;               // frame-confidence threshold
  InitialPoseSettings settings;
};

struct InitialPoseJobReport {
  int frames = 0;                       // frames estimated
  std::vector<int> confident_frames;    // source frame numbers
  int best_frame = -1;
  double height = 0.0;
  std::string height_source;            // "given", "floor_plane", "default"
  double seconds = 0.0;
  double median_ms_match = 0.0, median_ms_ekf = 0.0;
  nlohmann::json to_json() const;
};

// The cached database every command uses unless told otherwise:
// $KAGEMUSHA_DATABASE, else ~/.cache/kagemusha/silhouettes-v1-<spec>.kgsdb.
std::filesystem::path default_database_path();
// Load `path` (or the default), building and saving it first if missing.
SilhouetteDatabase load_or_build_database(const std::filesystem::path& path, const ProgressCallback& progress);

InitialPoseJobReport run_initial_pose_job(const InitialPoseJobOptions& options, const ProgressCallback& progress);

// Replace one frame's pose in a take (manual initialisation from Blender):
// `pose` in the take's world frame; the frame is flagged "init_manual".
void set_take_frame_pose(const std::filesystem::path& take_dir, int frame_index, const nlohmann::json& pose);

}  // namespace kagemusha
