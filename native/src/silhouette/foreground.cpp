#include "kagemusha/silhouette/foreground.h"

#include <algorithm>
#include <cmath>

#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

float pixel_score(const cv::Vec3b& pixel, const cv::Vec3f& bg, float sigma, const ForegroundParams& p) {
  const float i0 = pixel[0], i1 = pixel[1], i2 = pixel[2];
  const float d0 = i0 - bg[0], d1 = i1 - bg[1], d2 = i2 - bg[2];
  const float distance = std::sqrt((d0 * d0 + d1 * d1 + d2 * d2) / 3.0f);
  const float limit = std::max(p.min_difference, p.threshold_sigmas * sigma);
  const float score = distance / limit;
  if (score <= 1.0f) return score;

  const float bg_energy = bg[0] * bg[0] + bg[1] * bg[1] + bg[2] * bg[2];
  if (bg_energy < 3.0f * p.min_chroma_brightness * p.min_chroma_brightness) return score;
  const float ratio = (i0 * bg[0] + i1 * bg[1] + i2 * bg[2]) / bg_energy;
  const float c0 = i0 - ratio * bg[0], c1 = i1 - ratio * bg[1], c2 = i2 - ratio * bg[2];
  const float chroma = std::sqrt((c0 * c0 + c1 * c1 + c2 * c2) / 3.0f);
  const bool same_colour = chroma < std::max(p.chroma_tolerance, 1.5f * sigma);
  const bool shadow = ratio >= p.shadow_min_ratio && ratio < 1.0f;
  const bool highlight = ratio >= 1.0f && ratio <= p.highlight_max_ratio;
  if (same_colour && (shadow || highlight)) return 0.0f;
  return score;
}

}  // namespace

cv::Mat foreground_score(const cv::Mat& frame, const BackgroundModel& background,
                         const ForegroundParams& params, const cv::Rect& roi_in) {
  if (frame.type() != CV_8UC3) throw InputError("foreground_score: frame must be 8-bit BGR");
  if (frame.size() != background.size())
    throw InputError("foreground_score: frame " + std::to_string(frame.cols) + "x" + std::to_string(frame.rows) +
                     " and background " + std::to_string(background.size().width) + "x" +
                     std::to_string(background.size().height) + " differ in size");
  const cv::Rect roi = roi_in & cv::Rect(0, 0, frame.cols, frame.rows);
  cv::Mat score(frame.size(), CV_32F, cv::Scalar(0));
  cv::parallel_for_(cv::Range(roi.y, roi.y + roi.height), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      const auto* in = frame.ptr<cv::Vec3b>(y);
      const auto* bg = background.colour().ptr<cv::Vec3f>(y);
      const auto* noise = background.noise().ptr<float>(y);
      auto* out = score.ptr<float>(y);
      for (int x = roi.x; x < roi.x + roi.width; ++x) out[x] = pixel_score(in[x], bg[x], noise[x], params);
    }
  });
  return score;
}

void refine_in_band(const cv::Mat& frame, const BackgroundModel& background, const ForegroundParams& params,
                    const cv::Mat& band, float threshold, cv::Mat& mask) {
  CV_Assert(frame.size() == background.size() && band.size() == frame.size() && mask.size() == frame.size());
  cv::parallel_for_(cv::Range(0, frame.rows), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      const auto* in_band = band.ptr<uchar>(y);
      const auto* in = frame.ptr<cv::Vec3b>(y);
      const auto* bg = background.colour().ptr<cv::Vec3f>(y);
      const auto* noise = background.noise().ptr<float>(y);
      auto* out = mask.ptr<uchar>(y);
      for (int x = 0; x < frame.cols; ++x) {
        if (!in_band[x]) continue;
        out[x] = pixel_score(in[x], bg[x], noise[x], params) > threshold ? 255 : 0;
      }
    }
  });
}

void refine_in_band_roi(const cv::Mat& frame, const BackgroundModel& background, cv::Point origin,
                        const ForegroundParams& params, const cv::Mat& band, float threshold, cv::Mat& mask) {
  CV_Assert(band.size() == frame.size() && mask.size() == frame.size());
  CV_Assert(origin.x >= 0 && origin.y >= 0 && origin.x + frame.cols <= background.size().width &&
            origin.y + frame.rows <= background.size().height);
  cv::parallel_for_(cv::Range(0, frame.rows), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      const auto* in_band = band.ptr<uchar>(y);
      const auto* in = frame.ptr<cv::Vec3b>(y);
      const auto* bg = background.colour().ptr<cv::Vec3f>(origin.y + y) + origin.x;
      const auto* noise = background.noise().ptr<float>(origin.y + y) + origin.x;
      auto* out = mask.ptr<uchar>(y);
      for (int x = 0; x < frame.cols; ++x) {
        if (!in_band[x]) continue;
        out[x] = pixel_score(in[x], bg[x], noise[x], params) > threshold ? 255 : 0;
      }
    }
  });
}

}  // namespace kagemusha
