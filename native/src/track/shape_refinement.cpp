#include "kagemusha/track/shape_refinement.h"

#include <algorithm>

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
}  // namespace kagemusha
