#pragma once
// The person's part widths, refined from the clip: the standard adult's limbs
// are thinner or thicker than this person's (and their clothes), which biases
// every silhouette comparison. Given tracked poses and masks of some frames,
// each part's cross-section is scaled to make the model's silhouettes agree
// best with the masks (coordinate descent over parts, left and right sharing
// one factor by the body's symmetry).
#include <vector>

#include <opencv2/core.hpp>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/model/body_model.h"

namespace kagemusha {

struct ShapeSample {
  BodyPose pose;  // in `camera`'s frame
  cv::Mat mask;   // CV_8U, the camera's size
};

struct WidthRefinement {
  BodyShape shape;
  double iou_before = 0.0, iou_after = 0.0;  // mean over the samples
  std::array<double, kPartCount> width_scale{};
};

// Scales between `lowest` and `highest` times the input shape's radii.
WidthRefinement refine_part_widths(const BodyShape& shape, const std::vector<ShapeSample>& samples,
                                   const CameraModel& camera, double lowest = 0.7, double highest = 1.8);

struct LengthRefinement {
  BodyShape shape;
  double iou_before = 0.0, iou_after = 0.0;  // pooled over the samples (intersection / union of all)
  std::array<double, kPartCount> length_scale{};
};

// The limbs' bone lengths, refined the same way: one factor for the arms
// (upper arm and forearm, left and right) and one for the legs (thigh and
// shin), each between `lowest` and `highest` times the input's, to make the posed model's
// silhouettes agree best with the masks. People differ most in these (arm
// length to stature varies by about 10 %), and a wrong length puts a hand or
// a foot where the body is not. The samples' poses keep their joint angles;
// a sample whose silhouette touches the camera's edge should be left out.
// `base` with each part's bone length times its factor, the joints that
// hang from the bones moved with them.
BodyShape with_length_scales(const BodyShape& base, const std::array<double, kPartCount>& scale);

LengthRefinement refine_part_lengths(const BodyShape& shape, const std::vector<ShapeSample>& samples,
                                     const CameraModel& camera, double lowest = 0.8, double highest = 1.2);

}  // namespace kagemusha
