#include "kagemusha/track/shape_refinement.h"

#include <algorithm>

#include <opencv2/core.hpp>

#include "kagemusha/model/rasterizer.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

using Scales = std::array<double, 2 * kPartCount>;  // radius_x then radius_z factors, per part

BodyShape with_scales(const BodyShape& base, const Scales& scale) {
  BodyShape s = base;
  for (int i = 0; i < kPartCount; ++i) {
    s.parts[i].radius_x *= scale[2 * i];
    s.parts[i].radius_z *= scale[2 * i + 1];
  }
  return s;
}

double mean_iou(const BodyShape& shape, const std::vector<ShapeSample>& samples, const CameraModel& camera) {
  double sum = 0.0;
  for (const ShapeSample& s : samples)
    sum += mask_iou(render_model(shape, forward_kinematics(shape, s.pose), camera, false).mask(), s.mask);
  return sum / samples.size();
}

// Pooled IoU: the samples' intersections over their unions, so a frame where
// the person is small weighs as little as its pixels.
double pooled_iou(const BodyShape& shape, const std::vector<ShapeSample>& samples, const CameraModel& camera) {
  double inter = 0.0, uni = 0.0;
  for (const ShapeSample& s : samples) {
    const cv::Mat model = render_model(shape, forward_kinematics(shape, s.pose), camera, false).mask();
    cv::Mat a, b;
    cv::compare(model, 0, a, cv::CMP_GT);
    cv::compare(s.mask, 0, b, cv::CMP_GT);
    cv::Mat both, either;
    cv::bitwise_and(a, b, both);
    cv::bitwise_or(a, b, either);
    inter += cv::countNonZero(both);
    uni += cv::countNonZero(either);
  }
  return uni > 0 ? inter / uni : 0.0;
}

}  // namespace

WidthRefinement refine_part_widths(const BodyShape& shape, const std::vector<ShapeSample>& samples,
                                   const CameraModel& camera, double lowest, double highest) {
  if (samples.empty()) throw InputError("width refinement needs at least one frame");
  WidthRefinement out;
  Scales scales;
  scales.fill(1.0);
  out.iou_before = mean_iou(shape, samples, camera);
  double best = out.iou_before;
  // Torso first (it covers the most), then limbs outward, twice over; the
  // width across the body and the depth front to back apart, since a side
  // view sees the one and a front view the other.
  for (int round = 0; round < 2; ++round) {
    for (int k = 0; k < 2 * kPartCount; ++k) {
      const int i = k / 2, axis = k % 2;
      const Part p = static_cast<Part>(i);
      if (index(mirror_of(p)) < i) continue;  // the left part decides for both
      const int twin = 2 * index(mirror_of(p)) + axis;
      const double current = scales[k];
      double chosen = current;
      for (const double step : {0.8, 0.9, 1.1, 1.25}) {
        Scales trial = scales;
        trial[k] = trial[twin] = std::clamp(current * step, lowest, highest);
        const double iou = mean_iou(with_scales(shape, trial), samples, camera);
        if (iou > best + 1e-4) {
          best = iou;
          chosen = trial[k];
        }
      }
      scales[k] = scales[twin] = chosen;
    }
  }
  for (int i = 0; i < kPartCount; ++i) out.width_scale[i] = std::sqrt(scales[2 * i] * scales[2 * i + 1]);
  out.shape = with_scales(shape, scales);
  out.iou_after = best;
  return out;
}

BodyShape with_length_scales(const BodyShape& base, const std::array<double, kPartCount>& scale) {
  BodyShape s = base;
  for (int i = 0; i < kPartCount; ++i) s.parts[i].length *= scale[i];
  s.attach_joints_to_bones();
  return s;
}

LengthRefinement refine_part_lengths(const BodyShape& shape, const std::vector<ShapeSample>& samples,
                                     const CameraModel& camera, double lowest, double highest) {
  if (samples.empty()) throw InputError("length refinement needs at least one frame");
  if (!(lowest > 0.0 && lowest <= 1.0 && highest >= 1.0)) throw InputError("length refinement: bad scale range");
  LengthRefinement out;
  std::array<double, kPartCount> scales;
  scales.fill(1.0);
  out.iou_before = pooled_iou(shape, samples, camera);
  double best = out.iou_before;
  // One factor per limb, upper and lower segment together: where the elbow
  // or the knee sits along the limb changes the silhouette only while it is
  // bent, too little to split the length by (fitted apart, a side-view walk
  // traded 9 % of thigh for 8 % of shin). Arms first, then legs; coarse
  // steps, then finer ones, so a limb 15 % off is reached.
  const std::array<std::array<Part, 4>, 2> limbs = {{
      {Part::kLeftUpperArm, Part::kRightUpperArm, Part::kLeftForearm, Part::kRightForearm},
      {Part::kLeftThigh, Part::kRightThigh, Part::kLeftShin, Part::kRightShin}}};
  for (const double step : {0.06, 0.03, 0.015}) {
    for (int round = 0; round < 2; ++round) {
      bool moved = false;
      for (const auto& limb : limbs) {
        const double current = scales[index(limb[0])];
        double chosen = current;
        for (const double factor : {1.0 - step, 1.0 + step}) {
          const double trial_scale = std::clamp(current * factor, lowest, highest);
          if (trial_scale == current) continue;
          auto trial = scales;
          for (const Part p : limb) trial[index(p)] = trial_scale;
          const double iou = pooled_iou(with_length_scales(shape, trial), samples, camera);
          if (iou > best + 1e-4) {
            best = iou;
            chosen = trial_scale;
          }
        }
        moved = moved || chosen != current;
        for (const Part p : limb) scales[index(p)] = chosen;
      }
      if (!moved) break;
    }
  }
  out.length_scale = scales;
  out.shape = with_length_scales(shape, scales);
  out.iou_after = best;
  return out;
}
}  // namespace kagemusha
