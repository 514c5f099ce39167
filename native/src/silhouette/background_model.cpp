#include "kagemusha/silhouette/background_model.h"

#include <algorithm>

#include <opencv2/imgproc.hpp>

#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

// Lowest noise the classifier assumes: compression and sensor noise never go
// below a couple of grey levels, and a zero sigma would make every pixel
// foreground.
constexpr float kNoiseFloor = 2.5f;

void check_samples(const std::vector<cv::Mat>& frames, const char* what) {
  if (frames.empty()) throw InputError(std::string(what) + ": no frames to build a background from");
  for (const auto& f : frames) {
    if (f.type() != CV_8UC3) throw InputError(std::string(what) + ": frames must be 8-bit BGR");
    if (f.size() != frames.front().size())
      throw InputError(std::string(what) + ": all frames must have the same size (clean plate vs video size?)");
  }
}

// Median and median absolute deviation per pixel and channel.
void median_and_mad(const std::vector<cv::Mat>& frames, cv::Mat& median, cv::Mat& mad) {
  const int rows = frames[0].rows, cols = frames[0].cols, n = static_cast<int>(frames.size());
  median.create(rows, cols, CV_32FC3);
  mad.create(rows, cols, CV_32F);
  cv::parallel_for_(cv::Range(0, rows), [&](const cv::Range& range) {
    std::vector<float> values(static_cast<size_t>(n)), deviations(static_cast<size_t>(n));
    for (int y = range.start; y < range.end; ++y) {
      auto* med_row = median.ptr<cv::Vec3f>(y);
      auto* mad_row = mad.ptr<float>(y);
      for (int x = 0; x < cols; ++x) {
        float spread = 0.f;
        for (int c = 0; c < 3; ++c) {
          for (int i = 0; i < n; ++i) values[i] = frames[i].ptr<cv::Vec3b>(y)[x][c];
          auto mid = values.begin() + n / 2;
          std::nth_element(values.begin(), mid, values.end());
          const float m = *mid;
          med_row[x][c] = m;
          for (int i = 0; i < n; ++i) deviations[i] = std::abs(frames[i].ptr<cv::Vec3b>(y)[x][c] - m);
          auto dmid = deviations.begin() + n / 2;
          std::nth_element(deviations.begin(), dmid, deviations.end());
          spread = std::max(spread, *dmid);
        }
        // 1.4826 turns a MAD into a Gaussian standard deviation.
        mad_row[x] = std::max(kNoiseFloor, 1.4826f * spread);
      }
    }
  });
}

// Per-pixel, per-channel median of a few 8-bit frames. An odd-even
// transposition network of whole-row min/max operations (vectorised by
// OpenCV) sorts the samples of a strip of rows at a time, which at full
// resolution is several times faster than a selection per pixel.
cv::Mat median_colour(const std::vector<cv::Mat>& frames) {
  const int rows = frames[0].rows, n = static_cast<int>(frames.size());
  cv::Mat median(frames[0].size(), CV_8UC3);
  constexpr int kStrip = 8;
  cv::parallel_for_(cv::Range(0, (rows + kStrip - 1) / kStrip), [&](const cv::Range& strips) {
    std::vector<cv::Mat> sorted(static_cast<size_t>(n));
    cv::Mat low, high;
    for (int s = strips.start; s < strips.end; ++s) {
      const cv::Range strip(s * kStrip, std::min(rows, (s + 1) * kStrip));
      for (int i = 0; i < n; ++i) frames[static_cast<size_t>(i)].rowRange(strip).copyTo(sorted[static_cast<size_t>(i)]);
      for (int round = 0; round < n; ++round)
        for (int i = round % 2; i + 1 < n; i += 2) {
          cv::min(sorted[static_cast<size_t>(i)], sorted[static_cast<size_t>(i) + 1], low);
          cv::max(sorted[static_cast<size_t>(i)], sorted[static_cast<size_t>(i) + 1], high);
          std::swap(sorted[static_cast<size_t>(i)], low);
          std::swap(sorted[static_cast<size_t>(i) + 1], high);
        }
      sorted[static_cast<size_t>(n / 2)].copyTo(median.rowRange(strip));
    }
  });
  return median;
}

}  // namespace

BackgroundModel BackgroundModel::from_plate(const std::vector<cv::Mat>& plate_frames) {
  check_samples(plate_frames, "clean plate");
  BackgroundModel model;
  model.clean_plate_ = true;
  if (plate_frames.size() == 1) {
    plate_frames[0].convertTo(model.colour_, CV_32FC3);
    model.noise_ = cv::Mat(plate_frames[0].size(), CV_32F, cv::Scalar(kNoiseFloor));
  } else {
    median_and_mad(plate_frames, model.colour_, model.noise_);
  }
  return model;
}

BackgroundModel BackgroundModel::from_median(const std::vector<cv::Mat>& samples) {
  check_samples(samples, "background");
  if (samples.size() < 5)
    throw InputError("a median background needs at least 5 frames; give a clean plate for shorter clips");
  BackgroundModel model;
  median_and_mad(samples, model.colour_, model.noise_);
  // The MAD of frames with a moving person overstates noise where the person
  // passed; cap it so those pixels still detect the person next time.
  cv::min(model.noise_, 12.0, model.noise_);
  return model;
}

BackgroundModel BackgroundModel::from_median_with_noise(const std::vector<cv::Mat>& samples,
                                                       const BackgroundModel& noise_source) {
  check_samples(samples, "background");
  BackgroundModel model;
  median_colour(samples).convertTo(model.colour_, CV_32FC3);
  cv::resize(noise_source.noise(), model.noise_, samples[0].size(), 0, 0, cv::INTER_LINEAR);
  return model;
}

void BackgroundModel::adapt(const cv::Mat& frame, const cv::Mat& foreground, float rate) {
  if (rate <= 0.f) return;
  CV_Assert(frame.size() == colour_.size() && foreground.size() == colour_.size() && frame.type() == CV_8UC3);
  // One pass per row (this runs on every frame of the fast path).
  cv::parallel_for_(cv::Range(0, colour_.rows), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      const auto* in = frame.ptr<cv::Vec3b>(y);
      const uchar* person = foreground.ptr<uchar>(y);
      auto* bg = colour_.ptr<cv::Vec3f>(y);
      for (int x = 0; x < colour_.cols; ++x) {
        if (person[x]) continue;
        for (int c = 0; c < 3; ++c) bg[x][c] += rate * (static_cast<float>(in[x][c]) - bg[x][c]);
      }
    }
  });
}

BackgroundModel BackgroundModel::resized(cv::Size size) const {
  BackgroundModel out = *this;
  if (size == colour_.size()) {
    out.colour_ = colour_.clone();
    out.noise_ = noise_.clone();
    return out;
  }
  const int interpolation = size.width < colour_.cols ? cv::INTER_AREA : cv::INTER_LINEAR;
  cv::resize(colour_, out.colour_, size, 0, 0, interpolation);
  cv::resize(noise_, out.noise_, size, 0, 0, interpolation);
  return out;
}

}  // namespace kagemusha
