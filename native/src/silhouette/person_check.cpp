#include "kagemusha/silhouette/person_check.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>

#include "kagemusha/silhouette/person_region.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {

namespace {

// The parts of `candidates` (0/255) that hold a disc of `radius` pixels, and what lies within
// two radii of those discs' centres: the whole of a missed torso, up to where it meets the
// mask, but not the slivers that run on from it along the rest of the outline.
cv::Mat thick_parts(const cv::Mat& candidates, int radius) {
  cv::Mat core, reach;
  cv::erode(candidates, core, disc(radius));
  if (cv::countNonZero(core) == 0) return cv::Mat::zeros(candidates.size(), CV_8U);
  cv::dilate(core, reach, disc(2 * radius));
  return candidates & reach;
}

}  // namespace

int person_check_radius(int box_long_side) { return std::max(2, static_cast<int>(std::lround(0.015 * box_long_side))); }

PersonCheck check_person(const cv::Mat& mask, const cv::Mat& person_logits, int min_radius) {
  if (mask.type() != CV_8U || person_logits.type() != CV_32F || mask.size() != person_logits.size())
    throw InputError("check_person: an 8-bit mask and float logits of the same size are needed");
  if (min_radius < 1) throw InputError("check_person: the radius must be at least 1 pixel");
  const cv::Mat in_mask = mask > 0;
  const cv::Mat person = person_logits > kPersonLogit;
  PersonCheck out;
  cv::Mat next_to_mask;
  cv::dilate(in_mask, next_to_mask, cv::Mat::ones(3, 3, CV_8U));
  const cv::Mat added = pieces_touching(thick_parts(person & ~in_mask, min_radius), next_to_mask);
  cv::Mat corrected = in_mask | added;
  if (cv::countNonZero(added) > 0) fill_holes(corrected);  // what the added torso closes in
  out.added_pixels = cv::countNonZero(corrected) - cv::countNonZero(in_mask);
  out.mask = corrected;
  return out;
}

}  // namespace kagemusha
