#pragma once
// Pixel-wise foreground evidence against a background model, with shadow and
// highlight suppression: a pixel that is only darker or brighter than the
// background by a common factor, with the same chromaticity, is a shadow or a
// highlight on the background, not the person (Horprasert-style colour model).
#include <opencv2/core.hpp>

#include "kagemusha/silhouette/background_model.h"

namespace kagemusha {

struct ForegroundParams {
  float threshold_sigmas = 4.0f;    // colour distance, in noise sigmas, that counts as foreground
  float min_difference = 16.0f;     // ... and never less than this many grey levels
  float shadow_min_ratio = 0.55f;  // darkest brightness ratio still taken for a shadow
  float highlight_max_ratio = 1.15f; // brightest ratio still taken for a highlight
  float chroma_tolerance = 5.0f;    // grey levels of colour change a shadow/highlight may have
  float min_chroma_brightness = 30.0f;  // below this the background has no usable chromaticity
};

// Foreground score per pixel (CV_32F): distance to the background relative to
// the foreground threshold, so > 1 means foreground; shadows and highlights
// score 0. `frame` is BGR 8-bit at the model's size. Only pixels inside `roi`
// are computed (the rest is 0).
cv::Mat foreground_score(const cv::Mat& frame, const BackgroundModel& background,
                         const ForegroundParams& params, const cv::Rect& roi);

// Re-decide `mask` (CV_8U 0/255, modified in place) only at the pixels where
// `band` is non-zero: foreground where the score exceeds `threshold`. Used to
// refine a mask found at low resolution along its boundary at full resolution.
void refine_in_band(const cv::Mat& frame, const BackgroundModel& background, const ForegroundParams& params,
                    const cv::Mat& band, float threshold, cv::Mat& mask);

// The same on a region: `frame`, `band` and `mask` are views of a region whose
// top-left corner sits at `origin` in the background model.
void refine_in_band_roi(const cv::Mat& frame, const BackgroundModel& background, cv::Point origin,
                        const ForegroundParams& params, const cv::Mat& band, float threshold, cv::Mat& mask);

inline cv::Mat foreground_score(const cv::Mat& frame, const BackgroundModel& background,
                                const ForegroundParams& params) {
  return foreground_score(frame, background, params, cv::Rect(0, 0, frame.cols, frame.rows));
}

}  // namespace kagemusha
