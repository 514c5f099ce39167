#include "kagemusha/silhouette/person_check.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "kagemusha/silhouette/person_region.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {

namespace {

// The pixels whose label is marked in `keep`, as 0/255.
cv::Mat select_labels(const cv::Mat& labels, const std::vector<uchar>& keep) {
  cv::Mat out = cv::Mat::zeros(labels.size(), CV_8U);
  for (int y = 0; y < labels.rows; ++y) {
    const int* l = labels.ptr<int>(y);
    uchar* o = out.ptr<uchar>(y);
    for (int x = 0; x < labels.cols; ++x)
      if (l[x] > 0 && keep[static_cast<size_t>(l[x])]) o[x] = 255;
  }
  return out;
}

// The parts of `candidates` (0/255) that hold a disc of `radius` pixels, and what lies within
// two radii of those discs' centres: the whole of a missed torso, up to where it meets the
// mask, but not the slivers that run on from it along the rest of the outline.
cv::Mat thick_parts(const cv::Mat& candidates, int radius) {
  const auto disc = [](int r) { return cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * r + 1, 2 * r + 1)); };
  cv::Mat core, reach;
  cv::erode(candidates, core, disc(radius));
  if (cv::countNonZero(core) == 0) return cv::Mat::zeros(candidates.size(), CV_8U);
  cv::dilate(core, reach, disc(2 * radius));
  return candidates & reach;
}

// Pieces of `pieces` (0/255) with at least one pixel in `anchor` (0/255) or next to it.
cv::Mat pieces_meeting(const cv::Mat& pieces, const cv::Mat& anchor) {
  cv::Mat near;  // a new buffer: dilating into `anchor`'s own would change the caller's mask
  cv::dilate(anchor, near, cv::Mat::ones(3, 3, CV_8U));
  cv::Mat labels;
  const int n = cv::connectedComponents(pieces, labels, 8, CV_32S);
  std::vector<uchar> keep(static_cast<size_t>(n), 0);
  for (int y = 0; y < labels.rows; ++y) {
    const uchar* a = near.ptr<uchar>(y);
    const int* l = labels.ptr<int>(y);
    for (int x = 0; x < labels.cols; ++x)
      if (a[x] && l[x] > 0) keep[static_cast<size_t>(l[x])] = 1;
  }
  return select_labels(labels, keep);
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
  const cv::Mat added = pieces_meeting(thick_parts(person & ~in_mask, min_radius), in_mask);
  cv::Mat corrected = in_mask | added;
  if (cv::countNonZero(added) > 0) fill_holes(corrected);  // what the added torso closes in
  out.added_pixels = cv::countNonZero(corrected) - cv::countNonZero(in_mask);
  out.mask = corrected;
  return out;
}

}  // namespace kagemusha
