#pragma once
// The silhouette stage over a whole clip: background model, per-frame masks,
// the take folder with its masks and a contact sheet. This is where I/O and
// algorithms meet; the algorithms themselves live in silhouette/.
#include <filesystem>
#include <functional>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/pipeline/progress.h"
#include "kagemusha/silhouette/silhouette_extractor.h"

namespace kagemusha {

struct SilhouetteJobOptions {
  std::filesystem::path video;
  std::filesystem::path output_take;
  std::string frames;                  // "A:B" (source frame numbers, end exclusive); "" = all
  std::filesystem::path clean_plate;   // image or video of the empty scene; "" = none
  std::string mattes;                  // the user's own mattes (folder or pattern); "" = automatic
  std::optional<CameraModel> camera;   // from a calibration file; else the default guess
  // "fast": background subtraction; "segment": for people who stay on one spot,
  // the background behind them learned from segmented key frames (needs the
  // optional model); "propagate": GrabCut colour propagation (no model);
  // "auto": fast when the person moves about, else segment (or propagate).
  std::string mode = "auto";
  std::filesystem::path segmenter_model;  // "" = Segmenter::default_model()
  int key_frames = 12;                    // segmented frames in mode "segment"
  // Mode "quality": check each outline against the keypoint network's person segmentation
  // (silhouette/person_check.h) when that model is installed.
  bool person_check = true;
  std::filesystem::path keypoint_model;   // "" = KeypointDetector::default_model()
  int median_samples = 31;             // frames sampled for the temporal median
  int contact_sheet_tiles = 12;
  SilhouetteParams params;
};

struct SilhouetteJobReport {
  int frames = 0;
  std::string mode_used;               // "fast", "segment", "propagate", "mattes"
  std::string background;              // "clean_plate", "median", "none"
  double seconds = 0.0;
  double frames_per_second = 0.0;
  int frames_without_person = 0;
  int frames_with_second_person = 0;
  double mean_mask_area = 0.0;
  bool person_check = false;             // mode quality's outlines were checked by the keypoint network
  int frames_corrected_by_person_network = 0;  // ... and this many frames changed by more than 0.5 %
  std::vector<std::string> warnings;
  nlohmann::json to_json() const;
};

SilhouetteJobReport run_silhouette_job(const SilhouetteJobOptions& options, const ProgressCallback& progress);

// Write a contact sheet of an existing take (frames from its source video).
void write_take_contact_sheet(const std::filesystem::path& take_dir, const std::filesystem::path& png_path,
                              int tiles);

}  // namespace kagemusha
