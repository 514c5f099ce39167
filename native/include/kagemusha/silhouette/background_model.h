#pragma once
// Per-pixel background colour and noise level for static-camera footage.
// Built from a clean plate when the user has one, else from a temporal median
// of frames sampled over the clip; updated slowly where the frame is background
// so lighting drift does not turn into foreground.
#include <vector>

#include <opencv2/core.hpp>

namespace kagemusha {

class BackgroundModel {
 public:
  // One plate image (BGR 8-bit) or several frames of an empty scene.
  static BackgroundModel from_plate(const std::vector<cv::Mat>& plate_frames);
  // Temporal median of frames that show the person; the person must move
  // enough that every pixel is background in more than half the samples.
  static BackgroundModel from_median(const std::vector<cv::Mat>& samples);

  // Median colour at full resolution with the noise level taken from a
  // (cheaper) model at another resolution.
  static BackgroundModel from_median_with_noise(const std::vector<cv::Mat>& samples, const BackgroundModel& noise_source);

  // Blend `frame` into the model where `foreground` is 0, at `rate` per call.
  void adapt(const cv::Mat& frame, const cv::Mat& foreground, float rate);

  // The same model at another resolution (area resampling).
  BackgroundModel resized(cv::Size size) const;

  const cv::Mat& colour() const { return colour_; }  // CV_32FC3, BGR 0..255
  const cv::Mat& noise() const { return noise_; }    // CV_32F, std. dev. in grey levels
  cv::Size size() const { return colour_.size(); }
  bool from_clean_plate() const { return clean_plate_; }

 private:
  cv::Mat colour_;
  cv::Mat noise_;
  bool clean_plate_ = false;
};

}  // namespace kagemusha
