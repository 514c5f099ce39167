#include "kagemusha/track/shape_refinement.h"

#include <algorithm>

#include "kagemusha/model/rasterizer.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

BodyShape with_scales(const BodyShape& base, const std::array<double, kPartCount>& scale) {
  BodyShape s = base;
  for (int i = 0; i < kPartCount; ++i) {
    s.parts[i].radius_x *= scale[i];
    s.parts[i].radius_z *= scale[i];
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
  out.width_scale.fill(1.0);
  out.iou_before = mean_iou(shape, samples, camera);
  double best = out.iou_before;
  // Torso first (it covers the most), then limbs outward, twice over.
  for (int round = 0; round < 2; ++round) {
    for (int i = 0; i < kPartCount; ++i) {
      const Part p = static_cast<Part>(i);
      if (index(mirror_of(p)) < i) continue;  // the left part decides for both
      const double current = out.width_scale[i];
      double chosen = current;
      for (const double step : {0.8, 0.9, 1.1, 1.25}) {
        const double trial = std::clamp(current * step, lowest, highest);
        std::array<double, kPartCount> scales = out.width_scale;
        scales[i] = scales[index(mirror_of(p))] = trial;
        const double iou = mean_iou(with_scales(shape, scales), samples, camera);
        if (iou > best + 1e-4) {
          best = iou;
          chosen = trial;
        }
      }
      out.width_scale[i] = out.width_scale[index(mirror_of(p))] = chosen;
    }
  }
  out.shape = with_scales(shape, out.width_scale);
  out.iou_after = best;
  return out;
}

}  // namespace kagemusha
