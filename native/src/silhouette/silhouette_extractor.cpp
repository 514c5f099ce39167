#include "kagemusha/silhouette/silhouette_extractor.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>

#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

// (A radius below 1 counts as 1: the smallest disc that still grows or shrinks a mask.)
cv::Mat dilated(const cv::Mat& m, int radius) {
  cv::Mat out;
  cv::dilate(m, out, disc(std::max(radius, 1)));
  return out;
}

// Everything within `radius` of the mask along rows and columns: a square
// neighbourhood, which OpenCV dilates separably (a large disc costs
// milliseconds per frame at the working size).
cv::Mat within_square(const cv::Mat& m, int radius) {
  cv::Mat out;
  cv::dilate(m, out, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * radius + 1, 2 * radius + 1)));
  return out;
}

cv::Mat eroded(const cv::Mat& m, int radius) {
  cv::Mat out;
  cv::erode(m, out, disc(std::max(radius, 1)));
  return out;
}

cv::Rect scale_rect(const cv::Rect& r, double sx, double sy, cv::Size bounds) {
  cv::Rect out(static_cast<int>(std::floor(r.x * sx)), static_cast<int>(std::floor(r.y * sy)),
               static_cast<int>(std::ceil(r.width * sx)), static_cast<int>(std::ceil(r.height * sy)));
  return out & cv::Rect(0, 0, bounds.width, bounds.height);
}

// The working-resolution mask over `small_roi`, bilinearly upsampled onto the
// full-resolution `roi` with pixel centres aligned: full-res pixel (x, y)
// samples the working image at ((roi.x + x + 0.5) / sx - 0.5, ...). With a
// whole-number scale (1920 -> 480) and the ROI on the scaled grid, a plain
// resize of the sub-image is exactly that and several times cheaper than the
// general warp.
cv::Mat upsampled(const cv::Mat& small_mask, const cv::Rect& small_roi, const cv::Rect& roi, double sx, double sy) {
  cv::Mat up;
  const bool whole = sx == sy && sx == std::floor(sx);
  if (whole && roi.x == small_roi.x * sx && roi.y == small_roi.y * sy && roi.width == small_roi.width * sx &&
      roi.height == small_roi.height * sy) {
    cv::resize(small_mask(small_roi), up, roi.size(), 0, 0, cv::INTER_LINEAR);
    return up;
  }
  const cv::Matx23d full_to_working(1.0 / sx, 0.0, (roi.x + 0.5) / sx - 0.5,  //
                                    0.0, 1.0 / sy, (roi.y + 0.5) / sy - 0.5);
  cv::warpAffine(small_mask, up, full_to_working, roi.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                 cv::BORDER_CONSTANT, cv::Scalar(0));
  return up;
}

double evidence_fraction(const cv::Mat& mask, const cv::Mat& score) {
  const double area = cv::countNonZero(mask);
  if (area <= 0) return 0.0;
  cv::Mat direct = (score > 1.0f) & mask;
  return cv::countNonZero(direct) / area;
}

}  // namespace

cv::Size working_size(cv::Size frame_size, int long_side) {
  const int longer = std::max(frame_size.width, frame_size.height);
  if (longer <= long_side) return frame_size;
  const double s = static_cast<double>(long_side) / longer;
  return {std::max(1, static_cast<int>(std::lround(frame_size.width * s))),
          std::max(1, static_cast<int>(std::lround(frame_size.height * s)))};
}

SilhouetteExtractor::SilhouetteExtractor(const BackgroundModel& full_resolution_background,
                                         const SilhouetteParams& params)
    : params_(params), background_full_(full_resolution_background) {
  if (background_full_.size().width < 16 || background_full_.size().height < 16)
    throw InputError("frames of " + std::to_string(background_full_.size().width) + "x" +
                     std::to_string(background_full_.size().height) +
                     " are too small to find a person in (need at least 16x16; 240 px high or more works well)");
  work_size_ = working_size(background_full_.size(), params_.work_long_side);
  background_small_ = background_full_.resized(work_size_);
}

cv::Mat SilhouetteExtractor::select_and_fill(const cv::Mat& binary, SilhouetteResult& result) {
  cv::Mat cleaned = clean_mask(binary, params_.region);
  PersonSelection person = select_person(cleaned, previous_box_, params_.region);
  result.found = person.found;
  result.second_person = person.second_person;
  if (person.found) fill_holes(person.mask);
  return person.mask;
}

