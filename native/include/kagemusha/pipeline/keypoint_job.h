#pragma once
// The keypoint stage over a take: for every frame with a person mask, the
// keypoint network (keypoints/keypoint_detector.h) finds the person's 2D
// joints inside the mask's box; the take gains them per frame
// ("frames[i].keypoints"), where the initial pose and the tracker read them.
#include <filesystem>

#include <nlohmann/json.hpp>

#include "kagemusha/pipeline/progress.h"

namespace kagemusha {

struct KeypointJobOptions {
  std::filesystem::path take;
  std::filesystem::path output_take;  // "" = replace the input take
  std::filesystem::path model;        // the converted landmark network (tools/setup_keypoints.py)
};

struct KeypointJobReport {
  int frames = 0;                     // frames given keypoints
  double presence_median = 0.0;       // the network's "a person is there", median over them
  double seconds = 0.0;
  nlohmann::json to_json() const;
};

KeypointJobReport run_keypoint_job(const KeypointJobOptions& options, const ProgressCallback& progress);

}  // namespace kagemusha
