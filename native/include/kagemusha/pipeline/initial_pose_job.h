#pragma once
// The initial-pose stage over a take: every frame with a person is matched
// against the silhouette database and refined by the per-part EKF; frames
// whose estimate is confident are marked (the patent: only frames fit for
// processing need be used), the person's height is estimated from the floor
// when the camera is calibrated, and the take is rewritten with poses,
// per-part confidences and the body model.
#include <array>
#include <filesystem>
#include <functional>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/pipeline/progress.h"

namespace kagemusha {

// The k-th frame's person mask (CV_8U, the camera's size).
using MaskSource = std::function<cv::Mat(size_t)>;

struct ClipInitialPoseOptions {
  double height = 0.0;          // person's height in metres; 0 = from the floor (calibrated camera), else 1.70
  double confident = 0.5;       // frame-confidence threshold
  // Estimate the limbs' lengths from the confident frames' silhouettes (at
  // least `min_length_frames` of them, else from the frames whose model fits
  // with IoU >= 0.6), then estimate every frame again with them.
  bool refine_lengths = true;
  int min_length_frames = 5;
  double lowest_length = 0.85, highest_length = 1.15;  // of the standard adult's (lowest <= 1 <= highest)
  int length_rounds = 1;        // estimate lengths, re-estimate poses; this many times (a second round: -1 mm)
  bool resolve_facing = true;   // choose front/back by continuity over the clip
  InitialPoseSettings settings;
  // Each frame's keypoints (full-resolution pixels), in the order of
  // `frames`; empty, or nullopt for a frame: none (the silhouette alone).
  std::vector<std::optional<BodyKeypoints>> keypoints;
};

struct ClipInitialPose {
  BodyShape shape;                          // the person's, as the estimates use it
  std::string height_source;                // "given", "floor_plane", "floor_plane_all_frames", "default"
  std::vector<InitialPose> estimates;       // one per frame, camera frame
  std::array<double, kPartCount> length_scale{};  // of the standard adult's lengths (1: unchanged)
  int length_frames = 0;                    // frames the lengths were estimated from
  int first_pass_confident = 0;             // confident frames with the standard adult
  int facing_swaps = 0;                     // frames whose facing continuity turned round
  std::vector<std::string> warnings;
};

// Claim 1's initial pose over a clip: every frame matched and refined, the
// person's height from the floor and limb lengths from the silhouettes, and
// front/back chosen by continuity. `frames` are the frames' numbers (time
// order); `mask_of(k)` is called once or twice per frame.
ClipInitialPose initialise_clip(const std::vector<int>& frames, const MaskSource& mask_of, const CameraModel& camera,
                                const SilhouetteDatabase& database, const ClipInitialPoseOptions& options,
                                const ProgressCallback& progress = nullptr);

struct InitialPoseJobOptions {
  std::filesystem::path take;           // input take (with masks)
  std::filesystem::path output_take;    // "" = replace the input take
  std::filesystem::path database;       // "" = default_database_path(), built if missing
  double height = 0.0;                  // person's height in metres; 0 = estimate (else 1.70)
  int stride = 1;                       // every Nth frame with a person
  double confident = 0.5;               // frame-confidence threshold
  InitialPoseSettings settings;
  ClipInitialPoseOptions clip;          // limb lengths and facing (its height, confident, settings: the above)
};

struct InitialPoseJobReport {
  int frames = 0;                       // frames estimated
  std::vector<int> confident_frames;    // source frame numbers
  int best_frame = -1;
  double height = 0.0;
  std::string height_source;            // "given", "floor_plane", "default"
  double seconds = 0.0;
  double median_ms_match = 0.0, median_ms_ekf = 0.0;
  std::array<double, kPartCount> length_scale{};
  int length_frames = 0;
  int facing_swaps = 0;
  int keypoint_frames = 0;              // frames whose keypoints chose among the readings
  int twins_chosen = 0;                 // of them, those that kept a depth-mirrored twin
  int keypoint_poses = 0;               // frames given a pose lifted from the keypoints' 3D guess
  nlohmann::json to_json() const;
  nlohmann::json length_scale_json() const;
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