bool SilhouetteExtractor::is_sudden_change(const cv::Mat& small_mask) const {
  // A person grows a little from frame to frame; a region many times last
  // frame's person and a good part of the whole frame is the scene changing
  // (on the shared two-person clip: bursts of one or two frames, 10-20 times
  // the person). After a few such frames in a row the change is taken as
  // real (the scene has changed for good, or someone came very close), so a
  // refusal never lasts longer than that.
  constexpr double kGrowth = 4.0, kFrameShare = 0.08;
  constexpr int kPatience = 5;
  if (previous_small_.empty() || sudden_changes_ >= kPatience) return false;
  const double before = cv::countNonZero(previous_small_);
  const double now = cv::countNonZero(small_mask);
  return before > 0 && now > kGrowth * before && now > kFrameShare * static_cast<double>(small_mask.total());
}

void SilhouetteExtractor::keep_track(const cv::Mat& small_mask, const cv::Mat& small_score, SilhouetteResult& result) {
  previous_small_ = small_mask.clone();
  if (result.found) {
    previous_box_ = cv::boundingRect(small_mask);
  } else {
    previous_box_.reset();
  }
  result.confidence = evidence_fraction(small_mask, small_score);
  const cv::Size frame_size = background_full_.size();
  result.box = result.found ? scale_rect(*previous_box_, static_cast<double>(frame_size.width) / work_size_.width,
                                         static_cast<double>(frame_size.height) / work_size_.height, frame_size)
                            : cv::Rect();
}

void SilhouetteExtractor::outline(const FullResolutionRegion& region, const cv::Mat& small_mask, bool refine,
                                  SilhouetteResult& result) const {
  // Full resolution only inside the person's box: everything outside is 0,
  // and 1080p frames are 16x the working size.
  const cv::Size frame_size = background_full_.size();
  cv::Mat full = cv::Mat::zeros(frame_size, CV_8U);
  const double sx = static_cast<double>(frame_size.width) / work_size_.width;
  const double sy = static_cast<double>(frame_size.height) / work_size_.height;
  double area = 0;
  if (result.found) {
    const cv::Rect small_roi = (cv::boundingRect(small_mask) + cv::Size(4, 4) - cv::Point(2, 2)) &
                               cv::Rect(0, 0, work_size_.width, work_size_.height);
    const cv::Rect roi = scale_rect(small_roi, sx, sy, frame_size);
    const cv::Mat up = upsampled(small_mask, small_roi, roi, sx, sy);
    cv::Mat full_roi = full(roi);
    full_roi.setTo(255, up >= 128);
    if (refine && params_.refine_boundary && frame_size != work_size_) {
      // The interpolated transition zone marks where the low-resolution answer
      // is uncertain; widen it a little and decide those pixels at full resolution.
      cv::Mat band = (up > 0) & (up < 255);
      cv::dilate(band, band, disc(1));
      const cv::Mat frame_roi = region(roi);
      refine_in_band_roi(frame_roi, background_full_, roi.tl(), params_.foreground, band, params_.keep_threshold,
                         full_roi);
      cv::morphologyEx(full_roi, full_roi, cv::MORPH_OPEN, disc(1));
    }
    area = cv::countNonZero(full_roi);
  }
  result.mask = full;
  result.area_fraction = area / static_cast<double>(full.total());
}

void SilhouetteExtractor::outline(const FullResolutionRegion& region, LocatedPerson& located) const {
  outline(region, located.small_mask, true, located.result);
}

SilhouetteExtractor::SilhouetteExtractor(const BackgroundModel& full_resolution_background,
                                         const BackgroundModel& working_background, const SilhouetteParams& params)
    : SilhouetteExtractor(full_resolution_background, params) {
  if (working_background.size() != work_size_)
    throw InputError("working background is " + std::to_string(working_background.size().width) + "x" +
                     std::to_string(working_background.size().height) + ", expected " +
                     std::to_string(work_size_.width) + "x" + std::to_string(work_size_.height));
  background_small_ = working_background.resized(work_size_);
}

cv::Mat to_working_size(const cv::Mat& frame, cv::Size work) {
  if (frame.size() == work) return frame;
  // Area averaging, first by exact 2x2 halvings while the frame is at least
  // twice the working size: OpenCV vectorises only that case of INTER_AREA,
  // and its general path costs four times as much on a 1080p frame. Shrinking
  // by a power of two (1080p to a quarter) this way is the same box average,
  // up to one level of rounding.
  cv::Mat small = frame;
  while (small.cols >= 2 * work.width && small.rows >= 2 * work.height && small.cols % 2 == 0 && small.rows % 2 == 0) {
    cv::Mat half;
    cv::resize(small, half, cv::Size(small.cols / 2, small.rows / 2), 0, 0, cv::INTER_AREA);
    small = half;
  }
  if (small.size() != work) {
    cv::Mat resized;
    cv::resize(small, resized, work, 0, 0, cv::INTER_AREA);
    small = resized;
  }
  return small;
}

cv::Mat SilhouetteExtractor::shrink(const cv::Mat& frame) const { return to_working_size(frame, work_size_); }

namespace {

SilhouetteExtractor::FullResolutionRegion region_of(const cv::Mat& frame) {
  return [&frame](const cv::Rect& r) { return frame(r); };
}

}  // namespace

