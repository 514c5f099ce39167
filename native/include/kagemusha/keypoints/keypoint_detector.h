#pragma once
// Learned 2D body keypoints: the cue a silhouette does not carry.
//
// A silhouette says nothing about which leg is the left one, and from the side
// the pose and its depth-mirrored twin (the other leg forward) cast the same
// outline (docs/initial-pose.md). A keypoint network, trained on labelled
// people, says where each named joint is in the image. kagemusha uses
// BlazePose's landmark network (MediaPipe, Apache-2.0) converted for OpenCV's
// dnn module by the optional tools/setup_keypoints.py; see docs/keypoints.md
// for the tensor contract. The person's box comes from their mask, so no
// person detector is needed.
#include <filesystem>
#include <memory>
#include <optional>

#include <opencv2/core.hpp>

#include "kagemusha/keypoints/body_keypoints.h"

namespace kagemusha {

class KeypointDetector {
 public:
  // Loads the converted ONNX landmark model (1x3x256x256 RGB in 0..1 ->
  // "landmarks" 1x195 (39 x: x, y, z, visibility logit, presence logit, crop
  // pixels), "presence" 1x1 in 0..1). Throws FileError / FormatError.
  explicit KeypointDetector(const std::filesystem::path& onnx_model);
  ~KeypointDetector();
  KeypointDetector(KeypointDetector&&) noexcept;

  // Keypoints of the person inside `person_box` (their mask's box, full-frame
  // pixels) of a BGR frame. The network sees a square crop 1.25 times the
  // box's long side around its centre, scaled to 256 x 256.
  BodyKeypoints detect(const cv::Mat& frame_bgr, const cv::Rect& person_box) const;

  // The network's person segmentation for the same crop, as logits (CV_32F, the frame's
  // size; outside the crop -100): person where positive; empty when the network sees no
  // person in the crop (presence < 0.5). Models converted before 2026-12-22 lack it
  // (`has_person_segmentation`); this then throws FormatError.
  bool has_person_segmentation() const;
  cv::Mat person_logits(const cv::Mat& frame_bgr, const cv::Rect& person_box) const;

  // $KAGEMUSHA_KEYPOINT_MODEL (empty: none), else
  // ${KAGEMUSHA_CACHE:-~/.cache/kagemusha}/models/blazepose_landmark_heavy.onnx, if it exists.
  static std::optional<std::filesystem::path> default_model();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace kagemusha
