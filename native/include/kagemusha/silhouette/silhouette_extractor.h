#pragma once
// Frame-by-frame person masks for static-camera footage.
//
// Fast mode: background subtraction at a working resolution (shadow/highlight
// suppressed), clean-up, the person's components, hysteresis against the
// previous frame, slow background adaptation, and a full-resolution re-decision
// in a thin band along the boundary.
//
// Colour-propagation mode, for people who barely leave their spot (then a
// temporal median keeps most of the body in the "background"): the person's
// colour model and mask are carried from frame to frame with GrabCut, seeded by
// the previous mask and by motion evidence. See SilhouetteJob for how the two
// are combined over a clip.
#include <functional>
#include <optional>

#include <opencv2/core.hpp>

#include "kagemusha/silhouette/background_model.h"
#include "kagemusha/silhouette/foreground.h"
#include "kagemusha/silhouette/person_region.h"

namespace kagemusha {

struct SilhouetteParams {
  int work_long_side = 480;      // working resolution: the longer image side, in pixels
  ForegroundParams foreground;
  RegionParams region;
  float keep_threshold = 0.6f;   // score that keeps a pixel that was person in the previous frame
  float adapt_rate = 0.01f;      // background blending per frame where no person is
  bool refine_boundary = true;   // full-resolution boundary band
  int grabcut_iterations = 2;
};

struct SilhouetteResult {
  cv::Mat mask;               // full resolution, CV_8U 0/255
  cv::Rect box;               // full resolution
  double area_fraction = 0;   // mask pixels / frame pixels
  double confidence = 0;      // fraction of mask pixels with direct evidence (not filled in)
  bool found = false;
  bool second_person = false;
  // Most of the frame changed at once (the camera re-adjusting its exposure,
  // sunlight flickering through leaves): the frame is left without a person
  // and the track carries on from the frame before it.
  bool sudden_change = false;
};

// Working size for a frame: the longer side becomes `long_side` (never upscaled).
cv::Size working_size(cv::Size frame_size, int long_side);

// The frame shrunk to `work` (area averaging), as the extractor sees it.
cv::Mat to_working_size(const cv::Mat& frame, cv::Size work);

class SilhouetteExtractor {
 public:
  SilhouetteExtractor(const BackgroundModel& full_resolution_background, const SilhouetteParams& params);
  // With a separately built working-resolution model (e.g. a median over more
  // samples than is affordable at full resolution).
  SilhouetteExtractor(const BackgroundModel& full_resolution_background, const BackgroundModel& working_background,
                      const SilhouetteParams& params);

  // Fast mode (background subtraction); frames in clip order. `working_frame`
  // may be the frame already shrunk with shrink() (e.g. on a decoding
  // thread); empty = shrink it here.
  SilhouetteResult process(const cv::Mat& frame, const cv::Mat& working_frame = cv::Mat());
  // The same, for a frame whose full-resolution pixels are only fetched
  // where needed (`region` gives those of a rectangle of the frame): the
  // extractor looks at full resolution only around the person's outline.
  using FullResolutionRegion = std::function<cv::Mat(const cv::Rect&)>;
  SilhouetteResult process(cv::Size frame_size, const FullResolutionRegion& region, const cv::Mat& working_frame);

  // process() in two halves, for callers that pipeline them: locate() follows
  // the person at the working size (frames in clip order: it carries the
  // track and adapts the background); outline() makes the full-resolution
  // mask of a located frame and may run on another thread while later
  // frames are located (it reads only what the constructor set up).
  struct LocatedPerson {
    SilhouetteResult result;  // all but mask and area_fraction, which outline() adds
    cv::Mat small_mask;       // working resolution, 0/255
  };
  LocatedPerson locate(const cv::Mat& working_frame);
  void outline(const FullResolutionRegion& region, LocatedPerson& located) const;

  // The frame at the working resolution, as process() sees it.
  cv::Mat shrink(const cv::Mat& frame) const;
  cv::Size work_size() const { return work_size_; }

  // Colour-propagation mode: `prior` (working resolution, 0/255, may be empty)
  // is an independent estimate for this frame, e.g. from a first pass.
  SilhouetteResult process_propagated(const cv::Mat& frame, const cv::Mat& prior);

  const BackgroundModel& working_background() const { return background_small_; }
  void reset_track() {
    previous_small_.release();
    previous_box_.reset();
    sudden_changes_ = 0;
  }

 private:
  void require_frame_size(cv::Size frame_size) const;
  cv::Mat select_and_fill(const cv::Mat& binary, SilhouetteResult& result);
  bool is_sudden_change(const cv::Mat& small_mask) const;
  void keep_track(const cv::Mat& small_mask, const cv::Mat& small_score, SilhouetteResult& result);
  void outline(const FullResolutionRegion& region, const cv::Mat& small_mask, bool refine,
               SilhouetteResult& result) const;

  SilhouetteParams params_;
  BackgroundModel background_full_;
  BackgroundModel background_small_;
  cv::Size work_size_;
  cv::Mat previous_small_;           // previous person mask at working resolution
  std::optional<cv::Rect> previous_box_;
  int sudden_changes_ = 0;           // frames in a row refused as a sudden change
  cv::Mat fg_model_, bg_model_;      // GrabCut colour models carried between frames
};

}  // namespace kagemusha