SilhouetteResult SilhouetteExtractor::process(const cv::Mat& frame, const cv::Mat& working_frame) {
  return process(frame.size(), region_of(frame), working_frame.empty() ? shrink(frame) : working_frame);
}

void SilhouetteExtractor::require_frame_size(cv::Size frame_size) const {
  if (frame_size != background_full_.size())
    throw InputError("frame size " + std::to_string(frame_size.width) + "x" + std::to_string(frame_size.height) +
                     " differs from the background's; is the clean plate from this camera?");
}

SilhouetteResult SilhouetteExtractor::process(cv::Size frame_size, const FullResolutionRegion& region,
                                              const cv::Mat& working_frame) {
  require_frame_size(frame_size);
  LocatedPerson located = locate(working_frame);
  outline(region, located);
  return located.result;
}

SilhouetteExtractor::LocatedPerson SilhouetteExtractor::locate(const cv::Mat& working_frame) {
  if (working_frame.size() != work_size_)
    throw InputError("working frame is " + std::to_string(working_frame.cols) + "x" +
                     std::to_string(working_frame.rows) + ", expected the working size " +
                     std::to_string(work_size_.width) + "x" + std::to_string(work_size_.height));
  const cv::Mat& small = working_frame;
  const cv::Mat score = foreground_score(small, background_small_, params_.foreground);

  // Hysteresis: next to last frame's person a weaker difference suffices, which
  // keeps body parts that briefly match the background from flickering out.
  cv::Mat binary = score > 1.0f;
  if (!previous_small_.empty()) binary |= (score > params_.keep_threshold) & dilated(previous_small_, 2);

  LocatedPerson located;
  located.small_mask = select_and_fill(binary, located.result);
  if (is_sudden_change(located.small_mask)) {
    // Not a person but the whole scene changing: no mask for this frame, no
    // adaptation to it, and the track waits for the frame after it.
    ++sudden_changes_;
    located.small_mask = cv::Mat::zeros(work_size_, CV_8U);
    located.result.found = false;
    located.result.second_person = false;
    located.result.sudden_change = true;
    return located;
  }
  sudden_changes_ = 0;
  if (params_.adapt_rate > 0) {
    const cv::Mat near_person = within_square(located.small_mask, std::max(3, work_size_.height / 40));
    background_small_.adapt(small, near_person | (score > params_.keep_threshold), params_.adapt_rate);
  }
  keep_track(located.small_mask, score, located.result);
  return located;
}

SilhouetteResult SilhouetteExtractor::process_propagated(const cv::Mat& frame, const cv::Mat& prior) {
  require_frame_size(frame.size());
  const cv::Mat small = shrink(frame);
  const cv::Mat score = foreground_score(small, background_small_, params_.foreground);
  SilhouetteResult result;

  cv::Mat seed = previous_small_;
  if (seed.empty() || cv::countNonZero(seed) == 0) seed = prior;
  if (seed.empty() || cv::countNonZero(seed) == 0) {
    cv::Mat mask = select_and_fill(score > 1.0f, result);
    keep_track(mask, score, result);
    outline(region_of(frame), mask, false, result);
    return result;
  }
  const cv::Rect seed_box = cv::boundingRect(seed);
  const int size = std::max(seed_box.height, seed_box.width);
  const int far = std::max(3, size / 10), near = std::max(1, size / 50), core = std::max(2, size / 20);

  // GrabCut labels: certain background far from the person, uncertain around
  // the previous outline, certain person deep inside it.
  cv::Mat labels(work_size_, CV_8U, cv::Scalar(cv::GC_BGD));
  labels.setTo(cv::GC_PR_BGD, dilated(seed, far));
  labels.setTo(cv::GC_PR_FGD, dilated(seed, near));
  if (!prior.empty()) labels.setTo(cv::GC_PR_FGD, prior & dilated(seed, far));
  labels.setTo(cv::GC_FGD, eroded(seed, core));

  const cv::Rect roi = cv::boundingRect(dilated(seed, far + 2));
  cv::Mat roi_labels = labels(roi).clone();
  cv::Mat bg_model, fg_model;
  cv::grabCut(small(roi), roi_labels, cv::Rect(), bg_model, fg_model, params_.grabcut_iterations,
              cv::GC_INIT_WITH_MASK);
  cv::Mat binary = cv::Mat::zeros(work_size_, CV_8U);
  cv::Mat roi_fg = (roi_labels == cv::GC_FGD) | (roi_labels == cv::GC_PR_FGD);
  roi_fg.copyTo(binary(roi));

  const cv::Mat mask = select_and_fill(binary, result);
  keep_track(mask, score, result);
  outline(region_of(frame), mask, false, result);
  return result;
}

}  // namespace kagemusha
